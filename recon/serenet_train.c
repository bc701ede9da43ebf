#include "recon/serenet_train.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/safetensors.h"
#include "recon/serenet_backward.h"

#include <inttypes.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

struct slfm_serenet_trainer {
    slfm_train_config cfg;
    const slfm_psf *psf;
    slfm_serenet net;
    slfm_adam adam;
    slfm_rng rng;
    long long step;
    int V, D, h, w, oh, ow;
    float *shift;          /* [V][D][2] measurement pixels */
    slfm_projector *proj;
    slfm_serenet_acts acts;
    float *grad;           /* [num_params] */
    float *scratch[2];     /* backward */
    float *lam, *dlam, *sel; /* [k][h][w]: projection, its gradient, the selected measurements */
    float *vol, *dvol;     /* [D][oh][ow]: gain * network output, and the loss's gradient wrt the output */
    float *db;             /* [D][4h][4w] penalty gradient */
    float *in_buf, *meas_buf, *exp_buf; /* [V][h][w] for step_source */
    float *exp_sel;        /* [k][h][w] */
    int *views;            /* [V] permutation scratch */
};

void slfm_train_config_default(slfm_train_config *c)
{
    memset(c, 0, sizeof *c);
    c->patch = 32;
    c->views_per_step = 13;
    c->loss.kind = SLFM_LOSS_NLL_MPG;
    c->loss.mu = 100;
    c->loss.sigma = 2;
    c->nonneg_weight = 1000;
    c->output_gain = 100;
    c->lr = 1e-4;
    c->beta1 = 0.9;
    c->beta2 = 0.999;
    c->eps = 1e-8;
    c->schedule = SLFM_LR_CONSTANT;
    c->lr_final = 1e-5;
    c->total_steps = 1000;
    c->seed = 1;
    c->init = SLFM_INIT_DEFAULT;
}

int slfm_train_config_validate(const slfm_train_config *c, int nviews)
{
    if (c->patch < 1 || c->patch > 4096)
        return slfm_fail("training config: patch %d must be in 1..4096", c->patch);
    if (c->views_per_step < 1 || c->views_per_step > nviews)
        return slfm_fail("training config: views_per_step %d must be in 1..%d", c->views_per_step, nviews);
    if (!(c->loss.sigma >= 0) || !isfinite(c->loss.sigma) || !isfinite(c->loss.mu))
        return slfm_fail("training config: mu %g and sigma %g must be finite, sigma >= 0", c->loss.mu, c->loss.sigma);
    if (!(c->output_gain > 0) || !isfinite(c->output_gain))
        return slfm_fail("training config: output_gain %g must be positive and finite", c->output_gain);
    if (!(c->nonneg_weight >= 0) || !isfinite(c->nonneg_weight))
        return slfm_fail("training config: nonneg_weight %g must be finite and >= 0", c->nonneg_weight);
    if (!(c->lr > 0) || !isfinite(c->lr) || !(c->lr_final >= 0) || !isfinite(c->lr_final))
        return slfm_fail("training config: learning rates %g, %g must be positive and finite", c->lr, c->lr_final);
    if (!(c->beta1 >= 0 && c->beta1 < 1) || !(c->beta2 >= 0 && c->beta2 < 1) || !(c->eps > 0))
        return slfm_fail("training config: Adam betas (%g, %g) must lie in [0, 1), eps %g > 0", c->beta1, c->beta2,
                         c->eps);
    if (c->total_steps < 1)
        return slfm_fail("training config: total_steps %lld must be positive", c->total_steps);
    if (c->schedule != SLFM_LR_CONSTANT && c->schedule != SLFM_LR_COSINE)
        return slfm_fail("training config: unknown learning-rate schedule %d", (int)c->schedule);
    if (c->init != SLFM_INIT_DEFAULT && c->init != SLFM_INIT_REFOCUS)
        return slfm_fail("training config: unknown initialisation %d", (int)c->init);
    return 0;
}

char *slfm_train_config_to_json(const slfm_train_config *c)
{
    json_t *o = json_object();
    json_object_set_new(o, "patch", json_integer(c->patch));
    json_object_set_new(o, "views_per_step", json_integer(c->views_per_step));
    json_object_set_new(o, "loss", json_string(slfm_loss_kind_name(c->loss.kind)));
    json_object_set_new(o, "mu", json_real(c->loss.mu));
    json_object_set_new(o, "sigma", json_real(c->loss.sigma));
    json_object_set_new(o, "nonneg_weight", json_real(c->nonneg_weight));
    json_object_set_new(o, "output_gain", json_real(c->output_gain));
    json_object_set_new(o, "lr", json_real(c->lr));
    json_object_set_new(o, "beta1", json_real(c->beta1));
    json_object_set_new(o, "beta2", json_real(c->beta2));
    json_object_set_new(o, "eps", json_real(c->eps));
    json_object_set_new(o, "schedule", json_string(c->schedule == SLFM_LR_COSINE ? "cosine" : "constant"));
    json_object_set_new(o, "lr_final", json_real(c->lr_final));
    json_object_set_new(o, "total_steps", json_integer(c->total_steps));
    json_object_set_new(o, "seed", json_integer((json_int_t)c->seed));
    json_object_set_new(o, "init", json_string(c->init == SLFM_INIT_REFOCUS ? "refocus" : "default"));
    json_object_set_new(o, "otf_cache_bytes", json_integer((json_int_t)c->otf_cache_bytes));
    char *s = json_dumps(o, JSON_COMPACT | JSON_SORT_KEYS | JSON_REAL_PRECISION(17));
    json_decref(o);
    return s;
}

int slfm_train_config_from_json(slfm_train_config *c, const char *text, const char *source)
{
    json_t *o;
    if (slfm_json_parse_object(text, strlen(text), source, &o) != 0)
        return -1;
    static const char *const known[] = {"patch", "views_per_step", "loss", "mu", "sigma", "nonneg_weight", "output_gain", "lr",
                                        "beta1", "beta2", "eps", "schedule", "lr_final", "total_steps", "seed",
                                        "init", "otf_cache_bytes", NULL};
    slfm_train_config n = *c;
    long long i;
    const char *s;
    int rc = slfm_json_reject_unknown(o, known, source);
    if (rc == 0 && (rc = slfm_json_int(o, "patch", false, source, &i)) == 1)
        n.patch = (int)i;
    if (rc >= 0 && (rc = slfm_json_int(o, "views_per_step", false, source, &i)) == 1)
        n.views_per_step = (int)i;
    if (rc >= 0 && (rc = slfm_json_string(o, "loss", false, source, &s)) == 1)
        rc = slfm_loss_kind_parse(s, &n.loss.kind) == 0 ? 1 : -1;
    if (rc >= 0)
        rc = slfm_json_number(o, "mu", false, source, &n.loss.mu);
    if (rc >= 0)
        rc = slfm_json_number(o, "sigma", false, source, &n.loss.sigma);
    if (rc >= 0)
        rc = slfm_json_number(o, "nonneg_weight", false, source, &n.nonneg_weight);
    if (rc >= 0)
        rc = slfm_json_number(o, "output_gain", false, source, &n.output_gain);
    if (rc >= 0)
        rc = slfm_json_number(o, "lr", false, source, &n.lr);
    if (rc >= 0)
        rc = slfm_json_number(o, "beta1", false, source, &n.beta1);
    if (rc >= 0)
        rc = slfm_json_number(o, "beta2", false, source, &n.beta2);
    if (rc >= 0)
        rc = slfm_json_number(o, "eps", false, source, &n.eps);
    if (rc >= 0 && (rc = slfm_json_string(o, "schedule", false, source, &s)) == 1) {
        if (strcmp(s, "constant") == 0)
            n.schedule = SLFM_LR_CONSTANT;
        else if (strcmp(s, "cosine") == 0)
            n.schedule = SLFM_LR_COSINE;
        else
            rc = slfm_fail("%s: field 'schedule': '%s' is not 'constant' or 'cosine'", source, s);
    }
    if (rc >= 0)
        rc = slfm_json_number(o, "lr_final", false, source, &n.lr_final);
    if (rc >= 0 && (rc = slfm_json_int(o, "total_steps", false, source, &i)) == 1)
        n.total_steps = i;
    if (rc >= 0 && (rc = slfm_json_int(o, "seed", false, source, &i)) == 1) {
        if (i < 0)
            rc = slfm_fail("%s: field 'seed': %lld must not be negative", source, i);
        n.seed = (uint64_t)i;
    }
    if (rc >= 0 && (rc = slfm_json_string(o, "init", false, source, &s)) == 1) {
        if (strcmp(s, "default") == 0)
            n.init = SLFM_INIT_DEFAULT;
        else if (strcmp(s, "refocus") == 0)
            n.init = SLFM_INIT_REFOCUS;
        else
            rc = slfm_fail("%s: field 'init': '%s' is not 'default' or 'refocus'", source, s);
    }
    if (rc >= 0 && (rc = slfm_json_int(o, "otf_cache_bytes", false, source, &i)) == 1) {
        if (i < 0)
            rc = slfm_fail("%s: field 'otf_cache_bytes': %lld must not be negative", source, i);
        n.otf_cache_bytes = (size_t)i;
    }
    json_decref(o);
    if (rc < 0)
        return -1;
    *c = n;
    return 0;
}

void slfm_trainer_free(slfm_serenet_trainer *t)
{
    if (!t)
        return;
    slfm_serenet_free(&t->net);
    slfm_adam_free(&t->adam);
    slfm_projector_free(t->proj);
    slfm_serenet_acts_free(&t->acts);
    free(t->shift);
    free(t->grad);
    free(t->scratch[0]);
    free(t->scratch[1]);
    free(t->lam);
    free(t->dlam);
    free(t->sel);
    free(t->vol);
    free(t->dvol);
    free(t->db);
    free(t->in_buf);
    free(t->meas_buf);
    free(t->exp_buf);
    free(t->exp_sel);
    free(t->views);
    free(t);
}

/* SLFM_INIT_REFOCUS (serenet_train.h), applied to default weights with zero biases. */
static int init_refocus(slfm_serenet *net, const slfm_psf *psf, double output_gain)
{
    /* The projection of a volume that is c at every voxel is, per view, c * sum_d sum H_{a,d}; the
     * refocused stack of views with mean m is ~m at every depth, so this gain makes the initial
     * projection's mean that of the views (in double: 101 depths of small kernels). */
    double psf_sum = 0;
    for (int a = 0; a < psf->nviews; a++)
        for (int d = 0; d < psf->ndepths; d++) {
            const int side = 2 * psf->radius[d] + 1;
            const float *k = slfm_psf_kernel(psf, a, d);
            for (int i = 0; i < side * side; i++)
                psf_sum += k[i];
        }
    psf_sum /= psf->nviews;
    if (!(psf_sum > 0) || !isfinite(psf_sum))
        return slfm_fail("trainer: refocus initialisation: the PSF's mean total %g is not positive", psf_sum);
    const int centre = 13; /* tap (1, 1, 1) of a 3x3x3 kernel */
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        const int cin = net->cin[i], cout = net->cout[i];
        float *w = net->params + net->offset[2 * i];
        const double scale = i == SLFM_SERENET_CONVS - 1 ? 1.0 / (output_gain * psf_sum) : 1.0;
        for (size_t k = 0; k < (size_t)cout * cin * 27; k++)
            w[k] = (float)(scale * SLFM_REFOCUS_PERTURB * w[k]);
        if (i == 0)
            for (int a = 0; a < cin; a++) /* output channel 0: the mean of the views */
                w[(size_t)a * 27 + centre] += (float)(1.0 / cin);
        else
            w[centre] += (float)scale; /* channel 0 -> channel 0 */
    }
    return 0;
}

int slfm_trainer_create(const slfm_train_config *cfg, const slfm_psf *psf, const slfm_serenet *init,
                        slfm_serenet_trainer **out)
{
    *out = NULL;
    if (slfm_train_config_validate(cfg, psf->nviews) != 0)
        return -1;
    if (init && init->nviews != psf->nviews)
        return slfm_fail("trainer: the starting model has %d input views, the PSF %d", init->nviews, psf->nviews);
    for (int a = 0; init && a < psf->nviews; a++)
        if (init->view_index[a] != psf->views[a].index)
            return slfm_fail("trainer: the starting model's input %d is view %d, the PSF's view %d", a,
                             init->view_index[a], psf->views[a].index);
    slfm_serenet_trainer *t = calloc(1, sizeof *t);
    if (!t)
        return slfm_fail("trainer: out of memory");
    t->cfg = *cfg;
    t->psf = psf;
    t->V = psf->nviews;
    t->D = psf->ndepths;
    t->h = t->w = cfg->patch;
    const int nnum = psf->optics.nnum, scan = psf->optics.scan;
    t->oh = t->ow = (int)nearbyint((double)cfg->patch * nnum / scan);
    if (slfm_serenet_init(&t->net, t->V) != 0)
        goto fail;
    if (init)
        memcpy(t->net.params, init->params, sizeof(float) * t->net.num_params);
    else {
        /* PyTorch's default weights, biases zero. With zero biases the LeakyReLU network is positively
         * homogeneous: its initial output scales with the input's brightness, and the default weight
         * bound happens to give about the right gain (an initial projection within ~2x of the measured
         * counts on the 63x preset). With random biases the initial output is an input-independent
         * constant that dominates the 1e-4-ish signal path: on the 63x preset a projection of about -58
         * photo-electrons for every patch, dim or bright, everything below the clamp, and 814 steps did
         * not recover from it (models/serenet-63x-1.4.md). */
        slfm_serenet_init_random(&t->net, cfg->seed);
        for (int i = 0; i < SLFM_SERENET_CONVS; i++)
            memset(t->net.params + t->net.offset[2 * i + 1], 0, sizeof(float) * (size_t)t->net.cout[i]);
        if (cfg->init == SLFM_INIT_REFOCUS && init_refocus(&t->net, psf, cfg->output_gain) != 0)
            goto fail;
    }
    snprintf(t->net.preset, sizeof t->net.preset, "%s", psf->optics.preset);
    t->net.nnum = nnum;
    t->net.scan = scan;
    for (int a = 0; a < t->V; a++)
        t->net.view_index[a] = psf->views[a].index;
    if (init)
        t->net.slope = init->slope;
    if (slfm_adam_init(&t->adam, t->net.num_params, cfg->lr, cfg->beta1, cfg->beta2, cfg->eps) != 0)
        goto fail;
    slfm_rng_seed(&t->rng, cfg->seed ^ 0x5e2e7e7ull);
    /* Decomposition shifts: the PSF centroids (volume pixels) in measurement pixels. */
    const size_t nshift = (size_t)t->V * t->D * 2;
    t->shift = malloc(sizeof(float) * nshift);
    if (!t->shift)
        goto oom;
    const float to_measure = (float)scan / (float)nnum;
    for (size_t i = 0; i < nshift; i++)
        t->shift[i] = psf->centroid[i] * to_measure;
    slfm_projector_options po = {.depth_first = 0, .depth_count = t->D, .height = t->oh, .width = t->ow,
                                 .mheight = t->h, .mwidth = t->w, .otf_cache_bytes = cfg->otf_cache_bytes};
    if (cfg->otf_cache_bytes == 0) {
        /* Everything: a first projector tells how much that is. */
        slfm_projector *probe;
        po.otf_cache_bytes = 1;
        if (slfm_projector_create(psf, &po, &probe) != 0)
            goto fail;
        slfm_projector_stats st;
        slfm_projector_get_stats(probe, &st);
        slfm_projector_free(probe);
        po.otf_cache_bytes = st.otf_bytes_all + 1;
    }
    if (slfm_projector_create(psf, &po, &t->proj) != 0)
        goto fail;
    if (slfm_serenet_acts_alloc(&t->acts, &t->net, t->D, t->h, t->w) != 0)
        goto fail;
    const size_t ns = slfm_serenet_backward_scratch(&t->acts), kmax = (size_t)t->V * t->h * t->w;
    const size_t nvol = (size_t)t->D * t->oh * t->ow, nb = (size_t)t->D * 16 * t->h * t->w;
    t->grad = malloc(sizeof(float) * t->net.num_params);
    t->scratch[0] = malloc(sizeof(float) * ns);
    t->scratch[1] = malloc(sizeof(float) * ns);
    t->lam = malloc(sizeof(float) * kmax);
    t->dlam = malloc(sizeof(float) * kmax);
    t->sel = malloc(sizeof(float) * kmax);
    t->vol = malloc(sizeof(float) * nvol);
    t->dvol = malloc(sizeof(float) * nvol);
    t->db = malloc(sizeof(float) * nb);
    t->in_buf = malloc(sizeof(float) * kmax);
    t->meas_buf = malloc(sizeof(float) * kmax);
    t->exp_buf = malloc(sizeof(float) * kmax);
    t->exp_sel = malloc(sizeof(float) * kmax);
    t->views = malloc(sizeof(int) * (size_t)t->V);
    if (!t->grad || !t->scratch[0] || !t->scratch[1] || !t->lam || !t->dlam || !t->sel || !t->vol || !t->dvol || !t->db ||
        !t->in_buf || !t->meas_buf || !t->exp_buf || !t->exp_sel || !t->views)
        goto oom;
    *out = t;
    return 0;
oom:
    slfm_fail("trainer: out of memory for a %d x %d x %d patch", t->D, t->h, t->w);
fail:
    slfm_trainer_free(t);
    return -1;
}

static double now_s(void) { return omp_get_wtime(); }

/* Forward, loss over the given views, backward into t->grad (overwritten). */
static int loss_and_grad(slfm_serenet_trainer *t, const float *input, const float *meas, const int *views, int k,
                         slfm_train_stats *st)
{
    const size_t plane = (size_t)t->h * t->w, nin = (size_t)t->V * plane;
    long long bad = slfm_find_nonfinite(input, nin);
    if (bad >= 0)
        return slfm_fail("trainer: network input view %lld has a non-finite value at pixel %lld", bad / (long long)plane,
                         bad % (long long)plane);
    if ((bad = slfm_find_nonfinite(meas, nin)) >= 0)
        return slfm_fail("trainer: measured view %lld has a non-finite value at pixel %lld", bad / (long long)plane,
                         bad % (long long)plane);
    double t0 = now_s();
    if (slfm_serenet_forward_plain(&t->net, &t->acts, input, t->shift) != 0)
        return -1;
    /* The volume the loss projects: the network's output times the output gain (what inference's
     * reference scaling multiplies by). */
    const float *out = t->acts.mem + t->acts.offset[SLFM_SERENET_STAGE_OUTPUT];
    const float *b = t->acts.mem + t->acts.offset[SLFM_SERENET_STAGE_CONV1 + 8];
    const size_t nvol = (size_t)t->D * t->oh * t->ow;
    const float gain = (float)t->cfg.output_gain;
    float *vol = t->vol;
#pragma omp parallel for schedule(static)
    for (size_t i = 0; i < nvol; i++)
        vol[i] = gain * out[i];
    double t1 = now_s();
    if (slfm_projector_forward(t->proj, vol, views, k, t->lam) != 0)
        return slfm_error_prefix("trainer: projection of the network's volume");
    for (int j = 0; j < k; j++)
        memcpy(t->sel + (size_t)j * plane, meas + (size_t)views[j] * plane, sizeof(float) * plane);
    double data_loss;
    if (slfm_loss_mean(&t->cfg.loss, t->lam, t->sel, (size_t)k * plane, &data_loss, t->dlam) != 0)
        return -1;
    /* Non-negativity: w * mean(|b| - b); d/db = w / n * (sign(b) - 1) (PyTorch's sign(0) = 0). */
    const size_t nb = (size_t)t->D * t->acts.height[SLFM_SERENET_STAGE_CONV1 + 8] *
                      t->acts.width[SLFM_SERENET_STAGE_CONV1 + 8];
    const double wn = t->cfg.nonneg_weight / (double)nb;
#pragma omp parallel for schedule(static)
    for (size_t i = 0; i < nb; i++)
        t->db[i] = (float)(b[i] > 0 ? 0.0 : b[i] < 0 ? -2.0 * wn : -wn);
    double pen = 0; /* in order: the same sum whatever the thread count */
    for (size_t i = 0; i < nb; i++)
        pen += b[i] < 0 ? -2.0 * (double)b[i] : 0.0;
    const double nonneg = wn * pen;
    double t2 = now_s();
    if (slfm_projector_backward(t->proj, t->dlam, views, k, t->dvol) != 0)
        return slfm_error_prefix("trainer: back projection of the loss gradient");
#pragma omp parallel for schedule(static)
    for (size_t i = 0; i < nvol; i++)
        t->dvol[i] *= gain;
    double t3 = now_s();
    memset(t->grad, 0, sizeof(float) * t->net.num_params);
    if (slfm_serenet_backward(&t->net, &t->acts, t->dvol, t->cfg.nonneg_weight > 0 ? t->db : NULL, t->grad,
                              t->scratch[0], t->scratch[1]) != 0)
        return -1;
    double t4 = now_s();
    if (st) {
        st->data_loss = data_loss;
        st->nonneg_loss = nonneg;
        st->loss = data_loss + nonneg;
        st->seconds_forward += t1 - t0;
        st->seconds_project += (t2 - t1) + (t3 - t2);
        st->seconds_backward += t4 - t3;
    }
    return 0;
}

int slfm_trainer_loss_grad(slfm_serenet_trainer *t, const float *input, const float *meas, const int *views, int k,
                           double *loss, float *grad)
{
    for (int j = 0; j < k; j++)
        if (views[j] < 0 || views[j] >= t->V)
            return slfm_fail("trainer: view %d of %d", views[j], t->V);
    slfm_train_stats st;
    memset(&st, 0, sizeof st);
    if (loss_and_grad(t, input, meas, views, k, &st) != 0)
        return -1;
    *loss = st.loss;
    memcpy(grad, t->grad, sizeof(float) * t->net.num_params);
    return 0;
}

static double lr_at(const slfm_train_config *c, long long step)
{
    return c->schedule == SLFM_LR_COSINE ? slfm_lr_cosine(c->lr, c->lr_final, step, c->total_steps) : c->lr;
}

int slfm_trainer_step(slfm_serenet_trainer *t, const float *input, const float *meas, const float *expected,
                      slfm_train_stats *st)
{
    slfm_train_stats local = {0}; /* seconds_data is read below */
    if (!st)
        st = &local;
    const double data_s = st->seconds_data;
    memset(st, 0, sizeof *st);
    st->seconds_data = data_s;
    /* k of the V views without replacement: a partial Fisher-Yates shuffle of 0..V-1. */
    for (int a = 0; a < t->V; a++)
        t->views[a] = a;
    const int k = t->cfg.views_per_step;
    for (int j = 0; j < k; j++) {
        const int r = j + (int)slfm_rng_below(&t->rng, (uint32_t)(t->V - j));
        const int tmp = t->views[j];
        t->views[j] = t->views[r];
        t->views[r] = tmp;
    }
    if (loss_and_grad(t, input, meas, t->views, k, st) != 0)
        return slfm_error_prefix("training step %lld", t->step + 1);
    st->oracle_loss = NAN;
    if (expected) {
        /* The loss of the truth: lambda = the expected counts themselves. */
        const size_t plane = (size_t)t->h * t->w;
        for (int j = 0; j < k; j++)
            memcpy(t->exp_sel + (size_t)j * plane, expected + (size_t)t->views[j] * plane, sizeof(float) * plane);
        if (slfm_loss_mean(&t->cfg.loss, t->exp_sel, t->sel, (size_t)k * plane, &st->oracle_loss, NULL) != 0)
            return slfm_error_prefix("training step %lld: loss of the expected counts", t->step + 1);
    }
    if (!isfinite(st->loss))
        return slfm_fail("training step %lld: the loss is not finite", t->step + 1);
    st->lr = lr_at(&t->cfg, t->step);
    t->adam.lr = st->lr;
    if (slfm_adam_step(&t->adam, t->net.params, t->grad) != 0)
        return slfm_error_prefix("training step %lld", t->step + 1);
    t->step++;
    st->step = t->step;
    return 0;
}

int slfm_trainer_step_source(slfm_serenet_trainer *t, const slfm_train_source *src, slfm_train_stats *st)
{
    slfm_train_stats local;
    if (!st)
        st = &local;
    const double t0 = now_s();
    const int known = src->next(src->ctx, &t->rng, t->in_buf, t->meas_buf, t->exp_buf);
    if (known < 0)
        return slfm_error_prefix("training step %lld: data", t->step + 1);
    st->seconds_data = now_s() - t0;
    return slfm_trainer_step(t, t->in_buf, t->meas_buf, known == 1 ? t->exp_buf : NULL, st);
}

const slfm_serenet *slfm_trainer_net(const slfm_serenet_trainer *t) { return &t->net; }
slfm_serenet *slfm_trainer_net_mut(slfm_serenet_trainer *t) { return &t->net; }
const slfm_train_config *slfm_trainer_config(const slfm_serenet_trainer *t) { return &t->cfg; }
long long slfm_trainer_steps_done(const slfm_serenet_trainer *t) { return t->step; }
slfm_rng *slfm_trainer_rng(slfm_serenet_trainer *t) { return &t->rng; }
slfm_projector *slfm_trainer_projector(slfm_serenet_trainer *t) { return t->proj; }
const float *slfm_trainer_shift(const slfm_serenet_trainer *t) { return t->shift; }

/* ---- Files -------------------------------------------------------------------------------------- */

int slfm_trainer_save_model(const slfm_serenet_trainer *t, const char *path)
{
    slfm_serenet copy = t->net;
    copy.trained = true;
    return slfm_serenet_save(&copy, path);
}

static void fill_entry(slfm_st_entry *e, const char *name, const float *data, int ndim, const int64_t *shape)
{
    memset(e, 0, sizeof *e);
    e->name = name;
    e->data = data;
    e->ndim = ndim;
    for (int i = 0; i < ndim; i++)
        e->shape[i] = shape[i];
}

int slfm_trainer_save_checkpoint(const slfm_serenet_trainer *t, const char *path, const char *extra)
{
    const slfm_serenet *net = &t->net;
    slfm_st_entry e[SLFM_SERENET_TENSORS + 2];
    for (int k = 0; k < SLFM_SERENET_TENSORS; k++) {
        const int i = k / 2;
        const int64_t wshape[5] = {net->cout[i], net->cin[i], 3, 3, 3}, bshape[1] = {net->cout[i]};
        fill_entry(&e[k], slfm_serenet_tensor_name(k), net->params + net->offset[k], k % 2 ? 1 : 5,
                   k % 2 ? bshape : wshape);
    }
    const int64_t n[1] = {(int64_t)net->num_params};
    fill_entry(&e[SLFM_SERENET_TENSORS], "adam.m", t->adam.m, 1, n);
    fill_entry(&e[SLFM_SERENET_TENSORS + 1], "adam.v", t->adam.v, 1, n);
    char step[32], adam_t[32], rng[96], nnum[16], scan[16], slope[32];
    snprintf(step, sizeof step, "%lld", t->step);
    snprintf(adam_t, sizeof adam_t, "%lld", t->adam.t);
    snprintf(rng, sizeof rng, "%016" PRIx64 "%016" PRIx64 "%016" PRIx64 "%016" PRIx64, t->rng.s[0], t->rng.s[1],
             t->rng.s[2], t->rng.s[3]);
    snprintf(nnum, sizeof nnum, "%d", net->nnum);
    snprintf(scan, sizeof scan, "%d", net->scan);
    snprintf(slope, sizeof slope, "%.9g", (double)net->slope);
    char *config = slfm_train_config_to_json(&t->cfg);
    json_t *va = json_array();
    for (int k = 0; k < net->nviews; k++)
        json_array_append_new(va, json_integer(net->view_index[k]));
    char *views = json_dumps(va, JSON_COMPACT);
    json_decref(va);
    if (!config || !views) {
        free(config);
        free(views);
        return slfm_fail("%s: cannot serialise the checkpoint's metadata", path);
    }
    const char *keys[] = {"format", "version", "preset", "nnum", "scan", "negative_slope", "scaling", "views",
                          "step", "adam_t", "rng", "config", "extra"};
    const char *vals[] = {"slfm-serenet-checkpoint", "1", net->preset, nnum, scan, slope, net->scaling, views,
                          step, adam_t, rng, config, extra};
    const int rc = slfm_safetensors_write_f32(path, e, SLFM_SERENET_TENSORS + 2, keys, vals, extra ? 13 : 12);
    free(config);
    free(views);
    return rc;
}

static int parse_ll(const char *s, const char *path, const char *key, long long *out)
{
    char *end;
    if (!s)
        return slfm_fail("%s: checkpoint metadata '%s' is missing", path, key);
    long long v = strtoll(s, &end, 10);
    if (end == s || *end || v < 0)
        return slfm_fail("%s: checkpoint metadata '%s' = '%.40s' is not a count", path, key, s);
    *out = v;
    return 0;
}

static int open_checkpoint(const char *path, slfm_safetensors *st)
{
    if (slfm_safetensors_load(path, (size_t)1 << 30, st) != 0)
        return -1;
    const char *fmt = slfm_safetensors_meta(st, "format");
    if (!fmt || strcmp(fmt, "slfm-serenet-checkpoint") != 0) {
        slfm_safetensors_free(st);
        return slfm_fail("%s: not a SeReNet training checkpoint (metadata 'format' is '%.40s')", path,
                         fmt ? fmt : "");
    }
    return 0;
}

int slfm_checkpoint_read_config(const char *path, slfm_train_config *cfg, char **extra)
{
    slfm_safetensors st;
    if (extra)
        *extra = NULL;
    if (open_checkpoint(path, &st) != 0)
        return -1;
    const char *c = slfm_safetensors_meta(&st, "config"), *x = slfm_safetensors_meta(&st, "extra");
    int rc = c ? 0 : slfm_fail("%s: checkpoint metadata 'config' is missing", path);
    if (rc == 0) {
        slfm_train_config_default(cfg);
        rc = slfm_train_config_from_json(cfg, c, path);
    }
    if (rc == 0 && extra && x && !(*extra = strdup(x)))
        rc = slfm_fail("out of memory");
    slfm_safetensors_free(&st);
    return rc;
}

/* Fields that must match for a resume to continue the same run. */
static int config_compatible(const slfm_train_config *a, const slfm_train_config *b, const char *path)
{
#define SAME(f, name)                                                                                            \
    if (a->f != b->f)                                                                                            \
        return slfm_fail("%s: the checkpoint was made with a different %s", path, name);
    SAME(patch, "patch");
    SAME(views_per_step, "views_per_step");
    SAME(loss.kind, "loss");
    SAME(loss.mu, "mu");
    SAME(loss.sigma, "sigma");
    SAME(nonneg_weight, "nonneg_weight");
    SAME(output_gain, "output_gain");
    SAME(lr, "lr");
    SAME(beta1, "beta1");
    SAME(beta2, "beta2");
    SAME(eps, "eps");
    SAME(schedule, "schedule");
    SAME(seed, "seed");
    SAME(init, "initialisation");
#undef SAME
    return 0;
}

int slfm_trainer_load_checkpoint(slfm_serenet_trainer *t, const char *path, char **extra)
{
    if (extra)
        *extra = NULL;
    slfm_safetensors st;
    if (open_checkpoint(path, &st) != 0)
        return -1;
    int rc = 0;
    slfm_serenet loaded;
    memset(&loaded, 0, sizeof loaded);
    slfm_train_config cfg;
    slfm_train_config_default(&cfg);
    const char *c = slfm_safetensors_meta(&st, "config");
    if (!c)
        rc = slfm_fail("%s: checkpoint metadata 'config' is missing", path);
    if (rc == 0)
        rc = slfm_train_config_from_json(&cfg, c, path);
    if (rc == 0)
        rc = config_compatible(&cfg, &t->cfg, path);
    /* The model part: every SeReNet tensor, checked as a model file is (the extra tensors aside). */
    const slfm_st_tensor *tm = NULL, *tv = NULL;
    if (rc == 0) {
        tm = slfm_safetensors_find(&st, "adam.m");
        tv = slfm_safetensors_find(&st, "adam.v");
        const size_t want = sizeof(float) * t->net.num_params;
        if (!tm || !tv || strcmp(tm->dtype, "F32") || strcmp(tv->dtype, "F32") || tm->end - tm->begin != want ||
            tv->end - tv->begin != want)
            rc = slfm_fail("%s: tensors 'adam.m' and 'adam.v' must be F32 [%zu]", path, t->net.num_params);
    }
    if (rc == 0) {
        /* Parse the model tensors through the model loader on a view without the Adam tensors. */
        slfm_safetensors model = st;
        slfm_st_tensor *keep = malloc(sizeof *keep * st.ntensors);
        if (!keep)
            rc = slfm_fail("out of memory");
        size_t nk = 0;
        for (size_t i = 0; rc == 0 && i < st.ntensors; i++)
            if (strncmp(st.tensors[i].name, "adam.", 5) != 0)
                keep[nk++] = st.tensors[i];
        model.tensors = keep;
        model.ntensors = nk;
        model.owned = NULL;
        model.nmeta = 0; /* the model loader would reject the checkpoint's format; the trainer has the rest */
        if (rc == 0)
            rc = slfm_serenet_from_safetensors(&model, path, &loaded);
        free(keep);
    }
    if (rc == 0 && loaded.nviews != t->net.nviews)
        rc = slfm_fail("%s: the checkpoint's network has %d views, the trainer's %d", path, loaded.nviews, t->net.nviews);
    long long step = 0, adam_t = 0;
    slfm_rng rng;
    if (rc == 0)
        rc = parse_ll(slfm_safetensors_meta(&st, "step"), path, "step", &step);
    if (rc == 0)
        rc = parse_ll(slfm_safetensors_meta(&st, "adam_t"), path, "adam_t", &adam_t);
    if (rc == 0) {
        const char *r = slfm_safetensors_meta(&st, "rng");
        if (!r || strlen(r) != 64)
            rc = slfm_fail("%s: checkpoint metadata 'rng' must be 64 hex digits", path);
        for (int i = 0; rc == 0 && i < 4; i++) {
            char part[17], *end;
            memcpy(part, r + 16 * i, 16);
            part[16] = '\0';
            rng.s[i] = strtoull(part, &end, 16);
            if (*end)
                rc = slfm_fail("%s: checkpoint metadata 'rng' must be 64 hex digits", path);
        }
    }
    if (rc == 0) {
        memcpy(t->net.params, loaded.params, sizeof(float) * t->net.num_params);
        t->net.slope = loaded.slope;
        slfm_safetensors_read_f32(&st, tm, t->adam.m);
        slfm_safetensors_read_f32(&st, tv, t->adam.v);
        if (slfm_find_nonfinite(t->adam.m, t->adam.n) >= 0 || slfm_find_nonfinite(t->adam.v, t->adam.n) >= 0)
            rc = slfm_fail("%s: the optimiser state holds non-finite values", path);
    }
    if (rc == 0) {
        t->adam.t = adam_t;
        t->step = step;
        t->rng = rng;
        const char *x = slfm_safetensors_meta(&st, "extra");
        if (extra && x && !(*extra = strdup(x)))
            rc = slfm_fail("out of memory");
    }
    if (loaded.params)
        slfm_serenet_free(&loaded);
    slfm_safetensors_free(&st);
    return rc;
}
