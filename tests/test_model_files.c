/* daemon/model_files.h: which model file "auto" means, and what mode "auto" runs. Checked against a
 * models directory made here ($SLFM_MODELS_DIR comes first), with a model kind no tree ships ("probe"),
 * so the source tree's own models/ cannot change the outcome. */
#include "daemon/config.h"
#include "daemon/model_files.h"
#include "recon/error.h"
#include "recon/optics.h"
#include "tests/check.h"
#include "tests/core_test_util.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static void touch(const char *path)
{
    FILE *f = fopen(path, "w");
    CHECK(f != NULL);
    if (f)
        fclose(f);
}

int main(void)
{
    char *dir = test_tmpdir("models");
    setenv("SLFM_MODELS_DIR", dir, 1);
    char file[300], out[SLFMD_PATH_MAX], why[1000];
    snprintf(file, sizeof file, "%s/probe-63x-1.4.safetensors", dir);
    slfm_optics o;

    /* The preset itself, and the preset's optics over a sub-range of its planes (slfmd --sim). */
    slfm_optics_preset("63x-1.4", &o);
    CHECK(strcmp(slfmd_model_preset(&o), "63x-1.4") == 0);
    CHECK(!slfmd_model_resolve("auto", "probe", &o, out, sizeof out, why, sizeof why) && out[0] == '\0');
    CHECK_MSG(strstr(why, "probe-63x-1.4.safetensors") && strstr(why, dir), "%s", why);
    touch(file);
    CHECK(slfmd_model_resolve("auto", "probe", &o, out, sizeof out, why, sizeof why) && strcmp(out, file) == 0);
    slfmd_config sim;
    slfmd_config_default_sim(&sim);
    CHECK(sim.optics.preset[0] == '\0' && slfm_optics_num_depths(&sim.optics) == 21);
    CHECK(slfmd_model_preset(&sim.optics) && strcmp(slfmd_model_preset(&sim.optics), "63x-1.4") == 0);
    CHECK(slfmd_model_resolve("auto", "probe", &sim.optics, out, sizeof out, NULL, 0) && strcmp(out, file) == 0);

    /* Not the preset's optics: planes off its z grid, beyond its range, another NA; the test preset is
     * its own (a 0.5 um step). */
    slfm_optics off = sim.optics;
    off.z_min_um = -2.1;
    CHECK(slfmd_model_preset(&off) == NULL);
    CHECK(!slfmd_model_resolve("auto", "probe", &off, out, sizeof out, why, sizeof why) && strstr(why, "custom"));
    off = sim.optics;
    off.z_max_um = 10.2;
    CHECK(slfmd_model_preset(&off) == NULL);
    off = sim.optics;
    off.na = 1.3;
    CHECK(slfmd_model_preset(&off) == NULL);
    slfm_optics_preset("test", &o);
    CHECK(strcmp(slfmd_model_preset(&o), "test") == 0);
    CHECK(!slfmd_model_resolve("auto", "probe", &o, out, sizeof out, NULL, 0));

    /* Explicit settings are used as given; "" is none. */
    CHECK(slfmd_model_resolve("/x/y.safetensors", "probe", &o, out, sizeof out, NULL, 0) &&
          strcmp(out, "/x/y.safetensors") == 0);
    CHECK(!slfmd_model_resolve("", "probe", &o, out, sizeof out, NULL, 0) && out[0] == '\0');

    /* Mode auto without a speed/accuracy table: SeReNet when its model resolves, else RL; other modes
     * unchanged. */
    slfmd_config c = sim;
    c.acquisition.modes_table[0] = '\0';
    snprintf(c.pipeline.serenet_model, sizeof c.pipeline.serenet_model, "%s", file);
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_AUTO), SLFMD_MODE_SERENET);
    c.pipeline.serenet_model[0] = '\0';
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_AUTO), SLFMD_MODE_RL);
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_BOTH), SLFMD_MODE_BOTH);
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_SERENET), SLFMD_MODE_SERENET);
    snprintf(c.pipeline.serenet_model, sizeof c.pipeline.serenet_model, "auto");
    char sfile[300];
    snprintf(sfile, sizeof sfile, "%s/serenet-63x-1.4.safetensors", dir);
    touch(sfile);
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_AUTO), SLFMD_MODE_SERENET);

    /* With the table (trade-<preset>.json, found like the models): the fastest mode slfmd can run whose
     * measured MS-SSIM meets the target; RL only at the configured iteration count; SeReNet only with a
     * model; a bad table is ignored (the rule above). */
    snprintf(c.acquisition.modes_table, sizeof c.acquisition.modes_table, "auto");
    char tfile[300], got[SLFMD_PATH_MAX];
    snprintf(tfile, sizeof tfile, "%s/trade-63x-1.4.json", dir);
    FILE *f = fopen(tfile, "w");
    CHECK(f != NULL);
    if (f) {
        fputs("{\"format\":\"slfm-trade\",\"version\":1,\"preset\":\"63x-1.4\",\"model_trained\":true,"
              "\"conditions\":\"c\",\"modes\":["
              "{\"mode\":\"serenet\",\"family\":\"serenet\",\"seconds\":0.2,\"ms_ssim\":0.95,\"psnr_db\":30,\"peak_mb\":1},"
              "{\"mode\":\"rl-3\",\"family\":\"rl\",\"seconds\":4,\"ms_ssim\":0.99,\"psnr_db\":31,\"peak_mb\":1},"
              "{\"mode\":\"rl-10\",\"family\":\"rl\",\"seconds\":11,\"ms_ssim\":0.995,\"psnr_db\":33,\"peak_mb\":1},"
              "{\"mode\":\"serenet-bf16\",\"family\":\"serenet-bf16\",\"seconds\":0.12,\"ms_ssim\":0.949,\"psnr_db\":30,"
              "\"peak_mb\":1}]}",
              f);
        fclose(f);
    }
    CHECK(slfmd_modes_table_resolve(&c, got, sizeof got) && strcmp(got, tfile) == 0);
    c.acquisition.auto_target_ms_ssim = 0.9;
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_AUTO), SLFMD_MODE_SERENET);
    c.acquisition.auto_target_ms_ssim = 0.99; /* SeReNet misses it; rl-3 is not what slfmd runs (10) */
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_AUTO), SLFMD_MODE_RL);
    slfmd_mode_table t;
    bool met = false;
    int row = -1;
    CHECK_INT(slfmd_modes_table_load(&c, &t, got, sizeof got), 1);
    /* The bf16 row is what slfmd runs only with pipeline.serenet_bf16; then it is the faster SeReNet. */
    c.acquisition.auto_target_ms_ssim = 0.9;
    CHECK_INT(slfmd_mode_pick_from_table(&c, &t, &met, &row), SLFMD_MODE_SERENET);
    CHECK(met && row == 0);
    c.pipeline.serenet_bf16 = true;
    CHECK_INT(slfmd_mode_pick_from_table(&c, &t, &met, &row), SLFMD_MODE_SERENET);
    CHECK(met && row == 3);
    c.pipeline.serenet_bf16 = false;
    c.acquisition.auto_target_ms_ssim = 0.99;
    CHECK_INT(slfmd_mode_pick_from_table(&c, &t, &met, &row), SLFMD_MODE_RL);
    CHECK(met && row == 2);
    c.acquisition.rl_iterations = 3;
    CHECK_INT(slfmd_mode_pick_from_table(&c, &t, &met, &row), SLFMD_MODE_RL);
    CHECK(met && row == 1);
    c.acquisition.auto_target_ms_ssim = 0.999; /* none meets it: the best runnable row */
    CHECK_INT(slfmd_mode_pick_from_table(&c, &t, &met, &row), SLFMD_MODE_RL);
    CHECK(!met && row == 1);
    c.pipeline.serenet_model[0] = '\0'; /* no model: SeReNet is not runnable even where it would win */
    c.acquisition.auto_target_ms_ssim = 0.9;
    CHECK_INT(slfmd_mode_pick_from_table(&c, &t, &met, &row), SLFMD_MODE_RL);
    slfmd_modes_free(&t);
    f = fopen(tfile, "w");
    if (f) {
        fputs("{\"format\":\"slfm-trade\",\"version\":1,\"modes\":[]}", f);
        fclose(f);
    }
    CHECK_INT(slfmd_modes_table_load(&c, &t, got, sizeof got), -1);
    CHECK_MSG(strstr(slfm_error(), "trade-63x-1.4.json"), "%s", slfm_error());
    CHECK_INT(slfmd_mode_resolve_auto(&c, SLFMD_MODE_AUTO), SLFMD_MODE_RL); /* ignored: the rule without one */

    test_rm_rf(dir);
    free(dir);
    return check_exit();
}
