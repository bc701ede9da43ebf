/* One acquisition: the thread that owns the camera's frames (the ring's producer) and, in external
 * master, the trigger thread.
 *
 * Acquisition thread, per frame: take it from the camera, label it (daemon/scan_sync.h), publish it
 * into the ring (queued for the recorder when recording), hand complete cycles to the live pipeline
 * (a non-blocking callback), and give the camera a fresh slot. It never waits for a consumer: when
 * the ring has no slot to give, that is an overflow event, and with the recorder's "stop" policy an
 * error that stops the acquisition before a frame is lost (the camera still holds its other slots);
 * with "drop-cycles" whole cycles are left unrecorded while the recorder's backlog is above its high
 * water mark, and counted. No frame for camera.frame_timeout_ms is a camera timeout (an event; the
 * acquisition keeps waiting and reports the recovery when frames return). A lost synchronisation
 * (scan_sync desync, a galvo that missed a trigger, a camera that does not answer the first trigger)
 * re-synchronises: triggers paused, camera stopped and drained, galvo re-homed, sync re-anchored,
 * camera restarted. Stopping drains the camera completely, so every slot comes back.
 *
 * Trigger thread (external master): one pulse per period on the trigger line, held until
 * trigger_margin_us after the camera's exposure-active output fell (exposure + margin when that line is
 * not wired), so the galvo, stepping on the falling edge, moves between exposures; the rise times are
 * the scan sync's edges. After a start or re-homing it sends one trigger and waits for its frame (the
 * anchor) before pulsing on, so the first frame is known to be entry 0.
 */
#ifndef SLFM_DAEMON_ACQUISITION_H
#define SLFM_DAEMON_ACQUISITION_H

#include "daemon/config.h"
#include "daemon/counters.h"
#include "daemon/galvo_monitor.h"
#include "daemon/heartbeat.h"
#include "daemon/rig.h"
#include "daemon/ring.h"
#include "daemon/scan_sync.h"

#include <jansson.h>
#include <stdbool.h>
#include <stdint.h>

/* A complete scan cycle, as handed to the live pipeline. */
typedef struct {
    uint64_t acquisition;
    uint64_t cycle;
    uint32_t galvo_epoch;
    int phases;
    uint64_t seq[SCAN_MAX_PHASES];   /* ring frame numbers, table entry order */
    uint32_t slot[SCAN_MAX_PHASES];  /* where they were published */
    uint64_t last_arrival_ns;        /* CLOCK_MONOTONIC arrival of the cycle's last frame */
} cycle_desc;

typedef enum {
    ACQ_EVENT_CAMERA_TIMEOUT,   /* no frame for frame_timeout_ms */
    ACQ_EVENT_CAMERA_RECOVERED, /* frames again */
    ACQ_EVENT_RESYNC,           /* re-synchronising (message: why) */
    ACQ_EVENT_ERROR,            /* fatal: the acquisition stops (message: why) */
    ACQ_EVENT_LIMIT,            /* the frame count or duration was reached: stopping */
    ACQ_EVENT_FINISHED,         /* the thread drained the camera and ended */
} acq_event;

typedef struct {
    void *ctx;
    void (*event)(void *ctx, acq_event ev, const char *message);
    void (*cycle)(void *ctx, const cycle_desc *c);   /* must not block */
    void (*frame)(void *ctx, uint64_t seq);          /* the newest published frame; must not block */
} acq_callbacks;

typedef struct {
    slfmd_config cfg;
    slfm_camera_info camera;     /* as applied by rig_prepare */
    rig *rig;
    ring *ring;
    galvo_monitor *monitor;
    slfmd_counters *counters;
    slfmd_heartbeats *heartbeats;
    uint64_t acquisition;        /* its number */
    bool record;
    uint64_t frame_limit;        /* 0: none */
    double duration_s;           /* 0: none */
    acq_callbacks cb;
} acq_params;

typedef struct acquisition acquisition;

/* Queues slots, starts the camera (and triggers) and the thread. The rig must be prepared and the
 * ring's slots at least camera.payload_bytes. */
int acquisition_start(const acq_params *p, acquisition **out);
void acquisition_request_stop(acquisition *a);   /* returns at once; FINISHED follows */
/* Asks for a re-synchronisation (from the galvo monitor). */
void acquisition_request_resync(acquisition *a, const char *why);
/* Waits for the thread to finish; the acquisition stays readable (acquisition_json) until freed. */
void acquisition_join(acquisition *a);
/* Joins (if not yet) and frees. The owner first unpublishes it (slfmd's core clears c->acq under its
 * lock), since the HTTP status reads it from other threads. */
void acquisition_free(acquisition *a);

/* {"number", "frames", "frame_limit", "duration_s", "elapsed_s", "record", "sync": {...}} */
json_t *acquisition_json(acquisition *a);

#endif
