/* The recorder: the ring's lossless consumer. It writes every frame queued for it, in order, with its
 * metadata, into OME-TIFF files under <state_dir>/recordings/acq-NNNNNN-<UTC time>/:
 *   raw-000001.ome.tif, raw-000002.ome.tif, ...  raw frames, rotated before rotate_bytes
 *                                                (daemon/raw_tiff.h: valid after every page, renamed
 *                                                into place when complete);
 *   volumes/vol-<id>-<mode>.ome.tif              published volumes (recon/ome_tiff.h, atomic);
 *   acquisition.json                             the request and configuration at start, the counters
 *                                                and the list of files at the end (atomic).
 * A frame is written once the galvo has confirmed its scan position (daemon/galvo_monitor.h); one the
 * galvo could not confirm is written with scan_index -1 and flag "unverified" (never mislabelled).
 * A write that fails (disk full, I/O error) completes the current file with every frame written so far,
 * stops recording with an error event, and counts every later frame as not recorded; the acquisition is
 * then stopped by the core. Files completed before are never touched again.
 */
#ifndef SLFM_DAEMON_RECORDER_H
#define SLFM_DAEMON_RECORDER_H

#include "daemon/api.h"
#include "daemon/counters.h"
#include "daemon/galvo_monitor.h"
#include "daemon/heartbeat.h"
#include "daemon/ring.h"

#include <jansson.h>
#include <stdbool.h>
#include <stdint.h>

typedef struct recorder recorder;

typedef struct {
    void *ctx;
    /* A fatal recording error (called from the recorder thread, once per acquisition). */
    void (*error)(void *ctx, const char *message);
} recorder_callbacks;

int recorder_create(ring *r, slfmd_counters *counters, slfmd_heartbeats *hb, galvo_monitor *gm,
                    const recorder_callbacks *cb, recorder **out);
void recorder_free(recorder *rec); /* after recorder_end */

/* The ring was replaced (between acquisitions, while idle). */
void recorder_set_ring(recorder *rec, ring *r);

/* Starts recording acquisition `number` into a new directory under state_dir/recordings; the
 * metadata object (request, configuration, optics) goes into acquisition.json and every raw file's
 * OME annotation. pixel_um: sensor pixel in object space. */
int recorder_begin(recorder *rec, const char *state_dir, uint64_t number, const json_t *metadata, double pixel_um,
                   uint64_t rotate_bytes, bool volumes);
/* The producer queued a frame (wakes the thread; never blocks). */
void recorder_notify(recorder *rec);
/* The acquisition has published its last frame: writes out the backlog, completes the files and
 * acquisition.json, and returns (calling beat(ctx) while it waits). */
void recorder_end(recorder *rec, void (*beat)(void *ctx), void *beat_ctx);

/* Writes a published volume into the acquisition's volumes/ directory (from the caller's thread).
 * Returns 0 if written or not wanted, -1 on failure (logged, counted). */
int recorder_write_volume(recorder *rec, const slfmd_volume *v);

/* Fault injection (tests, the benchmark): sleep this long before each frame is written, as a slow disk
 * would. 0: off. */
void recorder_inject_delay(recorder *rec, uint32_t us_per_frame);

bool recorder_active(recorder *rec);
bool recorder_failed(recorder *rec);
/* {"state": "idle"|"recording"|"draining"|"error", "dir", "files", "bytes", "frames", "current_file",
 *  "backlog", "error"} */
json_t *recorder_json(recorder *rec);

#endif
