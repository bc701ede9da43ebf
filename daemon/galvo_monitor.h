/* Verification of the scan: the galvo steps on trigger edges that slfmd cannot see it act on, so a
 * frame's scan label is only trusted once the galvo has confirmed it kept stepping.
 *
 * The monitor thread polls the galvo's status every poll_ms. A poll sent at time p that finds the
 * galvo ready, without a fault and with no new missed triggers confirms every step before p, hence
 * every frame that arrived before p (its exposure ended, and the galvo stepped, before it arrived).
 * Per galvo epoch (a stretch between homings, numbered from 0 at each acquisition start) it keeps
 * `good_until`, the send time of the last confirming poll. A poll that finds a missed trigger, a fault
 * or an unplugged galvo closes the epoch: frames of that epoch after good_until are never verified
 * (consumers mark them RING_FRAME_UNVERIFIED, scan index -1). A missed trigger asks the acquisition
 * to re-synchronise (re-home the galvo, new epoch); a fault or an unplug is an error that stops the
 * acquisition. Before the acquisition closes an epoch itself (stop, re-sync) it calls
 * galvo_monitor_confirm() with the camera stopped, so the frames at the end are verified too.
 *
 * With poll_ms 0 every frame counts as verified (no checking). Thread-safe (a short mutex; the
 * producer never calls into it).
 */
#ifndef SLFM_DAEMON_GALVO_MONITOR_H
#define SLFM_DAEMON_GALVO_MONITOR_H

#include "daemon/heartbeat.h"
#include "drivers/galvo.h"

#include <jansson.h>
#include <stdbool.h>
#include <stdint.h>

typedef enum { GALVO_VERIFIED, GALVO_PENDING, GALVO_UNVERIFIED } galvo_verdict;

typedef enum {
    GALVO_PROBLEM_NONE = 0,
    GALVO_PROBLEM_MISSED_TRIGGER, /* re-synchronise */
    GALVO_PROBLEM_FAULT,          /* stop: the amplifier reports a fault */
    GALVO_PROBLEM_UNPLUGGED,      /* stop: the device left the bus */
    GALVO_PROBLEM_NO_REPLY,       /* stop after repeated failures to talk to it */
} galvo_problem;

typedef struct galvo_monitor galvo_monitor;

/* problem: called from the monitor thread when a poll finds one (once per epoch). */
typedef void (*galvo_problem_fn)(void *ctx, galvo_problem p, const char *message);

int galvo_monitor_create(slfm_galvo *g, uint32_t poll_ms, slfmd_heartbeats *hb, galvo_problem_fn fn, void *ctx,
                         galvo_monitor **out);
void galvo_monitor_free(galvo_monitor *m); /* stops the thread */
/* Watches another galvo (between acquisitions; waits for a poll in progress). NULL: none. */
void galvo_monitor_set_galvo(galvo_monitor *m, slfm_galvo *g, uint32_t poll_ms);

/* A new acquisition (epoch 0, after homing): takes the galvo's counters as the baseline and starts
 * polling. */
int galvo_monitor_begin(galvo_monitor *m);
/* The galvo was re-homed: closes the current epoch and starts the next one; returns its number. */
uint32_t galvo_monitor_next_epoch(galvo_monitor *m);
/* A poll now, with the camera stopped: confirms the current epoch up to now if the galvo is well. */
void galvo_monitor_confirm(galvo_monitor *m);
/* Stops polling (acquisition ended); the epochs keep their verdicts. */
void galvo_monitor_end(galvo_monitor *m);

uint32_t galvo_monitor_epoch(galvo_monitor *m);
/* The verdict for a frame of `epoch` that arrived at arrival_ns (CLOCK_MONOTONIC). */
galvo_verdict galvo_monitor_check(galvo_monitor *m, uint32_t epoch, uint64_t arrival_ns);

/* {"poll_ms", "polls", "poll_failures", "epoch", "verified_until_ms_ago", "missed_triggers", "problem"} */
json_t *galvo_monitor_json(galvo_monitor *m);

#endif
