/* slfm devices: open the rig's devices by address, exercise them briefly and print what they are
 * and how they did as JSON (a bring-up and diagnostics tool; slfmd uses the same drivers). */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "drivers/camera.h"
#include "drivers/camera_aravis.h"
#include "drivers/galvo.h"
#include "drivers/gpio.h"
#include "drivers/test_pattern.h"
#include "recon/error.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define NSLOTS 8

static double seconds_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static json_t *camera_counters_json(const slfm_camera_counters *k)
{
    json_t *status = json_object();
    for (int s = 0; s < SLFM_FRAME_STATUS_COUNT; s++)
        json_object_set_new(status, slfm_frame_status_name((slfm_frame_status)s), json_integer((json_int_t)k->by_status[s]));
    return json_pack("{s:I, s:o, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I}", "frames", (json_int_t)k->frames,
                     "by_status", status, "slots_queued", (json_int_t)k->slots_queued, "underruns",
                     (json_int_t)k->underruns, "ids_missing", (json_int_t)k->ids_missing, "ids_duplicated",
                     (json_int_t)k->ids_duplicated, "wait_timeouts", (json_int_t)k->wait_timeouts, "packets_missing",
                     (json_int_t)k->packets_missing, "packets_resent", (json_int_t)k->packets_resent,
                     "bytes_received", (json_int_t)k->bytes_received, "triggers_ignored",
                     (json_int_t)k->triggers_ignored);
}

/* Acquires `frames` frames; checks the test pattern when the camera is simulated. */
static json_t *probe_camera(const char *address, const slfm_camera_config *cfg, int frames)
{
    slfm_camera *cam = NULL;
    if (slfm_camera_open(address, &cam) < 0)
        return NULL;
    json_t *out = NULL;
    void *slot[NSLOTS] = {0};
    if (slfm_camera_configure(cam, cfg) < 0)
        goto done;
    slfm_camera_info info;
    slfm_camera_info_get(cam, &info);
    for (int i = 0; i < NSLOTS; i++) {
        slot[i] = aligned_alloc(64, (info.payload_bytes + 63) / 64 * 64);
        if (!slot[i] || slfm_camera_queue_slot(cam, slot[i], info.payload_bytes, NULL) < 0) {
            if (!slot[i])
                slfm_fail("camera %s: out of memory for %zu-byte slots", slfm_camera_name(cam), info.payload_bytes);
            goto done;
        }
    }
    bool check = strcmp(info.protocol, "sim") == 0;
    int got = 0, pattern_errors = 0;
    uint64_t first_id = 0, last_id = 0;
    double t0 = seconds_now();
    if (slfm_camera_start(cam) < 0)
        goto done;
    while (got < frames) {
        if (cfg->trigger == SLFM_TRIGGER_SOFTWARE && slfm_camera_software_trigger(cam) < 0)
            goto done;
        slfm_frame f;
        int rc = slfm_camera_next_frame(cam, &f, 2000);
        if (rc < 0)
            goto done;
        if (rc == 0) {
            slfm_fail("camera %s: no frame within 2 s (after %d)", slfm_camera_name(cam), got);
            goto done;
        }
        if (got == 0)
            first_id = f.id;
        last_id = f.id;
        got++;
        if (check && f.status == SLFM_FRAME_OK &&
            slfm_test_pattern_check(f.data, f.size, f.width, f.height, f.format, NULL) < 0)
            pattern_errors++;
        if (slfm_camera_queue_slot(cam, f.data, f.capacity, f.user) < 0)
            goto done;
    }
    double dt = seconds_now() - t0;
    if (slfm_camera_stop(cam) < 0)
        goto done;
    slfm_frame f;
    while (slfm_camera_next_frame(cam, &f, 100) == 1) {
    }
    slfm_camera_counters k;
    slfm_camera_counters_get(cam, &k);
    out = json_pack("{s:s, s:s, s:s, s:s, s:s, s:s, s:i, s:i, s:i, s:{s:i, s:i, s:i, s:i, s:s, s:f, s:f, s:s}, "
                    "s:I, s:i, s:I, s:I, s:f, s:f, s:o}",
                    "address", address, "backend", info.backend, "protocol", info.protocol, "vendor", info.vendor,
                    "model", info.model, "serial", info.serial, "sensor_width", (int)info.sensor_width,
                    "sensor_height", (int)info.sensor_height, "raw_id_bits", (int)info.raw_id_bits, "applied", "x",
                    (int)info.applied.x, "y", (int)info.applied.y, "width", (int)info.applied.width, "height",
                    (int)info.applied.height, "format", slfm_pixel_format_name(info.applied.format), "exposure_us",
                    info.applied.exposure_us, "frame_rate_hz", info.applied.frame_rate_hz, "trigger",
                    slfm_trigger_mode_name(info.applied.trigger), "payload_bytes", (json_int_t)info.payload_bytes,
                    "frames", got, "first_id", (json_int_t)first_id, "last_id", (json_int_t)last_id, "frames_per_s",
                    dt > 0 ? got / dt : 0.0, "megabytes_per_s", dt > 0 ? got * (double)info.payload_bytes / dt / 1e6 : 0.0,
                    "counters", camera_counters_json(&k));
    if (out && check)
        json_object_set_new(out, "pattern_errors", json_integer(pattern_errors));
done:
    slfm_camera_close(cam);
    for (int i = 0; i < NSLOTS; i++)
        free(slot[i]);
    return out;
}

/* Loads the 3x3 scan table (offsets of `step_v` volts) and steps through it once. */
static json_t *probe_galvo(const char *address, double step_v)
{
    slfm_galvo *g = NULL;
    if (slfm_galvo_open(address, &g) < 0)
        return NULL;
    json_t *out = NULL;
    slfm_galvo_point p[SLFM_GALVO_SCAN_POSITIONS];
    for (int k = 0; k < SLFM_GALVO_SCAN_POSITIONS; k++) {
        p[k].x_volts = step_v * (k % 3 - 1);
        p[k].y_volts = step_v * (k / 3 - 1);
    }
    slfm_galvo_info info;
    slfm_galvo_info_get(g, &info);
    if (slfm_galvo_load_table(g, p, SLFM_GALVO_SCAN_POSITIONS) < 0)
        goto done;
    json_t *positions = json_array();
    for (int k = 0; k < SLFM_GALVO_SCAN_POSITIONS; k++) {
        slfm_galvo_position pos;
        int rc;
        /* the mirrors need their settle time between moves */
        for (int tries = 0; (rc = slfm_galvo_step(g, k, &pos)) < 0 && strstr(slfm_error(), "BUSY") && tries < 100; tries++) {
            struct timespec ts = {0, 100000};
            nanosleep(&ts, NULL);
        }
        if (rc < 0) {
            json_decref(positions);
            goto done;
        }
        json_array_append_new(positions, json_pack("{s:i, s:f, s:f}", "index", (int)pos.index, "x_volts", pos.x_volts,
                                                   "y_volts", pos.y_volts));
    }
    slfm_galvo_status st;
    if (slfm_galvo_get_status(g, &st) < 0) {
        json_decref(positions);
        goto done;
    }
    out = json_pack("{s:s, s:s, s:i, s:i, s:i, s:f, s:i, s:s, s:i, s:o}", "device", info.device, "serial", info.serial,
                    "protocol_major", (int)info.proto_major, "protocol_minor", (int)info.proto_minor, "dac_bits",
                    (int)info.dac_bits, "full_scale_volts", info.full_scale_volts, "max_entries", (int)info.max_entries,
                    "state", slfm_galvo_state_name(st.state), "steps", (int)st.steps, "positions", positions);
done:
    slfm_galvo_close(g);
    return out;
}

/* Pulses the trigger line a few times and reads exposure events for a moment. */
static json_t *probe_gpio(const slfm_gpio_config *cfg, bool fake, int pulses)
{
    slfm_gpio *g = NULL;
    if ((fake ? slfm_gpio_open_fake(cfg, &g) : slfm_gpio_open(cfg, &g)) < 0)
        return NULL;
    json_t *out = NULL;
    for (int i = 0; i < pulses && cfg->trigger_line >= 0; i++)
        if (slfm_gpio_pulse_trigger(g, 100, NULL) < 0)
            goto done;
    int events = 0;
    if (cfg->exposure_line >= 0) {
        slfm_gpio_event ev[16];
        int n;
        while ((n = slfm_gpio_read_events(g, ev, 16, 50)) > 0)
            events += n;
        if (n < 0)
            goto done;
    }
    slfm_gpio_counters k;
    slfm_gpio_counters_get(g, &k);
    out = json_pack("{s:s, s:i, s:i, s:I, s:i}", "chip", slfm_gpio_name(g), "trigger_line", cfg->trigger_line,
                    "exposure_line", cfg->exposure_line, "trigger_pulses", (json_int_t)k.trigger_pulses,
                    "exposure_events", events);
done:
    slfm_gpio_close(g);
    return out;
}

int cmd_devices(int argc, char **argv)
{
    const char *camera = NULL, *galvo = NULL, *gpio_chip = NULL, *format = "Mono16", *trigger = "free-run";
    int frames = 10, width = 0, height = 0, trigger_line = -1, exposure_line = -1, pulses = 3;
    double fps = 10, exposure_us = 5000, step_v = 0.5;
    bool fake_gpio = false;
    cli_option options[] = {
        {"camera", 0, CLI_STRING, &camera, "camera address: sim[:name], fake:<serial>, gige:<ipv4>, usb3:<id>", false},
        {"frames", 'n', CLI_INT, &frames, "frames to acquire (default 10)", false},
        {"width", 0, CLI_INT, &width, "ROI width (default: full sensor)", false},
        {"height", 0, CLI_INT, &height, "ROI height (default: full sensor)", false},
        {"format", 0, CLI_STRING, &format, "Mono8, Mono12 or Mono16 (default Mono16)", false},
        {"fps", 0, CLI_DOUBLE, &fps, "free-run frame rate (default 10)", false},
        {"exposure-us", 0, CLI_DOUBLE, &exposure_us, "exposure in microseconds (default 5000)", false},
        {"trigger", 0, CLI_STRING, &trigger, "free-run or software (default free-run)", false},
        {"galvo", 0, CLI_STRING, &galvo, "galvo address: sim[:name] or usb:<vid>:<pid>[:<serial>]", false},
        {"scan-step-volts", 0, CLI_DOUBLE, &step_v, "3x3 scan step for the galvo probe (default 0.5 V)", false},
        {"gpio", 0, CLI_STRING, &gpio_chip, "gpiochip name or path (with --trigger-line / --exposure-line)", false},
        {"trigger-line", 0, CLI_INT, &trigger_line, "trigger output line offset", false},
        {"exposure-line", 0, CLI_INT, &exposure_line, "exposure-active input line offset", false},
        {"pulses", 0, CLI_INT, &pulses, "trigger pulses to send (default 3)", false},
        {"fake-gpio", 0, CLI_FLAG, &fake_gpio, "use the fake GPIO backend instead of libgpiod", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "devices",
                     .usage = "[--camera ADDR [--frames N ...]] [--galvo ADDR] [--gpio CHIP --trigger-line N "
                              "--exposure-line N]",
                     .options = options, .max_positional = 0};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!camera && !galvo && !gpio_chip) {
        fprintf(stderr, "slfm devices: give at least one of --camera, --galvo, --gpio\n");
        return 2;
    }
    if (frames < 1 || width < 0 || height < 0 || pulses < 0) {
        fprintf(stderr, "slfm devices: --frames must be >= 1, --width/--height/--pulses >= 0\n");
        return 2;
    }
    json_t *report = json_object();
    if (camera) {
        slfm_camera_config cfg;
        slfm_camera_config_default(&cfg);
        cfg.width = (uint32_t)width;
        cfg.height = (uint32_t)height;
        cfg.frame_rate_hz = fps;
        cfg.exposure_us = exposure_us;
        if (slfm_pixel_format_parse(format, &cfg.format) < 0) {
            json_decref(report);
            return cli_fail("devices", "--format");
        }
        if (strcmp(trigger, "software") == 0)
            cfg.trigger = SLFM_TRIGGER_SOFTWARE;
        else if (strcmp(trigger, "free-run") != 0) {
            json_decref(report);
            fprintf(stderr, "slfm devices: --trigger '%s' is not free-run or software\n", trigger);
            return 2;
        }
        json_t *c = probe_camera(camera, &cfg, frames);
        if (!c) {
            json_decref(report);
            return cli_fail("devices", NULL);
        }
        json_object_set_new(report, "camera", c);
        if (strcmp(json_string_value(json_object_get(c, "backend")), "aravis") == 0)
            slfm_camera_aravis_shutdown();
    }
    if (galvo) {
        json_t *g = probe_galvo(galvo, step_v);
        if (!g) {
            json_decref(report);
            return cli_fail("devices", NULL);
        }
        json_object_set_new(report, "galvo", g);
    }
    if (gpio_chip) {
        slfm_gpio_config cfg;
        slfm_gpio_config_default(&cfg);
        snprintf(cfg.chip, sizeof cfg.chip, "%s", gpio_chip);
        cfg.trigger_line = trigger_line;
        cfg.exposure_line = exposure_line;
        json_t *g = probe_gpio(&cfg, fake_gpio, pulses);
        if (!g) {
            json_decref(report);
            return cli_fail("devices", NULL);
        }
        json_object_set_new(report, "gpio", g);
    }
    char *text = json_dumps(report, JSON_INDENT(2) | JSON_SORT_KEYS);
    json_decref(report);
    if (!text)
        return cli_fail("devices", "out of memory");
    printf("%s\n", text);
    free(text);
    return 0;
}
