#include "recon/motion.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/motion_compensated.h"
#include "recon/twnet.h"

#include <omp.h>
#include <stdlib.h>
#include <string.h>

struct slfm_motion_corrector {
    slfm_motion_config config;
    char *model_path;
    slfm_twnet net;
    bool has_net;
    /* A TW-Net trained with motion compensation (its "motion_compensation" metadata): the raw term of
     * its fusion is X1 - c, c from recon/motion_compensated.h with these parameters. */
    bool net_compensates;
    slfm_tw_adaptive_params net_compensation;
    /* Per-thread buffers for the current view size. */
    int h, w, threads;
    slfm_tw_plan *plan;
    slfm_twnet_work **work;
    float **phases, **rmap, **scratch;
    float **xt, **ascratch, **comp; /* adaptive: X_t [9][H][W], the estimator's scratch, its compensation;
                                     * flow: X_t, its scratch, the compensated view */
};

void slfm_motion_config_default(slfm_motion_config *c, const char *model_path)
{
    memset(c, 0, sizeof *c);
    c->method = model_path ? SLFM_MOTION_TWNET : SLFM_MOTION_TW;
    c->r = SLFM_MOTION_DEFAULT_R;
    c->model_path = model_path;
    slfm_tw_adaptive_defaults(&c->adaptive);
    slfm_tw_flow_defaults(&c->flow);
    memcpy(c->order, slfm_tw_default_order, sizeof c->order);
}

const char *slfm_motion_method_name(slfm_motion_method m)
{
    return m == SLFM_MOTION_FLOW         ? "flow"
           : m == SLFM_MOTION_COMPENSATE ? "compensate"
           : m == SLFM_MOTION_ADAPTIVE ? "adaptive"
           : m == SLFM_MOTION_TWNET    ? "twnet"
           : m == SLFM_MOTION_TW       ? "tw"
                                       : "off";
}

int slfm_motion_method_parse(const char *name, slfm_motion_method *out)
{
    for (int m = SLFM_MOTION_OFF; m <= SLFM_MOTION_FLOW; m++)
        if (strcmp(name, slfm_motion_method_name((slfm_motion_method)m)) == 0) {
            *out = (slfm_motion_method)m;
            return 0;
        }
    return slfm_fail("motion method '%s': expected off, tw, twnet, adaptive, compensate or flow", name);
}

static void free_buffers(slfm_motion_corrector *mc)
{
    for (int i = 0; i < mc->threads; i++) {
        if (mc->work)
            slfm_twnet_work_free(mc->work[i]);
        if (mc->phases)
            free(mc->phases[i]);
        if (mc->rmap)
            free(mc->rmap[i]);
        if (mc->scratch)
            free(mc->scratch[i]);
        if (mc->xt)
            free(mc->xt[i]);
        if (mc->ascratch)
            free(mc->ascratch[i]);
        if (mc->comp)
            free(mc->comp[i]);
    }
    free(mc->xt);
    free(mc->ascratch);
    free(mc->comp);
    mc->xt = mc->ascratch = mc->comp = NULL;
    free(mc->work);
    free(mc->phases);
    free(mc->rmap);
    free(mc->scratch);
    slfm_tw_plan_free(mc->plan);
    mc->plan = NULL;
    mc->work = NULL;
    mc->phases = mc->rmap = mc->scratch = NULL;
    mc->threads = mc->h = mc->w = 0;
}

/* The compensation a TW-Net model was trained with: metadata "motion_compensation" = {"window": W,
 * "kappa": K}; absent: none. */
static int read_model_compensation(const char *path, bool *on, slfm_tw_adaptive_params *p)
{
    *on = false;
    slfm_tw_adaptive_defaults(p);
    slfm_safetensors st;
    if (slfm_safetensors_load(path, (size_t)64 << 20, &st) != 0)
        return -1;
    const char *text = slfm_safetensors_meta(&st, "motion_compensation");
    int rc = 0;
    if (text) {
        char source[4200];
        snprintf(source, sizeof source, "%s: metadata 'motion_compensation'", path);
        json_t *o;
        long long window = 0;
        double kappa = 0;
        rc = slfm_json_parse_object(text, strlen(text), source, &o);
        if (rc == 0) {
            if (slfm_json_int(o, "window", true, source, &window) < 0 ||
                slfm_json_number(o, "kappa", true, source, &kappa) < 0)
                rc = -1;
            json_decref(o);
        }
        if (rc == 0) {
            p->window = window > 0 && window < 1 << 20 ? (int)window : -1;
            p->kappa = (float)kappa;
            p->compensate = true;
            if (slfm_tw_adaptive_validate(p, 1 << 20, 1 << 20) != 0)
                rc = slfm_error_prefix(source);
            *on = rc == 0;
        }
    }
    slfm_safetensors_free(&st);
    return rc;
}

int slfm_motion_corrector_create(const slfm_motion_config *c, slfm_motion_corrector **out)
{
    *out = NULL;
    if (c->method < SLFM_MOTION_OFF || c->method > SLFM_MOTION_FLOW)
        return slfm_fail("motion correction: unknown method %d", (int)c->method);
    /* The window's fit to the view is checked per call; here only what no view size can fix. */
    if ((c->method == SLFM_MOTION_ADAPTIVE || c->method == SLFM_MOTION_COMPENSATE) &&
        slfm_tw_adaptive_validate(&c->adaptive, 1 << 20, 1 << 20) != 0)
        return slfm_error_prefix("motion correction");
    if ((c->method == SLFM_MOTION_FLOW || (c->method == SLFM_MOTION_TWNET && c->twnet_flow)) &&
        slfm_tw_flow_validate(&c->flow, 1 << 20, 1 << 20) != 0)
        return slfm_error_prefix("motion correction");
    if (slfm_tw_order_validate(c->order) != 0)
        return slfm_error_prefix("motion correction");
    if (c->method == SLFM_MOTION_TW && !(c->r >= 0 && c->r <= 1))
        return slfm_fail("motion correction: r = %g outside [0, 1]", c->r);
    if (c->method == SLFM_MOTION_TWNET && (!c->model_path || !*c->model_path))
        return slfm_fail("motion correction: method twnet needs a model file");
    slfm_motion_corrector *mc = calloc(1, sizeof *mc);
    if (!mc)
        return slfm_fail("motion correction: out of memory");
    mc->config = *c;
    if (c->method == SLFM_MOTION_TWNET) {
        mc->model_path = strdup(c->model_path);
        if (!mc->model_path || slfm_twnet_init(&mc->net) != 0) {
            free(mc->model_path);
            free(mc);
            return slfm_fail("motion correction: out of memory");
        }
        mc->has_net = true;
        if (slfm_twnet_load(&mc->net, c->model_path) != 0 ||
            read_model_compensation(c->model_path, &mc->net_compensates, &mc->net_compensation) != 0) {
            slfm_motion_corrector_free(mc);
            return slfm_error_prefix("TW-Net model");
        }
    }
    mc->config.model_path = mc->model_path;
    *out = mc;
    return 0;
}

bool slfm_motion_corrector_fuses_flow(const slfm_motion_corrector *mc)
{
    return mc->config.method == SLFM_MOTION_TWNET && mc->config.twnet_flow;
}

bool slfm_motion_corrector_compensates(const slfm_motion_corrector *mc)
{
    return mc->config.method == SLFM_MOTION_ADAPTIVE     ? mc->config.adaptive.compensate
           : mc->config.method == SLFM_MOTION_TWNET      ? mc->net_compensates && !slfm_motion_corrector_fuses_flow(mc)
           : mc->config.method == SLFM_MOTION_COMPENSATE ? true
                                                          : false;
}

void slfm_motion_corrector_free(slfm_motion_corrector *mc)
{
    if (!mc)
        return;
    free_buffers(mc);
    if (mc->has_net)
        slfm_twnet_free(&mc->net);
    free(mc->model_path);
    free(mc);
}

slfm_motion_method slfm_motion_corrector_method(const slfm_motion_corrector *mc) { return mc->config.method; }

static int ensure_buffers(slfm_motion_corrector *mc, int h, int w, int threads)
{
    if (mc->h == h && mc->w == w && mc->threads >= threads)
        return 0;
    free_buffers(mc);
    const bool net = mc->config.method == SLFM_MOTION_TWNET;
    if (slfm_tw_plan_create(h, w, mc->config.order, &mc->plan) != 0)
        return -1;
    mc->work = calloc((size_t)threads, sizeof *mc->work);
    mc->phases = calloc((size_t)threads, sizeof *mc->phases);
    mc->rmap = calloc((size_t)threads, sizeof *mc->rmap);
    mc->scratch = calloc((size_t)threads, sizeof *mc->scratch);
    mc->xt = calloc((size_t)threads, sizeof *mc->xt);
    mc->ascratch = calloc((size_t)threads, sizeof *mc->ascratch);
    mc->comp = calloc((size_t)threads, sizeof *mc->comp);
    mc->threads = threads;
    if (!mc->work || !mc->phases || !mc->rmap || !mc->scratch || !mc->xt || !mc->ascratch || !mc->comp)
        goto oom;
    const bool adaptive = mc->config.method == SLFM_MOTION_ADAPTIVE;
    const bool flow = mc->config.method == SLFM_MOTION_FLOW || slfm_motion_corrector_fuses_flow(mc);
    const bool compensated = (net && mc->net_compensates && !flow) || mc->config.method == SLFM_MOTION_COMPENSATE;
    const size_t scratch_floats = compensated ? slfm_tw_compensated_scratch_floats(mc->plan)
                                              : slfm_tw_plan_scratch_floats(mc->plan);
    for (int i = 0; i < threads; i++) {
        mc->scratch[i] = malloc(sizeof(float) * scratch_floats);
        if (!mc->scratch[i])
            goto oom;
        if (adaptive || flow) {
            /* The full-size X_t, the estimator's scratch and its output (the compensation, or the flow view). */
            const size_t est = adaptive ? slfm_tw_adaptive_scratch_floats(3 * h, 3 * w)
                                        : slfm_tw_flow_scratch_floats(3 * h, 3 * w);
            mc->xt[i] = malloc(sizeof(float) * 81 * (size_t)h * w);
            mc->ascratch[i] = malloc(sizeof(float) * est);
            mc->comp[i] = malloc(sizeof(float) * 9 * (size_t)h * w);
            if (adaptive)
                mc->rmap[i] = malloc(sizeof(float) * 9 * (size_t)h * w);
            if (!mc->xt[i] || !mc->ascratch[i] || !mc->comp[i] || (adaptive && !mc->rmap[i]))
                goto oom;
        }
        if (!net)
            continue;
        if (slfm_twnet_work_create(h, w, SLFM_TWNET_INFER, &mc->work[i]) != 0)
            goto fail;
        mc->phases[i] = malloc(sizeof(float) * 9 * (size_t)h * w);
        if (!mc->rmap[i])
            mc->rmap[i] = malloc(sizeof(float) * 9 * (size_t)h * w);
        if (!mc->phases[i] || !mc->rmap[i])
            goto oom;
    }
    mc->h = h;
    mc->w = w;
    return 0;
oom:
    slfm_fail("motion correction: out of memory for %d view buffers", threads);
fail:
    free_buffers(mc);
    return -1;
}

/* TW(r) with X1 - c as the raw term: comp [n] holds c on entry and X1 - c after (formed there because out
 * may alias x1). */
static void fuse_compensated(const float *x1, float *comp, const float *xt, size_t n, const float *r_map, float *out)
{
    for (size_t i = 0; i < n; i++)
        comp[i] = x1[i] - comp[i];
    slfm_tw_fuse_map(comp, xt, n, r_map, out);
}

/* The flow-compensated view of in [3h][3w] into mc->comp[tid], its X_t left in mc->xt[tid]. */
static int flow_view(slfm_motion_corrector *mc, int tid, const float *in, int h, int w, const slfm_tw_flow_params *fp)
{
    if (slfm_tw_shift_cubic_all(in, h, w, mc->config.order, mc->xt[tid]) != 0)
        return -1;
    slfm_tw_flow_compensate(in, mc->xt[tid], 3 * h, 3 * w, mc->config.order, fp, mc->comp[tid], NULL,
                            mc->ascratch[tid]);
    return 0;
}

int slfm_motion_correct(slfm_motion_corrector *mc, const float *views, int nviews, int height, int width,
                        float *out, float *r_maps)
{
    if (nviews < 1 || height < 3 || width < 3 || height % 3 || width % 3)
        return slfm_fail("motion correction: %d views of %dx%d: need views of whole 3x3 lenslets", nviews,
                         height, width);
    const size_t plane = (size_t)height * width;
    for (int v = 0; v < nviews; v++) {
        long long bad = slfm_find_nonfinite(views + (size_t)v * plane, plane);
        if (bad >= 0)
            return slfm_fail("motion correction: view %d: pixel (%lld, %lld) is not finite", v, bad / width,
                             bad % width);
    }
    const int h = height / 3, w = width / 3;
    const slfm_motion_config *c = &mc->config;
    if (c->method == SLFM_MOTION_OFF) {
        if (out != views)
            memmove(out, views, sizeof(float) * plane * (size_t)nviews);
        if (r_maps)
            for (size_t i = 0; i < plane * (size_t)nviews; i++)
                r_maps[i] = 1.0f;
        return 0;
    }
    /* Windows wider than the view: the largest that fits (the estimator reflects the view once). */
    slfm_tw_adaptive_params ap = c->adaptive;
    const int fit = 2 * (height < width ? height : width) - 3;
    ap.window = ap.window > fit ? fit : ap.window;
    ap.smooth = ap.smooth > fit ? fit : ap.smooth;
    if ((c->method == SLFM_MOTION_ADAPTIVE || c->method == SLFM_MOTION_COMPENSATE) &&
        slfm_tw_adaptive_validate(&ap, height, width) != 0)
        return slfm_error_prefix("motion correction");
    slfm_tw_flow_params fp = c->flow;
    fp.window = fp.window > fit ? fit : fp.window;
    const bool flow = c->method == SLFM_MOTION_FLOW || slfm_motion_corrector_fuses_flow(mc);
    if (flow && slfm_tw_flow_validate(&fp, height, width) != 0)
        return slfm_error_prefix("motion correction");
    int threads = omp_get_max_threads();
    if (threads > nviews)
        threads = nviews;
    if (ensure_buffers(mc, h, w, threads) != 0)
        return -1;
    int failed = 0;
#pragma omp parallel for schedule(dynamic, 1) num_threads(threads)
    for (int v = 0; v < nviews; v++) {
        const float *in = views + (size_t)v * plane;
        float *o = out + (size_t)v * plane;
        const int tid = omp_get_thread_num();
        int rc = 0;
        if (c->method == SLFM_MOTION_TWNET) {
            float *rm = r_maps ? r_maps + (size_t)v * plane : mc->rmap[tid];
            /* With the flow, the network reads the flow-compensated view: its r judges the motion the flow left,
             * not the raw view's (which fused away detail the flow had already restored: docs/motion.md,
             * "Session 17"). */
            if (flow)
                rc = flow_view(mc, tid, in, h, w, &fp);
            if (rc == 0)
                rc = slfm_twnet_normalise(flow ? mc->comp[tid] : in, h, w, mc->phases[tid], NULL, NULL);
            if (rc == 0)
                slfm_twnet_infer(&mc->net, mc->work[tid], mc->phases[tid], rm);
            if (rc == 0 && flow) {
                slfm_tw_fuse_map(mc->comp[tid], mc->xt[tid], plane, rm, o);
            } else if (rc == 0 && mc->net_compensates) {
                /* As in training, the network's r fuses X1 - c with the X_t; c's gains here come from the
                 * lenslet lattice, not every pixel (recon/motion_compensated.h, docs/motion.md "At inference"). */
                slfm_tw_compensated_fuse(mc->plan, in, &mc->net_compensation, rm, o, NULL, mc->scratch[tid]);
            } else if (rc == 0) {
                slfm_tw_plan_correct(mc->plan, in, 1.0, rm, o, mc->scratch[tid]);
            }
        } else if (c->method == SLFM_MOTION_ADAPTIVE) {
            float *rm = r_maps ? r_maps + (size_t)v * plane : mc->rmap[tid];
            rc = slfm_tw_shift_cubic_all(in, h, w, c->order, mc->xt[tid]);
            if (rc == 0) {
                float *comp = mc->comp[tid];
                slfm_tw_adaptive_r(mc->xt[tid], height, width, c->order, &ap, rm, comp, mc->ascratch[tid]);
                /* The estimator needed every X_t anyway: fuse them directly rather than interpolate again.
                 * With compensation the raw term is X1 - c (formed in comp: o may alias in). */
                if (ap.compensate) {
                    fuse_compensated(in, comp, mc->xt[tid], plane, rm, o);
                } else {
                    slfm_tw_fuse_map(in, mc->xt[tid], plane, rm, o);
                }
            }
        } else if (c->method == SLFM_MOTION_FLOW) {
            rc = flow_view(mc, tid, in, h, w, &fp);
            if (rc == 0) /* formed in comp: out may alias the view */
                memcpy(o, mc->comp[tid], sizeof(float) * plane);
            if (r_maps)
                for (size_t i = 0; i < plane; i++)
                    r_maps[(size_t)v * plane + i] = 1.0f;
        } else if (c->method == SLFM_MOTION_COMPENSATE) {
            slfm_tw_compensated_fuse(mc->plan, in, &ap, NULL, o, NULL, mc->scratch[tid]);
            if (r_maps)
                for (size_t i = 0; i < plane; i++)
                    r_maps[(size_t)v * plane + i] = 1.0f;
        } else {
            slfm_tw_plan_correct(mc->plan, in, c->r, NULL, o, mc->scratch[tid]);
            if (r_maps)
                for (size_t i = 0; i < plane; i++)
                    r_maps[(size_t)v * plane + i] = (float)c->r;
        }
        if (rc != 0) {
#pragma omp atomic write
            failed = 1;
        }
    }
    if (failed)
        return slfm_fail("motion correction: out of memory");
    long long bad = slfm_find_nonfinite(out, plane * (size_t)nviews);
    if (bad >= 0)
        return slfm_fail("motion correction: produced a non-finite value at view %lld (a corrupt model?)",
                         bad / (long long)plane);
    return 0;
}
