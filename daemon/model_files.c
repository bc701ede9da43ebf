#include "daemon/model_files.h"

#include "recon/error.h"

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

static bool resolve_file(const char *setting, const char *kind, const char *ext, const slfm_optics *o, char *out,
                         size_t cap, char *searched, size_t scap)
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
        snprintf(path, sizeof path, "%s/%s-%s.%s", dirs[i], kind, preset, ext);
        if (access(path, R_OK) == 0) {
            snprintf(out, cap, "%s", path);
            return true;
        }
        size_t n = strlen(list);
        snprintf(list + n, sizeof list - n, "%s%s", n ? ", " : "", dirs[i]);
    }
    if (searched)
        snprintf(searched, scap, "no %s-%s.%s in %s", kind, preset, ext, list[0] ? list : "any models directory");
    return false;
}

bool slfmd_model_resolve(const char *setting, const char *kind, const slfm_optics *o, char *out, size_t cap,
                         char *searched, size_t scap)
{
    return resolve_file(setting, kind, "safetensors", o, out, cap, searched, scap);
}

bool slfmd_modes_table_resolve(const slfmd_config *c, char *out, size_t cap)
{
    return resolve_file(c->acquisition.modes_table, "trade", "json", &c->optics, out, cap, NULL, 0);
}

int slfmd_modes_table_load(const slfmd_config *c, slfmd_mode_table *t, char *path, size_t cap)
{
    memset(t, 0, sizeof *t);
    if (!slfmd_modes_table_resolve(c, path, cap))
        return 0;
    return slfmd_modes_load(path, t) == 0 ? 1 : -1;
}

/* The table's rows slfmd can run: its modes are whole SeReNet (when a model resolves; the "serenet-bf16" row
 * when pipeline.serenet_bf16 is set, else "serenet") and plain RL at the configured iteration count; patch
 * settings, DAO and preDAO variants are other products of the bench. */
typedef struct {
    const slfmd_config *cfg;
    bool have_serenet;
} runnable_ctx;

static bool runnable(void *ctx, const char *name)
{
    const runnable_ctx *r = ctx;
    if (strcmp(name, "serenet") == 0)
        return r->have_serenet && !r->cfg->pipeline.serenet_bf16;
    if (strcmp(name, "serenet-bf16") == 0)
        return r->have_serenet && r->cfg->pipeline.serenet_bf16;
    char rl[24];
    snprintf(rl, sizeof rl, "rl-%d", r->cfg->acquisition.rl_iterations);
    return strcmp(name, rl) == 0;
}

slfmd_mode slfmd_mode_pick_from_table(const slfmd_config *c, const slfmd_mode_table *t, bool *met, int *row)
{
    char path[SLFMD_PATH_MAX];
    runnable_ctx r = {c, slfmd_model_resolve(c->pipeline.serenet_model, "serenet", &c->optics, path, sizeof path,
                                             NULL, 0)};
    bool m = false;
    const int pick = slfmd_modes_pick(t, c->acquisition.auto_target_ms_ssim, runnable, &r, &m);
    if (met)
        *met = m;
    if (row)
        *row = pick;
    if (pick < 0)
        return SLFMD_MODE_AUTO;
    return strncmp(t->entries[pick].name, "serenet", 7) == 0 ? SLFMD_MODE_SERENET : SLFMD_MODE_RL;
}

slfmd_mode slfmd_mode_resolve_auto(const slfmd_config *c, slfmd_mode mode)
{
    if (mode != SLFMD_MODE_AUTO)
        return mode;
    char path[SLFMD_PATH_MAX];
    slfmd_mode_table t;
    const int have = slfmd_modes_table_load(c, &t, path, sizeof path);
    if (have < 0)
        fprintf(stderr, "slfmd: mode auto: %s (the table is ignored)\n", slfm_error());
    if (have > 0) {
        const slfmd_mode picked = slfmd_mode_pick_from_table(c, &t, NULL, NULL);
        slfmd_modes_free(&t);
        if (picked != SLFMD_MODE_AUTO)
            return picked;
    }
    return slfmd_model_resolve(c->pipeline.serenet_model, "serenet", &c->optics, path, sizeof path, NULL, 0)
               ? SLFMD_MODE_SERENET
               : SLFMD_MODE_RL;
}
