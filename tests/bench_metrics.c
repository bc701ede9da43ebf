/* Benchmark: SSIM, MS-SSIM, PSNR and bead FWHM on a 101 x 429 x 429 volume (the 63x-1.4 grid), with
 * 1 thread and with all threads. Baseline in the same run: one MSE pass (reading both volumes once), so
 * each metric's cost is also printed as a multiple of touching the data.
 *   bench_metrics [depth height width]                                  */
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/rng.h"

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <time.h>

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

/* Best of `reps` runs of the metric, seconds. */
#define TIME_BEST(reps, expr)                                                                           \
    ({                                                                                                  \
        double best_ = 1e30;                                                                            \
        for (int r_ = 0; r_ < (reps); r_++) {                                                           \
            double t0_ = now();                                                                         \
            if ((expr) != 0) {                                                                          \
                fprintf(stderr, "bench_metrics: %s\n", slfm_error());                                   \
                exit(1);                                                                                \
            }                                                                                           \
            double dt_ = now() - t0_;                                                                   \
            best_ = dt_ < best_ ? dt_ : best_;                                                          \
        }                                                                                               \
        best_;                                                                                          \
    })

int main(int argc, char **argv)
{
    int d = 101, h = 429, w = 429;
    if (argc == 4)
        d = atoi(argv[1]), h = atoi(argv[2]), w = atoi(argv[3]);
    const size_t n = (size_t)d * h * w;
    float *x = malloc(n * sizeof *x), *y = malloc(n * sizeof *y);
    if (!x || !y)
        return 1;
    slfm_rng r;
    slfm_rng_seed(&r, 1);
    for (size_t i = 0; i < n; i++) {
        x[i] = (float)(100 * slfm_rng_uniform(&r));
        y[i] = x[i] + (float)(10 * slfm_rng_normal(&r));
    }
    /* A few bright beads for the FWHM timing. */
    for (int k = 0; k < 64; k++) {
        int bz = 20 + (k % 4) * 20, by = 30 + (k / 8) * 50, bx = 30 + (k % 8) * 50;
        for (int dz = -6; dz <= 6; dz++)
            for (int dy = -6; dy <= 6; dy++)
                for (int dx = -6; dx <= 6; dx++)
                    if (bz + dz < d && by + dy < h && bx + dx < w)
                        y[((size_t)(bz + dz) * h + by + dy) * w + bx + dx] +=
                            (float)(5000 * exp(-(dx * dx + dy * dy) / 3.0 - dz * dz / 8.0));
    }
    const int all = omp_get_max_threads();
    printf("metrics benchmark: %d x %d x %d volume, %d threads available (best of 3)\n", d, h, w, all);
    printf("%-10s %10s %10s %8s %14s\n", "metric", "1 thread", "all", "speedup", "x MSE pass");
    double base1 = 0, base_all = 0;
    for (int pass = 0; pass < 2; pass++) {
        int threads = pass == 0 ? 1 : all;
        omp_set_num_threads(threads);
        double mse;
        double t = TIME_BEST(3, slfm_mse(x, y, n, &mse));
        if (pass == 0)
            base1 = t;
        else
            base_all = t;
    }
    printf("%-10s %9.3fs %9.3fs %7.2fx %14s\n", "mse", base1, base_all, base1 / base_all, "1 (baseline)");
    const char *names[4] = {"psnr", "ssim", "ms-ssim", "bead-fwhm"};
    for (int m = 0; m < 4; m++) {
        double t[2];
        for (int pass = 0; pass < 2; pass++) {
            int threads = pass == 0 ? 1 : all;
            omp_set_num_threads(threads);
            slfm_ssim_options o = {.threads = threads};
            double p;
            slfm_ssim_result s;
            slfm_ms_ssim_result ms;
            slfm_bead_options bo = {.voxel_um = {0.1221, 0.1221, 0.2}};
            slfm_bead_result br = {0};
            switch (m) {
            case 0: t[pass] = TIME_BEST(3, slfm_psnr(x, y, n, 0, &p)); break;
            case 1: t[pass] = TIME_BEST(3, slfm_ssim(x, y, d, h, w, &o, &s)); break;
            case 2: t[pass] = TIME_BEST(3, slfm_ms_ssim(x, y, d, h, w, &o, &ms)); break;
            default:
                t[pass] = TIME_BEST(1, slfm_bead_fwhm(y, d, h, w, &bo, &br));
                if (pass == 1)
                    printf("  (bead fwhm: %d candidates, %d used)\n", br.candidates, br.beads_used);
                slfm_bead_result_free(&br);
            }
        }
        printf("%-10s %9.3fs %9.3fs %7.2fx %13.1fx\n", names[m], t[0], t[1], t[0] / t[1], t[1] / base_all);
    }
    free(x);
    free(y);
    return 0;
}
