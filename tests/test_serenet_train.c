/* The SeReNet trainer on a tiny synthetic problem: the parameter gradient of the whole loss (network,
 * projection, NLL-MPG / MSE, non-negativity penalty) against central finite differences, per tensor;
 * determinism (same seed -> same weights bit for bit, for 1 and 2 threads); checkpoint + resume equal to
 * the uninterrupted run bit for bit; a fresh trainer's zero biases and the resulting homogeneity of its
 * output in the input; a fixed patch that the trainer overfits. (PyTorch autograd checks
 * the same gradient to 1e-3 in tests/py/test_train_torch.py.) */
#include "recon/error.h"
#include "recon/serenet_train.h"
#include "tests/check.h"
#include "tests/train_test_util.h"

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

enum { V = 5, D = 5, P = 6 };
static const int RADIUS[D] = {2, 3, 4, 3, 2};

typedef struct {
    float input[V * P * P], meas[V * P * P];
} patch_data;

static void make_patch(patch_data *p, uint64_t seed, double mu)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int i = 0; i < V * P * P; i++) {
        p->input[i] = (float)slfm_rng_range(&r, 0, 60);
        p->meas[i] = (float)(mu + slfm_rng_poisson(&r, 30 + 20 * slfm_rng_uniform(&r)));
    }
}

/* Toy data source: a different fixed patch per draw of the generator. */
static int toy_next(void *ctx, slfm_rng *rng, float *input, float *meas, float *expected)
{
    (void)ctx;
    (void)expected;
    patch_data p;
    make_patch(&p, slfm_rng_u64(rng), 100);
    memcpy(input, p.input, sizeof p.input);
    memcpy(meas, p.meas, sizeof p.meas);
    return 0;
}

static slfm_serenet_trainer *make_trainer(const slfm_psf *psf, slfm_loss_kind loss, double lr, uint64_t seed)
{
    slfm_train_config c;
    slfm_train_config_default(&c);
    c.patch = P;
    c.views_per_step = 3;
    c.loss.kind = loss;
    c.loss.mu = 100;
    c.loss.sigma = 2;
    c.lr = lr;
    c.seed = seed;
    c.total_steps = 100;
    slfm_serenet_trainer *t = NULL;
    if (slfm_trainer_create(&c, psf, NULL, &t) != 0)
        fprintf(stderr, "trainer: %s\n", slfm_error());
    CHECK(t != NULL);
    return t;
}

/* Scales the initial weights up so that the activations (and the projection) are of order of the data. */
static void boost_weights(slfm_serenet_trainer *t, float factor)
{
    slfm_serenet *net = slfm_trainer_net_mut(t);
    for (size_t i = 0; i < net->num_params; i++)
        net->params[i] *= factor;
}

/* final_bias moves conv 9's output b away from 0, the penalty's kink: b > 0 everywhere (the projection
 * then stays away from the loss's clamp at 0 too), or b < 0 everywhere (the penalty's linear side). Finite differences hold away from those kinks, as for any subgradient. */
static void check_finite_differences(const slfm_psf *psf, slfm_loss_kind kind, float final_bias)
{
    slfm_serenet_trainer *t = make_trainer(psf, kind, 1e-4, 3);
    if (!t)
        return;
    slfm_serenet *nb = slfm_trainer_net_mut(t);
    slfm_serenet_init_random(nb, 3); /* random biases too (a fresh trainer zeroes them): every term active */
    boost_weights(t, 2.0f);
    nb->params[nb->offset[SLFM_SERENET_TENSORS - 1]] = final_bias;
    patch_data p;
    make_patch(&p, 9, 100);
    const int views[3] = {4, 0, 2};
    slfm_serenet *net = slfm_trainer_net_mut(t);
    const size_t n = net->num_params;
    float *g = malloc(sizeof(float) * n), *g2 = malloc(sizeof(float) * n);
    double loss;
    CHECK(slfm_trainer_loss_grad(t, p.input, p.meas, views, 3, &loss, g) == 0);
    int agree = 0;
    for (int tsr = 0; tsr < SLFM_SERENET_TENSORS; tsr++) {
        /* The tensor's element with the largest gradient, stepped by a relative 1e-2 (at least 1e-3):
         * large enough for float rounding of the forward pass, small enough to cross few kinks. */
        const size_t off = net->offset[tsr];
        const size_t len = (tsr + 1 < SLFM_SERENET_TENSORS ? net->offset[tsr + 1] : n) - off;
        size_t best = off;
        for (size_t i = off; i < off + len; i++)
            if (fabs(g[i]) > fabs(g[best]))
                best = i;
        const float saved = net->params[best];
        const double h = fmax(1e-2 * fabs(saved), 1e-3);
        double lp, lm;
        net->params[best] = (float)(saved + h);
        const double hp = (double)net->params[best] - saved;
        CHECK(slfm_trainer_loss_grad(t, p.input, p.meas, views, 3, &lp, g2) == 0);
        net->params[best] = (float)(saved - h);
        const double hm = saved - (double)net->params[best];
        CHECK(slfm_trainer_loss_grad(t, p.input, p.meas, views, 3, &lm, g2) == 0);
        net->params[best] = saved;
        const double fd = (lp - lm) / (hp + hm);
        const bool ok = fabs(fd - g[best]) <= 2e-2 * fabs(fd) + 1e-7 * fabs(loss);
        agree += ok;
        if (!ok)
            fprintf(stderr, "%s (final bias %g) %s[%zu]: finite difference %.8g, gradient %.8g\n",
                    slfm_loss_kind_name(kind), final_bias, slfm_serenet_tensor_name(tsr), best - off, fd, g[best]);
    }
    /* A LeakyReLU kink crossed by a step can spoil a difference; never more than one. */
    CHECK_MSG(agree >= SLFM_SERENET_TENSORS - 1, "%s: %d of %d tensors agree with finite differences",
              slfm_loss_kind_name(kind), agree, SLFM_SERENET_TENSORS);
    free(g);
    free(g2);
    slfm_trainer_free(t);
}

static void run_steps(slfm_serenet_trainer *t, int steps)
{
    slfm_train_source src = {.ctx = NULL, .next = toy_next};
    for (int s = 0; s < steps; s++)
        CHECK(slfm_trainer_step_source(t, &src, NULL) == 0);
}

static bool same_weights(const slfm_serenet_trainer *a, const slfm_serenet_trainer *b)
{
    const slfm_serenet *x = slfm_trainer_net(a), *y = slfm_trainer_net(b);
    return x->num_params == y->num_params && memcmp(x->params, y->params, sizeof(float) * x->num_params) == 0;
}

static void check_determinism_and_resume(const slfm_psf *psf)
{
    const int saved_threads = omp_get_max_threads();
    slfm_serenet_trainer *a = make_trainer(psf, SLFM_LOSS_NLL_MPG, 1e-3, 5), *b = make_trainer(psf, SLFM_LOSS_NLL_MPG, 1e-3, 5);
    if (!a || !b)
        return;
    omp_set_num_threads(2);
    run_steps(a, 4);
    omp_set_num_threads(1);
    run_steps(b, 4);
    omp_set_num_threads(saved_threads);
    CHECK_MSG(same_weights(a, b), "the same seed on 1 and 2 threads gave different weights");
    const slfm_serenet *na = slfm_trainer_net(a);
    bool changed = false;
    slfm_serenet_trainer *fresh = make_trainer(psf, SLFM_LOSS_NLL_MPG, 1e-3, 5);
    changed = !same_weights(a, fresh);
    CHECK_MSG(changed, "four steps left the weights unchanged");
    (void)na;

    /* Resume: 2 steps, checkpoint, a new trainer loads it and takes 2 more. */
    char path[] = "/tmp/slfm-train-test-XXXXXX";
    const int fd = mkstemp(path);
    CHECK(fd >= 0);
    close(fd);
    slfm_serenet_trainer *c = make_trainer(psf, SLFM_LOSS_NLL_MPG, 1e-3, 5);
    run_steps(c, 2);
    CHECK(slfm_trainer_save_checkpoint(c, path, "{\"note\":\"test\"}") == 0);
    slfm_serenet_trainer *d = make_trainer(psf, SLFM_LOSS_NLL_MPG, 1e-3, 5);
    char *extra = NULL;
    CHECK(slfm_trainer_load_checkpoint(d, path, &extra) == 0);
    CHECK(extra && strcmp(extra, "{\"note\":\"test\"}") == 0);
    free(extra);
    CHECK_INT(slfm_trainer_steps_done(d), 2);
    CHECK(same_weights(c, d));
    run_steps(d, 2);
    CHECK_MSG(same_weights(a, d), "resumed run differs from the uninterrupted one");
    /* The configuration is checked on resume. */
    slfm_serenet_trainer *e = make_trainer(psf, SLFM_LOSS_NLL_MPG, 2e-3, 5);
    CHECK(slfm_trainer_load_checkpoint(e, path, NULL) == -1);
    CHECK(strstr(slfm_error(), "different lr") != NULL);
    slfm_train_config cfg;
    CHECK(slfm_checkpoint_read_config(path, &cfg, NULL) == 0);
    CHECK_INT(cfg.patch, P);
    /* Not a checkpoint. */
    CHECK(slfm_trainer_load_checkpoint(e, "/nonexistent/ckpt", NULL) == -1);
    unlink(path);
    slfm_trainer_free(a);
    slfm_trainer_free(b);
    slfm_trainer_free(c);
    slfm_trainer_free(d);
    slfm_trainer_free(e);
    slfm_trainer_free(fresh);
}

/* max |a - scale * b| / max |scale * b| over the network's output (stage OUTPUT) for inputs x and x / scale. */
static double homogeneity_error(const slfm_serenet *net, const float *shift, const float *x, float scale)
{
    slfm_serenet_acts acts;
    if (slfm_serenet_acts_alloc(&acts, net, D, P, P) != 0)
        return INFINITY;
    const size_t nout = (size_t)D * acts.height[SLFM_SERENET_STAGE_OUTPUT] * acts.width[SLFM_SERENET_STAGE_OUTPUT];
    float *a = malloc(sizeof(float) * nout), *xs = malloc(sizeof(float) * V * P * P);
    double err = INFINITY;
    if (a && xs && slfm_serenet_forward_plain(net, &acts, x, shift) == 0) {
        memcpy(a, acts.mem + acts.offset[SLFM_SERENET_STAGE_OUTPUT], sizeof(float) * nout);
        for (int i = 0; i < V * P * P; i++)
            xs[i] = x[i] / scale;
        if (slfm_serenet_forward_plain(net, &acts, xs, shift) == 0) {
            const float *b = acts.mem + acts.offset[SLFM_SERENET_STAGE_OUTPUT];
            double num = 0, den = 0;
            for (size_t i = 0; i < nout; i++) {
                num = fmax(num, fabs(a[i] - scale * b[i]));
                den = fmax(den, fabs(scale * b[i]));
            }
            err = den > 0 ? num / den : INFINITY;
        }
    }
    free(a);
    free(xs);
    slfm_serenet_acts_free(&acts);
    return err;
}

/* A fresh trainer starts from PyTorch's default weights with zero biases, so its initial output is
 * positively homogeneous in the input (10x brighter in, 10x brighter out) rather than dominated by an
 * input-independent constant (the random-bias start froze the 63x run below the clamp). */
static void check_fresh_init(const slfm_psf *psf)
{
    slfm_serenet_trainer *t = make_trainer(psf, SLFM_LOSS_NLL_MPG, 1e-4, 5);
    if (!t)
        return;
    const slfm_serenet *net = slfm_trainer_net(t);
    int nonzero_bias = 0, zero_weight = 0;
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        for (int k = 0; k < net->cout[i]; k++)
            nonzero_bias += net->params[net->offset[2 * i + 1] + (size_t)k] != 0;
        const double bound = 1.0 / sqrt(27.0 * net->cin[i]);
        for (size_t k = 0; k < (size_t)net->cout[i] * net->cin[i] * 27; k++) {
            const float w = net->params[net->offset[2 * i] + k];
            zero_weight += w == 0 || fabs(w) > bound;
        }
    }
    CHECK_MSG(nonzero_bias == 0 && zero_weight == 0, "fresh trainer: %d nonzero biases, %d weights 0 or out of bound",
              nonzero_bias, zero_weight);
    patch_data p;
    make_patch(&p, 33, 100);
    const double e = homogeneity_error(net, slfm_trainer_shift(t), p.input, 10.0f);
    CHECK_MSG(e < 1e-5, "fresh trainer: output(x) vs 10 * output(x / 10): relative error %.3g", e);
    /* The check can fail: with PyTorch's random biases the same network is far from homogeneous. */
    slfm_serenet rnd;
    CHECK(slfm_serenet_init(&rnd, V) == 0);
    slfm_serenet_init_random(&rnd, 5);
    const double er = homogeneity_error(&rnd, slfm_trainer_shift(t), p.input, 10.0f);
    CHECK_MSG(er > 1e-2, "random biases: homogeneity error %.3g, expected large", er);
    slfm_serenet_free(&rnd);
    slfm_trainer_free(t);
}

/* --init refocus: the initial network is shift-and-add refocusing with the gain that makes the volume's
 * projection carry the views' light. For views that are all c, the refocused stack is c at every depth,
 * so the output at the patch centre is c / (output_gain * mean_a sum_d sum H_{a,d}), up to the 0.1-scaled
 * random paths. The default start has no such gain (checked: it is off by far more). */
static double centre_output(const slfm_serenet *net, const float *shift, float c)
{
    slfm_serenet_acts acts;
    if (slfm_serenet_acts_alloc(&acts, net, D, P, P) != 0)
        return NAN;
    float x[V * P * P];
    for (int i = 0; i < V * P * P; i++)
        x[i] = c;
    double v = NAN;
    if (slfm_serenet_forward_plain(net, &acts, x, shift) == 0) {
        const int oh = acts.height[SLFM_SERENET_STAGE_OUTPUT], ow = acts.width[SLFM_SERENET_STAGE_OUTPUT];
        v = acts.mem[acts.offset[SLFM_SERENET_STAGE_OUTPUT] + ((size_t)(D / 2) * oh + oh / 2) * ow + ow / 2];
    }
    slfm_serenet_acts_free(&acts);
    return v;
}

static void check_refocus_init(const slfm_psf *psf)
{
    double psf_sum = 0;
    for (int a = 0; a < V; a++)
        for (int d = 0; d < D; d++)
            for (int i = 0; i < (2 * RADIUS[d] + 1) * (2 * RADIUS[d] + 1); i++)
                psf_sum += slfm_psf_kernel(psf, a, d)[i];
    psf_sum /= V;
    slfm_train_config c;
    slfm_train_config_default(&c);
    c.patch = P;
    c.views_per_step = 3;
    c.init = SLFM_INIT_REFOCUS;
    slfm_serenet_trainer *t = NULL, *t_default = NULL;
    CHECK(slfm_trainer_create(&c, psf, NULL, &t) == 0);
    c.init = SLFM_INIT_DEFAULT;
    CHECK(slfm_trainer_create(&c, psf, NULL, &t_default) == 0);
    if (!t || !t_default) {
        slfm_trainer_free(t);
        slfm_trainer_free(t_default);
        return;
    }
    const double want = 50.0 / (c.output_gain * psf_sum);
    const double got = centre_output(slfm_trainer_net(t), slfm_trainer_shift(t), 50.0f);
    const double got_default = centre_output(slfm_trainer_net(t_default), slfm_trainer_shift(t_default), 50.0f);
    printf("refocus init: centre output %.4g, expected %.4g (default init: %.4g)\n", got, want, got_default);
    CHECK_MSG(fabs(got / want - 1) < 0.3, "refocus init: centre output %.4g, expected %.4g", got, want);
    CHECK_MSG(!(fabs(got_default / want - 1) < 0.3), "default init: centre output %.4g is the refocus gain", got_default);
    /* Biases start at zero, and the configuration (so the checkpoint) records the initialisation. */
    const slfm_serenet *net = slfm_trainer_net(t);
    int nonzero_bias = 0;
    for (int i = 0; i < SLFM_SERENET_CONVS; i++)
        for (int k = 0; k < net->cout[i]; k++)
            nonzero_bias += net->params[net->offset[2 * i + 1] + (size_t)k] != 0;
    CHECK(nonzero_bias == 0);
    char *json = slfm_train_config_to_json(slfm_trainer_config(t));
    CHECK(json && strstr(json, "\"init\":\"refocus\""));
    slfm_train_config back;
    slfm_train_config_default(&back);
    CHECK(json && slfm_train_config_from_json(&back, json, "test") == 0 && back.init == SLFM_INIT_REFOCUS);
    CHECK(slfm_train_config_from_json(&back, "{\"init\": \"dirac\"}", "test") != 0);
    CHECK(strstr(slfm_error(), "init") != NULL);
    free(json);
    slfm_trainer_free(t);
    slfm_trainer_free(t_default);
}

static void check_overfit(const slfm_psf *psf)
{
    slfm_serenet_trainer *t = make_trainer(psf, SLFM_LOSS_NLL_MPG, 3e-3, 8);
    if (!t)
        return;
    patch_data p;
    make_patch(&p, 21, 100);
    slfm_train_stats st;
    double first = 0, last = 0;
    for (int s = 0; s < 150; s++) {
        CHECK(slfm_trainer_step(t, p.input, p.meas, NULL, &st) == 0);
        if (s == 0)
            first = st.data_loss;
        last = st.data_loss;
    }
    /* The Poisson-Gaussian NLL of the data under its own mean is about 0.5 log(2 pi e lambda) ~ 3.2 nats
     * per pixel here; at the start the volume is ~0 and the NLL is ~x log(1/eps) ~ hundreds. */
    printf("overfit: data loss %.4g -> %.4g after 150 steps\n", first, last);
    CHECK_MSG(last < 0.05 * first && last < 8, "overfit: %.4g -> %.4g", first, last);
    slfm_trainer_free(t);
}

int main(void)
{
    slfm_psf *psf = train_test_psf(V, D, RADIUS, 42);
    CHECK(psf != NULL);
    if (!psf)
        return check_exit();
    check_finite_differences(psf, SLFM_LOSS_NLL_MPG, 3.0f);
    check_finite_differences(psf, SLFM_LOSS_MSE, 3.0f);
    /* b < 0 everywhere: the penalty's linear side and negative projections. NLL-MPG is flat there and
     * passes a straight-through gradient instead (checked per pixel in test_nll_mpg, through the whole
     * network against torch in test_train_torch.py), so this case uses L1, which has no clamp. */
    check_finite_differences(psf, SLFM_LOSS_L1, -3.0f);
    check_determinism_and_resume(psf);
    check_fresh_init(psf);
    check_refocus_init(psf);
    check_overfit(psf);
    slfm_psf_free(psf);
    return check_exit();
}
