/* The fast 3x3x3 convolution kernels, one set per instruction set, from one template written with GCC
 * vector extensions (recon/conv3d_kernels.inc, recon/conv3d_tile.inc). Built with -ffp-contract=fast so
 * that acc += x * w becomes an FMA. The register-block shapes: (4 output channels x KV_A vectors)
 * and (1 x KV_C), sized so that accumulators + loaded inputs + one broadcast weight fit the
 * register file (32 zmm for AVX-512, 16 ymm for AVX2). */
#include "recon/conv3d.h"
#include "recon/conv3d_internal.h"

#include <omp.h>
#include <stdint.h>

#if defined(__x86_64__) || defined(__i386__)
/* AVX-512: 32 registers of 16 floats. */
#define SUFFIX avx512
#define TARGET __attribute__((target("avx512f,avx512vl,avx512dq,fma")))
#define VLEN 16
#define KV_A 5
#define KV_C 12
#define KERNEL_SHAPES SHAPE(4, KV_A) SHAPE(1, KV_C)
#include "recon/conv3d_kernels.inc"
#undef SUFFIX
#undef TARGET
#undef VLEN
#undef KV_A
#undef KV_C
#undef KERNEL_SHAPES

/* AVX2 + FMA: 16 registers of 8 floats. */
#define SUFFIX avx2
#define TARGET __attribute__((target("avx2,fma")))
#define VLEN 8
#define KV_A 3
#define KV_C 8
#define KERNEL_SHAPES SHAPE(4, KV_A) SHAPE(1, KV_C)
#include "recon/conv3d_kernels.inc"
#undef SUFFIX
#undef TARGET
#undef VLEN
#undef KV_A
#undef KV_C
#undef KERNEL_SHAPES

#else
/* Elsewhere only the portable kernels exist; slfm_conv_isa_detect never picks these. */
void slfm_conv3d_plane_avx512(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *const in[3],
                              float *out)
{
    slfm_conv3d_plane_generic(L, g, in, out);
}
void slfm_conv3d_plane_avx2(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *const in[3],
                            float *out)
{
    slfm_conv3d_plane_generic(L, g, in, out);
}
void slfm_conv3d_wgrad_avx512(int mb, const float *dz, size_t cs, const float *x, int wp, long nvec, double *out)
{
    slfm_conv3d_wgrad_generic(mb, dz, cs, x, wp, nvec, out);
}
void slfm_conv3d_wgrad_avx2(int mb, const float *dz, size_t cs, const float *x, int wp, long nvec, double *out)
{
    slfm_conv3d_wgrad_generic(mb, dz, cs, x, wp, nvec, out);
}
#endif

/* Portable: 4-float vectors (SSE2 on x86-64, NEON elsewhere), no FMA assumed. */
#define SUFFIX generic
#define TARGET
#define VLEN 4
#define KV_A 2
#define KV_C 4
#define KERNEL_SHAPES SHAPE(4, KV_A) SHAPE(1, KV_C)
#include "recon/conv3d_kernels.inc"

int slfm_conv3d_kernel_shape(int isa, int cout, int *mb, int *kv, int *vlen)
{
    /* Wide layers: 4 channels x 5 vectors (AVX-512: 20 accumulators, 5 inputs and a weight in registers,
     * which measured faster than 4 x 6, whose one spilled accumulator chained through memory); one
     * output channel: 1 x 12. */
    switch (isa) {
    case SLFM_ISA_AVX512:
        *vlen = 16;
        if (cout == 1) { *mb = 1; *kv = 12; }
        else { *mb = 4; *kv = 5; }
        return 0;
    case SLFM_ISA_AVX2:
        *vlen = 8;
        if (cout == 1) { *mb = 1; *kv = 8; }
        else { *mb = 4; *kv = 3; }
        return 0;
    default:
        *vlen = 4;
        if (cout == 1) { *mb = 1; *kv = 4; }
        else { *mb = 4; *kv = 2; }
        return 0;
    }
}
