#include "daemon/http_sse.h"

#include "daemon/http_buf.h"

#include <pthread.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define HISTORY 64
#define CLIENT_QUEUE_LIMIT (1u << 20)

typedef struct sse_client {
    struct sse_client *next;
    http_sse_hub *hub;
    struct MHD_Connection *conn;
    http_buf queue;      /* bytes not yet handed to MHD, from `sent` on */
    size_t sent;
    bool suspended;
    bool dropped;        /* its queue overflowed: end the stream */
} sse_client;

struct http_sse_hub {
    pthread_mutex_t lock;
    pthread_cond_t wake;
    pthread_t heartbeat;
    bool heartbeat_running;
    bool closing;
    unsigned max_clients, nclients, heartbeat_ms;
    sse_client *clients;
    uint64_t next_id, dropped;
    struct {
        uint64_t id;
        char *text;
    } history[HISTORY];
};

/* Caller holds the lock. */
static void wake_client(sse_client *c)
{
    if (c->suspended) {
        c->suspended = false;
        MHD_resume_connection(c->conn);
    }
}

static void enqueue(sse_client *c, const char *text, size_t len)
{
    if (c->dropped)
        return;
    if (c->queue.len - c->sent + len > CLIENT_QUEUE_LIMIT) {
        c->dropped = true;
        c->hub->dropped++;
    } else {
        http_buf_append(&c->queue, text, len);
        if (c->queue.failed) {
            c->dropped = true;
            c->hub->dropped++;
        }
    }
    wake_client(c);
}

static void *heartbeat_main(void *arg)
{
    http_sse_hub *hub = arg;
    static const char beat[] = ": heartbeat\n\n";
    pthread_mutex_lock(&hub->lock);
    while (!hub->closing) {
        struct timespec until;
        clock_gettime(CLOCK_MONOTONIC, &until);
        until.tv_sec += hub->heartbeat_ms / 1000;
        until.tv_nsec += (long)(hub->heartbeat_ms % 1000) * 1000000L;
        if (until.tv_nsec >= 1000000000L) {
            until.tv_sec++;
            until.tv_nsec -= 1000000000L;
        }
        int rc = 0;
        while (!hub->closing && rc == 0)
            rc = pthread_cond_timedwait(&hub->wake, &hub->lock, &until);
        if (hub->closing)
            break;
        for (sse_client *c = hub->clients; c; c = c->next)
            enqueue(c, beat, sizeof beat - 1);
    }
    pthread_mutex_unlock(&hub->lock);
    return NULL;
}

http_sse_hub *http_sse_hub_new(unsigned max_clients, unsigned heartbeat_ms)
{
    http_sse_hub *hub = calloc(1, sizeof *hub);
    if (!hub)
        return NULL;
    hub->max_clients = max_clients;
    hub->heartbeat_ms = heartbeat_ms ? heartbeat_ms : 15000;
    hub->next_id = 1;
    pthread_mutex_init(&hub->lock, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&hub->wake, &ca);
    pthread_condattr_destroy(&ca);
    if (pthread_create(&hub->heartbeat, NULL, heartbeat_main, hub) != 0) {
        pthread_cond_destroy(&hub->wake);
        pthread_mutex_destroy(&hub->lock);
        free(hub);
        return NULL;
    }
    hub->heartbeat_running = true;
    return hub;
}

void http_sse_publish(void *arg, slfmd_event_type type, const json_t *data)
{
    http_sse_hub *hub = arg;
    char *js = json_dumps(data, JSON_COMPACT | JSON_SORT_KEYS | JSON_ENCODE_ANY);
    if (!js)
        return;
    pthread_mutex_lock(&hub->lock);
    if (hub->closing) {
        pthread_mutex_unlock(&hub->lock);
        free(js);
        return;
    }
    uint64_t id = hub->next_id++;
    http_buf b = {0};
    /* JSON_COMPACT output has no raw newlines, so one data: line carries it. */
    http_buf_printf(&b, "id: %llu\nevent: %s\ndata: %s\n\n", (unsigned long long)id, slfmd_event_name(type), js);
    free(js);
    size_t len;
    char *text = http_buf_take(&b, &len);
    if (text) {
        for (sse_client *c = hub->clients; c; c = c->next)
            enqueue(c, text, len);
        int slot = (int)(id % HISTORY);
        free(hub->history[slot].text);
        hub->history[slot].id = id;
        hub->history[slot].text = text;
    }
    pthread_mutex_unlock(&hub->lock);
}

static ssize_t client_read(void *cls, uint64_t pos, char *buf, size_t max)
{
    (void)pos;
    sse_client *c = cls;
    http_sse_hub *hub = c->hub;
    pthread_mutex_lock(&hub->lock);
    size_t avail = c->queue.len - c->sent;
    if (avail) {
        size_t n = avail < max ? avail : max;
        memcpy(buf, c->queue.data + c->sent, n);
        c->sent += n;
        if (c->sent == c->queue.len) {
            c->queue.len = 0;
            c->sent = 0;
        } else if (c->sent > 65536) {
            memmove(c->queue.data, c->queue.data + c->sent, c->queue.len - c->sent);
            c->queue.len -= c->sent;
            c->sent = 0;
        }
        pthread_mutex_unlock(&hub->lock);
        return (ssize_t)n;
    }
    if (hub->closing || c->dropped) {
        pthread_mutex_unlock(&hub->lock);
        return MHD_CONTENT_READER_END_OF_STREAM;
    }
    c->suspended = true;
    MHD_suspend_connection(c->conn);
    pthread_mutex_unlock(&hub->lock);
    return 0;
}

static void client_free(void *cls)
{
    sse_client *c = cls;
    http_sse_hub *hub = c->hub;
    pthread_mutex_lock(&hub->lock);
    for (sse_client **p = &hub->clients; *p; p = &(*p)->next)
        if (*p == c) {
            *p = c->next;
            break;
        }
    hub->nclients--;
    pthread_mutex_unlock(&hub->lock);
    http_buf_free(&c->queue);
    free(c);
}

http_sse_open_result http_sse_open(http_sse_hub *hub, struct MHD_Connection *conn, uint64_t last_event_id,
                                   struct MHD_Response **out)
{
    *out = NULL;
    sse_client *c = calloc(1, sizeof *c);
    if (!c)
        return HTTP_SSE_NOMEM;
    c->hub = hub;
    c->conn = conn;
    pthread_mutex_lock(&hub->lock);
    http_sse_open_result result = hub->closing ? HTTP_SSE_CLOSING
                                : hub->nclients >= hub->max_clients ? HTTP_SSE_FULL : HTTP_SSE_OK;
    if (result != HTTP_SSE_OK) {
        pthread_mutex_unlock(&hub->lock);
        free(c);
        return result;
    }
    /* First bytes: the reconnection delay, then anything after Last-Event-ID still in the history. */
    http_buf_printf(&c->queue, "retry: 2000\n: slfmd event stream\n\n");
    if (last_event_id)
        for (uint64_t id = last_event_id + 1; id < hub->next_id; id++) {
            int slot = (int)(id % HISTORY);
            if (hub->history[slot].id == id && hub->history[slot].text)
                http_buf_puts(&c->queue, hub->history[slot].text);
        }
    if (c->queue.failed) {
        pthread_mutex_unlock(&hub->lock);
        http_buf_free(&c->queue);
        free(c);
        return HTTP_SSE_NOMEM;
    }
    c->next = hub->clients;
    hub->clients = c;
    hub->nclients++;
    pthread_mutex_unlock(&hub->lock);
    struct MHD_Response *r = MHD_create_response_from_callback(MHD_SIZE_UNKNOWN, 16384, client_read, c, client_free);
    if (!r) {
        client_free(c);   /* MHD calls it only for responses it created */
        return HTTP_SSE_NOMEM;
    }
    *out = r;
    return HTTP_SSE_OK;
}

unsigned http_sse_client_count(http_sse_hub *hub)
{
    pthread_mutex_lock(&hub->lock);
    unsigned n = hub->nclients;
    pthread_mutex_unlock(&hub->lock);
    return n;
}

uint64_t http_sse_events_published(http_sse_hub *hub)
{
    pthread_mutex_lock(&hub->lock);
    uint64_t n = hub->next_id - 1;
    pthread_mutex_unlock(&hub->lock);
    return n;
}

uint64_t http_sse_clients_dropped(http_sse_hub *hub)
{
    pthread_mutex_lock(&hub->lock);
    uint64_t n = hub->dropped;
    pthread_mutex_unlock(&hub->lock);
    return n;
}

void http_sse_hub_close(http_sse_hub *hub)
{
    pthread_mutex_lock(&hub->lock);
    hub->closing = true;
    for (sse_client *c = hub->clients; c; c = c->next)
        wake_client(c);
    pthread_cond_broadcast(&hub->wake);
    pthread_mutex_unlock(&hub->lock);
    if (hub->heartbeat_running) {
        pthread_join(hub->heartbeat, NULL);
        hub->heartbeat_running = false;
    }
}

void http_sse_hub_free(http_sse_hub *hub)
{
    if (!hub)
        return;
    if (hub->heartbeat_running)
        http_sse_hub_close(hub);
    for (int i = 0; i < HISTORY; i++)
        free(hub->history[i].text);
    pthread_cond_destroy(&hub->wake);
    pthread_mutex_destroy(&hub->lock);
    free(hub);
}
