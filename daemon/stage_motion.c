/* The motion-correction stage (recon/motion.h), on the views the reconstructions use (the optics'
 * selection): time-weighted fusion of the 9 scan phases, r from TW-Net when a model is configured
 * ("auto" with pipeline.twnet_model, or "twnet"), r estimated per pixel from the view ("adaptive"), the
 * classic global r otherwise; or each pixel's estimated motion error removed with no fusion ("compensate"), or
 * the flow-compensated view alone ("flow"). TW-Net fuses the flow-compensated view when pipeline.twnet_flow. */
#include "daemon/log.h"
#include "daemon/model_files.h"
#include "daemon/pipeline.h"
#include "daemon/stage_views.h"
#include "recon/error.h"
#include "recon/motion.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    slfm_motion_corrector *mc;
    slfm_view *views;
    int nviews;
    float *buf;
    size_t cap;
} motion_state;

static void motion_release(void *state)
{
    motion_state *m = state;
    if (!m)
        return;
    slfm_motion_corrector_free(m->mc);
    free(m->views);
    free(m->buf);
    free(m);
}

static int motion_prepare(void **state, const stage_setup *s, const slfm_progress *progress, char *why, size_t cap)
{
    (void)progress;
    const slfmd_config *c = s->cfg;
    if (strcmp(c->pipeline.motion, "off") == 0) {
        snprintf(why, cap, "off (pipeline.motion)");
        return -1;
    }
    if (c->optics.scan * c->optics.scan != SLFM_TW_PHASES) {
        snprintf(why, cap, "time-weighted motion correction needs a 3x3 scan (optics.scan %d)", c->optics.scan);
        return -1;
    }
    char model[SLFMD_PATH_MAX];
    bool have_model =
        slfmd_model_resolve(c->pipeline.twnet_model, "twnet", &c->optics, model, sizeof model, NULL, 0);
    bool twnet = strcmp(c->pipeline.motion, "twnet") == 0 || (strcmp(c->pipeline.motion, "auto") == 0 && have_model);
    motion_state *m = calloc(1, sizeof *m);
    if (!m)
        return slfm_fail("out of memory");
    slfm_motion_config mc;
    slfm_motion_config_default(&mc, twnet ? model : NULL);
    const bool adaptive = strcmp(c->pipeline.motion, "adaptive") == 0;
    const bool compensate = strcmp(c->pipeline.motion, "compensate") == 0;
    const bool flow = strcmp(c->pipeline.motion, "flow") == 0;
    if (flow)
        mc.method = SLFM_MOTION_FLOW;
    mc.twnet_flow = twnet && c->pipeline.twnet_flow;
    if (adaptive)
        mc.method = SLFM_MOTION_ADAPTIVE;
    if (compensate) {
        mc.method = SLFM_MOTION_COMPENSATE;
        mc.adaptive.kappa = SLFM_MOTION_COMPENSATE_KAPPA;
    }
    memcpy(mc.order, c->sync.order, sizeof mc.order); /* the galvo table's acquisition order */
    if (slfm_motion_corrector_create(&mc, &m->mc) < 0 || (m->nviews = stage_selected_views(c, &m->views)) < 0) {
        snprintf(why, cap, "%s", slfm_error());
        motion_release(m);
        return -1;
    }
    log_info("motion: %s%s%s over the %d selected views",
             twnet        ? "TW-Net "
             : adaptive   ? "adaptive time-weighted (r per pixel from the view)"
             : compensate ? "compensation alone (each pixel's estimated motion error removed, no fusion)"
             : flow       ? "flow compensation alone (the scene at the central exposure from a fitted velocity)"
                          : "classic time-weighted (global r)",
             twnet ? model : "",
             twnet && slfm_motion_corrector_fuses_flow(m->mc)    ? ", fusing the flow-compensated view"
             : twnet && slfm_motion_corrector_compensates(m->mc) ? ", with motion compensation"
                                                                 : "",
             m->nviews);
    *state = m;
    return 0;
}

static int motion_run(void *state, pipeline_item *it, const slfm_progress *progress)
{
    (void)progress;
    motion_state *m = state;
    if (stage_gather(it, m->views, m->nviews, &m->buf, &m->cap) < 0 ||
        slfm_motion_correct(m->mc, m->buf, m->nviews, it->view_h, it->view_w, m->buf, NULL) < 0)
        return -1;
    stage_scatter(it, m->views, m->nviews, m->buf);
    json_object_set_new(it->notes, "motion",
                        json_string(slfm_motion_method_name(slfm_motion_corrector_method(m->mc))));
    return 0;
}

const stage_ops slfmd_motion_stage = {
    .name = "motion",
    .role = STAGE_CORRECT,
    .optional = true,
    .prepare = motion_prepare,
    .run = motion_run,
    .release = motion_release,
};
