/* Cubic (Keys, a = -0.5) shift resampling with clamped edges (see warp.h). */
#include "recon/warp.h"

#include <math.h>
#include <stddef.h>

void slfm_cubic_weights(double t, float w[4])
{
    /* a = -0.5: W(d) = 1.5|d|^3 - 2.5|d|^2 + 1 (|d| <= 1), -0.5|d|^3 + 2.5|d|^2 - 4|d| + 2 (1 < |d| < 2). */
    const double t2 = t * t, t3 = t2 * t;
    w[0] = (float)(-0.5 * t3 + t2 - 0.5 * t);
    w[1] = (float)(1.5 * t3 - 2.5 * t2 + 1);
    w[2] = (float)(-1.5 * t3 + 2 * t2 + 0.5 * t);
    w[3] = (float)(0.5 * t3 - 0.5 * t2);
}

static inline int clampi(int v, int lo, int hi) { return v < lo ? lo : v > hi ? hi : v; }
static inline float clampf(float v, float lo, float hi) { return v < lo ? lo : v > hi ? hi : v; }

void slfm_warp_translate(const float *in, int h, int w, double sy, double sx, float lo, float hi, float *tmp,
                         float *out)
{
    const double fy = floor(sy), fx = floor(sx);
    const int oy = (int)fy, ox = (int)fx;
    float wy[4], wx[4];
    slfm_cubic_weights(sy - fy, wy);
    slfm_cubic_weights(sx - fx, wx);
    for (int y = 0; y < h; y++) {
        const float *row = in + (size_t)y * w;
        float *dst = tmp + (size_t)y * w;
        for (int x = 0; x < w; x++) {
            const int b = x + ox;
            float v;
            if (b - 1 >= 0 && b + 2 < w)
                v = wx[0] * row[b - 1] + wx[1] * row[b] + wx[2] * row[b + 1] + wx[3] * row[b + 2];
            else
                v = wx[0] * row[clampi(b - 1, 0, w - 1)] + wx[1] * row[clampi(b, 0, w - 1)] +
                    wx[2] * row[clampi(b + 1, 0, w - 1)] + wx[3] * row[clampi(b + 2, 0, w - 1)];
            dst[x] = v;
        }
    }
    for (int y = 0; y < h; y++) {
        const int b = y + oy;
        const float *r0 = tmp + (size_t)clampi(b - 1, 0, h - 1) * w, *r1 = tmp + (size_t)clampi(b, 0, h - 1) * w;
        const float *r2 = tmp + (size_t)clampi(b + 1, 0, h - 1) * w, *r3 = tmp + (size_t)clampi(b + 2, 0, h - 1) * w;
        float *dst = out + (size_t)y * w;
        for (int x = 0; x < w; x++)
            dst[x] = clampf(wy[0] * r0[x] + wy[1] * r1[x] + wy[2] * r2[x] + wy[3] * r3[x], lo, hi);
    }
}

/* Bilinear interpolation between nodes along one axis: node indices i0, i1 and the weight of i1. */
static void node_weights(double p, const double *node, int nodes, int *i0, int *i1, double *t)
{
    if (nodes == 1 || p <= node[0]) {
        *i0 = *i1 = 0;
        *t = 0;
        return;
    }
    if (p >= node[nodes - 1]) {
        *i0 = *i1 = nodes - 1;
        *t = 0;
        return;
    }
    int k = 0;
    while (k + 1 < nodes - 1 && node[k + 1] <= p)
        k++;
    *i0 = k;
    *i1 = k + 1;
    *t = (p - node[k]) / (node[k + 1] - node[k]);
}

void slfm_warp_field(const float *in, int h, int w, const float *field, int gh, int gw, const double *node_y,
                     const double *node_x, float lo, float hi, float *out)
{
    for (int y = 0; y < h; y++) {
        int a0, a1;
        double ty;
        node_weights(y, node_y, gh, &a0, &a1, &ty);
        for (int x = 0; x < w; x++) {
            int b0, b1;
            double tx;
            node_weights(x, node_x, gw, &b0, &b1, &tx);
            double s[2];
            for (int c = 0; c < 2; c++) {
                const double f00 = field[(a0 * gw + b0) * 2 + c], f01 = field[(a0 * gw + b1) * 2 + c];
                const double f10 = field[(a1 * gw + b0) * 2 + c], f11 = field[(a1 * gw + b1) * 2 + c];
                s[c] = (1 - ty) * ((1 - tx) * f00 + tx * f01) + ty * ((1 - tx) * f10 + tx * f11);
            }
            const double py = y + s[0], px = x + s[1];
            const double fy = floor(py), fx = floor(px);
            const int iy = (int)fy, ix = (int)fx;
            float wy[4], wx[4];
            slfm_cubic_weights(py - fy, wy);
            slfm_cubic_weights(px - fx, wx);
            float acc = 0;
            for (int k = 0; k < 4; k++) {
                const float *row = in + (size_t)clampi(iy - 1 + k, 0, h - 1) * w;
                float r = 0;
                for (int m = 0; m < 4; m++)
                    r += wx[m] * row[clampi(ix - 1 + m, 0, w - 1)];
                acc += wy[k] * r;
            }
            out[(size_t)y * w + x] = clampf(acc, lo, hi);
        }
    }
}
