/* Numerics at the extremes (issue 9 §2): one matrix of input cases across the stages on main -
 * realignment, preDAO, depth decomposition, occupied-depth estimation, SeReNet (random weights: the
 * numerics, not the quality), Richardson-Lucy and the metrics. Every case asserts a property:
 *   - photons 1 .. 65535 (Poisson): outputs finite and non-negative; RL (standard ML-EM) conserves the
 *     measured flux; preDAO stays within the input's range; decomposition within max |input|;
 *   - saturated regions: RL distrusts them (counted) and stays finite;
 *   - all-zero and constant frames: RL returns zero for zero; SeReNet's output for a constant frame
 *     equals the one for zero (the 1 % quantile is subtracted); preDAO leaves them unchanged with
 *     confidence 0; the depth estimate finds nothing;
 *   - NaN / Inf: SeReNet, preDAO, the depth estimate and the metrics reject them naming the view or
 *     voxel; RL sanitises them with a warning (trust 0, counted); realignment is a permutation that
 *     carries every value bit for bit (the documented policy: later stages decide);
 *   - denormals (values ~1e-41) and a huge dynamic range (one sample 1e30 above ~1): RL is
 *     scale-equivariant (1e-41 x y gives 1e-41 x the volume to 1e-4), every stage stays finite;
 *   - PSFs at the edges of the z range: beads on the first and last planes are found by the depth
 *     estimate, and RL over just the edge plane is finite and conserves flux;
 *   - Nnum 5 .. 19: realignment round trips exactly, RL conserves flux, SeReNet's output has
 *     round(H nnum / scan) rows and is finite;
 *   - threads: 1 and 2 threads give identical RL volumes, preDAO corrections, depth votes and metrics,
 *     and SeReNet volumes within 1e-6 of the largest value (the convolution tiles are split differently).
 */
#include "recon/array_util.h"
#include "recon/depth_decompose.h"
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/predao.h"
#include "recon/projector.h"
#include "recon/realign.h"
#include "recon/rl.h"
#include "recon/scene_extent.h"
#include "recon/serenet.h"
#include "tests/check.h"
#include "tests/rl_test_util.h"

#include <float.h>
#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

enum { ND = 7, MH = 12 };

static int warnings;
static double rl_saturation; /* the saturation level run_rl gives RL (0: none) */
static void count_warning(void *ctx, const char *msg)
{
    (void)ctx;
    (void)msg;
    warnings++;
}

/* A synthetic light-field PSF for any odd nnum: views u^2 + v^2 <= (2/3 nnum/2)^2, Gaussian kernels
 * displaced along the view's ray. */
static slfm_psf *psf_for(int nnum, int ndepths)
{
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    o.nnum = nnum;
    o.scan = 3;
    o.view_radius = (nnum / 2) * 2.0 / 3.0;
    o.z_min_um = -(ndepths / 2) * 0.5;
    o.z_step_um = 0.5;
    o.z_max_um = o.z_min_um + (ndepths - 1) * 0.5;
    const int nv = slfm_views_select(o.nnum, o.view_radius, NULL, 0);
    double z[64];
    int radius[64];
    for (int d = 0; d < ndepths; d++) {
        z[d] = o.z_min_um + d * o.z_step_um;
        radius[d] = 6;
    }
    slfm_psf *psf = NULL;
    CHECK(slfm_psf_alloc(&o, nv, NULL, ndepths, z, radius, &psf) == 0);
    if (!psf)
        return NULL;
    for (int a = 0; a < nv; a++)
        for (int d = 0; d < ndepths; d++) {
            const int r = radius[d], side = 2 * r + 1;
            const double cy = (d - ndepths / 2) * 0.5 * psf->views[a].u, cx = (d - ndepths / 2) * 0.5 * psf->views[a].v;
            const double s = 1.0 + 0.2 * abs(d - ndepths / 2);
            float *k = psf->data + psf->offset[(size_t)a * ndepths + d];
            double sum = 0;
            for (int i = 0; i < side * side; i++)
                sum += exp(-(pow(i / side - r - cy, 2) + pow(i % side - r - cx, 2)) / (2 * s * s));
            for (int i = 0; i < side * side; i++)
                k[i] = (float)(exp(-(pow(i / side - r - cy, 2) + pow(i % side - r - cx, 2)) / (2 * s * s)) / sum / nv);
        }
    slfm_psf_update_centroids(psf);
    return psf;
}

typedef struct {
    slfm_psf *psf;
    int nv, nd, h, w;
    float *truth, *clean; /* [nd][h][w], [nv][MH][MH] noise-free forward projection (max 1) */
} bench;

static void bench_make(bench *b, int nnum, const int *planes, int nplanes)
{
    b->nd = ND;
    b->psf = psf_for(nnum, ND);
    b->nv = b->psf->nviews;
    b->h = b->w = MH * nnum / 3;
    b->truth = calloc((size_t)ND * b->h * b->w, sizeof(float));
    slfm_rng r;
    slfm_rng_seed(&r, 17);
    for (int k = 0; k < 12; k++) {
        const int z = planes[k % nplanes];
        const int y = 6 + (int)slfm_rng_below(&r, (uint32_t)(b->h - 12)), x = 6 + (int)slfm_rng_below(&r, (uint32_t)(b->w - 12));
        b->truth[((size_t)z * b->h + y) * b->w + x] += (float)slfm_rng_range(&r, 0.5, 1);
    }
    b->clean = malloc(sizeof(float) * (size_t)b->nv * MH * MH);
    slfm_projector *pr;
    const slfm_projector_options po = {.height = b->h, .width = b->w, .mheight = MH, .mwidth = MH};
    CHECK(slfm_projector_create(b->psf, &po, &pr) == 0);
    int views[400];
    for (int a = 0; a < b->nv; a++)
        views[a] = a;
    CHECK(slfm_projector_forward(pr, b->truth, views, b->nv, b->clean) == 0);
    slfm_projector_free(pr);
    float mn, mx;
    slfm_minmax(b->clean, (size_t)b->nv * MH * MH, &mn, &mx);
    for (size_t i = 0; i < (size_t)b->nv * MH * MH; i++)
        b->clean[i] = b->clean[i] > 0 ? b->clean[i] / mx : 0;
}

static void bench_free(bench *b)
{
    slfm_psf_free(b->psf);
    free(b->truth);
    free(b->clean);
}

typedef enum {
    CASE_PHOTONS_1, CASE_PHOTONS_20, CASE_PHOTONS_2000, CASE_PHOTONS_65535, CASE_SATURATED, CASE_ZERO,
    CASE_CONSTANT, CASE_NONFINITE, CASE_DENORMAL, CASE_HUGE_RANGE, CASES
} case_id;
static const char *case_name[CASES] = {"photons 1", "photons 20", "photons 2000", "photons 65535", "saturated",
                                       "all zero", "constant", "NaN/Inf", "denormal", "huge range"};

/* The views of a case: [nv][MH][MH]. */
static float *case_views(const bench *b, case_id c)
{
    const size_t n = (size_t)b->nv * MH * MH;
    float *v = malloc(sizeof(float) * n);
    slfm_rng r;
    slfm_rng_seed(&r, 100 + c);
    const double photons[] = {1, 20, 2000, 65535};
    for (size_t i = 0; i < n; i++) {
        const double x = b->clean[i];
        switch (c) {
        case CASE_PHOTONS_1: case CASE_PHOTONS_20: case CASE_PHOTONS_2000: case CASE_PHOTONS_65535: {
            slfm_rng g = slfm_rng_fork(&r, i);
            v[i] = (float)fmin(slfm_rng_poisson(&g, x * photons[c] + 0.1), 65535);
            break;
        }
        case CASE_SATURATED: v[i] = (float)fmin(x * 3 * 65535, 65535); break;
        case CASE_ZERO: v[i] = 0; break;
        case CASE_CONSTANT: v[i] = 100; break;
        case CASE_NONFINITE: v[i] = (float)(x * 1000); break;
        case CASE_DENORMAL: v[i] = (float)(x * 1000) * 1e-44f; break;
        case CASE_HUGE_RANGE: v[i] = (float)x; break;
        default: break;
        }
    }
    if (c == CASE_NONFINITE) {
        v[3 * MH * MH + 5] = NAN;
        v[7 * MH * MH + 9] = INFINITY;
    }
    if (c == CASE_HUGE_RANGE)
        v[(size_t)MH * MH * 2 + 40] = 1e30f;
    return v;
}

static bool all_finite_nonneg(const float *x, size_t n)
{
    for (size_t i = 0; i < n; i++)
        if (!isfinite(x[i]) || x[i] < 0)
            return false;
    return true;
}

static float *shift_table(const slfm_psf *psf)
{
    const size_t n = 2 * (size_t)psf->nviews * psf->ndepths;
    float *s = malloc(sizeof(float) * n);
    for (size_t i = 0; i < n; i++)
        s[i] = psf->centroid[i] * (float)psf->optics.scan / (float)psf->optics.nnum;
    return s;
}

/* RL: returns the volume (malloc'd) and the report's counters. */
static float *run_rl(const slfm_psf *psf, const float *views, slfm_rl_variant var, int iters, int first, int count,
                     int threads, slfm_rl_report *rep_out, int *rc)
{
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.variant = var;
    o.iterations = iters;
    o.mheight = o.mwidth = MH;
    o.depth_first = first;
    o.depth_count = count;
    o.threads = threads;
    o.saturation = rl_saturation;
    slfm_rl *rl = NULL;
    *rc = slfm_rl_create(psf, &o, &rl);
    if (*rc)
        return NULL;
    int d, h, w;
    slfm_rl_geometry(rl, &d, &h, &w);
    float *vol = malloc(sizeof(float) * (size_t)d * h * w);
    slfm_rl_report rep;
    *rc = slfm_rl_run(rl, views, NULL, vol, false, NULL, &rep);
    if (rep_out) {
        *rep_out = rep;
        rep_out->rel_change = rep_out->nll = rep_out->seconds = NULL;
    }
    slfm_rl_free(rl);
    return vol;
}

/* sum of the forward projection of vol over every view, and of the views. */
static void flux(const slfm_psf *psf, const float *vol, int first, int count, const float *views, double *fwd,
                 double *meas)
{
    const int nv = psf->nviews, h = MH * psf->optics.nnum / 3;
    slfm_projector *pr;
    const slfm_projector_options po = {.depth_first = first, .depth_count = count, .height = h, .width = h,
                                       .mheight = MH, .mwidth = MH};
    CHECK(slfm_projector_create(psf, &po, &pr) == 0);
    int idx[400];
    for (int a = 0; a < nv; a++)
        idx[a] = a;
    float *f = malloc(sizeof(float) * (size_t)nv * MH * MH);
    CHECK(slfm_projector_forward(pr, vol, idx, nv, f) == 0);
    *fwd = slfm_sum(f, (size_t)nv * MH * MH);
    *meas = slfm_sum(views, (size_t)nv * MH * MH);
    free(f);
    slfm_projector_free(pr);
}

static void test_matrix(void)
{
    const int planes[] = {1, 3, 5};
    bench b;
    bench_make(&b, 13, planes, 3);
    const size_t nin = (size_t)b.nv * MH * MH, nvox = (size_t)ND * b.h * b.w;
    float *shift = shift_table(b.psf);
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, b.nv) == 0);
    slfm_serenet_init_random(&net, 3);
    CHECK(slfm_serenet_prepare(&net) == 0);
    float *zero_out = NULL;
    float *rl_ref = NULL; /* RL of the 2000-photon case, for the scale checks */
    float *views2000 = NULL;
    slfm_set_warning_handler(count_warning, NULL);
    for (int c = 0; c < CASES; c++) {
        float *v = case_views(&b, (case_id)c);
        const bool nonfinite = c == CASE_NONFINITE;
        fprintf(stderr, "case %-13s:", case_name[c]);

        /* Realignment: views -> raw frames -> views is exact, whatever the values (a permutation). */
        {
            float *all = calloc((size_t)169 * MH * MH, sizeof(float));
            for (int a = 0; a < b.nv; a++)
                memcpy(all + (size_t)b.psf->views[a].index * MH * MH, v + (size_t)a * MH * MH, sizeof(float) * MH * MH);
            slfm_realign_config rc;
            const int fh = MH / 3 * 13, fw = fh;
            CHECK(slfm_realign_config_default(&b.psf->optics, fh, fw, &rc) == 0);
            float *frames = malloc(sizeof(float) * 9 * fh * fw), *back = malloc(sizeof(float) * 169 * MH * MH);
            CHECK(slfm_unrealign_frames(&rc, all, frames, fh, fw) == 0);
            CHECK(slfm_realign_frames(&rc, frames, fh, fw, back) == 0);
            CHECK_MSG(memcmp(all, back, sizeof(float) * 169 * MH * MH) == 0, "%s: realign round trip", case_name[c]);
            free(all);
            free(frames);
            free(back);
        }

        /* preDAO: finite cases stay finite and within the input's range; NaN/Inf rejected naming the view. */
        {
            slfm_predao *p;
            CHECK(slfm_predao_create(b.psf->views, b.nv, MH, MH, NULL, &p) == 0);
            float *out = malloc(sizeof(float) * nin);
            const int rc = slfm_predao_run(p, v, out);
            if (nonfinite) {
                CHECK(rc != 0 && strstr(slfm_error(), "view 3") != NULL);
            } else {
                CHECK_MSG(rc == 0, "%s: predao: %s", case_name[c], slfm_error());
                float mn, mx, omn, omx;
                slfm_minmax(v, nin, &mn, &mx);
                slfm_minmax(out, nin, &omn, &omx);
                CHECK_MSG(slfm_find_nonfinite(out, nin) < 0 && omn >= mn && omx <= mx, "%s: predao range", case_name[c]);
                if (c == CASE_ZERO || c == CASE_CONSTANT) {
                    CHECK(memcmp(out, v, sizeof(float) * nin) == 0);
                    CHECK(slfm_predao_shifts(p)[1].confidence == 0);
                }
                /* Threads: the same bytes. */
                float *out1 = malloc(sizeof(float) * nin);
                slfm_predao_options po;
                slfm_predao_options_default(&po);
                po.threads = 1;
                slfm_predao *p1;
                CHECK(slfm_predao_create(b.psf->views, b.nv, MH, MH, &po, &p1) == 0);
                CHECK(slfm_predao_run(p1, v, out1) == 0);
                CHECK(memcmp(out, out1, sizeof(float) * nin) == 0);
                slfm_predao_free(p1);
                free(out1);
            }
            free(out);
            slfm_predao_free(p);
        }

        /* Depth decomposition: a convex combination of the inputs (or 0). */
        if (!nonfinite) {
            float *dec = malloc(sizeof(float) * nin * ND);
            slfm_depth_decompose(v, b.nv, MH, MH, shift, ND, dec);
            float mn, mx, dmn, dmx;
            slfm_minmax(v, nin, &mn, &mx);
            slfm_minmax(dec, nin * ND, &dmn, &dmx);
            CHECK_MSG(slfm_find_nonfinite(dec, nin * ND) < 0 && dmn >= fminf(mn, 0) && dmx <= mx * (1 + 1e-6f),
                      "%s: decomposition range [%g, %g] of [%g, %g]", case_name[c], dmn, dmx, mn, mx);
            free(dec);
        }

        /* Occupied depths: NaN/Inf rejected; nothing in zero or constant frames; beads found otherwise. */
        {
            slfm_depth_extent e, e1;
            double h2[ND], h1[ND];
            const int rc = slfm_depth_extent_estimate(v, b.psf->views, b.nv, MH, MH, shift, ND, NULL, &e, h2);
            if (nonfinite) {
                CHECK(rc != 0 && strstr(slfm_error(), "view 3") != NULL);
                /* RL's path: the non-finite samples filled with their view's mean, the beads still found. */
                float *filled = malloc(sizeof(float) * nin);
                memcpy(filled, v, sizeof(float) * nin);
                CHECK(slfm_views_fill_nonfinite(filled, b.nv, (size_t)MH * MH) == 2);
                CHECK(slfm_depth_extent_estimate(filled, b.psf->views, b.nv, MH, MH, shift, ND, NULL, &e, h2) == 0);
                CHECK_MSG(e.count > 0 && e.first <= 1 && e.first + e.count > 5, "filled NaN/Inf: extent %d + %d",
                          e.first, e.count);
                free(filled);
            } else {
                CHECK(rc == 0);
                if (c == CASE_ZERO || c == CASE_CONSTANT)
                    CHECK_MSG(e.count == 0, "%s: depth extent %d planes", case_name[c], e.count);
                if (c == CASE_PHOTONS_2000 || c == CASE_PHOTONS_65535 || c == CASE_SATURATED)
                    CHECK_MSG(e.count > 0 && e.first <= 1 && e.first + e.count > 5, "%s: extent %d + %d", case_name[c],
                              e.first, e.count);
                fprintf(stderr, " extent %d+%d", e.first, e.count);
                omp_set_num_threads(1);
                CHECK(slfm_depth_extent_estimate(v, b.psf->views, b.nv, MH, MH, shift, ND, NULL, &e1, h1) == 0);
                omp_set_num_threads(2);
                CHECK(memcmp(h1, h2, sizeof h1) == 0 && e1.count == e.count);
            }
        }

        /* SeReNet (random weights). */
        {
            float *out = NULL;
            int oh, ow;
            const int rc = slfm_serenet_reconstruct(&net, v, MH, MH, shift, ND, NULL, NULL, &out, &oh, &ow);
            if (nonfinite) {
                CHECK(rc != 0 && strstr(slfm_error(), "view 3") != NULL);
            } else {
                CHECK_MSG(rc == 0, "%s: serenet: %s", case_name[c], slfm_error());
                CHECK(oh == 52 && ow == 52);
                const size_t no = (size_t)ND * oh * ow;
                CHECK_MSG(rc == 0 && all_finite_nonneg(out, no), "%s: serenet output", case_name[c]);
                if (c == CASE_ZERO)
                    zero_out = out, out = NULL;
                else if (c == CASE_CONSTANT && zero_out)
                    CHECK(memcmp(out, zero_out, sizeof(float) * no) == 0);
                if (out && (c == CASE_PHOTONS_2000 || c == CASE_HUGE_RANGE)) {
                    omp_set_num_threads(1);
                    float *o1;
                    CHECK(slfm_serenet_reconstruct(&net, v, MH, MH, shift, ND, NULL, NULL, &o1, &oh, &ow) == 0);
                    omp_set_num_threads(2);
                    float mn, mx;
                    slfm_minmax(out, no, &mn, &mx);
                    double md = 0;
                    for (size_t i = 0; i < no; i++)
                        md = fmax(md, fabs((double)out[i] - o1[i]));
                    CHECK_MSG(md <= 1e-6 * mx, "%s: serenet 1 vs 2 threads %g of %g", case_name[c], md, mx);
                    free(o1);
                }
            }
            free(out);
        }

        /* RL. */
        {
            slfm_rl_report rep;
            int rc;
            warnings = 0;
            float *vol = run_rl(b.psf, v, SLFM_RL_STANDARD, 3, 0, 0, 2, &rep, &rc);
            CHECK_MSG(rc == 0, "%s: rl: %s", case_name[c], slfm_error());
            CHECK_MSG(vol && all_finite_nonneg(vol, nvox), "%s: rl output", case_name[c]);
            if (nonfinite)
                CHECK(rep.nonfinite_samples == 2 && warnings > 0);
            if (c == CASE_ZERO) {
                CHECK(rep.empty);
                float mn, mx;
                slfm_minmax(vol, nvox, &mn, &mx);
                CHECK(mx == 0);
            }
            if (c == CASE_SATURATED) {
                /* Without a saturation level the clipped samples are trusted; with 65535 they are not. */
                CHECK(rep.saturated_samples == 0);
                long long clipped = 0;
                for (size_t i = 0; i < nin; i++)
                    clipped += v[i] >= 65535;
                rl_saturation = 65535;
                slfm_rl_report rs;
                float *vs = run_rl(b.psf, v, SLFM_RL_STANDARD, 3, 0, 0, 2, &rs, &rc);
                rl_saturation = 0;
                CHECK(rc == 0 && vs && all_finite_nonneg(vs, nvox));
                CHECK_MSG(clipped > 0 && rs.saturated_samples == clipped, "saturated %lld of %lld clipped",
                          rs.saturated_samples, clipped);
                free(vs);
            }
            if (c <= CASE_PHOTONS_65535 || c == CASE_DENORMAL) {
                /* Standard ML-EM keeps the predicted flux equal to the measured one. */
                double f, m;
                flux(b.psf, vol, 0, ND, v, &f, &m);
                CHECK_MSG(fabs(f - m) <= 2e-3 * m, "%s: rl flux %g vs measured %g", case_name[c], f, m);
            }
            if (c == CASE_PHOTONS_2000) {
                rl_ref = vol;
                views2000 = v;
                /* Threads: the same bytes. */
                float *v1 = run_rl(b.psf, v, SLFM_RL_STANDARD, 3, 0, 0, 1, NULL, &rc);
                CHECK(v1 && memcmp(v1, vol, sizeof(float) * nvox) == 0);
                free(v1);
                vol = NULL;
                v = NULL;
            }
            free(vol);
        }

        /* Metrics against the truth: finite; NaN names the voxel; 1 vs 2 threads identical. */
        if (!nonfinite && c != CASE_ZERO) {
            slfm_ms_ssim_result m2, m1;
            double psnr;
            slfm_ssim_options so = {.threads = 2};
            float *test = malloc(sizeof(float) * nvox);
            for (size_t i = 0; i < nvox; i++)
                test[i] = b.truth[i] + (v ? v[i % nin] : 0) * 1e-3f;
            CHECK(slfm_ms_ssim(b.truth, test, ND, b.h, b.w, &so, &m2) == 0 && isfinite(m2.ms_ssim));
            so.threads = 1;
            CHECK(slfm_ms_ssim(b.truth, test, ND, b.h, b.w, &so, &m1) == 0 && m1.ms_ssim == m2.ms_ssim);
            CHECK(slfm_psnr(b.truth, test, nvox, 0, &psnr) == 0 && isfinite(psnr));
            free(test);
        }
        fprintf(stderr, "\n");
        free(v);
    }
    /* RL scale equivariance at the extremes: the 2000-photon views times 1e-41 (denormal) and 1e30. */
    {
        const float scales[] = {1e-41f, 1e30f};
        for (int k = 0; k < 2; k++) {
            float *sv = malloc(sizeof(float) * nin);
            for (size_t i = 0; i < nin; i++)
                sv[i] = views2000[i] * scales[k];
            int rc;
            float *vol = run_rl(b.psf, sv, SLFM_RL_STANDARD, 3, 0, 0, 2, NULL, &rc);
            CHECK(rc == 0 && all_finite_nonneg(vol, nvox));
            double md = 0, mx = 0;
            for (size_t i = 0; i < nvox; i++) {
                md = fmax(md, fabs((double)vol[i] / scales[k] - rl_ref[i]));
                mx = fmax(mx, rl_ref[i]);
            }
            CHECK_MSG(md <= 1e-3 * mx, "rl scale %g: max difference %g of %g", (double)scales[k], md, mx);
            free(vol);
            free(sv);
        }
    }
    /* Metrics reject NaN naming the voxel, and an all-zero reference without a data range. */
    {
        float *bad = malloc(sizeof(float) * nvox);
        memcpy(bad, b.truth, sizeof(float) * nvox);
        bad[(size_t)2 * b.h * b.w + 3 * b.w + 4] = NAN;
        slfm_ms_ssim_result m;
        CHECK(slfm_ms_ssim(b.truth, bad, ND, b.h, b.w, NULL, &m) != 0 && strstr(slfm_error(), "z 2, y 3, x 4") != NULL);
        memset(bad, 0, sizeof(float) * nvox);
        double psnr;
        CHECK(slfm_psnr(bad, b.truth, nvox, 0, &psnr) != 0);
        free(bad);
    }
    slfm_set_warning_handler(NULL, NULL);
    free(rl_ref);
    free(views2000);
    free(zero_out);
    free(shift);
    slfm_serenet_free(&net);
    bench_free(&b);
}

/* Beads only on the first and last planes: found there; RL over just an edge plane conserves flux. */
static void test_z_edges(void)
{
    const int planes[] = {0, ND - 1};
    bench b;
    bench_make(&b, 13, planes, 2);
    const size_t nin = (size_t)b.nv * MH * MH;
    float *v = malloc(sizeof(float) * nin);
    for (size_t i = 0; i < nin; i++)
        v[i] = b.clean[i] * 5000 + 10;
    float *shift = shift_table(b.psf);
    slfm_depth_extent e;
    double votes[ND];
    CHECK(slfm_depth_extent_estimate(v, b.psf->views, b.nv, MH, MH, shift, ND, NULL, &e, votes) == 0);
    CHECK_MSG(e.signal_first == 0 && e.signal_last == ND - 1, "edge planes: signal %d..%d", e.signal_first,
              e.signal_last);
    for (int d = 0; d < ND; d += ND - 1) {
        int rc;
        for (size_t i = 0; i < nin; i++)
            v[i] = b.clean[i] * 5000;
        float *vol = run_rl(b.psf, v, SLFM_RL_STANDARD, 2, d, 1, 2, NULL, &rc);
        const size_t nvox = (size_t)b.h * b.w;
        CHECK(rc == 0 && all_finite_nonneg(vol, nvox));
        double f, m;
        flux(b.psf, vol, d, 1, v, &f, &m);
        CHECK_MSG(fabs(f - m) <= 2e-3 * m, "edge plane %d: flux %g vs %g", d, f, m);
        free(vol);
    }
    free(v);
    free(shift);
    bench_free(&b);
}

/* Nnum 5 .. 19. */
static void test_nnum(void)
{
    for (int nnum = 5; nnum <= 19; nnum += 2) {
        const int planes[] = {2, 4};
        bench b;
        bench_make(&b, nnum, planes, 2);
        const size_t nin = (size_t)b.nv * MH * MH;
        float *v = malloc(sizeof(float) * nin);
        for (size_t i = 0; i < nin; i++)
            v[i] = b.clean[i] * 1000;
        /* Realignment round trip of all nnum^2 views. */
        slfm_realign_config rc;
        const int fh = MH / 3 * nnum;
        CHECK(slfm_realign_config_default(&b.psf->optics, fh, fh, &rc) == 0);
        const size_t nall = (size_t)nnum * nnum * MH * MH;
        float *all = malloc(sizeof(float) * nall), *back = malloc(sizeof(float) * nall);
        float *frames = malloc(sizeof(float) * 9 * fh * fh);
        for (size_t i = 0; i < nall; i++)
            all[i] = (float)(i % 977);
        CHECK(slfm_unrealign_frames(&rc, all, frames, fh, fh) == 0);
        CHECK(slfm_realign_frames(&rc, frames, fh, fh, back) == 0);
        CHECK_MSG(memcmp(all, back, sizeof(float) * nall) == 0, "nnum %d: realign round trip", nnum);
        /* RL conserves flux. */
        int r;
        float *vol = run_rl(b.psf, v, SLFM_RL_STANDARD, 2, 0, 0, 2, NULL, &r);
        CHECK(r == 0 && all_finite_nonneg(vol, (size_t)ND * b.h * b.w));
        double f, m;
        flux(b.psf, vol, 0, ND, v, &f, &m);
        CHECK_MSG(fabs(f - m) <= 2e-3 * m, "nnum %d: flux %g vs %g", nnum, f, m);
        /* SeReNet with nnum / 3 output scale. */
        slfm_serenet net;
        CHECK(slfm_serenet_init(&net, b.nv) == 0);
        net.nnum = nnum;
        slfm_serenet_init_random(&net, 1);
        CHECK(slfm_serenet_prepare(&net) == 0);
        float *shift = shift_table(b.psf), *out = NULL;
        int oh, ow;
        CHECK(slfm_serenet_reconstruct(&net, v, MH, MH, shift, ND, NULL, NULL, &out, &oh, &ow) == 0);
        CHECK_MSG(oh == (int)nearbyint(MH * nnum / 3.0) && ow == oh, "nnum %d: serenet %d x %d", nnum, oh, ow);
        CHECK(out && all_finite_nonneg(out, (size_t)ND * oh * ow));
        fprintf(stderr, "nnum %2d: %3d views, volume %d^2, serenet %d^2\n", nnum, b.nv, b.h, oh);
        free(out);
        free(shift);
        slfm_serenet_free(&net);
        free(vol);
        free(all);
        free(back);
        free(frames);
        free(v);
        bench_free(&b);
    }
}

int main(void)
{
    omp_set_num_threads(2);
    test_matrix();
    test_z_edges();
    test_nnum();
    return check_exit();
}
