/* One simulated acquisition held in memory, for the benchmarks that score reconstructions against the
 * ground truth (`slfm bench trade`, `slfm bench rl`): sample (sim/sample.h) -> forward model through
 * sim_psf (all nnum^2 views; an aberrated PSF gives an aberrated acquisition) -> photons, shot and read
 * noise, 16-bit camera (sim/measure.h, default noise) -> the scan^2 raw frames realigned into views
 * (recon/realign.h) -> the views rec_psf uses, in its channel order.
 * Ownership: sim_dataset_make allocates truth and views; sim_dataset_free releases them (also after a
 * failed make). */
#ifndef SLFM_DAEMON_SIM_DATASET_H
#define SLFM_DAEMON_SIM_DATASET_H

#include "recon/optics.h"
#include "recon/psf.h"
#include "sim/sample.h"

#include <stdbool.h>
#include <stdint.h>

typedef struct {
    const char *sample; /* the sample kind's name (static) */
    double photons;     /* expected photo-electrons at the bright quantile */
    float *truth;       /* [D][H][W] on the volume grid, sim_psf's depths */
    float *views;       /* [rec_psf->nviews][mh][mw] camera units (ADU, offset included) */
    int D, H, W, mh, mw;
    double background;  /* the camera offset (ADU) */
    bool moving;        /* measured with sample motion during the scan cycle (the truth: its central time) */
} sim_dataset;

/* size: measurement pixels per view side (a multiple of the scan). seed: the sample's; the noise draws
 * from a seed derived from it. motion_px > 0: the sample drifts by up to motion_px volume pixels (rigid)
 * and deforms by up to half that (non-rigid) during the scan cycle, as `slfm sim --motion PX` does; 0: a
 * still sample. Returns 0, or -1 with slfm_error() set. */
int sim_dataset_make(const slfm_optics *op, const slfm_psf *sim_psf, const slfm_psf *rec_psf, slfm_sample_kind kind,
                     double photons, int size, uint64_t seed, double motion_px, sim_dataset *ds);
void sim_dataset_free(sim_dataset *ds);

#endif
