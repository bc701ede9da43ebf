/* slfm serve-mock: the HTTP API, event stream and live-view page over the simulated rig of
 * daemon/api_mock.h, for the tests, the browser check, the load benchmark and for trying the API
 * without a microscope. Runs until SIGINT or SIGTERM, then stops cleanly (exit 0). */
#include "daemon/api_mock.h"
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/http.h"
#include "daemon/http_json.h"
#include "daemon/http_security.h"
#include "recon/error.h"
#include "recon/fileio.h"

#include <pthread.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#ifndef SLFM_VERSION
#define SLFM_VERSION "unknown"
#endif

/* Splits a comma-separated list into a NULL-terminated array pointing into `buf` (modified). */
static void split_list(char *buf, const char **out, int cap)
{
    int n = 0;
    for (char *tok = buf ? strtok(buf, ",") : NULL; tok && n < cap - 1; tok = strtok(NULL, ","))
        out[n++] = tok;
    out[n] = NULL;
}

int cmd_serve_mock(int argc, char **argv)
{
    const char *listen = "127.0.0.1", *state_dir = "slfm-mock-state", *hosts = NULL, *origins = NULL;
    const char *config = NULL, *port_file = NULL, *modes_path = NULL;
    double auto_target = 0.9;
    int port = 8080, seed = 1, max_upload_mb = 512, max_body_kb = 64, per_ip = 64, max_conn = 256, max_sse = 32;
    int heartbeat_ms = 15000, threads = 2, timeout_s = 30, retain = 32;
    bool routes = false, token_for_reads = false;
    cli_option opts[] = {
        {"listen", 0, CLI_STRING, &listen, "numeric address to listen on (default 127.0.0.1)", false},
        {"port", 'p', CLI_INT, &port, "TCP port, 0 for an ephemeral one (default 8080)", false},
        {"state-dir", 0, CLI_STRING, &state_dir, "directory of the token file (default ./slfm-mock-state)", false},
        {"port-file", 0, CLI_STRING, &port_file, "write the bound port to this file once listening", false},
        {"config", 0, CLI_STRING, &config, "JSON applied to the mock's configuration at start", false},
        {"seed", 0, CLI_INT, &seed, "seed of the simulated sample (default 1)", false},
        {"retain", 0, CLI_INT, &retain, "volumes kept for download (default 32)", false},
        {"allow-hosts", 0, CLI_STRING, &hosts, "extra Host names, comma-separated", false},
        {"allow-origins", 0, CLI_STRING, &origins, "extra Origins (scheme://host[:port]), comma-separated", false},
        {"max-upload-mb", 0, CLI_INT, &max_upload_mb, "POST /reconstruct body limit in MiB (default 512)", false},
        {"max-body-kb", 0, CLI_INT, &max_body_kb, "JSON body limit in KiB (default 64)", false},
        {"per-ip", 0, CLI_INT, &per_ip, "connections per client address (default 64)", false},
        {"max-connections", 0, CLI_INT, &max_conn, "connections in all (default 256)", false},
        {"max-event-clients", 0, CLI_INT, &max_sse, "event-stream clients (default 32)", false},
        {"heartbeat-ms", 0, CLI_INT, &heartbeat_ms, "event-stream heartbeat period (default 15000)", false},
        {"threads", 0, CLI_INT, &threads, "HTTP worker threads (default 2)", false},
        {"timeout-s", 0, CLI_INT, &timeout_s, "idle connection timeout (default 30)", false},
        {"token-for-reads", 0, CLI_FLAG, &token_for_reads, "require the token for every /api request", false},
        {"modes", 0, CLI_STRING, &modes_path, "the measured mode table (slfm bench trade's trade.json) to serve", false},
        {"auto-target", 0, CLI_DOUBLE, &auto_target, "MS-SSIM the auto mode must meet (default 0.9)", false},
        {"routes", 0, CLI_FLAG, &routes, "print the route table and exit", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {"serve-mock", "[--port N] [--state-dir DIR] [options]", opts, 0, 0, {0}, 0};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (routes) {
        slfmd_http_print_routes(stdout);
        return 0;
    }
    if (port < 0 || port > 65535 || max_upload_mb < 1 || max_body_kb < 1 || per_ip < 1 || max_conn < 1 ||
        max_sse < 1 || heartbeat_ms < 10 || threads < 1 || threads > 64 || timeout_s < 1 || retain < 1) {
        fprintf(stderr, "slfm serve-mock: a numeric option is out of range (see --help)\n");
        return 2;
    }
    if (!(auto_target > 0 && auto_target <= 1)) {
        fprintf(stderr, "slfm serve-mock: --auto-target %g: expected an MS-SSIM in (0, 1]\n", auto_target);
        return 2;
    }
    slfmd_mode_table modes = {0};
    if (modes_path && slfmd_modes_load(modes_path, &modes) != 0)
        return cli_fail("serve-mock", NULL);
    char token[HTTP_TOKEN_HEX + 1];
    if (slfmd_token_load_or_create(state_dir, token) < 0) {
        slfmd_modes_free(&modes);
        return cli_fail("serve-mock", "token");
    }

    /* Signals go to sigwait() below: block them before any thread starts so every thread inherits the mask. */
    sigset_t sigs;
    sigemptyset(&sigs);
    sigaddset(&sigs, SIGINT);
    sigaddset(&sigs, SIGTERM);
    pthread_sigmask(SIG_BLOCK, &sigs, NULL);
    signal(SIGPIPE, SIG_IGN);

    slfmd_mock_options mo = {(uint64_t)seed, SLFM_VERSION, (size_t)retain, modes_path ? &modes : NULL, auto_target};
    slfmd_mock *mock = slfmd_mock_new(&mo);
    if (!mock) {
        fprintf(stderr, "slfm serve-mock: cannot create the mock rig\n");
        slfmd_modes_free(&modes);
        return 1;
    }
    const slfmd_api *api = slfmd_mock_api(mock);
    if (config) {
        json_t *patch;
        slfmd_api_error err = {0};
        if (http_json_parse_body(config, strlen(config), 1 << 20, false, &patch, &err) < 0 ||
            api->config_put(api->ctx, patch, NULL, &err) < 0) {
            fprintf(stderr, "slfm serve-mock: --config: %s\n", err.message);
            slfmd_mock_free(mock);
            slfmd_modes_free(&modes);
            return 1;
        }
        json_decref(patch);
    }
    char hosts_buf[1024] = "", origins_buf[1024] = "";
    const char *host_list[17], *origin_list[17];
    snprintf(hosts_buf, sizeof hosts_buf, "%s", hosts ? hosts : "");
    snprintf(origins_buf, sizeof origins_buf, "%s", origins ? origins : "");
    split_list(hosts_buf, host_list, 17);
    split_list(origins_buf, origin_list, 17);
    slfmd_http_config hc = {
        .listen_address = listen,
        .port = (unsigned)port,
        .token = token,
        .token_for_reads = token_for_reads,
        .allowed_hosts = host_list,
        .allowed_origins = origin_list,
        .max_body_bytes = (size_t)max_body_kb * 1024,
        .max_upload_bytes = (size_t)max_upload_mb * 1024 * 1024,
        .connection_timeout_s = (unsigned)timeout_s,
        .max_connections = (unsigned)max_conn,
        .per_ip_connections = (unsigned)per_ip,
        .max_sse_clients = (unsigned)max_sse,
        .threads = (unsigned)threads,
        .heartbeat_ms = (unsigned)heartbeat_ms,
        .version = SLFM_VERSION,
    };
    slfmd_http *http = slfmd_http_start(&hc, api);
    if (!http) {
        slfmd_mock_free(mock);
        slfmd_modes_free(&modes);
        return cli_fail("serve-mock", "http");
    }
    unsigned bound = slfmd_http_port(http);
    if (port_file) {
        char text[16];
        int n = snprintf(text, sizeof text, "%u\n", bound);
        if (slfm_write_file_atomic(port_file, text, (size_t)n) < 0) {
            slfmd_http_stop(http);
            slfmd_mock_free(mock);
            slfmd_modes_free(&modes);
            return cli_fail("serve-mock", "port file");
        }
    }
    bool v6 = strchr(listen, ':') != NULL;
    printf("slfm serve-mock: listening on http://%s%s%s:%u/ (token in %s/token)\n", v6 ? "[" : "", listen,
           v6 ? "]" : "", bound, state_dir);
    fflush(stdout);
    int sig = 0;
    sigwait(&sigs, &sig);
    fprintf(stderr, "slfm serve-mock: signal %d, stopping\n", sig);
    slfmd_http_stop(http);
    slfmd_mock_free(mock);
    slfmd_modes_free(&modes);
    return 0;
}
