/* slfmd's counters: monotonic for the life of the daemon (never reset, not by a new acquisition, not by
 * a reload), updated lock-free by the thread that owns each event, exported in status and /metrics. */
#ifndef SLFM_DAEMON_COUNTERS_H
#define SLFM_DAEMON_COUNTERS_H

#include "daemon/api.h"
#include "daemon/scan_sync.h"
#include "drivers/camera.h"

#include <jansson.h>
#include <stdatomic.h>
#include <stdint.h>

typedef atomic_uint_fast64_t slfmd_counter;

typedef struct {
    slfmd_counter acquisitions;
    slfmd_counter frames_in;                         /* frames delivered by the camera (any status) */
    slfmd_counter frames_by_status[SLFM_FRAME_STATUS_COUNT];
    slfmd_counter frames_labelled;                   /* with a known scan position */
    slfmd_counter frames_unlabelled;                 /* scan position unknown (duplicate, desync, no id) */
    slfmd_counter frames_late, frames_duplicate, ids_missing, frames_edge_mismatch;
    slfmd_counter frames_recorded;                   /* written to raw files */
    slfmd_counter frames_not_recorded;               /* meant for the recorder but not written (policy, error) */
    slfmd_counter frames_unverified;                 /* recorded with the galvo unconfirmed (scan index -1) */
    slfmd_counter cycles_assembled;                  /* complete scan cycles found by the synchronisation */
    slfmd_counter cycles_live;                       /* taken by the live pipeline */
    slfmd_counter cycles_superseded;                 /* complete, but a newer one was taken (newest wins) */
    slfmd_counter cycles_dropped[CYCLE_DROP_REASONS];
    slfmd_counter overflow_events;                   /* the camera could not be given a slot */
    slfmd_counter camera_timeouts, camera_recoveries, resyncs;
    slfmd_counter trigger_pulses, trigger_edges_dropped;
    slfmd_counter volumes_published[2];              /* serenet, rl */
    slfmd_counter volumes_recorded;
    slfmd_counter jobs_done, jobs_failed;
    slfmd_counter errors;                            /* error events published */
} slfmd_counters;

void slfmd_counters_init(slfmd_counters *c);

static inline void counter_add(slfmd_counter *c, uint64_t n) { atomic_fetch_add_explicit(c, n, memory_order_relaxed); }
static inline uint64_t counter_get(const slfmd_counter *c)
{
    return atomic_load_explicit((slfmd_counter *)c, memory_order_relaxed);
}

/* The status "counters" object (cycles_dropped by reason; frames_by_status by status). */
json_t *slfmd_counters_json(const slfmd_counters *c);
/* Prometheus families (slfm_*_total). */
void slfmd_counters_metrics(const slfmd_counters *c, slfmd_metrics_sink *sink);

#endif
