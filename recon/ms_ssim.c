/* MS-SSIM: SSIM's contrast-structure term over a pyramid of average-pooled scales. */
#include "recon/metrics.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>

void slfm_ms_ssim_weights(int scales, double *weights)
{
    double s = 0;
    for (int i = 0; i < scales; i++) {
        double d = (i + 1) - 3.0;
        weights[i] = exp(-0.5 * d * d);
        s += weights[i];
    }
    for (int i = 0; i < scales; i++)
        weights[i] /= s;
}

/* dst[d2][h2][w2] = mean of src's pz x 2 x 2 blocks (pz 1 or 2); trailing odd planes, rows, columns are
 * dropped. */
static void pool(const float *src, int d, int h, int w, int pz, float *dst)
{
    const int d2 = d / pz, h2 = h / 2, w2 = w / 2;
    const double scale = 1.0 / (4 * pz);
#pragma omp parallel for schedule(static)
    for (int z = 0; z < d2; z++)
        for (int y = 0; y < h2; y++) {
            float *out = dst + ((size_t)z * h2 + y) * w2;
            for (int x = 0; x < w2; x++) {
                double s = 0;
                for (int k = 0; k < pz; k++) {
                    const float *r0 = src + ((size_t)(z * pz + k) * h + 2 * y) * w + 2 * x;
                    s += (double)r0[0] + r0[1] + r0[w] + r0[w + 1];
                }
                out[x] = (float)(s * scale);
            }
        }
    (void)d;
}

int slfm_ms_ssim(const float *ref, const float *test, int depth, int height, int width,
                 const slfm_ssim_options *opt, slfm_ms_ssim_result *out)
{
    slfm_ssim_options o = {0};
    if (opt)
        o = *opt;
    if (depth < 1 || height < 1 || width < 1)
        return slfm_fail("ms-ssim: empty volume %dx%dx%d", depth, height, width);
    int dims = o.window == SLFM_SSIM_WINDOW_3D ? 3 : o.window == SLFM_SSIM_WINDOW_2D ? 2 : depth >= SLFM_SSIM_WINDOW ? 3 : 2;
    if (height < SLFM_SSIM_WINDOW || width < SLFM_SSIM_WINDOW || (dims == 3 && depth < SLFM_SSIM_WINDOW))
        return slfm_fail("ms-ssim: a %dx%dx%d volume (depth x height x width) is smaller than the %d-voxel %s "
                         "window", depth, height, width, SLFM_SSIM_WINDOW, dims == 3 ? "3D" : "2D");
    if (slfm_metrics_check_finite(ref, depth, height, width, "reference") != 0 ||
        slfm_metrics_check_finite(test, depth, height, width, "test volume") != 0)
        return -1;
    double range;
    if (slfm_metrics_data_range(ref, (size_t)depth * height * width, o.data_range, &range) != 0)
        return -1;
    o.data_range = range;
    o.window = dims == 3 ? SLFM_SSIM_WINDOW_3D : SLFM_SSIM_WINDOW_2D;

    /* The scale pyramid's shapes: lateral halving while the sides stay >= the window; axial halving
     * (3D only) while the pooled depth stays >= the window. */
    int sd[SLFM_MS_SSIM_MAX_SCALES], sh[SLFM_MS_SSIM_MAX_SCALES], sw[SLFM_MS_SSIM_MAX_SCALES];
    int scales = 1;
    sd[0] = depth, sh[0] = height, sw[0] = width;
    while (scales < SLFM_MS_SSIM_MAX_SCALES && sh[scales - 1] / 2 >= SLFM_SSIM_WINDOW &&
           sw[scales - 1] / 2 >= SLFM_SSIM_WINDOW) {
        int pd = sd[scales - 1];
        if (dims == 3 && pd / 2 >= SLFM_SSIM_WINDOW)
            pd /= 2;
        sd[scales] = pd;
        sh[scales] = sh[scales - 1] / 2;
        sw[scales] = sw[scales - 1] / 2;
        scales++;
    }

    float *buf[4] = {NULL, NULL, NULL, NULL};
    if (scales > 1) {
        size_t n1 = (size_t)sd[1] * sh[1] * sw[1];
        for (int i = 0; i < 4; i++)
            if (!(buf[i] = malloc(n1 * sizeof(float)))) {
                for (int j = 0; j < i; j++)
                    free(buf[j]);
                return slfm_fail("ms-ssim: out of memory for the scale pyramid");
            }
    }
    out->scales = scales;
    out->window_dims = dims;
    out->data_range = range;
    slfm_ms_ssim_weights(scales, out->weights);
    const float *x = ref, *y = test;
    double ms = 1;
    int rc = 0;
    for (int s = 0; s < scales; s++) {
        if (s > 0) {
            /* Ping-pong between two pairs of buffers. */
            float *nx = buf[(s % 2) * 2], *ny = buf[(s % 2) * 2 + 1];
            int pz = sd[s] < sd[s - 1] ? 2 : 1;
            pool(x, sd[s - 1], sh[s - 1], sw[s - 1], pz, nx);
            pool(y, sd[s - 1], sh[s - 1], sw[s - 1], pz, ny);
            x = nx, y = ny;
        }
        slfm_ssim_result r;
        if (slfm_ssim(x, y, sd[s], sh[s], sw[s], &o, &r) != 0) {
            rc = slfm_error_prefix("ms-ssim scale %d", s + 1);
            break;
        }
        out->ssim[s] = r.ssim;
        out->cs[s] = r.cs;
        out->depth[s] = sd[s], out->height[s] = sh[s], out->width[s] = sw[s];
        double term = s + 1 < scales ? r.cs : r.ssim;
        ms *= term > 0 ? pow(term, out->weights[s]) : 0.0;
    }
    for (int s = scales; s < SLFM_MS_SSIM_MAX_SCALES; s++) {
        out->weights[s] = out->ssim[s] = out->cs[s] = 0;
        out->depth[s] = out->height[s] = out->width[s] = 0;
    }
    for (int i = 0; i < 4; i++)
        free(buf[i]);
    out->ms_ssim = ms;
    return rc;
}
