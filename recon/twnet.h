/* TW-Net: a small 2-D U-Net that predicts the time-weighting coefficient r per pixel for the
 * time-weighted motion correction (recon/motion_tw.h).
 *
 * Input: the nine phase sub-images of one view as channels in phase order k = 3i + j, [9][h][w],
 * normalised (slfm_twnet_normalise). Output: r in (0, 1) at full resolution, [3h][3w].
 *
 * Architecture (identical to tests/py/twnet_torch.py, the PyTorch reference):
 *   pad      the input replicate-padded on the bottom and right to Hp x Wp, multiples of 16
 *            (F.pad(x, (0, Wp - w, 0, Hp - h), mode='replicate'))
 *   head     conv3x3 9 -> 16, no activation
 *   enc1..4  conv3x3 + ReLU (16 -> 16, 16 -> 32, 32 -> 32, 32 -> 64), each output kept as skip s1..s4
 *            and then MaxPool2d(2)
 *   bottleneck conv3x3 64 -> 64 + ReLU
 *   dec4..1  u = bilinear x2 (align_corners=False) of the previous output; conv3x3 + ReLU over
 *            cat([u, s_k], dim=1) (upsampled first, then the skip): 128 -> 32, 64 -> 32, 64 -> 16, 32 -> 16
 *   expand   conv1x1 16 -> 144, PixelShuffle(3) -> 16 channels at 3Hp x 3Wp, ReLU
 *   tail     conv3x3 16 -> 1, sigmoid, cropped to the top-left 3h x 3w
 * Every convolution has a bias and zero "same" padding. 144,753 parameters.
 *
 * Parameters live in one flat float buffer, layer after layer in the order above, each layer's weight
 * [cout][cin][k][k] then its bias [cout]; names are PyTorch's ("head.weight", "enc1.bias", ...), as
 * stored in safetensors files.
 */
#ifndef SLFM_RECON_TWNET_H
#define SLFM_RECON_TWNET_H

#include "recon/conv2d.h"
#include "recon/safetensors.h"

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

enum {
    SLFM_TWNET_LAYERS = 12,
    SLFM_TWNET_PARAMS = 144753,
    SLFM_TWNET_ALIGN = 16,   /* the input is padded to multiples of this */
};

typedef struct {
    const char *name;   /* "head", "enc1", ..., "expand", "tail" */
    int cin, cout, k;
    size_t weight_offset, bias_offset;  /* into the flat parameter buffer */
} slfm_twnet_layer;

/* The layer table, in parameter order. */
extern const slfm_twnet_layer slfm_twnet_layers[SLFM_TWNET_LAYERS];

typedef struct {
    float *params;                                 /* [SLFM_TWNET_PARAMS], owned */
    slfm_conv2d_plan fwd[SLFM_TWNET_LAYERS];       /* packed forward weights */
    slfm_conv2d_plan bwd[SLFM_TWNET_LAYERS];       /* packed transposed weights (input gradients) */
    bool packed;
} slfm_twnet;

/* Allocates a network with all parameters zero. */
int slfm_twnet_init(slfm_twnet *n);
void slfm_twnet_free(slfm_twnet *n);

/* PyTorch's default Conv2d initialisation drawn from recon/rng.h: weights and biases U(-b, b) with
 * b = 1 / sqrt(cin k k); then the tail bias is set to tail_bias (a positive value starts training at
 * r = sigmoid(tail_bias), trusting the raw view). */
void slfm_twnet_init_random(slfm_twnet *n, uint64_t seed, float tail_bias);

/* Repacks the kernels' weight layouts from params; call after every change to params. */
void slfm_twnet_pack(slfm_twnet *n);

/* safetensors I/O (recon/safetensors.h) with PyTorch-style names. Loading checks every name, dtype and
 * shape and that every value is finite, and refuses a file whose "network" metadata names another
 * network; saving stores metadata format=pt, network=twnet and the given NULL-terminated key, value
 * pairs (may be NULL; at most 32 more). */
int slfm_twnet_load(slfm_twnet *n, const char *path);
int slfm_twnet_save(const slfm_twnet *n, const char *path, const char *const *metadata);

/* The pieces, for checkpoints that store more than the model: the 24 tensor entries of params (names
 * written into names), and reading them back from a parsed file (source names it in errors). */
void slfm_twnet_st_entries(const float *params, char names[][32], slfm_st_entry *entries);
int slfm_twnet_load_params(const slfm_safetensors *st, const char *source, float *params);

/* Reads float32 tensor `name` of exactly shape[0..ndim) (errors name the source, the tensor and both
 * shapes). */
int slfm_st_read_checked(const slfm_safetensors *st, const char *source, const char *name, const int64_t *shape,
                         int ndim, float *out);

/* Parameter names for tensor i of 2 * SLFM_TWNET_LAYERS (weight, bias per layer) into buf. */
void slfm_twnet_param_name(int tensor, char *buf, size_t cap);

/* The normalisation range of a view [3h][3w]: lo, hi = the 5 % and 99 % quantiles of its centre-phase
 * sub-image (phase 4: one sample per lenslet, a cheap unbiased subsample). Allocates a scratch copy. */
int slfm_twnet_view_range(const float *view, int h, int w, float *lo, float *hi);

/* Scale applied after subtracting lo: 1 / (hi - lo), or 0 for a flat view (hi - lo below 1e-6 of
 * max(|hi|, 1)), which then normalises to zeros. */
double slfm_twnet_range_scale(float lo, float hi);

/* Network input from a view [3h][3w]: phases [9][h][w] = max((phase - lo) * scale, 0) with the view's
 * range and scale above. Returns lo and hi if asked. Fails only for lack of memory. */
int slfm_twnet_normalise(const float *view, int h, int w, float *phases, float *lo, float *hi);

/* Activations and gradients of one image of a fixed size; one per thread. */
typedef struct slfm_twnet_work slfm_twnet_work;

typedef enum {
    SLFM_TWNET_INFER = 0,  /* inference only: the tail runs fused, row by row, in cache */
    SLFM_TWNET_FULL = 1,   /* every activation kept (slfm_twnet_activation, logits) */
    SLFM_TWNET_TRAIN = 2,  /* FULL plus the gradient buffers for slfm_twnet_backward */
} slfm_twnet_mode;

/* h, w: sub-image size (the view is 3h x 3w). */
int slfm_twnet_work_create(int h, int w, slfm_twnet_mode mode, slfm_twnet_work **out);
void slfm_twnet_work_free(slfm_twnet_work *wk);

/* Forward pass: r [3h][3w] from phases [9][h][w], every layer materialised as PyTorch does (FULL or
 * TRAIN work; an INFER work falls back to slfm_twnet_infer). The logits stay in wk. */
void slfm_twnet_forward(const slfm_twnet *n, slfm_twnet_work *wk, const float *phases, float *r);

/* The same r by the inference path: the expand/shuffle/tail layers fused and evaluated sub-row by
 * sub-row on the sub-resolution grid (recon/conv2d.h slfm_conv2d_shuffle3_row), in cache. Agrees with
 * slfm_twnet_forward to float rounding. Any work mode. */
void slfm_twnet_infer(const slfm_twnet *n, slfm_twnet_work *wk, const float *phases, float *r);

/* Backward pass after a forward on the same wk: from dz [3h][3w], the loss gradient with respect to the
 * logits, accumulates (+=) the parameter gradients into grad [SLFM_TWNET_PARAMS]. wk must be TRAIN. */
void slfm_twnet_backward(const slfm_twnet *n, slfm_twnet_work *wk, const float *dz, float *grad);

/* Copies the logits (before the sigmoid) of the last slfm_twnet_forward, cropped, into z [3h][3w]
 * (FULL or TRAIN work; otherwise z is left untouched). */
void slfm_twnet_logits(const slfm_twnet_work *wk, float *z);

/* Intermediate activations of the last forward, for the golden tests: index 0..count-1 in forward order
 * (input, head, enc1, pool1, ..., tail logits); sets the name and shape [c][h][w]. NULL for the expand,
 * shuffle and tail activations of an INFER work. */
int slfm_twnet_activation_count(void);
const float *slfm_twnet_activation(const slfm_twnet_work *wk, int index, const char **name, int *c, int *h, int *w);

#endif
