/* The rig's devices and the simulated rig's wiring (see rig.h). */
#include "daemon/rig.h"

#include "daemon/sim_source.h"
#include "drivers/camera_sim.h"
#include "drivers/test_pattern.h"
#include "recon/error.h"

#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

struct rig {
    slfm_camera *camera;
    slfm_galvo *galvo;
    slfm_gpio *gpio;
    bool sim_camera, sim_galvo, fake_gpio;
    scan_master master;

    /* Simulated wiring. */
    slfm_test_pattern_source pattern;
    sim_source *lightfield;     /* sim.source "lightfield", else NULL (the test pattern) */
    atomic_int exposure_entry;  /* galvo entry at the current exposure's start */
    atomic_int last_entry;      /* last entry the galvo reported (it keeps it when unplugged) */
};

/* The simulated camera's exposure-active output. */
static void sim_exposure_hook(void *ctx, bool active, uint64_t t_ns)
{
    rig *r = ctx;
    if (active) {
        /* Where the galvo is as the exposure starts: the truth the test pattern encodes. */
        int entry = atomic_load(&r->last_entry);
        slfm_galvo_position pos;
        if (r->galvo && slfm_galvo_get_position(r->galvo, &pos) == 0) {
            entry = (int)pos.index;
            atomic_store(&r->last_entry, entry);
        }
        atomic_store(&r->exposure_entry, entry);
    }
    if (r->gpio && r->fake_gpio)
        slfm_gpio_fake_inject_exposure(r->gpio, active, t_ns);
    if (r->master == SCAN_MASTER_CAMERA && r->galvo && r->sim_galvo)
        slfm_galvo_sim_trigger(r->galvo, active, t_ns);
}

/* The fake trigger output, external master: camera on the rising edge, galvo on both (it acts on
 * the falling one). */
static void sim_trigger_hook(void *ctx, bool active, uint64_t t_ns)
{
    rig *r = ctx;
    if (r->master != SCAN_MASTER_EXTERNAL)
        return;
    if (active && r->camera && r->sim_camera)
        slfm_camera_sim_line_trigger(r->camera, t_ns);
    if (r->galvo && r->sim_galvo)
        slfm_galvo_sim_trigger(r->galvo, active, t_ns);
}

static uint32_t sim_scan_index(void *ctx, const slfm_frame_request *req)
{
    (void)req;
    rig *r = ctx;
    int e = atomic_load(&r->exposure_entry);
    return e < 0 ? 0xFFFFu : (uint32_t)e;
}

/* The light-field source as the simulated camera's frame source: the frame of the galvo entry held when
 * the exposure started. */
static int lightfield_fill(void *ctx, const slfm_frame_request *req, void *dst, size_t dst_size)
{
    rig *r = ctx;
    return sim_source_fill(r->lightfield, atomic_load(&r->exposure_entry), req->x, req->y, req->width, req->height,
                           req->format, dst, dst_size);
}

static int open_camera(rig *r, const slfmd_config *c, void (*beat)(void *), void *beat_ctx)
{
    (void)beat; /* the light-field source prepares on its own thread */
    (void)beat_ctx;
    const char *a = c->camera.address;
    if (strcmp(a, "sim") == 0 || strncmp(a, "sim:", 4) == 0) {
        slfm_camera_sim_options o;
        slfm_camera_sim_options_default(&o);
        if (a[3] == ':')
            snprintf(o.name, sizeof o.name, "%s", a + 4);
        o.sensor_width = c->sim.sensor_width;
        o.sensor_height = c->sim.sensor_height;
        o.raw_id_bits = c->sim.raw_id_bits;
        o.first_raw_id = c->sim.first_raw_id;
        r->pattern.scan_index = sim_scan_index;
        r->pattern.scan_ctx = r;
        o.source = slfm_test_pattern_source_fill;
        o.source_ctx = &r->pattern;
        if (strcmp(c->sim.source, "lightfield") == 0) {
            if (sim_source_create(c, &r->lightfield) < 0)
                return slfm_error_prefix("camera %s", a);
            int h, w;
            sim_source_frame_size(r->lightfield, &h, &w);
            o.sensor_width = (uint32_t)w;
            o.sensor_height = (uint32_t)h;
            o.source = lightfield_fill;
            o.source_ctx = r;
        }
        o.exposure_hook = sim_exposure_hook;
        o.exposure_ctx = r;
        r->sim_camera = true;
        return slfm_camera_sim_open(&o, &r->camera);
    }
    return slfm_camera_open(a, &r->camera);
}

static int open_galvo(rig *r, const slfmd_config *c)
{
    const char *a = c->galvo.address;
    if (strcmp(a, "sim") == 0 || strncmp(a, "sim:", 4) == 0) {
        slfm_galvo_sim_options o;
        slfm_galvo_sim_options_default(&o);
        if (a[3] == ':')
            snprintf(o.name, sizeof o.name, "%s", a + 4);
        o.settle_us = c->sim.galvo_settle_us;
        r->sim_galvo = true;
        return slfm_galvo_open_sim(&o, &r->galvo);
    }
    return slfm_galvo_open(a, &r->galvo);
}

static int open_gpio(rig *r, const slfmd_config *c)
{
    if (strcmp(c->gpio.chip, "none") == 0)
        return 0;
    slfm_gpio_config g;
    slfm_gpio_config_default(&g);
    snprintf(g.chip, sizeof g.chip, "%s", c->gpio.chip);
    g.trigger_line = c->gpio.trigger_line;
    g.exposure_line = c->gpio.exposure_line;
    g.trigger_active_low = c->gpio.trigger_active_low;
    g.exposure_active_low = c->gpio.exposure_active_low;
    snprintf(g.consumer, sizeof g.consumer, "slfmd");
    if (strcmp(c->gpio.chip, "fake") == 0) {
        r->fake_gpio = true;
        if (slfm_gpio_open_fake(&g, &r->gpio) < 0)
            return -1;
        return slfm_gpio_fake_set_trigger_hook(r->gpio, sim_trigger_hook, r);
    }
    return slfm_gpio_open(&g, &r->gpio);
}

int rig_open(const slfmd_config *c, void (*beat)(void *ctx), void *beat_ctx, rig **out)
{
    *out = NULL;
    rig *r = calloc(1, sizeof *r);
    if (!r)
        return slfm_fail("rig: out of memory");
    atomic_init(&r->exposure_entry, -1);
    atomic_init(&r->last_entry, 0);
    r->master = c->sync.master;
    if (open_gpio(r, c) < 0 || open_galvo(r, c) < 0 || open_camera(r, c, beat, beat_ctx) < 0) {
        char msg[512];
        snprintf(msg, sizeof msg, "%s", slfm_error());
        rig_close(r);
        return slfm_fail("%s", msg);
    }
    if (r->sim_camera != r->sim_galvo || (r->gpio && r->sim_camera != r->fake_gpio))
        slfm_warn("rig: mixing simulated and real devices (camera %s, galvo %s, lines %s): the simulated ones "
                  "are not wired to the real ones",
                  r->sim_camera ? "simulated" : "real", r->sim_galvo ? "simulated" : "real",
                  !r->gpio ? "none" : r->fake_gpio ? "fake" : "real");
    *out = r;
    return 0;
}

void rig_close(rig *r)
{
    if (!r)
        return;
    slfm_camera_close(r->camera);
    slfm_galvo_close(r->galvo);
    slfm_gpio_close(r->gpio);
    sim_source_free(r->lightfield);
    free(r);
}

slfm_camera *rig_camera(rig *r) { return r->camera; }
slfm_galvo *rig_galvo(rig *r) { return r->galvo; }
slfm_gpio *rig_gpio(rig *r) { return r->gpio; }
bool rig_simulated(const rig *r) { return r->sim_camera && r->sim_galvo && (!r->gpio || r->fake_gpio); }
int rig_sim_last_exposure_entry(rig *r) { return atomic_load(&r->exposure_entry); }

int rig_wait_ready(rig *r, void (*beat)(void *ctx), bool (*cancelled)(void *ctx), void *ctx,
                   void (*progress)(void *ctx, const char *what))
{
    return r->lightfield ? sim_source_wait(r->lightfield, beat, cancelled, ctx, progress) : 0;
}

int rig_home_galvo(rig *r)
{
    slfm_galvo_position pos;
    if (slfm_galvo_set_mode(r->galvo, SLFM_GALVO_STEP_ON_COMMAND, SLFM_GALVO_EDGE_FALLING) < 0)
        return -1;
    /* The mirrors may still be settling from the last move (the device then replies BUSY): retry
     * for up to 200 ms. */
    int rc = -1;
    for (int attempt = 0; attempt < 100 && rc < 0; attempt++) {
        rc = slfm_galvo_step(r->galvo, 0, &pos);
        if (rc < 0) {
            slfm_galvo_state st = slfm_galvo_state_get(r->galvo);
            if (st == SLFM_GALVO_UNPLUGGED || st == SLFM_GALVO_FAULT || !strstr(slfm_error(), "BUSY"))
                return -1;
            struct timespec ts = {0, 2000000};
            nanosleep(&ts, NULL);
        }
    }
    if (rc < 0 || slfm_galvo_set_mode(r->galvo, SLFM_GALVO_STEP_ON_TRIGGER, SLFM_GALVO_EDGE_FALLING) < 0)
        return -1;
    if (pos.index != 0)
        return slfm_fail("galvo %s: homing left it at entry %u", slfm_galvo_name(r->galvo), pos.index);
    atomic_store(&r->last_entry, 0);
    return 0;
}

int rig_prepare(rig *r, const slfmd_config *c, slfm_camera_info *info)
{
    r->master = c->sync.master;
    slfm_camera_config cc;
    slfm_camera_config_default(&cc);
    cc.x = c->camera.x;
    cc.y = c->camera.y;
    cc.width = c->camera.width;
    cc.height = c->camera.height;
    cc.format = c->camera.format;
    cc.exposure_us = c->camera.exposure_us;
    if (c->sync.master == SCAN_MASTER_CAMERA) {
        cc.trigger = SLFM_TRIGGER_FREE_RUN;
        cc.frame_rate_hz = c->camera.frame_rate_hz;
    } else {
        cc.trigger = SLFM_TRIGGER_LINE;
        cc.frame_rate_hz = 0;
        snprintf(cc.trigger_line, sizeof cc.trigger_line, "%s", c->camera.trigger_line);
    }
    if (slfm_camera_configure(r->camera, &cc) < 0)
        return -1;
    slfm_camera_info_get(r->camera, info);
    if (c->galvo.entries > (int)SLFM_GALVO_MAX_TABLE)
        return slfm_fail("galvo: %d table entries exceed %d", c->galvo.entries, SLFM_GALVO_MAX_TABLE);
    if (slfm_galvo_load_table(r->galvo, c->galvo.table, (size_t)c->galvo.entries) < 0)
        return -1;
    if (r->gpio)
        slfm_gpio_set_trigger(r->gpio, false, NULL);
    return rig_home_galvo(r);
}

static json_t *camera_json(rig *r)
{
    slfm_camera_info i;
    slfm_camera_info_get(r->camera, &i);
    slfm_camera_counters k;
    slfm_camera_counters_get(r->camera, &k);
    json_t *by = json_object();
    for (int s = 0; s < SLFM_FRAME_STATUS_COUNT; s++)
        json_object_set_new(by, slfm_frame_status_name((slfm_frame_status)s), json_integer((json_int_t)k.by_status[s]));
    return json_pack("{s:s, s:s, s:s, s:s, s:s, s:s, s:s, s:[i,i], s:i, s:b,"
                     " s:{s:I, s:o, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I}}",
                     "state", slfm_camera_running(r->camera) ? "acquiring" : "ok", "backend", i.backend, "name",
                     slfm_camera_name(r->camera), "vendor", i.vendor, "model", i.model, "serial", i.serial,
                     "protocol", i.protocol, "sensor", (int)i.sensor_width, (int)i.sensor_height, "raw_id_bits",
                     (int)i.raw_id_bits, "simulated", r->sim_camera, "counters", "frames", (json_int_t)k.frames,
                     "by_status", by, "slots_queued", (json_int_t)k.slots_queued, "underruns",
                     (json_int_t)k.underruns, "ids_missing", (json_int_t)k.ids_missing, "ids_duplicated",
                     (json_int_t)k.ids_duplicated, "id_discontinuities", (json_int_t)k.id_discontinuities,
                     "wait_timeouts", (json_int_t)k.wait_timeouts, "starts", (json_int_t)k.starts, "stops",
                     (json_int_t)k.stops, "packets_received", (json_int_t)k.packets_received, "packets_missing",
                     (json_int_t)k.packets_missing, "packets_resent", (json_int_t)k.packets_resent,
                     "resend_requests", (json_int_t)k.resend_requests, "triggers_ignored",
                     (json_int_t)k.triggers_ignored, "faults_injected", (json_int_t)k.faults_injected, "ticks_late",
                     (json_int_t)k.ticks_late);
}

static json_t *galvo_json(rig *r)
{
    slfm_galvo_info i;
    slfm_galvo_info_get(r->galvo, &i);
    slfm_galvo_counters k;
    slfm_galvo_counters_get(r->galvo, &k);
    slfm_galvo_state st = slfm_galvo_state_get(r->galvo);
    return json_pack("{s:s, s:s, s:s, s:s, s:i, s:f, s:b, s:{s:I, s:I, s:I, s:I, s:I, s:I}}", "state",
                     slfm_galvo_state_name(st), "backend", r->sim_galvo ? "sim" : "usb", "name", i.device, "serial",
                     i.serial, "dac_bits", (int)i.dac_bits, "full_scale_volts", i.full_scale_volts, "simulated",
                     r->sim_galvo, "counters", "commands", (json_int_t)k.commands, "device_errors",
                     (json_int_t)k.device_errors, "transport_errors", (json_int_t)k.transport_errors, "timeouts",
                     (json_int_t)k.timeouts, "stale_replies", (json_int_t)k.stale_replies, "unplugs",
                     (json_int_t)k.unplugs);
}

static json_t *gpio_json(rig *r)
{
    if (!r->gpio)
        return json_pack("{s:s, s:s}", "state", "absent", "backend", "none");
    slfm_gpio_counters k;
    slfm_gpio_counters_get(r->gpio, &k);
    return json_pack("{s:s, s:s, s:s, s:{s:I, s:I, s:I, s:I, s:I, s:I}}", "state", "ok", "backend",
                     r->fake_gpio ? "fake" : "gpiod", "name", slfm_gpio_name(r->gpio), "counters", "trigger_writes",
                     (json_int_t)k.trigger_writes, "trigger_pulses", (json_int_t)k.trigger_pulses,
                     "exposure_events", (json_int_t)k.exposure_events, "exposure_active",
                     (json_int_t)k.exposure_active, "exposure_inactive", (json_int_t)k.exposure_inactive,
                     "events_dropped", (json_int_t)k.events_dropped);
}

json_t *rig_status_json(rig *r)
{
    json_t *o = json_pack("{s:o, s:o, s:o}", "camera", camera_json(r), "galvo", galvo_json(r), "gpio", gpio_json(r));
    if (r->sim_camera)
        json_object_set_new(json_object_get(o, "camera"), "frame_source",
                            r->lightfield ? sim_source_json(r->lightfield) : json_string("test pattern"));
    return o;
}
