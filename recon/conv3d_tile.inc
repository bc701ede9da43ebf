/* One register-blocked tile of the 3x3x3 convolution: TILE_MB output channels x TILE_KV vectors of VLEN
 * consecutive flat positions of a padded plane (recon/conv3d.h). Included by conv3d_kernels.inc once per
 * (MB, KV) with TILE_NAME, TILE_MB, TILE_KV defined; VF, VI, VLEN and TARGET come from the ISA.
 *
 * Per input channel and tap: KV unaligned vector loads and MB weight broadcasts feed MB x KV FMAs, all
 * accumulators live in registers, and bias + LeakyReLU + the pad mask are applied once at the end. */
static TARGET void TILE_NAME(const float *const in[3], size_t cs_in, int cin, int wp, const float *wpk,
                             const float *bias, float slope, float *out, size_t cs_out, int nco,
                             const int32_t *mask)
{
    VF acc[TILE_MB][TILE_KV];
#pragma GCC unroll 16
    for (int i = 0; i < TILE_MB; i++) {
        const VF b = bias[i] - (VF){0};
#pragma GCC unroll 16
        for (int j = 0; j < TILE_KV; j++)
            acc[i][j] = b;
    }
    for (int kd = 0; kd < 3; kd++) {
        if (!in[kd])
            continue;
        const float *src = in[kd] - wp - 1;
        const float *w = wpk + (size_t)kd * 9 * TILE_MB;
        for (int ci = 0; ci < cin; ci++, src += cs_in, w += 27 * TILE_MB) {
#pragma GCC unroll 3
            for (int ky = 0; ky < 3; ky++) {
#pragma GCC unroll 3
                for (int kx = 0; kx < 3; kx++) {
                    const float *s = src + ky * wp + kx;
                    const float *wt = w + (ky * 3 + kx) * TILE_MB;
                    VF x[TILE_KV];
#pragma GCC unroll 16
                    for (int j = 0; j < TILE_KV; j++)
                        __builtin_memcpy(&x[j], s + j * VLEN, sizeof(VF));
#pragma GCC unroll 16
                    for (int i = 0; i < TILE_MB; i++) {
                        const VF wv = wt[i] - (VF){0};
#pragma GCC unroll 16
                        for (int j = 0; j < TILE_KV; j++)
                            acc[i][j] += x[j] * wv;
                    }
                }
            }
        }
    }
#pragma GCC unroll 16
    for (int j = 0; j < TILE_KV; j++) {
        VI m;
        __builtin_memcpy(&m, mask + j * VLEN, sizeof(VI));
#pragma GCC unroll 16
        for (int i = 0; i < TILE_MB; i++) {
            if (i >= nco)
                break;
            const VF v = acc[i][j];
            const VI pos = v > (VF){0};
            const VF r = (VF)((((VI)v) & pos) | (((VI)(v * slope)) & ~pos));
            const VF masked = (VF)(((VI)r) & m);
            __builtin_memcpy(out + (size_t)i * cs_out + j * VLEN, &masked, sizeof(VF));
        }
    }
}
#undef TILE_NAME
#undef TILE_MB
#undef TILE_KV
