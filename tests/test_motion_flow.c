/* Flow compensation (recon/motion_flow.h) on the synthetic views of tests/motion_scene.h (beads and lines about
 * one lenslet wide, with a little noise):
 *  - a steady drift (1.5 and 4.5 pixels at the ends, in a diagonal direction): the fitted velocity is the
 *    drift's to within 15 % (25 % at the large drift) in the interior, and the view is closer to the scene at
 *    the central exposure than the raw view (by 4x) and than X1 - c of the Wiener compensation
 *    (slfm_tw_adaptive_compensation; measured 0.80 and 0.87 of its MSE); the first-order solution alone is
 *    closer than the raw view;
 *  - a still view: no velocity survives the gate and the view comes back bit for bit;
 *  - a drift in one half only (x >= 50): the velocity follows it and stays near 0 in the other half;
 *  - constant, zero and saturated views come back unchanged; white noise, a hot pixel on a flat field and a
 *    view of one lenslet give finite values; bad parameters are refused naming the value.
 * The torch reference test is tests/py/test_cli_motion.py (test_flow_method). */
#include "recon/motion_adaptive.h"
#include "recon/error.h"
#include "recon/motion_flow.h"
#include "recon/motion_tw.h"
#include "recon/rng.h"
#include "tests/check.h"
/* Features of sigma 2 pixels. On motion_scene's default sigma 1.2, undersampled by the phase sub-images, the
 * interpolation error's slope over t follows the scan's own path and a still view gets a velocity on a quarter
 * of its pixels (measured): recon/motion_flow.h says so. */
#define SIGMA 2.0
#include "tests/motion_scene.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

static double mse(const float *a, const float *b, int n)
{
    double s = 0;
    for (int i = 0; i < n; i++)
        s += ((double)a[i] - b[i]) * ((double)a[i] - b[i]);
    return s / n;
}

static void add_noise(float *v, int n, double sigma, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int i = 0; i < n; i++)
        v[i] += (float)(sigma * slfm_rng_normal(&r));
}

static int cmp_float(const void *a, const void *b)
{
    const float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

/* Median of a [SIDE][SIDE] plane over the pixels at least `margin` from every edge and with x >= x_from. */
static double interior_median(const float *p, int margin, int x_from, int x_to)
{
    float *v = malloc(sizeof(float) * N);
    CHECK(v);
    int k = 0;
    for (int y = margin; y < SIDE - margin; y++)
        for (int x = margin > x_from ? margin : x_from; x < (SIDE - margin < x_to ? SIDE - margin : x_to); x++)
            v[k++] = p[y * SIDE + x];
    qsort(v, (size_t)k, sizeof(float), cmp_float);
    const double m = v[k / 2];
    free(v);
    return m;
}

typedef struct {
    float *view, *truth, *x, *out, *vel, *scratch, *comp, *ascratch;
} buffers;

static void run_flow(buffers *b, const slfm_tw_flow_params *p)
{
    CHECK(slfm_tw_shift_cubic_all(b->view, LENSLETS, LENSLETS, slfm_tw_default_order, b->x) == 0);
    slfm_tw_flow_compensate(b->view, b->x, SIDE, SIDE, slfm_tw_default_order, p, b->out, b->vel, b->scratch);
}

static void test_drift(buffers *b, double amplitude)
{
    scene s;
    scene_make(&s, 11);
    const double dy = amplitude * 0.8, dx = amplitude * 0.6; /* displacement at the ends (t = 0, 8) */
    render(&s, slfm_tw_default_order, dy, dx, 0, b->view);
    add_noise(b->view, N, 0.01, 3);
    render(&s, slfm_tw_default_order, 0, 0, 0, b->truth);
    slfm_tw_flow_params p;
    slfm_tw_flow_defaults(&p);
    run_flow(b, &p);
    const double vy = interior_median(b->vel, 20, 0, SIDE), vx = interior_median(b->vel + N, 20, 0, SIDE);
    /* render's m[t] = (t - 4) / 4: the displacement at time t is m[t] (dy, dx), a velocity of (dy, dx) / 4. */
    /* Measured: 9-11 % high at 1.5 px, 14-17 % at 4.5 px: grad M is that of the motion-blurred mean. */
    const double tol = amplitude < 3 ? 0.15 : 0.25;
    CHECK_MSG(fabs(vy - dy / 4) < tol * dy / 4 && fabs(vx - dx / 4) < tol * dx / 4,
              "drift %.1f: velocity (%.4f, %.4f), truth (%.4f, %.4f)", amplitude, vy, vx, dy / 4, dx / 4);
    const double raw = mse(b->view, b->truth, N), flow = mse(b->out, b->truth, N);
    slfm_tw_adaptive_params ap;
    slfm_tw_adaptive_defaults(&ap);
    ap.kappa = 5;
    ap.compensate = true;
    slfm_tw_adaptive_compensation(b->x, SIDE, SIDE, slfm_tw_default_order, &ap, b->comp, b->ascratch);
    for (int i = 0; i < N; i++)
        b->comp[i] = b->view[i] - b->comp[i];
    const double wiener = mse(b->comp, b->truth, N);
    p.iterations = 0;
    run_flow(b, &p);
    const double first = mse(b->out, b->truth, N);
    printf("drift %.1f px: velocity (%.4f, %.4f) for (%.4f, %.4f); MSE raw %.5f, X1 - c %.5f, first order %.5f, "
           "flow %.5f\n", amplitude, vy, vx, dy / 4, dx / 4, raw, wiener, first, flow);
    CHECK_MSG(flow < 0.25 * raw && flow < wiener, "drift %.1f: flow %.5f, raw %.5f, X1 - c %.5f", amplitude,
              flow, raw, wiener);
    CHECK(first < raw);
}

static void test_still(buffers *b)
{
    scene s;
    scene_make(&s, 12);
    render(&s, slfm_tw_default_order, 0, 0, 0, b->view);
    add_noise(b->view, N, 0.01, 4);
    slfm_tw_flow_params p;
    slfm_tw_flow_defaults(&p);
    run_flow(b, &p);
    int moved = 0;
    for (int i = 0; i < 2 * N; i++)
        moved += b->vel[i] != 0;
    CHECK_MSG(moved == 0, "still view: %d velocity components survive the gate", moved);
    CHECK(memcmp(b->out, b->view, sizeof(float) * N) == 0);
}

static void test_half_drift(buffers *b)
{
    scene s;
    scene_make(&s, 13);
    render(&s, slfm_tw_default_order, 1.2, 0.9, 50, b->view);
    add_noise(b->view, N, 0.01, 5);
    render(&s, slfm_tw_default_order, 0, 0, 0, b->truth);
    slfm_tw_flow_params p;
    slfm_tw_flow_defaults(&p);
    p.window = 21;
    run_flow(b, &p);
    const double moving = interior_median(b->vel, 12, 62, SIDE), still = interior_median(b->vel, 12, 0, 38);
    printf("half drift: vy %.4f where it moves (truth 0.3), %.4f where it does not; MSE raw %.5f, flow %.5f\n",
           moving, still, mse(b->view, b->truth, N), mse(b->out, b->truth, N));
    CHECK(fabs(moving - 0.3) < 0.05 && fabs(still) < 0.03);
    CHECK(mse(b->out, b->truth, N) < 0.5 * mse(b->view, b->truth, N));
}

static void test_flat_and_small(buffers *b)
{
    slfm_tw_flow_params p;
    slfm_tw_flow_defaults(&p);
    const float levels[] = {0.0f, 321.5f, 65535.0f};
    for (int k = 0; k < 3; k++) {
        for (int i = 0; i < N; i++)
            b->view[i] = levels[k];
        run_flow(b, &p);
        CHECK(memcmp(b->out, b->view, sizeof(float) * N) == 0);
    }
    /* Extremes: white noise, and one hot pixel on a flat field (near-flat windows, where the fit could give any
     * velocity): finite, and the hot pixel's field otherwise untouched far from it. */
    slfm_rng rng;
    slfm_rng_seed(&rng, 9);
    for (int i = 0; i < N; i++)
        b->view[i] = (float)(1000 + 300 * slfm_rng_normal(&rng));
    run_flow(b, &p);
    for (int i = 0; i < N; i++)
        CHECK(isfinite(b->out[i]));
    for (int i = 0; i < N; i++)
        b->view[i] = 100.0f;
    b->view[50 * SIDE + 50] = 65535.0f;
    run_flow(b, &p);
    for (int i = 0; i < N; i++)
        CHECK(isfinite(b->out[i]));
    CHECK(b->out[5 * SIDE + 5] == 100.0f);
    /* One lenslet: the window must fit (1). */
    float view[9], x[81], out[9], scratch[9 * 64];
    for (int i = 0; i < 9; i++)
        view[i] = (float)(i * i);
    CHECK(slfm_tw_flow_scratch_floats(3, 3) <= sizeof scratch / sizeof *scratch);
    CHECK(slfm_tw_flow_validate(&p, 3, 3) != 0);
    p.window = 1;
    CHECK(slfm_tw_flow_validate(&p, 3, 3) == 0);
    CHECK(slfm_tw_shift_cubic_all(view, 1, 1, slfm_tw_default_order, x) == 0);
    slfm_tw_flow_compensate(view, x, 3, 3, slfm_tw_default_order, &p, out, NULL, scratch);
    for (int i = 0; i < 9; i++)
        CHECK(isfinite(out[i]));
}

static void test_validate(void)
{
    slfm_tw_flow_params p;
    slfm_tw_flow_defaults(&p);
    CHECK(slfm_tw_flow_validate(&p, SIDE, SIDE) == 0);
    p.window = 14;
    CHECK(slfm_tw_flow_validate(&p, SIDE, SIDE) != 0 && strstr(slfm_error(), "window 14"));
    slfm_tw_flow_defaults(&p);
    p.gate = 0;
    CHECK(slfm_tw_flow_validate(&p, SIDE, SIDE) != 0 && strstr(slfm_error(), "gate 0"));
    slfm_tw_flow_defaults(&p);
    p.lambda = NAN;
    CHECK(slfm_tw_flow_validate(&p, SIDE, SIDE) != 0 && strstr(slfm_error(), "lambda"));
    slfm_tw_flow_defaults(&p);
    p.iterations = -1;
    CHECK(slfm_tw_flow_validate(&p, SIDE, SIDE) != 0 && strstr(slfm_error(), "-1 iterations"));
}

int main(void)
{
    buffers b;
    b.view = malloc(sizeof(float) * N);
    b.truth = malloc(sizeof(float) * N);
    b.x = malloc(sizeof(float) * 9 * N);
    b.out = malloc(sizeof(float) * N);
    b.vel = malloc(sizeof(float) * 2 * N);
    b.comp = malloc(sizeof(float) * N);
    b.scratch = malloc(sizeof(float) * slfm_tw_flow_scratch_floats(SIDE, SIDE));
    b.ascratch = malloc(sizeof(float) * slfm_tw_adaptive_scratch_floats(SIDE, SIDE));
    CHECK(b.view && b.truth && b.x && b.out && b.vel && b.comp && b.scratch && b.ascratch);
    test_validate();
    test_drift(&b, 1.5);
    test_drift(&b, 4.5);
    test_still(&b);
    test_half_drift(&b);
    test_flat_and_small(&b);
    free(b.view);
    free(b.truth);
    free(b.x);
    free(b.out);
    free(b.vel);
    free(b.comp);
    free(b.scratch);
    free(b.ascratch);
    printf("motion_flow: ok\n");
    return 0;
}
