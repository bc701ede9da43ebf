/* slfm recon --method rl: Richardson-Lucy reconstruction along angular PSFs (recon/rl.h), with optional
 * preDAO before it (recon/predao.h) and DAO inside it (recon/dao.h), written as an OME-TIFF volume with
 * the method, its parameters and its report in the metadata. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "daemon/views_input.h"
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/ome_tiff.h"
#include "recon/predao.h"
#include "recon/psf.h"
#include "recon/rl.h"
#include "recon/rl_extent.h"
#include "recon/scene_extent.h"

#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int parse_ints(const char *text, int *v, int n, const char *option)
{
    const char *p = text;
    for (int i = 0; i < n; i++) {
        char *end;
        const long x = strtol(p, &end, 10);
        if (end == p || x < 0 || x > 1 << 20)
            return slfm_fail("--%s '%s': expected %d non-negative integers separated by commas", option, text, n);
        v[i] = (int)x;
        p = end;
        if (i + 1 < n) {
            if (*p != ',')
                return slfm_fail("--%s '%s': expected %d non-negative integers separated by commas", option, text, n);
            p++;
        }
    }
    if (*p)
        return slfm_fail("--%s '%s': trailing characters", option, text);
    return 0;
}

/* --z-um MIN,MAX -> the psf's depths within [MIN, MAX]. */
static int parse_z_range(const char *text, const slfm_psf *psf, int *first, int *count)
{
    char *end;
    const double lo = strtod(text, &end);
    if (end == text || *end != ',')
        return slfm_fail("--z-um '%s': expected MIN,MAX in µm", text);
    const char *p = end + 1;
    const double hi = strtod(p, &end);
    if (end == p || *end || !(hi >= lo))
        return slfm_fail("--z-um '%s': expected MIN,MAX in µm with MIN <= MAX", text);
    int f = -1, l = -1;
    for (int d = 0; d < psf->ndepths; d++)
        if (psf->z_um[d] >= lo - 1e-6 && psf->z_um[d] <= hi + 1e-6) {
            if (f < 0)
                f = d;
            l = d;
        }
    if (f < 0)
        return slfm_fail("--z-um '%s': no psf depth within the range (the psf covers %g..%g µm)", text, psf->z_um[0],
                         psf->z_um[psf->ndepths - 1]);
    *first = f;
    *count = l - f + 1;
    return 0;
}

static int write_json_file(const char *path, json_t *j)
{
    char *text = json_dumps(j, JSON_INDENT(1) | JSON_REAL_PRECISION(6));
    const int rc = text ? slfm_write_file_atomic(path, text, strlen(text)) : slfm_fail("out of memory");
    free(text);
    return rc ? slfm_error_prefix("%s", path) : 0;
}

int cmd_recon_rl(int argc, char **argv)
{
    const char *method = "rl", *psf_path = NULL, *out = NULL, *variant = "sequential", *z_range = NULL, *roi = NULL,
               *background = "auto", *saturation = "auto", *dao_maps = NULL, *predao_shifts = NULL, *report_path = NULL,
               *format = "ome", *shift_ref = "centre";
    int iters = 10, views = 0, margin = 0, threads = 0, dao_tiles = 0, dao_max_shift = 0, dao_start = 0,
        predao_refocus = 0;
    double tolerance = 1e-3, relaxation = 1;
    bool dao = false, predao = false, quiet = false, uint16 = false, full_depth = false, reproducible = false;
    cli_option options[] = {
        {"method", 'm', CLI_STRING, &method, "rl (this command)", false},
        {"psf", 0, CLI_STRING, &psf_path, "psf.tif (slfm psf), required", false},
        {"output", 'o', CLI_STRING, &out, "volume file (OME-TIFF; .tif)", false},
        {"iters", 'n', CLI_INT, &iters, "iterations (default 10)", false},
        {"tolerance", 0, CLI_DOUBLE, &tolerance,
         "stop when the relative change per iteration falls below this (default 1e-3; 0: run every iteration)", false},
        {"variant", 0, CLI_STRING, &variant, "sequential (default), simultaneous or standard", false},
        {"views", 0, CLI_INT, &views, "use the first K views of the centre-out spiral (default: all, e.g. 49)", false},
        {"relaxation", 0, CLI_DOUBLE, &relaxation, "scale of the per-view weights, (0, 1] (default 1)", false},
        {"z-um", 0, CLI_STRING, &z_range, "reconstruct only the psf depths within MIN,MAX µm", false},
        {"full-depth", 0, CLI_FLAG, &full_depth,
         "model every depth (default: only the occupied depths found in the views and a 1-iteration pilot, plus 2 "
         "planes; not with --z-um)",
         false},
        {"roi", 0, CLI_STRING, &roi, "reconstruct only Y,X,H,W of the views (samples, whole scan cycles)", false},
        {"margin", 0, CLI_INT, &margin, "context samples around the roi (multiple of the scan)", false},
        {"background", 0, CLI_STRING, &background, "auto (metadata or 1% quantile), none or a value", false},
        {"saturation", 0, CLI_STRING, &saturation, "auto (65535 for 16-bit data), none or a value", false},
        {"dao", 0, CLI_FLAG, &dao, "digital adaptive optics inside RL", false},
        {"dao-tiles", 0, CLI_INT, &dao_tiles, "DAO tiles per axis (default 3, fewer for small views)", false},
        {"dao-max-shift", 0, CLI_INT, &dao_max_shift, "DAO search range, samples (default 3)", false},
        {"dao-start", 0, CLI_INT, &dao_start, "first iteration with DAO (default 2)", false},
        {"dao-maps", 0, CLI_STRING, &dao_maps, "write the DAO shift maps as JSON", false},
        {"shift-reference", 0, CLI_STRING, &shift_ref,
         "DAO/preDAO keep the centre view in place (centre, default) or the views' mean position (mean)", false},
        {"predao", 0, CLI_FLAG, &predao, "preDAO on the views before RL", false},
        {"predao-shifts", 0, CLI_STRING, &predao_shifts, "write the preDAO shifts as JSON", false},
        {"predao-refocus", 0, CLI_INT, &predao_refocus,
         "thick samples: preDAO against the light field refocused over N parallax planes (0: the centre view)", false},
        {"report", 0, CLI_STRING, &report_path, "write the reconstruction report (options, convergence) as JSON", false},
        {"format", 0, CLI_STRING, &format, "ome (default) or imagej", false},
        {"uint16", 0, CLI_FLAG, &uint16, "store uint16 (scaled, calibration in the metadata) instead of float32", false},
        {"threads", 0, CLI_INT, &threads, "threads (default: all)", false},
        {"reproducible", 0, CLI_FLAG, &reproducible,
         "the same bytes from run to run at the same thread count (estimated instead of measured FFT plans: slower; "
         "also SLFM_FFT_REPRODUCIBLE=1)",
         false},
        {"quiet", 'q', CLI_FLAG, &quiet, "no progress bar", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "recon",
                     .usage = "--method rl [--iters N] [--dao] [--predao] [--views 49|K] --psf psf.tif views.tif "
                              "-o vol.ome.tif",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (strcmp(method, "rl") != 0) {
        fprintf(stderr, "slfm recon: --method '%s' is not Richardson-Lucy\n", method);
        return 2;
    }
    if (!psf_path || !out) {
        fprintf(stderr, "slfm recon: %s\nusage: slfm recon %s\n", !psf_path ? "--psf is required" : "-o is required",
                spec.usage);
        return 2;
    }
    if (reproducible)
        slfm_fft_set_reproducible(1);
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    if (strcmp(variant, "sequential") == 0)
        o.variant = SLFM_RL_SEQUENTIAL;
    else if (strcmp(variant, "simultaneous") == 0)
        o.variant = SLFM_RL_SIMULTANEOUS;
    else if (strcmp(variant, "standard") == 0)
        o.variant = SLFM_RL_STANDARD;
    else {
        fprintf(stderr, "slfm recon: --variant '%s': expected sequential, simultaneous or standard\n", variant);
        return 2;
    }
    if (strcmp(format, "ome") != 0 && strcmp(format, "imagej") != 0) {
        fprintf(stderr, "slfm recon: --format '%s': expected ome or imagej\n", format);
        return 2;
    }
    if (iters < 1 || views < 0 || threads < 0 || margin < 0 || tolerance < 0) {
        fprintf(stderr, "slfm recon: --iters must be >= 1 and --views, --threads, --margin, --tolerance >= 0\n");
        return 2;
    }
    if (strcmp(shift_ref, "centre") != 0 && strcmp(shift_ref, "center") != 0 && strcmp(shift_ref, "mean") != 0) {
        fprintf(stderr, "slfm recon: --shift-reference '%s': expected centre or mean\n", shift_ref);
        return 2;
    }
    const bool mean_ref = strcmp(shift_ref, "mean") == 0;
    o.dao_options.mean_reference = mean_ref;
    o.iterations = iters;
    o.tolerance = tolerance;
    o.max_views = views;
    o.relaxation = relaxation;
    o.margin = margin;
    o.threads = threads;
    o.dao = dao;
    o.dao_first_iteration = dao_start;
    o.dao_options.tiles = dao_tiles;
    o.dao_options.max_shift = dao_max_shift;

    const char *in_path = spec.positional[0];
    slfm_psf *psf = NULL;
    views_input in = {0};
    slfm_predao *pd = NULL;
    slfm_rl *rl = NULL, *pilot_rl = NULL; /* pilot_rl: the pilot's planned RL, until RL continues from it */
    bool setup_shared = false;
    float *vol = NULL;
    float *pilot = NULL; /* the occupied-depth pilot's volume [ndepths][h][w] */
    json_t *meta = NULL;
    char *meta_text = NULL;
    rc = 1;
    if (slfm_psf_load(psf_path, &psf) != 0 || views_input_read(in_path, psf, &in) != 0)
        goto done;
    if (views_input_level(background, "background", in.background, &o.background) != 0 ||
        views_input_level(saturation, "saturation", in.saturation, &o.saturation) != 0)
        goto done;
    o.mheight = in.height;
    o.mwidth = in.width;
    if (z_range && parse_z_range(z_range, psf, &o.depth_first, &o.depth_count) != 0)
        goto done;
    if (roi) {
        int r[4];
        if (parse_ints(roi, r, 4, "roi") != 0)
            goto done;
        o.roi_y = r[0];
        o.roi_x = r[1];
        o.roi_h = r[2];
        o.roi_w = r[3];
    }
    meta = json_object();
    if (predao) {
        slfm_predao_options po;
        slfm_predao_options_default(&po);
        po.threads = threads;
        po.mean_reference = mean_ref;
        po.refocus_planes = predao_refocus;
        if (predao_refocus && slfm_predao_parallax_range(psf, &po.parallax_min, &po.parallax_max) != 0)
            goto done;
        if (slfm_predao_create(psf->views, psf->nviews, in.height, in.width, &po, &pd) != 0 ||
            slfm_predao_run(pd, in.views, in.views) != 0) {
            slfm_error_prefix("%s: predao", in_path);
            goto done;
        }
        json_t *s = slfm_predao_shifts_json(pd, (double)psf->optics.nnum / psf->optics.scan);
        if (predao_shifts && write_json_file(predao_shifts, s) != 0) {
            json_decref(s);
            goto done;
        }
        json_object_set_new(meta, "predao_defocus_per_u", json_real(slfm_predao_defocus(pd)));
        json_decref(s);
    }
    /* Model only the occupied depths (issue 9 §3), unless --z-um sets them or --full-depth asks for all.
     * The volume keeps every depth of the range; the planes not modelled are background (0). */
    slfm_depth_extent extent;
    const bool depth_skip = !full_depth && !z_range;
    const int all_first = o.depth_first, all_count = o.depth_count ? o.depth_count : psf->ndepths - o.depth_first;
    slfm_depth_extent_full(psf->ndepths, &extent);
    slfm_rl_extent rx;
    memset(&rx, 0, sizeof rx);
    int pilot_done = 0; /* iterations of the pilot that RL continues from */
    if (depth_skip) {
        /* The coherence votes and a 1-iteration pilot RL over every depth (recon/rl_extent.h); RL over the
         * modelled depths continues from the pilot's volume, so the pilot's iteration is one of --iters. */
        const int ph = (o.roi_h ? o.roi_h : in.height) * psf->optics.nnum / psf->optics.scan;
        const int pw = (o.roi_w ? o.roi_w : in.width) * psf->optics.nnum / psf->optics.scan;
        pilot = malloc(sizeof(float) * (size_t)psf->ndepths * ph * pw);
        if (!pilot) {
            slfm_fail("out of memory for the pilot volume");
            goto done;
        }
        if (slfm_rl_extent_estimate_keep(psf, &o, in.views, NULL, &rx, NULL, NULL, pilot, &pilot_rl) != 0) {
            slfm_error_prefix("%s: occupied depths", in_path);
            goto done;
        }
        extent = rx.extent;
        o.depth_first = extent.first;
        o.depth_count = extent.count;
        if (rx.pilot_iterations > 0 && rx.pilot_iterations < iters) {
            pilot_done = rx.pilot_iterations;
            o.iterations = iters - pilot_done;
            if (dao) {
                const int first = (dao_start > 0 ? dao_start : 2) - pilot_done;
                o.dao_first_iteration = first > 1 ? first : 1;
            }
        }
    }
    slfm_rl_report rep;
    memset(&rep, 0, sizeof rep);
    int d = all_count, h, w;
    if (depth_skip && extent.count == 0) {
        /* An empty scene: nothing to reconstruct. */
        h = o.roi_h ? o.roi_h * psf->optics.nnum / psf->optics.scan : in.height * psf->optics.nnum / psf->optics.scan;
        w = o.roi_w ? o.roi_w * psf->optics.nnum / psf->optics.scan : in.width * psf->optics.nnum / psf->optics.scan;
        vol = calloc((size_t)d * h * w, sizeof(float));
        if (!vol) {
            slfm_fail("out of memory for a %d x %d x %d volume", d, h, w);
            goto done;
        }
        json_object_set_new(meta, "method", json_string("rl"));
        json_object_set_new(meta, "iterations", json_integer(0));
        json_object_set_new(meta, "empty", json_true());
    } else {
        /* After the pilot, RL over the modelled depths reuses its setup (projector, FFT plans, OTFs,
         * sensitivities: slfm_rl_extent_continue) unless a smaller FFT grid repays a new one. */
        if (depth_skip ? slfm_rl_extent_continue(psf, &pilot_rl, &o, SLFM_RL_CONTINUE_AUTO, &rl, &setup_shared) != 0
                       : slfm_rl_create(psf, &o, &rl) != 0)
            goto done;
        int dm;
        slfm_rl_geometry(rl, &dm, &h, &w);
        if (!depth_skip)
            d = dm;
        vol = calloc((size_t)d * h * w, sizeof(float));
        if (!vol) {
            slfm_fail("out of memory for a %d x %d x %d volume", d, h, w);
            goto done;
        }
        cli_progress bar;
        cli_progress_init(&bar, "rl");
        const slfm_progress progress = {quiet ? NULL : cli_progress_hook, &bar};
        float *dst = vol + (depth_skip ? (size_t)(extent.first - all_first) * h * w : 0);
        if (pilot_done)
            memcpy(dst, pilot + (size_t)extent.first * h * w, sizeof(float) * (size_t)extent.count * h * w);
        if (slfm_rl_run(rl, in.views, NULL, dst, pilot_done > 0, &progress, &rep) != 0) {
            slfm_error_prefix("%s", in_path);
            goto done;
        }
        if (!quiet)
            cli_progress_finish(&bar);
        /* Metadata: the method, its parameters and what happened. */
        json_t *r = slfm_rl_report_json(rl, &rep);
        if (r && pilot_done) {
            /* The run as a whole: the pilot's iterations (over every depth) first. */
            json_t *rel = json_object_get(r, "rel_change"), *secs = json_object_get(r, "seconds");
            for (size_t k = 0; k < json_array_size(secs); k++)
                json_array_set_new(secs, k, json_real(json_real_value(json_array_get(secs, k)) + rx.pilot_seconds));
            for (int k = pilot_done - 1; k >= 0; k--) {
                json_array_insert_new(rel, 0, json_real(rx.pilot_rel_change[k]));
                json_array_insert_new(secs, 0, json_real(rx.pilot_iteration_seconds[k]));
            }
            json_object_set_new(r, "iterations", json_integer(rep.iterations + pilot_done));
            json_object_set_new(r, "iterations_max", json_integer(iters));
            if (dao)
                json_object_set_new(r, "dao_first_iteration", json_integer(o.dao_first_iteration + pilot_done));
        }
        json_object_update(meta, r);
        json_decref(r);
    }
    json_t *sk = json_object();
    json_t *dj = slfm_depth_extent_json(&extent, depth_skip, psf->z_um, 2);
    if (depth_skip) {
        json_t *pj = slfm_rl_extent_json(&rx, psf->z_um);
        json_object_update(dj, pj);
        json_decref(pj);
    }
    if (depth_skip)
        json_object_set_new(dj, "setup_shared", json_boolean(setup_shared));
    json_object_set_new(sk, "depths", dj);
    json_object_set_new(sk, "converged", json_boolean(rep.converged));
    json_object_set_new(sk, "tolerance", json_real(tolerance));
    json_object_set_new(sk, "iterations_done", json_integer(rep.iterations + pilot_done));
    json_object_set_new(sk, "iterations_over_all_depths", json_integer(depth_skip ? rx.pilot_iterations : rep.iterations));
    json_object_set_new(sk, "iterations_max", json_integer(iters));
    json_object_set_new(meta, "skipped", sk);
    if (depth_skip) {
        json_t *zl = json_array();
        for (int k = 0; k < d; k++)
            json_array_append_new(zl, json_real(psf->z_um[all_first + k]));
        json_object_set_new(meta, "z_um", zl);
    }
    json_object_set_new(meta, "psf", json_string(psf_path));
    json_object_set_new(meta, "fft_plans", json_string(slfm_fft_reproducible() ? "estimated (reproducible)" : "measured"));
    json_object_set_new(meta, "input", json_string(in_path));
    json_object_set_new(meta, "predao", json_boolean(predao));
    json_object_set_new(meta, "shift_reference", json_string(mean_ref ? "mean" : "centre"));
    json_object_set_new(meta, "background_source",
                        json_string(strcmp(background, "auto") == 0 ? in.background_source : "option"));
    json_object_set_new(meta, "z_step_um", json_real(psf->optics.z_step_um));
    if (dao) {
        json_t *maps = slfm_dao_maps_json(slfm_rl_dao(rl));
        if (dao_maps && write_json_file(dao_maps, maps) != 0) {
            json_decref(maps);
            goto done;
        }
        json_decref(maps);
    }
    if (report_path && write_json_file(report_path, meta) != 0)
        goto done;
    meta_text = slfm_json_dump(meta);
    const double px = slfm_optics_volume_pixel_um(&psf->optics);
    const slfm_volume_write_options wo = {
        .format = strcmp(format, "imagej") == 0 ? SLFM_VOLUME_IMAGEJ : SLFM_VOLUME_OME_TIFF,
        .type = uint16 ? SLFM_PIXEL_U16 : SLFM_PIXEL_F32,
        .voxel_um = {px, px, psf->optics.z_step_um},
        .metadata_json = meta_text,
        .name = "slfm rl"};
    if (!meta_text || slfm_volume_write(out, vol, d, h, w, &wo) != 0) {
        slfm_error_prefix("%s", out);
        goto done;
    }
    fprintf(stderr, "slfm recon: rl %s, %d views, %d iterations%s in %.2f s -> %s (%d x %d x %d, %d planes modelled)\n",
            variant, rep.views_used, rep.iterations, rep.converged ? " (converged)" : "",
            rep.iterations ? rep.seconds[rep.iterations - 1] : rep.setup_seconds, out, d, h, w, extent.count);
    rc = 0;
done:
    if (rc)
        cli_fail("recon", NULL);
    free(meta_text);
    json_decref(meta);
    free(vol);
    free(pilot);
    slfm_rl_free(pilot_rl);
    slfm_rl_free(rl);
    slfm_predao_free(pd);
    views_input_free(&in);
    slfm_psf_free(psf);
    return rc;
}
