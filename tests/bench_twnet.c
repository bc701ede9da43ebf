/* Benchmark: TW-Net motion correction of one light field of 169 views of 459 x 459 (the 63x-1.4 rig),
 * on this machine's threads, against the same network in PyTorch with the same thread count.
 *
 *   bench_twnet [--views N] [--size S] [--model M.safetensors] [--reps R] [--no-torch]
 *
 * Prints the machine load before and after (the machine may be shared), seconds for the network alone
 * and for the whole stage (normalisation + network + fusion), the classic algorithm's, adaptive TW's and
 * compensation's seconds, and torch's seconds and the ratio. The views are a synthetic moving pattern;
 * weights are random unless a model is given (speed does not depend on them). */
#include "recon/conv2d.h"
#include "recon/error.h"
#include "recon/motion.h"
#include "recon/rng.h"
#include "recon/twnet.h"

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>
#include <unistd.h>

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

static double cpu_seconds(void)
{
    struct timespec t;
    clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &t);
    return t.tv_sec + t.tv_nsec * 1e-9;
}

static void print_load(const char *when)
{
    FILE *f = fopen("/proc/loadavg", "r");
    char buf[128] = "?";
    if (f) {
        if (!fgets(buf, sizeof buf, f))
            strcpy(buf, "?\n");
        fclose(f);
    }
    printf("load average %s: %s", when, buf);
}

/* The best of `reps` timed runs of one configuration on the views (after one untimed run, which allocates):
 * wall seconds into *best and that run's CPU seconds into *best_cpu. */
static int time_method(const slfm_motion_config *cfg, const float *views, int nviews, int size, float *out, int reps,
                       double *best, double *best_cpu)
{
    slfm_motion_corrector *mc;
    if (slfm_motion_corrector_create(cfg, &mc) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return -1;
    }
    *best = 1e30;
    *best_cpu = 0;
    for (int r = 0; r < reps + 1; r++) {
        const double t0 = now(), c0 = cpu_seconds();
        if (slfm_motion_correct(mc, views, nviews, size, size, out, NULL) != 0) {
            fprintf(stderr, "%s\n", slfm_error());
            slfm_motion_corrector_free(mc);
            return -1;
        }
        const double t = now() - t0;
        if (r > 0 && t < *best) {
            *best = t;
            *best_cpu = cpu_seconds() - c0;
        }
    }
    slfm_motion_corrector_free(mc);
    return 0;
}

int main(int argc, char **argv)
{
    int nviews = 169, size = 459, reps = 3, torch = 1;
    const char *model = NULL;
    for (int i = 1; i < argc; i++) {
        if (strcmp(argv[i], "--views") == 0 && i + 1 < argc)
            nviews = atoi(argv[++i]);
        else if (strcmp(argv[i], "--size") == 0 && i + 1 < argc)
            size = atoi(argv[++i]);
        else if (strcmp(argv[i], "--model") == 0 && i + 1 < argc)
            model = argv[++i];
        else if (strcmp(argv[i], "--reps") == 0 && i + 1 < argc)
            reps = atoi(argv[++i]);
        else if (strcmp(argv[i], "--no-torch") == 0)
            torch = 0;
        else {
            fprintf(stderr, "usage: %s [--views N] [--size S (multiple of 3)] [--model M] [--reps R] [--no-torch]\n", argv[0]);
            return 2;
        }
    }
    if (size % 3 || size < 3 || nviews < 1 || reps < 1) {
        fprintf(stderr, "bench_twnet: size must be a positive multiple of 3\n");
        return 2;
    }
    const int threads = omp_get_max_threads();
    print_load("before");
    printf("TW-Net motion correction: %d views of %dx%d, %d threads, kernels %s\n", nviews, size, size, threads,
           slfm_isa_name(slfm_conv2d_isa()));
    const size_t plane = (size_t)size * size;
    float *views = malloc(sizeof(float) * plane * (size_t)nviews), *out = malloc(sizeof(float) * plane * (size_t)nviews);
    if (!views || !out)
        return 1;
    slfm_rng g;
    slfm_rng_seed(&g, 1);
    for (int v = 0; v < nviews; v++)
        for (int y = 0; y < size; y++)
            for (int x = 0; x < size; x++) {
                const int t = (y % 3) * 3 + x % 3; /* a stand-in for the exposure time of the phase */
                views[(size_t)v * plane + (size_t)y * size + x] =
                    (float)(100 + 50 * sin(0.05 * (x + 0.5 * t)) * cos(0.04 * (y - 0.3 * t)) + slfm_rng_normal(&g));
            }
    /* The network alone, then the whole stage. */
    char tmp[] = "/tmp/bench_twnet_XXXXXX";
    const char *model_path = model;
    if (!model_path) {
        int fd = mkstemp(tmp);
        if (fd < 0)
            return 1;
        close(fd);
        slfm_twnet net;
        if (slfm_twnet_init(&net) != 0)
            return 1;
        slfm_twnet_init_random(&net, 3, 2.0f);
        if (slfm_twnet_save(&net, tmp, NULL) != 0) {
            fprintf(stderr, "%s\n", slfm_error());
            return 1;
        }
        slfm_twnet_free(&net);
        model_path = tmp;
    }
    slfm_motion_config cfg;
    slfm_motion_config_default(&cfg, model_path);
    double best, best_cpu;
    if (time_method(&cfg, views, nviews, size, out, reps, &best, &best_cpu) != 0)
        return 1;
    printf("slfm twnet stage (normalise + network + fusion): %.3f s (best of %d; %.3f CPU-seconds, %.2f ms per "
           "view per thread)\n", best, reps, best_cpu, best_cpu / nviews * 1e3);
    double t, t_cpu;
    slfm_motion_config_default(&cfg, NULL);
    if (time_method(&cfg, views, nviews, size, out, reps, &t, &t_cpu) != 0)
        return 1;
    printf("slfm classic tw (global r): %.3f s\n", t);
    /* Adaptive TW: r per pixel estimated from the view (recon/motion_adaptive.h). */
    cfg.method = SLFM_MOTION_ADAPTIVE;
    if (time_method(&cfg, views, nviews, size, out, reps, &t, &t_cpu) != 0)
        return 1;
    printf("slfm adaptive tw (r per pixel from the view): %.3f s (ratio to twnet stage %.2f)\n", t, t / best);
    /* Compensation alone: X1 - c, no fusion (recon/motion_compensated.h). */
    cfg.method = SLFM_MOTION_COMPENSATE;
    cfg.adaptive.kappa = SLFM_MOTION_COMPENSATE_KAPPA;
    if (time_method(&cfg, views, nviews, size, out, reps, &t, &t_cpu) != 0)
        return 1;
    printf("slfm compensate (estimated motion error removed, no fusion): %.3f s (ratio to twnet stage %.2f)\n", t,
           t / best);
    /* Flow compensation alone (recon/motion_flow.h), then TW-Net fusing it (pipeline.twnet_flow). */
    cfg.method = SLFM_MOTION_FLOW;
    if (time_method(&cfg, views, nviews, size, out, reps, &t, &t_cpu) != 0)
        return 1;
    printf("slfm flow (fitted velocity, the view solved for the central exposure): %.3f s (ratio to twnet stage "
           "%.2f)\n", t, t / best);
    slfm_motion_config_default(&cfg, model_path);
    cfg.twnet_flow = true;
    if (time_method(&cfg, views, nviews, size, out, reps, &t, &t_cpu) != 0)
        return 1;
    printf("slfm twnet stage fusing the flow-compensated view: %.3f s (ratio to twnet stage %.2f)\n", t, t / best);
    if (torch) {
        const char *root = getenv("SLFM_SOURCE_ROOT");
        char cmd[4096];
        snprintf(cmd, sizeof cmd, "/usr/bin/python3 %s/tests/py/bench_twnet_torch.py --views %d --size %d --threads %d --reps %d",
                 root ? root : ".", nviews, size, threads, reps);
        FILE *p = popen(cmd, "r");
        double tt = -1;
        char line[512];
        while (p && fgets(line, sizeof line, p)) {
            fputs(line, stdout);
            sscanf(line, "torch network seconds: %lf", &tt);
        }
        if (p)
            pclose(p);
        if (tt > 0)
            printf("ratio torch / slfm (network + fusion vs torch network alone): %.2f\n", tt / best);
        else
            printf("torch baseline unavailable\n");
    }
    print_load("after");
    if (!model)
        unlink(tmp);
    free(views);
    free(out);
    return 0;
}
