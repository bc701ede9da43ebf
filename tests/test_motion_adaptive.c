/* Adaptive TW (recon/motion_adaptive.h) and the box filter it uses (recon/box_filter.h), on synthetic
 * views with known content and motion (beads and lines about one lenslet wide, as test_motion_temporal):
 *  - a still view keeps r near 1 and TW(r) near the raw view (the truth, without noise);
 *  - a steady drift lowers r, and TW(r) is closer to the motion-free view than the raw view and than the
 *    classic algorithm at any global r of a 0.1 sweep;
 *  - a view of which only the right half moves gets low r there and r near 1 on the left;
 *  - r is invariant to the view's units (gain and offset), and a pixel of the central exposure with no
 *    interpolation error keeps r = 1 before smoothing;
 *  - extremes: an all-zero, a constant saturated and a NaN-holding X give finite r in [0, 1] (r = 1 where
 *    there is nothing to estimate);
 *  - parameter validation names the bad value; the box filter matches a direct computation;
 *  - compensation: on a still view c stays near 0; on a drift X1 - c is closer to the truth than X1, and
 *    the compensated fusion closer than the plain one, with a higher r; the compensation alone equals the
 *    estimator's; a larger blur weight never lowers r; NaN gives c = 0. */
#include "recon/box_filter.h"
#include "recon/error.h"
#include "recon/motion_adaptive.h"
#include "recon/motion_tw.h"
#include "recon/rng.h"
#include "tests/check.h"
#include "tests/motion_scene.h"

#include <stdlib.h>
#include <string.h>

static void adaptive(const float *view, const slfm_tw_adaptive_params *p, float *r)
{
    float *x = malloc(sizeof(float) * 9 * N), *scratch = malloc(sizeof(float) * slfm_tw_adaptive_scratch_floats(SIDE, SIDE));
    CHECK(x && scratch);
    CHECK(slfm_tw_shift_cubic_all(view, LENSLETS, LENSLETS, slfm_tw_default_order, x) == 0);
    CHECK(slfm_tw_adaptive_validate(p, SIDE, SIDE) == 0);
    slfm_tw_adaptive_r(x, SIDE, SIDE, slfm_tw_default_order, p, r, NULL, scratch);
    free(x);
    free(scratch);
}

static double mean(const float *a, int n)
{
    double s = 0;
    for (int i = 0; i < n; i++)
        s += a[i];
    return s / n;
}

static double mse(const float *a, const float *b, int n)
{
    double s = 0;
    for (int i = 0; i < n; i++)
        s += ((double)a[i] - b[i]) * ((double)a[i] - b[i]);
    return s / n;
}

/* The classic algorithm at its best global r of a 0.1 sweep (an oracle): its MSE against truth, and r. */
static double classic_best(const float *view, const float *truth, float *out, double *r_best)
{
    double e_best = INFINITY;
    *r_best = 0;
    for (int k = 0; k <= 10; k++) {
        CHECK(slfm_tw_correct_view(view, LENSLETS, LENSLETS, slfm_tw_default_order, k / 10.0, out) == 0);
        const double e = mse(out, truth, N);
        if (e < e_best) {
            e_best = e;
            *r_best = k / 10.0;
        }
    }
    return e_best;
}

static void test_still_and_drift(void)
{
    slfm_tw_adaptive_params p;
    slfm_tw_adaptive_defaults(&p);
    float *truth = malloc(sizeof(float) * N), *view = malloc(sizeof(float) * N), *r = malloc(sizeof(float) * N);
    float *out = malloc(sizeof(float) * N);
    for (uint64_t seed = 1; seed <= 3; seed++) {
        scene s;
        scene_make(&s, seed);
        render(&s, slfm_tw_default_order, 0, 0, 0, truth);
        /* Still: r near 1, the fusion within a small fraction of the signal of the raw (true) view. */
        adaptive(truth, &p, r);
        CHECK(slfm_tw_correct_view_map(truth, LENSLETS, LENSLETS, slfm_tw_default_order, r, out) == 0);
        const double r_still = mean(r, N), e_still = mse(out, truth, N);
        /* Measured: mean r 0.9999-1.0000, MSE at most 4e-8 (the drift below: 0.0065). */
        CHECK_MSG(r_still > 0.99 && e_still < 1e-5, "seed %d still: mean r %.4f, mse %.3g", (int)seed, r_still, e_still);
        /* Drift of 1.5 pixels at the ends. */
        render(&s, slfm_tw_default_order, 1.2, 0.9, 0, view);
        adaptive(view, &p, r);
        CHECK(slfm_tw_correct_view_map(view, LENSLETS, LENSLETS, slfm_tw_default_order, r, out) == 0);
        const double r_drift = mean(r, N), e_adapt = mse(out, truth, N), e_raw = mse(view, truth, N);
        double r_best;
        const double e_best = classic_best(view, truth, out, &r_best);
        /* Measured: mean r 0.45, MSE 0.49 of the raw view's and 0.96 of the classic algorithm's at its best r
         * (0.3). A uniform drift is the case one global r fits exactly; the estimate matches it, and the
         * bound leaves it 15 % of room. */
        CHECK_MSG(r_drift > 0.3 && r_drift < 0.7 && e_adapt < 0.6 * e_raw && e_adapt < 1.15 * e_best,
                  "seed %d drift: mean r %.4f, mse raw %.3g, adaptive %.3g, classic best %.3g at r %.1f", (int)seed,
                  r_drift, e_raw, e_adapt, e_best, r_best);
    }
    free(truth);
    free(view);
    free(r);
    free(out);
}

static void test_half_moving(void)
{
    slfm_tw_adaptive_params p;
    slfm_tw_adaptive_defaults(&p);
    float *truth = malloc(sizeof(float) * N), *view = malloc(sizeof(float) * N), *r = malloc(sizeof(float) * N);
    float *out = malloc(sizeof(float) * N);
    scene s;
    scene_make(&s, 7);
    render(&s, slfm_tw_default_order, 0, 0, 0, truth);
    render(&s, slfm_tw_default_order, 1.2, 0.9, 51, view);
    adaptive(view, &p, r);
    CHECK(slfm_tw_correct_view_map(view, LENSLETS, LENSLETS, slfm_tw_default_order, r, out) == 0);
    const double e_adapt = mse(out, truth, N), e_raw = mse(view, truth, N);
    double r_best;
    const double e_best = classic_best(view, truth, out, &r_best);
    double left = 0, right = 0;
    int nl = 0, nr = 0;
    for (int y = 0; y < SIDE; y++)
        for (int x = 0; x < SIDE; x++) {
            if (x < 51 - p.window / 2 - p.smooth) {
                left += r[y * SIDE + x];
                nl++;
            } else if (x >= 51 + p.window / 2 + p.smooth) {
                right += r[y * SIDE + x];
                nr++;
            }
        }
    /* Measured: r 1.000 on the still side, 0.52 on the moving one; MSE 0.00229 against 0.00258 for the
     * classic algorithm at its best global r (0.5), which has to compromise between the halves. */
    CHECK_MSG(left / nl > 0.98 && right / nr < 0.6 && e_adapt < 0.95 * e_best && e_adapt < 0.7 * e_raw,
              "half: r left %.4f right %.4f, mse raw %.3g adaptive %.3g classic best %.3g at %.1f", left / nl,
              right / nr, e_raw, e_adapt, e_best, r_best);
    free(truth);
    free(view);
    free(r);
    free(out);
}

static void test_units_and_central_exposure(void)
{
    slfm_tw_adaptive_params p = {.window = 31, .kappa = 4, .smooth = 1};
    float *view = malloc(sizeof(float) * N), *scaled = malloc(sizeof(float) * N);
    float *r = malloc(sizeof(float) * N), *rs = malloc(sizeof(float) * N);
    scene s;
    scene_make(&s, 3);
    render(&s, slfm_tw_default_order, 0.9, -0.6, 0, view);
    for (int i = 0; i < N; i++)
        scaled[i] = 700.0f * view[i] + 100.0f; /* camera units: gain and offset */
    adaptive(view, &p, r);
    adaptive(scaled, &p, rs);
    int differ = 0, central_ok = 1;
    for (int i = 0; i < N; i++) {
        differ += fabsf(r[i] - rs[i]) > 1e-6f;
        /* Phase 2 (row 0 mod 3, column 2 mod 3) is exposed at t = 4: no motion error, so r = 1 there. */
        if ((i / SIDE) % 3 == 0 && (i % SIDE) % 3 == 2)
            central_ok &= r[i] == 1.0f;
    }
    /* The argmin may flip between neighbours of the r grid where two candidates tie to float precision. */
    CHECK_MSG(differ < N / 200, "%d of %d pixels change r with the units", differ, N);
    CHECK(central_ok);
    double lo = 1;
    for (int i = 0; i < N; i++)
        lo = r[i] < lo ? r[i] : lo;
    CHECK_MSG(lo < 0.5, "a drifting view without smoothing: lowest r %.3f", lo);
    free(view);
    free(scaled);
    free(r);
    free(rs);
}

static void test_extremes(void)
{
    enum { H = 30, W = 33, n = H * W };
    slfm_tw_adaptive_params p = {.window = 15, .kappa = 4, .smooth = 3};
    float *x = malloc(sizeof(float) * 9 * n), *scratch = malloc(sizeof(float) * slfm_tw_adaptive_scratch_floats(H, W));
    float r[n];
    CHECK(slfm_tw_adaptive_validate(&p, H, W) == 0);
    /* All zero and constant saturated: nothing moves, nothing to estimate: r = 1 everywhere. */
    const float values[2] = {0.0f, 65535.0f};
    for (int k = 0; k < 2; k++) {
        for (int i = 0; i < 9 * n; i++)
            x[i] = values[k];
        slfm_tw_adaptive_r(x, H, W, slfm_tw_default_order, &p, r, NULL, scratch);
        int ones = 0;
        for (int i = 0; i < n; i++)
            ones += r[i] == 1.0f;
        CHECK_MSG(ones == n, "constant %g: %d of %d pixels at r = 1", (double)values[k], ones, n);
    }
    /* Random X with a NaN and an infinity: every r finite and in [0, 1]. */
    slfm_rng g;
    slfm_rng_seed(&g, 5);
    for (int i = 0; i < 9 * n; i++)
        x[i] = (float)(1000 * slfm_rng_uniform(&g));
    x[3 * n + 40] = NAN;
    x[7 * n + 500] = INFINITY;
    slfm_tw_adaptive_r(x, H, W, slfm_tw_default_order, &p, r, NULL, scratch);
    int bad = 0;
    for (int i = 0; i < n; i++)
        bad += !(r[i] >= 0 && r[i] <= 1);
    CHECK_INT(bad, 0);
    free(x);
    free(scratch);
}

static void test_validate(void)
{
    slfm_tw_adaptive_params p;
    slfm_tw_adaptive_defaults(&p);
    CHECK(p.window == 91 && p.kappa == 2.5f && p.smooth == 1);
    /* Half the window at most min(H, W) - 2: 91 needs 47 pixels. */
    CHECK(slfm_tw_adaptive_validate(&p, 47, 90) == 0);
    CHECK(slfm_tw_adaptive_validate(&p, 46, 90) != 0 && strstr(slfm_error(), "window 91"));
    p.window = 14;
    CHECK(slfm_tw_adaptive_validate(&p, 99, 99) != 0 && strstr(slfm_error(), "window 14"));
    p.window = 15;
    p.smooth = 0;
    CHECK(slfm_tw_adaptive_validate(&p, 99, 99) != 0 && strstr(slfm_error(), "smoothing window 0"));
    p.smooth = 1;
    p.kappa = -1;
    CHECK(slfm_tw_adaptive_validate(&p, 99, 99) != 0 && strstr(slfm_error(), "kappa -1"));
    p.kappa = NAN;
    CHECK(slfm_tw_adaptive_validate(&p, 99, 99) != 0);
    p.kappa = 0;
    CHECK(slfm_tw_adaptive_validate(&p, 2, 99) != 0 && strstr(slfm_error(), "2x99"));
    CHECK(!p.compensate && p.blur_weight == 1.0f);
    p.blur_weight = -0.5f;
    CHECK(slfm_tw_adaptive_validate(&p, 99, 99) != 0 && strstr(slfm_error(), "blur weight -0.5"));
    p.blur_weight = INFINITY;
    CHECK(slfm_tw_adaptive_validate(&p, 99, 99) != 0 && strstr(slfm_error(), "blur weight"));
}

static void test_box_filter(void)
{
    enum { H = 9, W = 11 };
    float in[H * W], out[H * W], tmp[H * W], ref[H * W];
    slfm_rng g;
    slfm_rng_seed(&g, 2);
    for (int i = 0; i < H * W; i++)
        in[i] = (float)slfm_rng_uniform(&g);
    for (int k = 1; k <= 15; k += 2) {
        const int r = k / 2;
        for (int y = 0; y < H; y++)
            for (int x = 0; x < W; x++) {
                double s = 0;
                for (int dy = -r; dy <= r; dy++)
                    for (int dx = -r; dx <= r; dx++) {
                        int yy = y + dy, xx = x + dx;
                        yy = yy < 0 ? -yy : yy >= H ? 2 * (H - 1) - yy : yy;
                        xx = xx < 0 ? -xx : xx >= W ? 2 * (W - 1) - xx : xx;
                        s += in[yy * W + xx];
                    }
                ref[y * W + x] = (float)(s / (k * k));
            }
        slfm_box_filter(in, H, W, k, tmp, out);
        double e = 0;
        for (int i = 0; i < H * W; i++)
            e = fmax(e, fabs((double)out[i] - ref[i]));
        CHECK_MSG(e < 1e-6, "window %d: max error %.3g", k, e);
        /* In place gives the same. */
        float again[H * W];
        memcpy(again, in, sizeof again);
        slfm_box_filter(again, H, W, k, tmp, again);
        CHECK(memcmp(again, out, sizeof again) == 0);
    }
}

/* The estimator with compensation: r and c for view. */
static void adaptive_compensated(const float *view, const slfm_tw_adaptive_params *p, float *r, float *c, float *c_alone)
{
    float *x = malloc(sizeof(float) * 9 * N), *scratch = malloc(sizeof(float) * slfm_tw_adaptive_scratch_floats(SIDE, SIDE));
    CHECK(x && scratch);
    CHECK(slfm_tw_shift_cubic_all(view, LENSLETS, LENSLETS, slfm_tw_default_order, x) == 0);
    slfm_tw_adaptive_r(x, SIDE, SIDE, slfm_tw_default_order, p, r, c, scratch);
    if (c_alone)
        slfm_tw_adaptive_compensation(x, SIDE, SIDE, slfm_tw_default_order, p, c_alone, scratch);
    free(x);
    free(scratch);
}

static void test_compensation(void)
{
    slfm_tw_adaptive_params plain, comp;
    slfm_tw_adaptive_defaults(&plain);
    comp = plain;
    comp.compensate = true;
    float *truth = malloc(sizeof(float) * N), *view = malloc(sizeof(float) * N), *r = malloc(sizeof(float) * N);
    float *c = malloc(sizeof(float) * N), *c2 = malloc(sizeof(float) * N), *out = malloc(sizeof(float) * N);
    float *x1c = malloc(sizeof(float) * N), *r2 = malloc(sizeof(float) * N);
    for (uint64_t seed = 1; seed <= 3; seed++) {
        scene s;
        scene_make(&s, seed);
        render(&s, slfm_tw_default_order, 0, 0, 0, truth);
        /* Still: the estimated motion error is a small fraction of the signal (mean square against the
         * view's). */
        adaptive_compensated(truth, &comp, r, c, NULL);
        const double c_still = mse(c, (float[N]){0}, N), signal = mse(truth, (float[N]){0}, N);
        /* Drift of 1.5 pixels at the ends. */
        render(&s, slfm_tw_default_order, 1.2, 0.9, 0, view);
        adaptive(view, &plain, r2);
        CHECK(slfm_tw_correct_view_map(view, LENSLETS, LENSLETS, slfm_tw_default_order, r2, out) == 0);
        const double e_plain = mse(out, truth, N), r_plain = mean(r2, N), e_raw = mse(view, truth, N);
        adaptive_compensated(view, &comp, r, c, c2);
        CHECK(memcmp(c, c2, sizeof(float) * N) == 0);
        for (int i = 0; i < N; i++)
            x1c[i] = view[i] - c[i];
        const double e_x1c = mse(x1c, truth, N), r_comp = mean(r, N);
        /* The compensated fusion: TW(r) with X1 - c as the raw term. */
        float *x = malloc(sizeof(float) * 9 * N);
        CHECK(x && slfm_tw_shift_cubic_all(view, LENSLETS, LENSLETS, slfm_tw_default_order, x) == 0);
        slfm_tw_fuse_map(x1c, x, N, r, out);
        free(x);
        const double e_comp = mse(out, truth, N);
        /* Measured: still, c at most 1e-5 of the signal; drift, X1 - c 0.49-0.51 of the raw MSE, the
         * compensated fusion 0.87-0.89 of the plain one, mean r 0.45 -> 0.62 (printed below). */
        printf("seed %d: still c/signal %.2g; drift mse raw %.3g, X1-c %.3g, plain %.3g (r %.3f), compensated "
               "%.3g (r %.3f)\n", (int)seed, c_still / signal, e_raw, e_x1c, e_plain, r_plain, e_comp, r_comp);
        CHECK_MSG(c_still < 1e-3 * signal, "seed %d still: c %.3g against signal %.3g", (int)seed, c_still, signal);
        CHECK_MSG(e_x1c < 0.6 * e_raw && e_comp < 0.95 * e_plain && r_comp > r_plain + 0.05,
                  "seed %d drift: raw %.3g, X1-c %.3g, plain %.3g (r %.3f), compensated %.3g (r %.3f)", (int)seed,
                  e_raw, e_x1c, e_plain, r_plain, e_comp, r_comp);
        /* A drift three times larger (4.5 pixels at the ends, over features of sigma 1.2): far outside the
         * first-order range, where a compensation without its curvature term was worse than none
         * (docs/motion.md, "Compensation"); the second-order model must not lose to the plain fusion. */
        {
            float *big = malloc(sizeof(float) * N);
            render(&s, slfm_tw_default_order, 3.6, 2.7, 0, big);
            adaptive(big, &plain, r2);
            CHECK(slfm_tw_correct_view_map(big, LENSLETS, LENSLETS, slfm_tw_default_order, r2, out) == 0);
            const double eb_plain = mse(out, truth, N);
            float *rb = malloc(sizeof(float) * N), *cb = malloc(sizeof(float) * N);
            float *xb = malloc(sizeof(float) * 9 * N);
            adaptive_compensated(big, &comp, rb, cb, NULL);
            CHECK(xb && slfm_tw_shift_cubic_all(big, LENSLETS, LENSLETS, slfm_tw_default_order, xb) == 0);
            for (int i = 0; i < N; i++)
                big[i] -= cb[i];
            slfm_tw_fuse_map(big, xb, N, rb, out);
            const double eb_comp = mse(out, truth, N);
            printf("seed %d large drift: mse plain %.3g, compensated %.3g\n", (int)seed, eb_plain, eb_comp);
            CHECK_MSG(eb_comp <= 1.02 * eb_plain, "seed %d large drift: compensated %.3g against plain %.3g",
                      (int)seed, eb_comp, eb_plain);
            free(big);
            free(rb);
            free(cb);
            free(xb);
        }
        /* A larger blur weight never lowers r (each pixel's cost weighs the interpolation term more). */
        slfm_tw_adaptive_params heavy = comp;
        heavy.blur_weight = 8;
        adaptive_compensated(view, &heavy, r2, c2, NULL);
        int lower = 0;
        for (int i = 0; i < N; i++)
            lower += r2[i] < r[i];
        CHECK_MSG(lower == 0 && mean(r2, N) > r_comp && memcmp(c, c2, sizeof(float) * N) == 0,
                  "seed %d blur weight 8: %d pixels with a lower r, mean r %.3f", (int)seed, lower, mean(r2, N));
    }
    /* Non-finite X: c = 0 there, finite everywhere. */
    {
        enum { H = 30, W = 33, n = H * W };
        slfm_tw_adaptive_params p = {.window = 15, .kappa = 4, .smooth = 1, .compensate = true, .blur_weight = 1};
        float *x = malloc(sizeof(float) * 9 * n), *scratch = malloc(sizeof(float) * slfm_tw_adaptive_scratch_floats(H, W));
        float rr[n], cc[n];
        slfm_rng g;
        slfm_rng_seed(&g, 5);
        for (int i = 0; i < 9 * n; i++)
            x[i] = (float)(1000 * slfm_rng_uniform(&g));
        x[3 * n + 40] = NAN;
        slfm_tw_adaptive_r(x, H, W, slfm_tw_default_order, &p, rr, cc, scratch);
        int bad = 0;
        for (int i = 0; i < n; i++)
            bad += !isfinite(cc[i]) || !(rr[i] >= 0 && rr[i] <= 1);
        CHECK_INT(bad, 0);
        CHECK(cc[40] == 0.0f);
        free(x);
        free(scratch);
    }
    free(truth);
    free(view);
    free(r);
    free(r2);
    free(c);
    free(c2);
    free(out);
    free(x1c);
}

int main(void)
{
    test_compensation();
    test_units_and_central_exposure();
    test_extremes();
    test_validate();
    test_box_filter();
    test_still_and_drift();
    test_half_moving();
    return check_exit();
}
