/* The Aravis backend against Aravis's in-process Fake camera (no network): identity, ROI and pixel
 * formats, every pixel of every frame (the fake camera fills our slots with the slfm test pattern),
 * ids, free-run / software / line trigger configuration, underruns, the slot contract, and errors.
 * Cross-checks that Aravis's own id-based open of "Fake_1" reaches the same camera. */
#include "drivers/camera_aravis.h"
#include "tests/aravis_test_util.h"
#include "tests/camera_test_util.h"

#include <pthread.h>
#include <stdio.h>
#include <string.h>

static ArvFakeCamera *fake_of(slfm_camera *cam)
{
    ArvCamera *ac = slfm_camera_aravis_handle(cam);
    ArvDevice *dev = arv_camera_get_device(ac);
    return ARV_IS_FAKE_DEVICE(dev) ? arv_fake_device_get_fake_camera(ARV_FAKE_DEVICE(dev)) : NULL;
}

static void configure(slfm_camera *cam, slfm_camera_config *c, uint32_t w, uint32_t h, slfm_pixel_format fmt,
                      slfm_trigger_mode trig, double fps)
{
    slfm_camera_config_default(c);
    c->x = 8;
    c->y = 4;
    c->width = w;
    c->height = h;
    c->format = fmt;
    c->exposure_us = 500;
    c->frame_rate_hz = fps;
    c->trigger = trig;
    int rc = slfm_camera_configure(cam, c);
    CHECK_MSG(rc == 0, "configure: %s", slfm_error());
}

/* Collects n frames, re-queueing slots, verifying content and id continuity. Returns frames seen. */
static int collect(slfm_camera *cam, slot_pool *pool, int n, slfm_pixel_format fmt, uint32_t w, uint32_t h,
                   bool trigger)
{
    uint64_t prev = 0;
    int got = 0;
    for (int k = 0; k < n; k++) {
        if (trigger)
            CHECK(slfm_camera_software_trigger(cam) == 0);
        slfm_frame f;
        int rc = slfm_camera_next_frame(cam, &f, 2000);
        CHECK_MSG(rc == 1, "frame %d: rc %d %s", k, rc, slfm_error());
        if (rc != 1)
            break;
        got++;
        CHECK_INT(f.status, SLFM_FRAME_OK);
        CHECK_INT(f.width, w);
        CHECK_INT(f.height, h);
        CHECK_INT(f.format, fmt);
        slfm_test_pattern_header hd;
        if (slfm_test_pattern_check(f.data, f.size, f.width, f.height, f.format, &hd) < 0)
            CHECK_MSG(0, "frame %llu: %s", (unsigned long long)f.id, slfm_error());
        else {
            CHECK_INT(hd.raw_id, f.raw_id);
            CHECK_INT(hd.camera_timestamp_ns, f.camera_timestamp_ns);
        }
        if (k > 0)
            CHECK_INT(f.id, prev + 1 + f.ids_skipped);
        prev = f.id;
        CHECK(f.camera_timestamp_ns > 0);
        CHECK(f.host_monotonic_ns > 0 && f.host_realtime_ns > 0);
        int i = pool_returned(pool, &f);
        if (i >= 0)
            CHECK(pool_queue(pool, cam, i) == 0);
    }
    return got;
}

/* A consumer thread: frames are verified and their slots requeued until the camera is stopped and
 * has handed everything back. */
typedef struct {
    slfm_camera *cam;
    slot_pool pool;
    int frames, unused;
} consumer_ctx;

static void *consumer(void *arg)
{
    consumer_ctx *cc = arg;
    for (;;) {
        slfm_frame f;
        int rc = slfm_camera_next_frame(cc->cam, &f, 5000);
        if (rc < 0) {
            CHECK_MSG(0, "consumer: %s", slfm_error());
            break;
        }
        if (rc == 0) {
            if (slfm_camera_running(cc->cam))
                continue;
            /* Stopped: this 0 may predate the end of stop(); drain with calls made after it. */
            while ((rc = slfm_camera_next_frame(cc->cam, &f, 100)) == 1) {
                pool_returned(&cc->pool, &f);
                cc->unused += f.status == SLFM_FRAME_UNUSED;
            }
            break;
        }
        int i = pool_returned(&cc->pool, &f);
        if (f.status == SLFM_FRAME_UNUSED) {
            cc->unused++;
            continue;
        }
        cc->frames++;
        CHECK(slfm_test_pattern_check(f.data, f.size, f.width, f.height, f.format, NULL) == 0);
        if (i >= 0 && slfm_camera_running(cc->cam))
            pool_queue(&cc->pool, cc->cam, i); /* may race with stop: then the slot stays pending */
    }
    return NULL;
}

int main(void)
{
    slfm_camera *cam = NULL;
    if (slfm_camera_open("fake:1", &cam) < 0) {
        fprintf(stderr, "open fake:1: %s\n", slfm_error());
        return 1;
    }
    CHECK(slfm_camera_is_aravis(cam));
    slfm_camera_info info;
    slfm_camera_info_get(cam, &info);
    CHECK(strcmp(info.backend, "aravis") == 0);
    CHECK(strcmp(info.protocol, "Fake") == 0);
    CHECK(strcmp(info.model, "Fake") == 0);
    CHECK(strcmp(info.serial, "1") == 0);
    CHECK(strcmp(info.device_id, "fake:1") == 0);
    CHECK_INT(info.raw_id_bits, 16);
    CHECK(info.sensor_width >= 256 && info.sensor_height >= 128);

    /* Aravis's own id-based open (only the Fake interface enabled: no discovery on any network)
     * reaches a camera with the same identity. */
    arv_enable_interface("Fake");
    arv_disable_interface("GigEVision");
    arv_disable_interface("USB3Vision");
    GError *err = NULL;
    ArvCamera *byid = arv_camera_new("Fake_1", &err);
    CHECK_MSG(byid != NULL, "arv_camera_new(Fake_1): %s", err ? err->message : "?");
    if (byid) {
        CHECK(strcmp(arv_camera_get_model_name(byid, NULL), info.model) == 0);
        CHECK(strcmp(arv_camera_get_device_serial_number(byid, NULL), info.serial) == 0);
        g_object_unref(byid);
    }
    g_clear_error(&err);

    ArvFakeCamera *fake = fake_of(cam);
    CHECK(fake != NULL);
    fake_fill fill;

    /* Free-run in Mono8 and Mono16 with an ROI. */
    slfm_pixel_format fmts[] = {SLFM_PIXEL_MONO8, SLFM_PIXEL_MONO16};
    for (int fi = 0; fi < 2; fi++) {
        slfm_camera_config c;
        configure(cam, &c, 64, 24, fmts[fi], SLFM_TRIGGER_FREE_RUN, 200);
        fake_fill_init(&fill, 64, 24, fmts[fi]);
        arv_fake_camera_set_fill_pattern(fake, fake_fill_pattern, &fill);
        slfm_camera_info_get(cam, &info);
        CHECK_INT(info.applied.width, 64);
        CHECK_INT(info.applied.height, 24);
        CHECK_INT(info.applied.x, 8);
        CHECK(info.applied.frame_rate_hz > 199 && info.applied.frame_rate_hz < 201);
        CHECK_INT(info.payload_bytes, 64 * 24 * slfm_pixel_format_bytes(fmts[fi]));
        slot_pool pool;
        pool_init(&pool, 6, info.payload_bytes);
        pool_queue_all(&pool, cam);
        CHECK(slfm_camera_start(cam) == 0);
        CHECK_INT(collect(cam, &pool, 20, fmts[fi], 64, 24, false), 20);
        CHECK(slfm_camera_stop(cam) == 0);
        pool_drain(&pool, cam);
        CHECK_INT(pool_held(&pool), 0);
        CHECK_INT(fill.fill_errors, 0);
        pool_free(&pool);
    }

    /* Software trigger. Aravis's Fake camera does not gate frames on triggers (in trigger mode it
     * runs at its "trigger frequency"), so check what is checkable: the mode reaches the camera,
     * every trigger command reaches it exactly once, frames keep arriving intact. */
    {
        slfm_camera_config c;
        configure(cam, &c, 48, 8, SLFM_PIXEL_MONO8, SLFM_TRIGGER_SOFTWARE, 0);
        ArvCamera *ac = slfm_camera_aravis_handle(cam);
        CHECK(strcmp(arv_camera_get_string(ac, "TriggerMode", NULL), "On") == 0);
        CHECK(strcmp(arv_camera_get_string(ac, "TriggerSource", NULL), "Software") == 0);
        CHECK(arv_fake_camera_is_in_software_trigger_mode(fake));
        arv_fake_camera_set_trigger_frequency(fake, 100);
        fake_fill_init(&fill, 48, 8, SLFM_PIXEL_MONO8);
        slot_pool pool;
        pool_init(&pool, 4, 48 * 8);
        pool_queue_all(&pool, cam);
        CHECK(slfm_camera_start(cam) == 0);
        for (int t = 0; t < 3; t++) {
            CHECK(!arv_fake_camera_check_and_acknowledge_software_trigger(fake));
            CHECK(slfm_camera_software_trigger(cam) == 0);
            CHECK(arv_fake_camera_check_and_acknowledge_software_trigger(fake));
        }
        CHECK_INT(collect(cam, &pool, 5, SLFM_PIXEL_MONO8, 48, 8, false), 5);
        CHECK(slfm_camera_stop(cam) == 0);
        CHECK(slfm_camera_software_trigger(cam) < 0); /* not acquiring */
        pool_drain(&pool, cam);
        slfm_camera_counters k;
        slfm_camera_counters_get(cam, &k);
        CHECK_INT(k.software_triggers, 3);
        pool_free(&pool);
    }

    /* Line trigger: the camera's line is accepted, an unknown one names the available sources. */
    {
        slfm_camera_config c;
        configure(cam, &c, 48, 8, SLFM_PIXEL_MONO8, SLFM_TRIGGER_LINE, 0);
        slfm_camera_info_get(cam, &info);
        CHECK_INT(info.applied.trigger, SLFM_TRIGGER_LINE);
        snprintf(c.trigger_line, sizeof c.trigger_line, "Line7");
        CHECK(slfm_camera_configure(cam, &c) < 0);
        CHECK(strstr(slfm_error(), "Line7") && strstr(slfm_error(), "Line0"));
    }

    /* Underruns: with every slot held by the caller, frames find no buffer and are counted. */
    {
        slfm_camera_config c;
        configure(cam, &c, 48, 8, SLFM_PIXEL_MONO8, SLFM_TRIGGER_FREE_RUN, 500);
        fake_fill_init(&fill, 48, 8, SLFM_PIXEL_MONO8);
        slot_pool pool;
        pool_init(&pool, 2, 48 * 8);
        pool_queue_all(&pool, cam);
        slfm_camera_counters k0, k1;
        slfm_camera_counters_get(cam, &k0);
        CHECK(slfm_camera_start(cam) == 0);
        slfm_frame held[2];
        for (int i = 0; i < 2; i++) {
            CHECK_INT(slfm_camera_next_frame(cam, &held[i], 2000), 1);
            pool_returned(&pool, &held[i]);
        }
        g_usleep(100000);
        slfm_camera_counters_get(cam, &k1);
        CHECK_MSG(k1.underruns > k0.underruns + 5, "underruns %llu -> %llu", (unsigned long long)k0.underruns,
                  (unsigned long long)k1.underruns);
        pool_queue_all(&pool, cam);
        slfm_frame f;
        CHECK_INT(slfm_camera_next_frame(cam, &f, 2000), 1);
        pool_returned(&pool, &f);
        /* Aravis's Fake camera numbers only the frames it fills (a real GigE camera numbers every
         * frame: see the GigE test), so no gap here. */
        CHECK_INT(f.ids_skipped, 0);
        CHECK(slfm_camera_stop(cam) == 0);
        pool_drain(&pool, cam);
        CHECK_INT(pool_held(&pool), 0);
        slfm_camera_counters_get(cam, &k0);
        counters_monotonic(&k1, &k0);
        pool_free(&pool);
    }

    /* stop() from the control thread while a consumer thread waits in next_frame and requeues slots:
     * the wait ends, every slot comes back exactly once. */
    {
        slfm_camera_config c;
        configure(cam, &c, 48, 8, SLFM_PIXEL_MONO8, SLFM_TRIGGER_FREE_RUN, 200);
        fake_fill_init(&fill, 48, 8, SLFM_PIXEL_MONO8);
        consumer_ctx cc = {.cam = cam};
        pool_init(&cc.pool, 4, 48 * 8);
        pool_queue_all(&cc.pool, cam);
        CHECK(slfm_camera_start(cam) == 0);
        pthread_t th;
        pthread_create(&th, NULL, consumer, &cc);
        g_usleep(150000);
        CHECK(slfm_camera_stop(cam) == 0);
        pthread_join(th, NULL);
        CHECK(cc.frames > 5);
        /* A slot the consumer requeued just after the stop is kept for the next start; flush
         * hands it back too. */
        CHECK(slfm_camera_flush(cam) == 0);
        pool_drain(&cc.pool, cam);
        CHECK_INT(pool_held(&cc.pool), 0);
        pool_free(&cc.pool);
    }

    /* Errors name the camera and the problem. */
    {
        slfm_camera_config c;
        slfm_camera_config_default(&c);
        c.width = 64;
        c.height = 16;
        c.format = SLFM_PIXEL_MONO12;
        CHECK(slfm_camera_configure(cam, &c) < 0);
        CHECK(strstr(slfm_error(), "Mono12 is not supported") && strstr(slfm_error(), "Mono8"));
        CHECK(strstr(slfm_error(), "fake:1") != NULL);
        c.format = SLFM_PIXEL_MONO8;
        c.exposure_us = 1e12;
        CHECK(slfm_camera_configure(cam, &c) < 0);
        CHECK(strstr(slfm_error(), "exposure_us") != NULL);
    }
    slfm_camera_counters k;
    slfm_camera_counters_get(cam, &k);
    CHECK(k.frames >= 47);
    CHECK_INT(k.by_status[SLFM_FRAME_OK], k.frames);
    arv_fake_camera_set_fill_pattern(fake, NULL, NULL);
    slfm_camera_close(cam);

    slfm_camera *bad = NULL;
    CHECK(slfm_camera_open("fake:", &bad) < 0 && bad == NULL);
    CHECK(slfm_camera_open("nonsense", &bad) < 0);
    CHECK(strstr(slfm_error(), "nonsense") != NULL);
    CHECK(slfm_camera_open("gige:300.1.2.3", &bad) < 0);
    CHECK(slfm_camera_open("usb3:a:b", &bad) < 0);
    slfm_camera_aravis_shutdown();
    return check_exit();
}
