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

/* One tile function per shape and length: (4, 1 .. KV_A) and (1, 1 .. KV_C) vectors, for the balanced
 * blocks of slfm_conv_tiling (recon/conv3d_internal.h). */
#define TILE_NAME TILE_FN(4, 1)
#define TILE_MB 4
#define TILE_KV 1
#include "recon/conv3d_tile.inc"
#if KV_A >= 2
#define TILE_NAME TILE_FN(4, 2)
#define TILE_MB 4
#define TILE_KV 2
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 3
#define TILE_NAME TILE_FN(4, 3)
#define TILE_MB 4
#define TILE_KV 3
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 4
#define TILE_NAME TILE_FN(4, 4)
#define TILE_MB 4
#define TILE_KV 4
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 5
#define TILE_NAME TILE_FN(4, 5)
#define TILE_MB 4
#define TILE_KV 5
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 6
#define TILE_NAME TILE_FN(4, 6)
#define TILE_MB 4
#define TILE_KV 6
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 7
#define TILE_NAME TILE_FN(4, 7)
#define TILE_MB 4
#define TILE_KV 7
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 8
#define TILE_NAME TILE_FN(4, 8)
#define TILE_MB 4
#define TILE_KV 8
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 9
#define TILE_NAME TILE_FN(4, 9)
#define TILE_MB 4
#define TILE_KV 9
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 10
#define TILE_NAME TILE_FN(4, 10)
#define TILE_MB 4
#define TILE_KV 10
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 11
#define TILE_NAME TILE_FN(4, 11)
#define TILE_MB 4
#define TILE_KV 11
#include "recon/conv3d_tile.inc"
#endif
#if KV_A >= 12
#define TILE_NAME TILE_FN(4, 12)
#define TILE_MB 4
#define TILE_KV 12
#include "recon/conv3d_tile.inc"
#endif
#define TILE_NAME TILE_FN(1, 1)
#define TILE_MB 1
#define TILE_KV 1
#include "recon/conv3d_tile.inc"
#if KV_C >= 2
#define TILE_NAME TILE_FN(1, 2)
#define TILE_MB 1
#define TILE_KV 2
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 3
#define TILE_NAME TILE_FN(1, 3)
#define TILE_MB 1
#define TILE_KV 3
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 4
#define TILE_NAME TILE_FN(1, 4)
#define TILE_MB 1
#define TILE_KV 4
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 5
#define TILE_NAME TILE_FN(1, 5)
#define TILE_MB 1
#define TILE_KV 5
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 6
#define TILE_NAME TILE_FN(1, 6)
#define TILE_MB 1
#define TILE_KV 6
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 7
#define TILE_NAME TILE_FN(1, 7)
#define TILE_MB 1
#define TILE_KV 7
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 8
#define TILE_NAME TILE_FN(1, 8)
#define TILE_MB 1
#define TILE_KV 8
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 9
#define TILE_NAME TILE_FN(1, 9)
#define TILE_MB 1
#define TILE_KV 9
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 10
#define TILE_NAME TILE_FN(1, 10)
#define TILE_MB 1
#define TILE_KV 10
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 11
#define TILE_NAME TILE_FN(1, 11)
#define TILE_MB 1
#define TILE_KV 11
#include "recon/conv3d_tile.inc"
#endif
#if KV_C >= 12
#define TILE_NAME TILE_FN(1, 12)
#define TILE_MB 1
#define TILE_KV 12
#include "recon/conv3d_tile.inc"
#endif

typedef void (*CAT(tile_fn_, SUFFIX))(const float *const in[3], size_t cs_in, int cin, int wp,
                                      const float *wpk, const float *bias, float slope, float *out,
                                      size_t cs_out, int nco, const int32_t *mask);

static const CAT(tile_fn_, SUFFIX) CAT(tiles4_, SUFFIX)[13] = {
    [1] = TILE_FN(4, 1),
#if KV_A >= 2
    [2] = TILE_FN(4, 2),
#endif
#if KV_A >= 3
    [3] = TILE_FN(4, 3),
#endif
#if KV_A >= 4
    [4] = TILE_FN(4, 4),
#endif
#if KV_A >= 5
    [5] = TILE_FN(4, 5),
#endif
#if KV_A >= 6
    [6] = TILE_FN(4, 6),
#endif
#if KV_A >= 7
    [7] = TILE_FN(4, 7),
#endif
#if KV_A >= 8
    [8] = TILE_FN(4, 8),
#endif
#if KV_A >= 9
    [9] = TILE_FN(4, 9),
#endif
#if KV_A >= 10
    [10] = TILE_FN(4, 10),
#endif
#if KV_A >= 11
    [11] = TILE_FN(4, 11),
#endif
#if KV_A >= 12
    [12] = TILE_FN(4, 12),
#endif
};
static const CAT(tile_fn_, SUFFIX) CAT(tiles1_, SUFFIX)[13] = {
    [1] = TILE_FN(1, 1),
#if KV_C >= 2
    [2] = TILE_FN(1, 2),
#endif
#if KV_C >= 3
    [3] = TILE_FN(1, 3),
#endif
#if KV_C >= 4
    [4] = TILE_FN(1, 4),
#endif
#if KV_C >= 5
    [5] = TILE_FN(1, 5),
#endif
#if KV_C >= 6
    [6] = TILE_FN(1, 6),
#endif
#if KV_C >= 7
    [7] = TILE_FN(1, 7),
#endif
#if KV_C >= 8
    [8] = TILE_FN(1, 8),
#endif
#if KV_C >= 9
    [9] = TILE_FN(1, 9),
#endif
#if KV_C >= 10
    [10] = TILE_FN(1, 10),
#endif
#if KV_C >= 11
    [11] = TILE_FN(1, 11),
#endif
#if KV_C >= 12
    [12] = TILE_FN(1, 12),
#endif
};

void CAT(slfm_conv3d_plane_, SUFFIX)(const slfm_conv3d_layer *L, const slfm_plane_geom *g,
                                     const float *const in[3], float *out)
{
    const CAT(tile_fn_, SUFFIX) *fns = L->mb == 4 && L->kv == KV_A ? CAT(tiles4_, SUFFIX) : CAT(tiles1_, SUFFIX);
    const int mb = L->mb, cin = L->cin, cout = L->cout;
    const int ncb = (cout + mb - 1) / mb;
    const size_t cs = g->cstride;
    slfm_conv_tiling tl;
    slfm_conv_tiling_init(&tl, g->npos, VLEN, L->kv, ncb);
    long t0, t1;
    slfm_conv_thread_tasks(&tl, omp_get_thread_num(), omp_get_num_threads(), &t0, &t1);
    /* The calling thread's share of the caller's team: a contiguous range of tasks (consecutive tasks share
     * a spatial block, whose input stays in cache while every block of output channels is computed from
     * it). No barrier: slfm_conv3d_plane_team adds it, streaming passes place their own. */
    for (long t = t0; t < t1; t++) {
        const long sb = t / ncb;
        const int cb = (int)(t % ncb);
        const size_t v0 = (size_t)slfm_conv_block_start(&tl, sb) * VLEN;
        const size_t p = g->origin + v0;
        const float *ip[3] = {in[0] ? in[0] + p : NULL, in[1] ? in[1] + p : NULL, in[2] ? in[2] + p : NULL};
        const int nco = cout - cb * mb < mb ? cout - cb * mb : mb;
        fns[slfm_conv_block_len(&tl, sb)](ip, cs, cin, g->wp, L->wpack + (size_t)cb * cin * 27 * mb,
                                          L->bias + (size_t)cb * mb, L->slope, out + (size_t)cb * mb * cs + p, cs,
                                          nco, g->mask + v0);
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
