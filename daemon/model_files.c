#include "daemon/model_files.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#ifndef SLFM_SOURCE_MODELS_DIR
#define SLFM_SOURCE_MODELS_DIR ""
#endif
#ifndef SLFM_INSTALLED_MODELS_DIR
#define SLFM_INSTALLED_MODELS_DIR ""
#endif

const char *slfmd_model_preset(const slfm_optics *o)
{
    for (const char *const *name = slfm_optics_preset_names; *name; name++) {
        slfm_optics p, q = *o;
        if (slfm_optics_preset(*name, &p) < 0)
            continue;
        if (o->preset[0]) {
            if (strcmp(o->preset, *name) == 0)
                return *name;
            continue;
        }
        /* Custom optics: the preset's own, over planes of its z grid inside its range. */
        double k = (o->z_min_um - p.z_min_um) / p.z_step_um;
        bool on_grid = fabs(k - round(k)) < 1e-6 && o->z_min_um >= p.z_min_um - 1e-9 &&
                       o->z_max_um <= p.z_max_um + 1e-9;
        q.z_min_um = p.z_min_um;
        q.z_max_um = p.z_max_um;
        if (on_grid && slfm_optics_equal(&p, &q))
            return *name;
    }
    return NULL;
}

bool slfmd_model_resolve(const char *setting, const char *kind, const slfm_optics *o, char *out, size_t cap,
                         char *searched, size_t scap)
{
    out[0] = '\0';
    if (searched && scap)
        searched[0] = '\0';
    if (strcmp(setting, "auto") != 0) {
        snprintf(out, cap, "%s", setting);
        return setting[0] != '\0';
    }
    const char *preset = slfmd_model_preset(o);
    if (!preset) {
        if (searched)
            snprintf(searched, scap, "no shipped %s model applies to these custom optics", kind);
        return false;
    }
    const char *env = getenv("SLFM_MODELS_DIR");
    const char *dirs[] = {env && *env ? env : NULL, SLFM_SOURCE_MODELS_DIR, SLFM_INSTALLED_MODELS_DIR};
    char list[900] = "";
    for (size_t i = 0; i < sizeof dirs / sizeof dirs[0]; i++) {
        if (!dirs[i] || !dirs[i][0])
            continue;
        char path[SLFMD_PATH_MAX + 96];
        snprintf(path, sizeof path, "%s/%s-%s.safetensors", dirs[i], kind, preset);
        if (access(path, R_OK) == 0) {
            snprintf(out, cap, "%s", path);
            return true;
        }
        size_t n = strlen(list);
        snprintf(list + n, sizeof list - n, "%s%s", n ? ", " : "", dirs[i]);
    }
    if (searched)
        snprintf(searched, scap, "no %s-%s.safetensors in %s", kind, preset, list[0] ? list : "any models directory");
    return false;
}

slfmd_mode slfmd_mode_resolve_auto(const slfmd_config *c, slfmd_mode mode)
{
    if (mode != SLFMD_MODE_AUTO)
        return mode;
    char path[SLFMD_PATH_MAX];
    return slfmd_model_resolve(c->pipeline.serenet_model, "serenet", &c->optics, path, sizeof path, NULL, 0)
               ? SLFMD_MODE_SERENET
               : SLFMD_MODE_RL;
}
