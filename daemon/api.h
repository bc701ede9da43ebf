/* The operations slfmd's HTTP layer needs from the daemon core: the contract between them.
 *
 * The core (devices, ring, pipeline, recorder: issue 7) implements an slfmd_api: a table of function
 * pointers and a ctx. The HTTP server (daemon/http.h) calls them; daemon/api_mock.c implements them
 * with a simulated rig so the HTTP stack, the Python client and the browser test run on their own.
 *
 * Threading. Every operation may be called concurrently from several HTTP worker threads, so each
 * must be thread-safe. Every operation must return promptly (bounded CPU work, no waiting on the
 * acquisition, a device, a lock held across I/O, or the disk): the HTTP threads serve every client,
 * and a blocked call stalls them all. Long work (acquisition start-up, reconstruction of an upload)
 * is started and reported later through events and job status.
 *
 * Ownership. json_t results are new references the caller json_decref()s. Arguments are borrowed for
 * the duration of the call unless stated. Volumes and frames are immutable once published and
 * refcounted (slfmd_volume_ref/unref): the HTTP layer holds a reference while it streams one, so the
 * core may drop it from its own retention at any time.
 *
 * Errors. Operations that can fail return 0 or -1 and fill an slfmd_api_error whose kind maps to the
 * HTTP status (400, 404, 409, 422, 503, 500) and whose code/message/field are sent to the client as
 * {"error": {"code", "message", "field"}}.
 */
#ifndef SLFM_DAEMON_API_H
#define SLFM_DAEMON_API_H

#include <jansson.h>
#include <stdatomic.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

/* ---------------------------------------------------------------------------------------------- */
/* Errors                                                                                          */

typedef enum {
    SLFMD_ERR_INVALID = 0,   /* 400: the request is malformed or a value is out of range */
    SLFMD_ERR_NOT_FOUND,     /* 404: no such volume / job / frame yet */
    SLFMD_ERR_CONFLICT,      /* 409: not possible in the current state (already acquiring, busy) */
    SLFMD_ERR_UNPROCESSABLE, /* 422: well-formed but rejected by validation (config field errors) */
    SLFMD_ERR_UNAVAILABLE,   /* 503: temporarily unable (queue full, device not ready) */
    SLFMD_ERR_INTERNAL,      /* 500 */
} slfmd_err_kind;

typedef struct {
    slfmd_err_kind kind;
    char code[48];       /* machine-readable, snake_case: "invalid_config", "already_acquiring" */
    char message[256];   /* one line for a person, naming the field and value */
    char field[128];     /* dotted path of the offending field ("acquisition.rl_iterations"), or "" */
} slfmd_api_error;

/* Fills *err (if non-NULL) and returns -1. */
int slfmd_api_fail(slfmd_api_error *err, slfmd_err_kind kind, const char *code, const char *field,
                   const char *fmt, ...) __attribute__((format(printf, 5, 6)));

/* ---------------------------------------------------------------------------------------------- */
/* Immutable refcounted objects                                                                    */

/* A reconstructed volume: float32, C order [nz][ny][nx] (Z slowest), finite values. */
typedef struct slfmd_volume {
    uint64_t id;            /* > 0, strictly increasing in publication order */
    int nz, ny, nx;
    double voxel_um[3];     /* z, y, x voxel sizes in micrometres */
    char mode[16];          /* "serenet", "rl", or another mode name from the modes table */
    double created_unix_s;  /* wall-clock time of publication (CLOCK_REALTIME) */
    double latency_ms;      /* acquisition of the cycle's last frame -> publication */
    float *data;            /* nz*ny*nx values, owned by the volume */
    json_t *metadata;       /* object: anything else (optics preset, frame ids, rl_iterations,
                               job id, sim ground truth); owned by the volume, never modified */
    atomic_int refs;
} slfmd_volume;

/* Allocates a volume with refs = 1 and zeroed data; metadata may be NULL (an empty object is used;
 * otherwise the reference is stolen). NULL on allocation failure. */
slfmd_volume *slfmd_volume_new(uint64_t id, int nz, int ny, int nx, const double voxel_um[3],
                               const char *mode, json_t *metadata);
slfmd_volume *slfmd_volume_ref(slfmd_volume *v);   /* returns v; v may be NULL */
void slfmd_volume_unref(slfmd_volume *v);         /* frees at zero; v may be NULL */

/* A camera frame for the preview: uint16, row-major [height][width]. */
typedef struct slfmd_frame {
    uint64_t id;            /* camera frame id (unwrapped) */
    int scan_index;         /* 0..8, -1 if unscanned */
    int height, width;
    double timestamp_unix_s;
    uint16_t *pixels;       /* owned by the frame */
    atomic_int refs;
} slfmd_frame;

slfmd_frame *slfmd_frame_new(uint64_t id, int height, int width);
slfmd_frame *slfmd_frame_ref(slfmd_frame *f);
void slfmd_frame_unref(slfmd_frame *f);

/* An uploaded light field, decoded to float32 [pages][height][width]. Ownership passes to the core
 * on a successful reconstruct_submit (it frees with slfmd_stack_free); on failure the caller frees. */
typedef enum {
    SLFMD_STACK_AUTO = 0,  /* the core decides from the page count (9 pages = raw frames) */
    SLFMD_STACK_VIEWS,     /* realigned views, one page per view (page = u*nnum + v, see views.h) */
    SLFMD_STACK_FRAMES,    /* the 9 raw frames of one 3x3 scan cycle, in acquisition order */
} slfmd_stack_kind;

typedef struct {
    slfmd_stack_kind kind;
    int pages, height, width;
    float *data;           /* malloc'd, finite values (the HTTP layer rejects NaN/Inf) */
    json_t *metadata;      /* page 0's ImageDescription if it was a JSON object, else NULL; owned */
} slfmd_stack;

void slfmd_stack_free(slfmd_stack *s);   /* frees data and metadata, not s itself */

/* ---------------------------------------------------------------------------------------------- */
/* Requests                                                                                        */

typedef enum {
    SLFMD_MODE_SERENET = 0,  /* fast: SeReNet inference */
    SLFMD_MODE_RL,           /* accurate: Richardson-Lucy (iterative tomography) */
    SLFMD_MODE_BOTH,         /* both per cycle: two volumes, one per mode */
    SLFMD_MODE_AUTO,         /* issue 9: fastest mode meeting the configured quality target */
} slfmd_mode;

const char *slfmd_mode_name(slfmd_mode m);         /* "serenet", "rl", "both", "auto" */
int slfmd_mode_parse(const char *name, slfmd_mode *out);  /* 0 or -1 */

typedef struct {
    slfmd_mode mode;
    int rl_iterations;      /* 1..1000; 0 = the configured default */
    uint64_t frames;        /* stop after this many camera frames; 0 = no limit */
    double duration_s;      /* stop after this long; 0 = no limit (at most one of frames/duration) */
    bool record;            /* recorder on for this acquisition */
} slfmd_acquisition_request;

typedef struct {
    slfmd_mode mode;        /* SERENET, RL or BOTH */
    int rl_iterations;      /* 0 = configured default */
} slfmd_reconstruct_request;

typedef enum {
    SLFMD_JOB_QUEUED = 0,
    SLFMD_JOB_RUNNING,
    SLFMD_JOB_DONE,
    SLFMD_JOB_FAILED,
} slfmd_job_state;

const char *slfmd_job_state_name(slfmd_job_state s);  /* "queued", "running", "done", "failed" */

typedef struct {
    uint64_t id;
    slfmd_job_state state;
    uint64_t volume_ids[2];  /* when done: the published volume(s), 0 = none (BOTH gives two) */
    char message[256];       /* when failed: why */
} slfmd_job_info;

/* ---------------------------------------------------------------------------------------------- */
/* Events                                                                                          */

typedef enum {
    SLFMD_EVENT_VOLUME_READY = 0,  /* data: {"id", "mode", "shape": [nz,ny,nx], "latency_ms",
                                      "created", "job" (optional)} */
    SLFMD_EVENT_STATE_CHANGE,      /* data: {"from", "to", "reason"} */
    SLFMD_EVENT_ERROR,             /* data: {"code", "message", "source"} */
} slfmd_event_type;

#define SLFMD_EVENT_TYPE_COUNT 3

const char *slfmd_event_name(slfmd_event_type t);  /* "volume-ready", "state-change", "error" */

/* Called by the core from any of its threads. Must return promptly and never block (the HTTP layer
 * serialises `data` and queues it). `data` is borrowed for the duration of the call. */
typedef void (*slfmd_event_fn)(void *user, slfmd_event_type type, const json_t *data);

/* ---------------------------------------------------------------------------------------------- */
/* Metrics                                                                                         */

/* The HTTP layer's Prometheus text builder; the core's metrics() callback writes into it through the
 * functions below (implemented in daemon/http_metrics.c). Names follow Prometheus rules
 * ([a-zA-Z_:][a-zA-Z0-9_:]*); labels are a preformatted label list without braces
 * ("stage=\"realign\"") or NULL. Samples of one family may come in any order: they are grouped. */
typedef struct slfmd_metrics_sink slfmd_metrics_sink;

void slfmd_metric_counter(slfmd_metrics_sink *s, const char *name, const char *help,
                          const char *labels, double value);
void slfmd_metric_gauge(slfmd_metrics_sink *s, const char *name, const char *help,
                        const char *labels, double value);
/* nbuckets upper bounds (ascending, excluding +Inf) with per-bucket (non-cumulative) counts; counts has
 * nbuckets + 1 entries, the last being the overflow (+Inf) bucket. sum in the metric's unit. */
void slfmd_metric_histogram(slfmd_metrics_sink *s, const char *name, const char *help,
                            const char *labels, const double *upper_bounds, const uint64_t *counts,
                            int nbuckets, double sum);

/* ---------------------------------------------------------------------------------------------- */
/* The operations                                                                                   */

typedef struct slfmd_api {
    void *ctx;

    /* {"state": "idle"|"starting"|"acquiring"|"stopping"|"error", "devices": {...}, "counters": {...},
     *  "ring": {"capacity_bytes", "slots", "fill", "max_fill"}, "latency_ms": {stage: {"p50","p99",
     *  "mean","count"}}, "mode", "last_volume_id", "uptime_s", "version", "optics_preset", ...}.
     * docs/http-api.md lists the required fields; extra fields are allowed. NULL only on OOM. */
    json_t *(*status)(void *ctx);

    /* The running configuration as a JSON object. */
    json_t *(*config_get)(void *ctx);
    /* Validates `patch` (an object: present fields replace, absent fields keep their value) as a whole
     * and applies it atomically, or changes nothing and fails with kind UNPROCESSABLE (a field-level
     * error: err->field is the dotted path) or CONFLICT (not changeable while acquiring). On success
     * *applied (if non-NULL) receives the new configuration (new reference). */
    int (*config_put)(void *ctx, const json_t *patch, json_t **applied, slfmd_api_error *err);

    /* Starts an acquisition; returns once it is under way or failed to start (device start-up happens
     * asynchronously: the state goes idle -> starting -> acquiring via state-change events).
     * CONFLICT if one is running. */
    int (*acquisition_start)(void *ctx, const slfmd_acquisition_request *req, slfmd_api_error *err);
    /* Requests a stop; returns at once (the state goes to stopping, then idle). CONFLICT if idle. */
    int (*acquisition_stop)(void *ctx, slfmd_api_error *err);

    /* Up to `max` retained volumes with id > since_id, oldest first, as new references in out[].
     * Returns the count. */
    size_t (*volumes_since)(void *ctx, uint64_t since_id, slfmd_volume **out, size_t max);
    /* A new reference to volume `id`, or NULL if unknown or no longer retained. */
    slfmd_volume *(*volume_get)(void *ctx, uint64_t id);
    /* The newest volume (new reference), or NULL if none yet. */
    slfmd_volume *(*volume_latest)(void *ctx);

    /* The newest camera frame (new reference), or NULL if none yet. */
    slfmd_frame *(*frame_latest)(void *ctx);

    /* Queues the reconstruction of an uploaded light field through the live pipeline's stages. On
     * success takes ownership of *stack (the caller must not touch it again) and sets *job_id.
     * INVALID if the stack does not fit the configured optics, UNAVAILABLE if the queue is full. */
    int (*reconstruct_submit)(void *ctx, slfmd_stack *stack, const slfmd_reconstruct_request *req,
                              uint64_t *job_id, slfmd_api_error *err);
    /* Job status; NOT_FOUND for unknown or expired jobs. */
    int (*job_get)(void *ctx, uint64_t job_id, slfmd_job_info *out, slfmd_api_error *err);

    /* Registers fn for every event; returns a subscription id >= 0, or -1. After unsubscribe returns,
     * fn is never called again for that id (unsubscribe may wait for a call in progress, so it is only
     * called at server start-up and shutdown, never from a request). */
    int (*subscribe)(void *ctx, slfmd_event_fn fn, void *user);
    void (*unsubscribe)(void *ctx, int subscription);

    /* Writes the core's metric families into the sink (counters, gauges, latency histograms). */
    void (*metrics)(void *ctx, slfmd_metrics_sink *sink);

    /* The speed/accuracy table (issue 9): {"modes": [{"name", "label", "latency_ms", "quality": {...}},
     * ...], "auto": {...}}. May be NULL (the route then answers 404 not_available). */
    json_t *(*modes)(void *ctx);
} slfmd_api;

#endif
