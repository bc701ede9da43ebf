/* The recorder thread (see recorder.h). */
#include "daemon/recorder.h"

#include "daemon/log.h"
#include "daemon/raw_tiff.h"
#include "drivers/clock.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/ome_tiff.h"

#include <errno.h>
#include <poll.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <time.h>
#include <unistd.h>

enum { REC_IDLE, REC_RECORDING, REC_DRAINING, REC_ERROR };
static const char *const state_names[] = {"idle", "recording", "draining", "error"};

struct recorder {
    ring *ring;
    slfmd_counters *k;
    slfmd_heartbeats *hbs;
    galvo_monitor *gm;
    recorder_callbacks cb;
    int efd;
    pthread_t thread;
    atomic_bool quit;
    atomic_uint delay_us;

    pthread_mutex_t lock;      /* everything below */
    pthread_cond_t drained;
    int state;
    bool open;                 /* an acquisition is being recorded (begin .. end) */
    ring *next_ring;           /* recorder_set_ring: applied by the thread between frames */
    bool ring_swap;
    bool end_requested;
    char dir[1200];
    uint64_t number;
    json_t *metadata;          /* owned */
    char *metadata_text;
    double pixel_um;
    uint64_t rotate_bytes;
    bool volumes;
    json_t *files;             /* [{"file","frames","bytes"}] */
    uint64_t frames, bytes;    /* this acquisition */
    uint64_t frames_lost;      /* meant for the recorder, not written */
    char current[1300];
    char error[4096];

    /* Recorder thread only. */
    raw_tiff_writer *w;
    uint32_t file_index;
    uint32_t w_width, w_height;
    int w_bits;
};

static void set_error(recorder *rec, const char *msg)
{
    pthread_mutex_lock(&rec->lock);
    bool first = rec->state != REC_ERROR;
    rec->state = REC_ERROR;
    if (first)
        snprintf(rec->error, sizeof rec->error, "%s", msg);
    pthread_mutex_unlock(&rec->lock);
    if (first) {
        log_err("recorder: %s", msg);
        if (rec->cb.error)
            rec->cb.error(rec->cb.ctx, msg);
    }
}

/* Completes the open file (if any) and lists it. */
static int close_file(recorder *rec)
{
    if (!rec->w)
        return 0;
    uint32_t pages = raw_tiff_pages(rec->w);
    uint64_t bytes = raw_tiff_bytes(rec->w);
    char path[1300];
    pthread_mutex_lock(&rec->lock);
    snprintf(path, sizeof path, "%s", rec->current);
    pthread_mutex_unlock(&rec->lock);
    int kept;
    int rc = raw_tiff_finish(rec->w, &kept);
    rec->w = NULL;
    pthread_mutex_lock(&rec->lock);
    if (kept) {
        const char *base = strrchr(path, '/');
        json_array_append_new(rec->files, json_pack("{s:s, s:i, s:I}", "file", base ? base + 1 : path, "frames",
                                                    (int)pages, "bytes", (json_int_t)bytes));
    }
    rec->current[0] = '\0';
    pthread_mutex_unlock(&rec->lock);
    if (rc < 0) {
        char msg[4096];
        snprintf(msg, sizeof msg, "completing %s: %s", path, slfm_error());
        set_error(rec, msg);
    } else if (kept) {
        log_info("recorder: %s complete (%u frames, %.1f MiB)", path, pages, (double)bytes / 1048576.0);
    }
    return rc;
}

static int open_file(recorder *rec, const ring_frame_meta *m)
{
    rec->file_index++;
    char path[1300];
    pthread_mutex_lock(&rec->lock);
    snprintf(path, sizeof path, "%s/raw-%06u.ome.tif", rec->dir, rec->file_index);
    pthread_mutex_unlock(&rec->lock);
    char name[96];
    snprintf(name, sizeof name, "slfmd acquisition %llu raw frames, file %u", (unsigned long long)rec->number,
             rec->file_index);
    raw_tiff_options o = {.width = m->width,
                          .height = m->height,
                          .bits = m->format == SLFM_PIXEL_MONO8 ? 8 : 16,
                          .pixel_um = rec->pixel_um,
                          .name = name,
                          .metadata_json = rec->metadata_text};
    if (raw_tiff_open(path, &o, &rec->w) < 0)
        return -1;
    rec->w_width = m->width;
    rec->w_height = m->height;
    rec->w_bits = o.bits;
    pthread_mutex_lock(&rec->lock);
    snprintf(rec->current, sizeof rec->current, "%s", path);
    pthread_mutex_unlock(&rec->lock);
    return 0;
}

static const char *const flag_names[] = {"late", "duplicate", "gap_before", "desync", "unverified", "edge_mismatch",
                                         "stale_cycle"};

static char *frame_json(const ring_frame_meta *m)
{
    json_t *flags = json_array();
    for (unsigned b = 0; b < sizeof flag_names / sizeof flag_names[0]; b++)
        if (m->flags & (1u << b))
            json_array_append_new(flags, json_string(flag_names[b]));
    json_t *o = json_pack("{s:I, s:I, s:I, s:I, s:I, s:i, s:i, s:I, s:I, s:I, s:I, s:I, s:I, s:f, s:s, s:o, s:i}",
                          "seq", (json_int_t)m->seq, "acquisition", (json_int_t)m->acquisition, "frame_id",
                          (json_int_t)(m->frame_id == SLFM_FRAME_ID_UNKNOWN ? -1 : (json_int_t)m->frame_id), "raw_id",
                          (json_int_t)m->raw_id, "ids_skipped", (json_int_t)m->ids_skipped, "scan_index", m->scan_index,
                          "phase", m->phase, "ordinal", (json_int_t)m->ordinal, "cycle",
                          (json_int_t)(m->cycle == UINT64_MAX ? -1 : (json_int_t)m->cycle), "camera_timestamp_ns",
                          (json_int_t)m->camera_timestamp_ns, "host_monotonic_ns", (json_int_t)m->host_monotonic_ns,
                          "host_realtime_ns", (json_int_t)m->host_realtime_ns, "trigger_ns",
                          (json_int_t)m->trigger_ns, "exposure_us", m->exposure_us, "status",
                          slfm_frame_status_name(m->status), "flags", flags, "galvo_epoch", (int)m->galvo_epoch);
    char *text = o ? json_dumps(o, JSON_COMPACT) : NULL;
    json_decref(o);
    return text;
}

static void lose(recorder *rec)
{
    counter_add(&rec->k->frames_not_recorded, 1);
    pthread_mutex_lock(&rec->lock);
    rec->frames_lost++;
    pthread_mutex_unlock(&rec->lock);
}

/* Writes one frame; the slot stays ours until the caller releases it. */
static void write_frame(recorder *rec, size_t slot, slfmd_heartbeat *hb)
{
    pthread_mutex_lock(&rec->lock);
    int state = rec->state;
    pthread_mutex_unlock(&rec->lock);
    if (state != REC_RECORDING && state != REC_DRAINING) {
        lose(rec);
        return;
    }
    ring_frame_meta m = *ring_meta(rec->ring, slot);
    unsigned delay = atomic_load(&rec->delay_us);
    if (delay) {
        struct timespec ts = {(time_t)(delay / 1000000u), (long)(delay % 1000000u) * 1000L};
        nanosleep(&ts, NULL);
    }
    /* Only a scan position the galvo confirmed is written as such. */
    galvo_verdict v;
    while ((v = galvo_monitor_check(rec->gm, m.galvo_epoch, m.host_monotonic_ns)) == GALVO_PENDING &&
           !atomic_load(&rec->quit)) {
        slfmd_heartbeat_beat(hb);
        struct timespec ts = {0, 1000000};
        nanosleep(&ts, NULL);
    }
    if (v != GALVO_VERIFIED && m.scan_index >= 0) {
        m.scan_index = -1;
        m.phase = -1;
        m.flags |= RING_FRAME_UNVERIFIED;
        counter_add(&rec->k->frames_unverified, 1);
    }
    char *json = frame_json(&m);
    if (!json) {
        set_error(rec, "out of memory");
        lose(rec);
        return;
    }
    int bits = m.format == SLFM_PIXEL_MONO8 ? 8 : 16;
    size_t bytes = (size_t)m.width * m.height * (size_t)(bits / 8);
    if (rec->w && (m.width != rec->w_width || m.height != rec->w_height || bits != rec->w_bits ||
                   (raw_tiff_pages(rec->w) > 0 &&
                    raw_tiff_bytes_after(rec->w, bytes, strlen(json)) > rec->rotate_bytes)))
        close_file(rec);
    int rc = 0;
    if (!rec->w && (rc = open_file(rec, &m)) < 0) {
        char msg[4096];
        snprintf(msg, sizeof msg, "%s%s", errno == ENOSPC ? "disk full: " : "", slfm_error());
        set_error(rec, msg);
    }
    if (rc == 0 && raw_tiff_append(rec->w, ring_slot_data(rec->ring, slot), bytes, json) < 0) {
        int e = errno;
        char why[2048];
        snprintf(why, sizeof why, "%s", slfm_error());
        close_file(rec); /* keeps every page written so far */
        char msg[4096];
        pthread_mutex_lock(&rec->lock);
        size_t files = json_array_size(rec->files);
        const char *last = files ? json_string_value(json_object_get(json_array_get(rec->files, files - 1), "file")) : NULL;
        snprintf(msg, sizeof msg, "%s%s; recording stopped: %llu frames are safe in %zu complete file(s)%s%s",
                 e == ENOSPC ? "disk full: " : "", why, (unsigned long long)rec->frames, files, last ? ", the last " : "",
                 last ? last : "");
        pthread_mutex_unlock(&rec->lock);
        set_error(rec, msg);
        rc = -1;
    }
    free(json);
    if (rc < 0) {
        lose(rec);
        return;
    }
    counter_add(&rec->k->frames_recorded, 1);
    pthread_mutex_lock(&rec->lock);
    rec->frames++;
    rec->bytes += bytes;
    pthread_mutex_unlock(&rec->lock);
}

static void finish_acquisition(recorder *rec)
{
    close_file(rec);
    pthread_mutex_lock(&rec->lock);
    json_t *summary = json_pack("{s:I, s:O, s:O, s:I, s:I, s:I, s:I, s:s, s:s}", "acquisition",
                                (json_int_t)rec->number, "metadata", rec->metadata ? rec->metadata : json_null(), "files",
                                rec->files, "frames_queued", (json_int_t)(rec->frames + rec->frames_lost),
                                "frames_recorded", (json_int_t)rec->frames, "frames_not_recorded",
                                (json_int_t)rec->frames_lost, "bytes", (json_int_t)rec->bytes, "state",
                                rec->state == REC_ERROR ? "error" : "complete", "error", rec->error);
    char path[1300];
    snprintf(path, sizeof path, "%s/acquisition.json", rec->dir);
    if (rec->state != REC_ERROR)
        rec->state = REC_IDLE;
    rec->open = false;
    pthread_mutex_unlock(&rec->lock);
    char *text = summary ? json_dumps(summary, JSON_INDENT(2) | JSON_SORT_KEYS) : NULL;
    json_decref(summary);
    if (!text || slfm_write_file_atomic(path, text, strlen(text)) < 0)
        log_err("recorder: %s: %s", path, text ? slfm_error() : "out of memory");
    free(text);
}

static void *recorder_main(void *arg)
{
    recorder *rec = arg;
    slfmd_heartbeat *hb = slfmd_heartbeat_register(rec->hbs, "recorder", 10000);
    while (!atomic_load(&rec->quit)) {
        slfmd_heartbeat_beat(hb);
        pthread_mutex_lock(&rec->lock);
        if (rec->ring_swap) {
            rec->ring = rec->next_ring;
            rec->ring_swap = false;
            pthread_cond_broadcast(&rec->drained);
        }
        pthread_mutex_unlock(&rec->lock);
        size_t slot;
        if (ring_rec_pop(rec->ring, &slot)) {
            write_frame(rec, slot, hb);
            ring_rec_release(rec->ring, slot);
            continue;
        }
        pthread_mutex_lock(&rec->lock);
        bool end = rec->end_requested;
        pthread_mutex_unlock(&rec->lock);
        if (end) {
            finish_acquisition(rec);
            pthread_mutex_lock(&rec->lock);
            rec->end_requested = false;
            pthread_cond_broadcast(&rec->drained);
            pthread_mutex_unlock(&rec->lock);
            continue;
        }
        struct pollfd pfd = {rec->efd, POLLIN, 0};
        if (poll(&pfd, 1, 100) > 0) {
            uint64_t n;
            ssize_t r = read(rec->efd, &n, sizeof n);
            (void)r;
        }
    }
    slfmd_heartbeat_unregister(hb);
    return NULL;
}

int recorder_create(ring *r, slfmd_counters *counters, slfmd_heartbeats *hb, galvo_monitor *gm,
                    const recorder_callbacks *cb, recorder **out)
{
    *out = NULL;
    recorder *rec = calloc(1, sizeof *rec);
    if (!rec)
        return slfm_fail("recorder: out of memory");
    rec->ring = r;
    rec->k = counters;
    rec->hbs = hb;
    rec->gm = gm;
    if (cb)
        rec->cb = *cb;
    rec->efd = eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
    rec->files = json_array();
    if (rec->efd < 0) {
        free(rec);
        return slfm_fail_errno("recorder: eventfd");
    }
    pthread_mutex_init(&rec->lock, NULL);
    pthread_cond_init(&rec->drained, NULL);
    atomic_init(&rec->quit, false);
    atomic_init(&rec->delay_us, 0);
    int rc = pthread_create(&rec->thread, NULL, recorder_main, rec);
    if (rc != 0) {
        close(rec->efd);
        json_decref(rec->files);
        free(rec);
        errno = rc;
        return slfm_fail_errno("recorder: thread");
    }
    *out = rec;
    return 0;
}

void recorder_free(recorder *rec)
{
    if (!rec)
        return;
    atomic_store(&rec->quit, true);
    recorder_notify(rec);
    pthread_join(rec->thread, NULL);
    if (rec->w)
        close_file(rec);
    close(rec->efd);
    json_decref(rec->metadata);
    json_decref(rec->files);
    free(rec->metadata_text);
    pthread_mutex_destroy(&rec->lock);
    pthread_cond_destroy(&rec->drained);
    free(rec);
}

void recorder_set_ring(recorder *rec, ring *r)
{
    /* Between acquisitions: the thread takes the new ring between two loop turns, so it never holds
     * the old one when the caller frees it. */
    pthread_mutex_lock(&rec->lock);
    rec->next_ring = r;
    rec->ring_swap = true;
    pthread_mutex_unlock(&rec->lock);
    recorder_notify(rec);
    pthread_mutex_lock(&rec->lock);
    while (rec->ring_swap && !atomic_load(&rec->quit))
        pthread_cond_wait(&rec->drained, &rec->lock);
    pthread_mutex_unlock(&rec->lock);
}

int recorder_begin(recorder *rec, const char *state_dir, uint64_t number, const json_t *metadata, double pixel_um,
                   uint64_t rotate_bytes, bool volumes)
{
    time_t now = time(NULL);
    struct tm tm;
    gmtime_r(&now, &tm);
    char stamp[32];
    strftime(stamp, sizeof stamp, "%Y%m%dT%H%M%SZ", &tm);
    char dir[1200];
    if (snprintf(dir, sizeof dir, "%s/recordings/acq-%06llu-%s", state_dir, (unsigned long long)number, stamp) >=
        (int)sizeof dir)
        return slfm_fail("recorder: state directory path too long");
    if (slfm_mkdir_p(dir) < 0)
        return -1;
    json_t *meta = metadata ? json_deep_copy(metadata) : json_object();
    char *text = json_dumps(meta, JSON_COMPACT | JSON_SORT_KEYS);
    /* acquisition.json at the start: a crash still leaves the request and configuration. */
    json_t *start = json_pack("{s:I, s:O, s:s}", "acquisition", (json_int_t)number, "metadata", meta, "state",
                              "recording");
    char *start_text = start ? json_dumps(start, JSON_INDENT(2) | JSON_SORT_KEYS) : NULL;
    json_decref(start);
    char path[1300];
    snprintf(path, sizeof path, "%s/acquisition.json", dir);
    int rc = start_text && text ? slfm_write_file_atomic(path, start_text, strlen(start_text))
                                : slfm_fail("recorder: out of memory");
    free(start_text);
    if (rc < 0) {
        json_decref(meta);
        free(text);
        return -1;
    }
    pthread_mutex_lock(&rec->lock);
    snprintf(rec->dir, sizeof rec->dir, "%s", dir);
    rec->number = number;
    json_decref(rec->metadata);
    rec->metadata = meta;
    free(rec->metadata_text);
    rec->metadata_text = text;
    rec->pixel_um = pixel_um;
    rec->rotate_bytes = rotate_bytes;
    rec->volumes = volumes;
    json_array_clear(rec->files);
    rec->frames = rec->bytes = rec->frames_lost = 0;
    rec->error[0] = '\0';
    rec->file_index = 0;
    rec->state = REC_RECORDING;
    rec->open = true;
    pthread_mutex_unlock(&rec->lock);
    log_info("recorder: acquisition %llu into %s", (unsigned long long)number, dir);
    return 0;
}

void recorder_notify(recorder *rec)
{
    uint64_t one = 1;
    ssize_t r = write(rec->efd, &one, sizeof one);
    (void)r;
}

void recorder_end(recorder *rec, void (*beat)(void *ctx), void *beat_ctx)
{
    pthread_mutex_lock(&rec->lock);
    if (!rec->open) {
        pthread_mutex_unlock(&rec->lock);
        return;
    }
    if (rec->state == REC_RECORDING)
        rec->state = REC_DRAINING;
    rec->end_requested = true;
    pthread_mutex_unlock(&rec->lock);
    recorder_notify(rec);
    pthread_mutex_lock(&rec->lock);
    while (rec->end_requested) {
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        ts.tv_nsec += 200000000;
        if (ts.tv_nsec >= 1000000000) {
            ts.tv_sec++;
            ts.tv_nsec -= 1000000000;
        }
        pthread_cond_timedwait(&rec->drained, &rec->lock, &ts);
        if (beat) {
            pthread_mutex_unlock(&rec->lock);
            beat(beat_ctx);
            pthread_mutex_lock(&rec->lock);
        }
    }
    pthread_mutex_unlock(&rec->lock);
}

int recorder_write_volume(recorder *rec, const slfmd_volume *v)
{
    pthread_mutex_lock(&rec->lock);
    bool want = rec->volumes && (rec->state == REC_RECORDING || rec->state == REC_DRAINING);
    char path[1400];
    snprintf(path, sizeof path, "%s/volumes", rec->dir);
    pthread_mutex_unlock(&rec->lock);
    if (!want)
        return 0;
    if (slfm_mkdir_p(path) < 0)
        goto fail;
    size_t len = strlen(path);
    snprintf(path + len, sizeof path - len, "/vol-%06llu-%s.ome.tif", (unsigned long long)v->id, v->mode);
    char *meta = json_dumps(v->metadata, JSON_COMPACT | JSON_SORT_KEYS);
    slfm_volume_write_options o = {.format = SLFM_VOLUME_OME_TIFF,
                                   .type = SLFM_PIXEL_F32,
                                   .voxel_um = {v->voxel_um[2], v->voxel_um[1], v->voxel_um[0]},
                                   .metadata_json = meta,
                                   .name = v->mode};
    int rc = slfm_volume_write(path, v->data, v->nz, v->ny, v->nx, &o);
    free(meta);
    if (rc < 0)
        goto fail;
    counter_add(&rec->k->volumes_recorded, 1);
    return 0;
fail:;
    char msg[4096];
    snprintf(msg, sizeof msg, "volume %llu: %s", (unsigned long long)v->id, slfm_error());
    log_err("recorder: %s", msg);
    return -1;
}

void recorder_inject_delay(recorder *rec, uint32_t us_per_frame) { atomic_store(&rec->delay_us, us_per_frame); }

bool recorder_active(recorder *rec)
{
    pthread_mutex_lock(&rec->lock);
    bool a = rec->state == REC_RECORDING || rec->state == REC_DRAINING;
    pthread_mutex_unlock(&rec->lock);
    return a;
}

bool recorder_failed(recorder *rec)
{
    pthread_mutex_lock(&rec->lock);
    bool f = rec->state == REC_ERROR;
    pthread_mutex_unlock(&rec->lock);
    return f;
}

json_t *recorder_json(recorder *rec)
{
    pthread_mutex_lock(&rec->lock);
    json_t *o = json_pack("{s:s, s:s, s:O, s:I, s:I, s:I, s:s, s:I, s:s, s:I}", "state", state_names[rec->state],
                          "dir", rec->dir, "files", rec->files, "frames", (json_int_t)rec->frames, "bytes",
                          (json_int_t)rec->bytes, "frames_not_recorded", (json_int_t)rec->frames_lost,
                          "current_file", rec->current, "backlog", (json_int_t)ring_rec_backlog(rec->ring), "error",
                          rec->error, "rotate_bytes", (json_int_t)rec->rotate_bytes);
    pthread_mutex_unlock(&rec->lock);
    return o;
}
