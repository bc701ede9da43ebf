/* Camera benchmarks (figures, not pass/fail): the simulated camera at 2048x2048 Mono16, 100 fps
 * (800 MB/s) with the built-in test pattern, against a baseline of writing the same bytes with
 * memset in the same run; and Aravis's Fake camera at its highest frame rate.
 * Usage: bench_camera [seconds] (default 3). */
#include "drivers/camera_aravis.h"
#include "drivers/camera_sim.h"
#include "recon/error.h"

#include <arv.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <time.h>

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static double cpu_s(void)
{
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    return (double)ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + (double)ru.ru_stime.tv_sec +
           ru.ru_stime.tv_usec * 1e-6;
}

typedef struct {
    int frames, bad;
    double wall, cpu;
    slfm_camera_counters k;
} result;

static int run(slfm_camera *cam, const slfm_camera_config *c, int nslots, double seconds, result *r)
{
    memset(r, 0, sizeof *r);
    if (slfm_camera_configure(cam, c) < 0)
        return -1;
    slfm_camera_info info;
    slfm_camera_info_get(cam, &info);
    void **slots = calloc((size_t)nslots, sizeof *slots);
    for (int i = 0; i < nslots; i++) {
        slots[i] = aligned_alloc(64, (info.payload_bytes + 63) / 64 * 64);
        memset(slots[i], 0, info.payload_bytes); /* fault the pages in before timing */
        if (slfm_camera_queue_slot(cam, slots[i], info.payload_bytes, NULL) < 0)
            return -1;
    }
    double t0 = now_s(), c0 = cpu_s();
    if (slfm_camera_start(cam) < 0)
        return -1;
    while (now_s() - t0 < seconds) {
        slfm_frame f;
        int rc = slfm_camera_next_frame(cam, &f, 1000);
        if (rc < 0)
            return -1;
        if (rc == 0)
            continue;
        r->frames++;
        r->bad += f.status != SLFM_FRAME_OK;
        slfm_camera_queue_slot(cam, f.data, f.capacity, f.user);
    }
    r->wall = now_s() - t0;
    r->cpu = cpu_s() - c0;
    slfm_camera_stop(cam);
    slfm_frame f;
    while (slfm_camera_next_frame(cam, &f, 100) == 1) {
    }
    slfm_camera_counters_get(cam, &r->k);
    for (int i = 0; i < nslots; i++)
        free(slots[i]);
    free(slots);
    return 0;
}

int main(int argc, char **argv)
{
    double seconds = argc > 1 ? atof(argv[1]) : 3;
    if (!(seconds > 0))
        seconds = 3;

    /* Baseline: memset of one 2048x2048 Mono16 frame, best of 20. */
    size_t bytes = (size_t)2048 * 2048 * 2;
    void *buf = aligned_alloc(64, bytes);
    double best = 1e9;
    for (int i = 0; i < 20; i++) {
        double t = now_s();
        memset(buf, i, bytes);
        __asm__ volatile("" : : "r"(buf) : "memory");
        t = now_s() - t;
        best = t < best ? t : best;
    }
    free(buf);

    slfm_camera *cam = NULL;
    if (slfm_camera_open("sim:bench", &cam) < 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    slfm_camera_config c;
    slfm_camera_config_default(&c);
    c.format = SLFM_PIXEL_MONO16;
    c.frame_rate_hz = 100;
    c.exposure_us = 5000;
    result r;
    if (run(cam, &c, 16, seconds, &r) < 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    double expected = seconds * 100;
    printf("sim camera 2048x2048 Mono16 @100 fps, %.1f s: %d frames (%.1f fps, %.0f MB/s), %d failed, "
           "underruns %llu, late ticks %llu, CPU %.0f%% of one core\n",
           r.wall, r.frames, r.frames / r.wall, r.frames * (double)bytes / r.wall / 1e6, r.bad,
           (unsigned long long)r.k.underruns, (unsigned long long)r.k.ticks_late, 100 * r.cpu / r.wall);
    printf("  test-pattern fill: %.2f ms CPU per frame; memset baseline %.2f ms; ratio %.2f; frames/expected %.3f\n",
           1e3 * r.cpu / (r.frames ? r.frames : 1), 1e3 * best, r.cpu / (r.frames ? r.frames : 1) / best,
           r.frames / expected);
    slfm_camera_close(cam);

    if (slfm_camera_open("fake:bench", &cam) < 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    ArvCamera *ac = slfm_camera_aravis_handle(cam);
    double lo = 0, hi = 0;
    arv_camera_get_frame_rate_bounds(ac, &lo, &hi, NULL);
    slfm_camera_config_default(&c);
    c.width = 512;
    c.height = 512;
    c.format = SLFM_PIXEL_MONO8;
    c.exposure_us = 10;
    c.frame_rate_hz = hi;
    if (run(cam, &c, 16, seconds, &r) < 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    printf("aravis fake camera 512x512 Mono8 at its maximum %.0f fps, %.1f s: %d frames (%.1f fps, ratio to "
           "requested %.3f), %d failed, underruns %llu, CPU %.0f%% of one core\n",
           hi, r.wall, r.frames, r.frames / r.wall, r.frames / r.wall / hi, r.bad,
           (unsigned long long)r.k.underruns, 100 * r.cpu / r.wall);
    slfm_camera_close(cam);
    slfm_camera_aravis_shutdown();
    return 0;
}
