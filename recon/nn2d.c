#include "recon/nn2d.h"

#include <math.h>
#include <string.h>

void slfm_nn_relu_backward(const float *y, const float *dy, size_t n, float *dx)
{
    for (size_t i = 0; i < n; i++)
        dx[i] = y[i] > 0 ? dy[i] : 0.0f;
}

void slfm_nn_sigmoid(const float *z, size_t n, float *y)
{
    for (size_t i = 0; i < n; i++) {
        const float v = z[i];
        if (v >= 0) {
            y[i] = 1.0f / (1.0f + expf(-v));
        } else {
            const float e = expf(v);
            y[i] = e / (1.0f + e);
        }
    }
}

void slfm_nn_maxpool2_forward(const float *in, int c, int h, int w, float *out)
{
    const int oh = h / 2, ow = w / 2;
    for (int ch = 0; ch < c; ch++)
        for (int y = 0; y < oh; y++) {
            const float *r0 = in + ((size_t)ch * h + 2 * y) * w, *r1 = r0 + w;
            float *o = out + ((size_t)ch * oh + y) * ow;
            for (int x = 0; x < ow; x++) {
                const float a = fmaxf(r0[2 * x], r0[2 * x + 1]), b = fmaxf(r1[2 * x], r1[2 * x + 1]);
                o[x] = fmaxf(a, b);
            }
        }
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

void slfm_nn_upsample2_forward(const float *in, int c, int h, int w, float *out)
{
    const int oh = 2 * h, ow = 2 * w;
    for (int ch = 0; ch < c; ch++) {
        const float *src = in + (size_t)ch * h * w;
        float *dst = out + (size_t)ch * oh * ow;
        for (int Y = 0; Y < oh; Y++) {
            int y0, y1;
            float wy0, wy1;
            up2_axis(Y, h, &y0, &y1, &wy0, &wy1);
            const float *r0 = src + (size_t)y0 * w, *r1 = src + (size_t)y1 * w;
            float *o = dst + (size_t)Y * ow;
            /* Same association as resample.c: wy0 * (wx0 a + wx1 b) + wy1 * (wx0 c + wx1 d). */
            o[0] = wy0 * (1.0f * r0[0] + 0.0f * r0[w > 1 ? 1 : 0]) + wy1 * (1.0f * r1[0] + 0.0f * r1[w > 1 ? 1 : 0]);
            for (int m = 0; m < w; m++) {
                const int mp = m + 1 < w ? m + 1 : w - 1;
                if (m > 0)
                    o[2 * m] = wy0 * (0.25f * r0[m - 1] + 0.75f * r0[m]) + wy1 * (0.25f * r1[m - 1] + 0.75f * r1[m]);
                o[2 * m + 1] = wy0 * (0.75f * r0[m] + 0.25f * r0[mp]) + wy1 * (0.75f * r1[m] + 0.25f * r1[mp]);
            }
        }
    }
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
