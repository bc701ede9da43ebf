/* daemon/model_files.h: which model file "auto" means, and what mode "auto" runs. Checked against a
 * models directory made here ($SLFM_MODELS_DIR comes first), with a model kind no tree ships ("probe"),
 * so the source tree's own models/ cannot change the outcome. */
#include "daemon/config.h"
#include "daemon/model_files.h"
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

    /* Mode auto: SeReNet when its model resolves, else RL; other modes unchanged. */
    slfmd_config c = sim;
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

    test_rm_rf(dir);
    free(dir);
    return check_exit();
}
