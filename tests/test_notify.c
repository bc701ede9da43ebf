/* daemon/notify.h against a service manager that stops reading: this test owns the $NOTIFY_SOCKET
 * (a unix datagram socket), fills its queue itself (the kernel then refuses further datagrams, as when
 * systemd is slow), and checks that no notification call blocks (a blocking one never returns: SIGALRM
 * ends the test), that the state messages held meanwhile arrive in order once there is room (a STATUS
 * replaced by the newer one, pings dropped), that at most 16 wait (the newest), and that a manager that
 * re-creates its socket gets the next message. */
#include "daemon/notify.h"
#include "tests/check.h"
#include "tests/core_test_util.h"

#include <errno.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <unistd.h>

static int manager = -1;
static struct sockaddr_un addr = {.sun_family = AF_UNIX};

static void on_alarm(int sig)
{
    (void)sig;
    static const char msg[] = "test_notify: a notification call blocked on the full queue\n";
    ssize_t w = write(2, msg, sizeof msg - 1);
    (void)w;
    _exit(1);
}

static void bind_manager(void)
{
    manager = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    unlink(addr.sun_path);
    if (manager < 0 || bind(manager, (struct sockaddr *)&addr, sizeof addr) < 0) {
        perror("bind the manager's socket");
        exit(1);
    }
}

/* Fills the manager's queue from another socket until the kernel refuses; returns how many. */
static int fill_queue(void)
{
    int s = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    int n = 0;
    while (n < 100000 && sendto(s, "FILLER=1", 8, 0, (struct sockaddr *)&addr, sizeof addr) == 8)
        n++;
    CHECK_MSG(errno == EAGAIN || errno == EWOULDBLOCK, "filling stopped with %s", strerror(errno));
    close(s);
    return n;
}

/* Receives every queued datagram that is not filler into out[] (up to max); returns the count. */
static int drain(char out[][256], int max)
{
    int n = 0;
    char buf[1100];
    ssize_t r;
    while ((r = recv(manager, buf, sizeof buf - 1, 0)) >= 0) {
        buf[r] = '\0';
        if (strcmp(buf, "FILLER=1") != 0 && n < max)
            snprintf(out[n++], 256, "%s", buf);
    }
    return n;
}

int main(void)
{
    char *dir = test_tmpdir("notify-unit");
    snprintf(addr.sun_path, sizeof addr.sun_path, "%s/notify.sock", dir);
    bind_manager();
    setenv("NOTIFY_SOCKET", addr.sun_path, 1);
    signal(SIGALRM, on_alarm);
    alarm(60);

    CHECK_INT(slfmd_notify_open(), 0);
    CHECK(slfmd_notify_fd() >= 0);
    char got[32][256];
    slfmd_notify_ready("up");
    CHECK_INT(drain(got, 32), 1);
    CHECK(strcmp(got[0], "READY=1\nSTATUS=up") == 0);

    /* The manager stops reading. */
    int filled = fill_queue();
    fprintf(stderr, "the manager's queue took %d datagrams\n", filled);
    CHECK(filled > 0);
    slfmd_notify_reloading();
    slfmd_notify_status("s1");
    slfmd_notify_status("s2");     /* replaces s1, still waiting */
    slfmd_notify_watchdog();       /* dropped */
    slfmd_notify_ready("reloaded");
    slfmd_notify_status("s3");
    slfmd_notify_status("s4");
    slfmd_notify_watchdog();
    CHECK(slfmd_notify_pending());
    CHECK(!slfmd_notify_flush());  /* still no room */
    CHECK_INT(slfmd_notify_pings_dropped(), 2);
    CHECK_INT(slfmd_notify_messages_held(), 4);

    /* It reads again: what was held arrives in order. */
    CHECK_INT(drain(got, 32), 0);
    CHECK(slfmd_notify_flush());
    CHECK(!slfmd_notify_pending());
    int n = drain(got, 32);
    CHECK_INT(n, 4);
    static const char *const want[] = {"RELOADING=1", "STATUS=s2", "READY=1\nSTATUS=reloaded", "STATUS=s4"};
    for (int i = 0; i < 4 && i < n; i++)
        CHECK_MSG(strcmp(got[i], want[i]) == 0, "message %d: '%s', expected '%s'", i, got[i], want[i]);
    slfmd_notify_watchdog();
    CHECK_INT(drain(got, 32), 1);
    CHECK(strcmp(got[0], "WATCHDOG=1") == 0);

    /* At most 16 wait: the oldest go first. */
    fill_queue();
    for (int i = 0; i < 20; i++) {
        char s[32];
        snprintf(s, sizeof s, "n%d", i);
        slfmd_notify_stopping(s);
    }
    CHECK_INT(drain(got, 32), 0);
    n = 0;
    for (int round = 0; round < 10 && n < 32; round++) { /* more than the queue takes at once */
        bool done = slfmd_notify_flush();
        n += drain(got + n, 32 - n);
        if (done)
            break;
    }
    CHECK(!slfmd_notify_pending());
    CHECK_INT(n, 16);
    for (int i = 0; i < n; i++) {
        char s[64];
        snprintf(s, sizeof s, "STOPPING=1\nSTATUS=n%d", i + 4);
        CHECK_MSG(strcmp(got[i], s) == 0, "message %d: '%s', expected '%s'", i, got[i], s);
    }

    /* The manager goes away (messages are lost, nothing blocks) and comes back at the same address. */
    close(manager);
    unlink(addr.sun_path);
    slfmd_notify_status("nobody");
    slfmd_notify_watchdog();
    CHECK(!slfmd_notify_pending());
    bind_manager();
    slfmd_notify_status("back");
    n = drain(got, 32);
    CHECK_INT(n, 1);
    CHECK(n == 1 && strcmp(got[0], "STATUS=back") == 0);

    /* Closing with a message still held does not block either. */
    fill_queue();
    slfmd_notify_stopping("bye");
    CHECK(slfmd_notify_pending());
    slfmd_notify_close();
    CHECK(slfmd_notify_fd() < 0);
    slfmd_notify_status("after close"); /* a no-op */

    alarm(0);
    close(manager);
    test_rm_rf(dir);
    free(dir);
    return check_exit();
}
