/* slfmd's benchmark (figures, never pass/fail):
 *
 *   bench_slfmd stream [SECONDS [RING_GIB]]   the simulated camera at 2048 x 2048 Mono16, 100 fps (800 MB/s) through
 *                                  the ring, the live assembler and the recorder on tmpfs (/dev/shm):
 *                                  frames dropped (target 0), CPU use, ring max fill, recorder rate
 *                                  against a plain write() of the same bytes to the same tmpfs measured
 *                                  in the same run (ring 4 GiB: 5 s of frames). Completed raw files are deleted as they appear (as a
 *                                  copy to storage would), since 60 s at 800 MB/s is 48 GB.
 *   bench_slfmd fake [SECONDS]     Aravis's in-process Fake camera at its highest frame rate through the
 *                                  same path (recorder on tmpfs).
 *   bench_slfmd latency [N [sim]]  live reconstruction latency per mode on the 63x-1.4 preset (with
 *                                  "sim": on slfmd --sim's optics, 21 of its planes): N uploads of
 *                                  9 frames (21 x 21 lenslets) through realign and each available
 *                                  reconstruction stage. SeReNet runs a random, untrained model (the
 *                                  arithmetic and so the time are a trained model's; the output is not a
 *                                  reconstruction). The 63x-1.4 PSF is generated once into
 *                                  $SLFM_BENCH_CACHE (default ./slfm-bench-cache).
 *   bench_slfmd motion [SECONDS [LENSLETS [REPEATS]]]
 *                                  live motion correction's cost to the live volumes: slfmd --sim's rig
 *                                  (its optics, moving beads, 20 fps: a cycle every 0.45 s) at LENSLETS
 *                                  lenslets (default 51: 663 x 663 frames, 153 x 153 views), the shipped
 *                                  SeReNet live, pipeline.motion off, then TW-Net, then TW-Net fusing the
 *                                  flow-compensated view (pipeline.twnet_flow), SECONDS each (default 60),
 *                                  the three interleaved REPEATS times (default 2) in the same process:
 *                                  volumes per second, cycles superseded, stage
 *                                  latencies, CPU, and the ratios against motion off. The models come from
 *                                  $SLFM_SOURCE_ROOT/models (default ./models).
 */
#include "daemon/recorder.h"
#include "recon/fileio.h"
#include "recon/rng.h"
#include "recon/serenet.h"
#include "recon/views.h"
#include "tests/core_test_util.h"

#include <dirent.h>
#include <fcntl.h>
#include <math.h>
#include <omp.h>
#include <pthread.h>
#include <stdatomic.h>
#include <sys/resource.h>

static double cpu_s(void)
{
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    return (double)ru.ru_utime.tv_sec + ru.ru_utime.tv_usec * 1e-6 + (double)ru.ru_stime.tv_sec +
           ru.ru_stime.tv_usec * 1e-6;
}

/* Plain write() bandwidth of frame-sized buffers into a file on the same tmpfs: the baseline. */
static double write_baseline(const char *dir, size_t frame, double seconds)
{
    char path[700];
    snprintf(path, sizeof path, "%s/baseline.bin", dir);
    char *buf = malloc(frame);
    memset(buf, 0x5a, frame);
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, 0600);
    double t0 = test_now();
    size_t total = 0, in_file = 0;
    while (fd >= 0 && test_now() - t0 < seconds) {
        if (write(fd, buf, frame) != (ssize_t)frame)
            break;
        total += frame;
        in_file += frame;
        if (in_file >= (1u << 30)) { /* keep the file small, like the rotated raw files */
            ftruncate(fd, 0);
            lseek(fd, 0, SEEK_SET);
            in_file = 0;
        }
    }
    double dt = test_now() - t0;
    if (fd >= 0)
        close(fd);
    unlink(path);
    free(buf);
    return (double)total / dt / 1e6;
}

typedef struct {
    char dir[1024];
    atomic_bool quit;
    atomic_uint_fast64_t removed, bytes;
} cleaner;

/* Deletes completed raw files (a copy to storage would move them). */
static void *cleaner_main(void *arg)
{
    cleaner *c = arg;
    while (!atomic_load(&c->quit)) {
        char adir[1100];
        if (test_acq_dir(c->dir, 1, adir, sizeof adir)) {
            DIR *d = opendir(adir);
            struct dirent *e;
            while (d && (e = readdir(d)))
                if (strncmp(e->d_name, "raw-", 4) == 0 && !strstr(e->d_name, ".tmp-")) {
                    char p[1500];
                    snprintf(p, sizeof p, "%s/%s", adir, e->d_name);
                    struct stat st;
                    if (stat(p, &st) == 0 && unlink(p) == 0) {
                        atomic_fetch_add(&c->removed, 1);
                        atomic_fetch_add(&c->bytes, (uint64_t)st.st_size);
                    }
                }
            if (d)
                closedir(d);
        }
        test_sleep_ms(100);
    }
    return NULL;
}

static long long field(json_t *st, const char *sec, const char *key)
{
    return (long long)json_integer_value(json_object_get(json_object_get(st, sec), key));
}

static void run_stream(const char *camera, double seconds, uint32_t w, uint32_t h, slfm_pixel_format fmt, double fps,
                       double ring_gib)
{
    char *dir = test_tmpdir("bench");
    /* On tmpfs. */
    char shm[256];
    snprintf(shm, sizeof shm, "/dev/shm/slfm-bench-%d", (int)getpid());
    test_rm_rf(dir);
    free(dir);
    if (slfm_mkdir_p(shm) < 0) {
        fprintf(stderr, "cannot create %s\n", shm);
        return;
    }
    slfmd_config c;
    test_config(&c, shm);
    snprintf(c.camera.address, sizeof c.camera.address, "%s", camera);
    c.log_level = SLFMD_LOG_WARNING;
    c.camera.format = fmt;
    c.camera.frame_rate_hz = fps;
    c.camera.exposure_us = 0.9e6 / fps;
    c.camera.frame_timeout_ms = 2000;
    c.camera.queue_slots = 16;
    c.sim.sensor_width = w;
    c.sim.sensor_height = h;
    c.ring.bytes = (uint64_t)(ring_gib * (1ull << 30));
    c.recorder.rotate_bytes = 1ull << 30;
    c.galvo.poll_ms = 20;
    if (strcmp(camera, "sim") != 0) {
        snprintf(c.gpio.chip, sizeof c.gpio.chip, "none");
        c.camera.width = w;
        c.camera.height = h;
    }
    size_t frame = (size_t)w * h * slfm_pixel_format_bytes(fmt);
    double base = write_baseline(shm, frame, 3);
    slfmd_log_set_quiet(false);
    slfmd_core *core;
    /* Realign only: the stream is about the ring and the recorder (no PSF generation at its start). */
    test_core_use_realign_only();
    slfmd_core_options o = {.cfg = c, .simulated = true, .version = "bench", .stages = test_core_stages};
    if (slfmd_core_create(&o, &core) < 0) {
        fprintf(stderr, "bench: %s\n", slfm_error());
        return;
    }
    cleaner cl = {0};
    snprintf(cl.dir, sizeof cl.dir, "%s", shm);
    pthread_t ct;
    pthread_create(&ct, NULL, cleaner_main, &cl);
    double cpu0 = cpu_s(), t0 = test_now();
    test_start(core, 0, true);
    test_wait_state(core, "acquiring", 10);
    while (test_now() - t0 < seconds && strcmp(slfmd_core_state(core), "acquiring") == 0)
        test_sleep_ms(100);
    json_t *mid = test_status(core);
    double t_end = test_now() - t0;
    bool failed = strcmp(slfmd_core_state(core), "acquiring") != 0;
    test_stop(core);
    while (test_now() - t0 < seconds + 120 && strcmp(slfmd_core_state(core), "idle") != 0 &&
           strcmp(slfmd_core_state(core), "error") != 0)
        test_sleep_ms(50);
    double wall = test_now() - t0, cpu = cpu_s() - cpu0;
    atomic_store(&cl.quit, true);
    pthread_join(ct, NULL);
    json_t *st = test_status(core);
    json_t *cam = json_object_get(json_object_get(json_object_get(st, "devices"), "camera"), "counters");
    long long in = field(st, "counters", "frames_in"), rec = field(st, "counters", "frames_recorded");
    long long missing = field(st, "counters", "ids_missing"), not_rec = field(st, "counters", "frames_not_recorded");
    long long underruns = (long long)json_integer_value(json_object_get(cam, "underruns"));
    long long late_ticks = (long long)json_integer_value(json_object_get(cam, "ticks_late"));
    double expected = fps * (wall - 0.0);
    printf("%s %ux%u %s at %.0f fps (%.0f MB/s) for %.1f s, recorder on tmpfs %s:\n", camera, w, h,
           slfm_pixel_format_name(fmt), fps, fps * (double)frame / 1e6, wall, shm);
    printf("  frames: %lld in (%.0f at the nominal rate), %lld recorded; dropped: %lld ids missing, %lld camera "
           "underruns, %lld not recorded; simulator late ticks %lld\n",
           in, expected, rec, missing, underruns, not_rec, late_ticks);
    if (failed)
        printf("  STOPPED after %.1f s: %s\n", t_end, json_str(json_object_get(st, "reason")));
    printf("  cycles: %lld assembled, %lld taken live, %lld superseded\n", field(st, "counters", "cycles_assembled"),
           field(st, "counters", "cycles_live"), field(st, "counters", "cycles_superseded"));
    printf("  ring: %lld slots of %lld bytes, max fill %lld, overflow events %lld\n", field(st, "ring", "slots"),
           field(st, "ring", "slot_bytes"), field(st, "ring", "max_fill"), field(st, "ring", "overflow_events"));
    double rec_rate = (double)rec * (double)frame / wall / 1e6;
    printf("  recorder: %.0f MB/s written; plain write() baseline on the same tmpfs %.0f MB/s (ratio %.2f); %llu "
           "files of up to 1 GiB removed as completed\n",
           rec_rate, base, rec_rate / base, (unsigned long long)atomic_load(&cl.removed));
    printf("  CPU: %.1f s over %.1f s wall = %.0f%% of one core (%.2f ms per frame)\n", cpu, wall, 100 * cpu / wall,
           in ? 1e3 * cpu / (double)in : 0);
    json_t *lat = json_object_get(mid, "latency_ms");
    printf("  assemble (9 frames -> float32): p50 %.1f ms, p99 %.1f ms\n",
           json_real_value(json_object_get(json_object_get(lat, "assemble"), "p50")),
           json_real_value(json_object_get(json_object_get(lat, "assemble"), "p99")));
    json_decref(mid);
    json_decref(st);
    slfmd_core_free(core);
    test_rm_rf(shm);
}

static void run_latency(int n, bool sim_optics)
{
    const char *cache = getenv("SLFM_BENCH_CACHE");
    char cdir[1024];
    snprintf(cdir, sizeof cdir, "%s", cache && *cache ? cache : "slfm-bench-cache");
    char *dir = test_tmpdir("bench-latency");
    char state[600], psfdir[700], model[700];
    snprintf(state, sizeof state, "%s/state", dir);
    snprintf(psfdir, sizeof psfdir, "%s/psf", state);
    snprintf(model, sizeof model, "%s/model.safetensors", dir);
    slfm_mkdir_p(state);
    slfm_mkdir_p(cdir);
    char abs[1100];
    if (!realpath(cdir, abs))
        snprintf(abs, sizeof abs, "%s", cdir);
    if (symlink(abs, psfdir) != 0)
        perror("symlink");
    slfm_serenet net;
    slfm_view views[64];
    int nv = slfm_views_select(13, 4, views, 64);
    slfm_serenet_init(&net, nv);
    slfm_serenet_init_random(&net, 3);
    net.nnum = 13;
    net.scan = 3;
    snprintf(net.preset, sizeof net.preset, "63x-1.4");
    for (int k = 0; k < nv; k++)
        net.view_index[k] = views[k].index;
    slfm_serenet_save(&net, model);
    slfm_serenet_free(&net);

    slfmd_config c;
    test_config(&c, state);
    c.log_level = SLFMD_LOG_INFO;
    slfm_optics_preset("63x-1.4", &c.optics);
    if (sim_optics) {
        slfmd_config s;
        slfmd_config_default_sim(&s);
        c.optics = s.optics;
    }
    const int L = 21, H = 13 * L;
    c.sim.sensor_width = H;
    c.sim.sensor_height = H;
    c.ring.bytes = 64u << 20;
    snprintf(c.pipeline.serenet_model, sizeof c.pipeline.serenet_model, "%s", model);
    c.pipeline.serenet_allow_untrained = true;
    slfmd_log_set_quiet(false);
    printf("latency on %s (%d depths), %dx%d lenslets (%dx%d frames, 63x63 views): PSF from %s (generated "
           "once: minutes)\n",
           sim_optics ? "slfmd --sim's optics (63x-1.4 over z -2..2 um)" : "63x-1.4", slfm_optics_num_depths(&c.optics),
           L, L, H, H, abs);
    fflush(stdout);
    slfmd_core *core = test_core(&c);
    const slfmd_api *api = slfmd_core_api(core);
    /* Wait for the stages to prepare (the first run generates the PSF). */
    double t0 = test_now();
    for (;;) {
        json_t *st = test_status(core);
        json_t *stages = json_object_get(json_object_get(st, "pipeline"), "stages");
        const char *s = json_string_value(json_object_get(json_object_get(stages, "reconstruct_serenet"), "state"));
        bool ready = s && strcmp(s, "preparing") != 0;
        if (ready) {
            const char *k;
            json_t *v;
            json_object_foreach(stages, k, v) printf("  stage %-20s %s %s\n", k,
                                                     json_str(json_object_get(v, "state")),
                                                     json_object_get(v, "reason") ? json_str(json_object_get(v, "reason")) : "");
        }
        json_decref(st);
        if (ready)
            break;
        test_sleep_ms(500);
    }
    printf("  stages ready after %.0f s\n", test_now() - t0);
    static const slfmd_mode modes[] = {SLFMD_MODE_SERENET, SLFMD_MODE_RL};
    for (int mi = 0; mi < 2; mi++) {
        double total = 0, best = 1e30;
        int done = 0;
        const char *why = NULL;
        for (int i = 0; i < n; i++) {
            float *frames = malloc(sizeof(float) * 9 * H * H);
            slfm_rng rng;
            slfm_rng_seed(&rng, (uint64_t)i + 1);
            for (size_t p = 0; p < (size_t)9 * H * H; p++)
                frames[p] = (float)(100 + 50 * slfm_rng_uniform(&rng));
            slfmd_stack stack = {.kind = SLFMD_STACK_FRAMES, .pages = 9, .height = H, .width = H, .data = frames};
            slfmd_reconstruct_request req = {.mode = modes[mi]};
            uint64_t job;
            slfmd_api_error err;
            double ts = test_now();
            if (api->reconstruct_submit(api->ctx, &stack, &req, &job, &err) < 0) {
                free(frames);
                why = err.message;
                printf("  %s: %s\n", slfmd_mode_name(modes[mi]), why);
                break;
            }
            slfmd_job_info ji = {0};
            while (api->job_get(api->ctx, job, &ji, &err) == 0 &&
                   (ji.state == SLFMD_JOB_QUEUED || ji.state == SLFMD_JOB_RUNNING))
                test_sleep_ms(2);
            double dt = test_now() - ts;
            if (ji.state == SLFMD_JOB_DONE) {
                total += dt;
                best = dt < best ? dt : best;
                done++;
            } else {
                printf("  %s: job failed: %s\n", slfmd_mode_name(modes[mi]), ji.message);
                break;
            }
        }
        if (done)
            printf("  %s: %d uploads, latency mean %.0f ms, best %.0f ms (upload to published volume)%s\n",
                   slfmd_mode_name(modes[mi]), done, 1e3 * total / done, 1e3 * best,
                   modes[mi] == SLFMD_MODE_SERENET ? "; untrained weights: timing only" : "");
    }
    json_t *st = test_status(core);
    json_t *lat = json_object_get(st, "latency_ms");
    const char *k;
    json_t *v;
    json_object_foreach(lat, k, v) if (json_integer_value(json_object_get(v, "count")) > 0) printf(
        "  stage %-20s p50 %.1f ms  p99 %.1f ms  (%lld items)\n", k, json_real_value(json_object_get(v, "p50")),
        json_real_value(json_object_get(v, "p99")), (long long)json_integer_value(json_object_get(v, "count")));
    json_decref(st);
    slfmd_core_free(core);
    test_rm_rf(dir);
    free(dir);
}

static double stage_latency(json_t *st, const char *stage, const char *q)
{
    json_t *h = json_object_get(json_object_get(st, "latency_ms"), stage);
    return json_integer_value(json_object_get(h, "count")) > 0 ? json_real_value(json_object_get(h, q)) : NAN;
}

typedef struct {
    /* Stage latencies: means (exact sums; the p50 is a histogram bucket's bound), and the motion stage's p99. */
    double volumes_per_s, cycles_per_s, live_share, cpu_share, motion_mean, motion_p99, serenet_mean, realign_mean,
        predao_mean;
    long long superseded, volumes;
    bool ok;
} motion_phase;

static motion_phase run_motion_phase(const char *state, int lenslets, const char *motion, bool flow,
                                     const char *twnet, const char *serenet, double seconds)
{
    motion_phase r = {.ok = false};
    slfmd_config c;
    slfmd_config_default_sim(&c);
    snprintf(c.state_dir, sizeof c.state_dir, "%s", state);
    c.listen_port = 0;
    c.log_level = SLFMD_LOG_WARNING;
    c.recorder.enabled = false;
    c.sim.lenslets = lenslets;
    c.sim.motion_px = 3; /* moving: the flow solves only where a velocity passes its gate */
    c.ring.bytes = 256ull << 20;
    c.acquisition.default_mode = SLFMD_MODE_SERENET;
    snprintf(c.pipeline.motion, sizeof c.pipeline.motion, "%s", motion);
    snprintf(c.pipeline.twnet_model, sizeof c.pipeline.twnet_model, "%s", twnet);
    snprintf(c.pipeline.serenet_model, sizeof c.pipeline.serenet_model, "%s", serenet);
    c.pipeline.twnet_flow = flow;
    test_core_stages = NULL;
    slfmd_core_options o = {.cfg = c, .simulated = true, .version = "bench", .stages = NULL};
    slfmd_core *core;
    if (slfmd_core_create(&o, &core) < 0) {
        printf("  %s%s: %s\n", motion, flow ? " + flow" : "", slfm_error());
        return r;
    }
    if (!test_wait_stages_prepared(core, 1800) || test_start(core, 0, false) < 0 ||
        !test_wait_state(core, "acquiring", 1800) || !test_wait_counter(core, "volumes_serenet", 2, 600)) {
        printf("  %s%s: no live volumes (state %s)\n", motion, flow ? " + flow" : "", slfmd_core_state(core));
        slfmd_core_free(core);
        return r;
    }
    /* Counted from the second volume on: the first cycles warm the caches and the thread pools. */
    long long v0 = test_counter(core, "volumes_serenet"), a0 = test_counter(core, "cycles_assembled"),
              l0 = test_counter(core, "cycles_live"), s0 = test_counter(core, "cycles_superseded");
    double t0 = test_now(), cpu0 = cpu_s();
    while (test_now() - t0 < seconds && strcmp(slfmd_core_state(core), "acquiring") == 0)
        test_sleep_ms(100);
    double wall = test_now() - t0, cpu = cpu_s() - cpu0;
    long long v1 = test_counter(core, "volumes_serenet"), a1 = test_counter(core, "cycles_assembled"),
              l1 = test_counter(core, "cycles_live"), s1 = test_counter(core, "cycles_superseded");
    json_t *st = test_status(core);
    r.ok = strcmp(slfmd_core_state(core), "acquiring") == 0;
    if (!r.ok)
        printf("  %s%s: acquisition ended early (%s)\n", motion, flow ? " + flow" : "", slfmd_core_state(core));
    r.volumes = v1 - v0;
    r.volumes_per_s = (double)(v1 - v0) / wall;
    r.cycles_per_s = (double)(a1 - a0) / wall;
    r.live_share = a1 > a0 ? (double)(l1 - l0) / (double)(a1 - a0) : NAN;
    r.superseded = s1 - s0;
    r.cpu_share = cpu / wall;
    r.motion_mean = stage_latency(st, "motion", "mean");
    r.motion_p99 = stage_latency(st, "motion", "p99");
    r.serenet_mean = stage_latency(st, "reconstruct_serenet", "mean");
    r.realign_mean = stage_latency(st, "realign", "mean");
    r.predao_mean = stage_latency(st, "predao", "mean");
    json_decref(st);
    test_stop(core);
    slfmd_core_free(core);
    return r;
}

static void run_motion(double seconds, int lenslets, int repeats)
{
    const char *root = getenv("SLFM_SOURCE_ROOT");
    char twnet[1100], serenet[1100];
    snprintf(twnet, sizeof twnet, "%s/models/twnet-63x-1.4.safetensors", root && *root ? root : ".");
    snprintf(serenet, sizeof serenet, "%s/models/serenet-63x-1.4.safetensors", root && *root ? root : ".");
    char *dir = test_tmpdir("bench-motion");
    char state[600];
    snprintf(state, sizeof state, "%s/state", dir);
    slfm_mkdir_p(state);
    slfmd_log_set_quiet(true);
    const int views = 3 * lenslets;
    printf("live motion correction on slfmd --sim's rig (63x-1.4 over z -2..2 um, moving beads, 3 px peak motion), "
           "%d x %d lenslets (%d x %d frames, %d x %d views), 20 fps (a cycle every 0.45 s), SeReNet %s live, "
           "%.0f s per setting after the second volume, settings interleaved %d time(s), %d threads\n",
           lenslets, lenslets, 13 * lenslets, 13 * lenslets, views, views, serenet, seconds, repeats,
           omp_get_max_threads());
    enum { PHASES = 3, MAX_REPEATS = 8 };
    static const struct {
        const char *motion, *name;
        bool flow;
    } phases[PHASES] = {{"off", "off", false}, {"twnet", "TW-Net", false}, {"twnet", "TW-Net + flow", true}};
    motion_phase r[MAX_REPEATS][PHASES];
    repeats = repeats < 1 ? 1 : repeats > MAX_REPEATS ? MAX_REPEATS : repeats;
    /* Interleaved (off, TW-Net, flow, off, ...): a drift in the machine's load spreads over all settings. */
    for (int k = 0; k < repeats; k++)
        for (int i = 0; i < PHASES; i++) {
            motion_phase *p = &r[k][i];
            *p = run_motion_phase(state, lenslets, phases[i].motion, phases[i].flow, twnet, serenet, seconds);
            if (p->ok)
                printf("  %-14s %.2f volumes/s (%lld), %.2f cycles/s assembled, %.0f%% taken live, %lld superseded; "
                       "mean ms: realign %.1f, motion %.1f (p99 %.0f), predao %.1f, SeReNet %.0f; CPU %.0f%% of one "
                       "core\n",
                       phases[i].name, p->volumes_per_s, p->volumes, p->cycles_per_s, 100 * p->live_share,
                       p->superseded, p->realign_mean, p->motion_mean, p->motion_p99, p->predao_mean, p->serenet_mean,
                       100 * p->cpu_share);
        }
    /* Per setting: the volumes over all its runs (a count, so its Poisson-like spread shows in the range). */
    double rate[PHASES], lo[PHASES], hi[PHASES], motion[PHASES], recon[PHASES];
    int runs[PHASES];
    for (int i = 0; i < PHASES; i++) {
        double v = 0, t = 0, m = 0, n = 0;
        runs[i] = 0;
        lo[i] = INFINITY;
        hi[i] = -INFINITY;
        for (int k = 0; k < repeats; k++)
            if (r[k][i].ok) {
                v += (double)r[k][i].volumes;
                t += (double)r[k][i].volumes / r[k][i].volumes_per_s;
                m += r[k][i].motion_mean;
                n += r[k][i].serenet_mean;
                lo[i] = fmin(lo[i], r[k][i].volumes_per_s);
                hi[i] = fmax(hi[i], r[k][i].volumes_per_s);
                runs[i]++;
            }
        rate[i] = runs[i] ? v / t : NAN;
        motion[i] = runs[i] ? m / runs[i] : NAN;
        recon[i] = runs[i] ? n / runs[i] : NAN;
        if (runs[i])
            printf("  %-14s over %d run(s): %.3f volumes/s (runs %.2f..%.2f), mean ms: motion stage %.1f, SeReNet "
                   "stage %.0f\n",
                   phases[i].name, runs[i], rate[i], lo[i], hi[i], motion[i], recon[i]);
    }
    for (int i = 1; i < PHASES; i++)
        if (runs[0] && runs[i])
            printf("  %s against off: volumes/s x%.3f\n", phases[i].name, rate[i] / rate[0]);
    if (runs[1] && runs[2])
        printf("  TW-Net + flow against TW-Net: volumes/s x%.3f, motion stage mean x%.2f\n", rate[2] / rate[1],
               motion[2] / motion[1]);
    test_rm_rf(dir);
    free(dir);
}

int main(int argc, char **argv)
{
    const char *what = argc > 1 ? argv[1] : "stream";
    double seconds = argc > 2 ? atof(argv[2]) : 60;
    setvbuf(stdout, NULL, _IOLBF, 0);
    if (strcmp(what, "stream") == 0)
        run_stream("sim", seconds, 2048, 2048, SLFM_PIXEL_MONO16, 100, argc > 3 ? atof(argv[3]) : 4);
    else if (strcmp(what, "fake") == 0)
        run_stream("fake:1", seconds, 512, 512, SLFM_PIXEL_MONO8, 1000, argc > 3 ? atof(argv[3]) : 1);
    else if (strcmp(what, "latency") == 0)
        run_latency(argc > 2 ? atoi(argv[2]) : 5, argc > 3 && strcmp(argv[3], "sim") == 0);
    else if (strcmp(what, "motion") == 0)
        run_motion(argc > 2 ? atof(argv[2]) : 60, argc > 3 ? atoi(argv[3]) : 51, argc > 4 ? atoi(argv[4]) : 2);
    else {
        fprintf(stderr,
                "usage: bench_slfmd stream|fake [SECONDS] | latency [N [sim]] | motion [SECONDS [LENSLETS [REPEATS]]]\n");
        return 2;
    }
    return 0;
}
