/* Realignment: the scan-order and phase conventions on synthetic patterns, exact round trips on integer
 * grids, unscanned LFM (N = 1), sliding-window mode, and the bilinear rectify/render pair on a rotated,
 * non-integer grid. */
#include "recon/error.h"
#include "recon/realign.h"
#include "recon/rng.h"
#include "tests/check.h"

#include <string.h>

static void test_default_order(void)
{
    int order[SLFM_SCAN_PHASES_MAX];
    slfm_scan_default_order(3, order);
    const int expect[9] = {6, 7, 8, 5, 2, 1, 0, 3, 4};
    for (int t = 0; t < 9; t++)
        CHECK_INT(order[t], expect[t]);
    slfm_scan_default_order(1, order);
    CHECK_INT(order[0], 0);
    for (int n = 2; n <= 7; n++) {
        slfm_scan_default_order(n, order);
        CHECK(slfm_scan_order_validate(n, order) == 0);
        CHECK_INT(order[0], (n - 1) * n);  /* starts bottom-left */
        if (n % 2)
            CHECK_INT(order[n * n - 1], (n * n) / 2); /* ends on the centre */
        for (int t = 1; t < n * n; t++) {    /* every step moves to a neighbouring phase */
            int di = abs(order[t] / n - order[t - 1] / n), dj = abs(order[t] % n - order[t - 1] % n);
            CHECK(di + dj == 1);
        }
    }
    int dup[9] = {0, 1, 2, 3, 4, 5, 6, 7, 7};
    CHECK(slfm_scan_order_validate(3, dup) != 0);
    CHECK(strstr(slfm_error(), "twice") != NULL);
    double dy, dx;
    slfm_scan_phase_offset(3, 6, &dy, &dx);
    CHECK(dy == 1 && dx == -1);
    slfm_scan_phase_offset(3, 4, &dy, &dx);
    CHECK(dy == 0 && dx == 0);
}

/* Frames built from a known object sampled at each phase's scan offset: every realigned view must be the
 * object on the interleaved (pitch / N) grid, independently of the index formulas in realign.c. */
static void test_phase_convention(int nnum, int scan)
{
    const int rows = 4, cols = 5, c = nnum / 2, h = rows * nnum, w = cols * nnum, n = scan * scan;
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    o.nnum = nnum;
    o.scan = scan;
    slfm_realign_config cfg;
    CHECK(slfm_realign_config_default(&o, h, w, &cfg) == 0);
    CHECK_INT(cfg.grid.rows, rows);
    CHECK_INT(cfg.grid.cols, cols);
    float *frames = calloc((size_t)n * h * w, sizeof(float));
    float *views = calloc(slfm_realign_views_len(&cfg), sizeof(float));
    const int vh = scan * rows, vw = scan * cols;
    for (int t = 0; t < n; t++) {
        double dy, dx;
        slfm_scan_phase_offset(scan, cfg.order[t], &dy, &dx);
        for (int p = 0; p < rows; p++)
            for (int q = 0; q < cols; q++) {
                /* Object sample seen by lenslet (p, q): position (p, q) + offset / N lenslet pitches, i.e.
                 * interleaved index N p + (N-1)/2 + dy. Encode the view angle too. */
                int Y = (int)lround(scan * p + (scan - 1) / 2.0 + dy), X = (int)lround(scan * q + (scan - 1) / 2.0 + dx);
                for (int u = -c; u <= c; u++)
                    for (int v = -c; v <= c; v++)
                        frames[(size_t)t * h * w + (size_t)(p * nnum + c + u) * w + q * nnum + c + v] =
                            (float)(Y * 1000 + X + 100000 * ((u + c) * nnum + (v + c)));
            }
    }
    CHECK(slfm_realign_frames(&cfg, frames, h, w, views) == 0);
    int bad = 0;
    for (int a = 0; a < nnum * nnum; a++)
        for (int y = 0; y < vh; y++)
            for (int x = 0; x < vw; x++)
                bad += views[(size_t)a * vh * vw + (size_t)y * vw + x] != (float)(y * 1000 + x + 100000 * a);
    CHECK_MSG(bad == 0, "nnum %d scan %d: %d view samples differ from the interleaved object", nnum, scan, bad);

    /* Round trip frames -> views -> frames is exact on the integer grid. */
    float *back = malloc(sizeof(float) * (size_t)n * h * w);
    CHECK(slfm_unrealign_frames(&cfg, views, back, h, w) == 0);
    CHECK(memcmp(back, frames, sizeof(float) * (size_t)n * h * w) == 0);
    free(back);
    free(frames);
    free(views);
}

/* views -> frames -> views is exact, also with a frame larger than the lenslet block (an offset grid). */
static void test_roundtrip_offset(void)
{
    const int nnum = 13, scan = 3, h = 7 * 13 + 5, w = 6 * 13 + 9;
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    slfm_realign_config cfg;
    CHECK(slfm_realign_config_default(&o, h, w, &cfg) == 0);
    cfg.grid.offset_y += 3;
    cfg.grid.offset_x += 7;
    CHECK(slfm_realign_config_validate(&cfg, h, w) == 0);
    cfg.grid.offset_x += 3; /* now the last column leaves the frame */
    CHECK(slfm_realign_config_validate(&cfg, h, w) != 0);
    CHECK(strstr(slfm_error(), "outside") != NULL);
    cfg.grid.offset_x -= 3;
    size_t len = slfm_realign_views_len(&cfg);
    float *views = malloc(sizeof(float) * len), *back = malloc(sizeof(float) * len);
    float *frames = malloc(sizeof(float) * 9 * h * w);
    slfm_rng rng;
    slfm_rng_seed(&rng, 42);
    for (size_t i = 0; i < len; i++)
        views[i] = (float)slfm_rng_uniform(&rng);
    CHECK(slfm_unrealign_frames(&cfg, views, frames, h, w) == 0);
    CHECK(slfm_realign_frames(&cfg, frames, h, w, back) == 0);
    CHECK(memcmp(views, back, sizeof(float) * len) == 0);
    /* Pixels off the lenslets are zero. */
    CHECK(frames[0] == 0 && frames[(size_t)h * w - 1] == 0);
    (void)nnum;
    (void)scan;
    free(views);
    free(back);
    free(frames);
}

static void test_sliding(void)
{
    const int h = 3 * 13, w = 4 * 13, n = 9, T = 20;
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    slfm_realign_config cfg;
    CHECK(slfm_realign_config_default(&o, h, w, &cfg) == 0);
    float *frames = malloc(sizeof(float) * (size_t)T * h * w);
    slfm_rng rng;
    slfm_rng_seed(&rng, 7);
    for (size_t i = 0; i < (size_t)T * h * w; i++)
        frames[i] = (float)slfm_rng_uniform(&rng);
    slfm_realigner *r;
    CHECK(slfm_realigner_create(&cfg, h, w, &r) == 0);
    size_t len = slfm_realign_views_len(&cfg);
    float *expect = malloc(sizeof(float) * len), *cycle = malloc(sizeof(float) * (size_t)n * h * w);
    for (int t = 0; t < T; t++) {
        CHECK(slfm_realigner_push(r, frames + (size_t)t * h * w, t) == 0);
        CHECK_INT(slfm_realigner_complete(r), t >= n - 1);
        if (t < n - 1)
            continue;
        /* The light field of frames t-8..t: put each where its phase sits in a time-ordered cycle. */
        for (int s = t - n + 1; s <= t; s++)
            memcpy(cycle + (size_t)(s % n) * h * w, frames + (size_t)s * h * w, sizeof(float) * h * w);
        CHECK(slfm_realign_frames(&cfg, cycle, h, w, expect) == 0);
        CHECK_MSG(memcmp(expect, slfm_realigner_views(r), sizeof(float) * len) == 0, "sliding light field at t=%d", t);
    }
    slfm_realigner_reset(r);
    CHECK(!slfm_realigner_complete(r));
    CHECK(slfm_realigner_push_phase(r, frames, 9) != 0);
    slfm_realigner_free(r);
    free(frames);
    free(expect);
    free(cycle);
}

/* On a rotated, non-integer grid, render and rectify are inverse up to bilinear smoothing: a smooth
 * mosaic survives render -> rectify with a small error. */
static void test_nonint_grid(void)
{
    const int nnum = 13, h = 200, w = 220;
    slfm_lenslet_grid g = {.offset_y = 9.3, .offset_x = 11.7, .pitch = 13.4, .rotation = 0.8 * M_PI / 180};
    CHECK(slfm_lenslet_grid_fit(&g, nnum, h, w) == 0);
    CHECK(slfm_lenslet_grid_validate(&g, nnum, h, w) == 0);
    CHECK(!slfm_lenslet_grid_is_integer(&g, nnum));
    CHECK(g.rows >= 13 && g.cols >= 14);
    /* Anchored on the lattice: the new origin is a whole number of lenslets from the old one. */
    slfm_lenslet_grid orig = {.offset_y = 9.3, .offset_x = 11.7, .pitch = 13.4, .rotation = 0.8 * M_PI / 180};
    double a, b;
    slfm_lenslet_grid_to_lattice(&orig, g.offset_y, g.offset_x, &a, &b);
    CHECK_CLOSE(a, nearbyint(a), 1e-9);
    CHECK_CLOSE(b, nearbyint(b), 1e-9);
    const int mh = g.rows * nnum, mw = g.cols * nnum;
    float *mosaic = malloc(sizeof(float) * mh * mw), *back = malloc(sizeof(float) * mh * mw);
    float *frame = malloc(sizeof(float) * h * w);
    for (int y = 0; y < mh; y++)
        for (int x = 0; x < mw; x++)
            mosaic[y * mw + x] = (float)(1 + sin(y * 0.05) * cos(x * 0.04));
    slfm_lenslet_render(&g, nnum, mosaic, frame, h, w);
    slfm_lenslet_rectify(&g, nnum, frame, h, w, back);
    /* Interior: two bilinear passes on content with |f''| <= 0.0025 per sample^2; the outermost ring
     * reads the one-sample edge extension. */
    double maxerr = 0, edgeerr = 0;
    for (int y = 0; y < mh; y++)
        for (int x = 0; x < mw; x++) {
            double e = fabs(back[y * mw + x] - mosaic[y * mw + x]);
            if (y == 0 || x == 0 || y == mh - 1 || x == mw - 1)
                edgeerr = fmax(edgeerr, e);
            else
                maxerr = fmax(maxerr, e);
        }
    CHECK_MSG(maxerr < 2e-3, "render/rectify interior error %g", maxerr);
    CHECK_MSG(edgeerr < 0.06, "render/rectify edge error %g", edgeerr);
    /* JSON round trip. */
    json_t *j = slfm_lenslet_grid_to_json(&g);
    slfm_lenslet_grid g2;
    CHECK(slfm_lenslet_grid_from_json(j, "grid.json", &g2) == 0);
    CHECK_CLOSE(g2.rotation, g.rotation, 1e-12);
    CHECK_INT(g2.rows, g.rows);
    json_object_set_new(j, "pitchh", json_real(1));
    CHECK(slfm_lenslet_grid_from_json(j, "grid.json", &g2) != 0);
    CHECK(strstr(slfm_error(), "pitchh") != NULL);
    json_decref(j);
    free(mosaic);
    free(back);
    free(frame);
}

int main(void)
{
    test_default_order();
    test_phase_convention(13, 3);
    test_phase_convention(13, 1);
    test_phase_convention(7, 5);
    test_phase_convention(5, 2);
    test_roundtrip_offset();
    test_sliding();
    test_nonint_grid();
    return check_exit();
}
