/* slfmd's configuration: defaults, the JSON parser with field-level errors, patches, serialisation. */
#include "daemon/config.h"

#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/serenet.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

const char *recorder_policy_name(recorder_policy p) { return p == RECORDER_POLICY_DROP_CYCLES ? "drop-cycles" : "stop"; }

static const int default_order[9] = {6, 7, 8, 5, 2, 1, 0, 3, 4};

/* Entry t of the default table: phase order[t] = 3 i + j sits at ((j - 1) step, (i - 1) step) volts. */
static void default_table(slfmd_config *c, double step_volts)
{
    int n = c->optics.scan;
    c->galvo.entries = n * n;
    for (int t = 0; t < c->galvo.entries; t++) {
        int p = c->sync.order[t], i = p / n, j = p % n;
        c->galvo.table[t].x_volts = (j - (n - 1) / 2.0) * step_volts;
        c->galvo.table[t].y_volts = (i - (n - 1) / 2.0) * step_volts;
    }
}

void slfmd_config_default(slfmd_config *c)
{
    memset(c, 0, sizeof *c);
    snprintf(c->listen_address, sizeof c->listen_address, "127.0.0.1");
    c->listen_port = 8080;
    c->log_level = SLFMD_LOG_INFO;

    snprintf(c->camera.address, sizeof c->camera.address, "gige:192.168.1.10");
    c->camera.format = SLFM_PIXEL_MONO16;
    c->camera.exposure_us = 8000;
    c->camera.frame_rate_hz = 100;
    snprintf(c->camera.trigger_line, sizeof c->camera.trigger_line, "Line0");
    c->camera.frame_timeout_ms = 1000;
    c->camera.queue_slots = 8;

    snprintf(c->galvo.address, sizeof c->galvo.address, "usb:1209:0001");
    c->galvo.poll_ms = 20;

    snprintf(c->gpio.chip, sizeof c->gpio.chip, "gpiochip0");
    c->gpio.trigger_line = 0;
    c->gpio.exposure_line = 1;

    c->sync.master = SCAN_MASTER_CAMERA;
    memcpy(c->sync.order, default_order, sizeof default_order);
    c->sync.max_latency_ms = 2000;
    c->sync.trigger_margin_us = 500;

    c->ring.bytes = 1ull << 30;

    c->recorder.enabled = false;
    c->recorder.policy = RECORDER_POLICY_STOP;
    c->recorder.rotate_bytes = 1ull << 30;
    c->recorder.volumes = true;

    c->acquisition.default_mode = SLFMD_MODE_SERENET;
    c->acquisition.rl_iterations = 10;
    snprintf(c->acquisition.modes_table, sizeof c->acquisition.modes_table, "auto");
    c->acquisition.auto_target_ms_ssim = 0.99; /* sparse samples: an all-background volume scores 0.977-0.996 */

    snprintf(c->pipeline.motion, sizeof c->pipeline.motion, "auto");
    /* The shipped models for the optics preset when there are (daemon/model_files.h). */
    snprintf(c->pipeline.serenet_model, sizeof c->pipeline.serenet_model, "auto");
    snprintf(c->pipeline.twnet_model, sizeof c->pipeline.twnet_model, "auto");
    /* TW-Net reads and fuses the flow-compensated view: a better volume than TW-Net alone in every moving case
     * measured, for 4 % of the live volume rate at 153 x 153 views (docs/motion.md, "Session 18"). */
    c->pipeline.twnet_flow = true;
    c->pipeline.predao = true;
    c->pipeline.serenet_depth_margin = SLFM_SERENET_DEPTH_MARGIN_DEFAULT;
    c->pipeline.items = 3;
    c->pipeline.retain_volumes = 16;

    slfm_optics_preset("63x-1.4", &c->optics);

    c->sim.sensor_width = 2048;
    c->sim.sensor_height = 2048;
    c->sim.raw_id_bits = 16;
    c->sim.first_raw_id = 1;
    snprintf(c->sim.source, sizeof c->sim.source, "pattern");
    c->sim.galvo_settle_us = 200;
    snprintf(c->sim.sample, sizeof c->sim.sample, "beads");
    c->sim.seed = 1;
    c->sim.lenslets = 21;
    c->sim.photons = 1000;
    c->sim.motion_px = 1.0;
    c->sim.cycles = 3;

    c->watchdog.stall_ms = 10000;
    c->galvo.step_volts = 0.05;
    default_table(c, c->galvo.step_volts);
}

void slfmd_config_default_sim(slfmd_config *c)
{
    slfmd_config_default(c);
    snprintf(c->camera.address, sizeof c->camera.address, "sim");
    snprintf(c->galvo.address, sizeof c->galvo.address, "sim");
    snprintf(c->gpio.chip, sizeof c->gpio.chip, "fake");
    /* The simulator's light field of a moving bead sample through the 63x-1.4 optics over a 4 um slab
     * at the preset's own 0.2 um planes (21 of its 101: the shipped 63x-1.4 models apply unchanged, and
     * the PSF of all 169 views is generated in seconds the first time instead of minutes and
     * gigabytes), 21 x 21 lenslets (273 x 273 px frames) at 20 fps: one volume's cycle every 0.45 s.
     * Mode auto: SeReNet with the shipped model, Richardson-Lucy while none is installed. */
    slfm_optics_preset("63x-1.4", &c->optics);
    c->optics.z_min_um = -2;
    c->optics.z_max_um = 2;
    c->optics.preset[0] = '\0'; /* no longer the preset itself (daemon/model_files.h finds its models) */
    c->acquisition.default_mode = SLFMD_MODE_AUTO;
    /* Motion correction off: on this sample (beads, 1 px motion) none improves the reconstruction's
     * agreement with the ground truth (xy projections, RL: r 0.85 without, 0.70 classic TW, 0.85 TW-Net;
     * docs/slfmd.md, "Known limitations"). pipeline.motion "tw" / "twnet" / "auto" switch it on, also while
     * acquiring. */
    snprintf(c->pipeline.motion, sizeof c->pipeline.motion, "off");
    snprintf(c->sim.source, sizeof c->sim.source, "lightfield");
    c->camera.exposure_us = 20000;
    c->camera.frame_rate_hz = 20;
    c->ring.bytes = 64ull << 20;
    c->recorder.rotate_bytes = 256ull << 20;
    default_table(c, c->galvo.step_volts);
}

/* ---- parsing ---- */

typedef struct {
    const char *source;
    slfmd_config_error *err;
} pctx;

static int fail(pctx *p, const char *field, const char *fmt, ...) SLFM_PRINTF(3, 4);
static int fail(pctx *p, const char *field, const char *fmt, ...)
{
    if (!p->err)
        return -1;
    snprintf(p->err->field, sizeof p->err->field, "%s", field);
    char msg[400];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    snprintf(p->err->message, sizeof p->err->message, "%s: %s: %s", p->source, field, msg);
    return -1;
}

static const char *type_name(const json_t *v)
{
    switch (json_typeof(v)) {
    case JSON_OBJECT: return "an object";
    case JSON_ARRAY: return "an array";
    case JSON_STRING: return "a string";
    case JSON_INTEGER: return "an integer";
    case JSON_REAL: return "a number";
    case JSON_TRUE:
    case JSON_FALSE: return "a boolean";
    default: return "null";
    }
}

/* Rejects keys outside `known`; returns the section object (NULL if absent) through *out. */
static int section(pctx *p, const json_t *obj, const char *name, const char *const *known, const json_t **out)
{
    const json_t *s = json_object_get(obj, name);
    *out = NULL;
    if (!s)
        return 0;
    if (!json_is_object(s))
        return fail(p, name, "expected an object, got %s", type_name(s));
    const char *key;
    json_t *v;
    json_object_foreach((json_t *)s, key, v) {
        bool ok = false;
        for (const char *const *k = known; *k && !ok; k++)
            ok = strcmp(*k, key) == 0;
        if (!ok) {
            char field[128];
            snprintf(field, sizeof field, "%s.%.100s", name, key);
            return fail(p, field, "unknown field");
        }
    }
    *out = s;
    return 0;
}

static int num(pctx *p, const json_t *s, const char *sec, const char *key, double lo, double hi, double *out)
{
    const json_t *v = s ? json_object_get(s, key) : NULL;
    if (!v)
        return 0;
    char field[128];
    snprintf(field, sizeof field, "%s%s%s", sec, *sec ? "." : "", key);
    if (!json_is_number(v))
        return fail(p, field, "expected a number, got %s", type_name(v));
    double d = json_number_value(v);
    if (!(d >= lo && d <= hi))
        return fail(p, field, "%g is outside [%g, %g]", d, lo, hi);
    *out = d;
    return 0;
}

static int uint_field(pctx *p, const json_t *s, const char *sec, const char *key, uint64_t lo, uint64_t hi,
                      uint64_t *out)
{
    const json_t *v = s ? json_object_get(s, key) : NULL;
    if (!v)
        return 0;
    char field[128];
    snprintf(field, sizeof field, "%s%s%s", sec, *sec ? "." : "", key);
    if (!json_is_integer(v))
        return fail(p, field, "expected an integer, got %s", type_name(v));
    json_int_t i = json_integer_value(v);
    if (i < 0 || (uint64_t)i < lo || (uint64_t)i > hi)
        return fail(p, field, "%lld is outside [%llu, %llu]", (long long)i, (unsigned long long)lo,
                    (unsigned long long)hi);
    *out = (uint64_t)i;
    return 0;
}

#define U32(p, s, sec, key, lo, hi, dst)                                                                    \
    ({                                                                                                      \
        uint64_t v_ = (dst);                                                                                \
        int rc_ = uint_field(p, s, sec, key, lo, hi, &v_);                                                  \
        (dst) = (__typeof__(dst))v_;                                                                        \
        rc_;                                                                                                \
    })

static int int_field(pctx *p, const json_t *s, const char *sec, const char *key, int lo, int hi, int *out)
{
    const json_t *v = s ? json_object_get(s, key) : NULL;
    if (!v)
        return 0;
    char field[128];
    snprintf(field, sizeof field, "%s.%s", sec, key);
    if (!json_is_integer(v))
        return fail(p, field, "expected an integer, got %s", type_name(v));
    json_int_t i = json_integer_value(v);
    if (i < lo || i > hi)
        return fail(p, field, "%lld is outside [%d, %d]", (long long)i, lo, hi);
    *out = (int)i;
    return 0;
}

static int bool_field(pctx *p, const json_t *s, const char *sec, const char *key, bool *out)
{
    const json_t *v = s ? json_object_get(s, key) : NULL;
    if (!v)
        return 0;
    if (!json_is_boolean(v)) {
        char field[128];
        snprintf(field, sizeof field, "%s.%s", sec, key);
        return fail(p, field, "expected true or false, got %s", type_name(v));
    }
    *out = json_is_true(v);
    return 0;
}

static int str_field(pctx *p, const json_t *s, const char *sec, const char *key, char *out, size_t cap)
{
    const json_t *v = s ? json_object_get(s, key) : NULL;
    if (!v)
        return 0;
    char field[128];
    snprintf(field, sizeof field, "%s%s%s", sec, *sec ? "." : "", key);
    if (!json_is_string(v))
        return fail(p, field, "expected a string, got %s", type_name(v));
    const char *t = json_string_value(v);
    if (strlen(t) >= cap)
        return fail(p, field, "longer than %zu characters", cap - 1);
    for (const char *q = t; *q; q++)
        if ((unsigned char)*q < 0x20)
            return fail(p, field, "contains a control character");
    snprintf(out, cap, "%s", t);
    return 0;
}

int slfmd_parse_listen(const char *text, char *address, size_t cap, unsigned *port)
{
    const char *colon = strrchr(text, ':');
    const char *port_text = text;
    char addr[64] = "";
    if (text[0] == '[') {
        const char *close = strchr(text, ']');
        if (!close || close[1] != ':' || (size_t)(close - text - 1) >= sizeof addr)
            return slfm_fail("listen '%s': expected [IPv6]:PORT", text);
        memcpy(addr, text + 1, (size_t)(close - text - 1));
        addr[close - text - 1] = '\0';
        port_text = close + 2;
    } else if (colon) {
        if (strchr(text, ':') != colon)
            return slfm_fail("listen '%s': an IPv6 address needs brackets: [ADDR]:PORT", text);
        if ((size_t)(colon - text) >= sizeof addr || colon == text)
            return slfm_fail("listen '%s': expected ADDR:PORT", text);
        memcpy(addr, text, (size_t)(colon - text));
        addr[colon - text] = '\0';
        port_text = colon + 1;
    }
    char *end;
    long pn = strtol(port_text, &end, 10);
    if (!*port_text || *end || pn < 0 || pn > 65535)
        return slfm_fail("listen '%s': port '%s' is not 0..65535", text, port_text);
    if (addr[0]) {
        /* Numeric addresses only: no name lookups in a daemon's start-up path. */
        for (const char *q = addr; *q; q++)
            if (!strchr("0123456789abcdefABCDEF.:", *q))
                return slfm_fail("listen '%s': '%s' is not a numeric IPv4/IPv6 address", text, addr);
        snprintf(address, cap, "%s", addr);
    }
    *port = (unsigned)pn;
    return 0;
}

static const char *const k_top[] = {"state_dir", "listen", "log_level", "camera", "galvo", "gpio", "sync",
                                    "ring", "recorder", "acquisition", "pipeline", "optics", "sim", "watchdog",
                                    NULL};
static const char *const k_camera[] = {"address", "x", "y", "width", "height", "pixel_format", "exposure_us",
                                       "frame_rate_hz", "trigger_line", "frame_timeout_ms", "queue_slots", NULL};
static const char *const k_galvo[] = {"address", "table_volts", "step_volts", "poll_ms", NULL};
static const char *const k_gpio[] = {"chip", "trigger_line", "exposure_line", "trigger_active_low",
                                     "exposure_active_low", NULL};
static const char *const k_sync[] = {"master", "order", "jitter_us", "max_latency_ms", "trigger_margin_us", NULL};
static const char *const k_ring[] = {"bytes", NULL};
static const char *const k_recorder[] = {"enabled", "policy", "rotate_bytes", "volumes", NULL};
static const char *const k_acq[] = {"default_mode", "rl_iterations", "modes_table", "auto_target_ms_ssim", NULL};
static const char *const k_pipeline[] = {"motion", "twnet_model", "twnet_flow", "predao", "serenet_model",
                                         "serenet_allow_untrained", "serenet_bf16", "serenet_depth_margin",
                                         "lenslet_grid", "items", "retain_volumes", NULL};
static const char *const k_sim[] = {"sensor_width", "sensor_height", "raw_id_bits", "first_raw_id", "source",
                                    "galvo_settle_us", "sample", "seed", "lenslets", "photons", "motion_px", "cycles",
                                    NULL};
static const char *const k_watchdog[] = {"stall_ms", NULL};

static int parse_top(pctx *p, const json_t *obj, slfmd_config *c)
{
    if (!json_is_object(obj))
        return fail(p, "", "expected a JSON object");
    const char *key;
    json_t *v;
    json_object_foreach((json_t *)obj, key, v) {
        bool ok = false;
        for (const char *const *k = k_top; *k && !ok; k++)
            ok = strcmp(*k, key) == 0;
        if (!ok)
            return fail(p, key, "unknown field (known: state_dir, listen, log_level, camera, galvo, gpio, sync, "
                                "ring, recorder, acquisition, pipeline, optics, sim, watchdog)");
    }
    if (str_field(p, obj, "", "state_dir", c->state_dir, sizeof c->state_dir) < 0)
        return -1;
    char listen[96] = "";
    if (str_field(p, obj, "", "listen", listen, sizeof listen) < 0)
        return -1;
    if (listen[0] && slfmd_parse_listen(listen, c->listen_address, sizeof c->listen_address, &c->listen_port) < 0)
        return fail(p, "listen", "%s", slfm_error());
    char level[16] = "";
    if (str_field(p, obj, "", "log_level", level, sizeof level) < 0)
        return -1;
    if (level[0] && slfmd_log_level_parse(level, &c->log_level) < 0)
        return fail(p, "log_level", "'%s': expected error, warning, info or debug", level);
    return 0;
}

static int parse_camera(pctx *p, const json_t *obj, slfmd_config *c)
{
    const json_t *s;
    if (section(p, obj, "camera", k_camera, &s) < 0)
        return -1;
    if (!s)
        return 0;
    char fmt[16] = "";
    if (str_field(p, s, "camera", "address", c->camera.address, sizeof c->camera.address) < 0 ||
        U32(p, s, "camera", "x", 0, 65535, c->camera.x) < 0 || U32(p, s, "camera", "y", 0, 65535, c->camera.y) < 0 ||
        U32(p, s, "camera", "width", 0, 65535, c->camera.width) < 0 ||
        U32(p, s, "camera", "height", 0, 65535, c->camera.height) < 0 ||
        str_field(p, s, "camera", "pixel_format", fmt, sizeof fmt) < 0 ||
        num(p, s, "camera", "exposure_us", 1, 10e6, &c->camera.exposure_us) < 0 ||
        num(p, s, "camera", "frame_rate_hz", 0.01, 10000, &c->camera.frame_rate_hz) < 0 ||
        str_field(p, s, "camera", "trigger_line", c->camera.trigger_line, sizeof c->camera.trigger_line) < 0 ||
        U32(p, s, "camera", "frame_timeout_ms", 10, 600000, c->camera.frame_timeout_ms) < 0 ||
        U32(p, s, "camera", "queue_slots", 2, 256, c->camera.queue_slots) < 0)
        return -1;
    if (!c->camera.address[0])
        return fail(p, "camera.address", "must not be empty");
    if (fmt[0] && slfm_pixel_format_parse(fmt, &c->camera.format) < 0)
        return fail(p, "camera.pixel_format", "'%s': expected Mono8, Mono12 or Mono16", fmt);
    return 0;
}

static int parse_galvo(pctx *p, const json_t *obj, slfmd_config *c)
{
    const json_t *s;
    if (section(p, obj, "galvo", k_galvo, &s) < 0)
        return -1;
    if (!s)
        return 0;
    if (str_field(p, s, "galvo", "address", c->galvo.address, sizeof c->galvo.address) < 0 ||
        num(p, s, "galvo", "step_volts", 0, 10, &c->galvo.step_volts) < 0 ||
        U32(p, s, "galvo", "poll_ms", 0, 10000, c->galvo.poll_ms) < 0)
        return -1;
    if (!c->galvo.address[0])
        return fail(p, "galvo.address", "must not be empty");
    const json_t *t = json_object_get(s, "table_volts");
    if (t) {
        if (!json_is_array(t) || json_array_size(t) < 1 || json_array_size(t) > SCAN_MAX_PHASES)
            return fail(p, "galvo.table_volts", "expected an array of 1..%d [x, y] pairs", SCAN_MAX_PHASES);
        for (size_t i = 0; i < json_array_size(t); i++) {
            const json_t *e = json_array_get(t, i);
            char field[64];
            snprintf(field, sizeof field, "galvo.table_volts[%zu]", i);
            if (!json_is_array(e) || json_array_size(e) != 2 || !json_is_number(json_array_get(e, 0)) ||
                !json_is_number(json_array_get(e, 1)))
                return fail(p, field, "expected [x_volts, y_volts]");
            double x = json_number_value(json_array_get(e, 0)), y = json_number_value(json_array_get(e, 1));
            if (!(fabs(x) <= 10) || !(fabs(y) <= 10))
                return fail(p, field, "[%g, %g] is outside +-10 V", x, y);
            c->galvo.table[i].x_volts = x;
            c->galvo.table[i].y_volts = y;
        }
        c->galvo.entries = (int)json_array_size(t);
        c->galvo.table_explicit = true;
    }
    return 0;
}

static int parse_gpio(pctx *p, const json_t *obj, slfmd_config *c)
{
    const json_t *s;
    if (section(p, obj, "gpio", k_gpio, &s) < 0)
        return -1;
    if (!s)
        return 0;
    if (str_field(p, s, "gpio", "chip", c->gpio.chip, sizeof c->gpio.chip) < 0 ||
        int_field(p, s, "gpio", "trigger_line", -1, 1023, &c->gpio.trigger_line) < 0 ||
        int_field(p, s, "gpio", "exposure_line", -1, 1023, &c->gpio.exposure_line) < 0 ||
        bool_field(p, s, "gpio", "trigger_active_low", &c->gpio.trigger_active_low) < 0 ||
        bool_field(p, s, "gpio", "exposure_active_low", &c->gpio.exposure_active_low) < 0)
        return -1;
    if (!c->gpio.chip[0])
        return fail(p, "gpio.chip", "must not be empty");
    return 0;
}

static int parse_sync(pctx *p, const json_t *obj, slfmd_config *c, bool *order_given)
{
    const json_t *s;
    if (section(p, obj, "sync", k_sync, &s) < 0)
        return -1;
    if (!s)
        return 0;
    char master[16] = "";
    if (str_field(p, s, "sync", "master", master, sizeof master) < 0 ||
        num(p, s, "sync", "jitter_us", 0, 1e6, &c->sync.jitter_us) < 0 ||
        num(p, s, "sync", "max_latency_ms", 0, 600000, &c->sync.max_latency_ms) < 0 ||
        num(p, s, "sync", "trigger_margin_us", 0, 1e6, &c->sync.trigger_margin_us) < 0)
        return -1;
    if (master[0] && scan_master_parse(master, &c->sync.master) < 0)
        return fail(p, "sync.master", "'%s': expected camera or external", master);
    const json_t *o = json_object_get(s, "order");
    if (o) {
        if (!json_is_array(o) || json_array_size(o) < 1 || json_array_size(o) > SCAN_MAX_PHASES)
            return fail(p, "sync.order", "expected an array of scan phases");
        for (size_t i = 0; i < json_array_size(o); i++) {
            const json_t *e = json_array_get(o, i);
            if (!json_is_integer(e) || json_integer_value(e) < 0 || json_integer_value(e) >= SCAN_MAX_PHASES)
                return fail(p, "sync.order", "entry %zu is not a phase number", i);
            c->sync.order[i] = (int)json_integer_value(e);
        }
        for (size_t i = json_array_size(o); i < SCAN_MAX_PHASES; i++)
            c->sync.order[i] = 0;
        *order_given = true;
    }
    return 0;
}

static int parse_small_sections(pctx *p, const json_t *obj, slfmd_config *c)
{
    const json_t *s;
    if (section(p, obj, "ring", k_ring, &s) < 0 ||
        uint_field(p, s, "ring", "bytes", 1 << 20, 1ull << 40, &c->ring.bytes) < 0)
        return -1;
    char policy[16] = "";
    if (section(p, obj, "recorder", k_recorder, &s) < 0 || bool_field(p, s, "recorder", "enabled", &c->recorder.enabled) < 0 ||
        str_field(p, s, "recorder", "policy", policy, sizeof policy) < 0 ||
        /* Raw files are classic TIFF (offsets below 4 GiB). */
        uint_field(p, s, "recorder", "rotate_bytes", 1 << 16, 3758096384ull, &c->recorder.rotate_bytes) < 0 ||
        bool_field(p, s, "recorder", "volumes", &c->recorder.volumes) < 0)
        return -1;
    if (policy[0]) {
        if (strcmp(policy, "stop") == 0)
            c->recorder.policy = RECORDER_POLICY_STOP;
        else if (strcmp(policy, "drop-cycles") == 0)
            c->recorder.policy = RECORDER_POLICY_DROP_CYCLES;
        else
            return fail(p, "recorder.policy", "'%s': expected stop or drop-cycles", policy);
    }
    char mode[16] = "";
    if (section(p, obj, "acquisition", k_acq, &s) < 0 ||
        str_field(p, s, "acquisition", "default_mode", mode, sizeof mode) < 0 ||
        int_field(p, s, "acquisition", "rl_iterations", 1, 1000, &c->acquisition.rl_iterations) < 0 ||
        str_field(p, s, "acquisition", "modes_table", c->acquisition.modes_table, sizeof c->acquisition.modes_table) < 0 ||
        num(p, s, "acquisition", "auto_target_ms_ssim", 0, 1, &c->acquisition.auto_target_ms_ssim) < 0)
        return -1;
    if (mode[0] && slfmd_mode_parse(mode, &c->acquisition.default_mode) < 0)
        return fail(p, "acquisition.default_mode", "'%s': expected serenet, rl, both or auto", mode);
    if (section(p, obj, "pipeline", k_pipeline, &s) < 0 ||
        str_field(p, s, "pipeline", "motion", c->pipeline.motion, sizeof c->pipeline.motion) < 0 ||
        str_field(p, s, "pipeline", "twnet_model", c->pipeline.twnet_model, sizeof c->pipeline.twnet_model) < 0 ||
        bool_field(p, s, "pipeline", "twnet_flow", &c->pipeline.twnet_flow) < 0 ||
        bool_field(p, s, "pipeline", "predao", &c->pipeline.predao) < 0 ||
        str_field(p, s, "pipeline", "serenet_model", c->pipeline.serenet_model, sizeof c->pipeline.serenet_model) < 0 ||
        bool_field(p, s, "pipeline", "serenet_allow_untrained", &c->pipeline.serenet_allow_untrained) < 0 ||
        bool_field(p, s, "pipeline", "serenet_bf16", &c->pipeline.serenet_bf16) < 0 ||
        int_field(p, s, "pipeline", "serenet_depth_margin", 0, 1000, &c->pipeline.serenet_depth_margin) < 0 ||
        U32(p, s, "pipeline", "items", 1, 64, c->pipeline.items) < 0 ||
        U32(p, s, "pipeline", "retain_volumes", 1, 4096, c->pipeline.retain_volumes) < 0)
        return -1;
    const json_t *grid = s ? json_object_get(s, "lenslet_grid") : NULL;
    if (grid && json_is_null(grid)) {
        c->pipeline.have_lenslet_grid = false;
    } else if (grid) {
        if (slfm_lenslet_grid_from_json(grid, "pipeline.lenslet_grid", &c->pipeline.lenslet_grid) < 0)
            return fail(p, "pipeline.lenslet_grid", "%s", slfm_error());
        c->pipeline.have_lenslet_grid = true;
    }
    static const char *const motions[] = {"auto", "off", "tw", "twnet", "adaptive", "compensate", "flow", NULL};
    bool known = false;
    for (const char *const *m = motions; *m; m++)
        known |= strcmp(*m, c->pipeline.motion) == 0;
    if (!known)
        return fail(p, "pipeline.motion", "'%s': expected auto, off, tw, twnet, adaptive, compensate or flow",
                    c->pipeline.motion);
    if (strcmp(c->pipeline.motion, "twnet") == 0 && !c->pipeline.twnet_model[0])
        return fail(p, "pipeline.twnet_model", "motion 'twnet' needs a TW-Net model file");
    if (section(p, obj, "sim", k_sim, &s) < 0 ||
        U32(p, s, "sim", "sensor_width", 48, 16384, c->sim.sensor_width) < 0 ||
        U32(p, s, "sim", "sensor_height", 1, 16384, c->sim.sensor_height) < 0 ||
        U32(p, s, "sim", "raw_id_bits", 16, 64, c->sim.raw_id_bits) < 0 ||
        uint_field(p, s, "sim", "first_raw_id", 1, UINT64_MAX >> 1, &c->sim.first_raw_id) < 0 ||
        str_field(p, s, "sim", "source", c->sim.source, sizeof c->sim.source) < 0 ||
        num(p, s, "sim", "galvo_settle_us", 0, 1e6, &c->sim.galvo_settle_us) < 0 ||
        str_field(p, s, "sim", "sample", c->sim.sample, sizeof c->sim.sample) < 0 ||
        uint_field(p, s, "sim", "seed", 0, UINT64_MAX >> 1, &c->sim.seed) < 0 ||
        U32(p, s, "sim", "lenslets", 1, 300, c->sim.lenslets) < 0 ||
        num(p, s, "sim", "photons", 1e-3, 1e9, &c->sim.photons) < 0 ||
        num(p, s, "sim", "motion_px", 0, 100, &c->sim.motion_px) < 0 ||
        U32(p, s, "sim", "cycles", 1, 64, c->sim.cycles) < 0)
        return -1;
    static const char *const samples[] = {"beads", "bubbles", "tubes", "bubtub", NULL};
    bool sample_known = false;
    for (const char *const *k = samples; *k; k++)
        sample_known |= strcmp(*k, c->sim.sample) == 0;
    if (!sample_known)
        return fail(p, "sim.sample", "'%s': expected beads, bubbles, tubes or bubtub", c->sim.sample);
    if (c->sim.raw_id_bits != 16 && c->sim.raw_id_bits != 64)
        return fail(p, "sim.raw_id_bits", "%u: expected 16 or 64", c->sim.raw_id_bits);
    if (strcmp(c->sim.source, "pattern") != 0 && strcmp(c->sim.source, "lightfield") != 0)
        return fail(p, "sim.source", "'%s': expected pattern or lightfield", c->sim.source);
    if (section(p, obj, "watchdog", k_watchdog, &s) < 0 ||
        U32(p, s, "watchdog", "stall_ms", 100, 3600000, c->watchdog.stall_ms) < 0)
        return -1;
    return 0;
}

static int parse_optics(pctx *p, const json_t *obj, slfmd_config *c)
{
    const json_t *s = json_object_get(obj, "optics");
    if (!s)
        return 0;
    if (!json_is_object(s))
        return fail(p, "optics", "expected an object, got %s", type_name(s));
    char *text = json_dumps(s, JSON_COMPACT);
    if (!text)
        return fail(p, "optics", "out of memory");
    char src[128];
    snprintf(src, sizeof src, "%s: optics", p->source);
    int rc = slfm_optics_apply_json(&c->optics, text, strlen(text), src);
    free(text);
    if (rc < 0) {
        if (p->err) {
            snprintf(p->err->field, sizeof p->err->field, "optics");
            snprintf(p->err->message, sizeof p->err->message, "%s", slfm_error());
        }
        return -1;
    }
    return 0;
}

/* Checks across fields. */
static bool order_ok(const int *order, int phases)
{
    uint64_t seen = 0;
    for (int t = 0; t < phases; t++) {
        int ph = order[t];
        if (ph < 0 || ph >= phases || (seen >> ph & 1))
            return false;
        seen |= 1ull << ph;
    }
    return true;
}

static int validate(pctx *p, slfmd_config *c, bool order_given)
{
    int phases = c->optics.scan * c->optics.scan;
    if (phases > SCAN_MAX_PHASES)
        return fail(p, "optics.scan", "%d x %d scan positions exceed %d", c->optics.scan, c->optics.scan,
                    SCAN_MAX_PHASES);
    if (!order_ok(c->sync.order, phases)) {
        if (order_given)
            return fail(p, "sync.order", "is not a permutation of the %d scan phases", phases);
        /* The scan changed size: the reference's order for 3x3, else row by row. */
        for (int t = 0; t < phases; t++)
            c->sync.order[t] = phases == 9 ? default_order[t] : t;
    }
    if (!c->galvo.table_explicit)
        default_table(c, c->galvo.step_volts);
    if (c->galvo.entries != phases)
        return fail(p, "galvo.table_volts", "has %d entries; the %dx%d scan needs %d", c->galvo.entries,
                    c->optics.scan, c->optics.scan, phases);
    double period_us = 1e6 / c->camera.frame_rate_hz;
    if (c->sync.master == SCAN_MASTER_CAMERA && c->camera.exposure_us > period_us)
        return fail(p, "camera.exposure_us", "%g does not fit the frame period of %g us at %g fps",
                    c->camera.exposure_us, period_us, c->camera.frame_rate_hz);
    if (c->sync.master == SCAN_MASTER_EXTERNAL) {
        if (c->camera.exposure_us + c->sync.trigger_margin_us >= period_us)
            return fail(p, "camera.exposure_us", "%g plus the trigger margin %g does not fit the trigger period of %g us",
                        c->camera.exposure_us, c->sync.trigger_margin_us, period_us);
        if (c->gpio.trigger_line < 0)
            return fail(p, "gpio.trigger_line", "external master needs a trigger output line");
    }
    if (c->gpio.trigger_line >= 0 && c->gpio.trigger_line == c->gpio.exposure_line)
        return fail(p, "gpio.exposure_line", "is the trigger line too (%d)", c->gpio.trigger_line);
    if (c->sync.jitter_us * 1e-6 * c->camera.frame_rate_hz >= 0.5)
        return fail(p, "sync.jitter_us", "%g must be below half the period (%g us)", c->sync.jitter_us, period_us / 2);
    return 0;
}

int slfmd_config_from_json(const json_t *obj, const slfmd_config *base, const char *source, slfmd_config *out,
                           slfmd_config_error *err)
{
    if (err)
        memset(err, 0, sizeof *err);
    pctx p = {source ? source : "config", err};
    slfmd_config *c = malloc(sizeof *c);
    if (!c)
        return fail(&p, "", "out of memory");
    *c = *base;
    bool order_given = false;
    int rc = parse_top(&p, obj, c);
    if (rc == 0)
        rc = parse_camera(&p, obj, c);
    if (rc == 0)
        rc = parse_galvo(&p, obj, c);
    if (rc == 0)
        rc = parse_gpio(&p, obj, c);
    if (rc == 0)
        rc = parse_sync(&p, obj, c, &order_given);
    if (rc == 0)
        rc = parse_small_sections(&p, obj, c);
    if (rc == 0)
        rc = parse_optics(&p, obj, c);
    if (rc == 0)
        rc = validate(&p, c, order_given);
    if (rc == 0)
        *out = *c;
    free(c);
    return rc;
}

int slfmd_config_load(const char *path, const slfmd_config *base, slfmd_config *out, slfmd_config_error *err)
{
    if (err)
        memset(err, 0, sizeof *err);
    char *text;
    size_t len;
    if (slfm_read_file(path, 1 << 20, &text, &len) < 0) {
        if (err)
            snprintf(err->message, sizeof err->message, "%s", slfm_error());
        return -1;
    }
    json_t *obj;
    int rc = slfm_json_parse_object(text, len, path, &obj);
    free(text);
    if (rc < 0) {
        if (err)
            snprintf(err->message, sizeof err->message, "%s", slfm_error());
        return -1;
    }
    const char *slash = strrchr(path, '/');
    rc = slfmd_config_from_json(obj, base, slash ? slash + 1 : path, out, err);
    json_decref(obj);
    return rc;
}

static void merge(json_t *dst, const json_t *patch)
{
    const char *key;
    json_t *v;
    json_object_foreach((json_t *)patch, key, v) {
        json_t *d = json_object_get(dst, key);
        if (json_is_object(v) && json_is_object(d))
            merge(d, v);
        else
            json_object_set(dst, key, v);
    }
}

int slfmd_config_patch(const slfmd_config *c, const json_t *patch, const char *source, slfmd_config *out,
                       slfmd_config_error *err)
{
    if (!json_is_object(patch)) {
        pctx p = {source, err};
        return fail(&p, "", "expected a JSON object");
    }
    /* Unknown fields are reported against the patch itself (a merge would hide nothing, but the
     * message should name what the client sent). */
    json_t *whole = slfmd_config_to_json(c);
    if (!whole) {
        pctx p = {source, err};
        return fail(&p, "", "out of memory");
    }
    /* A patch that sets step_volts without a table asks for the derived table again. */
    const json_t *pg = json_object_get(patch, "galvo");
    bool rederive = json_is_object(pg) && json_object_get(pg, "step_volts") && !json_object_get(pg, "table_volts");
    merge(whole, patch);
    /* The order is the base's unless the patch gives one (so a patch that changes the scan size
     * gets the new size's default order instead of an error about the old one). */
    const json_t *psync = json_object_get(patch, "sync");
    if (!(json_is_object(psync) && json_object_get(psync, "order")))
        json_object_del(json_object_get(whole, "sync"), "order");
    slfmd_config base = *c;
    if (rederive) {
        json_object_del(json_object_get(whole, "galvo"), "table_volts");
        base.galvo.table_explicit = false;
    }
    int rc = slfmd_config_from_json(whole, &base, source, out, err);
    json_decref(whole);
    return rc;
}

json_t *slfmd_config_to_json(const slfmd_config *c)
{
    json_t *table = json_array();
    for (int t = 0; t < c->galvo.entries; t++)
        json_array_append_new(table, json_pack("[f,f]", c->galvo.table[t].x_volts, c->galvo.table[t].y_volts));
    json_t *order = json_array();
    int phases = c->optics.scan * c->optics.scan;
    for (int t = 0; t < phases && t < SCAN_MAX_PHASES; t++)
        json_array_append_new(order, json_integer(c->sync.order[t]));
    char listen[96];
    bool v6 = strchr(c->listen_address, ':') != NULL;
    snprintf(listen, sizeof listen, "%s%s%s:%u", v6 ? "[" : "", c->listen_address, v6 ? "]" : "", c->listen_port);
    char *optics_text = slfm_optics_to_json(&c->optics);
    json_t *optics = optics_text ? json_loads(optics_text, 0, NULL) : NULL;
    free(optics_text);
    json_t *o = json_pack(
        "{s:s, s:s, s:s,"
        " s:{s:s, s:I, s:I, s:I, s:I, s:s, s:f, s:f, s:s, s:I, s:I},"
        " s:{s:s, s:f, s:I},"
        " s:{s:s, s:i, s:i, s:b, s:b},"
        " s:{s:s, s:o, s:f, s:f, s:f},"
        " s:{s:I},"
        " s:{s:b, s:s, s:I, s:b},"
        " s:{s:s, s:i, s:s, s:f},"
        " s:{s:s, s:s, s:b, s:b, s:s, s:b, s:b, s:i, s:I, s:I},"
        " s:o,"
        " s:{s:I, s:I, s:I, s:I, s:s, s:f, s:s, s:I, s:I, s:f, s:f, s:I},"
        " s:{s:I}}",
        "state_dir", c->state_dir, "listen", listen, "log_level", slfmd_log_level_name(c->log_level),
        "camera", "address", c->camera.address, "x", (json_int_t)c->camera.x, "y", (json_int_t)c->camera.y, "width",
        (json_int_t)c->camera.width, "height", (json_int_t)c->camera.height, "pixel_format",
        slfm_pixel_format_name(c->camera.format), "exposure_us", c->camera.exposure_us, "frame_rate_hz",
        c->camera.frame_rate_hz, "trigger_line", c->camera.trigger_line, "frame_timeout_ms",
        (json_int_t)c->camera.frame_timeout_ms, "queue_slots", (json_int_t)c->camera.queue_slots,
        "galvo", "address", c->galvo.address, "step_volts", c->galvo.step_volts, "poll_ms", (json_int_t)c->galvo.poll_ms,
        "gpio", "chip", c->gpio.chip, "trigger_line", c->gpio.trigger_line, "exposure_line", c->gpio.exposure_line,
        "trigger_active_low", c->gpio.trigger_active_low, "exposure_active_low", c->gpio.exposure_active_low,
        "sync", "master", scan_master_name(c->sync.master), "order", order, "jitter_us", c->sync.jitter_us,
        "max_latency_ms", c->sync.max_latency_ms, "trigger_margin_us", c->sync.trigger_margin_us,
        "ring", "bytes", (json_int_t)c->ring.bytes,
        "recorder", "enabled", c->recorder.enabled, "policy", recorder_policy_name(c->recorder.policy),
        "rotate_bytes", (json_int_t)c->recorder.rotate_bytes, "volumes", c->recorder.volumes,
        "acquisition", "default_mode", slfmd_mode_name(c->acquisition.default_mode), "rl_iterations",
        c->acquisition.rl_iterations, "modes_table", c->acquisition.modes_table, "auto_target_ms_ssim",
        c->acquisition.auto_target_ms_ssim,
        "pipeline", "motion", c->pipeline.motion, "twnet_model", c->pipeline.twnet_model, "twnet_flow",
        c->pipeline.twnet_flow, "predao",
        c->pipeline.predao, "serenet_model", c->pipeline.serenet_model, "serenet_allow_untrained",
        c->pipeline.serenet_allow_untrained, "serenet_bf16", c->pipeline.serenet_bf16, "serenet_depth_margin",
        c->pipeline.serenet_depth_margin, "items",
        (json_int_t)c->pipeline.items,
        "retain_volumes", (json_int_t)c->pipeline.retain_volumes,
        "optics", optics ? optics : json_object(),
        "sim", "sensor_width", (json_int_t)c->sim.sensor_width, "sensor_height", (json_int_t)c->sim.sensor_height,
        "raw_id_bits", (json_int_t)c->sim.raw_id_bits, "first_raw_id", (json_int_t)c->sim.first_raw_id, "source",
        c->sim.source, "galvo_settle_us", c->sim.galvo_settle_us, "sample", c->sim.sample, "seed",
        (json_int_t)c->sim.seed, "lenslets", (json_int_t)c->sim.lenslets, "photons", c->sim.photons, "motion_px",
        c->sim.motion_px, "cycles", (json_int_t)c->sim.cycles,
        "watchdog", "stall_ms", (json_int_t)c->watchdog.stall_ms);
    if (o && c->pipeline.have_lenslet_grid)
        json_object_set_new(json_object_get(o, "pipeline"), "lenslet_grid",
                            slfm_lenslet_grid_to_json(&c->pipeline.lenslet_grid));
    if (o && c->galvo.table_explicit)
        json_object_set(json_object_get(o, "galvo"), "table_volts", table);
    json_decref(table);
    return o;
}

bool slfmd_config_devices_differ(const slfmd_config *a, const slfmd_config *b)
{
    return memcmp(&a->camera, &b->camera, sizeof a->camera) != 0 || memcmp(&a->galvo, &b->galvo, sizeof a->galvo) != 0 ||
           memcmp(&a->gpio, &b->gpio, sizeof a->gpio) != 0 || memcmp(&a->sync, &b->sync, sizeof a->sync) != 0 ||
           a->ring.bytes != b->ring.bytes || memcmp(&a->sim, &b->sim, sizeof a->sim) != 0 ||
           !slfm_optics_equal(&a->optics, &b->optics);
}

bool slfmd_config_restart_differs(const slfmd_config *a, const slfmd_config *b)
{
    return strcmp(a->state_dir, b->state_dir) != 0 || strcmp(a->listen_address, b->listen_address) != 0 ||
           a->listen_port != b->listen_port;
}

uint64_t slfmd_config_period_ns(const slfmd_config *c) { return (uint64_t)llround(1e9 / c->camera.frame_rate_hz); }
