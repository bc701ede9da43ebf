/* The live pipeline: complete scan cycles from the ring to published volumes, through worker stages
 * with bounded queues:
 *
 *   assemble -> realign -> motion -> predao -> reconstruct -> publish
 *
 * assemble   (built in) takes the newest complete cycle (older ones not yet taken are superseded:
 *            newest wins), waits until the galvo has confirmed its scan positions, pins its frames in
 *            the ring (daemon/ring.h: never a slot being overwritten), converts them to float32 in
 *            table-entry order and lets the frames go. It also makes the camera preview frame.
 * realign    raw frames -> views (recon/realign.h)
 * motion     time-weighted motion correction, TW-Net when a model is configured (recon/motion.h)
 * predao     one-shot digital adaptive optics on the views (recon/predao.h)
 * reconstruct SeReNet and/or RL with N iterations, per the acquisition's mode
 * publish    (built in) volumes into the retention store, volume-ready events, the recorder.
 *
 * Every stage is a thread with an input queue. Items (a cycle's buffers) come from a fixed pool of
 * pipeline.items, which is the back-pressure: when every item is in flight the assembler takes no new
 * cycle, and the newest one waiting is taken when an item returns. A stage is "unavailable" when the
 * code it needs is not part of this build or its setup failed (a missing model file...): the status
 * says so and why. Unavailable optional stages (motion, predao) are skipped and the volume's metadata
 * records that they were not applied; without realign or a reconstruction no volume is made (cycles
 * are still assembled and counted, and the preview still updates). Nothing is ever faked.
 *
 * Per stage: latency histogram (daemon/histogram.h), items processed / failed, throughput, queue length.
 */
#ifndef SLFM_DAEMON_PIPELINE_H
#define SLFM_DAEMON_PIPELINE_H

#include "daemon/acquisition.h"
#include "daemon/api.h"
#include "daemon/config.h"
#include "daemon/counters.h"
#include "daemon/event_bus.h"
#include "daemon/galvo_monitor.h"
#include "daemon/heartbeat.h"
#include "daemon/recorder.h"
#include "daemon/ring.h"
#include "daemon/volume_store.h"
#include "recon/progress.h"

#include <jansson.h>
#include <stdbool.h>
#include <stdint.h>

/* One cycle's (or one upload's) data on its way through the stages. Buffers are owned by the item and
 * reused; a stage grows them with pipeline_item_reserve(). */
typedef struct pipeline_item {
    uint64_t acquisition, cycle;        /* live cycles */
    uint64_t job;                       /* uploads: the job id; 0 for live cycles */
    slfmd_mode mode;                    /* SERENET, RL or BOTH */
    int rl_iterations;
    uint64_t t0_ns;                     /* latency origin: arrival of the cycle's last frame / the upload */
    /* Raw frames in table-entry (acquisition) order: [phases][frame_h][frame_w]. */
    int phases, frame_h, frame_w;
    float *frames;
    size_t frames_cap;
    ring_frame_meta meta[SCAN_MAX_PHASES];
    /* Views after realignment: [nviews][view_h][view_w], page order of recon/views.h. */
    int nviews, view_h, view_w;
    float *views;
    size_t views_cap;
    /* Outputs: 0 serenet, 1 rl. */
    slfmd_volume *volume[2];
    /* Notes for the volume metadata (stages add what they did or skipped). */
    json_t *notes;
    bool failed;
    char error[1024];
} pipeline_item;

/* Grows *buf to hold n floats (keeps the contents). */
int pipeline_item_reserve(float **buf, size_t *cap, size_t n);

/* What a stage is given when the pipeline (re)configures. */
typedef struct {
    const slfmd_config *cfg;
    const char *state_dir;      /* caches (PSF) live under it */
    int frame_h, frame_w;       /* the camera's frames */
} stage_setup;

typedef enum {
    STAGE_REALIGN,              /* frames -> views; needed for any volume from frames */
    STAGE_CORRECT,              /* optional corrections of the views (motion, preDAO) */
    STAGE_RECON_SERENET,        /* makes volume[0]; runs for modes serenet and both */
    STAGE_RECON_RL,             /* makes volume[1]; runs for modes rl and both */
} stage_role;

typedef struct {
    const char *name;           /* "realign", "motion", ... */
    stage_role role;
    bool optional;              /* skipped (and noted) when unavailable */
    /* NULL when the stage's code is part of this build; else why it is not ("recon/realign.h is not
     * built into this slfmd yet"). */
    const char *not_built;
    /* Per configuration, on the stage's own thread (so a slow one, a PSF generated on first use, holds
     * nothing else up): build plans, load models. -1 with `why` filled: the stage is unavailable.
     * *state is the stage's own. `progress` reports long work (logged, shown in the status). */
    int (*prepare)(void **state, const stage_setup *s, const slfm_progress *progress, char *why, size_t cap);
    /* Works on the item; -1 with item->error set fails the item (counted; no volume). `progress`
     * reports long work (it also keeps the watchdog fed). */
    int (*run)(void *state, pipeline_item *item, const slfm_progress *progress);
    void (*release)(void *state);
} stage_ops;

/* The stages between assemble and publish, in order, as built into this slfmd. */
extern const stage_ops *const pipeline_default_stages[];

typedef struct pipeline pipeline;

typedef struct {
    ring *ring;
    galvo_monitor *monitor;
    recorder *recorder;
    slfmd_counters *counters;
    slfmd_heartbeats *heartbeats;
    slfmd_event_bus *bus;
    slfmd_volume_store *store;
    atomic_uint_fast64_t *next_volume_id;   /* shared with the core: ids strictly increase */
    const stage_ops *const *stages;         /* NULL: pipeline_default_stages; NULL-terminated */
} pipeline_params;

int pipeline_create(const pipeline_params *p, pipeline **out);
void pipeline_free(pipeline *pl); /* stops the threads */

/* (Re)prepares every stage for a configuration and frame size (idle only). Each stage prepares on its
 * own thread ("preparing" in the status, with progress); one that fails becomes unavailable with the
 * reason. Returns at once. */
void pipeline_configure(pipeline *pl, const slfmd_config *cfg, const char *state_dir, int frame_h, int frame_w);
/* The ring was replaced (idle only). */
void pipeline_set_ring(pipeline *pl, ring *r);

/* The mode and RL iterations of the live acquisition. */
void pipeline_set_mode(pipeline *pl, slfmd_mode mode, int rl_iterations);

/* From the acquisition thread: a complete cycle (newest wins) / the newest frame. Never block. */
void pipeline_offer_cycle(pipeline *pl, const cycle_desc *c);
void pipeline_offer_frame(pipeline *pl, uint64_t seq);

/* Waits until every stage has finished preparing (tests, benchmarks). */
void pipeline_wait_prepared(pipeline *pl, double timeout_s);

/* Waits until no live item is in flight (after the acquisition stopped). cancel_after_s >= 0: once that
 * long has passed, the reconstructions still running are cancelled through their progress hooks (their
 * items fail "cancelled", counted as failed, and are not published), so a shutdown does not wait
 * for long RL runs; < 0: every item finishes. */
void pipeline_drain(pipeline *pl, void (*beat)(void *ctx), void *beat_ctx, double cancel_after_s);

/* Uploads: kind FRAMES (the 9 raw frames) or VIEWS. Takes the stack on success. */
int pipeline_submit(pipeline *pl, slfmd_stack *stack, const slfmd_reconstruct_request *req, uint64_t *job_id,
                    slfmd_api_error *err);
int pipeline_job(pipeline *pl, uint64_t id, slfmd_job_info *out, slfmd_api_error *err);

/* The newest preview frame (new reference) or NULL. */
slfmd_frame *pipeline_latest_frame(pipeline *pl);

/* Whether a volume can be made at all now (realign and a reconstruction for `mode` available);
 * if not, *why (may be NULL) names the missing stage. */
bool pipeline_can_reconstruct(pipeline *pl, slfmd_mode mode, const char **why);

/* {"stages": {name: {"state", "reason", "processed", "failed", "queue", "throughput_hz",
 *  "latency_ms": {...}}}, "items": n, "in_flight": n} */
json_t *pipeline_json(pipeline *pl);
/* Per-stage latency summaries for status.latency_ms. */
json_t *pipeline_latency_json(pipeline *pl);
void pipeline_metrics(pipeline *pl, slfmd_metrics_sink *sink);

#endif
