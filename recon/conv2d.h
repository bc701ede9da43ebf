/* 2-D convolution layers over flat NCHW float arrays (one image: [channels][h][w], row-major), the
 * PyTorch Conv2d semantics: stride 1, "same" zero padding k/2, k = 1 or 3, weights [cout][cin][k][k],
 * bias [cout]:
 *     out[co][y][x] = bias[co] + sum_{ci,ky,kx} wt[co][ci][ky][kx] in[ci][y + ky - k/2][x + kx - k/2]
 * with zero outside the image.
 *
 * The input of a layer may be the concatenation along channels of two arrays (a U-Net decoder's
 * upsampled features and its skip): in_a [ca][h][w] then in_b [cin - ca][h][w]; no copy is made.
 *
 * Fast path: a plan packs the weights for a SIMD direct-convolution kernel (output pixels in vector
 * lanes, a block of output channels and several vectors of one row kept in registers, input rows staged
 * with a zero halo per band of rows). Kernels exist for AVX-512F and AVX2+FMA, chosen at run time
 * (slfm_conv2d_isa), with a portable C fallback; all compute in float with the same per-pixel
 * accumulation order (bias, then ci, ky, kx), so results agree to rounding.
 *
 * Every function here is single-threaded and deterministic: callers parallelise over images (views,
 * training samples). Scratch is caller-provided so a thread can reuse it across layers.
 */
#ifndef SLFM_RECON_CONV2D_H
#define SLFM_RECON_CONV2D_H

#include "recon/isa.h"

#include <stdbool.h>
#include <stddef.h>

/* The kernel set in use (the best the CPU supports unless overridden) and an override for tests and
 * benchmarks (an ISA the CPU lacks is refused; returns the previous one). SLFM_ISA=generic|avx2|avx512
 * in the environment sets the initial choice. */
slfm_isa slfm_conv2d_isa(void);
int slfm_conv2d_set_isa(slfm_isa isa, slfm_isa *previous);
const char *slfm_isa_name(slfm_isa isa);

enum { SLFM_CONV_RELU = 1 };

typedef struct {
    int cin, cout, k;
    int co_block;     /* output channels per register block */
    int vw;           /* vector width of the ISA the plan was packed for */
    slfm_isa isa;
    float *packed;    /* [ceil(cout / co_block)][cin][k * k][co_block], zero-padded */
    float *bias;      /* [ceil(cout / co_block) * co_block], zero-padded */
} slfm_conv2d_plan;

/* Allocates a plan for the current ISA. k = 1 or 3. */
int slfm_conv2d_plan_init(slfm_conv2d_plan *p, int cin, int cout, int k);
void slfm_conv2d_plan_free(slfm_conv2d_plan *p);

/* Packs weights [cout][cin][k][k] and bias [cout] (NULL: zero). Call again after every weight update. */
void slfm_conv2d_plan_pack(slfm_conv2d_plan *p, const float *weight, const float *bias);

/* Packs the transposed convolution that gives the input gradient of a layer with weights
 * weight [cin'][cout'][k][k] = the forward layer's [cout][cin][k][k]: the plan's cin is the forward
 * cout and its cout the forward cin, wt'[ci][co][ky][kx] = weight[co][ci][k-1-ky][k-1-kx], no bias. */
void slfm_conv2d_plan_pack_transposed(slfm_conv2d_plan *p, const float *weight);

/* Scratch floats slfm_conv2d_run needs for an h x w image; the bound holds for a plan of any ISA. */
size_t slfm_conv2d_scratch_floats(const slfm_conv2d_plan *p, int h, int w);
size_t slfm_conv2d_scratch_bound(int cin, int k, int w);

/* out [cout][h][w] = conv(cat(in_a [ca], in_b [cin - ca])) (+ ReLU if flags & SLFM_CONV_RELU).
 * in_b may be NULL when ca == cin. out must not alias the inputs. Rows [y0, y1) only if
 * 0 <= y0 < y1 <= h (pass 0, h for all); the other rows of out are untouched. */
void slfm_conv2d_run(const slfm_conv2d_plan *p, const float *in_a, int ca, const float *in_b, int h, int w,
                     float *out, int flags, float *scratch, int y0, int y1);

/* The same with explicit output strides: output row y (y0 <= y < y1) of channel co is written at
 * out + (y - y0) * out_rstride + co * out_cstride. */
void slfm_conv2d_run_to(const slfm_conv2d_plan *p, const float *in_a, int ca, const float *in_b, int h, int w,
                        float *out, size_t out_cstride, size_t out_rstride, int flags, float *scratch, int y0,
                        int y1);

/* Padded layout: a tensor [c][h + 2][sw] holding sample (y, x) at row y + 1, column x + 1, with zeros
 * in row 0, row h + 1, column 0 and columns w + 1 .. sw - 1, sw >= slfm_conv2d_padded_stride(w). A layer
 * whose input is in this layout runs without staging copies; its output may be written into the interior
 * of another padded tensor (out = base + sw + 1, out_rstride = sw, out_cstride = (h + 2) sw): stores
 * never touch the zeros. */
size_t slfm_conv2d_padded_stride(int w);
void slfm_conv2d_run_padded(const slfm_conv2d_plan *p, const float *in, int h, int w, size_t sw, float *out,
                            size_t out_cstride, size_t out_rstride, int flags, int y0, int y1);

/* PixelShuffle(3) followed by a 3x3 convolution to one channel (TW-Net's tail), evaluated on the
 * sub-resolution grid without forming the shuffled image. E has 9c channels at sub-resolution; e_rows[0..2]
 * point at its rows Y-1, Y, Y+1, each [9c][cstride] with sample x at column x + 1 and zeros at column 0 and
 * at columns w + 1 .. cstride - 1 (a row outside the image is all zeros); cstride >=
 * slfm_conv2d_shuffle3_stride(w). weight [c][3][3]. Writes out[9][w]: out[3a + b][X] = the convolution
 * (without bias) at full-resolution pixel (3Y + a, 3X + b) of the shuffled image. */
void slfm_conv2d_shuffle3_row(int c, const float *const e_rows[3], size_t cstride, int w, const float *weight,
                              float *out);
size_t slfm_conv2d_shuffle3_stride(int w);

/* Weight and bias gradients, accumulated (+=): dw [cout][cin][k][k], db [cout] (db may be NULL), from the
 * layer input cat(in_a, in_b) and the output gradient dy [cout][h][w]. Scratch:
 * slfm_conv2d_dw_scratch_floats. */
size_t slfm_conv2d_dw_scratch_floats(int cin, int k, int h, int w);
void slfm_conv2d_backward_weights(int cin, int cout, int k, const float *in_a, int ca, const float *in_b,
                                  int h, int w, const float *dy, float *dw, float *db, float *scratch);

/* Plain loops in double, for the tests: out = conv(in) exactly as specified above (no ReLU). */
void slfm_conv2d_reference(int cin, int cout, int k, const float *in, int h, int w, const float *weight,
                           const float *bias, float *out);
void slfm_conv2d_reference_backward(int cin, int cout, int k, const float *in, int h, int w,
                                    const float *weight, const float *dy, float *dx, float *dw, float *db);

#endif
