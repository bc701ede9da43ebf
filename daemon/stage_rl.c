/* The accurate mode: Richardson-Lucy along the angular PSFs (recon/rl.h) with the acquisition's number
 * of iterations. The PSF of the configured optics comes from the state directory's cache (generated on
 * first use). The measured views are the item's views in the PSF's order (its selection). */
#include "daemon/log.h"
#include "daemon/pipeline.h"
#include "daemon/psf_shared.h"
#include "recon/error.h"
#include "recon/rl.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    const slfm_psf *psf;
    slfm_rl *rl;
    slfm_rl_options opt;
    int mh, mw;
    float *measured;
    size_t cap;
    double voxel_um[3];
    char psf_file[SLFMD_PATH_MAX + 64];
    json_t *z_um;
} rl_state;

static void rl_release(void *state)
{
    rl_state *r = state;
    if (!r)
        return;
    slfm_rl_free(r->rl);
    slfmd_psf_release(r->psf);
    free(r->measured);
    json_decref(r->z_um);
    free(r);
}

static int rl_prepare(void **state, const stage_setup *s, const slfm_progress *progress, char *why, size_t cap)
{
    const slfmd_config *c = s->cfg;
    rl_state *r = calloc(1, sizeof *r);
    if (!r)
        return slfm_fail("out of memory");
    int nnum = c->optics.nnum, scan = c->optics.scan;
    int rows = c->pipeline.have_lenslet_grid ? c->pipeline.lenslet_grid.rows : s->frame_h / nnum;
    int cols = c->pipeline.have_lenslet_grid ? c->pipeline.lenslet_grid.cols : s->frame_w / nnum;
    r->mh = scan * rows;
    r->mw = scan * cols;
    slfm_psf_options po;
    slfm_psf_options_default(&po);
    char dir[SLFMD_PATH_MAX + 8];
    snprintf(dir, sizeof dir, "%s/psf", s->state_dir);
    bool cached;
    log_info("rl: PSF for optics %s (%d depths): from the cache in %s or generated now",
             c->optics.preset[0] ? c->optics.preset : "custom", slfm_optics_num_depths(&c->optics), dir);
    if (slfmd_psf_acquire(&c->optics, &po, dir, progress, &r->psf, &cached, r->psf_file, sizeof r->psf_file) < 0) {
        snprintf(why, cap, "PSF: %s", slfm_error());
        rl_release(r);
        return -1;
    }
    log_info("rl: PSF %s %s", cached ? "loaded from" : "generated and cached as", r->psf_file);
    slfm_rl_options_default(&r->opt);
    r->opt.iterations = c->acquisition.rl_iterations;
    r->opt.mheight = r->mh;
    r->opt.mwidth = r->mw;
    if (slfm_rl_create(r->psf, &r->opt, &r->rl) < 0) {
        snprintf(why, cap, "%s", slfm_error());
        rl_release(r);
        return -1;
    }
    r->voxel_um[0] = c->optics.z_step_um;
    r->voxel_um[1] = r->voxel_um[2] = slfm_optics_volume_pixel_um(&c->optics);
    r->z_um = json_array();
    for (int d = 0; d < r->psf->ndepths; d++)
        json_array_append_new(r->z_um, json_real(r->psf->z_um[d]));
    *state = r;
    return 0;
}

static int rl_run(void *state, pipeline_item *it, const slfm_progress *progress)
{
    rl_state *r = state;
    if (it->view_h != r->mh || it->view_w != r->mw)
        return slfm_fail("rl: views of %dx%d, prepared for %dx%d", it->view_w, it->view_h, r->mw, r->mh);
    int iterations = it->rl_iterations > 0 ? it->rl_iterations : r->opt.iterations;
    if (iterations != r->opt.iterations) {
        /* Another count for this acquisition: the plans stay valid for the same geometry, but the
         * object is made for its count. */
        slfm_rl *n;
        slfm_rl_options o = r->opt;
        o.iterations = iterations;
        if (slfm_rl_create(r->psf, &o, &n) < 0)
            return -1;
        slfm_rl_free(r->rl);
        r->rl = n;
        r->opt = o;
    }
    const size_t plane = (size_t)r->mh * r->mw;
    if (pipeline_item_reserve(&r->measured, &r->cap, plane * (size_t)r->psf->nviews) < 0)
        return -1;
    for (int a = 0; a < r->psf->nviews; a++) {
        int page = r->psf->views[a].index;
        if (page < 0 || page >= it->nviews)
            return slfm_fail("rl: the PSF's view %d is not among the item's %d views", page, it->nviews);
        memcpy(r->measured + plane * (size_t)a, it->views + plane * (size_t)page, sizeof(float) * plane);
    }
    int D, H, W;
    slfm_rl_geometry(r->rl, &D, &H, &W);
    json_t *meta = json_pack("{s:s, s:s, s:O}", "method", "rl", "psf", r->psf_file, "z_um", r->z_um);
    slfmd_volume *v = slfmd_volume_new(0, D, H, W, r->voxel_um, "rl", meta);
    if (!v)
        return slfm_fail("rl: out of memory for the volume");
    slfm_rl_report rep;
    if (slfm_rl_run(r->rl, r->measured, NULL, v->data, false, progress, &rep) < 0) {
        slfmd_volume_unref(v);
        return -1;
    }
    json_object_set_new(v->metadata, "rl", slfm_rl_report_json(r->rl, &rep));
    slfmd_volume_unref(it->volume[1]);
    it->volume[1] = v;
    return 0;
}

const stage_ops slfmd_rl_stage = {
    .name = "reconstruct_rl",
    .role = STAGE_RECON_RL,
    .optional = false,
    .prepare = rl_prepare,
    .run = rl_run,
    .release = rl_release,
};
