/* The simulated light-field frames (see sim_source.h). */
#include "daemon/sim_source.h"

#include "daemon/log.h"
#include "daemon/psf_shared.h"
#include "drivers/clock.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/tiff_io.h"
#include "sim/forward.h"
#include "sim/measure.h"
#include "sim/motion.h"
#include "sim/sample.h"

#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

struct sim_source {
    int nnum, phases, lenslets, h, w, cycles;
    uint16_t *raw;          /* [cycles][phases][h][w], complete once ready */
    int cur, last_entry;    /* fill() state (camera thread) */
    json_t *meta;           /* set by the preparation, read once ready */
    slfmd_config cfg;
    /* The preparation's thread and its state (lock). */
    pthread_t thread;
    bool thread_started;
    pthread_mutex_t lock;
    pthread_cond_t cond;
    int state;              /* 0 preparing, 1 ready, -1 failed */
    char progress[160];     /* what the preparation is doing */
    char error[512];
    atomic_bool quit;
};

typedef struct {
    double last;
    sim_source *s;
} progress_state;

static void set_progress(sim_source *s, const char *fmt, ...) SLFM_PRINTF(2, 3);
static void set_progress(sim_source *s, const char *fmt, ...)
{
    char text[sizeof s->progress];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(text, sizeof text, fmt, ap);
    va_end(ap);
    pthread_mutex_lock(&s->lock);
    memcpy(s->progress, text, sizeof text);
    pthread_mutex_unlock(&s->lock);
}

static int progress_log(void *ctx, double done, double total, const char *what)
{
    progress_state *p = ctx;
    double f = total > 0 ? done / total : 0;
    set_progress(p->s, "PSF of all %d views: %s %.0f%%", p->s->nnum * p->s->nnum, what ? what : "", 100 * f);
    if (f - p->last >= 0.1 || f >= 1) {
        p->last = f;
        log_info("sim: PSF: %s %.0f%%", what ? what : "", 100 * f);
    }
    return atomic_load(&p->s->quit) ? 1 : 0;
}

static int prepare(sim_source *s);

static void *prepare_main(void *arg)
{
    sim_source *s = arg;
    int rc = prepare(s);
    pthread_mutex_lock(&s->lock);
    s->state = rc < 0 ? -1 : 1;
    if (rc < 0)
        snprintf(s->error, sizeof s->error, "%s", atomic_load(&s->quit) ? "cancelled" : slfm_error());
    snprintf(s->progress, sizeof s->progress, "%s", rc < 0 ? "failed" : "ready");
    pthread_cond_broadcast(&s->cond);
    pthread_mutex_unlock(&s->lock);
    if (rc < 0 && !atomic_load(&s->quit))
        log_err("sim: the simulated sample could not be prepared: %s", s->error);
    return NULL;
}

int sim_source_create(const slfmd_config *c, sim_source **out)
{
    *out = NULL;
    const slfm_optics *o = &c->optics;
    sim_source *s = calloc(1, sizeof *s);
    if (!s)
        return slfm_fail("sim: out of memory");
    s->nnum = o->nnum;
    s->phases = o->scan * o->scan;
    s->lenslets = (int)c->sim.lenslets;
    s->h = s->w = s->lenslets * o->nnum;
    s->cycles = (int)c->sim.cycles;
    s->last_entry = -1;
    s->cfg = *c;
    pthread_mutex_init(&s->lock, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&s->cond, &ca);
    pthread_condattr_destroy(&ca);
    snprintf(s->progress, sizeof s->progress, "starting");
    if (pthread_create(&s->thread, NULL, prepare_main, s) != 0) {
        sim_source_free(s);
        return slfm_fail("sim: cannot start the preparation thread");
    }
    s->thread_started = true;
    *out = s;
    return 0;
}

int sim_source_wait(sim_source *s, void (*beat)(void *ctx), bool (*cancelled)(void *ctx), void *ctx,
                    void (*progress)(void *ctx, const char *what))
{
    char last[sizeof s->progress] = "";
    pthread_mutex_lock(&s->lock);
    while (s->state == 0) {
        if (progress && strcmp(last, s->progress) != 0) {
            memcpy(last, s->progress, sizeof last);
            pthread_mutex_unlock(&s->lock);
            progress(ctx, last);
            pthread_mutex_lock(&s->lock);
            continue;
        }
        struct timespec ts = slfm_ns_to_timespec(slfm_monotonic_ns() + 200000000u);
        pthread_cond_timedwait(&s->cond, &s->lock, &ts);
        pthread_mutex_unlock(&s->lock);
        if (beat)
            beat(ctx);
        bool stop = cancelled && cancelled(ctx);
        pthread_mutex_lock(&s->lock);
        if (stop && s->state == 0) {
            pthread_mutex_unlock(&s->lock);
            return slfm_fail("stopped while the simulated sample was being prepared (%s)", last);
        }
    }
    int state = s->state;
    pthread_mutex_unlock(&s->lock);
    return state > 0 ? 0 : slfm_fail("sim: the simulated sample could not be prepared: %s", s->error);
}

/* The PSF, the sample, the measured cycles and the ground truth (on the preparation thread). */
static int prepare(sim_source *s)
{
    const slfmd_config *c = &s->cfg;
    const slfm_optics *o = &c->optics;
    int rc = -1;
    uint16_t *raw = NULL;
    const slfm_psf *psf = NULL;
    slfm_sim_forward fwd = {0};
    float *volume = NULL;
    json_t *gt_files = json_array(), *sample_meta = NULL;

    /* Every view: a raw frame needs every pixel behind every lenslet. */
    slfm_psf_options po;
    slfm_psf_options_default(&po);
    po.view_radius = o->nnum;
    char dir[SLFMD_PATH_MAX + 8], psf_path[SLFMD_PATH_MAX + 64];
    snprintf(dir, sizeof dir, "%s/psf", c->state_dir);
    progress_state ps = {0, s};
    slfm_progress prog = {progress_log, &ps};
    bool cached;
    log_info("sim: preparing the simulated sample: PSF of all %d views for optics %s", o->nnum * o->nnum,
             o->preset[0] ? o->preset : "custom");
    if (slfmd_psf_acquire(o, &po, dir, &prog, &psf, &cached, psf_path, sizeof psf_path) < 0) {
        slfm_error_prefix("sim: PSF");
        goto out;
    }
    log_info("sim: PSF %s %s", cached ? "loaded from" : "generated into", psf_path);
    const int H = s->lenslets * o->nnum;
    slfm_volume_geometry g = {.depth = psf->ndepths, .height = H, .width = H,
                              .pixel_um = slfm_optics_volume_pixel_um(o), .z_step_um = o->z_step_um};
    size_t vlen = (size_t)g.depth * H * H;
    volume = malloc(sizeof(float) * vlen);
    raw = malloc(sizeof(uint16_t) * (size_t)s->cycles * s->phases * H * H);
    if (!volume || !raw) {
        slfm_fail("sim: out of memory for a %dx%dx%d sample", g.depth, H, H);
        goto out;
    }
    slfm_sample_options so;
    slfm_sample_options_default(&so);
    if (slfm_sample_kind_parse(c->sim.sample, &so.kind) < 0)
        goto out;
    so.seed = c->sim.seed;
    if (slfm_sample_generate(&so, &g, volume, &sample_meta) < 0 || slfm_sim_forward_from_psf(psf, H, H, 0, &fwd) < 0)
        goto out;
    char sim_dir[SLFMD_PATH_MAX + 8];
    snprintf(sim_dir, sizeof sim_dir, "%s/sim", c->state_dir);
    if (slfm_mkdir_p(sim_dir) < 0)
        goto out;
    for (int k = 0; k < s->cycles; k++) {
        if (atomic_load(&s->quit)) {
            slfm_fail("cancelled");
            goto out;
        }
        set_progress(s, "measuring scan cycle %d of %d", k + 1, s->cycles);
        slfm_measure_options mo;
        slfm_measure_options_default(&mo);
        mo.photons = c->sim.photons;
        mo.seed = c->sim.seed * 1000003u + (uint64_t)k;
        mo.motion.rigid_px = c->sim.motion_px;
        mo.motion.seed = c->sim.seed + (uint64_t)k;
        mo.order = c->sync.order; /* frame t of the cycle = galvo table entry t */
        slfm_measurement m;
        uint64_t t0 = slfm_monotonic_ns();
        if (slfm_measure(o, &fwd, volume, &mo, &m) < 0)
            goto out;
        memcpy(raw + (size_t)k * s->phases * H * H, m.raw, sizeof(uint16_t) * (size_t)s->phases * H * H);
        log_info("sim: measured cycle %d of %d (%dx%d frames, %.1f s, %lld saturated pixels)", k + 1, s->cycles, H, H,
                 (double)(slfm_monotonic_ns() - t0) / 1e9, m.saturated);
        slfm_measurement_free(&m);
    }
    {
        /* The ground truth: the sample itself, which each cycle's motion displaces around (the scan's
         * centre time sees it undisplaced). */
        char path[SLFMD_PATH_MAX + 64];
        snprintf(path, sizeof path, "%s/gt.tif", sim_dir);
        json_t *gm = json_pack("{s:s, s:O, s:f, s:f, s:f}", "kind", "slfm-ground-truth", "sample", sample_meta,
                               "volume_pixel_um", g.pixel_um, "z_step_um", g.z_step_um, "photons", c->sim.photons);
        char *desc = slfm_json_dump(gm);
        json_decref(gm);
        slfm_tiff_write_options wo = {.type = SLFM_PIXEL_F32, .description = desc, .pixel_um = g.pixel_um};
        int wrc = desc ? slfm_tiff_write(path, volume, g.depth, H, H, &wo) : -1;
        free(desc);
        if (wrc < 0)
            goto out;
        json_array_append_new(gt_files, json_string(path));
    }
    s->meta = json_pack("{s:s, s:I, s:f, s:f, s:i, s:i, s:i, s:o, s:s, s:O}", "sample", c->sim.sample, "seed",
                        (json_int_t)c->sim.seed, "photons", c->sim.photons, "motion_px", c->sim.motion_px, "cycles",
                        s->cycles, "lenslets", s->lenslets, "frame_size", H, "ground_truth", gt_files, "psf", psf_path,
                        "sample_meta", sample_meta);
    gt_files = NULL;
    s->raw = raw; /* published to fill() by the state change under the lock */
    rc = 0;
out:
    json_decref(gt_files);
    json_decref(sample_meta);
    slfm_sim_forward_free(&fwd);
    slfmd_psf_release(psf);
    free(volume);
    if (rc < 0)
        free(raw);
    return rc;
}

void sim_source_free(sim_source *s)
{
    if (!s)
        return;
    if (s->thread_started) {
        atomic_store(&s->quit, true); /* the PSF stops at its next progress report, the cycles at the next */
        pthread_join(s->thread, NULL);
    }
    pthread_mutex_destroy(&s->lock);
    pthread_cond_destroy(&s->cond);
    free(s->raw);
    json_decref(s->meta);
    free(s);
}

void sim_source_frame_size(const sim_source *s, int *height, int *width)
{
    *height = s->h;
    *width = s->w;
}

int sim_source_fill(sim_source *s, int entry, uint32_t x, uint32_t y, uint32_t width, uint32_t height,
                    slfm_pixel_format format, void *dst, size_t dst_size)
{
    if (format == SLFM_PIXEL_MONO8)
        return slfm_fail("sim: the light-field frames are 16-bit (Mono16 or Mono12)");
    pthread_mutex_lock(&s->lock);
    bool ready = s->state > 0;
    pthread_mutex_unlock(&s->lock);
    if (!ready)
        return slfm_fail("sim: the simulated sample is not ready");
    if (entry < 0 || entry >= s->phases)
        entry = 0;
    if (s->last_entry >= 0 && entry < s->last_entry)
        s->cur = (s->cur + 1) % s->cycles; /* the galvo wrapped: the next measured cycle */
    s->last_entry = entry;
    if (x + width > (uint32_t)s->w || y + height > (uint32_t)s->h || dst_size < (size_t)width * height * 2)
        return slfm_fail("sim: ROI %ux%u+%u+%u outside the %dx%d simulated sensor", width, height, x, y, s->w, s->h);
    const uint16_t *src = s->raw + ((size_t)s->cur * s->phases + (size_t)entry) * s->h * s->w;
    uint16_t *d = dst;
    uint16_t max = format == SLFM_PIXEL_MONO12 ? 4095 : 65535;
    for (uint32_t r = 0; r < height; r++)
        for (uint32_t q = 0; q < width; q++) {
            uint16_t v = src[(size_t)(y + r) * s->w + x + q];
            d[(size_t)r * width + q] = v > max ? max : v;
        }
    return 0;
}

json_t *sim_source_json(sim_source *s)
{
    pthread_mutex_lock(&s->lock);
    json_t *j = s->state > 0 ? json_deep_copy(s->meta) : json_object();
    json_object_set_new(j, "state", json_string(s->state > 0 ? "ready" : s->state < 0 ? "failed" : "preparing"));
    json_object_set_new(j, "progress", json_string(s->progress));
    if (s->state < 0)
        json_object_set_new(j, "error", json_string(s->error));
    pthread_mutex_unlock(&s->lock);
    return j;
}
