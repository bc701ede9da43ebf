/* Scan synchronisation: which galvo position each camera frame was exposed at, and which 3x3 scan
 * cycles arrived whole. Pure logic (no threads, no devices), fed by the acquisition thread.
 *
 * The galvo steps once per exposure edge:
 *   camera master   the camera free-runs; its exposure-active output steps the galvo at each exposure
 *                   end (and reaches slfmd's exposure input, whose rising edges are fed here as edges).
 *                   Every exposure issues a camera id, delivered or not, so a frame's exposure ordinal
 *                   k is its id relative to the anchor: k = k_anchor + (id - id_anchor).
 *   external master slfmd pulses the trigger line (its trigger times are the edges); the camera
 *                   exposes on the rising edge, the galvo steps on the falling edge. A trigger the
 *                   camera ignores (or a stalled exposure) still steps the galvo, so k is the trigger
 *                   whose time after the previous frame's trigger matches, within jitter, the time
 *                   between the two exposure starts on the camera clock (whole trigger periods when the
 *                   previous trigger is not known); the ids must agree (at most one exposure per
 *                   trigger), else the scan position is unknown (desync).
 * scan index = k mod phases (the galvo table entry), cycle = k div phases. The anchor is the first
 * frame of an acquisition (the galvo is homed to entry 0 and every slot is queued before the camera
 * starts) or the first frame after a re-synchronisation (slfmd re-homes the galvo, see acquisition.c).
 *
 * Detection (flags in ring.h):
 *   - missing ids (gap) break the cycles of the missing ordinals;
 *   - a duplicated id (the frame's exposure is unknown) gets scan index -1 and breaks the open cycle;
 *   - an id discontinuity or, in external master, timing that fits no whole number of periods, is a
 *     desync: the frame and every later one get scan index -1 until scan_sync_reanchor();
 *   - late: in camera master an exposure that started more than `jitter` after its slot on the
 *     period grid (the camera stalled), or a frame that arrived more than max_latency after its
 *     exposure ended (transport trouble); a late frame keeps its scan index but breaks its cycle;
 *   - a bad transfer status breaks the cycle;
 *   - exposure edges: the edge of ordinal k gives the frame's trigger timestamp; one whose spacing to
 *     the previous matched edge disagrees with the camera timestamps by more than jitter is not
 *     used (EDGE_MISMATCH; the label stands, it comes from the ids);
 *   - camera master: an exposure lost with a repeated id (a duplicate that never arrived) leaves the
 *     ids consecutive and the time like a stall, but the exposure edges (one per exposure, what the
 *     galvo steps on) count it: when the frame's time fits a later edge than its id's, it is a desync.
 * A cycle is complete when all its ordinals arrived with status ok and on time; it is reported at its
 * last frame. A broken cycle is reported dropped (once, with the first reason) as soon as it is known
 * to be broken and its last ordinal has passed; whole cycles inside a gap are reported as a range.
 */
#ifndef SLFM_DAEMON_SCAN_SYNC_H
#define SLFM_DAEMON_SCAN_SYNC_H

#include "drivers/camera.h"

#include <stdbool.h>
#include <stdint.h>

#define SCAN_MAX_PHASES 64
#define SCAN_EDGE_BUFFER 512

typedef enum { SCAN_MASTER_CAMERA = 0, SCAN_MASTER_EXTERNAL = 1 } scan_master;

const char *scan_master_name(scan_master m); /* "camera", "external" */
int scan_master_parse(const char *name, scan_master *out);

/* Why a cycle was not assembled. The first six are decided here; the others by the ring's consumers. */
typedef enum {
    CYCLE_DROP_MISSING = 0,      /* frames never arrived (camera underrun, transport loss, lost triggers) */
    CYCLE_DROP_BAD_STATUS,       /* a frame arrived damaged */
    CYCLE_DROP_LATE,             /* a frame was exposed or delivered too late for a coherent cycle */
    CYCLE_DROP_DUPLICATE,        /* a repeated camera id */
    CYCLE_DROP_DESYNC,           /* the scan position of a frame was unknown */
    CYCLE_DROP_INTERRUPTED,      /* the acquisition stopped (or re-synchronised) mid-cycle */
    CYCLE_DROP_RECORDER_OVERFLOW,/* not recorded: the recorder was behind (policy drop-cycles) */
    CYCLE_DROP_LIVE_OVERWRITTEN, /* the live pipeline found a frame already reclaimed */
    CYCLE_DROP_UNVERIFIED,       /* the galvo could not confirm it stepped (fault, missed trigger, unplugged) */
    CYCLE_DROP_REASONS
} cycle_drop_reason;

const char *cycle_drop_reason_name(cycle_drop_reason r); /* "missing", "bad_status", ... */

typedef struct {
    scan_master master;
    int phases;                 /* positions per cycle: 9 for the 3x3 scan (1..SCAN_MAX_PHASES) */
    int order[SCAN_MAX_PHASES]; /* order[t]: scan phase of galvo table entry t (for labels) */
    uint64_t period_ns;         /* exposure-start spacing: the frame period, or the trigger period */
    uint64_t exposure_ns;
    uint64_t jitter_ns;         /* tolerance on exposure-start times; 0: period / 4 */
    uint64_t max_latency_ns;    /* arrival after exposure end beyond this is late; 0: not checked */
} scan_sync_config;

/* One delivered frame, as the camera driver reported it. */
typedef struct {
    slfm_frame_status status;   /* UNUSED slots must not be fed */
    uint64_t id;                /* unwrapped; SLFM_FRAME_ID_UNKNOWN if the camera sent none */
    bool duplicate, discontinuity;
    uint64_t camera_timestamp_ns;
    uint64_t host_monotonic_ns;
} scan_frame_in;

typedef struct {
    uint64_t seq;               /* the caller's handle of the frame (ring seq) */
    uint64_t slot;              /* and where it is (ring slot) */
} scan_token;

typedef struct {
    int scan_index;             /* -1 unknown */
    int phase;                  /* order[scan_index], -1 unknown */
    int64_t ordinal;            /* -1 unknown */
    uint64_t cycle;             /* UINT64_MAX unknown */
    uint32_t flags;             /* RING_FRAME_* */
    uint64_t trigger_ns;        /* matched edge, 0 if none */
} scan_label;

/* What feeding one frame decided. */
typedef struct {
    scan_label label;
    /* Cycles found broken (a range of whole cycles may come from a gap), at most 3 entries. */
    int ndropped;
    struct {
        uint64_t first_cycle, count;
        cycle_drop_reason reason;
    } dropped[3];
    /* The frame completed a cycle: tokens[t] is table entry t's frame. */
    bool completed;
    uint64_t completed_cycle;
    scan_token tokens[SCAN_MAX_PHASES];
    /* Synchronisation was lost with this frame: the caller should re-home the galvo and
     * scan_sync_reanchor(). */
    bool desync;
} scan_result;

typedef struct {
    uint64_t frames, labelled, late, duplicates, gaps, ids_missing, desyncs, edge_mismatches, edges, edges_matched;
    uint64_t hidden_exposures;  /* camera master: desyncs because the edges counted an exposure the ids did not */
    uint64_t cycles_started, cycles_completed;
    uint64_t cycles_dropped[CYCLE_DROP_REASONS];
    uint64_t anchors;           /* times the sync (re)anchored */
} scan_sync_counters;

typedef struct scan_sync scan_sync;

int scan_sync_create(const scan_sync_config *cfg, scan_sync **out); /* validates cfg */
void scan_sync_free(scan_sync *s);

/* A reference edge (camera master: exposure start from the exposure-active input; external master:
 * a trigger slfmd sent), in order, CLOCK_MONOTONIC. The n-th edge since the last anchor belongs to
 * ordinal anchor_ordinal + n. */
void scan_sync_edge(scan_sync *s, uint64_t t_ns);

/* Labels one frame; `token` is remembered for the cycle report. */
void scan_sync_frame(scan_sync *s, const scan_frame_in *in, scan_token token, scan_result *out);

/* The acquisition ends (or re-synchronises): the open cycle, if any, is reported dropped
 * (INTERRUPTED) into *out (ndropped 0 or 1). */
void scan_sync_close_cycle(scan_sync *s, scan_result *out);

/* After the galvo was re-homed to entry 0: the next frame anchors the next cycle (its ordinal is the
 * first of the cycle after the last one seen) and the edge count restarts. The open cycle is closed
 * (INTERRUPTED) into *out. */
void scan_sync_reanchor(scan_sync *s, scan_result *out);

/* True until the first frame after create/reanchor anchored the sync. */
bool scan_sync_waiting_anchor(const scan_sync *s);

void scan_sync_counters_get(const scan_sync *s, scan_sync_counters *out);

#endif
