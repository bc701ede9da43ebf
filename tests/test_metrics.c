/* Metrics: analytic RMSE/PSNR, SSIM identities and invariances, MS-SSIM weights and scale rules, the
 * Gaussian fit and bead FWHM on synthetic beads of known sigma, the reprojection error formula, and the
 * errors for bad input. (SSIM/MS-SSIM/PSNR against scikit-image: tests/py/test_metrics_skimage.py.) */
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/rng.h"
#include "tests/check.h"

#include <float.h>
#include <string.h>

#define FWHM_PER_SIGMA 2.3548200450309493

static float *alloc_f(size_t n) { return calloc(n, sizeof(float)); }

static void fill_smooth(float *v, int d, int h, int w, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int z = 0; z < d; z++)
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++)
                v[((size_t)z * h + y) * w + x] =
                    (float)(50 + 30 * sin(0.3 * x + 0.1 * z) * cos(0.2 * y) + 5 * slfm_rng_normal(&r));
}

static void test_pixel_errors(void)
{
    enum { N = 1000 };
    float x[N], y[N];
    for (int i = 0; i < N; i++) {
        x[i] = (float)(i % 17);
        y[i] = x[i] + (i % 2 ? 0.5f : -0.5f); /* |error| = 0.5 everywhere */
    }
    double rmse = 0, psnr = 0, mse = 0;
    CHECK(slfm_mse(x, y, N, &mse) == 0);
    CHECK_CLOSE(mse, 0.25, 1e-15);
    CHECK(slfm_rmse(x, y, N, &rmse) == 0);
    CHECK_CLOSE(rmse, 0.5, 1e-15);
    CHECK(slfm_psnr(x, y, N, 0, &psnr) == 0);
    CHECK_CLOSE(psnr, 10 * log10(16.0 * 16.0 / 0.25), 1e-12); /* R = max X = 16 */
    CHECK(slfm_psnr(x, y, N, 100, &psnr) == 0);
    CHECK_CLOSE(psnr, 10 * log10(1e4 / 0.25), 1e-12);
    /* Identical inputs: the documented finite cap, not +Inf. */
    CHECK(slfm_psnr(x, x, N, 0, &psnr) == 0);
    CHECK_CLOSE(psnr, SLFM_PSNR_MAX_DB, 1e-12);
    CHECK(isfinite(psnr));
    /* Errors: non-finite values, a reference without a positive peak, a bad data range. */
    y[7] = NAN;
    CHECK(slfm_rmse(x, y, N, &rmse) != 0);
    CHECK(strstr(slfm_error(), "test volume") && strstr(slfm_error(), "index 7"));
    y[7] = INFINITY;
    CHECK(slfm_psnr(x, y, N, 0, &psnr) != 0);
    y[7] = 0;
    float zero[N] = {0};
    CHECK(slfm_psnr(zero, y, N, 0, &psnr) != 0);
    CHECK(strstr(slfm_error(), "positive peak") != NULL);
    CHECK(slfm_psnr(zero, y, N, 1.0, &psnr) == 0 && isfinite(psnr));
    CHECK(slfm_psnr(x, y, N, -1, &psnr) != 0);
    CHECK(slfm_metrics_check_shapes(3, 4, 5, 3, 4, 6, "a vs b") != 0);
    CHECK(strstr(slfm_error(), "3x4x5 vs 3x4x6") != NULL);
    CHECK(slfm_metrics_check_shapes(3, 4, 5, 3, 4, 5, "a vs b") == 0);
}

static void test_ssim_properties(void)
{
    enum { D = 16, H = 40, W = 48 };
    const size_t n = (size_t)D * H * W;
    float *x = alloc_f(n), *y = alloc_f(n), *z = alloc_f(n);
    fill_smooth(x, D, H, W, 1);
    slfm_rng r;
    slfm_rng_seed(&r, 2);
    for (size_t i = 0; i < n; i++) {
        y[i] = x[i] + (float)(8 * slfm_rng_normal(&r));
        z[i] = x[i] + (float)(16 * slfm_rng_normal(&r));
    }
    slfm_ssim_result s;
    CHECK(slfm_ssim(x, x, D, H, W, NULL, &s) == 0);
    CHECK_CLOSE(s.ssim, 1.0, 1e-12);
    CHECK_CLOSE(s.cs, 1.0, 1e-12);
    CHECK_INT(s.window_dims, 3);
    slfm_ssim_result a1, a2, b;
    slfm_ssim_options one = {.threads = 1}, two = {.threads = 2};
    CHECK(slfm_ssim(x, y, D, H, W, &one, &a1) == 0);
    CHECK(slfm_ssim(x, y, D, H, W, &two, &a2) == 0);
    CHECK(a1.ssim == a2.ssim && a1.cs == a2.cs); /* bit-identical for any thread count */
    CHECK(a1.ssim < 1 && a1.ssim > 0);
    CHECK(slfm_ssim(x, z, D, H, W, &one, &b) == 0);
    CHECK(b.ssim < a1.ssim); /* more noise, lower SSIM */
    /* Scaling both inputs scales R with them: SSIM is invariant. */
    float *xs = alloc_f(n), *ys = alloc_f(n);
    for (size_t i = 0; i < n; i++)
        xs[i] = x[i] * 1024.0f, ys[i] = y[i] * 1024.0f;
    CHECK(slfm_ssim(xs, ys, D, H, W, NULL, &b) == 0);
    CHECK_CLOSE(b.ssim, a1.ssim, 1e-9);
    CHECK_CLOSE(b.data_range, a1.data_range * 1024, 1e-9);
    /* 2D-per-plane mode equals the mean of the planes' 2D SSIMs. */
    slfm_ssim_options p2 = {.window = SLFM_SSIM_WINDOW_2D};
    CHECK(slfm_ssim(x, y, D, H, W, &p2, &b) == 0);
    CHECK_INT(b.window_dims, 2);
    double mean = 0;
    for (int k = 0; k < D; k++) {
        slfm_ssim_result pl;
        slfm_ssim_options fixed = {.data_range = b.data_range};
        CHECK(slfm_ssim(x + (size_t)k * H * W, y + (size_t)k * H * W, 1, H, W, &fixed, &pl) == 0);
        mean += pl.ssim / D;
    }
    CHECK_CLOSE(b.ssim, mean, 1e-12);
    /* AUTO picks 2D below 11 planes. */
    CHECK(slfm_ssim(x, y, 9, H, W, NULL, &b) == 0);
    CHECK_INT(b.window_dims, 2);
    /* Errors: too small for the window, non-finite values (naming the voxel). */
    slfm_ssim_options d3 = {.window = SLFM_SSIM_WINDOW_3D};
    CHECK(slfm_ssim(x, y, 9, H, W, &d3, &b) != 0);
    CHECK(strstr(slfm_error(), "smaller than the 11-voxel 3D window") != NULL);
    CHECK(slfm_ssim(x, y, 1, 10, W, NULL, &b) != 0);
    y[(size_t)3 * H * W + 5 * W + 7] = NAN;
    CHECK(slfm_ssim(x, y, D, H, W, NULL, &b) != 0);
    CHECK(strstr(slfm_error(), "(z 3, y 5, x 7)") != NULL);
    free(x), free(y), free(z), free(xs), free(ys);
}

static void test_ms_ssim_rules(void)
{
    double w[5];
    slfm_ms_ssim_weights(5, w);
    double sum = 0, raw[5], rs = 0;
    for (int s = 0; s < 5; s++) {
        sum += w[s];
        raw[s] = exp(-0.5 * (s - 2) * (s - 2));
        rs += raw[s];
    }
    CHECK_CLOSE(sum, 1, 1e-15);
    for (int s = 0; s < 5; s++)
        CHECK_CLOSE(w[s], raw[s] / rs, 1e-15);
    CHECK_CLOSE(w[2], 1 / (1 + 2 * exp(-0.5) + 2 * exp(-2.0)), 1e-15);

    /* 2D 200 x 190: five scales 200x190, 100x95, 50x47, 25x23, 12x11. */
    enum { H = 200, W = 190 };
    float *x = alloc_f((size_t)H * W), *y = alloc_f((size_t)H * W);
    fill_smooth(x, 1, H, W, 3);
    fill_smooth(y, 1, H, W, 4);
    slfm_ms_ssim_result m;
    CHECK(slfm_ms_ssim(x, x, 1, H, W, NULL, &m) == 0);
    CHECK_CLOSE(m.ms_ssim, 1, 1e-12);
    CHECK(slfm_ms_ssim(x, y, 1, H, W, NULL, &m) == 0);
    CHECK_INT(m.scales, 5);
    CHECK_INT(m.height[4], 12);
    CHECK_INT(m.width[4], 11);
    CHECK_INT(m.width[2], 47);
    double expect = 1;
    for (int s = 0; s < 5; s++)
        expect *= pow(s < 4 ? m.cs[s] : m.ssim[s], m.weights[s]);
    CHECK_CLOSE(m.ms_ssim, expect, 1e-12);
    /* 64 x 64: only three scales fit (64, 32, 16); weights renormalised over three. */
    CHECK(slfm_ms_ssim(x, y, 1, 64, 64, NULL, &m) == 0);
    CHECK_INT(m.scales, 3);
    CHECK_CLOSE(m.weights[0] + m.weights[1] + m.weights[2], 1, 1e-15);
    CHECK_CLOSE(m.weights[0] / m.weights[1], exp(-2.0) / exp(-0.5), 1e-12);
    /* 3D: depth pooled while it keeps >= 11 planes (24 -> 12, then lateral only). */
    enum { D3 = 24, H3 = 180, W3 = 180 };
    float *a = alloc_f((size_t)D3 * H3 * W3), *b = alloc_f((size_t)D3 * H3 * W3);
    fill_smooth(a, D3, H3, W3, 5);
    fill_smooth(b, D3, H3, W3, 6);
    CHECK(slfm_ms_ssim(a, b, D3, H3, W3, NULL, &m) == 0);
    CHECK_INT(m.window_dims, 3);
    CHECK_INT(m.scales, 5);
    CHECK_INT(m.depth[1], 12);
    CHECK_INT(m.depth[2], 12);
    CHECK_INT(m.depth[4], 12);
    CHECK_INT(m.height[4], 11);
    CHECK(m.ms_ssim > 0 && m.ms_ssim < 1);
    /* An anti-correlated pair: negative terms clamp to 0, no NaN. */
    for (size_t i = 0; i < (size_t)H * W; i++)
        y[i] = 200 - x[i];
    CHECK(slfm_ms_ssim(x, y, 1, H, W, NULL, &m) == 0);
    CHECK(isfinite(m.ms_ssim) && m.ms_ssim >= 0 && m.ms_ssim < 0.1);
    free(x), free(y), free(a), free(b);
}

static void test_gauss_fit(void)
{
    double y[31];
    const double A = 7.5, mu = 0.3, s = 2.2, b = 1.25;
    for (int i = 0; i < 31; i++) {
        double t = i - 15 - mu;
        y[i] = b + A * exp(-t * t / (2 * s * s));
    }
    double p[4] = {0, 0, 0, 0};
    CHECK(slfm_gauss1d_fit(y, 31, 15, p) == 0);
    CHECK_CLOSE(p[0], A, 1e-7);
    CHECK_CLOSE(p[1], mu, 1e-7);
    CHECK_CLOSE(fabs(p[2]), s, 1e-7);
    CHECK_CLOSE(p[3], b, 1e-7);
    /* Scale invariance: the same fit at 1e-6 and 1e6. */
    for (double scale = 1e-6; scale < 1e7; scale *= 1e12) {
        double ys[31];
        for (int i = 0; i < 31; i++)
            ys[i] = y[i] * scale;
        double q[4] = {0, 0, 0, 0};
        CHECK(slfm_gauss1d_fit(ys, 31, 15, q) == 0);
        CHECK_CLOSE(fabs(q[2]), s, 1e-6);
    }
    double flat[9] = {1, 1, 1, 1, 1, 1, 1, 1, 1};
    double q[4] = {0, 0, 0, 0};
    CHECK(slfm_gauss1d_fit(flat, 9, 4, q) != 0);
}

/* Beads of known sigma (sub-voxel positions, point-sampled Gaussians) on a background with Gaussian
 * noise; one pair too close together and one bead at the border must be rejected. */
static void test_bead_fwhm(void)
{
    enum { D = 40, H = 150, W = 150 };
    const double sxy = 1.3, sz = 2.1, vx = 0.1221, vz = 0.2;
    const size_t n = (size_t)D * H * W;
    float *v = alloc_f(n);
    slfm_rng r;
    slfm_rng_seed(&r, 11);
    double cx[40], cy[40], cz[40], amp[40];
    int nb = 0;
    for (int gy = 0; gy < 4; gy++)
        for (int gx = 0; gx < 4; gx++) {
            cx[nb] = 20 + 36 * gx + slfm_rng_range(&r, -0.5, 0.5);
            cy[nb] = 20 + 36 * gy + slfm_rng_range(&r, -0.5, 0.5);
            cz[nb] = 20 + slfm_rng_range(&r, -3, 3);
            amp[nb] = 500 + 500 * slfm_rng_uniform(&r);
            nb++;
        }
    /* A close pair (5 voxels apart) and a bead 3 voxels from the border. */
    cx[nb] = 38, cy[nb] = 38, cz[nb] = 20, amp[nb++] = 800;
    cx[nb] = 43, cy[nb] = 38, cz[nb] = 20, amp[nb++] = 700;
    cx[nb] = 3, cy[nb] = 75, cz[nb] = 20, amp[nb++] = 900;
    for (int z = 0; z < D; z++)
        for (int y = 0; y < H; y++)
            for (int x = 0; x < W; x++) {
                double val = 20 + 5 * slfm_rng_normal(&r); /* 1 % noise of a 500-count bead */
                for (int k = 0; k < nb; k++) {
                    double dx = x - cx[k], dy = y - cy[k], dz = z - cz[k];
                    if (fabs(dx) > 12 || fabs(dy) > 12 || fabs(dz) > 16)
                        continue;
                    val += amp[k] * exp(-(dx * dx + dy * dy) / (2 * sxy * sxy) - dz * dz / (2 * sz * sz));
                }
                v[((size_t)z * H + y) * W + x] = (float)val;
            }
    slfm_bead_options opt = {.voxel_um = {vx, vx, vz}};
    slfm_bead_result res;
    CHECK_MSG(slfm_bead_fwhm(v, D, H, W, &opt, &res) == 0, "%s", slfm_error());
    CHECK_INT(res.candidates, nb);
    /* The 16 grid beads are used (the close pair is 18 voxels from its neighbours, beyond 2 x 8). */
    CHECK_INT(res.beads_used, 16);
    if (getenv("SLFM_TEST_VERBOSE"))
        fprintf(stderr, "beads: lateral %.5f (x %.5f y %.5f) axial %.5f um, truth %.5f %.5f\n", res.fwhm_lateral_um,
                res.fwhm_x_um, res.fwhm_y_um, res.fwhm_axial_um, FWHM_PER_SIGMA * sxy * vx, FWHM_PER_SIGMA * sz * vz);
    const double fwhm_xy = FWHM_PER_SIGMA * sxy * vx, fwhm_z = FWHM_PER_SIGMA * sz * vz;
    CHECK_MSG(fabs(res.fwhm_lateral_um / fwhm_xy - 1) < 0.02, "lateral %g vs %g", res.fwhm_lateral_um, fwhm_xy);
    CHECK_MSG(fabs(res.fwhm_x_um / fwhm_xy - 1) < 0.03, "x %g vs %g", res.fwhm_x_um, fwhm_xy);
    CHECK_MSG(fabs(res.fwhm_y_um / fwhm_xy - 1) < 0.03, "y %g vs %g", res.fwhm_y_um, fwhm_xy);
    CHECK_MSG(fabs(res.fwhm_axial_um / fwhm_z - 1) < 0.03, "axial %g vs %g", res.fwhm_axial_um, fwhm_z);
    int border = 0, nearby = 0;
    for (int i = 0; i < res.nbeads; i++) {
        const slfm_bead *b = &res.beads[i];
        if (!b->used && strstr(b->rejected, "border"))
            border++;
        if (!b->used && strstr(b->rejected, "nearby"))
            nearby++;
        if (b->used) {
            /* Fitted centres land on the true ones. */
            double best = 1e9;
            for (int k = 0; k < nb; k++) {
                double d = hypot(hypot(b->center[0] - cx[k], b->center[1] - cy[k]), b->center[2] - cz[k]);
                best = d < best ? d : best;
            }
            CHECK_MSG(best < 0.2, "bead at (%d,%d,%d): centre off by %g voxels", b->x, b->y, b->z, best);
        }
    }
    CHECK_INT(border, 1);
    CHECK_INT(nearby, 2);
    slfm_bead_result_free(&res);

    /* Wider beads than the default window: the adaptive window still measures them. */
    const double wide = 3.0;
    for (size_t i = 0; i < n; i++)
        v[i] = 10;
    for (int k = 0; k < 4; k++) {
        double bx = 40 + 70 * (k % 2), by = 40 + 70 * (k / 2), bz = 20;
        for (int z = 0; z < D; z++)
            for (int y = 0; y < H; y++)
                for (int x = 0; x < W; x++) {
                    double dx = x - bx, dy = y - by, dz = z - bz;
                    v[((size_t)z * H + y) * W + x] +=
                        (float)(1000 * exp(-(dx * dx + dy * dy) / (2 * wide * wide) - dz * dz / (2 * wide * wide)));
                }
    }
    CHECK_MSG(slfm_bead_fwhm(v, D, H, W, &opt, &res) == 0, "%s", slfm_error());
    CHECK_INT(res.beads_used, 4);
    CHECK_CLOSE(res.fwhm_lateral_um, FWHM_PER_SIGMA * wide * vx, 1e-3);
    CHECK_CLOSE(res.fwhm_axial_um, FWHM_PER_SIGMA * wide * vz, 1e-3);
    slfm_bead_result_free(&res);

    /* A constant volume has no beads (not an error); NaN is an error; a bad voxel size too. */
    for (size_t i = 0; i < n; i++)
        v[i] = 3;
    CHECK(slfm_bead_fwhm(v, D, H, W, &opt, &res) == 0);
    CHECK_INT(res.beads_used, 0);
    CHECK(res.fwhm_lateral_um == 0);
    slfm_bead_result_free(&res);
    v[5] = NAN;
    CHECK(slfm_bead_fwhm(v, D, H, W, &opt, &res) != 0);
    v[5] = 3;
    slfm_bead_options bad = {.voxel_um = {0.1, 0, 0.2}};
    CHECK(slfm_bead_fwhm(v, D, H, W, &bad, &res) != 0);
    CHECK(strstr(slfm_error(), "voxel size y") != NULL);
    free(v);
}

/* Two depth ranges with different bead widths: per-block resolutions and the content formula. */
static void test_information(void)
{
    enum { D = 60, H = 120, W = 120 };
    const double vx = 0.1221, vz = 0.2, s_top[2] = {1.2, 2.0}, s_bottom[2] = {1.8, 3.0};
    float *v = alloc_f((size_t)D * H * W);
    slfm_rng r;
    slfm_rng_seed(&r, 21);
    for (size_t i = 0; i < (size_t)D * H * W; i++)
        v[i] = (float)(10 + 0.5 * slfm_rng_normal(&r));
    for (int k = 0; k < 8; k++) {
        const double *s = k < 4 ? s_top : s_bottom;
        double bx = 30 + 60 * (k % 2) + 0.3, by = 30 + 60 * ((k / 2) % 2) - 0.2, bz = k < 4 ? 12.4 : 45.1;
        for (int z = 0; z < D; z++)
            for (int y = 0; y < H; y++)
                for (int x = 0; x < W; x++) {
                    double dx = x - bx, dy = y - by, dz = z - bz;
                    v[((size_t)z * H + y) * W + x] +=
                        (float)(900 * exp(-(dx * dx + dy * dy) / (2 * s[0] * s[0]) - dz * dz / (2 * s[1] * s[1])));
                }
    }
    slfm_bead_options opt = {.voxel_um = {vx, vx, vz}};
    slfm_information_result info;
    CHECK_MSG(slfm_information_content(v, D, H, W, &opt, 2, &info) == 0, "%s", slfm_error());
    CHECK_INT(info.blocks, 2);
    CHECK_INT(info.blocks_unmeasured, 0);
    CHECK_INT(info.beads[0], 4);
    CHECK_INT(info.beads[1], 4);
    CHECK_INT(info.z_count[0], 30);
    const double rt = FWHM_PER_SIGMA * s_top[0] * vx, rtz = FWHM_PER_SIGMA * s_top[1] * vz;
    const double rb = FWHM_PER_SIGMA * s_bottom[0] * vx, rbz = FWHM_PER_SIGMA * s_bottom[1] * vz;
    CHECK_MSG(fabs(info.r_xy_um[0] / rt - 1) < 0.01, "%g vs %g", info.r_xy_um[0], rt);
    CHECK_MSG(fabs(info.r_z_um[1] / rbz - 1) < 0.01, "%g vs %g", info.r_z_um[1], rbz);
    const double dxy = W * vx, dz = 30 * vz;
    const double expect = 16 * dxy * dxy * dz / (rt * rt * rtz) + 16 * dxy * dxy * dz / (rb * rb * rbz);
    CHECK_MSG(fabs(info.content / expect - 1) < 0.03, "content %g vs %g", info.content, expect);
    CHECK_CLOSE(slfm_information_block(2, 3, 4, 0.5, 2), 16.0 * 24 / 0.5, 1e-12);
    double tp;
    CHECK(slfm_information_throughput(&info, 0.5, &tp) == 0);
    CHECK_CLOSE(tp, 2 * info.content, 1e-12);
    CHECK(slfm_information_throughput(&info, 0, &tp) != 0);
    /* Three blocks: the middle one holds no bead and adds nothing. */
    CHECK(slfm_information_content(v, D, H, W, &opt, 3, &info) == 0);
    CHECK_INT(info.blocks_unmeasured, 1);
    CHECK_INT(info.beads[1], 0);
    CHECK(info.r_xy_um[1] == 0);
    CHECK(slfm_information_content(v, D, H, W, &opt, 0, &info) != 0);
    CHECK(slfm_information_content(v, 5, H, W, &opt, 1, &info) != 0);
    free(v);
}

static void test_reprojection(void)
{
    enum { V = 3, P = 50 };
    float y[V * P], f[V * P];
    for (int i = 0; i < V * P; i++) {
        y[i] = (float)(1 + (i % 7));
        f[i] = 2 * y[i];
    }
    slfm_reprojection_result r;
    double per[V];
    CHECK(slfm_reprojection_error_arrays(f, y, V, P, false, &r, per) == 0);
    CHECK_CLOSE(r.error, 1.0, 1e-12); /* ||2y - y|| / ||y|| */
    CHECK_CLOSE(r.scale, 1.0, 0);
    double mean_sq = 0;
    for (int a = 0; a < V; a++)
        mean_sq += per[a] * per[a] / V;
    CHECK_CLOSE(sqrt(mean_sq), r.error, 1e-12);
    CHECK(slfm_reprojection_error_arrays(f, y, V, P, true, &r, NULL) == 0);
    CHECK_CLOSE(r.scale, 0.5, 1e-12);
    CHECK(r.error < 1e-7);
    /* Orthogonal residual: f = y + e with e orthogonal to y... e alternating in sign over a pair of
     * equal samples: the best scale is 1 and the error ||e|| / ||y||. */
    for (int i = 0; i < V * P; i++) {
        y[i] = 4;
        f[i] = 4 + (i % 2 ? 1.0f : -1.0f);
    }
    CHECK(slfm_reprojection_error_arrays(f, y, V, P, true, &r, NULL) == 0);
    CHECK_CLOSE(r.scale, 16.0 / 17.0, 1e-12); /* <f,y>/<f,f> = 16 / (16 + 1) */
    CHECK(slfm_reprojection_error_arrays(f, y, V, P, false, &r, NULL) == 0);
    CHECK_CLOSE(r.error, 0.25, 1e-12);
    float zero[V * P] = {0};
    CHECK(slfm_reprojection_error_arrays(f, zero, V, P, false, &r, NULL) != 0);
    f[3] = NAN;
    CHECK(slfm_reprojection_error_arrays(f, y, V, P, false, &r, NULL) != 0);
    CHECK(strstr(slfm_error(), "view 0 pixel 3") != NULL);
}

/* The least-squares scale: Y = a X + 0 gives s* = 1/a and back X exactly (so the PSNR cap and MS-SSIM 1); the
 * correlation is +-1 for a linear map and matches a direct two-pass computation on noise; an all-zero Y keeps
 * s* = 1 and corr 0; a NaN in Y is refused naming it. */
static void test_quality_scaled(void)
{
    enum { D = 12, H = 24, W = 20 };
    const size_t n = (size_t)D * H * W;
    float *x = alloc_f(n), *y = alloc_f(n), *s = alloc_f(n);
    fill_smooth(x, D, H, W, 3);
    for (size_t i = 0; i < n; i++)
        y[i] = 4 * x[i];
    slfm_scaled_quality q;
    CHECK(slfm_quality_scaled(x, y, D, H, W, s, &q) == 0);
    CHECK_CLOSE(q.scale, 0.25, 1e-12);
    CHECK_CLOSE(q.corr, 1.0, 1e-9);
    CHECK_CLOSE(q.ms_ssim, 1.0, 1e-9);
    CHECK(q.psnr == SLFM_PSNR_MAX_DB);
    for (size_t i = 0; i < n; i++)
        y[i] = -x[i];
    CHECK(slfm_quality_scaled(x, y, D, H, W, y, &q) == 0); /* in place */
    CHECK_CLOSE(q.scale, -1.0, 1e-12);
    CHECK_CLOSE(q.corr, -1.0, 1e-9);
    CHECK(y[7] == x[7]);
    /* Noise: the correlation and scale against two-pass sums. */
    slfm_rng r;
    slfm_rng_seed(&r, 11);
    for (size_t i = 0; i < n; i++)
        y[i] = (float)(0.5 * x[i] + 20 * slfm_rng_normal(&r));
    double mx = 0, my = 0;
    for (size_t i = 0; i < n; i++) {
        mx += x[i];
        my += y[i];
    }
    mx /= n;
    my /= n;
    double cxy = 0, cxx = 0, cyy = 0, pxy = 0, pyy = 0;
    for (size_t i = 0; i < n; i++) {
        cxy += (x[i] - mx) * (y[i] - my);
        cxx += (x[i] - mx) * (x[i] - mx);
        cyy += (y[i] - my) * (y[i] - my);
        pxy += (double)x[i] * y[i];
        pyy += (double)y[i] * y[i];
    }
    CHECK(slfm_quality_scaled(x, y, D, H, W, s, &q) == 0);
    CHECK_CLOSE(q.corr, cxy / sqrt(cxx * cyy), 1e-9);
    CHECK_CLOSE(q.scale, pxy / pyy, 1e-12);
    CHECK(q.corr > 0.3 && q.corr < 0.99);
    CHECK(q.ms_ssim < 0.99 && q.psnr < 40);
    memset(y, 0, n * sizeof(float));
    CHECK(slfm_quality_scaled(x, y, D, H, W, s, &q) == 0);
    CHECK(q.scale == 1.0 && q.corr == 0.0 && s[0] == 0.0f);
    y[5] = NAN;
    CHECK(slfm_quality_scaled(x, y, D, H, W, s, &q) != 0);
    CHECK(strstr(slfm_error(), "test volume") != NULL);
    free(x);
    free(y);
    free(s);
}

int main(void)
{
    test_pixel_errors();
    test_ssim_properties();
    test_ms_ssim_rules();
    test_gauss_fit();
    test_bead_fwhm();
    test_information();
    test_reprojection();
    test_quality_scaled();
    return check_exit();
}
