#include "sim/forward.h"

#include "recon/error.h"
#include "recon/projector.h"

#include <stdlib.h>
#include <string.h>

typedef struct {
    const slfm_psf *psf;
    slfm_projector *proj;
    int *view_ids;   /* [nviews] 0..nviews-1 */
    float *scratch;  /* [nviews][mh][mw] in the PSF's view order */
    int mh, mw;
} projector_ctx;

int slfm_sim_check_psf_views(const slfm_psf *psf)
{
    const int nnum = psf->optics.nnum, all = nnum * nnum;
    if (psf->nviews != all)
        return slfm_fail("psf holds %d views; the simulator needs all %d (%dx%d) views (generate it with view "
                         "radius %d)", psf->nviews, all, nnum, nnum, nnum);
    char *seen = calloc((size_t)all, 1);
    if (!seen)
        return slfm_fail("out of memory");
    for (int a = 0; a < psf->nviews; a++) {
        const int idx = psf->views[a].index;
        if (idx < 0 || idx >= all || seen[idx]) {
            free(seen);
            return slfm_fail("psf: view %d has index %d, out of range or repeated", a, idx);
        }
        seen[idx] = 1;
    }
    free(seen);
    return 0;
}

static int projector_forward(void *ctx, const float *volume, float *views)
{
    projector_ctx *c = ctx;
    if (slfm_projector_forward(c->proj, volume, c->view_ids, c->psf->nviews, c->scratch) != 0)
        return slfm_error_prefix("forward projection");
    const size_t page = (size_t)c->mh * c->mw;
    for (int a = 0; a < c->psf->nviews; a++)
        memcpy(views + (size_t)c->psf->views[a].index * page, c->scratch + (size_t)a * page, sizeof(float) * page);
    return 0;
}

void slfm_sim_forward_free(slfm_sim_forward *f)
{
    projector_ctx *c = f->ctx;
    if (c) {
        slfm_projector_free(c->proj);
        free(c->view_ids);
        free(c->scratch);
        free(c);
    }
    memset(f, 0, sizeof *f);
}

int slfm_sim_forward_from_psf(const slfm_psf *psf, int height, int width, size_t otf_cache_bytes,
                              slfm_sim_forward *out)
{
    memset(out, 0, sizeof *out);
    const int nnum = psf->optics.nnum, scan = psf->optics.scan;
    if (slfm_sim_check_psf_views(psf) != 0)
        return -1;
    if (height < nnum || width < nnum || height % nnum || width % nnum)
        return slfm_fail("forward: volume %dx%d must be whole %dx%d lenslets", height, width, nnum, nnum);
    projector_ctx *c = calloc(1, sizeof *c);
    if (!c)
        return slfm_fail("forward: out of memory");
    c->psf = psf;
    c->mh = height / nnum * scan;
    c->mw = width / nnum * scan;
    c->view_ids = malloc(sizeof(int) * (size_t)psf->nviews);
    c->scratch = malloc(sizeof(float) * (size_t)psf->nviews * c->mh * c->mw);
    out->ctx = c;
    if (!c->view_ids || !c->scratch) {
        slfm_sim_forward_free(out);
        return slfm_fail("forward: out of memory for %d views of %dx%d", psf->nviews, c->mh, c->mw);
    }
    for (int a = 0; a < psf->nviews; a++)
        c->view_ids[a] = a;
    slfm_projector_options po = {.depth_first = 0, .depth_count = psf->ndepths, .height = height, .width = width,
                                 .mheight = c->mh, .mwidth = c->mw, .otf_cache_bytes = otf_cache_bytes,
                                 .plan_by_estimate = 1 /* the same measurement bytes in every process */};
    if (slfm_projector_create(psf, &po, &c->proj) != 0) {
        slfm_sim_forward_free(out);
        return slfm_error_prefix("forward");
    }
    out->depth = psf->ndepths;
    out->height = height;
    out->width = width;
    out->mheight = c->mh;
    out->mwidth = c->mw;
    out->forward = projector_forward;
    return 0;
}
