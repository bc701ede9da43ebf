#include "recon/nn2d.h"

#include <math.h>
#include <stdint.h>
#include <string.h>

void slfm_nn_relu_backward(const float *y, const float *dy, size_t n, float *dx)
{
    for (size_t i = 0; i < n; i++)
        dx[i] = y[i] > 0 ? dy[i] : 0.0f;
}

/* exp(x) for x in [-87, 88], branch-free so that the loops below vectorise: x = n ln2 + f with
 * |f| <= ln2 / 2, exp(f) by Cephes' degree-6 polynomial, 2^n through the exponent bits. Relative error
 * below 2e-7 (tests/test_nn2d.c checks it against expf). */
static inline float exp_approx(float x)
{
    x = x < -87.0f ? -87.0f : x > 88.0f ? 88.0f : x;
    const float t = x * 1.44269504088896341f + 12582912.0f;   /* round to nearest: 1.5 * 2^23 */
    const float n = t - 12582912.0f;
    const float f = (x - n * 0.693359375f) - n * -2.12194440e-4f;
    float p = 1.9875691500e-4f;
    p = p * f + 1.3981999507e-3f;
    p = p * f + 8.3334519073e-3f;
    p = p * f + 4.1665795894e-2f;
    p = p * f + 1.6666665459e-1f;
    p = p * f + 5.0000001201e-1f;
    p = p * f * f + f + 1.0f;
    const int e = (int)n + 127;
    uint32_t bits = (uint32_t)e << 23;
    float scale;
    memcpy(&scale, &bits, sizeof scale);
    return p * scale;
}

float slfm_nn_exp(float x) { return exp_approx(x); }

__attribute__((target_clones("avx512f", "avx2", "default")))
void slfm_nn_sigmoid(const float *z, size_t n, float *y)
{
    for (size_t i = 0; i < n; i++) {
        /* 1 / (1 + e^-z) for z >= 0, e^z / (1 + e^z) below: neither overflows. */
        const float v = z[i], e = exp_approx(v >= 0 ? -v : v);
        y[i] = (v >= 0 ? 1.0f : e) / (1.0f + e);
    }
}

__attribute__((target_clones("avx512f", "avx2", "default")))
void slfm_nn_maxpool2_forward_strided(const float *in, size_t in_cstride, size_t in_rstride, int c, int h, int w,
                                      float *out, size_t out_cstride, size_t out_rstride)
{
    const int oh = h / 2, ow = w / 2;
    for (int ch = 0; ch < c; ch++)
        for (int y = 0; y < oh; y++) {
            const float *r0 = in + ch * in_cstride + 2 * (size_t)y * in_rstride, *r1 = r0 + in_rstride;
            float *o = out + ch * out_cstride + (size_t)y * out_rstride;
            for (int x = 0; x < ow; x++) {
                const float a0 = r0[2 * x], a1 = r0[2 * x + 1], b0 = r1[2 * x], b1 = r1[2 * x + 1];
                const float a = a1 > a0 ? a1 : a0, b = b1 > b0 ? b1 : b0;
                o[x] = b > a ? b : a;
            }
        }
}

void slfm_nn_maxpool2_forward(const float *in, int c, int h, int w, float *out)
{
    slfm_nn_maxpool2_forward_strided(in, (size_t)h * w, (size_t)w, c, h, w, out, (size_t)(h / 2) * (w / 2),
                                     (size_t)(w / 2));
}

void slfm_nn_maxpool2_backward_acc(const float *in, int c, int h, int w, const float *dy, float *dx)
{
    const int oh = h / 2, ow = w / 2;
    for (int ch = 0; ch < c; ch++)
        for (int y = 0; y < oh; y++) {
            const size_t base = ((size_t)ch * h + 2 * y) * w;
            const float *g = dy + ((size_t)ch * oh + y) * ow;
            for (int x = 0; x < ow; x++) {
                /* Scan order (0,0), (0,1), (1,0), (1,1); a later element wins only if strictly larger. */
                size_t best = base + 2 * (size_t)x;
                const size_t cand[3] = {best + 1, best + (size_t)w, best + (size_t)w + 1};
                for (int k = 0; k < 3; k++)
                    if (in[cand[k]] > in[best])
                        best = cand[k];
                dx[best] += g[x];
            }
        }
}

void slfm_nn_pixel_shuffle(const float *in, int c, int s, int h, int w, float *out)
{
    const int W = s * w;
    for (int ch = 0; ch < c; ch++)
        for (int a = 0; a < s; a++)
            for (int b = 0; b < s; b++) {
                const float *src = in + ((size_t)(ch * s * s + a * s + b)) * h * w;
                float *dst = out + (size_t)ch * s * h * W;
                for (int y = 0; y < h; y++) {
                    float *row = dst + (size_t)(s * y + a) * W + b;
                    const float *sr = src + (size_t)y * w;
                    for (int x = 0; x < w; x++)
                        row[(size_t)s * x] = sr[x];
                }
            }
}

void slfm_nn_pixel_unshuffle(const float *in, int c, int s, int h, int w, float *out)
{
    const int W = s * w;
    for (int ch = 0; ch < c; ch++)
        for (int a = 0; a < s; a++)
            for (int b = 0; b < s; b++) {
                float *dst = out + ((size_t)(ch * s * s + a * s + b)) * h * w;
                const float *src = in + (size_t)ch * s * h * W;
                for (int y = 0; y < h; y++) {
                    const float *row = src + (size_t)(s * y + a) * W + b;
                    float *dr = dst + (size_t)y * w;
                    for (int x = 0; x < w; x++)
                        dr[x] = row[(size_t)s * x];
                }
            }
}

void slfm_nn_pad_replicate(const float *in, int c, int h, int w, int H, int W, float *out)
{
    for (int ch = 0; ch < c; ch++)
        for (int y = 0; y < H; y++) {
            const float *src = in + ((size_t)ch * h + (y < h ? y : h - 1)) * w;
            float *dst = out + ((size_t)ch * H + y) * W;
            memcpy(dst, src, sizeof(float) * (size_t)w);
            for (int x = w; x < W; x++)
                dst[x] = src[w - 1];
        }
}

void slfm_nn_crop(const float *in, int c, int H, int W, int h, int w, float *out)
{
    for (int ch = 0; ch < c; ch++)
        for (int y = 0; y < h; y++)
            memcpy(out + ((size_t)ch * h + y) * w, in + ((size_t)ch * H + y) * W, sizeof(float) * (size_t)w);
}

void slfm_nn_uncrop(const float *in, int c, int h, int w, int H, int W, float *out)
{
    memset(out, 0, sizeof(float) * (size_t)c * H * W);
    for (int ch = 0; ch < c; ch++)
        for (int y = 0; y < h; y++)
            memcpy(out + ((size_t)ch * H + y) * W, in + ((size_t)ch * h + y) * w, sizeof(float) * (size_t)w);
}

/* The x2 align_corners=False axis of recon/resample.h in closed form: output i reads src = i/2 - 1/4
 * clamped at 0, so even outputs 2m (m >= 1) mix (m-1, m) with weights (1/4, 3/4), odd outputs 2m+1 mix
 * (m, min(m+1, n-1)) with (3/4, 1/4), and output 0 is sample 0 with weights (1, 0). These are exactly the
 * float weights resample.c computes, so the arithmetic below matches it bit for bit. */
static inline void up2_axis(int i, int n, int *i0, int *i1, float *w0, float *w1)
{
    const int m = i >> 1;
    if (i == 0) {
        *i0 = 0;
        *i1 = n > 1 ? 1 : 0;
        *w0 = 1.0f;
        *w1 = 0.0f;
    } else if ((i & 1) == 0) {
        *i0 = m - 1;
        *i1 = m;
        *w0 = 0.25f;
        *w1 = 0.75f;
    } else {
        *i0 = m;
        *i1 = m + 1 < n ? m + 1 : n - 1;
        *w0 = 0.75f;
        *w1 = 0.25f;
    }
}

__attribute__((target_clones("avx512f", "avx2", "default")))
void slfm_nn_upsample2_forward_strided(const float *in, size_t in_cstride, size_t in_rstride, int c, int h, int w,
                                       float *out, size_t out_cstride, size_t out_rstride)
{
    const int oh = 2 * h;
    for (int ch = 0; ch < c; ch++) {
        const float *src = in + ch * in_cstride;
        float *dst = out + ch * out_cstride;
        for (int Y = 0; Y < oh; Y++) {
            int y0, y1;
            float wy0, wy1;
            up2_axis(Y, h, &y0, &y1, &wy0, &wy1);
            const float *r0 = src + (size_t)y0 * in_rstride, *r1 = src + (size_t)y1 * in_rstride;
            float *o = dst + (size_t)Y * out_rstride;
            /* Same association as resample.c: wy0 * (wx0 a + wx1 b) + wy1 * (wx0 c + wx1 d). Column 0 has
             * weights (1, 0); the last odd column reads sample w - 1 twice. */
            const int x1 = w > 1 ? 1 : 0;
            o[0] = wy0 * (1.0f * r0[0] + 0.0f * r0[x1]) + wy1 * (1.0f * r1[0] + 0.0f * r1[x1]);
            for (int m = 1; m < w; m++)
                o[2 * m] = wy0 * (0.25f * r0[m - 1] + 0.75f * r0[m]) + wy1 * (0.25f * r1[m - 1] + 0.75f * r1[m]);
            for (int m = 0; m + 1 < w; m++)
                o[2 * m + 1] = wy0 * (0.75f * r0[m] + 0.25f * r0[m + 1]) + wy1 * (0.75f * r1[m] + 0.25f * r1[m + 1]);
            const int m = w - 1;
            o[2 * m + 1] = wy0 * (0.75f * r0[m] + 0.25f * r0[m]) + wy1 * (0.75f * r1[m] + 0.25f * r1[m]);
        }
    }
}

void slfm_nn_upsample2_forward(const float *in, int c, int h, int w, float *out)
{
    slfm_nn_upsample2_forward_strided(in, (size_t)h * w, (size_t)w, c, h, w, out, (size_t)4 * h * w, (size_t)2 * w);
}

void slfm_nn_upsample2_backward(const float *dy, int c, int h, int w, float *dx)
{
    const int oh = 2 * h, ow = 2 * w;
    memset(dx, 0, sizeof(float) * (size_t)c * h * w);
    for (int ch = 0; ch < c; ch++) {
        const float *g = dy + (size_t)ch * oh * ow;
        float *d = dx + (size_t)ch * h * w;
        for (int Y = 0; Y < oh; Y++) {
            int y0, y1;
            float wy0, wy1;
            up2_axis(Y, h, &y0, &y1, &wy0, &wy1);
            float *d0 = d + (size_t)y0 * w, *d1 = d + (size_t)y1 * w;
            const float *gr = g + (size_t)Y * ow;
            for (int X = 0; X < ow; X++) {
                int x0, x1;
                float wx0, wx1;
                up2_axis(X, w, &x0, &x1, &wx0, &wx1);
                const float v = gr[X];
                d0[x0] += wy0 * wx0 * v;
                d0[x1] += wy0 * wx1 * v;
                d1[x0] += wy1 * wx0 * v;
                d1[x1] += wy1 * wx1 * v;
            }
        }
    }
}
