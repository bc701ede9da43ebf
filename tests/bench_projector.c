/* Benchmark of the planned projector: one forward + back projection of a 101 x 429 x 429 volume through
 * the 49 views of 63x-1.4 onto the 99 x 99 measurement grid, against a naive plan-per-call baseline
 * measured in the same run, plus the access patterns of RL (one view at a time) and training (k random
 * views). Prints seconds, throughput (voxels x views per second), peak RSS and the OTF cache hit rate.
 *
 * The PSF is synthetic with the real support sizes: radius growing linearly from 19 at z = 0 to 123 at
 * +-10 µm, each kernel a Gaussian spot displaced along the view's ray direction (z tan theta_u), so the
 * set has the mirror symmetries of an aberration-free rig (exactly, by construction).
 *
 * usage: bench_projector [--psf FILE] [--depths D] [--size N] [--views V] [--threads T] [--sections LIST]
 *   --psf: a PSF file (slfm psf) instead of the synthetic one; --size: volume side (429); the
 *   measurement side is round(N * 3 / 13).
 */
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/optics.h"
#include "recon/projector.h"
#include "recon/psf.h"
#include "recon/resample.h"
#include "recon/rng.h"

#include <fftw3.h>
#include <math.h>
#include <omp.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

/* Process CPU seconds (all threads): on a busy machine wall times inflate, the CPU time of the work much
 * less so (run with OMP_WAIT_POLICY=passive so that threads waiting at barriers do not spin it up). */
static double cpu(void)
{
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

static double peak_rss_gb(void)
{
    struct rusage u;
    getrusage(RUSAGE_SELF, &u);
    return (double)u.ru_maxrss / (1024.0 * 1024.0);
}

static double available_gb(void)
{
    FILE *f = fopen("/proc/meminfo", "r");
    if (!f)
        return 0;
    char line[256];
    double kb = 0;
    while (fgets(line, sizeof line, f))
        if (sscanf(line, "MemAvailable: %lf kB", &kb) == 1)
            break;
    fclose(f);
    return kb / (1024.0 * 1024.0);
}

/* The 1-minute load average: the benchmark's conditions on a shared machine. */
static double load_average(void)
{
    double l = -1;
    FILE *f = fopen("/proc/loadavg", "r");
    if (f) {
        if (fscanf(f, "%lf", &l) != 1)
            l = -1;
        fclose(f);
    }
    return l;
}

static slfm_psf *synthetic_psf(int ndepths, int nviews_max)
{
    slfm_optics o;
    if (slfm_optics_preset("63x-1.4", &o) != 0)
        return NULL;
    int nv = slfm_views_select(o.nnum, o.view_radius, NULL, 0);
    slfm_view *views = malloc(sizeof *views * (size_t)nv);
    slfm_views_select(o.nnum, o.view_radius, views, nv);
    if (nviews_max > 0 && nviews_max < nv)
        nv = nviews_max;
    double *z = malloc(sizeof(double) * (size_t)ndepths);
    int *radius = malloc(sizeof(int) * (size_t)ndepths);
    for (int d = 0; d < ndepths; d++) {
        z[d] = ndepths > 1 ? -10.0 + 20.0 * d / (ndepths - 1) : 0;
        radius[d] = (int)lround(19 + (123 - 19) * fabs(z[d]) / 10.0);
    }
    slfm_psf *psf;
    if (slfm_psf_alloc(&o, nv, views, ndepths, z, radius, &psf) != 0) {
        free(views);
        free(z);
        free(radius);
        return NULL;
    }
    const double pix = slfm_optics_volume_pixel_um(&o);
    const double per_u = o.magnification * (o.mla_pitch_um / o.nnum) / o.mla_focal_um / o.n; /* sin theta per u */
#pragma omp parallel for collapse(2) schedule(dynamic)
    for (int a = 0; a < nv; a++)
        for (int d = 0; d < ndepths; d++) {
            const int r = radius[d], side = 2 * r + 1;
            /* Displacement per unit u along the ray, in pixels; the same for (u, v) and its mirrors, so
             * that K_{-u,v}(y, x) = K_{u,v}(-y, x) holds bit for bit. */
            const double s1 = per_u / sqrt(1 - per_u * per_u) * z[d] / pix;
            const double sigma = 1.5 + 0.12 * r;
            const double norm = 1.0 / (2 * M_PI * sigma * sigma * nv);
            const double cy = psf->views[a].u * s1, cx = psf->views[a].v * s1;
            float *k = psf->data + psf->offset[(size_t)a * ndepths + d];
            for (int y = 0; y < side; y++)
                for (int x = 0; x < side; x++) {
                    const double dy = (y - r) - cy, dx = (x - r) - cx;
                    const double g = exp(-(dy * dy + dx * dx) / (2 * sigma * sigma));
                    k[y * side + x] = g < 0.005 ? 0.0f : (float)(norm * g);
                }
        }
    free(views);
    free(z);
    free(radius);
    return psf;
}

/* ---- The naive baseline: plans made inside each call, every (view, depth) convolved on its own. ---- */

typedef struct {
    const slfm_psf *psf;
    int nd, h, w, mh, mw, nh, nw, threads;
} naive_ctx;

static void naive_kernel_spectrum(const naive_ctx *c, int view, int d, float *buf, fftwf_plan r2c,
                                  fftwf_complex *out)
{
    const int r = c->psf->radius[d], side = 2 * r + 1;
    const float *k = slfm_psf_kernel(c->psf, view, d);
    memset(buf, 0, sizeof(float) * (size_t)c->nh * c->nw);
    const int ly = r < c->h - 1 ? r : c->h - 1, lx = r < c->w - 1 ? r : c->w - 1;
    for (int oy = -ly; oy <= ly; oy++)
        for (int ox = -lx; ox <= lx; ox++)
            buf[(size_t)((oy + c->nh) % c->nh) * c->nw + (ox + c->nw) % c->nw] = k[(oy + r) * side + ox + r];
    fftwf_execute_dft_r2c(r2c, buf, out);
}

static void naive_forward(const naive_ctx *c, const float *vol, const int *views, int nviews, float *out)
{
    const size_t n = (size_t)c->nh * c->nw, nc = (size_t)c->nh * (c->nw / 2 + 1), plane = (size_t)c->h * c->w;
    const float scale = 1.0f / (float)n;
    float *full = malloc(sizeof(float) * plane * (size_t)nviews);
#pragma omp parallel num_threads(c->threads)
    {
        float *buf = fftwf_malloc(sizeof(float) * n);
        fftwf_complex *ks = fftwf_malloc(sizeof(fftwf_complex) * nc), *vs = fftwf_malloc(sizeof(fftwf_complex) * nc);
        double *acc = malloc(sizeof(double) * plane);
        fftwf_plan r2c, c2r;
        slfm_fftw_lock(); /* FFTW's planner is not thread-safe */
        r2c = fftwf_plan_dft_r2c_2d(c->nh, c->nw, buf, vs, FFTW_ESTIMATE);
        c2r = fftwf_plan_dft_c2r_2d(c->nh, c->nw, vs, buf, FFTW_ESTIMATE);
        slfm_fftw_unlock();
#pragma omp for schedule(dynamic, 1)
        for (int i = 0; i < nviews; i++) {
            memset(acc, 0, sizeof(double) * plane);
            for (int d = 0; d < c->nd; d++) {
                naive_kernel_spectrum(c, views[i], d, buf, r2c, ks);
                memset(buf, 0, sizeof(float) * n);
                for (int y = 0; y < c->h; y++)
                    memcpy(buf + (size_t)y * c->nw, vol + d * plane + (size_t)y * c->w, sizeof(float) * (size_t)c->w);
                fftwf_execute_dft_r2c(r2c, buf, vs);
                for (size_t j = 0; j < nc; j++) {
                    const float re = ks[j][0] * vs[j][0] - ks[j][1] * vs[j][1];
                    const float im = ks[j][0] * vs[j][1] + ks[j][1] * vs[j][0];
                    vs[j][0] = re * scale;
                    vs[j][1] = im * scale;
                }
                fftwf_execute_dft_c2r(c2r, vs, buf);
                for (int y = 0; y < c->h; y++)
                    for (int x = 0; x < c->w; x++)
                        acc[(size_t)y * c->w + x] += buf[(size_t)y * c->nw + x];
            }
            for (size_t j = 0; j < plane; j++)
                full[(size_t)i * plane + j] = (float)acc[j];
        }
        slfm_fftw_lock();
        fftwf_destroy_plan(r2c);
        fftwf_destroy_plan(c2r);
        slfm_fftw_unlock();
        fftwf_free(buf);
        fftwf_free(ks);
        fftwf_free(vs);
        free(acc);
    }
    slfm_resize_plan rp;
    slfm_resize_plan_init(&rp, c->h, c->w, c->mh, c->mw);
    slfm_resize_forward(&rp, full, nviews, out);
    slfm_resize_plan_free(&rp);
    free(full);
}

static void naive_backward(const naive_ctx *c, const float *meas, const int *views, int nviews, float *vol)
{
    const size_t n = (size_t)c->nh * c->nw, nc = (size_t)c->nh * (c->nw / 2 + 1), plane = (size_t)c->h * c->w;
    const float scale = 1.0f / (float)n;
    float *full = malloc(sizeof(float) * plane * (size_t)nviews);
    slfm_resize_plan rp;
    slfm_resize_plan_init(&rp, c->h, c->w, c->mh, c->mw);
    slfm_resize_adjoint(&rp, meas, nviews, full);
    slfm_resize_plan_free(&rp);
#pragma omp parallel num_threads(c->threads)
    {
        float *buf = fftwf_malloc(sizeof(float) * n);
        fftwf_complex *ks = fftwf_malloc(sizeof(fftwf_complex) * nc), *vs = fftwf_malloc(sizeof(fftwf_complex) * nc);
        double *acc = malloc(sizeof(double) * plane);
        fftwf_plan r2c, c2r;
        slfm_fftw_lock(); /* FFTW's planner is not thread-safe */
        r2c = fftwf_plan_dft_r2c_2d(c->nh, c->nw, buf, vs, FFTW_ESTIMATE);
        c2r = fftwf_plan_dft_c2r_2d(c->nh, c->nw, vs, buf, FFTW_ESTIMATE);
        slfm_fftw_unlock();
#pragma omp for schedule(dynamic, 1)
        for (int d = 0; d < c->nd; d++) {
            memset(acc, 0, sizeof(double) * plane);
            for (int i = 0; i < nviews; i++) {
                naive_kernel_spectrum(c, views[i], d, buf, r2c, ks);
                memset(buf, 0, sizeof(float) * n);
                for (int y = 0; y < c->h; y++)
                    memcpy(buf + (size_t)y * c->nw, full + i * plane + (size_t)y * c->w, sizeof(float) * (size_t)c->w);
                fftwf_execute_dft_r2c(r2c, buf, vs);
                for (size_t j = 0; j < nc; j++) {
                    const float re = ks[j][0] * vs[j][0] + ks[j][1] * vs[j][1];
                    const float im = ks[j][0] * vs[j][1] - ks[j][1] * vs[j][0];
                    vs[j][0] = re * scale;
                    vs[j][1] = im * scale;
                }
                fftwf_execute_dft_c2r(c2r, vs, buf);
                for (int y = 0; y < c->h; y++)
                    for (int x = 0; x < c->w; x++)
                        acc[(size_t)y * c->w + x] += buf[(size_t)y * c->nw + x];
            }
            for (size_t j = 0; j < plane; j++)
                vol[(size_t)d * plane + j] = (float)acc[j];
        }
        slfm_fftw_lock();
        fftwf_destroy_plan(r2c);
        fftwf_destroy_plan(c2r);
        slfm_fftw_unlock();
        fftwf_free(buf);
        fftwf_free(ks);
        fftwf_free(vs);
        free(acc);
    }
    free(full);
}

/* ---- Helpers ---- */

static double rel_max_diff(const float *a, const float *b, size_t n)
{
    double m = 0, s = 0;
    for (size_t i = 0; i < n; i++) {
        m = fmax(m, fabs((double)a[i] - b[i]));
        s = fmax(s, fabs(b[i]));
    }
    return s > 0 ? m / s : m;
}

static void print_stats(const char *label, const slfm_projector *p, long long h0, long long m0)
{
    slfm_projector_stats st;
    slfm_projector_get_stats(p, &st);
    const long long h = st.otf_hits - h0, m = st.otf_misses - m0;
    printf("  %-34s OTF hit rate %5.1f %% (%lld hits, %lld misses), cache %.2f / %.2f GB\n", label,
           h + m ? 100.0 * h / (double)(h + m) : 0.0, h, m, st.otf_bytes_cached / 1e9, st.otf_cache_limit / 1e9);
}

typedef struct {
    double fwd, bwd;
} pair_time;

/* Forward + backward of all views: a cold pair (the cache fills), then a warm pair, timed. */
static int planned_pair(const char *label, const slfm_psf *psf, const slfm_projector_options *opt, const float *vol,
                        const int *views, int nviews, float *meas, float *back, pair_time *warm)
{
    double t0 = now();
    slfm_projector *p;
    if (slfm_projector_create(psf, opt, &p) != 0) {
        fprintf(stderr, "bench: %s\n", slfm_error());
        return -1;
    }
    double tc = now() - t0;
    slfm_projector_stats st;
    slfm_projector_get_stats(p, &st);
    printf("%s\n  create %.2f s (FFT %d x %d, %d OTF classes, %lld OTFs = %.2f GB to cache all, buffers %.2f GB)\n",
           label, tc, st.fft_h, st.fft_w, st.otf_classes, st.otf_entries, st.otf_bytes_all / 1e9, st.work_bytes / 1e9);
    t0 = now();
    slfm_projector_forward(p, vol, views, nviews, meas);
    double t1 = now();
    slfm_projector_backward(p, meas, views, nviews, back);
    double t2 = now();
    printf("  cold: forward %.2f s, backward %.2f s\n", t1 - t0, t2 - t1);
    slfm_projector_get_stats(p, &st);
    long long h0 = st.otf_hits, m0 = st.otf_misses;
    const double c0 = cpu();
    t0 = now();
    slfm_projector_forward(p, vol, views, nviews, meas);
    t1 = now();
    slfm_projector_backward(p, meas, views, nviews, back);
    t2 = now();
    warm->fwd = t1 - t0;
    warm->bwd = t2 - t1;
    const double vv = (double)opt->depth_count * opt->height * opt->width * nviews;
    printf("  warm: forward %.2f s, backward %.2f s, pair %.2f s (CPU %.2f s); %.2f G voxel-views/s per direction\n",
           warm->fwd, warm->bwd, warm->fwd + warm->bwd, cpu() - c0, 2 * vv / (warm->fwd + warm->bwd) / 1e9);
    print_stats("warm pair:", p, h0, m0);
    printf("  peak RSS so far %.2f GB\n", peak_rss_gb());
    slfm_projector_free(p);
    return 0;
}

/* RL pattern: iterations of view-sequential updates, each view in turn: forward then backward of that
 * one view through all depths. Prints the seconds per iteration (nviews updates) for each iteration. */
static void rl_pattern(const char *label, const slfm_psf *psf, const slfm_projector_options *opt, const float *vol,
                       int iterations, float *meas, float *back)
{
    slfm_projector *p;
    if (slfm_projector_create(psf, opt, &p) != 0)
        return;
    printf("  %-34s", label);
    for (int it = 0; it < iterations; it++) {
        double t0 = now(), c0 = cpu();
        for (int a = 0; a < psf->nviews; a++) {
            slfm_projector_forward(p, vol, &a, 1, meas);
            slfm_projector_backward(p, meas, &a, 1, back);
        }
        double t = now() - t0;
        printf(" iteration %d: %.2f s, CPU %.2f s (%.3f s per view update);", it + 1, t, cpu() - c0, t / psf->nviews);
    }
    printf("\n");
    print_stats("", p, 0, 0);
    slfm_projector_free(p);
}

/* Training pattern: steps of k random views, forward then backward. */
static void train_pattern(const char *label, const slfm_psf *psf, const slfm_projector_options *opt,
                          const float *vol, int k, int steps, float *meas, float *back)
{
    slfm_projector *p;
    if (slfm_projector_create(psf, opt, &p) != 0)
        return;
    slfm_rng r;
    slfm_rng_seed(&r, 99);
    int *views = malloc(sizeof(int) * (size_t)psf->nviews);
    double t_first = 0, c_first = 0, t0 = now(), c0 = cpu();
    for (int s = 0; s < steps; s++) {
        for (int a = 0; a < psf->nviews; a++)
            views[a] = a;
        for (int i = 0; i < k; i++) { /* partial Fisher-Yates: k distinct views */
            int j = i + (int)slfm_rng_below(&r, (uint32_t)(psf->nviews - i));
            int t = views[i];
            views[i] = views[j];
            views[j] = t;
        }
        slfm_projector_forward(p, vol, views, k, meas);
        slfm_projector_backward(p, meas, views, k, back);
        if (s == 0) {
            t_first = now() - t0;
            c_first = cpu() - c0;
        }
    }
    double t = now() - t0, c = cpu() - c0;
    slfm_projector_stats st;
    slfm_projector_get_stats(p, &st);
    printf("  %-34s first step %.2f s, then %.3f s per step, CPU %.3f s (k = %d views; FFT %d x %d, all OTFs %.2f GB)\n",
           label, t_first, steps > 1 ? (t - t_first) / (steps - 1) : t, steps > 1 ? (c - c_first) / (steps - 1) : c, k,
           st.fft_h, st.fft_w, st.otf_bytes_all / 1e9);
    print_stats("", p, 0, 0);
    free(views);
    slfm_projector_free(p);
}

/* FFTW's own threads against independent single-threaded transforms on OpenMP threads. */
static void fft_strategies(int nh, int nw, int count, int threads)
{
    const size_t n = (size_t)nh * nw, nc = (size_t)nh * (nw / 2 + 1);
    float *in = fftwf_malloc(sizeof(float) * n * (size_t)threads);
    fftwf_complex *out = fftwf_malloc(sizeof(fftwf_complex) * nc * (size_t)count);
    memset(in, 0, sizeof(float) * n * (size_t)threads);
    memset(out, 0, sizeof(fftwf_complex) * nc * (size_t)count);
    slfm_fftw_lock();
    fftwf_init_threads();
    int saved = fftwf_planner_nthreads();
    fftwf_plan_with_nthreads(threads);
    fftwf_plan pt = fftwf_plan_dft_r2c_2d(nh, nw, in, out, FFTW_MEASURE);
    fftwf_plan_with_nthreads(1);
    fftwf_plan p1 = fftwf_plan_dft_r2c_2d(nh, nw, in, out, FFTW_MEASURE);
    fftwf_plan_with_nthreads(saved);
    slfm_fftw_unlock();
    for (size_t i = 0; i < n * (size_t)threads; i++)
        in[i] = (float)(i % 17);
    double t0 = now();
    for (int k = 0; k < count; k++)
        fftwf_execute_dft_r2c(pt, in, out + (size_t)k * nc);
    double t1 = now();
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (int k = 0; k < count; k++)
        fftwf_execute_dft_r2c(p1, in + (size_t)omp_get_thread_num() * n, out + (size_t)k * nc);
    double t2 = now();
    printf("FFT strategy, %d r2c transforms of %d x %d on %d threads: FFTW threads %.3f ms each, "
           "independent transforms %.3f ms each (%.2fx)\n",
           count, nh, nw, threads, (t1 - t0) / count * 1e3, (t2 - t1) / count * 1e3, (t1 - t0) / (t2 - t1));
    slfm_fftw_lock();
    fftwf_destroy_plan(pt);
    fftwf_destroy_plan(p1);
    slfm_fftw_unlock();
    fftwf_free(in);
    fftwf_free(out);
}

static bool want(const char *sections, const char *name)
{
    if (!sections)
        return true;
    const size_t n = strlen(name);
    for (const char *c = sections; (c = strstr(c, name)); c += n)
        if ((c == sections || c[-1] == ',') && (c[n] == ',' || c[n] == '\0'))
            return true;
    return false;
}

int main(int argc, char **argv)
{
    int nd = 101, size = 429, nviews = 49, threads = 0;
    const char *sections = NULL, *psf_path = NULL;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--psf") && i + 1 < argc)
            psf_path = argv[++i];
        else if (!strcmp(argv[i], "--depths") && i + 1 < argc)
            nd = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--size") && i + 1 < argc)
            size = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--views") && i + 1 < argc)
            nviews = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--threads") && i + 1 < argc)
            threads = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--sections") && i + 1 < argc)
            sections = argv[++i];
        else {
            fprintf(stderr,
                    "usage: %s [--psf FILE] [--depths D] [--size N] [--views V] [--threads T] [--sections LIST]\n"
                    "  sections (comma-separated, default all): fft,naive,planned,nosym,full,fullnosym,rl,train,patch\n",
                    argv[0]);
            return 2;
        }
    }
    if (nd < 1 || size < 8 || nviews < 1 || threads < 0) {
        fprintf(stderr, "bench: bad sizes\n");
        return 2;
    }
    if (threads == 0)
        threads = omp_get_max_threads();
    const int msize = (int)lround(size * 3.0 / 13.0);
    double t0 = now();
    slfm_psf *psf = NULL;
    if (psf_path ? slfm_psf_load(psf_path, &psf) != 0 : !(psf = synthetic_psf(nd, nviews))) {
        fprintf(stderr, "bench: %s\n", slfm_error());
        return 1;
    }
    nviews = psf->nviews;
    nd = psf->ndepths;
    printf("projector benchmark: volume %d x %d x %d, %d views, measurement %d x %d, %d threads, load average %.2f\n",
           nd, size, size, nviews, msize, msize, threads, load_average());
    printf("%s PSF (radius %d..%d): %.2f GB, %s in %.1f s\n", psf_path ? psf_path : "synthetic", psf->radius[nd / 2],
           psf->radius[0], psf->data_len * 4 / 1e9, psf_path ? "loaded" : "made", now() - t0);

    const size_t nvol = (size_t)nd * size * size, nmeas = (size_t)nviews * msize * msize;
    float *vol = malloc(sizeof(float) * nvol), *meas = malloc(sizeof(float) * nmeas);
    float *back = malloc(sizeof(float) * nvol), *meas_ref = malloc(sizeof(float) * nmeas);
    float *back_ref = malloc(sizeof(float) * nvol);
    int *views = malloc(sizeof(int) * (size_t)nviews);
    if (!vol || !meas || !back || !meas_ref || !back_ref || !views) {
        fprintf(stderr, "bench: out of memory\n");
        return 1;
    }
    slfm_rng r;
    slfm_rng_seed(&r, 1);
    for (size_t i = 0; i < nvol; i++)
        vol[i] = (float)slfm_rng_uniform(&r);
    for (int a = 0; a < nviews; a++)
        views[a] = a;

    slfm_projector_options opt = {.depth_first = 0, .depth_count = nd, .height = size, .width = size,
                                  .mheight = msize, .mwidth = msize, .threads = threads};
    slfm_projector *probe;
    if (slfm_projector_create(psf, &opt, &probe) != 0) {
        fprintf(stderr, "bench: %s\n", slfm_error());
        return 1;
    }
    slfm_projector_stats st;
    slfm_projector_get_stats(probe, &st);
    slfm_projector_free(probe);
    const double need_all = st.otf_bytes_all / 1e9, need_all_nosym = need_all * nviews / st.otf_classes;
    if (want(sections, "fft"))
        fft_strategies(st.fft_h, st.fft_w, nd, threads);

    double naive_f = 0, naive_b = 0;
    const bool baseline = want(sections, "naive");
    if (baseline) {
        naive_ctx c = {psf, nd, size, size, msize, msize, st.fft_h, st.fft_w, threads};
        const double c0 = cpu();
        t0 = now();
        naive_forward(&c, vol, views, nviews, meas_ref);
        double t1 = now();
        naive_backward(&c, meas_ref, views, nviews, back_ref);
        double t2 = now();
        naive_f = t1 - t0;
        naive_b = t2 - t1;
        printf("naive baseline (plans per call, OTF + FFT pair per view and depth): forward %.2f s, backward %.2f s, "
               "pair %.2f s (CPU %.2f s); peak RSS %.2f GB\n",
               naive_f, naive_b, naive_f + naive_b, cpu() - c0, peak_rss_gb());
    }

    pair_time t;
    if (want(sections, "planned")) {
        if (planned_pair("planned, default cache (1 GiB), mirror sharing", psf, &opt, vol, views, nviews, meas, back,
                         &t) != 0)
            return 1;
        if (baseline)
            printf("  speed-up over naive: forward %.1fx, backward %.1fx, pair %.1fx; max difference %.1e (forward), "
                   "%.1e (backward) of the largest value\n",
                   naive_f / t.fwd, naive_b / t.bwd, (naive_f + naive_b) / (t.fwd + t.bwd),
                   rel_max_diff(meas, meas_ref, nmeas), rel_max_diff(back, back_ref, nvol));
        double lhs = 0, rhs = 0;
        for (size_t i = 0; i < nmeas; i++)
            lhs += (double)meas[i] * meas[i];
        for (size_t i = 0; i < nvol; i++)
            rhs += (double)vol[i] * back[i];
        printf("  adjoint check <Ax, Ax> = %.9g, <x, A^T A x> = %.9g, relative difference %.1e\n", lhs, rhs,
               fabs(lhs - rhs) / lhs);
    }
    slfm_projector_options nosym = opt, all = opt, all_nosym = opt, none = opt;
    nosym.mirror_sharing = -1;
    all.otf_cache_bytes = (size_t)1 << 40;
    all_nosym.otf_cache_bytes = (size_t)1 << 40;
    all_nosym.mirror_sharing = -1;
    none.otf_cache_bytes = 1;
    if (want(sections, "nosym") &&
        planned_pair("planned, default cache (1 GiB), no mirror sharing", psf, &nosym, vol, views, nviews, meas, back,
                     &t) == 0 && baseline)
        printf("  speed-up over naive: pair %.1fx\n", (naive_f + naive_b) / (t.fwd + t.bwd));
    if (want(sections, "full")) {
        if (need_all + 1.5 < available_gb()) {
            if (planned_pair("planned, cache holding everything, mirror sharing", psf, &all, vol, views, nviews, meas,
                             back, &t) == 0 && baseline)
                printf("  speed-up over naive: pair %.1fx\n", (naive_f + naive_b) / (t.fwd + t.bwd));
        } else {
            printf("planned, full cache: skipped (%.2f GB needed, %.2f GB available)\n", need_all, available_gb());
        }
    }
    if (want(sections, "fullnosym")) {
        if (need_all_nosym + 1.5 < available_gb()) {
            if (planned_pair("planned, cache holding everything, no mirror sharing", psf, &all_nosym, vol, views,
                             nviews, meas, back, &t) == 0 && baseline)
                printf("  speed-up over naive: pair %.1fx\n", (naive_f + naive_b) / (t.fwd + t.bwd));
        } else {
            printf("planned, full cache without mirror sharing: skipped (%.2f GB needed, %.2f GB available)\n",
                   need_all_nosym, available_gb());
        }
    }
    if (want(sections, "rl")) {
        printf("RL pattern (view-sequential, all %d views per iteration):\n", nviews);
        rl_pattern("default cache:", psf, &opt, vol, 2, meas, back);
        rl_pattern("no cache:", psf, &none, vol, 1, meas, back);
        rl_pattern("default cache, no mirror sharing:", psf, &nosym, vol, 1, meas, back);
        if (need_all + 1.5 < available_gb())
            rl_pattern("cache holding everything:", psf, &all, vol, 2, meas, back);
    }
    const int k = nviews < 13 ? nviews : 13;
    if (want(sections, "train")) {
        printf("training pattern (steps of k random views, forward + backward), %d x %d volume:\n", size, size);
        train_pattern("default cache:", psf, &opt, vol, k, 4, meas, back);
        if (need_all + 1.5 < available_gb())
            train_pattern("cache holding everything:", psf, &all, vol, k, 8, meas, back);
    }
    if (want(sections, "patch")) {
        /* A training patch of 64 x 64 measurement pixels: a 277 x 277 volume. */
        slfm_projector_options patch = opt;
        patch.height = patch.width = 277;
        patch.mheight = patch.mwidth = 64;
        const size_t pvol = (size_t)nd * 277 * 277;
        float *pv = malloc(sizeof(float) * pvol), *pb = malloc(sizeof(float) * pvol);
        float *pm = malloc(sizeof(float) * (size_t)k * 64 * 64);
        for (size_t i = 0; i < pvol; i++)
            pv[i] = (float)slfm_rng_uniform(&r);
        printf("training pattern, 64 x 64 patches (277 x 277 volume):\n");
        train_pattern("default cache:", psf, &patch, pv, k, 12, pm, pb);
        free(pv);
        free(pb);
        free(pm);
    }
    printf("peak RSS %.2f GB; load average at the end %.2f\n", peak_rss_gb(), load_average());
    free(vol);
    free(meas);
    free(back);
    free(meas_ref);
    free(back_ref);
    free(views);
    slfm_psf_free(psf);
    return 0;
}
