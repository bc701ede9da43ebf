/* The simulated camera through the generic camera interface: exact frame content and identity,
 * exact camera timing, 16-bit id wrap, software and line triggers with the exposure-active hook,
 * every fault kind, underruns, and the slot ownership contract. */
#include "drivers/camera_sim.h"
#include "drivers/test_pattern.h"
#include "tests/camera_test_util.h"

#include <pthread.h>
#include <stdio.h>
#include <string.h>

#define W 64
#define H 12

static slfm_camera *open_sim(unsigned bits, uint64_t first_raw)
{
    slfm_camera_sim_options o;
    slfm_camera_sim_options_default(&o);
    snprintf(o.name, sizeof o.name, "test");
    o.sensor_width = 256;
    o.sensor_height = 128;
    o.raw_id_bits = bits;
    o.first_raw_id = first_raw;
    slfm_camera *cam = NULL;
    if (slfm_camera_sim_open(&o, &cam) < 0)
        fprintf(stderr, "open: %s\n", slfm_error());
    return cam;
}

static void config(slfm_camera_config *c, slfm_trigger_mode trig, double fps, double exposure_us, slfm_pixel_format f)
{
    slfm_camera_config_default(c);
    c->x = 16;
    c->y = 8;
    c->width = W;
    c->height = H;
    c->format = f;
    c->trigger = trig;
    c->frame_rate_hz = fps;
    c->exposure_us = exposure_us;
}

/* Verifies a delivered frame against its content and the expectations; returns the header. */
static slfm_test_pattern_header check_frame(const slfm_frame *f, slfm_pixel_format fmt)
{
    slfm_test_pattern_header h = {0};
    CHECK_INT(f->width, W);
    CHECK_INT(f->height, H);
    CHECK_INT(f->x, 16);
    CHECK_INT(f->y, 8);
    CHECK_INT(f->format, fmt);
    CHECK_INT(f->size, (size_t)W * H * slfm_pixel_format_bytes(fmt));
    if (slfm_test_pattern_check(f->data, f->size, f->width, f->height, f->format, &h) < 0) {
        CHECK_MSG(0, "frame %llu: %s", (unsigned long long)f->id, slfm_error());
        return h;
    }
    CHECK_INT(h.id, f->id);
    CHECK_INT(h.raw_id, f->raw_id);
    CHECK_INT(h.camera_timestamp_ns, f->camera_timestamp_ns);
    CHECK_INT(h.scan_index, f->id % 9);
    return h;
}

/* Free-run in each pixel format: every frame intact, ids consecutive, camera time on the exact
 * period grid, host time after the camera's exposure start. */
static void test_free_run(slfm_pixel_format fmt)
{
    slfm_camera *cam = open_sim(16, 1);
    slfm_camera_config c;
    config(&c, SLFM_TRIGGER_FREE_RUN, 200, 1000, fmt);
    CHECK(slfm_camera_configure(cam, &c) == 0);
    slfm_camera_info info;
    slfm_camera_info_get(cam, &info);
    CHECK_INT(info.payload_bytes, (size_t)W * H * slfm_pixel_format_bytes(fmt));
    CHECK_INT(info.raw_id_bits, 16);
    slot_pool pool;
    pool_init(&pool, 8, info.payload_bytes);
    pool_queue_all(&pool, cam);
    CHECK(slfm_camera_start(cam) == 0);
    const uint64_t period = 5000000; /* 200 fps */
    uint64_t prev_id = 0, prev_ts = 0;
    int frames = 0;
    while (frames < 30) {
        slfm_frame f;
        int rc = slfm_camera_next_frame(cam, &f, 1000);
        CHECK_INT(rc, 1);
        if (rc != 1)
            break;
        int i = pool_returned(&pool, &f);
        CHECK_INT(f.status, SLFM_FRAME_OK);
        check_frame(&f, fmt);
        if (frames == 0) {
            CHECK_INT(f.id, 1);
        } else {
            CHECK_INT(f.id, prev_id + 1 + f.ids_skipped);
            uint64_t dt = f.camera_timestamp_ns - prev_ts;
            CHECK_MSG(dt >= period && dt % period == 0, "camera time step %llu ns is not a whole number of periods",
                      (unsigned long long)dt);
        }
        CHECK(f.host_monotonic_ns + 1000000000000ull > f.camera_timestamp_ns); /* offset 1000 s, after exposure */
        CHECK(f.host_realtime_ns > 1000000000ull * 1600000000ull);
        prev_id = f.id;
        prev_ts = f.camera_timestamp_ns;
        frames++;
        if (i >= 0)
            CHECK(pool_queue(&pool, cam, i) == 0);
    }
    CHECK(slfm_camera_stop(cam) == 0);
    pool_drain(&pool, cam);
    CHECK_INT(pool_held(&pool), 0);
    slfm_camera_counters k;
    slfm_camera_counters_get(cam, &k);
    CHECK(k.frames >= 30);
    CHECK_INT(k.by_status[SLFM_FRAME_OK], k.frames);
    /* Every slot came back once: as a frame, or unused at stop (how many of each depends on
     * whether a frame completed before the stop). */
    CHECK_INT(k.frames + k.by_status[SLFM_FRAME_UNUSED], k.slots_queued);
    CHECK_INT(k.slots_queued, 8 + 30);
    CHECK_INT(k.ids_missing, k.underruns); /* any gap is an underrun */
    pool_free(&pool);
    slfm_camera_close(cam);
}

/* Raw 16-bit ids wrap 65535 -> 1 and the unwrapped id (and the content's id) keeps counting. */
static void test_id_wrap(void)
{
    slfm_camera *cam = open_sim(16, 65530);
    slfm_camera_config c;
    config(&c, SLFM_TRIGGER_SOFTWARE, 0, 100, SLFM_PIXEL_MONO8);
    CHECK(slfm_camera_configure(cam, &c) == 0);
    slot_pool pool;
    pool_init(&pool, 4, W * H);
    pool_queue_all(&pool, cam);
    CHECK(slfm_camera_start(cam) == 0);
    for (int k = 0; k < 12; k++) {
        CHECK(slfm_camera_software_trigger(cam) == 0);
        slfm_frame f;
        CHECK_INT(slfm_camera_next_frame(cam, &f, 1000), 1);
        int i = pool_returned(&pool, &f);
        CHECK_INT(f.id, 65530 + k);
        uint64_t want_raw = 65530 + k <= 65535 ? 65530 + k : 65530 + k - 65535;
        CHECK_INT(f.raw_id, want_raw);
        CHECK_INT(f.ids_skipped, 0);
        check_frame(&f, SLFM_PIXEL_MONO8);
        if (i >= 0)
            pool_queue(&pool, cam, i);
    }
    CHECK(slfm_camera_stop(cam) == 0);
    pool_drain(&pool, cam);
    slfm_camera_counters k;
    slfm_camera_counters_get(cam, &k);
    CHECK_INT(k.software_triggers, 12);
    CHECK_INT(k.ids_missing, 0);
    CHECK_INT(k.id_discontinuities, 0);
    pool_free(&pool);
    slfm_camera_close(cam);
}

/* Exposure-active edges recorded from the hook. */
typedef struct {
    pthread_mutex_t lock;
    int n;
    bool active[64];
    uint64_t t[64];
} edge_log;

static void record_edge(void *ctx, bool active, uint64_t t)
{
    edge_log *e = ctx;
    pthread_mutex_lock(&e->lock);
    if (e->n < 64) {
        e->active[e->n] = active;
        e->t[e->n] = t;
        e->n++;
    }
    pthread_mutex_unlock(&e->lock);
}

/* Line trigger: one frame per accepted edge; the exposure hook sees rising at the exposure start
 * (= camera timestamp - clock offset) and falling exactly one exposure later; a trigger during an
 * exposure is ignored and counted. */
static void test_line_trigger(void)
{
    slfm_camera *cam = open_sim(64, 1000);
    edge_log log = {.lock = PTHREAD_MUTEX_INITIALIZER};
    CHECK(slfm_camera_sim_set_exposure_hook(cam, record_edge, &log) == 0);
    slfm_camera_config c;
    /* 100 ms exposures: the second edge below lands inside the first exposure unless this thread
     * is descheduled for that long. */
    config(&c, SLFM_TRIGGER_LINE, 0, 100000, SLFM_PIXEL_MONO12);
    CHECK(slfm_camera_configure(cam, &c) == 0);
    slot_pool pool;
    pool_init(&pool, 4, W * H * 2);
    pool_queue_all(&pool, cam);
    /* Not acquiring: an edge is ignored. */
    CHECK(slfm_camera_sim_line_trigger(cam, 0) == 0);
    CHECK(slfm_camera_start(cam) == 0);
    CHECK(slfm_camera_software_trigger(cam) < 0); /* wrong mode */
    for (int k = 0; k < 3; k++) {
        CHECK(slfm_camera_sim_line_trigger(cam, 0) == 0);
        if (k == 1) { /* a second edge while the first exposure is pending or running */
            CHECK(slfm_camera_sim_line_trigger(cam, 0) == 0);
        }
        slfm_frame f;
        CHECK_INT(slfm_camera_next_frame(cam, &f, 2000), 1);
        int i = pool_returned(&pool, &f);
        CHECK_INT(f.id, 1000 + k); /* 64-bit ids pass through */
        CHECK_INT(f.raw_id, 1000 + k);
        check_frame(&f, SLFM_PIXEL_MONO12);
        if (i >= 0)
            pool_queue(&pool, cam, i);
    }
    slfm_frame f;
    CHECK_INT(slfm_camera_next_frame(cam, &f, 100), 0); /* the ignored edge made no frame */
    CHECK(slfm_camera_stop(cam) == 0);
    pool_drain(&pool, cam);
    slfm_camera_counters k;
    slfm_camera_counters_get(cam, &k);
    CHECK_INT(k.frames, 3);
    CHECK_INT(k.triggers_ignored, 2);
    CHECK_INT(k.wait_timeouts, 1);
    CHECK_INT(log.n, 6);
    for (int e = 0; e + 1 < log.n; e += 2) {
        CHECK(log.active[e] && !log.active[e + 1]);
        CHECK_INT(log.t[e + 1] - log.t[e], 100000000); /* exactly the exposure */
    }
    pool_free(&pool);
    slfm_camera_close(cam);
}

/* Next frame; verifies its content (intact in every fault below) before the slot is requeued. */
static int next(slfm_camera *cam, slot_pool *pool, slfm_frame *f)
{
    int rc = slfm_camera_next_frame(cam, f, 1000);
    CHECK_INT(rc, 1);
    if (rc == 1) {
        check_frame(f, SLFM_PIXEL_MONO16);
        int i = pool_returned(pool, f);
        if (i >= 0)
            pool_queue(pool, cam, i);
    }
    return rc;
}

/* Each fault kind, triggered by software so that every frame is accounted for exactly. */
static void test_faults(void)
{
    slfm_camera *cam = open_sim(16, 65534);
    slfm_camera_config c;
    config(&c, SLFM_TRIGGER_SOFTWARE, 0, 100, SLFM_PIXEL_MONO16);
    CHECK(slfm_camera_configure(cam, &c) == 0);
    slot_pool pool;
    pool_init(&pool, 4, W * H * 2);
    pool_queue_all(&pool, cam);
    CHECK(slfm_camera_start(cam) == 0);
    slfm_frame f;
    slfm_camera_counters k0, k1;
    slfm_camera_counters_get(cam, &k0);

    CHECK(slfm_camera_software_trigger(cam) == 0);
    next(cam, &pool, &f);
    CHECK_INT(f.id, 65534);

    /* DROP 3: numbered, never delivered: the next frame shows the gap (across the id wrap). */
    CHECK(slfm_camera_sim_inject(cam, SLFM_SIM_FAULT_DROP, 3, SLFM_FRAME_OK) == 0);
    for (int t = 0; t < 4; t++) {
        CHECK(slfm_camera_software_trigger(cam) == 0);
        if (t < 3) {
            CHECK_INT(slfm_camera_next_frame(cam, &f, 150), 0);
        }
    }
    next(cam, &pool, &f);
    CHECK_INT(f.id, 65538);
    CHECK_INT(f.raw_id, 3);
    CHECK_INT(f.ids_skipped, 3);

    /* BAD_STATUS 2: delivered with the status; content still intact; ids normal. */
    CHECK(slfm_camera_sim_inject(cam, SLFM_SIM_FAULT_BAD_STATUS, 2, SLFM_FRAME_MISSING_PACKETS) == 0);
    for (int t = 0; t < 3; t++) {
        CHECK(slfm_camera_software_trigger(cam) == 0);
        next(cam, &pool, &f);
        CHECK_INT(f.status, t < 2 ? SLFM_FRAME_MISSING_PACKETS : SLFM_FRAME_OK);
        CHECK_INT(f.id, 65539 + t);
    }

    /* DUPLICATE_ID 1: the frame repeats the previous raw id. */
    CHECK(slfm_camera_sim_inject(cam, SLFM_SIM_FAULT_DUPLICATE_ID, 1, SLFM_FRAME_OK) == 0);
    CHECK(slfm_camera_software_trigger(cam) == 0);
    next(cam, &pool, &f);
    CHECK(f.id_duplicate);
    CHECK_INT(f.id, 65541);
    CHECK(slfm_camera_software_trigger(cam) == 0);
    next(cam, &pool, &f);
    CHECK(!f.id_duplicate);
    CHECK_INT(f.id, 65542);
    CHECK_INT(f.ids_skipped, 0);

    /* STALL until resumed: triggers produce nothing, nothing is numbered. */
    CHECK(slfm_camera_sim_inject(cam, SLFM_SIM_FAULT_STALL, 0, SLFM_FRAME_OK) == 0);
    for (int t = 0; t < 3; t++) {
        CHECK(slfm_camera_software_trigger(cam) == 0);
        CHECK_INT(slfm_camera_next_frame(cam, &f, 100), 0);
    }
    CHECK(slfm_camera_sim_resume(cam) == 0);
    CHECK(slfm_camera_software_trigger(cam) == 0);
    next(cam, &pool, &f);
    CHECK_INT(f.id, 65543);
    CHECK_INT(f.ids_skipped, 0);

    slfm_camera_counters_get(cam, &k1);
    counters_monotonic(&k0, &k1);
    CHECK_INT(k1.ids_missing, 3);
    CHECK_INT(k1.ids_duplicated, 1);
    CHECK_INT(k1.by_status[SLFM_FRAME_MISSING_PACKETS], 2);
    CHECK_INT(k1.faults_injected, 3 + 2 + 1 + 3);
    CHECK_INT(k1.wait_timeouts, 3 + 3);
    CHECK_INT(slfm_camera_sim_exposures(cam), 1 + 4 + 3 + 2 + 1);

    /* Underrun: with every slot in the caller's hands, a frame finds no buffer: a gap of one id. */
    slfm_frame held[4];
    int nheld = 0;
    CHECK(slfm_camera_stop(cam) == 0);
    pool_drain(&pool, cam);
    CHECK(slfm_camera_start(cam) == 0);
    CHECK(pool_queue(&pool, cam, 0) == 0);
    CHECK(slfm_camera_software_trigger(cam) == 0);
    CHECK_INT(slfm_camera_next_frame(cam, &held[nheld++], 1000), 1);
    pool_returned(&pool, &held[0]);
    CHECK(slfm_camera_software_trigger(cam) == 0); /* no slot: underrun */
    CHECK_INT(slfm_camera_next_frame(cam, &f, 200), 0);
    CHECK(pool_queue(&pool, cam, 0) == 0);
    CHECK(slfm_camera_software_trigger(cam) == 0);
    next(cam, &pool, &f);
    CHECK_INT(f.ids_skipped, 1);
    CHECK_INT(f.id, held[0].id + 2);
    slfm_camera_counters_get(cam, &k0);
    counters_monotonic(&k1, &k0);
    CHECK_INT(k0.underruns, 1);
    CHECK_INT(k0.ids_missing, 4);

    CHECK(slfm_camera_stop(cam) == 0);
    pool_drain(&pool, cam);
    CHECK_INT(pool_held(&pool), 0);
    pool_free(&pool);
    slfm_camera_close(cam);
}

/* Ownership: stop hands back every held slot exactly once; ids continue across acquisitions. */
static void test_stop_and_restart(void)
{
    slfm_camera *cam = open_sim(16, 1);
    slfm_camera_config c;
    config(&c, SLFM_TRIGGER_FREE_RUN, 500, 100, SLFM_PIXEL_MONO8);
    CHECK(slfm_camera_configure(cam, &c) == 0);
    slot_pool pool;
    pool_init(&pool, 16, W * H);
    uint64_t last = 0;
    for (int run = 0; run < 3; run++) {
        pool_queue_all(&pool, cam);
        CHECK(slfm_camera_start(cam) == 0);
        CHECK(slfm_camera_start(cam) < 0); /* already acquiring */
        CHECK(slfm_camera_configure(cam, &c) < 0); /* not while acquiring */
        slfm_frame f;
        for (int k = 0; k < 5; k++) {
            CHECK_INT(slfm_camera_next_frame(cam, &f, 1000), 1);
            pool_returned(&pool, &f);
            CHECK(f.id > last || (run == 0 && k == 0));
            last = f.id;
        }
        CHECK(slfm_camera_stop(cam) == 0);
        int back = pool_drain(&pool, cam);
        CHECK_INT(back, 11);
        CHECK_INT(pool_held(&pool), 0);
    }
    for (int i = 0; i < pool.n; i++)
        CHECK_INT(pool.returned[i], 3);
    /* A slot queued while stopped stays for the next start; flush() hands it back. */
    CHECK(pool_queue(&pool, cam, 0) == 0);
    CHECK_INT(pool_drain(&pool, cam), 0);
    CHECK(slfm_camera_flush(cam) == 0);
    CHECK_INT(pool_drain(&pool, cam), 1);
    CHECK_INT(pool_held(&pool), 0);
    slfm_camera_counters k;
    slfm_camera_counters_get(cam, &k);
    CHECK_INT(k.starts, 3);
    CHECK_INT(k.stops, 3);
    CHECK_INT(k.frames + k.by_status[SLFM_FRAME_UNUSED], 49);
    CHECK_INT(k.id_discontinuities, 0);
    pool_free(&pool);
    slfm_camera_close(cam);
}

static void test_errors(void)
{
    slfm_camera *cam = open_sim(16, 1);
    slfm_camera_config c;
    config(&c, SLFM_TRIGGER_FREE_RUN, 100, 20000, SLFM_PIXEL_MONO8);
    CHECK(slfm_camera_configure(cam, &c) < 0);
    CHECK(strstr(slfm_error(), "does not fit the frame period") != NULL);
    CHECK(strstr(slfm_error(), "sim:test") != NULL);
    config(&c, SLFM_TRIGGER_FREE_RUN, 100, 1000, SLFM_PIXEL_MONO8);
    c.width = 300;
    CHECK(slfm_camera_configure(cam, &c) < 0);
    CHECK(strstr(slfm_error(), "exceeds the 256x128 sensor") != NULL);
    c.width = 40;
    CHECK(slfm_camera_configure(cam, &c) < 0); /* narrower than the test pattern */
    config(&c, SLFM_TRIGGER_FREE_RUN, 100, -1, SLFM_PIXEL_MONO8);
    CHECK(slfm_camera_configure(cam, &c) < 0);
    CHECK(strstr(slfm_error(), "exposure_us") != NULL);
    uint8_t small[16];
    CHECK(slfm_camera_queue_slot(cam, small, sizeof small, NULL) < 0); /* not configured */
    config(&c, SLFM_TRIGGER_FREE_RUN, 100, 1000, SLFM_PIXEL_MONO8);
    CHECK(slfm_camera_configure(cam, &c) == 0);
    CHECK(slfm_camera_queue_slot(cam, small, sizeof small, NULL) < 0);
    CHECK(strstr(slfm_error(), "smaller than the payload") != NULL);
    CHECK(slfm_camera_start(cam) == 0);
    CHECK(slfm_camera_software_trigger(cam) < 0);
    CHECK(slfm_camera_sim_inject(cam, SLFM_SIM_FAULT_BAD_STATUS, 1, SLFM_FRAME_OK) < 0);
    CHECK(slfm_camera_sim_inject(cam, SLFM_SIM_FAULT_DROP, 0, SLFM_FRAME_OK) < 0);
    slfm_camera_close(cam); /* closes while acquiring */

    slfm_camera_sim_options o;
    slfm_camera_sim_options_default(&o);
    o.raw_id_bits = 12;
    CHECK(slfm_camera_sim_open(&o, &cam) < 0);
    CHECK(slfm_camera_open("sim:x", &cam) == 0);
    CHECK(slfm_camera_is_sim(cam));
    slfm_camera_close(cam);
    slfm_pixel_format pf;
    CHECK(slfm_pixel_format_parse("Mono12", &pf) == 0 && pf == SLFM_PIXEL_MONO12);
    CHECK(slfm_pixel_format_parse("Mono10", &pf) < 0);
}

int main(void)
{
    test_free_run(SLFM_PIXEL_MONO8);
    test_free_run(SLFM_PIXEL_MONO12);
    test_free_run(SLFM_PIXEL_MONO16);
    test_id_wrap();
    test_line_trigger();
    test_faults();
    test_stop_and_restart();
    test_errors();
    return check_exit();
}
