/* Per-view shift sets: removing the parts of measured view shifts that are not aberration.
 *
 * A view (u, v) of a light field sees a point at depth z displaced by about z tan(theta) along (u, v)
 * (psf.h's centroids): a sample whose depth differs from the focal plane, or a refocused objective,
 * shifts view a by kappa (u_a, v_a), the same kappa for every view. That part ("defocus") is a depth
 * change, not an aberration, and must not be corrected. A shift common to all views (a drift of the
 * whole frame, or of the model against the measurement) is removed as the reference view's shift.
 *
 * slfm_shift_remove_defocus: s_a <- s_a - s_ref, then kappa is the weighted least-squares fit of
 *     s_a ~ kappa (u_a, v_a)      over both components:  kappa = sum w_a (u_a sy_a + v_a sx_a) / sum w_a (u_a^2 + v_a^2)
 * and s_a <- s_a - kappa (u_a, v_a). Exact on a pure defocus field plus a constant: the residual is 0.
 * Shifts are (dy, dx) pairs (dy along u, the row direction); weights NULL means all 1.
 */
#ifndef SLFM_RECON_SHIFT_FIELD_H
#define SLFM_RECON_SHIFT_FIELD_H

#include "recon/views.h"

#include <stdbool.h>

/* shift[a * stride + {0, 1}] = (dy, dx) of view a. Returns kappa (0 when no view has u, v != 0 and
 * weight > 0). remove_defocus false: only the reference shift is removed (kappa is still returned).
 * ref < 0: no reference view; the common shift t is fitted with kappa, s_a ~ t + kappa (u_a - u_m, v_a - v_m)
 * around the weighted mean view (u_m, v_m), so the result has zero weighted mean: the correction then
 * keeps the light-weighted mean position of the views (where an uncorrected reconstruction puts the
 * sample) instead of the centre view's. */
double slfm_shift_remove_defocus(const slfm_view *views, int nviews, int ref, const float *weights,
                                 bool remove_defocus, float *shift, int stride);

/* Clamps each (dy, dx) to the disc of radius max_shift (keeping its direction). Returns how many were
 * clamped. */
int slfm_shift_clamp(float *shift, int count, int stride, double max_shift);

/* Confidence-weighted smoothing of a gh x gw map of (dy, dx) pairs: each node becomes the weighted mean
 * over its 3 x 3 neighbourhood (binomial weights 1-2-1 times the node weights), `passes` times; nodes
 * whose neighbourhood has zero total weight become 0. map [gh][gw][2], weights [gh][gw] (NULL: all 1),
 * tmp a scratch of gh * gw * 2 floats. */
void slfm_shift_smooth(float *map, const float *weights, int gh, int gw, int passes, float *tmp);

#endif
