/* The generic camera layer: argument checks, state, id unwrapping and counters over a backend. */
#include "drivers/camera.h"

#include "drivers/camera_aravis.h"
#include "drivers/camera_sim.h"
#include "drivers/frame_id.h"
#include "recon/error.h"

#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

struct slfm_camera {
    const slfm_camera_ops *ops;
    void *impl;
    char name[200];
    pthread_mutex_t lock;          /* guards everything below */
    slfm_camera_info info;
    bool configured, running;
    slfm_frame_id_unwrapper ids;
    bool zero_invalid;
    bool resync;                   /* next frame is the first of an acquisition */
    bool have_id;
    uint64_t id_base;              /* added to the unwrapped raw id (keeps ids rising across starts) */
    uint64_t last_id;
    slfm_camera_counters counters; /* the generic part; backends add theirs on read */
};

const char *slfm_trigger_mode_name(slfm_trigger_mode m)
{
    switch (m) {
    case SLFM_TRIGGER_FREE_RUN: return "free-run";
    case SLFM_TRIGGER_SOFTWARE: return "software";
    case SLFM_TRIGGER_LINE: return "line";
    }
    return "?";
}

const char *slfm_frame_status_name(slfm_frame_status s)
{
    static const char *names[SLFM_FRAME_STATUS_COUNT] = {
        "ok", "timeout", "missing-packets", "wrong-packet-id", "size-mismatch", "aborted", "failed", "unused",
    };
    return (unsigned)s < SLFM_FRAME_STATUS_COUNT ? names[s] : "?";
}

void slfm_camera_config_default(slfm_camera_config *cfg)
{
    memset(cfg, 0, sizeof *cfg);
    cfg->format = SLFM_PIXEL_MONO16;
    cfg->exposure_us = 10000;
    cfg->frame_rate_hz = 10;
    cfg->trigger = SLFM_TRIGGER_FREE_RUN;
    snprintf(cfg->trigger_line, sizeof cfg->trigger_line, "Line0");
}

slfm_camera *slfm_camera_create(const slfm_camera_ops *ops, void *impl, const slfm_camera_info *info,
                                bool raw_id_zero_invalid)
{
    slfm_camera *cam = calloc(1, sizeof *cam);
    if (!cam) {
        ops->destroy(impl);
        slfm_fail("camera %s: out of memory", info->device_id);
        return NULL;
    }
    cam->ops = ops;
    cam->impl = impl;
    cam->info = *info;
    snprintf(cam->info.backend, sizeof cam->info.backend, "%s", ops->name);
    if (info->serial[0] && strcmp(info->serial, info->device_id) != 0)
        snprintf(cam->name, sizeof cam->name, "%s (%s)", info->serial, info->device_id);
    else
        snprintf(cam->name, sizeof cam->name, "%s", info->device_id);
    pthread_mutex_init(&cam->lock, NULL);
    cam->zero_invalid = raw_id_zero_invalid;
    slfm_frame_id_init(&cam->ids, info->raw_id_bits, raw_id_zero_invalid);
    return cam;
}

const slfm_camera_ops *slfm_camera_ops_of(const slfm_camera *cam)
{
    return cam->ops;
}

void *slfm_camera_impl_of(const slfm_camera *cam)
{
    return cam->impl;
}

int slfm_camera_open(const char *address, slfm_camera **out)
{
    *out = NULL;
    if (!address || !*address)
        return slfm_fail("camera address is empty");
    if (strcmp(address, "sim") == 0 || strncmp(address, "sim:", 4) == 0) {
        slfm_camera_sim_options opt;
        slfm_camera_sim_options_default(&opt);
        if (address[3] == ':' && address[4])
            snprintf(opt.name, sizeof opt.name, "%s", address + 4);
        return slfm_camera_sim_open(&opt, out);
    }
    return slfm_camera_aravis_open(address, NULL, out);
}

const char *slfm_camera_name(const slfm_camera *cam)
{
    return cam->name;
}

void slfm_camera_info_get(slfm_camera *cam, slfm_camera_info *out)
{
    pthread_mutex_lock(&cam->lock);
    *out = cam->info;
    pthread_mutex_unlock(&cam->lock);
}

static int check_config(const slfm_camera *cam, const slfm_camera_config *cfg)
{
    const char *n = cam->name;
    if ((unsigned)cfg->format > SLFM_PIXEL_MONO16)
        return slfm_fail("camera %s: pixel format %d is not Mono8, Mono12 or Mono16", n, (int)cfg->format);
    if (!isfinite(cfg->exposure_us) || cfg->exposure_us <= 0)
        return slfm_fail("camera %s: exposure_us %g must be > 0", n, cfg->exposure_us);
    if (!isfinite(cfg->frame_rate_hz) || cfg->frame_rate_hz < 0)
        return slfm_fail("camera %s: frame_rate_hz %g must be >= 0", n, cfg->frame_rate_hz);
    if (cfg->trigger == SLFM_TRIGGER_FREE_RUN && cfg->frame_rate_hz <= 0)
        return slfm_fail("camera %s: free-run needs frame_rate_hz > 0", n);
    if ((unsigned)cfg->trigger > SLFM_TRIGGER_LINE)
        return slfm_fail("camera %s: trigger mode %d is not free-run, software or line", n, (int)cfg->trigger);
    if (cfg->trigger == SLFM_TRIGGER_LINE && !memchr(cfg->trigger_line, 0, sizeof cfg->trigger_line))
        return slfm_fail("camera %s: trigger_line is not terminated", n);
    if (cfg->trigger == SLFM_TRIGGER_LINE && !cfg->trigger_line[0])
        return slfm_fail("camera %s: line trigger needs a trigger_line (e.g. Line0)", n);
    uint32_t sw = cam->info.sensor_width, sh = cam->info.sensor_height;
    uint32_t w = cfg->width ? cfg->width : sw, h = cfg->height ? cfg->height : sh;
    if (sw && ((uint64_t)cfg->x + w > sw || (uint64_t)cfg->y + h > sh))
        return slfm_fail("camera %s: ROI %ux%u at (%u,%u) exceeds the %ux%u sensor", n, w, h, cfg->x, cfg->y, sw, sh);
    return 0;
}

int slfm_camera_configure(slfm_camera *cam, const slfm_camera_config *cfg)
{
    pthread_mutex_lock(&cam->lock);
    bool running = cam->running;
    pthread_mutex_unlock(&cam->lock);
    if (running)
        return slfm_fail("camera %s: configure while acquiring (stop first)", cam->name);
    if (check_config(cam, cfg) < 0)
        return -1;
    slfm_camera_info info;
    slfm_camera_info_get(cam, &info);
    if (cam->ops->configure(cam->impl, cfg, &info) < 0) {
        /* The camera may hold part of the new settings: refuse slots and starts until a configure
         * succeeds. */
        pthread_mutex_lock(&cam->lock);
        cam->configured = false;
        pthread_mutex_unlock(&cam->lock);
        return -1;
    }
    pthread_mutex_lock(&cam->lock);
    cam->info.applied = info.applied;
    cam->info.payload_bytes = info.payload_bytes;
    cam->configured = true;
    pthread_mutex_unlock(&cam->lock);
    return 0;
}

int slfm_camera_start(slfm_camera *cam)
{
    pthread_mutex_lock(&cam->lock);
    bool ok = cam->configured && !cam->running;
    bool running = cam->running;
    pthread_mutex_unlock(&cam->lock);
    if (!ok)
        return slfm_fail("camera %s: start: %s", cam->name, running ? "already acquiring" : "not configured");
    if (cam->ops->start(cam->impl) < 0)
        return -1;
    pthread_mutex_lock(&cam->lock);
    cam->running = true;
    cam->resync = true;
    cam->counters.starts++;
    pthread_mutex_unlock(&cam->lock);
    return 0;
}

int slfm_camera_stop(slfm_camera *cam)
{
    pthread_mutex_lock(&cam->lock);
    bool running = cam->running;
    pthread_mutex_unlock(&cam->lock);
    if (!running)
        return 0;
    int rc = cam->ops->stop(cam->impl);
    pthread_mutex_lock(&cam->lock);
    cam->running = false;
    cam->counters.stops++;
    pthread_mutex_unlock(&cam->lock);
    return rc;
}

bool slfm_camera_running(slfm_camera *cam)
{
    pthread_mutex_lock(&cam->lock);
    bool r = cam->running;
    pthread_mutex_unlock(&cam->lock);
    return r;
}

int slfm_camera_queue_slot(slfm_camera *cam, void *data, size_t capacity, void *user)
{
    pthread_mutex_lock(&cam->lock);
    bool configured = cam->configured;
    size_t need = cam->info.payload_bytes;
    pthread_mutex_unlock(&cam->lock);
    if (!configured)
        return slfm_fail("camera %s: queue a slot: not configured", cam->name);
    if (!data)
        return slfm_fail("camera %s: queue a slot: NULL data", cam->name);
    if (capacity < need)
        return slfm_fail("camera %s: slot of %zu bytes is smaller than the payload of %zu bytes", cam->name,
                         capacity, need);
    if (cam->ops->queue_slot(cam->impl, data, capacity, user) < 0)
        return -1;
    pthread_mutex_lock(&cam->lock);
    cam->counters.slots_queued++;
    pthread_mutex_unlock(&cam->lock);
    return 0;
}

int slfm_camera_flush(slfm_camera *cam)
{
    if (slfm_camera_running(cam))
        return slfm_fail("camera %s: flush while acquiring (stop first)", cam->name);
    cam->ops->flush(cam->impl);
    return 0;
}

/* Unwraps the frame's id and updates the frame counters; cam->lock held. */
static void account_frame(slfm_camera *cam, slfm_frame *f)
{
    slfm_camera_counters *c = &cam->counters;
    f->ids_skipped = 0;
    f->id_duplicate = f->id_discontinuity = false;
    if ((unsigned)f->status >= SLFM_FRAME_STATUS_COUNT)
        f->status = SLFM_FRAME_FAILED;
    c->by_status[f->status]++;
    if (f->status == SLFM_FRAME_UNUSED) {
        f->id = SLFM_FRAME_ID_UNKNOWN;
        return;
    }
    c->frames++;
    if (cam->zero_invalid && f->raw_id == 0) {
        f->id = SLFM_FRAME_ID_UNKNOWN; /* GigE Vision never issues 0: the frame carried no id */
        return;
    }
    if (cam->resync) {
        /* First frame of an acquisition: restart unwrapping on its raw id, and continue the 64-bit
         * sequence after the previous acquisition's last id (the first ever passes through). */
        slfm_frame_id_init(&cam->ids, cam->info.raw_id_bits, cam->zero_invalid);
        uint64_t first = slfm_frame_id_next(&cam->ids, f->raw_id, NULL, NULL);
        cam->id_base = cam->have_id ? cam->last_id + 1 - first : 0;
        cam->resync = false;
        f->id = cam->id_base + first;
    } else {
        slfm_id_event ev;
        uint64_t skipped;
        f->id = cam->id_base + slfm_frame_id_next(&cam->ids, f->raw_id, &ev, &skipped);
        f->ids_skipped = skipped;
        c->ids_missing += skipped;
        if (ev == SLFM_ID_DUPLICATE) {
            f->id_duplicate = true;
            c->ids_duplicated++;
        } else if (ev == SLFM_ID_DISCONTINUITY) {
            f->id_discontinuity = true;
            c->id_discontinuities++;
        }
    }
    cam->have_id = true;
    cam->last_id = f->id;
}

int slfm_camera_next_frame(slfm_camera *cam, slfm_frame *out, int timeout_ms)
{
    pthread_mutex_lock(&cam->lock);
    bool configured = cam->configured;
    pthread_mutex_unlock(&cam->lock);
    if (!configured)
        return slfm_fail("camera %s: next frame: not configured", cam->name);
    memset(out, 0, sizeof *out);
    int rc = cam->ops->wait_frame(cam->impl, out, timeout_ms < 0 ? 0 : timeout_ms);
    pthread_mutex_lock(&cam->lock);
    if (rc == 1)
        account_frame(cam, out);
    else if (rc == 0 && cam->running)
        cam->counters.wait_timeouts++;
    pthread_mutex_unlock(&cam->lock);
    return rc;
}

int slfm_camera_software_trigger(slfm_camera *cam)
{
    pthread_mutex_lock(&cam->lock);
    bool running = cam->running;
    slfm_trigger_mode mode = cam->info.applied.trigger;
    pthread_mutex_unlock(&cam->lock);
    if (!running || mode != SLFM_TRIGGER_SOFTWARE)
        return slfm_fail("camera %s: software trigger: %s", cam->name,
                         !running ? "not acquiring" : "trigger mode is not software");
    if (cam->ops->software_trigger(cam->impl) < 0)
        return -1;
    pthread_mutex_lock(&cam->lock);
    cam->counters.software_triggers++;
    pthread_mutex_unlock(&cam->lock);
    return 0;
}

void slfm_camera_counters_get(slfm_camera *cam, slfm_camera_counters *out)
{
    pthread_mutex_lock(&cam->lock);
    *out = cam->counters;
    pthread_mutex_unlock(&cam->lock);
    cam->ops->add_counters(cam->impl, out);
}

void slfm_camera_close(slfm_camera *cam)
{
    if (!cam)
        return;
    slfm_camera_stop(cam);
    cam->ops->destroy(cam->impl);
    pthread_mutex_destroy(&cam->lock);
    free(cam);
}
