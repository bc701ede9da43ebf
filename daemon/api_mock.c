#include "daemon/api_mock.h"

#include "daemon/event_bus.h"
#include "daemon/histogram.h"
#include "daemon/volume_store.h"
#include "recon/optics.h"
#include "recon/rng.h"

#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define MOCK_BEADS 8
#define MOCK_JOBS 64
#define MOCK_JOB_QUEUE 4
#define MOCK_RING_SLOTS 64

typedef enum { ST_IDLE, ST_STARTING, ST_ACQUIRING, ST_STOPPING, ST_ERROR } mock_state;
static const char *const state_names[] = {"idle", "starting", "acquiring", "stopping", "error"};

enum { STAGE_ASSEMBLE, STAGE_SERENET, STAGE_RL, STAGE_PUBLISH, NSTAGES };
static const char *const stage_names[] = {"assemble", "reconstruct_serenet", "reconstruct_rl", "publish"};

typedef struct {
    double rate_hz;
    char default_mode[16];
    int rl_iterations;
    int nz, ny, nx;
    int frame_h, frame_w;
    char preset[32];
    bool recorder_enabled;
    int fail_after_cycles;   /* simulate.fail_after_cycles: 0 = never */
} mock_config;

typedef struct {
    slfmd_job_info info;
    slfmd_stack stack;
    slfmd_reconstruct_request req;
} mock_job;

struct slfmd_mock {
    slfmd_api api;
    slfmd_event_bus *bus;
    slfmd_volume_store *store;
    uint64_t seed;
    char version[64];
    double started_s;

    pthread_mutex_t lock;       /* everything below */
    pthread_cond_t wake;
    mock_config cfg;
    mock_state state;
    bool quit;
    bool stop_requested;
    slfmd_acquisition_request acq;
    double acq_started_s;
    uint64_t acq_frames;
    uint64_t next_volume_id, next_frame_id, next_job_id, cycle;
    uint64_t frames_in, frames_recorded, cycles_assembled, cycles_dropped, volumes_published[2];
    uint64_t acquisitions, errors;
    unsigned ring_fill, ring_max_fill;
    slfmd_frame *latest_frame;
    mock_job jobs[MOCK_JOBS];
    uint64_t queue[MOCK_JOB_QUEUE];
    int queued;
    char last_mode[16];

    slfmd_histogram stage[NSTAGES];
    pthread_t rig, worker;
    const slfmd_mode_table *modes;  /* borrowed; NULL: not measured */
    double auto_target;
};

static double mono_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static double real_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

/* Caller holds the lock. */
static void set_state(slfmd_mock *m, mock_state to, const char *reason)
{
    mock_state from = m->state;
    if (from == to)
        return;
    m->state = to;
    json_t *ev = json_pack("{s:s, s:s, s:s}", "from", state_names[from], "to", state_names[to], "reason", reason);
    slfmd_event_bus_publish(m->bus, SLFMD_EVENT_STATE_CHANGE, ev);
    json_decref(ev);
}

static void voxel_sizes(const mock_config *c, double out[3])
{
    slfm_optics o;
    if (slfm_optics_preset(c->preset, &o) == 0) {
        out[0] = o.z_step_um;
        out[1] = out[2] = slfm_optics_volume_pixel_um(&o);
    } else {
        out[0] = out[1] = out[2] = 1.0;
    }
}

/* The synthetic volume of one cycle: beads from the cycle's own stream, noise from the mode's. */
static slfmd_volume *render_volume(slfmd_mock *m, const mock_config *c, uint64_t id, uint64_t cycle, bool rl)
{
    slfm_rng root, beads_rng, noise_rng;
    slfm_rng_seed(&root, m->seed);
    beads_rng = slfm_rng_fork(&root, cycle * 2);
    noise_rng = slfm_rng_fork(&root, id * 2 + 1);
    const double background = 10.0;
    double bead[MOCK_BEADS][6];
    json_t *list = json_array();
    for (int b = 0; b < MOCK_BEADS; b++) {
        bead[b][0] = slfm_rng_range(&beads_rng, 0.2, 0.8) * (c->nz - 1);
        bead[b][1] = slfm_rng_range(&beads_rng, 0.1, 0.9) * (c->ny - 1);
        bead[b][2] = slfm_rng_range(&beads_rng, 0.1, 0.9) * (c->nx - 1);
        bead[b][3] = slfm_rng_range(&beads_rng, 100.0, 200.0);
        bead[b][4] = slfm_rng_range(&beads_rng, 1.2, 2.5);
        bead[b][5] = bead[b][4] * 1.5;
        json_array_append_new(list, json_pack("[f,f,f,f,f,f]", bead[b][0], bead[b][1], bead[b][2], bead[b][3],
                                              bead[b][4], bead[b][5]));
    }
    double noise_sd = (rl ? 0.005 : 0.02) * 100.0;
    json_t *meta = json_pack("{s:s, s:I, s:{s:s, s:f, s:o, s:f}}", "optics_preset", c->preset, "cycle",
                             (json_int_t)cycle, "ground_truth", "kind", "gaussian_beads", "background", background,
                             "beads", list, "noise_sd", noise_sd);
    if (rl)
        json_object_set_new(meta, "rl_iterations", json_integer(c->rl_iterations));
    double vox[3];
    voxel_sizes(c, vox);
    slfmd_volume *v = slfmd_volume_new(id, c->nz, c->ny, c->nx, vox, rl ? "rl" : "serenet", meta);
    if (!v)
        return NULL;
    size_t n = (size_t)c->nz * c->ny * c->nx;
    for (size_t i = 0; i < n; i++)
        v->data[i] = (float)background;
    for (int b = 0; b < MOCK_BEADS; b++) {
        double z0 = bead[b][0], y0 = bead[b][1], x0 = bead[b][2], a = bead[b][3], sxy = bead[b][4], sz = bead[b][5];
        int rz = (int)ceil(4 * sz), rxy = (int)ceil(4 * sxy);
        for (int z = (int)fmax(0, floor(z0) - rz); z <= (int)fmin(c->nz - 1, ceil(z0) + rz); z++)
            for (int y = (int)fmax(0, floor(y0) - rxy); y <= (int)fmin(c->ny - 1, ceil(y0) + rxy); y++)
                for (int x = (int)fmax(0, floor(x0) - rxy); x <= (int)fmin(c->nx - 1, ceil(x0) + rxy); x++) {
                    double q = ((x - x0) * (x - x0) + (y - y0) * (y - y0)) / (2 * sxy * sxy) +
                               (z - z0) * (z - z0) / (2 * sz * sz);
                    v->data[((size_t)z * c->ny + y) * c->nx + x] += (float)(a * exp(-q));
                }
    }
    for (size_t i = 0; i < n; i++)
        v->data[i] = fmaxf(0.0f, v->data[i] + (float)(noise_sd * slfm_rng_normal(&noise_rng)));
    return v;
}

static slfmd_frame *render_frame(const mock_config *c, uint64_t id, int scan_index, uint64_t cycle)
{
    slfmd_frame *f = slfmd_frame_new(id, c->frame_h, c->frame_w);
    if (!f)
        return NULL;
    f->scan_index = scan_index;
    f->timestamp_unix_s = real_s();
    /* A lenslet-like pattern (13 px pitch) whose brightness drifts with the cycle. */
    for (int y = 0; y < c->frame_h; y++)
        for (int x = 0; x < c->frame_w; x++) {
            double dy = (y % 13) - 6.0, dx = (x % 13) - 6.0;
            double lens = exp(-(dx * dx + dy * dy) / 18.0);
            double field = 0.5 + 0.5 * sin((x + y + (double)cycle) * 0.05);
            f->pixels[(size_t)y * c->frame_w + x] = (uint16_t)(100 + 3000 * lens * field);
        }
    return f;
}

static void publish_volume(slfmd_mock *m, slfmd_volume *v, uint64_t job)
{
    double t0 = mono_s();
    v->created_unix_s = real_s();
    slfmd_volume_store_put(m->store, v);
    json_t *ev = json_pack("{s:I, s:s, s:[i,i,i], s:f, s:f}", "id", (json_int_t)v->id, "mode", v->mode, "shape", v->nz,
                           v->ny, v->nx, "latency_ms", v->latency_ms, "created", v->created_unix_s);
    if (job)
        json_object_set_new(ev, "job", json_integer((json_int_t)job));
    slfmd_event_bus_publish(m->bus, SLFMD_EVENT_VOLUME_READY, ev);
    json_decref(ev);
    slfmd_hist_record(&m->stage[STAGE_PUBLISH], mono_s() - t0);
}

/* One 3x3 cycle: 9 frames counted, the last rendered for the preview, one volume per mode. */
static void run_cycle(slfmd_mock *m)
{
    pthread_mutex_lock(&m->lock);
    mock_config c = m->cfg;
    slfmd_mode mode = m->acq.mode;
    int rl_it = m->acq.rl_iterations ? m->acq.rl_iterations : c.rl_iterations;
    c.rl_iterations = rl_it;
    uint64_t cycle = m->cycle++;
    uint64_t first_frame = m->next_frame_id;
    m->next_frame_id += 9;
    pthread_mutex_unlock(&m->lock);

    double t_frames = mono_s();
    slfmd_frame *f = render_frame(&c, first_frame + 8, 4, cycle);
    double t_assembled = mono_s();
    slfmd_hist_record(&m->stage[STAGE_ASSEMBLE], t_assembled - t_frames);

    pthread_mutex_lock(&m->lock);
    slfmd_frame_unref(m->latest_frame);
    m->latest_frame = f;
    m->frames_in += 9;
    m->acq_frames += 9;
    if (m->acq.record)
        m->frames_recorded += 9;
    m->cycles_assembled++;
    m->ring_fill = 9;
    if (m->ring_fill > m->ring_max_fill)
        m->ring_max_fill = m->ring_fill;
    pthread_mutex_unlock(&m->lock);

    /* auto: the measured table's pick (the fastest mode meeting the target), SeReNet without a table. */
    bool auto_rl = false;
    if (mode == SLFMD_MODE_AUTO && m->modes) {
        const int pick = slfmd_modes_pick(m->modes, m->auto_target, NULL, NULL, NULL);
        auto_rl = pick >= 0 && strncmp(m->modes->entries[pick].name, "rl", 2) == 0;
    }
    bool want_serenet = mode == SLFMD_MODE_SERENET || mode == SLFMD_MODE_BOTH || (mode == SLFMD_MODE_AUTO && !auto_rl);
    bool want_rl = mode == SLFMD_MODE_RL || mode == SLFMD_MODE_BOTH || (mode == SLFMD_MODE_AUTO && auto_rl);
    for (int k = 0; k < 2; k++) {
        bool rl = k == 1;
        if ((rl && !want_rl) || (!rl && !want_serenet))
            continue;
        double t0 = mono_s();
        pthread_mutex_lock(&m->lock);
        uint64_t id = m->next_volume_id++;
        pthread_mutex_unlock(&m->lock);
        slfmd_volume *v = render_volume(m, &c, id, cycle, rl);
        if (rl) {
            struct timespec d = {0, (long)rl_it * 2000000L};
            nanosleep(&d, NULL);
        }
        if (!v)
            continue;
        slfmd_hist_record(&m->stage[rl ? STAGE_RL : STAGE_SERENET], mono_s() - t0);
        v->latency_ms = (mono_s() - t_frames) * 1e3;
        publish_volume(m, v, 0);
        pthread_mutex_lock(&m->lock);
        m->volumes_published[k]++;
        snprintf(m->last_mode, sizeof m->last_mode, "%s", v->mode);
        pthread_mutex_unlock(&m->lock);
        slfmd_volume_unref(v);
    }
    pthread_mutex_lock(&m->lock);
    m->ring_fill = 0;
    pthread_mutex_unlock(&m->lock);
}

static void wait_until(slfmd_mock *m, double until_mono)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    double now = (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
    if (until_mono <= now)
        return;
    double d = until_mono - now;
    ts.tv_sec += (time_t)d;
    ts.tv_nsec += (long)((d - floor(d)) * 1e9);
    if (ts.tv_nsec >= 1000000000L) {
        ts.tv_sec++;
        ts.tv_nsec -= 1000000000L;
    }
    pthread_cond_timedwait(&m->wake, &m->lock, &ts);
}

static void *rig_main(void *arg)
{
    slfmd_mock *m = arg;
    pthread_mutex_lock(&m->lock);
    double next = 0;
    while (!m->quit) {
        if (m->state == ST_STARTING) {
            /* Device start-up takes a moment on a real rig; the state machine shows it. */
            wait_until(m, m->acq_started_s + 0.05);
            if (m->quit || m->state != ST_STARTING)
                continue;
            if (!m->stop_requested) {
                set_state(m, ST_ACQUIRING, "devices started");
                next = mono_s();
            }
        }
        if (m->state == ST_ACQUIRING || m->state == ST_STARTING) {
            const slfmd_acquisition_request *a = &m->acq;
            bool done_frames = a->frames && m->acq_frames >= a->frames;
            bool done_time = a->duration_s > 0 && mono_s() - m->acq_started_s >= a->duration_s;
            if (m->stop_requested || done_frames || done_time) {
                set_state(m, ST_STOPPING, m->stop_requested ? "stop requested" : done_frames ? "frame count reached"
                                                                                              : "duration reached");
                m->stop_requested = false;
                set_state(m, ST_IDLE, "acquisition finished");
                continue;
            }
            if (m->cfg.fail_after_cycles && m->acq_frames >= (uint64_t)m->cfg.fail_after_cycles * 9) {
                m->errors++;
                json_t *ev = json_pack("{s:s, s:s, s:s}", "code", "camera_timeout", "message",
                                       "simulated fault: the camera stopped delivering frames", "source", "camera");
                slfmd_event_bus_publish(m->bus, SLFMD_EVENT_ERROR, ev);
                json_decref(ev);
                set_state(m, ST_ERROR, "camera timeout (simulated)");
                continue;
            }
            if (mono_s() < next) {
                wait_until(m, next);
                continue;
            }
            next += 1.0 / m->cfg.rate_hz;
            if (next < mono_s() - 1.0)
                next = mono_s();   /* fell far behind (a paused process): do not burst */
            pthread_mutex_unlock(&m->lock);
            run_cycle(m);
            pthread_mutex_lock(&m->lock);
            continue;
        }
        pthread_cond_wait(&m->wake, &m->lock);
    }
    pthread_mutex_unlock(&m->lock);
    return NULL;
}

static mock_job *find_job(slfmd_mock *m, uint64_t id)
{
    mock_job *j = &m->jobs[id % MOCK_JOBS];
    return j->info.id == id && id ? j : NULL;
}

static void *worker_main(void *arg)
{
    slfmd_mock *m = arg;
    pthread_mutex_lock(&m->lock);
    while (!m->quit) {
        if (m->queued == 0) {
            pthread_cond_wait(&m->wake, &m->lock);
            continue;
        }
        uint64_t id = m->queue[0];
        memmove(m->queue, m->queue + 1, sizeof m->queue[0] * (size_t)(--m->queued));
        mock_job *j = find_job(m, id);
        if (!j)
            continue;
        j->info.state = SLFMD_JOB_RUNNING;
        slfmd_stack stack = j->stack;
        memset(&j->stack, 0, sizeof j->stack);
        slfmd_reconstruct_request req = j->req;
        mock_config c = m->cfg;
        pthread_mutex_unlock(&m->lock);

        double t0 = mono_s();
        size_t plane = (size_t)stack.height * stack.width;
        double vox[3];
        voxel_sizes(&c, vox);
        uint64_t made[2] = {0, 0};
        bool failed = false;
        for (int k = 0; k < 2; k++) {
            bool rl = k == 1;
            if ((rl && req.mode == SLFMD_MODE_SERENET) || (!rl && req.mode == SLFMD_MODE_RL))
                continue;
            pthread_mutex_lock(&m->lock);
            uint64_t vid = m->next_volume_id++;
            pthread_mutex_unlock(&m->lock);
            json_t *meta = json_pack("{s:I, s:s, s:i, s:s}", "job", (json_int_t)id, "source", "upload", "pages",
                                     stack.pages, "mock_reconstruction", "mean over pages");
            if (stack.metadata)
                json_object_set(meta, "upload_metadata", stack.metadata);
            slfmd_volume *v = slfmd_volume_new(vid, 1, stack.height, stack.width, vox, rl ? "rl" : "serenet", meta);
            if (!v) {
                failed = true;
                break;
            }
            for (size_t i = 0; i < plane; i++) {
                double s = 0;
                for (int p = 0; p < stack.pages; p++)
                    s += stack.data[(size_t)p * plane + i];
                v->data[i] = (float)(s / stack.pages);
            }
            v->latency_ms = (mono_s() - t0) * 1e3;
            publish_volume(m, v, id);
            made[k] = vid;
            slfmd_volume_unref(v);
        }
        slfmd_stack_free(&stack);
        pthread_mutex_lock(&m->lock);
        if ((j = find_job(m, id))) {
            j->info.state = failed ? SLFMD_JOB_FAILED : SLFMD_JOB_DONE;
            int n = 0;
            for (int k = 0; k < 2; k++)
                if (made[k])
                    j->info.volume_ids[n++] = made[k];
            if (failed)
                snprintf(j->info.message, sizeof j->info.message, "out of memory");
        }
    }
    pthread_mutex_unlock(&m->lock);
    return NULL;
}

/* ---- the api ---- */

static json_t *config_json(const mock_config *c)
{
    return json_pack("{s:{s:f, s:s, s:i}, s:{s:i, s:i, s:i}, s:{s:i, s:i}, s:{s:s}, s:{s:b}, s:{s:i}}",
                     "acquisition", "rate_hz", c->rate_hz, "default_mode", c->default_mode, "rl_iterations",
                     c->rl_iterations, "volume", "nz", c->nz, "ny", c->ny, "nx", c->nx, "camera", "height",
                     c->frame_h, "width", c->frame_w, "optics", "preset", c->preset, "recorder", "enabled",
                     c->recorder_enabled, "simulate", "fail_after_cycles", c->fail_after_cycles);
}

static json_t *mock_status(void *ctx)
{
    slfmd_mock *m = ctx;
    pthread_mutex_lock(&m->lock);
    json_t *latency = json_object();
    for (int s = 0; s < NSTAGES; s++)
        json_object_set_new(latency, stage_names[s], slfmd_hist_summary_json(&m->stage[s]));
    slfmd_volume *last = slfmd_volume_store_latest(m->store);
    size_t frame_bytes = (size_t)m->cfg.frame_h * m->cfg.frame_w * 2;
    json_t *st = json_pack(
        "{s:s, s:s, s:{s:{s:s, s:s}, s:{s:s, s:s}}, "
        "s:{s:I, s:I, s:I, s:{s:I}, s:I, s:I, s:I, s:I}, "
        "s:{s:I, s:i, s:i, s:i}, s:o, s:I, s:f, s:s, s:s, s:b}",
        "state", state_names[m->state], "mode", m->state == ST_IDLE ? m->cfg.default_mode : slfmd_mode_name(m->acq.mode),
        "devices", "camera", "backend", "mock", "state", m->state == ST_ERROR ? "error" : "ok", "galvo", "backend",
        "mock", "state", "ok",
        "counters", "frames_in", (json_int_t)m->frames_in, "frames_recorded", (json_int_t)m->frames_recorded,
        "cycles_assembled", (json_int_t)m->cycles_assembled, "cycles_dropped", "incomplete",
        (json_int_t)m->cycles_dropped, "overflow_events", (json_int_t)0, "volumes_serenet",
        (json_int_t)m->volumes_published[0], "volumes_rl", (json_int_t)m->volumes_published[1], "errors",
        (json_int_t)m->errors,
        "ring", "capacity_bytes", (json_int_t)(frame_bytes * MOCK_RING_SLOTS), "slots", MOCK_RING_SLOTS, "fill",
        (int)m->ring_fill, "max_fill", (int)m->ring_max_fill, "latency_ms", latency, "last_volume_id",
        (json_int_t)(last ? last->id : 0), "uptime_s", mono_s() - m->started_s, "version", m->version,
        "optics_preset", m->cfg.preset, "simulated", 1);
    slfmd_volume_unref(last);
    pthread_mutex_unlock(&m->lock);
    return st;
}

static json_t *mock_config_get(void *ctx)
{
    slfmd_mock *m = ctx;
    pthread_mutex_lock(&m->lock);
    json_t *c = config_json(&m->cfg);
    pthread_mutex_unlock(&m->lock);
    return c;
}

/* Reads an integer/number field of a section into *out with range checks. */
static int get_num(const json_t *sec, const char *section, const char *key, double lo, double hi, bool integer,
                   double *out, slfmd_api_error *err)
{
    json_t *v = json_object_get(sec, key);
    if (!v)
        return 0;
    char field[96];
    snprintf(field, sizeof field, "%s.%s", section, key);
    if (integer ? !json_is_integer(v) : !json_is_number(v))
        return slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", field, "%s: expected %s", field,
                              integer ? "an integer" : "a number");
    double d = json_number_value(v);
    if (!(d >= lo && d <= hi))
        return slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", field, "%s: %g is outside [%g, %g]",
                              field, d, lo, hi);
    *out = d;
    return 0;
}

static int unknown_keys(const json_t *obj, const char *section, const char *const *known, slfmd_api_error *err)
{
    const char *key;
    json_t *v;
    json_object_foreach((json_t *)obj, key, v) {
        bool ok = false;
        for (const char *const *k = known; *k; k++)
            ok |= strcmp(*k, key) == 0;
        if (!ok) {
            char field[160];
            snprintf(field, sizeof field, "%s%s%.100s", section, *section ? "." : "", key);
            return slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", field, "%s: unknown field", field);
        }
    }
    return 0;
}

static int section(const json_t *patch, const char *name, const char *const *known, const json_t **out,
                   slfmd_api_error *err)
{
    *out = json_object_get(patch, name);
    if (!*out)
        return 0;
    if (!json_is_object(*out))
        return slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", name, "%s: expected an object", name);
    return unknown_keys(*out, name, known, err);
}

static int mock_config_put(void *ctx, const json_t *patch, json_t **applied, slfmd_api_error *err)
{
    slfmd_mock *m = ctx;
    static const char *const top[] = {"acquisition", "volume", "camera", "optics", "recorder", "simulate", NULL};
    static const char *const k_acq[] = {"rate_hz", "default_mode", "rl_iterations", NULL};
    static const char *const k_vol[] = {"nz", "ny", "nx", NULL};
    static const char *const k_cam[] = {"height", "width", NULL};
    static const char *const k_opt[] = {"preset", NULL};
    static const char *const k_rec[] = {"enabled", NULL};
    static const char *const k_sim[] = {"fail_after_cycles", NULL};
    if (unknown_keys(patch, "", top, err) < 0)
        return -1;
    pthread_mutex_lock(&m->lock);
    mock_config c = m->cfg;
    const json_t *s;
    double d;
    int rc = 0;
    if ((rc = section(patch, "acquisition", k_acq, &s, err)) == 0 && s) {
        if ((rc = get_num(s, "acquisition", "rate_hz", 0.01, 100, false, &c.rate_hz, err)) == 0) {
            d = c.rl_iterations;
            if ((rc = get_num(s, "acquisition", "rl_iterations", 1, 1000, true, &d, err)) == 0)
                c.rl_iterations = (int)d;
        }
        json_t *mode = json_object_get(s, "default_mode");
        slfmd_mode parsed;
        if (rc == 0 && mode) {
            if (!json_is_string(mode) || slfmd_mode_parse(json_string_value(mode), &parsed) < 0)
                rc = slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", "acquisition.default_mode",
                                    "acquisition.default_mode: expected serenet, rl, both or auto");
            else
                snprintf(c.default_mode, sizeof c.default_mode, "%s", slfmd_mode_name(parsed));
        }
    }
    if (rc == 0 && (rc = section(patch, "volume", k_vol, &s, err)) == 0 && s) {
        int *dims[3] = {&c.nz, &c.ny, &c.nx};
        for (int i = 0; i < 3 && rc == 0; i++) {
            d = *dims[i];
            if ((rc = get_num(s, "volume", k_vol[i], i ? 8 : 1, i ? 1024 : 512, true, &d, err)) == 0)
                *dims[i] = (int)d;
        }
    }
    if (rc == 0 && (rc = section(patch, "camera", k_cam, &s, err)) == 0 && s) {
        d = c.frame_h;
        if ((rc = get_num(s, "camera", "height", 16, 4096, true, &d, err)) == 0) {
            c.frame_h = (int)d;
            d = c.frame_w;
            if ((rc = get_num(s, "camera", "width", 16, 4096, true, &d, err)) == 0)
                c.frame_w = (int)d;
        }
    }
    if (rc == 0 && (rc = section(patch, "optics", k_opt, &s, err)) == 0 && s) {
        json_t *p = json_object_get(s, "preset");
        slfm_optics o;
        if (p && (!json_is_string(p) || slfm_optics_preset(json_string_value(p), &o) < 0))
            rc = slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", "optics.preset",
                                "optics.preset: unknown preset (known: 63x-1.4, 20x-0.5, 25x-1.05, test)");
        else if (p)
            snprintf(c.preset, sizeof c.preset, "%s", json_string_value(p));
    }
    if (rc == 0 && (rc = section(patch, "recorder", k_rec, &s, err)) == 0 && s) {
        json_t *e = json_object_get(s, "enabled");
        if (e && !json_is_boolean(e))
            rc = slfmd_api_fail(err, SLFMD_ERR_UNPROCESSABLE, "invalid_config", "recorder.enabled",
                                "recorder.enabled: expected true or false");
        else if (e)
            c.recorder_enabled = json_is_true(e);
    }
    if (rc == 0 && (rc = section(patch, "simulate", k_sim, &s, err)) == 0 && s) {
        d = c.fail_after_cycles;
        if ((rc = get_num(s, "simulate", "fail_after_cycles", 0, 1e9, true, &d, err)) == 0)
            c.fail_after_cycles = (int)d;
    }
    bool busy = m->state != ST_IDLE && m->state != ST_ERROR;
    if (rc == 0 && busy &&
        (c.nz != m->cfg.nz || c.ny != m->cfg.ny || c.nx != m->cfg.nx || c.frame_h != m->cfg.frame_h ||
         c.frame_w != m->cfg.frame_w || strcmp(c.preset, m->cfg.preset) != 0))
        rc = slfmd_api_fail(err, SLFMD_ERR_CONFLICT, "busy", "",
                            "volume, camera and optics settings cannot change during an acquisition");
    if (rc == 0) {
        m->cfg = c;
        if (applied)
            *applied = config_json(&c);
        pthread_cond_broadcast(&m->wake);
    }
    pthread_mutex_unlock(&m->lock);
    return rc;
}

static int mock_start(void *ctx, const slfmd_acquisition_request *req, slfmd_api_error *err)
{
    slfmd_mock *m = ctx;
    pthread_mutex_lock(&m->lock);
    if (m->state != ST_IDLE && m->state != ST_ERROR) {
        pthread_mutex_unlock(&m->lock);
        return slfmd_api_fail(err, SLFMD_ERR_CONFLICT, "already_acquiring", "", "an acquisition is already %s",
                              state_names[m->state]);
    }
    m->acq = *req;
    m->acq_started_s = mono_s();
    m->acq_frames = 0;
    m->stop_requested = false;
    m->acquisitions++;
    set_state(m, ST_STARTING, "start requested");
    pthread_cond_broadcast(&m->wake);
    pthread_mutex_unlock(&m->lock);
    return 0;
}

static int mock_stop(void *ctx, slfmd_api_error *err)
{
    slfmd_mock *m = ctx;
    pthread_mutex_lock(&m->lock);
    if (m->state != ST_STARTING && m->state != ST_ACQUIRING) {
        mock_state s = m->state;
        pthread_mutex_unlock(&m->lock);
        return slfmd_api_fail(err, SLFMD_ERR_CONFLICT, "not_acquiring", "", "no acquisition is running (state %s)",
                              state_names[s]);
    }
    m->stop_requested = true;
    pthread_cond_broadcast(&m->wake);
    pthread_mutex_unlock(&m->lock);
    return 0;
}

static size_t mock_since(void *ctx, uint64_t since, slfmd_volume **out, size_t max)
{
    return slfmd_volume_store_since(((slfmd_mock *)ctx)->store, since, out, max);
}

static slfmd_volume *mock_get(void *ctx, uint64_t id)
{
    return slfmd_volume_store_get(((slfmd_mock *)ctx)->store, id);
}

static slfmd_volume *mock_latest(void *ctx)
{
    return slfmd_volume_store_latest(((slfmd_mock *)ctx)->store);
}

static slfmd_frame *mock_frame(void *ctx)
{
    slfmd_mock *m = ctx;
    pthread_mutex_lock(&m->lock);
    slfmd_frame *f = slfmd_frame_ref(m->latest_frame);
    pthread_mutex_unlock(&m->lock);
    return f;
}

static int mock_submit(void *ctx, slfmd_stack *stack, const slfmd_reconstruct_request *req, uint64_t *job_id,
                       slfmd_api_error *err)
{
    slfmd_mock *m = ctx;
    if (stack->kind == SLFMD_STACK_FRAMES && stack->pages != 9)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "wrong_page_count", "kind",
                              "kind=frames needs the 9 frames of one 3x3 scan cycle, got %d pages", stack->pages);
    if (stack->kind == SLFMD_STACK_VIEWS && stack->pages < 2)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "wrong_page_count", "kind",
                              "kind=views needs one page per view, got %d", stack->pages);
    if (stack->height > 4096 || stack->width > 4096)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "too_large", "", "pages of %dx%d exceed 4096x4096",
                              stack->height, stack->width);
    pthread_mutex_lock(&m->lock);
    if (m->queued == MOCK_JOB_QUEUE) {
        pthread_mutex_unlock(&m->lock);
        return slfmd_api_fail(err, SLFMD_ERR_UNAVAILABLE, "queue_full", "",
                              "%d reconstructions are already queued; retry later", MOCK_JOB_QUEUE);
    }
    uint64_t id = m->next_job_id++;
    mock_job *j = &m->jobs[id % MOCK_JOBS];
    slfmd_stack_free(&j->stack);   /* an expired job that never ran (cannot happen with the queue bound) */
    memset(j, 0, sizeof *j);
    j->info.id = id;
    j->info.state = SLFMD_JOB_QUEUED;
    j->stack = *stack;
    j->req = *req;
    memset(stack, 0, sizeof *stack);
    m->queue[m->queued++] = id;
    pthread_cond_broadcast(&m->wake);
    pthread_mutex_unlock(&m->lock);
    *job_id = id;
    return 0;
}

static int mock_job_get(void *ctx, uint64_t id, slfmd_job_info *out, slfmd_api_error *err)
{
    slfmd_mock *m = ctx;
    pthread_mutex_lock(&m->lock);
    mock_job *j = find_job(m, id);
    if (j)
        *out = j->info;
    pthread_mutex_unlock(&m->lock);
    if (!j)
        return slfmd_api_fail(err, SLFMD_ERR_NOT_FOUND, "job_not_found", "", "job %llu does not exist or expired",
                              (unsigned long long)id);
    return 0;
}

static int mock_subscribe(void *ctx, slfmd_event_fn fn, void *user)
{
    return slfmd_event_bus_subscribe(((slfmd_mock *)ctx)->bus, fn, user);
}

static void mock_unsubscribe(void *ctx, int id)
{
    slfmd_event_bus_unsubscribe(((slfmd_mock *)ctx)->bus, id);
}

static void mock_metrics(void *ctx, slfmd_metrics_sink *sink)
{
    slfmd_mock *m = ctx;
    pthread_mutex_lock(&m->lock);
    slfmd_metric_counter(sink, "slfm_frames_in_total", "Camera frames received", NULL, (double)m->frames_in);
    slfmd_metric_counter(sink, "slfm_frames_recorded_total", "Camera frames written by the recorder", NULL,
                         (double)m->frames_recorded);
    slfmd_metric_counter(sink, "slfm_cycles_assembled_total", "Complete 3x3 scan cycles assembled", NULL,
                         (double)m->cycles_assembled);
    slfmd_metric_counter(sink, "slfm_cycles_dropped_total", "Scan cycles dropped, by reason", "reason=\"incomplete\"",
                         (double)m->cycles_dropped);
    slfmd_metric_counter(sink, "slfm_volumes_published_total", "Volumes published, by mode", "mode=\"serenet\"",
                         (double)m->volumes_published[0]);
    slfmd_metric_counter(sink, "slfm_volumes_published_total", "Volumes published, by mode", "mode=\"rl\"",
                         (double)m->volumes_published[1]);
    slfmd_metric_counter(sink, "slfm_errors_total", "Errors reported", NULL, (double)m->errors);
    slfmd_metric_gauge(sink, "slfm_ring_fill_slots", "Ring buffer slots in use", NULL, m->ring_fill);
    slfmd_metric_gauge(sink, "slfm_ring_max_fill_slots", "Most ring buffer slots ever in use", NULL, m->ring_max_fill);
    slfmd_metric_gauge(sink, "slfm_acquiring", "1 while an acquisition runs", NULL, m->state == ST_ACQUIRING);
    slfmd_metric_gauge(sink, "slfm_uptime_seconds", "Seconds since the daemon started", NULL, mono_s() - m->started_s);
    pthread_mutex_unlock(&m->lock);
    char labels[64];
    for (int s = 0; s < NSTAGES; s++) {
        snprintf(labels, sizeof labels, "stage=\"%s\"", stage_names[s]);
        slfmd_hist_export(&m->stage[s], sink, "slfm_stage_latency_seconds", "Pipeline stage latency, by stage", labels);
    }
}

static json_t *mock_modes(void *ctx)
{
    slfmd_mock *m = ctx;
    if (m->modes)
        return slfmd_modes_json(m->modes, m->auto_target);
    return json_pack("{s:[{s:s, s:s, s:f, s:n}, {s:s, s:s, s:f, s:n}, {s:s, s:s, s:n, s:n}], s:b, s:s}", "modes",
                     "name", "serenet", "label", "fast SeReNet", "latency_ms",
                     slfmd_hist_quantile(&m->stage[STAGE_SERENET], 0.5) * 1e3, "quality", "name", "rl", "label",
                     "accurate RL", "latency_ms", slfmd_hist_quantile(&m->stage[STAGE_RL], 0.5) * 1e3, "quality",
                     "name", "both", "label", "both", "latency_ms", "quality", "measured", 0, "source",
                     "mock rig (latencies are the mock's own; quality not measured)");
}

slfmd_mock *slfmd_mock_new(const slfmd_mock_options *opt)
{
    slfmd_mock *m = calloc(1, sizeof *m);
    if (!m)
        return NULL;
    m->bus = slfmd_event_bus_new();
    m->store = slfmd_volume_store_new(opt && opt->retain ? opt->retain : 32);
    if (!m->bus || !m->store) {
        slfmd_event_bus_free(m->bus);
        slfmd_volume_store_free(m->store);
        free(m);
        return NULL;
    }
    m->seed = opt ? opt->seed : 1;
    m->modes = opt ? opt->modes : NULL;
    m->auto_target = opt && opt->auto_target > 0 ? opt->auto_target : 0.9;
    snprintf(m->version, sizeof m->version, "%s", opt && opt->version ? opt->version : "mock");
    m->started_s = mono_s();
    m->cfg = (mock_config){.rate_hz = 2.0, .rl_iterations = 3, .nz = 16, .ny = 64, .nx = 64, .frame_h = 117,
                           .frame_w = 117, .recorder_enabled = false};
    snprintf(m->cfg.default_mode, sizeof m->cfg.default_mode, "serenet");
    snprintf(m->cfg.preset, sizeof m->cfg.preset, "63x-1.4");
    m->next_volume_id = m->next_frame_id = m->next_job_id = 1;
    for (int s = 0; s < NSTAGES; s++)
        slfmd_hist_init(&m->stage[s]);
    pthread_mutex_init(&m->lock, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&m->wake, &ca);
    pthread_condattr_destroy(&ca);
    m->api = (slfmd_api){
        .ctx = m,
        .status = mock_status,
        .config_get = mock_config_get,
        .config_put = mock_config_put,
        .acquisition_start = mock_start,
        .acquisition_stop = mock_stop,
        .volumes_since = mock_since,
        .volume_get = mock_get,
        .volume_latest = mock_latest,
        .frame_latest = mock_frame,
        .reconstruct_submit = mock_submit,
        .job_get = mock_job_get,
        .subscribe = mock_subscribe,
        .unsubscribe = mock_unsubscribe,
        .metrics = mock_metrics,
        .modes = mock_modes,
    };
    pthread_create(&m->rig, NULL, rig_main, m);
    pthread_create(&m->worker, NULL, worker_main, m);
    return m;
}

const slfmd_api *slfmd_mock_api(slfmd_mock *m)
{
    return &m->api;
}

void slfmd_mock_free(slfmd_mock *m)
{
    if (!m)
        return;
    pthread_mutex_lock(&m->lock);
    m->quit = true;
    pthread_cond_broadcast(&m->wake);
    pthread_mutex_unlock(&m->lock);
    pthread_join(m->rig, NULL);
    pthread_join(m->worker, NULL);
    for (int i = 0; i < MOCK_JOBS; i++)
        slfmd_stack_free(&m->jobs[i].stack);
    slfmd_frame_unref(m->latest_frame);
    slfmd_volume_store_free(m->store);
    slfmd_event_bus_free(m->bus);
    pthread_cond_destroy(&m->wake);
    pthread_mutex_destroy(&m->lock);
    free(m);
}
