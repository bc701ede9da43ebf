/* Modelling only what a scene needs (recon/scene_extent.h, issue 9 §3): on simulated samples that
 * occupy a fraction of the depth range or of the field, the occupied depths are found from the
 * measurement, and SeReNet / RL over them agree with full modelling while the work skipped is counted.
 *
 * No trained SeReNet model exists yet, so two stand-ins are used: random weights (PyTorch's
 * initialisation), whose output means nothing but must be reproduced exactly on the modelled depths,
 * and a hand-built "refocus and threshold" model (conv 1 averages the depth-decomposed views and
 * subtracts a level, convs 2-9 pass channel 0 through) whose output, like a trained model's, is
 * background where nothing is in focus. */
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/projector.h"
#include "recon/rl.h"
#include "recon/scene_extent.h"
#include "recon/serenet.h"
#include "tests/check.h"
#include "tests/scene_test_util.h"

#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

enum { ND = 31 };

/* Conv 1: channel 0 = mean of the views minus `level`; convs 2-9 pass channel 0 on. */
static void refocus_model(slfm_serenet *net, float level)
{
    CHECK(slfm_serenet_init(net, 49) == 0);
    memset(net->params, 0, sizeof(float) * net->num_params);
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        float *wt = net->params + net->offset[2 * i];
        const int cin = net->cin[i];
        if (i == 0)
            for (int a = 0; a < cin; a++)
                wt[a * 27 + 13] = 1.0f / cin;
        else
            wt[13] = 1.0f; /* [cout 0][cin 0][1][1][1] */
    }
    net->params[net->offset[1]] = -level;
    CHECK(slfm_serenet_prepare(net) == 0);
}

static double ms_ssim(const float *ref, const float *test, int d, int h, int w)
{
    slfm_ms_ssim_result r;
    slfm_ssim_options o = {.window = SLFM_SSIM_WINDOW_AUTO};
    CHECK(slfm_ms_ssim(ref, test, d, h, w, &o, &r) == 0);
    return r.ms_ssim;
}

static void test_depth_extent(void)
{
    /* Beads in planes 4..8 of 31 over the whole field. */
    scene s;
    make_scene(&s, ND, 24, 4, 8, 4, 24 * 13 / 3 - 4, 40, 7, true);
    double energy[ND];
    slfm_depth_extent e;
    CHECK(slfm_depth_extent_estimate(s.meas, s.psf->views, 49, s.mh, s.mw, s.shift, ND, NULL, &e, energy) == 0);
    fprintf(stderr, "depth extent: signal %d..%d, modelled %d + %d of %d, noise sigma %.3f, %lld pixels voted\n",
            e.signal_first, e.signal_last, e.first, e.count, ND, e.noise_sigma, e.pixels);
    for (int d = 0; d < ND; d++)
        fprintf(stderr, "  votes[%2d] = %5.0f%s\n", d, energy[d], d >= 4 && d <= 8 ? "  (beads)" : "");
    /* Every occupied plane found, and the estimate tight enough to skip most of the range. */
    CHECK(e.signal_first >= 0 && e.signal_first <= 4 && e.signal_last >= 8);
    CHECK(e.signal_first >= 1 && e.signal_last <= 11);
    CHECK(e.first == e.signal_first - 2 && e.count == e.signal_last - e.signal_first + 5);
    CHECK(e.noise_sigma > 1.0 && e.noise_sigma < 3.0); /* the simulated sigma is 2 */
    /* Thread-count independence. */
    slfm_depth_extent e1;
    double energy1[ND];
    const int nt = omp_get_max_threads();
    omp_set_num_threads(1);
    CHECK(slfm_depth_extent_estimate(s.meas, s.psf->views, 49, s.mh, s.mw, s.shift, ND, NULL, &e1, energy1) == 0);
    omp_set_num_threads(nt);
    CHECK(memcmp(energy, energy1, sizeof energy) == 0);

    /* A scene with nothing in it (background and noise only) is empty. */
    float *flat = malloc(sizeof(float) * 49 * s.mh * s.mw);
    slfm_rng r;
    slfm_rng_seed(&r, 3);
    for (int i = 0; i < 49 * s.mh * s.mw; i++)
        flat[i] = 20.0f + 2.0f * (float)slfm_rng_normal(&r);
    CHECK(slfm_depth_extent_estimate(flat, s.psf->views, 49, s.mh, s.mw, s.shift, ND, NULL, &e, NULL) == 0);
    CHECK_INT(e.count, 0);
    CHECK_INT(e.signal_first, -1);
    /* Bad input: a NaN names the view. */
    flat[5 * s.mh * s.mw + 7] = NAN;
    CHECK(slfm_depth_extent_estimate(flat, s.psf->views, 49, s.mh, s.mw, s.shift, ND, NULL, &e, NULL) != 0);
    CHECK(strstr(slfm_error(), "view 5") != NULL);
    free(flat);

    /* SeReNet over the modelled depths. Random weights: the modelled planes equal a full run's. */
    CHECK(slfm_depth_extent_estimate(s.meas, s.psf->views, 49, s.mh, s.mw, s.shift, ND, NULL, &e, NULL) == 0);
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, 49) == 0);
    slfm_serenet_init_random(&net, 11);
    CHECK(slfm_serenet_prepare(&net) == 0);
    slfm_serenet_options opt;
    slfm_serenet_options_default(&opt);
    opt.raw_output = true;
    slfm_serenet_work wf, ws;
    float *full = NULL, *part = NULL;
    int oh, ow, oh2, ow2, nf, nc;
    opt.work = &wf;
    CHECK(slfm_serenet_reconstruct(&net, s.meas, s.mh, s.mw, s.shift, ND, &opt, NULL, &full, &oh, &ow) == 0);
    opt.work = &ws;
    CHECK(slfm_serenet_reconstruct_depths(&net, s.meas, s.mh, s.mw, s.shift, ND, e.first, e.count, &opt, NULL, &part,
                                          &oh2, &ow2, &nf, &nc) == 0);
    CHECK(oh == oh2 && ow == ow2);
    const size_t plane = (size_t)oh * ow;
    double maxdiff = 0, maxabs = 0;
    for (size_t i = (size_t)e.first * plane; i < (size_t)(e.first + e.count) * plane; i++) {
        maxdiff = fmax(maxdiff, fabs((double)full[i] - part[i]));
        maxabs = fmax(maxabs, fabs((double)full[i]));
    }
    bool outside_zero = true;
    for (size_t i = 0; i < (size_t)ND * plane; i++)
        if ((i < (size_t)e.first * plane || i >= (size_t)(e.first + e.count) * plane) && part[i] != 0)
            outside_zero = false;
    CHECK_MSG(maxdiff <= 1e-5 * maxabs, "random weights: modelled planes differ by %g (max %g)", maxdiff, maxabs);
    CHECK(outside_zero);
    CHECK_INT(nf, e.first - 9 > 0 ? e.first - 9 : 0);
    CHECK_INT(nf + nc, e.first + e.count + 9 < ND ? e.first + e.count + 9 : ND);
    /* Work: the network ran over nc of ND planes, plus the depth margin's planes beyond each end of the
     * table that the run reaches (a full run has them at both ends), each layer over the planes within its
     * reach of the kept ones. */
    const int margin = opt.depth_margin, m_lo = nf == 0 ? margin : 0, m_hi = nf + nc == ND ? margin : 0;
    CHECK(margin == SLFM_SERENET_DEPTH_MARGIN_DEFAULT);
    CHECK_CLOSE(ws.macs_full, wf.macs_full, 1e-9);
    CHECK_CLOSE(ws.macs_done / wf.macs_done,
                slfm_serenet_macs_kept(&net, nc + m_lo + m_hi, e.first - nf + m_lo, e.count, 8, 8) /
                    slfm_serenet_macs_kept(&net, ND + 2 * margin, margin, ND, 8, 8),
                1e-9);
    CHECK(ws.macs_done / wf.macs_done < (double)(nc + m_lo + m_hi) / (ND + 2 * margin)); /* context trimmed */
    fprintf(stderr, "serenet depth skip: network over %d of %d planes, MACs %.3g of %.3g (%.0f %% skipped)\n", nc, ND,
            ws.macs_done, wf.macs_done, 100.0 * (1 - ws.macs_done / wf.macs_done));
    /* Ranges that reach an end of the table run over the depth margin beyond it, as a full run does: the
     * first 2 and the last 2 planes equal the full run's. */
    for (int end = 0; end < 2; end++) {
        free(part);
        part = NULL;
        const int f0 = end ? ND - 2 : 0;
        opt.work = NULL;
        CHECK(slfm_serenet_reconstruct_depths(&net, s.meas, s.mh, s.mw, s.shift, ND, f0, 2, &opt, NULL, &part, &oh2,
                                              &ow2, &nf, &nc) == 0);
        maxdiff = 0;
        for (size_t i = (size_t)f0 * plane; i < (size_t)(f0 + 2) * plane; i++)
            maxdiff = fmax(maxdiff, fabs((double)full[i] - part[i]));
        CHECK_MSG(maxdiff <= 1e-5 * maxabs, "planes %d-%d with the depth margin: differ by %g (max %g)", f0, f0 + 1,
                  maxdiff, maxabs);
    }
    free(full);
    free(part);
    slfm_serenet_free(&net);

    /* The refocus-and-threshold model: whole volumes agree (MS-SSIM within 0.01 of identical). */
    float vmax = 0;
    for (int i = 0; i < 49 * s.mh * s.mw; i++)
        vmax = s.meas[i] > vmax ? s.meas[i] : vmax;
    refocus_model(&net, 0.3f * vmax);
    opt.raw_output = false;
    opt.work = NULL;
    CHECK(slfm_serenet_reconstruct(&net, s.meas, s.mh, s.mw, s.shift, ND, &opt, NULL, &full, &oh, &ow) == 0);
    CHECK(slfm_serenet_reconstruct_depths(&net, s.meas, s.mh, s.mw, s.shift, ND, e.first, e.count, &opt, NULL, &part,
                                          &oh2, &ow2, NULL, NULL) == 0);
    float fmax_ = 0;
    for (size_t i = 0; i < (size_t)ND * plane; i++)
        fmax_ = full[i] > fmax_ ? full[i] : fmax_;
    CHECK(fmax_ > 0); /* the model sees the beads */
    const double m = ms_ssim(full, part, ND, oh, ow);
    fprintf(stderr, "refocus model: MS-SSIM(full, depth-skipped) = %.6f\n", m);
    CHECK(m >= 0.99);
    free(full);
    free(part);
    slfm_serenet_free(&net);

    /* RL over the modelled depths agrees with RL over all (MS-SSIM); the relative L2 errors against the
     * truth are printed (MS-SSIM of sparse crosses against a 3-iteration RL volume is ~0 either way). */
    const int iters = 3;
    const size_t nvox = (size_t)ND * s.h * s.w;
    float *rl_full = malloc(sizeof(float) * nvox);
    float *rl_part = calloc(nvox, sizeof(float));
    double err[2];
    for (int k = 0; k < 2; k++) {
        slfm_rl_options o;
        slfm_rl_options_default(&o);
        o.iterations = iters;
        o.mheight = s.mh;
        o.mwidth = s.mw;
        o.background = 20;
        if (k == 1) {
            o.depth_first = e.first;
            o.depth_count = e.count;
        }
        slfm_rl *rl;
        CHECK(slfm_rl_create(s.psf, &o, &rl) == 0);
        int d, h, w;
        slfm_rl_geometry(rl, &d, &h, &w);
        CHECK_INT(d, k ? e.count : ND);
        float *dst = k ? rl_part + (size_t)e.first * s.h * s.w : rl_full;
        CHECK(slfm_rl_run(rl, s.meas, NULL, dst, false, NULL, NULL) == 0);
        slfm_rl_free(rl);
        const float *x = k ? rl_part : rl_full;
        double num = 0, den = 0;
        for (size_t i = 0; i < nvox; i++) {
            const double t = s.truth[i] * 20000.0;
            num += (x[i] - t) * (x[i] - t);
            den += t * t;
        }
        err[k] = sqrt(num / den);
    }
    const double m_rl = ms_ssim(rl_full, rl_part, ND, s.h, s.w);
    fprintf(stderr, "RL %d iterations: relative error vs truth full %.4f, over %d of %d planes %.4f (work %.0f %%); "
            "MS-SSIM(full, skipped) %.4f\n", iters, err[0], e.count, ND, err[1], 100.0 * e.count / ND, m_rl);
    CHECK(m_rl >= 0.99);
    free(rl_full);
    free(rl_part);
    free_scene(&s);
}

static void test_empty_tiles(void)
{
    /* Beads over every depth but only in the left sixth of the field (columns < 34 of 208), 7 depths. */
    scene s;
    const int nd = 7;
    make_scene(&s, nd, 48, 0, nd - 1, 6, 34, 30, 9, true);
    const float level = slfm_serenet_noise_floor(s.meas, 49, s.mh, s.mw, 0);
    fprintf(stderr, "noise floor %.3f (sigma %.3f)\n", level, slfm_views_noise_sigma(s.meas, 49, s.mh, s.mw));
    CHECK(level > 10 && level < 40); /* 10 sigma, sigma 2 */
    slfm_serenet net;
    slfm_serenet_options opt;
    slfm_serenet_options_default(&opt);
    opt.patch = 12;
    opt.overlap = 2;
    float *full, *skip;
    int oh, ow;
    slfm_serenet_work wf, ws;

    /* Random weights, raw output: every pixel a computed patch covers equals the full run's. */
    CHECK(slfm_serenet_init(&net, 49) == 0);
    slfm_serenet_init_random(&net, 5);
    CHECK(slfm_serenet_prepare(&net) == 0);
    opt.raw_output = true;
    opt.work = &wf;
    CHECK(slfm_serenet_reconstruct(&net, s.meas, s.mh, s.mw, s.shift, nd, &opt, NULL, &full, &oh, &ow) == 0);
    opt.work = &ws;
    opt.empty_level = level;
    CHECK(slfm_serenet_reconstruct(&net, s.meas, s.mh, s.mw, s.shift, nd, &opt, NULL, &skip, &oh, &ow) == 0);
    const size_t n = (size_t)nd * oh * ow;
    double maxdiff = 0, maxabs = 0;
    size_t background = 0;
    for (size_t i = 0; i < n; i++) {
        if (skip[i] == 0) {
            background++;
            continue;
        }
        maxdiff = fmax(maxdiff, fabs((double)full[i] - skip[i]));
        maxabs = fmax(maxabs, fabs((double)full[i]));
    }
    fprintf(stderr, "empty tiles: %d of %d patches skipped, MACs %.3g of %.3g; %zu of %zu voxels background\n",
            ws.patches_skipped, ws.patches, ws.macs_done, ws.macs_full, background, n);
    CHECK_MSG(maxdiff <= 1e-5 * maxabs, "computed pixels differ by %g (max %g)", maxdiff, maxabs);
    CHECK(ws.patches == wf.patches && wf.patches_skipped == 0 && wf.macs_done == wf.macs_full);
    CHECK(ws.patches_skipped >= ws.patches / 3); /* three quarters of the field is empty */
    CHECK(ws.patches_skipped < ws.patches);
    CHECK(ws.macs_done < ws.macs_full && ws.macs_full == wf.macs_full);
    CHECK(background > 0 && background < n);
    free(full);
    free(skip);
    slfm_serenet_free(&net);

    /* The refocus-and-threshold model: skipped and full volumes agree. */
    float vmax = 0;
    for (int i = 0; i < 49 * s.mh * s.mw; i++)
        vmax = s.meas[i] > vmax ? s.meas[i] : vmax;
    refocus_model(&net, 0.3f * vmax);
    opt.raw_output = false;
    opt.work = NULL;
    opt.empty_level = 0;
    CHECK(slfm_serenet_reconstruct(&net, s.meas, s.mh, s.mw, s.shift, nd, &opt, NULL, &full, &oh, &ow) == 0);
    opt.empty_level = level;
    CHECK(slfm_serenet_reconstruct(&net, s.meas, s.mh, s.mw, s.shift, nd, &opt, NULL, &skip, &oh, &ow) == 0);
    const double m = ms_ssim(full, skip, nd, oh, ow);
    fprintf(stderr, "refocus model: MS-SSIM(full, tiles skipped) = %.6f\n", m);
    CHECK(m >= 0.99);
    free(full);
    free(skip);
    slfm_serenet_free(&net);

    /* All-background input: every patch skipped, the volume all zero. */
    for (int i = 0; i < 49 * s.mh * s.mw; i++)
        s.meas[i] = 20.0f + (float)(i % 3);
    CHECK(slfm_serenet_init(&net, 49) == 0);
    slfm_serenet_init_random(&net, 5);
    CHECK(slfm_serenet_prepare(&net) == 0);
    opt.work = &ws;
    opt.empty_level = 10;
    CHECK(slfm_serenet_reconstruct(&net, s.meas, s.mh, s.mw, s.shift, nd, &opt, NULL, &skip, &oh, &ow) == 0);
    CHECK_INT(ws.patches_skipped, ws.patches);
    CHECK(ws.macs_done == 0);
    bool zero = true;
    for (size_t i = 0; i < n; i++)
        zero = zero && skip[i] == 0;
    CHECK(zero);
    free(skip);
    slfm_serenet_free(&net);
    free_scene(&s);
}

/* The plane rule (slfm_depth_votes_range): a structure whose pixels vote 1-2 per plane over the planes it
 * crosses (a tube running through depth; the coherence's depth resolution is a few planes) is occupied
 * over those planes; isolated stray votes, and sparse ones, are not; counting each plane alone (window
 * 0, the rule before session 6) drops the tube. */
static void test_votes_range(void)
{
    enum { NV = 60 };
    long long v[NV] = {0};
    v[5] = v[6] = v[7] = 10;               /* a bright bead layer */
    const int tube[] = {1, 2, 0, 1, 2, 1, 1, 0, 2, 2, 1}; /* planes 20..30 */
    for (int k = 0; k < 11; k++)
        v[20 + k] = tube[k];
    v[45] = v[51] = 1;                     /* strays, 6 planes apart */
    slfm_depth_extent e;
    slfm_depth_votes_range(v, NV, 3, 2, 2, &e);
    CHECK_INT(e.signal_first, 5);
    CHECK_INT(e.signal_last, 30);           /* the tube's last voted plane, not a stray */
    CHECK_INT(e.first, 3);
    CHECK_INT(e.count, 30);                 /* 3..32 */
    slfm_depth_votes_range(v, NV, 3, 0, 2, &e);
    CHECK_INT(e.signal_last, 7);            /* per plane: the tube is lost */
    /* A window wide enough to join the strays joins them (3 votes needed: they have 2). */
    slfm_depth_votes_range(v, NV, 3, 6, 0, &e);
    CHECK_INT(e.signal_last, 30);
    /* One plane with enough votes at the top, margin clipped; no votes: empty. */
    memset(v, 0, sizeof v);
    v[NV - 1] = 3;
    slfm_depth_votes_range(v, NV, 3, 2, 4, &e);
    CHECK(e.signal_first == NV - 1 && e.signal_last == NV - 1 && e.first == NV - 5 && e.count == 5);
    v[NV - 1] = 0;
    slfm_depth_votes_range(v, NV, 3, 2, 2, &e);
    CHECK(e.signal_first == -1 && e.signal_last == -1 && e.count == 0);
}

/* End to end: a dim tube running steeply through planes 12..22 (20 volume pixels, 4.6 measurement pixels,
 * of lateral travel: under half a pixel per plane, like the tubes of the 15^2-view trade scenes) beside
 * three beads in planes 3..5, under ten noise seeds. The modelled range must reach the tube's last plane
 * (margin included) for nearly every seed, and more often than counting each plane's votes alone (which
 * the range always contains: a wider window only adds planes). */
static void test_tube_across_depths(void)
{
    const int z0 = 12, z1 = 22, seeds = 10;
    int kept = 0, kept_per_plane = 0;
    for (int seed = 0; seed < seeds; seed++) {
        scene s;
        new_scene(&s, ND, 24);
        for (int x = 20; x < 40; x++) {
            const int z = z0 + (x - 20) * (z1 - z0 + 1) / 20;
            s.truth[((size_t)z * s.h + 50) * s.w + x] += 0.1f;
        }
        s.truth[((size_t)3 * s.h + 20) * s.w + 30] = 0.9f;
        s.truth[((size_t)4 * s.h + 80) * s.w + 70] = 0.8f;
        s.truth[((size_t)5 * s.h + 30) * s.w + 85] = 0.9f;
        slfm_rng r;
        slfm_rng_seed(&r, 17 + (uint64_t)seed);
        observe_scene(&s, &r);
        double votes[ND];
        slfm_depth_extent e, plane;
        CHECK(slfm_depth_extent_estimate(s.meas, s.psf->views, 49, s.mh, s.mw, s.shift, ND, NULL, &e, votes) == 0);
        slfm_depth_extent_options o;
        slfm_depth_extent_options_default(&o);
        o.vote_window = -1;
        CHECK(slfm_depth_extent_estimate(s.meas, s.psf->views, 49, s.mh, s.mw, s.shift, ND, &o, &plane, NULL) == 0);
        /* The widest pair of the synthetic PSF (|u| = 4, slope 0.3 volume pixels per plane and unit of u,
         * 3/13 measurement pixels each) separates by 2 x 4 x 0.3 x 3/13 = 0.55 pixel per plane: W = 2. */
        CHECK_INT(e.vote_window, 2);
        CHECK_INT(plane.vote_window, 0);
        CHECK(e.first <= plane.first && e.first + e.count >= plane.first + plane.count);
        CHECK(e.first <= 3 && e.count < ND);
        const int last = e.first + e.count - 1, last_plane = plane.first + plane.count - 1;
        kept += last >= z1;
        kept_per_plane += last_plane >= z1;
        fprintf(stderr, "tube in planes %d..%d, seed %d: modelled %d..%d (each plane alone: %d..%d); votes", z0, z1,
                seed, e.first, last, plane.first, last_plane);
        for (int d = 0; d < ND; d++)
            fprintf(stderr, " %.0f", votes[d]);
        fprintf(stderr, "\n");
        free_scene(&s);
    }
    fprintf(stderr, "tube: its last plane modelled for %d of %d seeds (each plane alone: %d)\n", kept, seeds,
            kept_per_plane);
    CHECK(kept >= 8);
    CHECK(kept > kept_per_plane);
}

int main(void)
{
    test_votes_range();
    test_tube_across_depths();
    test_depth_extent();
    test_empty_tiles();
    return check_exit();
}
