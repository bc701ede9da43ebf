/* Benchmark of Richardson-Lucy at the paper's size: a 101 x 429 x 429 volume from the 49 views of
 * 63x-1.4 on the 99 x 99 measurement grid (the paper: 36 s per volume for iterative tomography on an
 * A100). Prints the seconds per iteration of the sequential variant (with and without DAO) and of the
 * simultaneous one, against the floor measured in the same run: the projector's own cost for the same
 * per-view forward and back projections (what a sequential sweep cannot avoid), so the ratio is RL's
 * overhead. The PSF is synthetic with the real supports (radius 19 at z = 0 growing to 123 at +-10 µm;
 * Gaussian spots displaced along each view's ray), the measurement a forward projection of sparse beads.
 *
 * usage: bench_rl [--depths D] [--size N] [--iters K] [--threads T] [--sens-cache-gb G] [--no-dao]
 *                 [--no-simultaneous]
 */
#include "recon/error.h"
#include "recon/optics.h"
#include "recon/projector.h"
#include "recon/psf.h"
#include "recon/rl.h"
#include "recon/rng.h"

#include <math.h>
#include <omp.h>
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

static double cpu_now(void)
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

static slfm_psf *make_psf(int ndepths)
{
    slfm_optics o;
    if (slfm_optics_preset("63x-1.4", &o) != 0)
        return NULL;
    const int nv = slfm_views_select(o.nnum, o.view_radius, NULL, 0);
    double *z = malloc(sizeof(double) * (size_t)ndepths);
    int *radius = malloc(sizeof(int) * (size_t)ndepths);
    for (int d = 0; d < ndepths; d++) {
        z[d] = ndepths > 1 ? o.z_min_um + (o.z_max_um - o.z_min_um) * d / (ndepths - 1) : 0;
        radius[d] = (int)lround(19 + (123 - 19) * fabs(z[d]) / 10.0);
    }
    slfm_psf *psf = NULL;
    if (slfm_psf_alloc(&o, nv, NULL, ndepths, z, radius, &psf) != 0) {
        free(z);
        free(radius);
        return NULL;
    }
    const double pix = slfm_optics_volume_pixel_um(&o);
    const double sin_u = o.magnification * (o.mla_pitch_um / o.nnum) / o.mla_focal_um / o.n;
#pragma omp parallel for collapse(2) schedule(dynamic)
    for (int a = 0; a < nv; a++)
        for (int d = 0; d < ndepths; d++) {
            const int r = radius[d], side = 2 * r + 1;
            const double u = psf->views[a].u, v = psf->views[a].v;
            const double s1 = sin_u / sqrt(1 - sin_u * sin_u) * z[d] / pix;
            const double sigma = 1.5 + 0.12 * r;
            const double energy = (1 - 0.5 * (u * u + v * v) / 16) / (2 * M_PI * sigma * sigma * nv);
            float *k = psf->data + psf->offset[(size_t)a * ndepths + d];
            for (int y = 0; y < side; y++)
                for (int x = 0; x < side; x++) {
                    const double dy = (y - r) - u * s1, dx = (x - r) - v * s1;
                    const double g = exp(-(dy * dy + dx * dx) / (2 * sigma * sigma));
                    k[y * side + x] = g < 0.005 ? 0.0f : (float)(energy * g);
                }
        }
    free(z);
    free(radius);
    slfm_psf_update_centroids(psf);
    return psf;
}

int main(int argc, char **argv)
{
    setvbuf(stdout, NULL, _IOLBF, 0); /* progress lines show up in logs while it runs */
    int depths = 101, size = 429, iters = 1, threads = 0;
    double sens_gb = 0;
    bool dao = true, simultaneous = true;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (strcmp(a, "--depths") == 0 && i + 1 < argc)
            depths = atoi(argv[++i]);
        else if (strcmp(a, "--size") == 0 && i + 1 < argc)
            size = atoi(argv[++i]);
        else if (strcmp(a, "--iters") == 0 && i + 1 < argc)
            iters = atoi(argv[++i]);
        else if (strcmp(a, "--threads") == 0 && i + 1 < argc)
            threads = atoi(argv[++i]);
        else if (strcmp(a, "--sens-cache-gb") == 0 && i + 1 < argc)
            sens_gb = atof(argv[++i]);
        else if (strcmp(a, "--no-dao") == 0)
            dao = false;
        else if (strcmp(a, "--no-simultaneous") == 0)
            simultaneous = false;
        else {
            fprintf(stderr, "usage: bench_rl [--depths D] [--size N] [--iters K] [--threads T] [--sens-cache-gb G] "
                            "[--no-dao] [--no-simultaneous]\n");
            return 2;
        }
    }
    if (threads > 0)
        omp_set_num_threads(threads);
    const int mh = (int)lround(size * 3.0 / 13), vh = mh * 13 / 3;
    slfm_psf *psf = make_psf(depths);
    if (!psf) {
        fprintf(stderr, "bench_rl: %s\n", slfm_error());
        return 1;
    }
    const int nv = psf->nviews;
    printf("OMP_WAIT_POLICY=%s (slfm itself runs passive; spinning threads suffer on a loaded machine)\n",
           getenv("OMP_WAIT_POLICY") ? getenv("OMP_WAIT_POLICY") : "(default)");
    printf("RL benchmark: %d x %d x %d volume, %d views, %d x %d measurement, %d thread(s); a shared machine's\n"
           "timings are noisy (CPU time shown beside wall time)\n", depths, vh, vh, nv, mh, mh,
           threads ? threads : omp_get_max_threads());
    /* measurement: sparse beads, forward projected */
    const size_t nvox = (size_t)depths * vh * vh, nmeas = (size_t)nv * mh * mh;
    float *vol = calloc(nvox, sizeof(float)), *meas = malloc(sizeof(float) * nmeas);
    slfm_rng r;
    slfm_rng_seed(&r, 1);
    for (int b = 0; b < 400; b++)
        vol[((size_t)slfm_rng_below(&r, (uint32_t)depths) * vh + slfm_rng_below(&r, (uint32_t)vh)) * vh +
            slfm_rng_below(&r, (uint32_t)vh)] += (float)slfm_rng_range(&r, 500, 5000);
    int *views = malloc(sizeof(int) * (size_t)nv);
    for (int a = 0; a < nv; a++)
        views[a] = a;
    slfm_projector *pr;
    double t0 = now();
    const slfm_projector_options po = {.height = vh, .width = vh, .mheight = mh, .mwidth = mh, .threads = threads};
    if (slfm_projector_create(psf, &po, &pr) != 0 || slfm_projector_forward(pr, vol, views, nv, meas) != 0) {
        fprintf(stderr, "bench_rl: %s\n", slfm_error());
        return 1;
    }
    for (size_t i = 0; i < nmeas; i++)
        meas[i] = meas[i] > 0 ? meas[i] + 1 : 1;
    printf("  measurement (projector create + one forward of all views): %.1f s\n", now() - t0);
    /* the floor: the per-view forward + backward sweep through the same projector */
    double c0 = cpu_now();
    t0 = now();
    for (int a = 0; a < nv; a++)
        if (slfm_projector_forward(pr, vol, &views[a], 1, meas + 0) != 0 ||
            slfm_projector_backward(pr, meas, &views[a], 1, vol) != 0) {
            fprintf(stderr, "bench_rl: %s\n", slfm_error());
            return 1;
        }
    const double floor_s = now() - t0, floor_cpu = cpu_now() - c0;
    /* the forward/backward above overwrote the measurement's first view and the volume: remake them */
    memset(vol, 0, sizeof(float) * nvox);
    slfm_rng_seed(&r, 1);
    for (int b = 0; b < 400; b++)
        vol[((size_t)slfm_rng_below(&r, (uint32_t)depths) * vh + slfm_rng_below(&r, (uint32_t)vh)) * vh +
            slfm_rng_below(&r, (uint32_t)vh)] += (float)slfm_rng_range(&r, 500, 5000);
    slfm_projector_forward(pr, vol, views, nv, meas);
    for (size_t i = 0; i < nmeas; i++)
        meas[i] = meas[i] > 0 ? meas[i] + 1 : 1;
    slfm_projector_free(pr);
    printf("  floor: per-view forward + backward sweep of the projector: %.1f s (CPU %.1f s)\n", floor_s, floor_cpu);

    printf("  %-44s %9s %12s %10s %8s\n", "", "setup s", "s/iteration", "CPU s/it", "x floor");
    for (int run = 0; run < 3; run++) {
        if ((run == 1 && !dao) || (run == 2 && !simultaneous))
            continue;
        slfm_rl_options o;
        slfm_rl_options_default(&o);
        o.variant = run == 2 ? SLFM_RL_SIMULTANEOUS : SLFM_RL_SEQUENTIAL;
        o.iterations = iters;
        o.mheight = o.mwidth = mh;
        o.threads = threads;
        o.dao = run == 1;
        o.dao_first_iteration = 1; /* time DAO from the first iteration */
        o.sensitivity_cache_bytes = sens_gb > 0 ? (size_t)(sens_gb * (1 << 30)) : 0;
        slfm_rl *rl;
        t0 = now();
        if (slfm_rl_create(psf, &o, &rl) != 0) {
            fprintf(stderr, "bench_rl: %s\n", slfm_error());
            return 1;
        }
        const double create_s = now() - t0;
        slfm_rl_report rep;
        c0 = cpu_now();
        if (slfm_rl_run(rl, meas, NULL, vol, false, NULL, &rep) != 0) {
            fprintf(stderr, "bench_rl: %s\n", slfm_error());
            return 1;
        }
        const double cpu = cpu_now() - c0;
        const double per = (rep.seconds[rep.iterations - 1] - rep.setup_seconds) / rep.iterations;
        const double cpu_per = cpu / rep.iterations; /* includes setup's share: an upper bound */
        char name[96];
        snprintf(name, sizeof name, "%s%s%s", run == 2 ? "simultaneous" : "sequential", run == 1 ? " + DAO" : "",
                 run == 2 ? "" : rep.sensitivities_cached ? " (cached sensitivities)" : " (sensitivities on the fly)");
        printf("  %-44s %9.1f %12.1f %10.1f %8.2f\n", name, create_s + rep.setup_seconds, per, cpu_per,
               per / floor_s);
        slfm_rl_free(rl);
    }
    printf("  paper: 36 s per volume on an A100 (iterative tomography). Peak RSS %.2f GB\n", peak_rss_gb());
    free(vol);
    free(meas);
    free(views);
    slfm_psf_free(psf);
    return 0;
}
