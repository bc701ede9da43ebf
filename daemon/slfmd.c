/* slfmd: the rig daemon. Reads its configuration, opens the devices, serves the HTTP API, and runs
 * a small event loop (epoll over a signalfd, a timerfd and the core's state descriptor, Redis-style):
 *   SIGTERM/SIGINT  stop acquiring, drain the camera and the pipeline, flush the recorder, exit 0;
 *   SIGHUP          reload the configuration file (a rejected one leaves the running one untouched);
 *   timer           WATCHDOG=1 while every thread reports progress, STATUS= lines.
 * systemd: Type=notify, READY=1 once the devices and the listener are up (daemon/notify.h). */
#include "daemon/config.h"
#include "daemon/core.h"
#include "daemon/heartbeat.h"
#include "daemon/http.h"
#include "daemon/http_security.h"
#include "daemon/log.h"
#include "daemon/notify.h"
#include "recon/error.h"
#include "recon/fileio.h"

#include <errno.h>
#include <getopt.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/epoll.h>
#include <sys/signalfd.h>
#include <sys/stat.h>
#include <sys/timerfd.h>
#include <unistd.h>

#ifndef SLFM_VERSION
#define SLFM_VERSION "unknown"
#endif

typedef struct {
    const char *config_path;
    bool sim, start, no_start, check;
    const char *state_dir;
    const char *listen;
    const char *log_level;
} cli_args;

static void usage(FILE *out)
{
    fprintf(out,
            "usage: slfmd [--config FILE] [--sim] [--state-dir DIR] [--listen ADDR:PORT] [--log-level LEVEL]\n"
            "             [--start | --no-start] [--check-config] [--version]\n"
            "  --config FILE       JSON configuration (default: built-in defaults; docs/slfmd.md)\n"
            "  --sim               the simulated rig with shipped defaults (camera, galvo and lines); acquires at once\n"
            "  --state-dir DIR     recordings, caches, the --sim token (default: $STATE_DIRECTORY or /var/lib/slfmd)\n"
            "  --listen ADDR:PORT  HTTP listener (default 127.0.0.1:8080; [::1]:PORT for IPv6; port 0: any)\n"
            "  --log-level LEVEL   error, warning, info (default) or debug\n"
            "  --start             start an acquisition at once (the configured default mode; default with --sim)\n"
            "  --no-start          stay idle until an acquisition is started through the API\n"
            "  --check-config      validate the configuration, print it as JSON and exit\n");
}

/* The state directory: the option, the configuration, systemd's $STATE_DIRECTORY, /var/lib/slfmd;
 * with --sim, a user's own state directory when /var/lib/slfmd cannot be created. */
static void resolve_state_dir(slfmd_config *c, bool sim, bool explicit)
{
    if (explicit || c->state_dir[0])
        return;
    const char *sd = getenv("STATE_DIRECTORY");
    if (sd && *sd) {
        snprintf(c->state_dir, sizeof c->state_dir, "%.*s", (int)strcspn(sd, ":"), sd);
        return;
    }
    snprintf(c->state_dir, sizeof c->state_dir, "/var/lib/slfmd");
    if (sim && (mkdir(c->state_dir, 0750) != 0 && errno != EEXIST)) {
        const char *xdg = getenv("XDG_STATE_HOME"), *home = getenv("HOME");
        if (xdg && *xdg)
            snprintf(c->state_dir, sizeof c->state_dir, "%s/slfmd-sim", xdg);
        else if (home && *home)
            snprintf(c->state_dir, sizeof c->state_dir, "%s/.local/state/slfmd-sim", home);
        else
            snprintf(c->state_dir, sizeof c->state_dir, "slfmd-sim-state");
        log_info("state directory: /var/lib/slfmd is not writable; using %s", c->state_dir);
    }
}

static int load_config(const cli_args *a, slfmd_config *out)
{
    slfmd_config base;
    if (a->sim)
        slfmd_config_default_sim(&base);
    else
        slfmd_config_default(&base);
    slfmd_config_error err;
    if (a->config_path) {
        if (slfmd_config_load(a->config_path, &base, out, &err) < 0) {
            log_err("%s", err.message);
            return -1;
        }
    } else {
        *out = base;
    }
    if (a->state_dir)
        snprintf(out->state_dir, sizeof out->state_dir, "%s", a->state_dir);
    if (a->listen && slfmd_parse_listen(a->listen, out->listen_address, sizeof out->listen_address, &out->listen_port) < 0) {
        log_err("--listen: %s", slfm_error());
        return -1;
    }
    if (a->log_level && slfmd_log_level_parse(a->log_level, &out->log_level) < 0) {
        log_err("--log-level '%s': expected error, warning, info or debug", a->log_level);
        return -1;
    }
    resolve_state_dir(out, a->sim, a->state_dir != NULL);
    return 0;
}

/* The token's directory: with --sim the state directory, else systemd's configuration directory, the
 * configuration file's directory, or /etc/slfmd. */
static void token_dir(const cli_args *a, const slfmd_config *c, char *out, size_t cap)
{
    const char *cd = getenv("CONFIGURATION_DIRECTORY");
    if (a->sim)
        snprintf(out, cap, "%s", c->state_dir);
    else if (cd && *cd)
        snprintf(out, cap, "%.*s", (int)strcspn(cd, ":"), cd);
    else if (a->config_path && strrchr(a->config_path, '/'))
        snprintf(out, cap, "%.*s", (int)(strrchr(a->config_path, '/') - a->config_path), a->config_path);
    else if (a->config_path)
        snprintf(out, cap, ".");
    else
        snprintf(out, cap, "/etc/slfmd");
}

static void http_log(void *ctx, const char *line)
{
    (void)ctx;
    /* The HTTP layer's lines carry their own priority prefix. */
    int level = SLFMD_LOG_INFO;
    if (line[0] == '<' && line[1] >= '0' && line[1] <= '7' && line[2] == '>') {
        level = line[1] - '0';
        line += 3;
    }
    slfmd_log((slfmd_log_level)(level < 3 ? 3 : level), "http: %s", line);
}

static int run(const cli_args *a)
{
    slfmd_config cfg;
    if (load_config(a, &cfg) < 0)
        return 1;
    slfmd_log_set_level(cfg.log_level);
    if (a->check) {
        json_t *j = slfmd_config_to_json(&cfg);
        char *text = json_dumps(j, JSON_INDENT(2) | JSON_SORT_KEYS | JSON_REAL_PRECISION(12));
        printf("%s\n", text);
        free(text);
        json_decref(j);
        return 0;
    }
    /* Signals go to the signalfd: block them before any thread starts, so every thread inherits it. */
    sigset_t sigs;
    sigemptyset(&sigs);
    sigaddset(&sigs, SIGTERM);
    sigaddset(&sigs, SIGINT);
    sigaddset(&sigs, SIGHUP);
    pthread_sigmask(SIG_BLOCK, &sigs, NULL);
    signal(SIGPIPE, SIG_IGN);
    int sfd = signalfd(-1, &sigs, SFD_CLOEXEC | SFD_NONBLOCK);
    if (sfd < 0) {
        log_err("signalfd: %s", strerror(errno));
        return 1;
    }

    log_info("slfmd %s starting%s (state directory %s, configuration %s)", SLFM_VERSION, a->sim ? " the simulated rig" : "",
             cfg.state_dir, a->config_path ? a->config_path : "built-in defaults");
    char tdir[SLFMD_PATH_MAX];
    token_dir(a, &cfg, tdir, sizeof tdir);
    char token[HTTP_TOKEN_HEX + 1];
    if (slfm_mkdir_p(cfg.state_dir) < 0 || slfmd_token_load_or_create(tdir, token) < 0) {
        log_err("%s", slfm_error());
        close(sfd);
        return 1;
    }
    slfmd_core_options co = {.cfg = cfg, .config_path = a->config_path, .simulated = a->sim, .version = SLFM_VERSION};
    slfmd_core *core;
    if (slfmd_core_create(&co, &core) < 0) {
        log_err("%s", slfm_error());
        close(sfd);
        return 1;
    }
    slfmd_http_config hc = {.listen_address = cfg.listen_address,
                            .port = cfg.listen_port,
                            .token = token,
                            .version = SLFM_VERSION,
                            .log = http_log};
    slfmd_http *http = slfmd_http_start(&hc, slfmd_core_api(core));
    if (!http) {
        log_err("%s", slfm_error());
        slfmd_core_free(core);
        close(sfd);
        return 1;
    }
    bool v6 = strchr(cfg.listen_address, ':') != NULL;
    log_info("listening on http://%s%s%s:%u/ (token in %s/token)", v6 ? "[" : "", cfg.listen_address, v6 ? "]" : "",
             slfmd_http_port(http), tdir);

    uint64_t wd_usec = slfmd_notify_watchdog_usec();
    uint64_t tick_ms = wd_usec ? wd_usec / 2000 : 1000;
    if (tick_ms > 1000)
        tick_ms = 1000;
    if (tick_ms < 10)
        tick_ms = 10;
    int tfd = timerfd_create(CLOCK_MONOTONIC, TFD_CLOEXEC | TFD_NONBLOCK);
    struct itimerspec its = {{(time_t)(tick_ms / 1000), (long)(tick_ms % 1000) * 1000000L},
                             {(time_t)(tick_ms / 1000), (long)(tick_ms % 1000) * 1000000L}};
    timerfd_settime(tfd, 0, &its, NULL);
    int efd = epoll_create1(EPOLL_CLOEXEC);
    int state_fd = slfmd_core_state_fd(core);
    struct epoll_event ev = {.events = EPOLLIN};
    slfmd_notify_open();
    const int nfd = slfmd_notify_fd();
    bool watching_nfd = false; /* EPOLLOUT on the notify socket while messages wait for room */
    ev.data.fd = sfd;
    epoll_ctl(efd, EPOLL_CTL_ADD, sfd, &ev);
    ev.data.fd = tfd;
    epoll_ctl(efd, EPOLL_CTL_ADD, tfd, &ev);
    ev.data.fd = state_fd;
    epoll_ctl(efd, EPOLL_CTL_ADD, state_fd, &ev);

    char line[512];
    slfmd_core_status_line(core, line, sizeof line);
    slfmd_notify_ready(line);
    if (wd_usec)
        log_info("watchdog: pinging every %llu ms while every thread reports progress", (unsigned long long)tick_ms);
    if (a->start || (a->sim && !a->no_start)) {
        slfmd_acquisition_request req = {.mode = cfg.acquisition.default_mode, .record = cfg.recorder.enabled};
        slfmd_api_error err;
        const slfmd_api *api = slfmd_core_api(core);
        if (api->acquisition_start(api->ctx, &req, &err) < 0)
            log_err("--start: %s", err.message);
    }

    bool stopping = false, stale_logged = false;
    unsigned ticks = 0;
    int exit_code = 0;
    for (;;) {
        struct epoll_event evs[4];
        int n = epoll_wait(efd, evs, 4, -1);
        if (n < 0 && errno == EINTR)
            continue;
        for (int i = 0; i < n; i++) {
            int fd = evs[i].data.fd;
            if (fd == sfd) {
                struct signalfd_siginfo si;
                while (read(sfd, &si, sizeof si) == (ssize_t)sizeof si) {
                    if (si.ssi_signo == SIGHUP) {
                        if (!a->config_path) {
                            log_warn("SIGHUP: no configuration file to reload (started without --config)");
                            continue;
                        }
                        slfmd_notify_reloading();
                        slfmd_config n2;
                        if (load_config(a, &n2) < 0) {
                            log_err("SIGHUP: configuration rejected; the running one stays");
                        } else {
                            char msg[256];
                            if (slfmd_core_reload(core, &n2, msg, sizeof msg) < 0)
                                log_err("SIGHUP: %s", msg);
                            else
                                log_info("SIGHUP: configuration %s reloaded: %s", a->config_path, msg);
                        }
                        slfmd_core_status_line(core, line, sizeof line);
                        slfmd_notify_ready(line);
                    } else if (!stopping) {
                        log_info("signal %d (%s): stopping", (int)si.ssi_signo, strsignal((int)si.ssi_signo));
                        slfmd_notify_stopping("stopping: draining the camera, pipeline and recorder");
                        stopping = true;
                        slfmd_core_request_shutdown(core);
                    }
                }
            } else if (fd == tfd) {
                uint64_t exp;
                ssize_t r = read(tfd, &exp, sizeof exp);
                (void)r;
                ticks++;
                slfmd_notify_flush(); /* held messages go at the latest with the next tick, EPOLLOUT or not */
                const char *stale = NULL;
                bool healthy = slfmd_heartbeats_healthy(slfmd_core_heartbeats(core), &stale);
                if (healthy) {
                    if (wd_usec)
                        slfmd_notify_watchdog();
                    stale_logged = false;
                } else if (!stale_logged) {
                    log_err("watchdog: thread '%s' has stopped reporting progress; no longer pinging the watchdog",
                            stale);
                    stale_logged = true;
                }
                if ((uint64_t)ticks * tick_ms >= 5000) {
                    ticks = 0;
                    slfmd_core_status_line(core, line, sizeof line);
                    slfmd_notify_status(line);
                }
            } else if (fd == nfd) {
                slfmd_notify_flush();
            } else if (fd == state_fd) {
                uint64_t cnt;
                ssize_t r = read(state_fd, &cnt, sizeof cnt);
                (void)r;
                slfmd_core_status_line(core, line, sizeof line);
                slfmd_notify_status(line);
            }
        }
        if (nfd >= 0 && slfmd_notify_pending() != watching_nfd) {
            struct epoll_event out = {.events = EPOLLOUT, .data.fd = nfd};
            watching_nfd = !watching_nfd;
            epoll_ctl(efd, watching_nfd ? EPOLL_CTL_ADD : EPOLL_CTL_DEL, nfd, &out);
        }
        if (stopping && slfmd_core_stopped(core))
            break;
    }
    slfmd_http_stop(http);
    slfmd_core_free(core);
    close(efd);
    close(tfd);
    close(sfd);
    slfmd_notify_close();
    log_info("stopped");
    return exit_code;
}

int main(int argc, char **argv)
{
    slfmd_log_install();
    cli_args a = {0};
    static const struct option opts[] = {
        {"config", required_argument, NULL, 'c'}, {"sim", no_argument, NULL, 's'},
        {"state-dir", required_argument, NULL, 'd'}, {"listen", required_argument, NULL, 'l'},
        {"log-level", required_argument, NULL, 'v'}, {"start", no_argument, NULL, 'S'},
        {"no-start", no_argument, NULL, 'N'},
        {"check-config", no_argument, NULL, 'C'}, {"version", no_argument, NULL, 'V'},
        {"help", no_argument, NULL, 'h'}, {NULL, 0, NULL, 0},
    };
    int o;
    while ((o = getopt_long(argc, argv, "c:h", opts, NULL)) != -1) {
        switch (o) {
        case 'c': a.config_path = optarg; break;
        case 's': a.sim = true; break;
        case 'd': a.state_dir = optarg; break;
        case 'l': a.listen = optarg; break;
        case 'v': a.log_level = optarg; break;
        case 'S': a.start = true; break;
        case 'N': a.no_start = true; break;
        case 'C': a.check = true; break;
        case 'V': printf("slfmd %s\n", SLFM_VERSION); return 0;
        case 'h': usage(stdout); return 0;
        default: usage(stderr); return 2;
        }
    }
    if (optind < argc) {
        fprintf(stderr, "slfmd: unexpected argument '%s'\n", argv[optind]);
        usage(stderr);
        return 2;
    }
    return run(&a);
}
