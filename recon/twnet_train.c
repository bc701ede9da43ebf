#include "recon/twnet_train.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/motion_temporal.h"
#include "recon/rng.h"
#include "recon/safetensors.h"

#include <inttypes.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- Samples ---- */

int slfm_twnet_sample_alloc(slfm_twnet_sample *s, int h, int w)
{
    memset(s, 0, sizeof *s);
    if (h < 1 || w < 1)
        return slfm_fail("twnet sample: empty crop %dx%d", 3 * h, 3 * w);
    const size_t n = (size_t)9 * h * w;
    s->h = h;
    s->w = w;
    s->phases = malloc(sizeof(float) * n);
    s->x1 = malloc(sizeof(float) * n);
    s->x = malloc(sizeof(float) * 9 * n);
    s->target = malloc(sizeof(float) * n);
    s->mask = malloc(n);
    s->comp = malloc(sizeof(float) * n);
    /* Shared by the temporal test (3n) and the adaptive estimator (its own count, the larger). */
    s->scratch = malloc(sizeof(float) * slfm_tw_adaptive_scratch_floats(3 * h, 3 * w));
    if (!s->phases || !s->x1 || !s->x || !s->target || !s->mask || !s->scratch || !s->comp) {
        slfm_twnet_sample_free(s);
        return slfm_fail("twnet sample: out of memory");
    }
    return 0;
}

void slfm_twnet_sample_free(slfm_twnet_sample *s)
{
    free(s->phases);
    free(s->x1);
    free(s->x);
    free(s->target);
    free(s->mask);
    free(s->scratch);
    free(s->comp);
    memset(s, 0, sizeof *s);
}

int slfm_twnet_sample_make(slfm_twnet_sample *s, const float *crop, float lo, float hi, const int *order,
                           const slfm_twnet_target_rule *rule)
{
    const int h = s->h, w = s->w;
    const size_t n = (size_t)9 * h * w;
    const double scale = slfm_twnet_range_scale(lo, hi);
    for (size_t i = 0; i < n; i++)
        s->x1[i] = (float)(((double)crop[i] - lo) * scale);
    slfm_tw_split_phases(s->x1, h, w, s->phases);
    for (size_t i = 0; i < n; i++)
        s->phases[i] = s->phases[i] > 0 ? s->phases[i] : 0.0f;
    if (slfm_tw_shift_cubic_all(s->x1, h, w, order, s->x) != 0)
        return -1;
    if (rule->still) {
        /* Nothing moved: the raw view is the motion-free view. */
        memcpy(s->target, s->x1, sizeof(float) * n);
        memset(s->mask, 0, n);
        s->outliers = 0;
        return 0;
    }
    if (rule->adaptive) {
        /* The r map is formed in target, then fused in place (slfm_tw_fuse_map is per pixel). */
        if (slfm_tw_adaptive_validate(&rule->adaptive_params, 3 * h, 3 * w) != 0)
            return slfm_error_prefix("twnet sample");
        slfm_tw_adaptive_r(s->x, 3 * h, 3 * w, order, &rule->adaptive_params, s->target, s->comp, s->scratch);
        if (rule->adaptive_params.compensate)
            /* The raw term of every fusion of this sample, the target's and the network's, is X1 - c. */
            for (size_t i = 0; i < n; i++)
                s->x1[i] -= s->comp[i];
        slfm_tw_fuse_map(s->x1, s->x, n, s->target, s->target);
        memset(s->mask, 0, n);
        s->outliers = 0;
        return 0;
    }
    const float *x_centre = s->x + (size_t)SLFM_TW_CENTRE_TIME * n;
    if (rule->test == SLFM_TWNET_OUTLIERS_TEMPORAL) {
        /* The temporal test runs on the normalised X_t (it is a ratio: the units do not matter). */
        if (rule->temporal_window < 1 || rule->temporal_window % 2 == 0 || rule->temporal_window / 2 > 3 * h - 2 ||
            rule->temporal_window / 2 > 3 * w - 2 || !(rule->temporal_kappa >= 0))
            return slfm_fail("twnet sample: temporal window %d (odd, at most %d here) or kappa %g (>= 0) invalid",
                             rule->temporal_window, 2 * (3 * (h < w ? h : w) - 2) + 1, (double)rule->temporal_kappa);
        s->outliers = slfm_tw_temporal_outlier_mask(s->x, 3 * h, 3 * w, rule->temporal_window, rule->temporal_kappa,
                                                    s->mask, s->scratch);
    } else {
        s->outliers = slfm_tw_outlier_mask(crop, 3 * h, 3 * w, rule->outlier_threshold, s->mask);
    }
    /* The substitute: X_4 (the issue's), or the classic estimate TW(substitute_r), formed in target and then
     * overwritten by x1 wherever the pixel is not an outlier. */
    if (rule->substitute_r < 0)
        memcpy(s->target, x_centre, sizeof(float) * n);
    else
        slfm_tw_fuse(s->x1, s->x, n, rule->substitute_r, s->target);
    for (size_t i = 0; i < n; i++)
        if (!s->mask[i])
            s->target[i] = s->x1[i];
    return 0;
}

void slfm_twnet_loss(const slfm_twnet_sample *s, const float *r, const float *z, double lambda,
                     double lambda_outliers, float *dz, slfm_twnet_loss_terms *terms)
{
    const size_t n = (size_t)9 * s->h * s->w;
    /* dz first holds TW(r), then the MSE gradient with respect to TW, then dL/dz. */
    slfm_tw_fuse_map(s->x1, s->x, n, r, dz);
    double sse = 0, reg = 0, reg_out = 0, rsum = 0;
    const float inv_n2 = (float)(2.0 / (double)n);
    for (size_t i = 0; i < n; i++) {
        const float d = dz[i] - s->target[i];
        sse += (double)d * d;
        dz[i] = inv_n2 * d;
        /* -log sigmoid(z) = softplus(-z), without overflow for either sign. */
        const double zi = z[i];
        const double nlr = zi > 0 ? log1p(exp(-zi)) : -zi + log1p(exp(zi));
        reg += nlr;
        reg_out += s->mask[i] ? nlr : 0;
        rsum += r[i];
    }
    slfm_tw_fuse_map_backward(s->x1, s->x, n, r, dz, dz);
    const float lam_n = (float)(lambda / (double)n), lam_out_n = (float)(lambda_outliers / (double)n);
    for (size_t i = 0; i < n; i++) {
        const float ri = r[i];
        dz[i] = dz[i] * (1 - ri) * ri - (s->mask[i] ? lam_out_n : lam_n) * (1 - ri);
    }
    terms->mse = sse / (double)n;
    terms->reg = reg / (double)n;
    /* With one weight everywhere the loss is the issue's, in its own arithmetic. */
    terms->loss = lambda_outliers == lambda ? terms->mse + lambda * terms->reg
                                            : terms->mse + (lambda * (reg - reg_out) + lambda_outliers * reg_out) / (double)n;
    terms->mean_r = rsum / (double)n;
}

/* ---- Dataset ---- */

int slfm_twnet_dataset_add(slfm_twnet_dataset *d, float *view, int height, int width, bool still)
{
    if (height % 3 || width % 3 || height < 3 || width < 3)
        return slfm_fail("twnet dataset: view %dx%d is not made of whole 3x3 lenslets", height, width);
    long long bad = slfm_find_nonfinite(view, (size_t)height * width);
    if (bad >= 0)
        return slfm_fail("twnet dataset: view pixel %lld is not finite", bad);
    float lo, hi;
    if (slfm_twnet_view_range(view, height / 3, width / 3, &lo, &hi) != 0)
        return -1;
    const int n = d->count + 1;
    float **views = realloc(d->views, sizeof *views * (size_t)n);
    if (views)
        d->views = views;
    int *hs = realloc(d->heights, sizeof *hs * (size_t)n);
    if (hs)
        d->heights = hs;
    int *ws = realloc(d->widths, sizeof *ws * (size_t)n);
    if (ws)
        d->widths = ws;
    float *los = realloc(d->lo, sizeof *los * (size_t)n);
    if (los)
        d->lo = los;
    float *his = realloc(d->hi, sizeof *his * (size_t)n);
    if (his)
        d->hi = his;
    bool *stills = realloc(d->still, sizeof *stills * (size_t)n);
    if (stills)
        d->still = stills;
    if (!views || !hs || !ws || !los || !his || !stills)
        return slfm_fail("twnet dataset: out of memory");
    d->views[d->count] = view;
    d->heights[d->count] = height;
    d->widths[d->count] = width;
    d->lo[d->count] = lo;
    d->hi[d->count] = hi;
    d->still[d->count] = still;
    d->count = n;
    return 0;
}

void slfm_twnet_dataset_free(slfm_twnet_dataset *d)
{
    for (int i = 0; i < d->count; i++)
        free(d->views[i]);
    free(d->views);
    free(d->heights);
    free(d->widths);
    free(d->lo);
    free(d->hi);
    free(d->still);
    memset(d, 0, sizeof *d);
}

/* ---- Configuration ---- */

void slfm_twnet_train_defaults(slfm_twnet_train_config *c)
{
    memset(c, 0, sizeof *c);
    c->crop = 48;
    c->batch = 8;
    c->steps = 2000;
    c->lr = 1e-3;
    c->beta1 = 0.9;
    c->beta2 = 0.999;
    c->eps = 1e-8;
    c->reg_weight = 1e-3;
    c->reg_weight_outliers = -1;
    c->outlier_test = SLFM_TWNET_OUTLIERS_SPATIAL;
    c->outlier_threshold = 0.2f;
    c->temporal_window = 31;
    c->temporal_kappa = 0.3f;
    c->substitute_r = -1.0f;
    c->target_adaptive = false;
    slfm_tw_adaptive_defaults(&c->adaptive);
    c->still_target_input = true;
    c->still_fraction = 0;
    c->tail_bias = 2.0f;
    c->seed = 1;
    memcpy(c->order, slfm_tw_default_order, sizeof c->order);
}

int slfm_twnet_train_config_validate(const slfm_twnet_train_config *c)
{
    if (c->crop < SLFM_TWNET_ALIGN || c->crop % SLFM_TWNET_ALIGN || c->crop > 1024)
        return slfm_fail("twnet training: crop %d must be a multiple of %d between %d and 1024", c->crop,
                         SLFM_TWNET_ALIGN, SLFM_TWNET_ALIGN);
    if (c->batch < 1 || c->batch > 1024)
        return slfm_fail("twnet training: batch %d must be 1..1024", c->batch);
    if (c->steps < 0)
        return slfm_fail("twnet training: steps %lld must be >= 0", c->steps);
    if (!(c->reg_weight >= 0) || !isfinite(c->reg_weight))
        return slfm_fail("twnet training: regulariser weight %g must be >= 0", c->reg_weight);
    if (!(c->reg_weight_outliers <= 1e6) || !isfinite(c->reg_weight_outliers))
        return slfm_fail("twnet training: outlier regulariser weight %g must be finite (negative: the same as the "
                         "regulariser weight)", c->reg_weight_outliers);
    if (c->outlier_test != SLFM_TWNET_OUTLIERS_SPATIAL && c->outlier_test != SLFM_TWNET_OUTLIERS_TEMPORAL)
        return slfm_fail("twnet training: unknown outlier test %d", (int)c->outlier_test);
    if (c->outlier_test == SLFM_TWNET_OUTLIERS_TEMPORAL) {
        if (c->temporal_window < 1 || c->temporal_window % 2 == 0 || c->temporal_window / 2 > 3 * c->crop - 2)
            return slfm_fail("twnet training: temporal window %d must be odd, 1..%d (the crop)", c->temporal_window,
                             2 * (3 * c->crop - 2) + 1);
        if (!(c->temporal_kappa >= 0) || !isfinite(c->temporal_kappa))
            return slfm_fail("twnet training: temporal kappa %g must be >= 0", (double)c->temporal_kappa);
        if (slfm_tw_temporal_order_check(c->order) != 0)
            return slfm_error_prefix("twnet training");
    }
    if (!(c->outlier_threshold > 0) || !isfinite(c->outlier_threshold))
        return slfm_fail("twnet training: outlier threshold %g must be > 0", (double)c->outlier_threshold);
    if (!(c->substitute_r <= 1) || !isfinite(c->substitute_r))
        return slfm_fail("twnet training: substitute r %g must be <= 1 (negative: the central frame)",
                         (double)c->substitute_r);
    if (c->target_adaptive && slfm_tw_adaptive_validate(&c->adaptive, 3 * c->crop, 3 * c->crop) != 0)
        return slfm_error_prefix("twnet training");
    if (!(c->still_fraction >= 0 && c->still_fraction < 1))
        return slfm_fail("twnet training: still fraction %g must be in [0, 1)", c->still_fraction);
    if (!isfinite(c->tail_bias))
        return slfm_fail("twnet training: tail bias must be finite");
    if (slfm_tw_order_validate(c->order) != 0)
        return -1;
    slfm_adam a;
    if (slfm_adam_init(&a, 0, c->lr, c->beta1, c->beta2, c->eps) != 0)
        return slfm_error_prefix("twnet training");
    slfm_adam_free(&a);
    return 0;
}

char *slfm_twnet_train_config_json(const slfm_twnet_train_config *c)
{
    json_t *o = json_object(), *order = json_array();
    for (int t = 0; t < SLFM_TW_PHASES; t++)
        json_array_append_new(order, json_integer(c->order[t]));
    char seed[32];
    snprintf(seed, sizeof seed, "%" PRIu64, c->seed);
    json_object_set_new(o, "crop", json_integer(c->crop));
    json_object_set_new(o, "batch", json_integer(c->batch));
    json_object_set_new(o, "steps", json_integer(c->steps));
    json_object_set_new(o, "lr", json_real(c->lr));
    json_object_set_new(o, "beta1", json_real(c->beta1));
    json_object_set_new(o, "beta2", json_real(c->beta2));
    json_object_set_new(o, "eps", json_real(c->eps));
    json_object_set_new(o, "reg_weight", json_real(c->reg_weight));
    json_object_set_new(o, "outlier_threshold", json_real(c->outlier_threshold));
    /* Written only when they differ from the rule, so earlier configurations stay as they were. */
    if (c->reg_weight_outliers >= 0)
        json_object_set_new(o, "reg_weight_outliers", json_real(c->reg_weight_outliers));
    if (c->outlier_test == SLFM_TWNET_OUTLIERS_TEMPORAL) {
        json_object_set_new(o, "outlier_test", json_string("temporal"));
        json_object_set_new(o, "temporal_window", json_integer(c->temporal_window));
        json_object_set_new(o, "temporal_kappa", json_real(c->temporal_kappa));
    }
    if (c->target_adaptive) {
        json_object_set_new(o, "target", json_string("adaptive"));
        json_object_set_new(o, "adaptive_window", json_integer(c->adaptive.window));
        json_object_set_new(o, "adaptive_kappa", json_real(c->adaptive.kappa));
        json_object_set_new(o, "adaptive_smooth", json_integer(c->adaptive.smooth));
        if (c->adaptive.compensate || c->adaptive.blur_weight != 1.0f) {
            json_object_set_new(o, "adaptive_compensate", json_boolean(c->adaptive.compensate));
            json_object_set_new(o, "adaptive_blur_weight", json_real(c->adaptive.blur_weight));
        }
    }
    json_object_set_new(o, "substitute_r", json_real(c->substitute_r));
    json_object_set_new(o, "still_target_input", json_boolean(c->still_target_input));
    json_object_set_new(o, "still_fraction", json_real(c->still_fraction));
    json_object_set_new(o, "tail_bias", json_real(c->tail_bias));
    json_object_set_new(o, "seed", json_string(seed));
    json_object_set_new(o, "order", order);
    char *s = slfm_json_dump(o);
    json_decref(o);
    return s;
}

static int config_from_json(const char *text, const char *source, slfm_twnet_train_config *c)
{
    json_t *o;
    if (slfm_json_parse_object(text, strlen(text), source, &o) != 0)
        return -1;
    slfm_twnet_train_defaults(c);
    long long crop = 0, batch = 0, steps = 0;
    double thr = 0, tail = 0, sub = -1, kappa = c->temporal_kappa;
    long long window = c->temporal_window, awindow = c->adaptive.window, asmooth = c->adaptive.smooth;
    double akappa = c->adaptive.kappa, ablur = c->adaptive.blur_weight;
    const char *seed = NULL, *test = "spatial", *target = "outliers";
    int rc = 0;
    /* Fields added after the first shipped model: a checkpoint without them was trained with the outlier
     * rule on every view and X_4 as the substitute. */
    c->still_target_input = false;
    if (slfm_json_int(o, "crop", true, source, &crop) < 0 || slfm_json_int(o, "batch", true, source, &batch) < 0 ||
        slfm_json_int(o, "steps", true, source, &steps) < 0 || slfm_json_number(o, "lr", true, source, &c->lr) < 0 ||
        slfm_json_number(o, "beta1", true, source, &c->beta1) < 0 ||
        slfm_json_number(o, "beta2", true, source, &c->beta2) < 0 ||
        slfm_json_number(o, "eps", true, source, &c->eps) < 0 ||
        slfm_json_number(o, "reg_weight", true, source, &c->reg_weight) < 0 ||
        slfm_json_number(o, "outlier_threshold", true, source, &thr) < 0 ||
        slfm_json_number(o, "tail_bias", true, source, &tail) < 0 ||
        slfm_json_number(o, "substitute_r", false, source, &sub) < 0 ||
        slfm_json_bool(o, "still_target_input", false, source, &c->still_target_input) < 0 ||
        slfm_json_number(o, "still_fraction", false, source, &c->still_fraction) < 0 ||
        slfm_json_number(o, "reg_weight_outliers", false, source, &c->reg_weight_outliers) < 0 ||
        slfm_json_string(o, "outlier_test", false, source, &test) < 0 ||
        slfm_json_int(o, "temporal_window", false, source, &window) < 0 ||
        slfm_json_number(o, "temporal_kappa", false, source, &kappa) < 0 ||
        slfm_json_string(o, "target", false, source, &target) < 0 ||
        slfm_json_int(o, "adaptive_window", false, source, &awindow) < 0 ||
        slfm_json_number(o, "adaptive_kappa", false, source, &akappa) < 0 ||
        slfm_json_int(o, "adaptive_smooth", false, source, &asmooth) < 0 ||
        slfm_json_bool(o, "adaptive_compensate", false, source, &c->adaptive.compensate) < 0 ||
        slfm_json_number(o, "adaptive_blur_weight", false, source, &ablur) < 0 ||
        slfm_json_string(o, "seed", true, source, &seed) < 0)
        rc = -1;
    json_t *order = json_object_get(o, "order");
    if (rc == 0 && (!json_is_array(order) || json_array_size(order) != SLFM_TW_PHASES))
        rc = slfm_fail("%s: field 'order': expected an array of 9 phases", source);
    for (int t = 0; rc == 0 && t < SLFM_TW_PHASES; t++) {
        json_t *v = json_array_get(order, (size_t)t);
        if (!json_is_integer(v))
            rc = slfm_fail("%s: field 'order': entry %d is not an integer", source, t);
        else
            c->order[t] = (int)json_integer_value(v);
    }
    if (rc == 0) {
        char *end;
        c->seed = strtoull(seed, &end, 10);
        if (*end || !*seed)
            rc = slfm_fail("%s: field 'seed': '%s' is not an unsigned integer", source, seed);
        c->crop = (int)crop;
        c->batch = (int)batch;
        c->steps = steps;
        c->outlier_threshold = (float)thr;
        c->substitute_r = (float)sub;
        c->tail_bias = (float)tail;
        c->temporal_window = (int)window;
        c->temporal_kappa = (float)kappa;
        c->adaptive.window = awindow > 0 && awindow < 1 << 20 ? (int)awindow : -1;
        c->adaptive.smooth = asmooth > 0 && asmooth < 1 << 20 ? (int)asmooth : -1;
        c->adaptive.kappa = (float)akappa;
        c->adaptive.blur_weight = (float)ablur;
        if (strcmp(target, "adaptive") == 0)
            c->target_adaptive = true;
        else if (strcmp(target, "outliers") != 0)
            rc = slfm_fail("%s: field 'target': '%s' is neither outliers nor adaptive", source, target);
        if (strcmp(test, "spatial") == 0)
            c->outlier_test = SLFM_TWNET_OUTLIERS_SPATIAL;
        else if (strcmp(test, "temporal") == 0)
            c->outlier_test = SLFM_TWNET_OUTLIERS_TEMPORAL;
        else
            rc = slfm_fail("%s: field 'outlier_test': '%s' is neither spatial nor temporal", source, test);
    }
    json_decref(o);
    if (rc == 0 && slfm_twnet_train_config_validate(c) != 0)
        rc = slfm_error_prefix("%s", source);
    return rc;
}

/* ---- Trainer ---- */

static int trainer_alloc(slfm_twnet_trainer *t, const slfm_twnet_train_config *c)
{
    memset(t, 0, sizeof *t);
    if (slfm_twnet_train_config_validate(c) != 0)
        return -1;
    t->config = *c;
    if (slfm_twnet_init(&t->net) != 0)
        return -1;
    if (slfm_adam_init(&t->adam, SLFM_TWNET_PARAMS, c->lr, c->beta1, c->beta2, c->eps) != 0)
        goto fail;
    t->threads = omp_get_max_threads();
    if (t->threads > c->batch)
        t->threads = c->batch;
    const size_t n = (size_t)9 * c->crop * c->crop;
    t->work = calloc((size_t)t->threads, sizeof *t->work);
    t->samples = calloc((size_t)t->threads, sizeof *t->samples);
    t->item_grad = calloc((size_t)c->batch, sizeof *t->item_grad);
    t->grad = malloc(sizeof(float) * SLFM_TWNET_PARAMS);
    t->buffers = malloc(sizeof(float) * 4 * n * (size_t)t->threads);
    if (!t->work || !t->samples || !t->item_grad || !t->grad || !t->buffers) {
        slfm_fail("twnet training: out of memory");
        goto fail;
    }
    for (int i = 0; i < t->threads; i++)
        if (slfm_twnet_work_create(c->crop, c->crop, SLFM_TWNET_TRAIN, &t->work[i]) != 0 ||
            slfm_twnet_sample_alloc(&t->samples[i], c->crop, c->crop) != 0)
            goto fail;
    for (int i = 0; i < c->batch; i++)
        if (!(t->item_grad[i] = malloc(sizeof(float) * SLFM_TWNET_PARAMS))) {
            slfm_fail("twnet training: out of memory for per-sample gradients");
            goto fail;
        }
    return 0;
fail:
    slfm_twnet_trainer_free(t);
    return -1;
}

int slfm_twnet_trainer_init(slfm_twnet_trainer *t, const slfm_twnet_train_config *c)
{
    if (trainer_alloc(t, c) != 0)
        return -1;
    slfm_twnet_init_random(&t->net, c->seed, c->tail_bias);
    return 0;
}

void slfm_twnet_trainer_free(slfm_twnet_trainer *t)
{
    if (t->work)
        for (int i = 0; i < t->threads; i++)
            slfm_twnet_work_free(t->work[i]);
    if (t->samples)
        for (int i = 0; i < t->threads; i++)
            slfm_twnet_sample_free(&t->samples[i]);
    if (t->item_grad)
        for (int i = 0; i < t->config.batch; i++)
            free(t->item_grad[i]);
    free(t->work);
    free(t->samples);
    free(t->item_grad);
    free(t->grad);
    free(t->buffers);
    slfm_adam_free(&t->adam);
    slfm_twnet_free(&t->net);
    memset(t, 0, sizeof *t);
}

int slfm_twnet_trainer_step(slfm_twnet_trainer *t, const slfm_twnet_dataset *d, slfm_twnet_loss_terms *terms)
{
    const slfm_twnet_train_config *c = &t->config;
    const int crop = c->crop, full = 3 * crop, B = c->batch;
    /* Views large enough for a crop. */
    int *eligible = malloc(sizeof(int) * 2 * (size_t)(d->count ? d->count : 1));
    slfm_twnet_loss_terms *item_terms = calloc((size_t)B, sizeof *item_terms);
    int ne = 0;
    if (!eligible || !item_terms) {
        free(eligible);
        free(item_terms);
        return slfm_fail("twnet training: out of memory");
    }
    for (int i = 0; i < d->count; i++)
        if (d->heights[i] >= full && d->widths[i] >= full)
            eligible[ne++] = i;
    /* With a still fraction: the eligible views split into still ones (first) and moving ones. */
    int *split = eligible + (d->count ? d->count : 1), nstill = 0;
    for (int k = 0; k < ne; k++)
        if (d->still[eligible[k]])
            split[nstill++] = eligible[k];
    for (int k = 0, m = nstill; k < ne; k++)
        if (!d->still[eligible[k]])
            split[m++] = eligible[k];
    const bool by_fraction = c->still_fraction > 0 && nstill > 0 && nstill < ne;
    if (ne == 0) {
        free(eligible);
        free(item_terms);
        return slfm_fail("twnet training: no view is at least %dx%d pixels (the crop)", full, full);
    }
    slfm_rng root;
    slfm_rng_seed(&root, c->seed ^ 0x7477u);
    const size_t n = (size_t)full * full;
    int failed = 0;
#pragma omp parallel for schedule(static) num_threads(t->threads)
    for (int i = 0; i < B; i++) {
        const int tid = omp_get_thread_num();
        slfm_rng r = slfm_rng_fork(&root, (uint64_t)t->step * (uint64_t)B + (uint64_t)i);
        int v;
        if (!by_fraction)
            v = eligible[slfm_rng_below(&r, (uint32_t)ne)];
        else if (slfm_rng_uniform(&r) < c->still_fraction)
            v = split[slfm_rng_below(&r, (uint32_t)nstill)];
        else
            v = split[nstill + (int)slfm_rng_below(&r, (uint32_t)(ne - nstill))];
        const int H = d->heights[v], W = d->widths[v];
        const int y0 = 3 * (int)slfm_rng_below(&r, (uint32_t)(H / 3 - crop + 1));
        const int x0 = 3 * (int)slfm_rng_below(&r, (uint32_t)(W / 3 - crop + 1));
        slfm_twnet_sample *s = &t->samples[tid];
        float *cropbuf = t->buffers + (size_t)tid * 4 * n, *rr = cropbuf + n, *z = rr + n, *dz = z + n;
        for (int y = 0; y < full; y++)
            memcpy(cropbuf + (size_t)y * full, d->views[v] + (size_t)(y0 + y) * W + x0, sizeof(float) * (size_t)full);
        const slfm_twnet_target_rule rule = {.test = c->outlier_test,
                                             .outlier_threshold = c->outlier_threshold,
                                             .temporal_window = c->temporal_window,
                                             .temporal_kappa = c->temporal_kappa,
                                             .substitute_r = c->substitute_r,
                                             .still = c->still_target_input && d->still[v],
                                             .adaptive = c->target_adaptive,
                                             .adaptive_params = c->adaptive};
        if (slfm_twnet_sample_make(s, cropbuf, d->lo[v], d->hi[v], c->order, &rule) != 0) {
#pragma omp atomic write
            failed = 1;
            continue;
        }
        slfm_twnet_forward(&t->net, t->work[tid], s->phases, rr);
        slfm_twnet_logits(t->work[tid], z);
        slfm_twnet_loss(s, rr, z, c->reg_weight, c->reg_weight_outliers < 0 ? c->reg_weight : c->reg_weight_outliers,
                        dz, &item_terms[i]);
        memset(t->item_grad[i], 0, sizeof(float) * SLFM_TWNET_PARAMS);
        slfm_twnet_backward(&t->net, t->work[tid], dz, t->item_grad[i]);
    }
    free(eligible);
    if (failed) {
        free(item_terms);
        return slfm_fail("twnet training: out of memory preparing a sample");
    }
    /* Sum in item order: the result does not depend on which thread computed which item. */
    memcpy(t->grad, t->item_grad[0], sizeof(float) * SLFM_TWNET_PARAMS);
    for (int i = 1; i < B; i++)
        for (size_t j = 0; j < SLFM_TWNET_PARAMS; j++)
            t->grad[j] += t->item_grad[i][j];
    const float inv_b = 1.0f / (float)B;
    for (size_t j = 0; j < SLFM_TWNET_PARAMS; j++)
        t->grad[j] *= inv_b;
    memset(terms, 0, sizeof *terms);
    for (int i = 0; i < B; i++) {
        terms->loss += item_terms[i].loss / B;
        terms->mse += item_terms[i].mse / B;
        terms->reg += item_terms[i].reg / B;
        terms->mean_r += item_terms[i].mean_r / B;
    }
    free(item_terms);
    if (slfm_adam_step(&t->adam, t->net.params, t->grad) != 0)
        return slfm_error_prefix("twnet training step %lld", t->step + 1);
    slfm_twnet_pack(&t->net);
    t->step++;
    return 0;
}

int slfm_twnet_trainer_save_checkpoint(const slfm_twnet_trainer *t, const char *path)
{
    char names[2 * SLFM_TWNET_LAYERS][32];
    slfm_st_entry entries[2 * SLFM_TWNET_LAYERS + 2];
    slfm_twnet_st_entries(t->net.params, names, entries);
    slfm_st_entry *m = &entries[2 * SLFM_TWNET_LAYERS], *v = m + 1;
    memset(m, 0, 2 * sizeof *m);
    m->name = "adam.m";
    v->name = "adam.v";
    m->ndim = v->ndim = 1;
    m->shape[0] = v->shape[0] = SLFM_TWNET_PARAMS;
    m->data = t->adam.m;
    v->data = t->adam.v;
    char *cfg = slfm_twnet_train_config_json(&t->config);
    if (!cfg)
        return -1;
    char step[32], adam_t[32];
    snprintf(step, sizeof step, "%lld", t->step);
    snprintf(adam_t, sizeof adam_t, "%lld", t->adam.t);
    const char *keys[] = {"format", "network", "checkpoint", "step", "adam_t", "config"};
    const char *values[] = {"pt", "twnet", "1", step, adam_t, cfg};
    int rc = slfm_safetensors_write_f32(path, entries, 2 * SLFM_TWNET_LAYERS + 2, keys, values, 6);
    free(cfg);
    return rc;
}

int slfm_twnet_trainer_resume(slfm_twnet_trainer *t, const char *checkpoint, slfm_twnet_train_config *out)
{
    slfm_safetensors st;
    if (slfm_safetensors_load(checkpoint, (size_t)64 << 20, &st) != 0)
        return -1;
    const char *cfg = slfm_safetensors_meta(&st, "config"), *step = slfm_safetensors_meta(&st, "step");
    const char *adam_t = slfm_safetensors_meta(&st, "adam_t");
    slfm_twnet_train_config c;
    int rc = 0;
    if (!cfg || !step || !adam_t)
        rc = slfm_fail("%s: not a TW-Net training checkpoint (no config/step/adam_t metadata)", checkpoint);
    char source[512];
    snprintf(source, sizeof source, "%s: metadata 'config'", checkpoint);
    if (rc == 0)
        rc = config_from_json(cfg, source, &c);
    long long s = 0, at = 0;
    if (rc == 0) {
        char *end1, *end2;
        s = strtoll(step, &end1, 10);
        at = strtoll(adam_t, &end2, 10);
        if (*end1 || *end2 || s < 0 || at < 0)
            rc = slfm_fail("%s: bad step '%s' or adam_t '%s'", checkpoint, step, adam_t);
    }
    if (rc == 0)
        rc = trainer_alloc(t, &c);
    if (rc == 0) {
        const int64_t nshape[1] = {SLFM_TWNET_PARAMS};
        rc = slfm_twnet_load_params(&st, checkpoint, t->net.params);
        if (rc == 0)
            rc = slfm_st_read_checked(&st, checkpoint, "adam.m", nshape, 1, t->adam.m);
        if (rc == 0)
            rc = slfm_st_read_checked(&st, checkpoint, "adam.v", nshape, 1, t->adam.v);
        if (rc == 0) {
            slfm_twnet_pack(&t->net);
            t->adam.t = at;
            t->step = s;
            if (out)
                *out = c;
        } else {
            slfm_twnet_trainer_free(t);
        }
    }
    slfm_safetensors_free(&st);
    return rc;
}
