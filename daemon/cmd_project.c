/* slfm project: forward-project a volume through a PSF file's angular PSFs onto the measurement grid.
 *
 *   slfm project --psf psf.tif VOLUME.tif -o views.tif [--views all|N] [--size N] [--cache-mb M] [--threads T]
 *
 * VOLUME.tif: [D][H][W] on the volume grid, D = the PSF's depth count (page d = psf depth d, z ascending).
 * views.tif: float32, one page per selected view in the PSF's view order (the spiral channel order of
 * recon/views.h: page k is psf view k, listed in the metadata's "views"), each mh x mw with
 * mh = round(H * scan / nnum), mw = round(W * scan / nnum), or N x N with --size N; the bilinear resize
 * (align_corners=False) of recon/projector.h. --views N keeps the first N views of that order.
 */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/optics.h"
#include "recon/projector.h"
#include "recon/psf.h"
#include "recon/tiff_io.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int parse_views(const char *s, int available, int *out)
{
    if (strcmp(s, "all") == 0) {
        *out = available;
        return 0;
    }
    char *end;
    long n = strtol(s, &end, 10);
    if (end == s || *end || n < 1 || n > available)
        return slfm_fail("--views '%s': expected 'all' or a count 1..%d (the psf's views)", s, available);
    *out = (int)n;
    return 0;
}

static char *views_metadata(const slfm_psf *psf, int nviews, const char *psf_path, const char *volume_path,
                            int mh, int mw)
{
    json_t *meta = json_object(), *list = json_array();
    for (int a = 0; a < nviews; a++) {
        json_t *v = json_object();
        json_object_set_new(v, "u", json_integer(psf->views[a].u));
        json_object_set_new(v, "v", json_integer(psf->views[a].v));
        json_object_set_new(v, "index", json_integer(psf->views[a].index));
        json_array_append_new(list, v);
    }
    char *optics = slfm_optics_to_json(&psf->optics);
    json_t *oj = optics ? json_loads(optics, 0, NULL) : NULL;
    free(optics);
    json_object_set_new(meta, "kind", json_string("slfm-views"));
    json_object_set_new(meta, "layout", json_string("page k = views[k] (the psf's view order); bilinear resize "
                                                    "(align_corners=False) of the volume-grid projection"));
    json_object_set_new(meta, "views", list);
    json_object_set_new(meta, "optics", oj ? oj : json_null());
    json_object_set_new(meta, "height", json_integer(mh));
    json_object_set_new(meta, "width", json_integer(mw));
    json_object_set_new(meta, "psf", json_string(psf_path));
    json_object_set_new(meta, "source", json_string(volume_path));
    char *text = slfm_json_dump(meta);
    json_decref(meta);
    return text;
}

int cmd_project(int argc, char **argv)
{
    const char *psf_path = NULL, *out_path = NULL, *views_arg = "all";
    int size = 0, cache_mb = 0, threads = 0;
    cli_option options[] = {
        {"psf", 0, CLI_STRING, &psf_path, "PSF file (slfm psf)", false},
        {"output", 'o', CLI_STRING, &out_path, "output views TIFF, one page per view in the psf's view order", false},
        {"views", 0, CLI_STRING, &views_arg, "all (default) or N: the first N views of the psf's order", false},
        {"size", 0, CLI_INT, &size, "measurement grid N x N (default round(H * scan / nnum) x round(W * scan / nnum))",
         false},
        {"cache-mb", 0, CLI_INT, &cache_mb, "OTF cache bound in MiB (default 1024)", false},
        {"threads", 0, CLI_INT, &threads, "threads (default: OpenMP's)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "project",
                     .usage = "--psf psf.tif VOLUME.tif -o views.tif [--views all|N] [--size N]",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!psf_path || !out_path) {
        fprintf(stderr, "slfm project: %s is required\nusage: slfm project %s\n", !psf_path ? "--psf" : "-o",
                spec.usage);
        return 2;
    }
    if (size < 0 || size > 65536 || cache_mb < 0 || threads < 0) {
        fprintf(stderr, "slfm project: --size, --cache-mb and --threads must be >= 0 (and --size <= 65536)\n");
        return 2;
    }
    const char *volume_path = spec.positional[0];
    slfm_psf *psf = NULL;
    slfm_projector *proj = NULL;
    float *volume = NULL, *views = NULL;
    int *list = NULL;
    char *desc = NULL;
    slfm_tiff_info info = {0};
    int status = 1;
    if (slfm_psf_load(psf_path, &psf) != 0)
        goto done;
    int nviews = 0;
    if (parse_views(views_arg, psf->nviews, &nviews) != 0)
        goto done;
    if (slfm_tiff_read_f32(volume_path, 0, &volume, &info) != 0)
        goto done;
    if (info.pages != psf->ndepths) {
        slfm_fail("%s: %d pages, but the psf %s has %d depths (one page per depth)", volume_path, info.pages,
                  psf_path, psf->ndepths);
        goto done;
    }
    const double ratio = (double)psf->optics.scan / psf->optics.nnum;
    const int mh = size ? size : (int)lround(info.height * ratio), mw = size ? size : (int)lround(info.width * ratio);
    if (mh < 1 || mw < 1) {
        slfm_fail("%s: a %d x %d volume has no measurement grid (%d x %d)", volume_path, info.height, info.width, mh,
                  mw);
        goto done;
    }
    slfm_projector_options po = {.height = info.height, .width = info.width, .mheight = mh, .mwidth = mw,
                                 .otf_cache_bytes = (size_t)cache_mb << 20, .threads = threads,
                                 .plan_by_estimate = 1 /* views are data: the same bytes in every process */};
    if (slfm_projector_create(psf, &po, &proj) != 0)
        goto done;
    list = malloc(sizeof(int) * (size_t)nviews);
    views = malloc(sizeof(float) * (size_t)nviews * mh * mw);
    if (!list || !views) {
        slfm_fail("out of memory for %d views of %d x %d", nviews, mh, mw);
        goto done;
    }
    for (int a = 0; a < nviews; a++)
        list[a] = a;
    if (slfm_projector_forward(proj, volume, list, nviews, views) != 0) {
        slfm_error_prefix("%s", volume_path);
        goto done;
    }
    desc = views_metadata(psf, nviews, psf_path, volume_path, mh, mw);
    if (!desc)
        goto done;
    slfm_tiff_write_options wo = {.type = SLFM_PIXEL_F32, .description = desc,
                                  .pixel_um = slfm_optics_volume_pixel_um(&psf->optics) * info.height / mh};
    if (slfm_tiff_write(out_path, views, nviews, mh, mw, &wo) != 0)
        goto done;
    status = 0;
done:
    if (status)
        cli_fail("project", NULL);
    free(desc);
    free(views);
    free(list);
    free(volume);
    slfm_tiff_info_free(&info);
    slfm_projector_free(proj);
    slfm_psf_free(psf);
    return status;
}
