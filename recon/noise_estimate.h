/* Camera offset (mu) and read noise (sigma) for the NLL-MPG loss, from dark frames or from the corner
 * views of a light field (views with u^2 + v^2 > (nnum/2)^2: outside the image-side NA, they receive
 * almost no light).
 *
 * Estimator: a sigma-clipped mean and standard deviation in double: start from the median and the
 * interquartile range (sigma0 = IQR / 1.349), then five rounds keeping values within 4 sigma of the mean.
 * Robust to hot pixels and to a little light leaking into the corners; on integer ADU the rounding's
 * 1/12 ADU^2 is part of the measured noise (as it is of the data the loss sees).
 */
#ifndef SLFM_RECON_NOISE_ESTIMATE_H
#define SLFM_RECON_NOISE_ESTIMATE_H

#include <stddef.h>

typedef struct {
    double mu, sigma;
    size_t pixels;      /* values given */
    size_t kept;        /* values within the final clip */
} slfm_noise_estimate;

/* data[n] (any finite values; non-finite ones are an error naming the index). */
int slfm_estimate_noise(const float *data, size_t n, slfm_noise_estimate *out);

/* The corner views of a full light field views[nnum^2][h][w] (page (u+c)*nnum + (v+c)): copies their
 * pixels into a malloc'd buffer (*out, *n; the caller frees). Fails if nnum < 3 (no corners). */
int slfm_corner_view_pixels(const float *views, int nnum, int h, int w, float **out, size_t *n, int *nviews);

#endif
