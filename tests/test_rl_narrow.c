/* RL over the occupied depths with the pilot's setup shared (recon/rl.h slfm_rl_narrow, recon/projector.h
 * slfm_projector_set_depths, recon/rl_extent.h slfm_rl_extent_continue): the narrowed objects give what
 * objects created for the sub-range give - bitwise where the FFT grid is the same (tolerance 0), to float
 * rounding where the sub-range's own grid is smaller (stated below) - full-depth RL is unchanged, one and
 * two threads agree bitwise, and what may not change is refused without harm. The synthetic 49-view PSF of
 * rl_test_util.h: 31 planes, 15 x 15 measurement pixels per view (65 x 65 volume pixels). */
#include "recon/error.h"
#include "recon/projector.h"
#include "recon/rl.h"
#include "recon/rl_extent.h"
#include "tests/check.h"
#include "tests/rl_test_util.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { ND = 31, MH = 15, VH = MH * 13 / 3, NV = 49, PLANE = VH * VH };

/* A constant kernel radius (every sub-range gets the full range's grid) or one growing beyond the focal
 * plane (a sub-range without the far planes gets a smaller grid). */
static slfm_psf *make_psf(bool growing)
{
    static int radii[ND];
    for (int d = 0; d < ND; d++)
        radii[d] = d <= ND / 2 ? 26 : 26 + 2 * (d - ND / 2);
    const synth_psf_spec sp = {.scan = 3, .ndepths = ND, .radius = 26, .radii = growing ? radii : NULL, .slope = 0.3,
                               .sigma0 = 1.2, .sigma_per_depth = 0.1};
    return synth_psf(&sp);
}

/* Beads in planes 9..21, seen through the PSF: counts x 20000, background 20, Gaussian noise sigma 2. */
static float *observe(const slfm_psf *psf, uint64_t seed)
{
    float *truth = calloc((size_t)ND * PLANE, sizeof(float)), *meas = malloc(sizeof(float) * NV * MH * MH);
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int b = 0; b < 12; b++) {
        const int z = 9 + (int)slfm_rng_below(&r, 13), y = 6 + (int)slfm_rng_below(&r, VH - 12);
        const int x = 6 + (int)slfm_rng_below(&r, VH - 12);
        truth[((size_t)z * VH + y) * VH + x] = (float)slfm_rng_range(&r, 0.5, 1.0);
    }
    slfm_projector *pr;
    const slfm_projector_options po = {.height = VH, .width = VH, .mheight = MH, .mwidth = MH};
    CHECK(slfm_projector_create(psf, &po, &pr) == 0);
    int views[NV];
    for (int a = 0; a < NV; a++)
        views[a] = a;
    CHECK(slfm_projector_forward(pr, truth, views, NV, meas) == 0);
    slfm_projector_free(pr);
    for (size_t i = 0; i < (size_t)NV * MH * MH; i++) {
        slfm_rng g = slfm_rng_fork(&r, i);
        const float v = (meas[i] > 0 ? meas[i] : 0) * 20000.0f + 20.0f + 2.0f * (float)slfm_rng_normal(&g);
        meas[i] = v > 0 ? v : 0;
    }
    free(truth);
    return meas;
}

static double max_abs_diff(const float *a, const float *b, size_t n, double *peak)
{
    double m = 0, p = 0;
    for (size_t i = 0; i < n; i++) {
        m = fmax(m, fabs((double)a[i] - b[i]));
        p = fmax(p, fabs((double)b[i]));
    }
    if (peak)
        *peak = p;
    return m;
}

static double l1_rel(const float *a, const float *b, size_t n)
{
    double d = 0, t = 0;
    for (size_t i = 0; i < n; i++) {
        d += fabs((double)a[i] - b[i]);
        t += fabs((double)b[i]);
    }
    return t > 0 ? d / t : d;
}

/* A projector planned over every depth and restricted to [8, 20) projects as one created for [8, 20). */
static void test_projector_window(bool growing)
{
    slfm_psf *psf = make_psf(growing);
    slfm_projector_options po = {.height = VH, .width = VH, .mheight = MH, .mwidth = MH};
    slfm_projector *all, *sub;
    CHECK(slfm_projector_create(psf, &po, &all) == 0);
    po.depth_first = 8;
    po.depth_count = 12;
    CHECK(slfm_projector_create(psf, &po, &sub) == 0);
    slfm_projector_stats sa, ss;
    slfm_projector_get_stats(all, &sa);
    slfm_projector_get_stats(sub, &ss);
    int gh, gw;
    CHECK(slfm_projector_grid(psf, &po, &gh, &gw) == 0);
    CHECK_INT(gh, ss.fft_h);
    CHECK_INT(gw, ss.fft_w);
    /* The case is what it says: the same grid, or a smaller one for the sub-range. */
    CHECK(growing ? ss.fft_h < sa.fft_h : ss.fft_h == sa.fft_h);
    CHECK(slfm_projector_set_depths(all, 8, 12) == 0);
    int f, c;
    slfm_projector_get_depths(all, &f, &c);
    CHECK_INT(f, 8);
    CHECK_INT(c, 12);

    float *vol = malloc(sizeof(float) * ND * PLANE), *m1 = malloc(sizeof(float) * NV * MH * MH);
    float *m2 = malloc(sizeof(float) * NV * MH * MH), *v1 = malloc(sizeof(float) * ND * PLANE);
    float *v2 = malloc(sizeof(float) * ND * PLANE);
    synth_volume(12, VH, VH, 30, 5, vol);
    const int views[] = {0, 3, 3, 17, 48};
    const int nv = 5;
    CHECK(slfm_projector_forward(all, vol, views, nv, m1) == 0);
    CHECK(slfm_projector_forward(sub, vol, views, nv, m2) == 0);
    double peak;
    const double df = max_abs_diff(m1, m2, (size_t)nv * MH * MH, &peak);
    CHECK(slfm_projector_backward(all, m2, views, nv, v1) == 0);
    CHECK(slfm_projector_backward(sub, m2, views, nv, v2) == 0);
    double vpeak;
    const double db = max_abs_diff(v1, v2, (size_t)12 * PLANE, &vpeak);
    fprintf(stderr, "projector window (%s grid %d vs %d): forward max diff %.3g of %.3g, backward %.3g of %.3g\n",
            growing ? "smaller" : "same", ss.fft_h, sa.fft_h, df, peak, db, vpeak);
    CHECK(peak > 0 && vpeak > 0);
    if (growing) {
        /* Other FFT sizes: float rounding of transforms over ~100 x 100 grids (~1e-7 relative per value). */
        CHECK_MSG(df <= 1e-5 * peak, "forward %g of %g", df, peak);
        CHECK_MSG(db <= 1e-5 * vpeak, "backward %g of %g", db, vpeak);
    } else {
        CHECK_MSG(df == 0, "forward %g", df);
        CHECK_MSG(db == 0, "backward %g", db);
    }
    /* Outside the created range: refused, the window unchanged. */
    CHECK(slfm_projector_set_depths(sub, 7, 3) != 0);
    CHECK(strstr(slfm_error(), "outside the created range 8..19") != NULL);
    CHECK(slfm_projector_set_depths(sub, 8, 13) != 0);
    slfm_projector_get_depths(sub, &f, &c);
    CHECK(f == 8 && c == 12);
    /* Back to the whole range: as before the restriction (the cached OTFs of the window reused). */
    slfm_projector *fresh;
    po.depth_first = 0;
    po.depth_count = 0;
    CHECK(slfm_projector_create(psf, &po, &fresh) == 0);
    CHECK(slfm_projector_set_depths(all, 0, 0) == 0);
    synth_volume(ND, VH, VH, 60, 6, vol);
    CHECK(slfm_projector_forward(all, vol, views, nv, m1) == 0);
    CHECK(slfm_projector_forward(fresh, vol, views, nv, m2) == 0);
    CHECK(max_abs_diff(m1, m2, (size_t)nv * MH * MH, NULL) == 0);
    free(vol);
    free(m1);
    free(m2);
    free(v1);
    free(v2);
    slfm_projector_free(all);
    slfm_projector_free(sub);
    slfm_projector_free(fresh);
    slfm_psf_free(psf);
}

static void rl_options(slfm_rl_options *o, int iters, int threads)
{
    slfm_rl_options_default(o);
    o->iterations = iters;
    o->mheight = MH;
    o->mwidth = MH;
    o->background = 20;
    o->threads = threads;
}

/* The skip path: votes and a 1-iteration pilot over every depth, then RL over the modelled depths from
 * the pilot's volume for the other iterations, continued per mode. vol [ND][VH][VH] (unmodelled planes 0). */
typedef struct {
    slfm_rl_extent ex;
    slfm_rl_report rep;
    double nll_last; /* the report's arrays live in the freed object: copied */
    bool shared;
    int planned_first, planned_count;
} skip_run;

static void run_skip(const slfm_psf *psf, const float *meas, int iters, int threads, slfm_rl_continue_mode mode,
                     const slfm_rl_options *override, float *vol, skip_run *out)
{
    slfm_rl_options o;
    rl_options(&o, iters, threads);
    float *pilot = malloc(sizeof(float) * ND * PLANE);
    slfm_rl *prl = NULL, *rl = NULL;
    memset(out, 0, sizeof *out);
    CHECK(slfm_rl_extent_estimate_keep(psf, &o, meas, NULL, &out->ex, NULL, NULL, pilot, &prl) == 0);
    CHECK(prl != NULL);
    CHECK_INT(out->ex.pilot_iterations, 1);
    CHECK(out->ex.extent.count > 0 && out->ex.extent.count < ND);
    if (override)
        o = *override;
    o.depth_first = out->ex.extent.first;
    o.depth_count = out->ex.extent.count;
    o.iterations = iters - 1;
    CHECK(slfm_rl_extent_continue(psf, &prl, &o, mode, &rl, &out->shared) == 0);
    CHECK(prl == NULL);
    slfm_rl_plan plan;
    slfm_rl_planned(rl, &plan);
    out->planned_first = plan.depth_first;
    out->planned_count = plan.depth_count;
    int d, h, w;
    slfm_rl_geometry(rl, &d, &h, &w);
    CHECK(d == o.depth_count && h == VH && w == VH);
    memset(vol, 0, sizeof(float) * ND * PLANE);
    float *dst = vol + (size_t)o.depth_first * PLANE;
    memcpy(dst, pilot + (size_t)o.depth_first * PLANE, sizeof(float) * (size_t)o.depth_count * PLANE);
    CHECK(slfm_rl_run(rl, meas, NULL, dst, true, NULL, &out->rep) == 0);
    CHECK_INT(out->rep.iterations, iters - 1);
    out->nll_last = out->rep.iterations ? out->rep.nll[out->rep.iterations - 1] : 0;
    slfm_rl_free(rl);
    free(pilot);
}

/* Shared against fresh setup, on both PSFs; 1 against 2 threads on the shared path. */
static void test_shared_equals_fresh(bool growing)
{
    slfm_psf *psf = make_psf(growing);
    float *meas = observe(psf, 17);
    float *a = malloc(sizeof(float) * ND * PLANE), *b = malloc(sizeof(float) * ND * PLANE);
    skip_run ra, rb;
    run_skip(psf, meas, 4, 1, SLFM_RL_CONTINUE_SHARED, NULL, a, &ra);
    run_skip(psf, meas, 4, 1, SLFM_RL_CONTINUE_FRESH, NULL, b, &rb);
    CHECK(ra.shared && !rb.shared);
    CHECK(ra.planned_first == 0 && ra.planned_count == ND);                      /* the pilot's object */
    CHECK(rb.planned_first == rb.ex.extent.first && rb.planned_count == rb.ex.extent.count); /* a new one */
    CHECK(ra.ex.extent.first == rb.ex.extent.first && ra.ex.extent.count == rb.ex.extent.count);
    double peak;
    const double diff = max_abs_diff(a, b, (size_t)ND * PLANE, &peak);
    fprintf(stderr, "shared vs fresh setup (%s grid), planes %d + %d: max diff %.3g of %.3g; nll %.9g vs %.9g\n",
            growing ? "smaller" : "same", ra.ex.extent.first, ra.ex.extent.count, diff, peak,
            ra.nll_last, rb.nll_last);
    CHECK(peak > 0);
    if (growing) {
        /* The fresh object's smaller FFT grid rounds differently (the projectors agree to ~1e-7 of the peak,
         * test_projector_window), and RL on noisy sparse beads amplifies rounding a lot: a 1e-6 relative
         * perturbation of the data moves this volume by ~0.6 % (L1) after one iteration. The reference is
         * measured here; the bound is 5 times it (measured 1.2 % against 0.8 % after 3 iterations), and the
         * likelihood agrees to 1e-4 (measured 1e-5). */
        float *p = malloc(sizeof(float) * NV * MH * MH), *c = malloc(sizeof(float) * ND * PLANE);
        slfm_rng r;
        slfm_rng_seed(&r, 3);
        for (int i = 0; i < NV * MH * MH; i++)
            p[i] = meas[i] * (float)(1 + 1e-6 * slfm_rng_normal(&r));
        skip_run rp;
        run_skip(psf, p, 4, 1, SLFM_RL_CONTINUE_FRESH, NULL, c, &rp);
        const double l1 = l1_rel(a, b, (size_t)ND * PLANE), l1p = l1_rel(c, b, (size_t)ND * PLANE);
        fprintf(stderr, "  L1 relative: shared vs fresh %.3g, fresh on 1e-6-perturbed data vs fresh %.3g\n", l1, l1p);
        CHECK(l1p > 0);
        CHECK_MSG(l1 <= 5 * l1p && l1 <= 0.05, "L1 %g against the perturbation's %g", l1, l1p);
        CHECK_CLOSE(ra.nll_last / rb.nll_last, 1.0, 1e-4);
        free(p);
        free(c);
    } else {
        CHECK_MSG(diff == 0, "shared and fresh setup differ by %g (same grid: expected bitwise equal)", diff);
        CHECK(ra.nll_last == rb.nll_last);
    }
    CHECK(ra.rep.initial_value == rb.rep.initial_value || growing);
    /* Auto: the same grid -> shared; a smaller one -> whichever the cost rule picks (3 iterations repay a
     * new setup when the area ratio exceeds 1 + 2/3): its result is that path's. */
    float *c = malloc(sizeof(float) * ND * PLANE);
    skip_run rc;
    run_skip(psf, meas, 4, 1, SLFM_RL_CONTINUE_AUTO, NULL, c, &rc);
    if (!growing)
        CHECK(rc.shared);
    CHECK_MSG(max_abs_diff(c, rc.shared ? a : b, (size_t)ND * PLANE, NULL) == 0, "auto (shared %d)", rc.shared);
    /* Two threads: the projector and RL's reductions are independent of the thread count (tolerance 0). */
    skip_run r2;
    run_skip(psf, meas, 4, 2, SLFM_RL_CONTINUE_SHARED, NULL, c, &r2);
    const double d2 = max_abs_diff(a, c, (size_t)ND * PLANE, NULL);
    fprintf(stderr, "shared setup, 1 vs 2 threads (%s grid): max diff %.3g\n", growing ? "smaller" : "same", d2);
    CHECK_MSG(d2 == 0, "1 vs 2 threads differ by %g", d2);
    free(c);
    free(a);
    free(b);
    free(meas);
    slfm_psf_free(psf);
}

/* The narrowed object against a new one when the selection changes (max_views: fewer views keep their
 * sensitivities' slices, more views recompute them) and with DAO switched on: bitwise equal (same grid). */
static void test_narrow_options(void)
{
    slfm_psf *psf = make_psf(false);
    float *meas = observe(psf, 23);
    float *a = malloc(sizeof(float) * ND * PLANE), *b = malloc(sizeof(float) * ND * PLANE);
    struct {
        int pilot_views, views;
        bool dao;
    } cases[] = {{0, 25, false}, {25, 0, false}, {0, 0, true}};
    for (size_t c = 0; c < sizeof cases / sizeof *cases; c++) {
        slfm_rl_options o;
        rl_options(&o, 4, 1);
        o.max_views = cases[c].pilot_views;
        slfm_rl *pilot = NULL, *narrowed = NULL, *fresh = NULL;
        CHECK(slfm_rl_create(psf, &o, &pilot) == 0);
        float *pv = malloc(sizeof(float) * ND * PLANE);
        CHECK(slfm_rl_run(pilot, meas, NULL, pv, false, NULL, NULL) == 0);
        slfm_rl_options n = o;
        n.max_views = cases[c].views;
        n.dao = cases[c].dao;
        n.dao_first_iteration = 1;
        n.depth_first = 6;
        n.depth_count = 19;
        n.iterations = 3;
        CHECK(slfm_rl_narrow(pilot, &n) == 0);
        narrowed = pilot;
        CHECK(slfm_rl_create(psf, &n, &fresh) == 0);
        CHECK_INT(slfm_rl_views_used(narrowed), slfm_rl_views_used(fresh));
        for (int k = 0; k < slfm_rl_views_used(fresh); k++) {
            double w1, w2;
            CHECK_INT(slfm_rl_view(narrowed, k, &w1), slfm_rl_view(fresh, k, &w2));
            CHECK(w1 == w2);
        }
        CHECK((slfm_rl_dao(narrowed) != NULL) == cases[c].dao);
        memcpy(a, pv + 6 * PLANE, sizeof(float) * 19 * PLANE);
        memcpy(b, pv + 6 * PLANE, sizeof(float) * 19 * PLANE);
        slfm_rl_report r1, r2;
        CHECK(slfm_rl_run(narrowed, meas, NULL, a, true, NULL, &r1) == 0);
        CHECK(slfm_rl_run(fresh, meas, NULL, b, true, NULL, &r2) == 0);
        const double diff = max_abs_diff(a, b, (size_t)19 * PLANE, NULL);
        fprintf(stderr, "narrow (views %d -> %d, dao %d): %d views, max diff %.3g\n", cases[c].pilot_views,
                cases[c].views, cases[c].dao, slfm_rl_views_used(fresh), diff);
        CHECK_MSG(diff == 0, "case %zu: %g", c, diff);
        CHECK_INT(r1.iterations, 3);
        free(pv);
        slfm_rl_free(narrowed);
        slfm_rl_free(fresh);
    }
    free(a);
    free(b);
    free(meas);
    slfm_psf_free(psf);
}

/* Full-depth RL is unchanged: an object narrowed to the range it was planned for (after a run) gives the
 * volume of a new object; what cannot change is refused, and the object still runs as before. */
static void test_full_depth_and_refusals(void)
{
    slfm_psf *psf = make_psf(false);
    float *meas = observe(psf, 29);
    float *a = malloc(sizeof(float) * ND * PLANE), *b = malloc(sizeof(float) * ND * PLANE);
    slfm_rl_options o;
    rl_options(&o, 3, 1);
    slfm_rl *rl, *ref;
    CHECK(slfm_rl_create(psf, &o, &rl) == 0);
    CHECK(slfm_rl_create(psf, &o, &ref) == 0);
    CHECK(slfm_rl_run(rl, meas, NULL, a, false, NULL, NULL) == 0);
    CHECK(slfm_rl_run(ref, meas, NULL, b, false, NULL, NULL) == 0);
    CHECK(max_abs_diff(a, b, (size_t)ND * PLANE, NULL) == 0);
    slfm_rl_options n = o;
    n.depth_first = 10;
    n.depth_count = 5;
    CHECK(slfm_rl_narrow(rl, &n) == 0);
    CHECK(slfm_rl_narrow(rl, &o) == 0); /* back to every depth */
    CHECK(slfm_rl_run(rl, meas, NULL, a, false, NULL, NULL) == 0);
    CHECK_MSG(max_abs_diff(a, b, (size_t)ND * PLANE, NULL) == 0, "full depth after narrowing");
    /* Refused: a planned setting, depths outside the plan. */
    slfm_rl_options bad = o;
    bad.variant = SLFM_RL_SIMULTANEOUS;
    CHECK(slfm_rl_narrow(rl, &bad) != 0);
    CHECK(strstr(slfm_error(), "variant") != NULL);
    bad = o;
    bad.margin = 3;
    CHECK(slfm_rl_narrow(rl, &bad) != 0);
    slfm_rl *sub;
    n.depth_first = 10;
    n.depth_count = 10;
    CHECK(slfm_rl_create(psf, &n, &sub) == 0);
    bad = n;
    bad.depth_first = 9;
    CHECK(slfm_rl_narrow(sub, &bad) != 0);
    CHECK(strstr(slfm_error(), "outside the planned 10..19") != NULL);
    bad = n;
    bad.iterations = -1;
    CHECK(slfm_rl_narrow(sub, &bad) != 0);
    int d, h, w;
    slfm_rl_geometry(sub, &d, &h, &w);
    CHECK_INT(d, 10);
    /* After the refusals: still the old object. */
    CHECK(slfm_rl_run(rl, meas, NULL, a, false, NULL, NULL) == 0);
    CHECK(max_abs_diff(a, b, (size_t)ND * PLANE, NULL) == 0);
    /* The continuation without a pilot object: a new one. */
    slfm_rl *cont = NULL, *none = NULL;
    bool shared = true;
    CHECK(slfm_rl_extent_continue(psf, &none, &n, SLFM_RL_CONTINUE_AUTO, &cont, &shared) == 0);
    CHECK(cont != NULL && !shared);
    CHECK(slfm_rl_extent_continue(psf, NULL, &n, (slfm_rl_continue_mode)7, &none, NULL) != 0);
    slfm_rl_free(cont);
    slfm_rl_free(sub);
    slfm_rl_free(rl);
    slfm_rl_free(ref);
    free(a);
    free(b);
    free(meas);
    slfm_psf_free(psf);
}

int main(void)
{
    test_projector_window(false);
    test_projector_window(true);
    test_shared_equals_fresh(false);
    test_shared_equals_fresh(true);
    test_narrow_options();
    test_full_depth_and_refusals();
    return check_exit();
}
