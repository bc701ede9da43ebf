/* slfmd's core: the devices, ring, acquisition, recorder and pipeline behind daemon/api.h.
 *
 * State machine (status "state"):
 *   idle --start--> starting --devices up--> acquiring --stop/limit--> stopping --drained--> idle
 *   starting --failure--> error;  acquiring --camera timeout--> error --frames again--> acquiring
 *   acquiring --fatal (recorder behind or disk full, galvo unplugged or faulty, camera error)-->
 *       stopping --drained--> error (until the next start)
 * A control thread carries out starts and stops (device work never runs on an HTTP thread); every API
 * operation only reads snapshots, takes short locks and queues commands, so it returns promptly.
 * Stopping always drains: the camera gives back every slot, the recorder writes every queued frame,
 * and the pipeline finishes the cycles it holds.
 */
#ifndef SLFM_DAEMON_CORE_H
#define SLFM_DAEMON_CORE_H

#include "daemon/api.h"
#include "daemon/config.h"
#include "daemon/heartbeat.h"
#include "daemon/pipeline.h"
#include "daemon/rig.h"

#include <stdbool.h>
#include <stddef.h>

typedef struct slfmd_core slfmd_core;

typedef struct {
    slfmd_config cfg;                  /* validated; state_dir resolved */
    const char *config_path;           /* shown in status (NULL: built-in defaults) */
    bool simulated;                    /* slfmd --sim */
    const char *version;
    const stage_ops *const *stages;    /* NULL: the built-in stages (tests inject their own) */
} slfmd_core_options;

/* Opens the devices, allocates the ring and starts the core's threads. Fails naming the device or
 * resource. */
int slfmd_core_create(const slfmd_core_options *o, slfmd_core **out);
/* Stops any acquisition (draining everything) and frees. */
void slfmd_core_free(slfmd_core *c);

const slfmd_api *slfmd_core_api(slfmd_core *c);
slfmd_heartbeats *slfmd_core_heartbeats(slfmd_core *c);

/* SIGTERM: stop acquiring, drain, flush the recorder; returns when done. */
void slfmd_core_shutdown(slfmd_core *c);
/* The same without waiting: the control thread does it; slfmd_core_stopped() tells when it is done
 * (the state descriptor becomes readable then too). */
void slfmd_core_request_shutdown(slfmd_core *c);
bool slfmd_core_stopped(slfmd_core *c);
/* SIGHUP: applies a new configuration (already validated) if it can be; a change that needs a
 * restart (state_dir, listen) is reported in *msg and not applied; device changes apply at the next
 * acquisition. Returns 0 if applied, -1 with *msg if rejected. */
int slfmd_core_reload(slfmd_core *c, const slfmd_config *cfg, char *msg, size_t cap);

/* A descriptor that becomes readable when the state changes (for STATUS= lines). Reading it is the
 * caller's job (an eventfd counter). */
int slfmd_core_state_fd(slfmd_core *c);
/* One line for systemd's STATUS=. */
void slfmd_core_status_line(slfmd_core *c, char *buf, size_t cap);
/* The state name ("idle", "acquiring", ...). */
const char *slfmd_core_state(slfmd_core *c);

/* For tests and the benchmark: the rig (fault injection on the simulated devices) and the recorder
 * (recorder_inject_delay). */
rig *slfmd_core_rig(slfmd_core *c);
struct recorder;
struct recorder *slfmd_core_recorder(slfmd_core *c);

#endif
