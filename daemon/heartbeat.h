/* Liveness of slfmd's threads, for the systemd watchdog and the status report.
 *
 * Every long-lived thread registers once and calls slfmd_heartbeat_beat() each time round its loop
 * (threads that wait block for at most a fraction of a second at a time, so an idle thread still
 * beats). The main loop pings the watchdog only while slfmd_heartbeats_healthy() holds: every
 * registered thread beat within its allowance. A stage in a long computation beats from its progress
 * callback. Lock-free for beats; registration takes a mutex. */
#ifndef SLFM_DAEMON_HEARTBEAT_H
#define SLFM_DAEMON_HEARTBEAT_H

#include <jansson.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stdint.h>

#define SLFMD_HEARTBEAT_MAX 32

typedef struct slfmd_heartbeat slfmd_heartbeat;

typedef struct slfmd_heartbeats slfmd_heartbeats;

slfmd_heartbeats *slfmd_heartbeats_new(void);
void slfmd_heartbeats_free(slfmd_heartbeats *hb);

/* Registers a thread ("acquisition"); allowance_ms: the longest gap between beats that still counts
 * as healthy. Returns NULL if the table is full (the thread then runs unwatched, logged). */
slfmd_heartbeat *slfmd_heartbeat_register(slfmd_heartbeats *hb, const char *name, uint32_t allowance_ms);
void slfmd_heartbeat_unregister(slfmd_heartbeat *h);   /* NULL is fine */
void slfmd_heartbeat_beat(slfmd_heartbeat *h);          /* NULL is fine */

/* True if every registered thread beat within its allowance. If not, *stale (may be NULL) gets the
 * name of the first stale thread (valid until it unregisters). */
bool slfmd_heartbeats_healthy(slfmd_heartbeats *hb, const char **stale);

/* {"<name>": {"last_beat_ms_ago": n, "allowance_ms": n, "healthy": bool}, ...} (new reference). */
json_t *slfmd_heartbeats_json(slfmd_heartbeats *hb);

#endif
