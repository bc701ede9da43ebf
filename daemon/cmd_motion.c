/* slfm motion: motion correction of a realigned 3x3-scanned light field (the views as TIFF pages),
 * with the classic time-weighted algorithm (one global r) or TW-Net (r per pixel). */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "recon/error.h"
#include "recon/motion.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* "6,7,8,5,2,1,0,3,4" -> order[9]. */
static int parse_order(const char *text, int *order)
{
    const char *p = text;
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        char *end;
        long v = strtol(p, &end, 10);
        if (end == p || v < 0 || v > 8)
            return slfm_fail("--order '%s': expected 9 phases 0..8 separated by commas", text);
        order[t] = (int)v;
        p = end;
        if (t < SLFM_TW_PHASES - 1) {
            if (*p != ',')
                return slfm_fail("--order '%s': expected 9 phases 0..8 separated by commas", text);
            p++;
        }
    }
    if (*p)
        return slfm_fail("--order '%s': trailing text after 9 phases", text);
    return slfm_tw_order_validate(order) == 0 ? 0 : slfm_error_prefix("--order");
}

int cmd_motion(int argc, char **argv)
{
    const char *method_name = NULL, *model = NULL, *output = NULL, *order_text = NULL, *rmap_path = NULL;
    double r = SLFM_MOTION_DEFAULT_R;
    bool quiet = false;
    slfm_tw_adaptive_params ap;
    slfm_tw_adaptive_defaults(&ap);
    double akappa = ap.kappa, ablur = ap.blur_weight;
    slfm_tw_flow_params fp;
    slfm_tw_flow_defaults(&fp);
    double fgate = fp.gate, flambda = fp.lambda;
    bool twnet_flow = false;
    cli_option options[] = {
        {"method", 'm', CLI_STRING, &method_name, "tw (one global r) | twnet (r per pixel from --model) | adaptive "
                                                  "(r per pixel estimated from the view, recon/motion_adaptive.h) | "
                                                  "compensate (each pixel's estimated motion error removed, no fusion: "
                                                  "recon/motion_compensated.h) | flow (the scene at the central "
                                                  "exposure from a fitted velocity, no fusion: recon/motion_flow.h) | "
                                                  "off; default twnet with --model, else tw",
         false},
        {"r", 'r', CLI_DOUBLE, &r, "global r of the classic algorithm, 0..1 (default 0.5): 1 keeps the raw views", false},
        {"model", 0, CLI_STRING, &model, "TW-Net model (safetensors), e.g. models/twnet-63x-1.4.safetensors", false},
        {"adaptive-window", 0, CLI_INT, &ap.window, "adaptive and compensate: averaging window in pixels, odd "
                                                    "(default 91)", false},
        {"adaptive-kappa", 0, CLI_DOUBLE, &akappa, "adaptive and compensate: interpolation floor removed from the "
                                                   "slope energy (default 2.5; compensate 5)", false},
        {"adaptive-smooth", 0, CLI_INT, &ap.smooth, "adaptive: box smoothing of the r map, odd (default 1: none)",
         false},
        {"adaptive-compensate", 0, CLI_FLAG, &ap.compensate, "adaptive: also remove each raw pixel's estimated motion "
                                                             "error before the fusion (recon/motion_adaptive.h)", false},
        {"adaptive-blur-weight", 0, CLI_DOUBLE, &ablur, "adaptive: weight of the interpolation blur in the choice of r "
                                                        "(default 1; above 1 favours the reconstructed volume)", false},
        {"flow-window", 0, CLI_INT, &fp.window, "flow (and twnet with --twnet-flow): velocity window in pixels, odd "
                                                "(default 61)", false},
        {"flow-gate", 0, CLI_DOUBLE, &fgate, "flow: significance threshold of the fitted velocity (default 400)", false},
        {"flow-lambda", 0, CLI_DOUBLE, &flambda, "flow: weight towards the first-order solution (default 0.1)", false},
        {"flow-iterations", 0, CLI_INT, &fp.iterations, "flow: conjugate-gradient steps (default 2; 0: first order)",
         false},
        {"twnet-flow", 0, CLI_FLAG, &twnet_flow, "twnet: fuse the flow-compensated view with the X_t by the "
                                                 "network's r (instead of the raw view)", false},
        {"order", 0, CLI_STRING, &order_text, "acquisition order, phase per time point (default 6,7,8,5,2,1,0,3,4)", false},
        {"r-map", 0, CLI_STRING, &rmap_path, "also write the r used at every pixel (TIFF, one page per view)", false},
        {"quiet", 'q', CLI_FLAG, &quiet, "no summary line", false},
        {"output", 'o', CLI_STRING, &output, "corrected views (float32 TIFF, same pages)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "motion",
                     .usage = "[--method tw|twnet|adaptive|compensate|flow] [--r R] [--model M] [--order O] [--r-map F] views.tif -o corrected.tif",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!output) {
        fprintf(stderr, "slfm motion: -o corrected.tif is required\n");
        return 2;
    }
    slfm_motion_config cfg;
    slfm_motion_config_default(&cfg, model);
    if (method_name && slfm_motion_method_parse(method_name, &cfg.method) != 0)
        return cli_fail("motion", NULL);
    if (cfg.method == SLFM_MOTION_TWNET && !model) {
        fprintf(stderr, "slfm motion: --method twnet needs --model M.safetensors\n");
        return 2;
    }
    if (cfg.method != SLFM_MOTION_TWNET && model) {
        fprintf(stderr, "slfm motion: --model is only used by --method twnet\n");
        return 2;
    }
    if (cfg.method != SLFM_MOTION_TW && cfg.method != SLFM_MOTION_OFF && cli_option_seen(&spec, "r")) {
        fprintf(stderr, "slfm motion: --r is the classic algorithm's global r; method %s %s\n",
                slfm_motion_method_name(cfg.method),
                cfg.method == SLFM_MOTION_COMPENSATE || cfg.method == SLFM_MOTION_FLOW ? "does not fuse (r = 1)"
                                                                                         : "chooses r per pixel");
        return 2;
    }
    const bool shared_opts = cli_option_seen(&spec, "adaptive-window") || cli_option_seen(&spec, "adaptive-kappa");
    const bool adaptive_opts = cli_option_seen(&spec, "adaptive-smooth") ||
                               cli_option_seen(&spec, "adaptive-compensate") ||
                               cli_option_seen(&spec, "adaptive-blur-weight");
    if ((shared_opts && cfg.method != SLFM_MOTION_ADAPTIVE && cfg.method != SLFM_MOTION_COMPENSATE) ||
        (adaptive_opts && cfg.method != SLFM_MOTION_ADAPTIVE)) {
        fprintf(stderr, "slfm motion: --adaptive-window and --adaptive-kappa are used by --method adaptive and "
                        "compensate, the other --adaptive-* options by adaptive only\n");
        return 2;
    }
    const bool flow_opts = cli_option_seen(&spec, "flow-window") || cli_option_seen(&spec, "flow-gate") ||
                           cli_option_seen(&spec, "flow-lambda") || cli_option_seen(&spec, "flow-iterations");
    if (twnet_flow && cfg.method != SLFM_MOTION_TWNET) {
        fprintf(stderr, "slfm motion: --twnet-flow is used by --method twnet only\n");
        return 2;
    }
    if (flow_opts && cfg.method != SLFM_MOTION_FLOW && !twnet_flow) {
        fprintf(stderr, "slfm motion: the --flow-* options are used by --method flow and by twnet with --twnet-flow\n");
        return 2;
    }
    fp.gate = (float)fgate;
    fp.lambda = (float)flambda;
    cfg.flow = fp;
    cfg.twnet_flow = twnet_flow;
    if (cfg.method == SLFM_MOTION_COMPENSATE && !cli_option_seen(&spec, "adaptive-kappa"))
        akappa = SLFM_MOTION_COMPENSATE_KAPPA;
    ap.kappa = (float)akappa;
    ap.blur_weight = (float)ablur;
    cfg.adaptive = ap;
    cfg.r = r;
    if (order_text && parse_order(order_text, cfg.order) != 0)
        return cli_fail("motion", NULL);

    const char *input = spec.positional[0];
    slfm_tiff_info info;
    float *views;
    if (slfm_tiff_read_f32(input, 0, &views, &info) != 0)
        return cli_fail("motion", NULL);
    if (info.height % 3 || info.width % 3) {
        fprintf(stderr, "slfm motion: %s: views of %dx%d are not made of whole 3x3 scans (sizes must be multiples of 3)\n",
                input, info.height, info.width);
        free(views);
        slfm_tiff_info_free(&info);
        return 1;
    }
    slfm_motion_corrector *mc;
    if (slfm_motion_corrector_create(&cfg, &mc) != 0) {
        free(views);
        slfm_tiff_info_free(&info);
        return cli_fail("motion", NULL);
    }
    const size_t n = (size_t)info.pages * info.height * info.width;
    float *rmap = rmap_path ? malloc(sizeof(float) * n) : NULL;
    if (rmap_path && !rmap) {
        fprintf(stderr, "slfm motion: out of memory\n");
        return 1;
    }
    const double t0 = cli_now_s();
    rc = slfm_motion_correct(mc, views, info.pages, info.height, info.width, views, rmap);
    const double elapsed = cli_now_s() - t0;
    const bool compensated = slfm_motion_corrector_compensates(mc);
    const bool fused_flow = cfg.method == SLFM_MOTION_FLOW || slfm_motion_corrector_fuses_flow(mc);
    slfm_motion_corrector_free(mc);
    if (rc != 0) {
        rc = cli_fail("motion", input);
        goto done;
    }
    /* Metadata: what was done, and the input's own description if it had one. */
    json_t *meta = json_object(), *order = json_array();
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        json_array_append_new(order, json_integer(cfg.order[t]));
    json_t *mo = json_pack("{s:s, s:o}", "method", slfm_motion_method_name(cfg.method), "order", order);
    if (cfg.method == SLFM_MOTION_TW)
        json_object_set_new(mo, "r", json_real(cfg.r));
    if (model)
        json_object_set_new(mo, "model", json_string(model));
    json_object_set_new(mo, "compensated", json_boolean(compensated));
    if (cfg.method == SLFM_MOTION_COMPENSATE) {
        json_object_set_new(mo, "window", json_integer(ap.window));
        json_object_set_new(mo, "kappa", json_real(ap.kappa));
    }
    if (fused_flow)
        json_object_set_new(mo, "flow", slfm_tw_flow_params_to_json(&fp));
    if (cfg.method == SLFM_MOTION_ADAPTIVE) {
        json_object_set_new(mo, "adaptive_window", json_integer(ap.window));
        json_object_set_new(mo, "adaptive_kappa", json_real(ap.kappa));
        json_object_set_new(mo, "adaptive_smooth", json_integer(ap.smooth));
        json_object_set_new(mo, "adaptive_compensate", json_boolean(ap.compensate));
        json_object_set_new(mo, "adaptive_blur_weight", json_real(ap.blur_weight));
    }
    json_object_set_new(meta, "motion", mo);
    /* tifffile reads a JSON description as its "shaped" metadata, which needs the shape. */
    json_object_set_new(meta, "shape", json_pack("[i, i, i]", info.pages, info.height, info.width));
    if (info.description) {
        json_t *src = json_loads(info.description, 0, NULL);
        json_object_set_new(meta, "source", src ? src : json_string(info.description));
    }
    char *desc = json_dumps(meta, JSON_COMPACT | JSON_SORT_KEYS);
    json_decref(meta);
    slfm_tiff_write_options wo = {.type = SLFM_PIXEL_F32, .description = desc};
    if (slfm_tiff_write(output, views, info.pages, info.height, info.width, &wo) != 0) {
        free(desc);
        rc = cli_fail("motion", output);
        goto done;
    }
    if (rmap_path && slfm_tiff_write(rmap_path, rmap, info.pages, info.height, info.width, &wo) != 0) {
        free(desc);
        rc = cli_fail("motion", rmap_path);
        goto done;
    }
    free(desc);
    if (!quiet)
        fprintf(stderr, "slfm motion: %d views of %dx%d, method %s, %.3f s -> %s\n", info.pages, info.height,
                info.width, slfm_motion_method_name(cfg.method), elapsed, output);
done:
    free(rmap);
    free(views);
    slfm_tiff_info_free(&info);
    return rc;
}
