/* Trigger and sync lines: the camera trigger output (slfmd drives it when it is the scan master)
 * and the camera's exposure-active input (edge events with kernel timestamps, for camera-master
 * synchronisation). Two backends with the same file-descriptor semantics:
 *   - libgpiod 1.6 (Debian 12, the v1 character-device uAPI): a real gpiochip (drivers/gpio_gpiod.c);
 *   - a fake (drivers/gpio_fake.c): a pipe carries injected edges, the trigger output calls a hook.
 * In both, slfm_gpio_event_fd() is readable (POLLIN) exactly while exposure events are pending, so
 * the caller can poll/epoll it together with other descriptors.
 *
 * Time: event timestamps are the kernel's, CLOCK_MONOTONIC in ns (kernels >= 5.7 stamp v1 line
 * events with the monotonic clock). Trigger times are CLOCK_MONOTONIC read right after the line was
 * written.
 *
 * Logic levels: `active` is the logical state after the configured polarity (active_low inverts).
 *
 * Threads: set_trigger/pulse_trigger may be called from one thread while another reads events;
 * counters() from any thread. Counters never reset.
 */
#ifndef SLFM_DRIVERS_GPIO_H
#define SLFM_DRIVERS_GPIO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef struct {
    char chip[64];           /* "gpiochip0" (name) or "/dev/gpiochip0" (path); the fake accepts any */
    int trigger_line;        /* offset of the camera trigger output; -1: none */
    int exposure_line;       /* offset of the exposure-active input; -1: none */
    bool trigger_active_low;
    bool exposure_active_low;
    char consumer[32];       /* label shown by gpioinfo, e.g. "slfmd" */
} slfm_gpio_config;

void slfm_gpio_config_default(slfm_gpio_config *cfg); /* gpiochip0, lines 0 (out) and 1 (in), "slfmd" */

typedef struct {
    uint64_t timestamp_ns; /* kernel timestamp, CLOCK_MONOTONIC */
    bool active;           /* exposure became active (true) or inactive (false) */
    uint64_t seq;          /* 1, 2, ...: the event's number on this line since open */
} slfm_gpio_event;

typedef struct {
    uint64_t trigger_writes;    /* level changes written to the trigger line */
    uint64_t trigger_pulses;
    uint64_t exposure_events;   /* events read */
    uint64_t exposure_active, exposure_inactive;
    uint64_t events_dropped;    /* fake only: edges lost because 16 were already pending (the kernel's
                                 * v1 event FIFO drops silently and cannot report this) */
} slfm_gpio_counters;

typedef struct slfm_gpio slfm_gpio;

int slfm_gpio_open(const slfm_gpio_config *cfg, slfm_gpio **out);      /* libgpiod */
int slfm_gpio_open_fake(const slfm_gpio_config *cfg, slfm_gpio **out); /* fake */
const char *slfm_gpio_name(const slfm_gpio *g); /* "gpiochip0" or "fake:<chip>" */

/* Drives the trigger output to `active`; *t_ns (may be NULL) gets the time it was written. */
int slfm_gpio_set_trigger(slfm_gpio *g, bool active, uint64_t *t_ns);
/* Active for width_us (> 0), then inactive; *t_rise_ns (may be NULL) gets the time of the rise. */
int slfm_gpio_pulse_trigger(slfm_gpio *g, uint32_t width_us, uint64_t *t_rise_ns);

/* The exposure input's pollable descriptor (owned by g); -1 if no exposure line is configured. */
int slfm_gpio_event_fd(slfm_gpio *g);
/* Reads up to max pending events, waiting up to timeout_ms (0: no wait) for the first one.
 * Returns the number read (0 on timeout) or -1. */
int slfm_gpio_read_events(slfm_gpio *g, slfm_gpio_event *ev, size_t max, int timeout_ms);

void slfm_gpio_counters_get(slfm_gpio *g, slfm_gpio_counters *out);
void slfm_gpio_close(slfm_gpio *g); /* releases the lines; NULL is fine */

/* ---- fake backend only ---- */
bool slfm_gpio_is_fake(const slfm_gpio *g);
/* Called on every trigger write (synchronously, from the writing thread): e.g. the simulated
 * camera's line-trigger input. */
typedef void (*slfm_gpio_trigger_hook)(void *ctx, bool active, uint64_t monotonic_ns);
int slfm_gpio_fake_set_trigger_hook(slfm_gpio *g, slfm_gpio_trigger_hook fn, void *ctx);
/* Queues an exposure-input edge at monotonic_ns (0: now): e.g. from the simulated camera's
 * exposure hook (signature-compatible with slfm_exposure_hook_fn via slfm_gpio_fake_exposure_hook).
 * An edge that repeats the line's current level is ignored, as on a real line. */
int slfm_gpio_fake_inject_exposure(slfm_gpio *g, bool active, uint64_t monotonic_ns);
/* Adapter with the camera simulator's exposure-hook signature; ctx is the fake slfm_gpio. */
void slfm_gpio_fake_exposure_hook(void *ctx, bool active, uint64_t monotonic_ns);
/* Current level of the trigger output (fake: what was last written). */
bool slfm_gpio_fake_trigger_level(slfm_gpio *g);

#endif
