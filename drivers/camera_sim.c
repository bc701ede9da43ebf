/* The simulated camera backend (see camera_sim.h for the timing and id model). */
#include "drivers/camera_sim.h"

#include "drivers/clock.h"
#include "drivers/frame_id.h"
#include "drivers/test_pattern.h"
#include "recon/error.h"

#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    void *data;
    size_t capacity;
    void *user;
} sim_slot;

/* Growable FIFOs (circular arrays) of slots and of finished frames. */
typedef struct {
    sim_slot *v;
    size_t head, len, cap;
} slot_fifo;

typedef struct {
    slfm_frame *v;
    size_t head, len, cap;
} frame_fifo;

/* Grows q to hold at least n items; false on out of memory. */
#define FIFO_RESERVE(q, n)                                                                                  \
    ({                                                                                                      \
        bool ok_ = true;                                                                                    \
        if ((q)->cap < (n)) {                                                                               \
            size_t ncap_ = (q)->cap ? (q)->cap : 16;                                                        \
            while (ncap_ < (n))                                                                             \
                ncap_ *= 2;                                                                                 \
            __typeof__((q)->v) nv_ = malloc(ncap_ * sizeof *nv_);                                           \
            if (nv_) {                                                                                      \
                for (size_t i_ = 0; i_ < (q)->len; i_++)                                                    \
                    nv_[i_] = (q)->v[((q)->head + i_) % (q)->cap];                                          \
                free((q)->v);                                                                               \
                (q)->v = nv_;                                                                               \
                (q)->head = 0;                                                                              \
                (q)->cap = ncap_;                                                                           \
            } else {                                                                                        \
                ok_ = false;                                                                                \
            }                                                                                               \
        }                                                                                                   \
        ok_;                                                                                                \
    })

/* Capacity is reserved in queue_slot (see there), so pushes never allocate. */
#define FIFO_PUSH(q, item)                                                                                  \
    do {                                                                                                    \
        (q)->v[((q)->head + (q)->len) % (q)->cap] = (item);                                                 \
        (q)->len++;                                                                                         \
    } while (0)

#define FIFO_POP(q, out)                                                                                    \
    do {                                                                                                    \
        (out) = (q)->v[(q)->head];                                                                          \
        (q)->head = ((q)->head + 1) % (q)->cap;                                                             \
        (q)->len--;                                                                                         \
    } while (0)

typedef struct {
    slfm_camera_sim_options opt;
    char device_id[80];
    slfm_test_pattern_source pattern;

    pthread_mutex_t lock;
    pthread_cond_t cond;      /* CLOCK_MONOTONIC; signalled on trigger, slot, frame, stop */
    slfm_camera_config cfg;
    bool configured, running, stopping, thread_started;
    pthread_t thread;

    bool trigger_pending, busy;
    uint64_t trigger_ns;

    slot_fifo free_slots;
    frame_fifo ready;

    uint64_t next_raw, prev_raw, next_id, prev_id;
    bool have_prev;
    uint64_t exposures;

    bool stall_forever;
    uint32_t stall_left, bad_left, drop_left, dup_left;
    slfm_frame_status bad_status;

    uint64_t underruns, triggers_ignored, faults_injected, ticks_late;
    slfm_exposure_hook_fn hook;
    void *hook_ctx;
} sim_camera;

static const slfm_camera_ops sim_ops;

void slfm_camera_sim_options_default(slfm_camera_sim_options *opt)
{
    memset(opt, 0, sizeof *opt);
    snprintf(opt->name, sizeof opt->name, "cam0");
    opt->sensor_width = 2048;
    opt->sensor_height = 2048;
    opt->raw_id_bits = 16;
    opt->first_raw_id = 1;
    opt->camera_clock_offset_ns = INT64_C(1000000000000);
    opt->max_frame_rate_hz = 1000;
}

/* Waits on s->cond until CLOCK_MONOTONIC reaches t_ns or the camera is stopping; lock held.
 * Returns true if the deadline passed. */
static bool wait_until(sim_camera *s, uint64_t t_ns)
{
    while (!s->stopping) {
        if (slfm_monotonic_ns() >= t_ns)
            return true;
        struct timespec ts = slfm_ns_to_timespec(t_ns);
        pthread_cond_timedwait(&s->cond, &s->lock, &ts);
    }
    return false;
}

static void *sim_thread(void *arg)
{
    sim_camera *s = arg;
    pthread_mutex_lock(&s->lock);
    const bool free_run = s->cfg.trigger == SLFM_TRIGGER_FREE_RUN;
    const uint64_t period = free_run ? (uint64_t)(1e9 / s->cfg.frame_rate_hz + 0.5) : 0;
    const uint64_t exposure = (uint64_t)(s->cfg.exposure_us * 1e3 + 0.5);
    const unsigned bits = s->opt.raw_id_bits;
    const bool zero_invalid = bits < 64;
    uint64_t next_tick = slfm_monotonic_ns() + period;
    while (!s->stopping) {
        uint64_t t0, trig = 0;
        if (free_run) {
            if (!wait_until(s, next_tick))
                break;
            t0 = next_tick;
            next_tick += period;
            /* A frame whose tick passed less than a period ago is produced late (on the grid);
             * ticks a whole period or more in the past are skipped and counted (a frame source
             * slower than the frame rate). */
            uint64_t now = slfm_monotonic_ns();
            if (now >= next_tick + period) {
                uint64_t skip = (now - next_tick) / period;
                s->ticks_late += skip;
                next_tick += skip * period;
            }
        } else {
            while (!s->stopping && !s->trigger_pending)
                pthread_cond_wait(&s->cond, &s->lock);
            if (s->stopping)
                break;
            trig = s->trigger_ns;
            s->trigger_pending = false;
            t0 = slfm_monotonic_ns();
        }
        if (s->stall_forever || s->stall_left) {
            if (s->stall_left)
                s->stall_left--;
            s->faults_injected++;
            continue;
        }
        s->busy = true;
        slfm_exposure_hook_fn hook = s->hook;
        void *hook_ctx = s->hook_ctx;
        if (hook) {
            pthread_mutex_unlock(&s->lock);
            hook(hook_ctx, true, t0);
            pthread_mutex_lock(&s->lock);
        }
        bool completed = wait_until(s, t0 + exposure);
        if (hook) {
            pthread_mutex_unlock(&s->lock);
            hook(hook_ctx, false, completed ? t0 + exposure : slfm_monotonic_ns());
            pthread_mutex_lock(&s->lock);
        }
        if (!completed) { /* stopped during the exposure: the frame is never read out */
            s->busy = false;
            break;
        }
        /* Issue the frame's id. */
        uint64_t raw, id;
        if (s->dup_left && s->have_prev) {
            s->dup_left--;
            s->faults_injected++;
            raw = s->prev_raw;
            id = s->prev_id;
        } else {
            raw = s->next_raw;
            id = s->next_id;
            s->next_raw = slfm_frame_id_raw_successor(bits, zero_invalid, raw);
            s->next_id++;
        }
        s->prev_raw = raw;
        s->prev_id = id;
        s->have_prev = true;
        s->exposures++;
        if (s->drop_left) {
            s->drop_left--;
            s->faults_injected++;
            s->busy = false;
            continue;
        }
        if (s->free_slots.len == 0) {
            s->underruns++;
            s->busy = false;
            continue;
        }
        sim_slot slot;
        FIFO_POP(&s->free_slots, slot);
        slfm_frame_status status = SLFM_FRAME_OK;
        if (s->bad_left) {
            s->bad_left--;
            s->faults_injected++;
            status = s->bad_status;
        }
        slfm_frame_request req = {
            .id = id,
            .raw_id = raw,
            .camera_timestamp_ns = (uint64_t)((int64_t)t0 + s->opt.camera_clock_offset_ns),
            .exposure_start_ns = t0,
            .trigger_ns = trig,
            .exposure_us = s->cfg.exposure_us,
            .x = s->cfg.x,
            .y = s->cfg.y,
            .width = s->cfg.width,
            .height = s->cfg.height,
            .format = s->cfg.format,
        };
        slfm_frame_source_fn source = s->opt.source ? s->opt.source : slfm_test_pattern_source_fill;
        void *source_ctx = s->opt.source ? s->opt.source_ctx : &s->pattern;
        pthread_mutex_unlock(&s->lock);
        int rc = source(source_ctx, &req, slot.data, slot.capacity);
        uint64_t mono = slfm_monotonic_ns(), real = slfm_realtime_ns();
        pthread_mutex_lock(&s->lock);
        if (rc < 0)
            status = SLFM_FRAME_FAILED;
        slfm_frame f = {
            .data = slot.data,
            .capacity = slot.capacity,
            .user = slot.user,
            .size = (size_t)req.width * req.height * slfm_pixel_format_bytes(req.format),
            .x = req.x,
            .y = req.y,
            .width = req.width,
            .height = req.height,
            .format = req.format,
            .status = status,
            .raw_id = raw,
            .camera_timestamp_ns = req.camera_timestamp_ns,
            .host_monotonic_ns = mono,
            .host_realtime_ns = real,
        };
        FIFO_PUSH(&s->ready, f);
        s->busy = false;
        pthread_cond_broadcast(&s->cond);
    }
    pthread_mutex_unlock(&s->lock);
    return NULL;
}

static int sim_configure(void *impl, const slfm_camera_config *cfg, slfm_camera_info *info)
{
    sim_camera *s = impl;
    slfm_camera_config c = *cfg;
    if (!c.width)
        c.width = s->opt.sensor_width - c.x;
    if (!c.height)
        c.height = s->opt.sensor_height - c.y;
    if (!s->opt.source && c.width < SLFM_TEST_PATTERN_MIN_WIDTH)
        return slfm_fail("camera %s: ROI width %u: the test pattern needs at least %u", s->device_id, c.width,
                         SLFM_TEST_PATTERN_MIN_WIDTH);
    if (c.trigger == SLFM_TRIGGER_FREE_RUN) {
        if (c.frame_rate_hz > s->opt.max_frame_rate_hz)
            return slfm_fail("camera %s: frame_rate_hz %g exceeds the maximum %g", s->device_id, c.frame_rate_hz,
                             s->opt.max_frame_rate_hz);
        double period_us = 1e6 / c.frame_rate_hz;
        if (c.exposure_us > period_us)
            return slfm_fail("camera %s: exposure %g us does not fit the frame period %g us at %g fps", s->device_id,
                             c.exposure_us, period_us, c.frame_rate_hz);
    }
    pthread_mutex_lock(&s->lock);
    s->cfg = c;
    s->configured = true;
    pthread_mutex_unlock(&s->lock);
    info->applied = c;
    info->payload_bytes = (size_t)c.width * c.height * slfm_pixel_format_bytes(c.format);
    return 0;
}

static int sim_start(void *impl)
{
    sim_camera *s = impl;
    pthread_mutex_lock(&s->lock);
    s->running = true;
    s->stopping = false;
    s->trigger_pending = false;
    int rc = pthread_create(&s->thread, NULL, sim_thread, s);
    s->thread_started = rc == 0;
    if (rc != 0)
        s->running = false;
    pthread_mutex_unlock(&s->lock);
    if (rc != 0) {
        errno = rc;
        return slfm_fail_errno("camera %s: start the simulator thread", s->device_id);
    }
    return 0;
}

/* Every free slot goes back to the caller as UNUSED; lock held. */
static void return_free_slots(sim_camera *s)
{
    while (s->free_slots.len) {
        sim_slot slot;
        FIFO_POP(&s->free_slots, slot);
        slfm_frame f = {.data = slot.data, .capacity = slot.capacity, .user = slot.user, .status = SLFM_FRAME_UNUSED};
        FIFO_PUSH(&s->ready, f);
    }
    pthread_cond_broadcast(&s->cond);
}

static int sim_stop(void *impl)
{
    sim_camera *s = impl;
    pthread_mutex_lock(&s->lock);
    if (!s->thread_started) {
        pthread_mutex_unlock(&s->lock);
        return 0;
    }
    s->stopping = true;
    pthread_cond_broadcast(&s->cond);
    pthread_mutex_unlock(&s->lock);
    pthread_join(s->thread, NULL);
    pthread_mutex_lock(&s->lock);
    s->thread_started = false;
    s->running = false;
    s->stopping = false;
    s->trigger_pending = false;
    return_free_slots(s);
    pthread_mutex_unlock(&s->lock);
    return 0;
}

static void sim_flush(void *impl)
{
    sim_camera *s = impl;
    pthread_mutex_lock(&s->lock);
    if (!s->running)
        return_free_slots(s);
    pthread_mutex_unlock(&s->lock);
}

static int sim_queue_slot(void *impl, void *data, size_t capacity, void *user)
{
    sim_camera *s = impl;
    sim_slot slot = {data, capacity, user};
    pthread_mutex_lock(&s->lock);
    /* Every slot the camera holds may end up in either queue: reserve room for all of them now,
     * so that the simulator thread never allocates. */
    size_t held = s->free_slots.len + s->ready.len + 2; /* + this one + one being filled */
    if (!FIFO_RESERVE(&s->free_slots, held) || !FIFO_RESERVE(&s->ready, held)) {
        pthread_mutex_unlock(&s->lock);
        return slfm_fail("camera %s: out of memory queueing a slot", s->device_id);
    }
    FIFO_PUSH(&s->free_slots, slot);
    pthread_mutex_unlock(&s->lock);
    return 0;
}

static int sim_wait_frame(void *impl, slfm_frame *out, int timeout_ms)
{
    sim_camera *s = impl;
    uint64_t deadline = slfm_monotonic_ns() + (uint64_t)timeout_ms * 1000000u;
    pthread_mutex_lock(&s->lock);
    while (s->ready.len == 0) {
        if (!s->running || slfm_monotonic_ns() >= deadline) {
            pthread_mutex_unlock(&s->lock);
            return 0;
        }
        struct timespec ts = slfm_ns_to_timespec(deadline);
        pthread_cond_timedwait(&s->cond, &s->lock, &ts);
    }
    FIFO_POP(&s->ready, *out);
    pthread_mutex_unlock(&s->lock);
    return 1;
}

/* Accepts a trigger if the camera is acquiring in `mode` and idle; otherwise counts it ignored. */
static void sim_trigger(sim_camera *s, slfm_trigger_mode mode, uint64_t t_ns)
{
    pthread_mutex_lock(&s->lock);
    if (!s->running || s->stopping || s->cfg.trigger != mode || s->busy || s->trigger_pending) {
        s->triggers_ignored++;
    } else {
        s->trigger_pending = true;
        s->trigger_ns = t_ns ? t_ns : slfm_monotonic_ns();
        pthread_cond_broadcast(&s->cond);
    }
    pthread_mutex_unlock(&s->lock);
}

static int sim_software_trigger(void *impl)
{
    sim_trigger(impl, SLFM_TRIGGER_SOFTWARE, 0);
    return 0;
}

static void sim_add_counters(void *impl, slfm_camera_counters *c)
{
    sim_camera *s = impl;
    pthread_mutex_lock(&s->lock);
    c->underruns += s->underruns;
    c->triggers_ignored += s->triggers_ignored;
    c->faults_injected += s->faults_injected;
    c->ticks_late += s->ticks_late;
    pthread_mutex_unlock(&s->lock);
}

static void sim_destroy(void *impl)
{
    sim_camera *s = impl;
    sim_stop(s);
    free(s->free_slots.v);
    free(s->ready.v);
    pthread_cond_destroy(&s->cond);
    pthread_mutex_destroy(&s->lock);
    free(s);
}

static const slfm_camera_ops sim_ops = {
    .name = "sim",
    .configure = sim_configure,
    .start = sim_start,
    .stop = sim_stop,
    .queue_slot = sim_queue_slot,
    .flush = sim_flush,
    .wait_frame = sim_wait_frame,
    .software_trigger = sim_software_trigger,
    .add_counters = sim_add_counters,
    .destroy = sim_destroy,
};

int slfm_camera_sim_open(const slfm_camera_sim_options *opt, slfm_camera **out)
{
    *out = NULL;
    slfm_camera_sim_options o;
    if (opt)
        o = *opt;
    else
        slfm_camera_sim_options_default(&o);
    if (!memchr(o.name, 0, sizeof o.name))
        return slfm_fail("sim camera: name is not terminated");
    if (o.sensor_width == 0 || o.sensor_height == 0 || o.sensor_width > 65536 || o.sensor_height > 65536)
        return slfm_fail("sim camera %s: sensor %ux%u is out of range (1..65536)", o.name, o.sensor_width,
                         o.sensor_height);
    if (o.raw_id_bits != 16 && o.raw_id_bits != 64)
        return slfm_fail("sim camera %s: raw_id_bits %u must be 16 or 64", o.name, o.raw_id_bits);
    if (o.raw_id_bits == 16 && (o.first_raw_id == 0 || o.first_raw_id > 65535))
        return slfm_fail("sim camera %s: first_raw_id %llu is not a valid 16-bit id (1..65535)", o.name,
                         (unsigned long long)o.first_raw_id);
    if (!(o.max_frame_rate_hz > 0))
        return slfm_fail("sim camera %s: max_frame_rate_hz %g must be > 0", o.name, o.max_frame_rate_hz);
    sim_camera *s = calloc(1, sizeof *s);
    if (!s)
        return slfm_fail("sim camera %s: out of memory", o.name);
    s->opt = o;
    snprintf(s->device_id, sizeof s->device_id, "sim:%s", o.name);
    pthread_mutex_init(&s->lock, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&s->cond, &ca);
    pthread_condattr_destroy(&ca);
    s->next_raw = o.first_raw_id;
    s->next_id = o.first_raw_id;
    s->hook = o.exposure_hook;
    s->hook_ctx = o.exposure_ctx;

    slfm_camera_info info;
    memset(&info, 0, sizeof info);
    snprintf(info.vendor, sizeof info.vendor, "slfm");
    snprintf(info.model, sizeof info.model, "simulated camera");
    snprintf(info.serial, sizeof info.serial, "%s", o.name);
    snprintf(info.device_id, sizeof info.device_id, "%s", s->device_id);
    snprintf(info.protocol, sizeof info.protocol, "sim");
    info.sensor_width = o.sensor_width;
    info.sensor_height = o.sensor_height;
    info.raw_id_bits = o.raw_id_bits;
    *out = slfm_camera_create(&sim_ops, s, &info, o.raw_id_bits < 64);
    return *out ? 0 : -1;
}

bool slfm_camera_is_sim(slfm_camera *cam)
{
    return cam && slfm_camera_ops_of(cam) == &sim_ops;
}

static sim_camera *sim_of(slfm_camera *cam, const char *what)
{
    if (!slfm_camera_is_sim(cam)) {
        slfm_fail("camera %s: %s: not a simulated camera", cam ? slfm_camera_name(cam) : "(null)", what);
        return NULL;
    }
    return slfm_camera_impl_of(cam);
}

int slfm_camera_sim_set_exposure_hook(slfm_camera *cam, slfm_exposure_hook_fn fn, void *ctx)
{
    sim_camera *s = sim_of(cam, "set exposure hook");
    if (!s)
        return -1;
    pthread_mutex_lock(&s->lock);
    s->hook = fn;
    s->hook_ctx = ctx;
    pthread_mutex_unlock(&s->lock);
    return 0;
}

int slfm_camera_sim_line_trigger(slfm_camera *cam, uint64_t monotonic_ns)
{
    sim_camera *s = sim_of(cam, "line trigger");
    if (!s)
        return -1;
    sim_trigger(s, SLFM_TRIGGER_LINE, monotonic_ns);
    return 0;
}

int slfm_camera_sim_inject(slfm_camera *cam, slfm_sim_fault fault, uint32_t count, slfm_frame_status status)
{
    sim_camera *s = sim_of(cam, "inject fault");
    if (!s)
        return -1;
    if (fault == SLFM_SIM_FAULT_BAD_STATUS &&
        (status == SLFM_FRAME_OK || status == SLFM_FRAME_UNUSED || (unsigned)status >= SLFM_FRAME_STATUS_COUNT))
        return slfm_fail("camera %s: inject bad status: '%s' is not a failure status", s->device_id,
                         slfm_frame_status_name(status));
    if (fault != SLFM_SIM_FAULT_STALL && count == 0)
        return slfm_fail("camera %s: inject fault: count must be > 0", s->device_id);
    pthread_mutex_lock(&s->lock);
    switch (fault) {
    case SLFM_SIM_FAULT_STALL:
        if (count == 0)
            s->stall_forever = true;
        else
            s->stall_left += count;
        break;
    case SLFM_SIM_FAULT_BAD_STATUS:
        s->bad_left += count;
        s->bad_status = status;
        break;
    case SLFM_SIM_FAULT_DROP:
        s->drop_left += count;
        break;
    case SLFM_SIM_FAULT_DUPLICATE_ID:
        s->dup_left += count;
        break;
    case SLFM_SIM_FAULT_LOST_DUPLICATE: /* the same exposures: the id is issued before the drop */
        s->dup_left += count;
        s->drop_left += count;
        break;
    default:
        pthread_mutex_unlock(&s->lock);
        return slfm_fail("camera %s: unknown fault %d", s->device_id, (int)fault);
    }
    pthread_mutex_unlock(&s->lock);
    return 0;
}

int slfm_camera_sim_resume(slfm_camera *cam)
{
    sim_camera *s = sim_of(cam, "resume");
    if (!s)
        return -1;
    pthread_mutex_lock(&s->lock);
    s->stall_forever = false;
    s->stall_left = s->bad_left = s->drop_left = s->dup_left = 0;
    pthread_mutex_unlock(&s->lock);
    return 0;
}

uint64_t slfm_camera_sim_exposures(slfm_camera *cam)
{
    sim_camera *s = sim_of(cam, "exposures");
    if (!s)
        return 0;
    pthread_mutex_lock(&s->lock);
    uint64_t n = s->exposures;
    pthread_mutex_unlock(&s->lock);
    return n;
}
