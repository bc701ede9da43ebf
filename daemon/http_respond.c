/* JSON error bodies and response helpers: every response carries the same security headers, and every
 * error is {"error": {"code", "message", "field"?}} with the matching status. */
#include "daemon/http_internal.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

const unsigned http_stat_codes[HTTP_STAT_CODES - 1] = {200, 202, 204, 304, 400, 401, 403, 404,
                                                       405, 409, 411, 413, 415, 422, 500, 503};

double http_now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

void http_common_headers(struct MHD_Response *r, bool cacheable)
{
    MHD_add_response_header(r, "X-Content-Type-Options", "nosniff");
    MHD_add_response_header(r, "X-Frame-Options", "DENY");
    MHD_add_response_header(r, "Referrer-Policy", "no-referrer");
    MHD_add_response_header(r, "Cross-Origin-Resource-Policy", "same-origin");
    MHD_add_response_header(r, MHD_HTTP_HEADER_CACHE_CONTROL,
                            cacheable ? "private, max-age=3600, immutable" : "no-store");
}

enum MHD_Result http_respond(struct MHD_Connection *conn, http_request *req, unsigned status,
                             struct MHD_Response *r)
{
    if (!r)
        return MHD_NO;
    req->status = status;
    req->responded = true;
    enum MHD_Result rc = MHD_queue_response(conn, status, r);
    MHD_destroy_response(r);
    return rc;
}

enum MHD_Result http_respond_bytes(struct MHD_Connection *conn, http_request *req, unsigned status,
                                   const char *content_type, void *data, size_t len, bool owned, bool cacheable)
{
    struct MHD_Response *r = owned ? MHD_create_response_from_buffer(len, data, MHD_RESPMEM_MUST_FREE)
                                   : MHD_create_response_from_buffer(len, data, MHD_RESPMEM_PERSISTENT);
    if (!r) {
        if (owned)
            free(data);
        return MHD_NO;
    }
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_TYPE, content_type);
    http_common_headers(r, cacheable);
    return http_respond(conn, req, status, r);
}

enum MHD_Result http_respond_json(struct MHD_Connection *conn, http_request *req, unsigned status, json_t *body)
{
    char *text = body ? json_dumps(body, JSON_COMPACT | JSON_SORT_KEYS) : NULL;
    json_decref(body);
    if (!text)
        return http_respond_error(conn, req, 500, "out_of_memory", NULL, "out of memory");
    return http_respond_bytes(conn, req, status, "application/json", text, strlen(text), true, false);
}

struct MHD_Response *http_error_response(unsigned status, const char *code, const char *field, const char *message)
{
    json_t *inner = json_pack("{s:s, s:s}", "code", code, "message", message);
    if (inner && field && *field)
        json_object_set_new(inner, "field", json_string(field));
    json_t *body = inner ? json_pack("{s:o}", "error", inner) : NULL;
    char *text = body ? json_dumps(body, JSON_COMPACT | JSON_SORT_KEYS) : NULL;
    json_decref(body);
    static const char oom[] = "{\"error\":{\"code\":\"out_of_memory\",\"message\":\"out of memory\"}}";
    struct MHD_Response *r = text ? MHD_create_response_from_buffer(strlen(text), text, MHD_RESPMEM_MUST_FREE)
                                  : MHD_create_response_from_buffer(sizeof oom - 1, (void *)oom, MHD_RESPMEM_PERSISTENT);
    if (!r) {
        free(text);
        return NULL;
    }
    MHD_add_response_header(r, MHD_HTTP_HEADER_CONTENT_TYPE, "application/json");
    http_common_headers(r, false);
    if (status == 401)
        MHD_add_response_header(r, MHD_HTTP_HEADER_WWW_AUTHENTICATE, "Bearer realm=\"slfmd\"");
    return r;
}

enum MHD_Result http_respond_error(struct MHD_Connection *conn, http_request *req, unsigned status,
                                   const char *code, const char *field, const char *fmt, ...)
{
    char message[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(message, sizeof message, fmt, ap);
    va_end(ap);
    return http_respond(conn, req, status, http_error_response(status, code, field, message));
}

unsigned http_status_of(slfmd_err_kind kind)
{
    switch (kind) {
    case SLFMD_ERR_INVALID: return 400;
    case SLFMD_ERR_NOT_FOUND: return 404;
    case SLFMD_ERR_CONFLICT: return 409;
    case SLFMD_ERR_UNPROCESSABLE: return 422;
    case SLFMD_ERR_UNAVAILABLE: return 503;
    default: return 500;
    }
}

enum MHD_Result http_respond_api_error(struct MHD_Connection *conn, http_request *req, const slfmd_api_error *err)
{
    return http_respond_error(conn, req, http_status_of(err->kind), err->code[0] ? err->code : "error", err->field,
                              "%s", err->message[0] ? err->message : "request failed");
}
