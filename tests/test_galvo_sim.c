/* The galvo interface on the simulated controller: the 3x3 scan table in volts and its exact DAC
 * codes, stepping by command (next, wrap, target) and by trigger edge (chosen edge, settling ->
 * missed triggers), faults and reset, unplug, every error message; the camera-master wiring
 * (galvo steps on the simulated camera's exposure end); and the wire format against the literal
 * bytes of proto/galvo-usb.md §8 and the CRC-32 check value. */
#include "drivers/camera_sim.h"
#include "drivers/galvo.h"
#include "drivers/galvo_proto.h"
#include "recon/error.h"
#include "tests/check.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

/* The 3x3 scan: offsets of -1, 0, +1 step (0.35 V) on each axis, serpentine order. */
static void scan_table(slfm_galvo_point p[9])
{
    static const int order[9] = {6, 7, 8, 5, 2, 1, 0, 3, 4};
    for (int t = 0; t < 9; t++) {
        int k = order[t];
        p[t].x_volts = 0.35 * (k % 3 - 1) + 0.1;
        p[t].y_volts = 0.35 * (k / 3 - 1) - 0.2;
    }
}

static void test_wire_format(void)
{
    /* CRC-32 check value of "123456789". */
    CHECK_INT(slfm_galvo_crc32("123456789", 9), 0xCBF43926u);
    /* §8: GET_VERSION request, seq 1. */
    static const uint8_t get_version[20] = {0x53, 0x4C, 0x47, 0x56, 0x01, 0x00, 0x01, 0x00, 0x01, 0x00,
                                            0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00, 0x00};
    uint8_t buf[64];
    uint8_t payload[4] = {1, 0, 0, 0};
    slfm_galvo_header h = {.major = 1, .minor = 0, .opcode = SLFM_GALVO_OP_GET_VERSION, .seq = 1, .length = 4};
    CHECK_INT(slfm_galvo_encode(buf, &h, payload), 20);
    CHECK(memcmp(buf, get_version, 20) == 0);
    /* §8: its reply. */
    static const uint8_t reply[44] = {0x53, 0x4C, 0x47, 0x56, 0x01, 0x00, 0x81, 0x00, 0x01, 0x00, 0x1C, 0x00,
                                      0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x01, 0x02, 0x3C, 0x00, 0x10, 0x00,
                                      0x80, 0x96, 0x98, 0x00, 0x47, 0x41, 0x4C, 0x56, 0x4F, 0x2D, 0x30, 0x30,
                                      0x30, 0x31, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00};
    slfm_galvo_header rh;
    CHECK(slfm_galvo_decode_header(reply, sizeof reply, &rh) == 0);
    CHECK(rh.opcode == 0x81 && rh.seq == 1 && rh.length == 28 && rh.status == 0);
    slfm_galvo_version_reply v;
    slfm_galvo_decode_version(reply + 16, &v);
    CHECK(v.proto_major == 1 && v.proto_minor == 0 && v.fw_major == 1 && v.fw_minor == 2);
    CHECK(v.max_entries == 60 && v.dac_bits == 16 && v.full_scale_uv == 10000000);
    CHECK(strcmp(v.serial, "GALVO-0001") == 0);
    /* §8: STEP -1 answered NO_TABLE. */
    static const uint8_t step[20] = {0x53, 0x4C, 0x47, 0x56, 0x01, 0x00, 0x03, 0x00, 0x02, 0x00,
                                     0x04, 0x00, 0x00, 0x00, 0x00, 0x00, 0xFF, 0xFF, 0x00, 0x00};
    uint8_t sp[4] = {0xFF, 0xFF, 0, 0};
    h = (slfm_galvo_header){.major = 1, .opcode = SLFM_GALVO_OP_STEP, .seq = 2, .length = 4};
    CHECK_INT(slfm_galvo_encode(buf, &h, sp), 20);
    CHECK(memcmp(buf, step, 20) == 0);
    static const uint8_t no_table[20] = {0x53, 0x4C, 0x47, 0x56, 0x01, 0x00, 0x83, 0x00, 0x02, 0x00,
                                         0x04, 0x00, 0x06, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00};
    CHECK(slfm_galvo_decode_header(no_table, 20, &rh) == 0);
    CHECK(rh.status == SLFM_GALVO_ST_NO_TABLE && rh.opcode == (SLFM_GALVO_OP_STEP | 0x80));
    CHECK(strcmp(slfm_galvo_status_name(rh.status), "NO_TABLE") == 0);
    uint8_t bad[16] = {'X'};
    CHECK(slfm_galvo_decode_header(bad, 16, &rh) < 0);
    CHECK(slfm_galvo_decode_header(no_table, 15, &rh) < 0);
}

static slfm_galvo *open_sim(const char *name, double settle_us)
{
    slfm_galvo_sim_options o;
    slfm_galvo_sim_options_default(&o);
    snprintf(o.name, sizeof o.name, "%s", name);
    o.settle_us = settle_us;
    slfm_galvo *g = NULL;
    CHECK(slfm_galvo_open_sim(&o, &g) == 0);
    return g;
}

static uint64_t now_ns(void)
{
    struct timespec now;
    clock_gettime(CLOCK_MONOTONIC, &now);
    return (uint64_t)now.tv_sec * 1000000000u + (uint64_t)now.tv_nsec;
}

/* Settling, with a controller that takes 1 s to settle so that timing never decides the outcome:
 * a STEP right after a move is BUSY, a trigger edge within the settle time is missed. */
static void test_settling(void)
{
    slfm_galvo *g = open_sim("slow", 1e6);
    if (!g)
        return;
    slfm_galvo_point p[9];
    scan_table(p);
    CHECK(slfm_galvo_load_table(g, p, 9) == 0); /* moves to entry 0 */
    slfm_galvo_position pos;
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "BUSY (mirrors still settling") != NULL);
    CHECK(slfm_galvo_set_mode(g, SLFM_GALVO_STEP_ON_TRIGGER, SLFM_GALVO_EDGE_RISING) == 0);
    uint64_t t = now_ns() + 2000000000ull; /* edges stamped after the first move has settled */
    CHECK(slfm_galvo_sim_trigger(g, true, t) == 0);
    CHECK(slfm_galvo_sim_trigger(g, false, t + 10000) == 0);
    CHECK(slfm_galvo_sim_trigger(g, true, t + 50000) == 0); /* 50 us after the step: settling */
    CHECK(slfm_galvo_sim_trigger(g, false, t + 60000) == 0);
    CHECK(slfm_galvo_sim_trigger(g, true, t + 1500000000ull) == 0);
    slfm_galvo_status st;
    CHECK(slfm_galvo_get_status(g, &st) == 0);
    CHECK_INT(st.triggers, 3);
    CHECK_INT(st.missed_triggers, 1);
    CHECK_INT(st.steps, 2);
    CHECK(slfm_galvo_get_position(g, &pos) == 0);
    CHECK_INT(pos.index, 2);
    slfm_galvo_close(g);
}

static void test_commands(void)
{
    slfm_galvo *g = open_sim("scan", 0);
    if (!g)
        return;
    CHECK(slfm_galvo_is_sim(g));
    slfm_galvo_info info;
    slfm_galvo_info_get(g, &info);
    CHECK(strcmp(info.device, "sim:scan") == 0);
    CHECK(info.proto_major == 1 && info.dac_bits == 16 && info.max_entries == 60);
    CHECK(fabs(info.full_scale_volts - 10) < 1e-12);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_NO_TABLE);

    slfm_galvo_position pos;
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "galvo sim:scan: STEP: device replied NO_TABLE (no scan table loaded") != NULL);

    slfm_galvo_point p[9];
    scan_table(p);
    CHECK(slfm_galvo_load_table(g, p, 9) == 0);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_READY);
    CHECK(slfm_galvo_get_position(g, &pos) == 0);
    CHECK_INT(pos.index, 0);
    /* Codes: round(v / 10 * 32767), independently computed. */
    CHECK_INT(pos.x_code, lround(p[0].x_volts / 10.0 * 32767));
    CHECK_INT(pos.y_code, lround(p[0].y_volts / 10.0 * 32767));
    CHECK(fabs(pos.x_volts - p[0].x_volts) <= 10.0 / 32767 / 2 + 1e-12);
    /* Next-steps wrap around the 9 positions. */
    for (int k = 1; k <= 11; k++) {
        CHECK(slfm_galvo_step(g, -1, &pos) == 0);
        CHECK_INT(pos.index, k % 9);
        CHECK_INT(pos.x_code, lround(p[k % 9].x_volts / 10.0 * 32767));
        CHECK_INT(pos.steps, k);
    }
    CHECK(slfm_galvo_step(g, 4, &pos) == 0);
    CHECK_INT(pos.index, 4);
    CHECK(slfm_galvo_step(g, 9, &pos) < 0);
    CHECK(strstr(slfm_error(), "BAD_ARGUMENT") && strstr(slfm_error(), "detail 9"));
    CHECK(slfm_galvo_step(g, -2, &pos) < 0);

    /* Errors in the table are caught before anything is sent. */
    slfm_galvo_point q[9];
    memcpy(q, p, sizeof q);
    q[3].y_volts = 12.5;
    CHECK(slfm_galvo_load_table(g, q, 9) < 0);
    CHECK(strstr(slfm_error(), "table entry 3: y = 12.5 V is outside +-10 V") != NULL);
    q[3].y_volts = NAN;
    CHECK(slfm_galvo_load_table(g, q, 9) < 0);
    CHECK(slfm_galvo_load_table(g, q, 0) < 0);
    slfm_galvo_point many[61] = {{0, 0}};
    CHECK(slfm_galvo_load_table(g, many, 61) < 0);
    CHECK(strstr(slfm_error(), "holds 1..60") != NULL);
    CHECK(slfm_galvo_load_table(g, many, 60) == 0);
    CHECK(slfm_galvo_load_table(g, p, 9) == 0);

    /* Trigger mode: only the chosen edge steps; STEP is refused; edges while settling are missed. */
    CHECK(slfm_galvo_set_mode(g, SLFM_GALVO_STEP_ON_TRIGGER, SLFM_GALVO_EDGE_FALLING) == 0);
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "WRONG_MODE") != NULL);
    slfm_galvo_status st0, st1;
    CHECK(slfm_galvo_get_status(g, &st0) == 0);
    CHECK(st0.mode == SLFM_GALVO_STEP_ON_TRIGGER && st0.edge == SLFM_GALVO_EDGE_FALLING && st0.table_count == 9);
    uint64_t t = now_ns();
    for (int k = 0; k < 6; k++) {
        CHECK(slfm_galvo_sim_trigger(g, true, t) == 0);            /* rising: not the chosen edge */
        CHECK(slfm_galvo_sim_trigger(g, false, t + 100000) == 0);  /* falling: steps */
        t += 10000000;
    }
    CHECK(slfm_galvo_get_status(g, &st1) == 0);
    CHECK_INT(st1.triggers - st0.triggers, 6);
    CHECK_INT(st1.missed_triggers - st0.missed_triggers, 0);
    CHECK_INT(st1.steps - st0.steps, 6);
    CHECK(slfm_galvo_get_position(g, &pos) == 0);
    CHECK_INT(pos.index, 6);

    /* Fault: moves refused, state FAULT, reset clears and returns to entry 0. */
    CHECK(slfm_galvo_set_mode(g, SLFM_GALVO_STEP_ON_COMMAND, SLFM_GALVO_EDGE_RISING) == 0);
    CHECK(slfm_galvo_sim_set_fault(g, 2) == 0);
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "FAULT") && strstr(slfm_error(), "detail 2"));
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_FAULT);
    CHECK(slfm_galvo_get_status(g, &st1) == 0);
    CHECK(st1.state == SLFM_GALVO_FAULT && st1.fault == 2);
    CHECK(slfm_galvo_reset(g, &st1) == 0);
    CHECK(st1.state == SLFM_GALVO_READY && st1.fault == 0);
    CHECK(slfm_galvo_get_position(g, &pos) == 0);
    CHECK_INT(pos.index, 0);

    /* Unplug: a clear state and error, no further exchanges. */
    slfm_galvo_counters k0, k1;
    slfm_galvo_counters_get(g, &k0);
    CHECK(slfm_galvo_sim_unplug(g) == 0);
    CHECK(slfm_galvo_get_status(g, &st1) < 0);
    CHECK(strstr(slfm_error(), "galvo sim:scan: GET_STATUS: unplugged") != NULL);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_UNPLUGGED);
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "STEP: unplugged") != NULL);
    slfm_galvo_counters_get(g, &k1);
    CHECK_INT(k1.unplugs, 1);
    CHECK_INT(k1.commands, k0.commands + 1); /* the second call did not even try */
    CHECK_INT(k1.device_errors, 4); /* NO_TABLE, BAD_ARGUMENT, WRONG_MODE, FAULT: the rest were caught locally */
    slfm_galvo_close(g);

    CHECK(slfm_galvo_open("bogus", &g) < 0);
    CHECK(slfm_galvo_open("usb:12g9:0001", &g) < 0);
    CHECK(strstr(slfm_error(), "12g9") != NULL);
    CHECK(slfm_galvo_open("sim:default", &g) == 0); /* the address form, default settling */
    slfm_galvo_close(g);
    slfm_galvo_sim_options o;
    slfm_galvo_sim_options_default(&o);
    o.dac_bits = 30;
    CHECK(slfm_galvo_open_sim(&o, &g) < 0);
}

/* Camera master: the galvo steps on each exposure end of the simulated camera (falling edge of
 * exposure-active), so frame n is exposed at scan position n mod 9. */
typedef struct {
    slfm_galvo *g;
    int index_at_exposure[16];
    int n;
} wiring;

static void exposure_edge(void *ctx, bool active, uint64_t t)
{
    wiring *w = ctx;
    if (active && w->n < 16) { /* record where the mirrors are when an exposure starts */
        slfm_galvo_position pos;
        w->index_at_exposure[w->n++] = slfm_galvo_get_position(w->g, &pos) == 0 ? (int)pos.index : -1;
    }
    slfm_galvo_sim_trigger_hook(w->g, active, t);
}

static void test_camera_master(void)
{
    slfm_galvo *g = open_sim("master", 0);
    slfm_galvo_point p[9];
    scan_table(p);
    CHECK(slfm_galvo_load_table(g, p, 9) == 0);
    CHECK(slfm_galvo_set_mode(g, SLFM_GALVO_STEP_ON_TRIGGER, SLFM_GALVO_EDGE_FALLING) == 0);
    wiring w = {.g = g};
    slfm_camera_sim_options o;
    slfm_camera_sim_options_default(&o);
    o.sensor_width = 48;
    o.sensor_height = 4;
    o.exposure_hook = exposure_edge;
    o.exposure_ctx = &w;
    slfm_camera *cam = NULL;
    CHECK(slfm_camera_sim_open(&o, &cam) == 0);
    slfm_camera_config c;
    slfm_camera_config_default(&c);
    c.format = SLFM_PIXEL_MONO8;
    c.trigger = SLFM_TRIGGER_SOFTWARE;
    c.exposure_us = 500;
    CHECK(slfm_camera_configure(cam, &c) == 0);
    uint8_t slot[48 * 4];
    CHECK(slfm_camera_start(cam) == 0);
    for (int k = 0; k < 12; k++) {
        CHECK(slfm_camera_queue_slot(cam, slot, sizeof slot, NULL) == 0);
        CHECK(slfm_camera_software_trigger(cam) == 0);
        slfm_frame f;
        CHECK_INT(slfm_camera_next_frame(cam, &f, 1000), 1);
    }
    CHECK(slfm_camera_stop(cam) == 0);
    slfm_camera_close(cam);
    CHECK_INT(w.n, 12);
    for (int k = 0; k < w.n; k++)
        CHECK_MSG(w.index_at_exposure[k] == k % 9, "frame %d exposed at scan index %d", k, w.index_at_exposure[k]);
    slfm_galvo_status st;
    CHECK(slfm_galvo_get_status(g, &st) == 0);
    CHECK_INT(st.missed_triggers, 0);
    CHECK_INT(st.steps, 12);
    slfm_galvo_close(g);
}

int main(void)
{
    test_wire_format();
    test_commands();
    test_settling();
    test_camera_master();
    return check_exit();
}
