/* Private to recon/conv3d*.c: the per-instruction-set plane kernels (team functions, as
 * slfm_conv3d_plane_team) and their register-block shapes. */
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

#endif
