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
#include "tests/scene_test_util.h"

#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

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
    make_scene(&s, 31, 24, 4, 8, 4, 24 * 13 / 3 - 4, 40, 7, false);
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

    make_scene(&s, 7, 48, 0, 6, 6, 34, 30, 7, false);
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
