/* Shift estimation and preDAO against exactly known displacements:
 * - cubic warps: integer shifts are exact copies, quadratics are reproduced exactly, a constant field
 *   equals the separable translation;
 * - the cross-correlation peak (xcorr.h) recovers sub-pixel shifts of rendered textures: Fourier peak
 *   within 0.02 px without noise and 0.05 px with noise, and better than the parabolic fit, which beats
 *   the integer peak; the second pass (after resampling by the first estimate) removes the window's bias;
 * - defocus removal is exact on a pure defocus field plus a constant;
 * - preDAO on a synthetic 49-view light field (texture displaced by defocus + aberration per view)
 *   recovers the aberration shifts (minus their own defocus part) within 0.03 samples, results do not
 *   depend on the thread count, an all-zero frame passes unchanged, NaN input fails naming the view;
 * - on a thick synthetic light field (spots at random depths, parallaxes -0.8..0.8 samples per u; each
 *   view displaced as a whole by an aberration shift) the centre-view reference mixes parallax into
 *   the estimates (correlation < 0.96), and the refocused reference recovers the aberration shifts at least
 *   twice as well (correlation > 0.98), thread-count independent; on the thin field it is less exact
 *   than the centre view (worst error < 0.2 samples against < 0.03: its reference spans every depth);
 *   the parallax range of a PSF is the extreme slopes of its centroids. */
#include "recon/error.h"
#include "recon/predao.h"
#include "recon/shift_field.h"
#include "recon/views.h"
#include "recon/warp.h"
#include "recon/xcorr.h"
#include "tests/check.h"
#include "tests/shift_test_util.h"

#include <float.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static void test_warps(void)
{
    enum { H = 12, W = 15 };
    float in[H * W], out[H * W], tmp[H * W], out2[H * W];
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++)
            in[y * W + x] = (float)(0.3 * y * y - 0.2 * x * y + 0.1 * x * x + x - 2);
    /* integer shift: a pure copy in the interior */
    slfm_warp_translate(in, H, W, 2, -3, -INFINITY, INFINITY, tmp, out);
    for (int y = 0; y < H - 2; y++)
        for (int x = 3; x < W; x++)
            CHECK(out[y * W + x] == in[(y + 2) * W + x - 3]);
    /* quadratic reproduced at a fractional shift, away from the clamped border */
    const double sy = 0.37, sx = -1.62;
    slfm_warp_translate(in, H, W, sy, sx, -INFINITY, INFINITY, tmp, out);
    double err = 0;
    for (int y = 2; y < H - 3; y++)
        for (int x = 4; x < W - 2; x++) {
            const double py = y + sy, px = x + sx;
            const double want = 0.3 * py * py - 0.2 * px * py + 0.1 * px * px + px - 2;
            err = fmax(err, fabs(out[y * W + x] - want));
        }
    CHECK_MSG(err < 1e-4, "cubic warp of a quadratic: error %g", err);
    /* a constant field equals the translation */
    float field[3 * 2 * 2];
    for (int i = 0; i < 6; i++) {
        field[2 * i] = (float)sy;
        field[2 * i + 1] = (float)sx;
    }
    const double ny[3] = {1.5, 5, 9}, nx[2] = {3, 10};
    slfm_warp_field(in, H, W, field, 3, 2, ny, nx, -INFINITY, INFINITY, out2);
    double d = 0;
    for (int i = 0; i < H * W; i++)
        d = fmax(d, fabs(out2[i] - out[i]));
    CHECK_MSG(d < 1e-4, "field warp vs translation: %g", d);
    /* clamping bounds the overshoot */
    slfm_warp_translate(in, H, W, sy, sx, -1, 1, tmp, out);
    for (int i = 0; i < H * W; i++)
        CHECK(out[i] >= -1 && out[i] <= 1);
}

static double xcorr_error(slfm_peak_method method, int passes, double noise, int trials, uint64_t seed)
{
    enum { N = 64 };
    slfm_xcorr *x;
    const slfm_xcorr_options o = {.height = N, .width = N, .max_shift = 6, .taper = 0.5, .peak = method, .threads = 1};
    CHECK(slfm_xcorr_create(&o, &x) == 0);
    float *a = malloc(sizeof(float) * N * N), *b = malloc(sizeof(float) * N * N);
    fftwf_complex *sa = slfm_xcorr_spectrum_alloc(x, 1), *sb = slfm_xcorr_spectrum_alloc(x, 1);
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    double worst = 0;
    for (int t = 0; t < trials; t++) {
        spot_texture tex;
        texture_init(&tex, 60, N, N, seed * 1000 + t);
        const double dy = slfm_rng_range(&r, -4, 4), dx = slfm_rng_range(&r, -4, 4);
        texture_render(&tex, N, N, 0, 0, 0.1, a);
        texture_render(&tex, N, N, dy, dx, 0.1, b);
        for (int i = 0; i < N * N; i++) {
            a[i] += (float)(noise * slfm_rng_normal(&r));
            b[i] += (float)(noise * slfm_rng_normal(&r));
        }
        const double ea = slfm_xcorr_spectrum(x, 0, a, N, sa);
        slfm_xcorr_result res;
        slfm_xcorr_estimate(x, 0, sa, ea, b, N, N, N, 0, 0, passes, &res);
        CHECK(res.confidence > 0.3 && res.confidence <= 1);
        if (method == SLFM_PEAK_FOURIER && noise == 0)
            CHECK(res.refined);
        worst = fmax(worst, fmax(fabs(res.dy - dy), fabs(res.dx - dx)));
    }
    fftwf_free(sa);
    fftwf_free(sb);
    free(a);
    free(b);
    slfm_xcorr_free(x);
    return worst;
}

static void test_xcorr(void)
{
    const double e_int = xcorr_error(SLFM_PEAK_INTEGER, 1, 0, 12, 1);
    const double e_par = xcorr_error(SLFM_PEAK_PARABOLIC, 2, 0, 12, 1);
    const double e_four1 = xcorr_error(SLFM_PEAK_FOURIER, 1, 0, 12, 1);
    const double e_four = xcorr_error(SLFM_PEAK_FOURIER, 2, 0, 12, 1);
    const double e_four_noisy = xcorr_error(SLFM_PEAK_FOURIER, 2, 0.02, 12, 2);
    fprintf(stderr,
            "xcorr worst error (px): integer %.4f, parabolic (2 passes) %.4f, fourier 1 pass %.4f, 2 passes %.4f, "
            "2 passes + noise %.4f\n",
            e_int, e_par, e_four1, e_four, e_four_noisy);
    CHECK(e_int <= 0.5 + 1e-9);
    CHECK(e_par < e_int);
    CHECK_MSG(e_four < 0.02, "fourier peak error %g", e_four);
    CHECK(e_four < 0.25 * e_four1);
    CHECK(e_four < e_par);
    CHECK_MSG(e_four_noisy < 0.05, "fourier peak error with noise %g", e_four_noisy);

    /* flat images: zero confidence, zero shift */
    slfm_xcorr *x;
    const slfm_xcorr_options o = {.height = 16, .width = 20, .max_shift = 3, .taper = 0.5, .threads = 1};
    CHECK(slfm_xcorr_create(&o, &x) == 0);
    float flat[16 * 20];
    const double e0 = 0;
    (void)e0;
    for (int i = 0; i < 16 * 20; i++)
        flat[i] = 7;
    fftwf_complex *s = slfm_xcorr_spectrum_alloc(x, 1);
    const double e = slfm_xcorr_spectrum(x, 0, flat, 20, s);
    CHECK(e < 1e-6);
    slfm_xcorr_result res;
    slfm_xcorr_match(x, 0, s, 0, s, 0, &res);
    CHECK(res.dy == 0 && res.dx == 0 && res.confidence == 0);
    fftwf_free(s);
    slfm_xcorr_free(x);
    /* bad options */
    const slfm_xcorr_options bad = {.height = 16, .width = 16, .max_shift = 16};
    CHECK(slfm_xcorr_create(&bad, &x) != 0 && strstr(slfm_error(), "max_shift"));
}

static int light_field_views(slfm_view *views) { return slfm_views_select(13, 4, views, 49); }

static void test_defocus_removal(void)
{
    slfm_view views[49];
    const int n = light_field_views(views);
    CHECK_INT(n, 49);
    float s[49 * 2];
    for (int a = 0; a < n; a++) {
        s[2 * a] = (float)(0.37 * views[a].u + 1.25);
        s[2 * a + 1] = (float)(0.37 * views[a].v - 0.5);
    }
    const double k = slfm_shift_remove_defocus(views, n, 0, NULL, true, s, 2);
    CHECK_CLOSE(k, 0.37, 1e-6);
    double worst = 0;
    for (int i = 0; i < 2 * n; i++)
        worst = fmax(worst, fabs(s[i]));
    CHECK_MSG(worst < 1e-5, "residual of a pure defocus field %g", worst);
    /* the same with the mean as the reference (t fitted with kappa) */
    for (int a = 0; a < n; a++) {
        s[2 * a] = (float)(-0.21 * views[a].u + 0.75);
        s[2 * a + 1] = (float)(-0.21 * views[a].v + 2.5);
    }
    CHECK_CLOSE(slfm_shift_remove_defocus(views, n, -1, NULL, true, s, 2), -0.21, 1e-6);
    worst = 0;
    for (int i = 0; i < 2 * n; i++)
        worst = fmax(worst, fabs(s[i]));
    CHECK_MSG(worst < 1e-5, "mean reference: residual of a pure defocus field %g", worst);
    /* with the mean reference a general field keeps zero mean */
    for (int a = 0; a < n; a++) {
        s[2 * a] = (float)(0.1 * a - 1);
        s[2 * a + 1] = (float)(0.05 * a * a / 49.0);
    }
    slfm_shift_remove_defocus(views, n, -1, NULL, true, s, 2);
    double my = 0, mx = 0;
    for (int a = 0; a < n; a++) {
        my += s[2 * a];
        mx += s[2 * a + 1];
    }
    CHECK(fabs(my) < 1e-4 && fabs(mx) < 1e-4);
    /* a field with no defocus part (odd under u -> -u only in a way orthogonal to (u, v)) is untouched
     * apart from the reference shift */
    for (int a = 0; a < n; a++) {
        s[2 * a] = (float)(views[a].v * 0.2);
        s[2 * a + 1] = (float)(-views[a].u * 0.2); /* a rotation field: orthogonal to (u, v) */
    }
    CHECK_CLOSE(slfm_shift_remove_defocus(views, n, 0, NULL, true, s, 2), 0, 1e-9);
    for (int a = 0; a < n; a++)
        CHECK_CLOSE(s[2 * a], views[a].v * 0.2, 1e-6);
}

/* 49 views: the same texture displaced by kappa (u, v) + aberration a_uv. */
static void make_light_field(int n, const slfm_view *views, int h, int w, double kappa, const float *aberr,
                             float *lf, uint64_t seed, double noise)
{
    spot_texture tex;
    texture_init(&tex, 150, h, w, seed);
    slfm_rng r;
    slfm_rng_seed(&r, seed + 17);
    for (int a = 0; a < n; a++) {
        texture_render(&tex, h, w, kappa * views[a].u + aberr[2 * a], kappa * views[a].v + aberr[2 * a + 1], 0.05,
                       lf + (size_t)a * h * w);
        for (int i = 0; i < h * w; i++)
            lf[(size_t)a * h * w + i] += (float)(noise * slfm_rng_normal(&r));
    }
}

static void test_predao(void)
{
    enum { H = 60, W = 56 };
    slfm_view views[49];
    const int n = light_field_views(views);
    float aberr[49 * 2] = {0}, expected[49 * 2];
    slfm_rng r;
    slfm_rng_seed(&r, 5);
    for (int a = 0; a < n; a++) {
        aberr[2 * a] = a == 0 ? 0.0f : (float)slfm_rng_range(&r, -1.5, 1.5);
        aberr[2 * a + 1] = a == 0 ? 0.0f : (float)slfm_rng_range(&r, -1.5, 1.5);
    }
    memcpy(expected, aberr, sizeof aberr);
    slfm_shift_remove_defocus(views, n, 0, NULL, true, expected, 2);
    const size_t plane = (size_t)H * W;
    float *lf = malloc(sizeof(float) * plane * n), *out1 = malloc(sizeof(float) * plane * n);
    float *out2 = malloc(sizeof(float) * plane * n);
    make_light_field(n, views, H, W, 0.3, aberr, lf, 11, 0.002);

    slfm_predao_options o;
    slfm_predao_options_default(&o);
    o.max_shift = 6;
    o.threads = 2;
    slfm_predao *p;
    CHECK(slfm_predao_create(views, n, H, W, &o, &p) == 0);
    CHECK(slfm_predao_run(p, lf, out1) == 0);
    const slfm_predao_shift *s = slfm_predao_shifts(p);
    double worst = 0;
    for (int a = 0; a < n; a++)
        for (int c = 0; c < 2; c++)
            worst = fmax(worst, fabs(s[a].applied[c] - expected[2 * a + c]));
    fprintf(stderr, "predao: worst applied-shift error %.4f samples, defocus %.4f (true 0.3 + aberration's)\n",
            worst, slfm_predao_defocus(p));
    CHECK_MSG(worst < 0.03, "predao shift error %g", worst);
    /* corrected views: each is now the centre texture displaced by the defocus only */
    float *want = malloc(sizeof(float) * plane);
    spot_texture tex;
    texture_init(&tex, 150, H, W, 11);
    double kappa_total = slfm_predao_defocus(p);
    double err = 0, err_before = 0;
    for (int a = 1; a < n; a++) {
        texture_render(&tex, H, W, kappa_total * views[a].u, kappa_total * views[a].v, 0.05, want);
        for (int y = 8; y < H - 8; y++)
            for (int x = 8; x < W - 8; x++) {
                err = fmax(err, fabs(out1[a * plane + y * W + x] - want[y * W + x]));
                err_before = fmax(err_before, fabs(lf[a * plane + y * W + x] - want[y * W + x]));
            }
    }
    fprintf(stderr, "predao: corrected views vs defocus-only rendering: max error %.4f (before %.4f)\n", err,
            err_before);
    CHECK(err < 0.1 * err_before);
    json_t *j = slfm_predao_shifts_json(p, 13.0 / 3);
    CHECK(j && json_array_size(json_object_get(j, "views")) == 49);
    json_decref(j);
    slfm_predao_free(p);

    /* one thread gives the same bytes */
    o.threads = 1;
    CHECK(slfm_predao_create(views, n, H, W, &o, &p) == 0);
    memcpy(out2, lf, sizeof(float) * plane * n);
    CHECK(slfm_predao_run(p, out2, out2) == 0); /* in place */
    CHECK(memcmp(out1, out2, sizeof(float) * plane * n) == 0);

    /* all-zero frame: unchanged, zero confidence */
    memset(out2, 0, sizeof(float) * plane * n);
    CHECK(slfm_predao_run(p, out2, out1) == 0);
    for (size_t i = 0; i < plane * n; i++)
        CHECK(out1[i] == 0);
    for (int a = 0; a < n; a++)
        CHECK(slfm_predao_shifts(p)[a].applied[0] == 0 && slfm_predao_shifts(p)[a].applied[1] == 0);

    /* huge values: scale-invariant estimates, finite output */
    for (size_t i = 0; i < plane * n; i++)
        out2[i] = lf[i] * 1e30f;
    CHECK(slfm_predao_run(p, out2, out1) == 0);
    for (size_t i = 0; i < plane * n; i++)
        CHECK(isfinite(out1[i]));
    worst = 0;
    for (int a = 0; a < n; a++)
        for (int c = 0; c < 2; c++)
            worst = fmax(worst, fabs(slfm_predao_shifts(p)[a].applied[c] - expected[2 * a + c]));
    CHECK_MSG(worst < 0.05, "predao with values ~1e30: shift error %g", worst);

    /* NaN: rejected, naming the view */
    memcpy(out2, lf, sizeof(float) * plane * n);
    out2[7 * plane + 3 * W + 4] = NAN;
    CHECK(slfm_predao_run(p, out2, out1) != 0);
    CHECK_MSG(strstr(slfm_error(), "view 7") && strstr(slfm_error(), "(3, 4)"), "message: %s", slfm_error());
    slfm_predao_free(p);

    /* no centre view */
    CHECK(slfm_predao_create(views + 1, n - 1, H, W, &o, &p) != 0 && strstr(slfm_error(), "centre"));
    free(want);
    free(lf);
    free(out1);
    free(out2);
}

/* Light field of a thick sample through an aberrated pupil: Gaussian spots at random depths, spot i at
 * parallax kappa_i (u, v) with kappa_i uniform in [-kmax, kmax], so the views are not one displaced
 * image; each view is displaced as a whole by aberr; Gaussian noise sigma `noise`. */
static void make_thick_light_field(int n, const slfm_view *views, int h, int w, double kmax, const float *aberr,
                                   float *lf, double noise)
{
    spot_texture tex;
    texture_init(&tex, 200, h, w, 100);
    double kappa[400];
    slfm_rng r;
    slfm_rng_seed(&r, 23);
    for (int i = 0; i < tex.n; i++)
        kappa[i] = slfm_rng_range(&r, -kmax, kmax);
    for (int a = 0; a < n; a++)
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++) {
                double v = 0.01;
                for (int i = 0; i < tex.n; i++) {
                    const double ey = y - tex.y[i] - kappa[i] * views[a].u - aberr[2 * a];
                    const double ex = x - tex.x[i] - kappa[i] * views[a].v - aberr[2 * a + 1];
                    const double d2 = (ey * ey + ex * ex) / (2 * tex.s[i] * tex.s[i]);
                    if (d2 < 30)
                        v += tex.amp[i] * exp(-d2);
                }
                lf[((size_t)a * h + y) * w + x] = (float)(v + noise * slfm_rng_normal(&r));
            }
}

static double shift_correlation(const slfm_predao_shift *s, const float *truth, int n, double *rms)
{
    double ma = 0, mb = 0, sab = 0, saa = 0, sbb = 0, e = 0;
    for (int i = 0; i < 2 * n; i++) {
        ma += s[i / 2].applied[i % 2];
        mb += truth[i];
    }
    ma /= 2 * n;
    mb /= 2 * n;
    for (int i = 0; i < 2 * n; i++) {
        const double a = s[i / 2].applied[i % 2] - ma, b = truth[i] - mb;
        sab += a * b;
        saa += a * a;
        sbb += b * b;
        e += (s[i / 2].applied[i % 2] - truth[i]) * (s[i / 2].applied[i % 2] - truth[i]);
    }
    *rms = sqrt(e / (2 * n));
    return sab / sqrt(saa * sbb);
}

static void test_thick_sample(void)
{
    enum { H = 64, W = 64 };
    slfm_view views[49];
    const int n = light_field_views(views);
    float aberr[49 * 2], expected[49 * 2];
    slfm_rng r;
    slfm_rng_seed(&r, 9);
    for (int a = 0; a < n; a++) {
        aberr[2 * a] = (float)slfm_rng_range(&r, -1.0, 1.0);
        aberr[2 * a + 1] = (float)slfm_rng_range(&r, -1.0, 1.0);
    }
    memcpy(expected, aberr, sizeof aberr);
    slfm_shift_remove_defocus(views, n, 0, NULL, true, expected, 2);
    const size_t plane = (size_t)H * W;
    float *lf = malloc(sizeof(float) * plane * n), *out1 = malloc(sizeof(float) * plane * n);
    float *out2 = malloc(sizeof(float) * plane * n);
    const double kmax = 1.5; /* outer views (|u| = 3): depths up to 9 samples apart */
    make_thick_light_field(n, views, H, W, kmax, aberr, lf, 0.002);

    slfm_predao_options o;
    slfm_predao_options_default(&o);
    o.max_shift = 7;
    o.threads = 2;
    slfm_predao *p;
    CHECK(slfm_predao_create(views, n, H, W, &o, &p) == 0);
    CHECK(slfm_predao_run(p, lf, out1) == 0);
    double rms_centre, rms_refocus;
    const double r_centre = shift_correlation(slfm_predao_shifts(p), expected, n, &rms_centre);
    slfm_predao_free(p);

    o.refocus_planes = 9;
    o.parallax_min = -kmax;
    o.parallax_max = kmax;
    CHECK(slfm_predao_create(views, n, H, W, &o, &p) == 0);
    CHECK(slfm_predao_run(p, lf, out1) == 0);
    const double r_refocus = shift_correlation(slfm_predao_shifts(p), expected, n, &rms_refocus);
    fprintf(stderr, "predao, thick light field: centre-view reference r = %.3f, RMS error %.3f samples; refocused "
                    "reference r = %.3f, RMS error %.3f (true RMS ~0.58)\n", r_centre, rms_centre, r_refocus, rms_refocus);
    CHECK_MSG(r_centre < 0.96, "the centre-view reference was expected to suffer here: correlation %g", r_centre);
    CHECK_MSG(r_refocus > 0.98, "refocused reference: correlation %g", r_refocus);
    CHECK_MSG(rms_refocus < rms_centre / 2, "refocused RMS error %g, centre-view %g", rms_refocus, rms_centre);
    slfm_predao_free(p);
    /* one thread, in place: the same bytes */
    o.threads = 1;
    CHECK(slfm_predao_create(views, n, H, W, &o, &p) == 0);
    memcpy(out2, lf, sizeof(float) * plane * n);
    CHECK(slfm_predao_run(p, out2, out2) == 0);
    CHECK(memcmp(out1, out2, sizeof(float) * plane * n) == 0);
    /* the thin field (one layer at parallax 0.3) stays as accurate as with the centre view */
    float thin_expected[49 * 2];
    slfm_rng_seed(&r, 5);
    for (int a = 0; a < n; a++) {
        aberr[2 * a] = a == 0 ? 0.0f : (float)slfm_rng_range(&r, -1.5, 1.5);
        aberr[2 * a + 1] = a == 0 ? 0.0f : (float)slfm_rng_range(&r, -1.5, 1.5);
    }
    memcpy(thin_expected, aberr, sizeof aberr);
    slfm_shift_remove_defocus(views, n, 0, NULL, true, thin_expected, 2);
    make_light_field(n, views, H, W, 0.3, aberr, lf, 11, 0.002);
    CHECK(slfm_predao_run(p, lf, out1) == 0);
    double worst = 0;
    for (int a = 0; a < n; a++)
        for (int c = 0; c < 2; c++)
            worst = fmax(worst, fabs(slfm_predao_shifts(p)[a].applied[c] - thin_expected[2 * a + c]));
    fprintf(stderr, "predao, thin light field with the refocused reference: worst error %.4f samples\n", worst);
    CHECK_MSG(worst < 0.2, "refocused reference on a thin field: worst error %g", worst);
    slfm_predao_free(p);
    /* options */
    o.refocus_planes = 1;
    CHECK(slfm_predao_create(views, n, H, W, &o, &p) != 0 && strstr(slfm_error(), "refocus_planes"));
    o.refocus_planes = 4;
    o.parallax_min = o.parallax_max = 0.2;
    CHECK(slfm_predao_create(views, n, H, W, &o, &p) != 0 && strstr(slfm_error(), "parallax"));

    /* a PSF's parallax range: centroids kappa_d (u, v) in samples, stored in volume pixels */
    slfm_optics op;
    CHECK(slfm_optics_preset("63x-1.4", &op) == 0);
    const double z[3] = {-1, 0, 2};
    const int radius[3] = {2, 2, 2};
    slfm_psf *psf = NULL;
    CHECK(slfm_psf_alloc(&op, n, views, 3, z, radius, &psf) == 0);
    const double kd[3] = {-0.45, 0.0, 0.9};
    for (int a = 0; a < n; a++)
        for (int d = 0; d < 3; d++) {
            psf->centroid[((size_t)a * 3 + d) * 2] = (float)(kd[d] * views[a].u * op.nnum / op.scan);
            psf->centroid[((size_t)a * 3 + d) * 2 + 1] = (float)(kd[d] * views[a].v * op.nnum / op.scan);
        }
    double lo = 0, hi = 0;
    CHECK(slfm_predao_parallax_range(psf, &lo, &hi) == 0);
    CHECK_CLOSE(lo, -0.45, 1e-5);
    CHECK_CLOSE(hi, 0.9, 1e-5);
    slfm_psf_free(psf);
    free(lf);
    free(out1);
    free(out2);
}

int main(void)
{
    test_warps();
    test_xcorr();
    test_defocus_removal();
    test_predao();
    test_thick_sample();
    return check_exit();
}
