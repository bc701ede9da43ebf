/* Occupied depths for RL (recon/rl_extent.h): the pilot RL keeps the planes of a near-axial tube, the
 * empty half of the depth range is still skipped, RL over the modelled planes agrees with RL over all,
 * and blank or bad input gives the documented answer. The synthetic 49-view PSF of rl_test_util.h (31
 * planes, 15 x 15 measurement pixels per view: 65 x 65 volume pixels), so each case takes well under a
 * second. */
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/projector.h"
#include "recon/rl.h"
#include "recon/rl_extent.h"
#include "tests/check.h"
#include "tests/rl_test_util.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { ND = 31, MH = 15, VH = MH * 13 / 3, NV = 49 };

typedef struct {
    slfm_psf *psf;
    float truth[ND][VH][VH];
    float *meas; /* [NV][MH][MH] */
} tscene;

/* The truth, seen through the PSF: counts x 20000, background 20, Gaussian noise sigma 2, clamped at 0. */
static void observe(tscene *s, uint64_t seed)
{
    slfm_projector *pr;
    const slfm_projector_options po = {.height = VH, .width = VH, .mheight = MH, .mwidth = MH};
    CHECK(slfm_projector_create(s->psf, &po, &pr) == 0);
    int views[NV];
    for (int a = 0; a < NV; a++)
        views[a] = a;
    s->meas = malloc(sizeof(float) * NV * MH * MH);
    CHECK(slfm_projector_forward(pr, &s->truth[0][0][0], views, NV, s->meas) == 0);
    slfm_projector_free(pr);
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (size_t i = 0; i < (size_t)NV * MH * MH; i++) {
        slfm_rng g = slfm_rng_fork(&r, i);
        const float v = (s->meas[i] > 0 ? s->meas[i] : 0) * 20000.0f + 20.0f + 2.0f * (float)slfm_rng_normal(&g);
        s->meas[i] = v > 0 ? v : 0;
    }
}

static tscene *new_scene(void)
{
    const synth_psf_spec sp = {.scan = 3, .ndepths = ND, .radius = 26, .slope = 0.3, .sigma0 = 1.2,
                               .sigma_per_depth = 0.1};
    tscene *s = calloc(1, sizeof *s);
    s->psf = synth_psf(&sp);
    return s;
}

static void free_tscene(tscene *s)
{
    slfm_psf_free(s->psf);
    free(s->meas);
    free(s);
}

static void rl_options(slfm_rl_options *o, int iters)
{
    slfm_rl_options_default(o);
    o->iterations = iters;
    o->mheight = MH;
    o->mwidth = MH;
    o->background = 20;
}

/* RL over [first, first + count) (count 0: all) into vol [ND][VH][VH], the rest background. */
static void run_rl(const tscene *s, int iters, int first, int count, float *vol)
{
    slfm_rl_options o;
    rl_options(&o, iters);
    o.depth_first = first;
    o.depth_count = count;
    slfm_rl *rl;
    CHECK(slfm_rl_create(s->psf, &o, &rl) == 0);
    memset(vol, 0, sizeof(float) * ND * VH * VH);
    CHECK(slfm_rl_run(rl, s->meas, NULL, vol + (size_t)first * VH * VH, false, NULL, NULL) == 0);
    slfm_rl_free(rl);
}

static void print_extent(const char *what, const slfm_rl_extent *x, const double *votes, const double *measure)
{
    fprintf(stderr, "%s: votes %d..%d, pilot %d..%d (threshold %.3g, quartile %.3g, peak %.3g), modelled %d + %d of %d\n",
            what, x->votes_first, x->votes_last, x->pilot_first, x->pilot_last, x->pilot_threshold, x->pilot_quartile,
            x->pilot_peak, x->extent.first, x->extent.count, ND);
    if (votes && measure)
        for (int d = 0; d < ND; d++)
            fprintf(stderr, "  plane %2d: votes %3.0f, pilot measure %.3g\n", d, votes[d], measure[d]);
}

/* A tube running steeply in z (planes 17..30, 2 volume pixels (< 1 measurement pixel) of lateral travel)
 * beside three beads in planes 4..6: every plane of the tube and the beads is modelled (the votes alone
 * give each tube plane fewer than min_pixels votes and keep only planes 20..26), and RL over the
 * modelled planes agrees with RL over all of them, which puts next to no light in the skipped planes. */
static void test_near_axial_tube(void)
{
    tscene *s = new_scene();
    for (int z = 17; z < ND; z++) {
        const int y = 30 + (z - 17) / 5, x = 34 - (z - 17) / 5;
        s->truth[z][y][x] += 1.0f;
    }
    s->truth[4][12][15] = 1.0f;
    s->truth[5][50][20] = 0.8f;
    s->truth[6][20][52] = 0.9f;
    observe(s, 5);
    slfm_rl_options o;
    rl_options(&o, 5);
    slfm_rl_extent x;
    double votes[ND], measure[ND];
    CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, NULL, &x, measure, votes, NULL) == 0);
    print_extent("near-axial tube", &x, votes, measure);
    CHECK_INT(x.pilot_iterations, 1);
    CHECK(x.extent.first <= 4 && x.extent.first + x.extent.count == ND); /* beads and tube, margin included */
    CHECK(x.extent.signal_last >= 28);
    CHECK(x.pilot_seconds > 0);
    /* The votes alone, as before the pilot: recorded separately; the union is never narrower. */
    slfm_rl_extent_options xo;
    slfm_rl_extent_options_default(&xo);
    xo.pilot_iterations = -1;
    slfm_rl_extent v;
    CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, &xo, &v, NULL, NULL, NULL) == 0);
    CHECK_INT(v.pilot_iterations, 0);
    CHECK_INT(v.pilot_first, -1);
    CHECK_INT(v.votes_first, x.votes_first);
    CHECK_INT(v.votes_last, x.votes_last);
    CHECK(v.extent.count <= x.extent.count);
    fprintf(stderr, "near-axial tube, votes alone: modelled %d + %d\n", v.extent.first, v.extent.count);
    /* The pilot's range alone (no_votes): its planes plus the margin. */
    xo.pilot_iterations = 0;
    xo.no_votes = true;
    slfm_rl_extent pv;
    CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, &xo, &pv, NULL, NULL, NULL) == 0);
    CHECK_INT(pv.pilot_first, x.pilot_first);
    CHECK_INT(pv.extent.first, x.pilot_first - 2 > 0 ? x.pilot_first - 2 : 0);
    CHECK_INT(pv.extent.first + pv.extent.count - 1, x.pilot_last + 2 < ND - 1 ? x.pilot_last + 2 : ND - 1);
    /* RL (5 iterations) over the modelled planes against RL over all. */
    float *full = malloc(sizeof(float) * ND * VH * VH), *part = malloc(sizeof(float) * ND * VH * VH);
    run_rl(s, 5, 0, 0, full);
    run_rl(s, 5, x.extent.first, x.extent.count, part);
    slfm_ms_ssim_result m;
    slfm_ssim_options so = {.window = SLFM_SSIM_WINDOW_AUTO};
    CHECK(slfm_ms_ssim(full, part, ND, VH, VH, &so, &m) == 0);
    /* The votes' range alone, for comparison (not asserted: it documents the case the pilot is for). */
    float *vpart = malloc(sizeof(float) * ND * VH * VH);
    run_rl(s, 5, v.extent.first, v.extent.count, vpart);
    slfm_ms_ssim_result mv;
    CHECK(slfm_ms_ssim(full, vpart, ND, VH, VH, &so, &mv) == 0);
    free(vpart);
    fprintf(stderr, "near-axial tube: MS-SSIM against full RL: over the modelled planes %.4f, over the votes' alone %.4f\n",
            m.ms_ssim, mv.ms_ssim);
    CHECK(m.ms_ssim >= 0.99);
    CHECK(m.ms_ssim >= mv.ms_ssim);
    free(full);
    free(part);
    free_tscene(s);
}

/* Beads in planes 19..28 only: the empty near part of the range (planes 0..11) is skipped. The synthetic
 * PSF's focal plane 15 (every view's kernel the same) is where RL-1 piles noise: planes 14..16 look occupied. */
static void test_empty_half(void)
{
    tscene *s = new_scene();
    slfm_rng r;
    slfm_rng_seed(&r, 21);
    for (int b = 0; b < 12; b++) {
        const int z = 19 + (int)slfm_rng_below(&r, 10);
        const int y = 6 + (int)slfm_rng_below(&r, VH - 12), x = 6 + (int)slfm_rng_below(&r, VH - 12);
        s->truth[z][y][x] += (float)slfm_rng_range(&r, 0.5, 1.0);
    }
    observe(s, 9);
    slfm_rl_options o;
    rl_options(&o, 5);
    slfm_rl_extent x;
    double votes[ND], measure[ND];
    CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, NULL, &x, measure, votes, NULL) == 0);
    print_extent("beads in planes 19..28", &x, votes, measure);
    int zmin = ND, zmax = -1;
    for (int z = 0; z < ND; z++)
        for (int i = 0; i < VH * VH; i++)
            if ((&s->truth[z][0][0])[i] > 0) {
                zmin = z < zmin ? z : zmin;
                zmax = z > zmax ? z : zmax;
            }
    CHECK(x.extent.signal_first <= zmin && x.extent.signal_last >= zmax);
    CHECK(x.extent.first >= 12); /* planes 0..11 skipped */
    /* The metadata names both estimates. */
    json_t *j = slfm_rl_extent_json(&x, s->psf->z_um);
    CHECK(json_integer_value(json_object_get(j, "pilot_iterations")) == 1);
    CHECK(json_is_array(json_object_get(j, "pilot_um")));
    CHECK(json_real_value(json_array_get(json_object_get(j, "pilot_um"), 0)) == s->psf->z_um[x.pilot_first]);
    json_decref(j);
    free_tscene(s);
}

/* Blank frames: nothing is modelled. Bad options and sizes: a clear error. */
static void test_blank_and_bad(void)
{
    tscene *s = new_scene();
    s->meas = malloc(sizeof(float) * NV * MH * MH);
    slfm_rl_options o;
    rl_options(&o, 5);
    slfm_rl_extent x;
    /* The background alone (exactly: no trusted signal), and all zero. */
    const float level[2] = {20.0f, 0.0f};
    for (int k = 0; k < 2; k++) {
        for (int i = 0; i < NV * MH * MH; i++)
            s->meas[i] = level[k];
        CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, NULL, &x, NULL, NULL, NULL) == 0);
        CHECK_INT(x.extent.count, 0);
        CHECK_INT(x.extent.signal_first, -1);
        CHECK_INT(x.pilot_first, -1);
        CHECK_INT(x.votes_first, -1);
    }
    /* Background and noise only. */
    slfm_rng r;
    slfm_rng_seed(&r, 4);
    for (int i = 0; i < NV * MH * MH; i++)
        s->meas[i] = 20.0f + 2.0f * (float)slfm_rng_normal(&r);
    double votes[ND], measure[ND];
    CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, NULL, &x, measure, votes, NULL) == 0);
    print_extent("noise only", &x, votes, measure);
    CHECK_INT(x.votes_first, -1); /* the votes see no signal: empty, and no pilot is run */
    CHECK_INT(x.extent.count, 0);
    CHECK_INT(x.pilot_iterations, 0);
    /* NaN samples: distrusted by the pilot, neutral for the votes. */
    s->meas[3 * MH * MH + 7] = NAN;
    CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, NULL, &x, measure, votes, NULL) == 0);
    for (int d = 0; d < ND; d++)
        CHECK(isfinite(measure[d]));
    /* Bad options. */
    slfm_rl_extent_options xo;
    slfm_rl_extent_options_default(&xo);
    xo.plane_fraction = 1.5;
    CHECK(slfm_rl_extent_estimate(s->psf, &o, s->meas, &xo, &x, NULL, NULL, NULL) != 0);
    CHECK(strstr(slfm_error(), "plane_fraction 1.5") != NULL);
    free_tscene(s);
}

int main(void)
{
    test_near_axial_tube();
    test_empty_half();
    test_blank_and_bad();
    return check_exit();
}
