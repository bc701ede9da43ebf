/* libFuzzer target: the request router, URL decoding and the Host/Origin/token checks.
 * Input: a method selector byte, then NUL-separated path, Host, Origin and Authorization values. */
#include "daemon/http_routes.h"
#include "daemon/http_security.h"

#include <stdlib.h>
#include <string.h>

static const char *const methods[] = {"GET", "HEAD", "POST", "PUT", "DELETE", "OPTIONS", "PATCH", ""};

int LLVMFuzzerTestOneInput(const unsigned char *data, size_t size)
{
    if (size < 1)
        return 0;
    const char *method = methods[data[0] % 8];
    char *buf = malloc(size + 1);
    memcpy(buf, data + 1, size - 1);
    buf[size - 1] = '\0';
    buf[size] = '\0';
    const char *parts[4] = {"", NULL, NULL, NULL};
    char *p = buf;
    for (int i = 0; i < 4 && p <= buf + size - 1; i++) {
        parts[i] = p;
        p += strlen(p) + 1;
    }
    char *path = strdup(parts[0]);
    size_t n = http_unescape(path);
    if (n != strlen(path))
        abort();   /* decoding must never produce a NUL */
    http_match m;
    http_match_result r = http_route_match(method, path, &m);
    if (r == HTTP_MATCH_OK && (!m.route || (strstr(m.route->pattern, "{id}") && m.id == 0)))
        abort();
    static http_security sec;
    static int ready;
    if (!ready) {
        const char *hosts[] = {"rig.lab.example", NULL};
        const char *origins[] = {"https://viewer.lab.example", NULL};
        if (http_security_init(&sec, "0123456789abcdef0123456789abcdef", "127.0.0.1", true, hosts, origins) < 0)
            abort();
        ready = 1;
    }
    char name[128];
    http_host_name(parts[1] ? parts[1] : "", name, sizeof name);
    http_verdict v = http_check_host(&sec, parts[1]);
    if (v.status == 0 && !parts[1])
        abort();
    http_check_origin(&sec, parts[2], parts[1]);
    v = http_check_token(&sec, parts[3]);
    if (v.status == 0 && (!parts[3] || !strstr(parts[3], "0123456789abcdef0123456789abcdef")))
        abort();   /* admitted without the token */
    free(path);
    free(buf);
    return 0;
}
