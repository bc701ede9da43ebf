/* Benchmark of the wave-optics PSF (meson benchmark 'psf'; prints figures, never fails on a timing).
 *
 *   1. the full PSF of a preset (default 63x-1.4: 49 views x 101 planes): wall and CPU time, peak RSS,
 *      stage times, FFT sizes; optionally the time and size of writing it (--save FILE);
 *   2. on a subset of depths (default z = -10, -5, 0, 5, 10 um), the optimised generator against a naive
 *      baseline measured in the same run: every source position (no mirror symmetry), no +-z conjugate
 *      fields, a new FFTW plan for every transform on plain n x n arrays, the Debye quadrature recomputed
 *      per depth.
 * Each measurement runs in a forked child, so its peak RSS is its own (wait4's ru_maxrss).
 * Usage: bench_psf [--preset P] [--threads N] [--subset zmin,zmax,step] [--skip-full] [--measure]
 *                  [--save FILE]
 */
#include "recon/error.h"
#include "recon/psf.h"
#include "recon/psf_model.h"

#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

typedef struct {
    int ok;
    double wall_s, save_s;
    long long file_bytes, kernel_floats;
    int nviews, ndepths, rmin, rmax;
    slfm_psf_stats stats;
    char error[256];
} result_t;

typedef struct {
    double wall_s, cpu_s, peak_mb;
} usage_t;

static int measure(const slfm_optics *o, const slfm_psf_options *opt, const slfm_psf_tuning *t, const char *save,
                   result_t *res, usage_t *use)
{
    int fd[2];
    if (pipe(fd) != 0)
        return -1;
    fflush(stdout);
    double t0 = now_s();
    pid_t pid = fork();
    if (pid < 0)
        return -1;
    if (pid == 0) {
        close(fd[0]);
        result_t r;
        memset(&r, 0, sizeof r);
        slfm_psf *psf = NULL;
        double s0 = now_s();
        if (slfm_psf_generate_tuned(o, opt, t, NULL, &psf, &r.stats) != 0) {
            snprintf(r.error, sizeof r.error, "%s", slfm_error());
        } else {
            r.wall_s = now_s() - s0;
            r.ok = 1;
            r.nviews = psf->nviews;
            r.ndepths = psf->ndepths;
            r.kernel_floats = (long long)psf->data_len;
            r.rmin = r.rmax = psf->radius[0];
            for (int d = 0; d < psf->ndepths; d++) {
                if (psf->radius[d] < r.rmin)
                    r.rmin = psf->radius[d];
                if (psf->radius[d] > r.rmax)
                    r.rmax = psf->radius[d];
            }
            if (save) {
                double w0 = now_s();
                if (slfm_psf_save(psf, save) != 0) {
                    snprintf(r.error, sizeof r.error, "%s", slfm_error());
                } else {
                    r.save_s = now_s() - w0;
                    struct stat st;
                    if (stat(save, &st) == 0)
                        r.file_bytes = st.st_size;
                }
            }
            slfm_psf_free(psf);
        }
        ssize_t wrote = write(fd[1], &r, sizeof r);
        _exit(wrote == (ssize_t)sizeof r ? 0 : 1);
    }
    close(fd[1]);
    ssize_t got = read(fd[0], res, sizeof *res);
    close(fd[0]);
    int status;
    struct rusage ru;
    wait4(pid, &status, 0, &ru);
    use->wall_s = now_s() - t0;
    use->cpu_s = ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + ru.ru_stime.tv_sec + ru.ru_stime.tv_usec * 1e-6;
    use->peak_mb = ru.ru_maxrss / 1024.0;
    if (got != (ssize_t)sizeof *res || !res->ok) {
        fprintf(stderr, "bench_psf: %s\n", got == (ssize_t)sizeof *res ? res->error : "child failed");
        return -1;
    }
    return 0;
}

static void print_result(const char *label, const result_t *r, const usage_t *u)
{
    const slfm_psf_stats *s = &r->stats;
    printf("%s: %d views x %d planes, kernels %d..%d px (%.0f MB)\n", label, r->nviews, r->ndepths,
           2 * r->rmin + 1, 2 * r->rmax + 1, r->kernel_floats * 4 / 1e6);
    printf("  wall %.2f s (process %.2f s), CPU %.2f s, peak RSS %.0f MB\n", r->wall_s, u->wall_s, u->cpu_s, u->peak_mb);
    printf("  stages: objective field %.2f s, plans + transfer functions %.2f s, light field %.2f s, kernels %.2f s\n",
           s->seconds_field, s->seconds_plans, s->seconds_light_field, s->seconds_kernels);
    printf("  %lld transforms, %d sizes %d..%d, %d source positions per plane, %d Debye nodes, "
           "largest light share outside the grid's lenslets %.1e\n",
           s->transforms, s->fft_sizes, s->fft_size_min, s->fft_size_max, s->sources_per_depth, s->debye_nodes,
           s->lost_fraction_max);
    if (r->file_bytes)
        printf("  saved in %.2f s, %.1f MB on disk\n", r->save_s, r->file_bytes / 1e6);
}

int main(int argc, char **argv)
{
    const char *preset = "63x-1.4", *save = NULL;
    int threads = 0;
    bool skip_full = false, measure_plans = false;
    double sub[3] = {-10, 10, 5};
    for (int i = 1; i < argc; i++) {
        if (!strcmp(argv[i], "--preset") && i + 1 < argc)
            preset = argv[++i];
        else if (!strcmp(argv[i], "--threads") && i + 1 < argc)
            threads = atoi(argv[++i]);
        else if (!strcmp(argv[i], "--subset") && i + 1 < argc) {
            if (sscanf(argv[++i], "%lf,%lf,%lf", &sub[0], &sub[1], &sub[2]) != 3) {
                fprintf(stderr, "bench_psf: --subset zmin,zmax,step\n");
                return 2;
            }
        } else if (!strcmp(argv[i], "--skip-full"))
            skip_full = true;
        else if (!strcmp(argv[i], "--measure"))
            measure_plans = true;
        else if (!strcmp(argv[i], "--save") && i + 1 < argc)
            save = argv[++i];
        else {
            fprintf(stderr, "usage: bench_psf [--preset P] [--threads N] [--subset zmin,zmax,step] [--skip-full] "
                            "[--measure] [--save FILE]\n");
            return 2;
        }
    }
    slfm_optics o;
    if (slfm_optics_preset(preset, &o) != 0) {
        fprintf(stderr, "bench_psf: %s\n", slfm_error());
        return 2;
    }
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    opt.threads = threads;
    slfm_psf_tuning fast, naive;
    slfm_psf_tuning_default(&fast);
    fast.measure_plans = measure_plans;
    slfm_psf_tuning_default(&naive);
    naive.symmetry = false;
    naive.plan_per_call = true;
    naive.direct_debye = true;
    naive.measure_plans = false;
    naive.unpadded_rows = true;
    printf("slfm PSF benchmark: preset %s, %d threads (%ld online CPUs), FFTW %s plans; a shared machine "
           "times noisily\n",
           preset, threads > 0 ? threads : omp_get_max_threads(), sysconf(_SC_NPROCESSORS_ONLN),
           measure_plans ? "MEASURE" : "ESTIMATE");
    result_t r;
    usage_t u;
    if (!skip_full) {
        if (measure(&o, &opt, &fast, save, &r, &u) != 0)
            return 1;
        print_result("full PSF", &r, &u);
    }
    slfm_optics so = o;
    so.z_min_um = sub[0];
    so.z_max_um = sub[1];
    so.z_step_um = sub[2];
    result_t rf, rn;
    usage_t uf, un;
    if (measure(&so, &opt, &fast, NULL, &rf, &uf) != 0 || measure(&so, &opt, &naive, NULL, &rn, &un) != 0)
        return 1;
    char label[128];
    snprintf(label, sizeof label, "subset z %g..%g step %g, optimised", sub[0], sub[1], sub[2]);
    print_result(label, &rf, &uf);
    snprintf(label, sizeof label, "subset z %g..%g step %g, naive baseline", sub[0], sub[1], sub[2]);
    print_result(label, &rn, &un);
    printf("naive / optimised on the subset: wall %.1fx, CPU %.1fx\n", rn.wall_s / rf.wall_s, un.cpu_s / uf.cpu_s);
    if (!skip_full)
        printf("the naive baseline would take about %.0f s for the full PSF (subset ratio x full wall time)\n",
               r.wall_s * rn.wall_s / rf.wall_s);
    return 0;
}
