#include "recon/conv2d.h"

#include "recon/error.h"

#include <immintrin.h>
#include <stdatomic.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

/* Output rows per staged band: the staged input (cin x (band + 2) rows) stays in L2 while the weights of
 * a channel block stay in L1. */
enum { CONV_BAND_ROWS = 4 };

/* Staged row length: the image row, the left halo, and zeros up to one whole vector past the last one,
 * so that every tap of every (possibly partial) vector reads defined zeros. */
static inline int conv_stage_width(int w, int vw) { return (w + vw - 1) / vw * vw + vw; }

/* Copies input rows [yb - pad, yb - pad + rows) of cat(in_a, in_b) into stage [cin][stage_rows][sw]
 * (row r of a channel at stage row r), with pad zero columns on the left, zeros after the data and zero
 * rows outside the image. */
static void conv_stage_rows(const float *in_a, int ca, const float *in_b, int cin, int h, int w, int pad, int yb,
                            int rows, int stage_rows, int sw, float *stage)
{
    const size_t plane = (size_t)h * w;
    for (int ci = 0; ci < cin; ci++) {
        const float *src = ci < ca ? in_a + (size_t)ci * plane : in_b + (size_t)(ci - ca) * plane;
        float *dst = stage + (size_t)ci * stage_rows * sw;
        for (int r = 0; r < rows; r++) {
            const int iy = yb - pad + r;
            float *d = dst + (size_t)r * sw;
            if (iy < 0 || iy >= h) {
                memset(d, 0, sizeof(float) * (size_t)sw);
                continue;
            }
            for (int x = 0; x < pad; x++)
                d[x] = 0;
            memcpy(d + pad, src + (size_t)iy * w, sizeof(float) * (size_t)w);
            memset(d + pad + w, 0, sizeof(float) * (size_t)(sw - pad - w));
        }
    }
}

/* ---- AVX-512F ---- */
#pragma GCC push_options
#pragma GCC target("avx512f,fma")
#define SFX _avx512
#define VW 16
#define VF __m512
#define VLOAD(p) _mm512_loadu_ps(p)
#define VLOAD_PART(p, n) _mm512_maskz_loadu_ps((__mmask16)((1u << (n)) - 1u), (p))
#define VSTORE(p, v) _mm512_storeu_ps((p), (v))
#define VSTORE_PART(p, v, n) _mm512_mask_storeu_ps((p), (__mmask16)((1u << (n)) - 1u), (v))
#define VSET1(x) _mm512_set1_ps(x)
#define VZERO() _mm512_setzero_ps()
#define VFMA(a, b, c) _mm512_fmadd_ps((a), (b), (c))
#define VRELU(v) _mm512_max_ps((v), _mm512_setzero_ps())
#define VHSUM(v) _mm512_reduce_add_ps(v)
#define CO_WIDE 8
#define NX_WIDE 3
#define NX_NARROW 8
#define DW_CO 2
#include "recon/conv2d_kernels.inc"
#undef SFX
#undef VW
#undef VF
#undef VLOAD
#undef VLOAD_PART
#undef VSTORE
#undef VSTORE_PART
#undef VSET1
#undef VZERO
#undef VFMA
#undef VRELU
#undef VHSUM
#undef CO_WIDE
#undef NX_WIDE
#undef NX_NARROW
#undef DW_CO
#pragma GCC pop_options

/* ---- AVX2 + FMA ---- */
#pragma GCC push_options
#pragma GCC target("avx2,fma")
static inline __m256i avx2_mask(int n)
{
    const __m256i idx = _mm256_setr_epi32(0, 1, 2, 3, 4, 5, 6, 7);
    return _mm256_cmpgt_epi32(_mm256_set1_epi32(n), idx);
}
static inline float avx2_hsum(__m256 v)
{
    __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
    s = _mm_add_ps(s, _mm_movehl_ps(s, s));
    s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 1));
    return _mm_cvtss_f32(s);
}
#define SFX _avx2
#define VW 8
#define VF __m256
#define VLOAD(p) _mm256_loadu_ps(p)
#define VLOAD_PART(p, n) _mm256_maskload_ps((p), avx2_mask(n))
#define VSTORE(p, v) _mm256_storeu_ps((p), (v))
#define VSTORE_PART(p, v, n) _mm256_maskstore_ps((p), avx2_mask(n), (v))
#define VSET1(x) _mm256_set1_ps(x)
#define VZERO() _mm256_setzero_ps()
#define VFMA(a, b, c) _mm256_fmadd_ps((a), (b), (c))
#define VRELU(v) _mm256_max_ps((v), _mm256_setzero_ps())
#define VHSUM(v) avx2_hsum(v)
#define CO_WIDE 4
#define NX_WIDE 3
#define NX_NARROW 8
#define DW_CO 1
#include "recon/conv2d_kernels.inc"
#undef SFX
#undef VW
#undef VF
#undef VLOAD
#undef VLOAD_PART
#undef VSTORE
#undef VSTORE_PART
#undef VSET1
#undef VZERO
#undef VFMA
#undef VRELU
#undef VHSUM
#undef CO_WIDE
#undef NX_WIDE
#undef NX_NARROW
#undef DW_CO
#pragma GCC pop_options

/* ---- Portable: 4-float vectors of GCC's vector extension (SSE2 on x86-64). ---- */
typedef float v4f __attribute__((vector_size(16)));
typedef int v4i __attribute__((vector_size(16)));
static inline v4f g_load(const float *p)
{
    v4f v;
    memcpy(&v, p, sizeof v);
    return v;
}
static inline v4f g_load_part(const float *p, int n)
{
    v4f v = {0, 0, 0, 0};
    memcpy(&v, p, sizeof(float) * (size_t)n);
    return v;
}
static inline void g_store_part(float *p, v4f v, int n) { memcpy(p, &v, sizeof(float) * (size_t)n); }
static inline v4f g_relu(v4f v)
{
    const v4f zero = {0, 0, 0, 0};
    return (v4f)((v4i)v & (v4i)(v > zero));
}
static inline float g_hsum(v4f v) { return (v[0] + v[1]) + (v[2] + v[3]); }
#define SFX _generic
#define VW 4
#define VF v4f
#define VLOAD(p) g_load(p)
#define VLOAD_PART(p, n) g_load_part((p), (n))
#define VSTORE(p, v) g_store_part((p), (v), 4)
#define VSTORE_PART(p, v, n) g_store_part((p), (v), (n))
#define VSET1(x) ((v4f){0, 0, 0, 0} + (x))
#define VZERO() ((v4f){0, 0, 0, 0})
#define VFMA(a, b, c) ((a) * (b) + (c))
#define VRELU(v) g_relu(v)
#define VHSUM(v) g_hsum(v)
#define CO_WIDE 4
#define NX_WIDE 2
#define NX_NARROW 4
#define DW_CO 1
#include "recon/conv2d_kernels.inc"
#undef SFX
#undef VW
#undef VF
#undef VLOAD
#undef VLOAD_PART
#undef VSTORE
#undef VSTORE_PART
#undef VSET1
#undef VZERO
#undef VFMA
#undef VRELU
#undef VHSUM
#undef CO_WIDE
#undef NX_WIDE
#undef NX_NARROW
#undef DW_CO

/* ---- Dispatch ---- */
static atomic_int current_isa = -1;

static bool cpu_has(slfm_isa isa)
{
    __builtin_cpu_init();
    switch (isa) {
    case SLFM_ISA_AVX512: return __builtin_cpu_supports("avx512f") && __builtin_cpu_supports("fma");
    case SLFM_ISA_AVX2: return __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
    default: return true;
    }
}

const char *slfm_isa_name(slfm_isa isa)
{
    return isa == SLFM_ISA_AVX512 ? "avx512" : isa == SLFM_ISA_AVX2 ? "avx2" : "generic";
}

slfm_isa slfm_conv2d_isa(void)
{
    int isa = atomic_load(&current_isa);
    if (isa >= 0)
        return (slfm_isa)isa;
    slfm_isa best = cpu_has(SLFM_ISA_AVX512) ? SLFM_ISA_AVX512 : cpu_has(SLFM_ISA_AVX2) ? SLFM_ISA_AVX2
                                                                                          : SLFM_ISA_GENERIC;
    const char *env = getenv("SLFM_ISA");
    if (env)
        for (int i = SLFM_ISA_GENERIC; i <= SLFM_ISA_AVX512; i++)
            if (strcmp(env, slfm_isa_name((slfm_isa)i)) == 0 && cpu_has((slfm_isa)i))
                best = (slfm_isa)i;
    int expected = -1;
    atomic_compare_exchange_strong(&current_isa, &expected, (int)best);
    return (slfm_isa)atomic_load(&current_isa);
}

int slfm_conv2d_set_isa(slfm_isa isa, slfm_isa *previous)
{
    slfm_isa prev = slfm_conv2d_isa();
    if (previous)
        *previous = prev;
    if (isa < SLFM_ISA_GENERIC || isa > SLFM_ISA_AVX512)
        return slfm_fail("unknown instruction set %d", (int)isa);
    if (!cpu_has(isa))
        return slfm_fail("this CPU does not support %s", slfm_isa_name(isa));
    atomic_store(&current_isa, (int)isa);
    return 0;
}

static int isa_vw(slfm_isa isa) { return isa == SLFM_ISA_AVX512 ? 16 : isa == SLFM_ISA_AVX2 ? 8 : 4; }
static int isa_co_wide(slfm_isa isa) { return isa == SLFM_ISA_AVX512 ? 8 : 4; }

int slfm_conv2d_plan_init(slfm_conv2d_plan *p, int cin, int cout, int k)
{
    memset(p, 0, sizeof *p);
    if (cin < 1 || cout < 1 || (k != 1 && k != 3))
        return slfm_fail("conv2d: unsupported layer %d -> %d channels, kernel %d", cin, cout, k);
    p->cin = cin;
    p->cout = cout;
    p->k = k;
    p->isa = slfm_conv2d_isa();
    p->vw = isa_vw(p->isa);
    const int wide = isa_co_wide(p->isa);
    p->co_block = cout >= wide ? wide : 1;
    const size_t nb = (size_t)(cout + p->co_block - 1) / p->co_block;
    p->packed = calloc(nb * cin * k * k * p->co_block, sizeof(float));
    p->bias = calloc(nb * p->co_block, sizeof(float));
    if (!p->packed || !p->bias) {
        slfm_conv2d_plan_free(p);
        return slfm_fail("conv2d: out of memory for a %d -> %d layer", cin, cout);
    }
    return 0;
}

void slfm_conv2d_plan_free(slfm_conv2d_plan *p)
{
    free(p->packed);
    free(p->bias);
    memset(p, 0, sizeof *p);
}

/* Packs wt(co, ci, t) (t = ky * k + kx) given as a strided source. */
static void pack(slfm_conv2d_plan *p, const float *weight, size_t s_co, size_t s_ci, bool flip)
{
    const int kk = p->k * p->k, cb = p->co_block;
    const int nb = (p->cout + cb - 1) / cb;
    memset(p->packed, 0, sizeof(float) * (size_t)nb * p->cin * kk * cb);
    for (int co = 0; co < p->cout; co++)
        for (int ci = 0; ci < p->cin; ci++)
            for (int t = 0; t < kk; t++) {
                const int src_t = flip ? kk - 1 - t : t;
                p->packed[(((size_t)(co / cb) * p->cin + ci) * kk + t) * cb + co % cb] =
                    weight[co * s_co + ci * s_ci + (size_t)src_t];
            }
}

void slfm_conv2d_plan_pack(slfm_conv2d_plan *p, const float *weight, const float *bias)
{
    const size_t kk = (size_t)p->k * p->k;
    pack(p, weight, (size_t)p->cin * kk, kk, false);
    const int nb = (p->cout + p->co_block - 1) / p->co_block;
    memset(p->bias, 0, sizeof(float) * (size_t)nb * p->co_block);
    if (bias)
        memcpy(p->bias, bias, sizeof(float) * (size_t)p->cout);
}

void slfm_conv2d_plan_pack_transposed(slfm_conv2d_plan *p, const float *weight)
{
    /* Forward weight [fcout = p->cin][fcin = p->cout][k][k]; the transposed layer's (co, ci) is the
     * forward (ci, co), kernel flipped (k - 1 - ky, k - 1 - kx) = flat index kk - 1 - t. */
    const size_t kk = (size_t)p->k * p->k;
    pack(p, weight, kk, (size_t)p->cout * kk, true);
    const int nb = (p->cout + p->co_block - 1) / p->co_block;
    memset(p->bias, 0, sizeof(float) * (size_t)nb * p->co_block);
}

size_t slfm_conv2d_scratch_floats(const slfm_conv2d_plan *p, int h, int w)
{
    (void)h;
    return (size_t)p->cin * (CONV_BAND_ROWS + 2 * (p->k / 2)) * conv_stage_width(w, p->vw);
}

void slfm_conv2d_run_to(const slfm_conv2d_plan *p, const float *in_a, int ca, const float *in_b, int h, int w,
                        float *out, size_t out_cstride, size_t out_rstride, int flags, float *scratch, int y0, int y1)
{
    if (y0 < 0)
        y0 = 0;
    if (y1 > h)
        y1 = h;
    if (y0 >= y1)
        return;
    switch (p->isa) {
    case SLFM_ISA_AVX512:
        conv_run__avx512(p, in_a, ca, in_b, h, w, out, out_cstride, out_rstride, flags, scratch, y0, y1);
        break;
    case SLFM_ISA_AVX2:
        conv_run__avx2(p, in_a, ca, in_b, h, w, out, out_cstride, out_rstride, flags, scratch, y0, y1);
        break;
    default:
        conv_run__generic(p, in_a, ca, in_b, h, w, out, out_cstride, out_rstride, flags, scratch, y0, y1);
        break;
    }
}

void slfm_conv2d_run(const slfm_conv2d_plan *p, const float *in_a, int ca, const float *in_b, int h, int w,
                     float *out, int flags, float *scratch, int y0, int y1)
{
    if (y0 < 0)
        y0 = 0;
    slfm_conv2d_run_to(p, in_a, ca, in_b, h, w, out + (size_t)y0 * w, (size_t)h * w, (size_t)w, flags, scratch,
                       y0, y1);
}

size_t slfm_conv2d_padded_stride(int w) { return (size_t)conv_stage_width(w, 16); }

void slfm_conv2d_run_padded(const slfm_conv2d_plan *p, const float *in, int h, int w, size_t sw, float *out,
                            size_t out_cstride, size_t out_rstride, int flags, int y0, int y1)
{
    if (y0 < 0)
        y0 = 0;
    if (y1 > h)
        y1 = h;
    if (y0 >= y1)
        return;
    switch (p->isa) {
    case SLFM_ISA_AVX512:
        conv_run_padded__avx512(p, in, h, w, (int)sw, out, out_cstride, out_rstride, flags, y0, y1);
        break;
    case SLFM_ISA_AVX2:
        conv_run_padded__avx2(p, in, h, w, (int)sw, out, out_cstride, out_rstride, flags, y0, y1);
        break;
    default:
        conv_run_padded__generic(p, in, h, w, (int)sw, out, out_cstride, out_rstride, flags, y0, y1);
        break;
    }
}

void slfm_conv2d_shuffle3_row(int c, const float *const e_rows[3], size_t cstride, int w, const float *weight,
                              float *out)
{
    switch (slfm_conv2d_isa()) {
    case SLFM_ISA_AVX512: shuffle3_row__avx512(c, e_rows, cstride, w, weight, out); break;
    case SLFM_ISA_AVX2: shuffle3_row__avx2(c, e_rows, cstride, w, weight, out); break;
    default: shuffle3_row__generic(c, e_rows, cstride, w, weight, out); break;
    }
}

size_t slfm_conv2d_shuffle3_stride(int w) { return (size_t)conv_stage_width(w, 16) + 16; }

size_t slfm_conv2d_scratch_bound(int cin, int k, int w)
{
    return (size_t)cin * (CONV_BAND_ROWS + 2 * (k / 2)) * conv_stage_width(w, 16);
}

size_t slfm_conv2d_dw_scratch_floats(int cin, int k, int h, int w)
{
    return (size_t)cin * (h + k - 1) * conv_stage_width(w, 16);
}

void slfm_conv2d_backward_weights(int cin, int cout, int k, const float *in_a, int ca, const float *in_b, int h,
                                  int w, const float *dy, float *dw, float *db, float *scratch)
{
    switch (slfm_conv2d_isa()) {
    case SLFM_ISA_AVX512: conv_dw__avx512(cin, cout, k, in_a, ca, in_b, h, w, dy, dw, db, scratch); break;
    case SLFM_ISA_AVX2: conv_dw__avx2(cin, cout, k, in_a, ca, in_b, h, w, dy, dw, db, scratch); break;
    default: conv_dw__generic(cin, cout, k, in_a, ca, in_b, h, w, dy, dw, db, scratch); break;
    }
}

void slfm_conv2d_reference(int cin, int cout, int k, const float *in, int h, int w, const float *weight,
                           const float *bias, float *out)
{
    const int pad = k / 2;
    for (int co = 0; co < cout; co++)
        for (int y = 0; y < h; y++)
            for (int x = 0; x < w; x++) {
                double s = bias ? bias[co] : 0;
                for (int ci = 0; ci < cin; ci++)
                    for (int ky = 0; ky < k; ky++)
                        for (int kx = 0; kx < k; kx++) {
                            const int iy = y + ky - pad, ix = x + kx - pad;
                            if (iy < 0 || iy >= h || ix < 0 || ix >= w)
                                continue;
                            s += (double)weight[((size_t)(co * cin + ci) * k + ky) * k + kx] *
                                 in[((size_t)ci * h + iy) * w + ix];
                        }
                out[((size_t)co * h + y) * w + x] = (float)s;
            }
}

void slfm_conv2d_reference_backward(int cin, int cout, int k, const float *in, int h, int w, const float *weight,
                                    const float *dy, float *dx, float *dw, float *db)
{
    const int pad = k / 2;
    if (dx) {
        for (int ci = 0; ci < cin; ci++)
            for (int iy = 0; iy < h; iy++)
                for (int ix = 0; ix < w; ix++) {
                    double s = 0;
                    for (int co = 0; co < cout; co++)
                        for (int ky = 0; ky < k; ky++)
                            for (int kx = 0; kx < k; kx++) {
                                const int y = iy - ky + pad, x = ix - kx + pad;
                                if (y < 0 || y >= h || x < 0 || x >= w)
                                    continue;
                                s += (double)weight[((size_t)(co * cin + ci) * k + ky) * k + kx] *
                                     dy[((size_t)co * h + y) * w + x];
                            }
                    dx[((size_t)ci * h + iy) * w + ix] = (float)s;
                }
    }
    for (int co = 0; co < cout; co++) {
        if (db) {
            double s = 0;
            for (size_t i = 0; i < (size_t)h * w; i++)
                s += dy[(size_t)co * h * w + i];
            db[co] = (float)s;
        }
        for (int ci = 0; ci < cin; ci++)
            for (int ky = 0; ky < k; ky++)
                for (int kx = 0; kx < k; kx++) {
                    double s = 0;
                    for (int y = 0; y < h; y++)
                        for (int x = 0; x < w; x++) {
                            const int iy = y + ky - pad, ix = x + kx - pad;
                            if (iy < 0 || iy >= h || ix < 0 || ix >= w)
                                continue;
                            s += (double)dy[((size_t)co * h + y) * w + x] * in[((size_t)ci * h + iy) * w + ix];
                        }
                    dw[((size_t)(co * cin + ci) * k + ky) * k + kx] = (float)s;
                }
    }
}
