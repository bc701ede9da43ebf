/* The compensated TW fusion of one view for a given r map, streamed through a TW plan: what a TW-Net trained
 * with motion compensation (recon/twnet_train.h, `adaptive_compensate`) runs at inference.
 *
 *     out = TW(r) with X1 - c as the raw term,   c = (tau - 4) a g + (tau - 4)^2 aq q
 *
 * g and q are the slope and curvature of each pixel's second-order fit over its nine X_t, and a, aq the Wiener
 * gains of recon/motion_adaptive.h (window, kappa). The difference from slfm_tw_adaptive_compensation is where
 * the gains' statistics are sampled. Here the boxed energies G = box(g^2), Q = box(q^2) and S2 = box(s2) are
 * computed on a lattice of one pixel per lenslet: lenslet (p, q) contributes its pixel (3p + p % 3,
 * 3q + q % 3), so every 3 x 3 block of lenslets samples each of the nine positions in the lenslet once. (The
 * interpolation floor that S2 measures depends on the position; one fixed position would bias it.) They are
 * box-averaged over 2 ((window / 2) / 3) + 1 lenslets, the same extent in pixels to within 2, and each lenslet's
 * nine pixels take its gains. The gains are regional averages over about 8,000 pixels either way, so the
 * lattice changes them little (docs/motion.md, "Compensation", measures how little). It is 1/9 of the
 * statistics' work, and the nine full-size X_t are never stored: the cost is that of slfm_tw_plan_correct
 * plus about a fifth.
 *
 * Views of any size the plan has (h, w >= 1); the window is clamped to what the lattice allows. Single-threaded;
 * no allocation; out may alias view.
 */
#ifndef SLFM_RECON_MOTION_COMPENSATED_H
#define SLFM_RECON_MOTION_COMPENSATED_H

#include "recon/motion_adaptive.h"
#include "recon/motion_tw.h"

#include <stddef.h>

/* Scratch floats slfm_tw_compensated_fuse needs with this plan. */
size_t slfm_tw_compensated_scratch_floats(const slfm_tw_plan *plan);

/* out [3h][3w] = the compensated fusion of view [3h][3w] (finite values) with r_map [3h][3w] (values in
 * [0, 1]; NULL: r = 1, out = X1 - c with no fusion), the plan's size and order. p gives window and kappa
 * (slfm_tw_adaptive_validate'd; its other fields are not used). compensation [3h][3w] receives c when not
 * NULL. scratch: caller-owned, slfm_tw_compensated_scratch_floats(plan) floats. */
void slfm_tw_compensated_fuse(const slfm_tw_plan *plan, const float *view, const slfm_tw_adaptive_params *p,
                              const float *r_map, float *out, float *compensation, float *scratch);

#endif
