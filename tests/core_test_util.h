/* Helpers for the tests that run slfmd's core in process on the simulated rig: a small fast
 * configuration, waiting for states and counters through the API, and reading back everything the
 * recorder wrote with an independent check of every frame (the simulated camera's test pattern encodes
 * the frame id and the galvo entry held during the exposure, so each recorded label is compared with
 * the truth). */
#ifndef SLFM_TESTS_CORE_TEST_UTIL_H
#define SLFM_TESTS_CORE_TEST_UTIL_H

/* Temporary paths here are short; truncation warnings about their bounded buffers are noise. */
#pragma GCC diagnostic ignored "-Wformat-truncation"

#include "daemon/core.h"
#include "daemon/log.h"
#include "daemon/pipeline.h"
#include "drivers/test_pattern.h"
#include "tests/check.h"
#include "tests/json_check.h"

#include <dirent.h>
#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <tiffio.h>
#include <time.h>
#include <unistd.h>

#define TEST_W 64
#define TEST_H 48

static inline double test_now(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static inline void test_sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

/* The simulated rig at 100 fps with 64 x 48 Mono16 frames (6 KiB), recording into state_dir. */
static inline void test_config(slfmd_config *c, const char *state_dir)
{
    slfmd_config_default_sim(c);
    snprintf(c->state_dir, sizeof c->state_dir, "%s", state_dir);
    snprintf(c->sim.source, sizeof c->sim.source, "pattern"); /* every pixel known: labels are checked */
    /* Hermetic: small optics and no shipped models, whatever the source tree holds. */
    slfm_optics_preset("test", &c->optics);
    c->pipeline.serenet_model[0] = '\0';
    c->pipeline.twnet_model[0] = '\0';
    c->acquisition.default_mode = SLFMD_MODE_SERENET;
    c->sim.sensor_width = TEST_W;
    c->sim.sensor_height = TEST_H;
    c->camera.exposure_us = 2000;
    c->camera.frame_rate_hz = 100;
    c->camera.frame_timeout_ms = 300;
    c->ring.bytes = 1u << 20; /* 256 slots of 8 KiB */
    c->recorder.enabled = true;
    c->recorder.rotate_bytes = 256u << 10;
    c->listen_port = 0;
    c->log_level = SLFMD_LOG_INFO; /* quiet by slfmd_log_set_quiet; hooks see info */
    c->galvo.poll_ms = 10;
    /* Sanitizer builds on a busy machine deliver late; lateness is tested through camera stalls. */
    c->sync.max_latency_ms = 5000;
}

static inline char *test_tmpdir(const char *tag)
{
    char *d = malloc(128);
    snprintf(d, 128, "/tmp/slfm-%s-XXXXXX", tag);
    if (!mkdtemp(d)) {
        perror("mkdtemp");
        exit(1);
    }
    return d;
}

static inline void test_rm_rf(const char *path)
{
    char cmd[512];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", path);
    if (system(cmd) != 0)
        fprintf(stderr, "could not remove %s\n", path);
}

/* The stages test_core's cores get: NULL = the built-in ones. */
static const stage_ops *const *test_core_stages;

/* Only realign: for tests of acquisition and recording, which need no reconstruction (the others would
 * generate PSFs on every core, taking the CPU the simulated camera's timing needs). */
static inline void test_core_use_realign_only(void)
{
    static const stage_ops *realign_only[2];
    realign_only[0] = pipeline_default_stages[0];
    realign_only[1] = NULL;
    test_core_stages = realign_only;
}

static inline slfmd_core *test_core(const slfmd_config *c)
{
    slfmd_core_options o = {.cfg = *c, .simulated = true, .version = "test", .stages = test_core_stages};
    slfmd_core *core;
    if (slfmd_core_create(&o, &core) < 0) {
        fprintf(stderr, "core: %s\n", slfm_error());
        exit(1);
    }
    return core;
}

static inline json_t *test_status(slfmd_core *core)
{
    const slfmd_api *api = slfmd_core_api(core);
    return api->status(api->ctx);
}

/* A counter from status.counters (or a sub-object: "cycles_dropped.late"). */
static inline long long test_counter(slfmd_core *core, const char *path)
{
    json_t *st = test_status(core);
    json_t *v = json_object_get(st, "counters");
    char buf[128];
    snprintf(buf, sizeof buf, "%s", path);
    for (char *tok = strtok(buf, "."); tok && v; tok = strtok(NULL, "."))
        v = json_object_get(v, tok);
    long long n = v ? (long long)json_integer_value(v) : -1;
    json_decref(st);
    return n;
}

static inline bool test_wait_state(slfmd_core *core, const char *state, double timeout_s)
{
    double t0 = test_now();
    while (test_now() - t0 < timeout_s) {
        if (strcmp(slfmd_core_state(core), state) == 0)
            return true;
        test_sleep_ms(5);
    }
    fprintf(stderr, "timed out waiting for state %s (now %s)\n", state, slfmd_core_state(core));
    return false;
}

static inline bool test_wait_counter(slfmd_core *core, const char *path, long long at_least, double timeout_s)
{
    double t0 = test_now();
    while (test_now() - t0 < timeout_s) {
        if (test_counter(core, path) >= at_least)
            return true;
        test_sleep_ms(5);
    }
    fprintf(stderr, "timed out waiting for %s >= %lld (now %lld)\n", path, at_least, test_counter(core, path));
    return false;
}

/* Waits (up to timeout_s) until no pipeline stage is preparing (an upload or a live volume needs them all);
 * false on timeout. */
static inline bool test_wait_stages_prepared(slfmd_core *core, double timeout_s)
{
    const double t0 = test_now();
    while (test_now() - t0 < timeout_s) {
        json_t *st = test_status(core);
        json_t *stages = json_object_get(json_object_get(st, "pipeline"), "stages");
        bool ready = true;
        const char *k;
        json_t *v;
        json_object_foreach(stages, k, v) {
            const char *state = json_string_value(json_object_get(v, "state"));
            ready &= !state || strcmp(state, "preparing") != 0;
        }
        json_decref(st);
        if (ready)
            return true;
        test_sleep_ms(20);
    }
    return false;
}

static inline int test_start(slfmd_core *core, uint64_t frames, bool record)
{
    const slfmd_api *api = slfmd_core_api(core);
    slfmd_acquisition_request req = {.mode = SLFMD_MODE_SERENET, .frames = frames, .record = record};
    slfmd_api_error err;
    int rc = api->acquisition_start(api->ctx, &req, &err);
    if (rc < 0)
        fprintf(stderr, "start: %s\n", err.message);
    return rc;
}

static inline int test_stop(slfmd_core *core)
{
    const slfmd_api *api = slfmd_core_api(core);
    slfmd_api_error err;
    return api->acquisition_stop(api->ctx, &err);
}

/* What the recorder wrote, checked frame by frame. */
typedef struct {
    int files, pages;
    int bad_pattern;       /* pixels not the frame's test pattern (torn or stale slot) */
    int mislabelled;       /* scan_index >= 0 but not the galvo's true entry */
    int unlabelled;        /* scan_index -1 */
    int id_mismatch;       /* metadata frame id differs from the pixels' */
    int non_increasing;    /* seq or frame id went backwards */
    int by_status_bad;     /* status other than ok */
    int flagged_unverified;
    long long first_id, last_id;
} recorded;

static inline int test_scan_dir(const char *dir, char names[][1400], int max)
{
    DIR *d = opendir(dir);
    int n = 0;
    if (!d)
        return 0;
    struct dirent *e;
    while ((e = readdir(d)) && n < max)
        if (strncmp(e->d_name, "raw-", 4) == 0 && strstr(e->d_name, ".ome.tif") && !strstr(e->d_name, ".tmp-"))
            snprintf(names[n++], 1400, "%s/%s", dir, e->d_name);
    closedir(d);
    /* Sorted by name = by file index. */
    for (int i = 1; i < n; i++)
        for (int j = i; j > 0 && strcmp(names[j - 1], names[j]) > 0; j--) {
            char t[1400];
            memcpy(t, names[j], 1400);
            memcpy(names[j], names[j - 1], 1400);
            memcpy(names[j - 1], t, 1400);
        }
    return n;
}

/* The acquisition directory of acquisition `number` under state_dir/recordings. */
static inline bool test_acq_dir(const char *state_dir, int number, char *out, size_t cap)
{
    char rec[700];
    snprintf(rec, sizeof rec, "%s/recordings", state_dir);
    DIR *d = opendir(rec);
    if (!d)
        return false;
    char prefix[32];
    snprintf(prefix, sizeof prefix, "acq-%06d-", number);
    struct dirent *e;
    bool found = false;
    while ((e = readdir(d)))
        if (strncmp(e->d_name, prefix, strlen(prefix)) == 0) {
            snprintf(out, cap, "%s/%s", rec, e->d_name);
            found = true;
        }
    closedir(d);
    return found;
}

static inline void test_read_recording(const char *acq_dir, recorded *r)
{
    memset(r, 0, sizeof *r);
    r->first_id = -1;
    static char names[256][1400];
    r->files = test_scan_dir(acq_dir, names, 256);
    long long last_seq = -1;
    TIFFSetWarningHandler(NULL);
    for (int f = 0; f < r->files; f++) {
        TIFF *t = TIFFOpen(names[f], "r");
        if (!t) {
            CHECK_MSG(0, "%s does not open", names[f]);
            continue;
        }
        do {
            uint32_t w = 0, h = 0;
            TIFFGetField(t, TIFFTAG_IMAGEWIDTH, &w);
            TIFFGetField(t, TIFFTAG_IMAGELENGTH, &h);
            tsize_t n = TIFFStripSize(t);
            uint16_t *px = malloc((size_t)n);
            if (TIFFReadEncodedStrip(t, 0, px, n) != n) {
                CHECK_MSG(0, "%s page %d: short strip", names[f], r->pages);
                free(px);
                continue;
            }
            char *name = NULL;
            TIFFGetField(t, TIFFTAG_PAGENAME, &name);
            json_t *m = name ? json_loads(name, 0, NULL) : NULL;
            CHECK(m != NULL);
            slfm_test_pattern_header hd;
            if (slfm_test_pattern_check(px, (size_t)n, w, h, SLFM_PIXEL_MONO16, &hd) < 0) {
                r->bad_pattern++;
                fprintf(stderr, "page %d: %s\n", r->pages, slfm_error());
            } else if (m) {
                long long id = json_integer_value(json_object_get(m, "frame_id"));
                long long seq = json_integer_value(json_object_get(m, "seq"));
                int scan = (int)json_integer_value(json_object_get(m, "scan_index"));
                const char *status = json_string_value(json_object_get(m, "status"));
                if (id != (long long)hd.id)
                    r->id_mismatch++;
                if (seq <= last_seq || (r->last_id >= 0 && id < r->last_id && r->pages))
                    r->non_increasing++;
                last_seq = seq;
                if (r->first_id < 0)
                    r->first_id = id;
                r->last_id = id;
                if (status && strcmp(status, "ok") != 0)
                    r->by_status_bad++;
                if (scan < 0)
                    r->unlabelled++;
                else if ((uint32_t)scan != hd.scan_index) {
                    r->mislabelled++;
                    fprintf(stderr, "frame %lld: recorded scan index %d, the galvo was at %u\n", id, scan,
                            hd.scan_index);
                }
                json_t *flags = json_object_get(m, "flags");
                for (size_t i = 0; i < json_array_size(flags); i++)
                    if (strcmp(json_str(json_array_get(flags, i)), "unverified") == 0)
                        r->flagged_unverified++;
            }
            json_decref(m);
            free(px);
            r->pages++;
        } while (TIFFReadDirectory(t));
        TIFFClose(t);
    }
}

/* acquisition.json of an acquisition directory (new reference) or NULL. */
static inline json_t *test_acq_json(const char *acq_dir)
{
    char path[1200];
    snprintf(path, sizeof path, "%s/acquisition.json", acq_dir);
    return json_load_file(path, 0, NULL);
}

#endif
