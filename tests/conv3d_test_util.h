/* Helpers shared by the conv3d forward and backward tests: random fills and the relative error that
 * both compare kernels with. */
#ifndef SLFM_TESTS_CONV3D_TEST_UTIL_H
#define SLFM_TESTS_CONV3D_TEST_UTIL_H

#include "recon/rng.h"

#include <math.h>
#include <stddef.h>

/* a[i] = scale * N(0, 1) from r. */
static inline void fill(float *a, size_t n, slfm_rng *r, double scale)
{
    for (size_t i = 0; i < n; i++)
        a[i] = (float)(scale * slfm_rng_normal(r));
}

/* max |a - b| / max |b| (1 where b is all zero); a NaN in a counts as an infinite error. */
static inline double rel_max_err(const float *a, const float *b, size_t n)
{
    double emax = 0, bmax = 0;
    for (size_t i = 0; i < n; i++) {
        double e = fabs((double)a[i] - b[i]);
        if (!(e <= emax))
            emax = e;
        if (fabs(b[i]) > bmax)
            bmax = fabs(b[i]);
    }
    return emax / (bmax > 0 ? bmax : 1);
}

#endif
