#include "recon/fma_peak.h"

#include <omp.h>
#include <time.h>

static double now_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return t.tv_sec + 1e-9 * t.tv_nsec;
}

/* Independent accumulators in registers (24 of the 32 zmm for AVX-512, 12 of the 16 ymm/xmm otherwise):
 * at 2 FMA pipes x 4 cycles of latency 8 suffice. The empty asm statements keep the compiler from folding
 * or hoisting the chains. Each returns the flops it did. */
#define PEAK_KERNEL24(NAME, TARGET, VLEN)                                                                 \
    typedef float NAME##_vf __attribute__((vector_size(VLEN * 4)));                                     \
    static TARGET double NAME(long iters, float seed)                                                   \
    {                                                                                                   \
        const NAME##_vf a = seed - (NAME##_vf){0}, b = (seed * 0.5f) - (NAME##_vf){0};                  \
        NAME##_vf x0 = (0 * 0.01f) - (NAME##_vf){0}, x1 = (1 * 0.01f) - (NAME##_vf){0}, x2 = (2 * 0.01f) - (NAME##_vf){0}, x3 = (3 * 0.01f) - (NAME##_vf){0}, x4 = (4 * 0.01f) - (NAME##_vf){0}, x5 = (5 * 0.01f) - (NAME##_vf){0}, x6 = (6 * 0.01f) - (NAME##_vf){0}, x7 = (7 * 0.01f) - (NAME##_vf){0}, x8 = (8 * 0.01f) - (NAME##_vf){0}, x9 = (9 * 0.01f) - (NAME##_vf){0}, x10 = (10 * 0.01f) - (NAME##_vf){0}, x11 = (11 * 0.01f) - (NAME##_vf){0}, x12 = (12 * 0.01f) - (NAME##_vf){0}, x13 = (13 * 0.01f) - (NAME##_vf){0}, x14 = (14 * 0.01f) - (NAME##_vf){0}, x15 = (15 * 0.01f) - (NAME##_vf){0}, x16 = (16 * 0.01f) - (NAME##_vf){0}, x17 = (17 * 0.01f) - (NAME##_vf){0}, x18 = (18 * 0.01f) - (NAME##_vf){0}, x19 = (19 * 0.01f) - (NAME##_vf){0}, x20 = (20 * 0.01f) - (NAME##_vf){0}, x21 = (21 * 0.01f) - (NAME##_vf){0}, x22 = (22 * 0.01f) - (NAME##_vf){0}, x23 = (23 * 0.01f) - (NAME##_vf){0};  \
        for (long it = 0; it < iters; it++) {                                                           \
            x0 = x0 * a + b; x1 = x1 * a + b; x2 = x2 * a + b; x3 = x3 * a + b; x4 = x4 * a + b; x5 = x5 * a + b; x6 = x6 * a + b; x7 = x7 * a + b; x8 = x8 * a + b; x9 = x9 * a + b; x10 = x10 * a + b; x11 = x11 * a + b; x12 = x12 * a + b; x13 = x13 * a + b; x14 = x14 * a + b; x15 = x15 * a + b; x16 = x16 * a + b; x17 = x17 * a + b; x18 = x18 * a + b; x19 = x19 * a + b; x20 = x20 * a + b; x21 = x21 * a + b; x22 = x22 * a + b; x23 = x23 * a + b; \
            __asm__ volatile("" : "+v"(x0), "+v"(x1), "+v"(x2), "+v"(x3), "+v"(x4), "+v"(x5), "+v"(x6), "+v"(x7), "+v"(x8), "+v"(x9), "+v"(x10), "+v"(x11)); \
            __asm__ volatile("" : "+v"(x12), "+v"(x13), "+v"(x14), "+v"(x15), "+v"(x16), "+v"(x17), "+v"(x18), "+v"(x19), "+v"(x20), "+v"(x21), "+v"(x22), "+v"(x23)); \
        }                                                                                               \
        const NAME##_vf s = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7 + x8 + x9 + x10 + x11 + x12 + x13 + x14 + x15 + x16 + x17 + x18 + x19 + x20 + x21 + x22 + x23; \
        volatile float sink = s[0];                                                                     \
        (void)sink;                                                                                     \
        return 2.0 * VLEN * 24.0 * (double)iters;                                                       \
    }

#define PEAK_KERNEL12(NAME, TARGET, VLEN)                                                                 \
    typedef float NAME##_vf __attribute__((vector_size(VLEN * 4)));                                     \
    static TARGET double NAME(long iters, float seed)                                                   \
    {                                                                                                   \
        const NAME##_vf a = seed - (NAME##_vf){0}, b = (seed * 0.5f) - (NAME##_vf){0};                  \
        NAME##_vf x0 = (0 * 0.01f) - (NAME##_vf){0}, x1 = (1 * 0.01f) - (NAME##_vf){0}, x2 = (2 * 0.01f) - (NAME##_vf){0}, x3 = (3 * 0.01f) - (NAME##_vf){0}, x4 = (4 * 0.01f) - (NAME##_vf){0}, x5 = (5 * 0.01f) - (NAME##_vf){0}, x6 = (6 * 0.01f) - (NAME##_vf){0}, x7 = (7 * 0.01f) - (NAME##_vf){0}, x8 = (8 * 0.01f) - (NAME##_vf){0}, x9 = (9 * 0.01f) - (NAME##_vf){0}, x10 = (10 * 0.01f) - (NAME##_vf){0}, x11 = (11 * 0.01f) - (NAME##_vf){0};  \
        for (long it = 0; it < iters; it++) {                                                           \
            x0 = x0 * a + b; x1 = x1 * a + b; x2 = x2 * a + b; x3 = x3 * a + b; x4 = x4 * a + b; x5 = x5 * a + b; x6 = x6 * a + b; x7 = x7 * a + b; x8 = x8 * a + b; x9 = x9 * a + b; x10 = x10 * a + b; x11 = x11 * a + b; \
            __asm__ volatile("" : "+v"(x0), "+v"(x1), "+v"(x2), "+v"(x3), "+v"(x4), "+v"(x5), "+v"(x6), "+v"(x7), "+v"(x8), "+v"(x9), "+v"(x10), "+v"(x11)); \
        }                                                                                               \
        const NAME##_vf s = x0 + x1 + x2 + x3 + x4 + x5 + x6 + x7 + x8 + x9 + x10 + x11; \
        volatile float sink = s[0];                                                                     \
        (void)sink;                                                                                     \
        return 2.0 * VLEN * 12.0 * (double)iters;                                                       \
    }

#if defined(__x86_64__) || defined(__i386__)
PEAK_KERNEL24(peak_avx512, __attribute__((target("avx512f,fma"))), 16)
PEAK_KERNEL12(peak_avx2, __attribute__((target("avx2,fma"))), 8)
#else
#define peak_avx512 peak_generic
#define peak_avx2 peak_generic
#endif
PEAK_KERNEL12(peak_generic, , 4)

double slfm_fma_peak_gflops(slfm_conv_isa isa, int threads, double seconds)
{
    if (threads <= 0)
        threads = omp_get_max_threads();
    const int rounds = 5;
    double best = 0;
    const long iters = 2000000;
    for (int r = 0; r < rounds; r++) {
        double flops = 0, t0 = now_s(), t1;
        long done = 0;
        do {
#pragma omp parallel num_threads(threads) reduction(+ : flops)
            {
                const float seed = 0.999999f + 1e-7f * omp_get_thread_num();
                flops += isa == SLFM_ISA_AVX512 ? peak_avx512(iters, seed)
                         : isa == SLFM_ISA_AVX2 ? peak_avx2(iters, seed)
                                                : peak_generic(iters, seed);
            }
            done++;
            t1 = now_s();
        } while (t1 - t0 < seconds / rounds);
        (void)done;
        const double g = flops / (t1 - t0) * 1e-9;
        if (g > best)
            best = g;
    }
    return best;
}
