/* Private to recon/conv3d*.c: the per-instruction-set plane kernels (share functions, as
 * slfm_conv3d_plane_share without its pairs) and their register-block shapes. */
#ifndef SLFM_RECON_CONV3D_INTERNAL_H
#define SLFM_RECON_CONV3D_INTERNAL_H

#include "recon/conv3d.h"

void slfm_conv3d_plane_avx512(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *const in[3],
                              float *out);
void slfm_conv3d_plane_avx2(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *const in[3],
                            float *out);
void slfm_conv3d_plane_generic(const slfm_conv3d_layer *L, const slfm_plane_geom *g,
                               const float *const in[3], float *out);

/* Weight-gradient tiles: for mb (1..3) output channels of dz (channel stride cs) and one input channel x,
 * both padded planes at their origin, over nvec vectors of positions:
 *     out[i * 9 + ky * 3 + kx] = sum_p dz[i][p] * x[p + (ky - 1) * wp + (kx - 1)]    (recon/conv3d_wgrad.inc) */
void slfm_conv3d_wgrad_avx512(int mb, const float *dz, size_t cs, const float *x, int wp, long nvec, double *out);
void slfm_conv3d_wgrad_avx2(int mb, const float *dz, size_t cs, const float *x, int wp, long nvec, double *out);
void slfm_conv3d_wgrad_generic(int mb, const float *dz, size_t cs, const float *x, int wp, long nvec, double *out);

/* Zeroed, 64-byte aligned packed-weight buffer of nw elements of elem_bytes, and the bias buffer of
 * ncb * mb floats holding bias[0 .. cout) (0 where bias is NULL), zero-padded. Both NULL and the message
 * set (naming the layer as cin -> cout and `what`) when memory is short. */
int slfm_conv3d_pack_alloc(size_t elem_bytes, size_t nw, int ncb, int mb, const float *bias, int cin, int cout,
                           const char *what, void **wpack, float **bias_out);

/* The register block (output channels mb x vectors kv of vlen floats) the kernels of `isa` use for a
 * layer with cout output channels. */
int slfm_conv3d_kernel_shape(int isa, int cout, int *mb, int *kv, int *vlen);

/* How the plane kernels cut a plane into tiles and share the tiles among a team.
 *
 * A plane of npos flat positions is nvec = ceil(npos / vlen) vectors, cut into nsb = ceil(nvec / kv)
 * spatial blocks of q or q + 1 vectors (the first r blocks hold q + 1): balanced, so no tile computes
 * vectors past the plane's last one. (A fixed kv-vector block would: at 18 x 18 samples a 4 x 5 tile
 * plane computes 25 vectors for 22, 14 % more work.) Task t is spatial block t / ncb, channel block
 * t % ncb, so consecutive tasks share their input. Blocks differ in length, so a team splits the tasks by
 * work (vectors), not by count: thread k of T takes the contiguous tasks whose work starts in
 * [k W / T, (k + 1) W / T), W = nvec * ncb. */
typedef struct {
    long nvec, nsb, q, r;
    int ncb;
} slfm_conv_tiling;

static inline void slfm_conv_tiling_init(slfm_conv_tiling *t, size_t npos, int vlen, int kv, int ncb)
{
    t->nvec = ((long)npos + vlen - 1) / vlen;
    if (t->nvec < 1)
        t->nvec = 1;
    t->nsb = (t->nvec + kv - 1) / kv;
    t->q = t->nvec / t->nsb;
    t->r = t->nvec % t->nsb;
    t->ncb = ncb;
}

/* First vector of spatial block sb, and its length in vectors (q or q + 1, at most kv). */
static inline long slfm_conv_block_start(const slfm_conv_tiling *t, long sb)
{
    return sb * t->q + (sb < t->r ? sb : t->r);
}

static inline int slfm_conv_block_len(const slfm_conv_tiling *t, long sb) { return (int)(t->q + (sb < t->r)); }

/* The first task whose work starts at or after w (work in vector x channel-block units). */
static inline long slfm_conv_task_at(const slfm_conv_tiling *t, long w)
{
    const long ncb = t->ncb, w1 = t->r * (t->q + 1) * ncb; /* the work of the r long blocks */
    long sb, rem, len;
    if (w < w1) {
        len = t->q + 1;
        sb = w / (len * ncb);
        rem = w - sb * len * ncb;
    } else {
        len = t->q;
        sb = t->r + (w - w1) / (len * ncb);
        rem = w - w1 - (sb - t->r) * len * ncb;
    }
    const long task = sb * ncb + (rem + len - 1) / len;
    return task < t->nsb * ncb ? task : t->nsb * ncb;
}

/* Thread k of a team of T: its tasks [*t0, *t1). */
static inline void slfm_conv_thread_tasks(const slfm_conv_tiling *t, int k, int T, long *t0, long *t1)
{
    const long W = t->nvec * t->ncb;
    *t0 = k == 0 ? 0 : slfm_conv_task_at(t, W * k / T);
    *t1 = k + 1 >= T ? t->nsb * t->ncb : slfm_conv_task_at(t, W * (k + 1) / T);
}

/* Rounds the calling thread's share of a plane kernel's output into bf16 channel pairs: the positions and
 * channels of the tasks slfm_conv_thread_tasks gives it for a layer of cout channels in blocks of mb
 * (even, or 1 with cout = 1, so that no two threads write one pair) and tiles of kv vectors of vlen floats.
 * recon/conv3d_bf16.c; needs the bf16 kernels. */
void slfm_conv_share_to_pairs(int mb, int kv, int vlen, int cout, const slfm_plane_geom *g, const float *out,
                              uint32_t *pairs);

#endif
