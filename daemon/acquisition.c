/* The acquisition and trigger threads (see acquisition.h). */
#include "daemon/acquisition.h"

#include "daemon/log.h"
#include "drivers/clock.h"
#include "recon/error.h"

#include <errno.h>
#include <math.h>
#include <stdarg.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define EDGE_QUEUE 1024 /* trigger times from the trigger thread */
#define ANCHOR_TIMEOUT_NS 1500000000ull
#define ANCHOR_ATTEMPTS 3

enum { TRIG_RUN, TRIG_PAUSE_REQ, TRIG_PAUSED, TRIG_QUIT };

struct acquisition {
    acq_params p;
    slfm_camera *cam;
    slfm_gpio *gpio;
    scan_sync *sync;
    uint64_t period_ns;

    pthread_t thread, trigger_thread;
    bool thread_started, trigger_started;
    atomic_bool stop_requested;
    atomic_bool resync_requested;
    char resync_why[256];
    pthread_mutex_t why_lock;

    /* Producer state (acquisition thread). */
    unsigned in_camera;
    uint64_t frames;             /* delivered in this acquisition */
    uint64_t started_ns, last_frame_ns;
    bool in_timeout, fatal;
    uint32_t epoch;
    uint64_t rec_cycle;
    bool rec_cycle_on;
    size_t high_water;
    bool was_anchored;

    /* Trigger thread <-> acquisition thread. */
    atomic_int trig_state;
    atomic_bool anchor_seen;     /* the sync anchored on a frame since the last (re)start */
    atomic_bool trigger_unanswered;
    uint64_t edges[EDGE_QUEUE];
    atomic_size_t edge_head, edge_tail;

    /* Snapshot for status (other threads). */
    pthread_mutex_t snap_lock;
    scan_sync_counters sync_snap;
    uint64_t frames_snap;
    uint64_t resyncs;
};

static void event(acquisition *a, acq_event ev, const char *fmt, ...) SLFM_PRINTF(3, 4);
static void event(acquisition *a, acq_event ev, const char *fmt, ...)
{
    char msg[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    if (a->p.cb.event)
        a->p.cb.event(a->p.cb.ctx, ev, msg);
}

/* ---- edges ---- */

static void push_trigger_edge(acquisition *a, uint64_t t)
{
    size_t tail = atomic_load_explicit(&a->edge_tail, memory_order_relaxed);
    size_t head = atomic_load_explicit(&a->edge_head, memory_order_acquire);
    if (tail - head >= EDGE_QUEUE) {
        counter_add(&a->p.counters->trigger_edges_dropped, 1);
        return;
    }
    a->edges[tail % EDGE_QUEUE] = t;
    atomic_store_explicit(&a->edge_tail, tail + 1, memory_order_release);
}

/* Feeds pending edges to the sync: trigger times (external master) or exposure starts (camera master). */
static void drain_edges(acquisition *a, bool feed)
{
    if (a->p.cfg.sync.master == SCAN_MASTER_EXTERNAL) {
        size_t head = atomic_load_explicit(&a->edge_head, memory_order_relaxed);
        size_t tail = atomic_load_explicit(&a->edge_tail, memory_order_acquire);
        for (; head != tail; head++)
            if (feed)
                scan_sync_edge(a->sync, a->edges[head % EDGE_QUEUE]);
        atomic_store_explicit(&a->edge_head, head, memory_order_release);
        return;
    }
    if (!a->gpio || slfm_gpio_event_fd(a->gpio) < 0)
        return;
    slfm_gpio_event ev[32];
    int n;
    while ((n = slfm_gpio_read_events(a->gpio, ev, 32, 0)) > 0)
        for (int i = 0; i < n && feed; i++)
            if (ev[i].active)
                scan_sync_edge(a->sync, ev[i].timestamp_ns);
}

/* ---- trigger thread ---- */

/* One trigger pulse. The camera exposes from the rising edge and the galvo steps on the falling
 * one, so the pulse must outlast the exposure: with the camera's exposure-active output wired, the
 * trigger is released trigger_margin_us after the exposure's end edge (or when that edge is overdue:
 * the camera ignored the trigger); without it, after exposure + margin. */
static void pulse(acquisition *a)
{
    uint64_t t;
    if (slfm_gpio_set_trigger(a->gpio, true, &t) < 0) {
        log_err("trigger: %s", slfm_error());
        return;
    }
    push_trigger_edge(a, t);
    counter_add(&a->p.counters->trigger_pulses, 1);
    uint64_t exposure = (uint64_t)llround(a->p.cfg.camera.exposure_us * 1e3);
    uint64_t margin = (uint64_t)llround(a->p.cfg.sync.trigger_margin_us * 1e3);
    uint64_t release = t + exposure + margin;
    if (slfm_gpio_event_fd(a->gpio) >= 0) {
        uint64_t deadline = t + 2 * exposure + margin + 100000000ull;
        bool rose = false, fell = false;
        while (!fell && slfm_monotonic_ns() < deadline) {
            slfm_gpio_event ev[8];
            int n = slfm_gpio_read_events(a->gpio, ev, 8, 2);
            for (int i = 0; i < n; i++) {
                if (ev[i].active && ev[i].timestamp_ns >= t)
                    rose = true;
                else if (!ev[i].active && rose) {
                    fell = true;
                    release = ev[i].timestamp_ns + margin;
                }
            }
        }
    }
    slfm_sleep_until_ns(release);
    slfm_gpio_set_trigger(a->gpio, false, NULL);
}

static void *trigger_main(void *arg)
{
    acquisition *a = arg;
    slfmd_heartbeat *hb = slfmd_heartbeat_register(a->p.heartbeats, "trigger", a->p.cfg.watchdog.stall_ms);
    bool handshake = true;
    uint64_t last = 0;
    for (;;) {
        slfmd_heartbeat_beat(hb);
        int st = atomic_load(&a->trig_state);
        if (st == TRIG_QUIT)
            break;
        if (st == TRIG_PAUSE_REQ || st == TRIG_PAUSED) {
            atomic_store(&a->trig_state, TRIG_PAUSED);
            slfm_sleep_until_ns(slfm_monotonic_ns() + 2000000);
            handshake = true;
            continue;
        }
        if (handshake) {
            /* One trigger, then wait for its frame: the anchor of the scan. */
            atomic_store(&a->anchor_seen, false);
            pulse(a);
            last = slfm_monotonic_ns();
            uint64_t deadline = last + ANCHOR_TIMEOUT_NS;
            while (!atomic_load(&a->anchor_seen) && atomic_load(&a->trig_state) == TRIG_RUN &&
                   slfm_monotonic_ns() < deadline) {
                slfmd_heartbeat_beat(hb);
                slfm_sleep_until_ns(slfm_monotonic_ns() + 500000);
            }
            if (atomic_load(&a->trig_state) != TRIG_RUN)
                continue;
            if (!atomic_load(&a->anchor_seen)) {
                /* The galvo stepped on that trigger although no frame came: re-home and retry. */
                atomic_store(&a->trigger_unanswered, true);
                atomic_store(&a->trig_state, TRIG_PAUSED);
                continue;
            }
            handshake = false;
            continue;
        }
        uint64_t next = last + a->period_ns, now = slfm_monotonic_ns();
        if (next < now)
            next = now; /* woke late: never burst to catch up (the sync matches real trigger times) */
        slfm_sleep_until_ns(next);
        if (atomic_load(&a->trig_state) != TRIG_RUN)
            continue;
        last = slfm_monotonic_ns();
        pulse(a);
    }
    /* Every pulse ended low: no further write (a redundant one would be a spurious edge on some lines). */
    slfmd_heartbeat_unregister(hb);
    return NULL;
}

static void pause_triggers(acquisition *a)
{
    if (!a->trigger_started)
        return;
    int expect = TRIG_RUN;
    atomic_compare_exchange_strong(&a->trig_state, &expect, TRIG_PAUSE_REQ);
    while (atomic_load(&a->trig_state) != TRIG_PAUSED && atomic_load(&a->trig_state) != TRIG_QUIT)
        slfm_sleep_until_ns(slfm_monotonic_ns() + 500000);
}

static void resume_triggers(acquisition *a)
{
    if (a->trigger_started)
        atomic_store(&a->trig_state, TRIG_RUN);
}

/* ---- frames ---- */

static void count_drops(acquisition *a, const scan_result *res)
{
    for (int i = 0; i < res->ndropped; i++)
        counter_add(&a->p.counters->cycles_dropped[res->dropped[i].reason], res->dropped[i].count);
}

static void process_frame(acquisition *a, const slfm_frame *f)
{
    slfmd_counters *k = a->p.counters;
    size_t slot = (size_t)(uintptr_t)f->user;
    a->in_camera--;
    a->frames++;
    a->last_frame_ns = f->host_monotonic_ns ? f->host_monotonic_ns : slfm_monotonic_ns();
    counter_add(&k->frames_in, 1);
    counter_add(&k->frames_by_status[f->status], 1);

    scan_frame_in in = {.status = f->status,
                        .id = f->id,
                        .duplicate = f->id_duplicate,
                        .discontinuity = f->id_discontinuity,
                        .camera_timestamp_ns = f->camera_timestamp_ns,
                        .host_monotonic_ns = f->host_monotonic_ns};
    scan_token tok = {ring_published(a->p.ring), slot};
    scan_result res;
    scan_sync_frame(a->sync, &in, tok, &res);
    if (a->was_anchored != !scan_sync_waiting_anchor(a->sync)) {
        a->was_anchored = !scan_sync_waiting_anchor(a->sync);
        if (a->was_anchored)
            atomic_store(&a->anchor_seen, true);
    }
    const scan_label *L = &res.label;
    ring_frame_meta m = {
        .acquisition = a->p.acquisition,
        .galvo_epoch = a->epoch,
        .frame_id = f->id,
        .raw_id = f->raw_id,
        .ids_skipped = f->ids_skipped,
        .scan_index = L->scan_index,
        .phase = L->phase,
        .ordinal = L->ordinal,
        .cycle = L->cycle,
        .camera_timestamp_ns = f->camera_timestamp_ns,
        .host_monotonic_ns = f->host_monotonic_ns,
        .host_realtime_ns = f->host_realtime_ns,
        .trigger_ns = L->trigger_ns,
        .exposure_us = a->p.camera.applied.exposure_us,
        .status = f->status,
        .flags = L->flags,
        .width = f->width,
        .height = f->height,
        .format = f->format,
        .size = f->size,
    };
    if (L->scan_index >= 0)
        counter_add(&k->frames_labelled, 1);
    else
        counter_add(&k->frames_unlabelled, 1);
    if (L->flags & RING_FRAME_LATE)
        counter_add(&k->frames_late, 1);
    if (L->flags & RING_FRAME_DUPLICATE)
        counter_add(&k->frames_duplicate, 1);
    if (L->flags & RING_FRAME_EDGE_MISMATCH)
        counter_add(&k->frames_edge_mismatch, 1);
    if (L->flags & RING_FRAME_GAP_BEFORE)
        counter_add(&k->ids_missing, f->ids_skipped);

    /* The recorder: everything (lossless), or whole cycles while its backlog allows (drop-cycles). */
    bool record = a->p.record;
    if (record && a->p.cfg.recorder.policy == RECORDER_POLICY_DROP_CYCLES) {
        bool room = ring_rec_backlog(a->p.ring) < a->high_water;
        if (L->cycle == UINT64_MAX) {
            record = room;
        } else {
            if (L->cycle != a->rec_cycle) {
                a->rec_cycle = L->cycle;
                a->rec_cycle_on = room;
                if (!room)
                    counter_add(&k->cycles_dropped[CYCLE_DROP_RECORDER_OVERFLOW], 1);
            }
            record = a->rec_cycle_on;
        }
        if (!record)
            counter_add(&k->frames_not_recorded, 1);
    }
    uint64_t seq = ring_publish(a->p.ring, slot, &m, record);
    if (a->p.cb.frame)
        a->p.cb.frame(a->p.cb.ctx, seq);
    count_drops(a, &res);
    if (res.completed) {
        counter_add(&k->cycles_assembled, 1);
        cycle_desc c = {.acquisition = a->p.acquisition,
                        .cycle = res.completed_cycle,
                        .galvo_epoch = a->epoch,
                        .phases = a->p.cfg.optics.scan * a->p.cfg.optics.scan,
                        .last_arrival_ns = f->host_monotonic_ns};
        for (int t = 0; t < c.phases; t++) {
            c.seq[t] = res.tokens[t].seq;
            c.slot[t] = (uint32_t)res.tokens[t].slot;
        }
        if (a->p.cb.cycle)
            a->p.cb.cycle(a->p.cb.ctx, &c);
    }
    if (res.desync) {
        pthread_mutex_lock(&a->why_lock);
        snprintf(a->resync_why, sizeof a->resync_why, "frame %llu: scan position lost (%s)",
                 (unsigned long long)f->id,
                 f->id_discontinuity ? "camera id went backwards"
                 : a->p.cfg.sync.master == SCAN_MASTER_EXTERNAL ? "exposure matches no trigger"
                                                                : "frame cannot be placed");
        pthread_mutex_unlock(&a->why_lock);
        atomic_store(&a->resync_requested, true);
    }
}

/* Keeps queue_slots slots in the camera. */
static void top_up(acquisition *a)
{
    while (a->in_camera < a->p.cfg.camera.queue_slots) {
        long s = ring_take(a->p.ring);
        if (s < 0) {
            ring_count_overflow(a->p.ring);
            counter_add(&a->p.counters->overflow_events, 1);
            if (a->p.record && a->p.cfg.recorder.policy == RECORDER_POLICY_STOP && !a->fatal) {
                ring_counters rc;
                ring_counters_get(a->p.ring, &rc);
                a->fatal = true;
                event(a, ACQ_EVENT_ERROR,
                      "recorder fell behind: all %zu ring slots (%.0f MiB) hold frames not yet written (%llu queued "
                      "for the recorder); stopping before a frame is lost (recorder.policy \"drop-cycles\" keeps "
                      "acquiring and skips whole cycles instead)",
                      ring_slots(a->p.ring), (double)ring_capacity_bytes(a->p.ring) / 1048576.0,
                      (unsigned long long)rc.recorder_backlog);
            }
            return;
        }
        if (slfm_camera_queue_slot(a->cam, ring_slot_data(a->p.ring, (size_t)s), ring_slot_bytes(a->p.ring),
                                   (void *)(uintptr_t)s) < 0) {
            ring_give_back(a->p.ring, (size_t)s);
            if (!a->fatal) {
                a->fatal = true;
                event(a, ACQ_EVENT_ERROR, "%s", slfm_error());
            }
            return;
        }
        a->in_camera++;
    }
}

/* Takes back everything the camera holds (it is stopped): frames are published, unused slots freed. */
static void drain_camera(acquisition *a)
{
    for (int pass = 0; pass < 2; pass++) {
        slfm_frame f;
        int rc;
        while ((rc = slfm_camera_next_frame(a->cam, &f, 0)) == 1) {
            if (f.status == SLFM_FRAME_UNUSED) {
                ring_give_back(a->p.ring, (size_t)(uintptr_t)f.user);
                a->in_camera--;
            } else {
                drain_edges(a, true);
                process_frame(a, &f);
            }
        }
        slfm_camera_flush(a->cam); /* slots queued after the stop, if any */
    }
    if (a->in_camera)
        log_warn("acquisition %llu: the camera kept %u slots after stopping", (unsigned long long)a->p.acquisition,
                 a->in_camera);
}

static int start_camera(acquisition *a)
{
    top_up(a);
    if (a->fatal)
        return -1;
    drain_edges(a, false); /* edges from before this start belong to no frame */
    a->was_anchored = false;
    atomic_store(&a->anchor_seen, false);
    if (slfm_camera_start(a->cam) < 0)
        return -1;
    a->last_frame_ns = slfm_monotonic_ns();
    return 0;
}

static void snapshot(acquisition *a)
{
    pthread_mutex_lock(&a->snap_lock);
    scan_sync_counters_get(a->sync, &a->sync_snap);
    a->frames_snap = a->frames;
    pthread_mutex_unlock(&a->snap_lock);
}

/* Pause triggers, stop and drain the camera, re-home the galvo, re-anchor, restart. */
static void resync(acquisition *a, const char *why)
{
    counter_add(&a->p.counters->resyncs, 1);
    a->resyncs++;
    event(a, ACQ_EVENT_RESYNC, "%s", why);
    log_warn("acquisition %llu: re-synchronising: %s", (unsigned long long)a->p.acquisition, why);
    pause_triggers(a);
    slfm_camera_stop(a->cam);
    drain_camera(a);
    drain_edges(a, false);
    scan_result res;
    scan_sync_reanchor(a->sync, &res);
    count_drops(a, &res);
    galvo_monitor_confirm(a->p.monitor);
    if (rig_home_galvo(a->p.rig) < 0) {
        a->fatal = true;
        event(a, ACQ_EVENT_ERROR, "re-synchronisation: %s", slfm_error());
        return;
    }
    a->epoch = galvo_monitor_next_epoch(a->p.monitor);
    atomic_store(&a->resync_requested, false);
    atomic_store(&a->trigger_unanswered, false);
    if (start_camera(a) < 0) {
        if (!a->fatal)
            event(a, ACQ_EVENT_ERROR, "re-synchronisation: %s", slfm_error());
        a->fatal = true;
        return;
    }
    resume_triggers(a);
}

static void *acquisition_main(void *arg)
{
    acquisition *a = arg;
    slfmd_heartbeat *hb = slfmd_heartbeat_register(a->p.heartbeats, "acquisition", a->p.cfg.watchdog.stall_ms);
    const uint64_t timeout_ns = (uint64_t)a->p.cfg.camera.frame_timeout_ms * 1000000u;
    unsigned anchor_attempts = 0;
    uint64_t last_snap = 0;
    while (!atomic_load(&a->stop_requested) && !a->fatal) {
        slfmd_heartbeat_beat(hb);
        drain_edges(a, true);
        if (atomic_load(&a->trigger_unanswered)) {
            if (++anchor_attempts > ANCHOR_ATTEMPTS) {
                a->fatal = true;
                event(a, ACQ_EVENT_ERROR, "camera %s does not answer triggers on %s (%u attempts)",
                      slfm_camera_name(a->cam), a->p.cfg.camera.trigger_line, ANCHOR_ATTEMPTS);
                break;
            }
            resync(a, "the camera did not answer the first trigger");
            continue;
        }
        if (atomic_load(&a->resync_requested)) {
            char why[256];
            pthread_mutex_lock(&a->why_lock);
            snprintf(why, sizeof why, "%s", a->resync_why);
            pthread_mutex_unlock(&a->why_lock);
            resync(a, why);
            continue;
        }
        slfm_frame f;
        int rc = slfm_camera_next_frame(a->cam, &f, 50);
        uint64_t now = slfm_monotonic_ns();
        if (rc < 0) {
            a->fatal = true;
            event(a, ACQ_EVENT_ERROR, "%s", slfm_error());
            break;
        }
        if (rc == 0) {
            if (!a->in_timeout && now - a->last_frame_ns > timeout_ns) {
                a->in_timeout = true;
                counter_add(&a->p.counters->camera_timeouts, 1);
                event(a, ACQ_EVENT_CAMERA_TIMEOUT, "camera %s delivered no frame for %.1f s (timeout %u ms)",
                      slfm_camera_name(a->cam), (double)(now - a->last_frame_ns) / 1e9,
                      a->p.cfg.camera.frame_timeout_ms);
            }
        } else if (f.status == SLFM_FRAME_UNUSED) {
            ring_give_back(a->p.ring, (size_t)(uintptr_t)f.user);
            a->in_camera--;
        } else {
            if (a->in_timeout) {
                a->in_timeout = false;
                counter_add(&a->p.counters->camera_recoveries, 1);
                event(a, ACQ_EVENT_CAMERA_RECOVERED, "camera %s delivers frames again (frame %llu)",
                      slfm_camera_name(a->cam), (unsigned long long)f.id);
            }
            drain_edges(a, true);
            process_frame(a, &f);
            if (a->was_anchored)
                anchor_attempts = 0;
        }
        top_up(a);
        if (now - last_snap > 100000000u) {
            snapshot(a);
            last_snap = now;
        }
        bool limit = (a->p.frame_limit && a->frames >= a->p.frame_limit) ||
                     (a->p.duration_s > 0 && (double)(now - a->started_ns) / 1e9 >= a->p.duration_s);
        if (limit) {
            event(a, ACQ_EVENT_LIMIT, a->p.frame_limit && a->frames >= a->p.frame_limit ? "frame count reached"
                                                                                           : "duration reached");
            break;
        }
    }
    /* Stop: triggers first (no exposure may start half-way), then the camera, then take everything back. */
    if (a->trigger_started) {
        atomic_store(&a->trig_state, TRIG_QUIT);
        pthread_join(a->trigger_thread, NULL);
        a->trigger_started = false;
    }
    slfm_camera_stop(a->cam);
    drain_camera(a);
    scan_result res;
    scan_sync_close_cycle(a->sync, &res);
    count_drops(a, &res);
    galvo_monitor_confirm(a->p.monitor);
    galvo_monitor_end(a->p.monitor);
    snapshot(a);
    slfmd_heartbeat_unregister(hb);
    event(a, ACQ_EVENT_FINISHED, "acquisition %llu: %llu frames", (unsigned long long)a->p.acquisition,
          (unsigned long long)a->frames);
    return NULL;
}

int acquisition_start(const acq_params *p, acquisition **out)
{
    *out = NULL;
    if (ring_slot_bytes(p->ring) < p->camera.payload_bytes)
        return slfm_fail("acquisition: ring slots of %zu bytes are smaller than the camera's frames (%zu bytes)",
                         ring_slot_bytes(p->ring), p->camera.payload_bytes);
    acquisition *a = calloc(1, sizeof *a);
    if (!a)
        return slfm_fail("acquisition: out of memory");
    a->p = *p;
    a->cam = rig_camera(p->rig);
    a->gpio = rig_gpio(p->rig);
    const slfmd_config *c = &a->p.cfg;
    int phases = c->optics.scan * c->optics.scan;
    double rate = c->sync.master == SCAN_MASTER_CAMERA && p->camera.applied.frame_rate_hz > 0
                      ? p->camera.applied.frame_rate_hz
                      : c->camera.frame_rate_hz;
    a->period_ns = (uint64_t)llround(1e9 / rate);
    scan_sync_config sc = {.master = c->sync.master,
                           .phases = phases,
                           .period_ns = a->period_ns,
                           .exposure_ns = (uint64_t)llround(p->camera.applied.exposure_us * 1e3),
                           .jitter_ns = (uint64_t)llround(c->sync.jitter_us * 1e3),
                           .max_latency_ns = (uint64_t)llround(c->sync.max_latency_ms * 1e6)};
    memcpy(sc.order, c->sync.order, sizeof sc.order);
    if (scan_sync_create(&sc, &a->sync) < 0) {
        free(a);
        return -1;
    }
    if (c->sync.master == SCAN_MASTER_EXTERNAL && !a->gpio) {
        scan_sync_free(a->sync);
        free(a);
        return slfm_fail("acquisition: external master needs the trigger line (gpio.chip is none)");
    }
    pthread_mutex_init(&a->why_lock, NULL);
    pthread_mutex_init(&a->snap_lock, NULL);
    atomic_init(&a->stop_requested, false);
    atomic_init(&a->resync_requested, false);
    atomic_init(&a->trig_state, TRIG_RUN);
    atomic_init(&a->anchor_seen, false);
    atomic_init(&a->trigger_unanswered, false);
    atomic_init(&a->edge_head, 0);
    atomic_init(&a->edge_tail, 0);
    a->rec_cycle = UINT64_MAX;
    /* Drop-cycles high water: room left for the camera's slots, a whole cycle and the live pins. */
    size_t reserve = c->camera.queue_slots + 2 * (size_t)phases + 2;
    a->high_water = ring_slots(p->ring) > reserve + 1 ? ring_slots(p->ring) - reserve : 1;
    a->epoch = galvo_monitor_epoch(p->monitor);
    a->started_ns = slfm_monotonic_ns();
    if (start_camera(a) < 0) {
        char msg[512];
        snprintf(msg, sizeof msg, "%s", slfm_error());
        slfm_camera_stop(a->cam);
        drain_camera(a);
        scan_sync_free(a->sync);
        pthread_mutex_destroy(&a->why_lock);
        pthread_mutex_destroy(&a->snap_lock);
        free(a);
        return slfm_fail("%s", msg[0] ? msg : "acquisition: camera start failed");
    }
    int rc = pthread_create(&a->thread, NULL, acquisition_main, a);
    if (rc == 0) {
        a->thread_started = true;
        if (c->sync.master == SCAN_MASTER_EXTERNAL) {
            rc = pthread_create(&a->trigger_thread, NULL, trigger_main, a);
            a->trigger_started = rc == 0;
            if (rc != 0) {
                atomic_store(&a->stop_requested, true);
                pthread_join(a->thread, NULL);
                a->thread_started = false;
            }
        }
    }
    if (rc != 0) {
        if (!a->thread_started) {
            slfm_camera_stop(a->cam);
            drain_camera(a);
        }
        scan_sync_free(a->sync);
        free(a);
        errno = rc;
        return slfm_fail_errno("acquisition: thread");
    }
    *out = a;
    return 0;
}

void acquisition_request_stop(acquisition *a) { atomic_store(&a->stop_requested, true); }

void acquisition_request_resync(acquisition *a, const char *why)
{
    pthread_mutex_lock(&a->why_lock);
    snprintf(a->resync_why, sizeof a->resync_why, "%s", why);
    pthread_mutex_unlock(&a->why_lock);
    atomic_store(&a->resync_requested, true);
}

void acquisition_join(acquisition *a)
{
    if (a && a->thread_started) {
        pthread_join(a->thread, NULL);
        a->thread_started = false;
    }
}

void acquisition_free(acquisition *a)
{
    if (!a)
        return;
    acquisition_join(a);
    scan_sync_free(a->sync);
    pthread_mutex_destroy(&a->why_lock);
    pthread_mutex_destroy(&a->snap_lock);
    free(a);
}

json_t *acquisition_json(acquisition *a)
{
    pthread_mutex_lock(&a->snap_lock);
    scan_sync_counters s = a->sync_snap;
    uint64_t frames = a->frames_snap;
    pthread_mutex_unlock(&a->snap_lock);
    json_t *dropped = json_object();
    for (int r = 0; r < CYCLE_DROP_REASONS; r++)
        if (s.cycles_dropped[r])
            json_object_set_new(dropped, cycle_drop_reason_name((cycle_drop_reason)r), json_integer((json_int_t)s.cycles_dropped[r]));
    return json_pack("{s:I, s:I, s:I, s:f, s:f, s:b, s:{s:s, s:f, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:o}}",
                     "number", (json_int_t)a->p.acquisition, "frames", (json_int_t)frames, "frame_limit",
                     (json_int_t)a->p.frame_limit, "duration_s", a->p.duration_s, "elapsed_s",
                     (double)(slfm_monotonic_ns() - a->started_ns) / 1e9, "record", a->p.record, "sync", "master",
                     scan_master_name(a->p.cfg.sync.master), "period_ms", (double)a->period_ns / 1e6, "frames",
                     (json_int_t)s.frames, "labelled", (json_int_t)s.labelled, "late", (json_int_t)s.late,
                     "duplicates", (json_int_t)s.duplicates, "gaps", (json_int_t)s.gaps, "desyncs",
                     (json_int_t)s.desyncs, "anchors", (json_int_t)s.anchors, "edges", (json_int_t)s.edges,
                     "edges_matched", (json_int_t)s.edges_matched, "edge_mismatches", (json_int_t)s.edge_mismatches,
                     "cycles_completed", (json_int_t)s.cycles_completed, "cycles_dropped", dropped);
}
