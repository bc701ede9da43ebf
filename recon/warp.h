/* Cubic resampling of 2D images by shifts: the corrections of preDAO (one translation per view) and
 * DAO (a smooth shift field per view).
 *
 * Interpolation: Keys' cubic convolution with a = -0.5 (Catmull-Rom; exact for quadratics, the "bicubic"
 * of OpenCV and PyTorch), edges clamped (replicated). Both functions compute
 *     out(y, x) = in(y + sy, x + sx)
 * so an image displaced by +s (in(p) = orig(p - s)) is put back with the shift s itself.
 * Images are h x w float32, row-major. Cubic interpolation overshoots near steps; callers that need a
 * bound clamp the result (the `lo`, `hi` arguments: pass -INFINITY / INFINITY for none).
 */
#ifndef SLFM_RECON_WARP_H
#define SLFM_RECON_WARP_H

/* The four Keys weights for taps at offsets -1, 0, 1, 2 of the fractional position t in [0, 1). */
void slfm_cubic_weights(double t, float w[4]);

/* Translation by (sy, sx) pixels, separable: rows first into tmp (h x w scratch), then columns.
 * out must not alias in or tmp. */
void slfm_warp_translate(const float *in, int h, int w, double sy, double sx, float lo, float hi, float *tmp,
                         float *out);

/* Shift field given on a coarse grid of gh x gw nodes at rows node_y[0..gh) and columns node_x[0..gw)
 * (increasing, in pixels), bilinearly interpolated between the nodes and constant beyond the outer ones:
 * field[(i * gw + j) * 2 + {0, 1}] = (sy, sx) at node (node_y[i], node_x[j]). out must not alias in. */
void slfm_warp_field(const float *in, int h, int w, const float *field, int gh, int gw, const double *node_y,
                     const double *node_x, float lo, float hi, float *out);

#endif
