/* slfm metrics: quality of a volume against a reference (RMSE, PSNR, SSIM, MS-SSIM) and, with --beads,
 * its bead FWHM; one JSON object on stdout. Definitions: docs/metrics.md. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/ome_tiff.h"

#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int parse_voxel(const char *text, double v[3])
{
    char *end;
    const char *p = text;
    for (int a = 0; a < 3; a++) {
        v[a] = strtod(p, &end);
        if (end == p || !isfinite(v[a]) || !(v[a] > 0))
            return slfm_fail("--voxel-um '%s': expected three positive sizes X,Y,Z in µm", text);
        p = end;
        if (a < 2) {
            if (*p != ',')
                return slfm_fail("--voxel-um '%s': expected three positive sizes X,Y,Z in µm", text);
            p++;
        }
    }
    if (*p)
        return slfm_fail("--voxel-um '%s': trailing characters", text);
    return 0;
}

/* Crops v to d x h x w around its centre (sizes never grow). The margins must be even. */
static int crop_center(slfm_volume *v, int d, int h, int w, const char *name)
{
    const int want[3] = {d, h, w}, have[3] = {v->depth, v->height, v->width};
    static const char *const axis[3] = {"depth", "height", "width"};
    int off[3];
    for (int a = 0; a < 3; a++) {
        int diff = have[a] - want[a];
        if (diff % 2)
            return slfm_fail("%s: --crop center: %s %d vs %d differ by an odd number", name, axis[a], have[a],
                             want[a]);
        off[a] = diff / 2;
    }
    if (off[0] == 0 && off[1] == 0 && off[2] == 0)
        return 0;
    float *out = malloc(sizeof(float) * (size_t)d * h * w);
    if (!out)
        return slfm_fail("%s: out of memory for the crop", name);
    for (int z = 0; z < d; z++)
        for (int y = 0; y < h; y++)
            memcpy(out + ((size_t)z * h + y) * w,
                   v->data + ((size_t)(z + off[0]) * v->height + (y + off[1])) * v->width + off[2],
                   sizeof(float) * (size_t)w);
    free(v->data);
    v->data = out;
    v->depth = d, v->height = h, v->width = w;
    return 0;
}

static int min_int(int a, int b) { return a < b ? a : b; }

static json_t *real_or_null(double v, bool valid) { return valid && isfinite(v) ? json_real(v) : json_null(); }

int cmd_metrics(int argc, char **argv)
{
    const char *reference = NULL, *voxel = NULL, *crop = "none", *window = "auto";
    bool beads = false;
    double data_range = 0, bead_threshold = 0;
    int bead_window = 0, info_blocks = 0;
    double seconds = 0;
    cli_option options[] = {
        {"reference", 'r', CLI_STRING, &reference, "ground-truth volume (TIFF / OME-TIFF / ImageJ), required", false},
        {"voxel-um", 0, CLI_STRING, &voxel, "voxel size X,Y,Z in µm (default: from the files)", false},
        {"beads", 0, CLI_FLAG, &beads, "also measure bead FWHM (lateral, axial) in the volume", false},
        {"crop", 0, CLI_STRING, &crop, "none (shapes must match) or center (crop the larger to the smaller)", false},
        {"data-range", 0, CLI_DOUBLE, &data_range, "R of PSNR and SSIM (default: max of the reference)", false},
        {"ssim-window", 0, CLI_STRING, &window, "auto (3D when depth >= 11), 2d (per plane) or 3d", false},
        {"bead-threshold", 0, CLI_DOUBLE, &bead_threshold, "relative bead threshold in (0,1) (default 0.3)", false},
        {"bead-window", 0, CLI_INT, &bead_window, "profile half-window in voxels (default 8)", false},
        {"info-blocks", 0, CLI_INT, &info_blocks,
         "information content over N axial blocks from bead FWHM (implies --beads)", false},
        {"seconds", 0, CLI_DOUBLE, &seconds, "reconstruction time per volume: adds information per second", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "metrics",
                     .usage = "--reference gt.tif vol.ome.tif [--voxel-um X,Y,Z] [--beads] [--crop center] "
                              "[--info-blocks N [--seconds T]]",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!reference) {
        fprintf(stderr, "slfm metrics: --reference is required\nusage: slfm metrics %s (see --help)\n", spec.usage);
        return 2;
    }
    slfm_ssim_options sopt = {.data_range = data_range};
    if (strcmp(window, "auto") == 0)
        sopt.window = SLFM_SSIM_WINDOW_AUTO;
    else if (strcmp(window, "2d") == 0)
        sopt.window = SLFM_SSIM_WINDOW_2D;
    else if (strcmp(window, "3d") == 0)
        sopt.window = SLFM_SSIM_WINDOW_3D;
    else {
        fprintf(stderr, "slfm metrics: --ssim-window '%s': expected auto, 2d or 3d\n", window);
        return 2;
    }
    if (strcmp(crop, "none") != 0 && strcmp(crop, "center") != 0) {
        fprintf(stderr, "slfm metrics: --crop '%s': expected none or center\n", crop);
        return 2;
    }
    if (cli_option_seen(&spec, "data-range") && !(data_range > 0)) {
        fprintf(stderr, "slfm metrics: --data-range %g: must be positive\n", data_range);
        return 2;
    }
    if (cli_option_seen(&spec, "bead-threshold") && !(bead_threshold > 0 && bead_threshold < 1)) {
        fprintf(stderr, "slfm metrics: --bead-threshold %g: must be in (0, 1)\n", bead_threshold);
        return 2;
    }
    if (cli_option_seen(&spec, "info-blocks")) {
        if (info_blocks < 1 || info_blocks > SLFM_INFO_MAX_BLOCKS) {
            fprintf(stderr, "slfm metrics: --info-blocks %d: expected 1..%d\n", info_blocks, SLFM_INFO_MAX_BLOCKS);
            return 2;
        }
        beads = true;
    }
    if (cli_option_seen(&spec, "seconds") && (!(seconds > 0) || !info_blocks)) {
        fprintf(stderr, "slfm metrics: --seconds needs a positive time and --info-blocks\n");
        return 2;
    }
    double voxel_um[3] = {0, 0, 0};
    if (voxel && parse_voxel(voxel, voxel_um) != 0)
        return cli_fail("metrics", NULL);

    const char *path = spec.positional[0];
    slfm_volume ref, vol;
    if (slfm_volume_read(reference, 0, &ref) != 0)
        return cli_fail("metrics", NULL);
    if (slfm_volume_read(path, 0, &vol) != 0) {
        slfm_volume_free(&ref);
        return cli_fail("metrics", NULL);
    }
    rc = 1;
    json_t *out = json_object();
    const int ref_shape[3] = {ref.depth, ref.height, ref.width}, vol_shape[3] = {vol.depth, vol.height, vol.width};
    bool cropped = false;
    if (strcmp(crop, "center") == 0) {
        int d = min_int(ref.depth, vol.depth), h = min_int(ref.height, vol.height), w = min_int(ref.width, vol.width);
        cropped = d != ref.depth || d != vol.depth || h != ref.height || h != vol.height || w != ref.width ||
                  w != vol.width;
        if (crop_center(&ref, d, h, w, reference) != 0 || crop_center(&vol, d, h, w, path) != 0)
            goto fail;
    }
    if (slfm_metrics_check_shapes(ref.depth, ref.height, ref.width, vol.depth, vol.height, vol.width,
                                  "reference vs volume") != 0) {
        slfm_error_prefix("%s vs %s%s", reference, path, strcmp(crop, "none") == 0 ? " (see --crop center)" : "");
        goto fail;
    }
    /* Voxel sizes: the option, else the volume's file, else the reference's. */
    const char *voxel_source = voxel ? "option" : "unknown";
    if (!voxel) {
        const slfm_volume *src[2] = {&vol, &ref};
        static const char *const names[2] = {"volume", "reference"};
        for (int s = 0; s < 2 && voxel_um[0] == 0; s++)
            if (src[s]->voxel_um[0] > 0 && src[s]->voxel_um[1] > 0) {
                for (int a = 0; a < 3; a++)
                    voxel_um[a] = src[s]->voxel_um[a];
                voxel_source = names[s];
            }
        for (int a = 0; a < 3; a++)
            if (vol.voxel_um[a] > 0 && ref.voxel_um[a] > 0 &&
                fabs(vol.voxel_um[a] - ref.voxel_um[a]) > 1e-4 * ref.voxel_um[a])
                slfm_warn("metrics: voxel size %c differs: %g µm in %s, %g µm in %s", "xyz"[a], vol.voxel_um[a],
                          path, ref.voxel_um[a], reference);
    }
    const size_t n = (size_t)ref.depth * ref.height * ref.width;
    double rmse = 0, psnr = 0;
    slfm_ssim_result s;
    slfm_ms_ssim_result ms;
    if (slfm_rmse(ref.data, vol.data, n, &rmse) != 0 || slfm_psnr(ref.data, vol.data, n, data_range, &psnr) != 0 ||
        slfm_ssim(ref.data, vol.data, ref.depth, ref.height, ref.width, &sopt, &s) != 0 ||
        slfm_ms_ssim(ref.data, vol.data, ref.depth, ref.height, ref.width, &sopt, &ms) != 0) {
        slfm_error_prefix("%s vs %s", reference, path);
        goto fail;
    }
    json_object_set_new(out, "rmse", json_real(rmse));
    json_object_set_new(out, "psnr", json_real(psnr));
    json_object_set_new(out, "ssim", json_real(s.ssim));
    json_object_set_new(out, "ms_ssim", json_real(ms.ms_ssim));
    json_object_set_new(out, "ssim_window", json_string(s.window_dims == 3 ? "3d" : "2d"));
    json_object_set_new(out, "ms_ssim_scales", json_integer(ms.scales));
    json_object_set_new(out, "data_range", json_real(s.data_range));
    json_object_set_new(out, "shape", json_pack("[iii]", ref.depth, ref.height, ref.width));
    if (cropped) {
        json_object_set_new(out, "reference_shape", json_pack("[iii]", ref_shape[0], ref_shape[1], ref_shape[2]));
        json_object_set_new(out, "volume_shape", json_pack("[iii]", vol_shape[0], vol_shape[1], vol_shape[2]));
    }
    json_object_set_new(out, "voxel_um", voxel_um[0] > 0 ? json_pack("[fff]", voxel_um[0], voxel_um[1], voxel_um[2])
                                                        : json_null());
    json_object_set_new(out, "voxel_source", json_string(voxel_source));
    if (beads) {
        if (!(voxel_um[0] > 0 && voxel_um[1] > 0 && (voxel_um[2] > 0 || vol.depth == 1))) {
            slfm_fail("%s: voxel size unknown (the files do not say): pass --voxel-um X,Y,Z", path);
            goto fail;
        }
        slfm_bead_options bopt = {.voxel_um = {voxel_um[0], voxel_um[1], voxel_um[2] > 0 ? voxel_um[2] : 1},
                                  .threshold_rel = bead_threshold, .half_window_xy = bead_window,
                                  .half_window_z = bead_window,
                                  .max_half_window = bead_window > 24 ? bead_window : 0};
        slfm_bead_result br;
        if (slfm_bead_fwhm(vol.data, vol.depth, vol.height, vol.width, &bopt, &br) != 0) {
            slfm_error_prefix("%s", path);
            goto fail;
        }
        bool any = br.beads_used > 0;
        json_object_set_new(out, "fwhm_lateral_um", real_or_null(br.fwhm_lateral_um, any));
        json_object_set_new(out, "fwhm_axial_um", real_or_null(br.fwhm_axial_um, any && br.fwhm_axial_um > 0));
        json_object_set_new(out, "fwhm_x_um", real_or_null(br.fwhm_x_um, any));
        json_object_set_new(out, "fwhm_y_um", real_or_null(br.fwhm_y_um, any));
        json_object_set_new(out, "beads", json_integer(br.beads_used));
        json_object_set_new(out, "bead_candidates", json_integer(br.candidates));
        json_object_set_new(out, "bead_threshold", json_real(br.threshold));
        slfm_bead_result_free(&br);
        if (info_blocks) {
            slfm_information_result info;
            if (slfm_information_content(vol.data, vol.depth, vol.height, vol.width, &bopt, info_blocks, &info) != 0) {
                slfm_error_prefix("%s", path);
                goto fail;
            }
            json_t *blocks = json_array();
            for (int b = 0; b < info.blocks; b++)
                json_array_append_new(blocks, json_pack("{s:i,s:i,s:i,s:o,s:o}", "z_first", info.z_first[b],
                                                        "z_count", info.z_count[b], "beads", info.beads[b],
                                                        "r_xy_um", real_or_null(info.r_xy_um[b], info.beads[b] > 0),
                                                        "r_z_um", real_or_null(info.r_z_um[b], info.beads[b] > 0)));
            json_object_set_new(out, "information_content", json_real(info.content));
            json_object_set_new(out, "information_blocks", blocks);
            json_object_set_new(out, "information_blocks_unmeasured", json_integer(info.blocks_unmeasured));
            if (seconds > 0) {
                double tp = 0;
                if (slfm_information_throughput(&info, seconds, &tp) != 0)
                    goto fail;
                json_object_set_new(out, "information_per_second", json_real(tp));
            }
        }
    }
    char *text = json_dumps(out, JSON_COMPACT | JSON_REAL_PRECISION(10));
    if (!text) {
        slfm_fail("out of memory");
        goto fail;
    }
    printf("%s\n", text);
    free(text);
    rc = 0;
fail:
    if (rc)
        cli_fail("metrics", NULL);
    json_decref(out);
    slfm_volume_free(&ref);
    slfm_volume_free(&vol);
    return rc;
}
