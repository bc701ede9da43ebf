/* Checks and reductions over flat float arrays, shared by every stage. Sums accumulate in double. */
#ifndef SLFM_RECON_ARRAY_UTIL_H
#define SLFM_RECON_ARRAY_UTIL_H

#include <stddef.h>

/* Index of the first NaN or Inf in data[0..n), or -1 if all values are finite. */
long long slfm_find_nonfinite(const float *data, size_t n);

/* Replaces NaN by 0 and +-Inf by +-FLT_MAX clipped to [lo, hi]; returns how many values changed. */
size_t slfm_sanitize(float *data, size_t n, float lo, float hi);

double slfm_sum(const float *data, size_t n);
void slfm_minmax(const float *data, size_t n, float *min, float *max);

/* Linear-interpolated quantile q in [0, 1] (numpy's default 'linear' method). Uses a scratch copy. */
int slfm_quantile(const float *data, size_t n, double q, float *out);

#endif
