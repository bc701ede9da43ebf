/* slfm recon: reconstruct a realigned light field (the views as TIFF pages) into a volume.
 * A dispatcher on --method; SeReNet's runner is below, Richardson-Lucy's is daemon/cmd_recon_rl.c.
 * Both write the volume as OME-TIFF (or an ImageJ hyperstack) with the method's metadata
 * (recon/ome_tiff.h). */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "recon/centroids.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/fserenet.h"
#include "recon/json_util.h"
#include "recon/ome_tiff.h"
#include "recon/predao.h"
#include "recon/psf.h"
#include "recon/scene_extent.h"
#include "recon/serenet.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    const char *method, *model, *psf, *centroids, *output, *input, *predao_shifts, *format;
    bool predao, allow_untrained, quiet, full_depth, no_skip_tiles, uint16, bf16;
    int patch, overlap, threads, depth_margin;
} recon_args;

/* What the run modelled and skipped (issue 9 §3), for the metadata. */
typedef struct {
    slfm_depth_extent extent;
    bool depth_skip;
    float empty_level;
    int net_first, net_count;
    slfm_serenet_work work;
} recon_skips;

/* The model's channels taken from the views file: all nnum^2 views as pages (page (u+c)*nnum+(v+c)), or
 * exactly the model's views in channel order. */
static int read_views(const char *path, const slfm_serenet *net, float **out, int *vh, int *vw)
{
    slfm_tiff_info info;
    float *all;
    *out = NULL;
    if (slfm_tiff_read_f32(path, 0, &all, &info) != 0)
        return -1;
    const int full = net->nnum * net->nnum;
    int rc = 0;
    if (info.pages == net->nviews) {
        *out = all;
        all = NULL;
    } else if (info.pages == full) {
        const size_t plane = (size_t)info.height * info.width;
        float *sel = malloc(sizeof(float) * plane * (size_t)net->nviews);
        if (!sel)
            rc = slfm_fail("%s: out of memory", path);
        for (int k = 0; rc == 0 && k < net->nviews; k++) {
            if (net->view_index[k] < 0 || net->view_index[k] >= full) {
                rc = slfm_fail("%s: the model does not list its views; give exactly %d pages in channel order", path,
                               net->nviews);
                break;
            }
            memcpy(sel + plane * (size_t)k, all + plane * (size_t)net->view_index[k], sizeof(float) * plane);
        }
        if (rc == 0)
            *out = sel;
        else
            free(sel);
    } else {
        rc = slfm_fail("%s: %d pages; expected all %d views (nnum %d) or the model's %d selected views", path,
                       info.pages, full, net->nnum, net->nviews);
    }
    *vh = info.height;
    *vw = info.width;
    free(all);
    slfm_tiff_info_free(&info);
    return rc;
}

/* Per-channel depth shifts in measurement pixels [nviews][ndepths][2], matched to the model's views by
 * page index (or taken in order when the model lists none). */
static int match_shifts(const slfm_serenet *net, const slfm_centroids *c, const char *source, float **out)
{
    *out = NULL;
    if (c->nnum != net->nnum || c->scan != net->scan)
        return slfm_fail("%s: nnum %d / scan %d, but the model was made for nnum %d / scan %d", source, c->nnum,
                         c->scan, net->nnum, net->scan);
    const bool listed = net->view_index[0] >= 0;
    if (!listed && c->nviews != net->nviews)
        return slfm_fail("%s: %d views, the model has %d channels", source, c->nviews, net->nviews);
    float *s = malloc(sizeof(float) * 2 * (size_t)net->nviews * c->ndepths);
    if (!s)
        return slfm_fail("out of memory");
    const float to_measure = (float)c->scan / (float)c->nnum;
    for (int k = 0; k < net->nviews; k++) {
        int a = k;
        if (listed) {
            a = -1;
            for (int j = 0; j < c->nviews; j++)
                if (c->views[j].index == net->view_index[k])
                    a = j;
            if (a < 0) {
                free(s);
                return slfm_fail("%s: no centroids for view %d (channel %d of the model)", source,
                                 net->view_index[k], k);
            }
        }
        for (int d = 0; d < c->ndepths; d++)
            for (int i = 0; i < 2; i++)
                s[((size_t)k * c->ndepths + d) * 2 + i] = c->shift[((size_t)a * c->ndepths + d) * 2 + i] * to_measure;
    }
    *out = s;
    return 0;
}

static json_t *skips_json(const recon_args *a, const recon_skips *k, const slfm_centroids *c)
{
    json_t *j = json_object();
    json_object_set_new(j, "depths", slfm_depth_extent_json(&k->extent, k->depth_skip, c->z_um, 2));
    json_object_set_new(j, "network_planes", json_pack("{s:i,s:i}", "first", k->net_first, "count", k->net_count));
    json_object_set_new(j, "tiles", json_pack("{s:b,s:f,s:i,s:i}", "enabled", !a->no_skip_tiles, "level",
                                              (double)k->empty_level, "patches", k->work.patches, "skipped",
                                              k->work.patches_skipped));
    json_object_set_new(j, "macs_done", json_real(k->work.macs_done));
    json_object_set_new(j, "macs_full", json_real(k->work.macs_full));
    return j;
}

/* The method's metadata, recorded in the volume file (the OME MapAnnotation or ImageJ's slfm= line). */
static json_t *volume_metadata(const recon_args *a, const slfm_serenet *net, const slfm_centroids *c,
                               const recon_skips *k, const slfm_predao *pd)
{
    json_t *root = json_object(), *z = json_array();
    for (int d = 0; d < c->ndepths; d++)
        json_array_append_new(z, json_real(c->z_um[d]));
    json_object_set_new(root, "axes", json_string("ZYX"));
    json_object_set_new(root, "method", json_string(a->method));
    json_object_set_new(root, "model", json_string(a->model));
    json_object_set_new(root, "model_trained", json_boolean(net->trained));
    char precision[96];
    json_object_set_new(root, "convolutions", json_string(slfm_serenet_precision(net, precision, sizeof precision)));
    json_object_set_new(root, "preset", json_string(net->preset));
    json_object_set_new(root, "input", json_string(a->input));
    json_object_set_new(root, "scaling", json_string("reference: views minus their 1% quantile; output clamped at 0, x100"));
    json_object_set_new(root, "pixel_um", json_real(c->volume_pixel_um));
    json_object_set_new(root, "z_um", z);
    json_object_set_new(root, "skipped", skips_json(a, k, c));
    json_object_set_new(root, a->psf ? "psf" : "centroids", json_string(a->psf ? a->psf : a->centroids));
    json_object_set_new(root, "patch", json_integer(a->patch));
    json_object_set_new(root, "overlap", json_integer(a->overlap));
    if (strcmp(a->method, "serenet") == 0)
        json_object_set_new(root, "depth_margin_planes", json_integer(a->depth_margin));
    json_object_set_new(root, "predao", json_boolean(pd != NULL));
    if (pd)
        json_object_set_new(root, "predao_defocus_per_u", json_real(slfm_predao_defocus(pd)));
    return root;
}

/* The (u, v) of the model's channels: from the model's view list (page indices), else the table's views
 * in order (match_shifts has checked that the counts agree). */
static int channel_views(const slfm_serenet *net, const slfm_centroids *c, slfm_view **out)
{
    slfm_view *v = malloc(sizeof *v * (size_t)net->nviews);
    if (!v)
        return slfm_fail("out of memory");
    const int half = net->nnum / 2;
    for (int k = 0; k < net->nviews; k++) {
        if (net->view_index[0] >= 0)
            v[k] = (slfm_view){net->view_index[k] / net->nnum - half, net->view_index[k] % net->nnum - half,
                               net->view_index[k]};
        else
            v[k] = c->views[k];
    }
    *out = v;
    return 0;
}

/* preDAO on the model's channels, in place (recon/predao.h: one shift per view against the centre view,
 * defocus removed, cubic resampling); *out keeps the shifts for the metadata. */
static int apply_predao(const recon_args *a, const slfm_serenet *net, const slfm_centroids *c, float *views,
                        int vh, int vw, slfm_predao **out)
{
    slfm_view *v = NULL;
    slfm_predao *pd = NULL;
    *out = NULL;
    if (channel_views(net, c, &v) != 0)
        return -1;
    slfm_predao_options po;
    slfm_predao_options_default(&po);
    po.threads = a->threads;
    int rc = slfm_predao_create(v, net->nviews, vh, vw, &po, &pd);
    free(v);
    if (rc == 0)
        rc = slfm_predao_run(pd, views, views);
    if (rc != 0) {
        slfm_error_prefix("%s: predao", a->input);
        slfm_predao_free(pd);
        return -1;
    }
    if (a->predao_shifts) {
        json_t *s = slfm_predao_shifts_json(pd, (double)c->nnum / c->scan);
        char *text = s ? json_dumps(s, JSON_INDENT(1) | JSON_REAL_PRECISION(6)) : NULL;
        json_decref(s);
        rc = text ? slfm_write_file_atomic(a->predao_shifts, text, strlen(text)) : slfm_fail("out of memory");
        free(text);
        if (rc != 0) {
            slfm_error_prefix("%s", a->predao_shifts);
            slfm_predao_free(pd);
            return -1;
        }
    }
    *out = pd;
    return 0;
}

/* --method serenet, and fserenet (the same input handling; F-SeReNet runs as one whole-volume pass). */
static int run_serenet(const recon_args *a)
{
    const bool axial = strcmp(a->method, "fserenet") == 0;
    if (!a->model)
        return slfm_fail("--method %s needs --model M.safetensors", a->method);
    if (!!a->psf == !!a->centroids)
        return slfm_fail("give exactly one of --psf psf.tif and --centroids c.json");
    if (axial && a->bf16)
        return slfm_fail("--bf16 applies to --method serenet (F-SeReNet runs float32)");
    if (axial && (a->patch || a->overlap))
        return slfm_fail("--method fserenet runs the whole volume in one pass: --patch and --overlap do not apply");
    slfm_fserenet fnet;
    memset(&fnet, 0, sizeof fnet);
    slfm_serenet net;
    if (axial) {
        if (slfm_fserenet_load(a->model, &fnet) != 0)
            return -1;
        net = fnet.base; /* the metadata and views; fnet owns the memory */
    } else if (slfm_serenet_load(a->model, &net) != 0) {
        return -1;
    }
    int rc = -1;
    slfm_centroids *c = NULL;
    float *views = NULL, *shift = NULL, *vol = NULL;
    char *meta_text = NULL;
    slfm_predao *pd = NULL;
    if (a->bf16 && slfm_serenet_set_bf16(&net, true) != 0) {
        slfm_error_prefix("--bf16");
        goto done;
    }
    if (!net.trained && !a->allow_untrained) {
        slfm_fail("%s: the model is not marked as trained (metadata 'trained' is not 'true'), so its output "
                  "is not a reconstruction; --allow-untrained runs it anyway (tests)", a->model);
        goto done;
    }
    if (!net.trained)
        fprintf(stderr, "slfm recon: warning: %s is an untrained model; the output is NOT a reconstruction\n", a->model);
    const char *table = a->centroids ? a->centroids : a->psf;
    if (a->centroids) {
        if (slfm_centroids_load(a->centroids, &c) != 0)
            goto done;
    } else {
        slfm_psf *psf;
        if (slfm_psf_load(a->psf, &psf) != 0)
            goto done;
        rc = slfm_centroids_from_psf(psf, &c);
        slfm_psf_free(psf);
        if (rc != 0) {
            rc = -1;
            goto done;
        }
        rc = -1;
    }
    if (match_shifts(&net, c, table, &shift) != 0)
        goto done;
    int vh, vw;
    if (read_views(a->input, &net, &views, &vh, &vw) != 0)
        goto done;
    /* preDAO first: the depth extent and the network see the corrected views. */
    if (a->predao && apply_predao(a, &net, c, views, vh, vw, &pd) != 0)
        goto done;
    slfm_serenet_options opt;
    slfm_serenet_options_default(&opt);
    opt.patch = a->patch;
    opt.overlap = a->overlap;
    opt.depth_margin = a->depth_margin;
    /* Model only what the scene needs: its occupied depths (plus the receptive field) and its non-empty
     * tiles; --full-depth and --no-skip-tiles turn either off. F-SeReNet's U-Net sees the whole volume in
     * one pass, so it models everything. */
    recon_skips skips = {.depth_skip = !a->full_depth && !axial};
    if (a->full_depth || axial) {
        slfm_depth_extent_full(c->ndepths, &skips.extent);
    } else {
        slfm_view *angles = malloc(sizeof(slfm_view) * (size_t)net.nviews);
        if (!angles) {
            slfm_fail("out of memory");
            goto done;
        }
        const int half = net.nnum / 2;
        for (int k = 0; k < net.nviews; k++) {
            const int idx = net.view_index[0] >= 0 ? net.view_index[k] : c->views[k].index;
            angles[k] = (slfm_view){.u = idx / net.nnum - half, .v = idx % net.nnum - half, .index = idx};
        }
        const int erc = slfm_depth_extent_estimate(views, angles, net.nviews, vh, vw, shift, c->ndepths, NULL,
                                                   &skips.extent, NULL);
        free(angles);
        if (erc != 0) {
            slfm_error_prefix("%s: occupied depths", a->input);
            goto done;
        }
    }
    if (!a->no_skip_tiles && !axial)
        skips.empty_level = slfm_serenet_noise_floor(views, net.nviews, vh, vw, 0);
    opt.empty_level = skips.empty_level;
    opt.work = &skips.work;
    cli_progress prog;
    cli_progress_init(&prog, "serenet");
    slfm_progress hook = {a->quiet ? NULL : cli_progress_hook, &prog};
    int oh, ow;
    int rrc;
    if (axial) {
        rrc = slfm_fserenet_reconstruct(&fnet, views, vh, vw, shift, c->ndepths, a->depth_margin, &vol, &oh, &ow);
        skips.net_first = 0;
        skips.net_count = c->ndepths;
    } else {
        rrc = slfm_serenet_reconstruct_depths(&net, views, vh, vw, shift, c->ndepths, skips.extent.first,
                                              skips.extent.count, &opt, &hook, &vol, &oh, &ow, &skips.net_first,
                                              &skips.net_count);
    }
    if (rrc != 0) {
        slfm_error_prefix("%s", a->input);
        goto done;
    }
    if (!a->quiet)
        cli_progress_finish(&prog);
    json_t *meta = volume_metadata(a, &net, c, &skips, pd);
    meta_text = slfm_json_dump(meta);
    json_decref(meta);
    const double z_step = c->ndepths > 1 ? fabs(c->z_um[1] - c->z_um[0]) : 0;
    const slfm_volume_write_options wo = {
        .format = strcmp(a->format, "imagej") == 0 ? SLFM_VOLUME_IMAGEJ : SLFM_VOLUME_OME_TIFF,
        .type = a->uint16 ? SLFM_PIXEL_U16 : SLFM_PIXEL_F32,
        .voxel_um = {c->volume_pixel_um, c->volume_pixel_um, z_step},
        .metadata_json = meta_text,
        .name = "slfm serenet"};
    if (!meta_text || slfm_volume_write(a->output, vol, c->ndepths, oh, ow, &wo) != 0) {
        slfm_error_prefix("%s", a->output);
        goto done;
    }
    if (!a->quiet) {
        if (axial)
            fprintf(stderr, "slfm recon: %s: %d x %d x %d volume (fserenet, every plane modelled)\n", a->output,
                    c->ndepths, oh, ow);
        else
            fprintf(stderr, "slfm recon: %s: %d x %d x %d volume (serenet; modelled %d planes, network over %d, %d of %d "
                    "tiles skipped, %.0f%% of the full work)\n", a->output, c->ndepths, oh, ow, skips.extent.count,
                    skips.net_count, skips.work.patches_skipped, skips.work.patches,
                    skips.work.macs_full > 0 ? 100.0 * skips.work.macs_done / skips.work.macs_full : 0.0);
    }
    rc = 0;
done:
    free(meta_text);
    slfm_predao_free(pd);
    free(vol);
    free(views);
    free(shift);
    slfm_centroids_free(c);
    if (axial)
        slfm_fserenet_free(&fnet);
    else
        slfm_serenet_free(&net);
    return rc;
}

int cmd_recon(int argc, char **argv)
{
    /* --method rl has its own options and runner (daemon/cmd_recon_rl.c). */
    for (int i = 1; i < argc; i++)
        if (((strcmp(argv[i], "--method") == 0 || strcmp(argv[i], "-m") == 0) && i + 1 < argc &&
             strcmp(argv[i + 1], "rl") == 0) ||
            strcmp(argv[i], "--method=rl") == 0)
            return cmd_recon_rl(argc, argv);
    recon_args a = {.method = NULL, .format = "ome", .depth_margin = SLFM_SERENET_DEPTH_MARGIN_DEFAULT};
    cli_option options[] = {
        {"method", 'm', CLI_STRING, &a.method, "reconstruction method: serenet, fserenet, or rl (slfm recon --method rl --help)",
         false},
        {"model", 0, CLI_STRING, &a.model, "serenet: model file (safetensors, see docs/serenet.md)", false},
        {"psf", 0, CLI_STRING, &a.psf, "serenet: PSF file (psf.tif) whose centroid table to use", false},
        {"centroids", 0, CLI_STRING, &a.centroids, "serenet: centroid table c.json", false},
        {"predao", 0, CLI_FLAG, &a.predao, "serenet: preDAO on the views before the network (recon/predao.h)", false},
        {"predao-shifts", 0, CLI_STRING, &a.predao_shifts, "serenet: write the preDAO shifts as JSON", false},
        {"patch", 0, CLI_INT, &a.patch, "serenet: patch side in measurement pixels (0: automatic)", false},
        {"overlap", 0, CLI_INT, &a.overlap, "serenet: patch overlap in measurement pixels (0: automatic)", false},
        {"depth-margin", 0, CLI_INT, &a.depth_margin,
         "serenet, fserenet: planes also computed beyond each end of the depth range and cropped (default 6; 0: the "
         "published network, with a false sheet at the end planes, docs/serenet.md)", false},
        {"full-depth", 0, CLI_FLAG, &a.full_depth,
         "serenet: model every depth (default: only the occupied depths found in the views, plus margins)", false},
        {"no-skip-tiles", 0, CLI_FLAG, &a.no_skip_tiles,
         "serenet: compute every patch (default: patches below the noise floor are written as background)", false},
        {"bf16", 0, CLI_FLAG, &a.bf16,
         "serenet: bfloat16 convolutions (AVX-512 BF16 CPUs; faster, accuracy in docs/serenet.md)", false},
        {"allow-untrained", 0, CLI_FLAG, &a.allow_untrained, "run a model not marked trained (tests only)", false},
        {"threads", 0, CLI_INT, &a.threads, "worker threads (0: all cores)", false},
        {"quiet", 'q', CLI_FLAG, &a.quiet, "no progress output", false},
        {"format", 0, CLI_STRING, &a.format, "ome (default) or imagej", false},
        {"uint16", 0, CLI_FLAG, &a.uint16, "store uint16 (scaled, calibration in the metadata) instead of float32", false},
        {"output", 'o', CLI_STRING, &a.output, "output volume: OME-TIFF (ZYX, voxel sizes, the method's metadata)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "recon",
                     .usage = "--method serenet --model M.safetensors --psf psf.tif|--centroids c.json [--predao] "
                              "[--patch N --overlap K] [--full-depth] [--no-skip-tiles] [--bf16] [--format ome|imagej] [--uint16] views.tif "
                              "-o vol.ome.tif",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    a.input = spec.positional[0];
    if (!a.output) {
        fprintf(stderr, "slfm recon: missing -o OUTPUT\n");
        return 2;
    }
    if (!a.method) {
        fprintf(stderr, "slfm recon: missing --method (serenet)\n");
        return 2;
    }
    if (strcmp(a.format, "ome") != 0 && strcmp(a.format, "imagej") != 0) {
        fprintf(stderr, "slfm recon: --format '%s': expected ome or imagej\n", a.format);
        return 2;
    }
    if (a.predao_shifts && !a.predao) {
        fprintf(stderr, "slfm recon: --predao-shifts needs --predao\n");
        return 2;
    }
    if (a.patch < 0 || a.overlap < 0 || a.threads < 0) {
        fprintf(stderr, "slfm recon: --patch, --overlap and --threads must not be negative\n");
        return 2;
    }
    if (a.depth_margin < 0 || a.depth_margin > 1000) {
        fprintf(stderr, "slfm recon: --depth-margin %d: must be in [0, 1000] planes\n", a.depth_margin);
        return 2;
    }
    if (a.threads > 0)
        omp_set_num_threads(a.threads);
    if (strcmp(a.method, "serenet") == 0 || strcmp(a.method, "fserenet") == 0) {
        if (run_serenet(&a) != 0)
            return cli_fail("recon", NULL);
        return 0;
    }
    fprintf(stderr, "slfm recon: unknown --method '%s' (serenet, fserenet, rl)\n", a.method);
    return 2;
}
