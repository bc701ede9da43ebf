/* slfmd's HTTP server: the /api/v1 routes, the event stream, /metrics and the embedded live-view page,
 * over libmicrohttpd (internal epoll threads; request callbacks never block, see api.h).
 *
 * The daemon creates one with slfmd_http_start() after its core is up and stops it with
 * slfmd_http_stop() before tearing the core down. The server calls the core only through `api`,
 * subscribes to its events at start and unsubscribes at stop. Security policy: http_security.h. */
#ifndef SLFM_DAEMON_HTTP_H
#define SLFM_DAEMON_HTTP_H

#include "daemon/api.h"

#include <stdbool.h>
#include <stddef.h>
#include <stdio.h>

typedef struct {
    const char *listen_address;   /* numeric IPv4 or IPv6 address; NULL = "127.0.0.1" */
    unsigned port;                /* 0 = an ephemeral port (see slfmd_http_port) */
    const char *token;            /* the bearer token (slfmd_token_load_or_create); required */
    bool token_for_reads;         /* require the token for every /api request even on loopback (e.g.
                                     behind a reverse proxy on the same host); beyond loopback it is
                                     always required */
    const char *const *allowed_hosts;   /* extra Host names (NULL-terminated, may be NULL) */
    const char *const *allowed_origins; /* extra Origins "https://name[:port]" (NULL-terminated) */
    size_t max_body_bytes;        /* JSON bodies; 0 = 64 KiB */
    size_t max_upload_bytes;      /* POST /reconstruct bodies; 0 = 512 MiB */
    unsigned connection_timeout_s;/* idle connections are closed; 0 = 30 */
    unsigned max_connections;     /* 0 = 256 */
    unsigned per_ip_connections;  /* 0 = 64 */
    unsigned max_sse_clients;     /* 0 = 32; more get 503 too_many_clients */
    unsigned threads;             /* MHD worker threads, each with its own epoll; 0 = 2 */
    unsigned heartbeat_ms;        /* SSE comment heartbeat; 0 = 15000 */
    const char *version;          /* reported by the server header; NULL = "unknown" */
    /* Optional log sink for one-line messages (connection errors, MHD warnings); NULL = stderr with a
     * syslog priority prefix (<4> warnings, <7> for clients that went away mid-response). */
    void (*log)(void *log_ctx, const char *line);
    void *log_ctx;
} slfmd_http_config;

typedef struct slfmd_http slfmd_http;

/* Binds, starts the worker threads and subscribes to the core's events. NULL on failure with
 * slfm_error() set ("listen 127.0.0.1:8080: Address already in use"). `api` must outlive the server. */
slfmd_http *slfmd_http_start(const slfmd_http_config *cfg, const slfmd_api *api);

/* The bound port (useful with port 0). */
unsigned slfmd_http_port(const slfmd_http *h);

/* Ends every event stream (suspended connections are resumed first), stops the threads, unsubscribes,
 * closes the listener and frees. Safe with NULL. */
void slfmd_http_stop(slfmd_http *h);

/* Prints the route table, one "METHOD PATH [action] [public]" per line (HEAD is implied by GET;
 * action: needs the token; public: served without one even beyond loopback). */
void slfmd_http_print_routes(FILE *out);

#endif
