/* The HTTP route table and its matcher: pure functions of (method, path), no I/O, fuzzed
 * (tests/fuzz/fuzz_router.c). The table is the single source of truth for what the server serves;
 * `slfmd-mock --routes` prints it and tests/py/test_http_openapi.py checks it against proto/openapi.json. */
#ifndef SLFM_DAEMON_HTTP_ROUTES_H
#define SLFM_DAEMON_HTTP_ROUTES_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef enum {
    ROUTE_STATUS,
    ROUTE_CONFIG_GET,
    ROUTE_CONFIG_PUT,
    ROUTE_ACQ_START,
    ROUTE_ACQ_STOP,
    ROUTE_VOLUMES,
    ROUTE_VOLUME,
    ROUTE_VOLUME_MIP,
    ROUTE_FRAME_LATEST,
    ROUTE_RECONSTRUCT,
    ROUTE_JOB,
    ROUTE_EVENTS,
    ROUTE_METRICS,
    ROUTE_MODES,
    ROUTE_OPENAPI,
    ROUTE_STATIC,
} http_route_id;

enum {
    ROUTE_F_ACTION = 1 << 0,   /* changes state: POST/PUT, always needs the bearer token */
    ROUTE_F_JSON_BODY = 1 << 1,/* reads a JSON object body (bounded) */
    ROUTE_F_UPLOAD = 1 << 2,   /* reads a large binary body (upload limit) */
    ROUTE_F_PUBLIC = 1 << 3,   /* static page assets: served without a token even beyond loopback */
};

typedef struct {
    const char *method;    /* "GET" (HEAD is accepted too), "POST" or "PUT" */
    const char *pattern;   /* "/api/v1/volumes/{id}": literal segments and {id} (a decimal u64 > 0) */
    http_route_id id;
    unsigned flags;
    const char *asset;     /* ROUTE_STATIC: the embedded asset's name */
} http_route;

extern const http_route http_routes[];
extern const size_t http_route_count;

typedef enum {
    HTTP_MATCH_OK = 0,
    HTTP_MATCH_NOT_FOUND,      /* 404 */
    HTTP_MATCH_BAD_METHOD,     /* 405: the path exists with other methods (see allow) */
    HTTP_MATCH_BAD_ID,         /* 400: an {id} segment that is not a decimal number in 1..2^64-1 */
} http_match_result;

typedef struct {
    const http_route *route;
    uint64_t id;               /* the {id} parameter, 0 if the pattern has none */
    char allow[64];            /* for BAD_METHOD: "GET, HEAD" / "POST" ... */
} http_match;

/* path: the decoded request path without the query string. Any byte sequence is accepted. */
http_match_result http_route_match(const char *method, const char *path, http_match *m);

/* Percent-decodes s in place (the URL path and query values; '+' stays '+' in paths, MHD handles
 * query '+'), returns the new length. "%00" and malformed escapes are left as they are, so a decoded
 * string never holds a NUL that would cut it short. */
size_t http_unescape(char *s);

/* Strict decimal u64 parse of [s, s+len): digits only, no sign, no leading zeros, value > 0. */
bool http_parse_id(const char *s, size_t len, uint64_t *out);

#endif
