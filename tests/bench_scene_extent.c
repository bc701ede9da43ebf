/* Benchmark (figures, not pass/fail): how much time modelling only what a scene needs saves, against the
 * work it skips, both measured in the same run. SeReNet (random weights: the speed does not depend on
 * them) on simulated beads occupying planes 4..8 of 31 (depth skipping) and on beads in the left sixth
 * of the field (tile skipping, patches of 12 measurement pixels); RL 5 iterations on the depth scene.
 * Prints seconds (best of `repeats`), the skipped run's share of the full run's time, and its share of
 * the work (MACs, or planes for RL). Usage: bench_scene_extent [repeats]. */
#include "recon/projector.h"
#include "recon/rl.h"
#include "recon/scene_extent.h"
#include "recon/serenet.h"
#include "tests/check.h"
#include "tests/rl_test_util.h"

#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    slfm_psf *psf;
    int nd, h, w, mh;
    float *truth, *meas, *shift;
} scene;

static void make_scene(scene *s, int nd, int mh, int z0, int z1, int x0, int x1, int beads)
{
    const synth_psf_spec sp = {.scan = 3, .ndepths = nd, .radius = 26, .slope = 0.3, .sigma0 = 1.2, .sigma_per_depth = 0.1};
    s->psf = synth_psf(&sp);
    s->nd = nd;
    s->mh = mh;
    s->h = s->w = mh * 13 / 3;
    s->truth = calloc((size_t)nd * s->h * s->w, sizeof(float));
    slfm_rng r;
    slfm_rng_seed(&r, 7);
    for (int b = 0; b < beads; b++) {
        const int z = z0 + (int)slfm_rng_below(&r, (uint32_t)(z1 - z0 + 1));
        const int y = 4 + (int)slfm_rng_below(&r, (uint32_t)(s->h - 8)), x = x0 + (int)slfm_rng_below(&r, (uint32_t)(x1 - x0));
        s->truth[((size_t)z * s->h + y) * s->w + x] += (float)slfm_rng_range(&r, 0.5, 1.0);
    }
    const int nv = s->psf->nviews;
    s->meas = malloc(sizeof(float) * (size_t)nv * mh * mh);
    slfm_projector *pr;
    const slfm_projector_options po = {.height = s->h, .width = s->w, .mheight = mh, .mwidth = mh};
    CHECK(slfm_projector_create(s->psf, &po, &pr) == 0);
    int views[64];
    for (int a = 0; a < nv; a++)
        views[a] = a;
    CHECK(slfm_projector_forward(pr, s->truth, views, nv, s->meas) == 0);
    slfm_projector_free(pr);
    for (size_t i = 0; i < (size_t)nv * mh * mh; i++) {
        slfm_rng g = slfm_rng_fork(&r, i);
        const float v = (s->meas[i] > 0 ? s->meas[i] : 0) * 20000.0f + 20.0f + 2.0f * (float)slfm_rng_normal(&g);
        s->meas[i] = v > 0 ? v : 0;
    }
    s->shift = malloc(sizeof(float) * 2 * (size_t)nv * nd);
    for (size_t i = 0; i < 2 * (size_t)nv * nd; i++)
        s->shift[i] = s->psf->centroid[i] * 3.0f / 13.0f;
}

static void free_scene(scene *s)
{
    slfm_psf_free(s->psf);
    free(s->truth);
    free(s->meas);
    free(s->shift);
}

static double serenet_time(const slfm_serenet *net, const scene *s, int first, int count, float level, int patch,
                           int repeats, slfm_serenet_work *work)
{
    double best = 1e30;
    for (int k = 0; k < repeats; k++) {
        slfm_serenet_options o;
        slfm_serenet_options_default(&o);
        o.patch = patch;
        o.overlap = patch ? 2 : 0;
        o.empty_level = level;
        o.work = work;
        float *vol;
        int oh, ow;
        const double t0 = omp_get_wtime();
        CHECK(slfm_serenet_reconstruct_depths(net, s->meas, s->mh, s->mh, s->shift, s->nd, first, count, &o, NULL, &vol,
                                              &oh, &ow, NULL, NULL) == 0);
        const double t = omp_get_wtime() - t0;
        best = t < best ? t : best;
        free(vol);
    }
    return best;
}

static double rl_time(const scene *s, int first, int count, int repeats)
{
    double best = 1e30;
    for (int k = 0; k < repeats; k++) {
        slfm_rl_options o;
        slfm_rl_options_default(&o);
        o.iterations = 5;
        o.mheight = o.mwidth = s->mh;
        o.background = 20;
        o.depth_first = first;
        o.depth_count = count;
        slfm_rl *rl;
        CHECK(slfm_rl_create(s->psf, &o, &rl) == 0);
        float *vol = malloc(sizeof(float) * (size_t)count * s->h * s->w);
        const double t0 = omp_get_wtime();
        CHECK(slfm_rl_run(rl, s->meas, NULL, vol, false, NULL, NULL) == 0);
        const double t = omp_get_wtime() - t0;
        best = t < best ? t : best;
        free(vol);
        slfm_rl_free(rl);
    }
    return best;
}

int main(int argc, char **argv)
{
    const int repeats = argc > 1 ? atoi(argv[1]) : 3;
    double load[1] = {0};
    FILE *f = fopen("/proc/loadavg", "r");
    if (f) {
        if (fscanf(f, "%lf", &load[0]) != 1)
            load[0] = -1;
        fclose(f);
    }
    printf("bench_scene_extent: %d threads, best of %d, load average %.2f at start (figures, not pass/fail)\n",
           omp_get_max_threads(), repeats, load[0]);
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, 49) == 0);
    slfm_serenet_init_random(&net, 3);
    CHECK(slfm_serenet_prepare(&net) == 0);

    scene s;
    make_scene(&s, 31, 24, 4, 8, 4, 24 * 13 / 3 - 4, 40);
    slfm_depth_extent e;
    double t0 = omp_get_wtime();
    CHECK(slfm_depth_extent_estimate(s.meas, s.psf->views, 49, s.mh, s.mh, s.shift, s.nd, NULL, &e, NULL) == 0);
    const double t_est = omp_get_wtime() - t0;
    slfm_serenet_work wf, ws;
    const double tf = serenet_time(&net, &s, 0, s.nd, 0, 0, repeats, &wf);
    const double ts = serenet_time(&net, &s, e.first, e.count, 0, 0, repeats, &ws);
    printf("beads (single voxels) in planes 4..8 of 31 (24^2 views): signal found in %d..%d, modelled %d..%d, in %.3f s; "
           "serenet full %.3f s, over the range %.3f s: time %.2f of full, work %.2f\n", e.signal_first, e.signal_last,
           e.first, e.first + e.count - 1, t_est, tf, ts, ts / tf, ws.macs_done / wf.macs_done);
    const double rf = rl_time(&s, 0, s.nd, repeats), rs = rl_time(&s, e.first, e.count, repeats);
    printf("  rl 5 iterations full %.3f s, over the range %.3f s: time %.2f of full, work %.2f\n", rf, rs, rs / rf,
           (double)e.count / s.nd);
    free_scene(&s);

    make_scene(&s, 7, 48, 0, 6, 6, 34, 30);
    const float level = slfm_serenet_noise_floor(s.meas, 49, s.mh, s.mh, 0);
    const double pf = serenet_time(&net, &s, 0, s.nd, 0, 12, repeats, &wf);
    const double ps = serenet_time(&net, &s, 0, s.nd, level, 12, repeats, &ws);
    printf("beads in the left sixth (48^2 views, 7 depths, patch 12): serenet all patches %.3f s, %d of %d skipped "
           "%.3f s: time %.2f of full, work %.2f\n", pf, ws.patches_skipped, ws.patches, ps, ps / pf,
           ws.macs_done / ws.macs_full);
    free_scene(&s);
    slfm_serenet_free(&net);
    return check_exit();
}
