/* Benchmark of PSF files (meson benchmark 'psf_io'; prints figures, never fails on a timing).
 *
 * Generates the PSF of a preset (default 63x-1.4, its 49 views; --all-views: every nnum^2 view, the
 * simulator's request), writes it, reads it back, and prints the wall and CPU time of each step, the
 * file size and the load average around each step (the machine may be shared). The loaded PSF is
 * compared with the generated one (a hash of kernels and centroids), so a fast but wrong loader shows.
 * The file is read right after it was written, so it comes from the page cache (a cold read adds the
 * disk's time for the file size printed).
 * With --psf FILE an existing file is loaded instead (no generation); with --resave it is then written
 * again into DIR and read back (compared with the first load). --raw writes without compression;
 * --keep keeps the written file.
 * --z zmin,zmax,step narrows the preset's z range (quicker runs).
 * Usage: bench_psf_io [--preset P] [--all-views] [--z zmin,zmax,step] [--threads N] [--dir DIR] [--raw]
 *                     [--loads K]
 *        bench_psf_io --psf FILE [--loads K] [--resave [--raw] [--dir DIR] [--keep]]
 */
#include "recon/error.h"
#include "recon/psf.h"

#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static double cpu_s(void)
{
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    return ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + ru.ru_stime.tv_sec + ru.ru_stime.tv_usec * 1e-6;
}

static void loadavg(char *out, size_t n)
{
    FILE *f = fopen("/proc/loadavg", "r");
    double a = 0, b = 0, c = 0;
    if (!f || fscanf(f, "%lf %lf %lf", &a, &b, &c) != 3)
        snprintf(out, n, "?");
    else
        snprintf(out, n, "%.2f %.2f %.2f", a, b, c);
    if (f)
        fclose(f);
}

typedef struct {
    double t0, c0;
    char la0[64];
} span;

static void span_start(span *s)
{
    loadavg(s->la0, sizeof s->la0);
    s->c0 = cpu_s();
    s->t0 = now_s();
}

static void span_print(const span *s, const char *what)
{
    double wall = now_s() - s->t0, cpu = cpu_s() - s->c0;
    char la1[64];
    loadavg(la1, sizeof la1);
    printf("  %-9s wall %8.2f s, CPU %8.2f s   (load average before %s, after %s)\n", what, wall, cpu, s->la0, la1);
}

/* FNV-1a over the kernels' and centroids' bytes: the loaded PSF is compared with the generated one
 * without keeping both in memory (the 169-view 63x-1.4 PSF holds about 5 GB of kernels). */
static unsigned long long psf_hash(const slfm_psf *psf)
{
    unsigned long long h = 1469598103934665603ULL;
    const unsigned char *b = (const unsigned char *)psf->data;
    for (size_t i = 0; i < psf->data_len * sizeof(float); i++)
        h = (h ^ b[i]) * 1099511628211ULL;
    b = (const unsigned char *)psf->centroid;
    for (size_t i = 0; i < (size_t)psf->nviews * psf->ndepths * 2 * sizeof(float); i++)
        h = (h ^ b[i]) * 1099511628211ULL;
    return h ^ psf->data_len;
}

static int time_loads(const char *path, int loads, slfm_psf **keep)
{
    for (int i = 0; i < loads; i++) {
        span s;
        span_start(&s);
        slfm_psf *back = NULL;
        if (slfm_psf_load(path, &back) != 0) {
            fprintf(stderr, "bench_psf_io: load: %s\n", slfm_error());
            return -1;
        }
        span_print(&s, "load");
        if (i + 1 == loads && keep)
            *keep = back;
        else
            slfm_psf_free(back);
    }
    return 0;
}

/* Saves psf into dir, frees it, loads the file `loads` times and compares with psf's hash. */
static int save_and_reload(slfm_psf *psf, const char *dir, bool raw, bool keep, int loads)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/bench-psf-io-%d%s.tif", dir, (int)getpid(), raw ? "-raw" : "");
    span s;
    span_start(&s);
#ifdef SLFM_BENCH_V1
    (void)raw;
    int rc = slfm_psf_save(psf, path);
#else
    slfm_psf_save_options so;
    slfm_psf_save_options_default(&so);
    so.deflate = !raw;
    int rc = slfm_psf_save_with(psf, path, &so);
#endif
    if (rc != 0) {
        fprintf(stderr, "bench_psf_io: save: %s\n", slfm_error());
        slfm_psf_free(psf);
        return 1;
    }
    span_print(&s, raw ? "save raw" : "save");
    struct stat st;
    if (stat(path, &st) == 0)
        printf("  file %.1f MB\n", st.st_size / 1e6);
    const unsigned long long want = psf_hash(psf);
    slfm_psf_free(psf);
    slfm_psf *back = NULL;
    rc = time_loads(path, loads < 1 ? 1 : loads, &back);
    if (keep)
        printf("  kept %s\n", path);
    else
        unlink(path);
    if (rc == 0) {
        const bool same = psf_hash(back) == want;
        printf("  loaded PSF %s the saved one (hash of kernels and centroids)\n", same ? "equals" : "DIFFERS FROM");
        rc = same ? 0 : 1;
    }
    slfm_psf_free(back);
    return rc == 0 ? 0 : 1;
}

int main(int argc, char **argv)
{
    const char *preset = "63x-1.4", *dir = "/tmp", *existing = NULL;
    bool all_views = false, raw = false, zrange = false, keep = false, resave = false;
    double zr[3] = {0, 0, 0};
    int threads = 0, loads = 1;
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--preset") && i + 1 < argc)
            preset = argv[++i];
        else if (!strcmp(argv[i], "--all-views"))
            all_views = true;
        else if (!strcmp(argv[i], "--z") && i + 1 < argc)
            zrange = sscanf(argv[++i], "%lf,%lf,%lf", &zr[0], &zr[1], &zr[2]) == 3;
        else if (!strcmp(argv[i], "--raw"))
            raw = true;
        else if (!strcmp(argv[i], "--keep"))
            keep = true;
        else if (!strcmp(argv[i], "--resave"))
            resave = true;
        else if (!strcmp(argv[i], "--threads") && i + 1 < argc)
            threads = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--loads") && i + 1 < argc)
            loads = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--dir") && i + 1 < argc)
            dir = argv[++i];
        else if (!strcmp(argv[i], "--psf") && i + 1 < argc)
            existing = argv[++i];
        else {
            fprintf(stderr, "usage: bench_psf_io [--preset P] [--all-views] [--z zmin,zmax,step] [--threads N] "
                            "[--dir DIR] [--raw] [--keep] [--loads K] | --psf FILE [--loads K] [--resave [--raw] "
                            "[--dir DIR] [--keep]]\n");
            return 2;
        }
    }
    if (loads < 1)
        loads = 1;
    if (threads > 0)
        omp_set_num_threads(threads);
    printf("slfm PSF file benchmark: %d threads (%ld online CPUs); a shared machine times noisily\n",
           omp_get_max_threads(), sysconf(_SC_NPROCESSORS_ONLN));
    if (existing) {
        struct stat st;
        if (stat(existing, &st) != 0) {
            fprintf(stderr, "bench_psf_io: %s: cannot stat\n", existing);
            return 1;
        }
        printf("%s: %.1f MB\n", existing, st.st_size / 1e6);
        slfm_psf *psf = NULL;
        if (time_loads(existing, loads, &psf) != 0)
            return 1;
        printf("  %d views x %d depths, %.0f MB of kernels\n", psf->nviews, psf->ndepths, psf->data_len * 4 / 1e6);
        if (!resave) {
            slfm_psf_free(psf);
            return 0;
        }
        return save_and_reload(psf, dir, raw, keep, loads);
    }
    slfm_optics o;
    if (slfm_optics_preset(preset, &o) != 0) {
        fprintf(stderr, "bench_psf_io: %s\n", slfm_error());
        return 2;
    }
    if (zrange) {
        o.z_min_um = zr[0];
        o.z_max_um = zr[1];
        o.z_step_um = zr[2];
    }
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    opt.threads = threads;
    if (all_views)
        opt.view_radius = o.nnum;
    printf("preset %s, %s, z %g..%g um step %g\n", preset, all_views ? "all views" : "the preset's views", o.z_min_um,
           o.z_max_um, o.z_step_um);
    span s;
    span_start(&s);
    slfm_psf *psf = NULL;
    if (slfm_psf_generate(&o, &opt, NULL, &psf) != 0) {
        fprintf(stderr, "bench_psf_io: %s\n", slfm_error());
        return 1;
    }
    span_print(&s, "generate");
    printf("  %d views x %d depths, %.0f MB of kernels\n", psf->nviews, psf->ndepths, psf->data_len * 4 / 1e6);
    return save_and_reload(psf, dir, raw, keep, loads);
}
