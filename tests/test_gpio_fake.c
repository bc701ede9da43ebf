/* The fake GPIO backend: trigger writes reach the hook, injected exposure edges come back through a
 * pollable descriptor with their exact timestamps, polarity, sequence numbers, the 16-event FIFO
 * limit; and the closed loop the simulated rig uses: trigger pulse -> simulated camera (line
 * trigger) -> exposure-active edges -> GPIO events, all on one timeline. */
#include "drivers/camera_sim.h"
#include "drivers/gpio.h"
#include "drivers/test_pattern.h"
#include "recon/error.h"
#include "tests/check.h"

#include <poll.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    pthread_mutex_t lock;
    int n;
    bool level[32];
    uint64_t t[32];
} trigger_log;

static void log_trigger(void *ctx, bool active, uint64_t t)
{
    trigger_log *l = ctx;
    pthread_mutex_lock(&l->lock);
    if (l->n < 32) {
        l->level[l->n] = active;
        l->t[l->n] = t;
        l->n++;
    }
    pthread_mutex_unlock(&l->lock);
}

static int readable(int fd)
{
    struct pollfd p = {.fd = fd, .events = POLLIN};
    return poll(&p, 1, 0) == 1 && (p.revents & POLLIN);
}

static void test_basics(bool active_low)
{
    slfm_gpio_config cfg;
    slfm_gpio_config_default(&cfg);
    snprintf(cfg.chip, sizeof cfg.chip, "rig");
    cfg.trigger_line = 3;
    cfg.exposure_line = 5;
    cfg.trigger_active_low = cfg.exposure_active_low = active_low;
    slfm_gpio *g = NULL;
    CHECK(slfm_gpio_open_fake(&cfg, &g) == 0);
    CHECK(slfm_gpio_is_fake(g));
    CHECK(strcmp(slfm_gpio_name(g), "fake:rig") == 0);
    trigger_log log = {.lock = PTHREAD_MUTEX_INITIALIZER};
    CHECK(slfm_gpio_fake_set_trigger_hook(g, log_trigger, &log) == 0);

    /* A pulse: active for at least its width, then inactive, both seen by the hook. */
    uint64_t t_rise = 0;
    CHECK(slfm_gpio_pulse_trigger(g, 2000, &t_rise) == 0);
    CHECK(!slfm_gpio_fake_trigger_level(g));
    CHECK_INT(log.n, 2);
    CHECK(log.level[0] && !log.level[1]);
    CHECK_INT(log.t[0], t_rise);
    CHECK(log.t[1] >= t_rise + 2000000);
    CHECK(slfm_gpio_set_trigger(g, true, NULL) == 0);
    CHECK(slfm_gpio_fake_trigger_level(g));
    CHECK(slfm_gpio_set_trigger(g, false, NULL) == 0);

    /* Exposure edges with chosen timestamps: nothing pending -> not readable. */
    int fd = slfm_gpio_event_fd(g);
    CHECK(fd >= 0);
    CHECK(!readable(fd));
    slfm_gpio_event ev[32];
    CHECK_INT(slfm_gpio_read_events(g, ev, 32, 0), 0);
    CHECK(slfm_gpio_fake_inject_exposure(g, true, 1000) == 0);
    CHECK(slfm_gpio_fake_inject_exposure(g, true, 1500) == 0); /* same level: no edge */
    CHECK(slfm_gpio_fake_inject_exposure(g, false, 2000) == 0);
    CHECK(slfm_gpio_fake_inject_exposure(g, true, 3000) == 0);
    CHECK(readable(fd));
    int n = slfm_gpio_read_events(g, ev, 2, 100);
    CHECK_INT(n, 2);
    CHECK(n == 2 && ev[0].active && ev[0].timestamp_ns == 1000 && ev[0].seq == 1);
    CHECK(n == 2 && !ev[1].active && ev[1].timestamp_ns == 2000 && ev[1].seq == 2);
    CHECK(readable(fd));
    n = slfm_gpio_read_events(g, ev, 32, 100);
    CHECK(n == 1 && ev[0].active && ev[0].timestamp_ns == 3000 && ev[0].seq == 3);
    CHECK(!readable(fd));
    CHECK_INT(slfm_gpio_read_events(g, ev, 32, 50), 0); /* times out */

    /* The FIFO holds 16 events; more are dropped and counted. */
    for (int i = 0; i < 20; i++)
        CHECK(slfm_gpio_fake_inject_exposure(g, i % 2 == 1, 10000 + (uint64_t)i) == 0);
    n = slfm_gpio_read_events(g, ev, 32, 100);
    CHECK_INT(n, 16);
    for (int i = 0; i < n; i++) {
        CHECK_INT(ev[i].timestamp_ns, 10000 + (uint64_t)i);
        CHECK_INT(ev[i].active, i % 2 == 1);
    }
    slfm_gpio_counters k;
    slfm_gpio_counters_get(g, &k);
    CHECK_INT(k.events_dropped, 4);
    CHECK_INT(k.exposure_events, 3 + 16);
    CHECK_INT(k.trigger_pulses, 1);
    CHECK_INT(k.trigger_writes, 4);
    CHECK_INT(k.exposure_active + k.exposure_inactive, k.exposure_events);
    slfm_gpio_close(g);
}

static void test_errors(void)
{
    slfm_gpio_config cfg;
    slfm_gpio_config_default(&cfg);
    cfg.trigger_line = -1;
    cfg.exposure_line = 2;
    slfm_gpio *g = NULL;
    CHECK(slfm_gpio_open_fake(&cfg, &g) == 0);
    CHECK(slfm_gpio_set_trigger(g, true, NULL) < 0);
    CHECK(strstr(slfm_error(), "no trigger line") != NULL);
    CHECK(slfm_gpio_pulse_trigger(g, 10, NULL) < 0);
    slfm_gpio_close(g);
    cfg.trigger_line = 2;
    CHECK(slfm_gpio_open_fake(&cfg, &g) < 0);
    CHECK(strstr(slfm_error(), "both line 2") != NULL);
    cfg.trigger_line = cfg.exposure_line = -1;
    CHECK(slfm_gpio_open_fake(&cfg, &g) < 0);
    cfg.trigger_line = 0;
    CHECK(slfm_gpio_open_fake(&cfg, &g) == 0);
    CHECK_INT(slfm_gpio_event_fd(g), -1);
    slfm_gpio_event ev;
    CHECK(slfm_gpio_read_events(g, &ev, 1, 0) < 0);
    CHECK(slfm_gpio_pulse_trigger(g, 0, NULL) < 0);
    slfm_gpio_close(g);
    slfm_gpio_close(NULL);
}

/* The simulated rig's wiring: GPIO trigger output -> camera line trigger; camera exposure output ->
 * GPIO exposure input. */
static void trigger_to_camera(void *ctx, bool active, uint64_t t)
{
    if (active)
        slfm_camera_sim_line_trigger(ctx, t);
}

static void test_closed_loop(void)
{
    slfm_gpio_config cfg;
    slfm_gpio_config_default(&cfg);
    slfm_gpio *g = NULL;
    CHECK(slfm_gpio_open_fake(&cfg, &g) == 0);
    slfm_camera_sim_options o;
    slfm_camera_sim_options_default(&o);
    o.sensor_width = 64;
    o.sensor_height = 8;
    o.exposure_hook = slfm_gpio_fake_exposure_hook;
    o.exposure_ctx = g;
    slfm_camera *cam = NULL;
    CHECK(slfm_camera_sim_open(&o, &cam) == 0);
    CHECK(slfm_gpio_fake_set_trigger_hook(g, trigger_to_camera, cam) == 0);
    slfm_camera_config c;
    slfm_camera_config_default(&c);
    c.format = SLFM_PIXEL_MONO8;
    c.trigger = SLFM_TRIGGER_LINE;
    c.exposure_us = 3000;
    c.frame_rate_hz = 0;
    CHECK(slfm_camera_configure(cam, &c) == 0);
    uint8_t *slots[3];
    for (int i = 0; i < 3; i++) {
        slots[i] = malloc(64 * 8);
        CHECK(slfm_camera_queue_slot(cam, slots[i], 64 * 8, NULL) == 0);
    }
    CHECK(slfm_camera_start(cam) == 0);
    for (int k = 0; k < 3; k++) {
        uint64_t t_rise;
        CHECK(slfm_gpio_pulse_trigger(g, 100, &t_rise) == 0);
        slfm_frame f;
        CHECK_INT(slfm_camera_next_frame(cam, &f, 1000), 1);
        CHECK(slfm_test_pattern_check(f.data, f.size, f.width, f.height, f.format, NULL) == 0);
        slfm_gpio_event ev[4];
        int n = slfm_gpio_read_events(g, ev, 4, 500);
        CHECK_INT(n, 2);
        if (n == 2) {
            uint64_t exposure_start = f.camera_timestamp_ns - (uint64_t)o.camera_clock_offset_ns;
            CHECK(ev[0].active && !ev[1].active);
            CHECK_INT(ev[0].timestamp_ns, exposure_start);
            CHECK_INT(ev[1].timestamp_ns - ev[0].timestamp_ns, 3000000);
            CHECK(ev[0].timestamp_ns >= t_rise); /* the exposure follows the trigger */
            CHECK_INT(ev[0].seq, 2 * k + 1);
        }
    }
    CHECK(slfm_camera_stop(cam) == 0);
    slfm_frame f;
    while (slfm_camera_next_frame(cam, &f, 100) == 1) {
    }
    slfm_camera_close(cam);
    slfm_gpio_close(g);
    for (int i = 0; i < 3; i++)
        free(slots[i]);
}

int main(void)
{
    test_basics(false);
    test_basics(true);
    test_errors();
    test_closed_loop();
    return check_exit();
}
