/* bfloat16 3x3x3 convolution kernels (recon/conv3d_bf16.h): AVX-512 BF16, chosen at run time. */
#include "recon/conv3d_bf16.h"

#include "recon/conv3d_internal.h"
#include "recon/error.h"

#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

#if defined(__x86_64__) && defined(__GNUC__) && (__GNUC__ >= 10 || defined(__clang__))
#define SLFM_HAVE_BF16_KERNELS 1
#include <immintrin.h>
#endif

uint16_t slfm_bf16_bits(float x)
{
    uint32_t u;
    memcpy(&u, &x, sizeof u);
    if ((u & 0x7f800000u) == 0x7f800000u && (u & 0x007fffffu))
        return (uint16_t)((u >> 16) | 0x0040u); /* quiet NaN */
    /* Round to nearest, ties to even: add 0x7fff plus the lowest kept bit, then truncate. */
    return (uint16_t)((u + 0x7fffu + ((u >> 16) & 1u)) >> 16);
}

float slfm_bf16_round(float x)
{
    const uint32_t u = (uint32_t)slfm_bf16_bits(x) << 16;
    float f;
    memcpy(&f, &u, sizeof f);
    return f;
}

bool slfm_conv_bf16_available(void)
{
#ifdef SLFM_HAVE_BF16_KERNELS
    __builtin_cpu_init();
    return slfm_conv_isa_detect() == SLFM_ISA_AVX512 && __builtin_cpu_supports("avx512bf16") &&
           __builtin_cpu_supports("avx512bw");
#else
    return false;
#endif
}

int slfm_conv3d_bf16_layer_init(slfm_conv3d_bf16_layer *L, const float *weight, const float *bias, int cin, int cout,
                                float slope)
{
    memset(L, 0, sizeof *L);
    if (!slfm_conv_bf16_available())
        return slfm_fail("conv3d: the bfloat16 kernels need AVX-512 BF16, which this CPU (or SLFM_CONV_ISA) lacks");
    if (cin < 1 || cout < 1)
        return slfm_fail("conv3d: channels %d -> %d must be positive", cin, cout);
    if (!(slope > 0) || !isfinite(slope))
        return slfm_fail("conv3d: LeakyReLU slope %g must be positive and finite", slope);
    L->cin = cin;
    L->cout = cout;
    L->cpairs = (cin + 1) / 2;
    L->slope = slope;
    /* The float kernels' blocks (recon/conv3d_kernels.c): 4 x 5 vectors = 20 accumulators + 5 inputs + a
     * weight in the 32 zmm registers; 1 x 12 for one output channel. */
    L->mb = cout == 1 ? 1 : 4;
    L->kv = cout == 1 ? 12 : 5;
    const int mb = L->mb, ncb = (cout + mb - 1) / mb;
    const size_t nw = (size_t)ncb * L->cpairs * 27 * mb;
    void *wp;
    if (slfm_conv3d_pack_alloc(sizeof(uint32_t), nw, ncb, mb, bias, cin, cout, "bfloat16 weights", &wp, &L->bias) != 0)
        return -1;
    L->wpack = wp;
    for (int co = 0; co < cout; co++) {
        const int cb = co / mb, i = co % mb;
        for (int ci = 0; ci < cin; ci++)
            for (int k = 0; k < 27; k++) {
                const uint32_t b = slfm_bf16_bits(weight[((size_t)co * cin + ci) * 27 + k]);
                L->wpack[(((size_t)cb * L->cpairs + ci / 2) * 27 + k) * mb + i] |= (ci & 1) ? b << 16 : b;
            }
    }
    return 0;
}

void slfm_conv3d_bf16_layer_free(slfm_conv3d_bf16_layer *L)
{
    free(L->wpack);
    free(L->bias);
    memset(L, 0, sizeof *L);
}

uint32_t *slfm_pair_plane_alloc(const slfm_plane_geom *g, int channels)
{
    return (uint32_t *)slfm_plane_alloc(g, (channels + 1) / 2);
}

#ifdef SLFM_HAVE_BF16_KERNELS
#define BF16_TARGET __attribute__((target("avx512f,avx512bw,avx512bf16")))

/* Positions per conversion task: 64 vectors, so a plane splits into enough tasks for the threads. */
enum { CONVERT_CHUNK = 1024 };

/* The 16 positions of mask m of one channel pair, rounded (b NULL: an odd last channel, paired with
 * zeros); positions outside m read nothing and come out 0. */
static inline __attribute__((always_inline)) BF16_TARGET __m512i pair_vector(const float *a, const float *b,
                                                                             __mmask16 m)
{
    const __m512i lo = _mm512_cvtepu16_epi32((__m256i)_mm512_cvtneps_pbh(_mm512_maskz_loadu_ps(m, a)));
    if (!b)
        return lo;
    const __m512i hi = _mm512_cvtepu16_epi32((__m256i)_mm512_cvtneps_pbh(_mm512_maskz_loadu_ps(m, b)));
    return _mm512_or_si512(lo, _mm512_slli_epi32(hi, 16));
}

/* n positions of one channel pair, any n (a masked tail: nothing past o[n - 1] is written). */
static BF16_TARGET void pairs_span(const float *a, const float *b, uint32_t *o, size_t n)
{
    size_t k = 0;
    for (; k + 16 <= n; k += 16)
        _mm512_storeu_si512((void *)(o + k), pair_vector(a + k, b ? b + k : NULL, (__mmask16)0xffff));
    if (k < n) {
        const __mmask16 m = (__mmask16)((1u << (n - k)) - 1);
        _mm512_mask_storeu_epi32((void *)(o + k), m, pair_vector(a + k, b ? b + k : NULL, m));
    }
}

/* The OpenMP loop stays outside the target-specific code: compilers may outline OpenMP regions into
 * functions of their own, which need not inherit the target attribute (clang does not). Orphaned: the
 * caller's team shares it. */
static void to_pairs(const slfm_plane_geom *g, const float *plane, int channels, uint32_t *pairs)
{
    const size_t cs = g->cstride; /* a multiple of 16 */
    const long np = (channels + 1) / 2, nchunk = (long)((cs + CONVERT_CHUNK - 1) / CONVERT_CHUNK);
#pragma omp for schedule(static)
    for (long t = 0; t < np * nchunk; t++) {
        const long p = t / nchunk;
        const size_t k0 = (size_t)(t % nchunk) * CONVERT_CHUNK;
        const size_t k1 = k0 + CONVERT_CHUNK < cs ? k0 + CONVERT_CHUNK : cs;
        const float *a = plane + (size_t)(2 * p) * cs + k0;
        const float *b = 2 * p + 1 < channels ? plane + (size_t)(2 * p + 1) * cs + k0 : NULL;
        pairs_span(a, b, pairs + (size_t)p * cs + k0, k1 - k0);
    }
}

/* One register-blocked tile: MB output channels x KV vectors of 16 consecutive flat positions. Per
 * channel pair and tap: KV loads of 16 pairs and MB broadcast weight pairs feed MB x KV vdpbf16ps (each
 * 2 multiply-adds per lane); bias, LeakyReLU and the pad mask once at the end, as the float kernels. */
static inline __attribute__((always_inline)) BF16_TARGET void
tile(const int MB, const int KV, const uint32_t *const in[3], size_t cs_in, int cpairs, int wp, const uint32_t *wpk,
     const float *bias, float slope, float *out, size_t cs_out, int nco, const int32_t *mask)
{
    __m512 acc[4][12];
#pragma GCC unroll 4
    for (int i = 0; i < MB; i++)
#pragma GCC unroll 12
        for (int j = 0; j < KV; j++)
            acc[i][j] = _mm512_set1_ps(bias[i]);
    for (int kd = 0; kd < 3; kd++) {
        if (!in[kd])
            continue;
        const uint32_t *src = in[kd] - wp - 1;
        const uint32_t *w = wpk + (size_t)kd * 9 * MB;
        for (int c = 0; c < cpairs; c++, src += cs_in, w += 27 * MB) {
#pragma GCC unroll 3
            for (int ky = 0; ky < 3; ky++) {
#pragma GCC unroll 3
                for (int kx = 0; kx < 3; kx++) {
                    const uint32_t *s = src + ky * wp + kx;
                    const uint32_t *wt = w + (ky * 3 + kx) * MB;
                    __m512i x[12];
#pragma GCC unroll 12
                    for (int j = 0; j < KV; j++)
                        x[j] = _mm512_loadu_si512((const void *)(s + j * 16));
#pragma GCC unroll 4
                    for (int i = 0; i < MB; i++) {
                        const __m512i wv = _mm512_set1_epi32((int)wt[i]);
#pragma GCC unroll 12
                        for (int j = 0; j < KV; j++)
                            acc[i][j] = _mm512_dpbf16_ps(acc[i][j], (__m512bh)x[j], (__m512bh)wv);
                    }
                }
            }
        }
    }
    const __m512 zero = _mm512_setzero_ps(), vslope = _mm512_set1_ps(slope);
#pragma GCC unroll 12
    for (int j = 0; j < KV; j++) {
        const __mmask16 m = _mm512_test_epi32_mask(_mm512_loadu_si512((const void *)(mask + j * 16)),
                                                   _mm512_set1_epi32(-1));
#pragma GCC unroll 4
        for (int i = 0; i < MB; i++) {
            if (i >= nco)
                break;
            const __m512 v = acc[i][j];
            const __mmask16 pos = _mm512_cmp_ps_mask(v, zero, _CMP_GT_OQ);
            const __m512 r = _mm512_mask_blend_ps(pos, _mm512_mul_ps(v, vslope), v);
            _mm512_storeu_ps(out + (size_t)i * cs_out + j * 16, _mm512_maskz_mov_ps(m, r));
        }
    }
}

/* One function per shape and length, (4, 1 .. 5) and (1, 1 .. 12) vectors, for the balanced blocks of
 * slfm_conv_tiling (recon/conv3d_internal.h). */
typedef void (*bf16_tile_fn)(const uint32_t *const in[3], size_t cs_in, int cpairs, int wp, const uint32_t *wpk,
                             const float *bias, float slope, float *out, size_t cs_out, int nco, const int32_t *mask);
#define BF16_TILE(mb, kv)                                                                                      \
    static BF16_TARGET void tile_##mb##x##kv(const uint32_t *const in[3], size_t cs_in, int cpairs, int wp,     \
                                             const uint32_t *wpk, const float *bias, float slope, float *out,   \
                                             size_t cs_out, int nco, const int32_t *mask)                       \
    {                                                                                                          \
        tile(mb, kv, in, cs_in, cpairs, wp, wpk, bias, slope, out, cs_out, nco, mask);                         \
    }
BF16_TILE(4, 1) BF16_TILE(4, 2) BF16_TILE(4, 3) BF16_TILE(4, 4) BF16_TILE(4, 5)
BF16_TILE(1, 1) BF16_TILE(1, 2) BF16_TILE(1, 3) BF16_TILE(1, 4) BF16_TILE(1, 5) BF16_TILE(1, 6)
BF16_TILE(1, 7) BF16_TILE(1, 8) BF16_TILE(1, 9) BF16_TILE(1, 10) BF16_TILE(1, 11) BF16_TILE(1, 12)
#undef BF16_TILE
static const bf16_tile_fn tiles4[6] = {NULL, tile_4x1, tile_4x2, tile_4x3, tile_4x4, tile_4x5};
static const bf16_tile_fn tiles1[13] = {NULL,     tile_1x1, tile_1x2, tile_1x3,  tile_1x4,  tile_1x5, tile_1x6,
                                        tile_1x7, tile_1x8, tile_1x9, tile_1x10, tile_1x11, tile_1x12};

static void plane_bf16_share(const slfm_conv3d_bf16_layer *L, const slfm_plane_geom *g, const uint32_t *const in[3],
                       float *out)
{
    const int mb = L->mb, cout = L->cout;
    const int ncb = (cout + mb - 1) / mb;
    const size_t cs = g->cstride;
    const bf16_tile_fn *fns = mb == 4 ? tiles4 : tiles1;
    slfm_conv_tiling tl;
    slfm_conv_tiling_init(&tl, g->npos, 16, L->kv, ncb);
    long t0, t1;
    slfm_conv_thread_tasks(&tl, omp_get_thread_num(), omp_get_num_threads(), &t0, &t1);
    /* As the float kernels: the calling thread's contiguous tasks, split by work; no barrier. */
    for (long t = t0; t < t1; t++) {
        const long sb = t / ncb;
        const int cb = (int)(t % ncb);
        const size_t v0 = (size_t)slfm_conv_block_start(&tl, sb) * 16;
        const size_t p = g->origin + v0;
        const uint32_t *ip[3] = {in[0] ? in[0] + p : NULL, in[1] ? in[1] + p : NULL, in[2] ? in[2] + p : NULL};
        const int nco = cout - cb * mb < mb ? cout - cb * mb : mb;
        const uint32_t *w = L->wpack + (size_t)cb * L->cpairs * 27 * mb;
        fns[slfm_conv_block_len(&tl, sb)](ip, cs, L->cpairs, g->wp, w, L->bias + (size_t)cb * mb, L->slope,
                                          out + (size_t)cb * mb * cs + p, cs, nco, g->mask + v0);
    }
}
#endif

void slfm_plane_to_bf16_pairs(const slfm_plane_geom *g, const float *plane, int channels, uint32_t *pairs)
{
#pragma omp parallel
    slfm_plane_to_bf16_pairs_team(g, plane, channels, pairs);
}

void slfm_plane_to_bf16_pairs_team(const slfm_plane_geom *g, const float *plane, int channels, uint32_t *pairs)
{
#ifdef SLFM_HAVE_BF16_KERNELS
    if (slfm_conv_bf16_available()) {
        to_pairs(g, plane, channels, pairs);
        return;
    }
#endif
    /* Portable rounding (no kernel can use it on such CPUs, but the layout stays well defined). */
    const size_t cs = g->cstride;
#pragma omp for schedule(static)
    for (int p = 0; p < (channels + 1) / 2; p++)
        for (size_t k = 0; k < cs; k++) {
            const uint32_t lo = slfm_bf16_bits(plane[(size_t)(2 * p) * cs + k]);
            const uint32_t hi = 2 * p + 1 < channels ? slfm_bf16_bits(plane[(size_t)(2 * p + 1) * cs + k]) : 0;
            pairs[(size_t)p * cs + k] = lo | hi << 16;
        }
}

void slfm_conv3d_bf16_plane(const slfm_conv3d_bf16_layer *L, const slfm_plane_geom *g, const uint32_t *in_prev,
                            const uint32_t *in_cur, const uint32_t *in_next, float *out)
{
#pragma omp parallel
    slfm_conv3d_bf16_plane_team(L, g, in_prev, in_cur, in_next, out);
}

void slfm_conv3d_bf16_plane_team(const slfm_conv3d_bf16_layer *L, const slfm_plane_geom *g, const uint32_t *in_prev,
                                 const uint32_t *in_cur, const uint32_t *in_next, float *out)
{
    slfm_conv3d_bf16_plane_share(L, g, in_prev, in_cur, in_next, out, NULL);
#pragma omp barrier
}

void slfm_conv3d_bf16_plane_share(const slfm_conv3d_bf16_layer *L, const slfm_plane_geom *g, const uint32_t *in_prev,
                                  const uint32_t *in_cur, const uint32_t *in_next, float *out, uint32_t *pairs)
{
#ifdef SLFM_HAVE_BF16_KERNELS
    const uint32_t *in[3] = {in_prev, in_cur, in_next};
    plane_bf16_share(L, g, in, out);
    if (pairs)
        slfm_conv_share_to_pairs(L->mb, L->kv, 16, L->cout, g, out, pairs);
#else
    (void)L, (void)g, (void)in_prev, (void)in_cur, (void)in_next, (void)out, (void)pairs; /* layer_init already failed */
#endif
}

static void pairs_span_scalar(const float *a, const float *b, uint32_t *o, size_t n)
{
    for (size_t k = 0; k < n; k++)
        o[k] = (uint32_t)slfm_bf16_bits(a[k]) | (b ? (uint32_t)slfm_bf16_bits(b[k]) << 16 : 0u);
}

slfm_bf16_pairs_fn slfm_bf16_pairs_kernel(void)
{
#ifdef SLFM_HAVE_BF16_KERNELS
    if (slfm_conv_bf16_available())
        return pairs_span;
#endif
    return pairs_span_scalar;
}

void slfm_bf16_pairs_span(const float *a, const float *b, uint32_t *o, size_t n) { slfm_bf16_pairs_kernel()(a, b, o, n); }

void slfm_conv_share_to_pairs(int mb, int kv, int vlen, int cout, const slfm_plane_geom *g, const float *out,
                              uint32_t *pairs)
{
    const int ncb = (cout + mb - 1) / mb;
    const size_t cs = g->cstride;
    slfm_conv_tiling tl;
    slfm_conv_tiling_init(&tl, g->npos, vlen, kv, ncb);
    long t0, t1;
    slfm_conv_thread_tasks(&tl, omp_get_thread_num(), omp_get_num_threads(), &t0, &t1);
    const slfm_bf16_pairs_fn round_pairs = slfm_bf16_pairs_kernel();
    for (long t = t0; t < t1; t++) {
        const long sb = t / ncb;
        const int cb = (int)(t % ncb);
        const size_t p = g->origin + (size_t)slfm_conv_block_start(&tl, sb) * (size_t)vlen;
        const size_t n = (size_t)slfm_conv_block_len(&tl, sb) * (size_t)vlen;
        const int c0 = cb * mb, c1 = c0 + mb < cout ? c0 + mb : cout;
        for (int c = c0; c < c1; c += 2) /* c0 is even (mb even, or the one channel of a 1-channel layer) */
            round_pairs(out + (size_t)c * cs + p, c + 1 < c1 ? out + (size_t)(c + 1) * cs + p : NULL,
                        pairs + (size_t)(c / 2) * cs + p, n);
    }
}

int slfm_conv3d_bf16_forward(float *out, const float *in, const float *weight, const float *bias, int cin, int cout,
                             int D, int H, int W, float slope)
{
    slfm_plane_geom g;
    slfm_conv3d_bf16_layer L;
    if (slfm_plane_geom_init(&g, H, W) != 0)
        return -1;
    if (slfm_conv3d_bf16_layer_init(&L, weight, bias, cin, cout, slope) != 0) {
        slfm_plane_geom_free(&g);
        return -1;
    }
    /* A float staging plane, a ring of three pair planes, one output plane. */
    float *stage = slfm_plane_alloc(&g, cin), *po = slfm_plane_alloc(&g, cout);
    uint32_t *ring = slfm_pair_plane_alloc(&g, 3 * 2 * L.cpairs);
    int rc = -1;
    if (!stage || !po || !ring)
        goto done;
    const size_t hw = (size_t)H * W, dhw = (size_t)D * hw, rs = slfm_pair_plane_elems(&g, cin);
    for (int d = -1; d < D; d++) {
        const int next = d + 1;
        if (next < D) {
            for (int c = 0; c < cin; c++)
                slfm_plane_pack(&g, in + (size_t)c * dhw + (size_t)next * hw, 1, stage + (size_t)c * g.cstride);
            slfm_plane_to_bf16_pairs(&g, stage, cin, ring + (size_t)(next % 3) * rs);
        }
        if (d < 0)
            continue;
        const uint32_t *prev = d > 0 ? ring + (size_t)((d - 1) % 3) * rs : NULL;
        const uint32_t *cur = ring + (size_t)(d % 3) * rs;
        const uint32_t *nxt = d + 1 < D ? ring + (size_t)((d + 1) % 3) * rs : NULL;
        slfm_conv3d_bf16_plane(&L, &g, prev, cur, nxt, po);
        for (int c = 0; c < cout; c++)
            slfm_plane_unpack(&g, po + (size_t)c * g.cstride, 1, out + (size_t)c * dhw + (size_t)d * hw);
    }
    rc = 0;
done:
    slfm_plane_free(stage);
    slfm_plane_free(po);
    slfm_plane_free((float *)ring);
    slfm_conv3d_bf16_layer_free(&L);
    slfm_plane_geom_free(&g);
    return rc;
}
