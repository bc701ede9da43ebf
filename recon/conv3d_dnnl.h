/* oneDNN (Debian's libdnnl 2.x) as an alternative backend for the 3x3x3 convolution + LeakyReLU: used by
 * `slfm bench conv3d` to compare against slfm's kernels layer by layer, shape by shape. Built when
 * libdnnl is found; otherwise every call fails with "not built with oneDNN".
 * Tensors are plain [c][D][H][W]; oneDNN picks its own blocked layouts and the reorders are timed apart. */
#ifndef SLFM_RECON_CONV3D_DNNL_H
#define SLFM_RECON_CONV3D_DNNL_H

#include <stdbool.h>

typedef struct slfm_dnnl_conv slfm_dnnl_conv;

bool slfm_dnnl_available(void);

/* A primitive for in [cin][D][H][W] -> out [cout][D'][H][W]; weight [cout][cin][3][3][3], bias [cout].
 * depth_pad 1: D' = D, zero planes outside (Conv3d padding 1); depth_pad 0: D' = D - 2, the way a
 * depth-streaming network would call it (three input planes -> one output plane). */
int slfm_dnnl_conv_create(slfm_dnnl_conv **out, const float *weight, const float *bias, int cin, int cout, int D,
                          int H, int W, float slope, int depth_pad);
/* Runs reorder in, convolution, reorder out; *conv_seconds gets the convolution alone. */
int slfm_dnnl_conv_run(slfm_dnnl_conv *c, const float *in, float *out, double *conv_seconds);
/* The implementation oneDNN chose ("jit:avx512_core", ...). */
const char *slfm_dnnl_conv_impl(const slfm_dnnl_conv *c);
void slfm_dnnl_conv_free(slfm_dnnl_conv *c);

#endif
