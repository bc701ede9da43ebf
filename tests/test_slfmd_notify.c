/* slfmd as systemd runs it: this test owns $NOTIFY_SOCKET (a unix datagram socket) and starts
 * `slfmd --sim --config F --start` recording, then checks
 *   - READY=1 (after the devices and the listener are up) and STATUS= lines;
 *   - WATCHDOG=1 arriving periodically ($WATCHDOG_USEC = 300 ms: every 150 ms);
 *   - SIGHUP with a broken configuration: RELOADING=1, READY=1, "rejected" in the log, still running;
 *     SIGHUP with a good one: reloaded;
 *   - SIGTERM mid-acquisition: STOPPING=1, exit status 0, and the recording complete and readable,
 *     every frame intact and correctly labelled, nothing queued left unwritten.
 * With "full-queue": the service manager stops reading. The test fills its own socket's queue (the
 * kernel then refuses further datagrams, as when systemd is slow), and checks that slfmd still handles
 * SIGHUP and delivers the held RELOADING=1 / READY=1 once the test reads again, and that a SIGTERM while
 * the queue is full still ends slfmd with status 0: a notification must never block its event loop
 * (libsystemd's sd_notify did, and slfmd hung after "acquisition finished" until the test gave up).
 * usage: test_slfmd_notify SLFMD_BINARY [full-queue] */
#include "tests/core_test_util.h"

#include <errno.h>
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/un.h>
#include <sys/wait.h>

static int sock = -1;

/* Reads datagrams for up to timeout_s; returns true once one contains `want` (counting how many
 * contained it in *count if not NULL, and reading on for the whole time then). */
static bool expect(const char *want, double timeout_s, int *count)
{
    double t0 = test_now();
    bool seen = false;
    while (test_now() - t0 < timeout_s) {
        struct pollfd p = {sock, POLLIN, 0};
        int left = (int)((timeout_s - (test_now() - t0)) * 1000) + 1;
        if (poll(&p, 1, left) <= 0)
            continue;
        char buf[4096];
        ssize_t n = recv(sock, buf, sizeof buf - 1, 0);
        if (n <= 0)
            continue;
        buf[n] = '\0';
        if (strstr(buf, want)) {
            seen = true;
            if (!count)
                return true;
            (*count)++;
        }
    }
    return seen;
}

static bool log_has(const char *path, const char *words)
{
    FILE *f = fopen(path, "r");
    if (!f)
        return false;
    char line[4096];
    bool found = false;
    while (!found && fgets(line, sizeof line, f))
        found = strstr(line, words) != NULL;
    fclose(f);
    return found;
}

static void write_config(const char *path, const char *state, const char *extra)
{
    FILE *f = fopen(path, "w");
    fprintf(f,
            "{\"state_dir\": \"%s\", \"listen\": \"127.0.0.1:0\", %s"
            " \"sim\": {\"source\": \"pattern\", \"sensor_width\": %d, \"sensor_height\": %d},"
            " \"camera\": {\"exposure_us\": 2000, \"frame_rate_hz\": 100},"
            " \"ring\": {\"bytes\": 1048576}, \"recorder\": {\"enabled\": true, \"rotate_bytes\": 262144}}\n",
            state, extra, TEST_W, TEST_H);
    fclose(f);
}

/* Fills the test's own notify socket from another socket until the kernel refuses; returns how many. */
static int fill_queue(const struct sockaddr_un *sa)
{
    int s = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC | SOCK_NONBLOCK, 0);
    int n = 0;
    while (n < 100000 && sendto(s, "FILLER=1", 8, 0, (const struct sockaddr *)sa, sizeof *sa) == 8)
        n++;
    CHECK_MSG(errno == EAGAIN || errno == EWOULDBLOCK, "filling stopped with %s", strerror(errno));
    close(s);
    return n;
}

static void dump_log(const char *logp)
{
    FILE *l = fopen(logp, "r");
    char line[4096];
    while (l && fgets(line, sizeof line, l))
        fputs(line, stderr);
    if (l)
        fclose(l);
}

/* Waits up to timeout_s for pid to exit without reading the notify socket; returns its status or -1. */
static int wait_exit(pid_t pid, double timeout_s, double *took)
{
    int status = -1;
    double t0 = test_now();
    pid_t w = 0;
    while ((w = waitpid(pid, &status, WNOHANG)) == 0 && test_now() - t0 < timeout_s)
        test_sleep_ms(20);
    *took = test_now() - t0;
    return w == pid ? status : -1;
}

static int full_queue(pid_t pid, const struct sockaddr_un *sa, const char *cfg, const char *state, const char *logp)
{
    CHECK_MSG(expect("READY=1", 30, NULL), "no READY=1");
    int filled = fill_queue(sa);
    fprintf(stderr, "the notify queue took %d more datagrams\n", filled);
    write_config(cfg, state, "\"log_level\": \"info\",");
    kill(pid, SIGHUP);
    double t0 = test_now();
    while (!log_has(logp, "reloaded: applied") && test_now() - t0 < 20)
        test_sleep_ms(50);
    CHECK_MSG(log_has(logp, "reloaded: applied"), "SIGHUP not handled while the notify queue was full");
    CHECK(log_has(logp, "notify: the service manager is not reading"));
    CHECK(waitpid(pid, NULL, WNOHANG) == 0);
    /* Reading again: the held messages come, in order, then pings again. */
    CHECK_MSG(expect("RELOADING=1", 10, NULL), "the held RELOADING=1 never came");
    CHECK_MSG(expect("READY=1", 10, NULL), "the held READY=1 never came");
    CHECK_MSG(expect("WATCHDOG=1", 10, NULL), "no watchdog pings after the queue drained");

    /* SIGTERM with the queue full again, and nobody reading until slfmd has exited. */
    test_sleep_ms(300);
    fill_queue(sa);
    kill(pid, SIGTERM);
    double took;
    int status = wait_exit(pid, 60, &took);
    CHECK_MSG(status != -1, "slfmd did not exit within %.0f s of SIGTERM while the notify queue was full", took);
    if (status == -1) {
        char buf[4096];
        while (recv(sock, buf, sizeof buf, MSG_DONTWAIT) >= 0) /* unblock it, to see whether it was the queue */
            ;
        status = wait_exit(pid, 30, &took);
        fprintf(stderr, "after the test read its socket: %s in %.1f s\n", status == -1 ? "still running" : "exited",
                took);
        if (status == -1) {
            kill(pid, SIGKILL);
            waitpid(pid, NULL, 0);
        }
    } else {
        fprintf(stderr, "exit %.1f s after SIGTERM with the notify queue full\n", took);
    }
    CHECK_MSG(status != -1 && WIFEXITED(status) && WEXITSTATUS(status) == 0, "slfmd ended with status %d", status);
    CHECK(log_has(logp, "signal 15 (Terminated): stopping"));
    CHECK(log_has(logp, "never delivered"));
    CHECK(log_has(logp, "<6>stopped"));
    return check_failures;
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        fprintf(stderr, "usage: test_slfmd_notify SLFMD [full-queue]\n");
        return 2;
    }
    bool full = argc > 2 && strcmp(argv[2], "full-queue") == 0;
    char *dir = test_tmpdir("notify");
    char sock_path[256], cfg[256], state[256], logp[256];
    snprintf(sock_path, sizeof sock_path, "%s/notify.sock", dir);
    snprintf(cfg, sizeof cfg, "%s/slfmd.json", dir);
    snprintf(state, sizeof state, "%s/state", dir);
    snprintf(logp, sizeof logp, "%s/slfmd.log", dir);
    write_config(cfg, state, "");

    sock = socket(AF_UNIX, SOCK_DGRAM | SOCK_CLOEXEC, 0);
    struct sockaddr_un sa = {.sun_family = AF_UNIX};
    if (strlen(sock_path) >= sizeof sa.sun_path) {
        fprintf(stderr, "socket path too long\n");
        return 1;
    }
    memcpy(sa.sun_path, sock_path, strlen(sock_path) + 1);
    if (sock < 0 || bind(sock, (struct sockaddr *)&sa, sizeof sa) < 0) {
        perror("notify socket");
        return 1;
    }

    pid_t pid = fork();
    if (pid == 0) {
        setenv("NOTIFY_SOCKET", sock_path, 1);
        setenv("WATCHDOG_USEC", "300000", 1);
        unsetenv("WATCHDOG_PID");
        int fd = open(logp, O_WRONLY | O_CREAT | O_TRUNC, 0644);
        dup2(fd, 2);
        execl(argv[1], argv[1], "--sim", "--config", cfg, "--start", (char *)NULL);
        _exit(127);
    }
    if (full) {
        if (full_queue(pid, &sa, cfg, state, logp))
            dump_log(logp);
        close(sock);
        test_rm_rf(dir);
        free(dir);
        return check_exit();
    }
    CHECK_MSG(expect("READY=1", 30, NULL), "no READY=1");
    int pings = 0;
    expect("WATCHDOG=1", 1.5, &pings);
    CHECK_MSG(pings >= 4, "%d watchdog pings in 1.5 s (every 150 ms expected)", pings);
    fprintf(stderr, "watchdog pings in 1.5 s: %d\n", pings);
    CHECK(log_has(logp, "<6>listening on http://127.0.0.1:"));
    CHECK(log_has(logp, "watchdog: pinging every 150 ms"));

    /* SIGHUP: a broken file is rejected, the daemon keeps running; then a good one is applied. */
    FILE *f = fopen(cfg, "w");
    fprintf(f, "{\"camera\": {\"exposure_us\": \"long\"}}\n");
    fclose(f);
    kill(pid, SIGHUP);
    CHECK_MSG(expect("RELOADING=1", 10, NULL), "no RELOADING=1");
    CHECK_MSG(expect("READY=1", 10, NULL), "no READY=1 after the reload");
    test_sleep_ms(100);
    CHECK(log_has(logp, "camera.exposure_us: expected a number"));
    CHECK(log_has(logp, "configuration rejected; the running one stays"));
    CHECK(waitpid(pid, NULL, WNOHANG) == 0);
    write_config(cfg, state, "\"log_level\": \"info\",");
    kill(pid, SIGHUP);
    CHECK(expect("READY=1", 10, NULL));
    test_sleep_ms(100);
    CHECK(log_has(logp, "reloaded: applied"));

    /* Let it record a while (a starved host can take seconds to start acquiring: wait for its first
     * complete raw file, 37 frames), then SIGTERM mid-acquisition. */
    double t_rec = test_now();
    while (!log_has(logp, "raw-000001.ome.tif complete") && test_now() - t_rec < 60)
        test_sleep_ms(50);
    CHECK_MSG(log_has(logp, "raw-000001.ome.tif complete"), "nothing recorded after %.0f s", test_now() - t_rec);
    test_sleep_ms(200);
    CHECK(waitpid(pid, NULL, WNOHANG) == 0);
    kill(pid, SIGTERM);
    CHECK_MSG(expect("STOPPING=1", 10, NULL), "no STOPPING=1");
    int status = -1;
    double t0 = test_now();
    /* 90 s: a starved CI host once took over 30 s here (reconstructions in flight are cancelled after
     * 2 s, but the threads they run on must still reach a cancellation point). */
    while (waitpid(pid, &status, WNOHANG) == 0 && test_now() - t0 < 90)
        test_sleep_ms(20);
    CHECK_MSG(WIFEXITED(status) && WEXITSTATUS(status) == 0, "slfmd exited with status %d after %.1f s", status,
              test_now() - t0);
    CHECK(log_has(logp, "signal 15 (Terminated): stopping"));

    char adir[1024] = "";
    CHECK(test_acq_dir(state, 1, adir, sizeof adir));
    recorded r;
    test_read_recording(adir, &r);
    json_t *sum = test_acq_json(adir);
    if (!sum)
        sum = json_object();
    long long rec = json_integer_value(json_object_get(sum, "frames_recorded"));
    fprintf(stderr, "recorded before SIGTERM: %d frames in %d files\n", r.pages, r.files);
    CHECK(r.pages > 20);
    CHECK_INT(r.pages, rec);
    CHECK_INT(json_integer_value(json_object_get(sum, "frames_not_recorded")), 0);
    CHECK(strcmp(json_str(json_object_get(sum, "state")), "complete") == 0);
    CHECK_INT(r.bad_pattern, 0);
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.id_mismatch, 0);
    json_decref(sum);
    if (check_failures)
        dump_log(logp);
    close(sock);
    test_rm_rf(dir);
    free(dir);
    return check_exit();
}
