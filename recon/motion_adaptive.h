/* A per-pixel r for the time-weighted fusion (recon/motion_tw.h), estimated from the view alone: no
 * ground truth, no network ("adaptive TW"). It is a motion-correction method of its own and the
 * self-supervised training target of TW-Net (recon/twnet_train.h, target "adaptive").
 *
 * Model. At pixel p, X_t(p) (the ShiftCubic of the exposure at time t) is the scene at time t plus an
 * interpolation error; for a locally steady motion the scene changes linearly in t:
 *     X_t(p) = S(p) + (t - 4) g(p) + e_t(p),
 * S the motion-free view at the central time, g the change per exposure, e_t the interpolation error and
 * noise (e = 0 at the pixel's own exposure tau(p), where X_t is the sample itself). Least squares over the
 * nine times gives
 *     g = sum_t (t - 4) X_t / 60,   s2 = sum_t (X_t - mean X - (t - 4) g)^2 / 7
 * (60 = sum (t - 4)^2; 7 degrees of freedom). Both are averaged over a window (motion is locally coherent;
 * the window averages noise and feature-to-feature scatter): G = box(g^2), S2 = box(s2). Without motion the
 * slope still picks up interpolation error, E[g^2] = s2 / 60 for independent errors and more when they are
 * correlated across t; kappa removes that floor: Gm = max(G - kappa S2 / 60, 0).
 * The fusion's error at p is then r (tau - 4) g + (1 - r) sum_{t != tau} w_t(r) e_t (the motion terms of
 * the weighted sum cancel: the weights are symmetric about t = 4), with expected square
 *     M(r) = r^2 (tau - 4)^2 Gm + (1 - r)^2 S2 (sum_t w_t(r)^2 - w_tau(r)^2),
 * and r(p) minimises M over r = 0, 0.05, ..., 1 (ties go to the larger r: trust the raw view). A pixel of
 * the central exposure (tau = 4) gets r = 1 (there TW is the sample itself whatever r). Optionally r is
 * box-smoothed (`smooth`, 1 = off) over the other pixels.
 *
 * Compensation (`compensate`). The raw pixel's motion error can also be estimated and removed before the
 * fusion instead of only being traded against interpolation blur. The fit then has a second order,
 *     X_t(p) = m + (t - 4) g + ((t - 4)^2 - 20/3) q + e_t   (s2 with 6 degrees of freedom),
 * so the raw pixel's motion error X_tau - X(4) is (tau - 4) g + (tau - 4)^2 q, and
 *     X1' = X1 - c,   c = (tau - 4) a g + (tau - 4)^2 aq q,
 * with Wiener gains a = Gm / G and aq = Qm / Q (Q = box(q^2), Qm = max(Q - kappa S2 / 308, 0): 308 is the
 * quadratic basis' sum of squares). X1' keeps the raw view's full resolution, which the interpolated X_t
 * lack. What is left, Gm (1 - a) of slope and Qm (1 - aq) of curvature, is traded as above; the curvature
 * also biases the weighted sum (its weights do not cancel it), so
 *     M(r) = r^2 (tau - 4)^2 Gm (1 - a) + (r (tau - 4)^2 + (1 - r) sum_t w_t (t - 4)^2)^2 Qm (1 - aq)
 *            + b (1 - r)^2 S2 (sum w^2 - w_tau^2).
 * A first-order version (no q) chose r too high once the displacement was large for the features (more
 * than about a pixel per two exposures), and was then worse than no compensation; the curvature terms
 * fixed that (docs/motion.md, "Compensation"). The fusion is TW(r) with X1' in place of X1 (recon/motion.h
 * does it).
 *
 * Blur weight. M(r) scores the error of the view. A reconstruction sums many views, each blurred the same
 * way by the interpolation while their motion errors (a 3 x 3-periodic pattern shifted differently per
 * view by the depth decomposition) partly cancel; blur_weight b > 1 weighs the interpolation term by b,
 * so r is chosen for the volume rather than for the view (docs/motion.md, "Compensation").
 *
 * Defaults (window 91, kappa 2.5, no smoothing) were chosen on simulated views of seeds 7000.. (neither
 * the training streams 1000.. nor the held-out 5000..) by the PSNR of TW(r) against the still, noise-free
 * views: docs/motion.md, "Adaptive TW". Units: any (r is invariant to an affine change of the view's
 * units). Cost: about 60 flops per pixel plus two box filters; no allocation.
 */
#ifndef SLFM_RECON_MOTION_ADAPTIVE_H
#define SLFM_RECON_MOTION_ADAPTIVE_H

#include <stdbool.h>
#include <stddef.h>

typedef struct {
    int window;   /* odd, the averaging window of G and S2 in pixels */
    float kappa;  /* >= 0, the interpolation-error floor of the slope removed, in units of S2 / 60 */
    int smooth;   /* odd, the box smoothing of the r map (1: none) */
    bool compensate; /* also estimate the raw pixel's motion error (see above); default false */
    float blur_weight; /* >= 0, weight of the interpolation term in M(r) (default 1; see above) */
} slfm_tw_adaptive_params;

void slfm_tw_adaptive_defaults(slfm_tw_adaptive_params *p);

/* The fit's bases over t = 0..8: the slope's (t - 4), sum of squares 60; the centred quadratic's
 * (t - 4)^2 - 20/3 (its mean 60 / 9 removed), sum of squares 308. */
#define SLFM_TW_SLOPE_NORM 60.0
#define SLFM_TW_QUAD_MEAN (60.0 / 9.0)
#define SLFM_TW_QUAD_NORM 308.0

/* The Wiener gain of a fitted coefficient with boxed energy E (G or Q) and residual variance S2: the
 * energy kept Em = max(E - kappa S2 / norm, 0) (norm: the basis' sum of squares) into *kept, and the gain
 * Em / E (0 where E = 0). */
static inline double slfm_tw_wiener_gain(double E, double S2, float kappa, double norm, double *kept)
{
    const double m = E - kappa * S2 / norm;
    *kept = m > 0 ? m : 0.0;
    return E > 0 ? *kept / E : 0.0;
}

/* Fails (naming the value) unless window and smooth are odd, >= 1 and fit an H x W image
 * (window / 2 <= min(H, W) - 2), and kappa is finite and >= 0. */
int slfm_tw_adaptive_validate(const slfm_tw_adaptive_params *p, int H, int W);

/* Scratch floats slfm_tw_adaptive_r needs for an H x W image. */
size_t slfm_tw_adaptive_scratch_floats(int H, int W);

/* r_map [H][W] (H = 3h, W = 3w) from x [9][H][W], X_t in time order (slfm_tw_shift_cubic_all with the
 * same order), order[t] = the phase exposed at time t. With p->compensate, compensation [H][W] receives c,
 * the estimated motion error of each raw pixel (in the view's units; subtract it from X1 before the
 * fusion), else it is not touched and may be NULL. Non-finite X give r = 1 and c = 0 there. scratch:
 * caller-owned, slfm_tw_adaptive_scratch_floats(H, W) floats. Parameters must have passed
 * slfm_tw_adaptive_validate. */
void slfm_tw_adaptive_r(const float *x, int H, int W, const int *order, const slfm_tw_adaptive_params *p,
                        float *r_map, float *compensation, float *scratch);

/* The compensation c alone ([H][W], as slfm_tw_adaptive_r writes it with p->compensate, whatever
 * p->compensate says), for an r chosen elsewhere. Same inputs and scratch as slfm_tw_adaptive_r. The
 * full-resolution reference of recon/motion_compensated.h, which a compensated TW-Net runs with (its
 * statistics on the lenslet lattice, streamed, about a fifth of this cost). */
void slfm_tw_adaptive_compensation(const float *x, int H, int W, const int *order, const slfm_tw_adaptive_params *p,
                                   float *compensation, float *scratch);

#endif
