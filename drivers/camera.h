/* The camera interface: one small vtable with a real backend (Aravis 0.8: GigE Vision, USB3 Vision
 * and Aravis's in-process Fake camera, drivers/camera_aravis.c) and a simulated one
 * (drivers/camera_sim.c).
 *
 * Buffers. The camera never allocates image memory: the caller hands it slots (its ring buffer's
 * preallocated memory) with slfm_camera_queue_slot(), and gets every slot back exactly once from
 * slfm_camera_next_frame(), filled (a frame, with whatever status the transfer ended in) or, after
 * slfm_camera_stop(), unfilled (status SLFM_FRAME_UNUSED). A slot belongs to the camera from queue
 * until it comes back; the caller must not touch it in between.
 *
 * Ids. frame->raw_id is the id the camera sent (16 bits for GigE Vision 1.x block ids, which skip 0
 * on wrap; 64 bits for USB3 Vision); frame->id is the same sequence unwrapped to 64 bits
 * (drivers/frame_id.h), so lost frames appear as gaps (frame->ids_skipped) and repeats as
 * duplicates, across any number of wraps.
 *
 * Time. camera_timestamp_ns is the camera's own clock (device ticks converted to ns by the backend;
 * epoch is the camera's). host_monotonic_ns / host_realtime_ns are CLOCK_MONOTONIC / CLOCK_REALTIME
 * read by the driver when the transfer of the frame completed.
 *
 * Counters (slfm_camera_counters) are monotonic for the life of the camera object: nothing resets
 * them, not even stop/start.
 *
 * Threads. Control calls (configure, start, stop, close) come from one thread at a time.
 * next_frame() is called by one consumer thread at a time; stop() may be called from another thread
 * while it waits (the wait then ends within ~20 ms, possibly returning 0). A consumer drains after a
 * stop by calling next_frame() until a call made after stop() returned gives 0. queue_slot(), software_trigger(), counters() and
 * info() may be called from any thread at any time between open and close.
 *
 * Errors: functions return 0 or -1 with a one-line message from slfm_error() (recon/error.h) that
 * names the camera and what failed.
 */
#ifndef SLFM_DRIVERS_CAMERA_H
#define SLFM_DRIVERS_CAMERA_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef enum {
    SLFM_PIXEL_MONO8,  /* 1 byte per pixel */
    SLFM_PIXEL_MONO12, /* 12 significant bits, unpacked: 2 bytes per pixel, little-endian, values 0..4095 */
    SLFM_PIXEL_MONO16, /* 2 bytes per pixel, little-endian */
} slfm_pixel_format;

const char *slfm_pixel_format_name(slfm_pixel_format f);          /* "Mono8", "Mono12", "Mono16" */
int slfm_pixel_format_parse(const char *name, slfm_pixel_format *out); /* -1 with a message if unknown */
size_t slfm_pixel_format_bytes(slfm_pixel_format f);              /* bytes per pixel */
uint32_t slfm_pixel_format_max(slfm_pixel_format f);              /* largest pixel value */

typedef enum {
    SLFM_TRIGGER_FREE_RUN, /* the camera exposes at config.frame_rate_hz */
    SLFM_TRIGGER_SOFTWARE, /* one frame per slfm_camera_software_trigger() */
    SLFM_TRIGGER_LINE,     /* one frame per rising edge on config.trigger_line (external master) */
} slfm_trigger_mode;

const char *slfm_trigger_mode_name(slfm_trigger_mode m); /* "free-run", "software", "line" */

typedef struct {
    /* Region of interest in sensor pixels. width == 0 or height == 0 means the full sensor. */
    uint32_t x, y, width, height;
    slfm_pixel_format format;
    double exposure_us;     /* > 0 */
    double frame_rate_hz;   /* free-run rate (> 0); in triggered modes an upper bound, 0 = camera's maximum */
    slfm_trigger_mode trigger;
    char trigger_line[16];  /* SLFM_TRIGGER_LINE: the camera's input, e.g. "Line0" */
} slfm_camera_config;

/* A sensible default: full sensor, Mono16, 10 ms exposure, 10 fps free-run, trigger line "Line0". */
void slfm_camera_config_default(slfm_camera_config *cfg);

/* What the camera is and what it actually applied (cameras round ROI, exposure and rate). */
typedef struct {
    char backend[16];       /* "aravis" or "sim" */
    char vendor[64], model[64], serial[64];
    char device_id[128];    /* the id or address it was opened by */
    char protocol[16];      /* "GigEVision", "USB3Vision", "Fake", "sim" */
    uint32_t sensor_width, sensor_height;
    unsigned raw_id_bits;   /* width of raw frame ids: 16 or 64 */
    /* Valid after a successful configure: */
    slfm_camera_config applied;
    size_t payload_bytes;   /* bytes one slot must hold */
} slfm_camera_info;

typedef enum {
    SLFM_FRAME_OK,              /* complete and intact */
    SLFM_FRAME_TIMEOUT,         /* the transfer did not complete in time (frame partially received) */
    SLFM_FRAME_MISSING_PACKETS, /* packets lost and not recovered by resend */
    SLFM_FRAME_WRONG_PACKET_ID, /* a packet of another frame arrived inside this one */
    SLFM_FRAME_SIZE_MISMATCH,   /* the image did not fit the slot, or was shorter than announced */
    SLFM_FRAME_ABORTED,         /* acquisition stopped while this frame was being received */
    SLFM_FRAME_FAILED,          /* any other transfer failure (Aravis CLEARED/FILLING/UNKNOWN, sim source error) */
    SLFM_FRAME_UNUSED,          /* not a frame: a slot handed back unfilled after stop() */
    SLFM_FRAME_STATUS_COUNT
} slfm_frame_status;

const char *slfm_frame_status_name(slfm_frame_status s); /* "ok", "timeout", "missing-packets", ... */

#define SLFM_FRAME_ID_UNKNOWN UINT64_MAX

typedef struct {
    /* The slot, exactly as queued. */
    void *data;
    size_t capacity;
    void *user;
    /* The image: `size` bytes at data, rows of width * bytes-per-pixel bytes without padding. */
    size_t size;
    uint32_t x, y, width, height;
    slfm_pixel_format format;
    slfm_frame_status status;
    uint64_t raw_id;               /* as sent by the camera */
    uint64_t id;                   /* unwrapped 64-bit id; SLFM_FRAME_ID_UNKNOWN for UNUSED slots */
    uint64_t ids_skipped;          /* ids missing between the previous frame and this one */
    bool id_duplicate;             /* same raw id as the previous frame */
    bool id_discontinuity;         /* the raw id went backwards (camera counter restarted) */
    uint64_t camera_timestamp_ns;  /* camera clock; 0 when the camera sent none */
    uint64_t host_monotonic_ns;    /* CLOCK_MONOTONIC when the transfer completed */
    uint64_t host_realtime_ns;     /* CLOCK_REALTIME at the same moment */
} slfm_frame;

typedef struct {
    uint64_t frames;                              /* frames returned (any status except UNUSED) */
    uint64_t by_status[SLFM_FRAME_STATUS_COUNT];  /* frames per status; [UNUSED] counts unfilled slots */
    uint64_t slots_queued;                        /* slots given to the camera */
    uint64_t underruns;                           /* a frame arrived while the camera held no free slot */
    uint64_t ids_missing;                         /* sum of ids_skipped */
    uint64_t ids_duplicated;
    uint64_t id_discontinuities;
    uint64_t wait_timeouts;                       /* next_frame() waits that ended without a frame */
    uint64_t software_triggers;                   /* triggers sent */
    uint64_t starts, stops;
    /* Transport statistics (GigE Vision; 0 elsewhere), accumulated over every acquisition. */
    uint64_t packets_received, packets_missing, packets_resent, resend_requests, bytes_received;
    /* Simulator only: triggers ignored because they arrived during an exposure (overlap), and frames
     * altered by fault injection. */
    uint64_t triggers_ignored, faults_injected;
    uint64_t ticks_late; /* simulator: free-run ticks skipped because the frame source was too slow */
} slfm_camera_counters;

typedef struct slfm_camera slfm_camera;

/* The backend vtable. A backend creates its state and calls slfm_camera_create(); the generic layer
 * (drivers/camera.c) validates arguments, tracks state, unwraps ids and keeps the counters. */
typedef struct {
    const char *name; /* "aravis", "sim" */
    /* Apply cfg (stopped camera); fill info->applied and info->payload_bytes. */
    int (*configure)(void *impl, const slfm_camera_config *cfg, slfm_camera_info *info);
    int (*start)(void *impl);
    /* Stop acquiring; afterwards wait_frame returns the remaining completed frames, then every
     * held slot with status UNUSED, then 0. */
    int (*stop)(void *impl);
    int (*queue_slot)(void *impl, void *data, size_t capacity, void *user);
    /* Stopped camera: hand every slot it holds back as UNUSED (through wait_frame). */
    void (*flush)(void *impl);
    /* 1: *out filled (slot, geometry, status, raw_id, timestamps); 0: nothing within timeout_ms;
     * -1: error. */
    int (*wait_frame)(void *impl, slfm_frame *out, int timeout_ms);
    int (*software_trigger)(void *impl);
    /* Adds the backend's monotonic transport counters (underruns, packets, sim counters). */
    void (*add_counters)(void *impl, slfm_camera_counters *c);
    void (*destroy)(void *impl);
} slfm_camera_ops;

/* For backends: wraps impl (owned; ops->destroy frees it). info: the identity fields. */
slfm_camera *slfm_camera_create(const slfm_camera_ops *ops, void *impl, const slfm_camera_info *info,
                                bool raw_id_zero_invalid);
/* For backend-specific functions: the ops and impl a camera was created with. */
const slfm_camera_ops *slfm_camera_ops_of(const slfm_camera *cam);
void *slfm_camera_impl_of(const slfm_camera *cam);

/* Opens a camera by address:
 *   "sim" or "sim:<name>"        the simulator with the built-in test pattern (drivers/camera_sim.h
 *                                gives full control: frame source, faults)
 *   "fake:<serial>" / "Fake_<n>" Aravis's in-process Fake camera (no network, no discovery)
 *   "gige:<ipv4>" / "<ipv4>"     a GigE Vision camera at that address (no broadcast discovery)
 *   "usb3:<guid>" / "usb3:<vendor>:<model>:<serial>"  a USB3 Vision camera
 * Never broadcasts GigE discovery. */
int slfm_camera_open(const char *address, slfm_camera **out);

const char *slfm_camera_name(const slfm_camera *cam); /* for messages: "GV01 (gige:127.0.0.1)" */
void slfm_camera_info_get(slfm_camera *cam, slfm_camera_info *out);

/* Stopped camera only. Values out of the camera's range are an error naming the field and range.
 * After a failed configure the camera counts as unconfigured (it may hold part of the settings). */
int slfm_camera_configure(slfm_camera *cam, const slfm_camera_config *cfg);
int slfm_camera_start(slfm_camera *cam);
int slfm_camera_stop(slfm_camera *cam);
bool slfm_camera_running(slfm_camera *cam);

/* capacity must be >= info.payload_bytes (after configure). */
int slfm_camera_queue_slot(slfm_camera *cam, void *data, size_t capacity, void *user);

/* 1: *out holds a frame or an UNUSED slot; 0: nothing arrived within timeout_ms (counted in
 * wait_timeouts while running), or the camera is stopped and has nothing more to hand back (it
 * returns at once then); -1: error. */
int slfm_camera_next_frame(slfm_camera *cam, slfm_frame *out, int timeout_ms);

/* Stopped camera only: slots queued after stop() (e.g. by a consumer racing the stop) are kept for
 * the next start; flush() hands them back too (as UNUSED, through next_frame). */
int slfm_camera_flush(slfm_camera *cam);

/* SLFM_TRIGGER_SOFTWARE only. */
int slfm_camera_software_trigger(slfm_camera *cam);

void slfm_camera_counters_get(slfm_camera *cam, slfm_camera_counters *out);

/* Stops if running and frees everything. Slots still held are not handed back: drain them with
 * stop() + next_frame() first if the memory is reused. NULL is fine. */
void slfm_camera_close(slfm_camera *cam);

#endif
