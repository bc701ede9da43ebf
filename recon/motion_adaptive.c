#include "recon/motion_adaptive.h"

#include "recon/box_filter.h"
#include "recon/error.h"
#include "recon/motion_tw.h"

#include <math.h>

enum { R_STEPS = 20 }; /* r = 0, 1/20, ..., 1 */

void slfm_tw_adaptive_defaults(slfm_tw_adaptive_params *p)
{
    p->window = 91;
    p->kappa = 2.5f;
    p->smooth = 1;
    p->compensate = false;
    p->blur_weight = 1.0f;
}

int slfm_tw_adaptive_validate(const slfm_tw_adaptive_params *p, int H, int W)
{
    const int m = H < W ? H : W;
    /* The box filter reflects once: half a window at most min(H, W) - 2. */
    if (m < 3)
        return slfm_fail("adaptive TW: a %dx%d view is too small (at least 3x3)", H, W);
    if (p->window < 1 || p->window % 2 == 0 || p->window / 2 > m - 2)
        return slfm_fail("adaptive TW: window %d must be odd, 1..%d for a %dx%d view", p->window, 2 * m - 3, H, W);
    if (p->smooth < 1 || p->smooth % 2 == 0 || p->smooth / 2 > m - 2)
        return slfm_fail("adaptive TW: smoothing window %d must be odd, 1..%d for a %dx%d view", p->smooth,
                         2 * m - 3, H, W);
    if (!(p->kappa >= 0) || !isfinite(p->kappa))
        return slfm_fail("adaptive TW: kappa %g must be finite and >= 0", (double)p->kappa);
    if (!(p->blur_weight >= 0) || !isfinite(p->blur_weight))
        return slfm_fail("adaptive TW: blur weight %g must be finite and >= 0", (double)p->blur_weight);
    return 0;
}

size_t slfm_tw_adaptive_scratch_floats(int H, int W) { return (size_t)6 * H * W; }

enum { SLOPE_BLOCK = 512 }; /* pixels per pass: the block's sums stay in L1 */
#define QUAD_MEAN SLFM_TW_QUAD_MEAN
#define QUAD_NORM SLFM_TW_QUAD_NORM

/* The fit of slope_energy over pixels [q0, q0 + len), the nine planes swept in turn so that the loops over
 * pixels vectorise. q1 == NULL: a line (7 degrees of freedom), with per pixel the arithmetic and its order
 * of a plain loop over t (sums in t order, then the residuals); else also the centred quadratic
 * ((t - 4)^2 - 20/3) q, its coefficient into q1 and q^2 into q2 (6 degrees of freedom). */
__attribute__((target_clones("avx512f", "avx2", "default")))
static void slope_block(const float *x, size_t n, size_t q0, size_t len, float *g2, float *s2, float *g1, float *q2,
                        float *q1)
{
    double sum[SLOPE_BLOCK], slope[SLOPE_BLOCK], curv[SLOPE_BLOCK], rss[SLOPE_BLOCK];
    for (size_t i = 0; i < len; i++)
        sum[i] = slope[i] = curv[i] = rss[i] = 0;
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const float *xt = x + (size_t)t * n + q0;
        const double dt = t - SLFM_TW_CENTRE_TIME;
        for (size_t i = 0; i < len; i++) {
            const double v = xt[i];
            sum[i] += v;
            slope[i] += dt * v;
        }
        if (q1) {
            const double p2 = dt * dt - QUAD_MEAN;
            for (size_t i = 0; i < len; i++)
                curv[i] += p2 * xt[i];
        }
    }
    for (size_t i = 0; i < len; i++) {
        sum[i] = sum[i] / SLFM_TW_PHASES; /* the mean */
        slope[i] = slope[i] / 60.0;       /* g */
        curv[i] = curv[i] / QUAD_NORM;    /* q (0 for the line) */
    }
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        const float *xt = x + (size_t)t * n + q0;
        const double dt = t - SLFM_TW_CENTRE_TIME;
        if (q1) {
            const double p2 = dt * dt - QUAD_MEAN;
            for (size_t i = 0; i < len; i++) {
                const double e = xt[i] - sum[i] - dt * slope[i] - p2 * curv[i];
                rss[i] += e * e;
            }
        } else {
            for (size_t i = 0; i < len; i++) {
                const double e = xt[i] - sum[i] - dt * slope[i];
                rss[i] += e * e;
            }
        }
    }
    const double dof = q1 ? 6.0 : 7.0;
    for (size_t i = 0; i < len; i++) {
        const double g = slope[i], c = curv[i];
        /* A non-finite pixel would spread through the windows: it counts as no motion and no error. */
        const int ok = isfinite(g) && isfinite(c) && isfinite(rss[i]);
        g2[q0 + i] = ok ? (float)(g * g) : 0.0f;
        g1[q0 + i] = ok ? (float)g : 0.0f;
        s2[q0 + i] = ok ? (float)(rss[i] / dof) : 0.0f;
        if (q1) {
            q2[q0 + i] = ok ? (float)(c * c) : 0.0f;
            q1[q0 + i] = ok ? (float)c : 0.0f;
        }
    }
}

/* Per pixel the slope g (into g1) and, box-averaged over the window, its energy G (g2) and the residual
 * variance S2 (s2); with q1, also the curvature q (q1) and its boxed energy Q (q2). Non-finite X count as
 * no motion and no error. */
static void slope_energy(const float *x, int H, int W, int window, float *g2, float *s2, float *g1, float *q2,
                         float *q1, float *tmp)
{
    const size_t n = (size_t)H * W;
    for (size_t q0 = 0; q0 < n; q0 += SLOPE_BLOCK)
        slope_block(x, n, q0, n - q0 < SLOPE_BLOCK ? n - q0 : SLOPE_BLOCK, g2, s2, g1, q2, q1);
    slfm_box_filter(g2, H, W, window, tmp, g2);
    slfm_box_filter(s2, H, W, window, tmp, s2);
    if (q1)
        slfm_box_filter(q2, H, W, window, tmp, q2);
}

/* The second-order compensation at a pixel of exposure time tau: c = (tau - 4) a g + (tau - 4)^2 aq q; the
 * energies left, Gm (1 - a) and Qm (1 - aq), into *g_left, *q_left. */
static inline float compensation_at(int tau, double g2, double s2, double g1, double q2, double q1, float kappa,
                                    double *g_left, double *q_left)
{
    double Gm, Qm;
    const double a = slfm_tw_wiener_gain(g2, s2, kappa, SLFM_TW_SLOPE_NORM, &Gm);
    const double aq = slfm_tw_wiener_gain(q2, s2, kappa, QUAD_NORM, &Qm);
    const double d = tau - SLFM_TW_CENTRE_TIME;
    *g_left = Gm * (1.0 - a);
    *q_left = Qm * (1.0 - aq);
    return (float)(d * a * g1 + d * d * aq * q1);
}

void slfm_tw_adaptive_compensation(const float *x, int H, int W, const int *order, const slfm_tw_adaptive_params *p,
                                   float *compensation, float *scratch)
{
    const size_t n = (size_t)H * W;
    float *g2 = scratch, *s2 = scratch + n, *tmp = scratch + 2 * n, *g1 = scratch + 3 * n;
    float *q2 = scratch + 4 * n, *q1 = scratch + 5 * n;
    slope_energy(x, H, W, p->window, g2, s2, g1, q2, q1, tmp);
    int time_of_phase[SLFM_TW_PHASES];
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        time_of_phase[order[t]] = t;
    for (int y = 0; y < H; y++)
        for (int xx = 0; xx < W; xx++) {
            const size_t q = (size_t)y * W + xx;
            const int tau = time_of_phase[(y % SLFM_TW_SCAN) * SLFM_TW_SCAN + xx % SLFM_TW_SCAN];
            double gl, ql;
            compensation[q] = compensation_at(tau, g2[q], s2[q], g1[q], q2[q], q1[q], p->kappa, &gl, &ql);
        }
}

void slfm_tw_adaptive_r(const float *x, int H, int W, const int *order, const slfm_tw_adaptive_params *p,
                        float *r_map, float *compensation, float *scratch)
{
    const size_t n = (size_t)H * W;
    float *g2 = scratch, *s2 = scratch + n, *tmp = scratch + 2 * n, *g1 = scratch + 3 * n;
    float *q2 = scratch + 4 * n, *q1 = scratch + 5 * n;
    slope_energy(x, H, W, p->window, g2, s2, g1, q2, p->compensate ? q1 : NULL, tmp);

    /* Per candidate r and acquisition time tau: the motion coefficient r^2 (tau - 4)^2, the interpolation
     * coefficient (1 - r)^2 (sum w^2 - w_tau^2), and (compensated model) the curvature's bias coefficient
     * (r (tau - 4)^2 + (1 - r) sum_t w_t (t - 4)^2)^2. */
    double cm[R_STEPS + 1][SLFM_TW_PHASES], ci[R_STEPS + 1][SLFM_TW_PHASES], cq[R_STEPS + 1][SLFM_TW_PHASES];
    for (int k = 0; k <= R_STEPS; k++) {
        const double r = (double)k / R_STEPS;
        double w[SLFM_TW_PHASES], sw2 = 0, swd2 = 0;
        slfm_tw_weights(r, w);
        for (int t = 0; t < SLFM_TW_PHASES; t++) {
            sw2 += w[t] * w[t];
            swd2 += w[t] * (t - SLFM_TW_CENTRE_TIME) * (t - SLFM_TW_CENTRE_TIME);
        }
        for (int tau = 0; tau < SLFM_TW_PHASES; tau++) {
            const double d2 = (double)(tau - SLFM_TW_CENTRE_TIME) * (tau - SLFM_TW_CENTRE_TIME);
            cm[k][tau] = r * r * d2;
            ci[k][tau] = p->blur_weight * (1 - r) * (1 - r) * (sw2 - w[tau] * w[tau]);
            const double bias = r * d2 + (1 - r) * swd2;
            cq[k][tau] = bias * bias;
        }
    }
    int time_of_phase[SLFM_TW_PHASES];
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        time_of_phase[order[t]] = t;
    for (int y = 0; y < H; y++) {
        for (int xx = 0; xx < W; xx++) {
            const size_t q = (size_t)y * W + xx;
            const int tau = time_of_phase[(y % SLFM_TW_SCAN) * SLFM_TW_SCAN + xx % SLFM_TW_SCAN];
            const double S = s2[q];
            double G, Q = 0;
            if (p->compensate) {
                /* Remove the estimated slope and curvature; r is then chosen against what is left of them. */
                compensation[q] = compensation_at(tau, g2[q], S, g1[q], q2[q], q1[q], p->kappa, &G, &Q);
            } else {
                slfm_tw_wiener_gain(g2[q], S, p->kappa, SLFM_TW_SLOPE_NORM, &G);
            }
            /* From r = 1 down, a smaller r only when it is strictly better. */
            int best = R_STEPS;
            double best_m = cm[R_STEPS][tau] * G + cq[R_STEPS][tau] * Q + ci[R_STEPS][tau] * S;
            for (int k = R_STEPS - 1; k >= 0; k--) {
                const double m = cm[k][tau] * G + cq[k][tau] * Q + ci[k][tau] * S;
                if (m < best_m) {
                    best_m = m;
                    best = k;
                }
            }
            r_map[q] = (float)best / R_STEPS;
        }
    }
    if (p->smooth > 1) {
        /* The central exposure's pixels are their own X_4: TW is the sample whatever r, so their r says
         * nothing and is left out of the average (box(r m) / box(m), m = 0 there); they take their
         * neighbours' value. */
        const int centre_phase = order[SLFM_TW_CENTRE_TIME];
        for (int y = 0; y < H; y++)
            for (int xx = 0; xx < W; xx++) {
                const size_t q = (size_t)y * W + xx;
                const int central = (y % SLFM_TW_SCAN) * SLFM_TW_SCAN + xx % SLFM_TW_SCAN == centre_phase;
                g2[q] = central ? 0.0f : 1.0f;
                r_map[q] = central ? 0.0f : r_map[q];
            }
        slfm_box_filter(r_map, H, W, p->smooth, tmp, r_map);
        slfm_box_filter(g2, H, W, p->smooth, tmp, g2);
        for (size_t q = 0; q < n; q++) {
            const float r = g2[q] > 0 ? r_map[q] / g2[q] : 1.0f;
            r_map[q] = r < 0 ? 0.0f : r > 1 ? 1.0f : r; /* the float running sums may step outside by an ulp */
        }
    }
}
