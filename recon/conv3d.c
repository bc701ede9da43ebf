#include "recon/conv3d.h"

#include "recon/conv3d_internal.h"
#include "recon/error.h"

#include <math.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

static size_t round_up(size_t n, size_t m) { return (n + m - 1) / m * m; }

int slfm_plane_geom_init(slfm_plane_geom *g, int h, int w)
{
    memset(g, 0, sizeof *g);
    if (h < 1 || w < 1 || (size_t)h * (size_t)(w + 1) > ((size_t)1 << 40))
        return slfm_fail("conv3d: plane size %d x %d out of range", h, w);
    g->h = h;
    g->w = w;
    g->wp = w + 1;
    g->origin = round_up((size_t)g->wp + 1, 16);
    g->npos = (size_t)h * g->wp;
    /* Room for: the top pad row (before origin), h rows, the bottom pad row, the overrun of the last tile
     * (SLFM_CONV_MAX_BLOCK) and the reads one row and one column beyond it. */
    g->cstride = round_up(g->origin + g->npos + SLFM_CONV_MAX_BLOCK + (size_t)g->wp + 32, 16);
    const size_t nmask = round_up(g->npos, 16) + SLFM_CONV_MAX_BLOCK;
    g->mask = malloc(sizeof(int32_t) * nmask);
    if (!g->mask)
        return slfm_fail("conv3d: out of memory for a %d x %d plane mask", h, w);
    for (size_t p = 0; p < nmask; p++)
        g->mask[p] = (p < g->npos && (int)(p % (size_t)g->wp) < w) ? -1 : 0;
    return 0;
}

void slfm_plane_geom_free(slfm_plane_geom *g)
{
    free(g->mask);
    memset(g, 0, sizeof *g);
}

/* Planes come straight from mmap: already zero (no memset pass over tens of megabytes), and 2 MiB
 * aligned with a transparent-huge-page hint, which cuts the page faults of a fresh pass 512-fold (they
 * cost more than the memset on a virtual machine). A 64-byte header keeps the mapping's base and length. */
enum { PLANE_HEADER = 64 };
static const size_t huge_page = (size_t)2 << 20;

float *slfm_plane_alloc(const slfm_plane_geom *g, int channels)
{
    const size_t bytes = slfm_plane_bytes(g, channels < 1 ? 1 : channels);
    const size_t len = bytes + PLANE_HEADER + huge_page;
    uint8_t *map = mmap(NULL, len, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    if (map == MAP_FAILED) {
        slfm_fail("conv3d: out of memory for a %d-channel %d x %d plane (%zu bytes)", channels, g->h, g->w, bytes);
        return NULL;
    }
    /* Header in the last 64 bytes before a 2 MiB boundary, data from the boundary on. */
    uintptr_t data = ((uintptr_t)map + PLANE_HEADER + huge_page - 1) & ~(uintptr_t)(huge_page - 1);
    size_t *hdr = (size_t *)(data - PLANE_HEADER);
    hdr[0] = (size_t)map;
    hdr[1] = len;
#ifdef MADV_HUGEPAGE
    if (bytes >= huge_page)
        madvise((void *)data, bytes & ~(huge_page - 1), MADV_HUGEPAGE);
#endif
    return (float *)data;
}

void slfm_plane_free(float *plane)
{
    if (!plane)
        return;
    const size_t *hdr = (const size_t *)((uint8_t *)plane - PLANE_HEADER);
    munmap((void *)hdr[0], hdr[1]);
}

void slfm_plane_pack(const slfm_plane_geom *g, const float *plain, int channels, float *padded)
{
    for (int c = 0; c < channels; c++)
        for (int y = 0; y < g->h; y++)
            memcpy(padded + (size_t)c * g->cstride + g->origin + (size_t)y * g->wp,
                   plain + ((size_t)c * g->h + y) * g->w, sizeof(float) * (size_t)g->w);
}

void slfm_plane_unpack(const slfm_plane_geom *g, const float *padded, int channels, float *plain)
{
    for (int c = 0; c < channels; c++)
        for (int y = 0; y < g->h; y++)
            memcpy(plain + ((size_t)c * g->h + y) * g->w,
                   padded + (size_t)c * g->cstride + g->origin + (size_t)y * g->wp, sizeof(float) * (size_t)g->w);
}

slfm_conv_isa slfm_conv_isa_detect(void)
{
    slfm_conv_isa best = SLFM_ISA_GENERIC;
#if defined(__x86_64__) || defined(__i386__)
    __builtin_cpu_init();
    if (__builtin_cpu_supports("avx512f") && __builtin_cpu_supports("avx512vl") &&
        __builtin_cpu_supports("avx512dq"))
        best = SLFM_ISA_AVX512;
    else if (__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma"))
        best = SLFM_ISA_AVX2;
#endif
    const char *force = getenv("SLFM_CONV_ISA");
    if (force && *force) {
        slfm_conv_isa want = best;
        if (strcmp(force, "generic") == 0)
            want = SLFM_ISA_GENERIC;
        else if (strcmp(force, "avx2") == 0)
            want = SLFM_ISA_AVX2;
        else if (strcmp(force, "avx512") == 0)
            want = SLFM_ISA_AVX512;
        /* Never more than the machine has. */
        if (want <= best)
            best = want;
    }
    return best;
}

const char *slfm_conv_isa_name(slfm_conv_isa isa)
{
    switch (isa) {
    case SLFM_ISA_AVX512: return "avx512";
    case SLFM_ISA_AVX2: return "avx2";
    default: return "generic";
    }
}

int slfm_conv3d_layer_init(slfm_conv3d_layer *L, const float *weight, const float *bias, int cin, int cout,
                           float slope, int isa)
{
    memset(L, 0, sizeof *L);
    if (cin < 1 || cout < 1)
        return slfm_fail("conv3d: channels %d -> %d must be positive", cin, cout);
    if (!(slope > 0) || !isfinite(slope))
        return slfm_fail("conv3d: LeakyReLU slope %g must be positive and finite", slope);
    L->cin = cin;
    L->cout = cout;
    L->slope = slope;
    L->isa = isa < 0 ? (int)slfm_conv_isa_detect() : isa;
    if (L->isa > (int)slfm_conv_isa_detect())
        return slfm_fail("conv3d: kernel set %s is not available on this CPU", slfm_conv_isa_name(L->isa));
    slfm_conv3d_kernel_shape(L->isa, cout, &L->mb, &L->kv, &L->vlen);
    const int mb = L->mb, ncb = (cout + mb - 1) / mb;
    const size_t nw = (size_t)ncb * cin * 27 * mb;
    void *wp;
    if (slfm_conv3d_pack_alloc(sizeof(float), nw, ncb, mb, bias, cin, cout, "weights", &wp, &L->bias) != 0)
        return -1;
    L->wpack = wp;
    for (int co = 0; co < cout; co++) {
        const int cb = co / mb, i = co % mb;
        for (int ci = 0; ci < cin; ci++)
            for (int k = 0; k < 27; k++)
                L->wpack[(((size_t)cb * cin + ci) * 27 + k) * mb + i] = weight[((size_t)co * cin + ci) * 27 + k];
    }
    return 0;
}

int slfm_conv3d_pack_alloc(size_t elem_bytes, size_t nw, int ncb, int mb, const float *bias, int cin, int cout,
                           const char *what, void **wpack, float **bias_out)
{
    void *wp = NULL, *bp = NULL;
    *wpack = NULL;
    *bias_out = NULL;
    if (posix_memalign(&wp, 64, elem_bytes * nw) != 0 || posix_memalign(&bp, 64, sizeof(float) * (size_t)ncb * mb) != 0) {
        free(wp);
        return slfm_fail("conv3d: out of memory for packed %s (%d -> %d)", what, cin, cout);
    }
    memset(wp, 0, elem_bytes * nw);
    float *b = bp;
    for (int k = 0; k < ncb * mb; k++)
        b[k] = bias && k < cout ? bias[k] : 0.0f;
    *wpack = wp;
    *bias_out = b;
    return 0;
}

void slfm_conv3d_layer_free(slfm_conv3d_layer *L)
{
    free(L->wpack);
    free(L->bias);
    memset(L, 0, sizeof *L);
}

void slfm_conv3d_plane(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *in_prev,
                       const float *in_cur, const float *in_next, float *out)
{
#pragma omp parallel
    slfm_conv3d_plane_team(L, g, in_prev, in_cur, in_next, out);
}

void slfm_conv3d_plane_team(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *in_prev,
                            const float *in_cur, const float *in_next, float *out)
{
    slfm_conv3d_plane_share(L, g, in_prev, in_cur, in_next, out, NULL);
#pragma omp barrier
}

void slfm_conv3d_plane_share(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *in_prev,
                             const float *in_cur, const float *in_next, float *out, uint32_t *pairs)
{
    const float *in[3] = {in_prev, in_cur, in_next};
    switch (L->isa) {
    case SLFM_ISA_AVX512: slfm_conv3d_plane_avx512(L, g, in, out); break;
    case SLFM_ISA_AVX2: slfm_conv3d_plane_avx2(L, g, in, out); break;
    default: slfm_conv3d_plane_generic(L, g, in, out); break;
    }
    if (pairs)
        slfm_conv_share_to_pairs(L->mb, L->kv, L->vlen, L->cout, g, out, pairs);
}

int slfm_conv3d_forward(float *out, const float *in, const float *weight, const float *bias, int cin,
                        int cout, int D, int H, int W, float slope)
{
    slfm_plane_geom g;
    slfm_conv3d_layer L;
    if (slfm_plane_geom_init(&g, H, W) != 0)
        return -1;
    if (slfm_conv3d_layer_init(&L, weight, bias, cin, cout, slope, -1) != 0) {
        slfm_plane_geom_free(&g);
        return -1;
    }
    /* Three input planes in a ring, two output planes; each channel of a plain volume is strided by D*H*W. */
    float *ring = slfm_plane_alloc(&g, 3 * cin), *po = slfm_plane_alloc(&g, 2 * cout);
    int rc = -1;
    if (!ring || !po)
        goto done;
    const size_t hw = (size_t)H * W, dhw = (size_t)D * hw;
    const size_t ring_stride = g.cstride * (size_t)cin, out_stride = g.cstride * (size_t)cout;
    /* One team for the whole layer (a fork per plane costs a sleep and a wake-up under
     * OMP_WAIT_POLICY=passive), two barriers per plane: step d packs input plane d + 1 and unpacks output
     * plane d - 1 in one loop, then convolves plane d into the other output slot. The ring slot plane d + 1
     * takes was last read by the convolution of plane d - 2, and the output slot plane d - 1 is read from
     * was written by the convolution before the last barrier. */
#pragma omp parallel
    for (int d = -1; d <= D; d++) {
        const int next = d + 1, prev_out = d - 1;
        const int npack = next < D ? cin : 0, nunpack = prev_out >= 0 ? cout : 0;
#pragma omp for schedule(static)
        for (int c = 0; c < npack + nunpack; c++) {
            if (c < npack)
                slfm_plane_pack(&g, in + (size_t)c * dhw + (size_t)next * hw, 1,
                                ring + (size_t)(next % 3) * ring_stride + (size_t)c * g.cstride);
            else
                slfm_plane_unpack(&g, po + (size_t)(prev_out % 2) * out_stride + (size_t)(c - npack) * g.cstride, 1,
                                  out + (size_t)(c - npack) * dhw + (size_t)prev_out * hw);
        }
        if (d < 0 || d >= D)
            continue;
        const float *prev = d > 0 ? ring + (size_t)((d - 1) % 3) * ring_stride : NULL;
        const float *cur = ring + (size_t)(d % 3) * ring_stride;
        const float *nxt = d + 1 < D ? ring + (size_t)((d + 1) % 3) * ring_stride : NULL;
        slfm_conv3d_plane_team(&L, &g, prev, cur, nxt, po + (size_t)(d % 2) * out_stride);
    }
    rc = 0;
done:
    slfm_plane_free(ring);
    slfm_plane_free(po);
    slfm_conv3d_layer_free(&L);
    slfm_plane_geom_free(&g);
    return rc;
}

void slfm_conv3d_forward_naive(float *out, const float *in, const float *weight, const float *bias, int cin,
                               int cout, int D, int H, int W, float slope)
{
    const size_t hw = (size_t)H * W, dhw = (size_t)D * hw;
#pragma omp parallel for collapse(2) schedule(static)
    for (int co = 0; co < cout; co++)
        for (int d = 0; d < D; d++)
            for (int y = 0; y < H; y++)
                for (int x = 0; x < W; x++) {
                    double s = bias ? bias[co] : 0.0;
                    for (int ci = 0; ci < cin; ci++)
                        for (int kd = 0; kd < 3; kd++) {
                            const int z = d + kd - 1;
                            if (z < 0 || z >= D)
                                continue;
                            for (int ky = 0; ky < 3; ky++) {
                                const int yy = y + ky - 1;
                                if (yy < 0 || yy >= H)
                                    continue;
                                for (int kx = 0; kx < 3; kx++) {
                                    const int xx = x + kx - 1;
                                    if (xx < 0 || xx >= W)
                                        continue;
                                    s += (double)weight[(((size_t)co * cin + ci) * 3 + kd) * 9 + ky * 3 + kx] *
                                         in[(size_t)ci * dhw + (size_t)z * hw + (size_t)yy * W + xx];
                                }
                            }
                        }
                    out[(size_t)co * dhw + (size_t)d * hw + (size_t)y * W + x] = (float)(s > 0 ? s : s * slope);
                }
}
