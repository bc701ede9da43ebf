/* slfmd's configuration: defaults round-trip through JSON exactly, every kind of bad value fails naming
 * its field (and the value), patches merge and are all-or-nothing, files report syntax positions. */
#include "daemon/config.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static void expect_error(const slfmd_config *base, const char *json, const char *field, const char *words)
{
    json_error_t je;
    json_t *obj = json_loads(json, 0, &je);
    if (!obj) {
        CHECK_MSG(0, "test JSON does not parse: %s", json);
        return;
    }
    slfmd_config out;
    memset(&out, 0x5a, sizeof out);
    slfmd_config before = out;
    slfmd_config_error err;
    int rc = slfmd_config_from_json(obj, base, "test.json", &out, &err);
    CHECK_MSG(rc < 0, "accepted: %s", json);
    CHECK_MSG(strcmp(err.field, field) == 0, "%s: field '%s', expected '%s' (%s)", json, err.field, field, err.message);
    CHECK_MSG(strstr(err.message, words) != NULL, "%s: message '%s' lacks '%s'", json, err.message, words);
    CHECK_MSG(strncmp(err.message, "test.json", 9) == 0, "message does not name the source: %s", err.message);
    CHECK(memcmp(&out, &before, sizeof out) == 0); /* untouched on failure */
    json_decref(obj);
}

static void test_defaults_round_trip(void)
{
    slfmd_config d, s, back;
    slfmd_config_default(&d);
    slfmd_config_default_sim(&s);
    const slfmd_config *both[2] = {&d, &s};
    for (int i = 0; i < 2; i++) {
        json_t *j = slfmd_config_to_json(both[i]);
        CHECK(j != NULL);
        slfmd_config_error err;
        slfmd_config zero;
        slfmd_config_default(&zero);
        CHECK_MSG(slfmd_config_from_json(j, &zero, "rt", &back, &err) == 0, "%s", err.message);
        json_t *j2 = slfmd_config_to_json(&back);
        CHECK(json_equal(j, j2));
        CHECK(!slfmd_config_devices_differ(&back, both[i]));
        json_decref(j);
        json_decref(j2);
    }
    /* The derived galvo table: entry t holds phase order[t] = 3i + j at ((j-1) s, (i-1) s). */
    CHECK_INT(d.galvo.entries, 9);
    CHECK_CLOSE(d.galvo.table[0].x_volts, -0.05, 1e-12); /* phase 6: i = 2, j = 0 */
    CHECK_CLOSE(d.galvo.table[0].y_volts, 0.05, 1e-12);
    CHECK_CLOSE(d.galvo.table[8].x_volts, 0.0, 1e-12); /* phase 4: the centre */
    CHECK_CLOSE(d.galvo.table[8].y_volts, 0.0, 1e-12);
    CHECK(strcmp(s.camera.address, "sim") == 0 && strcmp(s.gpio.chip, "fake") == 0);
}

static void test_errors(void)
{
    slfmd_config d;
    slfmd_config_default(&d);
    expect_error(&d, "{\"cmaera\": {}}", "cmaera", "unknown field");
    expect_error(&d, "{\"camera\": {\"exposur_us\": 5}}", "camera.exposur_us", "unknown field");
    expect_error(&d, "{\"camera\": {\"exposure_us\": \"fast\"}}", "camera.exposure_us", "expected a number");
    expect_error(&d, "{\"camera\": {\"exposure_us\": 20000}}", "camera.exposure_us", "does not fit the frame period");
    expect_error(&d, "{\"camera\": {\"pixel_format\": \"Mono10\"}}", "camera.pixel_format", "Mono10");
    expect_error(&d, "{\"camera\": {\"queue_slots\": 1}}", "camera.queue_slots", "outside");
    expect_error(&d, "{\"camera\": {\"width\": -4}}", "camera.width", "outside");
    expect_error(&d, "{\"camera\": {\"address\": \"\"}}", "camera.address", "empty");
    expect_error(&d, "{\"camera\": 3}", "camera", "expected an object");
    expect_error(&d, "{\"sync\": {\"master\": \"galvo\"}}", "sync.master", "galvo");
    expect_error(&d, "{\"sync\": {\"order\": [0,1,2,3,4,5,6,7,7]}}", "sync.order", "permutation");
    expect_error(&d, "{\"sync\": {\"master\": \"external\", \"trigger_margin_us\": 5000}}", "camera.exposure_us",
                 "trigger margin");
    expect_error(&d, "{\"galvo\": {\"table_volts\": [[0,0],[1,1]]}}", "galvo.table_volts", "needs 9");
    expect_error(&d, "{\"galvo\": {\"table_volts\": [[0,0],[1,\"x\"]]}}", "galvo.table_volts[1]", "x_volts");
    expect_error(&d, "{\"galvo\": {\"table_volts\": [[0,0],[0,11]]}}", "galvo.table_volts[1]", "10 V");
    expect_error(&d, "{\"gpio\": {\"exposure_line\": 0}}", "gpio.exposure_line", "trigger line");
    expect_error(&d, "{\"recorder\": {\"policy\": \"drop\"}}", "recorder.policy", "drop-cycles");
    expect_error(&d, "{\"recorder\": {\"rotate_bytes\": 8589934592}}", "recorder.rotate_bytes", "outside");
    expect_error(&d, "{\"recorder\": {\"enabled\": \"yes\"}}", "recorder.enabled", "true or false");
    expect_error(&d, "{\"acquisition\": {\"default_mode\": \"fast\"}}", "acquisition.default_mode", "serenet");
    expect_error(&d, "{\"acquisition\": {\"rl_iterations\": 0}}", "acquisition.rl_iterations", "outside");
    expect_error(&d, "{\"pipeline\": {\"motion\": \"twnet\", \"twnet_model\": \"\"}}", "pipeline.twnet_model", "model");
    expect_error(&d, "{\"pipeline\": {\"motion\": \"fast\"}}", "pipeline.motion", "adaptive, compensate or flow");
    expect_error(&d, "{\"pipeline\": {\"serenet_bf16\": \"yes\"}}", "pipeline.serenet_bf16", "expected");
    expect_error(&d, "{\"pipeline\": {\"twnet_flow\": 1}}", "pipeline.twnet_flow", "true or false");
    expect_error(&d, "{\"pipeline\": {\"serenet_depth_margin\": 1001}}", "pipeline.serenet_depth_margin", "outside");
    expect_error(&d, "{\"pipeline\": {\"serenet_depth_margin\": -1}}", "pipeline.serenet_depth_margin", "outside");
    expect_error(&d, "{\"ring\": {\"bytes\": 1000}}", "ring.bytes", "outside");
    expect_error(&d, "{\"optics\": {\"na\": 2.0}}", "optics", "na");
    expect_error(&d, "{\"optics\": {\"preset\": \"10x\"}}", "optics", "10x");
    expect_error(&d, "{\"listen\": \"localhost:80\"}", "listen", "numeric");
    expect_error(&d, "{\"listen\": \"127.0.0.1:99999\"}", "listen", "port");
    expect_error(&d, "{\"log_level\": \"loud\"}", "log_level", "loud");
    expect_error(&d, "{\"sim\": {\"raw_id_bits\": 32}}", "sim.raw_id_bits", "16 or 64");
    expect_error(&d, "{\"sim\": {\"source\": \"movie\"}}", "sim.source", "pattern or lightfield");
    expect_error(&d, "{\"state_dir\": \"a\\u0001b\"}", "state_dir", "control character");
}

static void test_listen(void)
{
    char a[64] = "";
    unsigned port = 0;
    CHECK(slfmd_parse_listen("0.0.0.0:9000", a, sizeof a, &port) == 0 && port == 9000 && strcmp(a, "0.0.0.0") == 0);
    CHECK(slfmd_parse_listen("[::1]:8081", a, sizeof a, &port) == 0 && port == 8081 && strcmp(a, "::1") == 0);
    CHECK(slfmd_parse_listen("8082", a, sizeof a, &port) == 0 && port == 8082 && strcmp(a, "::1") == 0);
    CHECK(slfmd_parse_listen("::1:80", a, sizeof a, &port) < 0);
    CHECK(slfmd_parse_listen("1.2.3.4:", a, sizeof a, &port) < 0);
}

static void test_patch(void)
{
    slfmd_config d, out;
    slfmd_config_default(&d);
    slfmd_config_error err;
    json_t *p = json_pack("{s:{s:f}, s:{s:b}}", "camera", "frame_rate_hz", 50.0, "recorder", "enabled", 1);
    CHECK(slfmd_config_patch(&d, p, "PUT /config", &out, &err) == 0);
    CHECK_CLOSE(out.camera.frame_rate_hz, 50.0, 0);
    CHECK(out.recorder.enabled);
    CHECK_CLOSE(out.camera.exposure_us, d.camera.exposure_us, 0); /* untouched fields keep their values */
    json_decref(p);
    /* All or nothing: a valid part of a rejected patch is not applied. */
    p = json_pack("{s:{s:f}, s:{s:s}}", "camera", "frame_rate_hz", 40.0, "recorder", "policy", "never");
    memset(&out, 0, sizeof out);
    CHECK(slfmd_config_patch(&d, p, "PUT /config", &out, &err) < 0);
    CHECK(strcmp(err.field, "recorder.policy") == 0);
    CHECK(strncmp(err.message, "PUT /config", 11) == 0);
    CHECK_CLOSE(out.camera.frame_rate_hz, 0.0, 0);
    json_decref(p);
    /* An explicit table, then a new step derives it again. */
    p = json_loads("{\"galvo\": {\"table_volts\": [[1,1],[2,2],[3,3],[4,4],[5,5],[6,6],[7,7],[8,8],[9,9]]}}", 0, NULL);
    CHECK(slfmd_config_patch(&d, p, "p", &out, &err) == 0);
    CHECK(out.galvo.table_explicit && out.galvo.table[8].x_volts == 9);
    json_decref(p);
    slfmd_config t = out;
    p = json_loads("{\"camera\": {\"exposure_us\": 5000}}", 0, NULL);
    CHECK(slfmd_config_patch(&t, p, "p", &out, &err) == 0);
    CHECK(out.galvo.table_explicit && out.galvo.table[8].x_volts == 9); /* kept */
    json_decref(p);
    p = json_loads("{\"galvo\": {\"step_volts\": 0.2}}", 0, NULL);
    CHECK(slfmd_config_patch(&t, p, "p", &out, &err) == 0);
    CHECK(!out.galvo.table_explicit);
    CHECK_CLOSE(out.galvo.table[0].x_volts, -0.2, 1e-12);
    json_decref(p);
    /* An unscanned microscope (scan 1): one phase, the order and table follow. */
    p = json_loads("{\"optics\": {\"scan\": 1}}", 0, NULL);
    CHECK_MSG(slfmd_config_patch(&d, p, "p", &out, &err) == 0, "%s", err.message);
    CHECK_INT(out.galvo.entries, 1);
    CHECK_INT(out.sync.order[0], 0);
    json_decref(p);
}

static void test_files(void)
{
    char dir[] = "/tmp/slfm-config-XXXXXX";
    CHECK(mkdtemp(dir) != NULL);
    char path[256];
    snprintf(path, sizeof path, "%s/slfmd.json", dir);
    const char *bad = "{\n  \"camera\": {\n    \"exposure_us\": 100,\n  }\n}\n";
    CHECK(slfm_write_file_atomic(path, bad, strlen(bad)) == 0);
    slfmd_config d, out;
    slfmd_config_default(&d);
    slfmd_config_error err;
    CHECK(slfmd_config_load(path, &d, &out, &err) < 0);
    CHECK_MSG(strstr(err.message, "slfmd.json") && strstr(err.message, "line"), "%s", err.message);
    const char *good = "{\"camera\": {\"address\": \"sim\", \"exposure_us\": 100}, \"listen\": \"127.0.0.1:0\"}";
    CHECK(slfm_write_file_atomic(path, good, strlen(good)) == 0);
    CHECK_MSG(slfmd_config_load(path, &d, &out, &err) == 0, "%s", err.message);
    CHECK(strcmp(out.camera.address, "sim") == 0 && out.listen_port == 0);
    CHECK(slfmd_config_load("/nonexistent/slfmd.json", &d, &out, &err) < 0);
    CHECK(strstr(err.message, "/nonexistent/slfmd.json") != NULL);
    unlink(path);
    rmdir(dir);
}

int main(void)
{
    test_defaults_round_trip();
    test_errors();
    test_listen();
    test_patch();
    test_files();
    return check_exit();
}
