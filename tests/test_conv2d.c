/* The SIMD 2-D convolutions (every ISA the CPU has) against plain double-precision loops: forward with
 * a concatenated input, ReLU and row ranges; the transposed (input-gradient) convolution; weight and
 * bias gradients. Odd widths and heights exercise partial vectors and staging edges. */
#include "recon/conv2d.h"
#include "recon/rng.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>

static float *random_array(slfm_rng *r, size_t n)
{
    float *a = malloc(sizeof(float) * (n ? n : 1));
    for (size_t i = 0; i < n; i++)
        a[i] = (float)slfm_rng_range(r, -1, 1);
    return a;
}

static double max_rel_err(const float *a, const float *b, size_t n)
{
    double scale = 1e-3, err = 0;
    for (size_t i = 0; i < n; i++)
        if (fabs(b[i]) > scale)
            scale = fabs(b[i]);
    for (size_t i = 0; i < n; i++) {
        double e = fabs((double)a[i] - b[i]) / scale;
        if (e > err)
            err = e;
    }
    return err;
}

static void check_case(slfm_rng *r, int cin, int ca, int cout, int k, int h, int w)
{
    const size_t nin = (size_t)cin * h * w, nout = (size_t)cout * h * w, nw = (size_t)cout * cin * k * k;
    float *in = random_array(r, nin), *wt = random_array(r, nw), *bias = random_array(r, (size_t)cout);
    float *dy = random_array(r, nout);
    float *ref = malloc(sizeof(float) * nout), *got = malloc(sizeof(float) * nout);
    float *dx_ref = malloc(sizeof(float) * nin), *dx = malloc(sizeof(float) * nin);
    float *dw_ref = malloc(sizeof(float) * nw), *db_ref = malloc(sizeof(float) * (size_t)cout);
    float *dw = malloc(sizeof(float) * nw), *db = malloc(sizeof(float) * (size_t)cout);
    slfm_conv2d_reference(cin, cout, k, in, h, w, wt, bias, ref);
    slfm_conv2d_reference_backward(cin, cout, k, in, h, w, wt, dy, dx_ref, dw_ref, db_ref);

    slfm_conv2d_plan p, pt;
    CHECK(slfm_conv2d_plan_init(&p, cin, cout, k) == 0);
    CHECK(slfm_conv2d_plan_init(&pt, cout, cin, k) == 0);
    slfm_conv2d_plan_pack(&p, wt, bias);
    slfm_conv2d_plan_pack_transposed(&pt, wt);
    size_t ns = slfm_conv2d_scratch_floats(&p, h, w), nst = slfm_conv2d_scratch_floats(&pt, h, w);
    size_t nsd = slfm_conv2d_dw_scratch_floats(cin, k, h, w);
    size_t nscr = ns > nst ? ns : nst;
    if (nsd > nscr)
        nscr = nsd;
    CHECK(ns <= slfm_conv2d_scratch_bound(cin, k, w));
    float *scratch = malloc(sizeof(float) * nscr);

    /* Forward over a concatenation in_a (ca channels) | in_b. */
    const float *in_b = ca < cin ? in + (size_t)ca * h * w : NULL;
    slfm_conv2d_run(&p, in, ca, in_b, h, w, got, 0, scratch, 0, h);
    double e = max_rel_err(got, ref, nout);
    CHECK_MSG(e < 1e-5, "%s forward %d(%d)->%d k%d %dx%d: rel err %.3g", slfm_isa_name(p.isa), cin, ca, cout, k,
              h, w, e);

    /* ReLU and a row range: rows outside [y0, y1) keep their previous content. */
    const int y0 = h / 3, y1 = h - h / 4;
    for (size_t i = 0; i < nout; i++)
        got[i] = 1234.0f;
    slfm_conv2d_run(&p, in, ca, in_b, h, w, got, SLFM_CONV_RELU, scratch, y0, y1);
    int bad = 0;
    for (int co = 0; co < cout; co++)
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++) {
                size_t i = ((size_t)co * h + y) * w + x;
                float want = (y >= y0 && y < y1) ? (ref[i] > 0 ? ref[i] : 0) : 1234.0f;
                if (fabsf(got[i] - want) > 1e-5f * (1 + fabsf(want)))
                    bad++;
            }
    CHECK_MSG(bad == 0, "%s relu/rows %d->%d k%d %dx%d: %d wrong", slfm_isa_name(p.isa), cin, cout, k, h, w, bad);

    /* Input gradient through the transposed plan. */
    slfm_conv2d_run(&pt, dy, cout, NULL, h, w, dx, 0, scratch, 0, h);
    e = max_rel_err(dx, dx_ref, nin);
    CHECK_MSG(e < 1e-5, "%s dx %d->%d k%d %dx%d: rel err %.3g", slfm_isa_name(p.isa), cin, cout, k, h, w, e);

    /* Weight gradients accumulate onto what is there. */
    for (size_t i = 0; i < nw; i++)
        dw[i] = 0.5f;
    for (int i = 0; i < cout; i++)
        db[i] = -0.25f;
    slfm_conv2d_backward_weights(cin, cout, k, in, ca, in_b, h, w, dy, dw, db, scratch);
    for (size_t i = 0; i < nw; i++)
        dw[i] -= 0.5f;
    for (int i = 0; i < cout; i++)
        db[i] += 0.25f;
    e = max_rel_err(dw, dw_ref, nw);
    CHECK_MSG(e < 1e-5, "%s dw %d->%d k%d %dx%d: rel err %.3g", slfm_isa_name(p.isa), cin, cout, k, h, w, e);
    e = max_rel_err(db, db_ref, (size_t)cout);
    CHECK_MSG(e < 1e-5, "%s db %d->%d k%d %dx%d: rel err %.3g", slfm_isa_name(p.isa), cin, cout, k, h, w, e);

    slfm_conv2d_plan_free(&p);
    slfm_conv2d_plan_free(&pt);
    free(in);
    free(wt);
    free(bias);
    free(dy);
    free(ref);
    free(got);
    free(dx_ref);
    free(dx);
    free(dw_ref);
    free(db_ref);
    free(dw);
    free(db);
    free(scratch);
}

int main(void)
{
    slfm_rng r;
    slfm_rng_seed(&r, 2024);
    static const struct { int cin, ca, cout, k, h, w; } cases[] = {
        {9, 9, 16, 3, 16, 16}, {16, 16, 16, 3, 7, 37}, {32, 16, 16, 3, 10, 20}, {128, 64, 32, 3, 5, 10},
        {16, 16, 144, 1, 6, 33}, {16, 16, 1, 3, 9, 48}, {3, 1, 5, 3, 1, 1}, {4, 4, 7, 3, 2, 3},
        {16, 16, 1, 3, 13, 131}, {8, 8, 12, 1, 3, 17},
    };
    const slfm_isa isas[3] = {SLFM_ISA_GENERIC, SLFM_ISA_AVX2, SLFM_ISA_AVX512};
    slfm_isa original = slfm_conv2d_isa();
    int tested = 0;
    for (int i = 0; i < 3; i++) {
        if (slfm_conv2d_set_isa(isas[i], NULL) != 0)
            continue;
        tested++;
        for (size_t c = 0; c < sizeof cases / sizeof cases[0]; c++)
            check_case(&r, cases[c].cin, cases[c].ca, cases[c].cout, cases[c].k, cases[c].h, cases[c].w);
    }
    CHECK(tested >= 1);
    printf("tested %d instruction sets\n", tested);
    slfm_conv2d_set_isa(original, NULL);
    /* An unknown ISA is refused. */
    CHECK(slfm_conv2d_set_isa((slfm_isa)7, NULL) != 0);
    return check_exit();
}
