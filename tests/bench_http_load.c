/* Load benchmark of the HTTP server: N clients polling /api/v1/status over keep-alive connections,
 * M event-stream clients, K clients downloading the newest volume in a loop, for T seconds, while the
 * rig acquires. Reports errors, p50/p99 status latency under load against a one-client baseline
 * measured in the same run, event and download throughput, and the rig's frame and cycle counters
 * over the run (frames dropped because of the HTTP load must stay 0).
 *
 * By default it runs the server in-process over the mock rig; --url points it at a running slfmd
 * (with --token-file for the acquisition start). Exit status 1 if any request failed. */
#include "daemon/api_mock.h"
#include "daemon/http.h"

#include <arpa/inet.h>
#include <errno.h>
#include <math.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static char host[64] = "127.0.0.1";
static unsigned port;
static char token[128];
static atomic_bool running;
static atomic_long errors, sse_events, download_bytes, downloads_done;

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (double)ts.tv_sec + (double)ts.tv_nsec * 1e-9;
}

static int connect_server(void)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    if (fd < 0)
        return -1;
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
    inet_pton(AF_INET, host, &a.sin_addr);
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    struct timeval tv = {10, 0};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) < 0) {
        close(fd);
        return -1;
    }
    return fd;
}

typedef struct {
    char *data;
    size_t len, cap;
} rbuf;

/* Sends a GET and reads one full response (Content-Length bodies only). Returns the status or -1;
 * the body is left in b (b->len bytes from body_at). */
static int get(int fd, const char *path, rbuf *b, size_t *body_at, size_t *body_len)
{
    char req[512];
    int n = snprintf(req, sizeof req, "GET %s HTTP/1.1\r\nHost: %s:%u\r\n%s%s%s\r\n", path, host, port,
                     token[0] ? "Authorization: Bearer " : "", token, token[0] ? "\r\n" : "");
    if (send(fd, req, (size_t)n, MSG_NOSIGNAL) != n)
        return -1;
    b->len = 0;
    size_t head_end = 0, need = 0;
    int status = -1;
    for (;;) {
        if (b->cap - b->len < 65536) {
            b->cap = b->cap ? b->cap * 2 : 1 << 17;
            b->data = realloc(b->data, b->cap);
        }
        ssize_t k = recv(fd, b->data + b->len, b->cap - b->len - 1, 0);
        if (k <= 0)
            return -1;
        b->len += (size_t)k;
        b->data[b->len] = '\0';
        if (!head_end) {
            char *e = strstr(b->data, "\r\n\r\n");
            if (!e)
                continue;
            head_end = (size_t)(e - b->data) + 4;
            status = atoi(b->data + 9);
            char *cl = strcasestr(b->data, "\r\nContent-Length:");
            if (!cl || cl > e)
                return -1;
            need = head_end + strtoull(cl + 17, NULL, 10);
        }
        if (b->len >= need) {
            *body_at = head_end;
            *body_len = need - head_end;
            return status;
        }
    }
}

typedef struct {
    double *lat;
    size_t n, cap;
    double until;
} poller;

static void *status_client(void *arg)
{
    poller *p = arg;
    rbuf b = {0};
    int fd = -1;
    while (atomic_load(&running) && now_s() < p->until) {
        if (fd < 0 && (fd = connect_server()) < 0) {
            atomic_fetch_add(&errors, 1);
            usleep(10000);
            continue;
        }
        size_t at, len;
        double t0 = now_s();
        int st = get(fd, "/api/v1/status", &b, &at, &len);
        double dt = now_s() - t0;
        if (st != 200) {
            atomic_fetch_add(&errors, 1);
            close(fd);
            fd = -1;
            continue;
        }
        if (p->n == p->cap) {
            p->cap = p->cap ? p->cap * 2 : 4096;
            p->lat = realloc(p->lat, p->cap * sizeof(double));
        }
        p->lat[p->n++] = dt;
    }
    if (fd >= 0)
        close(fd);
    free(b.data);
    return NULL;
}

static void *sse_client(void *arg)
{
    (void)arg;
    char buf[65536];
    while (atomic_load(&running)) {
        int fd = connect_server();
        if (fd < 0) {
            atomic_fetch_add(&errors, 1);
            usleep(100000);
            continue;
        }
        struct timeval tv = {1, 0};
        setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
        char req[256];
        int n = snprintf(req, sizeof req, "GET /api/v1/events HTTP/1.1\r\nHost: %s:%u\r\n%s%s%s\r\n", host, port,
                         token[0] ? "Authorization: Bearer " : "", token, token[0] ? "\r\n" : "");
        send(fd, req, (size_t)n, MSG_NOSIGNAL);
        bool header_ok = false;
        while (atomic_load(&running)) {
            ssize_t k = recv(fd, buf, sizeof buf - 1, 0);
            if (k < 0 && (errno == EAGAIN || errno == EWOULDBLOCK))
                continue;
            if (k <= 0) {
                if (atomic_load(&running))
                    atomic_fetch_add(&errors, 1);   /* the stream ended under load */
                break;
            }
            buf[k] = '\0';
            if (!header_ok) {
                if (strncmp(buf, "HTTP/1.1 200", 12) != 0) {
                    atomic_fetch_add(&errors, 1);
                    break;
                }
                header_ok = true;
            }
            for (char *p = buf; (p = strstr(p, "\nevent: ")); p++)
                atomic_fetch_add(&sse_events, 1);
        }
        close(fd);
    }
    return NULL;
}

static void *download_client(void *arg)
{
    (void)arg;
    rbuf b = {0};
    int fd = -1;
    char path[128];
    while (atomic_load(&running)) {
        if (fd < 0 && (fd = connect_server()) < 0) {
            atomic_fetch_add(&errors, 1);
            usleep(10000);
            continue;
        }
        size_t at, len;
        if (get(fd, "/api/v1/status", &b, &at, &len) != 200) {
            atomic_fetch_add(&errors, 1);
            close(fd);
            fd = -1;
            continue;
        }
        const char *lv = strstr(b.data + at, "\"last_volume_id\":");
        unsigned long long id = lv ? strtoull(lv + 17, NULL, 10) : 0;
        if (!id) {
            usleep(50000);
            continue;
        }
        snprintf(path, sizeof path, "/api/v1/volumes/%llu?format=raw", id);
        int st = get(fd, path, &b, &at, &len);
        if (st == 200) {
            atomic_fetch_add(&download_bytes, (long)len);
            atomic_fetch_add(&downloads_done, 1);
        } else if (st != 404) {   /* 404: evicted between status and fetch, which is allowed */
            atomic_fetch_add(&errors, 1);
            close(fd);
            fd = -1;
        }
    }
    if (fd >= 0)
        close(fd);
    free(b.data);
    return NULL;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static void percentiles(poller *ps, int n, double *p50, double *p99, size_t *count)
{
    size_t total = 0;
    for (int i = 0; i < n; i++)
        total += ps[i].n;
    double *all = malloc((total ? total : 1) * sizeof(double));
    size_t k = 0;
    for (int i = 0; i < n; i++)
        for (size_t j = 0; j < ps[i].n; j++)
            all[k++] = ps[i].lat[j];
    qsort(all, total, sizeof(double), cmp_double);
    *p50 = total ? all[total / 2] * 1e3 : NAN;
    *p99 = total ? all[(size_t)((double)total * 0.99)] * 1e3 : NAN;
    *count = total;
    free(all);
}

static long counter_of(const char *key)
{
    int fd = connect_server();
    rbuf b = {0};
    size_t at, len;
    long v = -1;
    if (fd >= 0 && get(fd, "/api/v1/status", &b, &at, &len) == 200) {
        char pat[64];
        snprintf(pat, sizeof pat, "\"%s\":", key);
        const char *p = strstr(b.data + at, pat);
        if (p) {
            p += strlen(pat);
            while (*p == '{' || *p == '"' || (*p >= 'a' && *p <= 'z') || *p == ':' || *p == '_')
                p++;   /* cycles_dropped is an object of reasons: take its first count */
            v = strtol(p, NULL, 10);
        }
    }
    if (fd >= 0)
        close(fd);
    free(b.data);
    return v;
}

int main(int argc, char **argv)
{
    int seconds = 60, nstatus = 50, nsse = 5, ndl = 2;
    const char *url = NULL, *token_file = NULL;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (!v) {
            fprintf(stderr, "bench_http_load: %s needs a value\n", a);
            return 2;
        }
        if (strcmp(a, "--seconds") == 0) seconds = atoi(v);
        else if (strcmp(a, "--status-clients") == 0) nstatus = atoi(v);
        else if (strcmp(a, "--event-clients") == 0) nsse = atoi(v);
        else if (strcmp(a, "--downloads") == 0) ndl = atoi(v);
        else if (strcmp(a, "--url") == 0) url = v;
        else if (strcmp(a, "--token-file") == 0) token_file = v;
        else {
            fprintf(stderr, "usage: bench_http_load [--seconds N] [--status-clients N] [--event-clients N] "
                            "[--downloads N] [--url http://127.0.0.1:PORT --token-file F]\n");
            return 2;
        }
        i++;
    }
    if (seconds < 1 || nstatus < 1 || nsse < 0 || ndl < 0 || nstatus > 1000) {
        fprintf(stderr, "bench_http_load: a count is out of range\n");
        return 2;
    }
    slfmd_mock *mock = NULL;
    slfmd_http *http = NULL;
    if (url) {
        if (sscanf(url, "http://%63[^:]:%u", host, &port) != 2) {
            fprintf(stderr, "bench_http_load: --url %s: expected http://ADDRESS:PORT\n", url);
            return 2;
        }
        if (token_file) {
            FILE *f = fopen(token_file, "r");
            if (!f || !fgets(token, sizeof token, f)) {
                fprintf(stderr, "bench_http_load: cannot read %s\n", token_file);
                return 1;
            }
            fclose(f);
            token[strcspn(token, "\r\n")] = '\0';
        }
    } else {
        slfmd_mock_options mo = {.seed = 1, .version = "bench", .retain = 16};
        mock = slfmd_mock_new(&mo);
        const slfmd_api *api = slfmd_mock_api(mock);
        json_t *patch = json_pack("{s:{s:f}, s:{s:i, s:i, s:i}, s:{s:i, s:i}}", "acquisition", "rate_hz", 10.0, "volume",
                                  "nz", 32, "ny", 128, "nx", 128, "camera", "height", 512, "width", 512);
        slfmd_api_error err;
        api->config_put(api->ctx, patch, NULL, &err);
        json_decref(patch);
        snprintf(token, sizeof token, "0123456789abcdef0123456789abcdef");
        slfmd_http_config hc = {.token = token, .per_ip_connections = (unsigned)(nstatus + nsse + ndl + 16),
                                .max_connections = (unsigned)(nstatus + nsse + ndl + 64), .threads = 2,
                                .max_sse_clients = (unsigned)(nsse + 4), .version = "bench"};
        http = slfmd_http_start(&hc, api);
        if (!http) {
            fprintf(stderr, "bench_http_load: cannot start the server\n");
            return 1;
        }
        port = slfmd_http_port(http);
        slfmd_acquisition_request acq = {.mode = SLFMD_MODE_SERENET};
        api->acquisition_start(api->ctx, &acq, &err);
        usleep(300000);
    }
    atomic_store(&running, true);
    printf("bench_http_load: %s:%u, %d s, %d status clients, %d event clients, %d downloaders%s\n", host, port,
           seconds, nstatus, nsse, ndl, url ? "" : " (in-process server, mock rig at 10 volumes/s of 32x128x128)");

    /* Baseline: one client, no other load, 2 s. */
    poller base = {.until = now_s() + 2.0};
    pthread_t bt;
    pthread_create(&bt, NULL, status_client, &base);
    pthread_join(bt, NULL);
    double b50, b99;
    size_t bn;
    percentiles(&base, 1, &b50, &b99, &bn);

    long frames0 = counter_of("frames_in"), dropped0 = counter_of("cycles_dropped");
    long errors_before = atomic_load(&errors);
    poller *ps = calloc((size_t)nstatus, sizeof *ps);
    pthread_t *th = calloc((size_t)(nstatus + nsse + ndl), sizeof *th);
    double t0 = now_s();
    for (int i = 0; i < nstatus; i++) {
        ps[i].until = t0 + seconds;
        pthread_create(&th[i], NULL, status_client, &ps[i]);
    }
    for (int i = 0; i < nsse; i++)
        pthread_create(&th[nstatus + i], NULL, sse_client, NULL);
    for (int i = 0; i < ndl; i++)
        pthread_create(&th[nstatus + nsse + i], NULL, download_client, NULL);
    for (int i = 0; i < nstatus; i++)
        pthread_join(th[i], NULL);
    atomic_store(&running, false);
    for (int i = nstatus; i < nstatus + nsse + ndl; i++)
        pthread_join(th[i], NULL);
    double elapsed = now_s() - t0;
    long frames1 = counter_of("frames_in"), dropped1 = counter_of("cycles_dropped");

    double p50, p99;
    size_t n;
    percentiles(ps, nstatus, &p50, &p99, &n);
    long errs = atomic_load(&errors) - errors_before;
    printf("baseline (1 client):  %zu requests, p50 %.3f ms, p99 %.3f ms\n", bn, b50, b99);
    printf("under load:           %zu status requests (%.0f/s), p50 %.3f ms, p99 %.3f ms\n", n, (double)n / elapsed, p50,
           p99);
    printf("ratio to baseline:    p50 x%.1f, p99 x%.1f\n", p50 / b50, p99 / b99);
    printf("event streams:        %ld events received\n", atomic_load(&sse_events));
    printf("downloads:            %ld volumes, %.1f MB/s\n", atomic_load(&downloads_done),
           (double)atomic_load(&download_bytes) / elapsed / 1e6);
    printf("rig:                  %ld frames in, %ld cycles dropped during the run\n", frames1 - frames0,
           dropped1 - dropped0);
    printf("errors:               %ld\n", errs);
    for (int i = 0; i < nstatus; i++)
        free(ps[i].lat);
    free(ps);
    free(th);
    free(base.lat);
    slfmd_http_stop(http);
    slfmd_mock_free(mock);
    return errs == 0 && (dropped1 - dropped0) == 0 ? 0 : 1;
}
