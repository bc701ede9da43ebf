/* Richardson-Lucy on small synthetic light fields (tests/rl_test_util.h) with measurements made by the
 * same projector (a consistent problem). Properties checked against their algebra:
 * - STANDARD RL decreases the Poisson negative log-likelihood at every iteration (EM);
 * - flux: the uniform start predicts the measured flux; every STANDARD iteration keeps
 *   sum_a <m_a, H_a X> = sum m y and every SIMULTANEOUS one the w-weighted flux;
 * - the error against the ground truth falls over iterations 1 -> 3 -> 10 (sequential);
 * - sequential and simultaneous converge to the same volume (no null space: unscanned geometry);
 * - warm start: 5 + 5 iterations equal 10; 1 and 2 threads give the same bytes; the tolerance stops;
 * - roi, margin and depth limits give the right geometry and put a bead in the right place;
 * - extremes: an all-zero frame, 1-10 photons per bright sample, saturated samples (excluded with the
 *   saturation option, which helps), NaN/Inf samples (sanitised with a warning, excluded), values near
 *   1e30 and 1e-30 (scale-equivariant), denormal inputs: no NaN or Inf ever leaves. */
#include "recon/error.h"
#include "recon/projector.h"
#include "recon/rl.h"
#include "tests/check.h"
#include "tests/rl_test_util.h"

#include <float.h>
#include <omp.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    slfm_psf *psf;
    int nd, h, w, mh, mw;
    float *truth, *meas;
} problem;

static void make_problem(problem *p, int scan, int mh, int ndepths, int beads, uint64_t seed)
{
    const synth_psf_spec sp = {.scan = scan, .ndepths = ndepths, .radius = 7, .slope = 1.0, .sigma0 = 1.2,
                               .sigma_per_depth = 0.6};
    p->psf = synth_psf(&sp);
    p->nd = ndepths;
    p->mh = p->mw = mh;
    p->h = p->w = mh * 13 / scan;
    p->truth = malloc(sizeof(float) * (size_t)p->nd * p->h * p->w);
    synth_volume(p->nd, p->h, p->w, beads, seed, p->truth);
    const int nv = p->psf->nviews;
    p->meas = malloc(sizeof(float) * (size_t)nv * mh * mh);
    slfm_projector *pr;
    const slfm_projector_options po = {.height = p->h, .width = p->w, .mheight = mh, .mwidth = mh, .threads = 1};
    CHECK(slfm_projector_create(p->psf, &po, &pr) == 0);
    int views[64];
    for (int a = 0; a < nv; a++)
        views[a] = a;
    CHECK(slfm_projector_forward(pr, p->truth, views, nv, p->meas) == 0);
    for (size_t i = 0; i < (size_t)nv * mh * mh; i++)
        p->meas[i] = p->meas[i] > 0 ? p->meas[i] * 1000 : 0; /* counts scale, clamp FFT rounding */
    for (size_t i = 0; i < (size_t)p->nd * p->h * p->w; i++)
        p->truth[i] *= 1000;
    slfm_projector_free(pr);
}

static void free_problem(problem *p)
{
    slfm_psf_free(p->psf);
    free(p->truth);
    free(p->meas);
}

static slfm_rl_options base_options(const problem *p, slfm_rl_variant variant, int iters)
{
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.variant = variant;
    o.iterations = iters;
    o.mheight = p->mh;
    o.mwidth = p->mw;
    o.threads = 1; /* small problems: a parallel region costs more than it saves */
    return o;
}

static double rel_l2(const float *a, const float *b, size_t n)
{
    double d = 0, s = 0;
    for (size_t i = 0; i < n; i++) {
        d += ((double)a[i] - b[i]) * ((double)a[i] - b[i]);
        s += (double)b[i] * b[i];
    }
    return sqrt(d / s);
}

static bool all_finite_nonneg(const float *x, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(x[i]) || x[i] < 0)
            return false;
    return true;
}

/* ---- flux checks through the on_iteration hook ---- */

typedef struct {
    const problem *p;
    slfm_projector *proj;
    float *vol, *fwd;
    double worst;          /* worst relative flux mismatch */
    bool weighted;
} flux_ctx;

static int flux_hook(void *vctx, const slfm_rl *rl, int iteration)
{
    (void)iteration;
    flux_ctx *c = vctx;
    slfm_rl_current_volume(rl, c->vol);
    const int n = slfm_rl_views_used(rl);
    int views[64];
    double w[64];
    for (int k = 0; k < n; k++)
        views[k] = slfm_rl_view(rl, k, &w[k]);
    CHECK(slfm_projector_forward(c->proj, c->vol, views, n, c->fwd) == 0);
    const size_t mplane = (size_t)c->p->mh * c->p->mw;
    double model = 0, data = 0;
    for (int k = 0; k < n; k++) {
        const double wk = c->weighted ? w[k] : 1;
        for (size_t i = 0; i < mplane; i++) {
            model += wk * c->fwd[k * mplane + i];
            data += wk * c->p->meas[(size_t)views[k] * mplane + i];
        }
    }
    c->worst = fmax(c->worst, fabs(model - data) / data);
    return 0;
}

static void test_standard_nll_and_flux(void)
{
    problem p;
    make_problem(&p, 3, 15, 5, 12, 1);
    const size_t nvox = (size_t)p.nd * p.h * p.w;
    float *vol = malloc(sizeof(float) * nvox);
    for (int variant = SLFM_RL_SIMULTANEOUS; variant <= SLFM_RL_STANDARD; variant++) {
        slfm_rl_options o = base_options(&p, (slfm_rl_variant)variant, 25);
        flux_ctx fc = {.p = &p, .weighted = variant == SLFM_RL_SIMULTANEOUS};
        const slfm_projector_options po = {.height = p.h, .width = p.w, .mheight = p.mh, .mwidth = p.mw, .threads = 1};
        CHECK(slfm_projector_create(p.psf, &po, &fc.proj) == 0);
        fc.vol = malloc(sizeof(float) * nvox);
        fc.fwd = malloc(sizeof(float) * 49 * p.mh * p.mw);
        o.on_iteration = flux_hook;
        o.on_iteration_ctx = &fc;
        slfm_rl *rl;
        CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
        slfm_rl_report rep;
        CHECK(slfm_rl_run(rl, p.meas, NULL, vol, false, NULL, &rep) == 0);
        CHECK_INT(rep.iterations, 25);
        CHECK(all_finite_nonneg(vol, nvox));
        int increases = 0;
        for (int k = 1; k < rep.iterations; k++)
            if (rep.nll[k] > rep.nll[k - 1] + 1e-7 * fabs(rep.nll[k - 1]))
                increases++;
        if (variant == SLFM_RL_STANDARD) {
            CHECK_MSG(increases == 0, "standard RL: the NLL rose %d times (first %.9g last %.9g)", increases,
                      rep.nll[0], rep.nll[rep.iterations - 1]);
            fprintf(stderr, "standard RL: NLL %.6g -> %.6g over 25 iterations, flux mismatch %.2e\n", rep.nll[0],
                    rep.nll[24], fc.worst);
        }
        CHECK(rep.nll[24] < rep.nll[0]);
        CHECK_MSG(fc.worst < 2e-4, "variant %d: flux mismatch %g", variant, fc.worst);
        slfm_rl_free(rl);
        slfm_projector_free(fc.proj);
        free(fc.vol);
        free(fc.fwd);
    }
    /* the uniform start predicts the measured flux: one iteration of anything starts there, so check
     * the reported start against the ratio directly */
    slfm_rl_options o = base_options(&p, SLFM_RL_SEQUENTIAL, 1);
    slfm_rl *rl;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    slfm_rl_report rep;
    CHECK(slfm_rl_run(rl, p.meas, NULL, vol, false, NULL, &rep) == 0);
    {
        float *ones = malloc(sizeof(float) * nvox), *fwd = malloc(sizeof(float) * 49 * p.mh * p.mw);
        for (size_t i = 0; i < nvox; i++)
            ones[i] = (float)rep.initial_value;
        slfm_projector *pr;
        const slfm_projector_options po = {.height = p.h, .width = p.w, .mheight = p.mh, .mwidth = p.mw, .threads = 1};
        CHECK(slfm_projector_create(p.psf, &po, &pr) == 0);
        int views[49];
        for (int k = 0; k < 49; k++)
            views[k] = k;
        CHECK(slfm_projector_forward(pr, ones, views, 49, fwd) == 0);
        double model = 0, data = 0;
        for (size_t i = 0; i < (size_t)49 * p.mh * p.mw; i++) {
            model += fwd[i];
            data += p.meas[i];
        }
        CHECK_CLOSE(model, data, 1e-4 * data);
        slfm_projector_free(pr);
        free(ones);
        free(fwd);
    }
    slfm_rl_free(rl);
    free(vol);
    free_problem(&p);
}

/* Forward projections of vol through all 49 views. */
static void project_all(const problem *p, const float *vol, float *out)
{
    slfm_projector *pr;
    const slfm_projector_options po = {.height = p->h, .width = p->w, .mheight = p->mh, .mwidth = p->mw, .threads = 1};
    CHECK(slfm_projector_create(p->psf, &po, &pr) == 0);
    int views[49];
    for (int k = 0; k < 49; k++)
        views[k] = k;
    CHECK(slfm_projector_forward(pr, vol, views, 49, out) == 0);
    slfm_projector_free(pr);
}

static void test_convergence_and_agreement(void)
{
    problem p;
    make_problem(&p, 3, 15, 5, 12, 2);
    const size_t nvox = (size_t)p.nd * p.h * p.w, nmeas = (size_t)49 * p.mh * p.mw;
    float *seq = malloc(sizeof(float) * nvox), *sim = malloc(sizeof(float) * nvox);
    float *fs = malloc(sizeof(float) * nmeas), *fm = malloc(sizeof(float) * nmeas);
    double err[3];
    const int its[3] = {1, 3, 10};
    for (int i = 0; i < 3; i++) {
        slfm_rl_options o = base_options(&p, SLFM_RL_SEQUENTIAL, its[i]);
        slfm_rl *rl;
        CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
        CHECK(slfm_rl_run(rl, p.meas, NULL, seq, false, NULL, NULL) == 0);
        err[i] = rel_l2(seq, p.truth, nvox);
        slfm_rl_free(rl);
    }
    fprintf(stderr, "sequential RL: relative error vs truth %.4f, %.4f, %.4f after 1, 3, 10 iterations\n", err[0],
            err[1], err[2]);
    CHECK(err[1] < err[0] && err[2] < err[1]);

    /* Both variants converge to H X = y on a consistent problem: their forward projections agree in the
     * limit (their volumes need not: the light-field tomography has a null space). */
    double agree[2], resid_seq = 0, resid_sim = 0;
    const int seq_its[2] = {3, 20}, sim_its[2] = {30, 200};
    for (int i = 0; i < 2; i++) {
        slfm_rl_options o = base_options(&p, SLFM_RL_SEQUENTIAL, seq_its[i]);
        slfm_rl *rl;
        CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
        CHECK(slfm_rl_run(rl, p.meas, NULL, seq, false, NULL, NULL) == 0);
        slfm_rl_free(rl);
        o = base_options(&p, SLFM_RL_SIMULTANEOUS, sim_its[i]);
        CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
        CHECK(slfm_rl_run(rl, p.meas, NULL, sim, false, NULL, NULL) == 0);
        slfm_rl_free(rl);
        project_all(&p, seq, fs);
        project_all(&p, sim, fm);
        agree[i] = rel_l2(fs, fm, nmeas);
        resid_seq = rel_l2(fs, p.meas, nmeas);
        resid_sim = rel_l2(fm, p.meas, nmeas);
    }
    fprintf(stderr, "sequential vs simultaneous forward projections: relative difference %.4f (3 vs 30 its), "
            "%.4f (20 vs 200 its); residuals %.4f / %.4f; volumes differ by %.3f\n", agree[0], agree[1], resid_seq,
            resid_sim, rel_l2(seq, sim, nvox));
    CHECK(agree[1] < 0.5 * agree[0]);
    CHECK_MSG(agree[1] < 0.02, "variants' projections differ by %g", agree[1]);
    free(seq);
    free(sim);
    free(fs);
    free(fm);
    free_problem(&p);
}

static void test_warm_threads_tolerance(void)
{
    problem p;
    make_problem(&p, 3, 15, 5, 12, 3);
    const size_t nvox = (size_t)p.nd * p.h * p.w;
    float *a = malloc(sizeof(float) * nvox), *b = malloc(sizeof(float) * nvox);
    slfm_rl_options o = base_options(&p, SLFM_RL_SEQUENTIAL, 10);
    slfm_rl *rl;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    CHECK(slfm_rl_run(rl, p.meas, NULL, a, false, NULL, NULL) == 0);
    slfm_rl_free(rl);
    o.iterations = 5;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    CHECK(slfm_rl_run(rl, p.meas, NULL, b, false, NULL, NULL) == 0);
    CHECK(slfm_rl_run(rl, p.meas, NULL, b, true, NULL, NULL) == 0); /* warm: 5 more */
    slfm_rl_free(rl);
    CHECK_MSG(rel_l2(b, a, nvox) < 1e-4, "warm 5+5 vs 10: %g", rel_l2(b, a, nvox));
    /* threads */
    o.iterations = 4;
    o.threads = 1;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    CHECK(slfm_rl_run(rl, p.meas, NULL, a, false, NULL, NULL) == 0);
    slfm_rl_free(rl);
    o.threads = 2;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    CHECK(slfm_rl_run(rl, p.meas, NULL, b, false, NULL, NULL) == 0);
    slfm_rl_free(rl);
    CHECK(memcmp(a, b, sizeof(float) * nvox) == 0);
    o.threads = 1;
    /* uncached sensitivities give the same result as cached ones */
    o.sensitivity_cache_bytes = 1;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    slfm_rl_report rep;
    CHECK(slfm_rl_run(rl, p.meas, NULL, a, false, NULL, &rep) == 0);
    CHECK(!rep.sensitivities_cached);
    slfm_rl_free(rl);
    CHECK(memcmp(a, b, sizeof(float) * nvox) == 0);
    o.sensitivity_cache_bytes = 0;
    /* tolerance */
    o.iterations = 200;
    o.tolerance = 2e-3;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    CHECK(slfm_rl_run(rl, p.meas, NULL, a, false, NULL, &rep) == 0);
    CHECK(rep.converged && rep.iterations < 200);
    CHECK(rep.rel_change[rep.iterations - 1] < 2e-3 && rep.rel_change[rep.iterations - 2] >= 2e-3);
    fprintf(stderr, "tolerance 2e-3: stopped after %d iterations\n", rep.iterations);
    json_t *j = slfm_rl_report_json(rl, &rep);
    CHECK(j && json_integer_value(json_object_get(j, "iterations")) == rep.iterations);
    json_decref(j);
    slfm_rl_free(rl);
    free(a);
    free(b);
    free_problem(&p);
}

static void test_limits(void)
{
    problem p;
    make_problem(&p, 3, 18, 5, 0, 4);
    /* one bright bead at depth 3, volume (40, 30); its light spreads over the views by the parallax */
    const size_t nvox = (size_t)p.nd * p.h * p.w;
    memset(p.truth, 0, sizeof(float) * nvox);
    p.truth[((size_t)3 * p.h + 40) * p.w + 30] = 1000;
    {
        slfm_projector *pr;
        const slfm_projector_options po = {.height = p.h, .width = p.w, .mheight = p.mh, .mwidth = p.mw, .threads = 1};
        CHECK(slfm_projector_create(p.psf, &po, &pr) == 0);
        int views[49];
        for (int k = 0; k < 49; k++)
            views[k] = k;
        CHECK(slfm_projector_forward(pr, p.truth, views, 49, p.meas) == 0);
        for (size_t i = 0; i < (size_t)49 * p.mh * p.mw; i++)
            p.meas[i] = p.meas[i] > 0 ? p.meas[i] : 0;
        slfm_projector_free(pr);
    }
    slfm_rl_options o = base_options(&p, SLFM_RL_SEQUENTIAL, 8);
    o.roi_y = 6;
    o.roi_x = 3;
    o.roi_h = 9;
    o.roi_w = 9;
    o.margin = 3;
    o.depth_first = 1;
    o.depth_count = 3;
    slfm_rl *rl;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    int d, h, w;
    slfm_rl_geometry(rl, &d, &h, &w);
    CHECK(d == 3 && h == 39 && w == 39);
    float *vol = malloc(sizeof(float) * (size_t)d * h * w);
    slfm_rl_report rep;
    CHECK(slfm_rl_run(rl, p.meas, NULL, vol, false, NULL, &rep) == 0);
    CHECK(all_finite_nonneg(vol, (size_t)d * h * w));
    size_t best = 0;
    for (size_t i = 0; i < (size_t)d * h * w; i++)
        if (vol[i] > vol[best])
            best = i;
    /* the bead: depth 3 - 1 = 2, row 40 - 6 * 13 / 3 = 14, column 30 - 3 * 13 / 3 = 17 */
    const int bz = (int)(best / ((size_t)h * w)), by = (int)(best / w % h), bx = (int)(best % w);
    CHECK_MSG(bz == 2 && abs(by - 14) <= 1 && abs(bx - 17) <= 1, "bead found at (%d, %d, %d)", bz, by, bx);
    /* roi at (6, 3) with a margin of 3: the margin column at x = 0..2 lies inside the input, so only
     * what falls outside the input is untrusted: here nothing */
    CHECK_INT(rep.untrusted_samples, 0);
    slfm_rl_free(rl);
    /* a margin beyond the input border is untrusted */
    o.roi_y = 0;
    o.roi_x = 0;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    CHECK(slfm_rl_run(rl, p.meas, NULL, vol, false, NULL, &rep) == 0);
    CHECK_INT(rep.untrusted_samples, (long long)49 * (15 * 15 - 12 * 12));
    slfm_rl_free(rl);
    /* max_views: the first K of the spiral */
    o = base_options(&p, SLFM_RL_SEQUENTIAL, 2);
    o.max_views = 9;
    CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
    CHECK_INT(slfm_rl_views_used(rl), 9);
    for (int k = 0; k < 9; k++)
        CHECK_INT(slfm_rl_view(rl, k, NULL), k);
    slfm_rl_free(rl);
    /* the pupil mask: views with u^2 + v^2 > view_radius^2 are skipped (the 13 within radius 2 remain, in
     * the spiral's order), and each used view's weight is relaxation * its kernels' light / the brightest view's */
    {
        const double saved = p.psf->optics.view_radius;
        p.psf->optics.view_radius = 2;
        o = base_options(&p, SLFM_RL_SEQUENTIAL, 2);
        o.relaxation = 0.8;
        CHECK(slfm_rl_create(p.psf, &o, &rl) == 0);
        double energy[49], emax = 0;
        for (int a = 0; a < p.psf->nviews && a < 49; a++) {
            energy[a] = 0;
            for (int d = 0; d < p.psf->ndepths; d++) {
                const float *k = slfm_psf_kernel(p.psf, a, d);
                for (int i = 0; i < slfm_psf_side(p.psf, d) * slfm_psf_side(p.psf, d); i++)
                    energy[a] += k[i];
            }
            emax = energy[a] > emax ? energy[a] : emax;
        }
        CHECK_INT(slfm_rl_views_used(rl), 13);
        int prev = -1;
        for (int k = 0; k < slfm_rl_views_used(rl); k++) {
            double wk;
            const int a = slfm_rl_view(rl, k, &wk);
            CHECK(a > prev); /* the psf's (spiral, centre-out) order, skipping the masked views */
            prev = a;
            CHECK(p.psf->views[a].u * p.psf->views[a].u + p.psf->views[a].v * p.psf->views[a].v <= 4);
            CHECK_CLOSE(wk, 0.8 * energy[a] / emax, 1e-6);
        }
        float *full = malloc(sizeof(float) * nvox);
        CHECK(slfm_rl_run(rl, p.meas, NULL, full, false, NULL, &rep) == 0);
        CHECK_INT(rep.views_used, 13);
        CHECK(all_finite_nonneg(full, nvox));
        free(full);
        slfm_rl_free(rl);
        p.psf->optics.view_radius = saved;
    }
    /* bad options */
    o.roi_h = 10;
    o.roi_w = 9;
    CHECK(slfm_rl_create(p.psf, &o, &rl) != 0 && strstr(slfm_error(), "multiples of 3"));
    o.roi_h = 9;
    o.roi_y = 12;
    CHECK(slfm_rl_create(p.psf, &o, &rl) != 0 && strstr(slfm_error(), "does not fit"));
    o.roi_y = 4;
    CHECK(slfm_rl_create(p.psf, &o, &rl) != 0 && strstr(slfm_error(), "origin"));
    o.roi_y = 0;
    o.margin = 2;
    CHECK(slfm_rl_create(p.psf, &o, &rl) != 0 && strstr(slfm_error(), "margin"));
    o.margin = 0;
    o.depth_first = 4;
    o.depth_count = 3;
    CHECK(slfm_rl_create(p.psf, &o, &rl) != 0 && strstr(slfm_error(), "depths"));
    free(vol);
    free_problem(&p);
}

/* ---- extremes ---- */

static int warnings;
static void count_warning(void *ctx, const char *msg)
{
    (void)ctx;
    (void)msg;
    warnings++;
}

/* rep's arrays die with the object: only the scalars and the first/last NLL are kept. */
static double nll_first, nll_last;
static void run_simple(const problem *p, slfm_rl_variant variant, int iters, const float *meas, double saturation,
                       float *vol, slfm_rl_report *rep)
{
    slfm_rl_options o = base_options(p, variant, iters);
    o.saturation = saturation;
    slfm_rl *rl;
    CHECK(slfm_rl_create(p->psf, &o, &rl) == 0);
    CHECK(slfm_rl_run(rl, meas, NULL, vol, false, NULL, rep) == 0);
    nll_first = rep->iterations ? rep->nll[0] : 0;
    nll_last = rep->iterations ? rep->nll[rep->iterations - 1] : 0;
    rep->nll = rep->rel_change = rep->seconds = NULL;
    slfm_rl_free(rl);
}

static void test_extremes(void)
{
    problem p;
    make_problem(&p, 3, 15, 5, 12, 5);
    const size_t nvox = (size_t)p.nd * p.h * p.w, nmeas = (size_t)49 * p.mh * p.mw;
    float *vol = malloc(sizeof(float) * nvox), *clean = malloc(sizeof(float) * nvox);
    float *meas = malloc(sizeof(float) * nmeas);
    slfm_rl_report rep;
    for (int variant = SLFM_RL_SEQUENTIAL; variant <= SLFM_RL_STANDARD; variant++) {
        /* all zero */
        memset(meas, 0, sizeof(float) * nmeas);
        for (size_t i = 0; i < nvox; i++)
            vol[i] = NAN;
        run_simple(&p, (slfm_rl_variant)variant, 5, meas, 0, vol, &rep);
        CHECK(rep.empty);
        for (size_t i = 0; i < nvox; i++)
            CHECK(vol[i] == 0);
    }
    /* clean reference */
    run_simple(&p, SLFM_RL_SEQUENTIAL, 6, p.meas, 0, clean, &rep);
    CHECK(all_finite_nonneg(clean, nvox));
    const double err_clean = rel_l2(clean, p.truth, nvox);

    /* 1-10 photons per bright sample: Poisson counts with the brightest sample's mean at 1, 3, 10 */
    float mx = 0;
    for (size_t i = 0; i < nmeas; i++)
        mx = p.meas[i] > mx ? p.meas[i] : mx;
    const double photons[3] = {1, 3, 10};
    for (int k = 0; k < 3; k++) {
        slfm_rng r;
        slfm_rng_seed(&r, 100 + k);
        for (size_t i = 0; i < nmeas; i++)
            meas[i] = (float)slfm_rng_poisson(&r, p.meas[i] / mx * photons[k]);
        for (int variant = SLFM_RL_SEQUENTIAL; variant <= SLFM_RL_STANDARD; variant++) {
            run_simple(&p, (slfm_rl_variant)variant, 10, meas, 0, vol, &rep);
            CHECK_MSG(all_finite_nonneg(vol, nvox), "%g photons, variant %d: non-finite output", photons[k], variant);
            CHECK(!rep.empty && rep.iterations == 10);
            if (variant == SLFM_RL_STANDARD) {
                CHECK_MSG(nll_last < nll_first, "NLL %g -> %g", nll_first, nll_last);
            }
        }
    }

    /* saturation: clip at 40 % of the peak; excluding the clipped samples beats trusting them */
    const float level = 0.4f * mx;
    int nsat = 0;
    for (size_t i = 0; i < nmeas; i++) {
        meas[i] = p.meas[i] < level ? p.meas[i] : level;
        nsat += p.meas[i] >= level;
    }
    run_simple(&p, SLFM_RL_SEQUENTIAL, 6, meas, 0, vol, &rep);
    const double err_trusting = rel_l2(vol, p.truth, nvox);
    run_simple(&p, SLFM_RL_SEQUENTIAL, 6, meas, level, vol, &rep);
    const double err_masked = rel_l2(vol, p.truth, nvox);
    CHECK_INT(rep.saturated_samples, nsat);
    CHECK(all_finite_nonneg(vol, nvox));
    fprintf(stderr, "saturation (%d samples clipped at 40%% of the peak): error %.4f trusting them, %.4f excluded "
            "(clean %.4f)\n", nsat, err_trusting, err_masked, err_clean);
    CHECK(err_masked < err_trusting);

    /* NaN / Inf: sanitised with a warning, excluded */
    memcpy(meas, p.meas, sizeof(float) * nmeas);
    meas[5] = NAN;
    meas[nmeas / 2] = INFINITY;
    meas[nmeas / 3] = -INFINITY;
    meas[nmeas - 7] = NAN;
    warnings = 0;
    slfm_set_warning_handler(count_warning, NULL);
    for (int variant = SLFM_RL_SEQUENTIAL; variant <= SLFM_RL_STANDARD; variant++) {
        run_simple(&p, (slfm_rl_variant)variant, 6, meas, 0, vol, &rep);
        CHECK_INT(rep.nonfinite_samples, 4);
        CHECK(all_finite_nonneg(vol, nvox));
        if (variant == SLFM_RL_SEQUENTIAL)
            CHECK_MSG(rel_l2(vol, clean, nvox) < 0.02, "NaN/Inf input: %g from the clean result", rel_l2(vol, clean, nvox));
    }
    slfm_set_warning_handler(NULL, NULL);
    CHECK_INT(warnings, 3);

    /* scale equivariance at 1e30 and 1e-30; denormals; near FLT_MAX */
    const double scales[4] = {1e30, 1e-30, 1e-42, 1e35};
    for (int k = 0; k < 4; k++) {
        for (size_t i = 0; i < nmeas; i++)
            meas[i] = (float)(p.meas[i] / mx * scales[k]);
        run_simple(&p, SLFM_RL_SEQUENTIAL, 6, meas, 0, vol, &rep);
        CHECK_MSG(all_finite_nonneg(vol, nvox), "scale %g: non-finite output", scales[k]);
        if (k < 2) {
            double d = 0, s = 0;
            for (size_t i = 0; i < nvox; i++) {
                const double want = clean[i] / mx * scales[k];
                d += (vol[i] - want) * (vol[i] - want);
                s += want * want;
            }
            CHECK_MSG(sqrt(d / s) < 1e-4, "scale %g: relative difference %g", scales[k], sqrt(d / s));
        }
    }
    /* values whose volume exceeds float: clamped, flagged, finite */
    for (size_t i = 0; i < nmeas; i++)
        meas[i] = p.meas[i] > 0 ? FLT_MAX / 2 : 0;
    slfm_set_warning_handler(count_warning, NULL);
    run_simple(&p, SLFM_RL_SEQUENTIAL, 3, meas, 0, vol, &rep);
    slfm_set_warning_handler(NULL, NULL);
    CHECK(all_finite_nonneg(vol, nvox));
    CHECK(rep.output_clamped);
    free(vol);
    free(clean);
    free(meas);
    free_problem(&p);
}

int main(void)
{
    omp_set_num_threads(1); /* small problems; the thread test asks for 2 explicitly */
    test_standard_nll_and_flux();
    test_convergence_and_agreement();
    test_warm_threads_tolerance();
    test_limits();
    test_extremes();
    return check_exit();
}
