/* The temporal motion test of the TW-Net target (recon/motion_temporal.h), on synthetic views with known
 * content and motion:
 *  - a still view of sharp features (beads and thin lines about one lenslet wide) gets next to no outliers
 *    (under 1 %), though the spatial rule marks over a third of its pixels;
 *  - the same features drifting between exposures (a steady drift of 1.5 pixels at the first and last
 *    exposure), or with one exposure displaced, are marked, and a view where only one half moves is
 *    marked on that half and next to nowhere on the other;
 *  - noise alone (a still, flat, noisy view) is not motion;
 *  - the window and the box filter: window 1 is the per-pixel ratio; a constant ratio survives any window;
 *  - the order check accepts the rig's order and refuses one whose far and near times are unbalanced. */
#include "recon/motion_temporal.h"
#include "recon/motion_tw.h"
#include "recon/rng.h"
#include "tests/check.h"
#include "tests/motion_scene.h"

#include <stdlib.h>
#include <string.h>

#define WINDOW 31
#define KAPPA 0.3f

static size_t temporal_count(const float *view, int window, float kappa, unsigned char *mask)
{
    float *x = malloc(sizeof(float) * 9 * N), *scratch = malloc(sizeof(float) * 3 * N);
    CHECK(x && scratch);
    CHECK(slfm_tw_shift_cubic_all(view, LENSLETS, LENSLETS, slfm_tw_default_order, x) == 0);
    const size_t n = slfm_tw_temporal_outlier_mask(x, SIDE, SIDE, window, kappa, mask, scratch);
    free(x);
    free(scratch);
    return n;
}

static void test_still_sharp_not_marked(void)
{
    float *view = malloc(sizeof(float) * N);
    unsigned char *mask = malloc(N);
    for (uint64_t seed = 1; seed <= 3; seed++) {
        scene s;
        scene_make(&s, seed);
        render(&s, slfm_tw_default_order, 0, 0, 0, view);
        const size_t spatial = slfm_tw_outlier_mask(view, SIDE, SIDE, 0.05f, mask);
        const size_t temporal = temporal_count(view, WINDOW, KAPPA, mask);
        CHECK_MSG(spatial > N / 3, "seed %d: the spatial rule marks %zu of %d still pixels", (int)seed, spatial, N);
        /* Measured: 0.4 % over the three seeds (a bead whose interpolation error happens to grow with time). */
        CHECK_MSG(temporal < N / 100, "seed %d: the temporal test marks %zu still pixels", (int)seed, temporal);
    }
    free(view);
    free(mask);
}

static void test_drift_marked(void)
{
    float *view = malloc(sizeof(float) * N);
    unsigned char *mask = malloc(N);
    scene s;
    scene_make(&s, 7);
    /* Everything drifts 1.5 pixels (at t = 0 and 8) along a diagonal direction. */
    render(&s, slfm_tw_default_order, 1.2, 0.9, 0, view);
    const size_t all = temporal_count(view, WINDOW, KAPPA, mask);
    CHECK_MSG(all > N * 3 / 4, "a drifting view: %zu of %d pixels marked", all, N);
    /* One exposure out of place: the first (t = 0) 1.5 pixels away, the others still. */
    const double first_only[9] = {1, 0, 0, 0, 0, 0, 0, 0, 0};
    render_times(&s, slfm_tw_default_order, first_only, 1.2, 0.9, 0, view);
    const size_t one = temporal_count(view, WINDOW, KAPPA, mask);
    CHECK_MSG(one > N / 2, "one displaced exposure: %zu of %d pixels marked", one, N);
    /* Only the right half (x >= 51) moves: the marks are there, and not on the left beyond the window. */
    render(&s, slfm_tw_default_order, 1.2, 0.9, 51, view);
    temporal_count(view, WINDOW, KAPPA, mask);
    size_t left = 0, right = 0;
    for (int y = 0; y < SIDE; y++)
        for (int x = 0; x < SIDE; x++) {
            left += x < 51 - WINDOW / 2 - 1 && mask[y * SIDE + x];
            right += x >= 51 + WINDOW / 2 + 1 && mask[y * SIDE + x];
        }
    /* As few as on a wholly still view (under 1 %). */
    CHECK_MSG(left < (size_t)(SIDE * (51 - WINDOW / 2 - 1)) / 100, "%zu marks on the still half", left);
    CHECK_MSG(right > (size_t)(SIDE * (SIDE - 51 - WINDOW / 2 - 1)) * 3 / 4, "%zu marks on the moving half", right);
    free(view);
    free(mask);
}

static void test_noise_not_motion(void)
{
    float *view = malloc(sizeof(float) * N);
    unsigned char *mask = malloc(N);
    slfm_rng r;
    slfm_rng_seed(&r, 11);
    for (int i = 0; i < N; i++)
        view[i] = (float)(1.0 + 0.05 * slfm_rng_normal(&r));
    CHECK_INT(temporal_count(view, WINDOW, KAPPA, mask), 0);
    free(view);
    free(mask);
}

static void test_window(void)
{
    /* X_t with a constant far / near ratio: D_t = 1 for the far times, 0.9 for the near ones, so
     * E_far / E_near = 1 / 0.81 = 1.235 at every pixel, whatever the window. */
    enum { H = 20, W = 23 };
    float *x = calloc(9 * H * W, sizeof(float)), *scratch = malloc(sizeof(float) * 3 * H * W);
    unsigned char mask[H * W];
    for (int t = 0; t < 9; t++) {
        const int d = abs(t - 4);
        for (int p = 0; p < H * W; p++)
            x[t * H * W + p] = 2.0f + (d == 0 ? 0.0f : d % 2 == 0 ? 1.0f : 0.9f);
    }
    for (int window = 1; window <= 15; window += 2) {
        CHECK_INT(slfm_tw_temporal_outlier_mask(x, H, W, window, 0.2f, mask, scratch), H * W);
        CHECK_INT(slfm_tw_temporal_outlier_mask(x, H, W, window, 0.25f, mask, scratch), 0);
    }
    /* One pixel with motion (far differences 3 instead of 1): window 1 marks only it, at kappa 0.25; a
     * window of 5 spreads its energy over 25 pixels: E_far = (24 + 9) / 25 * 4 = 5.28 against 3.24. */
    for (int t = 0; t < 9; t++)
        if (abs(t - 4) % 2 == 0 && t != 4)
            x[t * H * W + 10 * W + 11] = 5.0f;
    CHECK_INT(slfm_tw_temporal_outlier_mask(x, H, W, 1, 0.25f, mask, scratch), 1);
    CHECK(mask[10 * W + 11]);
    CHECK_INT(slfm_tw_temporal_outlier_mask(x, H, W, 5, 0.25f, mask, scratch), 25);
    CHECK(mask[8 * W + 9] && mask[12 * W + 13] && !mask[7 * W + 11] && !mask[10 * W + 14]);
    free(x);
    free(scratch);
}

static void test_order_check(void)
{
    CHECK(slfm_tw_temporal_order_check(slfm_tw_default_order) == 0);
    /* Raster order 0..8: the centre phase 4 at t = 4; far times 0, 2, 6, 8 are the corners (all diagonal),
     * near times 1, 3, 5, 7 the edges (all axial). */
    const int raster[9] = {0, 1, 2, 3, 4, 5, 6, 7, 8};
    CHECK(slfm_tw_temporal_order_check(raster) != 0);
    const int bad[9] = {0, 1, 2, 3, 4, 5, 6, 7, 7};
    CHECK(slfm_tw_temporal_order_check(bad) != 0);
}

int main(void)
{
    test_still_sharp_not_marked();
    test_drift_marked();
    test_noise_not_motion();
    test_window();
    test_order_check();
    return check_exit();
}
