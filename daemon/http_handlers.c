/* The route handlers: each turns an admitted request into calls on the core's api and one response.
 * No handler waits: the api's calls return promptly (api.h), volumes stream from memory, previews are
 * computed from small projections cached per volume. */
#include "daemon/http_internal.h"

#include "daemon/http_json.h"
#include "daemon/http_metrics.h"
#include "daemon/http_static.h"
#include "daemon/http_upload.h"
#include "daemon/http_volume.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const char *query(struct MHD_Connection *conn, const char *key)
{
    return MHD_lookup_connection_value(conn, MHD_GET_ARGUMENT_KIND, key);
}

static enum MHD_Result bad_param(struct MHD_Connection *conn, http_request *req, const char *name, const char *why)
{
    return http_respond_error(conn, req, 400, "invalid_parameter", name, "parameter '%s' %s", name, why);
}

static enum MHD_Result handle_status(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    json_t *st = srv->api->status(srv->api->ctx);
    if (!st)
        return http_respond_error(conn, req, 500, "status_failed", NULL, "the daemon returned no status");
    json_object_set_new(st, "http", json_pack("{s:i, s:i, s:f}", "connections", (int)atomic_load(&srv->connections),
                                              "event_clients", (int)http_sse_client_count(srv->hub), "uptime_s",
                                              http_now_s() - srv->started_s));
    return http_respond_json(conn, req, 200, st);
}

static enum MHD_Result parse_body(struct MHD_Connection *conn, http_request *req, const slfmd_http *srv, json_t **out)
{
    slfmd_api_error err;
    if (http_json_parse_body(req->body.data ? req->body.data : "", req->body.len, srv->cfg.max_body_bytes, true, out,
                             &err) < 0) {
        *out = NULL;
        return http_respond_api_error(conn, req, &err);
    }
    return MHD_YES;
}

static enum MHD_Result handle_config_put(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    json_t *patch;
    enum MHD_Result rc = parse_body(conn, req, srv, &patch);
    if (!patch)
        return rc;
    slfmd_api_error err = {0};
    json_t *applied = NULL;
    int ok = srv->api->config_put(srv->api->ctx, patch, &applied, &err);
    json_decref(patch);
    if (ok < 0)
        return http_respond_api_error(conn, req, &err);
    if (!applied)
        applied = srv->api->config_get(srv->api->ctx);
    return http_respond_json(conn, req, 200, applied);
}

static enum MHD_Result handle_acquisition(slfmd_http *srv, struct MHD_Connection *conn, http_request *req, bool start)
{
    json_t *body;
    enum MHD_Result rc = parse_body(conn, req, srv, &body);
    if (!body)
        return rc;
    slfmd_api_error err = {0};
    slfmd_acquisition_request acq;
    int ok = start ? http_parse_acquisition(body, &acq, &err) : http_parse_stop(body, &err);
    json_decref(body);
    if (ok == 0)
        ok = start ? srv->api->acquisition_start(srv->api->ctx, &acq, &err)
                   : srv->api->acquisition_stop(srv->api->ctx, &err);
    if (ok < 0)
        return http_respond_api_error(conn, req, &err);
    return http_respond_json(conn, req, 202, srv->api->status(srv->api->ctx));
}

static enum MHD_Result handle_volumes(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    uint64_t since = 0;
    long limit = 100;
    const char *s = query(conn, "since");
    if (s && !http_parse_u64(s, &since))
        return bad_param(conn, req, "since", "must be a volume id (a non-negative integer)");
    s = query(conn, "limit");
    if (s && !http_parse_int(s, 1, 1000, &limit))
        return bad_param(conn, req, "limit", "must be an integer from 1 to 1000");
    slfmd_volume **vols = malloc((size_t)limit * sizeof *vols);
    if (!vols)
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    size_t n = srv->api->volumes_since(srv->api->ctx, since, vols, (size_t)limit);
    json_t *list = json_array();
    for (size_t i = 0; i < n; i++) {
        json_array_append_new(list, http_volume_describe(vols[i]));
        slfmd_volume_unref(vols[i]);
    }
    free(vols);
    slfmd_volume *latest = srv->api->volume_latest(srv->api->ctx);
    json_t *body = json_pack("{s:o, s:I}", "volumes", list, "latest_id", (json_int_t)(latest ? latest->id : 0));
    slfmd_volume_unref(latest);
    return http_respond_json(conn, req, 200, body);
}

static enum MHD_Result handle_volume(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    http_volume_format fmt;
    if (http_volume_format_parse(query(conn, "format"), &fmt) < 0)
        return bad_param(conn, req, "format", "must be ome-tiff, raw or npy");
    slfmd_volume *v = srv->api->volume_get(srv->api->ctx, req->match.id);
    if (!v)
        return http_respond_error(conn, req, 404, "volume_not_found", NULL,
                                  "volume %llu does not exist or is no longer retained",
                                  (unsigned long long)req->match.id);
    slfmd_api_error err = {0};
    http_volume_stream *s = http_volume_stream_new(v, fmt, srv->version, &err);
    slfmd_volume_unref(v);
    if (!s)
        return http_respond_api_error(conn, req, &err);
    struct MHD_Response *r = MHD_create_response_from_callback(http_volume_stream_size(s), 256 * 1024,
                                                               http_volume_stream_read, s, http_volume_stream_free);
    if (!r) {
        http_volume_stream_free(s);
        return MHD_NO;
    }
    char disp[96];
    snprintf(disp, sizeof disp, "attachment; filename=\"volume-%llu.%s\"", (unsigned long long)req->match.id,
             http_volume_extension(fmt));
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_TYPE, http_volume_content_type(fmt));
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_DISPOSITION, disp);
    http_common_headers(r, true);
    return http_respond(conn, req, 200, r);
}

/* Contrast parameters lo/hi in percent, defaults 0.1 / 99.9. */
static bool contrast_params(struct MHD_Connection *conn, double *lo, double *hi)
{
    *lo = 0.1;
    *hi = 99.9;
    const char *s;
    if ((s = query(conn, "lo")) && !http_parse_double(s, 0, 100, lo))
        return false;
    if ((s = query(conn, "hi")) && !http_parse_double(s, 0, 100, hi))
        return false;
    return *lo < *hi;
}

static enum MHD_Result respond_png(struct MHD_Connection *conn, http_request *req, float *img, int h, int w,
                                   double lo_pct, double hi_pct, bool cacheable, const char *extra_name,
                                   const char *extra_value)
{
    size_t n = (size_t)h * (size_t)w;
    double lo, hi;
    http_percentile_pair(img, n, lo_pct, hi_pct, &lo, &hi);
    uint8_t *u8 = malloc(n);
    if (!u8) {
        free(img);
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    }
    http_to_u8(img, n, lo, hi, u8);
    free(img);
    uint8_t *png;
    size_t len;
    int rc = http_png_encode(u8, h, w, 8, &png, &len);
    free(u8);
    if (rc < 0)
        return http_respond_error(conn, req, 500, "png_failed", NULL, "PNG encoding failed");
    struct MHD_Response *r = MHD_create_response_from_buffer(len, png, MHD_RESPMEM_MUST_FREE);
    if (!r) {
        free(png);
        return MHD_NO;
    }
    char range[96];
    snprintf(range, sizeof range, "%.9g %.9g", lo, hi);
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_TYPE, "image/png");
    MHD_add_response_header(r, "X-Slfm-Display-Range", range);
    if (extra_name)
        MHD_add_response_header(r, extra_name, extra_value);
    http_common_headers(r, cacheable);
    return http_respond(conn, req, 200, r);
}

/* A copy of the cached projection of (volume, axis). On a miss all three projections are computed in
 * one pass over the volume (a page asks for all three) and cached. */
static float *cached_mip(slfmd_http *srv, slfmd_volume *v, http_axis axis, int *h, int *w)
{
    float *copy = NULL;
    pthread_mutex_lock(&srv->mip_lock);
    for (int i = 0; i < HTTP_MIP_CACHE; i++) {
        http_mip_entry *e = &srv->mip[i];
        if (e->volume_id == v->id && e->axis == axis && e->image) {
            size_t bytes = (size_t)e->h * (size_t)e->w * sizeof(float);
            if ((copy = malloc(bytes))) {
                memcpy(copy, e->image, bytes);
                *h = e->h;
                *w = e->w;
                e->last_used = ++srv->mip_clock;
            }
            break;
        }
    }
    pthread_mutex_unlock(&srv->mip_lock);
    if (copy)
        return copy;
    float *img[3];
    int hh[3], ww[3];
    if (http_mip_all(v, img, hh, ww) < 0)
        return NULL;
    size_t bytes = (size_t)hh[axis] * (size_t)ww[axis] * sizeof(float);
    copy = malloc(bytes);
    if (copy)
        memcpy(copy, img[axis], bytes);
    *h = hh[axis];
    *w = ww[axis];
    pthread_mutex_lock(&srv->mip_lock);
    for (int a = 0; a < 3; a++) {
        int slot = -1;
        for (int i = 0; i < HTTP_MIP_CACHE && slot < 0; i++)   /* another thread may have cached it meanwhile */
            if (srv->mip[i].volume_id == v->id && srv->mip[i].axis == (http_axis)a)
                slot = i;
        if (slot < 0) {
            slot = 0;
            for (int i = 1; i < HTTP_MIP_CACHE; i++)
                if (srv->mip[i].last_used < srv->mip[slot].last_used)
                    slot = i;
        }
        free(srv->mip[slot].image);
        srv->mip[slot] = (http_mip_entry){v->id, (http_axis)a, img[a], hh[a], ww[a], ++srv->mip_clock};
    }
    pthread_mutex_unlock(&srv->mip_lock);
    return copy;
}

static enum MHD_Result handle_mip(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    http_axis axis;
    double lo, hi;
    if (http_axis_parse(query(conn, "axis"), &axis) < 0)
        return bad_param(conn, req, "axis", "must be xy, xz or yz");
    if (!contrast_params(conn, &lo, &hi))
        return bad_param(conn, req, "lo", "and 'hi' must be percentiles with 0 <= lo < hi <= 100");
    slfmd_volume *v = srv->api->volume_get(srv->api->ctx, req->match.id);
    if (!v)
        return http_respond_error(conn, req, 404, "volume_not_found", NULL,
                                  "volume %llu does not exist or is no longer retained",
                                  (unsigned long long)req->match.id);
    int h, w;
    float *img = cached_mip(srv, v, axis, &h, &w);
    slfmd_volume_unref(v);
    if (!img)
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    return respond_png(conn, req, img, h, w, lo, hi, true, NULL, NULL);
}

static enum MHD_Result handle_frame(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    double lo, hi;
    long max_side = 1024;
    const char *s = query(conn, "max_side");
    if (s && !http_parse_int(s, 16, 8192, &max_side))
        return bad_param(conn, req, "max_side", "must be an integer from 16 to 8192");
    if (!contrast_params(conn, &lo, &hi))
        return bad_param(conn, req, "lo", "and 'hi' must be percentiles with 0 <= lo < hi <= 100");
    slfmd_frame *f = srv->api->frame_latest ? srv->api->frame_latest(srv->api->ctx) : NULL;
    if (!f)
        return http_respond_error(conn, req, 404, "no_frame", NULL, "no camera frame has arrived yet");
    int h, w;
    float *img = http_frame_preview(f, (int)max_side, &h, &w);
    char id[64];
    snprintf(id, sizeof id, "%llu %d", (unsigned long long)f->id, f->scan_index);
    slfmd_frame_unref(f);
    if (!img)
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    return respond_png(conn, req, img, h, w, lo, hi, false, "X-Slfm-Frame", id);
}

static enum MHD_Result handle_reconstruct(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    slfmd_api_error err = {0};
    slfmd_reconstruct_request rr;
    slfmd_stack_kind kind;
    if (http_parse_reconstruct_params(query(conn, "mode"), query(conn, "rl_iterations"), query(conn, "kind"), &rr,
                                      &kind, &err) < 0)
        return http_respond_api_error(conn, req, &err);
    if (!req->body.len)
        return http_respond_error(conn, req, 400, "empty_body", NULL, "the body must be a TIFF light field");
    slfmd_stack stack;
    /* Decoded float32 values are capped at half the upload limit (what a full-size 16-bit upload
     * needs), so no upload decodes to more than twice the limit in bytes, whatever it shares or packs. */
    size_t max_values = srv->cfg.max_upload_bytes / 2;
    if (http_tiff_decode((const uint8_t *)req->body.data, req->body.len, max_values, &stack, &err) < 0)
        return http_respond_api_error(conn, req, &err);
    http_buf_free(&req->body);   /* the decoded stack replaces it */
    stack.kind = kind;
    uint64_t job = 0;
    if (srv->api->reconstruct_submit(srv->api->ctx, &stack, &rr, &job, &err) < 0) {
        slfmd_stack_free(&stack);
        return http_respond_api_error(conn, req, &err);
    }
    char url[64];
    snprintf(url, sizeof url, "/api/v1/reconstruct/%llu", (unsigned long long)job);
    json_t *body = json_pack("{s:I, s:s, s:s}", "job", (json_int_t)job, "state", "queued", "status_url", url);
    char *text = body ? json_dumps(body, JSON_COMPACT | JSON_SORT_KEYS) : NULL;
    json_decref(body);
    if (!text)
        return MHD_NO;
    struct MHD_Response *r = MHD_create_response_from_buffer(strlen(text), text, MHD_RESPMEM_MUST_FREE);
    if (!r) {
        free(text);
        return MHD_NO;
    }
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_TYPE, "application/json");
    MHD_add_response_header(r, MHD_HTTP_HEADER_LOCATION, url);
    http_common_headers(r, false);
    return http_respond(conn, req, 202, r);
}

static enum MHD_Result handle_job(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    slfmd_api_error err = {0};
    slfmd_job_info info;
    if (srv->api->job_get(srv->api->ctx, req->match.id, &info, &err) < 0)
        return http_respond_api_error(conn, req, &err);
    json_t *ids = json_array();
    for (int i = 0; i < 2; i++)
        if (info.volume_ids[i])
            json_array_append_new(ids, json_integer((json_int_t)info.volume_ids[i]));
    json_t *body = json_pack("{s:I, s:s, s:o}", "id", (json_int_t)info.id, "state", slfmd_job_state_name(info.state),
                             "volume_ids", ids);
    if (body && info.message[0])
        json_object_set_new(body, "message", json_string(info.message));
    return http_respond_json(conn, req, 200, body);
}

static enum MHD_Result handle_events(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    uint64_t last = 0;
    const char *s = MHD_lookup_connection_value(conn, MHD_HEADER_KIND, "Last-Event-ID");
    if (!s)
        s = query(conn, "last_event_id");
    if (s && !http_parse_u64(s, &last))
        return bad_param(conn, req, "last_event_id", "must be an event id (a non-negative integer)");
    struct MHD_Response *r;
    switch (http_sse_open(srv->hub, conn, last, &r)) {
    case HTTP_SSE_FULL:
        return http_respond_error(conn, req, 503, "too_many_clients", NULL,
                                  "the event stream already has its maximum of %u clients", srv->cfg.max_sse_clients);
    case HTTP_SSE_CLOSING:
        return http_respond_error(conn, req, 503, "shutting_down", NULL, "the server is shutting down");
    case HTTP_SSE_NOMEM:
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    case HTTP_SSE_OK:
        break;
    }
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_TYPE, "text/event-stream");
    MHD_add_response_header(r, "X-Accel-Buffering", "no");
    /* A stream ends only when the server drops the client or shuts down: close the connection then
     * (the client reconnects, with Last-Event-ID). */
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONNECTION, "close");
    http_common_headers(r, false);
    return http_respond(conn, req, 200, r);
}

static enum MHD_Result handle_metrics(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    slfmd_metrics_sink *sink = http_metrics_new();
    if (!sink)
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    if (srv->api->metrics)
        srv->api->metrics(srv->api->ctx, sink);
    http_server_metrics(srv, sink);
    size_t len;
    char *text = http_metrics_finish(sink, &len);
    if (!text)
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    return http_respond_bytes(conn, req, 200, "text/plain; version=0.0.4; charset=utf-8", text, len, true, false);
}

static enum MHD_Result handle_modes(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    json_t *m = srv->api->modes ? srv->api->modes(srv->api->ctx) : NULL;
    if (!m)
        return http_respond_error(conn, req, 404, "not_available", NULL, "the modes table has not been measured yet");
    return http_respond_json(conn, req, 200, m);
}

static enum MHD_Result handle_asset(struct MHD_Connection *conn, http_request *req, const char *name)
{
    const http_asset *a = http_asset_find(name);
    if (!a)
        return http_respond_error(conn, req, 404, "not_found", NULL, "no embedded asset '%s'", name);
    const char *inm = MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_IF_NONE_MATCH);
    bool fresh = inm && strstr(inm, a->etag);
    struct MHD_Response *r = fresh ? MHD_create_response_from_buffer(0, (void *)"", MHD_RESPMEM_PERSISTENT)
                                   : MHD_create_response_from_buffer(a->len, (void *)a->data, MHD_RESPMEM_PERSISTENT);
    if (!r)
        return MHD_NO;
    if (!fresh)
        MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_TYPE, a->content_type);
    MHD_add_response_header(r, MHD_HTTP_HEADER_ETAG, a->etag);
    MHD_add_response_header(r, "X-Content-Type-Options", "nosniff");
    MHD_add_response_header(r, "X-Frame-Options", "DENY");
    MHD_add_response_header(r, "Referrer-Policy", "no-referrer");
    MHD_add_response_header(r, MHD_HTTP_HEADER_CACHE_CONTROL, "no-cache");
    if (strstr(a->content_type, "text/html"))
        MHD_add_response_header(r, "Content-Security-Policy",
                                "default-src 'none'; script-src 'self'; style-src 'self'; img-src 'self' blob: data:; "
                                "connect-src 'self'; base-uri 'none'; form-action 'none'; frame-ancestors 'none'");
    return http_respond(conn, req, fresh ? 304 : 200, r);
}

enum MHD_Result http_dispatch(slfmd_http *srv, struct MHD_Connection *conn, http_request *req)
{
    const http_route *route = req->match.route;
    switch (route->id) {
    case ROUTE_STATUS: return handle_status(srv, conn, req);
    case ROUTE_CONFIG_GET: {
        json_t *c = srv->api->config_get(srv->api->ctx);
        return c ? http_respond_json(conn, req, 200, c)
                 : http_respond_error(conn, req, 500, "config_failed", NULL, "the daemon returned no configuration");
    }
    case ROUTE_CONFIG_PUT: return handle_config_put(srv, conn, req);
    case ROUTE_ACQ_START: return handle_acquisition(srv, conn, req, true);
    case ROUTE_ACQ_STOP: return handle_acquisition(srv, conn, req, false);
    case ROUTE_VOLUMES: return handle_volumes(srv, conn, req);
    case ROUTE_VOLUME: return handle_volume(srv, conn, req);
    case ROUTE_VOLUME_MIP: return handle_mip(srv, conn, req);
    case ROUTE_FRAME_LATEST: return handle_frame(srv, conn, req);
    case ROUTE_RECONSTRUCT: return handle_reconstruct(srv, conn, req);
    case ROUTE_JOB: return handle_job(srv, conn, req);
    case ROUTE_EVENTS: return handle_events(srv, conn, req);
    case ROUTE_METRICS: return handle_metrics(srv, conn, req);
    case ROUTE_MODES: return handle_modes(srv, conn, req);
    case ROUTE_OPENAPI: return handle_asset(conn, req, "openapi.json");
    case ROUTE_STATIC: return handle_asset(conn, req, route->asset);
    }
    return http_respond_error(conn, req, 500, "no_handler", NULL, "route has no handler");
}
