/* The event stream under a client that stops reading: the server keeps streaming to the others, drops
 * the stuck one once 1 MiB is queued for it (counted in /metrics), and then ends its stream. The events
 * are published straight into the server's subscription, as the daemon core would. */
#include "daemon/http.h"
#include "tests/check.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <pthread.h>
#include <stdatomic.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

static slfmd_event_fn subscriber;
static void *subscriber_user;

static json_t *fake_status(void *ctx)
{
    (void)ctx;
    return json_pack("{s:s}", "state", "idle");
}

static int fake_subscribe(void *ctx, slfmd_event_fn fn, void *user)
{
    (void)ctx;
    subscriber = fn;
    subscriber_user = user;
    return 0;
}

static void fake_unsubscribe(void *ctx, int id)
{
    (void)ctx;
    (void)id;
    subscriber = NULL;
}

static unsigned port;

static int open_stream(int rcvbuf)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    if (rcvbuf)
        setsockopt(fd, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
    inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
    struct timeval tv = {20, 0};
    setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) < 0)
        return -1;
    const char req[] = "GET /api/v1/events HTTP/1.1\r\nHost: 127.0.0.1\r\n\r\n";
    send(fd, req, sizeof req - 1, MSG_NOSIGNAL);
    return fd;
}

/* Counts "event: " occurrences until want are seen or the stream ends. */
typedef struct {
    int fd, want;
    atomic_int seen;
    long bytes;
} reader;

static void *read_all(void *arg)
{
    reader *r = arg;
    static char buf[1 << 16];
    char tail[8] = "";
    while (atomic_load(&r->seen) < r->want) {
        ssize_t k = recv(r->fd, buf, sizeof buf, 0);
        if (k <= 0)
            break;
        r->bytes += k;
        /* Count markers, including one split across reads (keep the last 7 bytes). */
        char joined[sizeof buf + 8];
        size_t tl = strlen(tail);
        memcpy(joined, tail, tl);
        memcpy(joined + tl, buf, (size_t)k);
        joined[tl + (size_t)k] = '\0';
        for (char *p = joined; (p = memmem(p, tl + (size_t)k - (size_t)(p - joined), "event: ", 7)); p += 7)
            atomic_fetch_add(&r->seen, 1);
        size_t keep = (size_t)k + tl < 7 ? (size_t)k + tl : 7;
        memcpy(tail, joined + tl + (size_t)k - keep, keep);
        tail[keep] = '\0';
    }
    return NULL;
}

static long metric(const char *name)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
    inet_pton(AF_INET, "127.0.0.1", &a.sin_addr);
    if (connect(fd, (struct sockaddr *)&a, sizeof a) < 0)
        return -1;
    const char req[] = "GET /metrics HTTP/1.1\r\nHost: 127.0.0.1\r\nConnection: close\r\n\r\n";
    send(fd, req, sizeof req - 1, MSG_NOSIGNAL);
    static char buf[1 << 17];
    size_t n = 0;
    ssize_t k;
    while (n < sizeof buf - 1 && (k = recv(fd, buf + n, sizeof buf - 1 - n, 0)) > 0)
        n += (size_t)k;
    buf[n] = '\0';
    close(fd);
    char pat[128];
    snprintf(pat, sizeof pat, "\n%s ", name);
    const char *p = strstr(buf, pat);
    return p ? strtol(p + strlen(pat), NULL, 10) : -1;
}

int main(void)
{
    slfmd_api api = {.status = fake_status, .subscribe = fake_subscribe, .unsubscribe = fake_unsubscribe};
    slfmd_http_config cfg = {.token = "0123456789abcdef0123456789abcdef", .heartbeat_ms = 60000};
    slfmd_http *h = slfmd_http_start(&cfg, &api);
    if (!h)
        SKIP_TEST("cannot start the server here");
    port = slfmd_http_port(h);

    int stuck = open_stream(4096);
    reader fast = {.fd = open_stream(0), .want = 60};
    CHECK(stuck >= 0 && fast.fd >= 0);
    char head[256];
    CHECK(recv(stuck, head, sizeof head, 0) > 0);   /* the stream is open; from now on it never reads */
    pthread_t t;
    pthread_create(&t, NULL, read_all, &fast);
    struct timespec pause = {0, 20000000};
    nanosleep(&pause, NULL);   /* both streams registered */

    /* 60 events of 64 KiB: 3.8 MiB, more than the stuck client's socket buffers plus its 1 MiB queue. */
    static char big[65536 + 1];
    memset(big, 'x', sizeof big - 1);
    json_t *data = json_pack("{s:s}", "payload", big);
    for (int i = 0; i < 60; i++) {
        subscriber(subscriber_user, SLFMD_EVENT_ERROR, data);
        nanosleep(&pause, NULL);
    }
    json_decref(data);
    pthread_join(t, NULL);
    CHECK_INT(atomic_load(&fast.seen), 60);            /* the reading client got everything */
    CHECK_INT(metric("slfm_http_event_clients_dropped_total"), 1);

    /* The stuck client's stream ends once it reads what was already sent. */
    reader rest = {.fd = stuck, .want = 1000};
    read_all(&rest);
    CHECK_MSG(rest.seen < 60, "the stuck client received %d events", atomic_load(&rest.seen));
    CHECK_INT(metric("slfm_http_event_clients"), 1);   /* only the fast one remains */
    close(stuck);
    close(fast.fd);
    slfmd_http_stop(h);
    return check_exit();
}
