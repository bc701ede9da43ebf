/* The machine's measured FP32 FMA peak: a microkernel of independent vector FMA chains (enough to
 * cover the FMA latency on every current x86 core) on every OpenMP thread. The denominator of the
 * "fraction of peak" the benchmarks print. */
#ifndef SLFM_RECON_FMA_PEAK_H
#define SLFM_RECON_FMA_PEAK_H

#include "recon/conv3d.h"

/* Runs for about `seconds` on `threads` threads (0: the OpenMP default) with the vector width of `isa`,
 * and returns GFLOP/s (2 flops per FMA lane), the best of several short rounds. */
double slfm_fma_peak_gflops(slfm_conv_isa isa, int threads, double seconds);

#endif
