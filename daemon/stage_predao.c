/* The preDAO stage (recon/predao.h), on the views the reconstructions use (the optics' selection): one
 * global shift per view against the centre view, estimated and removed before any reconstruction. */
#include "daemon/pipeline.h"
#include "daemon/stage_views.h"
#include "recon/error.h"
#include "recon/predao.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    slfm_predao *p;
    slfm_view *views;
    int nviews, h, w;
    float *buf;
    size_t cap;
    double px_per_sample;
} predao_state;

static void predao_release(void *state)
{
    predao_state *p = state;
    if (!p)
        return;
    slfm_predao_free(p->p);
    free(p->views);
    free(p->buf);
    free(p);
}

static int predao_prepare(void **state, const stage_setup *s, const slfm_progress *progress, char *why, size_t cap)
{
    (void)progress;
    const slfmd_config *c = s->cfg;
    if (!c->pipeline.predao) {
        snprintf(why, cap, "off (pipeline.predao)");
        return -1;
    }
    predao_state *p = calloc(1, sizeof *p);
    if (!p)
        return slfm_fail("out of memory");
    /* The views' size follows from the frame and the lenslet grid, as the realign stage makes them. */
    int nnum = c->optics.nnum, scan = c->optics.scan;
    int rows = c->pipeline.have_lenslet_grid ? c->pipeline.lenslet_grid.rows : s->frame_h / nnum;
    int cols = c->pipeline.have_lenslet_grid ? c->pipeline.lenslet_grid.cols : s->frame_w / nnum;
    p->h = scan * rows;
    p->w = scan * cols;
    p->px_per_sample = (double)nnum / scan;
    slfm_predao_options o;
    slfm_predao_options_default(&o);
    if ((p->nviews = stage_selected_views(c, &p->views)) < 0 ||
        slfm_predao_create(p->views, p->nviews, p->h, p->w, &o, &p->p) < 0) {
        snprintf(why, cap, "%s", slfm_error());
        predao_release(p);
        return -1;
    }
    *state = p;
    return 0;
}

static int predao_run(void *state, pipeline_item *it, const slfm_progress *progress)
{
    (void)progress;
    predao_state *p = state;
    if (it->view_h != p->h || it->view_w != p->w)
        return slfm_fail("predao: views of %dx%d, prepared for %dx%d", it->view_w, it->view_h, p->w, p->h);
    if (stage_gather(it, p->views, p->nviews, &p->buf, &p->cap) < 0 || slfm_predao_run(p->p, p->buf, p->buf) < 0)
        return -1;
    stage_scatter(it, p->views, p->nviews, p->buf);
    json_object_set_new(it->notes, "predao", slfm_predao_shifts_json(p->p, p->px_per_sample));
    return 0;
}

const stage_ops slfmd_predao_stage = {
    .name = "predao",
    .role = STAGE_CORRECT,
    .optional = true,
    .prepare = predao_prepare,
    .run = predao_run,
    .release = predao_release,
};
