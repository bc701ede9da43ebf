/* The live pipeline (see pipeline.h). Threads: the assembler, one per stage, and publish. */
#include "daemon/pipeline.h"

#include "daemon/histogram.h"
#include "daemon/log.h"
#include "daemon/model_files.h"
#include "drivers/clock.h"
#include "recon/error.h"

#include <errno.h>
#include <math.h>
#include <poll.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/eventfd.h>
#include <unistd.h>

#define MAX_STAGES 12
#define MAX_ITEMS 64
#define JOBS 64
#define JOB_QUEUE 4
#define THROUGHPUT_WINDOW 16
#define PREVIEW_INTERVAL_NS 250000000ull
#define VERIFY_WAIT_NS 3000000000ull

typedef struct {
    pipeline_item *v[MAX_ITEMS];
    size_t head, len;
} item_fifo;

typedef struct stage_rt {
    struct pipeline *pl;
    int index;
    const char *name;
    const stage_ops *ops;       /* NULL for assemble and publish */
    void *state;
    bool available;
    char reason[256];
    item_fifo q;                /* under pl->lock */
    pthread_t thread;
    bool started;
    slfmd_histogram hist;
    atomic_uint_fast64_t processed, failed, skipped;
    uint64_t times[THROUGHPUT_WINDOW]; /* completion times, under pl->lock */
    unsigned ntimes;
    slfmd_heartbeat *hb;
    /* Preparation (under pl->lock): the stage thread prepares when want_gen != have_gen. */
    unsigned want_gen, have_gen;
    bool preparing;
    double progress;
    char progress_what[64];
    uint64_t progress_logged_ns;
    double progress_logged;
} stage_rt;

typedef struct {
    slfmd_job_info info;
    slfmd_stack stack;
    slfmd_reconstruct_request req;
} job_rec;

/* The newest complete cycle: a seqlock over atomics, written by the acquisition thread only. */
typedef struct {
    atomic_uint_fast64_t ver;
    atomic_uint_fast64_t acquisition, cycle, epoch, phases, last_arrival;
    atomic_uint_fast64_t seq[SCAN_MAX_PHASES], slot[SCAN_MAX_PHASES];
} cycle_mailbox;

struct pipeline {
    pipeline_params p;
    ring *ring;                 /* the assembler's; replaced through next_ring between acquisitions */
    ring *next_ring;
    bool ring_swap;
    int nstages;                /* including assemble (0) and publish (nstages - 1) */
    stage_rt st[MAX_STAGES];
    int efd;                    /* wakes the assembler */

    pthread_mutex_t lock;       /* queues, pool, jobs, mode, preview */
    pthread_cond_t cond;
    bool quit;
    bool cancel; /* pipeline_drain's deadline passed: running stages are asked to stop */
    pipeline_item items[MAX_ITEMS];
    int nitems;
    pipeline_item *pool[MAX_ITEMS];
    int nfree;
    slfmd_mode mode;
    int rl_iterations;
    slfmd_config cfg;
    bool configured;
    int frame_h, frame_w;
    char state_dir[SLFMD_PATH_MAX];
    job_rec jobs[JOBS];
    uint64_t job_queue[JOB_QUEUE];
    int njobs_queued;
    uint64_t next_job;
    slfmd_frame *preview;

    cycle_mailbox mb;
    atomic_uint_fast64_t offers, newest_frame;
    atomic_bool have_frame;
    uint64_t taken_offers;      /* assembler only */
    uint64_t last_preview_ns;   /* assembler only */
    atomic_uint_fast64_t no_volume; /* cycles assembled while no reconstruction was possible */
};

int pipeline_item_reserve(float **buf, size_t *cap, size_t n)
{
    if (*cap >= n)
        return 0;
    float *nb = realloc(*buf, n * sizeof(float));
    if (!nb)
        return slfm_fail("pipeline: out of memory (%zu floats)", n);
    *buf = nb;
    *cap = n;
    return 0;
}

static void wake_assembler(pipeline *pl)
{
    uint64_t one = 1;
    ssize_t r = write(pl->efd, &one, sizeof one);
    (void)r;
}

/* ---- items ---- */

static void item_reset(pipeline_item *it)
{
    for (int k = 0; k < 2; k++) {
        slfmd_volume_unref(it->volume[k]);
        it->volume[k] = NULL;
    }
    json_decref(it->notes);
    it->notes = json_object();
    it->failed = false;
    it->error[0] = '\0';
    it->job = 0;
    it->nviews = it->view_h = it->view_w = 0;
}

static pipeline_item *take_item(pipeline *pl)
{
    /* lock held */
    return pl->nfree ? pl->pool[--pl->nfree] : NULL;
}

static void return_item(pipeline *pl, pipeline_item *it)
{
    item_reset(it);
    pthread_mutex_lock(&pl->lock);
    pl->pool[pl->nfree++] = it;
    pthread_cond_broadcast(&pl->cond);
    pthread_mutex_unlock(&pl->lock);
    wake_assembler(pl);
}

/* ---- routing ---- */

static bool applies(const stage_rt *s, const pipeline_item *it)
{
    switch (s->ops->role) {
    case STAGE_RECON_SERENET: return it->mode == SLFMD_MODE_SERENET || it->mode == SLFMD_MODE_BOTH;
    case STAGE_RECON_RL: return it->mode == SLFMD_MODE_RL || it->mode == SLFMD_MODE_BOTH;
    default: return true;
    }
}

/* The next stage after `from` that should run on the item (the publish stage at the end). Notes the
 * stages skipped. Lock not held. */
static int next_stage(pipeline *pl, pipeline_item *it, int from)
{
    int last = pl->nstages - 1;
    if (it->failed)
        return last;
    for (int i = from + 1; i < last; i++) {
        stage_rt *s = &pl->st[i];
        if (!applies(s, it))
            continue;
        if (it->job && s->ops->role == STAGE_REALIGN && it->nviews > 0)
            continue; /* an upload of views is already realigned */
        if (s->available)
            return i;
        atomic_fetch_add(&s->skipped, 1);
        char note[300];
        snprintf(note, sizeof note, "not applied: %.250s", s->reason);
        json_object_set_new(it->notes, s->name, json_string(note));
    }
    return last;
}

static void push(pipeline *pl, int stage, pipeline_item *it)
{
    pthread_mutex_lock(&pl->lock);
    item_fifo *q = &pl->st[stage].q;
    q->v[(q->head + q->len) % MAX_ITEMS] = it;
    q->len++; /* never full: a queue holds at most every item */
    pthread_cond_broadcast(&pl->cond);
    pthread_mutex_unlock(&pl->lock);
}

/* Pops for `stage`, waiting up to 200 ms; NULL on timeout or quit. */
static pipeline_item *pop(pipeline *pl, int stage)
{
    pthread_mutex_lock(&pl->lock);
    item_fifo *q = &pl->st[stage].q;
    if (q->len == 0 && !pl->quit) {
        struct timespec ts = slfm_ns_to_timespec(slfm_monotonic_ns() + 200000000u);
        pthread_cond_timedwait(&pl->cond, &pl->lock, &ts);
    }
    pipeline_item *it = NULL;
    if (q->len && !pl->quit) {
        it = q->v[q->head];
        q->head = (q->head + 1) % MAX_ITEMS;
        q->len--;
    }
    pthread_mutex_unlock(&pl->lock);
    return it;
}

static void record_done(pipeline *pl, stage_rt *s, double seconds)
{
    slfmd_hist_record(&s->hist, seconds);
    atomic_fetch_add(&s->processed, 1);
    pthread_mutex_lock(&pl->lock);
    s->times[s->ntimes++ % THROUGHPUT_WINDOW] = slfm_monotonic_ns();
    pthread_mutex_unlock(&pl->lock);
}

/* ---- stage threads ---- */

typedef struct {
    stage_rt *s;
} progress_ctx;

static int stage_progress(void *ctx, double done, double total, const char *what)
{
    stage_rt *s = ctx;
    slfmd_heartbeat_beat(s->hb);
    pthread_mutex_lock(&s->pl->lock);
    bool quit = s->pl->quit || s->pl->cancel; /* a shutdown's drain also stops a preparation (a PSF) */
    if (s->preparing && total > 0) {
        double f = done / total;
        s->progress = f;
        snprintf(s->progress_what, sizeof s->progress_what, "%s", what ? what : "");
        uint64_t now = slfm_monotonic_ns();
        if (f - s->progress_logged >= 0.1 || now - s->progress_logged_ns > 10000000000ull) {
            s->progress_logged = f;
            s->progress_logged_ns = now;
            log_info("pipeline: %s: preparing: %s %.0f%%", s->name, s->progress_what, 100 * f);
        }
    }
    pthread_mutex_unlock(&s->pl->lock);
    return quit ? 1 : 0;
}

/* Prepares the stage for the newest configuration; on its own thread, with nothing in its queue. */
static void prepare_stage(stage_rt *s, const slfm_progress *progress)
{
    pipeline *pl = s->pl;
    slfmd_config *cfg = malloc(sizeof *cfg);
    if (!cfg)
        return;
    pthread_mutex_lock(&pl->lock);
    unsigned gen = s->want_gen;
    *cfg = pl->cfg;
    char dir[SLFMD_PATH_MAX];
    snprintf(dir, sizeof dir, "%s", pl->state_dir);
    stage_setup su = {cfg, dir, pl->frame_h, pl->frame_w};
    s->preparing = true;
    s->available = false;
    s->progress = 0;
    s->progress_logged = 0;
    s->progress_logged_ns = slfm_monotonic_ns();
    snprintf(s->reason, sizeof s->reason, "preparing");
    pthread_mutex_unlock(&pl->lock);
    if (s->state && s->ops->release)
        s->ops->release(s->state);
    s->state = NULL;
    char why[256] = "";
    bool ok = false;
    double t0 = (double)slfm_monotonic_ns() / 1e9;
    if (s->ops->not_built)
        snprintf(why, sizeof why, "%s", s->ops->not_built);
    else if (!s->ops->prepare || s->ops->prepare(&s->state, &su, progress, why, sizeof why) == 0)
        ok = true;
    else if (!why[0])
        snprintf(why, sizeof why, "%s", slfm_error());
    pthread_mutex_lock(&pl->lock);
    s->have_gen = gen;
    s->preparing = false;
    s->available = ok;
    snprintf(s->reason, sizeof s->reason, "%s", ok ? "" : why);
    pthread_cond_broadcast(&pl->cond);
    pthread_mutex_unlock(&pl->lock);
    if (!ok && !s->ops->not_built)
        log_warn("pipeline: stage %s unavailable: %s", s->name, why);
    else if (ok && s->ops->prepare)
        log_info("pipeline: stage %s ready (%.1f s)", s->name, (double)slfm_monotonic_ns() / 1e9 - t0);
    free(cfg);
}

static void *stage_main(void *arg)
{
    stage_rt *s = arg;
    pipeline *pl = s->pl;
    uint32_t allowance = 10000;
    pthread_mutex_lock(&pl->lock);
    if (pl->configured)
        allowance = pl->cfg.watchdog.stall_ms;
    pthread_mutex_unlock(&pl->lock);
    s->hb = slfmd_heartbeat_register(pl->p.heartbeats, s->name, allowance);
    slfm_progress progress = {stage_progress, s};
    for (;;) {
        slfmd_heartbeat_beat(s->hb);
        pthread_mutex_lock(&pl->lock);
        bool quit = pl->quit;
        bool reprepare = s->want_gen != s->have_gen && s->q.len == 0;
        pthread_mutex_unlock(&pl->lock);
        if (quit)
            break;
        if (reprepare) {
            prepare_stage(s, &progress);
            continue;
        }
        pipeline_item *it = pop(pl, s->index);
        if (!it)
            continue;
        pthread_mutex_lock(&pl->lock);
        bool available = s->available;
        pthread_mutex_unlock(&pl->lock);
        if (!available) {
            /* It became unavailable after the item was routed here (a re-configuration). */
            atomic_fetch_add(&s->skipped, 1);
            if (!s->ops->optional) {
                it->failed = true;
                snprintf(it->error, sizeof it->error, "%s: %s", s->name, s->reason);
            }
            push(pl, next_stage(pl, it, s->index), it);
            continue;
        }
        uint64_t t0 = slfm_monotonic_ns();
        int rc = s->ops->run(s->state, it, &progress);
        double dt = (double)(slfm_monotonic_ns() - t0) / 1e9;
        if (rc < 0) {
            it->failed = true;
            if (!it->error[0])
                snprintf(it->error, sizeof it->error, "%s: %s", s->name, slfm_error());
            atomic_fetch_add(&s->failed, 1);
            pthread_mutex_lock(&pl->lock);
            bool cancelled = pl->cancel;
            pthread_mutex_unlock(&pl->lock);
            if (cancelled)
                log_info("pipeline: %s cancelled on %s %llu (shutting down)", s->name, it->job ? "job" : "cycle",
                         (unsigned long long)(it->job ? it->job : it->cycle));
            else
                log_warn("pipeline: %s failed on %s %llu: %s", s->name, it->job ? "job" : "cycle",
                         (unsigned long long)(it->job ? it->job : it->cycle), it->error);
        } else {
            record_done(pl, s, dt);
        }
        push(pl, next_stage(pl, it, s->index), it);
    }
    slfmd_heartbeat_unregister(s->hb);
    return NULL;
}

/* ---- publish ---- */

static void finish_job(pipeline *pl, pipeline_item *it, const uint64_t ids[2])
{
    pthread_mutex_lock(&pl->lock);
    job_rec *j = &pl->jobs[it->job % JOBS];
    if (j->info.id == it->job) {
        if (it->failed || (!ids[0] && !ids[1])) {
            j->info.state = SLFMD_JOB_FAILED;
            snprintf(j->info.message, sizeof j->info.message, "%.250s",
                     it->failed ? it->error : "no reconstruction stage was available for the requested mode");
        } else {
            j->info.state = SLFMD_JOB_DONE;
            int n = 0;
            for (int k = 0; k < 2; k++)
                if (ids[k])
                    j->info.volume_ids[n++] = ids[k];
        }
    }
    pthread_mutex_unlock(&pl->lock);
    counter_add(it->failed ? &pl->p.counters->jobs_failed : &pl->p.counters->jobs_done, 1);
}

static void publish_item(pipeline *pl, pipeline_item *it)
{
    uint64_t ids[2] = {0, 0};
    static const char *const modes[2] = {"serenet", "rl"};
    for (int k = 0; k < 2 && !it->failed; k++) {
        slfmd_volume *v = it->volume[k];
        if (!v)
            continue;
        v->id = atomic_fetch_add(pl->p.next_volume_id, 1);
        snprintf(v->mode, sizeof v->mode, "%s", modes[k]);
        v->created_unix_s = (double)slfm_realtime_ns() / 1e9;
        v->latency_ms = (double)(slfm_monotonic_ns() - it->t0_ns) / 1e6;
        json_t *frames = json_array();
        for (int t = 0; t < it->phases && !it->job; t++)
            json_array_append_new(frames, json_integer((json_int_t)it->meta[t].frame_id));
        json_object_set_new(v->metadata, "mode", json_string(modes[k]));
        if (it->job)
            json_object_set_new(v->metadata, "job", json_integer((json_int_t)it->job));
        else {
            json_object_set_new(v->metadata, "acquisition", json_integer((json_int_t)it->acquisition));
            json_object_set_new(v->metadata, "cycle", json_integer((json_int_t)it->cycle));
        }
        json_object_set_new(v->metadata, "frame_ids", frames);
        json_object_set(v->metadata, "stages", it->notes);
        if (k == 1)
            json_object_set_new(v->metadata, "rl_iterations", json_integer(it->rl_iterations));
        pthread_mutex_lock(&pl->lock);
        json_object_set_new(v->metadata, "optics_preset", json_string(pl->cfg.optics.preset));
        pthread_mutex_unlock(&pl->lock);
        slfmd_volume_store_put(pl->p.store, v);
        ids[k] = v->id;
        json_t *ev = json_pack("{s:I, s:s, s:[i,i,i], s:f, s:f}", "id", (json_int_t)v->id, "mode", v->mode, "shape",
                               v->nz, v->ny, v->nx, "latency_ms", v->latency_ms, "created", v->created_unix_s);
        if (it->job)
            json_object_set_new(ev, "job", json_integer((json_int_t)it->job));
        slfmd_event_bus_publish(pl->p.bus, SLFMD_EVENT_VOLUME_READY, ev);
        json_decref(ev);
        counter_add(&pl->p.counters->volumes_published[k], 1);
        if (pl->p.recorder && !it->job)
            recorder_write_volume(pl->p.recorder, v);
    }
    if (it->job)
        finish_job(pl, it, ids);
}

static void *publish_main(void *arg)
{
    stage_rt *s = arg;
    pipeline *pl = s->pl;
    s->hb = slfmd_heartbeat_register(pl->p.heartbeats, s->name, 10000);
    for (;;) {
        slfmd_heartbeat_beat(s->hb);
        pthread_mutex_lock(&pl->lock);
        bool quit = pl->quit;
        pthread_mutex_unlock(&pl->lock);
        if (quit)
            break;
        pipeline_item *it = pop(pl, s->index);
        if (!it)
            continue;
        uint64_t t0 = slfm_monotonic_ns();
        bool any = it->volume[0] || it->volume[1];
        publish_item(pl, it);
        if (any)
            record_done(pl, s, (double)(slfm_monotonic_ns() - t0) / 1e9);
        return_item(pl, it);
    }
    slfmd_heartbeat_unregister(s->hb);
    return NULL;
}

/* ---- assembler ---- */

static bool read_mailbox(pipeline *pl, cycle_desc *c)
{
    cycle_mailbox *m = &pl->mb;
    for (int tries = 0; tries < 100; tries++) {
        uint64_t v1 = atomic_load_explicit(&m->ver, memory_order_acquire);
        if (v1 == 0)
            return false;
        if (v1 & 1)
            continue;
        c->acquisition = atomic_load_explicit(&m->acquisition, memory_order_relaxed);
        c->cycle = atomic_load_explicit(&m->cycle, memory_order_relaxed);
        c->galvo_epoch = (uint32_t)atomic_load_explicit(&m->epoch, memory_order_relaxed);
        c->phases = (int)atomic_load_explicit(&m->phases, memory_order_relaxed);
        c->last_arrival_ns = atomic_load_explicit(&m->last_arrival, memory_order_relaxed);
        for (int t = 0; t < c->phases && t < SCAN_MAX_PHASES; t++) {
            c->seq[t] = atomic_load_explicit(&m->seq[t], memory_order_relaxed);
            c->slot[t] = (uint32_t)atomic_load_explicit(&m->slot[t], memory_order_relaxed);
        }
        atomic_thread_fence(memory_order_acquire);
        if (atomic_load_explicit(&m->ver, memory_order_relaxed) == v1)
            return true;
    }
    return false;
}

void pipeline_offer_cycle(pipeline *pl, const cycle_desc *c)
{
    cycle_mailbox *m = &pl->mb;
    uint64_t v = atomic_load_explicit(&m->ver, memory_order_relaxed);
    atomic_store_explicit(&m->ver, v + 1, memory_order_relaxed);
    atomic_thread_fence(memory_order_release);
    atomic_store_explicit(&m->acquisition, c->acquisition, memory_order_relaxed);
    atomic_store_explicit(&m->cycle, c->cycle, memory_order_relaxed);
    atomic_store_explicit(&m->epoch, c->galvo_epoch, memory_order_relaxed);
    atomic_store_explicit(&m->phases, (uint64_t)c->phases, memory_order_relaxed);
    atomic_store_explicit(&m->last_arrival, c->last_arrival_ns, memory_order_relaxed);
    for (int t = 0; t < c->phases; t++) {
        atomic_store_explicit(&m->seq[t], c->seq[t], memory_order_relaxed);
        atomic_store_explicit(&m->slot[t], c->slot[t], memory_order_relaxed);
    }
    atomic_store_explicit(&m->ver, v + 2, memory_order_release);
    atomic_fetch_add(&pl->offers, 1);
    wake_assembler(pl);
}

void pipeline_offer_frame(pipeline *pl, uint64_t seq)
{
    atomic_store_explicit(&pl->newest_frame, seq, memory_order_relaxed);
    atomic_store_explicit(&pl->have_frame, true, memory_order_release);
}

static void to_float(const void *src, slfm_pixel_format f, size_t n, float *dst)
{
    if (f == SLFM_PIXEL_MONO8) {
        const uint8_t *s = src;
        for (size_t i = 0; i < n; i++)
            dst[i] = s[i];
    } else {
        const uint16_t *s = src;
        for (size_t i = 0; i < n; i++)
            dst[i] = s[i];
    }
}

static void make_preview(pipeline *pl)
{
    if (!atomic_load_explicit(&pl->have_frame, memory_order_acquire))
        return;
    uint64_t now = slfm_monotonic_ns();
    if (now - pl->last_preview_ns < PREVIEW_INTERVAL_NS)
        return;
    uint64_t seq = atomic_load_explicit(&pl->newest_frame, memory_order_relaxed);
    size_t slot;
    if (ring_pin(pl->ring, seq, &slot) < 0)
        return;
    const ring_frame_meta *m = ring_meta(pl->ring, slot);
    slfmd_frame *f = m->status == SLFM_FRAME_OK ? slfmd_frame_new(m->frame_id, (int)m->height, (int)m->width) : NULL;
    if (f) {
        size_t n = (size_t)m->width * m->height;
        const void *data = ring_slot_data(pl->ring, slot);
        if (m->format == SLFM_PIXEL_MONO8)
            for (size_t i = 0; i < n; i++)
                f->pixels[i] = ((const uint8_t *)data)[i];
        else
            memcpy(f->pixels, data, n * 2);
        f->scan_index = m->scan_index;
        f->timestamp_unix_s = (double)m->host_realtime_ns / 1e9;
    }
    ring_unpin(pl->ring, slot);
    if (!f)
        return;
    pl->last_preview_ns = now;
    pthread_mutex_lock(&pl->lock);
    slfmd_frame *old = pl->preview;
    pl->preview = f;
    pthread_mutex_unlock(&pl->lock);
    slfmd_frame_unref(old);
}

/* Pins and converts a cycle into an item. Returns 0, or -1 if a frame was already reclaimed. */
static int assemble(pipeline *pl, const cycle_desc *c, pipeline_item *it)
{
    size_t slots[SCAN_MAX_PHASES];
    int pinned = 0, rc = 0;
    for (; pinned < c->phases; pinned++)
        if (ring_pin(pl->ring, c->seq[pinned], &slots[pinned]) < 0) {
            rc = -1;
            break;
        }
    if (rc == 0) {
        const ring_frame_meta *m0 = ring_meta(pl->ring, slots[0]);
        size_t n = (size_t)m0->width * m0->height;
        it->phases = c->phases;
        it->frame_h = (int)m0->height;
        it->frame_w = (int)m0->width;
        if (pipeline_item_reserve(&it->frames, &it->frames_cap, n * (size_t)c->phases) < 0) {
            rc = -2;
        } else {
            for (int t = 0; t < c->phases; t++) {
                const ring_frame_meta *m = ring_meta(pl->ring, slots[t]);
                if (m->width != m0->width || m->height != m0->height) {
                    rc = -2;
                    break;
                }
                it->meta[t] = *m;
                to_float(ring_slot_data(pl->ring, slots[t]), m->format, n, it->frames + (size_t)t * n);
            }
        }
    }
    for (int t = 0; t < pinned; t++)
        ring_unpin(pl->ring, slots[t]);
    return rc == -1 ? -1 : rc < 0 ? -2 : 0;
}

static bool can_reconstruct_locked(pipeline *pl, slfmd_mode mode, bool from_views, const char **why)
{
    bool realign = false, serenet = false, rl = false;
    const char *r_realign = "no realign stage", *r_serenet = "no SeReNet stage", *r_rl = "no RL stage";
    for (int i = 1; i < pl->nstages - 1; i++) {
        stage_rt *s = &pl->st[i];
        switch (s->ops->role) {
        case STAGE_REALIGN:
            realign |= s->available;
            r_realign = s->reason;
            break;
        case STAGE_RECON_SERENET:
            serenet |= s->available;
            r_serenet = s->reason;
            break;
        case STAGE_RECON_RL:
            rl |= s->available;
            r_rl = s->reason;
            break;
        default:
            break;
        }
    }
    if (!realign && !from_views) {
        if (why)
            *why = r_realign;
        return false;
    }
    bool want_s = mode == SLFMD_MODE_SERENET || mode == SLFMD_MODE_BOTH || mode == SLFMD_MODE_AUTO;
    bool want_r = mode == SLFMD_MODE_RL || mode == SLFMD_MODE_BOTH;
    if ((want_s && serenet) || (want_r && rl))
        return true;
    if (why)
        *why = want_s ? r_serenet : r_rl;
    return false;
}

bool pipeline_can_reconstruct(pipeline *pl, slfmd_mode mode, const char **why)
{
    pthread_mutex_lock(&pl->lock);
    bool ok = can_reconstruct_locked(pl, mode, false, why);
    pthread_mutex_unlock(&pl->lock);
    return ok;
}

/* Starts a queued upload if an item is free; lock held on entry and exit. */
static void dispatch_job(pipeline *pl)
{
    if (pl->njobs_queued == 0 || pl->nfree == 0)
        return;
    uint64_t id = pl->job_queue[0];
    memmove(pl->job_queue, pl->job_queue + 1, sizeof pl->job_queue[0] * (size_t)(--pl->njobs_queued));
    job_rec *j = &pl->jobs[id % JOBS];
    if (j->info.id != id)
        return;
    pipeline_item *it = take_item(pl);
    j->info.state = SLFMD_JOB_RUNNING;
    slfmd_stack st = j->stack;
    memset(&j->stack, 0, sizeof j->stack);
    it->job = id;
    it->mode = j->req.mode;
    it->rl_iterations = j->req.rl_iterations ? j->req.rl_iterations : pl->cfg.acquisition.rl_iterations;
    it->t0_ns = slfm_monotonic_ns();
    pthread_mutex_unlock(&pl->lock);
    size_t plane = (size_t)st.height * st.width;
    int rc;
    if (st.kind == SLFMD_STACK_FRAMES) {
        it->phases = st.pages;
        it->frame_h = st.height;
        it->frame_w = st.width;
        rc = pipeline_item_reserve(&it->frames, &it->frames_cap, plane * (size_t)st.pages);
        if (rc == 0)
            memcpy(it->frames, st.data, plane * (size_t)st.pages * sizeof(float));
        for (int t = 0; t < st.pages && t < SCAN_MAX_PHASES; t++) {
            memset(&it->meta[t], 0, sizeof it->meta[t]);
            it->meta[t].scan_index = t;
            it->meta[t].frame_id = SLFM_FRAME_ID_UNKNOWN;
        }
    } else {
        it->nviews = st.pages;
        it->view_h = st.height;
        it->view_w = st.width;
        rc = pipeline_item_reserve(&it->views, &it->views_cap, plane * (size_t)st.pages);
        if (rc == 0)
            memcpy(it->views, st.data, plane * (size_t)st.pages * sizeof(float));
    }
    if (st.metadata)
        json_object_set(it->notes, "upload_metadata", st.metadata);
    slfmd_stack_free(&st);
    if (rc < 0) {
        it->failed = true;
        snprintf(it->error, sizeof it->error, "%s", slfm_error());
    }
    push(pl, next_stage(pl, it, 0), it);
    pthread_mutex_lock(&pl->lock);
}

static void *assembler_main(void *arg)
{
    stage_rt *s = arg;
    pipeline *pl = s->pl;
    s->hb = slfmd_heartbeat_register(pl->p.heartbeats, "assemble", 10000);
    uint64_t taken_ver = 0;
    uint64_t last_acq = 0, last_cycle = UINT64_MAX;
    for (;;) {
        slfmd_heartbeat_beat(s->hb);
        struct pollfd pfd = {pl->efd, POLLIN, 0};
        if (poll(&pfd, 1, 100) > 0) {
            uint64_t n;
            ssize_t r = read(pl->efd, &n, sizeof n);
            (void)r;
        }
        pthread_mutex_lock(&pl->lock);
        if (pl->quit) {
            pthread_mutex_unlock(&pl->lock);
            break;
        }
        if (pl->ring_swap) {
            pl->ring = pl->next_ring;
            pl->ring_swap = false;
            pthread_cond_broadcast(&pl->cond);
        }
        dispatch_job(pl);
        pthread_mutex_unlock(&pl->lock);
        make_preview(pl);

        cycle_desc c;
        uint64_t ver = atomic_load_explicit(&pl->mb.ver, memory_order_acquire);
        if (ver == taken_ver || !read_mailbox(pl, &c))
            continue;
        if (c.acquisition == last_acq && c.cycle == last_cycle)
            continue;
        pthread_mutex_lock(&pl->lock);
        pipeline_item *it = take_item(pl);
        slfmd_mode mode = pl->mode;
        int iters = pl->rl_iterations;
        pthread_mutex_unlock(&pl->lock);
        if (!it)
            continue; /* every item in flight: the newest cycle is taken when one returns */
        taken_ver = ver;
        last_acq = c.acquisition;
        last_cycle = c.cycle;
        uint64_t offers = atomic_load(&pl->offers);
        if (offers - pl->taken_offers > 1)
            counter_add(&pl->p.counters->cycles_superseded, offers - pl->taken_offers - 1);
        pl->taken_offers = offers;

        /* The galvo must have confirmed the cycle's positions (all its frames share one epoch). */
        uint64_t t_wait = slfm_monotonic_ns();
        galvo_verdict v;
        while ((v = galvo_monitor_check(pl->p.monitor, c.galvo_epoch, c.last_arrival_ns)) == GALVO_PENDING &&
               slfm_monotonic_ns() - t_wait < VERIFY_WAIT_NS) {
            slfmd_heartbeat_beat(s->hb);
            struct timespec ts = {0, 1000000};
            nanosleep(&ts, NULL);
        }
        if (v != GALVO_VERIFIED) {
            counter_add(&pl->p.counters->cycles_dropped[CYCLE_DROP_UNVERIFIED], 1);
            return_item(pl, it);
            continue;
        }
        /* Without a stage that can make a volume, converting the frames would only cost memory
         * bandwidth the recorder needs: count the cycle and let it go. */
        pthread_mutex_lock(&pl->lock);
        bool possible = can_reconstruct_locked(pl, mode, false, NULL);
        pthread_mutex_unlock(&pl->lock);
        if (!possible) {
            counter_add(&pl->p.counters->cycles_live, 1);
            atomic_fetch_add(&pl->no_volume, 1);
            return_item(pl, it);
            continue;
        }
        uint64_t t0 = slfm_monotonic_ns();
        int rc = assemble(pl, &c, it);
        if (rc == -1) {
            counter_add(&pl->p.counters->cycles_dropped[CYCLE_DROP_LIVE_OVERWRITTEN], 1);
            return_item(pl, it);
            continue;
        }
        if (rc < 0) {
            atomic_fetch_add(&s->failed, 1);
            return_item(pl, it);
            continue;
        }
        record_done(pl, s, (double)(slfm_monotonic_ns() - t0) / 1e9);
        counter_add(&pl->p.counters->cycles_live, 1);
        it->acquisition = c.acquisition;
        it->cycle = c.cycle;
        it->mode = mode;
        it->rl_iterations = iters;
        it->t0_ns = c.last_arrival_ns;
        push(pl, next_stage(pl, it, 0), it);
    }
    slfmd_heartbeat_unregister(s->hb);
    return NULL;
}

/* ---- lifecycle ---- */

int pipeline_create(const pipeline_params *p, pipeline **out)
{
    *out = NULL;
    pipeline *pl = calloc(1, sizeof *pl);
    if (!pl)
        return slfm_fail("pipeline: out of memory");
    pl->p = *p;
    pl->ring = p->ring;
    const stage_ops *const *ops = p->stages ? p->stages : pipeline_default_stages;
    int n = 0;
    while (ops[n])
        n++;
    if (n + 2 > MAX_STAGES) {
        free(pl);
        return slfm_fail("pipeline: too many stages");
    }
    pl->nstages = n + 2;
    for (int i = 0; i < pl->nstages; i++) {
        stage_rt *s = &pl->st[i];
        s->pl = pl;
        s->index = i;
        s->ops = i == 0 || i == n + 1 ? NULL : ops[i - 1];
        s->name = i == 0 ? "assemble" : i == n + 1 ? "publish" : s->ops->name;
        s->available = s->ops == NULL;
        snprintf(s->reason, sizeof s->reason, "%s",
                 s->ops ? (s->ops->not_built ? s->ops->not_built : "not configured yet") : "");
        slfmd_hist_init(&s->hist);
        atomic_init(&s->processed, 0);
        atomic_init(&s->failed, 0);
        atomic_init(&s->skipped, 0);
    }
    pl->efd = eventfd(0, EFD_CLOEXEC | EFD_NONBLOCK);
    if (pl->efd < 0) {
        free(pl);
        return slfm_fail_errno("pipeline: eventfd");
    }
    pthread_mutex_init(&pl->lock, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&pl->cond, &ca);
    pthread_condattr_destroy(&ca);
    atomic_init(&pl->mb.ver, 0);
    atomic_init(&pl->offers, 0);
    atomic_init(&pl->newest_frame, 0);
    atomic_init(&pl->have_frame, false);
    atomic_init(&pl->no_volume, 0);
    pl->mode = SLFMD_MODE_SERENET;
    pl->rl_iterations = 10;
    pl->next_job = 1;
    pl->nitems = 3;
    for (int i = 0; i < MAX_ITEMS; i++)
        pl->items[i].notes = json_object();
    for (int i = 0; i < pl->nitems; i++)
        pl->pool[pl->nfree++] = &pl->items[i];
    for (int i = 0; i < pl->nstages; i++) {
        stage_rt *s = &pl->st[i];
        void *(*fn)(void *) = i == 0 ? assembler_main : i == pl->nstages - 1 ? publish_main : stage_main;
        int rc = pthread_create(&s->thread, NULL, fn, s);
        if (rc != 0) {
            pipeline_free(pl);
            errno = rc;
            return slfm_fail_errno("pipeline: thread");
        }
        s->started = true;
    }
    *out = pl;
    return 0;
}

void pipeline_free(pipeline *pl)
{
    if (!pl)
        return;
    pthread_mutex_lock(&pl->lock);
    pl->quit = true;
    pthread_cond_broadcast(&pl->cond);
    pthread_mutex_unlock(&pl->lock);
    wake_assembler(pl);
    for (int i = 0; i < pl->nstages; i++)
        if (pl->st[i].started)
            pthread_join(pl->st[i].thread, NULL);
    for (int i = 0; i < pl->nstages; i++)
        if (pl->st[i].ops && pl->st[i].state && pl->st[i].ops->release)
            pl->st[i].ops->release(pl->st[i].state);
    for (int i = 0; i < MAX_ITEMS; i++) {
        pipeline_item *it = &pl->items[i];
        for (int k = 0; k < 2; k++)
            slfmd_volume_unref(it->volume[k]);
        json_decref(it->notes);
        free(it->frames);
        free(it->views);
    }
    for (int j = 0; j < JOBS; j++)
        slfmd_stack_free(&pl->jobs[j].stack);
    slfmd_frame_unref(pl->preview);
    close(pl->efd);
    pthread_mutex_destroy(&pl->lock);
    pthread_cond_destroy(&pl->cond);
    free(pl);
}

void pipeline_configure(pipeline *pl, const slfmd_config *cfg, const char *state_dir, int frame_h, int frame_w)
{
    pthread_mutex_lock(&pl->lock);
    pl->cfg = *cfg;
    pl->configured = true;
    pl->frame_h = frame_h;
    pl->frame_w = frame_w;
    snprintf(pl->state_dir, sizeof pl->state_dir, "%s", state_dir);
    for (int i = 1; i < pl->nstages - 1; i++) {
        pl->st[i].want_gen++;
        pl->st[i].available = false;
        pl->st[i].preparing = true;
        snprintf(pl->st[i].reason, sizeof pl->st[i].reason, "preparing");
    }
    /* Items: the pool size follows the configuration (only while every item is home). */
    int want = (int)cfg->pipeline.items;
    if (want > MAX_ITEMS)
        want = MAX_ITEMS;
    if (pl->nfree == pl->nitems && want != pl->nitems) {
        pl->nitems = want;
        pl->nfree = 0;
        for (int i = 0; i < want; i++)
            pl->pool[pl->nfree++] = &pl->items[i];
    }
    pl->mode = slfmd_mode_resolve_auto(cfg, cfg->acquisition.default_mode);
    pl->rl_iterations = cfg->acquisition.rl_iterations;
    pthread_cond_broadcast(&pl->cond);
    pthread_mutex_unlock(&pl->lock);
}

void pipeline_wait_prepared(pipeline *pl, double timeout_s)
{
    uint64_t deadline = slfm_monotonic_ns() + (uint64_t)(timeout_s * 1e9);
    pthread_mutex_lock(&pl->lock);
    for (;;) {
        bool pending = false;
        for (int i = 1; i < pl->nstages - 1; i++)
            pending |= pl->st[i].want_gen != pl->st[i].have_gen || pl->st[i].preparing;
        if (!pending || pl->quit || slfm_monotonic_ns() > deadline)
            break;
        struct timespec ts = slfm_ns_to_timespec(slfm_monotonic_ns() + 50000000u);
        pthread_cond_timedwait(&pl->cond, &pl->lock, &ts);
    }
    pthread_mutex_unlock(&pl->lock);
}

void pipeline_set_ring(pipeline *pl, ring *r)
{
    /* The assembler takes it between two loop turns, so it never holds the old ring afterwards. */
    pthread_mutex_lock(&pl->lock);
    pl->next_ring = r;
    pl->ring_swap = true;
    atomic_store(&pl->have_frame, false);
    pthread_mutex_unlock(&pl->lock);
    wake_assembler(pl);
    pthread_mutex_lock(&pl->lock);
    while (pl->ring_swap && !pl->quit)
        pthread_cond_wait(&pl->cond, &pl->lock);
    pthread_mutex_unlock(&pl->lock);
}

void pipeline_set_mode(pipeline *pl, slfmd_mode mode, int rl_iterations)
{
    pthread_mutex_lock(&pl->lock);
    pl->mode = mode == SLFMD_MODE_AUTO ? SLFMD_MODE_SERENET : mode;
    pl->rl_iterations = rl_iterations;
    pthread_mutex_unlock(&pl->lock);
}

void pipeline_drain(pipeline *pl, void (*beat)(void *ctx), void *beat_ctx, double cancel_after_s)
{
    uint64_t deadline = slfm_monotonic_ns() + (uint64_t)(cancel_after_s * 1e9);
    pthread_mutex_lock(&pl->lock);
    while (pl->nfree < pl->nitems && !pl->quit) {
        if (cancel_after_s >= 0 && !pl->cancel && slfm_monotonic_ns() >= deadline) {
            pl->cancel = true;
            log_info("pipeline: cancelling the reconstructions still in flight (%d items)", pl->nitems - pl->nfree);
        }
        struct timespec ts = slfm_ns_to_timespec(slfm_monotonic_ns() + 200000000u);
        pthread_cond_timedwait(&pl->cond, &pl->lock, &ts);
        if (beat) {
            pthread_mutex_unlock(&pl->lock);
            beat(beat_ctx);
            pthread_mutex_lock(&pl->lock);
        }
    }
    pl->cancel = false;
    pthread_mutex_unlock(&pl->lock);
}

int pipeline_submit(pipeline *pl, slfmd_stack *stack, const slfmd_reconstruct_request *req, uint64_t *job_id,
                    slfmd_api_error *err)
{
    pthread_mutex_lock(&pl->lock);
    int phases = pl->cfg.optics.scan * pl->cfg.optics.scan;
    slfmd_stack_kind kind = stack->kind;
    if (kind == SLFMD_STACK_AUTO)
        kind = stack->pages == phases ? SLFMD_STACK_FRAMES : SLFMD_STACK_VIEWS;
    int nn = pl->cfg.optics.nnum * pl->cfg.optics.nnum;
    int rc = 0;
    const char *why = NULL;
    if (kind == SLFMD_STACK_FRAMES && stack->pages != phases)
        rc = slfmd_api_fail(err, SLFMD_ERR_INVALID, "wrong_page_count", "kind",
                            "kind=frames needs the %d frames of one scan cycle, got %d pages", phases, stack->pages);
    else if (kind == SLFMD_STACK_VIEWS && stack->pages != nn)
        rc = slfmd_api_fail(err, SLFMD_ERR_INVALID, "wrong_page_count", "kind",
                            "kind=views needs all %d views (nnum %d squared), got %d pages", nn, pl->cfg.optics.nnum,
                            stack->pages);
    else if (kind == SLFMD_STACK_FRAMES && pl->frame_h && (stack->height != pl->frame_h || stack->width != pl->frame_w))
        rc = slfmd_api_fail(err, SLFMD_ERR_INVALID, "wrong_frame_size", "", "frames of %dx%d do not match the camera's %dx%d",
                            stack->width, stack->height, pl->frame_w, pl->frame_h);
    else if (!can_reconstruct_locked(pl, req->mode, kind == SLFMD_STACK_VIEWS, &why))
        rc = slfmd_api_fail(err, SLFMD_ERR_UNAVAILABLE, "stage_unavailable", "mode", "cannot reconstruct: %s", why);
    else if (pl->njobs_queued == JOB_QUEUE)
        rc = slfmd_api_fail(err, SLFMD_ERR_UNAVAILABLE, "queue_full", "",
                            "%d reconstructions are already queued; retry later", JOB_QUEUE);
    if (rc == 0) {
        uint64_t id = pl->next_job++;
        job_rec *j = &pl->jobs[id % JOBS];
        slfmd_stack_free(&j->stack);
        memset(j, 0, sizeof *j);
        j->info.id = id;
        j->info.state = SLFMD_JOB_QUEUED;
        j->stack = *stack;
        j->stack.kind = kind;
        j->req = *req;
        memset(stack, 0, sizeof *stack);
        pl->job_queue[pl->njobs_queued++] = id;
        *job_id = id;
    }
    pthread_mutex_unlock(&pl->lock);
    if (rc == 0)
        wake_assembler(pl);
    return rc;
}

int pipeline_job(pipeline *pl, uint64_t id, slfmd_job_info *out, slfmd_api_error *err)
{
    pthread_mutex_lock(&pl->lock);
    job_rec *j = &pl->jobs[id % JOBS];
    bool found = id && j->info.id == id;
    if (found)
        *out = j->info;
    pthread_mutex_unlock(&pl->lock);
    if (!found)
        return slfmd_api_fail(err, SLFMD_ERR_NOT_FOUND, "job_not_found", "", "job %llu does not exist or expired",
                              (unsigned long long)id);
    return 0;
}

slfmd_frame *pipeline_latest_frame(pipeline *pl)
{
    pthread_mutex_lock(&pl->lock);
    slfmd_frame *f = slfmd_frame_ref(pl->preview);
    pthread_mutex_unlock(&pl->lock);
    return f;
}

static double throughput_locked(const stage_rt *s)
{
    unsigned n = s->ntimes < THROUGHPUT_WINDOW ? s->ntimes : THROUGHPUT_WINDOW;
    if (n < 2)
        return 0;
    uint64_t newest = s->times[(s->ntimes - 1) % THROUGHPUT_WINDOW];
    uint64_t oldest = s->times[(s->ntimes - n) % THROUGHPUT_WINDOW];
    /* A stage that stopped working has no current throughput. */
    if (slfm_monotonic_ns() - newest > 5000000000ull || newest == oldest)
        return 0;
    return (double)(n - 1) / ((double)(newest - oldest) / 1e9);
}

json_t *pipeline_json(pipeline *pl)
{
    json_t *stages = json_object();
    pthread_mutex_lock(&pl->lock);
    for (int i = 0; i < pl->nstages; i++) {
        stage_rt *s = &pl->st[i];
        json_t *o = json_pack("{s:s, s:I, s:I, s:I, s:i, s:f, s:o}", "state",
                              s->available ? "ok" : s->preparing ? "preparing" : "unavailable",
                              "processed", (json_int_t)atomic_load(&s->processed), "failed",
                              (json_int_t)atomic_load(&s->failed), "skipped", (json_int_t)atomic_load(&s->skipped),
                              "queue", (int)s->q.len, "throughput_hz", throughput_locked(s), "latency_ms",
                              slfmd_hist_summary_json(&s->hist));
        if (s->preparing)
            json_object_set_new(o, "progress", json_pack("{s:s, s:f}", "what", s->progress_what, "fraction", s->progress));
        else if (!s->available)
            json_object_set_new(o, "reason", json_string(s->reason));
        if (s->ops)
            json_object_set_new(o, "optional", json_boolean(s->ops->optional));
        json_object_set_new(stages, s->name, o);
    }
    const char *why = NULL;
    bool possible = can_reconstruct_locked(pl, pl->mode, false, &why);
    json_t *o = json_pack("{s:o, s:i, s:i, s:s, s:b, s:I, s:i}", "stages", stages, "items", pl->nitems, "in_flight",
                          pl->nitems - pl->nfree, "mode", slfmd_mode_name(pl->mode), "volumes_possible", possible,
                          "cycles_without_volume", (json_int_t)atomic_load(&pl->no_volume), "jobs_queued",
                          pl->njobs_queued);
    if (!possible)
        json_object_set_new(o, "volumes_unavailable_because", json_string(why ? why : ""));
    pthread_mutex_unlock(&pl->lock);
    return o;
}

json_t *pipeline_latency_json(pipeline *pl)
{
    json_t *o = json_object();
    for (int i = 0; i < pl->nstages; i++)
        json_object_set_new(o, pl->st[i].name, slfmd_hist_summary_json(&pl->st[i].hist));
    return o;
}

void pipeline_metrics(pipeline *pl, slfmd_metrics_sink *sink)
{
    for (int i = 0; i < pl->nstages; i++) {
        stage_rt *s = &pl->st[i];
        char labels[64];
        snprintf(labels, sizeof labels, "stage=\"%s\"", s->name);
        slfmd_hist_export(&s->hist, sink, "slfm_stage_latency_seconds", "Time per item in each pipeline stage",
                          labels);
        slfmd_metric_counter(sink, "slfm_stage_items_total", "Items each stage completed", labels,
                             (double)atomic_load(&s->processed));
        slfmd_metric_counter(sink, "slfm_stage_failures_total", "Items each stage failed", labels,
                             (double)atomic_load(&s->failed));
        slfmd_metric_gauge(sink, "slfm_stage_available", "1 if the stage can run", labels, s->available ? 1 : 0);
    }
    pthread_mutex_lock(&pl->lock);
    slfmd_metric_gauge(sink, "slfm_pipeline_items_in_flight", "Pipeline items in use", NULL, pl->nitems - pl->nfree);
    pthread_mutex_unlock(&pl->lock);
}
