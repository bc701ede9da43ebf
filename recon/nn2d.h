/* The non-convolution layers of 2-D networks, each a forward/backward pair over flat NCHW float arrays
 * of one image ([channels][h][w], row-major), with PyTorch's semantics (checked against torch in
 * tests/py/test_twnet_torch.py). Single-threaded, caller-owned memory, no allocation unless stated.
 * Backward functions overwrite their input-gradient output unless they say "accumulates". */
#ifndef SLFM_RECON_NN2D_H
#define SLFM_RECON_NN2D_H

#include <stddef.h>

/* ReLU backward from the layer's output y: dx = dy where y > 0, else 0. dx may alias dy. */
void slfm_nn_relu_backward(const float *y, const float *dy, size_t n, float *dx);

/* y = 1 / (1 + exp(-z)), computed without overflow (vectorised; relative error below 1e-6). y may alias z. */
void slfm_nn_sigmoid(const float *z, size_t n, float *y);
/* The vectorisable exp behind it (x clamped to [-87, 88]); exposed for the tests. */
float slfm_nn_exp(float x);

/* MaxPool2d(2): out [c][h/2][w/2] = max of each 2x2 block of in [c][h][w] (h, w even). */
void slfm_nn_maxpool2_forward(const float *in, int c, int h, int w, float *out);
/* The same between strided layouts (channel stride, row stride; recon/conv2d.h padded tensors). */
void slfm_nn_maxpool2_forward_strided(const float *in, size_t in_cstride, size_t in_rstride, int c, int h, int w,
                                      float *out, size_t out_cstride, size_t out_rstride);
/* Accumulates (+=) dy [c][h/2][w/2] into dx [c][h][w] at each block's maximum: the first in row-major
 * order among equal values, as PyTorch. */
void slfm_nn_maxpool2_backward_acc(const float *in, int c, int h, int w, const float *dy, float *dx);

/* PixelShuffle(s): in [c s^2][h][w] -> out [c][s h][s w], out[ch][s y + a][s x + b] = in[ch s^2 + a s + b][y][x];
 * and the inverse, which is also its backward. */
void slfm_nn_pixel_shuffle(const float *in, int c, int s, int h, int w, float *out);
void slfm_nn_pixel_unshuffle(const float *in, int c, int s, int h, int w, float *out);

/* Replicate padding on the bottom and right (F.pad(x, (0, W - w, 0, H - h), mode='replicate')):
 * in [c][h][w] -> out [c][H][W], H >= h, W >= w. */
void slfm_nn_pad_replicate(const float *in, int c, int h, int w, int H, int W, float *out);

/* Crop: in [c][H][W] -> out [c][h][w] (top-left part); and its adjoint (zeros outside). */
void slfm_nn_crop(const float *in, int c, int H, int W, int h, int w, float *out);
void slfm_nn_uncrop(const float *in, int c, int h, int w, int H, int W, float *out);

/* Bilinear x2 upsampling, align_corners=False (F.interpolate(scale_factor=2, mode='bilinear')):
 * in [c][h][w] -> out [c][2h][2w], the same arithmetic as recon/resample.h (bit for bit), and its
 * adjoint (backward; overwrites dx). */
void slfm_nn_upsample2_forward(const float *in, int c, int h, int w, float *out);
void slfm_nn_upsample2_backward(const float *dy, int c, int h, int w, float *dx);
void slfm_nn_upsample2_forward_strided(const float *in, size_t in_cstride, size_t in_rstride, int c, int h, int w,
                                       float *out, size_t out_cstride, size_t out_rstride);

#endif
