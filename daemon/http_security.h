/* Request admission: Host allow-list (DNS rebinding), Origin check (CSRF), bearer token, and the
 * token file. Pure functions of the request's headers, fuzzed with the router.
 *
 * Policy (docs/http-api.md):
 *  - Host must name this server: localhost, 127.0.0.1, [::1], the bound address, or a configured name
 *    (any port). Otherwise 403 host_not_allowed. A request without Host is 400.
 *  - Origin, when present, must be the request's own origin (http(s)://<Host>) or a configured one.
 *    Otherwise 403 origin_not_allowed.
 *  - Actions (POST/PUT) always need "Authorization: Bearer <token>"; when the server listens beyond
 *    loopback, every /api request does (the static page assets hold no data and stay public, so a
 *    browser can load the page and then send the token itself). Missing: 401 missing_token; wrong:
 *    403 invalid_token.
 */
#ifndef SLFM_DAEMON_HTTP_SECURITY_H
#define SLFM_DAEMON_HTTP_SECURITY_H

#include <stdbool.h>
#include <stddef.h>

#define HTTP_MAX_ALLOWED 16
#define HTTP_TOKEN_HEX 64    /* 32 random bytes as lowercase hex */

typedef struct {
    char token[HTTP_TOKEN_HEX + 1];
    bool loopback_only;                    /* reads need no token: a loopback listener, token_for_reads off */
    char hosts[HTTP_MAX_ALLOWED][128];     /* lowercase host names/addresses without port */
    int nhosts;
    char origins[HTTP_MAX_ALLOWED][160];   /* lowercase "scheme://host[:port]" */
    int norigins;
} http_security;

typedef struct {
    int status;             /* 0 = admitted, else the HTTP status to answer */
    const char *code;       /* error code */
    const char *message;    /* static one-line reason */
} http_verdict;

/* Sets up the policy: the token, whether the listener is loopback, the bound address, and extra allowed
 * hosts/origins (NULL-terminated lists, may be NULL). Returns 0, or -1 (slfm_error) for a bad entry. */
int http_security_init(http_security *sec, const char *token, const char *bound_address, bool loopback,
                       const char *const *extra_hosts, const char *const *extra_origins);

/* Host header value -> host part, lowercased, brackets kept for IPv6 ("[::1]"). False if malformed. */
bool http_host_name(const char *host_header, char *out, size_t cap);

http_verdict http_check_host(const http_security *sec, const char *host_header);
http_verdict http_check_origin(const http_security *sec, const char *origin, const char *host_header);
/* needs_token: the route is an action, or the listener is beyond loopback and the route is not public. */
http_verdict http_check_token(const http_security *sec, const char *authorization);

/* Constant-time comparison: the time depends only on the secret's length. */
bool http_secret_equal(const char *presented, const char *secret);

/* Reads <dir>/token, or creates it (mode 0600, 32 bytes from getrandom as hex) if missing. Refuses a
 * token file that group or others can read or that holds no valid token. out gets the token. */
int slfmd_token_load_or_create(const char *dir, char out[HTTP_TOKEN_HEX + 1]);

#endif
