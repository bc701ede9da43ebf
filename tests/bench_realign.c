/* Benchmark: realignment of 9 camera frames (default 2048 x 2048 Mono16-sized, 63x-1.4 geometry) into
 * the 169 views, on an integer grid and on a calibrated (non-integer, rotated) grid, and one sliding-window
 * push, against a naive baseline measured in the same run (per view and sample: recompute the source
 * pixel, read it). Prints figures; never fails on timing. Usage: bench_realign [frame_size] [repeats] */
#include "recon/realign.h"
#include "recon/rng.h"

#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static void naive(const slfm_realign_config *c, const float *frames, int w, float *views)
{
    const int nnum = c->nnum, s = c->scan, vh = s * c->grid.rows, vw = s * c->grid.cols, cc = nnum / 2;
    for (int t = 0; t < s * s; t++) {
        const int i = c->order[t] / s, j = c->order[t] % s;
        for (int a = 0; a < nnum * nnum; a++)
            for (int p = 0; p < c->grid.rows; p++)
                for (int q = 0; q < c->grid.cols; q++) {
                    int y = (int)c->grid.offset_y - cc + p * nnum + a / nnum;
                    int x = (int)c->grid.offset_x - cc + q * nnum + a % nnum;
                    views[(size_t)a * vh * vw + (size_t)(s * p + i) * vw + s * q + j] =
                        frames[(size_t)t * w * w + (size_t)y * w + x];
                }
    }
}

int main(int argc, char **argv)
{
    const int size = argc > 1 ? atoi(argv[1]) : 2048, reps = argc > 2 ? atoi(argv[2]) : 5;
    slfm_optics o;
    slfm_optics_preset("63x-1.4", &o);
    slfm_realign_config c;
    if (slfm_realign_config_default(&o, size, size, &c) != 0)
        return 1;
    const size_t flen = (size_t)size * size, vlen = slfm_realign_views_len(&c);
    float *frames = malloc(sizeof(float) * flen * 9), *views = malloc(sizeof(float) * vlen);
    if (!frames || !views)
        return 1;
    slfm_rng r;
    slfm_rng_seed(&r, 1);
    for (size_t i = 0; i < flen * 9; i++)
        frames[i] = (float)(slfm_rng_u64(&r) >> 52);
    double best_naive = 1e9, best = 1e9, best_nonint = 1e9, best_push = 1e9;
    for (int k = 0; k < reps; k++) {
        double t0 = now();
        naive(&c, frames, size, views);
        double t1 = now();
        slfm_realign_frames(&c, frames, size, size, views);
        double t2 = now();
        if (t1 - t0 < best_naive) best_naive = t1 - t0;
        if (t2 - t1 < best) best = t2 - t1;
    }
    slfm_realign_config cn = c;
    cn.grid.pitch = 13.05;
    cn.grid.rotation = 0.003;
    cn.grid.offset_y = 7.3;
    cn.grid.offset_x = 6.6;
    slfm_lenslet_grid_fit(&cn.grid, 13, size, size);
    float *views2 = malloc(sizeof(float) * slfm_realign_views_len(&cn));
    slfm_realigner *rl;
    if (!views2 || slfm_realigner_create(&c, size, size, &rl) != 0)
        return 1;
    for (int k = 0; k < reps; k++) {
        double t0 = now();
        slfm_realign_frames(&cn, frames, size, size, views2);
        double t1 = now();
        slfm_realigner_push(rl, frames + (size_t)(k % 9) * flen, k);
        double t2 = now();
        if (t1 - t0 < best_nonint) best_nonint = t1 - t0;
        if (t2 - t1 < best_push) best_push = t2 - t1;
    }
    printf("realign 9 frames of %dx%d -> 169 views of %dx%d (best of %d):\n", size, size, slfm_realign_view_height(&c),
           slfm_realign_view_width(&c), reps);
    printf("  naive baseline      %8.1f ms\n", best_naive * 1e3);
    printf("  integer grid        %8.1f ms  (%.2fx the baseline, %.0f Mpixel/s)\n", best * 1e3, best_naive / best,
           9.0 * flen / best / 1e6);
    printf("  calibrated grid     %8.1f ms  (bilinear, %dx%d lenslets)\n", best_nonint * 1e3, cn.grid.rows, cn.grid.cols);
    printf("  sliding push        %8.1f ms  per camera frame (%.0f frames/s)\n", best_push * 1e3, 1 / best_push);
    slfm_realigner_free(rl);
    free(frames);
    free(views);
    free(views2);
    return 0;
}
