/* The measured mode table and the auto picker (daemon/modes.h). */
#include "daemon/modes.h"

#include "recon/error.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int number(const json_t *row, const char *key, const char *source, int i, bool positive, double *out)
{
    const json_t *v = json_object_get(row, key);
    if (!json_is_number(v))
        return slfm_fail("%s: modes[%d].%s: expected a number", source, i, key);
    *out = json_number_value(v);
    if (!isfinite(*out) || (positive && !(*out > 0)))
        return slfm_fail("%s: modes[%d].%s: %g is out of range", source, i, key, *out);
    return 0;
}

int slfmd_modes_from_json(const json_t *root, const char *source, slfmd_mode_table *t)
{
    memset(t, 0, sizeof *t);
    if (!json_is_object(root))
        return slfm_fail("%s: expected a JSON object (slfm bench trade's trade.json)", source);
    const char *format = json_string_value(json_object_get(root, "format"));
    if (!format || strcmp(format, "slfm-trade") != 0)
        return slfm_fail("%s: field 'format': expected \"slfm-trade\"", source);
    if (json_integer_value(json_object_get(root, "version")) != 1)
        return slfm_fail("%s: field 'version': expected 1", source);
    const json_t *modes = json_object_get(root, "modes");
    if (!json_is_array(modes) || json_array_size(modes) == 0 || json_array_size(modes) > 1024)
        return slfm_fail("%s: field 'modes': expected a non-empty array (at most 1024 rows)", source);
    const int n = (int)json_array_size(modes);
    t->entries = calloc((size_t)n, sizeof *t->entries);
    if (!t->entries)
        return slfm_fail("out of memory");
    for (int i = 0; i < n; i++) {
        const json_t *row = json_array_get(modes, (size_t)i);
        slfmd_mode_entry *e = &t->entries[i];
        const char *name = json_string_value(json_object_get(row, "mode"));
        const char *family = json_string_value(json_object_get(row, "family"));
        if (!json_is_object(row) || !name || !*name || strlen(name) >= sizeof e->name || !family ||
            strlen(family) >= sizeof e->family) {
            slfmd_modes_free(t);
            return slfm_fail("%s: modes[%d]: expected an object with string fields 'mode' (< 48 bytes) and 'family'",
                             source, i);
        }
        snprintf(e->name, sizeof e->name, "%s", name);
        snprintf(e->family, sizeof e->family, "%s", family);
        if (number(row, "seconds", source, i, true, &e->seconds) || number(row, "ms_ssim", source, i, false, &e->ms_ssim) ||
            number(row, "psnr_db", source, i, false, &e->psnr_db) || number(row, "peak_mb", source, i, false, &e->peak_mb)) {
            slfmd_modes_free(t);
            return -1;
        }
        if (e->ms_ssim < -1 || e->ms_ssim > 1) {
            const double q = e->ms_ssim;
            slfmd_modes_free(t);
            return slfm_fail("%s: modes[%d].ms_ssim: %g is outside [-1, 1]", source, i, q);
        }
        e->pareto = json_is_true(json_object_get(row, "pareto"));
        const json_t *mv = json_object_get(row, "moving");
        if (mv && !json_is_boolean(mv)) {
            slfmd_modes_free(t);
            return slfm_fail("%s: modes[%d].moving: expected true or false", source, i);
        }
        e->moving = json_is_true(mv);
        for (int j = 0; j < i; j++)
            if (strcmp(t->entries[j].name, e->name) == 0) {
                slfmd_modes_free(t);
                return slfm_fail("%s: modes[%d].mode: '%s' appears twice", source, i, name);
            }
        t->count = i + 1;
    }
    const char *preset = json_string_value(json_object_get(root, "preset"));
    const char *cond = json_string_value(json_object_get(root, "conditions"));
    snprintf(t->preset, sizeof t->preset, "%s", preset ? preset : "");
    snprintf(t->conditions, sizeof t->conditions, "%s", cond ? cond : "");
    snprintf(t->source, sizeof t->source, "%s", source);
    t->model_trained = json_is_true(json_object_get(root, "model_trained"));
    return 0;
}

int slfmd_modes_load(const char *path, slfmd_mode_table *t)
{
    memset(t, 0, sizeof *t);
    json_error_t je;
    json_t *root = json_load_file(path, JSON_REJECT_DUPLICATES, &je);
    if (!root)
        return slfm_fail("%s: line %d: %s", path, je.line, je.text);
    const int rc = slfmd_modes_from_json(root, path, t);
    json_decref(root);
    return rc;
}

void slfmd_modes_free(slfmd_mode_table *t)
{
    free(t->entries);
    t->entries = NULL;
    t->count = 0;
}

int slfmd_modes_pick(const slfmd_mode_table *t, double target, bool (*runnable)(void *ctx, const char *name),
                     void *ctx, bool *met)
{
    int fast = -1, best = -1;
    for (int i = 0; i < t->count; i++) {
        const slfmd_mode_entry *e = &t->entries[i];
        if (e->moving || (runnable && !runnable(ctx, e->name)))
            continue;
        if (best < 0 || e->ms_ssim > t->entries[best].ms_ssim)
            best = i;
        if (e->ms_ssim >= target &&
            (fast < 0 || e->seconds < t->entries[fast].seconds ||
             (e->seconds == t->entries[fast].seconds && e->ms_ssim > t->entries[fast].ms_ssim)))
            fast = i;
    }
    if (met)
        *met = fast >= 0;
    return fast >= 0 ? fast : best;
}

json_t *slfmd_modes_json(const slfmd_mode_table *t, double target)
{
    json_t *rows = json_array();
    for (int i = 0; i < t->count; i++) {
        const slfmd_mode_entry *e = &t->entries[i];
        char label[96];
        snprintf(label, sizeof label, "%s (%s)", e->name, e->family);
        json_array_append_new(rows, json_pack("{s:s,s:s,s:s,s:f,s:f,s:b,s:b,s:{s:f,s:f}}", "name", e->name, "label",
                                              label, "family", e->family, "latency_ms", e->seconds * 1e3, "peak_mb",
                                              e->peak_mb, "pareto", e->pareto, "moving", e->moving, "quality", "ms_ssim", e->ms_ssim,
                                              "psnr_db", e->psnr_db));
    }
    bool met = false;
    const int pick = slfmd_modes_pick(t, target, NULL, NULL, &met);
    return json_pack("{s:o,s:{s:f,s:o,s:b},s:b,s:s,s:b,s:s,s:s}", "modes", rows, "auto", "target_ms_ssim", target,
                     "pick", pick >= 0 ? json_string(t->entries[pick].name) : json_null(), "met", met, "measured", 1,
                     "preset", t->preset, "model_trained", t->model_trained, "source", t->source, "conditions",
                     t->conditions);
}
