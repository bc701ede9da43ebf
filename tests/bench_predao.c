/* Benchmark of preDAO on one 49 x 99 x 99 frame (the paper: 5 ms on an A100; target <= 20 ms on 2 cores),
 * against the reference implementation's approach measured in the same run: every view upsampled 13/3x
 * (bicubic) to 429 x 429, FFT cross-correlation at that size against the centre view, the integer peak
 * (a 3/13-sample quantisation), then the same defocus removal and resampling. Both get their FFTW plans
 * made once, outside the timing. The frame is a synthetic light field with known per-view aberration
 * shifts (a Gaussian-spot texture rendered displaced by defocus + aberration), so the accuracy of both is
 * printed too.
 *
 * usage: bench_predao [--runs N] [--threads T] [--size S]
 */
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/predao.h"
#include "recon/shift_field.h"
#include "recon/views.h"
#include "recon/warp.h"
#include "tests/shift_test_util.h"

#include <fftw3.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double cpu_now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* ---- The reference-style baseline ---- */

typedef struct {
    int n, big, nviews, ref;
    const slfm_view *views;
    float *up;                 /* [threads][big][big] */
    float *tmp;                /* [threads][big][n] */
    fftwf_complex *ref_spec, *spec; /* [1], [threads] */
    float *corr;               /* [threads][big][big] */
    fftwf_plan r2c, c2r;
    float *shift;              /* [nviews][2] */
    float *wtmp;               /* [threads][n][n] */
} baseline;

/* Bicubic resize (align_corners = False, Keys -0.5, clamped), n -> big per axis. */
static void upsample(const float *in, int n, int big, float *tmp, float *out)
{
    const double s = (double)n / big;
    for (int y = 0; y < n; y++)
        for (int x = 0; x < big; x++) {
            const double src = s * (x + 0.5) - 0.5, f = floor(src);
            float w[4];
            slfm_cubic_weights(src - f, w);
            float acc = 0;
            for (int k = 0; k < 4; k++) {
                int i = (int)f - 1 + k;
                i = i < 0 ? 0 : i >= n ? n - 1 : i;
                acc += w[k] * in[y * n + i];
            }
            tmp[y * big + x] = acc;
        }
    for (int y = 0; y < big; y++) {
        const double src = s * (y + 0.5) - 0.5, f = floor(src);
        float w[4];
        slfm_cubic_weights(src - f, w);
        for (int x = 0; x < big; x++) {
            float acc = 0;
            for (int k = 0; k < 4; k++) {
                int i = (int)f - 1 + k;
                i = i < 0 ? 0 : i >= n ? n - 1 : i;
                acc += w[k] * tmp[i * big + x];
            }
            out[y * big + x] = acc;
        }
    }
}

static void remove_mean(float *img, size_t n)
{
    double s = 0;
    for (size_t i = 0; i < n; i++)
        s += img[i];
    const float m = (float)(s / n);
    for (size_t i = 0; i < n; i++)
        img[i] -= m;
}

static void baseline_run(baseline *b, const float *in, float *out, int threads)
{
    const int n = b->n, big = b->big, bc = big / 2 + 1;
    const size_t plane = (size_t)n * n, bplane = (size_t)big * big;
    upsample(in + (size_t)b->ref * plane, n, big, b->tmp, b->up);
    remove_mean(b->up, bplane);
    fftwf_execute_dft_r2c(b->r2c, b->up, b->ref_spec);
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (int a = 0; a < b->nviews; a++) {
        const int t = omp_get_thread_num();
        float *up = b->up + (size_t)t * bplane, *corr = b->corr + (size_t)t * bplane;
        fftwf_complex *spec = b->spec + (size_t)t * big * bc;
        upsample(in + (size_t)a * plane, n, big, b->tmp + (size_t)t * big * n, up);
        remove_mean(up, bplane);
        fftwf_execute_dft_r2c(b->r2c, up, spec);
        for (size_t k = 0; k < (size_t)big * bc; k++) {
            const float ar = b->ref_spec[k][0], ai = b->ref_spec[k][1], br = spec[k][0], bi = spec[k][1];
            spec[k][0] = ar * br + ai * bi;
            spec[k][1] = ar * bi - ai * br;
        }
        fftwf_execute_dft_c2r(b->c2r, spec, corr);
        int by = 0, bx = 0;
        float best = -INFINITY;
        const int L = big / 8;
        for (int sy = -L; sy <= L; sy++)
            for (int sx = -L; sx <= L; sx++) {
                const float v = corr[(size_t)((sy + big) % big) * big + (sx + big) % big];
                if (v > best) {
                    best = v;
                    by = sy;
                    bx = sx;
                }
            }
        b->shift[2 * a] = (float)(by * (double)n / big);
        b->shift[2 * a + 1] = (float)(bx * (double)n / big);
    }
    slfm_shift_remove_defocus(b->views, b->nviews, b->ref, NULL, true, b->shift, 2);
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (int a = 0; a < b->nviews; a++) {
        const int t = omp_get_thread_num();
        slfm_warp_translate(in + (size_t)a * plane, n, n, b->shift[2 * a], b->shift[2 * a + 1], -INFINITY, INFINITY,
                            b->wtmp + (size_t)t * plane, out + (size_t)a * plane);
    }
}

int main(int argc, char **argv)
{
    setvbuf(stdout, NULL, _IOLBF, 0); /* progress lines show up in logs while it runs */
    int runs = 30, threads = 2, n = 99;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--runs") == 0 && i + 1 < argc)
            runs = atoi(argv[++i]);
        else if (strcmp(argv[i], "--threads") == 0 && i + 1 < argc)
            threads = atoi(argv[++i]);
        else if (strcmp(argv[i], "--size") == 0 && i + 1 < argc)
            n = atoi(argv[++i]);
        else {
            fprintf(stderr, "usage: bench_predao [--runs N] [--threads T] [--size S]\n");
            return 2;
        }
    }
    if (runs < 1 || threads < 1 || n < 16) {
        fprintf(stderr, "bench_predao: bad arguments\n");
        return 2;
    }
    slfm_view views[49];
    const int nv = slfm_views_select(13, 4, views, 49);
    const size_t plane = (size_t)n * n;
    float *lf = malloc(sizeof(float) * plane * nv), *out = malloc(sizeof(float) * plane * nv);
    float truth[49 * 2];
    slfm_rng r;
    slfm_rng_seed(&r, 3);
    for (int a = 0; a < nv; a++) {
        truth[2 * a] = a ? (float)slfm_rng_range(&r, -1.5, 1.5) : 0.0f;
        truth[2 * a + 1] = a ? (float)slfm_rng_range(&r, -1.5, 1.5) : 0.0f;
    }
    spot_texture tex;
    texture_init(&tex, 400, n, n, 9);
    for (int a = 0; a < nv; a++)
        texture_render(&tex, n, n, 0.25 * views[a].u + truth[2 * a], 0.25 * views[a].v + truth[2 * a + 1], 0.05,
                       lf + (size_t)a * plane);
    float expected[49 * 2];
    memcpy(expected, truth, sizeof truth);
    slfm_shift_remove_defocus(views, nv, 0, NULL, true, expected, 2);

    printf("OMP_WAIT_POLICY=%s (slfm itself runs passive; spinning threads suffer on a loaded machine)\n",
           getenv("OMP_WAIT_POLICY") ? getenv("OMP_WAIT_POLICY") : "(default)");
    printf("preDAO benchmark: %d views of %d x %d, %d thread(s), median of %d runs (a shared machine: noisy)\n", nv, n,
           n, threads, runs);
    /* ours */
    slfm_predao_options o;
    slfm_predao_options_default(&o);
    o.threads = threads;
    slfm_predao *p;
    double t0 = now();
    if (slfm_predao_create(views, nv, n, n, &o, &p) != 0) {
        fprintf(stderr, "bench_predao: %s\n", slfm_error());
        return 1;
    }
    const double t_plan = now() - t0;
    double *times = malloc(sizeof(double) * (size_t)runs);
    double c0 = cpu_now();
    for (int k = 0; k < runs; k++) {
        t0 = now();
        if (slfm_predao_run(p, lf, out) != 0) {
            fprintf(stderr, "bench_predao: %s\n", slfm_error());
            return 1;
        }
        times[k] = now() - t0;
    }
    const double cpu_ours = (cpu_now() - c0) / runs;
    qsort(times, (size_t)runs, sizeof(double), cmp_double);
    const double ours = times[runs / 2], ours_min = times[0];
    double err_ours = 0;
    for (int a = 0; a < nv; a++)
        for (int c = 0; c < 2; c++)
            err_ours = fmax(err_ours, fabs(slfm_predao_shifts(p)[a].applied[c] - expected[2 * a + c]));
    /* one-pass variant, for the cost of the bias-removing second pass */
    slfm_predao *p1;
    o.passes = 1;
    slfm_predao_create(views, nv, n, n, &o, &p1);
    c0 = cpu_now();
    for (int k = 0; k < runs; k++) {
        t0 = now();
        slfm_predao_run(p1, lf, out);
        times[k] = now() - t0;
    }
    const double cpu_ours1 = (cpu_now() - c0) / runs;
    qsort(times, (size_t)runs, sizeof(double), cmp_double);
    const double ours1 = times[runs / 2], ours1_min = times[0];
    double err_ours1 = 0;
    for (int a = 0; a < nv; a++)
        for (int c = 0; c < 2; c++)
            err_ours1 = fmax(err_ours1, fabs(slfm_predao_shifts(p1)[a].applied[c] - expected[2 * a + c]));

    /* the refocused reference for thick samples (predao.h), 9 planes over the parallax of z = +-3 um at 63x */
    slfm_predao *pr;
    o.passes = 0;
    o.refocus_planes = 9;
    o.parallax_min = -1.2;
    o.parallax_max = 1.2;
    if (slfm_predao_create(views, nv, n, n, &o, &pr) != 0) {
        fprintf(stderr, "bench_predao: %s\n", slfm_error());
        return 1;
    }
    c0 = cpu_now();
    for (int k = 0; k < runs; k++) {
        t0 = now();
        slfm_predao_run(pr, lf, out);
        times[k] = now() - t0;
    }
    const double cpu_ref = (cpu_now() - c0) / runs;
    qsort(times, (size_t)runs, sizeof(double), cmp_double);
    const double ours_ref = times[runs / 2], ours_ref_min = times[0];
    double err_ref = 0;
    for (int a = 0; a < nv; a++)
        for (int c = 0; c < 2; c++)
            err_ref = fmax(err_ref, fabs(slfm_predao_shifts(pr)[a].applied[c] - expected[2 * a + c]));
    slfm_predao_free(pr);

    /* baseline */
    baseline b = {.n = n, .big = (int)lround(n * 13.0 / 3), .nviews = nv, .ref = 0, .views = views};
    const int big = b.big, bc = big / 2 + 1;
    b.up = fftwf_malloc(sizeof(float) * (size_t)big * big * threads);
    b.corr = fftwf_malloc(sizeof(float) * (size_t)big * big * threads);
    b.tmp = malloc(sizeof(float) * (size_t)big * n * threads);
    b.ref_spec = fftwf_malloc(sizeof(fftwf_complex) * (size_t)big * bc);
    b.spec = fftwf_malloc(sizeof(fftwf_complex) * (size_t)big * bc * threads);
    b.shift = malloc(sizeof(float) * 2 * nv);
    b.wtmp = malloc(sizeof(float) * plane * threads);
    slfm_fftw_lock();
    b.r2c = fftwf_plan_dft_r2c_2d(big, big, b.up, b.ref_spec, FFTW_ESTIMATE);
    b.c2r = fftwf_plan_dft_c2r_2d(big, big, b.spec, b.corr, FFTW_ESTIMATE);
    slfm_fftw_unlock();
    const int bruns = runs < 5 ? runs : 5;
    c0 = cpu_now();
    for (int k = 0; k < bruns; k++) {
        t0 = now();
        baseline_run(&b, lf, out, threads);
        times[k] = now() - t0;
    }
    const double cpu_base = (cpu_now() - c0) / bruns;
    qsort(times, (size_t)bruns, sizeof(double), cmp_double);
    const double base = times[bruns / 2], base_min = times[0];
    double err_base = 0;
    for (int a = 0; a < nv; a++)
        for (int c = 0; c < 2; c++)
            err_base = fmax(err_base, fabs(b.shift[2 * a + c] - expected[2 * a + c]));

    printf("  %-50s %9s %7s %12s %12s\n", "", "median ms", "min ms", "CPU ms/frame", "worst error");
    printf("  %-50s %9.2f %7.2f %12.2f %8.4f smp\n", "slfm predao (Fourier sub-pixel peak, 2 passes)", 1e3 * ours,
           1e3 * ours_min, 1e3 * cpu_ours, err_ours);
    printf("  %-50s %9.2f %7.2f %12.2f %8.4f smp\n", "slfm predao, 1 pass", 1e3 * ours1, 1e3 * ours1_min,
           1e3 * cpu_ours1, err_ours1);
    printf("  %-50s %9.2f %7.2f %12.2f %8.4f smp\n", "slfm predao, refocused reference (9 planes)", 1e3 * ours_ref,
           1e3 * ours_ref_min, 1e3 * cpu_ref, err_ref);
    printf("  %-50s %9.2f %7.2f %12.2f %8.4f smp\n", "baseline: 13/3x bicubic upsampling, integer peak", 1e3 * base,
           1e3 * base_min, 1e3 * cpu_base, err_base);
    printf("  speed-up over the baseline: %.1fx; accuracy %.1fx better; plan creation %.1f ms (once)\n", base / ours,
           err_base / fmax(err_ours, 1e-9), 1e3 * t_plan);
    printf("  target <= 20 ms on 2 cores; paper: 5 ms on an A100. CPU ms/frame: all threads' CPU time, which\n"
           "  other processes on a shared machine do not inflate (wall time / threads at best)\n");
    slfm_fftw_lock();
    fftwf_destroy_plan(b.r2c);
    fftwf_destroy_plan(b.c2r);
    slfm_fftw_unlock();
    fftwf_free(b.up);
    fftwf_free(b.corr);
    free(b.tmp);
    fftwf_free(b.ref_spec);
    fftwf_free(b.spec);
    free(b.shift);
    free(b.wtmp);
    slfm_predao_free(p);
    slfm_predao_free(p1);
    free(times);
    free(lf);
    free(out);
    return 0;
}
