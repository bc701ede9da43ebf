#include "daemon/sim_run.h"

#include "daemon/mip.h"
#include "daemon/progress.h"
#include "daemon/psf_cache.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/realign.h"
#include "recon/tiff_io.h"
#include "sim/aberration.h"
#include "sim/forward.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static json_t *optics_json(const slfm_optics *o)
{
    char *s = slfm_optics_to_json(o);
    json_t *j = s ? json_loads(s, 0, NULL) : NULL;
    free(s);
    return j ? j : json_null();
}

/* Writes `kind` + the shared metadata as page 0's description. */
static int write_stack(const char *dir, const char *name, const char *kind, json_t *shared, const void *data,
                       int pages, int h, int w, slfm_pixel_type type, double pixel_um, json_t *extra,
                       const char *const *page_desc)
{
    char path[4200];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    json_t *meta = json_deep_copy(shared);
    json_object_set_new(meta, "kind", json_string(kind));
    if (extra)
        json_object_update(meta, extra);
    char *desc = slfm_json_dump(meta);
    json_decref(meta);
    if (!desc)
        return -1;
    slfm_tiff_write_options wo = {.type = type, .description = desc, .pixel_um = pixel_um,
                                  .page_descriptions = page_desc};
    int rc = slfm_tiff_write(path, data, pages, h, w, &wo);
    free(desc);
    if (rc == 0)
        fprintf(stderr, "slfm: wrote %s (%d x %d x %d)\n", path, pages, h, w);
    return rc;
}

int sim_run(const sim_run_options *o)
{
    const slfm_optics *op = &o->optics;
    const int nnum = op->nnum, scan = op->scan;
    if (o->size < scan || o->size % scan || o->size > 4096)
        return slfm_fail("--size %d must be a positive multiple of the scan (%d), at most 4096", o->size, scan);
    const int lenslets = o->size / scan, H = lenslets * nnum, W = H;
    if (slfm_measure_options_validate(&o->measure) != 0)
        return -1;
    if (o->sample.density_scale > 1e4 || o->sample.bead_radius_um > 50)
        return slfm_fail("--density %g must be at most 1e4 and --bead-radius %g um at most 50",
                         o->sample.density_scale, o->sample.bead_radius_um);

    /* PSF of every view, aberrated if asked. */
    slfm_psf_options po;
    slfm_psf_options_default(&po);
    po.view_radius = nnum;
    double zernike[SLFM_ZERNIKE_MAX + 1] = {0};
    if (slfm_aberration_random(o->aberration_rms, o->sample.seed, zernike) != 0)
        return -1;
    memcpy(po.zernike_waves, zernike, sizeof zernike);
    slfm_psf *psf = NULL;
    char psf_source[4300];
    double t0 = cli_now_s();
    if (o->psf_path) {
        if (o->aberration_rms > 0)
            return slfm_fail("--aberration-rms needs a generated PSF; it cannot be combined with --psf");
        if (slfm_psf_load(o->psf_path, &psf) != 0)
            return -1;
        if (!slfm_optics_equal(&psf->optics, op)) {
            slfm_psf_free(psf);
            return slfm_fail("%s: field 'optics' does not match the preset or config given", o->psf_path);
        }
        if (slfm_sim_check_psf_views(psf) != 0) {
            slfm_psf_free(psf);
            return slfm_error_prefix("%s", o->psf_path);
        }
        memcpy(zernike, psf->zernike_waves, sizeof zernike);
        snprintf(psf_source, sizeof psf_source, "%s", o->psf_path);
    } else {
        cli_progress bar;
        cli_progress_init(&bar, "psf");
        slfm_progress prog = {o->progress ? cli_progress_hook : NULL, &bar};
        bool cached;
        char path[4200];
        if (psf_cache_get(op, &po, o->cache_dir, o->use_cache, &prog, &psf, &cached, path, sizeof path) != 0)
            return -1;
        if (o->progress && !cached)
            cli_progress_finish(&bar);
        fprintf(stderr, "slfm: %s PSF (%d views x %d depths) %s in %.1f s\n", cached ? "loaded" : "generated",
                psf->nviews, psf->ndepths, path, cli_now_s() - t0);
        snprintf(psf_source, sizeof psf_source, "%s", path);
    }

    const slfm_volume_geometry g = {.depth = psf->ndepths, .height = H, .width = W,
                                    .pixel_um = slfm_optics_volume_pixel_um(op), .z_step_um = op->z_step_um};
    const size_t vol_len = (size_t)g.depth * H * W;
    float *volume = malloc(sizeof(float) * vol_len), *views = NULL, *rawf = NULL;
    json_t *sample_meta = NULL, *shared = NULL;
    slfm_sim_forward fwd = {0};
    slfm_measurement m = {0};
    char **page_desc = NULL;
    int rc = -1;
    if (!volume) {
        slfm_fail("out of memory for a %dx%dx%d volume", g.depth, H, W);
        goto out;
    }
    t0 = cli_now_s();
    if (slfm_sample_generate(&o->sample, &g, volume, &sample_meta) != 0)
        goto out;
    fprintf(stderr, "slfm: %s sample %dx%dx%d in %.1f s\n", slfm_sample_kind_name(o->sample.kind), g.depth, H, W,
            cli_now_s() - t0);
    t0 = cli_now_s();
    if (slfm_sim_forward_from_psf(psf, H, W, 0, &fwd) != 0 || slfm_measure(op, &fwd, volume, &o->measure, &m) != 0)
        goto out;
    fprintf(stderr, "slfm: measured %d frames of %dx%d in %.1f s (%lld saturated pixels)\n", m.frames,
            m.frame_height, m.frame_width, cli_now_s() - t0, m.saturated);

    /* Realign the noisy raw frames: what a reconstruction sees. */
    slfm_realign_config cfg;
    if (slfm_realign_config_default(op, m.frame_height, m.frame_width, &cfg) != 0)
        goto out;
    const size_t flen = (size_t)m.frame_height * m.frame_width;
    rawf = malloc(sizeof(float) * flen * m.frames);
    views = malloc(sizeof(float) * slfm_realign_views_len(&cfg));
    page_desc = calloc((size_t)m.frames, sizeof(char *));
    if (!rawf || !views || !page_desc) {
        slfm_fail("out of memory");
        goto out;
    }
    for (size_t i = 0; i < flen * m.frames; i++)
        rawf[i] = m.raw[i];
    if (slfm_realign_frames(&cfg, rawf, m.frame_height, m.frame_width, views) != 0)
        goto out;

    char seed[32];
    snprintf(seed, sizeof seed, "%llu", (unsigned long long)o->sample.seed);
    json_t *sim = json_object();
    json_object_set_new(sim, "generator", json_string(o->command));
    json_object_set_new(sim, "seed", json_string(seed));
    json_object_set_new(sim, "size", json_integer(o->size));
    json_object_set_new(sim, "sample", sample_meta);
    sample_meta = NULL;
    json_object_set_new(sim, "measurement", json_incref(m.meta));
    json_object_set_new(sim, "aberration", slfm_aberration_to_json(zernike));
    json_object_set_new(sim, "psf", json_pack("{s:s, s:i}", "source", psf_source, "views", psf->nviews));
    shared = json_object();
    json_object_set_new(shared, "optics", optics_json(op));
    json_object_set_new(shared, "simulation", sim);
    json_object_set(shared, "scan_order", json_object_get(m.meta, "scan_order"));
    json_object_set(shared, "lenslet_grid", json_object_get(m.meta, "lenslet_grid"));

    if (slfm_mkdir_p(o->out_dir) != 0)
        goto out;
    json_t *z = json_array();
    for (int d = 0; d < g.depth; d++)
        json_array_append_new(z, json_real(psf->z_um[d]));
    json_t *gt_extra = json_pack("{s:o, s:f, s:f}", "z_um", z, "volume_pixel_um", g.pixel_um, "z_step_um", g.z_step_um);
    for (int t = 0; t < m.frames; t++) {
        char buf[64];
        snprintf(buf, sizeof buf, "{\"t\":%d,\"phase\":%d}", t, cfg.order[t]);
        page_desc[t] = strdup(buf);
        if (!page_desc[t]) {
            json_decref(gt_extra);
            slfm_fail("out of memory");
            goto out;
        }
    }
    json_t *views_extra = json_pack("{s:s}", "layout", "page = (u + c) * nnum + (v + c); view(u,v)[scan*p+i][scan*q+j] "
                                                       "= pixel (u,v) behind lenslet (p,q) at scan phase (i,j)");
    int wrc = write_stack(o->out_dir, "gt.tif", "slfm-ground-truth", shared, volume, g.depth, H, W, SLFM_PIXEL_F32,
                          g.pixel_um, gt_extra, NULL);
    if (wrc == 0)
        wrc = write_stack(o->out_dir, "raw.tif", "slfm-raw", shared, m.raw, m.frames, m.frame_height, m.frame_width,
                          SLFM_PIXEL_U16, 0, NULL, (const char *const *)page_desc);
    if (wrc == 0)
        wrc = write_stack(o->out_dir, "views.tif", "slfm-views", shared, views, nnum * nnum,
                          slfm_realign_view_height(&cfg), slfm_realign_view_width(&cfg), SLFM_PIXEL_F32,
                          slfm_optics_measure_pixel_um(op), views_extra, NULL);
    json_decref(gt_extra);
    json_decref(views_extra);
    if (wrc != 0)
        goto out;
    if (o->write_mip) {
        char path[4200];
        snprintf(path, sizeof path, "%s/mip.png", o->out_dir);
        if (mip_write_png(path, volume, g.depth, H, W, g.z_step_um / g.pixel_um) != 0)
            goto out;
        fprintf(stderr, "slfm: wrote %s (XY | XZ | YZ maximum-intensity projections of the ground truth)\n", path);
    }
    rc = 0;
out:
    if (page_desc)
        for (int t = 0; t < m.frames; t++)
            free(page_desc[t]);
    free(page_desc);
    json_decref(sample_meta);
    json_decref(shared);
    slfm_measurement_free(&m);
    slfm_sim_forward_free(&fwd);
    slfm_psf_free(psf);
    free(volume);
    free(views);
    free(rawf);
    return rc;
}
