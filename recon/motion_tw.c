#include "recon/motion_tw.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

const int slfm_tw_default_order[SLFM_TW_PHASES] = {6, 7, 8, 5, 2, 1, 0, 3, 4};

int slfm_tw_order_validate(const int *order)
{
    int seen[SLFM_TW_PHASES] = {0};
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        if (order[t] < 0 || order[t] >= SLFM_TW_PHASES)
            return slfm_fail("scan order: entry %d is %d, not a phase 0..8", t, order[t]);
        if (seen[order[t]]++)
            return slfm_fail("scan order: phase %d appears twice (the order must be a permutation of 0..8)",
                             order[t]);
    }
    return 0;
}

void slfm_tw_split_phases(const float *view, int h, int w, float *phases)
{
    const int W = 3 * w;
    for (int k = 0; k < SLFM_TW_PHASES; k++) {
        const int i = k / 3, j = k % 3;
        float *dst = phases + (size_t)k * h * w;
        for (int p = 0; p < h; p++) {
            const float *src = view + (size_t)(3 * p + i) * W + j;
            for (int q = 0; q < w; q++)
                dst[(size_t)p * w + q] = src[3 * q];
        }
    }
}

void slfm_tw_interleave_phases(const float *phases, int h, int w, float *view)
{
    const int W = 3 * w;
    for (int k = 0; k < SLFM_TW_PHASES; k++) {
        const int i = k / 3, j = k % 3;
        const float *src = phases + (size_t)k * h * w;
        for (int p = 0; p < h; p++) {
            float *dst = view + (size_t)(3 * p + i) * W + j;
            for (int q = 0; q < w; q++)
                dst[3 * q] = src[(size_t)p * w + q];
        }
    }
}

/* Keys' cubic convolution with a = -0.75 (PyTorch's bicubic). */
static double cubic_near(double x, double a) { return ((a + 2) * x - (a + 3)) * x * x + 1; }       /* |x| <= 1 */
static double cubic_far(double x, double a) { return ((a * x - 5 * a) * x + 8 * a) * x - 4 * a; }  /* 1 < |x| < 2 */

void slfm_tw_cubic_coeffs(double t, float c[4])
{
    const double a = -0.75;
    c[0] = (float)cubic_far(t + 1, a);
    c[1] = (float)cubic_near(t, a);
    c[2] = (float)cubic_near(1 - t, a);
    c[3] = (float)cubic_far(2 - t, a);
}

/* Half-sample symmetric reflection of an integer index into 0..n-1. */
static int reflect_index(int i, int n)
{
    const int period = 2 * n;
    int m = i % period;
    if (m < 0)
        m += period;
    return m < n ? m : period - 1 - m;
}

/* Taps and coefficients of the 1-D x3 ShiftCubic for a phase offset `off` (0..2): output sample X reads
 * the n-sample input at s = (X - off) / 3. */
typedef struct {
    int n_out;
    int (*tap)[4];
    float (*coef)[4];
} cubic_axis;

static int cubic_axis_init(cubic_axis *a, int n_in, int off)
{
    a->n_out = 3 * n_in;
    a->tap = malloc(sizeof *a->tap * (size_t)a->n_out);
    a->coef = malloc(sizeof *a->coef * (size_t)a->n_out);
    if (!a->tap || !a->coef) {
        free(a->tap);
        free(a->coef);
        return slfm_fail("shift cubic: out of memory");
    }
    for (int X = 0; X < a->n_out; X++) {
        const int num = X - off;                         /* s = num / 3 */
        const int fl = num >= 0 ? num / 3 : -((-num + 2) / 3);
        const double t = (double)(num - 3 * fl) / 3.0;   /* 0, 1/3 or 2/3 */
        slfm_tw_cubic_coeffs(t, a->coef[X]);
        for (int b = 0; b < 4; b++)
            a->tap[X][b] = reflect_index(fl - 1 + b, n_in);
    }
    return 0;
}

static void cubic_axis_free(cubic_axis *a)
{
    free(a->tap);
    free(a->coef);
}

/* Along x: rows [h][w] -> [h][3w]. Output 3m + rho reads taps m + q_rho - 1 .. m + q_rho + 2 with
 * q_rho = floor((rho - off) / 3) and fixed coefficients; away from the edges (2 <= m <= w - 3) no tap
 * reflects, so the three residues are computed with contiguous loads (the compiler vectorises this loop);
 * the edges use the tap table. The arithmetic is the same either way. */
__attribute__((target_clones("avx512f", "avx2", "default")))
static void interp_rows(const float *sub, int h, int w, const cubic_axis *ax, int off, float *out)
{
    const int W = 3 * w;
    int q[3];
    float c[3][4];
    for (int rho = 0; rho < 3; rho++) {
        const int d = rho - off;
        q[rho] = d < 0 ? -1 : 0;
        memcpy(c[rho], ax->coef[rho], sizeof c[rho]); /* output X = rho has the same coefficients */
    }
    for (int p = 0; p < h; p++) {
        const float *row = sub + (size_t)p * w;
        float *o = out + (size_t)p * W;
        for (int X = 0; X < W; X++) {
            const int m = X / 3;
            if (m >= 2 && m <= w - 3) {
                X = 3 * (w - 2) - 1; /* skip the interior, done below */
                continue;
            }
            const int *tp = ax->tap[X];
            const float *cc = ax->coef[X];
            o[X] = row[tp[0]] * cc[0] + row[tp[1]] * cc[1] + row[tp[2]] * cc[2] + row[tp[3]] * cc[3];
        }
        const float *r0 = row + q[0] - 1, *r1 = row + q[1] - 1, *r2 = row + q[2] - 1;
        for (int m = 2; m <= w - 3; m++) {
            o[3 * m] = r0[m] * c[0][0] + r0[m + 1] * c[0][1] + r0[m + 2] * c[0][2] + r0[m + 3] * c[0][3];
            o[3 * m + 1] = r1[m] * c[1][0] + r1[m + 1] * c[1][1] + r1[m + 2] * c[1][2] + r1[m + 3] * c[1][3];
            o[3 * m + 2] = r2[m] * c[2][0] + r2[m + 1] * c[2][1] + r2[m + 2] * c[2][2] + r2[m + 3] * c[2][3];
        }
    }
}

/* Along y for one output row Y: rows of xr [h][W] -> out[W]. */
__attribute__((target_clones("avx512f", "avx2", "default")))
static void interp_column_row(const float *xr, int W, const cubic_axis *ay, int Y, float *out)
{
    const int *tp = ay->tap[Y];
    const float *c = ay->coef[Y];
    const float *r0 = xr + (size_t)tp[0] * W, *r1 = xr + (size_t)tp[1] * W;
    const float *r2 = xr + (size_t)tp[2] * W, *r3 = xr + (size_t)tp[3] * W;
    for (int X = 0; X < W; X++)
        out[X] = r0[X] * c[0] + r1[X] * c[1] + r2[X] * c[2] + r3[X] * c[3];
}

/* The per-view plan: axes for the three row and three column offsets. */
typedef struct {
    cubic_axis ay[3], ax[3];
} shift_plan;

static void shift_plan_free(shift_plan *p)
{
    for (int o = 0; o < 3; o++) {
        cubic_axis_free(&p->ay[o]);
        cubic_axis_free(&p->ax[o]);
    }
}

static int shift_plan_init(shift_plan *p, int h, int w)
{
    memset(p, 0, sizeof *p);
    for (int o = 0; o < 3; o++)
        if (cubic_axis_init(&p->ay[o], h, o) != 0 || cubic_axis_init(&p->ax[o], w, o) != 0) {
            shift_plan_free(p);
            return -1;
        }
    return 0;
}

int slfm_tw_shift_cubic(const float *sub, int h, int w, int phase, float *out)
{
    shift_plan p;
    float *xr = malloc(sizeof(float) * (size_t)h * 3 * w);
    if (!xr || shift_plan_init(&p, h, w) != 0) {
        free(xr);
        return slfm_fail("shift cubic: out of memory for a %dx%d sub-image", h, w);
    }
    const int i = phase / 3, j = phase % 3, W = 3 * w;
    interp_rows(sub, h, w, &p.ax[j], j, xr);
    for (int Y = 0; Y < 3 * h; Y++)
        interp_column_row(xr, W, &p.ay[i], Y, out + (size_t)Y * W);
    free(xr);
    shift_plan_free(&p);
    return 0;
}

int slfm_tw_shift_cubic_all(const float *view, int h, int w, const int *order, float *x)
{
    if (slfm_tw_order_validate(order) != 0)
        return -1;
    const size_t sub_n = (size_t)h * w, full_n = 9 * sub_n;
    float *phases = malloc(sizeof(float) * 9 * sub_n);
    float *xr = malloc(sizeof(float) * 3 * sub_n);
    shift_plan p;
    if (!phases || !xr || shift_plan_init(&p, h, w) != 0) {
        free(phases);
        free(xr);
        return slfm_fail("shift cubic: out of memory for a %dx%d view", 3 * h, 3 * w);
    }
    slfm_tw_split_phases(view, h, w, phases);
    const int W = 3 * w;
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const int k = order[t], i = k / 3, j = k % 3;
        interp_rows(phases + k * sub_n, h, w, &p.ax[j], j, xr);
        for (int Y = 0; Y < 3 * h; Y++)
            interp_column_row(xr, W, &p.ay[i], Y, x + t * full_n + (size_t)Y * W);
    }
    free(phases);
    free(xr);
    shift_plan_free(&p);
    return 0;
}

static inline int time_distance(int t) { return abs(t - SLFM_TW_CENTRE_TIME); }

void slfm_tw_weights(double r, double w[SLFM_TW_PHASES])
{
    double z = 0;
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const int d = time_distance(t);
        w[t] = d == 0 ? 1.0 : pow(r, d);
        z += w[t];
    }
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        w[t] /= z;
}

void slfm_tw_fuse(const float *x1, const float *x, size_t n, double r, float *out)
{
    double wd[SLFM_TW_PHASES];
    slfm_tw_weights(r, wd);
    float w[SLFM_TW_PHASES];
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        w[t] = (float)wd[t];
    const float rf = (float)r, rc = (float)(1 - r);
#pragma omp parallel for schedule(static) if (n > 65536)
    for (size_t p = 0; p < n; p++) {
        float s = 0;
        for (int t = 0; t < SLFM_TW_PHASES; t++)
            s += w[t] * x[t * n + p];
        out[p] = rf * x1[p] + rc * s;
    }
}

/* Pairs of time points at the same distance d = 1..4 from the centre: (4 - d, 4 + d). */
static inline float pair_sum(const float *x, size_t n, size_t p, int d)
{
    return x[(size_t)(SLFM_TW_CENTRE_TIME - d) * n + p] + x[(size_t)(SLFM_TW_CENTRE_TIME + d) * n + p];
}

__attribute__((target_clones("avx512f", "avx2", "default")))
void slfm_tw_fuse_map(const float *x1, const float *x, size_t n, const float *r_map, float *out)
{
    for (size_t p = 0; p < n; p++) {
        const float r = r_map[p], r2 = r * r, r3 = r2 * r, r4 = r2 * r2;
        const float num = x[(size_t)SLFM_TW_CENTRE_TIME * n + p] + r * pair_sum(x, n, p, 1) +
                          r2 * pair_sum(x, n, p, 2) + r3 * pair_sum(x, n, p, 3) + r4 * pair_sum(x, n, p, 4);
        const float z = 1 + 2 * (r + r2 + r3 + r4);
        out[p] = r * x1[p] + (1 - r) * (num / z);
    }
}

void slfm_tw_fuse_map_backward(const float *x1, const float *x, size_t n, const float *r_map,
                               const float *dout, float *dr)
{
    for (size_t p = 0; p < n; p++) {
        const float r = r_map[p], r2 = r * r, r3 = r2 * r, r4 = r2 * r2;
        const float a1 = pair_sum(x, n, p, 1), a2 = pair_sum(x, n, p, 2);
        const float a3 = pair_sum(x, n, p, 3), a4 = pair_sum(x, n, p, 4);
        const float num = x[(size_t)SLFM_TW_CENTRE_TIME * n + p] + r * a1 + r2 * a2 + r3 * a3 + r4 * a4;
        const float z = 1 + 2 * (r + r2 + r3 + r4);
        const float dnum = a1 + 2 * r * a2 + 3 * r2 * a3 + 4 * r3 * a4;
        const float dz = 2 + 4 * r + 6 * r2 + 8 * r3;
        const float s = num / z;
        const float ds = (dnum - s * dz) / z;
        dr[p] = dout[p] * (x1[p] - s + (1 - r) * ds);
    }
}

size_t slfm_tw_outlier_mask(const float *x, int H, int W, float threshold, unsigned char *mask)
{
    size_t count = 0;
    for (int y = 0; y < H; y++) {
        const int ym = y > 0 ? y - 1 : 1, yp = y < H - 1 ? y + 1 : H - 2;
        const float *rm = x + (size_t)ym * W, *r0 = x + (size_t)y * W, *rp = x + (size_t)yp * W;
        for (int c = 0; c < W; c++) {
            const int cm = c > 0 ? c - 1 : 1, cp = c < W - 1 ? c + 1 : W - 2;
            const float sum = rm[cm] + rm[c] + rm[cp] + r0[cm] + r0[cp] + rp[cm] + rp[c] + rp[cp];
            const float m = sum / 8;
            const unsigned char out = fabsf(r0[c] - m) > threshold * m;
            mask[(size_t)y * W + c] = out;
            count += out;
        }
    }
    return count;
}

size_t slfm_tw_outlier_target(const float *test, const float *x1, const float *x_centre, int H, int W,
                              float threshold, unsigned char *mask, float *target)
{
    const size_t n = slfm_tw_outlier_mask(test ? test : x1, H, W, threshold, mask);
    for (size_t i = 0; i < (size_t)H * W; i++)
        target[i] = mask[i] ? x_centre[i] : x1[i];
    return n;
}

/* ---- Whole views through a plan ---- */

struct slfm_tw_plan {
    int h, w;
    int order[SLFM_TW_PHASES];
    shift_plan axes;
};

int slfm_tw_plan_create(int h, int w, const int *order, slfm_tw_plan **out)
{
    *out = NULL;
    if (h < 1 || w < 1)
        return slfm_fail("motion correction: empty view %dx%d", 3 * h, 3 * w);
    if (slfm_tw_order_validate(order) != 0)
        return -1;
    slfm_tw_plan *p = calloc(1, sizeof *p);
    if (!p)
        return slfm_fail("motion correction: out of memory");
    p->h = h;
    p->w = w;
    memcpy(p->order, order, sizeof p->order);
    if (shift_plan_init(&p->axes, h, w) != 0) {
        free(p);
        return -1;
    }
    *out = p;
    return 0;
}

void slfm_tw_plan_free(slfm_tw_plan *p)
{
    if (!p)
        return;
    shift_plan_free(&p->axes);
    free(p);
}

size_t slfm_tw_plan_scratch_floats(const slfm_tw_plan *p)
{
    const size_t sub = (size_t)p->h * p->w;
    return 9 * sub + 27 * sub + 9 * (size_t)3 * p->w;
}

__attribute__((target_clones("avx512f", "avx2", "default")))
static void fuse_row_global(const float *x1, const float *rows, int W, const float *w, float r, float *o)
{
    const float rc = 1 - r;
    for (int X = 0; X < W; X++) {
        float s = 0;
        for (int t = 0; t < SLFM_TW_PHASES; t++)
            s += w[t] * rows[(size_t)t * W + X];
        o[X] = r * x1[X] + rc * s;
    }
}

void slfm_tw_plan_geometry(const slfm_tw_plan *p, int *h, int *w, int *order)
{
    *h = p->h;
    *w = p->w;
    if (order)
        memcpy(order, p->order, sizeof p->order);
}

void slfm_tw_plan_prepare(const slfm_tw_plan *p, const float *view, float *scratch)
{
    const int h = p->h, w = p->w;
    const size_t sub_n = (size_t)h * w;
    float *phases = scratch, *xr = scratch + 9 * sub_n;
    slfm_tw_split_phases(view, h, w, phases);
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const int k = p->order[t];
        interp_rows(phases + k * sub_n, h, w, &p->axes.ax[k % 3], k % 3, xr + (size_t)t * 3 * sub_n);
    }
}

const float *slfm_tw_plan_rows(const slfm_tw_plan *p, float *scratch, int Y)
{
    const int W = 3 * p->w;
    const size_t sub_n = (size_t)p->h * p->w;
    const float *xr = scratch + 9 * sub_n;
    float *rows = scratch + 36 * sub_n;
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        interp_column_row(xr + (size_t)t * 3 * sub_n, W, &p->axes.ay[p->order[t] / 3], Y, rows + (size_t)t * W);
    return rows;
}

/* One view, single-threaded: x-interpolated phase rows [9][h][3w] first, then every output row is
 * y-interpolated for the nine time points and fused, so the nine full-size X_t never exist at once. */
void slfm_tw_plan_correct(const slfm_tw_plan *p, const float *view, double r, const float *r_map, float *out,
                          float *scratch)
{
    const int W = 3 * p->w, Hf = 3 * p->h;
    slfm_tw_plan_prepare(p, view, scratch);
    double wd[SLFM_TW_PHASES];
    float wf[SLFM_TW_PHASES];
    slfm_tw_weights(r, wd);
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        wf[t] = (float)wd[t];
    for (int Y = 0; Y < Hf; Y++) {
        const float *rows = slfm_tw_plan_rows(p, scratch, Y);
        /* view and out may alias: output row Y depends on input row Y only (the phases were copied out),
         * and each x1[X] is read before o[X] is written. */
        const float *x1 = view + (size_t)Y * W;
        float *o = out + (size_t)Y * W;
        if (r_map)
            slfm_tw_fuse_map(x1, rows, (size_t)W, r_map + (size_t)Y * W, o);
        else
            fuse_row_global(x1, rows, W, wf, (float)r, o);
    }
}

static int correct_view(const float *view, int h, int w, const int *order, double r, const float *r_map,
                        float *out)
{
    slfm_tw_plan *p;
    if (slfm_tw_plan_create(h, w, order, &p) != 0)
        return -1;
    float *scratch = malloc(sizeof(float) * slfm_tw_plan_scratch_floats(p));
    if (!scratch) {
        slfm_tw_plan_free(p);
        return slfm_fail("motion correction: out of memory for a %dx%d view", 3 * h, 3 * w);
    }
    slfm_tw_plan_correct(p, view, r, r_map, out, scratch);
    free(scratch);
    slfm_tw_plan_free(p);
    return 0;
}

int slfm_tw_correct_view(const float *view, int h, int w, const int *order, double r, float *out)
{
    if (!(r >= 0 && r <= 1))
        return slfm_fail("motion correction: r = %g outside [0, 1]", r);
    return correct_view(view, h, w, order, r, NULL, out);
}

int slfm_tw_correct_view_map(const float *view, int h, int w, const int *order, const float *r_map,
                             float *out)
{
    return correct_view(view, h, w, order, 1.0, r_map, out);
}
