/* TW-Net in C: the parameter layout; safetensors save/load and the errors for a missing tensor, a wrong
 * shape, a non-finite value and another network's file; the fused inference path against the layer-by-
 * layer forward; all-zero and saturated light fields through the whole motion stage (finite, r in (0, 1),
 * a saturated view stays saturated); training determinism (1 vs 2 threads, bit for bit) and exact resume
 * from a checkpoint. (Layer values and gradients are checked against PyTorch in
 * tests/py/test_twnet_torch.py.) */
#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/motion.h"
#include "recon/rng.h"
#include "recon/twnet.h"
#include "recon/twnet_train.h"
#include "tests/check.h"

#include <omp.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static char tmpdir[] = "/tmp/slfm_test_twnet_XXXXXX";

static void path(char *buf, size_t cap, const char *name) { snprintf(buf, cap, "%s/%s", tmpdir, name); }

static void test_layout(void)
{
    size_t total = 0;
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        CHECK_INT(L->weight_offset, total);
        total += (size_t)L->cout * L->cin * L->k * L->k;
        CHECK_INT(L->bias_offset, total);
        total += (size_t)L->cout;
    }
    CHECK_INT(total, SLFM_TWNET_PARAMS);
    CHECK_INT(SLFM_TWNET_PARAMS, 144753);
    char name[64];
    slfm_twnet_param_name(3, name, sizeof name);
    CHECK(strcmp(name, "enc1.bias") == 0);
}

static void test_save_load(void)
{
    slfm_twnet a, b;
    CHECK(slfm_twnet_init(&a) == 0 && slfm_twnet_init(&b) == 0);
    slfm_twnet_init_random(&a, 42, 1.5f);
    char p[512];
    path(p, sizeof p, "m.safetensors");
    const char *meta[] = {"note", "test", NULL};
    CHECK(slfm_twnet_save(&a, p, meta) == 0);
    CHECK(slfm_twnet_load(&b, p) == 0);
    CHECK(memcmp(a.params, b.params, sizeof(float) * SLFM_TWNET_PARAMS) == 0);
    CHECK(a.params[slfm_twnet_layers[SLFM_TWNET_LAYERS - 1].bias_offset] == 1.5f);

    /* Errors name what is wrong. */
    char names[2 * SLFM_TWNET_LAYERS][32];
    slfm_st_entry e[2 * SLFM_TWNET_LAYERS];
    slfm_twnet_st_entries(a.params, names, e);
    path(p, sizeof p, "missing.safetensors");
    CHECK(slfm_safetensors_write_f32(p, e, 2 * SLFM_TWNET_LAYERS - 1, NULL, NULL, 0) == 0);
    CHECK(slfm_twnet_load(&b, p) != 0 && strstr(slfm_error(), "tail.bias"));
    path(p, sizeof p, "shape.safetensors");
    e[4].shape[0] = 31;  /* enc2.weight [32][16][3][3] claimed as [31][16][3][3] */
    CHECK(slfm_safetensors_write_f32(p, e, 2 * SLFM_TWNET_LAYERS, NULL, NULL, 0) == 0);
    CHECK(slfm_twnet_load(&b, p) != 0 && strstr(slfm_error(), "enc2.weight") && strstr(slfm_error(), "shape"));
    e[4].shape[0] = 32;
    float saved = a.params[100];
    a.params[100] = NAN;
    path(p, sizeof p, "nan.safetensors");
    CHECK(slfm_safetensors_write_f32(p, e, 2 * SLFM_TWNET_LAYERS, NULL, NULL, 0) == 0);
    CHECK(slfm_twnet_load(&b, p) != 0 && strstr(slfm_error(), "not finite"));
    a.params[100] = saved;
    const char *k[] = {"network"}, *v[] = {"serenet"};
    path(p, sizeof p, "other.safetensors");
    CHECK(slfm_safetensors_write_f32(p, e, 2 * SLFM_TWNET_LAYERS, k, v, 1) == 0);
    CHECK(slfm_twnet_load(&b, p) != 0 && strstr(slfm_error(), "serenet"));
    CHECK(slfm_twnet_load(&b, "/nonexistent/model.safetensors") != 0);
    /* A failed load leaves the network as it was. */
    CHECK(memcmp(a.params, b.params, sizeof(float) * SLFM_TWNET_PARAMS) == 0);
    slfm_twnet_free(&a);
    slfm_twnet_free(&b);
}

static void test_infer_matches_forward(void)
{
    slfm_twnet n;
    CHECK(slfm_twnet_init(&n) == 0);
    slfm_twnet_init_random(&n, 7, 0.5f);
    slfm_rng g;
    slfm_rng_seed(&g, 3);
    const int sizes[3][2] = {{20, 23}, {16, 32}, {5, 7}};
    for (int s = 0; s < 3; s++) {
        const int h = sizes[s][0], w = sizes[s][1];
        const size_t n9 = (size_t)9 * h * w;
        float *ph = malloc(sizeof(float) * n9), *r1 = malloc(sizeof(float) * n9), *r2 = malloc(sizeof(float) * n9);
        for (size_t i = 0; i < n9; i++)
            ph[i] = (float)slfm_rng_uniform(&g);
        slfm_twnet_work *full, *inf;
        CHECK(slfm_twnet_work_create(h, w, SLFM_TWNET_FULL, &full) == 0);
        CHECK(slfm_twnet_work_create(h, w, SLFM_TWNET_INFER, &inf) == 0);
        slfm_twnet_forward(&n, full, ph, r1);
        slfm_twnet_infer(&n, inf, ph, r2);
        double e = 0;
        for (size_t i = 0; i < n9; i++)
            e = fmax(e, fabs((double)r1[i] - r2[i]));
        CHECK_MSG(e < 1e-5, "%dx%d: fused inference differs from the forward by %.3g", h, w, e);
        /* The activation accessor has every layer on a FULL work and none of the tail on an INFER work. */
        CHECK(slfm_twnet_activation(full, slfm_twnet_activation_count() - 1, NULL, NULL, NULL, NULL) != NULL);
        CHECK(slfm_twnet_activation(inf, slfm_twnet_activation_count() - 1, NULL, NULL, NULL, NULL) == NULL);
        slfm_twnet_work_free(full);
        slfm_twnet_work_free(inf);
        free(ph);
        free(r1);
        free(r2);
    }
    slfm_twnet_free(&n);
}

static void test_extremes(void)
{
    slfm_twnet n;
    CHECK(slfm_twnet_init(&n) == 0);
    slfm_twnet_init_random(&n, 11, 2.0f);
    char p[512];
    path(p, sizeof p, "extreme.safetensors");
    CHECK(slfm_twnet_save(&n, p, NULL) == 0);
    slfm_motion_config c;
    slfm_motion_config_default(&c, p);
    slfm_motion_corrector *mc;
    CHECK(slfm_motion_corrector_create(&c, &mc) == 0);
    const int nv = 3, H = 48, W = 57;
    const size_t plane = (size_t)H * W, total = plane * nv;
    float *views = calloc(total, sizeof(float)), *out = malloc(sizeof(float) * total), *r = malloc(sizeof(float) * total);
    CHECK(slfm_motion_correct(mc, views, nv, H, W, out, r) == 0);
    CHECK(slfm_find_nonfinite(out, total) < 0 && slfm_find_nonfinite(r, total) < 0);
    int bad = 0;
    for (size_t i = 0; i < total; i++)
        bad += out[i] != 0 || !(r[i] > 0 && r[i] < 1);
    CHECK_INT(bad, 0);
    for (size_t i = 0; i < total; i++)
        views[i] = 65535;
    CHECK(slfm_motion_correct(mc, views, nv, H, W, views, r) == 0); /* in place */
    for (size_t i = 0; i < total; i++)
        bad += !isfinite(views[i]) || fabsf(views[i] - 65535) > 0.1f || !(r[i] > 0 && r[i] < 1);
    CHECK_INT(bad, 0);
    /* Non-finite input is refused, naming the view. */
    views[plane + 5] = NAN;
    CHECK(slfm_motion_correct(mc, views, nv, H, W, out, NULL) != 0 && strstr(slfm_error(), "view 1"));
    CHECK(slfm_motion_correct(mc, views, nv, H + 1, W, out, NULL) != 0);
    slfm_motion_corrector_free(mc);
    /* A missing model is an error naming the file. */
    slfm_motion_config_default(&c, "/nonexistent/twnet.safetensors");
    CHECK(slfm_motion_corrector_create(&c, &mc) != 0 && strstr(slfm_error(), "/nonexistent/twnet.safetensors"));
    free(views);
    free(out);
    free(r);
    slfm_twnet_free(&n);
}

/* A still view of sharp beads (one-pixel-wide Gaussians on a background of 100 ADU, as the simulator's
 * offset): the outlier rule marks the beads, though nothing moved. The fixed target of a view known to be
 * still is the raw view itself; the classic substitute puts TW(r) exactly at the outliers. */
static void test_still_target(void)
{
    const int h = 16, w = 16, H = 3 * h, W = 3 * w;
    const size_t n = (size_t)H * W;
    float *view = malloc(sizeof(float) * n), *tw = malloc(sizeof(float) * n);
    slfm_rng g;
    slfm_rng_seed(&g, 77);
    double by[6], bx[6];
    for (int b = 0; b < 6; b++) {
        by[b] = slfm_rng_range(&g, 4, H - 4);
        bx[b] = slfm_rng_range(&g, 4, W - 4);
    }
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            double s = 100;
            for (int b = 0; b < 6; b++)
                s += 400 * exp(-((y - by[b]) * (y - by[b]) + (x - bx[b]) * (x - bx[b])) / 2.0);
            view[(size_t)y * W + x] = (float)s;
        }
    float lo, hi;
    slfm_twnet_sample s;
    CHECK(slfm_twnet_view_range(view, h, w, &lo, &hi) == 0 && slfm_twnet_sample_alloc(&s, h, w) == 0);
    /* The rule: the static beads are outliers, and their target is X_4, not the raw view. */
    slfm_twnet_target_rule rule = {.outlier_threshold = 0.2f, .substitute_r = -1, .still = false};
    CHECK(slfm_twnet_sample_make(&s, view, lo, hi, slfm_tw_default_order, &rule) == 0);
    CHECK_MSG(s.outliers > 20, "the bead view has %zu outliers", s.outliers);
    size_t changed = 0;
    for (size_t i = 0; i < n; i++) {
        changed += s.target[i] != s.x1[i];
        if (s.mask[i])
            CHECK(s.target[i] == s.x[(size_t)SLFM_TW_CENTRE_TIME * n + i]);
    }
    CHECK(changed > 0);
    /* Known still: the target is the raw view, bit for bit, with no outliers. */
    rule.still = true;
    CHECK(slfm_twnet_sample_make(&s, view, lo, hi, slfm_tw_default_order, &rule) == 0);
    CHECK_INT(s.outliers, 0);
    CHECK(memcmp(s.target, s.x1, sizeof(float) * n) == 0);
    /* The classic substitute: TW(0.3) at the outliers, the raw view elsewhere. */
    rule.still = false;
    rule.substitute_r = 0.3f;
    rule.outlier_threshold = 0.05f;
    CHECK(slfm_twnet_sample_make(&s, view, lo, hi, slfm_tw_default_order, &rule) == 0);
    slfm_tw_fuse(s.x1, s.x, n, rule.substitute_r, tw);
    size_t bad = 0, marked = 0;
    for (size_t i = 0; i < n; i++) {
        marked += s.mask[i];
        bad += s.target[i] != (s.mask[i] ? tw[i] : s.x1[i]);
    }
    CHECK_INT(bad, 0);
    CHECK(marked == s.outliers && marked > 0 && marked < n);
    slfm_twnet_sample_free(&s);
    free(view);
    free(tw);
}

/* A view [3h][3w] of blobs that drift between the exposures (drift 1) or hold still (drift 0). */
static float *drifting_view(int h, int w, uint64_t seed, double drift)
{
    const int H = 3 * h, W = 3 * w;
    slfm_rng g;
    slfm_rng_seed(&g, seed);
    double cy[10], cx[10];
    for (int i = 0; i < 10; i++) {
        cy[i] = slfm_rng_range(&g, 0, H);
        cx[i] = slfm_rng_range(&g, 0, W);
    }
    float *v = malloc(sizeof(float) * (size_t)H * W);
    for (int t = 0; t < 9; t++) {
        const int k = slfm_tw_default_order[t], i = k / 3, j = k % 3;
        for (int y = i; y < H; y += 3)
            for (int x = j; x < W; x += 3) {
                double s = 10;
                for (int b = 0; b < 10; b++) {
                    const double dy = y - cy[b] - drift * 0.5 * (t - 4), dx = x - cx[b] + drift * 0.4 * (t - 4);
                    s += 200 * exp(-(dy * dy + dx * dx) / 12.0);
                }
                v[(size_t)y * W + x] = (float)(s + slfm_rng_normal(&g));
            }
    }
    return v;
}

static float *moving_view(int h, int w, uint64_t seed) { return drifting_view(h, w, seed, 1); }

/* The temporal outlier test in the target (recon/motion_temporal.h): a still view of blobs keeps its raw
 * pixels, the same blobs drifting are marked and take the substitute; the regulariser weight on the outliers
 * is its own. */
static void test_temporal_target(void)
{
    const int h = 20, w = 24, H = 3 * h, W = 3 * w;
    const size_t n = (size_t)H * W;
    float *still = drifting_view(h, w, 5, 0), *moving = drifting_view(h, w, 5, 1), *tw = malloc(sizeof(float) * n);
    float *r = malloc(sizeof(float) * n), *z = malloc(sizeof(float) * n), *dz1 = malloc(sizeof(float) * n),
          *dz2 = malloc(sizeof(float) * n);
    slfm_twnet_sample s;
    CHECK(slfm_twnet_sample_alloc(&s, h, w) == 0);
    slfm_twnet_target_rule rule = {.test = SLFM_TWNET_OUTLIERS_TEMPORAL, .temporal_window = 31, .temporal_kappa = 0.3f,
                                   .substitute_r = 0.3f};
    float lo, hi;
    CHECK(slfm_twnet_view_range(still, h, w, &lo, &hi) == 0);
    CHECK(slfm_twnet_sample_make(&s, still, lo, hi, slfm_tw_default_order, &rule) == 0);
    CHECK_MSG(s.outliers < n / 100, "still blobs: %zu of %zu pixels marked", s.outliers, n);
    size_t kept = 0;
    for (size_t i = 0; i < n; i++)
        kept += !s.mask[i] && s.target[i] == s.x1[i];
    CHECK_INT(kept, n - s.outliers);
    CHECK(slfm_twnet_view_range(moving, h, w, &lo, &hi) == 0);
    CHECK(slfm_twnet_sample_make(&s, moving, lo, hi, slfm_tw_default_order, &rule) == 0);
    CHECK_MSG(s.outliers > n / 2, "drifting blobs: %zu of %zu pixels marked", s.outliers, n);
    slfm_tw_fuse(s.x1, s.x, n, rule.substitute_r, tw);
    size_t bad = 0, marked = 0;
    for (size_t i = 0; i < n; i++) {
        marked += s.mask[i];
        bad += s.target[i] != (s.mask[i] ? tw[i] : s.x1[i]);
    }
    CHECK_INT(bad, 0);
    CHECK_INT(marked, s.outliers);
    /* An even or too large window is refused, naming it. */
    rule.temporal_window = 30;
    CHECK(slfm_twnet_sample_make(&s, moving, lo, hi, slfm_tw_default_order, &rule) != 0 &&
          strstr(slfm_error(), "window 30"));
    /* The regulariser on the outliers: with lambda' there instead of lambda, dL/dz changes by
     * -(lambda' - lambda) / n (1 - r) on the outliers and not at all elsewhere. */
    slfm_rng g;
    slfm_rng_seed(&g, 3);
    for (size_t i = 0; i < n; i++) {
        z[i] = (float)slfm_rng_range(&g, -2, 3);
        r[i] = 1.0f / (1.0f + expf(-z[i]));
    }
    slfm_twnet_loss_terms t1, t2;
    slfm_twnet_loss(&s, r, z, 1e-3, 1e-3, dz1, &t1);
    slfm_twnet_loss(&s, r, z, 1e-3, 4e-3, dz2, &t2);
    double worst = 0, reg_out = 0;
    for (size_t i = 0; i < n; i++) {
        const double expect = s.mask[i] ? -(4e-3 - 1e-3) / (double)n * (1 - r[i]) : 0;
        const double err = fabs((double)dz2[i] - dz1[i] - expect) / (1e-3 / (double)n);
        worst = err > worst ? err : worst;
        if (s.mask[i])
            reg_out += log1p(exp(-(double)z[i]));
    }
    CHECK_MSG(worst < 1e-3, "outlier regulariser gradient off by %g of lambda / n", worst);
    CHECK_CLOSE(t2.loss - t1.loss, 3e-3 * reg_out / (double)n, 1e-6);
    CHECK(t1.mse == t2.mse && t1.reg == t2.reg);
    slfm_twnet_sample_free(&s);
    free(still);
    free(moving);
    free(tw);
    free(r);
    free(z);
    free(dz1);
    free(dz2);
}

static int train(int threads, long long steps, const char *save_at, long long save_step, const char *resume_from,
                 float *params, float *m)
{
    slfm_twnet_dataset d = {0};
    for (int i = 0; i < 3; i++)
        if (slfm_twnet_dataset_add(&d, moving_view(20, 24, (uint64_t)i), 60, 72, i == 0) != 0)
            return -1;
    omp_set_num_threads(threads);
    slfm_twnet_train_config c;
    slfm_twnet_train_defaults(&c);
    c.crop = 16;
    c.batch = 3;
    c.steps = steps;
    c.seed = 9;
    c.still_fraction = 0.5; /* view 0 is marked still: both view draws and both targets are exercised */
    slfm_twnet_trainer t;
    if (resume_from ? slfm_twnet_trainer_resume(&t, resume_from, NULL) : slfm_twnet_trainer_init(&t, &c))
        return -1;
    t.config.steps = steps;
    CHECK(t.threads == (threads < c.batch ? threads : c.batch));
    while (t.step < t.config.steps) {
        slfm_twnet_loss_terms terms;
        if (slfm_twnet_trainer_step(&t, &d, &terms) != 0)
            return -1;
        CHECK(isfinite(terms.loss) && terms.mean_r > 0 && terms.mean_r < 1);
        if (save_at && t.step == save_step && slfm_twnet_trainer_save_checkpoint(&t, save_at) != 0)
            return -1;
    }
    memcpy(params, t.net.params, sizeof(float) * SLFM_TWNET_PARAMS);
    memcpy(m, t.adam.m, sizeof(float) * SLFM_TWNET_PARAMS);
    slfm_twnet_trainer_free(&t);
    slfm_twnet_dataset_free(&d);
    return 0;
}

static void test_training_determinism_and_resume(void)
{
    const size_t bytes = sizeof(float) * SLFM_TWNET_PARAMS;
    float *p1 = malloc(bytes), *p2 = malloc(bytes), *p3 = malloc(bytes), *m1 = malloc(bytes), *m2 = malloc(bytes),
          *m3 = malloc(bytes);
    char ck[512];
    path(ck, sizeof ck, "run.ckpt");
    CHECK(train(2, 4, ck, 2, NULL, p1, m1) == 0);
    CHECK(train(1, 4, NULL, 0, NULL, p2, m2) == 0);
    CHECK_MSG(memcmp(p1, p2, bytes) == 0 && memcmp(m1, m2, bytes) == 0, "1 and 2 threads trained differently");
    CHECK(train(2, 4, NULL, 0, ck, p3, m3) == 0);
    CHECK_MSG(memcmp(p1, p3, bytes) == 0 && memcmp(m1, m3, bytes) == 0, "resume from step 2 is not exact");
    /* Training moved the weights. */
    slfm_twnet fresh;
    CHECK(slfm_twnet_init(&fresh) == 0);
    slfm_twnet_init_random(&fresh, 9, 2.0f);
    CHECK(memcmp(fresh.params, p1, bytes) != 0);
    slfm_twnet_free(&fresh);
    /* The checkpoint keeps the target rule. */
    slfm_twnet_trainer t;
    slfm_twnet_train_config rc;
    CHECK(slfm_twnet_trainer_resume(&t, ck, &rc) == 0);
    CHECK(rc.still_fraction == 0.5 && rc.still_target_input && rc.substitute_r == -1.0f);
    CHECK(rc.outlier_test == SLFM_TWNET_OUTLIERS_SPATIAL && rc.reg_weight_outliers < 0);
    slfm_twnet_trainer_free(&t);
    /* ... and the temporal test's settings and the outlier regulariser weight. */
    slfm_twnet_train_config tc;
    slfm_twnet_train_defaults(&tc);
    tc.crop = 16;
    tc.outlier_test = SLFM_TWNET_OUTLIERS_TEMPORAL;
    tc.temporal_window = 21;
    tc.temporal_kappa = 0.5f;
    tc.reg_weight_outliers = 2e-4;
    CHECK(slfm_twnet_trainer_init(&t, &tc) == 0 && slfm_twnet_trainer_save_checkpoint(&t, ck) == 0);
    slfm_twnet_trainer_free(&t);
    CHECK(slfm_twnet_trainer_resume(&t, ck, &rc) == 0);
    CHECK(rc.outlier_test == SLFM_TWNET_OUTLIERS_TEMPORAL && rc.temporal_window == 21 && rc.temporal_kappa == 0.5f &&
          rc.reg_weight_outliers == 2e-4);
    slfm_twnet_trainer_free(&t);
    /* The temporal test needs an order whose far and near times are balanced (the raster order is not). */
    for (int k = 0; k < 9; k++)
        tc.order[k] = k;
    CHECK(slfm_twnet_train_config_validate(&tc) != 0 && strstr(slfm_error(), "axial"));
    /* A file that is not a checkpoint is refused. */
    char mp[512];
    path(mp, sizeof mp, "m.safetensors");
    CHECK(slfm_twnet_trainer_resume(&t, mp, NULL) != 0 && strstr(slfm_error(), "checkpoint"));
    free(p1);
    free(p2);
    free(p3);
    free(m1);
    free(m2);
    free(m3);
}

int main(void)
{
    if (!mkdtemp(tmpdir))
        SKIP_TEST("no temporary directory");
    test_layout();
    test_save_load();
    test_infer_matches_forward();
    test_extremes();
    test_still_target();
    test_temporal_target();
    test_training_determinism_and_resume();
    const char *files[] = {"m.safetensors", "missing.safetensors", "shape.safetensors", "nan.safetensors",
                           "other.safetensors", "extreme.safetensors", "run.ckpt"};
    for (size_t i = 0; i < sizeof files / sizeof files[0]; i++) {
        char p[512];
        path(p, sizeof p, files[i]);
        unlink(p);
    }
    rmdir(tmpdir);
    return check_exit();
}
