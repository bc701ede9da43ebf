/* One simulated acquisition from the command line (`slfm sim`, `slfm demo`): PSF (given, cached or
 * generated), sample, measurement, realignment, and the files
 *     DIR/gt.tif     ground truth [depth][H][W] float32 on the volume grid
 *     DIR/raw.tif    the scan^2 raw frames in acquisition order, uint16 (page descriptions {"t","phase"})
 *     DIR/views.tif  the realigned light field, all nnum^2 views as pages (index (u+c)*nnum + (v+c)), float32
 *     DIR/mip.png    (optional) XY | XZ | YZ maximum-intensity projections of the ground truth
 * each with the simulation's JSON metadata (optics, sample, seed, photons, noise, aberration, motion) in
 * its ImageDescription. */
#ifndef SLFM_DAEMON_SIM_RUN_H
#define SLFM_DAEMON_SIM_RUN_H

#include "recon/optics.h"
#include "sim/measure.h"
#include "sim/sample.h"

#include <stdbool.h>

typedef struct {
    slfm_optics optics;
    slfm_sample_options sample;
    slfm_measure_options measure;
    double aberration_rms;   /* waves; 0: none */
    int size;                /* measurement pixels per view side (multiple of scan) */
    const char *psf_path;    /* NULL: generate (cached) */
    const char *cache_dir;   /* NULL: the default */
    bool use_cache;
    const char *out_dir;
    bool write_mip;
    bool progress;           /* progress bar for PSF generation */
    const char *command;     /* for messages: "sim" or "demo" */
} sim_run_options;

/* Returns 0, or -1 with slfm_error() set. */
int sim_run(const sim_run_options *o);

#endif
