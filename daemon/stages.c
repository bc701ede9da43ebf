/* The reconstruction stages built into this slfmd, each a thin adapter over one module of the
 * reconstruction library:
 *   realign              recon/realign.h: the scan's raw frames -> all nnum^2 views
 *   reconstruct_serenet  recon/serenet.h: the model's views -> a volume; the PSF centroid table for
 *                        the configured optics comes from the PSF cache under the state directory
 *                        (daemon/psf_cache.h: generated on first use, keyed by a hash of the optics)
 *   motion, predao, reconstruct_rl: stage_motion.c, stage_predao.c, stage_rl.c, built when recon/ has
 *                        motion.h, predao.h, rl.h (they land on main separately); until then they are
 *                        listed here with the reason, so the status reports them unavailable instead
 *                        of pretending.
 */
#include "daemon/pipeline.h"

#include "daemon/log.h"
#include "daemon/model_files.h"
#include "daemon/psf_shared.h"
#include "recon/centroids.h"
#include "recon/error.h"
#include "recon/realign.h"
#include "recon/serenet.h"

#include <stddef.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- realign ---- */

typedef struct {
    slfm_realign_config cfg;
    int frame_h, frame_w;
} realign_state;

static int realign_prepare(void **state, const stage_setup *s, const slfm_progress *progress, char *why, size_t cap)
{
    (void)progress;
    realign_state *r = calloc(1, sizeof *r);
    if (!r)
        return slfm_fail("out of memory");
    const slfmd_config *c = s->cfg;
    if (slfm_realign_config_default(&c->optics, s->frame_h, s->frame_w, &r->cfg) < 0) {
        snprintf(why, cap, "frames of %dx%d: %s", s->frame_w, s->frame_h, slfm_error());
        free(r);
        return -1;
    }
    int phases = c->optics.scan * c->optics.scan;
    memcpy(r->cfg.order, c->sync.order, sizeof(int) * (size_t)phases); /* the galvo table's order */
    if (c->pipeline.have_lenslet_grid)
        r->cfg.grid = c->pipeline.lenslet_grid;
    if (slfm_realign_config_validate(&r->cfg, s->frame_h, s->frame_w) < 0) {
        snprintf(why, cap, "frames of %dx%d: %s", s->frame_w, s->frame_h, slfm_error());
        free(r);
        return -1;
    }
    r->frame_h = s->frame_h;
    r->frame_w = s->frame_w;
    log_info("realign: %dx%d lenslets of %.4g px (%s grid), views of %dx%d", r->cfg.grid.cols, r->cfg.grid.rows,
             r->cfg.grid.pitch, c->pipeline.have_lenslet_grid ? "configured" : "integer",
             slfm_realign_view_width(&r->cfg), slfm_realign_view_height(&r->cfg));
    *state = r;
    return 0;
}

static int realign_run(void *state, pipeline_item *it, const slfm_progress *progress)
{
    (void)progress;
    realign_state *r = state;
    int phases = r->cfg.scan * r->cfg.scan;
    if (it->phases != phases || it->frame_h != r->frame_h || it->frame_w != r->frame_w)
        return slfm_fail("realign: %d frames of %dx%d; expected %d of %dx%d", it->phases, it->frame_w, it->frame_h,
                         phases, r->frame_w, r->frame_h);
    size_t n = slfm_realign_views_len(&r->cfg);
    if (pipeline_item_reserve(&it->views, &it->views_cap, n) < 0)
        return -1;
    if (slfm_realign_frames(&r->cfg, it->frames, it->frame_h, it->frame_w, it->views) < 0)
        return -1;
    it->nviews = r->cfg.nnum * r->cfg.nnum;
    it->view_h = slfm_realign_view_height(&r->cfg);
    it->view_w = slfm_realign_view_width(&r->cfg);
    return 0;
}

static void realign_release(void *state) { free(state); }

static const stage_ops realign_stage = {
    .name = "realign",
    .role = STAGE_REALIGN,
    .optional = false,
    .prepare = realign_prepare,
    .run = realign_run,
    .release = realign_release,
};

/* ---- SeReNet ---- */

typedef struct {
    slfm_serenet net;
    bool net_loaded;
    float *shift;               /* [nviews][ndepths][2], measurement pixels */
    int ndepths;
    double *z_um;
    double voxel_um[3];         /* z, y, x */
    char model[SLFMD_PATH_MAX];
    char psf_file[SLFMD_PATH_MAX + 64];
    float *sel;                 /* the model's channels of the current item */
    size_t sel_cap;
    slfm_serenet_options opt;
} serenet_state;

static void serenet_release(void *state)
{
    serenet_state *s = state;
    if (!s)
        return;
    if (s->net_loaded)
        slfm_serenet_free(&s->net);
    free(s->shift);
    free(s->z_um);
    free(s->sel);
    free(s);
}

/* The model's channels matched to the centroid table by page index (in order when the model lists
 * none), converted to measurement pixels. */
static int match_shifts(serenet_state *st, const slfm_centroids *c)
{
    const slfm_serenet *net = &st->net;
    const bool listed = net->view_index[0] >= 0;
    if (!listed && c->nviews != net->nviews)
        return slfm_fail("the PSF has %d views, the model %d channels", c->nviews, net->nviews);
    st->shift = malloc(sizeof(float) * 2 * (size_t)net->nviews * (size_t)c->ndepths);
    if (!st->shift)
        return slfm_fail("out of memory");
    const float to_measure = (float)c->scan / (float)c->nnum;
    for (int k = 0; k < net->nviews; k++) {
        int a = k;
        if (listed) {
            a = -1;
            for (int j = 0; j < c->nviews; j++)
                if (c->views[j].index == net->view_index[k])
                    a = j;
            if (a < 0)
                return slfm_fail("the PSF has no view %d (channel %d of the model)", net->view_index[k], k);
        }
        for (int d = 0; d < c->ndepths; d++)
            for (int i = 0; i < 2; i++)
                st->shift[((size_t)k * c->ndepths + d) * 2 + i] =
                    c->shift[((size_t)a * c->ndepths + d) * 2 + i] * to_measure;
    }
    return 0;
}

static int serenet_prepare(void **state, const stage_setup *su, const slfm_progress *progress, char *why, size_t cap)
{
    const slfmd_config *c = su->cfg;
    char model[SLFMD_PATH_MAX], searched[1000];
    if (!slfmd_model_resolve(c->pipeline.serenet_model, "serenet", &c->optics, model, sizeof model, searched,
                             sizeof searched)) {
        if (c->pipeline.serenet_model[0])
            snprintf(why, cap, "no SeReNet model (pipeline.serenet_model auto: %s)", searched);
        else
            snprintf(why, cap, "no SeReNet model is configured (pipeline.serenet_model)");
        return -1;
    }
    serenet_state *st = calloc(1, sizeof *st);
    if (!st)
        return slfm_fail("out of memory");
    snprintf(st->model, sizeof st->model, "%s", model);
    log_info("serenet: model %s", st->model);
    if (slfm_serenet_load(st->model, &st->net) < 0) {
        snprintf(why, cap, "%s", slfm_error());
        free(st);
        return -1;
    }
    st->net_loaded = true;
    int rc = -1;
    if (c->pipeline.serenet_bf16 && slfm_serenet_set_bf16(&st->net, true) != 0) {
        snprintf(why, cap, "pipeline.serenet_bf16: %s", slfm_error());
        goto out;
    }
    if (st->net.bf16)
        log_info("serenet: bfloat16 convolutions (pipeline.serenet_bf16)");
    if (!st->net.trained && !c->pipeline.serenet_allow_untrained) {
        snprintf(why, cap,
                 "%s is not marked trained (metadata 'trained' is not 'true'): its output would not be a "
                 "reconstruction (pipeline.serenet_allow_untrained runs it anyway, for tests)",
                 st->model);
        goto out;
    }
    if (st->net.nnum != c->optics.nnum || st->net.scan != c->optics.scan) {
        snprintf(why, cap, "%s was made for nnum %d / scan %d, the optics have nnum %d / scan %d", st->model,
                 st->net.nnum, st->net.scan, c->optics.nnum, c->optics.scan);
        goto out;
    }
    const char *optics_preset = slfmd_model_preset(&c->optics);
    if (st->net.preset[0] && optics_preset && strcmp(st->net.preset, optics_preset) != 0)
        log_warn("serenet: %s was trained for preset %s, the optics are %s's", st->model, st->net.preset,
                 optics_preset);
    /* The centroid table of the configured optics: from the PSF cache, generated on first use. */
    slfm_psf_options po;
    slfm_psf_options_default(&po);
    char dir[SLFMD_PATH_MAX + 8];
    snprintf(dir, sizeof dir, "%s/psf", su->state_dir);
    const slfm_psf *psf = NULL;
    bool cached = false;
    log_info("serenet: PSF for optics %s (%d depths): from the cache in %s or generated now",
             c->optics.preset[0] ? c->optics.preset : "custom", slfm_optics_num_depths(&c->optics), dir);
    if (slfmd_psf_acquire(&c->optics, &po, dir, progress, &psf, &cached, st->psf_file, sizeof st->psf_file) < 0) {
        snprintf(why, cap, "PSF: %s", slfm_error());
        goto out;
    }
    log_info("serenet: PSF %s %s", cached ? "loaded from" : "generated and cached as", st->psf_file);
    slfm_centroids *cent = NULL;
    int crc = slfm_centroids_from_psf(psf, &cent);
    slfmd_psf_release(psf);
    if (crc < 0 || match_shifts(st, cent) < 0) {
        snprintf(why, cap, "centroids: %s", slfm_error());
        slfm_centroids_free(cent);
        goto out;
    }
    st->ndepths = cent->ndepths;
    st->z_um = malloc(sizeof(double) * (size_t)cent->ndepths);
    if (st->z_um)
        memcpy(st->z_um, cent->z_um, sizeof(double) * (size_t)cent->ndepths);
    st->voxel_um[0] = c->optics.z_step_um;
    st->voxel_um[1] = st->voxel_um[2] = cent->volume_pixel_um;
    slfm_centroids_free(cent);
    if (!st->z_um) {
        snprintf(why, cap, "out of memory");
        goto out;
    }
    slfm_serenet_options_default(&st->opt);
    st->opt.depth_margin = c->pipeline.serenet_depth_margin;
    if (!st->net.trained)
        log_warn("serenet: %s is an UNTRAINED model: its volumes are not reconstructions (they say so)", st->model);
    rc = 0;
out:
    if (rc < 0)
        serenet_release(st);
    else
        *state = st;
    return rc;
}

static int serenet_run(void *state, pipeline_item *it, const slfm_progress *progress)
{
    serenet_state *st = state;
    const slfm_serenet *net = &st->net;
    const int full = net->nnum * net->nnum;
    if (it->nviews != full && it->nviews != net->nviews)
        return slfm_fail("serenet: %d views; the model takes all %d or its %d channels", it->nviews, full, net->nviews);
    const size_t plane = (size_t)it->view_h * it->view_w;
    const float *in = it->views;
    if (it->nviews == full) {
        if (pipeline_item_reserve(&st->sel, &st->sel_cap, plane * (size_t)net->nviews) < 0)
            return -1;
        for (int k = 0; k < net->nviews; k++) {
            int page = net->view_index[0] >= 0 ? net->view_index[k] : k;
            if (page < 0 || page >= full)
                return slfm_fail("serenet: the model does not list its views");
            memcpy(st->sel + plane * (size_t)k, it->views + plane * (size_t)page, sizeof(float) * plane);
        }
        in = st->sel;
    }
    float *vol = NULL;
    int oh, ow;
    if (slfm_serenet_reconstruct(net, in, it->view_h, it->view_w, st->shift, st->ndepths, &st->opt, progress, &vol, &oh,
                                 &ow) < 0)
        return -1;
    json_t *z = json_array();
    for (int d = 0; d < st->ndepths; d++)
        json_array_append_new(z, json_real(st->z_um[d]));
    json_t *meta = json_pack("{s:s, s:s, s:b, s:s, s:o, s:s}", "method", "serenet", "model", st->model,
                             "model_trained", net->trained, "psf", st->psf_file, "z_um", z, "scaling",
                             "reference: views minus their 1% quantile; output clamped at 0, x100");
    char precision[96];
    json_object_set_new(meta, "convolutions", json_string(slfm_serenet_precision(net, precision, sizeof precision)));
    json_object_set_new(meta, "depth_margin_planes", json_integer(st->opt.depth_margin));
    if (!net->trained)
        json_object_set_new(meta, "warning", json_string("untrained model: this volume is NOT a reconstruction"));
    slfmd_volume *v = slfmd_volume_new(0, st->ndepths, oh, ow, st->voxel_um, "serenet", meta);
    if (!v) {
        free(vol);
        return slfm_fail("serenet: out of memory for the volume");
    }
    memcpy(v->data, vol, sizeof(float) * (size_t)st->ndepths * oh * ow);
    free(vol);
    slfmd_volume_unref(it->volume[0]);
    it->volume[0] = v;
    return 0;
}

static const stage_ops serenet_stage = {
    .name = "reconstruct_serenet",
    .role = STAGE_RECON_SERENET,
    .optional = false,
    .prepare = serenet_prepare,
    .run = serenet_run,
    .release = serenet_release,
};

/* ---- stages whose modules may not be in this build yet (daemon/meson.build defines SLFMD_HAVE_*
 * when recon/ has them) ---- */

#ifdef SLFMD_HAVE_MOTION
extern const stage_ops slfmd_motion_stage;
#define MOTION_STAGE (&slfmd_motion_stage)
#else
static const stage_ops motion_stage = {
    .name = "motion",
    .role = STAGE_CORRECT,
    .optional = true,
    .not_built = "motion correction (recon/motion.h: TW / TW-Net) is not part of this build yet",
};
#define MOTION_STAGE (&motion_stage)
#endif

#ifdef SLFMD_HAVE_PREDAO
extern const stage_ops slfmd_predao_stage;
#define PREDAO_STAGE (&slfmd_predao_stage)
#else
static const stage_ops predao_stage = {
    .name = "predao",
    .role = STAGE_CORRECT,
    .optional = true,
    .not_built = "preDAO (recon/predao.h) is not part of this build yet",
};
#define PREDAO_STAGE (&predao_stage)
#endif

#ifdef SLFMD_HAVE_RL
extern const stage_ops slfmd_rl_stage;
#define RL_STAGE (&slfmd_rl_stage)
#else
static const stage_ops rl_stage = {
    .name = "reconstruct_rl",
    .role = STAGE_RECON_RL,
    .optional = false,
    .not_built = "Richardson-Lucy reconstruction (recon/rl.h) is not part of this build yet",
};
#define RL_STAGE (&rl_stage)
#endif

const stage_ops *const pipeline_default_stages[] = {&realign_stage, MOTION_STAGE, PREDAO_STAGE, &serenet_stage,
                                                    RL_STAGE, NULL};
