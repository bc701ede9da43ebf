/* The libgpiod 1.6 backend (the kernel's v1 GPIO character-device uAPI). */
#include "drivers/gpio_backend.h"

#include "drivers/clock.h"
#include "recon/error.h"

#include <errno.h>
#include <gpiod.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    char name[96];
    struct gpiod_chip *chip;
    struct gpiod_line *trigger, *exposure;
    int trigger_offset, exposure_offset;
} gpiod_impl;

static int gpiod_write_trigger(void *impl, bool level, uint64_t *t_ns)
{
    gpiod_impl *d = impl;
    if (gpiod_line_set_value(d->trigger, level ? 1 : 0) < 0)
        return slfm_fail_errno("gpio %s: line %d: set trigger %s", d->name, d->trigger_offset, level ? "high" : "low");
    *t_ns = slfm_monotonic_ns();
    return 0;
}

static int gpiod_event_fd(void *impl)
{
    gpiod_impl *d = impl;
    return d->exposure ? gpiod_line_event_get_fd(d->exposure) : -1;
}

static int gpiod_read_pending(void *impl, slfm_gpio_raw_event *ev, size_t max)
{
    gpiod_impl *d = impl;
    struct gpiod_line_event buf[64];
    if (max > 64)
        max = 64;
    int n = gpiod_line_event_read_multiple(d->exposure, buf, (unsigned)max);
    if (n < 0)
        return slfm_fail_errno("gpio %s: line %d: read events", d->name, d->exposure_offset);
    for (int i = 0; i < n; i++) {
        ev[i].timestamp_ns = (uint64_t)buf[i].ts.tv_sec * 1000000000u + (uint64_t)buf[i].ts.tv_nsec;
        ev[i].rising = buf[i].event_type == GPIOD_LINE_EVENT_RISING_EDGE;
    }
    return n;
}

static void gpiod_destroy(void *impl)
{
    gpiod_impl *d = impl;
    if (d->trigger)
        gpiod_line_release(d->trigger);
    if (d->exposure)
        gpiod_line_release(d->exposure);
    if (d->chip)
        gpiod_chip_close(d->chip);
    free(d);
}

static const slfm_gpio_ops gpiod_ops = {
    .name = "gpiod",
    .write_trigger = gpiod_write_trigger,
    .event_fd = gpiod_event_fd,
    .read_pending = gpiod_read_pending,
    .destroy = gpiod_destroy,
};

static struct gpiod_line *get_line(gpiod_impl *d, int offset, const char *role)
{
    unsigned n = gpiod_chip_num_lines(d->chip);
    if ((unsigned)offset >= n) {
        slfm_fail("gpio %s: %s line %d does not exist (the chip has %u lines)", d->name, role, offset, n);
        return NULL;
    }
    struct gpiod_line *line = gpiod_chip_get_line(d->chip, (unsigned)offset);
    if (!line)
        slfm_fail_errno("gpio %s: %s line %d", d->name, role, offset);
    return line;
}

int slfm_gpio_open(const slfm_gpio_config *cfg, slfm_gpio **out)
{
    *out = NULL;
    if (slfm_gpio_check_config(cfg) < 0)
        return -1;
    gpiod_impl *d = calloc(1, sizeof *d);
    if (!d)
        return slfm_fail("gpio %s: out of memory", cfg->chip);
    snprintf(d->name, sizeof d->name, "%s", cfg->chip);
    d->trigger_offset = cfg->trigger_line;
    d->exposure_offset = cfg->exposure_line;
    d->chip = cfg->chip[0] == '/' ? gpiod_chip_open(cfg->chip) : gpiod_chip_open_by_name(cfg->chip);
    if (!d->chip) {
        slfm_fail_errno("gpio %s: open the chip", cfg->chip);
        free(d);
        return -1;
    }
    /* Polarity is applied by gpio.c for both directions, so lines are requested active-high. */
    const char *consumer = cfg->consumer[0] ? cfg->consumer : "slfmd";
    if (cfg->trigger_line >= 0) {
        d->trigger = get_line(d, cfg->trigger_line, "trigger");
        if (!d->trigger)
            goto fail;
        int idle = cfg->trigger_active_low ? 1 : 0;
        if (gpiod_line_request_output(d->trigger, consumer, idle) < 0) {
            slfm_fail_errno("gpio %s: request trigger line %d as output for %s", d->name, cfg->trigger_line, consumer);
            d->trigger = NULL;
            goto fail;
        }
    }
    if (cfg->exposure_line >= 0) {
        d->exposure = get_line(d, cfg->exposure_line, "exposure");
        if (!d->exposure)
            goto fail;
        if (gpiod_line_request_both_edges_events(d->exposure, consumer) < 0) {
            slfm_fail_errno("gpio %s: request exposure line %d for edge events for %s", d->name, cfg->exposure_line,
                            consumer);
            d->exposure = NULL;
            goto fail;
        }
    }
    *out = slfm_gpio_create(&gpiod_ops, d, cfg, d->name);
    return *out ? 0 : -1;
fail:
    gpiod_destroy(d);
    return -1;
}
