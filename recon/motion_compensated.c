#include "recon/motion_compensated.h"

#include "recon/box_filter.h"

#include <math.h>
#include <string.h>

size_t slfm_tw_compensated_scratch_floats(const slfm_tw_plan *plan)
{
    int h, w;
    slfm_tw_plan_geometry(plan, &h, &w, NULL);
    /* the plan's, the lattice's G, S2, Q and the box filter's tmp, three rows (X1 - c and the row's gains) */
    return slfm_tw_plan_scratch_floats(plan) + 4 * (size_t)h * w + 3 * (size_t)3 * w;
}

/* The second-order fit of one pixel's nine X_t (x[t * stride], time order), as recon/motion_adaptive.c fits it:
 * g^2, q^2 and s2 (6 degrees of freedom); a non-finite fit counts as no motion and no error. */
static void fit_pixel(const float *x, size_t stride, float *g2, float *q2, float *s2)
{
    double sum = 0, slope = 0, curv = 0;
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const double v = x[t * stride], dt = t - SLFM_TW_CENTRE_TIME;
        sum += v;
        slope += dt * v;
        curv += (dt * dt - SLFM_TW_QUAD_MEAN) * v;
    }
    const double mean = sum / SLFM_TW_PHASES, g = slope / SLFM_TW_SLOPE_NORM, q = curv / SLFM_TW_QUAD_NORM;
    double rss = 0;
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const double dt = t - SLFM_TW_CENTRE_TIME;
        const double e = x[t * stride] - mean - dt * g - (dt * dt - SLFM_TW_QUAD_MEAN) * q;
        rss += e * e;
    }
    const int ok = isfinite(g) && isfinite(q) && isfinite(rss);
    *g2 = ok ? (float)(g * g) : 0.0f;
    *q2 = ok ? (float)(q * q) : 0.0f;
    *s2 = ok ? (float)(rss / 6.0) : 0.0f;
}

/* One output row: X1' = x1 - c with c = da g + daq q (da = (tau - 4) a, daq = (tau - 4)^2 aq per pixel), g and
 * q from the row's nine X_t (rows [9][W]); then TW with r (r NULL: out = X1', no fusion). x1 and out may
 * alias. */
__attribute__((target_clones("avx512f", "avx2", "default")))
static void fuse_row(const float *x1, const float *rows, int W, const float *da, const float *daq, const float *r,
                     float *x1c, float *comp, float *out)
{
    const float *x0 = rows, *x1_ = rows + W, *x2 = rows + 2 * W, *x3 = rows + 3 * W;
    const float *x5 = rows + 5 * W, *x6 = rows + 6 * W, *x7 = rows + 7 * W, *x8 = rows + 8 * W, *x4 = rows + 4 * W;
    const float qm = (float)SLFM_TW_QUAD_MEAN;
    const float k0 = 16 - qm, k1 = 9 - qm, k2 = 4 - qm, k3 = 1 - qm;
    const float inv_g = (float)(1 / SLFM_TW_SLOPE_NORM), inv_q = (float)(1 / SLFM_TW_QUAD_NORM);
    for (int X = 0; X < W; X++) {
        const float g = (4 * (x8[X] - x0[X]) + 3 * (x7[X] - x1_[X]) + 2 * (x6[X] - x2[X]) + (x5[X] - x3[X])) * inv_g;
        const float q = (k0 * (x0[X] + x8[X]) + k1 * (x1_[X] + x7[X]) + k2 * (x2[X] + x6[X]) + k3 * (x3[X] + x5[X]) -
                         qm * x4[X]) * inv_q;
        const float c = da[X] * g + daq[X] * q;
        if (comp)
            comp[X] = c;
        x1c[X] = x1[X] - c;
    }
    if (r)
        slfm_tw_fuse_map(x1c, rows, (size_t)W, r, out);
    else
        memcpy(out, x1c, sizeof(float) * (size_t)W);
}

void slfm_tw_compensated_fuse(const slfm_tw_plan *plan, const float *view, const slfm_tw_adaptive_params *p,
                              const float *r_map, float *out, float *compensation, float *scratch)
{
    int h, w, order[SLFM_TW_PHASES];
    slfm_tw_plan_geometry(plan, &h, &w, order);
    const int W = 3 * w, Hf = 3 * h;
    const size_t cells = (size_t)h * w;
    float *g2 = scratch + slfm_tw_plan_scratch_floats(plan), *s2 = g2 + cells, *q2 = s2 + cells, *tmp = q2 + cells;
    float *x1c = tmp + cells, *da = x1c + W, *daq = da + W;
    slfm_tw_plan_prepare(plan, view, scratch);

    /* The statistics on the lattice: lenslet (cy, cx) samples its pixel (3 cy + cy % 3, 3 cx + cx % 3). */
    for (int cy = 0; cy < h; cy++) {
        const float *rows = slfm_tw_plan_rows(plan, scratch, 3 * cy + cy % 3);
        for (int cx = 0; cx < w; cx++) {
            const size_t c = (size_t)cy * w + cx;
            fit_pixel(rows + 3 * cx + cx % 3, (size_t)W, &g2[c], &q2[c], &s2[c]);
        }
    }
    int half = p->window / 2 / 3;
    const int fit = (h < w ? h : w) - 2; /* the box filter reflects once */
    half = half > fit ? fit : half;
    if (half > 0) {
        slfm_box_filter(g2, h, w, 2 * half + 1, tmp, g2);
        slfm_box_filter(s2, h, w, 2 * half + 1, tmp, s2);
        slfm_box_filter(q2, h, w, 2 * half + 1, tmp, q2);
    }
    for (size_t c = 0; c < cells; c++) { /* the gains, into g2 (a) and q2 (aq) */
        double kept;
        g2[c] = (float)slfm_tw_wiener_gain(g2[c], s2[c], p->kappa, SLFM_TW_SLOPE_NORM, &kept);
        q2[c] = (float)slfm_tw_wiener_gain(q2[c], s2[c], p->kappa, SLFM_TW_QUAD_NORM, &kept);
    }

    int time_of_phase[SLFM_TW_PHASES];
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        time_of_phase[order[t]] = t;
    for (int Y = 0; Y < Hf; Y++) {
        /* Each pixel's (tau - 4) a and (tau - 4)^2 aq: tau depends on (Y % 3, X % 3), the gains on its lenslet. */
        const float *a = g2 + (size_t)(Y / 3) * w, *aq = q2 + (size_t)(Y / 3) * w;
        for (int j = 0; j < SLFM_TW_SCAN; j++) {
            const float d = (float)(time_of_phase[(Y % 3) * 3 + j] - SLFM_TW_CENTRE_TIME);
            for (int cx = 0; cx < w; cx++) {
                da[3 * cx + j] = d * a[cx];
                daq[3 * cx + j] = d * d * aq[cx];
            }
        }
        const float *rows = slfm_tw_plan_rows(plan, scratch, Y);
        /* view and out may alias: row Y of out depends on row Y of the view only (the phases were copied). */
        fuse_row(view + (size_t)Y * W, rows, W, da, daq, r_map ? r_map + (size_t)Y * W : NULL, x1c,
                 compensation ? compensation + (size_t)Y * W : NULL, out + (size_t)Y * W);
    }
}
