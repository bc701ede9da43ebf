/* slfmd's core (see core.h): state machine, control thread, and the api.h operations. */
#include "daemon/core.h"

#include "daemon/acquisition.h"
#include "daemon/counters.h"
#include "daemon/event_bus.h"
#include "daemon/galvo_monitor.h"
#include "daemon/histogram.h"
#include "daemon/log.h"
#include "daemon/model_files.h"
#include "daemon/psf_shared.h"
#include "daemon/recorder.h"
#include "daemon/ring.h"
#include "daemon/volume_store.h"
#include "drivers/clock.h"
#include "recon/error.h"
#include "recon/fileio.h"

#include <errno.h>
#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <unistd.h>

typedef enum { ST_IDLE, ST_STARTING, ST_ACQUIRING, ST_STOPPING, ST_ERROR } core_state;
static const char *const state_names[] = {"idle", "starting", "acquiring", "stopping", "error"};

typedef enum { CMD_START, CMD_STOP, CMD_SHUTDOWN } cmd_kind;

typedef struct {
    cmd_kind kind;
    slfmd_acquisition_request req;
    bool error;
    char reason[512];
} command;

#define CMD_QUEUE 16

struct slfmd_core {
    slfmd_api api;
    slfmd_core_options opt;
    char config_path[SLFMD_PATH_MAX];
    char version[64];
    uint64_t started_ns;

    slfmd_heartbeats *hb;
    slfmd_counters counters;
    slfmd_event_bus *bus;
    slfmd_volume_store *store;
    atomic_uint_fast64_t next_volume_id;

    /* Owned by the control thread (created before it starts, freed after it ends). */
    rig *rig;
    slfmd_config rig_cfg;        /* the configuration the rig was opened with */
    ring *ring;
    galvo_monitor *monitor;
    recorder *rec;
    pipeline *pl;
    slfm_camera_info camera;
    bool pipeline_configured;
    slfmd_config pipeline_cfg;
    int pipeline_h, pipeline_w;

    pthread_t control;
    bool control_started;
    slfmd_heartbeat *control_hb;
    int state_efd;

    pthread_mutex_t lock;        /* everything below */
    pthread_cond_t cmd_cond;
    command cmds[CMD_QUEUE];
    int ncmds;
    bool quit;
    bool shutdown_requested, control_done;
    core_state state;
    char reason[512];
    slfmd_config cfg;            /* the running configuration */
    acquisition *acq;            /* while one runs */
    slfmd_acquisition_request req;
    uint64_t acquisitions;
    bool stop_pending;
    bool fatal;                  /* the running acquisition failed: it ends in error */
    char fatal_msg[512];
    json_t *devices_snapshot;    /* refreshed by the control thread */
    json_t *last_acquisition;    /* summary of the previous one */
};

/* ---- state and events ---- */

static void publish_error(slfmd_core *c, const char *code, const char *source, const char *msg)
{
    counter_add(&c->counters.errors, 1);
    json_t *ev = json_pack("{s:s, s:s, s:s}", "code", code, "message", msg, "source", source);
    slfmd_event_bus_publish(c->bus, SLFMD_EVENT_ERROR, ev);
    json_decref(ev);
}

/* Lock held. */
static void set_state(slfmd_core *c, core_state to, const char *reason)
{
    core_state from = c->state;
    snprintf(c->reason, sizeof c->reason, "%s", reason ? reason : "");
    if (from == to)
        return;
    c->state = to;
    slfmd_log(to == ST_ERROR ? SLFMD_LOG_ERR : SLFMD_LOG_INFO, "state %s -> %s: %s", state_names[from], state_names[to],
              c->reason);
    json_t *ev = json_pack("{s:s, s:s, s:s}", "from", state_names[from], "to", state_names[to], "reason", c->reason);
    slfmd_event_bus_publish(c->bus, SLFMD_EVENT_STATE_CHANGE, ev);
    json_decref(ev);
    uint64_t one = 1;
    ssize_t w = write(c->state_efd, &one, sizeof one);
    (void)w;
}

/* Lock held. */
static void post(slfmd_core *c, const command *cmd)
{
    if (c->ncmds == CMD_QUEUE) {
        log_err("control: command queue full; dropping a command");
        return;
    }
    c->cmds[c->ncmds++] = *cmd;
    pthread_cond_broadcast(&c->cmd_cond);
}

static void post_stop(slfmd_core *c, bool error, const char *fmt, ...) SLFM_PRINTF(3, 4);
static void post_stop(slfmd_core *c, bool error, const char *fmt, ...)
{
    command cmd = {.kind = CMD_STOP, .error = error};
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(cmd.reason, sizeof cmd.reason, fmt, ap);
    va_end(ap);
    pthread_mutex_lock(&c->lock);
    if (error && !c->fatal) {
        c->fatal = true;
        snprintf(c->fatal_msg, sizeof c->fatal_msg, "%s", cmd.reason);
    }
    if (!c->stop_pending && c->acq) {
        c->stop_pending = true;
        post(c, &cmd);
    }
    pthread_mutex_unlock(&c->lock);
}

/* ---- callbacks from the core's threads ---- */

static void on_acq_event(void *ctx, acq_event ev, const char *msg)
{
    slfmd_core *c = ctx;
    switch (ev) {
    case ACQ_EVENT_CAMERA_TIMEOUT:
        publish_error(c, "camera_timeout", "camera", msg);
        pthread_mutex_lock(&c->lock);
        if (c->state == ST_ACQUIRING)
            set_state(c, ST_ERROR, msg);
        pthread_mutex_unlock(&c->lock);
        break;
    case ACQ_EVENT_CAMERA_RECOVERED:
        log_info("%s", msg);
        pthread_mutex_lock(&c->lock);
        if (c->state == ST_ERROR && c->acq && !c->fatal)
            set_state(c, ST_ACQUIRING, msg);
        pthread_mutex_unlock(&c->lock);
        break;
    case ACQ_EVENT_RESYNC:
        publish_error(c, "scan_resync", "sync", msg);
        break;
    case ACQ_EVENT_ERROR:
        publish_error(c, "acquisition_failed", "acquisition", msg);
        post_stop(c, true, "%s", msg);
        break;
    case ACQ_EVENT_LIMIT:
        post_stop(c, false, "%s", msg);
        break;
    case ACQ_EVENT_FINISHED:
        log_info("%s", msg);
        post_stop(c, false, "acquisition ended");
        break;
    }
}

static void on_cycle(void *ctx, const cycle_desc *cd)
{
    slfmd_core *c = ctx;
    pipeline_offer_cycle(c->pl, cd);
}

static void on_frame(void *ctx, uint64_t seq)
{
    slfmd_core *c = ctx;
    pipeline_offer_frame(c->pl, seq);
    recorder_notify(c->rec);
}

static void on_recorder_error(void *ctx, const char *msg)
{
    slfmd_core *c = ctx;
    publish_error(c, "recorder_failed", "recorder", msg);
    post_stop(c, true, "recorder: %s", msg);
}

static void on_galvo_problem(void *ctx, galvo_problem p, const char *msg)
{
    slfmd_core *c = ctx;
    if (p == GALVO_PROBLEM_MISSED_TRIGGER) {
        pthread_mutex_lock(&c->lock);
        if (c->acq)
            acquisition_request_resync(c->acq, msg);
        pthread_mutex_unlock(&c->lock);
        return;
    }
    const char *code = p == GALVO_PROBLEM_UNPLUGGED ? "galvo_unplugged" : p == GALVO_PROBLEM_FAULT ? "galvo_fault"
                                                                                                 : "galvo_no_reply";
    publish_error(c, code, "galvo", msg);
    post_stop(c, true, "galvo: %s", msg);
}

/* ---- the control thread ---- */

static void beat_control(void *ctx)
{
    slfmd_core *c = ctx;
    slfmd_heartbeat_beat(c->control_hb);
}

static void refresh_devices(slfmd_core *c)
{
    json_t *d = c->rig ? rig_status_json(c->rig)
                       : json_pack("{s:{s:s}, s:{s:s}, s:{s:s}}", "camera", "state", "closed", "galvo", "state", "closed",
                                   "gpio", "state", "closed");
    json_object_set_new(json_object_get(d, "galvo"), "monitor", galvo_monitor_json(c->monitor));
    pthread_mutex_lock(&c->lock);
    json_t *old = c->devices_snapshot;
    c->devices_snapshot = d;
    pthread_mutex_unlock(&c->lock);
    json_decref(old);
}

/* (Re)opens the rig. The old devices are closed first (a USB device cannot be claimed twice); on
 * failure there is no rig until the next attempt. */
static int open_devices(slfmd_core *c, const slfmd_config *cfg)
{
    if (c->monitor)
        galvo_monitor_set_galvo(c->monitor, NULL, cfg->galvo.poll_ms);
    rig_close(c->rig);
    c->rig = NULL;
    memset(&c->rig_cfg, 0, sizeof c->rig_cfg);
    rig *r;
    if (rig_open(cfg, beat_control, c, &r) < 0)
        return -1;
    if (!c->monitor) {
        if (galvo_monitor_create(rig_galvo(r), cfg->galvo.poll_ms, c->hb, on_galvo_problem, c, &c->monitor) < 0) {
            rig_close(r);
            return -1;
        }
    } else {
        galvo_monitor_set_galvo(c->monitor, rig_galvo(r), cfg->galvo.poll_ms);
    }
    c->rig = r;
    c->rig_cfg = *cfg;
    return 0;
}

/* The camera's frames for this configuration, and a ring whose slots hold them. */
static int prepare_devices(slfmd_core *c, const slfmd_config *cfg)
{
    bool reopen = !c->rig || strcmp(cfg->camera.address, c->rig_cfg.camera.address) != 0 ||
                  strcmp(cfg->galvo.address, c->rig_cfg.galvo.address) != 0 ||
                  memcmp(&cfg->gpio, &c->rig_cfg.gpio, sizeof cfg->gpio) != 0 ||
                  memcmp(&cfg->sim, &c->rig_cfg.sim, sizeof cfg->sim) != 0 ||
                  cfg->galvo.poll_ms != c->rig_cfg.galvo.poll_ms;
    if (reopen) {
        log_info("devices: reopening for the new configuration");
        if (open_devices(c, cfg) < 0)
            return -1;
    }
    if (rig_prepare(c->rig, cfg, &c->camera) < 0)
        return -1;
    size_t slot = c->camera.payload_bytes;
    if (!c->ring || ring_slot_bytes(c->ring) < slot || ring_slot_bytes(c->ring) > 2 * slot + 65536 ||
        ring_capacity_bytes(c->ring) > cfg->ring.bytes || ring_capacity_bytes(c->ring) + ring_slot_bytes(c->ring) <= cfg->ring.bytes) {
        ring *r;
        if (ring_create(cfg->ring.bytes, slot, &r) < 0)
            return slfm_error_prefix("ring.bytes %llu with %ux%u %s frames", (unsigned long long)cfg->ring.bytes,
                                     c->camera.applied.width, c->camera.applied.height,
                                     slfm_pixel_format_name(c->camera.applied.format));
        size_t need = cfg->camera.queue_slots + 2 * (size_t)(cfg->optics.scan * cfg->optics.scan) + 2;
        if (ring_slots(r) < need) {
            size_t have = ring_slots(r);
            ring_free(r);
            return slfm_fail("ring.bytes %llu holds %zu frames of %zu bytes; the camera's %u slots, two scan cycles "
                             "and the live pipeline need %zu",
                             (unsigned long long)cfg->ring.bytes, have, slot, cfg->camera.queue_slots, need);
        }
        if (c->pl)
            pipeline_set_ring(c->pl, r);
        if (c->rec)
            recorder_set_ring(c->rec, r);
        ring_free(c->ring);
        c->ring = r;
        log_info("ring: %zu slots of %zu bytes (%.0f MiB)", ring_slots(r), ring_slot_bytes(r),
                 (double)ring_capacity_bytes(r) / 1048576.0);
    }
    return 0;
}

/* What the stages are prepared from: a change re-prepares them (a PSF may be loaded again). */
static bool pipeline_config_differs(const slfmd_config *a, const slfmd_config *b)
{
    return !slfm_optics_equal(&a->optics, &b->optics) || memcmp(&a->pipeline, &b->pipeline, sizeof a->pipeline) != 0 ||
           memcmp(a->sync.order, b->sync.order, sizeof a->sync.order) != 0 || strcmp(a->state_dir, b->state_dir) != 0 ||
           a->acquisition.default_mode != b->acquisition.default_mode ||
           a->acquisition.rl_iterations != b->acquisition.rl_iterations || a->watchdog.stall_ms != b->watchdog.stall_ms;
}

/* Control thread: pipeline settings from PUT /config or SIGHUP take effect at once, also during an
 * acquisition (whose mode stays); settings that change the devices (optics, sim, ...) wait for the next
 * start, which prepares the devices first. */
static void reconfigure_pipeline(slfmd_core *c)
{
    pthread_mutex_lock(&c->lock);
    slfmd_config cfg = c->cfg;
    bool running = c->acq != NULL;
    slfmd_acquisition_request req = c->req;
    pthread_mutex_unlock(&c->lock);
    if (!c->pipeline_configured || !pipeline_config_differs(&cfg, &c->pipeline_cfg) ||
        slfmd_config_devices_differ(&cfg, &c->pipeline_cfg))
        return;
    /* Compare values, not bytes (a reloaded configuration's strings may differ after their NUL): only a
     * real change re-prepares the stages. */
    json_t *a = slfmd_config_to_json(&cfg), *b = slfmd_config_to_json(&c->pipeline_cfg);
    bool same = true;
    static const char *const keys[] = {"pipeline", "acquisition", "optics", "watchdog", "sync"};
    for (size_t i = 0; i < sizeof keys / sizeof keys[0]; i++)
        same &= json_equal(json_object_get(a, keys[i]), json_object_get(b, keys[i])) != 0;
    json_decref(a);
    json_decref(b);
    if (same) {
        c->pipeline_cfg = cfg;
        return;
    }
    pipeline_configure(c->pl, &cfg, cfg.state_dir, c->pipeline_h, c->pipeline_w);
    c->pipeline_cfg = cfg;
    if (running)
        pipeline_set_mode(c->pl, req.mode, req.rl_iterations ? req.rl_iterations : cfg.acquisition.rl_iterations);
    log_info("pipeline: new configuration applied%s", running ? " to the running acquisition" : "");
}

static json_t *acquisition_metadata(slfmd_core *c, const slfmd_config *cfg, const slfmd_acquisition_request *req,
                                    uint64_t number)
{
    json_t *conf = slfmd_config_to_json(cfg);
    return json_pack("{s:I, s:{s:s, s:i, s:I, s:f, s:b}, s:o, s:{s:s, s:s, s:s, s:s, s:[i,i,i,i], s:s, s:f, s:f},"
                     " s:s, s:b}",
                     "acquisition", (json_int_t)number, "request", "mode", slfmd_mode_name(req->mode),
                     "rl_iterations", req->rl_iterations, "frames", (json_int_t)req->frames, "duration_s",
                     req->duration_s, "record", req->record, "config", conf, "camera", "backend", c->camera.backend,
                     "model", c->camera.model, "serial", c->camera.serial, "device_id", c->camera.device_id, "roi",
                     (int)c->camera.applied.x, (int)c->camera.applied.y, (int)c->camera.applied.width,
                     (int)c->camera.applied.height, "pixel_format", slfm_pixel_format_name(c->camera.applied.format),
                     "exposure_us", c->camera.applied.exposure_us, "frame_rate_hz", c->camera.applied.frame_rate_hz,
                     "version", c->version, "simulated", c->rig && rig_simulated(c->rig));
}

static bool start_cancelled(void *ctx)
{
    slfmd_core *c = ctx;
    pthread_mutex_lock(&c->lock);
    bool stop = c->stop_pending || c->shutdown_requested;
    pthread_mutex_unlock(&c->lock);
    return stop;
}

static void start_progress(void *ctx, const char *what)
{
    slfmd_core *c = ctx;
    pthread_mutex_lock(&c->lock);
    char why[sizeof c->reason];
    snprintf(why, sizeof why, "preparing the simulated sample: %s", what);
    set_state(c, ST_STARTING, why);
    pthread_mutex_unlock(&c->lock);
}

static void do_start(slfmd_core *c, const slfmd_acquisition_request *req)
{
    pthread_mutex_lock(&c->lock);
    slfmd_config cfg = c->cfg;
    uint64_t number = ++c->acquisitions;
    c->fatal = false;
    c->fatal_msg[0] = '\0';
    c->stop_pending = false;
    pthread_mutex_unlock(&c->lock);
    counter_add(&c->counters.acquisitions, 1);
    char err[1024] = "";
    bool recording = false;
    acquisition *a = NULL;
    if (prepare_devices(c, &cfg) < 0) {
        snprintf(err, sizeof err, "%s", slfm_error());
    } else if (rig_wait_ready(c->rig, beat_control, start_cancelled, c, start_progress) < 0) {
        snprintf(err, sizeof err, "%s", slfm_error());
        if (start_cancelled(c)) {
            /* A stop or shutdown while the devices got ready: back to idle, nothing started. */
            pthread_mutex_lock(&c->lock);
            set_state(c, ST_IDLE, err);
            pthread_mutex_unlock(&c->lock);
            return;
        }
    } else {
        if (!c->pipeline_configured || pipeline_config_differs(&cfg, &c->pipeline_cfg) ||
            (int)c->camera.applied.height != c->pipeline_h || (int)c->camera.applied.width != c->pipeline_w) {
            pipeline_configure(c->pl, &cfg, cfg.state_dir, (int)c->camera.applied.height, (int)c->camera.applied.width);
            c->pipeline_cfg = cfg;
            c->pipeline_h = (int)c->camera.applied.height;
            c->pipeline_w = (int)c->camera.applied.width;
            c->pipeline_configured = true;
        }
        int iters = req->rl_iterations ? req->rl_iterations : cfg.acquisition.rl_iterations;
        pipeline_set_mode(c->pl, req->mode, iters);
        if (req->record) {
            json_t *meta = acquisition_metadata(c, &cfg, req, number);
            double pixel_um = slfm_optics_volume_pixel_um(&cfg.optics);
            if (recorder_begin(c->rec, cfg.state_dir, number, meta, pixel_um, cfg.recorder.rotate_bytes,
                               cfg.recorder.volumes) < 0)
                snprintf(err, sizeof err, "recorder: %s", slfm_error());
            else
                recording = true;
            json_decref(meta);
        }
        if (!err[0] && galvo_monitor_begin(c->monitor) < 0)
            snprintf(err, sizeof err, "galvo: %s", slfm_error());
        if (!err[0]) {
            acq_params p = {.cfg = cfg,
                            .camera = c->camera,
                            .rig = c->rig,
                            .ring = c->ring,
                            .monitor = c->monitor,
                            .counters = &c->counters,
                            .heartbeats = c->hb,
                            .acquisition = number,
                            .record = req->record,
                            .frame_limit = req->frames,
                            .duration_s = req->duration_s,
                            .cb = {c, on_acq_event, on_cycle, on_frame}};
            if (acquisition_start(&p, &a) < 0)
                snprintf(err, sizeof err, "%s", slfm_error());
        }
    }
    pthread_mutex_lock(&c->lock);
    if (err[0]) {
        set_state(c, ST_ERROR, err);
        pthread_mutex_unlock(&c->lock);
        publish_error(c, "start_failed", "acquisition", err);
        galvo_monitor_end(c->monitor);
        if (recording)
            recorder_end(c->rec, beat_control, c);
        return;
    }
    c->acq = a;
    char why[128];
    snprintf(why, sizeof why, "acquisition %llu: devices started", (unsigned long long)number);
    set_state(c, ST_ACQUIRING, why);
    pthread_mutex_unlock(&c->lock);
}

static void do_stop(slfmd_core *c, const command *cmd)
{
    pthread_mutex_lock(&c->lock);
    acquisition *a = c->acq;
    if (!a) {
        c->stop_pending = false;
        pthread_mutex_unlock(&c->lock);
        return;
    }
    set_state(c, ST_STOPPING, cmd->reason);
    pthread_mutex_unlock(&c->lock);
    acquisition_request_stop(a);
    acquisition_join(a);
    beat_control(c);
    json_t *summary = NULL;
    /* The pipeline first: the volumes of the last cycles still go to the recorder. */
    /* At shutdown the reconstructions still running after 2 s are cancelled (an RL volume can take
     * minutes); an ordinary stop lets them finish. */
    pipeline_drain(c->pl, beat_control, c, cmd->kind == CMD_SHUTDOWN ? 2.0 : -1.0);
    recorder_end(c->rec, beat_control, c);
    summary = json_pack("{s:s, s:o}", "ended", cmd->reason, "counters", slfmd_counters_json(&c->counters));
    pthread_mutex_lock(&c->lock);
    c->acq = NULL;
    c->stop_pending = false;
    /* Freed only now that no reader (the HTTP status, under c->lock) can still reach it. */
    acquisition_free(a);
    json_decref(c->last_acquisition);
    c->last_acquisition = summary;
    if (c->fatal)
        set_state(c, ST_ERROR, c->fatal_msg);
    else
        set_state(c, ST_IDLE, "acquisition finished");
    pthread_mutex_unlock(&c->lock);
    refresh_devices(c);
}

static void *control_main(void *arg)
{
    slfmd_core *c = arg;
    c->control_hb = slfmd_heartbeat_register(c->hb, "control", c->cfg.watchdog.stall_ms);
    uint64_t last_refresh = 0;
    for (;;) {
        slfmd_heartbeat_beat(c->control_hb);
        uint64_t now = slfm_monotonic_ns();
        if (now - last_refresh > 250000000u) {
            refresh_devices(c);
            reconfigure_pipeline(c);
            last_refresh = now;
        }
        pthread_mutex_lock(&c->lock);
        if (c->ncmds == 0 && !c->quit) {
            struct timespec ts = slfm_ns_to_timespec(slfm_monotonic_ns() + 250000000u);
            pthread_cond_timedwait(&c->cmd_cond, &c->lock, &ts);
        }
        if (c->ncmds == 0) {
            bool quit = c->quit && !c->acq;
            pthread_mutex_unlock(&c->lock);
            if (quit)
                break;
            continue;
        }
        command cmd = c->cmds[0];
        memmove(c->cmds, c->cmds + 1, sizeof c->cmds[0] * (size_t)(--c->ncmds));
        pthread_mutex_unlock(&c->lock);
        switch (cmd.kind) {
        case CMD_START: do_start(c, &cmd.req); break;
        case CMD_STOP: do_stop(c, &cmd); break;
        case CMD_SHUTDOWN:
            do_stop(c, &cmd);
            pthread_mutex_lock(&c->lock);
            c->quit = true;
            pthread_mutex_unlock(&c->lock);
            break;
        }
    }
    slfmd_heartbeat_unregister(c->control_hb);
    pthread_mutex_lock(&c->lock);
    c->control_done = true;
    pthread_mutex_unlock(&c->lock);
    uint64_t one = 1;
    ssize_t w = write(c->state_efd, &one, sizeof one);
    (void)w;
    return NULL;
}

/* ---- api.h operations ---- */

static json_t *op_status(void *ctx)
{
    slfmd_core *c = ctx;
    ring_counters rc = {0};
    pthread_mutex_lock(&c->lock);
    if (c->ring)
        ring_counters_get(c->ring, &rc);
    size_t slots = c->ring ? ring_slots(c->ring) : 0, slot_bytes = c->ring ? ring_slot_bytes(c->ring) : 0;
    size_t cap = c->ring ? ring_capacity_bytes(c->ring) : 0;
    json_t *devices = c->devices_snapshot ? json_deep_copy(c->devices_snapshot) : json_object();
    json_t *acq = c->acq ? acquisition_json(c->acq) : json_null();
    json_t *last = c->last_acquisition ? json_incref(c->last_acquisition) : json_null();
    slfmd_mode mode = c->acq || c->state == ST_STARTING ? c->req.mode : c->cfg.acquisition.default_mode;
    json_t *st = json_pack(
        "{s:s, s:s, s:o, s:o, s:{s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I}, s:s, s:f, s:s, s:s, s:b,"
        " s:o, s:o, s:s, s:s, s:s, s:I}",
        "state", state_names[c->state], "reason", c->reason, "devices", devices, "counters",
        slfmd_counters_json(&c->counters), "ring", "capacity_bytes", (json_int_t)cap, "slots", (json_int_t)slots,
        "slot_bytes", (json_int_t)slot_bytes, "fill", (json_int_t)rc.fill, "max_fill", (json_int_t)rc.max_fill,
        "in_camera", (json_int_t)rc.in_camera, "recorder_backlog", (json_int_t)rc.recorder_backlog, "pinned",
        (json_int_t)rc.pinned, "pin_failures", (json_int_t)rc.pin_failures, "overflow_events",
        (json_int_t)rc.overflow_events, "mode", slfmd_mode_name(mode), "uptime_s",
        (double)(slfm_monotonic_ns() - c->started_ns) / 1e9, "version", c->version, "optics_preset",
        c->cfg.optics.preset[0] ? c->cfg.optics.preset : "custom", "simulated", c->opt.simulated, "acquisition", acq,
        "previous_acquisition", last, "sync_master", scan_master_name(c->cfg.sync.master), "state_dir",
        c->cfg.state_dir, "config_file", c->config_path, "acquisitions", (json_int_t)c->acquisitions);
    pthread_mutex_unlock(&c->lock);
    slfmd_volume *lv = slfmd_volume_store_latest(c->store);
    json_object_set_new(st, "last_volume_id", json_integer(lv ? (json_int_t)lv->id : 0));
    slfmd_volume_unref(lv);
    json_object_set_new(st, "latency_ms", pipeline_latency_json(c->pl));
    json_object_set_new(st, "pipeline", pipeline_json(c->pl));
    json_object_set_new(st, "recorder", recorder_json(c->rec));
    json_object_set_new(st, "threads", slfmd_heartbeats_json(c->hb));
    const char *stale = NULL;
    json_object_set_new(st, "healthy", json_boolean(slfmd_heartbeats_healthy(c->hb, &stale)));
    return st;
}

static json_t *op_config_get(void *ctx)
{
    slfmd_core *c = ctx;
    pthread_mutex_lock(&c->lock);
    json_t *j = slfmd_config_to_json(&c->cfg);
    pthread_mutex_unlock(&c->lock);
    return j;
}

/* Applies a validated configuration (lock held); the caller checked restart-only fields. */
static void apply_config(slfmd_core *c, const slfmd_config *n)
{
    c->cfg = *n;
    slfmd_log_set_level(n->log_level);
}

static int op_config_put(void *ctx, const json_t *patch, json_t **applied, slfmd_api_error *err)
{
    slfmd_core *c = ctx;
    slfmd_config *n = malloc(sizeof *n);
    if (!n)
        return slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    slfmd_config_error ce;
    pthread_mutex_lock(&c->lock);
    int rc = slfmd_config_patch(&c->cfg, patch, "PUT /config", n, &ce);
    if (rc < 0)
        rc = slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", ce.field, "%s", ce.message);
    else if (slfmd_config_restart_differs(&c->cfg, n))
        rc = slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config",
                            strcmp(c->cfg.state_dir, n->state_dir) != 0 ? "state_dir" : "listen",
                            "state_dir and listen cannot change while slfmd runs (restart it with the new value)");
    else if ((c->acq || c->state == ST_STARTING || c->state == ST_STOPPING) && slfmd_config_devices_differ(&c->cfg, n))
        rc = slfmd_api_fail(err, SLFMD_ERR_CONFLICT, "busy", "",
                            "camera, galvo, lines, sync, ring, optics and sim settings cannot change during an "
                            "acquisition");
    if (rc == 0) {
        apply_config(c, n);
        if (applied)
            *applied = slfmd_config_to_json(&c->cfg);
    }
    pthread_mutex_unlock(&c->lock);
    free(n);
    return rc;
}

static int op_start(void *ctx, const slfmd_acquisition_request *req, slfmd_api_error *err)
{
    slfmd_core *c = ctx;
    if (req->rl_iterations < 0 || req->rl_iterations > 1000)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "rl_iterations", "rl_iterations %d is outside 1..1000",
                              req->rl_iterations);
    if (req->frames && req->duration_s > 0)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "frames", "give frames or duration_s, not both");
    if (!(req->duration_s >= 0) || !isfinite(req->duration_s))
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "duration_s", "duration_s must be >= 0");
    pthread_mutex_lock(&c->lock);
    if (c->shutdown_requested) {
        pthread_mutex_unlock(&c->lock);
        return slfmd_api_fail(err, SLFMD_ERR_UNAVAILABLE, "shutting_down", "", "slfmd is shutting down");
    }
    if (c->state != ST_IDLE && c->state != ST_ERROR) {
        core_state s = c->state;
        pthread_mutex_unlock(&c->lock);
        return slfmd_api_fail(err, SLFMD_ERR_CONFLICT, "already_acquiring", "", "an acquisition is already %s",
                              state_names[s]);
    }
    if (c->acq) { /* error state with the acquisition still running (camera timeout) */
        pthread_mutex_unlock(&c->lock);
        return slfmd_api_fail(err, SLFMD_ERR_CONFLICT, "already_acquiring", "",
                              "an acquisition is still running (in error: %s); stop it first", c->reason);
    }
    command cmd = {.kind = CMD_START, .req = *req};
    cmd.req.mode = slfmd_mode_resolve_auto(&c->cfg, cmd.req.mode); /* the speed/accuracy table's pick */
    c->req = cmd.req;
    set_state(c, ST_STARTING, "start requested");
    post(c, &cmd);
    pthread_mutex_unlock(&c->lock);
    return 0;
}

static int op_stop(void *ctx, slfmd_api_error *err)
{
    slfmd_core *c = ctx;
    pthread_mutex_lock(&c->lock);
    bool running = c->acq || c->state == ST_STARTING;
    core_state s = c->state;
    if (running && !c->stop_pending) {
        command cmd = {.kind = CMD_STOP};
        snprintf(cmd.reason, sizeof cmd.reason, "stop requested");
        c->stop_pending = true;
        post(c, &cmd);
    }
    pthread_mutex_unlock(&c->lock);
    if (!running)
        return slfmd_api_fail(err, SLFMD_ERR_CONFLICT, "not_acquiring", "", "no acquisition is running (state %s)",
                              state_names[s]);
    return 0;
}

static size_t op_since(void *ctx, uint64_t since, slfmd_volume **out, size_t max)
{
    return slfmd_volume_store_since(((slfmd_core *)ctx)->store, since, out, max);
}

static slfmd_volume *op_get(void *ctx, uint64_t id) { return slfmd_volume_store_get(((slfmd_core *)ctx)->store, id); }
static slfmd_volume *op_latest(void *ctx) { return slfmd_volume_store_latest(((slfmd_core *)ctx)->store); }
static slfmd_frame *op_frame(void *ctx) { return pipeline_latest_frame(((slfmd_core *)ctx)->pl); }

static int op_submit(void *ctx, slfmd_stack *stack, const slfmd_reconstruct_request *req, uint64_t *job,
                     slfmd_api_error *err)
{
    return pipeline_submit(((slfmd_core *)ctx)->pl, stack, req, job, err);
}

static int op_job(void *ctx, uint64_t id, slfmd_job_info *out, slfmd_api_error *err)
{
    return pipeline_job(((slfmd_core *)ctx)->pl, id, out, err);
}

static int op_subscribe(void *ctx, slfmd_event_fn fn, void *user)
{
    return slfmd_event_bus_subscribe(((slfmd_core *)ctx)->bus, fn, user);
}

static void op_unsubscribe(void *ctx, int id) { slfmd_event_bus_unsubscribe(((slfmd_core *)ctx)->bus, id); }

/* GET /api/v1/modes: the measured speed/accuracy table for this configuration (daemon/model_files.h) with
 * the pick "auto" makes among the modes slfmd can run; without a table, the modes and that they are not
 * measured. */
static json_t *op_modes(void *ctx)
{
    slfmd_core *c = ctx;
    pthread_mutex_lock(&c->lock);
    slfmd_config *cfg = malloc(sizeof *cfg);
    if (cfg)
        *cfg = c->cfg;
    pthread_mutex_unlock(&c->lock);
    if (!cfg)
        return NULL;
    char path[SLFMD_PATH_MAX];
    slfmd_mode_table t;
    const int have = slfmd_modes_table_load(cfg, &t, path, sizeof path);
    json_t *out = NULL;
    if (have > 0) {
        bool met = false;
        int row = -1;
        slfmd_mode_pick_from_table(cfg, &t, &met, &row);
        out = slfmd_modes_json(&t, cfg->acquisition.auto_target_ms_ssim);
        if (out)
            json_object_set_new(out, "auto",
                                json_pack("{s:f, s:s?, s:b, s:s}", "target_ms_ssim", cfg->acquisition.auto_target_ms_ssim,
                                          "pick", row >= 0 ? t.entries[row].name : NULL, "met", met, "runs",
                                          slfmd_mode_name(slfmd_mode_resolve_auto(cfg, SLFMD_MODE_AUTO))));
        slfmd_modes_free(&t);
    } else {
        char why[300];
        snprintf(why, sizeof why, "%s", have < 0 ? slfm_error() : "no speed/accuracy table for these optics");
        out = json_pack("{s:[{s:s, s:s, s:n, s:n}, {s:s, s:s, s:n, s:n}], s:{s:f, s:n, s:b, s:s}, s:b, s:s}", "modes",
                        "name", "serenet", "label", "fast SeReNet", "latency_ms", "quality", "name", "rl", "label",
                        "accurate RL", "latency_ms", "quality", "auto", "target_ms_ssim",
                        cfg->acquisition.auto_target_ms_ssim, "pick", "met", 0, "runs",
                        slfmd_mode_name(slfmd_mode_resolve_auto(cfg, SLFMD_MODE_AUTO)), "measured", 0, "source", why);
    }
    free(cfg);
    return out;
}

static void op_metrics(void *ctx, slfmd_metrics_sink *sink)
{
    slfmd_core *c = ctx;
    slfmd_counters_metrics(&c->counters, sink);
    pthread_mutex_lock(&c->lock);
    ring_counters rc = {0};
    size_t slots = 0;
    if (c->ring) {
        ring_counters_get(c->ring, &rc);
        slots = ring_slots(c->ring);
    }
    int state = (int)c->state;
    pthread_mutex_unlock(&c->lock);
    slfmd_metric_gauge(sink, "slfm_ring_slots", "Ring slots", NULL, (double)slots);
    slfmd_metric_gauge(sink, "slfm_ring_fill_slots", "Ring slots held by consumers", NULL, (double)rc.fill);
    slfmd_metric_gauge(sink, "slfm_ring_max_fill_slots", "Largest ring fill seen", NULL, (double)rc.max_fill);
    slfmd_metric_gauge(sink, "slfm_ring_recorder_backlog_slots", "Frames queued for the recorder", NULL,
                       (double)rc.recorder_backlog);
    for (int s = 0; s <= ST_ERROR; s++) {
        char labels[48];
        snprintf(labels, sizeof labels, "state=\"%s\"", state_names[s]);
        slfmd_metric_gauge(sink, "slfm_state", "1 for the daemon's current state", labels, s == state ? 1 : 0);
    }
    pipeline_metrics(c->pl, sink);
}

/* ---- lifecycle ---- */

int slfmd_core_create(const slfmd_core_options *o, slfmd_core **out)
{
    *out = NULL;
    slfmd_core *c = calloc(1, sizeof *c);
    if (!c)
        return slfm_fail("core: out of memory");
    c->opt = *o;
    c->cfg = o->cfg;
    snprintf(c->config_path, sizeof c->config_path, "%s", o->config_path ? o->config_path : "");
    snprintf(c->version, sizeof c->version, "%s", o->version ? o->version : "unknown");
    c->started_ns = slfm_monotonic_ns();
    slfmd_counters_init(&c->counters);
    atomic_init(&c->next_volume_id, 1);
    pthread_mutex_init(&c->lock, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&c->cmd_cond, &ca);
    pthread_condattr_destroy(&ca);
    c->state_efd = eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
    c->hb = slfmd_heartbeats_new();
    c->bus = slfmd_event_bus_new();
    c->store = slfmd_volume_store_new(o->cfg.pipeline.retain_volumes);
    if (c->state_efd < 0 || !c->hb || !c->bus || !c->store) {
        slfmd_core_free(c);
        return slfm_fail("core: out of memory");
    }
    slfmd_log_set_level(o->cfg.log_level);
    if (slfm_mkdir_p(o->cfg.state_dir) < 0) {
        char msg[1200];
        snprintf(msg, sizeof msg, "state directory: %s", slfm_error());
        slfmd_core_free(c);
        return slfm_fail("%s", msg);
    }
    if (open_devices(c, &o->cfg) < 0 || prepare_devices(c, &o->cfg) < 0) {
        char msg[1200];
        snprintf(msg, sizeof msg, "%s", slfm_error());
        slfmd_core_free(c);
        return slfm_fail("%s", msg);
    }
    recorder_callbacks rcb = {c, on_recorder_error};
    pipeline_params pp = {.ring = c->ring,
                          .monitor = c->monitor,
                          .counters = &c->counters,
                          .heartbeats = c->hb,
                          .bus = c->bus,
                          .store = c->store,
                          .next_volume_id = &c->next_volume_id,
                          .stages = o->stages};
    if (recorder_create(c->ring, &c->counters, c->hb, c->monitor, &rcb, &c->rec) < 0) {
        slfmd_core_free(c);
        return -1;
    }
    pp.recorder = c->rec;
    if (pipeline_create(&pp, &c->pl) < 0) {
        slfmd_core_free(c);
        return -1;
    }
    pipeline_configure(c->pl, &o->cfg, o->cfg.state_dir, (int)c->camera.applied.height, (int)c->camera.applied.width);
    c->pipeline_cfg = o->cfg;
    c->pipeline_h = (int)c->camera.applied.height;
    c->pipeline_w = (int)c->camera.applied.width;
    c->pipeline_configured = true;
    refresh_devices(c);
    c->api = (slfmd_api){.ctx = c,
                         .status = op_status,
                         .config_get = op_config_get,
                         .config_put = op_config_put,
                         .acquisition_start = op_start,
                         .acquisition_stop = op_stop,
                         .volumes_since = op_since,
                         .volume_get = op_get,
                         .volume_latest = op_latest,
                         .frame_latest = op_frame,
                         .reconstruct_submit = op_submit,
                         .job_get = op_job,
                         .subscribe = op_subscribe,
                         .unsubscribe = op_unsubscribe,
                         .metrics = op_metrics,
                         .modes = op_modes};
    int rc = pthread_create(&c->control, NULL, control_main, c);
    if (rc != 0) {
        slfmd_core_free(c);
        errno = rc;
        return slfm_fail_errno("core: control thread");
    }
    c->control_started = true;
    log_info("core: devices open (camera %s, galvo %s, lines %s), %s master", slfm_camera_name(rig_camera(c->rig)),
             slfm_galvo_name(rig_galvo(c->rig)), rig_gpio(c->rig) ? slfm_gpio_name(rig_gpio(c->rig)) : "none",
             scan_master_name(c->cfg.sync.master));
    *out = c;
    return 0;
}

void slfmd_core_request_shutdown(slfmd_core *c)
{
    pthread_mutex_lock(&c->lock);
    if (!c->shutdown_requested) {
        c->shutdown_requested = true;
        command cmd = {.kind = CMD_SHUTDOWN};
        snprintf(cmd.reason, sizeof cmd.reason, "shutting down");
        c->stop_pending = true;
        post(c, &cmd);
    }
    pthread_mutex_unlock(&c->lock);
}

bool slfmd_core_stopped(slfmd_core *c)
{
    pthread_mutex_lock(&c->lock);
    bool done = c->control_done;
    pthread_mutex_unlock(&c->lock);
    return done;
}

void slfmd_core_shutdown(slfmd_core *c)
{
    if (!c->control_started)
        return;
    slfmd_core_request_shutdown(c);
    pthread_join(c->control, NULL);
    c->control_started = false;
}

void slfmd_core_free(slfmd_core *c)
{
    if (!c)
        return;
    slfmd_core_shutdown(c);
    pipeline_free(c->pl);
    recorder_free(c->rec);
    galvo_monitor_free(c->monitor);
    rig_close(c->rig);
    ring_free(c->ring);
    slfmd_volume_store_free(c->store);
    slfmd_event_bus_free(c->bus);
    json_decref(c->devices_snapshot);
    json_decref(c->last_acquisition);
    slfmd_heartbeats_free(c->hb);
    slfmd_psf_shared_clear();
    if (c->state_efd >= 0)
        close(c->state_efd);
    pthread_mutex_destroy(&c->lock);
    pthread_cond_destroy(&c->cmd_cond);
    free(c);
}

const slfmd_api *slfmd_core_api(slfmd_core *c) { return &c->api; }
slfmd_heartbeats *slfmd_core_heartbeats(slfmd_core *c) { return c->hb; }
int slfmd_core_state_fd(slfmd_core *c) { return c->state_efd; }
rig *slfmd_core_rig(slfmd_core *c) { return c->rig; }
recorder *slfmd_core_recorder(slfmd_core *c) { return c->rec; }

const char *slfmd_core_state(slfmd_core *c)
{
    pthread_mutex_lock(&c->lock);
    const char *s = state_names[c->state];
    pthread_mutex_unlock(&c->lock);
    return s;
}

int slfmd_core_reload(slfmd_core *c, const slfmd_config *n, char *msg, size_t cap)
{
    pthread_mutex_lock(&c->lock);
    int rc = 0;
    if (slfmd_config_restart_differs(&c->cfg, n)) {
        snprintf(msg, cap, "state_dir and listen cannot change without a restart; configuration not applied");
        rc = -1;
    } else {
        bool busy = c->acq || c->state == ST_STARTING || c->state == ST_STOPPING;
        bool devices = slfmd_config_devices_differ(&c->cfg, n);
        apply_config(c, n);
        snprintf(msg, cap, "%s", devices && busy ? "applied; device settings take effect at the next acquisition"
                                                 : "applied");
    }
    pthread_mutex_unlock(&c->lock);
    return rc;
}

void slfmd_core_status_line(slfmd_core *c, char *buf, size_t cap)
{
    ring_counters rc = {0};
    pthread_mutex_lock(&c->lock);
    if (c->ring)
        ring_counters_get(c->ring, &rc);
    size_t slots = c->ring ? ring_slots(c->ring) : 0;
    uint64_t dropped = 0;
    for (int r = 0; r < CYCLE_DROP_REASONS; r++)
        dropped += counter_get(&c->counters.cycles_dropped[r]);
    snprintf(buf, cap, "%s%s%s: %llu frames, %llu cycles (%llu dropped), ring %llu/%zu (max %llu), %llu recorded, %llu volumes",
             state_names[c->state], c->reason[0] ? " - " : "", c->reason,
             (unsigned long long)counter_get(&c->counters.frames_in),
             (unsigned long long)counter_get(&c->counters.cycles_assembled), (unsigned long long)dropped,
             (unsigned long long)rc.fill, slots, (unsigned long long)rc.max_fill,
             (unsigned long long)counter_get(&c->counters.frames_recorded),
             (unsigned long long)(counter_get(&c->counters.volumes_published[0]) +
                                  counter_get(&c->counters.volumes_published[1])));
    pthread_mutex_unlock(&c->lock);
}
