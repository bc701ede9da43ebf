#include "tests/projector_direct.h"

#include "recon/resample.h"

#include <stdlib.h>
#include <string.h>

int direct_forward(const slfm_psf *psf, int depth_first, int depth_count, int h, int w, int mh, int mw,
                   const float *volume, const int *views, int nviews, float *out)
{
    float *full = malloc(sizeof(float) * (size_t)h * w);
    double *acc = malloc(sizeof(double) * (size_t)h * w);
    slfm_resize_plan rp;
    if (!full || !acc || slfm_resize_plan_init(&rp, h, w, mh, mw) != 0) {
        free(full);
        free(acc);
        return -1;
    }
    for (int i = 0; i < nviews; i++) {
        memset(acc, 0, sizeof(double) * (size_t)h * w);
        for (int d = 0; d < depth_count; d++) {
            const int depth = depth_first + d, r = psf->radius[depth], side = 2 * r + 1;
            const float *k = slfm_psf_kernel(psf, views[i], depth);
            const float *vol = volume + (size_t)d * h * w;
            /* view(y, x) = sum over taps (ky, kx) of K[ky][kx] vol(y - (ky - r), x - (kx - r)). */
            for (int y = 0; y < h; y++)
                for (int x = 0; x < w; x++) {
                    double s = 0;
                    for (int ky = 0; ky < side; ky++) {
                        const int sy = y - (ky - r);
                        if (sy < 0 || sy >= h)
                            continue;
                        for (int kx = 0; kx < side; kx++) {
                            const int sx = x - (kx - r);
                            if (sx >= 0 && sx < w)
                                s += (double)k[ky * side + kx] * vol[(size_t)sy * w + sx];
                        }
                    }
                    acc[(size_t)y * w + x] += s;
                }
        }
        for (size_t j = 0; j < (size_t)h * w; j++)
            full[j] = (float)acc[j];
        slfm_resize_forward(&rp, full, 1, out + (size_t)i * mh * mw);
    }
    slfm_resize_plan_free(&rp);
    free(full);
    free(acc);
    return 0;
}

int direct_backward(const slfm_psf *psf, int depth_first, int depth_count, int h, int w, int mh, int mw,
                    const float *meas, const int *views, int nviews, float *volume_out)
{
    float *g = malloc(sizeof(float) * (size_t)h * w);
    double *acc = calloc((size_t)depth_count * h * w, sizeof(double));
    slfm_resize_plan rp;
    if (!g || !acc || slfm_resize_plan_init(&rp, h, w, mh, mw) != 0) {
        free(g);
        free(acc);
        return -1;
    }
    for (int i = 0; i < nviews; i++) {
        if (slfm_resize_adjoint(&rp, meas + (size_t)i * mh * mw, 1, g) != 0) {
            slfm_resize_plan_free(&rp);
            free(g);
            free(acc);
            return -1;
        }
        for (int d = 0; d < depth_count; d++) {
            const int depth = depth_first + d, r = psf->radius[depth], side = 2 * r + 1;
            const float *k = slfm_psf_kernel(psf, views[i], depth);
            double *a = acc + (size_t)d * h * w;
            /* The transpose of the forward sum: vol(sy, sx) receives K[ky][kx] g(sy + ky - r, sx + kx - r). */
            for (int sy = 0; sy < h; sy++)
                for (int sx = 0; sx < w; sx++) {
                    double s = 0;
                    for (int ky = 0; ky < side; ky++) {
                        const int y = sy + ky - r;
                        if (y < 0 || y >= h)
                            continue;
                        for (int kx = 0; kx < side; kx++) {
                            const int x = sx + kx - r;
                            if (x >= 0 && x < w)
                                s += (double)k[ky * side + kx] * g[(size_t)y * w + x];
                        }
                    }
                    a[(size_t)sy * w + sx] += s;
                }
        }
    }
    for (size_t j = 0; j < (size_t)depth_count * h * w; j++)
        volume_out[j] = (float)acc[j];
    slfm_resize_plan_free(&rp);
    free(g);
    free(acc);
    return 0;
}
