/* The simulated camera's light-field frames (sim.source "lightfield"): a simulated sample seen through
 * the configured optics, with photon and read noise and sample motion, scan position by scan position.
 *
 * At start it takes the PSF of every nnum^2 view from the state directory's cache (generated on first
 * use, daemon/psf_cache.h), makes a sample (sim/sample.h) on a square field of sim.lenslets lenslets,
 * and measures sim.cycles scan cycles of it (sim/measure.h), each with its own sample motion during the
 * scan (sim.motion_px peak displacement, a different direction per cycle): the moving sample that
 * motion correction is for. Frame t of a cycle is what the camera sees with the galvo at table entry t.
 * The camera then serves, for every exposure, the frame of the galvo entry the simulated galvo really
 * holds, cycling through the measured cycles at each wrap of the galvo back to entry 0, so the frames
 * follow the scan (a stuck galvo gives the same entry again, as a real one would).
 *
 * Ground truth: <state_dir>/sim/gt.tif, the sample (float32 ZYX on the volume grid, JSON metadata); each
 * cycle's motion displaces it around the scan's centre time, which sees it as it is.
 *
 * The preparation (PSF, sample, measurements: seconds to minutes) runs on its own thread, started by
 * create, so slfmd listens and reports its progress meanwhile; an acquisition waits for it
 * (sim_source_wait). Until it is ready fill() fails and the JSON says "preparing" with the progress.
 *
 * Threads: create/wait/free from the control thread; fill() from the camera's simulator thread only;
 * json from any thread.
 */
#ifndef SLFM_DAEMON_SIM_SOURCE_H
#define SLFM_DAEMON_SIM_SOURCE_H

#include "daemon/config.h"
#include "drivers/camera.h"

#include <jansson.h>
#include <stdbool.h>
#include <stddef.h>

typedef struct sim_source sim_source;

/* Starts the preparation of c's simulated sample (the geometry is known at once). */
int sim_source_create(const slfmd_config *c, sim_source **out);
/* Stops a preparation still running (at its next progress report or cycle) and frees everything. */
void sim_source_free(sim_source *s);

/* Waits until the preparation is done: 0 when ready, -1 (slfm_error) when it failed or when
 * cancelled(ctx) became true. beat(ctx) runs every 200 ms, progress(ctx, what) at every change of what
 * the preparation is doing (each may be NULL). */
int sim_source_wait(sim_source *s, void (*beat)(void *ctx), bool (*cancelled)(void *ctx), void *ctx,
                    void (*progress)(void *ctx, const char *what));

/* The sensor the frames fill (lenslets * nnum square). */
void sim_source_frame_size(const sim_source *s, int *height, int *width);

/* Fills dst (the camera's ROI of the sensor, Mono16 or Mono12) with the frame of galvo entry `entry`.
 * Returns 0 or -1. */
int sim_source_fill(sim_source *s, int entry, uint32_t x, uint32_t y, uint32_t width, uint32_t height,
                    slfm_pixel_format format, void *dst, size_t dst_size);

/* {"state": "preparing"|"ready"|"failed", "progress", and once ready "sample", "photons", "motion_px",
 * "cycles", "lenslets", "ground_truth": [...files], "psf"; "error" when it failed} */
json_t *sim_source_json(sim_source *s);

#endif
