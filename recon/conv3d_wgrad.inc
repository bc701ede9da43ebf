/* Weight-gradient tiles of the 3x3x3 convolution for one instruction set. Included by
 * recon/conv3d_kernels.inc (VF, VLEN, SUFFIX, TARGET defined there) once per WG_MB.
 *
 * For WG_MB output channels i (channel stride cs) and one input channel x of a padded plane
 * (recon/conv3d.h), over nvec vectors of consecutive flat positions p from the plane's origin:
 *     out[i * 9 + ky * 3 + kx] = sum_p dz[i][p] * x[p + (ky - 1) * wp + (kx - 1)]
 * the nine in-plane taps of one kd. dz is zero at pad positions, so every position may be summed with
 * no edge case. Per vector of positions: WG_MB aligned dz loads and nine unaligned x loads feed
 * 9 * WG_MB FMAs into register accumulators (AVX-512, WG_MB 3: 27 accumulators + 3 + 1 registers);
 * the lanes are summed once per call, in a fixed order, in double. */
static TARGET void WG_NAME(const float *dz, size_t cs, const float *x, int wp, long nvec, double *out)
{
    VF acc[WG_MB][9];
#pragma GCC unroll 16
    for (int i = 0; i < WG_MB; i++)
#pragma GCC unroll 9
        for (int t = 0; t < 9; t++)
            acc[i][t] = (VF){0};
    const float *x0 = x - wp - 1;
    for (long j = 0; j < nvec; j++) {
        VF d[WG_MB];
#pragma GCC unroll 16
        for (int i = 0; i < WG_MB; i++)
            __builtin_memcpy(&d[i], dz + (size_t)i * cs + (size_t)j * VLEN, sizeof(VF));
#pragma GCC unroll 3
        for (int ky = 0; ky < 3; ky++)
#pragma GCC unroll 3
            for (int kx = 0; kx < 3; kx++) {
                VF xv;
                __builtin_memcpy(&xv, x0 + (size_t)ky * wp + kx + (size_t)j * VLEN, sizeof(VF));
                /* One load per tap, not one per FMA (GCC would fold the load into each FMA). */
                __asm__("" : "+x"(xv));
#pragma GCC unroll 16
                for (int i = 0; i < WG_MB; i++)
                    acc[i][ky * 3 + kx] += d[i] * xv;
            }
    }
    for (int i = 0; i < WG_MB; i++)
        for (int t = 0; t < 9; t++) {
            double s = 0;
            for (int l = 0; l < VLEN; l++)
                s += (double)acc[i][t][l];
            out[i * 9 + t] = s;
        }
}
#undef WG_NAME
#undef WG_MB
