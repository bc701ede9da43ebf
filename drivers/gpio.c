/* The generic GPIO layer: polarity, pulses, event waiting, sequence numbers and counters. */
#include "drivers/gpio_backend.h"

#include "drivers/clock.h"
#include "recon/error.h"

#include <errno.h>
#include <poll.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void slfm_gpio_config_default(slfm_gpio_config *cfg)
{
    memset(cfg, 0, sizeof *cfg);
    snprintf(cfg->chip, sizeof cfg->chip, "gpiochip0");
    cfg->trigger_line = 0;
    cfg->exposure_line = 1;
    snprintf(cfg->consumer, sizeof cfg->consumer, "slfmd");
}

int slfm_gpio_check_config(const slfm_gpio_config *cfg)
{
    if (!memchr(cfg->chip, 0, sizeof cfg->chip) || !cfg->chip[0])
        return slfm_fail("gpio: chip name is empty or not terminated");
    if (!memchr(cfg->consumer, 0, sizeof cfg->consumer))
        return slfm_fail("gpio %s: consumer label is not terminated", cfg->chip);
    if (cfg->trigger_line < -1 || cfg->exposure_line < -1)
        return slfm_fail("gpio %s: line offsets must be >= 0 (or -1 for none)", cfg->chip);
    if (cfg->trigger_line < 0 && cfg->exposure_line < 0)
        return slfm_fail("gpio %s: neither a trigger nor an exposure line is configured", cfg->chip);
    if (cfg->trigger_line >= 0 && cfg->trigger_line == cfg->exposure_line)
        return slfm_fail("gpio %s: trigger and exposure are both line %d", cfg->chip, cfg->trigger_line);
    return 0;
}

slfm_gpio *slfm_gpio_create(const slfm_gpio_ops *ops, void *impl, const slfm_gpio_config *cfg, const char *name)
{
    slfm_gpio *g = calloc(1, sizeof *g);
    if (!g) {
        ops->destroy(impl);
        slfm_fail("gpio %s: out of memory", name);
        return NULL;
    }
    g->ops = ops;
    g->impl = impl;
    g->cfg = *cfg;
    snprintf(g->name, sizeof g->name, "%s", name);
    pthread_mutex_init(&g->write_lock, NULL);
    pthread_mutex_init(&g->read_lock, NULL);
    pthread_mutex_init(&g->lock, NULL);
    return g;
}

const char *slfm_gpio_name(const slfm_gpio *g)
{
    return g->name;
}

/* write_lock held. */
static int write_level(slfm_gpio *g, bool active, uint64_t *t_ns)
{
    uint64_t t = 0;
    if (g->ops->write_trigger(g->impl, active != g->cfg.trigger_active_low, &t) < 0)
        return -1;
    if (t_ns)
        *t_ns = t;
    pthread_mutex_lock(&g->lock);
    g->counters.trigger_writes++;
    g->trigger_level = active;
    pthread_mutex_unlock(&g->lock);
    return 0;
}

int slfm_gpio_set_trigger(slfm_gpio *g, bool active, uint64_t *t_ns)
{
    if (g->cfg.trigger_line < 0)
        return slfm_fail("gpio %s: no trigger line configured", g->name);
    pthread_mutex_lock(&g->write_lock);
    int rc = write_level(g, active, t_ns);
    pthread_mutex_unlock(&g->write_lock);
    return rc;
}

int slfm_gpio_pulse_trigger(slfm_gpio *g, uint32_t width_us, uint64_t *t_rise_ns)
{
    if (g->cfg.trigger_line < 0)
        return slfm_fail("gpio %s: no trigger line configured", g->name);
    if (width_us == 0)
        return slfm_fail("gpio %s: trigger pulse width must be > 0 us", g->name);
    pthread_mutex_lock(&g->write_lock);
    uint64_t t0;
    int rc = write_level(g, true, &t0);
    if (rc == 0) {
        slfm_sleep_until_ns(t0 + (uint64_t)width_us * 1000u);
        rc = write_level(g, false, NULL);
    }
    pthread_mutex_unlock(&g->write_lock);
    if (rc == 0) {
        pthread_mutex_lock(&g->lock);
        g->counters.trigger_pulses++;
        pthread_mutex_unlock(&g->lock);
        if (t_rise_ns)
            *t_rise_ns = t0;
    }
    return rc;
}

int slfm_gpio_event_fd(slfm_gpio *g)
{
    return g->cfg.exposure_line < 0 ? -1 : g->ops->event_fd(g->impl);
}

int slfm_gpio_read_events(slfm_gpio *g, slfm_gpio_event *ev, size_t max, int timeout_ms)
{
    if (g->cfg.exposure_line < 0)
        return slfm_fail("gpio %s: no exposure line configured", g->name);
    if (max == 0)
        return 0;
    if (max > 64)
        max = 64;
    pthread_mutex_lock(&g->read_lock);
    struct pollfd p = {.fd = g->ops->event_fd(g->impl), .events = POLLIN};
    uint64_t deadline = slfm_monotonic_ns() + (uint64_t)(timeout_ms > 0 ? timeout_ms : 0) * 1000000u;
    int r;
    for (;;) {
        uint64_t now = slfm_monotonic_ns();
        int left = now < deadline ? (int)((deadline - now + 999999) / 1000000) : 0;
        r = poll(&p, 1, left);
        if (r >= 0 || errno != EINTR)
            break;
    }
    if (r < 0) {
        pthread_mutex_unlock(&g->read_lock);
        return slfm_fail_errno("gpio %s: line %d: wait for events", g->name, g->cfg.exposure_line);
    }
    if (r == 0) {
        pthread_mutex_unlock(&g->read_lock);
        return 0;
    }
    slfm_gpio_raw_event raw[64];
    int n = g->ops->read_pending(g->impl, raw, max);
    if (n > 0) {
        pthread_mutex_lock(&g->lock);
        for (int i = 0; i < n; i++) {
            ev[i].timestamp_ns = raw[i].timestamp_ns;
            ev[i].active = raw[i].rising != g->cfg.exposure_active_low;
            ev[i].seq = ++g->seq;
            g->counters.exposure_events++;
            if (ev[i].active)
                g->counters.exposure_active++;
            else
                g->counters.exposure_inactive++;
        }
        pthread_mutex_unlock(&g->lock);
    }
    pthread_mutex_unlock(&g->read_lock);
    return n;
}

void slfm_gpio_counters_get(slfm_gpio *g, slfm_gpio_counters *out)
{
    pthread_mutex_lock(&g->lock);
    *out = g->counters;
    pthread_mutex_unlock(&g->lock);
}

void slfm_gpio_close(slfm_gpio *g)
{
    if (!g)
        return;
    g->ops->destroy(g->impl);
    pthread_mutex_destroy(&g->write_lock);
    pthread_mutex_destroy(&g->read_lock);
    pthread_mutex_destroy(&g->lock);
    free(g);
}
