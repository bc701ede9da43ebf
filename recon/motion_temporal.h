/* A temporal motion test for the self-supervised TW-Net target: which pixels of a view show motion
 * between the scan exposures, judged from phase-to-phase disagreement rather than spatial contrast.
 *
 * The outlier rule (slfm_tw_outlier_mask) marks pixels that differ from their 8-neighbour mean:
 * it cannot tell a sharp static feature (a bead, a thin tube) from a motion artifact. This test looks at
 * how the disagreement between each exposure's ShiftCubic X_t and the central one X_4 grows with the time
 * between them. With D_t = X_t - X_4:
 *   - interpolation error and noise make D_t non-zero even in a still scene, by an amount that depends on
 *     where phase order[t] sits relative to phase order[4] (an axial or a diagonal one-pixel offset), not
 *     on t;
 *   - motion adds a displacement that grows with |t - 4| (linearly for a steady drift).
 * So the disagreement of the times far from the centre, F = { t : |t - 4| = 2 or 4 }, is compared with that
 * of the near ones, N = { t : |t - 4| = 1 or 3 }, each summed over a window of window x window pixels:
 *     E_F = box( sum_{t in F} D_t^2 ),  E_N = box( sum_{t in N} D_t^2 )
 * A still scene has E_F ~ E_N (the static part cancels in expectation when F and N hold the same mix of
 * axial and diagonal offsets, as the rig's default order does: two of each); steady motion gives
 * E_F / E_N -> 40 / 20 = 2. A pixel is an outlier where E_F > (1 + kappa) E_N: its neighbourhood shows
 * motion, whatever its contrast. The window averages noise and the feature-to-feature scatter of the
 * interpolation error, and makes the test regional (motion is locally coherent).
 *
 * Limits (measured, tests/test_motion_temporal.c and docs/motion.md): with window 31 and kappa 0.3 a still
 * view of beads and lines about one lenslet wide (sigma 1.2 px) has 0.4 % of its pixels marked where the
 * spatial rule at 0.05 marks 38 %, and a 1.5-pixel drift is marked on 85 %. Features much narrower than the
 * lenslet pitch (sigma 0.8 px) are undersampled by the phase sub-images: their interpolation error outgrows
 * such a drift and no window/kappa separates them (36 % of a still view marked at 15 / 0.3, only 12 % of a
 * drifting one at 15 / 1.0). A window of w pixels needs w / 2 <= min(H, W) - 2.
 *
 * Units: any (the test is a ratio); x in the units the target is formed in.
 */
#ifndef SLFM_RECON_MOTION_TEMPORAL_H
#define SLFM_RECON_MOTION_TEMPORAL_H

#include <stddef.h>

/* Fails (naming the counts) unless the far and near time sets of `order` hold the same number of axial
 * one-pixel offsets from the central phase order[4] (and so of diagonal ones): the condition under which a
 * still scene gives E_F ~ E_N. The default order passes. */
int slfm_tw_temporal_order_check(const int *order);

/* mask [H][W] = 1 where E_F > (1 + kappa) E_N, else 0; returns the count. x [9][H][W] holds X_t in time
 * order (slfm_tw_shift_cubic_all); window odd, 1..min(H, W) (edges reflected, -1 -> 1; window 1 means
 * no averaging); kappa >= 0. scratch: 3 H W floats, caller-owned. The order is not checked here (see
 * slfm_tw_temporal_order_check). */
size_t slfm_tw_temporal_outlier_mask(const float *x, int H, int W, int window, float kappa, unsigned char *mask,
                                     float *scratch);

#endif
