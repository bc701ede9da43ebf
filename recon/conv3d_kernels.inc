/* The plane kernels of one instruction set. Included by conv3d_kernels.c with SUFFIX, TARGET and VLEN
 * defined, and KERNEL_SHAPES listing the (MB, KV) register blocks this set offers: (4, KV_A) and (1, KV_C). */
#define CAT_(a, b) a##b
#define CAT(a, b) CAT_(a, b)
#define VF CAT(vf_, SUFFIX)
#define VI CAT(vi_, SUFFIX)
typedef float VF __attribute__((vector_size(VLEN * 4)));
typedef int32_t VI __attribute__((vector_size(VLEN * 4)));

#define TILE_FN(mb, kv) CAT(CAT(CAT(tile_, SUFFIX), CAT(_, mb)), CAT(x, kv))
#define SHAPE(mb, kv)                                                                                   \
    _Static_assert((kv) * VLEN <= SLFM_CONV_MAX_BLOCK, "tile longer than the plane slack");
KERNEL_SHAPES
#undef SHAPE

/* One tile function per shape. */
#define TILE_NAME TILE_FN(4, KV_A)
#define TILE_MB 4
#define TILE_KV KV_A
#include "recon/conv3d_tile.inc"
#define TILE_NAME TILE_FN(1, KV_C)
#define TILE_MB 1
#define TILE_KV KV_C
#include "recon/conv3d_tile.inc"

typedef void (*CAT(tile_fn_, SUFFIX))(const float *const in[3], size_t cs_in, int cin, int wp,
                                      const float *wpk, const float *bias, float slope, float *out,
                                      size_t cs_out, int nco, const int32_t *mask);

void CAT(slfm_conv3d_plane_, SUFFIX)(const slfm_conv3d_layer *L, const slfm_plane_geom *g,
                                     const float *const in[3], float *out)
{
    CAT(tile_fn_, SUFFIX) fn;
    if (L->mb == 4 && L->kv == KV_A)
        fn = TILE_FN(4, KV_A);
    else
        fn = TILE_FN(1, KV_C);
    const int mb = L->mb, cin = L->cin, cout = L->cout;
    const long blk = (long)L->kv * VLEN;
    const long nsb = ((long)g->npos + blk - 1) / blk;
    const int ncb = (cout + mb - 1) / mb;
    const size_t cs = g->cstride;
    /* Consecutive tasks share a spatial block, so a static schedule keeps one block's input in cache
     * while every block of output channels is computed from it. Orphaned: the caller's team shares it. */
#pragma omp for schedule(static)
    for (long t = 0; t < nsb * ncb; t++) {
        const long sb = t / ncb;
        const int cb = (int)(t % ncb);
        const size_t p = g->origin + (size_t)(sb * blk);
        const float *ip[3] = {in[0] ? in[0] + p : NULL, in[1] ? in[1] + p : NULL, in[2] ? in[2] + p : NULL};
        const int nco = cout - cb * mb < mb ? cout - cb * mb : mb;
        fn(ip, cs, cin, g->wp, L->wpack + (size_t)cb * cin * 27 * mb, L->bias + (size_t)cb * mb, L->slope,
           out + (size_t)cb * mb * cs + p, cs, nco, g->mask + sb * blk);
    }
}

/* Weight-gradient tiles (recon/conv3d_wgrad.inc) for 1, 2 and 3 output channels. */
#define WG_FN(mb) CAT(CAT(wgrad_, SUFFIX), CAT(_, mb))
#define WG_NAME WG_FN(1)
#define WG_MB 1
#include "recon/conv3d_wgrad.inc"
#define WG_NAME WG_FN(2)
#define WG_MB 2
#include "recon/conv3d_wgrad.inc"
#define WG_NAME WG_FN(3)
#define WG_MB 3
#include "recon/conv3d_wgrad.inc"

void CAT(slfm_conv3d_wgrad_, SUFFIX)(int mb, const float *dz, size_t cs, const float *x, int wp, long nvec,
                                     double *out)
{
    switch (mb) {
    case 3: WG_FN(3)(dz, cs, x, wp, nvec, out); break;
    case 2: WG_FN(2)(dz, cs, x, wp, nvec, out); break;
    default: WG_FN(1)(dz, cs, x, wp, nvec, out); break;
    }
}
#undef WG_FN

#undef TILE_FN
#undef VF
#undef VI
#undef CAT
#undef CAT_
