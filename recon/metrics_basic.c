/* Input checks, the data range convention, MSE/RMSE and PSNR. */
#include "recon/metrics.h"

#include "recon/array_util.h"
#include "recon/error.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>

int slfm_metrics_check_shapes(int d1, int h1, int w1, int d2, int h2, int w2, const char *what)
{
    if (d1 < 1 || h1 < 1 || w1 < 1 || d2 < 1 || h2 < 1 || w2 < 1)
        return slfm_fail("%s: empty volume (%dx%dx%d vs %dx%dx%d, depth x height x width)", what, d1, h1, w1,
                         d2, h2, w2);
    if (d1 != d2 || h1 != h2 || w1 != w2)
        return slfm_fail("%s: shapes differ: %dx%dx%d vs %dx%dx%d (depth x height x width)", what, d1, h1, w1,
                         d2, h2, w2);
    return 0;
}

int slfm_metrics_check_finite(const float *data, int depth, int height, int width, const char *name)
{
    long long i = slfm_find_nonfinite(data, (size_t)depth * height * width);
    if (i < 0)
        return 0;
    long long plane = (long long)height * width;
    return slfm_fail("%s: non-finite value %g at (z %lld, y %lld, x %lld)", name, (double)data[i], i / plane,
                     (i % plane) / width, i % width);
}

static int check_flat(const float *ref, const float *test, size_t n)
{
    if (n == 0)
        return slfm_fail("metrics of an empty array");
    long long i = slfm_find_nonfinite(ref, n);
    if (i >= 0)
        return slfm_fail("reference: non-finite value %g at index %lld", (double)ref[i], i);
    i = slfm_find_nonfinite(test, n);
    if (i >= 0)
        return slfm_fail("test volume: non-finite value %g at index %lld", (double)test[i], i);
    return 0;
}

int slfm_metrics_data_range(const float *ref, size_t n, double data_range, double *out)
{
    if (data_range != 0) {
        if (!(data_range > 0) || !isfinite(data_range))
            return slfm_fail("data range %g: must be positive and finite", data_range);
        *out = data_range;
        return 0;
    }
    float lo, hi;
    slfm_minmax(ref, n, &lo, &hi);
    if (!(hi > 0))
        return slfm_fail("reference maximum is %g: PSNR and SSIM need a positive peak (give the data range "
                         "explicitly)", (double)hi);
    *out = hi;
    return 0;
}

/* Fixed-size blocks summed in order, so the result does not depend on the thread count. */
enum { SUM_BLOCK = 1 << 16 };

static int sum_squared_difference(const float *a, const float *b, size_t n, double *out)
{
    size_t nblocks = (n + SUM_BLOCK - 1) / SUM_BLOCK;
    double *partial = malloc(nblocks * sizeof *partial);
    if (!partial)
        return slfm_fail("metrics: out of memory");
#pragma omp parallel for schedule(static)
    for (size_t blk = 0; blk < nblocks; blk++) {
        size_t end = (blk + 1) * SUM_BLOCK < n ? (blk + 1) * SUM_BLOCK : n;
        double s = 0;
        for (size_t i = blk * SUM_BLOCK; i < end; i++) {
            double d = (double)a[i] - (double)b[i];
            s += d * d;
        }
        partial[blk] = s;
    }
    double s = 0;
    for (size_t blk = 0; blk < nblocks; blk++)
        s += partial[blk];
    free(partial);
    *out = s;
    return 0;
}

int slfm_mse(const float *ref, const float *test, size_t n, double *mse)
{
    if (check_flat(ref, test, n) != 0)
        return -1;
    double s = 0;
    if (sum_squared_difference(ref, test, n, &s) != 0)
        return -1;
    *mse = s / (double)n;
    return 0;
}

int slfm_rmse(const float *ref, const float *test, size_t n, double *rmse)
{
    double mse = 0;
    if (slfm_mse(ref, test, n, &mse) != 0)
        return -1;
    *rmse = sqrt(mse);
    return 0;
}

int slfm_psnr(const float *ref, const float *test, size_t n, double data_range, double *psnr_db)
{
    double mse = 0, r = 0;
    if (slfm_mse(ref, test, n, &mse) != 0 || slfm_metrics_data_range(ref, n, data_range, &r) != 0)
        return -1;
    /* The floor keeps identical inputs finite: below float32's resolution at the peak the error is
     * indistinguishable from rounding. */
    double floor_mse = r * r * 0x1p-48;
    if (mse < floor_mse)
        mse = floor_mse;
    double p = 10.0 * log10(r * r / mse);
    *psnr_db = p < SLFM_PSNR_MAX_DB ? p : SLFM_PSNR_MAX_DB;
    return 0;
}
