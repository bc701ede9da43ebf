/* The streamed compensated fusion with lattice statistics (recon/motion_compensated.h), on the synthetic
 * views of tests/motion_scene.h:
 *  - it equals a direct computation written plainly from the header's definition (X_t from
 *    slfm_tw_shift_cubic_all, the fit, a box average by direct sums with reflection, the gains, c, then
 *    slfm_tw_fuse_map of X1 - c), for a random r map and two windows, also with out aliasing the view, and
 *    X1 - c alone without an r map;
 *  - on a still view c stays near 0; on a drift (1.5 and 4.5 pixels at the ends) X1 - c is as close to the
 *    truth as with the full-resolution estimator's c (slfm_tw_adaptive_compensation) to within a few per
 *    cent, and much closer than X1;
 *  - views of 1 and 2 lenslets, a constant and a saturated view are finite (c = 0 when nothing varies). */
#include "recon/motion_compensated.h"
#include "recon/rng.h"
#include "tests/check.h"
#include "tests/motion_scene.h"

#include <stdlib.h>
#include <string.h>

static double mse(const float *a, const float *b, int n)
{
    double s = 0;
    for (int i = 0; i < n; i++)
        s += ((double)a[i] - b[i]) * ((double)a[i] - b[i]);
    return s / n;
}

static int reflect(int i, int n) { return i < 0 ? -i : i >= n ? 2 * (n - 1) - i : i; }

/* c by the definition, for a view of h x w lenslets. */
static void direct_compensation(const float *view, int h, int w, int window, float kappa, float *c)
{
    const int H = 3 * h, W = 3 * w, n = H * W;
    float *x = malloc(sizeof(float) * 9 * (size_t)n);
    double *stat = malloc(sizeof(double) * 3 * h * w), *boxed = malloc(sizeof(double) * 3 * h * w);
    CHECK(x && stat && boxed);
    CHECK(slfm_tw_shift_cubic_all(view, h, w, slfm_tw_default_order, x) == 0);
    for (int cy = 0; cy < h; cy++)
        for (int cx = 0; cx < w; cx++) {
            const int pix = (3 * cy + cy % 3) * W + 3 * cx + cx % 3;
            double m = 0, g = 0, q = 0, rss = 0;
            for (int t = 0; t < 9; t++)
                m += x[t * n + pix] / 9.0;
            for (int t = 0; t < 9; t++) {
                g += (t - 4) * (x[t * n + pix] - m) / 60.0;
                q += ((t - 4) * (t - 4) - 20.0 / 3.0) * (x[t * n + pix] - m) / 308.0;
            }
            for (int t = 0; t < 9; t++) {
                const double e = x[t * n + pix] - m - (t - 4) * g - ((t - 4) * (t - 4) - 20.0 / 3.0) * q;
                rss += e * e;
            }
            double *s = stat + 3 * (cy * w + cx);
            s[0] = g * g;
            s[1] = q * q;
            s[2] = rss / 6;
        }
    int half = window / 2 / 3;
    const int fit = (h < w ? h : w) - 2;
    half = half > fit ? fit : half < 0 ? 0 : half;
    for (int cy = 0; cy < h; cy++)
        for (int cx = 0; cx < w; cx++)
            for (int k = 0; k < 3; k++) {
                double s = 0;
                for (int dy = -half; dy <= half; dy++)
                    for (int dx = -half; dx <= half; dx++)
                        s += stat[3 * (reflect(cy + dy, h) * w + reflect(cx + dx, w)) + k];
                boxed[3 * (cy * w + cx) + k] = s / ((2 * half + 1) * (2 * half + 1));
            }
    int tau_of_phase[9];
    for (int t = 0; t < 9; t++)
        tau_of_phase[slfm_tw_default_order[t]] = t;
    for (int Y = 0; Y < H; Y++)
        for (int X = 0; X < W; X++) {
            const double *b = boxed + 3 * ((Y / 3) * w + X / 3);
            const double G = b[0], Q = b[1], S = b[2];
            const double Gm = fmax(G - kappa * S / 60, 0), Qm = fmax(Q - kappa * S / 308, 0);
            const double a = G > 0 ? Gm / G : 0, aq = Q > 0 ? Qm / Q : 0;
            double g = 0, q = 0;
            for (int t = 0; t < 9; t++) {
                g += (t - 4) * (double)x[t * n + Y * W + X] / 60.0;
                q += ((t - 4) * (t - 4) - 20.0 / 3.0) * (double)x[t * n + Y * W + X] / 308.0;
            }
            const int d = tau_of_phase[(Y % 3) * 3 + X % 3] - 4;
            c[Y * W + X] = (float)(d * a * g + d * d * aq * q);
        }
    free(x);
    free(stat);
    free(boxed);
}

/* The function under test on a view of h x w lenslets: out and c. */
static void compensated(const float *view, int h, int w, int window, float kappa, const float *r, float *out,
                        float *c)
{
    slfm_tw_plan *plan;
    CHECK(slfm_tw_plan_create(h, w, slfm_tw_default_order, &plan) == 0);
    float *scratch = malloc(sizeof(float) * slfm_tw_compensated_scratch_floats(plan));
    CHECK(scratch != NULL);
    slfm_tw_adaptive_params p;
    slfm_tw_adaptive_defaults(&p);
    p.window = window;
    p.kappa = kappa;
    p.compensate = true;
    slfm_tw_compensated_fuse(plan, view, &p, r, out, c, scratch);
    free(scratch);
    slfm_tw_plan_free(plan);
}

static void test_against_direct(void)
{
    float *view = malloc(sizeof(float) * N), *r = malloc(sizeof(float) * N), *out = malloc(sizeof(float) * N);
    float *c = malloc(sizeof(float) * N), *c_ref = malloc(sizeof(float) * N), *ref = malloc(sizeof(float) * N);
    float *x = malloc(sizeof(float) * 9 * N), *alias = malloc(sizeof(float) * N);
    scene s;
    scene_make(&s, 11);
    render(&s, slfm_tw_default_order, 1.2, -0.9, 0, view);
    slfm_rng g;
    slfm_rng_seed(&g, 3);
    for (int i = 0; i < N; i++)
        r[i] = (float)slfm_rng_uniform(&g);
    CHECK(slfm_tw_shift_cubic_all(view, LENSLETS, LENSLETS, slfm_tw_default_order, x) == 0);
    const int windows[2] = {91, 19};
    for (int k = 0; k < 2; k++) {
        compensated(view, LENSLETS, LENSLETS, windows[k], 5.0f, r, out, c);
        direct_compensation(view, LENSLETS, LENSLETS, windows[k], 5.0f, c_ref);
        for (int i = 0; i < N; i++)
            ref[i] = view[i] - c_ref[i];
        slfm_tw_fuse_map(ref, x, N, r, ref);
        double c_err = 0, c_max = 0, o_err = 0;
        for (int i = 0; i < N; i++) {
            c_err = fmax(c_err, fabs((double)c[i] - c_ref[i]));
            c_max = fmax(c_max, fabs((double)c_ref[i]));
            o_err = fmax(o_err, fabs((double)out[i] - ref[i]));
        }
        /* float sums of nine values against double ones: measured differences about 1e-7 */
        printf("window %d: max |c| %.3g, max error c %.3g, out %.3g\n", windows[k], c_max, c_err, o_err);
        CHECK_MSG(c_max > 0.05 && c_err < 1e-5 && o_err < 1e-5, "window %d: c error %.3g of %.3g, out error %.3g",
                  windows[k], c_err, c_max, o_err);
        /* out may alias the view */
        memcpy(alias, view, sizeof(float) * N);
        compensated(alias, LENSLETS, LENSLETS, windows[k], 5.0f, r, alias, NULL);
        CHECK(memcmp(alias, out, sizeof(float) * N) == 0);
        /* No r map: X1 - c alone (the method compensate), in place too */
        memcpy(alias, view, sizeof(float) * N);
        compensated(alias, LENSLETS, LENSLETS, windows[k], 5.0f, NULL, alias, NULL);
        double a_err = 0;
        for (int i = 0; i < N; i++)
            a_err = fmax(a_err, fabs((double)alias[i] - ((double)view[i] - c_ref[i])));
        CHECK_MSG(a_err < 1e-5, "window %d, no r map: error %.3g", windows[k], a_err);
    }
    free(view);
    free(r);
    free(out);
    free(c);
    free(c_ref);
    free(ref);
    free(x);
    free(alias);
}

static void test_against_full_estimator(void)
{
    float *truth = malloc(sizeof(float) * N), *view = malloc(sizeof(float) * N), *ones = malloc(sizeof(float) * N);
    float *out = malloc(sizeof(float) * N), *c = malloc(sizeof(float) * N), *c_full = malloc(sizeof(float) * N);
    float *x = malloc(sizeof(float) * 9 * N), *scratch = malloc(sizeof(float) * slfm_tw_adaptive_scratch_floats(SIDE, SIDE));
    float *x1c = malloc(sizeof(float) * N);
    for (int i = 0; i < N; i++)
        ones[i] = 1.0f; /* r = 1: out is X1 - c */
    slfm_tw_adaptive_params p;
    slfm_tw_adaptive_defaults(&p);
    p.kappa = 5;
    p.compensate = true;
    for (uint64_t seed = 1; seed <= 3; seed++) {
        scene s;
        scene_make(&s, seed);
        render(&s, slfm_tw_default_order, 0, 0, 0, truth);
        compensated(truth, LENSLETS, LENSLETS, p.window, p.kappa, ones, out, c);
        const double c_still = mse(c, (float[N]){0}, N), signal = mse(truth, (float[N]){0}, N);
        CHECK_MSG(c_still < 1e-3 * signal, "seed %d still: c %.3g against signal %.3g", (int)seed, c_still, signal);
        const double drifts[2] = {1.0, 3.0}; /* 1.5 and 4.5 pixels at the ends */
        for (int k = 0; k < 2; k++) {
            render(&s, slfm_tw_default_order, 1.2 * drifts[k], 0.9 * drifts[k], 0, view);
            compensated(view, LENSLETS, LENSLETS, p.window, p.kappa, ones, out, c);
            CHECK(slfm_tw_shift_cubic_all(view, LENSLETS, LENSLETS, slfm_tw_default_order, x) == 0);
            slfm_tw_adaptive_compensation(x, SIDE, SIDE, slfm_tw_default_order, &p, c_full, scratch);
            for (int i = 0; i < N; i++)
                x1c[i] = view[i] - c_full[i];
            const double e_raw = mse(view, truth, N), e_lat = mse(out, truth, N), e_full = mse(x1c, truth, N);
            /* Measured: printed below. */
            printf("seed %d drift x%.0f: mse raw %.4g, X1 - c lattice %.4g, full %.4g\n", (int)seed, drifts[k], e_raw,
                   e_lat, e_full);
            CHECK_MSG(e_lat < 1.05 * e_full && e_lat < 0.7 * e_raw,
                      "seed %d drift x%.0f: raw %.4g, lattice %.4g, full %.4g", (int)seed, drifts[k], e_raw, e_lat,
                      e_full);
        }
    }
    free(truth);
    free(view);
    free(ones);
    free(out);
    free(c);
    free(c_full);
    free(x);
    free(scratch);
    free(x1c);
}

static void test_small_and_constant(void)
{
    enum { MAXN = 9 * 9 };
    float view[MAXN], r[MAXN], out[MAXN], c[MAXN], ref[MAXN];
    slfm_rng g;
    slfm_rng_seed(&g, 9);
    for (int side = 1; side <= 3; side++) {
        const int n = 9 * side * side;
        for (int i = 0; i < n; i++) {
            view[i] = (float)(1000 * slfm_rng_uniform(&g));
            r[i] = (float)slfm_rng_uniform(&g);
        }
        compensated(view, side, side, 91, 5.0f, r, out, c);
        direct_compensation(view, side, side, 91, 5.0f, ref);
        int bad = 0;
        for (int i = 0; i < n; i++)
            bad += !isfinite(out[i]) || fabsf(c[i] - ref[i]) > 1e-3f;
        CHECK_MSG(bad == 0, "%d x %d lenslets: %d bad pixels", side, side, bad);
    }
    const float values[2] = {0.0f, 65535.0f};
    for (int k = 0; k < 2; k++) {
        float *v = malloc(sizeof(float) * N), *rr = malloc(sizeof(float) * N), *o = malloc(sizeof(float) * N);
        float *cc = malloc(sizeof(float) * N);
        for (int i = 0; i < N; i++) {
            v[i] = values[k];
            rr[i] = 0.5f;
        }
        compensated(v, LENSLETS, LENSLETS, 91, 5.0f, rr, o, cc);
        int bad = 0;
        for (int i = 0; i < N; i++)
            bad += cc[i] != 0.0f || fabsf(o[i] - values[k]) > 1e-6f * values[k];
        CHECK_MSG(bad == 0, "constant %g: %d pixels with c != 0 or out != the value", (double)values[k], bad);
        free(v);
        free(rr);
        free(o);
        free(cc);
    }
}

int main(void)
{
    test_against_direct();
    test_against_full_estimator();
    test_small_and_constant();
    return check_exit();
}
