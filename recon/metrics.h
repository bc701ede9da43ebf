/* Quality metrics of reconstructed volumes: RMSE, PSNR, SSIM, MS-SSIM, bead FWHM and the reprojection
 * error against measured views. Definitions and conventions in full: docs/metrics.md.
 *
 * Shapes: volumes are [depth][height][width] float32, row-major (a 2D image is depth 1). The reference
 * X (ground truth) always comes first, the test volume Y second; both must have the same shape.
 * Every function checks that its inputs are finite (a NaN or Inf fails naming the array and the voxel)
 * and never returns a NaN or Inf. Sums accumulate in double. Results do not depend on the thread count.
 * Nothing here allocates memory the caller must free, except slfm_bead_result (slfm_bead_result_free).
 */
#ifndef SLFM_RECON_METRICS_H
#define SLFM_RECON_METRICS_H

#include "recon/projector.h"

#include <stdbool.h>
#include <stddef.h>

/* ---- Input checks (metrics_basic.c) ---- */

/* Fails unless both shapes have positive sizes and agree; `what` names the pair in the message. */
int slfm_metrics_check_shapes(int d1, int h1, int w1, int d2, int h2, int w2, const char *what);

/* Fails naming `name` and the first non-finite voxel as (z, y, x) of a [d][h][w] array. */
int slfm_metrics_check_finite(const float *data, int depth, int height, int width, const char *name);

/* The data range R of the conventions: max(X) of the reference when `data_range` is 0, else
 * data_range itself. Fails (a clear message) when the result is not positive: an all-zero or negative
 * reference has no peak, so PSNR and SSIM need an explicit data range. */
int slfm_metrics_data_range(const float *ref, size_t n, double data_range, double *out);

/* ---- Pixel errors (metrics_basic.c) ---- */

/* MSE = mean((X - Y)^2), RMSE = sqrt(MSE). */
int slfm_mse(const float *ref, const float *test, size_t n, double *mse);
int slfm_rmse(const float *ref, const float *test, size_t n, double *rmse);

/* PSNR = 10 log10(R^2 / MSE) in dB, R from slfm_metrics_data_range(). Identical inputs (MSE below
 * (R * 2^-24)^2, float32's resolution at the peak) give the cap SLFM_PSNR_MAX_DB instead of +Inf. */
#define SLFM_PSNR_MAX_DB 144.49439791871097 /* 10 log10(2^48) */
int slfm_psnr(const float *ref, const float *test, size_t n, double data_range, double *psnr_db);

/* ---- SSIM and MS-SSIM (ssim.c, ms_ssim.c) ----
 *
 * Wang et al. 2004 with a Gaussian window: radius 5 (11 taps), sigma 1.5, weights normalised to unit
 * sum (scipy.ndimage's kernel), C1 = (0.01 R)^2, C2 = (0.03 R)^2, population (co)variances. The SSIM
 * and contrast-structure (cs) maps are averaged over the valid region, the positions whose whole
 * window lies inside the volume (5 voxels cropped from every side of every windowed axis): exactly
 * scikit-image's structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
 * data_range=R), whose boundary mode then never matters. */

typedef enum {
    SLFM_SSIM_WINDOW_AUTO = 0, /* 3D when depth >= 11, otherwise 2D per plane */
    SLFM_SSIM_WINDOW_3D,       /* 11x11x11 window; needs every axis >= 11 */
    SLFM_SSIM_WINDOW_2D,       /* 11x11 window in each plane; the mean runs over all planes */
} slfm_ssim_window;

enum { SLFM_SSIM_RADIUS = 5, SLFM_SSIM_WINDOW = 2 * SLFM_SSIM_RADIUS + 1, SLFM_MS_SSIM_MAX_SCALES = 5 };

typedef struct {
    slfm_ssim_window window;
    double data_range; /* R; 0: max of the reference */
    int threads;       /* 0: OpenMP default */
} slfm_ssim_options;

typedef struct {
    double ssim;       /* mean SSIM over the valid region, in [-1, 1] */
    double cs;         /* mean contrast-structure term (2 s_xy + C2) / (s_x^2 + s_y^2 + C2) */
    double data_range; /* the R used */
    int window_dims;   /* 2 or 3 */
} slfm_ssim_result;

/* opt may be NULL (defaults). Fails when an axis is shorter than the window (11), naming the shape. */
int slfm_ssim(const float *ref, const float *test, int depth, int height, int width,
              const slfm_ssim_options *opt, slfm_ssim_result *out);

/* MS-SSIM (Wang, Simoncelli, Bovik 2003) over up to 5 scales with weights w_s = e^{-(s-3)^2/2} / sum:
 *     MS-SSIM = prod_{s<M} max(cs_s, 0)^{w_s} * max(ssim_M, 0)^{w_M}
 * (negative terms clamp to 0 so a fractional power stays real). Scale s+1 is scale s averaged over
 * 2x2 blocks laterally (a trailing odd row or column is dropped); with a 3D window also over 2 planes
 * axially while the pooled depth keeps >= 11 planes, laterally only after that. One R (from the
 * full-resolution reference) serves every scale. Volumes too small for 5 scales (the smallest scale's
 * lateral sides must stay >= 11, e.g. >= 176 pixels for 5 scales) use the largest M that fits, with the
 * weights of s = 1..M renormalised; M = 1 is plain SSIM. */
typedef struct {
    double ms_ssim;
    int scales;                                   /* M */
    int window_dims;                              /* 2 or 3 */
    double data_range;
    double weights[SLFM_MS_SSIM_MAX_SCALES];      /* renormalised over the M scales used */
    double ssim[SLFM_MS_SSIM_MAX_SCALES];         /* mean SSIM per scale */
    double cs[SLFM_MS_SSIM_MAX_SCALES];           /* mean cs per scale */
    int depth[SLFM_MS_SSIM_MAX_SCALES], height[SLFM_MS_SSIM_MAX_SCALES], width[SLFM_MS_SSIM_MAX_SCALES];
} slfm_ms_ssim_result;

int slfm_ms_ssim(const float *ref, const float *test, int depth, int height, int width,
                 const slfm_ssim_options *opt, slfm_ms_ssim_result *out);

/* The MS-SSIM weights e^{-(s-3)^2/2} of scales s = 1..scales, normalised to unit sum. */
void slfm_ms_ssim_weights(int scales, double *weights);

/* ---- Quality after the least-squares intensity scale (quality_scaled.c) ----
 *
 * Reconstructions come in arbitrary units, so the test volume Y is first scaled onto the reference X by
 * s* = <X, Y> / <Y, Y> (s* = 1 when Y is all zero), then scored: PSNR (data range max X) and MS-SSIM with
 * the default options (3D window when depth >= 11, docs/metrics.md). corr is the Pearson correlation of X and
 * Y over all voxels (0 when either is constant): MS-SSIM alone cannot rank results on mostly-empty samples,
 * where a near-empty volume scores high. scaled [n] (caller-owned) receives s* Y; it may be test itself (in
 * place). Sums in double. */
typedef struct {
    double scale, psnr, ms_ssim, corr;
} slfm_scaled_quality;

int slfm_quality_scaled(const float *ref, const float *test, int depth, int height, int width, float *scaled,
                        slfm_scaled_quality *out);

/* ---- Bead FWHM (bead_fwhm.c) ----
 *
 * Finds bright isolated beads and fits, through each bead's brightest voxel, the line profiles along x,
 * y and z with a 1D Gaussian plus offset  f(t) = b + A exp(-(t - mu)^2 / (2 s^2))  by Levenberg-
 * Marquardt (samples are taken as point samples). FWHM = 2 sqrt(2 ln 2) s times the voxel size.
 * Candidates: voxels above the threshold that are the maximum of their +-2 voxel box (ties: the first in
 * memory order). A bead is used when it is at least the profile half-window from every border, no
 * other candidate lies within twice the half-window (laterally and axially), and all its fits (x, y,
 * and z when depth > 1) converge with A > 0, |mu| <= 1.5 voxels and 0.3 <= s <= half-window / 2.5.
 * A fit wider than half-window / 3.5 is repeated once with the half-window grown to ceil(3.5 s)
 * (capped by max_half_window, the border and the nearest other candidate along the profile). */
typedef struct {
    double voxel_um[3];        /* x, y, z sizes in µm (all > 0) */
    double threshold;          /* absolute candidate threshold; 0: relative */
    double threshold_rel;      /* threshold = median + rel * (max - median); 0: 0.3 */
    int half_window_xy;        /* profile half-length in voxels; 0: 8 */
    int half_window_z;         /* 0: 8 (limited to (depth - 1) / 2) */
    int max_half_window;       /* adaptive growth limit; 0: 24 */
    int max_beads;             /* brightest candidates examined; 0: 2000 */
} slfm_bead_options;

typedef struct {
    int x, y, z;               /* brightest voxel */
    float peak;
    double fwhm_um[3];         /* x, y, z; 0 where not fitted */
    double center[3];          /* fitted sub-voxel centre (x, y, z), voxels */
    bool used;                 /* passed every test and entered the medians */
    const char *rejected;      /* why not (static string), NULL when used */
} slfm_bead;

typedef struct {
    int candidates;            /* local maxima above the threshold */
    int beads_used;
    double threshold;          /* the absolute threshold applied */
    double fwhm_x_um, fwhm_y_um, fwhm_z_um;  /* medians over the used beads; 0 when none */
    double fwhm_lateral_um;    /* median over the pooled x and y FWHMs */
    double fwhm_axial_um;      /* = fwhm_z_um; 0 for a 2D image */
    int nbeads;                /* entries in beads[] (the examined candidates, brightest first) */
    slfm_bead *beads;          /* malloc'd; slfm_bead_result_free */
} slfm_bead_result;

int slfm_bead_fwhm(const float *volume, int depth, int height, int width, const slfm_bead_options *opt,
                   slfm_bead_result *out);
void slfm_bead_result_free(slfm_bead_result *r);

/* The 1D fit underneath (exposed for tests and other stages): fits b + A exp(-(t - mu)^2 / (2 s^2)) to
 * samples y[i] at t = i - center, i in [0, n). params in/out: {A, mu, s, b}; when params[2] <= 0 an
 * initial guess is made from the samples. Returns 0 when converged, -1 (message set) otherwise. */
int slfm_gauss1d_fit(const double *y, int n, int center, double params[4]);

/* ---- Information content and throughput (information.c) ----
 *
 * The seed's processing throughput (issue 9): information content per second,
 *     I = sum over axial blocks b of 16 Dx Dy Dz_b / (r_xy,b^2 r_z,b),   throughput = I / t_volume,
 * with Dx = width * voxel x, Dy = height * voxel y, Dz_b = the block's planes * voxel z (µm) and r the
 * measured resolutions (bead FWHM, µm) of the block. The volume is split into `blocks` axial blocks of
 * near-equal depth (plane ranges [floor(b D / B), floor((b + 1) D / B))); the beads found by
 * slfm_bead_fwhm over the whole volume are assigned to the block holding their fitted z centre and
 * each block uses the medians of its beads. A block without a measured bead contributes nothing (it is
 * counted in blocks_unmeasured): the content is never inflated by a guessed resolution. */
enum { SLFM_INFO_MAX_BLOCKS = 64 };

typedef struct {
    int blocks, blocks_unmeasured;
    double content;                                  /* I, dimensionless (resolvable voxels) */
    int z_first[SLFM_INFO_MAX_BLOCKS], z_count[SLFM_INFO_MAX_BLOCKS];
    int beads[SLFM_INFO_MAX_BLOCKS];                 /* beads used per block */
    double r_xy_um[SLFM_INFO_MAX_BLOCKS], r_z_um[SLFM_INFO_MAX_BLOCKS]; /* 0 where unmeasured */
} slfm_information_result;

/* 16 Dx Dy Dz / (r_xy^2 r_z) of one block (all in µm; resolutions > 0). */
double slfm_information_block(double dx_um, double dy_um, double dz_um, double r_xy_um, double r_z_um);

/* Measures beads (opt as for slfm_bead_fwhm; the volume needs depth >= 7 for axial fits) and sums the
 * content over `blocks` axial blocks (1..SLFM_INFO_MAX_BLOCKS, at most the depth). */
int slfm_information_content(const float *volume, int depth, int height, int width, const slfm_bead_options *opt,
                             int blocks, slfm_information_result *out);

/* I / seconds; fails for seconds <= 0. */
int slfm_information_throughput(const slfm_information_result *info, double seconds, double *per_second);

/* ---- Reprojection error (reprojection.c) ----
 *
 * Usable without ground truth: how well the volume x explains the measured views y through the
 * forward model A of the projector (the selected views only):
 *     e = || s A x - y ||_2 / || y ||_2
 * with s = 1, or with fit_scale the least-squares s* = <A x, y> / <A x, A x> (s = 1 when A x = 0),
 * which makes e insensitive to the volume's overall intensity scale. Per-view errors use the same s. */
typedef struct {
    double error;              /* e over all views */
    double scale;              /* s used */
    double forward_norm;       /* ||A x|| */
    double measured_norm;      /* ||y|| */
} slfm_reprojection_result;

/* forward and measured: [nviews][n_per_view]. per_view: NULL or nviews values
 * || s A_a x - y_a || / (|| y || / sqrt(nviews)), normalised by the RMS view norm so that
 * e^2 = mean(per_view^2) and an all-zero view needs no special case. Fails when y is all zero. */
int slfm_reprojection_error_arrays(const float *forward, const float *measured, int nviews, size_t n_per_view,
                                   bool fit_scale, slfm_reprojection_result *out, double *per_view);

/* Projects the volume ([depth_count][H][W] of the projector's plan) through `views` and compares with
 * measured ([nviews][mheight][mwidth], which must be the projector's measurement grid). */
int slfm_reprojection_error(slfm_projector *projector, const float *volume, const float *measured,
                            const int *views, int nviews, int mheight, int mwidth, bool fit_scale,
                            slfm_reprojection_result *out, double *per_view);

#endif
