/* Scoring a reconstruction against a simulation's ground truth, shared by the quality tools
 * (`slfm bench rl`, tests/rl_quality):
 *  - rl_assess_score: MS-SSIM and PSNR after the least-squares intensity scale s* = <gt, x> / <x, x>
 *    (reconstructions are in camera units, the truth in the simulator's: this measures structure);
 *  - rl_assess_register: a rigid sub-voxel translation of x onto the truth (an aberration's mean tilt
 *    and defocus move the whole image, and no correction can know where the sample "really" is);
 *  - rl_assess_true_shifts: the true per-view shifts of an aberrated PSF (depth-averaged centroid minus
 *    the ideal PSF's, in measurement samples, centre view and defocus removed as the estimators do), to
 *    compare DAO's and preDAO's estimates with (rl_assess_pearson).
 * Volumes are [d][h][w] float32. */
#ifndef SLFM_DAEMON_RL_ASSESS_H
#define SLFM_DAEMON_RL_ASSESS_H

#include "recon/psf.h"
#include "recon/rl.h"
#include "recon/views.h"

#include <stdbool.h>
#include <stddef.h>

/* scratch: d*h*w floats. Returns 0, or -1 with slfm_error() set. */
int rl_assess_score(const float *gt, const float *x, int d, int h, int w, float *scratch, double *ms_ssim,
                    double *psnr);

/* out <- x translated onto gt: the peak of their circular cross-correlation (means removed) within +-8
 * voxels laterally and +-min(4, d/2) axially, refined by a parabola per axis, applied by trilinear
 * interpolation with clamped edges; shift (z, y, x voxels): out(p) = x(p + shift). Returns 0 or -1. */
int rl_assess_register(const float *gt, const float *x, int d, int h, int w, float *out, double shift[3]);

/* out[2k], out[2k+1] <- the true (dy, dx) of used view k, whose index into ideal's views is used[k];
 * views[k] receives that view. mean_reference: fit against the views' mean instead of the centre view.
 * ideal and aberrated must have the same depths. Returns 0, or -1 (a view or the centre view missing). */
int rl_assess_true_shifts(const slfm_psf *ideal, const slfm_psf *aberrated, const int *used, int nused,
                          bool mean_reference, float *out, slfm_view *views);

/* Adds each used view's DAO shift, averaged over the tiles, to est[2 k], est[2 k + 1] (k < nused, volume
 * px): after preDAO, DAO measures what preDAO left, so the total correction is the sum. */
void rl_assess_add_dao_shifts(const slfm_rl *rl, int nused, float *est);
double rl_assess_pearson(const float *a, const float *b, int n); /* 0 when either is constant */
double rl_assess_rms_diff(const float *a, const float *b, int n);

#endif
