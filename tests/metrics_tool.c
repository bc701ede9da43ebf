/* Test helper for the Python cross-checks (tests/py/test_metrics_skimage.py, test_ome_tiff_tifffile.py):
 *   metrics_tool metrics REF.tif TEST.tif auto|2d|3d RANGE   -> JSON: rmse, psnr, ssim, cs, ms_ssim, ...
 *   metrics_tool beads VOL.tif VX VY VZ                       -> JSON: bead FWHM medians and counts
 *   metrics_tool write-volume IN.tif OUT ome|imagej f32|u16 VX VY VZ BIGTIFF META_JSON|-
 *   metrics_tool read-volume IN OUT.tif                       -> JSON: shape, voxel sizes, metadata;
 *                                                                OUT.tif gets the float32 pixels
 *   metrics_tool write-pattern OUT DEPTH HEIGHT WIDTH          an OME-TIFF float32 volume (defaults: no
 *                                                                forced BigTIFF, no compression) whose
 *                                                                voxel (z, y, x) is (7z + 3y + x) mod 65521
 *                                                                (exact in float32), for the BigTIFF test
 * Errors print slfm_error() and exit 1. */
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/ome_tiff.h"
#include "recon/tiff_io.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int fail(void)
{
    fprintf(stderr, "error: %s\n", slfm_error());
    return 1;
}

static int read_stack(const char *path, float **data, slfm_tiff_info *info)
{
    return slfm_tiff_read_f32(path, 0, data, info);
}

static int cmd_metrics(char **argv)
{
    float *x = NULL, *y = NULL;
    slfm_tiff_info ix, iy;
    if (read_stack(argv[0], &x, &ix) != 0)
        return fail();
    if (read_stack(argv[1], &y, &iy) != 0) {
        free(x);
        slfm_tiff_info_free(&ix);
        return fail();
    }
    int rc = 1;
    slfm_ssim_options opt = {.data_range = atof(argv[3])};
    opt.window = strcmp(argv[2], "2d") == 0 ? SLFM_SSIM_WINDOW_2D
                 : strcmp(argv[2], "3d") == 0 ? SLFM_SSIM_WINDOW_3D
                                              : SLFM_SSIM_WINDOW_AUTO;
    size_t n = (size_t)ix.pages * ix.height * ix.width;
    double rmse, psnr;
    slfm_ssim_result s;
    slfm_ms_ssim_result ms;
    if (slfm_metrics_check_shapes(ix.pages, ix.height, ix.width, iy.pages, iy.height, iy.width, "inputs") != 0 ||
        slfm_rmse(x, y, n, &rmse) != 0 || slfm_psnr(x, y, n, opt.data_range, &psnr) != 0 ||
        slfm_ssim(x, y, ix.pages, ix.height, ix.width, &opt, &s) != 0 ||
        slfm_ms_ssim(x, y, ix.pages, ix.height, ix.width, &opt, &ms) != 0) {
        fail();
        goto out;
    }
    printf("{\"rmse\": %.17g, \"psnr\": %.17g, \"ssim\": %.17g, \"cs\": %.17g, \"window_dims\": %d, "
           "\"data_range\": %.17g, \"ms_ssim\": %.17g, \"scales\": %d, \"ms_window_dims\": %d, \"scale_ssim\": [",
           rmse, psnr, s.ssim, s.cs, s.window_dims, s.data_range, ms.ms_ssim, ms.scales, ms.window_dims);
    for (int i = 0; i < ms.scales; i++)
        printf("%s%.17g", i ? ", " : "", ms.ssim[i]);
    printf("], \"scale_cs\": [");
    for (int i = 0; i < ms.scales; i++)
        printf("%s%.17g", i ? ", " : "", ms.cs[i]);
    printf("], \"scale_shapes\": [");
    for (int i = 0; i < ms.scales; i++)
        printf("%s[%d, %d, %d]", i ? ", " : "", ms.depth[i], ms.height[i], ms.width[i]);
    printf("]}\n");
    rc = 0;
out:
    free(x);
    free(y);
    slfm_tiff_info_free(&ix);
    slfm_tiff_info_free(&iy);
    return rc;
}

static int cmd_beads(char **argv)
{
    float *v = NULL;
    slfm_tiff_info info;
    if (read_stack(argv[0], &v, &info) != 0)
        return fail();
    slfm_bead_options opt = {.voxel_um = {atof(argv[1]), atof(argv[2]), atof(argv[3])}};
    slfm_bead_result r;
    int rc = slfm_bead_fwhm(v, info.pages, info.height, info.width, &opt, &r);
    free(v);
    slfm_tiff_info_free(&info);
    if (rc != 0)
        return fail();
    printf("{\"candidates\": %d, \"beads\": %d, \"fwhm_x_um\": %.17g, \"fwhm_y_um\": %.17g, \"fwhm_z_um\": %.17g, "
           "\"fwhm_lateral_um\": %.17g, \"fwhm_axial_um\": %.17g}\n",
           r.candidates, r.beads_used, r.fwhm_x_um, r.fwhm_y_um, r.fwhm_z_um, r.fwhm_lateral_um, r.fwhm_axial_um);
    slfm_bead_result_free(&r);
    return 0;
}

static int cmd_write_volume(char **argv)
{
    float *v = NULL;
    slfm_tiff_info info;
    if (read_stack(argv[0], &v, &info) != 0)
        return fail();
    slfm_volume_write_options opt = {
        .format = strcmp(argv[2], "imagej") == 0 ? SLFM_VOLUME_IMAGEJ : SLFM_VOLUME_OME_TIFF,
        .type = strcmp(argv[3], "u16") == 0 ? SLFM_PIXEL_U16 : SLFM_PIXEL_F32,
        .voxel_um = {atof(argv[4]), atof(argv[5]), atof(argv[6])},
        .bigtiff = atoi(argv[7]) != 0,
        .metadata_json = strcmp(argv[8], "-") == 0 ? NULL : argv[8],
        .name = "test volume",
    };
    int rc = slfm_volume_write(argv[1], v, info.pages, info.height, info.width, &opt);
    free(v);
    slfm_tiff_info_free(&info);
    return rc ? fail() : 0;
}

static int cmd_read_volume(char **argv)
{
    slfm_volume vol;
    if (slfm_volume_read(argv[0], 0, &vol) != 0)
        return fail();
    slfm_tiff_write_options t = {.type = SLFM_PIXEL_F32};
    if (slfm_tiff_write(argv[1], vol.data, vol.depth, vol.height, vol.width, &t) != 0) {
        slfm_volume_free(&vol);
        return fail();
    }
    static const char *const kinds[] = {"tiff", "ome", "imagej"};
    printf("{\"shape\": [%d, %d, %d], \"voxel_um\": [%.17g, %.17g, %.17g], \"kind\": \"%s\", \"scaled\": %s, "
           "\"scale\": %.17g, \"offset\": %.17g, \"metadata\": %s}\n",
           vol.depth, vol.height, vol.width, vol.voxel_um[0], vol.voxel_um[1], vol.voxel_um[2], kinds[vol.kind],
           vol.scaled ? "true" : "false", vol.scale, vol.offset, vol.metadata_json ? vol.metadata_json : "null");
    slfm_volume_free(&vol);
    return 0;
}

static int cmd_write_pattern(char **argv)
{
    const int d = atoi(argv[1]), h = atoi(argv[2]), w = atoi(argv[3]);
    if (d < 1 || h < 1 || w < 1) {
        fprintf(stderr, "error: write-pattern: DEPTH, HEIGHT and WIDTH must be positive\n");
        return 2;
    }
    const size_t plane = (size_t)h * w;
    float *v = malloc(sizeof(float) * plane * d);
    if (!v) {
        fprintf(stderr, "error: write-pattern: out of memory for %d x %d x %d floats\n", d, h, w);
        return 1;
    }
#pragma omp parallel for schedule(static)
    for (int z = 0; z < d; z++)
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++)
                v[(size_t)z * plane + (size_t)y * w + x] = (float)(((long long)7 * z + 3LL * y + x) % 65521);
    const slfm_volume_write_options opt = {.format = SLFM_VOLUME_OME_TIFF, .type = SLFM_PIXEL_F32,
                                           .voxel_um = {0.1221, 0.1221, 0.2}, .metadata_json = "{\"method\":\"test\"}",
                                           .name = "bigtiff test volume"};
    const int rc = slfm_volume_write(argv[0], v, d, h, w, &opt);
    free(v);
    return rc ? fail() : 0;
}

int main(int argc, char **argv)
{
    if (argc >= 6 && strcmp(argv[1], "write-pattern") == 0)
        return cmd_write_pattern(argv + 2);
    if (argc >= 6 && strcmp(argv[1], "metrics") == 0)
        return cmd_metrics(argv + 2);
    if (argc >= 6 && strcmp(argv[1], "beads") == 0)
        return cmd_beads(argv + 2);
    if (argc >= 11 && strcmp(argv[1], "write-volume") == 0)
        return cmd_write_volume(argv + 2);
    if (argc >= 4 && strcmp(argv[1], "read-volume") == 0)
        return cmd_read_volume(argv + 2);
    fprintf(stderr, "usage: %s metrics|beads|write-volume|read-volume|write-pattern ... (see the source)\n", argv[0]);
    return 2;
}
