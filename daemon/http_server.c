/* The server object: the listening socket, libmicrohttpd's worker threads, request admission (Host,
 * Origin, route, token, body limits) and the per-request state; handlers live in http_handlers.c. */
#include "daemon/http_internal.h"

#include "recon/error.h"

#include <arpa/inet.h>
#include <stdarg.h>
#include <errno.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/socket.h>
#include <unistd.h>

static void log_line(const slfmd_http *srv, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

static void log_line(const slfmd_http *srv, const char *fmt, ...)
{
    char line[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    /* A client that went away mid-response (a closed tab, an aborted download) is routine: debug level. */
    bool routine = strstr(line, "no longer available") || strstr(line, "reset by peer") || strstr(line, "Broken pipe") ||
                   strstr(line, "forcibly closed");
    if (srv->cfg.log)
        srv->cfg.log(srv->cfg.log_ctx, line);
    else
        fprintf(stderr, "<%d>slfmd http: %s\n", routine ? 7 : 4, line);
}

static void mhd_log(void *cls, const char *fmt, va_list ap)
{
    char line[512];
    vsnprintf(line, sizeof line, fmt, ap);
    size_t n = strlen(line);
    while (n && line[n - 1] == '\n')
        line[--n] = '\0';
    log_line(cls, "%s", line);
}

static bool header_has_body(struct MHD_Connection *conn)
{
    return MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_CONTENT_LENGTH) ||
           MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_TRANSFER_ENCODING);
}

static bool content_type_is(const char *ct, const char *want)
{
    size_t n = strlen(want);
    return ct && strncasecmp(ct, want, n) == 0 && (ct[n] == '\0' || ct[n] == ';' || ct[n] == ' ');
}

#define REJECT(response)                                                                                \
    do {                                                                                                \
        *rc = (response);                                                                               \
        return false;                                                                                   \
    } while (0)

/* Everything that can be decided from the request line and headers. Returns true if the request may
 * proceed; otherwise an error response has been queued (*rc is MHD's result). */
static bool admit(slfmd_http *srv, struct MHD_Connection *conn, http_request *req, const char *url,
                  const char *method, enum MHD_Result *rc)
{
    const char *host = MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_HOST);
    http_verdict v = http_check_host(&srv->sec, host);
    if (v.status)
        REJECT(http_respond_error(conn, req, (unsigned)v.status, v.code, NULL, "%s", v.message));
    v = http_check_origin(&srv->sec, MHD_lookup_connection_value(conn, MHD_HEADER_KIND, "Origin"), host);
    if (v.status)
        REJECT(http_respond_error(conn, req, (unsigned)v.status, v.code, NULL, "%s", v.message));

    req->match_result = http_route_match(method, url, &req->match);
    const http_route *route = req->match_result == HTTP_MATCH_OK ? req->match.route : NULL;
    req->route_index = route ? (int)(route - http_routes) : (int)http_route_count;
    bool needs_token = route ? (route->flags & ROUTE_F_ACTION) || (!srv->sec.loopback_only && !(route->flags & ROUTE_F_PUBLIC))
                             : !srv->sec.loopback_only;
    if (needs_token) {
        v = http_check_token(&srv->sec, MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_AUTHORIZATION));
        if (v.status)
            REJECT(http_respond_error(conn, req, (unsigned)v.status, v.code, NULL, "%s", v.message));
    }
    switch (req->match_result) {
    case HTTP_MATCH_NOT_FOUND:
        REJECT(http_respond_error(conn, req, 404, "not_found", NULL, "no route for %s %.200s", method, url));
    case HTTP_MATCH_BAD_ID:
        REJECT(http_respond_error(conn, req, 400, "invalid_id", NULL,
                                  "%.200s: an id must be a decimal number from 1 to 18446744073709551615", url));
    case HTTP_MATCH_BAD_METHOD: {
        char message[400];
        snprintf(message, sizeof message, "%s is not allowed on %.200s (allowed: %s)", method, url, req->match.allow);
        struct MHD_Response *r = http_error_response(405, "method_not_allowed", NULL, message);
        if (r)
            MHD_add_response_header(r, MHD_HTTP_HEADER_ALLOW, req->match.allow);
        REJECT(http_respond(conn, req, 405, r));
    }
    case HTTP_MATCH_OK:
        break;
    }

    if (route->flags & (ROUTE_F_JSON_BODY | ROUTE_F_UPLOAD)) {
        bool upload = route->flags & ROUTE_F_UPLOAD;
        size_t limit = upload ? srv->cfg.max_upload_bytes : srv->cfg.max_body_bytes;
        const char *cl = MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_CONTENT_LENGTH);
        if (cl) {
            char *end;
            errno = 0;
            unsigned long long n = strtoull(cl, &end, 10);
            if (errno || *end || cl[0] == '-')
                REJECT(http_respond_error(conn, req, 400, "bad_content_length", NULL, "Content-Length is malformed"));
            if (n > limit)
                REJECT(http_respond_error(conn, req, 413, "body_too_large", NULL,
                                          "the body of %llu bytes exceeds the limit of %zu bytes", n, limit));
        }
        const char *ct = MHD_lookup_connection_value(conn, MHD_HEADER_KIND, MHD_HTTP_HEADER_CONTENT_TYPE);
        if (header_has_body(conn) && (!cl || strcmp(cl, "0") != 0)) {
            bool ok = upload ? content_type_is(ct, "image/tiff") || content_type_is(ct, "application/octet-stream")
                             : content_type_is(ct, "application/json");
            if (!ok)
                REJECT(http_respond_error(conn, req, 415, "unsupported_media_type", NULL,
                                          "Content-Type must be %s", upload ? "image/tiff or application/octet-stream"
                                                                             : "application/json"));
        }
        req->body.limit = limit;
    }
    return true;
}

/* MHD calls this at least twice per request: after the headers, with each piece of the body, and once
 * more when the request is complete. The response is queued at that last call: libmicrohttpd 0.9.75
 * closes a keep-alive connection whose response was queued at the first call. A request that announces
 * a body is admitted at the first call, so an unwanted body is refused (413, 401, ...) before it is
 * read; that refusal closes the connection, which is what it should do. */
static enum MHD_Result on_request(void *cls, struct MHD_Connection *conn, const char *url, const char *method,
                                  const char *version, const char *upload_data, size_t *upload_data_size,
                                  void **con_cls)
{
    (void)version;
    slfmd_http *srv = cls;
    http_request *req = *con_cls;
    enum MHD_Result rc = MHD_YES;
    if (!req) {
        req = calloc(1, sizeof *req);
        if (!req)
            return MHD_NO;
        req->t0 = http_now_s();
        req->route_index = (int)http_route_count;
        *con_cls = req;
        if (header_has_body(conn)) {
            req->admitted = true;
            if (!admit(srv, conn, req, url, method, &rc))
                return rc;
        }
        return MHD_YES;
    }
    if (*upload_data_size) {
        if (!req->responded) {
            http_buf_append(&req->body, upload_data, *upload_data_size);
            if (req->body.failed) {
                /* Over the limit without a Content-Length (chunked): no response can be queued
                 * mid-body, so the connection is closed. */
                log_line(srv, "%s %.200s: body over %zu bytes, connection closed", method, url, req->body.limit);
                return MHD_NO;
            }
        }
        *upload_data_size = 0;
        return MHD_YES;
    }
    if (req->responded)
        return MHD_YES;
    if (!req->admitted) {
        req->admitted = true;
        if (!admit(srv, conn, req, url, method, &rc))
            return rc;
    }
    return http_dispatch(srv, conn, req);
}

static int code_index(unsigned status)
{
    for (int i = 0; i < HTTP_STAT_CODES - 1; i++)
        if (http_stat_codes[i] == status)
            return i;
    return HTTP_STAT_CODES - 1;
}

static void on_completed(void *cls, struct MHD_Connection *conn, void **con_cls, enum MHD_RequestTerminationCode toe)
{
    (void)conn;
    (void)toe;
    slfmd_http *srv = cls;
    http_request *req = *con_cls;
    if (!req)
        return;
    int r = req->route_index < 31 ? req->route_index : 31;
    atomic_fetch_add_explicit(&srv->requests[r][code_index(req->status)], 1, memory_order_relaxed);
    slfmd_hist_record(&srv->latency[r], http_now_s() - req->t0);
    http_buf_free(&req->body);
    free(req);
    *con_cls = NULL;
}

static void on_connection(void *cls, struct MHD_Connection *conn, void **socket_ctx, enum MHD_ConnectionNotificationCode code)
{
    (void)conn;
    (void)socket_ctx;
    slfmd_http *srv = cls;
    if (code == MHD_CONNECTION_NOTIFY_STARTED) {
        atomic_fetch_add(&srv->connections, 1);
        atomic_fetch_add(&srv->connections_total, 1);
    } else {
        atomic_fetch_sub(&srv->connections, 1);
    }
}

static size_t unescape(void *cls, struct MHD_Connection *conn, char *s)
{
    (void)cls;
    (void)conn;
    return http_unescape(s);
}

static bool is_loopback(const struct sockaddr *sa)
{
    if (sa->sa_family == AF_INET)
        return (ntohl(((const struct sockaddr_in *)sa)->sin_addr.s_addr) >> 24) == 127;
    if (sa->sa_family == AF_INET6) {
        const struct in6_addr *a = &((const struct sockaddr_in6 *)sa)->sin6_addr;
        return IN6_IS_ADDR_LOOPBACK(a) ||
               (IN6_IS_ADDR_V4MAPPED(a) && a->s6_addr[12] == 127);
    }
    return false;
}

static int open_listener(slfmd_http *srv, const char *address, unsigned port, bool *loopback)
{
    struct sockaddr_storage ss;
    memset(&ss, 0, sizeof ss);
    socklen_t len;
    struct sockaddr_in *in4 = (struct sockaddr_in *)&ss;
    struct sockaddr_in6 *in6 = (struct sockaddr_in6 *)&ss;
    if (inet_pton(AF_INET, address, &in4->sin_addr) == 1) {
        in4->sin_family = AF_INET;
        in4->sin_port = htons((uint16_t)port);
        len = sizeof *in4;
    } else if (inet_pton(AF_INET6, address, &in6->sin6_addr) == 1) {
        in6->sin6_family = AF_INET6;
        in6->sin6_port = htons((uint16_t)port);
        len = sizeof *in6;
    } else {
        return slfm_fail("listen address '%s': not a numeric IPv4 or IPv6 address", address);
    }
    if (port > 65535)
        return slfm_fail("listen port %u: must be 0 to 65535", port);
    int fd = socket(ss.ss_family, SOCK_STREAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (fd < 0)
        return slfm_fail_errno("socket");
    int one = 1;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (ss.ss_family == AF_INET6)
        setsockopt(fd, IPPROTO_IPV6, IPV6_V6ONLY, &one, sizeof one);
    if (bind(fd, (struct sockaddr *)&ss, len) < 0 || listen(fd, 128) < 0) {
        int e = errno;
        close(fd);
        errno = e;
        return slfm_fail_errno("listen %s%s%s:%u", ss.ss_family == AF_INET6 ? "[" : "", address,
                               ss.ss_family == AF_INET6 ? "]" : "", port);
    }
    struct sockaddr_storage bound;
    socklen_t blen = sizeof bound;
    getsockname(fd, (struct sockaddr *)&bound, &blen);
    srv->port = ntohs(bound.ss_family == AF_INET ? ((struct sockaddr_in *)&bound)->sin_port
                                                  : ((struct sockaddr_in6 *)&bound)->sin6_port);
    *loopback = is_loopback((struct sockaddr *)&ss);
    srv->listen_fd = fd;
    return 0;
}

slfmd_http *slfmd_http_start(const slfmd_http_config *cfg_in, const slfmd_api *api)
{
    slfmd_http *srv = calloc(1, sizeof *srv);
    if (!srv) {
        slfm_fail("out of memory");
        return NULL;
    }
    srv->listen_fd = -1;
    srv->subscription = -1;
    srv->api = api;
    srv->cfg = *cfg_in;
    slfmd_http_config *cfg = &srv->cfg;
    if (!cfg->max_body_bytes) cfg->max_body_bytes = 64 * 1024;
    if (!cfg->max_upload_bytes) cfg->max_upload_bytes = 512u * 1024 * 1024;
    if (!cfg->connection_timeout_s) cfg->connection_timeout_s = 30;
    if (!cfg->max_connections) cfg->max_connections = 256;
    if (!cfg->per_ip_connections) cfg->per_ip_connections = 64;
    if (!cfg->max_sse_clients) cfg->max_sse_clients = 32;
    if (!cfg->threads) cfg->threads = 2;
    if (!cfg->heartbeat_ms) cfg->heartbeat_ms = 15000;
    snprintf(srv->version, sizeof srv->version, "%s", cfg->version ? cfg->version : "unknown");
    srv->started_s = http_now_s();
    pthread_mutex_init(&srv->mip_lock, NULL);
    for (int i = 0; i < 32; i++)
        slfmd_hist_init(&srv->latency[i]);
    const char *address = cfg->listen_address ? cfg->listen_address : "127.0.0.1";
    bool loopback = false;
    if (!api || !api->status || !api->subscribe) {
        slfm_fail("http: the api table is incomplete");
        goto fail;
    }
    if (open_listener(srv, address, cfg->port, &loopback) < 0)
        goto fail;
    if (http_security_init(&srv->sec, cfg->token, address, loopback && !cfg->token_for_reads, cfg->allowed_hosts,
                           cfg->allowed_origins) < 0) {
        slfm_error_prefix("http");
        goto fail;
    }
    srv->hub = http_sse_hub_new(cfg->max_sse_clients, cfg->heartbeat_ms);
    if (!srv->hub) {
        slfm_fail("http: cannot start the event stream hub");
        goto fail;
    }
    srv->subscription = api->subscribe(api->ctx, http_sse_publish, srv->hub);
    if (srv->subscription < 0) {
        slfm_fail("http: cannot subscribe to the daemon's events");
        goto fail;
    }
    unsigned flags = MHD_USE_INTERNAL_POLLING_THREAD | MHD_USE_EPOLL | MHD_ALLOW_SUSPEND_RESUME | MHD_USE_ERROR_LOG;
    srv->mhd = MHD_start_daemon(flags, 0, NULL, NULL, on_request, srv,
                                MHD_OPTION_EXTERNAL_LOGGER, mhd_log, srv,   /* first, to catch every message */
                                MHD_OPTION_LISTEN_SOCKET, srv->listen_fd,
                                MHD_OPTION_THREAD_POOL_SIZE, (unsigned)cfg->threads,
                                MHD_OPTION_CONNECTION_TIMEOUT, (unsigned)cfg->connection_timeout_s,
                                MHD_OPTION_CONNECTION_LIMIT, (unsigned)cfg->max_connections,
                                MHD_OPTION_PER_IP_CONNECTION_LIMIT, (unsigned)cfg->per_ip_connections,
                                MHD_OPTION_CONNECTION_MEMORY_LIMIT, (size_t)(64 * 1024),
                                MHD_OPTION_UNESCAPE_CALLBACK, unescape, srv,
                                MHD_OPTION_NOTIFY_COMPLETED, on_completed, srv,
                                MHD_OPTION_NOTIFY_CONNECTION, on_connection, srv,
                                MHD_OPTION_END);
    if (!srv->mhd) {
        slfm_fail("http: libmicrohttpd failed to start on %s:%u", address, srv->port);
        goto fail;
    }
    srv->listen_fd = -1;   /* MHD owns the listening socket now and closes it at stop */
    return srv;
fail:
    slfmd_http_stop(srv);
    return NULL;
}

unsigned slfmd_http_port(const slfmd_http *h)
{
    return h->port;
}

void slfmd_http_stop(slfmd_http *srv)
{
    if (!srv)
        return;
    /* Order matters: no new events, then every stream ended and resumed, then MHD may stop (it must
     * never stop with suspended connections), then the hub its responses pointed into. */
    if (srv->subscription >= 0)
        srv->api->unsubscribe(srv->api->ctx, srv->subscription);
    if (srv->hub) {
        http_sse_hub_close(srv->hub);
        /* Give the resumed streams a moment (at most 2 s) to send their last chunk, so clients see a
         * clean end of stream rather than a reset. */
        for (int i = 0; srv->mhd && i < 400 && http_sse_client_count(srv->hub) > 0; i++)
            usleep(5000);
    }
    if (srv->mhd)
        MHD_stop_daemon(srv->mhd);
    http_sse_hub_free(srv->hub);
    if (srv->listen_fd >= 0)
        close(srv->listen_fd);
    for (int i = 0; i < HTTP_MIP_CACHE; i++)
        free(srv->mip[i].image);
    pthread_mutex_destroy(&srv->mip_lock);
    free(srv);
}

void slfmd_http_print_routes(FILE *out)
{
    for (size_t i = 0; i < http_route_count; i++)
        fprintf(out, "%s %s%s%s\n", http_routes[i].method, http_routes[i].pattern,
                http_routes[i].flags & ROUTE_F_ACTION ? " action" : "", http_routes[i].flags & ROUTE_F_PUBLIC ? " public" : "");
}

static const char *route_label(int i)
{
    return i < (int)http_route_count ? http_routes[i].pattern : "unmatched";
}

void http_server_metrics(slfmd_http *srv, slfmd_metrics_sink *sink)
{
    char labels[200];
    for (int r = 0; r <= (int)http_route_count && r < 32; r++) {
        for (int c = 0; c < HTTP_STAT_CODES; c++) {
            uint64_t n = atomic_load_explicit(&srv->requests[r][c], memory_order_relaxed);
            if (!n)
                continue;
            char code[8];
            if (c < HTTP_STAT_CODES - 1)
                snprintf(code, sizeof code, "%u", http_stat_codes[c]);
            else
                snprintf(code, sizeof code, "other");
            snprintf(labels, sizeof labels, "route=\"%s\",code=\"%s\"", route_label(r), code);
            slfmd_metric_counter(sink, "slfm_http_requests_total", "HTTP requests answered, by route and status",
                                 labels, (double)n);
        }
    }
    for (int r = 0; r <= (int)http_route_count && r < 32; r++) {
        if (!slfmd_hist_count(&srv->latency[r]))
            continue;
        snprintf(labels, sizeof labels, "route=\"%s\"", route_label(r));
        slfmd_hist_export(&srv->latency[r], sink, "slfm_http_request_duration_seconds",
                          "Time from the request's headers to its completion, by route", labels);
    }
    slfmd_metric_gauge(sink, "slfm_http_open_connections", "Open HTTP connections", NULL,
                       atomic_load(&srv->connections));
    slfmd_metric_counter(sink, "slfm_http_connections_total", "HTTP connections accepted", NULL,
                         (double)atomic_load(&srv->connections_total));
    slfmd_metric_gauge(sink, "slfm_http_event_clients", "Open event streams", NULL,
                       http_sse_client_count(srv->hub));
    slfmd_metric_counter(sink, "slfm_http_events_total", "Events sent to the event streams", NULL,
                         (double)http_sse_events_published(srv->hub));
    slfmd_metric_counter(sink, "slfm_http_event_clients_dropped_total",
                         "Event streams ended because the client stopped reading", NULL,
                         (double)http_sse_clients_dropped(srv->hub));
}
