/* The Aravis 0.8 camera backend (see camera_aravis.h). */
#include "drivers/camera_aravis.h"

#include "drivers/clock.h"
#include "recon/error.h"

#include <arpa/inet.h>
#include <arv.h>
#include <errno.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

/* One caller slot wrapped in an ArvBuffer (its user data; freed by the buffer's destroy notify). */
typedef enum { SLOT_HELD, SLOT_HANDED_OUT } slot_state;

typedef struct aravis_camera aravis_camera;

typedef struct {
    aravis_camera *cam;
    void *data;
    size_t capacity;
    void *user;
    slot_state state;
    uint64_t mono_ns, real_ns; /* when the buffer was moved out of Aravis's output queue */
} aravis_slot;

/* Transport statistics of one stream (or the sum over finished streams). */
typedef struct {
    uint64_t underruns, packets_received, packets_missing, packets_resent, resend_requests, bytes;
} stream_stats;

struct aravis_camera {
    char name[200];
    ArvCamera *camera;
    ArvDevice *device; /* borrowed from camera */
    bool is_gv;
    slfm_camera_aravis_options opt;

    pthread_mutex_t lock;
    pthread_cond_t idle;       /* signalled when a consumer leaves wait_frame */
    pthread_cond_t arrived;    /* CLOCK_MONOTONIC; signalled when `ready` grows or on stop */
    ArvStream *stream;         /* non-NULL while acquiring */
    ArvStream *cb_stream;      /* the stream the callback drains; valid until its finalisation ends */
    bool stopping;
    int consumers;             /* threads inside wait_frame */
    GPtrArray *pending;        /* ArvBuffer * queued while stopped, pushed at start */
    GQueue ready;              /* ArvBuffer * completed, moved out of Aravis's output queue */
    GArray *leftover;          /* slfm_frame: UNUSED slots the stream dropped at stop */
    stream_stats finished;     /* statistics of streams already destroyed */
    slfm_camera_config cfg;
};

static const slfm_camera_ops aravis_ops;
static int aravis_stop(void *impl);

/* ---- helpers ---- */

static int fail_gerror(GError **err, const char *fmt, ...) SLFM_PRINTF(2, 3);

static int fail_gerror(GError **err, const char *fmt, ...)
{
    char what[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    slfm_fail("%s: %s", what, err && *err ? (*err)->message : "unknown Aravis error");
    if (err)
        g_clear_error(err);
    return -1;
}

static ArvPixelFormat to_arv_format(slfm_pixel_format f)
{
    switch (f) {
    case SLFM_PIXEL_MONO8: return ARV_PIXEL_FORMAT_MONO_8;
    case SLFM_PIXEL_MONO12: return ARV_PIXEL_FORMAT_MONO_12;
    case SLFM_PIXEL_MONO16: return ARV_PIXEL_FORMAT_MONO_16;
    }
    return ARV_PIXEL_FORMAT_MONO_16;
}

static bool from_arv_format(ArvPixelFormat f, slfm_pixel_format *out)
{
    if (f == ARV_PIXEL_FORMAT_MONO_8)
        *out = SLFM_PIXEL_MONO8;
    else if (f == ARV_PIXEL_FORMAT_MONO_12)
        *out = SLFM_PIXEL_MONO12;
    else if (f == ARV_PIXEL_FORMAT_MONO_16)
        *out = SLFM_PIXEL_MONO16;
    else
        return false;
    return true;
}

static slfm_frame_status from_arv_status(ArvBufferStatus s)
{
    switch (s) {
    case ARV_BUFFER_STATUS_SUCCESS: return SLFM_FRAME_OK;
    case ARV_BUFFER_STATUS_TIMEOUT: return SLFM_FRAME_TIMEOUT;
    case ARV_BUFFER_STATUS_MISSING_PACKETS: return SLFM_FRAME_MISSING_PACKETS;
    case ARV_BUFFER_STATUS_WRONG_PACKET_ID: return SLFM_FRAME_WRONG_PACKET_ID;
    case ARV_BUFFER_STATUS_SIZE_MISMATCH: return SLFM_FRAME_SIZE_MISMATCH;
    case ARV_BUFFER_STATUS_ABORTED: return SLFM_FRAME_ABORTED;
    default: return SLFM_FRAME_FAILED; /* CLEARED, FILLING, UNKNOWN */
    }
}

/* Reads the stream's transport counters by name (streams differ in which they have). */
static stream_stats read_stream_stats(ArvStream *stream)
{
    stream_stats st = {0};
    guint64 completed = 0, failures = 0, underruns = 0;
    arv_stream_get_statistics(stream, &completed, &failures, &underruns);
    st.underruns = underruns;
    guint n = arv_stream_get_n_infos(stream);
    for (guint i = 0; i < n; i++) {
        const char *name = arv_stream_get_info_name(stream, i);
        if (!name || arv_stream_get_info_type(stream, i) != G_TYPE_UINT64)
            continue;
        guint64 v = arv_stream_get_info_uint64(stream, i);
        if (strcmp(name, "n_received_packets") == 0)
            st.packets_received = v;
        else if (strcmp(name, "n_missing_packets") == 0)
            st.packets_missing = v;
        else if (strcmp(name, "n_resent_packets") == 0)
            st.packets_resent = v;
        else if (strcmp(name, "n_resend_requests") == 0)
            st.resend_requests = v;
        else if (strcmp(name, "n_transferred_bytes") == 0)
            st.bytes = v;
    }
    return st;
}

static void stats_add(stream_stats *a, const stream_stats *b)
{
    a->underruns += b->underruns;
    a->packets_received += b->packets_received;
    a->packets_missing += b->packets_missing;
    a->packets_resent += b->packets_resent;
    a->resend_requests += b->resend_requests;
    a->bytes += b->bytes;
}

/* ---- slots and the stream callback ---- */

/* The ArvBuffer's destroy notify. A slot destroyed while the camera still held it (the stream
 * dropped it unfilled at stop) goes back to the caller as UNUSED. */
static void slot_destroy(gpointer p)
{
    aravis_slot *slot = p;
    if (slot->state == SLOT_HELD) {
        aravis_camera *c = slot->cam;
        slfm_frame f;
        memset(&f, 0, sizeof f);
        f.data = slot->data;
        f.capacity = slot->capacity;
        f.user = slot->user;
        f.status = SLFM_FRAME_UNUSED;
        pthread_mutex_lock(&c->lock);
        g_array_append_val(c->leftover, f);
        pthread_mutex_unlock(&c->lock);
    }
    free(slot);
}

/* Moves every completed buffer from Aravis's output queue to ours, stamping the host clocks.
 * Called without c->lock (Aravis's queue has its own). */
static void move_completed(aravis_camera *c, ArvStream *stream)
{
    GQueue moved = G_QUEUE_INIT;
    ArvBuffer *b;
    while ((b = arv_stream_try_pop_buffer(stream)) != NULL) {
        aravis_slot *slot = (aravis_slot *)arv_buffer_get_user_data(b);
        slot->mono_ns = slfm_monotonic_ns();
        slot->real_ns = slfm_realtime_ns();
        g_queue_push_tail(&moved, b);
    }
    if (g_queue_is_empty(&moved))
        return;
    pthread_mutex_lock(&c->lock);
    while ((b = g_queue_pop_head(&moved)) != NULL)
        g_queue_push_tail(&c->ready, b);
    pthread_cond_broadcast(&c->arrived);
    pthread_mutex_unlock(&c->lock);
}

/* Aravis's stream thread, after it pushed a finished buffer to its output queue: move buffers
 * between queues, nothing else. The `buffer` argument is deliberately not touched: Aravis calls
 * this after the push, so another thread may already own that buffer. */
static void stream_callback(void *user_data, ArvStreamCallbackType type, ArvBuffer *buffer)
{
    (void)buffer;
    if (type != ARV_STREAM_CALLBACK_TYPE_BUFFER_DONE)
        return;
    aravis_camera *c = user_data;
    pthread_mutex_lock(&c->lock);
    ArvStream *stream = c->cb_stream;
    pthread_mutex_unlock(&c->lock);
    if (stream)
        move_completed(c, stream);
}

/* Turns a completed buffer into a frame and releases the ArvBuffer (not the slot memory). */
static void buffer_to_frame(aravis_camera *c, ArvBuffer *b, slfm_frame *f)
{
    aravis_slot *slot = (aravis_slot *)arv_buffer_get_user_data(b);
    memset(f, 0, sizeof *f);
    f->data = slot->data;
    f->capacity = slot->capacity;
    f->user = slot->user;
    f->status = from_arv_status(arv_buffer_get_status(b));
    f->raw_id = arv_buffer_get_frame_id(b);
    f->camera_timestamp_ns = arv_buffer_get_timestamp(b);
    f->host_monotonic_ns = slot->mono_ns;
    f->host_realtime_ns = slot->real_ns;
    f->x = c->cfg.x;
    f->y = c->cfg.y;
    f->width = c->cfg.width;
    f->height = c->cfg.height;
    f->format = c->cfg.format;
    /* Only a complete image buffer has trustworthy part metadata (a frame whose leader was lost has
     * none, and Aravis warns when asked): others keep the configured geometry. */
    if (arv_buffer_get_status(b) == ARV_BUFFER_STATUS_SUCCESS &&
        arv_buffer_get_payload_type(b) == ARV_BUFFER_PAYLOAD_TYPE_IMAGE && arv_buffer_get_n_parts(b) > 0) {
        gint x = 0, y = 0, w = 0, h = 0;
        arv_buffer_get_image_region(b, &x, &y, &w, &h);
        if (w > 0 && h > 0) {
            f->x = (uint32_t)x;
            f->y = (uint32_t)y;
            f->width = (uint32_t)w;
            f->height = (uint32_t)h;
        }
        slfm_pixel_format pf;
        if (from_arv_format(arv_buffer_get_image_pixel_format(b), &pf))
            f->format = pf;
    }
    f->size = (size_t)f->width * f->height * slfm_pixel_format_bytes(f->format);
    if (f->size > f->capacity) { /* the camera changed geometry under us: never report bytes we lack */
        f->size = f->capacity;
        if (f->status == SLFM_FRAME_OK)
            f->status = SLFM_FRAME_SIZE_MISMATCH;
    }
    slot->state = SLOT_HANDED_OUT;
    g_object_unref(b);
}

/* ---- ops ---- */

static int check_range(const char *cam, const char *field, double v, double lo, double hi)
{
    if (lo < hi && (v < lo || v > hi))
        return slfm_fail("camera %s: %s %g is outside the camera's range %g..%g", cam, field, v, lo, hi);
    return 0;
}

static bool string_in_list(const char *s, const char **list, guint n)
{
    for (guint i = 0; i < n; i++)
        if (list[i] && strcmp(list[i], s) == 0)
            return true;
    return false;
}

static void join_list(char *out, size_t n, const char **list, guint count)
{
    out[0] = 0;
    for (guint i = 0; i < count; i++)
        if (list[i])
            snprintf(out + strlen(out), n - strlen(out), "%s%s", i ? ", " : "", list[i]);
}

static int aravis_configure(void *impl, const slfm_camera_config *cfg, slfm_camera_info *info)
{
    aravis_camera *c = impl;
    ArvCamera *cam = c->camera;
    GError *err = NULL;
    slfm_camera_config a = *cfg;

    /* Pixel format first: it changes the payload and, on some cameras, the ROI limits. */
    const char *want = slfm_pixel_format_name(cfg->format);
    guint nfmt = 0;
    const char **formats = arv_camera_dup_available_pixel_formats_as_strings(cam, &nfmt, &err);
    if (err)
        return fail_gerror(&err, "camera %s: list pixel formats", c->name);
    bool has = string_in_list(want, formats, nfmt);
    char list[512];
    join_list(list, sizeof list, formats, nfmt);
    g_free(formats);
    if (!has)
        return slfm_fail("camera %s: pixel format %s is not supported (available: %s)", c->name, want, list);
    arv_camera_set_pixel_format(cam, to_arv_format(cfg->format), &err);
    if (err)
        return fail_gerror(&err, "camera %s: set pixel format %s", c->name, want);

    gint sw = 0, sh = 0;
    arv_camera_get_sensor_size(cam, &sw, &sh, &err);
    if (err)
        return fail_gerror(&err, "camera %s: read the sensor size", c->name);
    uint32_t w = cfg->width ? cfg->width : (uint32_t)sw - cfg->x, h = cfg->height ? cfg->height : (uint32_t)sh - cfg->y;
    gint wmin = 0, wmax = 0, hmin = 0, hmax = 0;
    arv_camera_get_width_bounds(cam, &wmin, &wmax, NULL);
    arv_camera_get_height_bounds(cam, &hmin, &hmax, NULL);
    if (check_range(c->name, "ROI width", w, wmin, wmax) < 0 || check_range(c->name, "ROI height", h, hmin, hmax) < 0)
        return -1;
    arv_camera_set_region(cam, (gint)cfg->x, (gint)cfg->y, (gint)w, (gint)h, &err);
    if (err)
        return fail_gerror(&err, "camera %s: set ROI %ux%u at (%u,%u)", c->name, w, h, cfg->x, cfg->y);
    gint rx, ry, rw, rh;
    arv_camera_get_region(cam, &rx, &ry, &rw, &rh, &err);
    if (err)
        return fail_gerror(&err, "camera %s: read back the ROI", c->name);
    a.x = (uint32_t)rx;
    a.y = (uint32_t)ry;
    a.width = (uint32_t)rw;
    a.height = (uint32_t)rh;

    if (!arv_camera_is_exposure_time_available(cam, NULL))
        return slfm_fail("camera %s: has no ExposureTime feature", c->name);
    if (arv_camera_is_exposure_auto_available(cam, NULL)) {
        arv_camera_set_exposure_time_auto(cam, ARV_AUTO_OFF, &err);
        if (err)
            return fail_gerror(&err, "camera %s: turn automatic exposure off", c->name);
    }
    double lo = 0, hi = 0;
    arv_camera_get_exposure_time_bounds(cam, &lo, &hi, NULL);
    if (check_range(c->name, "exposure_us", cfg->exposure_us, lo, hi) < 0)
        return -1;
    arv_camera_set_exposure_time(cam, cfg->exposure_us, &err);
    if (err)
        return fail_gerror(&err, "camera %s: set exposure %g us", c->name, cfg->exposure_us);
    a.exposure_us = arv_camera_get_exposure_time(cam, NULL);

    switch (cfg->trigger) {
    case SLFM_TRIGGER_FREE_RUN:
        arv_camera_clear_triggers(cam, &err);
        if (err)
            return fail_gerror(&err, "camera %s: switch triggers off", c->name);
        arv_camera_set_acquisition_mode(cam, ARV_ACQUISITION_MODE_CONTINUOUS, &err);
        if (err)
            return fail_gerror(&err, "camera %s: set continuous acquisition", c->name);
        if (arv_camera_is_frame_rate_available(cam, NULL)) {
            arv_camera_get_frame_rate_bounds(cam, &lo, &hi, NULL);
            if (check_range(c->name, "frame_rate_hz", cfg->frame_rate_hz, lo, hi) < 0)
                return -1;
            arv_camera_set_frame_rate(cam, cfg->frame_rate_hz, &err);
            if (err)
                return fail_gerror(&err, "camera %s: set frame rate %g Hz", c->name, cfg->frame_rate_hz);
            a.frame_rate_hz = arv_camera_get_frame_rate(cam, NULL);
        }
        break;
    case SLFM_TRIGGER_SOFTWARE:
    case SLFM_TRIGGER_LINE: {
        const char *source = cfg->trigger == SLFM_TRIGGER_SOFTWARE ? "Software" : cfg->trigger_line;
        guint nsrc = 0;
        const char **sources = arv_camera_dup_available_trigger_sources(cam, &nsrc, &err);
        if (err)
            return fail_gerror(&err, "camera %s: list trigger sources", c->name);
        has = string_in_list(source, sources, nsrc);
        join_list(list, sizeof list, sources, nsrc);
        g_free(sources);
        if (!has)
            return slfm_fail("camera %s: trigger source %s is not available (available: %s)", c->name, source,
                             list[0] ? list : "none");
        arv_camera_set_acquisition_mode(cam, ARV_ACQUISITION_MODE_CONTINUOUS, &err);
        if (err)
            return fail_gerror(&err, "camera %s: set continuous acquisition", c->name);
        arv_camera_set_trigger(cam, source, &err);
        if (err)
            return fail_gerror(&err, "camera %s: set trigger source %s", c->name, source);
        break;
    }
    }

    guint payload = arv_camera_get_payload(cam, &err);
    if (err)
        return fail_gerror(&err, "camera %s: read the payload size", c->name);
    size_t image = (size_t)a.width * a.height * slfm_pixel_format_bytes(a.format);
    info->applied = a;
    info->payload_bytes = payload > image ? payload : image;
    pthread_mutex_lock(&c->lock);
    c->cfg = a;
    pthread_mutex_unlock(&c->lock);
    return 0;
}

static int aravis_start(void *impl)
{
    aravis_camera *c = impl;
    GError *err = NULL;
    ArvStream *stream = arv_camera_create_stream(c->camera, stream_callback, c, &err);
    if (!stream)
        return fail_gerror(&err, "camera %s: create the stream", c->name);
    if (c->is_gv) {
        if (c->opt.gige_packet_timeout_us)
            g_object_set(stream, "packet-timeout", (guint)c->opt.gige_packet_timeout_us, NULL);
        if (c->opt.gige_frame_retention_us)
            g_object_set(stream, "frame-retention", (guint)c->opt.gige_frame_retention_us, NULL);
    }
    pthread_mutex_lock(&c->lock);
    c->stream = c->cb_stream = stream;
    c->stopping = false;
    for (guint i = 0; i < c->pending->len; i++)
        arv_stream_push_buffer(stream, g_ptr_array_index(c->pending, i));
    g_ptr_array_set_size(c->pending, 0);
    pthread_mutex_unlock(&c->lock);
    arv_camera_start_acquisition(c->camera, &err);
    if (err) {
        int rc = fail_gerror(&err, "camera %s: start acquisition", c->name);
        aravis_stop(c);
        return rc;
    }
    return 0;
}

static int aravis_stop(void *impl)
{
    aravis_camera *c = impl;
    GError *err = NULL;
    int rc = 0;
    pthread_mutex_lock(&c->lock);
    ArvStream *stream = c->stream;
    pthread_mutex_unlock(&c->lock);
    if (!stream)
        return 0;
    arv_camera_stop_acquisition(c->camera, &err);
    if (err)
        rc = fail_gerror(&err, "camera %s: stop acquisition", c->name); /* tear the stream down anyway */
    pthread_mutex_lock(&c->lock);
    c->stopping = true;
    pthread_cond_broadcast(&c->arrived);
    while (c->consumers > 0)
        pthread_cond_wait(&c->idle, &c->lock);
    c->stream = NULL;
    pthread_mutex_unlock(&c->lock);
    /* Completed frames go to `ready` (the callback keeps moving them until the stream thread ends
     * in the finalisation); the buffers the stream still holds are dropped by the finalisation and
     * come back through their destroy notify as UNUSED. */
    move_completed(c, stream);
    stream_stats st = read_stream_stats(stream);
    g_object_unref(stream);
    pthread_mutex_lock(&c->lock);
    c->cb_stream = NULL;
    stats_add(&c->finished, &st);
    c->stopping = false;
    pthread_cond_broadcast(&c->arrived);
    pthread_mutex_unlock(&c->lock);
    return rc;
}

static int aravis_queue_slot(void *impl, void *data, size_t capacity, void *user)
{
    aravis_camera *c = impl;
    aravis_slot *slot = calloc(1, sizeof *slot);
    if (!slot)
        return slfm_fail("camera %s: out of memory", c->name);
    *slot = (aravis_slot){.cam = c, .data = data, .capacity = capacity, .user = user, .state = SLOT_HELD};
    ArvBuffer *b = arv_buffer_new_full(capacity, data, slot, slot_destroy);
    pthread_mutex_lock(&c->lock);
    if (c->stream && !c->stopping)
        arv_stream_push_buffer(c->stream, b);
    else
        g_ptr_array_add(c->pending, b);
    pthread_mutex_unlock(&c->lock);
    return 0;
}

static void aravis_flush(void *impl)
{
    aravis_camera *c = impl;
    pthread_mutex_lock(&c->lock);
    if (c->stream) {
        pthread_mutex_unlock(&c->lock);
        return;
    }
    GPtrArray *pending = c->pending;
    c->pending = g_ptr_array_new();
    pthread_mutex_unlock(&c->lock);
    for (guint i = 0; i < pending->len; i++)
        g_object_unref(g_ptr_array_index(pending, i)); /* the destroy notify hands each slot back */
    g_ptr_array_free(pending, TRUE);
}

static int aravis_wait_frame(void *impl, slfm_frame *out, int timeout_ms)
{
    aravis_camera *c = impl;
    uint64_t deadline = slfm_monotonic_ns() + (uint64_t)timeout_ms * 1000000u;
    ArvBuffer *b = NULL;
    bool got_leftover = false;
    pthread_mutex_lock(&c->lock);
    c->consumers++;
    for (;;) {
        if ((b = g_queue_pop_head(&c->ready)) != NULL)
            break;
        if (!c->stream || c->stopping) { /* stopped: completed frames first, then the unused slots */
            if (!c->stopping && c->leftover->len) {
                *out = g_array_index(c->leftover, slfm_frame, 0);
                g_array_remove_index(c->leftover, 0);
                got_leftover = true;
            }
            break;
        }
        uint64_t now = slfm_monotonic_ns();
        if (now >= deadline)
            break;
        /* Also drain Aravis's queue here, in case a buffer was pushed without a callback after it. */
        ArvStream *stream = c->stream;
        pthread_mutex_unlock(&c->lock);
        move_completed(c, stream);
        pthread_mutex_lock(&c->lock);
        if (g_queue_is_empty(&c->ready) && c->stream && !c->stopping) {
            uint64_t until = now + 20000000u < deadline ? now + 20000000u : deadline;
            struct timespec ts = slfm_ns_to_timespec(until);
            pthread_cond_timedwait(&c->arrived, &c->lock, &ts);
        }
    }
    c->consumers--;
    pthread_cond_broadcast(&c->idle);
    pthread_mutex_unlock(&c->lock);
    if (b) {
        buffer_to_frame(c, b, out);
        return 1;
    }
    return got_leftover ? 1 : 0;
}

static int aravis_software_trigger(void *impl)
{
    aravis_camera *c = impl;
    GError *err = NULL;
    arv_camera_software_trigger(c->camera, &err);
    if (err)
        return fail_gerror(&err, "camera %s: software trigger", c->name);
    return 0;
}

static void aravis_add_counters(void *impl, slfm_camera_counters *out)
{
    aravis_camera *c = impl;
    pthread_mutex_lock(&c->lock);
    stream_stats st = c->finished;
    if (c->stream && !c->stopping) {
        stream_stats live = read_stream_stats(c->stream);
        stats_add(&st, &live);
    }
    pthread_mutex_unlock(&c->lock);
    out->underruns += st.underruns;
    out->packets_received += st.packets_received;
    out->packets_missing += st.packets_missing;
    out->packets_resent += st.packets_resent;
    out->resend_requests += st.resend_requests;
    out->bytes_received += st.bytes;
}

static void aravis_destroy(void *impl)
{
    aravis_camera *c = impl;
    aravis_stop(c);
    ArvBuffer *b;
    while ((b = g_queue_pop_head(&c->ready)) != NULL)
        g_object_unref(b); /* an unconsumed frame: its slot goes to `leftover`, dropped below */
    for (guint i = 0; i < c->pending->len; i++)
        g_object_unref(g_ptr_array_index(c->pending, i));
    g_ptr_array_free(c->pending, TRUE);
    g_array_free(c->leftover, TRUE);
    g_clear_object(&c->camera);
    pthread_cond_destroy(&c->idle);
    pthread_cond_destroy(&c->arrived);
    pthread_mutex_destroy(&c->lock);
    free(c);
}

static const slfm_camera_ops aravis_ops = {
    .name = "aravis",
    .configure = aravis_configure,
    .start = aravis_start,
    .stop = aravis_stop,
    .queue_slot = aravis_queue_slot,
    .flush = aravis_flush,
    .wait_frame = aravis_wait_frame,
    .software_trigger = aravis_software_trigger,
    .add_counters = aravis_add_counters,
    .destroy = aravis_destroy,
};

/* ---- opening ---- */

/* The local IPv4 address the kernel would use to reach `remote` (a routing lookup: connect() on a
 * UDP socket sends nothing). */
static int local_address_for(const char *remote, char *out, size_t n)
{
    struct sockaddr_in dst = {.sin_family = AF_INET, .sin_port = htons(3956)};
    if (inet_pton(AF_INET, remote, &dst.sin_addr) != 1)
        return slfm_fail("camera gige:%s: not an IPv4 address", remote);
    int fd = socket(AF_INET, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    if (fd < 0)
        return slfm_fail_errno("camera gige:%s: socket", remote);
    struct sockaddr_in local;
    socklen_t len = sizeof local;
    if (connect(fd, (struct sockaddr *)&dst, sizeof dst) < 0 || getsockname(fd, (struct sockaddr *)&local, &len) < 0) {
        int e = errno;
        close(fd);
        errno = e;
        return slfm_fail_errno("camera gige:%s: no route to the camera", remote);
    }
    close(fd);
    if (!inet_ntop(AF_INET, &local.sin_addr, out, (socklen_t)n))
        return slfm_fail_errno("camera gige:%s: local address", remote);
    return 0;
}

static bool is_ipv4(const char *s)
{
    struct in_addr a;
    return inet_pton(AF_INET, s, &a) == 1;
}

/* Opens the ArvDevice an address names; fills protocol and the canonical id. */
static ArvDevice *open_device(const char *address, char *protocol, size_t plen, char *id, size_t idlen, bool *is_gv)
{
    GError *err = NULL;
    ArvDevice *dev = NULL;
    *is_gv = false;
    if (strncmp(address, "fake:", 5) == 0 || strncmp(address, "Fake_", 5) == 0) {
        const char *serial = address + 5;
        if (!*serial) {
            slfm_fail("camera %s: no serial number after '%.5s'", address, address);
            return NULL;
        }
        dev = arv_fake_device_new(serial, &err);
        snprintf(protocol, plen, "Fake");
        snprintf(id, idlen, "fake:%s", serial);
    } else if (strncmp(address, "gige:", 5) == 0 || is_ipv4(address)) {
        char remote[64], local[64] = "";
        const char *a = strncmp(address, "gige:", 5) == 0 ? address + 5 : address;
        snprintf(remote, sizeof remote, "%s", a);
        char *slash = strchr(remote, '/');
        if (slash) {
            *slash = 0;
            snprintf(local, sizeof local, "%s", slash + 1);
        }
        if (!is_ipv4(remote)) {
            slfm_fail("camera %s: '%s' is not an IPv4 address", address, remote);
            return NULL;
        }
        if (local[0] && !is_ipv4(local)) {
            slfm_fail("camera %s: local interface '%s' is not an IPv4 address", address, local);
            return NULL;
        }
        if (!local[0] && local_address_for(remote, local, sizeof local) < 0)
            return NULL;
        GInetAddress *ia = g_inet_address_new_from_string(local);
        GInetAddress *da = g_inet_address_new_from_string(remote);
        dev = arv_gv_device_new(ia, da, &err);
        g_object_unref(ia);
        g_object_unref(da);
        snprintf(protocol, plen, "GigEVision");
        snprintf(id, idlen, "gige:%s", remote);
        *is_gv = true;
    } else if (strncmp(address, "usb3:", 5) == 0) {
        char buf[192];
        snprintf(buf, sizeof buf, "%s", address + 5);
        char *c1 = strchr(buf, ':'), *c2 = c1 ? strchr(c1 + 1, ':') : NULL;
        if (c1 && c2) {
            *c1 = *c2 = 0;
            dev = arv_uv_device_new(buf, c1 + 1, c2 + 1, &err);
        } else if (!c1 && buf[0]) {
            dev = arv_uv_device_new_from_guid(buf, &err);
        } else {
            slfm_fail("camera %s: expected usb3:<guid> or usb3:<vendor>:<model>:<serial>", address);
            return NULL;
        }
        snprintf(protocol, plen, "USB3Vision");
        snprintf(id, idlen, "%s", address);
    } else {
        slfm_fail("camera address '%s' is not sim, fake:<serial>, gige:<ipv4>, an IPv4 address or usb3:<id>", address);
        return NULL;
    }
    if (!dev)
        fail_gerror(&err, "camera %s: open", address);
    return dev;
}

int slfm_camera_aravis_open(const char *address, const slfm_camera_aravis_options *opt, slfm_camera **out)
{
    *out = NULL;
    if (!address || !*address)
        return slfm_fail("camera address is empty");
    slfm_camera_info info;
    memset(&info, 0, sizeof info);
    bool is_gv;
    ArvDevice *dev = open_device(address, info.protocol, sizeof info.protocol, info.device_id, sizeof info.device_id, &is_gv);
    if (!dev)
        return -1;
    if (is_gv) {
        arv_gv_device_set_stream_options(ARV_GV_DEVICE(dev), ARV_GV_STREAM_OPTION_PACKET_SOCKET_DISABLED);
        if (opt && opt->gige_packet_size) {
            GError *err = NULL;
            arv_gv_device_set_packet_size(ARV_GV_DEVICE(dev), (gint)opt->gige_packet_size, &err);
            if (err) {
                g_object_unref(dev);
                return fail_gerror(&err, "camera %s: set packet size %u", info.device_id, opt->gige_packet_size);
            }
        }
    }
    GError *err = NULL;
    ArvCamera *camera = arv_camera_new_with_device(dev, &err);
    g_object_unref(dev); /* the camera holds its own reference */
    if (!camera)
        return fail_gerror(&err, "camera %s: open", info.device_id);

    const char *s;
    if ((s = arv_camera_get_vendor_name(camera, NULL)))
        snprintf(info.vendor, sizeof info.vendor, "%s", s);
    if ((s = arv_camera_get_model_name(camera, NULL)))
        snprintf(info.model, sizeof info.model, "%s", s);
    if ((s = arv_camera_get_device_serial_number(camera, NULL)))
        snprintf(info.serial, sizeof info.serial, "%s", s);
    gint sw = 0, sh = 0;
    arv_camera_get_sensor_size(camera, &sw, &sh, &err);
    if (err) {
        g_object_unref(camera);
        return fail_gerror(&err, "camera %s: read the sensor size", info.device_id);
    }
    info.sensor_width = (uint32_t)sw;
    info.sensor_height = (uint32_t)sh;
    /* GigE Vision 1.x block ids and the Fake camera's ids are 16 bits (0 never used); GigE Vision 2
     * extended ids and USB3 Vision ids are 64 bits. */
    info.raw_id_bits = strcmp(info.protocol, "USB3Vision") == 0 ? 64 : 16;
    if (is_gv && arv_camera_is_feature_available(camera, "GevGVSPExtendedIDMode", NULL)) {
        const char *mode = arv_camera_get_string(camera, "GevGVSPExtendedIDMode", NULL);
        if (mode && strcmp(mode, "On") == 0)
            info.raw_id_bits = 64;
    }

    aravis_camera *c = calloc(1, sizeof *c);
    if (!c) {
        g_object_unref(camera);
        return slfm_fail("camera %s: out of memory", info.device_id);
    }
    c->camera = camera;
    c->device = arv_camera_get_device(camera);
    c->is_gv = is_gv;
    if (opt)
        c->opt = *opt;
    if (info.serial[0] && strcmp(info.serial, info.device_id) != 0)
        snprintf(c->name, sizeof c->name, "%s (%s)", info.serial, info.device_id);
    else
        snprintf(c->name, sizeof c->name, "%s", info.device_id);
    pthread_mutex_init(&c->lock, NULL);
    pthread_cond_init(&c->idle, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&c->arrived, &ca);
    pthread_condattr_destroy(&ca);
    c->pending = g_ptr_array_new(); /* no free func: pushing a buffer to the stream transfers it */
    g_queue_init(&c->ready);
    c->leftover = g_array_new(FALSE, TRUE, sizeof(slfm_frame));
    *out = slfm_camera_create(&aravis_ops, c, &info, info.raw_id_bits < 64);
    return *out ? 0 : -1;
}

bool slfm_camera_is_aravis(slfm_camera *cam)
{
    return cam && slfm_camera_ops_of(cam) == &aravis_ops;
}

void *slfm_camera_aravis_handle(slfm_camera *cam)
{
    if (!slfm_camera_is_aravis(cam))
        return NULL;
    return ((aravis_camera *)slfm_camera_impl_of(cam))->camera;
}

void slfm_camera_aravis_shutdown(void)
{
    arv_shutdown();
}
