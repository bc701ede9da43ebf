/* slfmd's configuration: one JSON file (/etc/slfmd/slfmd.json), every field optional with a default,
 * validated as a whole with field-level errors ("slfmd.json: camera.exposure_us: 120000 does not fit
 * the frame period of 10000 us at 100 fps"). The same parser validates HTTP PUT /config patches
 * (merged onto the running configuration first) and SIGHUP reloads, so a rejected configuration never
 * replaces the running one. docs/slfmd.md has the field reference.
 */
#ifndef SLFM_DAEMON_CONFIG_H
#define SLFM_DAEMON_CONFIG_H

#include "daemon/api.h"
#include "daemon/log.h"
#include "daemon/scan_sync.h"
#include "drivers/camera.h"
#include "drivers/galvo.h"
#include "recon/lenslet_grid.h"
#include "recon/optics.h"

#include <jansson.h>
#include <stdbool.h>
#include <stdint.h>

#define SLFMD_PATH_MAX 1024

typedef enum { RECORDER_POLICY_STOP = 0, RECORDER_POLICY_DROP_CYCLES = 1 } recorder_policy;
const char *recorder_policy_name(recorder_policy p); /* "stop", "drop-cycles" */

typedef struct {
    char state_dir[SLFMD_PATH_MAX]; /* "" = $STATE_DIRECTORY, else /var/lib/slfmd */
    char listen_address[64];        /* numeric IPv4/IPv6 */
    unsigned listen_port;           /* 0 = ephemeral (tests) */
    slfmd_log_level log_level;

    struct {
        char address[128];          /* drivers/camera.h addresses: "sim", "fake:1", "gige:<ip>", ... */
        uint32_t x, y, width, height; /* ROI; width/height 0 = full sensor */
        slfm_pixel_format format;
        double exposure_us;
        double frame_rate_hz;       /* camera master: the free-run rate; external master: the trigger rate */
        char trigger_line[16];      /* external master: the camera's trigger input */
        uint32_t frame_timeout_ms;  /* no frame for this long while acquiring: error state (camera_timeout) */
        uint32_t queue_slots;       /* slots kept queued in the camera */
    } camera;

    struct {
        char address[128];          /* "sim[:name]" or "usb:<vid>:<pid>[:<serial>]" */
        int entries;                /* = scan phases (9) */
        slfm_galvo_point table[SCAN_MAX_PHASES]; /* entry t's position, volts; acquisition order */
        bool table_explicit;        /* table given in the configuration; else derived from step_volts */
        double step_volts;          /* derived table: phase (i, j) at ((j-1) step, (i-1) step) */
        uint32_t poll_ms;           /* status poll that verifies the scan (0: never verified) */
    } galvo;

    struct {
        char chip[64];              /* "fake" (simulated lines) or a gpiochip name/path */
        int trigger_line, exposure_line; /* -1: not wired */
        bool trigger_active_low, exposure_active_low;
    } gpio;

    struct {
        scan_master master;
        int order[SCAN_MAX_PHASES]; /* order[t]: scan phase of table entry t */
        double jitter_us;           /* 0: a quarter period */
        double max_latency_ms;      /* 0: delivery latency not checked */
        double trigger_margin_us;   /* external master: trigger held for exposure + margin */
    } sync;

    struct {
        uint64_t bytes;             /* memory for camera slots */
    } ring;

    struct {
        bool enabled;               /* default for acquisitions that do not say */
        recorder_policy policy;
        uint64_t rotate_bytes;      /* raw files are closed and a new one begun at this size */
        bool volumes;               /* also write published volumes */
    } recorder;

    struct {
        slfmd_mode default_mode;
        int rl_iterations;
        char modes_table[SLFMD_PATH_MAX]; /* speed/accuracy table for "auto" (daemon/model_files.h) */
        double auto_target_ms_ssim;       /* the quality "auto" must meet (MS-SSIM against ground truth) */
    } acquisition;

    struct {
        char motion[16];            /* "auto" (TW-Net if a model is set, else classic TW), "off", "tw", "twnet",
                                     * "adaptive" (r per pixel from the view, recon/motion_adaptive.h),
                                     * "compensate" (recon/motion_compensated.h), "flow" (recon/motion_flow.h) */
        char twnet_model[SLFMD_PATH_MAX];
        bool twnet_flow;            /* TW-Net fuses the flow-compensated view (slfm_motion_config.twnet_flow) */
        bool predao;
        char serenet_model[SLFMD_PATH_MAX];
        bool serenet_allow_untrained; /* run a model not marked trained (its volumes say so): tests */
        bool serenet_bf16;          /* bfloat16 convolutions (recon/conv3d_bf16.h; needs AVX-512 BF16) */
        int serenet_depth_margin;   /* planes computed beyond each end of the depth range and cropped
                                       (slfm_serenet_options.depth_margin; 0: the published network) */
        bool have_lenslet_grid;     /* a calibrated grid (else the integer grid of the frame) */
        slfm_lenslet_grid lenslet_grid;
        uint32_t items;             /* cycles in flight through the pipeline (its back-pressure) */
        uint32_t retain_volumes;    /* volumes kept for the HTTP API */
    } pipeline;

    slfm_optics optics;

    struct {
        uint32_t sensor_width, sensor_height;
        unsigned raw_id_bits;
        uint64_t first_raw_id;
        char source[16];            /* "pattern" (drivers/test_pattern.h) or "lightfield" (sim/) */
        double galvo_settle_us;
        /* lightfield: */
        char sample[16];            /* beads, bubbles, tubes, bubtub */
        uint64_t seed;
        uint32_t lenslets;          /* field of lenslets x lenslets; the sensor is lenslets * nnum square */
        double photons;             /* expected photo-electrons at the bright quantile */
        double motion_px;           /* peak sample displacement during a scan cycle, volume pixels */
        uint32_t cycles;            /* measured scan cycles the camera cycles through */
    } sim;

    struct {
        uint32_t stall_ms;          /* a thread silent for longer stops the watchdog pings */
    } watchdog;
} slfmd_config;

/* Where a configuration problem is: a dotted field path and a one-line message that names the
 * source, the field and the value. */
typedef struct {
    char field[128];
    char message[512];
} slfmd_config_error;

/* The built-in defaults (a real rig: camera "gige:..." must be configured). */
void slfmd_config_default(slfmd_config *c);
/* The shipped defaults of `slfmd --sim`: simulated camera, galvo and lines. */
void slfmd_config_default_sim(slfmd_config *c);

/* Parses a whole configuration object over `base` (absent fields keep base's values). Unknown fields,
 * wrong types and out-of-range values fail naming the field. source: for messages ("slfmd.json"). */
int slfmd_config_from_json(const json_t *obj, const slfmd_config *base, const char *source, slfmd_config *out,
                           slfmd_config_error *err);
/* Reads and parses a file (errors name the file, line and column for JSON syntax). */
int slfmd_config_load(const char *path, const slfmd_config *base, slfmd_config *out, slfmd_config_error *err);
/* Merges `patch` (objects recursively, other values replace) onto c's JSON and parses the result. */
int slfmd_config_patch(const slfmd_config *c, const json_t *patch, const char *source, slfmd_config *out,
                       slfmd_config_error *err);
/* Every field as JSON (new reference). */
json_t *slfmd_config_to_json(const slfmd_config *c);

/* True if the two differ in anything that needs the devices reopened/reconfigured, the ring
 * reallocated, or a restart (state_dir, listen). */
bool slfmd_config_devices_differ(const slfmd_config *a, const slfmd_config *b);
bool slfmd_config_restart_differs(const slfmd_config *a, const slfmd_config *b);

/* Parses "ADDR:PORT", "[v6]:PORT" or "PORT" into address/port (fails naming the text). */
int slfmd_parse_listen(const char *text, char *address, size_t cap, unsigned *port);

/* Frame period (ns) implied by the camera settings. */
uint64_t slfmd_config_period_ns(const slfmd_config *c);

#endif
