/* Shared between the HTTP server's files (http_server.c, http_respond.c, http_handlers.c); not a
 * public interface. */
#ifndef SLFM_DAEMON_HTTP_INTERNAL_H
#define SLFM_DAEMON_HTTP_INTERNAL_H

#include "daemon/api.h"
#include "daemon/histogram.h"
#include "daemon/http.h"
#include "daemon/http_buf.h"
#include "daemon/http_image.h"
#include "daemon/http_routes.h"
#include "daemon/http_security.h"
#include "daemon/http_sse.h"

#include <microhttpd.h>
#include <pthread.h>
#include <stdatomic.h>

/* Status codes counted per route in slfm_http_requests_total; anything else counts as "other". */
#define HTTP_STAT_CODES 17
extern const unsigned http_stat_codes[HTTP_STAT_CODES - 1];

#define HTTP_MIP_CACHE 9   /* three volumes x three axes */

typedef struct {
    uint64_t volume_id;   /* 0 = empty slot */
    http_axis axis;
    float *image;
    int h, w;
    uint64_t last_used;
} http_mip_entry;

struct slfmd_http {
    struct MHD_Daemon *mhd;
    int listen_fd;
    unsigned port;
    const slfmd_api *api;
    int subscription;
    http_sse_hub *hub;
    http_security sec;
    slfmd_http_config cfg;     /* defaults filled in; string pointers not used after start */
    char version[64];
    double started_s;          /* CLOCK_MONOTONIC */

    pthread_mutex_t mip_lock;
    http_mip_entry mip[HTTP_MIP_CACHE];
    uint64_t mip_clock;

    atomic_uint connections;
    atomic_uint_fast64_t connections_total;
    atomic_uint_fast64_t requests[32][HTTP_STAT_CODES];   /* [route index or unmatched][code] */
    slfmd_histogram latency[32];
};

/* One request's state across MHD's calls (the con_cls). */
typedef struct {
    http_match match;
    http_match_result match_result;
    int route_index;           /* index in http_routes, or http_route_count when unmatched */
    bool admitted;             /* Host, Origin, route, token and body limits checked */
    bool responded;
    http_buf body;             /* limit set from the route's kind */
    double t0;
    unsigned status;
} http_request;

double http_now_s(void);   /* CLOCK_MONOTONIC seconds */

/* Responses. Each queues on conn, records the status in req, and returns MHD's result. */
void http_common_headers(struct MHD_Response *r, bool cacheable);
enum MHD_Result http_respond(struct MHD_Connection *conn, http_request *req, unsigned status,
                             struct MHD_Response *r);
/* body is stolen. */
enum MHD_Result http_respond_json(struct MHD_Connection *conn, http_request *req, unsigned status, json_t *body);
enum MHD_Result http_respond_error(struct MHD_Connection *conn, http_request *req, unsigned status,
                                   const char *code, const char *field, const char *fmt, ...)
    __attribute__((format(printf, 6, 7)));
struct MHD_Response *http_error_response(unsigned status, const char *code, const char *field, const char *message);
enum MHD_Result http_respond_api_error(struct MHD_Connection *conn, http_request *req, const slfmd_api_error *err);
/* data is taken (freed by MHD) when owned, else must outlive the response. */
enum MHD_Result http_respond_bytes(struct MHD_Connection *conn, http_request *req, unsigned status,
                                   const char *content_type, void *data, size_t len, bool owned, bool cacheable);
unsigned http_status_of(slfmd_err_kind kind);

/* Runs the matched route's handler (the request is admitted and its body, if any, complete). */
enum MHD_Result http_dispatch(slfmd_http *srv, struct MHD_Connection *conn, http_request *req);

/* The HTTP layer's own metric families. */
void http_server_metrics(slfmd_http *srv, slfmd_metrics_sink *sink);

#endif
