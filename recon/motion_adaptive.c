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

size_t slfm_tw_adaptive_scratch_floats(int H, int W) { return (size_t)4 * H * W; }

/* Per pixel the slope g (into g1) and, box-averaged over the window, its energy G (g2) and the residual
 * variance S2 (s2); non-finite X count as no motion and no error. */
static void slope_energy(const float *x, int H, int W, int window, float *g2, float *s2, float *g1, float *tmp)
{
    const size_t n = (size_t)H * W;
    for (size_t q = 0; q < n; q++) {
        double sum = 0, slope = 0;
        for (int t = 0; t < SLFM_TW_PHASES; t++) {
            const double v = x[(size_t)t * n + q];
            sum += v;
            slope += (t - SLFM_TW_CENTRE_TIME) * v;
        }
        const double mean = sum / SLFM_TW_PHASES, g = slope / 60.0;
        double rss = 0;
        for (int t = 0; t < SLFM_TW_PHASES; t++) {
            const double e = x[(size_t)t * n + q] - mean - (t - SLFM_TW_CENTRE_TIME) * g;
            rss += e * e;
        }
        /* A non-finite pixel would spread through the windows: it counts as no motion and no error. */
        const int ok = isfinite(g) && isfinite(rss);
        g2[q] = ok ? (float)(g * g) : 0.0f;
        g1[q] = ok ? (float)g : 0.0f;
        s2[q] = ok ? (float)(rss / 7.0) : 0.0f;
    }
    slfm_box_filter(g2, H, W, window, tmp, g2);
    slfm_box_filter(s2, H, W, window, tmp, s2);
}

/* The Wiener gain a = Gm / G of the slope, Gm = max(G - kappa S2 / 60, 0). */
static inline double wiener_gain(double G, double S, float kappa, double *Gm)
{
    *Gm = fmax(G - kappa * S / 60.0, 0.0);
    return G > 0 ? *Gm / G : 0.0;
}

void slfm_tw_adaptive_compensation(const float *x, int H, int W, const int *order, const slfm_tw_adaptive_params *p,
                                   float *compensation, float *scratch)
{
    const size_t n = (size_t)H * W;
    float *g2 = scratch, *s2 = scratch + n, *tmp = scratch + 2 * n, *g1 = scratch + 3 * n;
    slope_energy(x, H, W, p->window, g2, s2, g1, tmp);
    int time_of_phase[SLFM_TW_PHASES];
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        time_of_phase[order[t]] = t;
    for (int y = 0; y < H; y++)
        for (int xx = 0; xx < W; xx++) {
            const size_t q = (size_t)y * W + xx;
            const int tau = time_of_phase[(y % SLFM_TW_SCAN) * SLFM_TW_SCAN + xx % SLFM_TW_SCAN];
            double Gm;
            const double a = wiener_gain(g2[q], s2[q], p->kappa, &Gm);
            compensation[q] = (float)((tau - SLFM_TW_CENTRE_TIME) * a * g1[q]);
        }
}

void slfm_tw_adaptive_r(const float *x, int H, int W, const int *order, const slfm_tw_adaptive_params *p,
                        float *r_map, float *compensation, float *scratch)
{
    const size_t n = (size_t)H * W;
    float *g2 = scratch, *s2 = scratch + n, *tmp = scratch + 2 * n, *g1 = scratch + 3 * n;
    slope_energy(x, H, W, p->window, g2, s2, g1, tmp);

    /* Per candidate r and acquisition time tau: the motion coefficient r^2 (tau - 4)^2 and the interpolation
     * coefficient (1 - r)^2 (sum w^2 - w_tau^2). */
    double cm[R_STEPS + 1][SLFM_TW_PHASES], ci[R_STEPS + 1][SLFM_TW_PHASES];
    for (int k = 0; k <= R_STEPS; k++) {
        const double r = (double)k / R_STEPS;
        double w[SLFM_TW_PHASES], sw2 = 0;
        slfm_tw_weights(r, w);
        for (int t = 0; t < SLFM_TW_PHASES; t++)
            sw2 += w[t] * w[t];
        for (int tau = 0; tau < SLFM_TW_PHASES; tau++) {
            cm[k][tau] = r * r * (tau - SLFM_TW_CENTRE_TIME) * (tau - SLFM_TW_CENTRE_TIME);
            ci[k][tau] = p->blur_weight * (1 - r) * (1 - r) * (sw2 - w[tau] * w[tau]);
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
            double G;
            const double a = wiener_gain(g2[q], S, p->kappa, &G);
            if (p->compensate) {
                /* Remove a share a of the slope; the motion left is G (1 - a) in expectation. */
                compensation[q] = (float)((tau - SLFM_TW_CENTRE_TIME) * a * g1[q]);
                G *= 1.0 - a;
            }
            /* From r = 1 down, a smaller r only when it is strictly better. */
            int best = R_STEPS;
            double best_m = cm[R_STEPS][tau] * G + ci[R_STEPS][tau] * S;
            for (int k = R_STEPS - 1; k >= 0; k--) {
                const double m = cm[k][tau] * G + ci[k][tau] * S;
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
