/* The fake GPIO backend: edges injected by the caller travel through a non-blocking pipe, so the
 * event descriptor polls exactly like a kernel line-event fd; trigger writes call a hook. */
#include "drivers/gpio_backend.h"

#include "drivers/clock.h"
#include "recon/error.h"

#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* The kernel's v1 line-event FIFO holds 16 events; the fake drops beyond that, but counts. */
#define FAKE_EVENT_FIFO 16

typedef struct {
    char name[96];
    int pipe_rd, pipe_wr;
    pthread_mutex_t lock;
    bool trigger_physical;       /* last physical level written */
    bool exposure_physical;      /* current physical level of the exposure input */
    unsigned pending;            /* events in the pipe */
    uint64_t dropped;
    slfm_gpio_trigger_hook hook;
    void *hook_ctx;
    bool trigger_active_low, exposure_active_low;
} fake_impl;

static int fake_write_trigger(void *impl, bool level, uint64_t *t_ns)
{
    fake_impl *f = impl;
    *t_ns = slfm_monotonic_ns(); /* the edge happens now; the hook sees the same time */
    pthread_mutex_lock(&f->lock);
    f->trigger_physical = level;
    slfm_gpio_trigger_hook hook = f->hook;
    void *ctx = f->hook_ctx;
    bool active_low = f->trigger_active_low;
    pthread_mutex_unlock(&f->lock);
    if (hook)
        hook(ctx, level != active_low, *t_ns);
    return 0;
}

static int fake_event_fd(void *impl)
{
    return ((fake_impl *)impl)->pipe_rd;
}

static int fake_read_pending(void *impl, slfm_gpio_raw_event *ev, size_t max)
{
    fake_impl *f = impl;
    ssize_t r = read(f->pipe_rd, ev, max * sizeof *ev);
    if (r < 0) {
        if (errno == EAGAIN)
            return 0;
        return slfm_fail_errno("gpio %s: read events", f->name);
    }
    int n = (int)((size_t)r / sizeof *ev); /* writes of one event are atomic: no partial records */
    pthread_mutex_lock(&f->lock);
    f->pending -= (unsigned)n;
    pthread_mutex_unlock(&f->lock);
    return n;
}

static void fake_destroy(void *impl)
{
    fake_impl *f = impl;
    close(f->pipe_rd);
    close(f->pipe_wr);
    pthread_mutex_destroy(&f->lock);
    free(f);
}

static const slfm_gpio_ops fake_ops = {
    .name = "fake",
    .write_trigger = fake_write_trigger,
    .event_fd = fake_event_fd,
    .read_pending = fake_read_pending,
    .destroy = fake_destroy,
};

int slfm_gpio_open_fake(const slfm_gpio_config *cfg, slfm_gpio **out)
{
    *out = NULL;
    if (slfm_gpio_check_config(cfg) < 0)
        return -1;
    fake_impl *f = calloc(1, sizeof *f);
    if (!f)
        return slfm_fail("gpio fake:%s: out of memory", cfg->chip);
    snprintf(f->name, sizeof f->name, "fake:%s", cfg->chip);
    int p[2];
    if (pipe2(p, O_CLOEXEC | O_NONBLOCK) < 0) {
        slfm_fail_errno("gpio %s: pipe", f->name);
        free(f);
        return -1;
    }
    f->pipe_rd = p[0];
    f->pipe_wr = p[1];
    pthread_mutex_init(&f->lock, NULL);
    f->trigger_active_low = cfg->trigger_active_low;
    f->exposure_active_low = cfg->exposure_active_low;
    f->trigger_physical = cfg->trigger_active_low; /* idle = inactive */
    f->exposure_physical = cfg->exposure_active_low;
    *out = slfm_gpio_create(&fake_ops, f, cfg, f->name);
    return *out ? 0 : -1;
}

bool slfm_gpio_is_fake(const slfm_gpio *g)
{
    return g && g->ops == &fake_ops;
}

static fake_impl *fake_of(slfm_gpio *g, const char *what)
{
    if (!slfm_gpio_is_fake(g)) {
        slfm_fail("gpio %s: %s: not a fake", g ? g->name : "(null)", what);
        return NULL;
    }
    return g->impl;
}

int slfm_gpio_fake_set_trigger_hook(slfm_gpio *g, slfm_gpio_trigger_hook fn, void *ctx)
{
    fake_impl *f = fake_of(g, "set trigger hook");
    if (!f)
        return -1;
    pthread_mutex_lock(&f->lock);
    f->hook = fn;
    f->hook_ctx = ctx;
    pthread_mutex_unlock(&f->lock);
    return 0;
}

int slfm_gpio_fake_inject_exposure(slfm_gpio *g, bool active, uint64_t monotonic_ns)
{
    fake_impl *f = fake_of(g, "inject exposure edge");
    if (!f)
        return -1;
    if (g->cfg.exposure_line < 0)
        return slfm_fail("gpio %s: no exposure line configured", f->name);
    bool physical = active != f->exposure_active_low;
    pthread_mutex_lock(&f->lock);
    if (physical == f->exposure_physical) { /* no edge */
        pthread_mutex_unlock(&f->lock);
        return 0;
    }
    f->exposure_physical = physical;
    if (f->pending >= FAKE_EVENT_FIFO) {
        f->dropped++;
        pthread_mutex_unlock(&f->lock);
        pthread_mutex_lock(&g->lock);
        g->counters.events_dropped++;
        pthread_mutex_unlock(&g->lock);
        return 0;
    }
    slfm_gpio_raw_event ev;
    memset(&ev, 0, sizeof ev); /* the padding goes through the pipe too */
    ev.timestamp_ns = monotonic_ns ? monotonic_ns : slfm_monotonic_ns();
    ev.rising = physical;
    ssize_t w = write(f->pipe_wr, &ev, sizeof ev);
    if (w == (ssize_t)sizeof ev)
        f->pending++;
    pthread_mutex_unlock(&f->lock);
    if (w != (ssize_t)sizeof ev)
        return slfm_fail_errno("gpio %s: queue an exposure event", f->name);
    return 0;
}

void slfm_gpio_fake_exposure_hook(void *ctx, bool active, uint64_t monotonic_ns)
{
    slfm_gpio_fake_inject_exposure(ctx, active, monotonic_ns);
}

bool slfm_gpio_fake_trigger_level(slfm_gpio *g)
{
    fake_impl *f = fake_of(g, "trigger level");
    if (!f)
        return false;
    pthread_mutex_lock(&f->lock);
    bool level = f->trigger_physical != f->trigger_active_low;
    pthread_mutex_unlock(&f->lock);
    return level;
}
