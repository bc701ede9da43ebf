#include "daemon/http_routes.h"

#include <string.h>

const http_route http_routes[] = {
    {"GET", "/api/v1/status", ROUTE_STATUS, 0, NULL},
    {"GET", "/api/v1/config", ROUTE_CONFIG_GET, 0, NULL},
    {"PUT", "/api/v1/config", ROUTE_CONFIG_PUT, ROUTE_F_ACTION | ROUTE_F_JSON_BODY, NULL},
    {"POST", "/api/v1/acquisition/start", ROUTE_ACQ_START, ROUTE_F_ACTION | ROUTE_F_JSON_BODY, NULL},
    {"POST", "/api/v1/acquisition/stop", ROUTE_ACQ_STOP, ROUTE_F_ACTION | ROUTE_F_JSON_BODY, NULL},
    {"GET", "/api/v1/volumes", ROUTE_VOLUMES, 0, NULL},
    {"GET", "/api/v1/volumes/{id}", ROUTE_VOLUME, 0, NULL},
    {"GET", "/api/v1/volumes/{id}/mip.png", ROUTE_VOLUME_MIP, 0, NULL},
    {"GET", "/api/v1/frames/latest.png", ROUTE_FRAME_LATEST, 0, NULL},
    {"POST", "/api/v1/reconstruct", ROUTE_RECONSTRUCT, ROUTE_F_ACTION | ROUTE_F_UPLOAD, NULL},
    {"GET", "/api/v1/reconstruct/{id}", ROUTE_JOB, 0, NULL},
    {"GET", "/api/v1/events", ROUTE_EVENTS, 0, NULL},
    {"GET", "/api/v1/metrics", ROUTE_METRICS, 0, NULL},
    {"GET", "/api/v1/modes", ROUTE_MODES, 0, NULL},
    {"GET", "/api/v1/openapi.json", ROUTE_OPENAPI, 0, NULL},
    {"GET", "/metrics", ROUTE_METRICS, 0, NULL},
    {"GET", "/", ROUTE_STATIC, ROUTE_F_PUBLIC, "index.html"},
    {"GET", "/app.js", ROUTE_STATIC, ROUTE_F_PUBLIC, "app.js"},
    {"GET", "/style.css", ROUTE_STATIC, ROUTE_F_PUBLIC, "style.css"},
};

const size_t http_route_count = sizeof http_routes / sizeof http_routes[0];

static int hex_value(char c)
{
    if (c >= '0' && c <= '9')
        return c - '0';
    if (c >= 'a' && c <= 'f')
        return c - 'a' + 10;
    if (c >= 'A' && c <= 'F')
        return c - 'A' + 10;
    return -1;
}

size_t http_unescape(char *s)
{
    char *w = s;
    for (const char *r = s; *r; r++) {
        int hi, lo;
        if (r[0] == '%' && (hi = hex_value(r[1])) >= 0 && (lo = hex_value(r[2])) >= 0 && (hi | lo) != 0) {
            *w++ = (char)(hi * 16 + lo);
            r += 2;
        } else {
            *w++ = *r;
        }
    }
    *w = '\0';
    return (size_t)(w - s);
}

bool http_parse_id(const char *s, size_t len, uint64_t *out)
{
    if (len == 0 || len > 20 || s[0] == '0')
        return false;
    uint64_t v = 0;
    for (size_t i = 0; i < len; i++) {
        if (s[i] < '0' || s[i] > '9')
            return false;
        unsigned d = (unsigned)(s[i] - '0');
        if (v > (UINT64_MAX - d) / 10)
            return false;
        v = v * 10 + d;
    }
    *out = v;
    return true;
}

/* Matches path against pattern segment by segment. Returns 1 on a match, 0 on none, -1 when only an
 * {id} segment failed to parse (so the path has the route's shape but a bad id). */
static int match_pattern(const char *pattern, const char *path, uint64_t *id)
{
    const char *p = pattern, *s = path;
    int bad_id = 0;
    *id = 0;
    while (*p && *s) {
        if (*p != '/' || *s != '/')
            return 0;
        p++;
        s++;
        const char *pe = strchr(p, '/');
        size_t plen = pe ? (size_t)(pe - p) : strlen(p);
        const char *se = strchr(s, '/');
        size_t slen = se ? (size_t)(se - s) : strlen(s);
        if (plen == 4 && memcmp(p, "{id}", 4) == 0) {
            if (!http_parse_id(s, slen, id))
                bad_id = 1;
        } else if (plen != slen || memcmp(p, s, plen) != 0) {
            return 0;
        }
        p += plen;
        s += slen;
    }
    if (*p || *s)
        return 0;
    return bad_id ? -1 : 1;
}

static bool method_fits(const http_route *r, const char *method)
{
    if (strcmp(r->method, method) == 0)
        return true;
    return strcmp(r->method, "GET") == 0 && strcmp(method, "HEAD") == 0;
}

http_match_result http_route_match(const char *method, const char *path, http_match *m)
{
    memset(m, 0, sizeof *m);
    bool path_known = false, bad_id = false;
    size_t allow_len = 0;
    for (size_t i = 0; i < http_route_count; i++) {
        const http_route *r = &http_routes[i];
        uint64_t id;
        int k = match_pattern(r->pattern, path, &id);
        if (k == 0)
            continue;
        if (k < 0) {
            bad_id = true;
            continue;
        }
        path_known = true;
        if (method_fits(r, method)) {
            m->route = r;
            m->id = id;
            return HTTP_MATCH_OK;
        }
        const char *names = strcmp(r->method, "GET") == 0 ? "GET, HEAD" : r->method;
        size_t n = strlen(names);
        if (allow_len + n + 2 < sizeof m->allow) {
            if (allow_len) {
                memcpy(m->allow + allow_len, ", ", 2);
                allow_len += 2;
            }
            memcpy(m->allow + allow_len, names, n);
            allow_len += n;
            m->allow[allow_len] = '\0';
        }
    }
    if (path_known)
        return HTTP_MATCH_BAD_METHOD;
    return bad_id ? HTTP_MATCH_BAD_ID : HTTP_MATCH_NOT_FOUND;
}
