/* Test helper for the PyTorch golden tests (tests/py/test_twnet_torch.py): runs pieces of the motion
 * correction and TW-Net on tensors read from safetensors files and writes every result to another.
 *
 *   twnet_tool forward MODEL IN OUT           IN: phases [9][h][w] -> every activation and r
 *   twnet_tool loss MODEL IN OUT LAMBDA [WINDOW KAPPA SMOOTH [COMPENSATE BLUR]]
 *                                             IN: view [3h][3w] -> the sample (x1, phases, x, target),
 *                                             r, z, dz, loss [loss, mse, reg] and grad.<param>; with the
 *                                             last three, the adaptive target (recon/motion_adaptive.h),
 *                                             with the last five also its compensation (0/1) and blur weight
 *   twnet_tool adam IN OUT LR B1 B2 EPS       IN: p [n], g [steps][n] -> p, m, v after the steps
 *   twnet_tool correct IN OUT R               IN: view [3h][3w] -> tw [3h][3w] (slfm_tw_correct_view)
 */
#include "recon/adam.h"
#include "recon/error.h"
#include "recon/motion_tw.h"
#include "recon/safetensors.h"
#include "recon/twnet.h"
#include "recon/twnet_train.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int die(const char *what)
{
    fprintf(stderr, "twnet_tool: %s: %s\n", what, slfm_error());
    return 1;
}

static float *read_tensor(const slfm_safetensors *f, const char *name, int *ndim, int64_t *shape)
{
    const slfm_st_tensor *t = slfm_safetensors_find(f, name);
    if (!t || strcmp(t->dtype, "F32") != 0) {
        slfm_fail("no F32 tensor '%s'", name);
        return NULL;
    }
    float *data = malloc(t->end - t->begin + 4);
    if (!data)
        return NULL;
    slfm_safetensors_read_f32(f, t, data);
    *ndim = t->ndim;
    memcpy(shape, t->shape, sizeof(int64_t) * (size_t)t->ndim);
    return data;
}

/* A list of output tensors (pointers kept until written). */
typedef struct {
    slfm_st_entry e[64];
    char names[64][48];
    size_t n;
} writer;

static int add(writer *w, const char *name, const float *data, int ndim, int64_t a, int64_t b, int64_t c)
{
    if (w->n >= 64)
        return -1;
    slfm_st_entry *e = &w->e[w->n];
    memset(e, 0, sizeof *e);
    snprintf(w->names[w->n], sizeof w->names[0], "%s", name);
    e->name = w->names[w->n];
    e->ndim = ndim;
    e->shape[0] = a;
    e->shape[1] = b;
    e->shape[2] = c;
    e->data = data;
    w->n++;
    return 0;
}

static int add_shape(writer *w, const char *name, const float *data, int ndim, const int64_t *shape)
{
    if (add(w, name, data, ndim, 0, 0, 0) != 0)
        return -1;
    memcpy(w->e[w->n - 1].shape, shape, sizeof(int64_t) * (size_t)ndim);
    return 0;
}

static int write_all(const writer *w, const char *path)
{
    return slfm_safetensors_write_f32(path, w->e, w->n, NULL, NULL, 0);
}

static int cmd_forward(int argc, char **argv)
{
    if (argc != 5)
        return 2;
    slfm_twnet net;
    slfm_safetensors f;
    int ndim;
    int64_t shape[8];
    if (slfm_twnet_init(&net) != 0 || slfm_twnet_load(&net, argv[2]) != 0)
        return die(argv[2]);
    if (slfm_safetensors_load(argv[3], 0, &f) != 0)
        return die(argv[3]);
    float *phases = read_tensor(&f, "phases", &ndim, shape);
    if (!phases || ndim != 3 || shape[0] != 9)
        return die("phases must be [9][h][w]");
    slfm_safetensors_free(&f);
    const int h = (int)shape[1], w = (int)shape[2];
    slfm_twnet_work *wk;
    if (slfm_twnet_work_create(h, w, SLFM_TWNET_FULL, &wk) != 0)
        return die("work");
    float *r = malloc(sizeof(float) * 9 * (size_t)h * w);
    slfm_twnet_forward(&net, wk, phases, r);
    writer *wr = calloc(1, sizeof *wr);
    for (int i = 0; i < slfm_twnet_activation_count(); i++) {
        const char *name;
        int c, ah, aw;
        const float *a = slfm_twnet_activation(wk, i, &name, &c, &ah, &aw);
        if (add(wr, name, a, 3, c, ah, aw) != 0)
            return die("writer");
    }
    /* The fused inference path, on its own INFER work. */
    float *r_infer = malloc(sizeof(float) * 9 * (size_t)h * w);
    slfm_twnet_work *wi;
    if (slfm_twnet_work_create(h, w, SLFM_TWNET_INFER, &wi) != 0)
        return die("work");
    slfm_twnet_infer(&net, wi, phases, r_infer);
    slfm_twnet_work_free(wi);
    if (add(wr, "r", r, 2, 3 * h, 3 * w, 0) != 0 || add(wr, "r_infer", r_infer, 2, 3 * h, 3 * w, 0) != 0 ||
        write_all(wr, argv[4]) != 0)
        return die(argv[4]);
    free(r_infer);
    free(wr);
    slfm_twnet_work_free(wk);
    slfm_twnet_free(&net);
    free(phases);
    free(r);
    return 0;
}

static int cmd_loss(int argc, char **argv)
{
    if (argc != 6 && argc != 9 && argc != 11)
        return 2;
    const double lambda = atof(argv[5]);
    slfm_twnet net;
    slfm_safetensors f;
    int ndim;
    int64_t shape[8];
    if (slfm_twnet_init(&net) != 0 || slfm_twnet_load(&net, argv[2]) != 0)
        return die(argv[2]);
    if (slfm_safetensors_load(argv[3], 0, &f) != 0)
        return die(argv[3]);
    float *view = read_tensor(&f, "view", &ndim, shape);
    slfm_safetensors_free(&f);
    if (!view || ndim != 2 || shape[0] % 3 || shape[1] % 3)
        return die("view must be [3h][3w]");
    const int h = (int)shape[0] / 3, w = (int)shape[1] / 3;
    const size_t n = (size_t)9 * h * w;
    float lo, hi;
    slfm_twnet_sample s;
    slfm_twnet_target_rule rule = {.outlier_threshold = 0.2f, .substitute_r = -1, .still = false};
    if (argc == 9 || argc == 11) {
        rule.adaptive = true;
        rule.adaptive_params = (slfm_tw_adaptive_params){
            .window = atoi(argv[6]), .kappa = (float)atof(argv[7]), .smooth = atoi(argv[8]), .blur_weight = 1};
        if (argc == 11) {
            rule.adaptive_params.compensate = atoi(argv[9]) != 0;
            rule.adaptive_params.blur_weight = (float)atof(argv[10]);
        }
    }
    if (slfm_twnet_view_range(view, h, w, &lo, &hi) != 0 || slfm_twnet_sample_alloc(&s, h, w) != 0 ||
        slfm_twnet_sample_make(&s, view, lo, hi, slfm_tw_default_order, &rule) != 0)
        return die("sample");
    slfm_twnet_work *wk;
    if (slfm_twnet_work_create(h, w, SLFM_TWNET_TRAIN, &wk) != 0)
        return die("work");
    float *r = malloc(sizeof(float) * n), *z = malloc(sizeof(float) * n), *dz = malloc(sizeof(float) * n);
    float *grad = calloc(SLFM_TWNET_PARAMS, sizeof(float));
    slfm_twnet_forward(&net, wk, s.phases, r);
    slfm_twnet_logits(wk, z);
    slfm_twnet_loss_terms terms;
    slfm_twnet_loss(&s, r, z, lambda, lambda, dz, &terms);
    slfm_twnet_backward(&net, wk, dz, grad);
    writer *wr = calloc(1, sizeof *wr);
    const float loss[4] = {(float)terms.loss, (float)terms.mse, (float)terms.reg, (float)s.outliers};
    int rc = add(wr, "x1", s.x1, 2, 3 * h, 3 * w, 0);
    rc |= add(wr, "phases", s.phases, 3, 9, h, w);
    rc |= add(wr, "x", s.x, 3, 9, 3 * h, 3 * w);
    rc |= add(wr, "target", s.target, 2, 3 * h, 3 * w, 0);
    rc |= add(wr, "r", r, 2, 3 * h, 3 * w, 0);
    rc |= add(wr, "z", z, 2, 3 * h, 3 * w, 0);
    rc |= add(wr, "dz", dz, 2, 3 * h, 3 * w, 0);
    rc |= add(wr, "loss", loss, 1, 4, 0, 0);
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        char name[80];
        const int64_t ws[4] = {L->cout, L->cin, L->k, L->k}, bs[1] = {L->cout};
        snprintf(name, sizeof name, "grad.%s.weight", L->name);
        rc |= add_shape(wr, name, grad + L->weight_offset, 4, ws);
        snprintf(name, sizeof name, "grad.%s.bias", L->name);
        rc |= add_shape(wr, name, grad + L->bias_offset, 1, bs);
    }
    if (rc || write_all(wr, argv[4]) != 0)
        return die(argv[4]);
    free(wr);
    slfm_twnet_work_free(wk);
    slfm_twnet_sample_free(&s);
    slfm_twnet_free(&net);
    free(view);
    free(r);
    free(z);
    free(dz);
    free(grad);
    return 0;
}

static int cmd_adam(int argc, char **argv)
{
    if (argc != 8)
        return 2;
    slfm_safetensors f;
    int nd1, nd2;
    int64_t s1[8], s2[8];
    if (slfm_safetensors_load(argv[2], 0, &f) != 0)
        return die(argv[2]);
    float *p = read_tensor(&f, "p", &nd1, s1), *g = read_tensor(&f, "g", &nd2, s2);
    slfm_safetensors_free(&f);
    if (!p || !g || nd1 != 1 || nd2 != 2 || s2[1] != s1[0])
        return die("p must be [n], g [steps][n]");
    slfm_adam a;
    if (slfm_adam_init(&a, (size_t)s1[0], atof(argv[4]), atof(argv[5]), atof(argv[6]), atof(argv[7])) != 0)
        return die("adam");
    for (int64_t t = 0; t < s2[0]; t++)
        if (slfm_adam_step(&a, p, g + t * s1[0]) != 0)
            return die("step");
    writer *wr = calloc(1, sizeof *wr);
    int rc = add(wr, "p", p, 1, s1[0], 0, 0) | add(wr, "m", a.m, 1, s1[0], 0, 0) | add(wr, "v", a.v, 1, s1[0], 0, 0);
    if (rc || write_all(wr, argv[3]) != 0)
        return die(argv[3]);
    free(wr);
    slfm_adam_free(&a);
    free(p);
    free(g);
    return 0;
}

static int cmd_correct(int argc, char **argv)
{
    if (argc != 5)
        return 2;
    slfm_safetensors f;
    int ndim;
    int64_t shape[8];
    if (slfm_safetensors_load(argv[2], 0, &f) != 0)
        return die(argv[2]);
    float *view = read_tensor(&f, "view", &ndim, shape);
    slfm_safetensors_free(&f);
    if (!view || ndim != 2 || shape[0] % 3 || shape[1] % 3)
        return die("view must be [3h][3w]");
    const int h = (int)shape[0] / 3, w = (int)shape[1] / 3;
    float *out = malloc(sizeof(float) * 9 * (size_t)h * w);
    if (slfm_tw_correct_view(view, h, w, slfm_tw_default_order, atof(argv[4]), out) != 0)
        return die("correct");
    writer *wr = calloc(1, sizeof *wr);
    if (add(wr, "tw", out, 2, 3 * h, 3 * w, 0) != 0 || write_all(wr, argv[3]) != 0)
        return die(argv[3]);
    free(wr);
    free(view);
    free(out);
    return 0;
}

int main(int argc, char **argv)
{
    int rc = 2;
    if (argc >= 2 && strcmp(argv[1], "forward") == 0)
        rc = cmd_forward(argc, argv);
    else if (argc >= 2 && strcmp(argv[1], "loss") == 0)
        rc = cmd_loss(argc, argv);
    else if (argc >= 2 && strcmp(argv[1], "adam") == 0)
        rc = cmd_adam(argc, argv);
    else if (argc >= 2 && strcmp(argv[1], "correct") == 0)
        rc = cmd_correct(argc, argv);
    if (rc == 2)
        fprintf(stderr, "usage: twnet_tool forward|loss|adam|correct ... (see the source)\n");
    return rc;
}
