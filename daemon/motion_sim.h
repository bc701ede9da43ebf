/* Selected views of a simulated light field with and without sample motion, for TW-Net training data
 * and the motion-correction evaluation.
 *
 * The same physics as `slfm sim` (sim/measure.h), restricted to the views asked for: a sample
 * (sim/sample.h) on the preset's volume grid; for each time t of the scan cycle the volume warped by
 * the motion model (sim/motion.h: rigid drift plus a smooth non-rigid field, zero at the central time
 * t = 4) and projected through each view's angular PSF (recon/projector.h); view pixel
 * (3p + i, 3q + j) taken from the frame of time t with order[t] = 3i + j. The unwarped projection is
 * the motion-free ground truth. Photon scale: the 0.999 quantile of the selected static views maps to
 * `photons` photo-electrons; counts ~ Poisson(scale * v + background) * gain + N(offset, sigma^2),
 * rounded and clipped to [0, 65535], each (array, view, row) from its own forked stream.
 * Simulating only the views needed is what makes this cheap: one view costs 1/169 of `slfm sim`'s
 * projections.
 */
#ifndef SLFM_DAEMON_MOTION_SIM_H
#define SLFM_DAEMON_MOTION_SIM_H

#include "recon/optics.h"
#include "recon/psf.h"
#include "sim/motion.h"
#include "sim/sample.h"

#include <jansson.h>

typedef struct {
    int lenslets;                  /* view side in lenslets: views are (scan * lenslets)^2 pixels */
    slfm_sample_options sample;
    slfm_motion_options motion;
    double photons;                /* at the bright quantile */
    double background_photons, gain, read_offset_adu, read_sigma_adu;
    uint64_t noise_seed;
    int order[9];
} motion_sim_options;

/* 51 lenslets, bubtub seed 1, no motion, 1000 photons, background 2, gain 1, offset 100, sigma 2,
 * the default order. */
void motion_sim_options_default(motion_sim_options *o);

typedef struct {
    int nviews, height, width;     /* every array below is [nviews][height][width], ADU */
    float *moving;                 /* the moving sample, measured */
    float *static_noisy;           /* the same sample held still, measured (independent noise) */
    float *static_clean;           /* held still, no noise: gain * expected + offset (the ground truth) */
    double photon_scale;
    json_t *meta;                  /* sample, motion (true displacements), photons, noise, views */
} motion_sim_result;

/* A simulator for one PSF, view size and set of views (indices into psf->views): it owns the projector
 * (whose OTFs it caches across samples: about 0.4 GB per view at 51 lenslets). The PSF must match the
 * optics and outlive the simulator. */
typedef struct motion_sim motion_sim;
int motion_sim_create(const slfm_optics *o, const slfm_psf *psf, int lenslets, const int *views, int nviews,
                      motion_sim **out);
void motion_sim_free(motion_sim *s);

/* One sample (opt->lenslets must equal the simulator's). */
int motion_sim_run(motion_sim *s, const motion_sim_options *opt, motion_sim_result *out);
void motion_sim_result_free(motion_sim_result *r);

/* The sample volume of the last motion_sim_run, unwarped (the ground truth of a reconstruction):
 * [depth][height][width] on the preset's volume grid, owned by the simulator (valid until the next run). */
const float *motion_sim_sample_volume(const motion_sim *s, int *depth, int *height, int *width);

/* Index into psf->views of view (u, v), or -1. */
int motion_sim_view_index(const slfm_psf *psf, int u, int v);

/* The PSF of every view for these optics from the PSF cache (daemon/psf_cache.h), generating it on
 * first use, or from psf_path when given. */
int motion_sim_psf(const slfm_optics *o, const char *psf_path, slfm_psf **out);

#endif
