/* The Aravis backend against Aravis's GigE Vision camera simulator (ArvGvFakeCamera) on the loopback
 * interface, opened by address (no discovery broadcast), with the packet socket disabled: GVCP
 * control, GVSP streaming over UDP into our slots, every pixel checked, 16-bit block ids across a
 * wrap, underruns (gaps in the ids: the camera numbers frames we had no buffer for), and packet
 * loss injected in the simulator (missing packets, resend requests, failed frames counted).
 * Skips (77) when the simulator cannot bind 127.0.0.1:3956. */
#include "drivers/camera_aravis.h"
#include "tests/aravis_test_util.h"
#include "tests/camera_test_util.h"

#include <stdio.h>
#include <string.h>

#define W 64
#define H 32

/* Collects frames for `ms` milliseconds, verifying every OK frame and requeueing slots. */
typedef struct {
    int frames, ok, bad, content_errors, unknown_ids;
    uint64_t first_id, last_id, wraps;
} run_stats;

static run_stats run_for(slfm_camera *cam, slot_pool *pool, int ms, int max_frames)
{
    run_stats r = {0};
    uint64_t prev_raw = 0;
    gint64 end = g_get_monotonic_time() + (gint64)ms * 1000;
    while (g_get_monotonic_time() < end && r.frames < max_frames) {
        slfm_frame f;
        int rc = slfm_camera_next_frame(cam, &f, 200);
        if (rc < 0) {
            CHECK_MSG(0, "next frame: %s", slfm_error());
            break;
        }
        if (rc == 0)
            continue;
        if (getenv("SLFM_TEST_VERBOSE"))
            fprintf(stderr, "frame raw %llu id %llu status %s skipped %llu\n", (unsigned long long)f.raw_id,
                    (unsigned long long)f.id, slfm_frame_status_name(f.status), (unsigned long long)f.ids_skipped);
        r.frames++;
        if (f.id == SLFM_FRAME_ID_UNKNOWN) {
            /* A frame whose leader was lost carries no id (raw 0, never issued by GigE Vision); the
             * next frame's gap covers it. Only ever on a failed frame. */
            CHECK(f.raw_id == 0 && f.status != SLFM_FRAME_OK);
            r.unknown_ids++;
        } else {
            if (r.last_id == 0)
                r.first_id = f.id;
            else
                CHECK_MSG(f.id > r.last_id, "id %llu after %llu", (unsigned long long)f.id,
                          (unsigned long long)r.last_id);
            if (prev_raw && f.raw_id < prev_raw)
                r.wraps++;
            prev_raw = f.raw_id;
            r.last_id = f.id;
            CHECK(f.raw_id >= 1 && f.raw_id <= 65535);
        }
        if (f.status == SLFM_FRAME_OK) {
            r.ok++;
            slfm_test_pattern_header h;
            if (slfm_test_pattern_check(f.data, f.size, f.width, f.height, f.format, &h) < 0) {
                if (r.content_errors++ < 3)
                    CHECK_MSG(0, "frame %llu: %s", (unsigned long long)f.id, slfm_error());
            } else {
                CHECK_INT(h.raw_id, f.raw_id);
            }
        } else {
            r.bad++;
        }
        int i = pool_returned(pool, &f);
        if (i >= 0)
            CHECK(pool_queue(pool, cam, i) == 0);
    }
    return r;
}

int main(void)
{
    ArvGvFakeCamera *sim = arv_gv_fake_camera_new_full("lo", "GV01", NULL);
    if (!arv_gv_fake_camera_is_running(sim)) {
        g_object_unref(sim);
        SKIP_TEST("the GigE Vision simulator cannot listen on lo (127.0.0.1:3956 in use or no loopback)");
    }
    ArvFakeCamera *fake = arv_gv_fake_camera_get_fake_camera(sim);
    fake_fill fill;
    fake_fill_init(&fill, W, H, SLFM_PIXEL_MONO16);
    arv_fake_camera_set_fill_pattern(fake, fake_fill_pattern, &fill);

    slfm_camera_aravis_options opt = {.gige_packet_size = 1400, .gige_packet_timeout_us = 2000,
                                      .gige_frame_retention_us = 30000};
    slfm_camera *cam = NULL;
    if (slfm_camera_aravis_open("gige:127.0.0.1", &opt, &cam) < 0) {
        fprintf(stderr, "open: %s\n", slfm_error());
        g_object_unref(sim);
        return 1;
    }
    slfm_camera_info info;
    slfm_camera_info_get(cam, &info);
    CHECK(strcmp(info.protocol, "GigEVision") == 0);
    CHECK(strcmp(info.serial, "GV01") == 0);
    CHECK(strcmp(info.device_id, "gige:127.0.0.1") == 0);
    CHECK(strstr(slfm_camera_name(cam), "GV01 (gige:127.0.0.1)") != NULL);
    CHECK_INT(info.raw_id_bits, 16);
    ArvCamera *ac = slfm_camera_aravis_handle(cam);
    ArvDevice *dev = arv_camera_get_device(ac);
    CHECK(ARV_IS_GV_DEVICE(dev));
    CHECK(arv_gv_device_get_stream_options(ARV_GV_DEVICE(dev)) & ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);

    slfm_camera_config c;
    slfm_camera_config_default(&c);
    c.width = W;
    c.height = H;
    c.format = SLFM_PIXEL_MONO16;
    c.exposure_us = 200;
    c.frame_rate_hz = 250;
    CHECK_MSG(slfm_camera_configure(cam, &c) == 0, "configure: %s", slfm_error());
    slfm_camera_info_get(cam, &info);
    CHECK_INT(info.payload_bytes, W * H * 2);
    slot_pool pool;
    pool_init(&pool, 16, info.payload_bytes);
    pool_queue_all(&pool, cam);

    /* Clean streaming through a 16-bit id wrap (the simulator's ids start near 65400). Loopback UDP
     * loses nothing unless the receiver is starved for a long time (valgrind, an overloaded host):
     * tolerate 1% failed frames there, never a wrong pixel. */
    CHECK(slfm_camera_start(cam) == 0);
    run_stats r = run_for(cam, &pool, 5000, 250);
    CHECK_MSG(r.frames == 250, "only %d frames in 5 s", r.frames);
    CHECK_MSG(r.bad <= 2, "%d failed frames on a clean link", r.bad);
    CHECK_INT(r.content_errors, 0);
    CHECK_MSG(r.wraps == 1, "%llu id wraps in %d frames from raw id %llu", (unsigned long long)r.wraps, r.frames,
              (unsigned long long)r.first_id);
    slfm_camera_counters k0;
    slfm_camera_counters_get(cam, &k0);
    CHECK_INT(k0.id_discontinuities, 0);
    CHECK_INT(k0.ids_duplicated, 0);
    CHECK_INT(r.last_id - r.first_id + 1, r.frames + k0.ids_missing);
    CHECK(k0.packets_received >= (uint64_t)r.frames * 3); /* leader, 3 data packets, trailer each */
    CHECK(k0.bytes_received >= (uint64_t)r.frames * W * H * 2);

    /* Underruns: the caller holds every slot; the camera keeps sending and numbering frames. */
    slfm_frame held[16];
    int nheld = 0;
    while (pool_held(&pool) > 0 && nheld < 16) {
        if (slfm_camera_next_frame(cam, &held[nheld], 500) != 1)
            break;
        pool_returned(&pool, &held[nheld]);
        nheld++;
    }
    CHECK_INT(pool_held(&pool), 0);
    g_usleep(200000); /* ~50 frames at 250 fps find no buffer */
    pool_queue_all(&pool, cam);
    /* The first frame may be one whose leader arrived while we had no buffer (no id, failed). */
    slfm_frame f;
    uint64_t gap = 0;
    for (int tries = 0; tries < 5; tries++) {
        CHECK_INT(slfm_camera_next_frame(cam, &f, 1000), 1);
        pool_returned(&pool, &f);
        CHECK(pool_queue(&pool, cam, (int)(intptr_t)f.user) == 0);
        gap += f.ids_skipped;
        if (f.id != SLFM_FRAME_ID_UNKNOWN)
            break;
        CHECK(f.status != SLFM_FRAME_OK);
    }
    slfm_camera_counters k1;
    slfm_camera_counters_get(cam, &k1);
    counters_monotonic(&k0, &k1);
    CHECK_MSG(k1.underruns > k0.underruns + 10, "underruns %llu -> %llu", (unsigned long long)k0.underruns,
              (unsigned long long)k1.underruns);
    CHECK_MSG(gap > 10 && f.id == held[nheld - 1].id + 1 + gap, "gap of %llu ids after holding every slot (%llu -> %llu)",
              (unsigned long long)gap, (unsigned long long)held[nheld - 1].id, (unsigned long long)f.id);

    /* Packet loss in the simulator (it ignores resend requests): incomplete frames are reported and
     * counted, complete ones still pass the content check. */
    g_object_set(sim, "gvsp-lost-ratio", 0.05, NULL);
    run_stats lossy = run_for(cam, &pool, 1500, 100000);
    g_object_set(sim, "gvsp-lost-ratio", 0.0, NULL);
    slfm_camera_counters k2;
    slfm_camera_counters_get(cam, &k2);
    if (getenv("SLFM_TEST_VERBOSE"))
        fprintf(stderr, "lossy: %d frames, %d ok, %d bad, %d without id; packets missing %llu resent %llu, resend "
                "requests %llu\n", lossy.frames, lossy.ok, lossy.bad, lossy.unknown_ids,
                (unsigned long long)(k2.packets_missing - k1.packets_missing),
                (unsigned long long)(k2.packets_resent - k1.packets_resent),
                (unsigned long long)(k2.resend_requests - k1.resend_requests));
    counters_monotonic(&k1, &k2);
    CHECK_INT(lossy.content_errors, 0);
    CHECK_MSG(k2.packets_missing > k1.packets_missing, "missing packets %llu -> %llu",
              (unsigned long long)k1.packets_missing, (unsigned long long)k2.packets_missing);
    /* Resend requests and resent packets are counted too (k.resend_requests, k.packets_resent), but
     * are not asserted: the simulator answers no PACKETRESEND command, and Aravis 0.8.26 closes a
     * loopback frame before its packet timeout could ask. */
    uint64_t failed = 0;
    for (int s = SLFM_FRAME_TIMEOUT; s < SLFM_FRAME_UNUSED; s++)
        failed += k2.by_status[s] - k1.by_status[s];
    CHECK_MSG(lossy.bad > 0 && failed == (uint64_t)lossy.bad, "%d bad frames seen, %llu counted", lossy.bad,
              (unsigned long long)failed);
    CHECK(lossy.ok > 0);
    /* Recovery once the link is clean again. */
    run_stats clean = run_for(cam, &pool, 2000, 20);
    CHECK_INT(clean.frames, 20);
    CHECK(clean.ok >= 18); /* a frame straddling the switch may still be incomplete */

    CHECK(slfm_camera_stop(cam) == 0);
    for (int i = 0; i < nheld; i++) /* slots the test held are the test's: not the camera's */
        (void)held[i];
    pool_drain(&pool, cam);
    CHECK_INT(pool_held(&pool), 0);
    slfm_camera_counters k3;
    slfm_camera_counters_get(cam, &k3);
    counters_monotonic(&k2, &k3);
    uint64_t sum = 0;
    for (int s = 0; s < SLFM_FRAME_UNUSED; s++)
        sum += k3.by_status[s];
    CHECK_INT(sum, k3.frames);
    CHECK_INT(k3.frames + k3.by_status[SLFM_FRAME_UNUSED], k3.slots_queued);
    CHECK_INT(fill.fill_errors, 0);

    pool_free(&pool);
    slfm_camera_close(cam);
    arv_fake_camera_set_fill_pattern(fake, NULL, NULL);
    g_object_unref(sim);
    slfm_camera_aravis_shutdown();
    return check_exit();
}
