#include "recon/motion_flow.h"

#include "recon/box_filter.h"
#include "recon/error.h"
#include "recon/motion_adaptive.h"
#include "recon/motion_tw.h"

#include <math.h>
#include <stdbool.h>
#include <stdint.h>
#include <string.h>

/* Pixels per exposure: 8 pixels at the ends of a cycle, far beyond what a first-order fit can follow. */
#define MAX_VELOCITY 2.0

/* Planes of scratch: M, Mx, My, g, s2 (then the box tmp), five boxed moments, vy, vx, the tap table (48 bytes
 * a pixel, plus 16 to align it), and the conjugate-gradient vectors r, p, Ap, Wp. */
enum { TAP_PLANES = 12 + 1, PLANES = 5 + 1 + 5 + 2 + TAP_PLANES + 4 };

void slfm_tw_flow_defaults(slfm_tw_flow_params *p)
{
    p->window = 61;
    p->gate = 400.0f;
    p->lambda = 0.1f;
    p->iterations = 2;
}

int slfm_tw_flow_validate(const slfm_tw_flow_params *p, int H, int W)
{
    const int m = H < W ? H : W;
    if (m < 3)
        return slfm_fail("flow compensation: a %dx%d view is too small (at least 3x3)", H, W);
    if (p->window < 1 || p->window % 2 == 0 || p->window / 2 > m - 2)
        return slfm_fail("flow compensation: window %d must be odd, 1..%d for a %dx%d view", p->window, 2 * m - 3,
                         H, W);
    if (!(p->gate > 0) || !isfinite(p->gate))
        return slfm_fail("flow compensation: gate %g must be finite and > 0", (double)p->gate);
    if (!(p->lambda >= 0) || !isfinite(p->lambda))
        return slfm_fail("flow compensation: lambda %g must be finite and >= 0", (double)p->lambda);
    if (p->iterations < 0 || p->iterations > 100)
        return slfm_fail("flow compensation: %d iterations: expected 0..100", p->iterations);
    return 0;
}

json_t *slfm_tw_flow_params_to_json(const slfm_tw_flow_params *p)
{
    return json_pack("{s:i, s:f, s:f, s:i}", "window", p->window, "gate", (double)p->gate, "lambda",
                     (double)p->lambda, "iterations", p->iterations);
}

size_t slfm_tw_flow_scratch_floats(int H, int W) { return (size_t)PLANES * H * W; }

/* numpy.gradient along one line of n >= 2 values with stride s. */
static void gradient_line(const float *f, size_t s, int n, float *d)
{
    d[0] = f[s] - f[0];
    for (int i = 1; i < n - 1; i++)
        d[(size_t)i * s] = 0.5f * (f[(size_t)(i + 1) * s] - f[(size_t)(i - 1) * s]);
    d[(size_t)(n - 1) * s] = f[(size_t)(n - 1) * s] - f[(size_t)(n - 2) * s];
}

/* Tap index i reflected into 0..n-1 the half-sample way (-1 -> 0, n -> n - 1), any distance. */
static inline int reflect_index(int i, int n)
{
    const int period = 2 * n;
    int m = i % period;
    m = m < 0 ? m + period : m;
    return m < n ? m : period - 1 - m;
}

/* The sampling operator W of step 3 as a table, one entry per pixel: the four y and four x coefficients, the
 * top-left tap (floor - 1) in y and x, and whether the sample position lies inside the view (the others carry
 * no equation) and all taps too (no reflection needed). 48 bytes, so that a pixel's entry is one cache line
 * at most. */
typedef struct {
    float cy[4], cx[4];
    int32_t by, bx;
    float inside; /* 1 or 0 */
    int32_t interior;
} warp_tap;

typedef struct {
    warp_tap *tap; /* [n] */
    int H, W;
} warp_table;

static void warp_table_fill(warp_table *t, const float *vy, const float *vx, const int *time_of_phase)
{
    for (int y = 0; y < t->H; y++)
        for (int x = 0; x < t->W; x++) {
            const size_t q = (size_t)y * t->W + x;
            const int d = time_of_phase[(y % SLFM_TW_SCAN) * SLFM_TW_SCAN + x % SLFM_TW_SCAN] - SLFM_TW_CENTRE_TIME;
            const double sy = y - (double)d * vy[q], sx = x - (double)d * vx[q];
            const double fy = floor(sy), fx = floor(sx);
            warp_tap *e = &t->tap[q];
            slfm_tw_cubic_coeffs(sy - fy, e->cy);
            slfm_tw_cubic_coeffs(sx - fx, e->cx);
            /* |v| is bounded by the fit only loosely: keep the taps' arithmetic in range (reflect_index takes any
             * distance). */
            e->by = (int32_t)(fy < -1e6 ? -1e6 : fy > 1e6 ? 1e6 : fy) - 1;
            e->bx = (int32_t)(fx < -1e6 ? -1e6 : fx > 1e6 ? 1e6 : fx) - 1;
            e->inside = sy >= 0 && sy <= t->H - 1 && sx >= 0 && sx <= t->W - 1 ? 1.0f : 0.0f;
            e->interior = e->by >= 0 && e->by + 3 < t->H && e->bx >= 0 && e->bx + 3 < t->W;
        }
}

/* The four tap rows and columns of an entry, reflected. */
static inline void edge_taps(const warp_table *t, const warp_tap *e, int ty[4], int tx[4])
{
    for (int k = 0; k < 4; k++) {
        ty[k] = reflect_index(e->by + k, t->H);
        tx[k] = reflect_index(e->bx + k, t->W);
    }
}

/* out = D W s, D the inside mask (D^2 = D: the normal equations need D once, here). */
static void warp_apply(const warp_table *t, const float *s, float *out)
{
    const size_t n = (size_t)t->H * t->W, W = (size_t)t->W;
    for (size_t q = 0; q < n; q++) {
        const warp_tap *e = &t->tap[q];
        float acc = 0;
        if (e->interior) {
            const float *row = s + (size_t)e->by * W + e->bx;
            for (int a = 0; a < 4; a++, row += W)
                acc += e->cy[a] * (e->cx[0] * row[0] + e->cx[1] * row[1] + e->cx[2] * row[2] + e->cx[3] * row[3]);
        } else {
            int ty[4], tx[4];
            edge_taps(t, e, ty, tx);
            for (int a = 0; a < 4; a++) {
                const float *row = s + (size_t)ty[a] * W;
                acc += e->cy[a] * (e->cx[0] * row[tx[0]] + e->cx[1] * row[tx[1]] + e->cx[2] * row[tx[2]] +
                                   e->cx[3] * row[tx[3]]);
            }
        }
        out[q] = e->inside * acc;
    }
}

/* out = W^T r (the adjoint: every sample's residual spread back onto its taps; reflected taps add up). r is
 * always a D W product or D-masked, so the mask need not be applied again. */
static void warp_adjoint(const warp_table *t, const float *r, float *out)
{
    const size_t n = (size_t)t->H * t->W, W = (size_t)t->W;
    memset(out, 0, sizeof(float) * n);
    for (size_t q = 0; q < n; q++) {
        const warp_tap *e = &t->tap[q];
        if (r[q] == 0)
            continue;
        if (e->interior) {
            float *row = out + (size_t)e->by * W + e->bx;
            for (int a = 0; a < 4; a++, row += W) {
                const float wr = e->cy[a] * r[q];
                for (int b = 0; b < 4; b++)
                    row[b] += wr * e->cx[b];
            }
        } else {
            int ty[4], tx[4];
            edge_taps(t, e, ty, tx);
            for (int a = 0; a < 4; a++) {
                float *row = out + (size_t)ty[a] * W;
                const float wr = e->cy[a] * r[q];
                for (int b = 0; b < 4; b++)
                    row[tx[b]] += wr * e->cx[b];
            }
        }
    }
}

static double dot(const float *a, const float *b, size_t n)
{
    double s = 0;
    for (size_t i = 0; i < n; i++)
        s += (double)a[i] * b[i];
    return s;
}

/* Steps 1 and 2: the gated velocity (vy, vx) and grad M (My, Mx) from the X_t. */
static void estimate_velocity(const float *x, int H, int W, const slfm_tw_flow_params *p, float *M, float *Mx,
                              float *My, float *g, float *s2, float *tmp, float *mom[5], float *vy, float *vx)
{
    const size_t n = (size_t)H * W;
    /* The line's fit plane by plane (these loops vectorise; nine terms need no double sums). */
    memset(M, 0, sizeof(float) * n);
    memset(g, 0, sizeof(float) * n);
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const float *xt = x + (size_t)t * n, dt = (float)(t - SLFM_TW_CENTRE_TIME) / (float)SLFM_TW_SLOPE_NORM;
        for (size_t q = 0; q < n; q++) {
            M[q] += xt[q];
            g[q] += dt * xt[q];
        }
    }
    for (size_t q = 0; q < n; q++) {
        M[q] *= 1.0f / SLFM_TW_PHASES;
        s2[q] = 0;
    }
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const float *xt = x + (size_t)t * n, dt = (float)(t - SLFM_TW_CENTRE_TIME);
        for (size_t q = 0; q < n; q++) {
            const float e = xt[q] - M[q] - dt * g[q];
            s2[q] += e * e;
        }
    }
    for (size_t q = 0; q < n; q++)
        s2[q] *= 1.0f / 7.0f;
    for (int y = 0; y < H; y++)
        gradient_line(M + (size_t)y * W, 1, W, Mx + (size_t)y * W);
    for (int xx = 0; xx < W; xx++)
        gradient_line(M + xx, (size_t)W, H, My + xx);
    for (size_t q = 0; q < n; q++) {
        mom[0][q] = Mx[q] * Mx[q];
        mom[1][q] = Mx[q] * My[q];
        mom[2][q] = My[q] * My[q];
        mom[3][q] = Mx[q] * g[q];
        mom[4][q] = My[q] * g[q];
    }
    for (int k = 0; k < 5; k++)
        slfm_box_filter(mom[k], H, W, p->window, tmp, mom[k]);
    slfm_box_filter(s2, H, W, p->window, tmp, s2);
    for (size_t q = 0; q < n; q++) {
        const double tr = (double)mom[0][q] + mom[2][q];
        const double A = mom[0][q] + 1e-3 * tr, B = mom[1][q], C = mom[2][q] + 1e-3 * tr;
        const double det = A * C - B * B;
        const bool ok = tr > 0 && det > 0 && isfinite(det);
        double ux = ok ? -(C * mom[3][q] - B * mom[4][q]) / det : 0.0;
        double uy = ok ? -(A * mom[4][q] - B * mom[3][q]) / det : 0.0;
        /* Beyond MAX_VELOCITY the first-order fit measures nothing (and a near-flat window can give any v). */
        if (!(ux * ux + uy * uy <= MAX_VELOCITY * MAX_VELOCITY))
            ux = uy = 0.0;
        vx[q] = (float)ux;
        vy[q] = (float)uy;
        const float e = vx[q] * Mx[q] + vy[q] * My[q];
        mom[0][q] = e * e; /* the explained energy, boxed next */
    }
    slfm_box_filter(mom[0], H, W, p->window, tmp, mom[0]);
    const double z0 = p->gate;
    const int half = p->window / 2;
    for (size_t q = 0; q < n; q++) {
        /* The box means count the pixels its reflection repeats (near an edge, or a window wider than the
         * view): the evidence is that of the distinct pixels under the window. */
        const int y = (int)(q / (size_t)W), xx = (int)(q % (size_t)W);
        const double area = (double)((y + half < H - 1 ? y + half : H - 1) - (y - half > 0 ? y - half : 0) + 1) *
                            (double)((xx + half < W - 1 ? xx + half : W - 1) - (xx - half > 0 ? xx - half : 0) + 1);
        /* The floor also holds float rounding (1e-6 of the level): a flat view's X_t differ by an ulp or two. */
        const double level = 1e-6 * M[q];
        const double floor_energy = s2[q] / SLFM_TW_SLOPE_NORM + level * level, ev = mom[0][q];
        const double z = floor_energy > 0 ? area * ev / floor_energy : (ev > 0 ? INFINITY : 0.0);
        double gate = (z - z0) / (2.0 * z0);
        gate = gate < 0 ? 0 : gate > 1 ? 1 : gate;
        vy[q] = (float)(gate * vy[q]);
        vx[q] = (float)(gate * vx[q]);
    }
}

void slfm_tw_flow_compensate(const float *view, const float *x, int H, int W, const int *order,
                             const slfm_tw_flow_params *p, float *out, float *velocity, float *scratch)
{
    const size_t n = (size_t)H * W;
    float *M = scratch, *Mx = M + n, *My = Mx + n, *g = My + n, *s2 = g + n, *tmp = s2 + n;
    float *mom[5];
    for (int k = 0; k < 5; k++)
        mom[k] = tmp + (size_t)(k + 1) * n;
    float *vy = mom[4] + n, *vx = vy + n, *tab = vx + n;
    float *r = tab + (size_t)TAP_PLANES * n, *pv = r + n, *Ap = pv + n, *Wp = Ap + n;
    estimate_velocity(x, H, W, p, M, Mx, My, g, s2, tmp, mom, vy, vx);
    if (velocity) {
        memcpy(velocity, vy, sizeof(float) * n);
        memcpy(velocity + n, vx, sizeof(float) * n);
    }
    int time_of_phase[SLFM_TW_PHASES];
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        time_of_phase[order[t]] = t;
    bool moving = false;
    for (size_t q = 0; q < n && !moving; q++)
        moving = vy[q] != 0 || vx[q] != 0;
    if (!moving) {
        memcpy(out, view, sizeof(float) * n);
        return;
    }
    /* S1, the first-order solution, where the iterations start. lambda's pull towards it needs no copy: with
     * x0 = S1 its term in the first residual is 0, and the updates carry it (A p includes lambda p). */
    for (int y = 0; y < H; y++)
        for (int xx = 0; xx < W; xx++) {
            const size_t q = (size_t)y * W + xx;
            const int d = time_of_phase[(y % SLFM_TW_SCAN) * SLFM_TW_SCAN + xx % SLFM_TW_SCAN] - SLFM_TW_CENTRE_TIME;
            out[q] = view[q] + (float)d * (vx[q] * Mx[q] + vy[q] * My[q]);
        }
    _Static_assert(sizeof(warp_tap) == 12 * sizeof(float), "warp_tap is 12 floats");
    warp_table t = {.tap = (warp_tap *)(((uintptr_t)tab + 15) & ~(uintptr_t)15), .H = H, .W = W};
    warp_table_fill(&t, vy, vx, time_of_phase);
    /* r0 = W^T D (raw - W S1) + lambda (S1 - S1). */
    warp_apply(&t, out, Wp);
    for (size_t q = 0; q < n; q++)
        Wp[q] = t.tap[q].inside * view[q] - Wp[q];
    warp_adjoint(&t, Wp, r);
    memcpy(pv, r, sizeof(float) * n);
    double rs = dot(r, r, n);
    const float lambda = p->lambda;
    for (int it = 0; it < p->iterations && rs > 0; it++) {
        warp_apply(&t, pv, Wp);
        warp_adjoint(&t, Wp, Ap);
        for (size_t q = 0; q < n; q++)
            Ap[q] += lambda * pv[q];
        const double pAp = dot(pv, Ap, n);
        if (!(pAp > 0))
            break;
        const float alpha = (float)(rs / pAp);
        for (size_t q = 0; q < n; q++) {
            out[q] += alpha * pv[q];
            r[q] -= alpha * Ap[q];
        }
        const double rs_next = dot(r, r, n);
        const float beta = (float)(rs_next / rs);
        for (size_t q = 0; q < n; q++)
            pv[q] = r[q] + beta * pv[q];
        rs = rs_next;
    }
}

