/* Simulated samples: determinism (same seed -> identical bytes, whatever the thread count), geometry of
 * beads, shells, tubes and points against analytic volumes, the Gaussian blur's moments, and the
 * scaling of object counts with the volume. */
#include "recon/error.h"
#include "sim/aberration.h"
#include "sim/sample.h"
#include "tests/check.h"

#include <omp.h>
#include <string.h>

static const slfm_volume_geometry geo = {.depth = 21, .height = 64, .width = 64, .pixel_um = 0.1221, .z_step_um = 0.2};

static double voxel_volume(const slfm_volume_geometry *g) { return g->pixel_um * g->pixel_um * g->z_step_um; }

static double raster_sum(const slfm_object *o, float **keep)
{
    slfm_object_list l = {0};
    CHECK(slfm_object_list_push(&l, o) == 0);
    size_t n = (size_t)geo.depth * geo.height * geo.width;
    float *v = calloc(n, sizeof(float));
    CHECK(slfm_rasterize(&l, &geo, v) == 0);
    double s = 0;
    for (size_t i = 0; i < n; i++)
        s += v[i];
    slfm_object_list_free(&l);
    if (keep)
        *keep = v;
    else
        free(v);
    return s;
}

static size_t at(int z, int y, int x) { return ((size_t)z * geo.height + y) * geo.width + x; }

static void test_geometry(void)
{
    /* Spheres of several radii at sub-voxel positions: rasterised volume vs 4/3 pi r^3. */
    const double radii[] = {0.15, 0.3, 0.8, 1.5};
    for (int k = 0; k < 4; k++) {
        slfm_object o = {.kind = SLFM_OBJ_SPHERE, .intensity = 2, .centre = {2.03, 3.91, 4.07}, .radius = radii[k]};
        double vol = raster_sum(&o, NULL) / 2 * voxel_volume(&geo);
        double expect = 4.0 / 3 * M_PI * pow(radii[k], 3);
        CHECK_MSG(fabs(vol / expect - 1) < (radii[k] < 0.2 ? 0.04 : 0.015), "sphere r=%g: %g vs %g um^3", radii[k],
                  vol, expect);
    }
    /* A shell is hollow and has the shell's volume. */
    slfm_object sh = {.kind = SLFM_OBJ_SHELL, .intensity = 1, .centre = {2.0, 3.9, 3.9}, .radius = 1.6, .inner_radius = 1.1};
    float *v;
    double vol = raster_sum(&sh, &v) * voxel_volume(&geo);
    double expect = 4.0 / 3 * M_PI * (pow(1.6, 3) - pow(1.1, 3));
    CHECK_MSG(fabs(vol / expect - 1) < 0.02, "shell: %g vs %g um^3", vol, expect);
    CHECK(v[at(10, 32, 32)] == 0);                 /* centre (2.0, 3.9, 3.9) um ~ voxel (10, 32, 32) */
    CHECK(v[at(10, 32, 32 + 11)] == 1.0f);          /* 1.35 um from the centre, inside the wall */
    CHECK(v[at(10, 32, 32 + 6)] == 0);              /* 0.74 um: inside the cavity */
    free(v);
    /* A straight tube (collinear control points): pi rho^2 L + the two hemispherical caps. */
    slfm_object tb = {.kind = SLFM_OBJ_TUBE, .intensity = 3, .radius = 0.3,
                      .ctrl = {{1.0, 1.5, 1.2}, {2.0, 4.0, 4.0}, {3.0, 6.5, 6.8}}};
    double L = sqrt(4.0 + 25.0 + 5.6 * 5.6);
    vol = raster_sum(&tb, &v) / 3 * voxel_volume(&geo);
    expect = M_PI * 0.09 * L + 4.0 / 3 * M_PI * 0.027;
    CHECK_MSG(fabs(vol / expect - 1) < 0.03, "tube: %g vs %g um^3", vol, expect);
    CHECK(v[at(10, 33, 33)] == 3.0f);   /* (2.0, 4.03, 4.03): on the axis */
    CHECK(v[at(10, 10, 50)] == 0);      /* far away */
    free(v);
    /* A point puts its intensity into one voxel. */
    slfm_object pt = {.kind = SLFM_OBJ_POINT, .intensity = 7, .centre = {1.01, 2.0, 3.0}};
    CHECK_CLOSE(raster_sum(&pt, &v), 7, 0);
    CHECK(v[at(5, 16, 25)] == 7.0f);
    free(v);
}

static void test_blur(void)
{
    enum { D = 31, H = 41, W = 43 };
    float *v = calloc((size_t)D * H * W, sizeof(float));
    v[(15 * H + 20) * W + 21] = 1;
    const double sigma[3] = {1.5, 2.0, 2.5};
    CHECK(slfm_gaussian_blur3d(v, D, H, W, sigma) == 0);
    double s = 0, m2[3] = {0, 0, 0};
    for (int z = 0; z < D; z++)
        for (int y = 0; y < H; y++)
            for (int x = 0; x < W; x++) {
                double a = v[(z * H + y) * W + x];
                s += a;
                m2[0] += a * (z - 15) * (z - 15);
                m2[1] += a * (y - 20) * (y - 20);
                m2[2] += a * (x - 21) * (x - 21);
            }
    CHECK_CLOSE(s, 1, 1e-5);
    for (int k = 0; k < 3; k++)
        CHECK_MSG(fabs(m2[k] / s / (sigma[k] * sigma[k]) - 1) < 0.01, "axis %d variance %g vs %g", k, m2[k] / s,
                  sigma[k] * sigma[k]);
    const double bad[3] = {-1, 0, 0};
    CHECK(slfm_gaussian_blur3d(v, D, H, W, bad) != 0);
    free(v);
}

static float *make(slfm_sample_kind kind, uint64_t seed, int threads, json_t **meta)
{
    slfm_sample_options o;
    slfm_sample_options_default(&o);
    o.kind = kind;
    o.seed = seed;
    o.density_scale = 30; /* a dense sample in a small volume */
    float *v = malloc(sizeof(float) * geo.depth * geo.height * geo.width);
    const int saved = omp_get_max_threads();
    omp_set_num_threads(threads);
    CHECK_MSG(slfm_sample_generate(&o, &geo, v, meta) == 0, "%s", slfm_error());
    omp_set_num_threads(saved);
    return v;
}

static void test_determinism(void)
{
    const size_t bytes = sizeof(float) * geo.depth * geo.height * geo.width;
    for (int k = 0; k < 4; k++) {
        json_t *meta;
        float *a = make((slfm_sample_kind)k, 5, 1, &meta), *b = make((slfm_sample_kind)k, 5, 2, NULL),
              *c = make((slfm_sample_kind)k, 6, 2, NULL);
        CHECK_MSG(memcmp(a, b, bytes) == 0, "%s: thread count changes the sample", slfm_sample_kind_name(k));
        CHECK_MSG(memcmp(a, c, bytes) != 0, "%s: the seed does not matter", slfm_sample_kind_name(k));
        double s = 0;
        for (size_t i = 0; i < bytes / sizeof(float); i++)
            s += a[i];
        CHECK_MSG(s > 0, "%s: empty sample", slfm_sample_kind_name(k));
        CHECK(json_is_object(meta));
        json_t *counts = json_object_get(meta, "counts");
        if (k == SLFM_SAMPLE_BUBTUB) {
            CHECK(json_integer_value(json_object_get(counts, "tubes")) >= 1);
            CHECK(json_integer_value(json_object_get(counts, "bubbles")) >= 1);
            CHECK(json_integer_value(json_object_get(counts, "beads")) >= 1);
        }
        if (k == SLFM_SAMPLE_BEADS) {
            /* 3000 per 1.19e6 um^3, times the density scale 30, rounded stochastically. */
            double volume = geo.depth * geo.z_step_um * pow(geo.height * geo.pixel_um, 2);
            double expect = 3000 * 30 * volume / ((1989 * 0.1221) * (1989 * 0.1221) * (101 * 0.2));
            long long n = json_integer_value(json_object_get(counts, "beads"));
            CHECK_MSG(fabs(n - expect) <= 1, "beads %lld, expected %g", n, expect);
        }
        json_decref(meta);
        free(a);
        free(b);
        free(c);
    }
    slfm_sample_kind kind;
    CHECK(slfm_sample_kind_parse("bubtub", &kind) == 0 && kind == SLFM_SAMPLE_BUBTUB);
    CHECK(slfm_sample_kind_parse("cells", &kind) != 0);
    CHECK(strstr(slfm_error(), "cells") != NULL);
}

/* Mean intensity per plane of dense beads (radius 0.6 um, 3 planes), summed over a few seeds. */
static void plane_profile(double overhang, double *profile, double *volume_um3, long long *beads)
{
    slfm_sample_options o;
    slfm_sample_options_default(&o);
    o.kind = SLFM_SAMPLE_BEADS;
    o.bead_radius_um = 0.6;
    o.density_scale = 4000;
    o.depth_overhang_um = overhang;
    const size_t plane = (size_t)geo.height * geo.width;
    float *v = malloc(sizeof(float) * geo.depth * plane);
    memset(profile, 0, sizeof(double) * geo.depth);
    *beads = 0;
    for (int seed = 1; seed <= 3; seed++) {
        o.seed = (uint64_t)seed;
        json_t *meta;
        CHECK_MSG(slfm_sample_generate(&o, &geo, v, &meta) == 0, "%s", slfm_error());
        for (int z = 0; z < geo.depth; z++)
            for (size_t i = 0; i < plane; i++)
                profile[z] += v[z * plane + i] / (double)plane;
        *volume_um3 = json_real_value(json_object_get(meta, "volume_um3"));
        *beads += json_integer_value(json_object_get(json_object_get(meta, "counts"), "beads"));
        CHECK_CLOSE(json_real_value(json_object_get(meta, "depth_overhang_um")), overhang, 0);
        json_decref(meta);
    }
    free(v);
}

static void test_depth_overhang(void)
{
    /* Without an overhang a plane at the end of the range is covered only by the beads whose centres lie
     * inside: about (0.6 + 0.1) / 1.2 of the middle's coverage. With one of at least the radius the ends
     * are as dense as the middle, and the middle (and the volume's meaning) is unchanged. */
    double none[21], over[21], vol_none, vol_over;
    long long n_none, n_over;
    plane_profile(0, none, &vol_none, &n_none);
    plane_profile(1.0, over, &vol_over, &n_over);
    double mid_none = 0, mid_over = 0;
    for (int z = 8; z <= 12; z++)
        mid_none += none[z] / 5, mid_over += over[z] / 5;
    const int last = geo.depth - 1;
    for (int e = 0; e < 2; e++) {
        const int z = e ? last : 0;
        CHECK_MSG(none[z] / mid_none > 0.45 && none[z] / mid_none < 0.72, "no overhang: end plane %d at %.3f of the middle",
                  z, none[z] / mid_none);
        CHECK_MSG(over[z] / mid_over > 0.88 && over[z] / mid_over < 1.12, "overhang 1 um: end plane %d at %.3f of the middle",
                  z, over[z] / mid_over);
    }
    CHECK_MSG(fabs(mid_over / mid_none - 1) < 0.08, "the middle's density changed: %.3f", mid_over / mid_none);
    CHECK_CLOSE(vol_over, vol_none, 1e-9 * vol_none);
    /* Counts scale with the placement box: (4.2 + 2) / 4.2 um deep. */
    CHECK_MSG(fabs(n_over / (double)n_none - 6.2 / 4.2) < 0.03, "beads %lld with the overhang, %lld without", n_over,
              n_none);
    slfm_sample_options o;
    slfm_sample_options_default(&o);
    float *v = malloc(sizeof(float) * geo.depth * geo.height * geo.width);
    const double bad[] = {-1, NAN, 1e4};
    for (int k = 0; k < 3; k++) {
        o.depth_overhang_um = bad[k];
        CHECK(slfm_sample_generate(&o, &geo, v, NULL) != 0);
        CHECK_MSG(strstr(slfm_error(), "overhang") != NULL, "%s", slfm_error());
    }
    free(v);
}

/* bubtub's blur range: the blur is drawn from its own stream, so the same seed with s fixed to 0 gives the
 * unblurred objects, and blurring those by s's sigma gives the volume drawn with s; the default range is
 * the seed's 0.5..3 (old training data stay what they were); bad ranges are refused by name. */
static void test_bubtub_blur_range(void)
{
    const size_t n = (size_t)geo.depth * geo.height * geo.width;
    float *sharp = malloc(sizeof(float) * n), *blurred = malloc(sizeof(float) * n), *dflt = malloc(sizeof(float) * n);
    slfm_sample_options o;
    slfm_sample_options_default(&o);
    CHECK_CLOSE(o.bubtub_blur_lo, 0.5, 0);
    CHECK_CLOSE(o.bubtub_blur_hi, 3, 0);
    o.kind = SLFM_SAMPLE_BUBTUB;
    o.seed = 41;
    json_t *meta;
    CHECK_MSG(slfm_sample_generate(&o, &geo, dflt, &meta) == 0, "%s", slfm_error());
    const double s_default = json_real_value(json_array_get(json_object_get(meta, "blur_sigma_um"), 1)) / 0.1221;
    CHECK_MSG(s_default >= 0.5 && s_default <= 3, "default blur factor %g", s_default);
    json_decref(meta);
    o.bubtub_blur_lo = o.bubtub_blur_hi = 0;
    CHECK_MSG(slfm_sample_generate(&o, &geo, sharp, &meta) == 0, "%s", slfm_error());
    CHECK_CLOSE(json_real_value(json_array_get(json_object_get(meta, "blur_sigma_um"), 2)), 0, 0);
    json_decref(meta);
    /* The default draw, reproduced from the sharp volume. */
    o.bubtub_blur_lo = o.bubtub_blur_hi = s_default;
    CHECK_MSG(slfm_sample_generate(&o, &geo, blurred, NULL) == 0, "%s", slfm_error());
    double max_diff = 0, peak_sharp = 0, peak_blurred = 0;
    for (size_t i = 0; i < n; i++) {
        max_diff = fmax(max_diff, fabs(blurred[i] - dflt[i]));
        peak_blurred = fmax(peak_blurred, dflt[i]);
        peak_sharp = fmax(peak_sharp, sharp[i]);
    }
    CHECK_MSG(max_diff <= 1e-4 * peak_blurred, "blur factor %g given as a range of one: %g from the default draw",
              s_default, max_diff);
    CHECK_MSG(peak_sharp > 1.5 * peak_blurred, "unblurred peak %g, blurred %g", peak_sharp, peak_blurred);
    const double sigma_vox[3] = {s_default * 0.1 / geo.z_step_um, s_default, s_default};
    CHECK(slfm_gaussian_blur3d(sharp, geo.depth, geo.height, geo.width, sigma_vox) == 0);
    max_diff = 0;
    for (size_t i = 0; i < n; i++)
        max_diff = fmax(max_diff, fabs(sharp[i] - dflt[i]));
    CHECK_MSG(max_diff <= 1e-4 * peak_blurred, "the sharp volume blurred by s %g: %g from the drawn one", s_default,
              max_diff);
    const double bad[][2] = {{-0.1, 1}, {2, 1}, {0, 11}, {NAN, 1}, {0, NAN}};
    for (int k = 0; k < 5; k++) {
        o.bubtub_blur_lo = bad[k][0];
        o.bubtub_blur_hi = bad[k][1];
        CHECK(slfm_sample_generate(&o, &geo, sharp, NULL) != 0);
        CHECK_MSG(strstr(slfm_error(), "blur range") != NULL, "%s", slfm_error());
    }
    free(sharp);
    free(blurred);
    free(dflt);
}

static void test_aberration(void)
{
    double z[SLFM_ZERNIKE_MAX + 1], z2[SLFM_ZERNIKE_MAX + 1];
    CHECK(slfm_aberration_random(0.15, 7, z) == 0);
    CHECK(slfm_aberration_random(0.15, 7, z2) == 0);
    CHECK(memcmp(z, z2, sizeof z) == 0);
    CHECK_CLOSE(slfm_aberration_rms(z), 0.15, 1e-12);
    for (int j = 1; j <= SLFM_ZERNIKE_MAX; j++)
        CHECK((z[j] != 0) == (j >= SLFM_ABERRATION_FIRST_NOLL && j <= SLFM_ABERRATION_LAST_NOLL));
    CHECK(slfm_aberration_random(0.15, 8, z2) == 0 && memcmp(z, z2, sizeof z) != 0);
    CHECK_INT(slfm_zernike_noll_order(1), 0);
    CHECK_INT(slfm_zernike_noll_order(3), 1);
    CHECK_INT(slfm_zernike_noll_order(6), 2);
    CHECK_INT(slfm_zernike_noll_order(11), 4);
    CHECK_INT(slfm_zernike_noll_order(16), 5);
    CHECK(slfm_aberration_random(-1, 7, z) != 0);
    json_t *j = slfm_aberration_to_json(z2);
    CHECK_INT(json_object_size(json_object_get(j, "noll")), 11);
    json_decref(j);
}

int main(void)
{
    test_aberration();
    test_geometry();
    test_blur();
    test_determinism();
    test_depth_overhang();
    test_bubtub_blur_range();
    return check_exit();
}
