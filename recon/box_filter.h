/* Box (moving-average) filter of an image, edges reflected without repeating the edge pixel
 * (-1 -> 1, n -> n - 2).
 *
 * out[y][x] = mean of in over the window x window square centred on (y, x). Separable: rows, then columns,
 * each a running sum in double, so the cost does not depend on the window and long rows lose nothing.
 * window odd, window / 2 <= min(H, W) - 2 (one reflection is enough). in, out [H][W] and tmp [H][W] are
 * caller-owned float32; out may alias in (tmp may not alias either).
 */
#ifndef SLFM_RECON_BOX_FILTER_H
#define SLFM_RECON_BOX_FILTER_H

void slfm_box_filter(const float *in, int H, int W, int window, float *tmp, float *out);

#endif
