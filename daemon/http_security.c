#include "daemon/http_security.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <arpa/inet.h>
#include <ctype.h>
#include <errno.h>
#include <fcntl.h>
#include <stdio.h>
#include <string.h>
#include <sys/random.h>
#include <sys/stat.h>
#include <unistd.h>

static void lower_copy(char *dst, size_t cap, const char *src, size_t len)
{
    size_t n = len < cap - 1 ? len : cap - 1;
    for (size_t i = 0; i < n; i++)
        dst[i] = (char)tolower((unsigned char)src[i]);
    dst[n] = '\0';
}

bool http_host_name(const char *host, char *out, size_t cap)
{
    if (!host || !*host || cap < 2)
        return false;
    size_t len = strlen(host);
    size_t name_len;
    const char *port = NULL;
    if (host[0] == '[') {
        const char *close = strchr(host, ']');
        if (!close)
            return false;
        name_len = (size_t)(close - host) + 1;
        if (close[1] == ':')
            port = close + 2;
        else if (close[1] != '\0')
            return false;
    } else {
        const char *colon = strchr(host, ':');
        if (colon && strchr(colon + 1, ':'))
            return false;   /* a bare IPv6 address is not a valid Host */
        name_len = colon ? (size_t)(colon - host) : len;
        if (colon)
            port = colon + 1;
    }
    if (port) {
        size_t plen = strlen(port);
        if (plen == 0 || plen > 5)
            return false;
        for (size_t i = 0; i < plen; i++)
            if (!isdigit((unsigned char)port[i]))
                return false;
    }
    if (name_len == 0 || name_len >= cap)
        return false;
    for (size_t i = 0; i < name_len; i++) {
        unsigned char c = (unsigned char)host[i];
        if (!(isalnum(c) || c == '-' || c == '.' || c == ':' || c == '[' || c == ']' || c == '_'))
            return false;
    }
    lower_copy(out, cap, host, name_len);
    return true;
}

static int add_host(http_security *sec, const char *name)
{
    if (sec->nhosts >= HTTP_MAX_ALLOWED)
        return slfm_fail("allowed hosts: more than %d entries", HTTP_MAX_ALLOWED);
    char tmp[160], host[128];
    size_t len = strlen(name);
    if (len == 0 || len > 100)
        return slfm_fail("allowed hosts: '%s' is not a host name or address", name);
    if (strchr(name, ':')) {
        /* Only an IPv6 address may contain colons (allowed hosts carry no port). */
        char bare[128];
        struct in6_addr a6;
        snprintf(bare, sizeof bare, "%.*s", (int)(name[0] == '[' ? len - 2 : len), name + (name[0] == '['));
        if (inet_pton(AF_INET6, bare, &a6) != 1)
            return slfm_fail("allowed hosts: '%s' is not a host name or address (no port)", name);
        snprintf(tmp, sizeof tmp, "[%s]", bare);
    } else {
        snprintf(tmp, sizeof tmp, "%s", name);
    }
    if (!http_host_name(tmp, host, sizeof host))
        return slfm_fail("allowed hosts: '%s' is not a host name or address", name);
    snprintf(sec->hosts[sec->nhosts++], sizeof sec->hosts[0], "%s", host);
    return 0;
}

int http_security_init(http_security *sec, const char *token, const char *bound_address, bool loopback,
                       const char *const *extra_hosts, const char *const *extra_origins)
{
    memset(sec, 0, sizeof *sec);
    if (!token || strlen(token) < 16 || strlen(token) > HTTP_TOKEN_HEX)
        return slfm_fail("token: must be 16 to %d characters", HTTP_TOKEN_HEX);
    snprintf(sec->token, sizeof sec->token, "%s", token);
    sec->loopback_only = loopback;
    const char *defaults[] = {"localhost", "127.0.0.1", "::1"};
    for (int i = 0; i < 3; i++)
        if (add_host(sec, defaults[i]) < 0)
            return -1;
    if (bound_address && *bound_address && strcmp(bound_address, "0.0.0.0") != 0 &&
        strcmp(bound_address, "::") != 0 && add_host(sec, bound_address) < 0)
        return -1;
    for (const char *const *h = extra_hosts; h && *h; h++)
        if (add_host(sec, *h) < 0)
            return -1;
    for (const char *const *o = extra_origins; o && *o; o++) {
        if (sec->norigins >= HTTP_MAX_ALLOWED)
            return slfm_fail("allowed origins: more than %d entries", HTTP_MAX_ALLOWED);
        if ((strncmp(*o, "http://", 7) != 0 && strncmp(*o, "https://", 8) != 0) ||
            strlen(*o) >= sizeof sec->origins[0] || strchr(strstr(*o, "//") + 2, '/'))
            return slfm_fail("allowed origins: '%s' must be scheme://host[:port] (http or https)", *o);
        lower_copy(sec->origins[sec->norigins++], sizeof sec->origins[0], *o, strlen(*o));
    }
    return 0;
}

static const http_verdict admitted = {0, NULL, NULL};

http_verdict http_check_host(const http_security *sec, const char *host_header)
{
    char name[128];
    if (!host_header)
        return (http_verdict){400, "missing_host", "the Host header is required"};
    if (!http_host_name(host_header, name, sizeof name))
        return (http_verdict){400, "bad_host", "the Host header is malformed"};
    for (int i = 0; i < sec->nhosts; i++)
        if (strcmp(name, sec->hosts[i]) == 0)
            return admitted;
    return (http_verdict){403, "host_not_allowed",
                          "the Host header does not name this server (add it to the allowed hosts)"};
}

http_verdict http_check_origin(const http_security *sec, const char *origin, const char *host_header)
{
    if (!origin)
        return admitted;
    char o[256];
    size_t olen = strlen(origin);
    if (olen >= sizeof o)
        return (http_verdict){403, "origin_not_allowed", "the Origin is not allowed"};
    lower_copy(o, sizeof o, origin, olen);
    for (int i = 0; i < sec->norigins; i++)
        if (strcmp(o, sec->origins[i]) == 0)
            return admitted;
    /* Same origin: scheme://<Host header>, compared case-insensitively. */
    if (host_header && strlen(host_header) < 200) {
        char self[256];
        for (int k = 0; k < 2; k++) {
            snprintf(self, sizeof self, "%s://%s", k ? "https" : "http", host_header);
            lower_copy(self, sizeof self, self, strlen(self));
            if (strcmp(o, self) == 0)
                return admitted;
        }
    }
    return (http_verdict){403, "origin_not_allowed",
                          "cross-origin request refused (the Origin is not this server)"};
}

bool http_secret_equal(const char *presented, const char *secret)
{
    size_t lp = strlen(presented), ls = strlen(secret);
    unsigned diff = lp != ls;
    for (size_t i = 0; i < ls; i++)
        diff |= (unsigned)((i < lp ? presented[i] : 0) ^ secret[i]);
    return diff == 0;
}

http_verdict http_check_token(const http_security *sec, const char *authorization)
{
    if (!authorization || !*authorization)
        return (http_verdict){401, "missing_token", "this request needs \"Authorization: Bearer <token>\""};
    if (strncasecmp(authorization, "Bearer ", 7) != 0)
        return (http_verdict){401, "missing_token", "the Authorization header must use the Bearer scheme"};
    const char *t = authorization + 7;
    while (*t == ' ')
        t++;
    if (!http_secret_equal(t, sec->token))
        return (http_verdict){403, "invalid_token", "the bearer token is wrong"};
    return admitted;
}

static bool valid_token_text(const char *s, size_t len)
{
    if (len < 16 || len > HTTP_TOKEN_HEX)
        return false;
    for (size_t i = 0; i < len; i++)
        if (!isxdigit((unsigned char)s[i]))
            return false;
    return true;
}

int slfmd_token_load_or_create(const char *dir, char out[HTTP_TOKEN_HEX + 1])
{
    char path[4096];
    if (snprintf(path, sizeof path, "%s/token", dir) >= (int)sizeof path)
        return slfm_fail("%s: path too long", dir);
    int fd = open(path, O_RDONLY | O_CLOEXEC | O_NOFOLLOW);
    if (fd < 0 && errno != ENOENT)
        return slfm_fail_errno("open %s", path);
    if (fd >= 0) {
        struct stat st;
        if (fstat(fd, &st) < 0) {
            close(fd);
            return slfm_fail_errno("stat %s", path);
        }
        if (!S_ISREG(st.st_mode) || (st.st_mode & 077)) {
            close(fd);
            return slfm_fail("%s: mode %03o: the token file must not be readable by group or others "
                             "(chmod 600)", path, (unsigned)(st.st_mode & 0777));
        }
        char buf[HTTP_TOKEN_HEX + 8];
        ssize_t n = read(fd, buf, sizeof buf - 1);
        close(fd);
        if (n < 0)
            return slfm_fail_errno("read %s", path);
        size_t len = (size_t)n;
        while (len && (buf[len - 1] == '\n' || buf[len - 1] == '\r' || buf[len - 1] == ' '))
            len--;
        if (!valid_token_text(buf, len))
            return slfm_fail("%s: not a token (expected 16 to %d hexadecimal characters)", path,
                             HTTP_TOKEN_HEX);
        memcpy(out, buf, len);
        out[len] = '\0';
        return 0;
    }
    if (slfm_mkdir_p(dir) < 0)
        return -1;
    unsigned char raw[HTTP_TOKEN_HEX / 2];
    size_t got = 0;
    while (got < sizeof raw) {
        ssize_t n = getrandom(raw + got, sizeof raw - got, 0);
        if (n < 0 && errno == EINTR)
            continue;
        if (n < 0)
            return slfm_fail_errno("getrandom");
        got += (size_t)n;
    }
    for (size_t i = 0; i < sizeof raw; i++)
        snprintf(out + 2 * i, 3, "%02x", raw[i]);
    char tmp[4200];
    if (snprintf(tmp, sizeof tmp, "%s.tmp.%ld", path, (long)getpid()) >= (int)sizeof tmp)
        return slfm_fail("%s: path too long", dir);
    fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC | O_NOFOLLOW, 0600);
    if (fd < 0)
        return slfm_fail_errno("create %s", tmp);
    char line[HTTP_TOKEN_HEX + 2];
    int len = snprintf(line, sizeof line, "%s\n", out);
    if (write(fd, line, (size_t)len) != len) {
        close(fd);
        unlink(tmp);
        return slfm_fail_errno("write %s", tmp);
    }
    close(fd);
    /* link() instead of rename(): two daemons starting at once must not overwrite each other's token. */
    if (link(tmp, path) < 0) {
        int e = errno;
        unlink(tmp);
        if (e == EEXIST)
            return slfmd_token_load_or_create(dir, out);
        errno = e;
        return slfm_fail_errno("create %s", path);
    }
    unlink(tmp);
    int dfd = open(dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
    if (dfd >= 0) {
        fsync(dfd);
        close(dfd);
    }
    return 0;
}
