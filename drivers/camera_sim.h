/* The simulated camera: an slfm_camera whose frames come from a caller-supplied frame source at a
 * set rate (free-run), per software trigger, or per external line trigger (an edge injected by the
 * GPIO fake), with exactly known content and timing, and fault injection for tests.
 *
 * Timing model: a frame's exposure starts at its period tick (free-run) or when its trigger is
 * handled, lasts exposure_us, and the frame is delivered at exposure end. The exposure hook (the
 * "exposure active" output of a real camera) sees a rising edge at exposure start and a falling edge
 * at exposure end, both on CLOCK_MONOTONIC. A trigger that arrives while a frame is pending or being
 * exposed is ignored and counted (triggers_ignored), like a camera without trigger overlap. The
 * camera clock is CLOCK_MONOTONIC + camera_clock_offset_ns; camera_timestamp_ns is exposure start.
 *
 * Ids: raw ids are raw_id_bits wide (16: GigE Vision style, 0 skipped on wrap; 64: USB3 style),
 * starting at first_raw_id. Every exposure issues the next id, whether or not the frame reaches
 * the host (an underrun or a DROP fault leaves a gap in the ids, as on a real camera).
 *
 * Threads: one simulator thread per camera runs the timing and calls the frame source and the
 * exposure hook; the functions below may be called from any thread.
 */
#ifndef SLFM_DRIVERS_CAMERA_SIM_H
#define SLFM_DRIVERS_CAMERA_SIM_H

#include "drivers/camera.h"

#include <stdbool.h>
#include <stdint.h>

/* What the frame source is asked to produce. */
typedef struct {
    uint64_t id;                   /* the frame's 64-bit id (what an unwrapping host should see) */
    uint64_t raw_id;               /* the id as sent (raw_id_bits wide) */
    uint64_t camera_timestamp_ns;  /* exposure start, camera clock */
    uint64_t exposure_start_ns;    /* exposure start, CLOCK_MONOTONIC */
    uint64_t trigger_ns;           /* the trigger's CLOCK_MONOTONIC time; 0 in free-run */
    double exposure_us;
    uint32_t x, y, width, height;  /* the ROI */
    slfm_pixel_format format;
} slfm_frame_request;

/* Fills dst (width*height pixels of `format`, dst_size bytes available). Returns 0, or -1 (the frame
 * is delivered with status FAILED). Called from the simulator thread, never concurrently. */
typedef int (*slfm_frame_source_fn)(void *ctx, const slfm_frame_request *req, void *dst, size_t dst_size);

/* The camera's exposure-active output: active = true at exposure start, false at exposure end. */
typedef void (*slfm_exposure_hook_fn)(void *ctx, bool active, uint64_t monotonic_ns);

typedef struct {
    char name[64];                 /* device id "sim:<name>" */
    uint32_t sensor_width, sensor_height;  /* default 2048 x 2048 */
    unsigned raw_id_bits;          /* 16 (default) or 64 */
    uint64_t first_raw_id;         /* default 1 */
    int64_t camera_clock_offset_ns;/* default 1000 s, so camera and host clocks never look alike */
    double max_frame_rate_hz;      /* default 1000 */
    slfm_frame_source_fn source;   /* NULL: the built-in test pattern (drivers/test_pattern.h) */
    void *source_ctx;
    slfm_exposure_hook_fn exposure_hook; /* NULL: none (settable later) */
    void *exposure_ctx;
} slfm_camera_sim_options;

void slfm_camera_sim_options_default(slfm_camera_sim_options *opt);
int slfm_camera_sim_open(const slfm_camera_sim_options *opt, slfm_camera **out);

/* True if cam is a simulated camera. The functions below fail on any other camera. */
bool slfm_camera_is_sim(slfm_camera *cam);

int slfm_camera_sim_set_exposure_hook(slfm_camera *cam, slfm_exposure_hook_fn fn, void *ctx);

/* An external trigger edge at monotonic_ns (0: now), e.g. from the GPIO fake's trigger output.
 * Ignored (and counted) unless the camera acquires in SLFM_TRIGGER_LINE mode and is idle. */
int slfm_camera_sim_line_trigger(slfm_camera *cam, uint64_t monotonic_ns);

typedef enum {
    SLFM_SIM_FAULT_STALL,        /* stop delivering: the next `count` exposures do not happen at all
                                  * (count 0: until slfm_camera_sim_resume) */
    SLFM_SIM_FAULT_BAD_STATUS,   /* the next `count` frames arrive with `status` (content intact) */
    SLFM_SIM_FAULT_DROP,         /* the next `count` frames are exposed and numbered, never delivered */
    SLFM_SIM_FAULT_DUPLICATE_ID, /* the next `count` frames repeat the raw id of the frame before */
    SLFM_SIM_FAULT_LOST_DUPLICATE, /* both on the same frames: the next `count` frames repeat the raw id
                                    * of the frame before and are never delivered (the exposure happened:
                                    * a starved host's lost duplicate, invisible in the ids) */
} slfm_sim_fault;

/* Arms a fault; faults of different kinds combine. status: for BAD_STATUS (not OK, not UNUSED). */
int slfm_camera_sim_inject(slfm_camera *cam, slfm_sim_fault fault, uint32_t count, slfm_frame_status status);
/* Ends a STALL (of any remaining count) and clears all armed faults. */
int slfm_camera_sim_resume(slfm_camera *cam);

/* Frames exposed so far (= ids issued), for tests. */
uint64_t slfm_camera_sim_exposures(slfm_camera *cam);

#endif
