/* Spatial-domain reference of the projector for tests: the definitions of recon/projector.h evaluated
 * literally, in double, with no FFT. O(H W r^2) per (view, depth): small sizes only. */
#ifndef SLFM_TESTS_PROJECTOR_DIRECT_H
#define SLFM_TESTS_PROJECTOR_DIRECT_H

#include "recon/psf.h"

/* out[i] = resize(sum_d vol_d (*) H_{views[i], depth_first + d}) on the mh x mw grid. */
int direct_forward(const slfm_psf *psf, int depth_first, int depth_count, int h, int w, int mh, int mw,
                   const float *volume, const int *views, int nviews, float *out);

/* volume_out[d] = sum_i H_{views[i], d} correlated with resize^T(meas[i]). */
int direct_backward(const slfm_psf *psf, int depth_first, int depth_count, int h, int w, int mh, int mw,
                    const float *meas, const int *views, int nviews, float *volume_out);

#endif
