#include "recon/array_util.h"

#include "recon/error.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

long long slfm_find_nonfinite(const float *data, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(data[i]))
            return (long long)i;
    return -1;
}

size_t slfm_sanitize(float *data, size_t n, float lo, float hi)
{
    size_t changed = 0;
    for (size_t i = 0; i < n; i++) {
        float x = data[i];
        float y = isnan(x) ? 0.0f : x;
        if (y < lo)
            y = lo;
        if (y > hi)
            y = hi;
        if (y != x || isnan(x)) {
            data[i] = y;
            changed++;
        }
    }
    return changed;
}

double slfm_sum(const float *data, size_t n)
{
    double s = 0;
#pragma omp parallel for reduction(+ : s) schedule(static) if (n > 1 << 16)
    for (size_t i = 0; i < n; i++)
        s += data[i];
    return s;
}

void slfm_minmax(const float *data, size_t n, float *min, float *max)
{
    float lo = FLT_MAX, hi = -FLT_MAX;
    for (size_t i = 0; i < n; i++) {
        if (data[i] < lo)
            lo = data[i];
        if (data[i] > hi)
            hi = data[i];
    }
    *min = lo;
    *max = hi;
}

/* Quickselect (Hoare partition) for the k-th smallest value; average O(n). */
static float select_kth(float *a, size_t n, size_t k)
{
    size_t lo = 0, hi = n - 1;
    while (lo < hi) {
        float pivot = a[lo + (hi - lo) / 2];
        size_t i = lo, j = hi;
        while (i <= j) {
            while (a[i] < pivot)
                i++;
            while (a[j] > pivot)
                j--;
            if (i <= j) {
                float t = a[i];
                a[i] = a[j];
                a[j] = t;
                i++;
                if (j == 0)
                    break;
                j--;
            }
        }
        if (k <= j)
            hi = j;
        else if (k >= i)
            lo = i;
        else
            return a[k];
    }
    return a[k];
}

int slfm_quantile(const float *data, size_t n, double q, float *out)
{
    if (n == 0)
        return slfm_fail("quantile of an empty array");
    if (!(q >= 0 && q <= 1))
        return slfm_fail("quantile %g outside [0, 1]", q);
    float *scratch = malloc(n * sizeof *scratch);
    if (!scratch)
        return slfm_fail("quantile: out of memory for %zu values", n);
    memcpy(scratch, data, n * sizeof *scratch);
    double pos = q * (double)(n - 1);
    size_t k = (size_t)floor(pos);
    double frac = pos - (double)k;
    float a = select_kth(scratch, n, k);
    float b = a;
    if (frac > 0 && k + 1 < n) {
        /* After selection everything above index k is >= a: the next order statistic is their min. */
        b = scratch[k + 1];
        for (size_t i = k + 2; i < n; i++)
            if (scratch[i] < b)
                b = scratch[i];
    }
    free(scratch);
    *out = (float)((double)a + frac * ((double)b - (double)a));
    return 0;
}
