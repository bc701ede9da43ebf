#include "recon/noise_estimate.h"

#include "recon/array_util.h"
#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int slfm_estimate_noise(const float *data, size_t n, slfm_noise_estimate *out)
{
    memset(out, 0, sizeof *out);
    if (n < 2)
        return slfm_fail("noise estimate: %zu values (need at least 2)", n);
    const long long bad = slfm_find_nonfinite(data, n);
    if (bad >= 0)
        return slfm_fail("noise estimate: value %lld is not finite", bad);
    float med, q1, q3;
    if (slfm_quantile(data, n, 0.5, &med) != 0 || slfm_quantile(data, n, 0.25, &q1) != 0 ||
        slfm_quantile(data, n, 0.75, &q3) != 0)
        return -1;
    double mu = med, sigma = (q3 - q1) / 1.349;
    size_t kept = n;
    for (int round = 0; round < 5; round++) {
        /* A zero spread (constant data, or integers with a narrow spread) would clip everything but
         * the median: keep at least one ADU of width. */
        const double lim = 4 * (sigma > 0.25 ? sigma : 0.25);
        double s = 0, s2 = 0;
        size_t k = 0;
        for (size_t i = 0; i < n; i++) {
            const double d = data[i] - mu;
            if (fabs(d) <= lim) {
                s += d;
                s2 += d * d;
                k++;
            }
        }
        if (k < 2)
            break;
        const double m = s / (double)k;
        mu += m;
        sigma = sqrt(fmax(s2 / (double)k - m * m, 0) * (double)k / (double)(k - 1));
        kept = k;
    }
    out->mu = mu;
    out->sigma = sigma;
    out->pixels = n;
    out->kept = kept;
    return 0;
}

int slfm_corner_view_pixels(const float *views, int nnum, int h, int w, float **out, size_t *n, int *nviews)
{
    *out = NULL;
    *n = 0;
    if (nnum < 3 || h < 1 || w < 1)
        return slfm_fail("noise estimate: nnum %d, views %d x %d: no corner views", nnum, h, w);
    const int c = nnum / 2;
    int count = 0;
    for (int u = -c; u <= c; u++)
        for (int v = -c; v <= c; v++)
            count += u * u + v * v > c * c;
    const size_t plane = (size_t)h * w;
    float *buf = malloc(sizeof(float) * plane * (size_t)count);
    if (!buf)
        return slfm_fail("noise estimate: out of memory");
    size_t k = 0;
    for (int u = -c; u <= c; u++)
        for (int v = -c; v <= c; v++)
            if (u * u + v * v > c * c) {
                memcpy(buf + k, views + plane * (size_t)((u + c) * nnum + (v + c)), sizeof(float) * plane);
                k += plane;
            }
    *out = buf;
    *n = k;
    *nviews = count;
    return 0;
}
