#include "recon/conv3d_backward.h"

#include "recon/conv3d.h"
#include "recon/conv3d_internal.h"
#include "recon/error.h"

#include <stdlib.h>
#include <string.h>

typedef void (*wgrad_fn)(int mb, const float *dz, size_t cs, const float *x, int wp, long nvec, double *out);

int slfm_conv3d_backward(const float *in, const float *out, const float *dout, const float *weight, int cin,
                         int cout, int D, int H, int W, float slope, float *dweight, float *dbias, float *din)
{
    if (cin < 1 || cout < 1 || D < 1 || H < 1 || W < 1)
        return slfm_fail("conv3d backward: shape %d -> %d, %d x %d x %d must be positive", cin, cout, D, H, W);
    if (slope != 1.0f && !out)
        return slfm_fail("conv3d backward: the layer's output is needed for its LeakyReLU");
    const slfm_conv_isa isa = slfm_conv_isa_detect();
    wgrad_fn wgrad = isa == SLFM_ISA_AVX512 ? slfm_conv3d_wgrad_avx512
                     : isa == SLFM_ISA_AVX2 ? slfm_conv3d_wgrad_avx2
                                            : slfm_conv3d_wgrad_generic;
    /* Output channels per tile: AVX-512 holds 27 accumulators (3 x 9 taps) in its 32 registers; the
     * 16-register sets hold 9. */
    const int mb = isa == SLFM_ISA_AVX512 ? 3 : 1;
    const int vlen = isa == SLFM_ISA_AVX512 ? 16 : isa == SLFM_ISA_AVX2 ? 8 : 4;
    const int ncb = (cout + mb - 1) / mb;

    slfm_plane_geom g;
    if (slfm_plane_geom_init(&g, H, W) != 0)
        return -1;
    slfm_conv3d_layer lt;
    memset(&lt, 0, sizeof lt);
    float *wt = NULL, *dz_ring = NULL, *x_ring = NULL, *dx_plane = NULL;
    double *wacc = calloc((size_t)cout * cin * 27, sizeof(double)), *bacc = calloc((size_t)cout, sizeof(double));
    int rc = -1;
    if (!wacc || !bacc) {
        slfm_fail("conv3d backward: out of memory for %d x %d gradient accumulators", cout, cin);
        goto done;
    }
    if (din) {
        /* The input gradient is a forward convolution cout -> cin with w'[ci][co][k] = w[co][ci][26 - k]. */
        wt = malloc(sizeof(float) * (size_t)cout * cin * 27);
        if (!wt) {
            slfm_fail("conv3d backward: out of memory for the transposed kernel");
            goto done;
        }
        for (int co = 0; co < cout; co++)
            for (int ci = 0; ci < cin; ci++)
                for (int k = 0; k < 27; k++)
                    wt[((size_t)ci * cout + co) * 27 + k] = weight[((size_t)co * cin + ci) * 27 + 26 - k];
        if (slfm_conv3d_layer_init(&lt, wt, NULL, cout, cin, 1.0f, (int)isa) != 0)
            goto done;
        if (!(dx_plane = slfm_plane_alloc(&g, cin)))
            goto done;
    }
    if (!(dz_ring = slfm_plane_alloc(&g, 3 * cout)) || !(x_ring = slfm_plane_alloc(&g, 3 * cin)))
        goto done;

    const size_t hw = (size_t)H * W, dhw = (size_t)D * hw, cs = g.cstride;
    const long nvec = (long)((g.npos + (size_t)vlen - 1) / (size_t)vlen);
#define DZ_SLOT(d) (dz_ring + (size_t)((d) % 3) * cs * (size_t)cout)
#define X_SLOT(d) (x_ring + (size_t)((d) % 3) * cs * (size_t)cin)
    /* One team for the whole layer (see slfm_conv3d_forward); each loop's closing barrier orders the rings
     * as the separate parallel regions did, and the static schedules keep every sum in the same order. */
#pragma omp parallel
    for (int s = 0; s <= D; s++) {
        if (s < D) {
            /* Pack depth s: dz (LeakyReLU backward fused, bias gradient summed per channel in order) and
             * the layer's input. Pads are never written, so they stay zero. */
            float *dzs = DZ_SLOT(s), *xs = X_SLOT(s);
#pragma omp for schedule(static)
            for (int c = 0; c < cout + cin; c++) {
                if (c < cout) {
                    const float *gsrc = dout + (size_t)c * dhw + (size_t)s * hw;
                    const float *osrc = out ? out + (size_t)c * dhw + (size_t)s * hw : NULL;
                    double bsum = 0;
                    for (int y = 0; y < H; y++) {
                        float *dst = dzs + (size_t)c * cs + g.origin + (size_t)y * g.wp;
                        for (int x = 0; x < W; x++) {
                            float v = gsrc[(size_t)y * W + x];
                            if (slope != 1.0f && !(osrc[(size_t)y * W + x] > 0))
                                v *= slope;
                            dst[x] = v;
                            bsum += v;
                        }
                    }
                    bacc[c] += bsum;
                } else {
                    const int ci = c - cout;
                    slfm_plane_pack(&g, in + (size_t)ci * dhw + (size_t)s * hw, 1, xs + (size_t)ci * cs);
                }
            }
        }
        const int d = s - 1;
        if (d < 0)
            continue;
        /* Weight gradient of depth d: dz[d] against the input at d - 1, d, d + 1. Task (ci, block)
         * owns its weights; consecutive tasks share ci, so that input plane stays in L1. */
        const float *dzd = DZ_SLOT(d);
#pragma omp for schedule(static)
        for (long t = 0; t < (long)cin * ncb; t++) {
            const int ci = (int)(t / ncb), cb = (int)(t % ncb);
            const int co0 = cb * mb, n = cout - co0 < mb ? cout - co0 : mb;
            double part[27];
            for (int kd = 0; kd < 3; kd++) {
                const int z = d + kd - 1;
                if (z < 0 || z >= D)
                    continue;
                wgrad(n, dzd + (size_t)co0 * cs + g.origin, cs, X_SLOT(z) + (size_t)ci * cs + g.origin, g.wp, nvec,
                      part);
                for (int i = 0; i < n; i++) {
                    double *acc = wacc + ((size_t)(co0 + i) * cin + ci) * 27 + kd * 9;
                    for (int k = 0; k < 9; k++)
                        acc[k] += part[i * 9 + k];
                }
            }
        }
        if (din) {
            slfm_conv3d_plane_team(&lt, &g, d > 0 ? DZ_SLOT(d - 1) : NULL, dzd, d + 1 < D ? DZ_SLOT(d + 1) : NULL,
                                   dx_plane);
#pragma omp for schedule(static)
            for (int ci = 0; ci < cin; ci++)
                slfm_plane_unpack(&g, dx_plane + (size_t)ci * cs, 1, din + (size_t)ci * dhw + (size_t)d * hw);
        }
    }
#undef DZ_SLOT
#undef X_SLOT
    for (size_t k = 0; k < (size_t)cout * cin * 27; k++)
        dweight[k] += (float)wacc[k];
    for (int c = 0; c < cout; c++)
        dbias[c] += (float)bacc[c];
    rc = 0;
done:
    free(wacc);
    free(bacc);
    free(wt);
    slfm_plane_free(dz_ring);
    slfm_plane_free(x_ring);
    slfm_plane_free(dx_plane);
    slfm_conv3d_layer_free(&lt);
    slfm_plane_geom_free(&g);
    return rc;
}

void slfm_conv3d_backward_naive(const float *in, const float *out, const float *dout, const float *weight,
                                int cin, int cout, int D, int H, int W, float slope, float *dweight,
                                float *dbias, float *din)
{
    const size_t hw = (size_t)H * W, dhw = (size_t)D * hw;
    /* dz at flat index i, from the output's sign. */
#define DZ(i) ((double)dout[i] * (slope == 1.0f || out[i] > 0 ? 1.0 : (double)slope))
#pragma omp parallel for schedule(static)
    for (int co = 0; co < cout; co++) {
        double b = 0;
        for (size_t i = 0; i < dhw; i++)
            b += DZ((size_t)co * dhw + i);
        dbias[co] += (float)b;
        for (int ci = 0; ci < cin; ci++)
            for (int k = 0; k < 27; k++) {
                const int kd = k / 9, ky = (k / 3) % 3, kx = k % 3;
                double s = 0;
                for (int d = 0; d < D; d++) {
                    const int z = d + kd - 1;
                    if (z < 0 || z >= D)
                        continue;
                    for (int y = 0; y < H; y++) {
                        const int yy = y + ky - 1;
                        if (yy < 0 || yy >= H)
                            continue;
                        for (int x = 0; x < W; x++) {
                            const int xx = x + kx - 1;
                            if (xx < 0 || xx >= W)
                                continue;
                            s += DZ((size_t)co * dhw + (size_t)d * hw + (size_t)y * W + x) *
                                 in[(size_t)ci * dhw + (size_t)z * hw + (size_t)yy * W + xx];
                        }
                    }
                }
                dweight[((size_t)co * cin + ci) * 27 + k] += (float)s;
            }
    }
    if (din) {
#pragma omp parallel for collapse(2) schedule(static)
        for (int ci = 0; ci < cin; ci++)
            for (int d = 0; d < D; d++)
                for (int y = 0; y < H; y++)
                    for (int x = 0; x < W; x++) {
                        double s = 0;
                        for (int co = 0; co < cout; co++)
                            for (int k = 0; k < 27; k++) {
                                const int kd = k / 9, ky = (k / 3) % 3, kx = k % 3;
                                const int z = d - kd + 1, yy = y - ky + 1, xx = x - kx + 1;
                                if (z < 0 || z >= D || yy < 0 || yy >= H || xx < 0 || xx >= W)
                                    continue;
                                s += (double)weight[((size_t)co * cin + ci) * 27 + k] *
                                     DZ((size_t)co * dhw + (size_t)z * hw + (size_t)yy * W + xx);
                            }
                        din[(size_t)ci * dhw + (size_t)d * hw + (size_t)y * W + x] = (float)s;
                    }
    }
#undef DZ
}
