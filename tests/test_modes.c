/* daemon/modes.h: loading the trade table (every field checked, errors naming the row and field) and
 * the auto picker (the fastest mode meeting the target; the best one when none does). */
#include "daemon/modes.h"
#include "recon/error.h"
#include "tests/check.h"
#include "tests/json_check.h"

#include <string.h>

static const char *table =
    "{\"format\":\"slfm-trade\",\"version\":1,\"preset\":\"63x-1.4\",\"model_trained\":true,\"conditions\":\"c\","
    "\"modes\":["
    "{\"mode\":\"serenet\",\"family\":\"serenet\",\"seconds\":0.5,\"ms_ssim\":0.80,\"psnr_db\":30,\"peak_mb\":200,\"pareto\":true},"
    "{\"mode\":\"rl-3\",\"family\":\"rl\",\"seconds\":4,\"ms_ssim\":0.85,\"psnr_db\":31,\"peak_mb\":300,\"pareto\":true},"
    "{\"mode\":\"rl-10\",\"family\":\"rl\",\"seconds\":12,\"ms_ssim\":0.93,\"psnr_db\":33,\"peak_mb\":300,\"pareto\":true},"
    "{\"mode\":\"rl-10+dao\",\"family\":\"rl+dao\",\"seconds\":12,\"ms_ssim\":0.95,\"psnr_db\":34,\"peak_mb\":320,\"pareto\":true},"
    "{\"mode\":\"rl-30\",\"family\":\"rl\",\"seconds\":36,\"ms_ssim\":0.94,\"psnr_db\":33,\"peak_mb\":300,\"pareto\":false}]}";

static int load_text(const char *text, slfmd_mode_table *t)
{
    json_error_t je;
    json_t *root = json_loads(text, 0, &je);
    CHECK(root != NULL);
    const int rc = slfmd_modes_from_json(root, "t.json", t);
    json_decref(root);
    return rc;
}

static bool no_rl(void *ctx, const char *name)
{
    (void)ctx;
    return strncmp(name, "rl", 2) != 0;
}

int main(void)
{
    slfmd_mode_table t;
    CHECK(load_text(table, &t) == 0);
    CHECK_INT(t.count, 5);
    CHECK(strcmp(t.preset, "63x-1.4") == 0 && t.model_trained);
    bool met;
    /* Fastest meeting the target. */
    int k = slfmd_modes_pick(&t, 0.8, NULL, NULL, &met);
    CHECK(met && strcmp(t.entries[k].name, "serenet") == 0);
    k = slfmd_modes_pick(&t, 0.9, NULL, NULL, &met);
    CHECK(met && strcmp(t.entries[k].name, "rl-10+dao") == 0); /* same time as rl-10, higher quality */
    k = slfmd_modes_pick(&t, 0.94, NULL, NULL, &met);
    CHECK(met && strcmp(t.entries[k].name, "rl-10+dao") == 0);
    /* None meets it: the best, met false. */
    k = slfmd_modes_pick(&t, 0.99, NULL, NULL, &met);
    CHECK(!met && strcmp(t.entries[k].name, "rl-10+dao") == 0);
    /* Only what can run. */
    k = slfmd_modes_pick(&t, 0.9, no_rl, NULL, &met);
    CHECK(!met && strcmp(t.entries[k].name, "serenet") == 0);
    /* The API body. */
    json_t *j = slfmd_modes_json(&t, 0.9);
    CHECK(json_array_size(json_object_get(j, "modes")) == 5);
    CHECK(strcmp(json_str(json_object_get(json_object_get(j, "auto"), "pick")), "rl-10+dao") == 0);
    CHECK(json_is_true(json_object_get(j, "measured")));
    json_t *row = json_array_get(json_object_get(j, "modes"), 1);
    CHECK(json_real_value(json_object_get(row, "latency_ms")) == 4000.0);
    CHECK(json_real_value(json_object_get(json_object_get(row, "quality"), "ms_ssim")) == 0.85);
    json_decref(j);
    slfmd_modes_free(&t);

    /* Rows on moving samples (motion correction off/on) are served, flagged, and never picked, even when
     * the fastest meeting the target; a table without the field (older benches) is all static. */
    static const char *moving_table =
        "{\"format\":\"slfm-trade\",\"version\":1,\"preset\":\"63x-1.4\",\"modes\":["
        "{\"mode\":\"rl-3\",\"family\":\"rl\",\"moving\":false,\"seconds\":4,\"ms_ssim\":0.85,\"psnr_db\":31,\"peak_mb\":1},"
        "{\"mode\":\"twnet+serenet\",\"family\":\"twnet+serenet\",\"moving\":true,\"seconds\":0.6,\"ms_ssim\":0.95,"
        "\"psnr_db\":35,\"peak_mb\":1},"
        "{\"mode\":\"moving+rl-10\",\"family\":\"moving+rl\",\"moving\":true,\"seconds\":10,\"ms_ssim\":0.99,"
        "\"psnr_db\":40,\"peak_mb\":1}]}";
    CHECK(load_text(moving_table, &t) == 0);
    CHECK(!t.entries[0].moving && t.entries[1].moving && t.entries[2].moving);
    k = slfmd_modes_pick(&t, 0.8, NULL, NULL, &met);
    CHECK(met && strcmp(t.entries[k].name, "rl-3") == 0);
    k = slfmd_modes_pick(&t, 0.98, NULL, NULL, &met);
    CHECK(!met && strcmp(t.entries[k].name, "rl-3") == 0);
    j = slfmd_modes_json(&t, 0.8);
    CHECK(json_is_true(json_object_get(json_array_get(json_object_get(j, "modes"), 1), "moving")));
    CHECK(json_is_false(json_object_get(json_array_get(json_object_get(j, "modes"), 0), "moving")));
    json_decref(j);
    slfmd_modes_free(&t);
    CHECK(load_text(table, &t) == 0);
    for (int i = 0; i < t.count; i++)
        CHECK(!t.entries[i].moving);
    slfmd_modes_free(&t);

    /* Bad tables: one-line errors naming the field. */
    struct {
        const char *text, *want;
    } bad[] = {
        {"[]", "JSON object"},
        {"{\"format\":\"x\",\"version\":1,\"modes\":[]}", "'format'"},
        {"{\"format\":\"slfm-trade\",\"version\":2,\"modes\":[]}", "'version'"},
        {"{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[]}", "'modes'"},
        {"{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[{\"mode\":\"a\",\"family\":\"f\",\"seconds\":0,"
         "\"ms_ssim\":0.5,\"psnr_db\":1,\"peak_mb\":1}]}", "modes[0].seconds"},
        {"{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[{\"mode\":\"a\",\"family\":\"f\",\"seconds\":1,"
         "\"ms_ssim\":1.5,\"psnr_db\":1,\"peak_mb\":1}]}", "modes[0].ms_ssim"},
        {"{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[{\"mode\":\"a\",\"family\":\"f\",\"seconds\":1,"
         "\"ms_ssim\":0.5,\"peak_mb\":1}]}", "modes[0].psnr_db"},
        {"{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[{\"family\":\"f\",\"seconds\":1,"
         "\"ms_ssim\":0.5,\"psnr_db\":1,\"peak_mb\":1}]}", "modes[0]"},
        {"{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[{\"mode\":\"a\",\"family\":\"f\",\"seconds\":1,"
         "\"ms_ssim\":0.5,\"psnr_db\":1,\"peak_mb\":1},{\"mode\":\"a\",\"family\":\"f\",\"seconds\":1,"
         "\"ms_ssim\":0.5,\"psnr_db\":1,\"peak_mb\":1}]}", "twice"},
        {"{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[{\"mode\":\"a\",\"family\":\"f\",\"seconds\":1,"
         "\"ms_ssim\":0.5,\"psnr_db\":1,\"peak_mb\":1,\"moving\":1}]}", "modes[0].moving"},
    };
    for (size_t i = 0; i < sizeof bad / sizeof *bad; i++) {
        CHECK(load_text(bad[i].text, &t) != 0);
        CHECK_MSG(strstr(slfm_error(), bad[i].want) && strstr(slfm_error(), "t.json"), "case %zu: %s", i, slfm_error());
        CHECK(t.entries == NULL && t.count == 0);
    }
    CHECK(slfmd_modes_load("/nonexistent/trade.json", &t) != 0 && strstr(slfm_error(), "/nonexistent/trade.json"));
    return check_exit();
}
