/* The bfloat16 conv3d kernels (recon/conv3d_bf16.h):
 *  - the rounding against hand-worked bit patterns and against the kernels' own conversion;
 *  - each layer shape against the plain-loop definition run on the bf16-rounded weights and inputs (the
 *    kernels must reproduce those sums to float accumulation error: a layout or pairing mistake is off by
 *    orders of magnitude), and against the unrounded float definition within the documented bound
 *    (2^-7 + 2^-16) * sum |w||x|;
 *  - a SeReNet streaming pass in bf16 against the same pass in float32.
 * Skipped (77) on CPUs without AVX-512 BF16. */
#include "recon/conv3d.h"
#include "recon/conv3d_bf16.h"
#include "recon/error.h"
#include "recon/rng.h"
#include "recon/serenet.h"
#include "tests/check.h"
#include "tests/conv3d_test_util.h"

#include <omp.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

static float from_bits(uint32_t u)
{
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

static void check_rounding(void)
{
    CHECK_INT(slfm_bf16_bits(1.0f), 0x3f80);
    CHECK_INT(slfm_bf16_bits(-2.0f), 0xc000);
    CHECK_INT(slfm_bf16_bits(from_bits(0x3f808000u)), 0x3f80); /* tie: to even (down) */
    CHECK_INT(slfm_bf16_bits(from_bits(0x3f818000u)), 0x3f82); /* tie: to even (up) */
    CHECK_INT(slfm_bf16_bits(from_bits(0x3f808001u)), 0x3f81); /* above the tie */
    CHECK_INT(slfm_bf16_bits(from_bits(0x7f7fffffu)), 0x7f80); /* FLT_MAX rounds to infinity */
    CHECK_INT(slfm_bf16_bits(INFINITY), 0x7f80);
    CHECK(isnan(slfm_bf16_round(NAN)));
    CHECK(slfm_bf16_round(0.0f) == 0.0f);

    /* The kernels' conversion (vcvtneps2bf16) against the scalar rounding on normal numbers, with an odd
     * channel count (the last pair's high half must be zero). */
    slfm_plane_geom g;
    CHECK(slfm_plane_geom_init(&g, 5, 37) == 0);
    float *p = slfm_plane_alloc(&g, 3);
    uint32_t *q = slfm_pair_plane_alloc(&g, 3);
    slfm_rng r;
    slfm_rng_seed(&r, 9);
    for (size_t k = 0; k < 3 * g.cstride; k++)
        p[k] = (float)(slfm_rng_normal(&r) * exp(3 * slfm_rng_normal(&r)));
    slfm_plane_to_bf16_pairs(&g, p, 3, q);
    int bad = 0;
    for (size_t k = 0; k < g.cstride; k++) {
        bad += (q[k] & 0xffffu) != slfm_bf16_bits(p[k]) || (q[k] >> 16) != slfm_bf16_bits(p[g.cstride + k]);
        bad += q[g.cstride + k] != slfm_bf16_bits(p[2 * g.cstride + k]);
    }
    CHECK_INT(bad, 0);
    slfm_plane_free(p);
    slfm_plane_free((float *)q);
    slfm_plane_geom_free(&g);
}

static void check_shape(int cin, int cout, int D, int H, int W, float slope, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    const size_t nin = (size_t)cin * D * H * W, nout = (size_t)cout * D * H * W, nw = (size_t)cout * cin * 27;
    float *in = malloc(sizeof(float) * nin), *w = malloc(sizeof(float) * nw), *b = malloc(sizeof(float) * (size_t)cout);
    float *in_r = malloc(sizeof(float) * nin), *w_r = malloc(sizeof(float) * nw), *abs_in = malloc(sizeof(float) * nin);
    float *abs_w = malloc(sizeof(float) * nw), *ref_r = malloc(sizeof(float) * nout), *ref = malloc(sizeof(float) * nout);
    float *mag = malloc(sizeof(float) * nout), *got = malloc(sizeof(float) * nout);
    fill(in, nin, &r, 1);
    fill(w, nw, &r, 1.0 / sqrt(27.0 * cin));
    fill(b, (size_t)cout, &r, 0.1);
    for (size_t k = 0; k < nin; k++) {
        in_r[k] = slfm_bf16_round(in[k]);
        abs_in[k] = fabsf(in[k]);
    }
    for (size_t k = 0; k < nw; k++) {
        w_r[k] = slfm_bf16_round(w[k]);
        abs_w[k] = fabsf(w[k]);
    }
    slfm_conv3d_forward_naive(ref_r, in_r, w_r, b, cin, cout, D, H, W, slope);
    slfm_conv3d_forward_naive(ref, in, w, b, cin, cout, D, H, W, slope);
    slfm_conv3d_forward_naive(mag, abs_in, abs_w, NULL, cin, cout, D, H, W, 1.0f); /* sum |w||x| */
    memset(got, 0xff, sizeof(float) * nout); /* NaN: every output must be written */
    CHECK_MSG(slfm_conv3d_bf16_forward(got, in, w, b, cin, cout, D, H, W, slope) == 0, "%s", slfm_error());
    double worst_r = 0, worst = 0;
    for (size_t k = 0; k < nout; k++) {
        /* Float accumulation of up to 27 cin terms: a few ulps of the magnitude. */
        const double er = fabs((double)got[k] - ref_r[k]) / (mag[k] * 1e-6 + 1e-30);
        const double e = fabs((double)got[k] - ref[k]) / (mag[k] * (0x1p-7 + 0x1p-16) + mag[k] * 1e-6 + 1e-30);
        if (!(er <= worst_r))
            worst_r = er;
        if (!(e <= worst))
            worst = e;
    }
    CHECK_MSG(worst_r <= 1, "cin %d cout %d D %d H %d W %d: off the rounded-input sums by %g x 1e-6 sum|w||x|", cin,
              cout, D, H, W, worst_r);
    CHECK_MSG(worst <= 1, "cin %d cout %d D %d H %d W %d: %g x the bf16 error bound", cin, cout, D, H, W, worst);
    free(in), free(w), free(b), free(in_r), free(w_r), free(abs_in), free(abs_w), free(ref_r), free(ref), free(mag),
        free(got);
}

/* Largest |a - b| over n, relative to the peak of b, and the mean. */
static void vol_diff(const float *a, const float *b, size_t n, double *emax, double *emean)
{
    double vmax = 0, m = 0, s = 0;
    for (size_t k = 0; k < n; k++) {
        const double e = fabs((double)a[k] - b[k]);
        m = fmax(m, e);
        s += e;
        vmax = fmax(vmax, fabs(b[k]));
    }
    *emax = m / (vmax > 0 ? vmax : 1);
    *emean = s / (double)n / (vmax > 0 ? vmax : 1);
}

/* A SeReNet window pass (random weights, 7 views) in bf16 against float32: close (the per-layer rounding
 * compounds through nine layers), and different (bf16 really ran). The layer mask selects layers: the
 * shipped default (SLFM_SERENET_BF16_LAYERS) differs from all nine, mask 0 is float32 bit for bit, a mask
 * of the last layer alone changes the output, bits beyond the ninth layer are refused. */
static void check_serenet(void)
{
    const int V = 7, D = 5, H = 11, W = 13;
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, V) == 0);
    slfm_serenet_init_random(&net, 21);
    CHECK(slfm_serenet_prepare(&net) == 0);
    slfm_rng r;
    slfm_rng_seed(&r, 22);
    float *views = malloc(sizeof(float) * V * H * W), *shift = malloc(sizeof(float) * V * D * 2);
    for (int k = 0; k < V * H * W; k++)
        views[k] = (float)(10 * slfm_rng_uniform(&r));
    for (int k = 0; k < V * D * 2; k++)
        shift[k] = (float)(2 * slfm_rng_normal(&r));
    enum { PASSES = 5 };
    const unsigned masks[PASSES] = {0, SLFM_SERENET_BF16_LAYERS, 0x1ff, 0x100, 0};
    float *vol[PASSES];
    int oh, ow;
    slfm_serenet_options o;
    slfm_serenet_options_default(&o);
    o.raw_output = true;
    for (int p = 0; p < PASSES; p++) {
        if (p == 1)
            CHECK_MSG(slfm_serenet_set_bf16(&net, true) == 0, "%s", slfm_error());
        else
            CHECK_MSG(slfm_serenet_set_bf16_layers(&net, masks[p]) == 0, "%s", slfm_error());
        CHECK(net.bf16 == (masks[p] != 0) && net.bf16_layers == masks[p]);
        CHECK_MSG(slfm_serenet_reconstruct(&net, views, H, W, shift, D, &o, NULL, &vol[p], &oh, &ow) == 0, "%s",
                  slfm_error());
    }
    const size_t n = (size_t)D * oh * ow;
    double vmax = 0;
    for (size_t k = 0; k < n; k++)
        vmax = fmax(vmax, fabs(vol[0][k]));
    CHECK(vmax > 0);
    for (int p = 1; p <= 3; p++) {
        double e, emean;
        vol_diff(vol[p], vol[0], n, &e, &emean);
        printf("serenet bf16 (layers 0x%x) vs float32: max error %.2e, mean %.2e of the output's peak (%g)\n", masks[p],
               e, emean, vmax);
        CHECK_MSG(e < 3e-2 && emean < 1e-2, "bf16 SeReNet (0x%x) off float32 by %g (max), %g (mean)", masks[p], e, emean);
        CHECK_MSG(emean > 1e-7, "bf16 SeReNet (0x%x) equals float32 (%g): the bf16 kernels did not run", masks[p], emean);
    }
    double e, emean;
    vol_diff(vol[1], vol[2], n, &e, &emean);
    CHECK_MSG(emean > 1e-7, "the default mask 0x%x gives the all-nine result: the layer choice is ignored",
              SLFM_SERENET_BF16_LAYERS);
    CHECK_MSG(memcmp(vol[4], vol[0], sizeof(float) * n) == 0, "mask 0 is not float32 bit for bit");
    /* Context planes computed only as far as the kept ones need (the bf16 pair rings then start mid-table):
     * the kept planes equal those of a run that computes every plane, bit for bit; the others are 0. */
    for (int pass = 0; pass < 2; pass++) {
        CHECK(slfm_serenet_set_bf16_layers(&net, pass ? 0x1ff : 0) == 0);
        float *all = NULL, *kept = NULL;
        int h2, w2;
        CHECK(slfm_serenet_reconstruct_kept(&net, views, H, W, shift, D, 0, D, &o, NULL, &all, &h2, &w2) == 0);
        CHECK(slfm_serenet_reconstruct_kept(&net, views, H, W, shift, D, 2, 2, &o, NULL, &kept, &h2, &w2) == 0);
        const size_t pl = (size_t)h2 * w2;
        CHECK_MSG(memcmp(all + 2 * pl, kept + 2 * pl, sizeof(float) * 2 * pl) == 0, "kept planes (bf16 %d) differ", pass);
        double z = 0;
        for (size_t k = 0; k < pl; k++)
            z += fabs(kept[k]) + fabs(kept[pl + k]) + fabs(kept[4 * pl + k]);
        CHECK(z == 0);
        free(all);
        free(kept);
    }
    CHECK(slfm_serenet_set_bf16_layers(&net, 0x200) == -1 && strstr(slfm_error(), "0x200"));
    /* The metadata string names each conv's precision. */
    const struct {
        unsigned mask;
        const char *text;
    } names[] = {{0, "float32"}, {0x1ff, "bfloat16"}, {0xff, "bfloat16 (convs 1-8), float32 (conv 9)"},
                 {0x100, "bfloat16 (conv 9), float32 (convs 1-8)"},
                 {0x15, "bfloat16 (convs 1, 3, 5), float32 (convs 2, 4, 6-9)"}};
    for (size_t k = 0; k < sizeof names / sizeof *names; k++) {
        char buf[96];
        CHECK(slfm_serenet_set_bf16_layers(&net, names[k].mask) == 0);
        CHECK_MSG(strcmp(slfm_serenet_precision(&net, buf, sizeof buf), names[k].text) == 0, "0x%x: '%s'",
                  names[k].mask, buf);
    }
    for (int p = 0; p < PASSES; p++)
        free(vol[p]);
    free(views);
    free(shift);
    slfm_serenet_free(&net);
}

/* slfm_conv3d_bf16_plane_share with a pair plane, by a team of T on one plane: the output equals one thread's
 * bit for bit, the pairs are that output rounded, pads included (each tile rounded by the
 * thread that computed it); plane sizes give every block length of both shapes. */
static void check_share_pairs(int cin, int cout, int H, int W, int T, uint64_t seed)
{
    share_case c;
    share_case_init(&c, cin, cout, H, W, seed);
    const slfm_plane_geom *g = &c.g;
    slfm_conv3d_bf16_layer L;
    CHECK(slfm_conv3d_bf16_layer_init(&L, c.w, c.b, cin, cout, 0.1f) == 0);
    float *want = slfm_plane_alloc(g, cout), *got = slfm_plane_alloc(g, cout);
    const size_t ps = slfm_pair_plane_elems(g, cin);
    uint32_t *inp = slfm_pair_plane_alloc(g, 3 * 2 * L.cpairs);
    for (int k = 0; k < 3; k++)
        slfm_plane_to_bf16_pairs(g, c.in + (size_t)k * cin * g->cstride, cin, inp + (size_t)k * ps);
    uint32_t *pairs = slfm_pair_plane_alloc(g, cout), *ref = slfm_pair_plane_alloc(g, cout);
#pragma omp parallel num_threads(1) /* the reference: one thread computes every tile */
    slfm_conv3d_bf16_plane_team(&L, g, inp, inp + ps, inp + 2 * ps, want);
#pragma omp parallel num_threads(T)
    {
        slfm_conv3d_bf16_plane_share(&L, g, inp, inp + ps, inp + 2 * ps, got, pairs);
#pragma omp barrier
    }
    slfm_plane_to_bf16_pairs(g, want, cout, ref);
    CHECK_MSG(memcmp(want, got, sizeof(float) * g->cstride * (size_t)cout) == 0, "%d->%d %dx%d, %d threads: output",
              cin, cout, H, W, T);
    CHECK_MSG(memcmp(ref, pairs, sizeof(uint32_t) * slfm_pair_plane_elems(g, cout)) == 0,
              "%d->%d %dx%d, %d threads: pairs", cin, cout, H, W, T);
    slfm_plane_free(want), slfm_plane_free(got);
    slfm_plane_free((float *)inp), slfm_plane_free((float *)pairs), slfm_plane_free((float *)ref);
    slfm_conv3d_bf16_layer_free(&L);
    share_case_free(&c);
}

static void share_pairs(int T, uint64_t *seed)
{
    check_share_pairs(5, 8, 7, 13, T, (*seed)++);
    check_share_pairs(4, 1, 18, 18, T, (*seed)++);
    check_share_pairs(3, 6, 2, 5, T, (*seed)++);
}

int main(void)
{
    check_rounding();
    if (!slfm_conv_bf16_available()) {
        slfm_serenet net;
        CHECK(slfm_serenet_init(&net, 3) == 0);
        CHECK(slfm_serenet_set_bf16(&net, true) == -1 && !net.bf16); /* a clear refusal, float32 kept */
        slfm_serenet_free(&net);
        printf("no AVX-512 BF16 on this CPU: kernels skipped\n");
        return check_failures ? check_exit() : 77;
    }
    check_shape(49, 64, 3, 9, 11, 0.1f, 1);
    check_shape(32, 16, 4, 13, 7, 0.1f, 2);
    check_shape(5, 32, 3, 7, 13, 0.1f, 8);
    check_shape(8, 4, 5, 17, 19, 0.1f, 3);
    check_shape(4, 1, 3, 23, 29, 0.1f, 4); /* the 1 x 12 block */
    check_shape(3, 5, 2, 1, 1, 0.1f, 5);   /* a partial block of output channels, a 1x1 plane */
    check_shape(2, 9, 1, 2, 40, 1.0f, 6);  /* no activation, one depth */
    check_shape(1, 1, 1, 1, 1, 0.1f, 7);
    /* The balanced tiling: every block length of both shapes, teams of 1, 2, 3 and 5. */
    sweep_tilings(check_shape, share_pairs);
    check_serenet();
    return check_exit();
}
