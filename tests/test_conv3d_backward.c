/* The conv3d backward (every instruction set this CPU has) against the plain-loop definition with double
 * accumulators, and against central finite differences of the forward in double; thread-count
 * independence of the result, bit for bit. */
#include "recon/conv3d.h"
#include "recon/conv3d_backward.h"
#include "recon/rng.h"
#include "tests/check.h"
#include "tests/conv3d_test_util.h"

#include <omp.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    int cin, cout, D, H, W;
    float slope;
    float *in, *w, *b, *out, *dout;
    size_t nin, nout, nw;
} layer_case;

static void make_case(layer_case *c, int cin, int cout, int D, int H, int W, float slope, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    *c = (layer_case){.cin = cin, .cout = cout, .D = D, .H = H, .W = W, .slope = slope};
    c->nin = (size_t)cin * D * H * W;
    c->nout = (size_t)cout * D * H * W;
    c->nw = (size_t)cout * cin * 27;
    c->in = malloc(sizeof(float) * c->nin);
    c->w = malloc(sizeof(float) * c->nw);
    c->b = malloc(sizeof(float) * (size_t)cout);
    c->out = malloc(sizeof(float) * c->nout);
    c->dout = malloc(sizeof(float) * c->nout);
    fill(c->in, c->nin, &r, 1);
    fill(c->w, c->nw, &r, 1.0 / sqrt(27.0 * cin));
    fill(c->b, (size_t)cout, &r, 0.1);
    fill(c->dout, c->nout, &r, 1);
    slfm_conv3d_forward_naive(c->out, c->in, c->w, c->b, cin, cout, D, H, W, slope);
}

static void free_case(layer_case *c)
{
    free(c->in);
    free(c->w);
    free(c->b);
    free(c->out);
    free(c->dout);
}

static void check_against_naive(int cin, int cout, int D, int H, int W, float slope, uint64_t seed)
{
    layer_case c;
    make_case(&c, cin, cout, D, H, W, slope, seed);
    float *rw = calloc(c.nw, sizeof(float)), *rb = calloc((size_t)cout, sizeof(float));
    float *rx = malloc(sizeof(float) * c.nin);
    slfm_conv3d_backward_naive(c.in, c.out, c.dout, c.w, cin, cout, D, H, W, slope, rw, rb, rx);
    float *gw = malloc(sizeof(float) * c.nw), *gb = malloc(sizeof(float) * (size_t)cout);
    float *gx = malloc(sizeof(float) * c.nin);
    const slfm_conv_isa best = slfm_conv_isa_detect();
    for (int isa = 0; isa <= (int)best; isa++) {
        setenv("SLFM_CONV_ISA", slfm_conv_isa_name((slfm_conv_isa)isa), 1);
        /* Accumulation: start from 1 everywhere and subtract it again. */
        for (size_t i = 0; i < c.nw; i++)
            gw[i] = 1.0f;
        for (int i = 0; i < cout; i++)
            gb[i] = 1.0f;
        memset(gx, 0xff, sizeof(float) * c.nin); /* NaN: every element must be written */
        CHECK(slfm_conv3d_backward(c.in, c.out, c.dout, c.w, cin, cout, D, H, W, slope, gw, gb, gx) == 0);
        for (size_t i = 0; i < c.nw; i++)
            gw[i] -= 1.0f;
        for (int i = 0; i < cout; i++)
            gb[i] -= 1.0f;
        const char *name = slfm_conv_isa_name((slfm_conv_isa)isa);
        double ew = rel_max_err(gw, rw, c.nw), eb = rel_max_err(gb, rb, (size_t)cout), ex = rel_max_err(gx, rx, c.nin);
        CHECK_MSG(ew < 1e-5 && eb < 1e-5 && ex < 2e-6, "%s %d->%d %dx%dx%d: dweight %g dbias %g din %g", name, cin, cout,
                  D, H, W, ew, eb, ex);
        /* No input gradient requested: the weight gradient is unchanged. */
        float *gw2 = calloc(c.nw, sizeof(float)), *gb2 = calloc((size_t)cout, sizeof(float));
        CHECK(slfm_conv3d_backward(c.in, c.out, c.dout, c.w, cin, cout, D, H, W, slope, gw2, gb2, NULL) == 0);
        CHECK(rel_max_err(gw2, rw, c.nw) < 1e-5);
        free(gw2);
        free(gb2);
    }
    unsetenv("SLFM_CONV_ISA");
    free(rw);
    free(rb);
    free(rx);
    free(gw);
    free(gb);
    free(gx);
    free_case(&c);
}

/* sum(dout * out) as a function of one weight or one input, in double, by central differences (the
 * naive forward accumulates in double; the step keeps every LeakyReLU on its side). */
static double objective(const layer_case *c, float *scratch)
{
    slfm_conv3d_forward_naive(scratch, c->in, c->w, c->b, c->cin, c->cout, c->D, c->H, c->W, c->slope);
    double s = 0;
    for (size_t i = 0; i < c->nout; i++)
        s += (double)c->dout[i] * scratch[i];
    return s;
}

static void check_finite_differences(void)
{
    layer_case c;
    make_case(&c, 3, 4, 4, 5, 6, 0.1f, 99);
    float *gw = calloc(c.nw, sizeof(float)), *gb = calloc(4, sizeof(float)), *gx = malloc(sizeof(float) * c.nin);
    float *scratch = malloc(sizeof(float) * c.nout);
    CHECK(slfm_conv3d_backward(c.in, c.out, c.dout, c.w, 3, 4, 4, 5, 6, 0.1f, gw, gb, gx) == 0);
    slfm_rng r;
    slfm_rng_seed(&r, 5);
    int checked = 0;
    for (int trial = 0; trial < 40; trial++) {
        const int which = trial % 3;
        float *p = which == 0 ? c.w + slfm_rng_below(&r, (uint32_t)c.nw)
                   : which == 1 ? c.b + slfm_rng_below(&r, 4)
                                : c.in + slfm_rng_below(&r, (uint32_t)c.nin);
        const double g = which == 0 ? gw[p - c.w] : which == 1 ? gb[p - c.b] : gx[p - c.in];
        const float saved = *p, h = 1e-2f;
        *p = saved + h;
        const double fp = objective(&c, scratch);
        *p = saved - h;
        const double fm = objective(&c, scratch);
        *p = saved;
        /* Skip steps that move a pre-activation across zero (the kink). */
        float *o0 = malloc(sizeof(float) * c.nout), *o1 = malloc(sizeof(float) * c.nout);
        *p = saved + h;
        slfm_conv3d_forward_naive(o0, c.in, c.w, c.b, 3, 4, 4, 5, 6, 0.1f);
        *p = saved - h;
        slfm_conv3d_forward_naive(o1, c.in, c.w, c.b, 3, 4, 4, 5, 6, 0.1f);
        *p = saved;
        bool kink = false;
        for (size_t i = 0; i < c.nout && !kink; i++)
            kink = (o0[i] > 0) != (o1[i] > 0);
        free(o0);
        free(o1);
        if (kink)
            continue;
        const double fd = (fp - fm) / (2.0 * h);
        CHECK_MSG(fabs(fd - g) <= 1e-3 * fmax(1.0, fabs(fd)), "kind %d: finite difference %.8g, gradient %.8g", which,
                  fd, g);
        checked++;
    }
    CHECK_MSG(checked >= 20, "only %d finite-difference probes away from kinks", checked);
    free(gw);
    free(gb);
    free(gx);
    free(scratch);
    free_case(&c);
}

static void check_thread_independence(void)
{
    layer_case c;
    make_case(&c, 17, 11, 5, 13, 9, 0.1f, 4);
    float *gw[3], *gb[3], *gx[3];
    const int saved = omp_get_max_threads();
    for (int t = 0; t < 3; t++) {
        gw[t] = calloc(c.nw, sizeof(float));
        gb[t] = calloc((size_t)c.cout, sizeof(float));
        gx[t] = malloc(sizeof(float) * c.nin);
        omp_set_num_threads(t + 1);
        CHECK(slfm_conv3d_backward(c.in, c.out, c.dout, c.w, c.cin, c.cout, c.D, c.H, c.W, c.slope, gw[t], gb[t],
                                   gx[t]) == 0);
    }
    omp_set_num_threads(saved);
    for (int t = 1; t < 3; t++) {
        CHECK(memcmp(gw[0], gw[t], sizeof(float) * c.nw) == 0);
        CHECK(memcmp(gb[0], gb[t], sizeof(float) * (size_t)c.cout) == 0);
        CHECK(memcmp(gx[0], gx[t], sizeof(float) * c.nin) == 0);
    }
    for (int t = 0; t < 3; t++) {
        free(gw[t]);
        free(gb[t]);
        free(gx[t]);
    }
    free_case(&c);
}

int main(void)
{
    check_against_naive(49, 64, 3, 9, 11, 0.1f, 1);
    check_against_naive(32, 16, 4, 13, 7, 0.1f, 2);
    check_against_naive(64, 32, 5, 6, 6, 0.1f, 9);
    check_against_naive(32, 32, 5, 6, 6, 0.1f, 10);
    check_against_naive(8, 4, 5, 17, 19, 0.1f, 3);
    check_against_naive(4, 1, 3, 23, 29, 0.1f, 4);
    check_against_naive(3, 5, 2, 1, 1, 0.1f, 5); /* 1x1 planes, partial output-channel blocks */
    check_against_naive(2, 8, 1, 2, 40, 1.0f, 6); /* no activation, one depth */
    check_against_naive(1, 1, 1, 1, 1, 0.1f, 7);
    check_finite_differences();
    check_thread_independence();
    return check_exit();
}
