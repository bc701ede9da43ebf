/* The measured speed/accuracy table of the reconstruction modes (issue 9): what `slfm bench trade`
 * writes as trade.json, loaded for slfmd, and its `auto` mode: the fastest mode whose measured quality
 * meets a target.
 *
 * Input: trade.json {"format": "slfm-trade", "version": 1, "preset", "model_trained", "conditions",
 * "modes": [{"mode", "family", "seconds", "ms_ssim", "psnr_db", "peak_mb", "pareto", ...}], ...}
 * (the summary rows: median seconds per volume, mean MS-SSIM against the ground truth over the
 * benchmark's samples and photon levels; optional "moving": true for rows on moving samples; older tables
 * without the field are static). Loading checks every field it uses and fails naming the file,
 * the row and the field.
 * Output (GET /api/v1/modes, daemon/api.h): {"modes": [{"name", "label", "family", "latency_ms",
 * "peak_mb", "pareto", "moving", "quality": {"ms_ssim", "psnr_db"}}], "auto": {"target_ms_ssim", "pick", "met"},
 * "measured": true, "preset", "model_trained", "source", "conditions"}.
 * Ownership: a table owns its rows (slfmd_modes_free). Immutable after loading, so it may be read from
 * several threads at once. */
#ifndef SLFM_DAEMON_MODES_H
#define SLFM_DAEMON_MODES_H

#include <jansson.h>
#include <stdbool.h>

typedef struct {
    char name[48];      /* "serenet", "rl-10", "rl-10+dao", "serenet-p48-o8", ... */
    char family[24];    /* "serenet", "rl", "rl+dao", ... */
    double seconds;     /* median wall time per volume */
    double ms_ssim;     /* mean MS-SSIM against the ground truth */
    double psnr_db;
    double peak_mb;
    bool pareto;
    bool moving;        /* measured on moving samples (motion correction off/on): shown, never picked */
} slfmd_mode_entry;

typedef struct {
    int count;
    slfmd_mode_entry *entries;  /* [count], owned */
    char preset[32];
    char source[256];           /* the file it came from */
    char conditions[512];
    bool model_trained;
} slfmd_mode_table;

/* Parses a trade.json root; `source` names it in errors. Returns 0 or -1 (slfm_error()). */
int slfmd_modes_from_json(const json_t *root, const char *source, slfmd_mode_table *t);
int slfmd_modes_load(const char *path, slfmd_mode_table *t);
void slfmd_modes_free(slfmd_mode_table *t);

/* The auto picker: index of the fastest entry whose ms_ssim >= target among the static-data entries (rows
 * with "moving": true describe motion correction on other data and are never picked) `runnable` accepts
 * (NULL: all; ctx passed through); ties in time go to the higher quality. When none meets the target,
 * the highest-quality runnable entry, with *met = false. -1 for an empty (or all unrunnable) table. */
int slfmd_modes_pick(const slfmd_mode_table *t, double target_ms_ssim, bool (*runnable)(void *ctx, const char *name),
                     void *ctx, bool *met);

/* The GET /api/v1/modes body (new reference). */
json_t *slfmd_modes_json(const slfmd_mode_table *t, double target_ms_ssim);

#endif
