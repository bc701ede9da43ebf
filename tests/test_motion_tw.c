/* The time-weighted motion correction (recon/motion_tw.h) against independent references:
 *  - phase split positions on a coordinate-coded view;
 *  - ShiftCubic places each phase's samples at (3p + i, 3q + j): exact at its own pixels, close to the
 *    smooth pattern everywhere else, and far from it if the placement were off by one pixel;
 *  - the acquisition order: a pattern drifting between exposures is recovered at each exposure's
 *    position by X_t (default and a permuted order);
 *  - the fusion formula against a direct double-precision computation (global r and per-pixel r), its
 *    r-derivative against finite differences, and the limits r = 0 and r = 1;
 *  - the outlier-substituted target on a hand-made image;
 *  - whole-view correction (also in place) = ShiftCubic + fusion; zero and saturated views stay finite. */
#include "recon/motion_tw.h"
#include "recon/rng.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>

static const double PI = 3.14159265358979323846;

/* A smooth pattern (periods 40-60 full-resolution pixels). */
static double pattern(double y, double x)
{
    return 1.0 + 0.5 * sin(2 * PI * y / 47.0 + 0.3) * cos(2 * PI * x / 53.0 - 0.2) + 0.3 * sin(2 * PI * (x + y) / 61.0);
}

/* Max |a - pattern shifted by (dy, dx)| over the interior (6 pixels from every edge). */
static double interior_error(const float *a, int H, int W, double dy, double dx)
{
    double e = 0;
    for (int y = 6; y < H - 6; y++)
        for (int x = 6; x < W - 6; x++) {
            double d = fabs(a[(size_t)y * W + x] - pattern(y - dy, x - dx));
            if (d > e)
                e = d;
        }
    return e;
}

static void test_order_validation(void)
{
    CHECK(slfm_tw_order_validate(slfm_tw_default_order) == 0);
    CHECK_INT(slfm_tw_default_order[8], 4); /* ends on the centre phase */
    int dup[9] = {6, 7, 8, 5, 2, 1, 0, 3, 3};
    CHECK(slfm_tw_order_validate(dup) != 0);
    int out[9] = {6, 7, 8, 5, 2, 1, 0, 3, 9};
    CHECK(slfm_tw_order_validate(out) != 0);
}

static void test_split_positions(void)
{
    const int h = 4, w = 5, H = 12, W = 15;
    float view[12 * 15], phases[9 * 20], back[12 * 15];
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++)
            view[y * W + x] = (float)(1000 * y + x);
    slfm_tw_split_phases(view, h, w, phases);
    int bad = 0;
    for (int k = 0; k < 9; k++)
        for (int p = 0; p < h; p++)
            for (int q = 0; q < w; q++)
                if (phases[(k * h + p) * w + q] != (float)(1000 * (3 * p + k / 3) + 3 * q + k % 3))
                    bad++;
    CHECK_INT(bad, 0);
    slfm_tw_interleave_phases(phases, h, w, back);
    CHECK(memcmp(view, back, sizeof view) == 0);
}

static void test_cubic_coefficients(void)
{
    float c[4];
    slfm_tw_cubic_coeffs(0, c);
    CHECK(c[0] == 0 && c[1] == 1 && c[2] == 0 && c[3] == 0);
    for (int i = 1; i < 3; i++) {
        const double t = i / 3.0, a = -0.75;
        slfm_tw_cubic_coeffs(t, c);
        /* Keys' kernel evaluated directly at distances 1 + t, t, 1 - t, 2 - t. */
        const double d[4] = {1 + t, t, 1 - t, 2 - t};
        for (int b = 0; b < 4; b++) {
            double x = d[b], k = x <= 1 ? (a + 2) * x * x * x - (a + 3) * x * x + 1
                                        : a * x * x * x - 5 * a * x * x + 8 * a * x - 4 * a;
            CHECK_CLOSE(c[b], k, 1e-7);
        }
        CHECK_CLOSE(c[0] + c[1] + c[2] + c[3], 1.0, 1e-6);
    }
}

static void test_shift_cubic_positions(void)
{
    const int h = 30, w = 34, H = 3 * h, W = 3 * w;
    float *view = malloc(sizeof(float) * H * W), *phases = malloc(sizeof(float) * 9 * h * w);
    float *x = malloc(sizeof(float) * H * W);
    for (int y = 0; y < H; y++)
        for (int X = 0; X < W; X++)
            view[y * W + X] = (float)pattern(y, X);
    slfm_tw_split_phases(view, h, w, phases);
    for (int k = 0; k < 9; k++) {
        const int i = k / 3, j = k % 3;
        CHECK(slfm_tw_shift_cubic(phases + (size_t)k * h * w, h, w, k, x) == 0);
        /* Exact at the phase's own pixels. */
        int bad = 0;
        for (int p = 0; p < h; p++)
            for (int q = 0; q < w; q++)
                if (x[(size_t)(3 * p + i) * W + 3 * q + j] != phases[((size_t)k * h + p) * w + q])
                    bad++;
        CHECK_MSG(bad == 0, "phase %d: %d own pixels changed", k, bad);
        /* Close to the pattern in between (Keys' a = -0.75 kernel: about 0.017 here), and closer than to
         * the pattern shifted by a quarter pixel either way; a one-pixel misplacement is far off. */
        double e = interior_error(x, H, W, 0, 0);
        CHECK_MSG(e < 0.025, "phase %d: interpolation error %.3g", k, e);
        for (int sgn = -1; sgn <= 1; sgn += 2) {
            CHECK_MSG(interior_error(x, H, W, 0.25 * sgn, 0) > e && interior_error(x, H, W, 0, 0.25 * sgn) > e,
                      "phase %d: a grid shifted by %+.2f pixel fits better", k, 0.25 * sgn);
            CHECK_MSG(interior_error(x, H, W, sgn, 0) > 0.08 && interior_error(x, H, W, 0, sgn) > 0.08,
                      "phase %d: a grid misplaced by one pixel fits as well", k);
        }
    }
    free(view);
    free(phases);
    free(x);
}

/* A pattern that drifts by (dy_t, dx_t) = (0.7 (t - 4), -0.45 (t - 4)) between exposures: each phase is
 * sampled from the pattern at its exposure time. X_t must follow the pattern at time t. */
static void check_drift(const int *order)
{
    const int h = 30, w = 30, H = 90, W = 90;
    float *view = malloc(sizeof(float) * H * W), *x = malloc(sizeof(float) * 9 * H * W);
    for (int t = 0; t < 9; t++) {
        const int k = order[t], i = k / 3, j = k % 3;
        for (int p = 0; p < h; p++)
            for (int q = 0; q < w; q++) {
                const int y = 3 * p + i, X = 3 * q + j;
                view[y * W + X] = (float)pattern(y - 0.7 * (t - 4), X + 0.45 * (t - 4));
            }
    }
    CHECK(slfm_tw_shift_cubic_all(view, h, w, order, x) == 0);
    for (int t = 0; t < 9; t++) {
        const float *xt = x + (size_t)t * H * W;
        double e = interior_error(xt, H, W, 0.7 * (t - 4), -0.45 * (t - 4));
        CHECK_MSG(e < 0.025, "order[%d] = %d: X_t misses the pattern at time t by %.3g", t, order[t], e);
        if (t != 4) {
            /* ... and is not the pattern of another time. */
            double other = interior_error(xt, H, W, 0.7 * (8 - t - 4), -0.45 * (8 - t - 4));
            CHECK(other > 0.08);
        }
    }
    free(view);
    free(x);
}

static void test_acquisition_order(void)
{
    check_drift(slfm_tw_default_order);
    const int permuted[9] = {0, 1, 2, 3, 4, 5, 6, 7, 8};
    check_drift(permuted);
    /* Invalid orders are refused. */
    int bad[9] = {0, 0, 2, 3, 4, 5, 6, 7, 8};
    float v[9] = {0}, x[81];
    CHECK(slfm_tw_shift_cubic_all(v, 1, 1, bad, x) != 0);
}

static double direct_tw(double r, double x1, const double *xt)
{
    double num = 0, den = 0;
    for (int t = 0; t < 9; t++) {
        double wt = pow(r, abs(t - 4));
        if (abs(t - 4) == 0)
            wt = 1;
        num += wt * xt[t];
        den += wt;
    }
    return r * x1 + (1 - r) * num / den;
}

static void test_fusion_formula(void)
{
    slfm_rng g;
    slfm_rng_seed(&g, 99);
    const size_t n = 1000;
    float *x1 = malloc(sizeof(float) * n), *x = malloc(sizeof(float) * 9 * n), *out = malloc(sizeof(float) * n);
    float *rmap = malloc(sizeof(float) * n), *dr = malloc(sizeof(float) * n), *ones = malloc(sizeof(float) * n);
    for (size_t i = 0; i < n; i++) {
        x1[i] = (float)slfm_rng_range(&g, 0, 100);
        rmap[i] = (float)slfm_rng_uniform(&g);
        ones[i] = 1;
        for (int t = 0; t < 9; t++)
            x[t * n + i] = (float)slfm_rng_range(&g, 0, 100);
    }
    const double rs[5] = {0, 0.25, 0.5, 0.9, 1};
    for (int k = 0; k < 5; k++) {
        slfm_tw_fuse(x1, x, n, rs[k], out);
        double e = 0;
        for (size_t i = 0; i < n; i++) {
            double xt[9];
            for (int t = 0; t < 9; t++)
                xt[t] = x[t * n + i];
            double d = fabs(out[i] - direct_tw(rs[k], x1[i], xt));
            if (d > e)
                e = d;
        }
        CHECK_MSG(e < 1e-4, "global r = %g: error %.3g", rs[k], e);
    }
    /* The limits: r = 1 keeps the raw view, r = 0 the central frame. */
    slfm_tw_fuse(x1, x, n, 1.0, out);
    CHECK(memcmp(out, x1, sizeof(float) * n) == 0);
    slfm_tw_fuse(x1, x, n, 0.0, out);
    CHECK(memcmp(out, x + 4 * n, sizeof(float) * n) == 0);
    /* The weights sum to 1 and peak at the centre time. */
    double w[9], sum = 0;
    slfm_tw_weights(0.6, w);
    for (int t = 0; t < 9; t++)
        sum += w[t];
    CHECK_CLOSE(sum, 1.0, 1e-12);
    CHECK(w[4] > w[3] && w[3] > w[2] && w[2] > w[1] && w[1] > w[0] && w[3] == w[5]);

    /* Per-pixel r and the derivative (central differences of the direct formula in double). */
    slfm_tw_fuse_map(x1, x, n, rmap, out);
    slfm_tw_fuse_map_backward(x1, x, n, rmap, ones, dr);
    double e = 0, ed = 0;
    for (size_t i = 0; i < n; i++) {
        double xt[9];
        for (int t = 0; t < 9; t++)
            xt[t] = x[t * n + i];
        const double r = rmap[i];
        e = fmax(e, fabs(out[i] - direct_tw(r, x1[i], xt)));
        if (r > 1e-3 && r < 1 - 1e-3) {
            const double hh = 1e-5;
            const double fd = (direct_tw(r + hh, x1[i], xt) - direct_tw(r - hh, x1[i], xt)) / (2 * hh);
            ed = fmax(ed, fabs(dr[i] - fd) / fmax(1, fabs(fd)));
        }
    }
    CHECK_MSG(e < 1e-4, "per-pixel r: error %.3g", e);
    CHECK_MSG(ed < 1e-3, "dTW/dr: error %.3g", ed);
    free(x1);
    free(x);
    free(out);
    free(rmap);
    free(dr);
    free(ones);
}

static void test_outlier_target(void)
{
    /* 5 x 5 flat image of 10 with a spike of 20 at (2, 2) and a dip of 5 at (0, 0). */
    float img[25], centre[25], target[25];
    unsigned char mask[25];
    for (int i = 0; i < 25; i++) {
        img[i] = 10;
        centre[i] = 100 + (float)i;
    }
    img[12] = 20;
    img[0] = 5;
    size_t n = slfm_tw_outlier_target(NULL, img, centre, 5, 5, 0.2f, mask, target);
    /* (2,2): mean of neighbours 10, |20 - 10| > 2: replaced. (0,0) reflects to (1,1), (0,1), (1,0)...:
     * neighbours all 10, |5 - 10| > 2: replaced. The neighbours of the spike see a mean of 11.25
     * (one 20 among 8), |10 - 11.25| = 1.25 < 2.25: kept. (1,1) has the dip and the spike as
     * neighbours: mean 11.875 -> |10 - 11.875| = 1.875 < 2.375: kept. */
    CHECK_INT(n, 2);
    CHECK(target[12] == centre[12] && target[0] == centre[0]);
    for (int i = 0; i < 25; i++)
        if (i != 12 && i != 0)
            CHECK(target[i] == img[i] && !mask[i]);
    CHECK(mask[0] && mask[12]);
    /* The test can run on another image (the same view with a camera offset of 100: now the spike is
     * 20 + 100 against 110, within 20 %, and the dip too): nothing is replaced. */
    float offset_img[25];
    for (int i = 0; i < 25; i++)
        offset_img[i] = img[i] + 100;
    CHECK_INT(slfm_tw_outlier_target(offset_img, img, centre, 5, 5, 0.2f, mask, target), 0);
    CHECK(memcmp(target, img, sizeof img) == 0);
}

static void test_correct_view(void)
{
    const int h = 12, w = 17, H = 36, W = 51;
    const size_t n = (size_t)H * W;
    slfm_rng g;
    slfm_rng_seed(&g, 5);
    float *view = malloc(sizeof(float) * n), *x = malloc(sizeof(float) * 9 * n), *ref = malloc(sizeof(float) * n);
    float *out = malloc(sizeof(float) * n), *rmap = malloc(sizeof(float) * n);
    for (size_t i = 0; i < n; i++) {
        view[i] = (float)slfm_rng_range(&g, 0, 1000);
        rmap[i] = (float)slfm_rng_uniform(&g);
    }
    CHECK(slfm_tw_shift_cubic_all(view, h, w, slfm_tw_default_order, x) == 0);
    slfm_tw_fuse(view, x, n, 0.4, ref);
    CHECK(slfm_tw_correct_view(view, h, w, slfm_tw_default_order, 0.4, out) == 0);
    double e = 0;
    for (size_t i = 0; i < n; i++)
        e = fmax(e, fabs(out[i] - ref[i]) / 1000);
    CHECK_MSG(e < 1e-6, "correct_view vs shift+fuse: %.3g", e);
    slfm_tw_fuse_map(view, x, n, rmap, ref);
    memcpy(out, view, sizeof(float) * n);
    CHECK(slfm_tw_correct_view_map(out, h, w, slfm_tw_default_order, rmap, out) == 0);  /* in place */
    e = 0;
    for (size_t i = 0; i < n; i++)
        e = fmax(e, fabs(out[i] - ref[i]) / 1000);
    CHECK_MSG(e < 1e-6, "correct_view_map in place: %.3g", e);
    CHECK(slfm_tw_correct_view(view, h, w, slfm_tw_default_order, 1.5, out) != 0);

    /* Extremes: all zero stays zero; saturated stays saturated (the cubic weights sum to one). */
    memset(view, 0, sizeof(float) * n);
    CHECK(slfm_tw_correct_view(view, h, w, slfm_tw_default_order, 0.3, out) == 0);
    int bad = 0;
    for (size_t i = 0; i < n; i++)
        bad += out[i] != 0;
    CHECK_INT(bad, 0);
    for (size_t i = 0; i < n; i++)
        view[i] = 65535;
    CHECK(slfm_tw_correct_view(view, h, w, slfm_tw_default_order, 0.3, out) == 0);
    for (size_t i = 0; i < n; i++)
        bad += !isfinite(out[i]) || fabsf(out[i] - 65535) > 0.1f;
    CHECK_INT(bad, 0);
    free(view);
    free(x);
    free(ref);
    free(out);
    free(rmap);
}

int main(void)
{
    test_order_validation();
    test_split_positions();
    test_cubic_coefficients();
    test_shift_cubic_positions();
    test_acquisition_order();
    test_fusion_formula();
    test_outlier_target();
    test_correct_view();
    return check_exit();
}
