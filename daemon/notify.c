/* The sd_notify protocol without blocking (see notify.h). */
#include "daemon/notify.h"

#include "daemon/log.h"

#include <errno.h>
#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <systemd/sd-daemon.h>
#include <unistd.h>

#define PENDING_MAX 16
#define MESSAGE_MAX 1024

typedef struct {
    char text[MESSAGE_MAX];
    bool status_only; /* may be replaced by a newer STATUS-only message */
} message;

static struct {
    int fd;                       /* -1: off */
    struct sockaddr_un addr;
    socklen_t addr_len;
    char name[sizeof(((struct sockaddr_un *)0)->sun_path) + 1];
    message q[PENDING_MAX];
    int head, len;
    bool holding_logged, lost_logged;
    uint64_t pings_dropped, held, lost;
} st = {.fd = -1};

uint64_t slfmd_notify_watchdog_usec(void)
{
    uint64_t usec = 0;
    return sd_watchdog_enabled(0, &usec) > 0 ? usec : 0;
}

int slfmd_notify_open(void)
{
    const char *e = getenv("NOTIFY_SOCKET");
    if (st.fd >= 0) {
        close(st.fd);
        st.fd = -1;
    }
    st.pings_dropped = st.held = st.lost = 0;
    if (!e || !*e)
        return 0;
    size_t len = strlen(e);
    if ((e[0] != '/' && e[0] != '@') || len >= sizeof st.addr.sun_path) {
        log_warn("notify: $NOTIFY_SOCKET '%s' is neither a socket path nor an @abstract name; not notifying systemd", e);
        return -1;
    }
    memset(&st.addr, 0, sizeof st.addr);
    st.addr.sun_family = AF_UNIX;
    memcpy(st.addr.sun_path, e, len);
    if (e[0] == '@')
        st.addr.sun_path[0] = '\0'; /* abstract: the name is exactly the bytes after the NUL */
    st.addr_len = (socklen_t)(offsetof(struct sockaddr_un, sun_path) + len + (e[0] == '/' ? 1 : 0));
    snprintf(st.name, sizeof st.name, "%s", e);
    int fd = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    if (fd < 0) {
        log_warn("notify: socket: %s; not notifying systemd", strerror(errno));
        return -1;
    }
    /* Connected, so that a full queue at the manager is EAGAIN here and its draining is EPOLLOUT. A
     * socket that is not there yet is retried at each message. */
    if (connect(fd, (struct sockaddr *)&st.addr, st.addr_len) < 0)
        log_warn("notify: connect %s: %s (retried with each message)", st.name, strerror(errno));
    st.fd = fd;
    return 0;
}

/* 0 sent, 1 the manager's queue is full (try later), -1 not deliverable (the manager is gone). */
static int send_now(const char *text)
{
    for (int attempt = 0; attempt < 2; attempt++) {
        if (send(st.fd, text, strlen(text), MSG_DONTWAIT | MSG_NOSIGNAL) >= 0)
            return 0;
        if (errno == EAGAIN || errno == EWOULDBLOCK)
            return 1;
        if (errno == EINTR)
            continue;
        /* Not connected, refused (the manager re-created its socket) or another error: connect the same
         * descriptor again (a datagram socket may) and retry once. */
        if (connect(st.fd, (struct sockaddr *)&st.addr, st.addr_len) < 0 && errno != EISCONN)
            break;
    }
    if (!st.lost_logged) {
        log_warn("notify: cannot send to %s: %s (messages are lost until it accepts them again)", st.name,
                 strerror(errno));
        st.lost_logged = true;
    }
    st.lost++;
    return -1;
}

static void hold(const char *text, bool status_only)
{
    if (st.len > 0 && status_only) {
        message *last = &st.q[(st.head + st.len - 1) % PENDING_MAX];
        if (last->status_only) {
            snprintf(last->text, sizeof last->text, "%s", text);
            return;
        }
    }
    if (st.len == PENDING_MAX) {
        /* Make room: the oldest STATUS-only message, else the oldest of all. */
        int victim = 0;
        for (int i = 0; i < st.len; i++)
            if (st.q[(st.head + i) % PENDING_MAX].status_only) {
                victim = i;
                break;
            }
        for (int i = victim; i > 0; i--)
            st.q[(st.head + i) % PENDING_MAX] = st.q[(st.head + i - 1) % PENDING_MAX];
        st.head = (st.head + 1) % PENDING_MAX;
        st.len--;
        st.lost++;
    }
    message *m = &st.q[(st.head + st.len) % PENDING_MAX];
    snprintf(m->text, sizeof m->text, "%s", text);
    m->status_only = status_only;
    st.len++;
    st.held++;
    if (!st.holding_logged) {
        log_warn("notify: the service manager is not reading %s (its queue is full): holding state messages and "
                 "dropping watchdog pings until it reads again",
                 st.name);
        st.holding_logged = true;
    }
}

bool slfmd_notify_flush(void)
{
    if (st.fd < 0)
        return true;
    while (st.len > 0) {
        if (send_now(st.q[st.head].text) == 1)
            return false;
        st.head = (st.head + 1) % PENDING_MAX; /* sent, or lost for good */
        st.len--;
    }
    if (st.holding_logged) {
        log_info("notify: the service manager reads again (%llu watchdog pings dropped so far)",
                 (unsigned long long)st.pings_dropped);
        st.holding_logged = false;
    }
    return true;
}

static void submit(const char *text, bool status_only)
{
    if (st.fd < 0)
        return;
    if (slfmd_notify_flush() && send_now(text) != 1)
        return;
    hold(text, status_only);
}

static void send_with_status(const char *head, const char *status)
{
    char text[MESSAGE_MAX];
    if (status)
        snprintf(text, sizeof text, "%s%sSTATUS=%s", head, *head ? "\n" : "", status);
    else
        snprintf(text, sizeof text, "%s", head);
    if (text[0])
        submit(text, !*head);
}

void slfmd_notify_ready(const char *status) { send_with_status("READY=1", status); }
void slfmd_notify_status(const char *status) { send_with_status("", status); }
void slfmd_notify_stopping(const char *status) { send_with_status("STOPPING=1", status); }
void slfmd_notify_reloading(void) { send_with_status("RELOADING=1", NULL); }

void slfmd_notify_watchdog(void)
{
    if (st.fd < 0)
        return;
    if (!slfmd_notify_flush() || send_now("WATCHDOG=1") == 1)
        st.pings_dropped++;
}

void slfmd_notify_close(void)
{
    if (st.fd < 0)
        return;
    if (!slfmd_notify_flush())
        log_warn("notify: %d message(s) to %s never delivered (the service manager did not read them), the first: %.*s",
                 st.len, st.name, (int)strcspn(st.q[st.head].text, "\n"), st.q[st.head].text);
    st.len = st.head = 0;
    st.holding_logged = st.lost_logged = false;
    close(st.fd);
    st.fd = -1;
}

int slfmd_notify_fd(void) { return st.fd; }
bool slfmd_notify_pending(void) { return st.len > 0; }
uint64_t slfmd_notify_pings_dropped(void) { return st.pings_dropped; }
uint64_t slfmd_notify_messages_held(void) { return st.held; }
