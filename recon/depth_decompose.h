/* SeReNet's depth decomposition: every view shifted by its PSF centroid at every depth.
 *
 * For view a and depth d, out[a][d][y][x] = bilinear(view_a, y + sy, x + sx) with (sy, sx) =
 * shift[(a * ndepths + d) * 2 + {0, 1}] in measurement-grid pixels (the centroid table's volume-pixel
 * shifts divided by nnum / scan), reading 0 outside the view: the semantics of PyTorch's
 * grid_sample(mode='bilinear', padding_mode='zeros', align_corners=False) on a grid of pixel centres
 * moved by the shift. A shift is constant over the image, so both interpolation weights are constant
 * per (view, depth) and the four taps are fixed offsets.
 */
#ifndef SLFM_RECON_DEPTH_DECOMPOSE_H
#define SLFM_RECON_DEPTH_DECOMPOSE_H

#include "recon/conv3d.h"

/* Depth plane d of the window rows [y0, y0 + g->h), columns [x0, x0 + g->w) of the views
 * [nviews][vh][vw], written as a padded plane of nviews channels (geometry g; pads left untouched).
 * Window coordinates are in the views' pixels; samples outside the views are 0 as above. */
void slfm_depth_decompose_plane(const float *views, int nviews, int vh, int vw, const float *shift,
                                int ndepths, int d, int y0, int x0, const slfm_plane_geom *g, float *out);
/* Team variant (see slfm_conv3d_plane_team in recon/conv3d.h). */
void slfm_depth_decompose_plane_team(const float *views, int nviews, int vh, int vw, const float *shift,
                                     int ndepths, int d, int y0, int x0, const slfm_plane_geom *g, float *out);
/* The calling thread's share of the team variant (views in pairs, split among the team), without its
 * closing barrier. pairs: NULL, or a bf16 pair plane of nviews channels (recon/conv3d_bf16.h) that also
 * receives the thread's planes rounded, pads included (the bf16 kernels, or the scalar rounding). */
void slfm_depth_decompose_plane_share(const float *views, int nviews, int vh, int vw, const float *shift,
                                      int ndepths, int d, int y0, int x0, const slfm_plane_geom *g, float *out,
                                      uint32_t *pairs);

/* Whole volume, plain layout: out [nviews][ndepths][vh][vw]. */
void slfm_depth_decompose(const float *views, int nviews, int vh, int vw, const float *shift, int ndepths,
                          float *out);

#endif
