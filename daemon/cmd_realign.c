/* slfm realign: raw sLFM frames (a scan cycle, or a longer time series with --sliding) -> views.tif.
 *
 * Lenslet grid, in order of precedence: --grid F.json, --calibrate (estimated from the mean of the
 * frames), the "lenslet_grid" in raw.tif's metadata (slfm sim writes it), else the integer grid.
 * Scan order: raw.tif's "scan_order" if present, else the default (recon/realign.h). */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/lenslet_calibration.h"
#include "recon/optics.h"
#include "recon/realign.h"
#include "recon/tiff_io.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Reads the optional metadata of a raw stack: scan order and lenslet grid. */
static int read_raw_metadata(const char *path, const char *description, slfm_realign_config *cfg, bool *has_grid,
                             slfm_lenslet_grid *grid)
{
    *has_grid = false;
    if (!description || description[0] != '{')
        return 0; /* not ours: a camera's own description */
    json_t *root;
    if (slfm_json_parse_object(description, strlen(description), path, &root) != 0) {
        slfm_error_clear();
        return 0; /* free text that merely starts with a brace */
    }
    int rc = -1;
    json_t *o = json_object_get(root, "optics");
    if (json_is_object(o)) {
        long long nnum = cfg->nnum, scan = cfg->scan;
        if (slfm_json_int(o, "nnum", false, path, &nnum) < 0 || slfm_json_int(o, "scan", false, path, &scan) < 0)
            goto out;
        if (nnum != cfg->nnum || scan != cfg->scan) {
            slfm_fail("%s: metadata optics nnum %lld, scan %lld do not match the preset's nnum %d, scan %d", path, nnum,
                      scan, cfg->nnum, cfg->scan);
            goto out;
        }
    }
    json_t *order = json_object_get(root, "scan_order");
    if (order) {
        const int n = cfg->scan * cfg->scan;
        if (!json_is_array(order) || (int)json_array_size(order) != n) {
            slfm_fail("%s: metadata field 'scan_order' must be an array of %d phases", path, n);
            goto out;
        }
        for (int t = 0; t < n; t++) {
            json_t *v = json_array_get(order, (size_t)t);
            if (!json_is_integer(v)) {
                slfm_fail("%s: metadata field 'scan_order'[%d] must be an integer", path, t);
                goto out;
            }
            cfg->order[t] = (int)json_integer_value(v);
        }
        if (slfm_scan_order_validate(cfg->scan, cfg->order) != 0) {
            slfm_error_prefix("%s: metadata", path);
            goto out;
        }
    }
    json_t *g = json_object_get(root, "lenslet_grid");
    if (g) {
        char src[600];
        snprintf(src, sizeof src, "%s: metadata 'lenslet_grid'", path);
        if (slfm_lenslet_grid_from_json(g, src, grid) != 0)
            goto out;
        *has_grid = true;
    }
    rc = 0;
out:
    json_decref(root);
    return rc;
}

int cmd_realign(int argc, char **argv)
{
    const char *preset = "63x-1.4", *config = NULL, *out = NULL, *grid_path = NULL, *save_grid = NULL;
    bool calibrate = false, sliding = false;
    cli_option options[] = {
        {"preset", 'p', CLI_STRING, &preset, "optics preset (63x-1.4, 20x-0.5, 25x-1.05, test)", false},
        {"config", 'c', CLI_STRING, &config, "JSON file whose fields override the preset", false},
        {"output", 'o', CLI_STRING, &out, "views.tif to write (all nnum^2 views as pages)", false},
        {"calibrate", 0, CLI_FLAG, &calibrate, "estimate the lenslet grid from the mean of the frames", false},
        {"grid", 0, CLI_STRING, &grid_path, "lenslet grid JSON (offset_y, offset_x, pitch, rotation_deg, rows, cols)",
         false},
        {"save-grid", 0, CLI_STRING, &save_grid, "write the lenslet grid used to this JSON file", false},
        {"sliding", 0, CLI_FLAG, &sliding, "one light field per frame from the 9th on (pages: light field-major)",
         false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "realign",
                     .usage = "--preset P raw.tif -o views.tif [--calibrate | --grid F.json] [--sliding]",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!out) {
        fprintf(stderr, "slfm realign: missing -o views.tif\n");
        return 2;
    }
    if (calibrate && grid_path) {
        fprintf(stderr, "slfm realign: --calibrate and --grid exclude each other\n");
        return 2;
    }
    const char *raw_path = spec.positional[0];
    slfm_optics o;
    if (slfm_optics_preset(preset, &o) != 0 || (config && slfm_optics_load(config, &o) != 0))
        return cli_fail("realign", NULL);
    float *frames = NULL, *views = NULL;
    slfm_tiff_info info = {0};
    slfm_realigner *rl = NULL;
    int status = 1;
    if (slfm_tiff_read_f32(raw_path, 0, &frames, &info) != 0)
        goto fail;
    const int n = o.scan * o.scan, h = info.height, w = info.width;
    if (!sliding && info.pages != n) {
        slfm_fail("%s: %d pages; a %dx%d scan needs exactly %d frames (use --sliding for a time series)", raw_path,
                  info.pages, o.scan, o.scan, n);
        goto fail;
    }
    if (sliding && info.pages < n) {
        slfm_fail("%s: %d pages; sliding realignment needs at least %d frames", raw_path, info.pages, n);
        goto fail;
    }
    const size_t flen = (size_t)h * w;
    long long bad = slfm_find_nonfinite(frames, flen * info.pages);
    if (bad >= 0) {
        slfm_fail("%s: page %lld pixel (%lld, %lld) is not finite", raw_path, bad / (long long)flen,
                  (bad % (long long)flen) / w, bad % w);
        goto fail;
    }
    slfm_realign_config cfg;
    if (slfm_realign_config_default(&o, h, w, &cfg) != 0) {
        slfm_error_prefix("%s", raw_path);
        goto fail;
    }
    bool meta_grid = false;
    slfm_lenslet_grid g;
    if (read_raw_metadata(raw_path, info.description, &cfg, &meta_grid, &g) != 0)
        goto fail;
    const char *grid_source = "integer";
    if (grid_path) {
        char *text;
        size_t len;
        json_t *root;
        if (slfm_read_file(grid_path, 1 << 20, &text, &len) != 0)
            goto fail;
        int prc = slfm_json_parse_object(text, len, grid_path, &root);
        free(text);
        if (prc != 0)
            goto fail;
        prc = slfm_lenslet_grid_from_json(root, grid_path, &cfg.grid);
        json_decref(root);
        if (prc != 0)
            goto fail;
        grid_source = grid_path;
    } else if (calibrate) {
        float *mean = calloc(flen, sizeof(float));
        if (!mean) {
            slfm_fail("out of memory");
            goto fail;
        }
        for (int t = 0; t < info.pages; t++)
            for (size_t i = 0; i < flen; i++)
                mean[i] += frames[t * flen + i] / info.pages;
        slfm_calibration_report rep;
        int crc = slfm_lenslet_calibrate(mean, h, w, o.nnum, NULL, &cfg.grid, &rep);
        free(mean);
        if (crc != 0) {
            slfm_error_prefix("%s", raw_path);
            goto fail;
        }
        fprintf(stderr, "slfm realign: calibrated grid: pitch %.4f px, rotation %.4f deg, lenslet (0,0) at (%.3f, %.3f), "
                "%dx%d lenslets (peak contrast %.1f, row/column pitch %.4f/%.4f)\n", cfg.grid.pitch,
                cfg.grid.rotation * 180 / M_PI, cfg.grid.offset_y, cfg.grid.offset_x, cfg.grid.rows, cfg.grid.cols,
                rep.peak_contrast, rep.pitch_y, rep.pitch_x);
        grid_source = "calibrated";
    } else if (meta_grid) {
        cfg.grid = g;
        grid_source = "metadata";
    }
    if (slfm_realign_config_validate(&cfg, h, w) != 0) {
        slfm_error_prefix("%s: %s grid", raw_path, grid_source);
        goto fail;
    }
    const size_t vlen = slfm_realign_views_len(&cfg);
    const int fields = sliding ? info.pages - n + 1 : 1;
    if (vlen * (size_t)fields > ((size_t)16 << 30) / sizeof(float)) {
        slfm_fail("%s: %d light fields of %zu floats exceed 16 GiB", raw_path, fields, vlen);
        goto fail;
    }
    views = malloc(sizeof(float) * vlen * (size_t)fields);
    if (!views) {
        slfm_fail("out of memory for %d light fields", fields);
        goto fail;
    }
    if (!sliding) {
        if (slfm_realign_frames(&cfg, frames, h, w, views) != 0)
            goto fail;
    } else {
        if (slfm_realigner_create(&cfg, h, w, &rl) != 0)
            goto fail;
        for (int t = 0; t < info.pages; t++) {
            if (slfm_realigner_push(rl, frames + t * flen, t) != 0)
                goto fail;
            if (t >= n - 1)
                memcpy(views + (size_t)(t - n + 1) * vlen, slfm_realigner_views(rl), sizeof(float) * vlen);
        }
    }
    if (save_grid) {
        json_t *gj = slfm_lenslet_grid_to_json(&cfg.grid);
        char *text = slfm_json_dump(gj);
        json_decref(gj);
        int wrc = text ? slfm_write_file_atomic(save_grid, text, strlen(text)) : -1;
        free(text);
        if (wrc != 0)
            goto fail;
    }
    json_t *meta = json_object(), *order = json_array();
    char *optics_json = slfm_optics_to_json(&o);
    json_t *oj = optics_json ? json_loads(optics_json, 0, NULL) : NULL;
    free(optics_json);
    for (int t = 0; t < n; t++)
        json_array_append_new(order, json_integer(cfg.order[t]));
    json_object_set_new(meta, "kind", json_string("slfm-views"));
    json_object_set_new(meta, "layout", json_string("page = field * nnum^2 + (u + c) * nnum + (v + c); "
                                                    "view(u,v)[scan*p+i][scan*q+j] = pixel (u,v) behind lenslet "
                                                    "(p,q) at scan phase (i,j)"));
    json_object_set_new(meta, "optics", oj ? oj : json_null());
    json_object_set_new(meta, "scan_order", order);
    json_object_set_new(meta, "lenslet_grid", slfm_lenslet_grid_to_json(&cfg.grid));
    json_object_set_new(meta, "grid_source", json_string(grid_source));
    json_object_set_new(meta, "source", json_string(raw_path));
    json_object_set_new(meta, "light_fields", json_integer(fields));
    json_object_set_new(meta, "sliding", json_boolean(sliding));
    char *desc = slfm_json_dump(meta);
    json_decref(meta);
    if (!desc)
        goto fail;
    slfm_tiff_write_options wo = {.type = SLFM_PIXEL_F32, .description = desc,
                                  .pixel_um = slfm_optics_measure_pixel_um(&o)};
    int wrc = slfm_tiff_write(out, views, o.nnum * o.nnum * fields, slfm_realign_view_height(&cfg),
                              slfm_realign_view_width(&cfg), &wo);
    free(desc);
    if (wrc != 0)
        goto fail;
    status = 0;
fail:
    if (status)
        cli_fail("realign", NULL);
    slfm_realigner_free(rl);
    free(frames);
    free(views);
    slfm_tiff_info_free(&info);
    return status;
}
