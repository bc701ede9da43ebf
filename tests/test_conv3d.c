/* The fast conv3d kernels (every instruction set this CPU has) against the plain-loop definition, on
 * shapes that exercise every register-block shape, partial channel blocks, odd sizes and tiny planes. */
#include "recon/conv3d.h"
#include "recon/conv3d_bf16.h"
#include "recon/rng.h"
#include "tests/check.h"
#include "tests/conv3d_test_util.h"

#include <omp.h>
#include <stdlib.h>
#include <string.h>

static void check_shape(int cin, int cout, int D, int H, int W, float slope, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    const size_t nin = (size_t)cin * D * H * W, nout = (size_t)cout * D * H * W;
    float *in = malloc(sizeof(float) * nin), *w = malloc(sizeof(float) * (size_t)cout * cin * 27);
    float *b = malloc(sizeof(float) * (size_t)cout), *ref = malloc(sizeof(float) * nout);
    float *got = malloc(sizeof(float) * nout);
    fill(in, nin, &r, 1);
    fill(w, (size_t)cout * cin * 27, &r, 1.0 / sqrt(27.0 * cin));
    fill(b, (size_t)cout, &r, 0.1);
    slfm_conv3d_forward_naive(ref, in, w, b, cin, cout, D, H, W, slope);
    const slfm_conv_isa best = slfm_conv_isa_detect();
    for (int isa = 0; isa <= (int)best; isa++) {
        setenv("SLFM_CONV_ISA", slfm_conv_isa_name((slfm_conv_isa)isa), 1);
        memset(got, 0xff, sizeof(float) * nout); /* NaN: every output must be written */
        CHECK(slfm_conv3d_forward(got, in, w, b, cin, cout, D, H, W, slope) == 0);
        double e = rel_max_err(got, ref, nout);
        CHECK_MSG(e < 2e-6, "%s cin %d cout %d D %d H %d W %d: rel max err %g",
                  slfm_conv_isa_name((slfm_conv_isa)isa), cin, cout, D, H, W, e);
    }
    unsetenv("SLFM_CONV_ISA");
    free(in);
    free(w);
    free(b);
    free(ref);
    free(got);
}

/* slfm_conv3d_plane_share with a pair plane, run by a team of T on one plane: the output equals one thread's
 * bit for bit and the pairs are exactly that output rounded (slfm_bf16_pairs_span), pads
 * included, so every tile was rounded once by the thread that computed it. */
static void check_share_pairs(int isa, int cin, int cout, int H, int W, int T, uint64_t seed)
{
    share_case c;
    share_case_init(&c, cin, cout, H, W, seed);
    const slfm_plane_geom *g = &c.g;
    slfm_conv3d_layer L;
    CHECK(slfm_conv3d_layer_init(&L, c.w, c.b, cin, cout, 0.1f, isa) == 0);
    float *want = slfm_plane_alloc(g, cout), *got = slfm_plane_alloc(g, cout);
    const float *pv = c.in, *cu = c.in + g->cstride * (size_t)cin, *nx = c.in + 2 * g->cstride * (size_t)cin;
    uint32_t *pairs = (uint32_t *)slfm_plane_alloc(g, (cout + 1) / 2), *ref = (uint32_t *)slfm_plane_alloc(g, (cout + 1) / 2);
#pragma omp parallel num_threads(1) /* the reference: one thread computes every tile */
    slfm_conv3d_plane_team(&L, g, pv, cu, nx, want);
#pragma omp parallel num_threads(T)
    {
        slfm_conv3d_plane_share(&L, g, pv, cu, nx, got, pairs);
#pragma omp barrier
    }
    for (int k = 0; k < cout; k += 2)
        slfm_bf16_pairs_span(want + (size_t)k * g->cstride, k + 1 < cout ? want + (size_t)(k + 1) * g->cstride : NULL,
                             ref + (size_t)(k / 2) * g->cstride, g->cstride);
    CHECK_MSG(memcmp(want, got, sizeof(float) * g->cstride * (size_t)cout) == 0, "%s %d->%d %dx%d, %d threads: output",
              slfm_conv_isa_name((slfm_conv_isa)isa), cin, cout, H, W, T);
    CHECK_MSG(memcmp(ref, pairs, sizeof(uint32_t) * g->cstride * (size_t)((cout + 1) / 2)) == 0,
              "%s %d->%d %dx%d, %d threads: pairs", slfm_conv_isa_name((slfm_conv_isa)isa), cin, cout, H, W, T);
    slfm_plane_free(want), slfm_plane_free(got), slfm_plane_free((float *)pairs), slfm_plane_free((float *)ref);
    slfm_conv3d_layer_free(&L);
    share_case_free(&c);
}

static void share_pairs_all_isas(int T, uint64_t *seed)
{
    for (int isa = 0; isa <= (int)slfm_conv_isa_detect(); isa++) {
        check_share_pairs(isa, 5, 8, 7, 13, T, (*seed)++);
        check_share_pairs(isa, 4, 1, 18, 18, T, (*seed)++);
        check_share_pairs(isa, 3, 6, 2, 5, T, (*seed)++); /* a partial channel block: pairs 0-1 and 2 */
    }
}

int main(void)
{
    printf("conv3d kernels: best on this CPU %s\n", slfm_conv_isa_name(slfm_conv_isa_detect()));
    check_shape(49, 64, 3, 9, 11, 0.1f, 1);
    check_shape(32, 16, 4, 13, 7, 0.1f, 2);
    check_shape(5, 32, 3, 7, 13, 0.1f, 8);  /* 32 channels: the 2-vector channel tile */
    check_shape(8, 4, 5, 17, 19, 0.1f, 3);
    check_shape(4, 1, 3, 23, 29, 0.1f, 4);
    check_shape(3, 5, 2, 1, 1, 0.1f, 5);   /* a partial block of output channels, a 1x1 plane */
    check_shape(2, 9, 1, 2, 40, 1.0f, 6);  /* no activation, one depth */
    check_shape(1, 1, 1, 1, 1, 0.1f, 7);
    /* The balanced tiling: every block length of both shapes, split among teams by work; the share
     * functions' pair planes on every kernel set. */
    sweep_tilings(check_shape, share_pairs_all_isas);

    /* Geometry: pads are zero, mask marks exactly the samples. */
    slfm_plane_geom g;
    CHECK(slfm_plane_geom_init(&g, 3, 5) == 0);
    CHECK_INT(g.wp, 6);
    CHECK(g.origin % 16 == 0 && g.cstride % 16 == 0 && g.origin >= (size_t)g.wp + 1);
    int real = 0;
    for (size_t p = 0; p < g.npos + SLFM_CONV_MAX_BLOCK; p++)
        real += g.mask[p] == -1;
    CHECK_INT(real, 15);
    slfm_plane_geom_free(&g);
    CHECK(slfm_plane_geom_init(&g, 0, 5) == -1);
    return check_exit();
}
