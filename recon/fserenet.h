/* F-SeReNet (axial fine-tuning, Lu, Jin et al., Nature Methods 2025): the first six convolutions of a
 * trained SeReNet, frozen, followed by a small 3D U-Net that is trained supervised on simulated ground
 * truth. Plain [c][D][H][W] layouts over whole volumes (llm.c style: one flat parameter buffer, one flat
 * activation buffer), the forward and the backward of the head.
 *
 * The network, for views [V][h][w] (scaled as SeReNet's input) and depth count D:
 *   x   = SeReNet up to conv 6 (depth decomposition, conv 1-4 at 1x, x2 in H and W, conv 5-6): [8][D][2h][2w]
 *   x0  = x zero-padded at the far end of D, H and W to multiples of 4: [8][Dp][Hp][Wp]
 *   e1  = act(conv(x0, 8 -> 8))              [8][Dp][Hp][Wp]
 *   e2  = act(conv(maxpool2(e1), 8 -> 16))   [16][Dp/2][Hp/2][Wp/2]
 *   bt  = act(conv(maxpool2(e2), 16 -> 16))  [16][Dp/4][Hp/4][Wp/4]
 *   d2  = act(conv(cat(up2(bt), e2), 32 -> 8))  [8][Dp/2]..
 *   d1  = act(conv(cat(up2(d2), e1), 16 -> 8))  [8][Dp]..
 *   f   = act(conv(d1, 8 -> 1))              [1][Dp][Hp][Wp]
 *   out = bilinear resize of f cropped to [D][2h][2w], per plane, to [D][oh][ow] (oh = round(h nnum/scan))
 * conv: 3x3x3, zero padding 1, bias; act: LeakyReLU with SeReNet's slope; maxpool2: 2x2x2 max, stride
 * 2; up2: trilinear x2 in D, H and W (align_corners=False, recon/resample.h); cat: channels, the
 * upsampled tensor first. Inference scales out as SeReNet does (clamped at 0, x100).
 *
 * Parameters of the head (the base is not trained): tensors "axial.{0..5}.{weight,bias}" in the order
 * above (e1, e2, bt, d2, d1, f), PyTorch layouts [cout][cin][3][3][3] and [cout]; 22,737 floats.
 */
#ifndef SLFM_RECON_FSERENET_H
#define SLFM_RECON_FSERENET_H

#include "recon/adam.h"
#include "recon/serenet.h"

#include <stdbool.h>
#include <stddef.h>

enum {
    SLFM_FSERENET_CONVS = 6,
    SLFM_FSERENET_TENSORS = 12,
    SLFM_FSERENET_BASE_CONVS = 6, /* SeReNet convolutions used (frozen) */
};

typedef struct {
    int cin[SLFM_FSERENET_CONVS], cout[SLFM_FSERENET_CONVS];
    size_t offset[SLFM_FSERENET_TENSORS]; /* weight of conv i at offset[2i], bias at offset[2i+1] */
    size_t num_params;
    float *params;                        /* owned */
    float slope;
} slfm_fserenet_head;

const char *slfm_fserenet_tensor_name(int t); /* "axial.0.weight", ... */

/* Allocates the head with PyTorch's default initialisation (U(-1/sqrt(fan_in), +) for weights and
 * biases) from seed. slope: the base's LeakyReLU slope. */
int slfm_fserenet_head_init(slfm_fserenet_head *h, float slope, unsigned long long seed);
void slfm_fserenet_head_free(slfm_fserenet_head *h);

/* Every activation of one forward pass (sizes fixed at allocation). */
typedef struct {
    slfm_serenet_acts base;   /* SeReNet's stages up to conv 6 filled (the later stages are not computed) */
    float *mem;
    size_t num;
    int D, h2, w2;            /* conv 6's output size: [8][D][h2][w2] */
    int Dp, Hp, Wp;           /* padded */
    int oh, ow;
    float *x0, *c1, *p1, *c2, *p2, *bt, *d2, *d1, *f, *out; /* c1 = [up2(d2) | e1], c2 = [up2(bt) | e2] */
    int *i1, *i2;             /* argmax of the pools (flat index into e1 / e2) */
} slfm_fserenet_acts;

int slfm_fserenet_acts_alloc(slfm_fserenet_acts *a, const slfm_serenet *base, int ndepths, int h, int w);
void slfm_fserenet_acts_free(slfm_fserenet_acts *a);

/* views [V][h][w] (scaled), shift [V][ndepths][2] (measurement pixels). Fills a; the result is a->out
 * [D][oh][ow] (before inference's clamp and x100). base must have its nine convolutions' parameters (only
 * six are used). */
int slfm_fserenet_forward(const slfm_serenet *base, const slfm_fserenet_head *head, slfm_fserenet_acts *a,
                          const float *views, const float *shift);

/* dout: dL/d(out) [D][oh][ow]. grad [head->num_params] is accumulated into (+=). Deterministic (bitwise
 * independent of the thread count). */
int slfm_fserenet_backward(const slfm_fserenet_head *head, const slfm_fserenet_acts *a, const float *dout,
                           float *grad);

#endif

/* ---- The model: a trained SeReNet base and the head --------------------------------------------- */

typedef struct {
    slfm_serenet base;        /* all nine convolutions loaded (the base model file), six used */
    slfm_fserenet_head head;
    bool trained;
} slfm_fserenet;

/* Model files: safetensors with the base SeReNet's 18 tensors (recon/serenet.h's names and checks) and
 * the head's 12, metadata as a SeReNet model file's with "format": "slfm-fserenet" and "base" (the base
 * model's file name, informative). The loader rejects, naming the file and the field: another format,
 * a missing or extra tensor, a wrong shape or dtype, non-finite values, and everything the SeReNet
 * loader rejects. */
int slfm_fserenet_load(const char *path, slfm_fserenet *f);
int slfm_fserenet_save(const slfm_serenet *base, const slfm_fserenet_head *head, bool trained, const char *base_name,
                       const char *path);
void slfm_fserenet_free(slfm_fserenet *f);

/* Inference with SeReNet's reference scaling: views [V][vh][vw] raw (their 1 % quantile is subtracted),
 * shift [V][ndepths][2] (measurement pixels). *out (malloc'd, the caller frees) [ndepths][oh][ow] =
 * 100 * max(network output, 0). depth_margin m in [0, 1000]: as SeReNet's (recon/serenet.h), the network
 * also runs over m planes beyond each end of the table (shifts extended by slfm_serenet_extend_shifts)
 * and those planes are cropped; 0 is the network over the given depths exactly. One whole-volume pass,
 * no patches: about 150 floats per input voxel of the base plus 40 per padded head voxel (some 1.3 GB
 * for 49 x 101 x 99 x 99 views, (ndepths + 2m) / ndepths that with a margin). Fails, naming what was
 * wrong, on bad sizes or margin, a non-finite shift (its view and depth in the caller's table). */
int slfm_fserenet_reconstruct(const slfm_fserenet *f, const float *views, int vh, int vw, const float *shift,
                              int ndepths, int depth_margin, float **out, int *oh, int *ow);

/* ---- Supervised fine-tuning of the head ---------------------------------------------------------- */

/* The fine-tuning loss over n voxels: mean of the Poisson NLL of x = max(gt, 0) under lambda = gain * out
 * clamped at 0, L = lambda_c - x log(lambda_c + eps) + log x! (eps SLFM_NLL_LAMBDA_EPS), summed in double.
 * dout[i] = dL/dout[i]: exact for lambda > 0; at and below 0 (where L is flat) 0 for an empty voxel (x = 0,
 * already optimal) and, for a lit one, the derivative at lambda = 1, gain (1 - x / (1 + eps)) / n: a push
 * up as strong as the truth is bright. Fails (message naming the voxel) on a non-finite out or gt. */
int slfm_fserenet_loss(const float *out, const float *gt, size_t n, double gain, float *dout, double *loss);

/* One Adam step on one patch: input [V][h][w] (scaled as at inference), shift, gt [D][oh][ow] (the
 * volume in the forward model's units: the simulator's truth), slfm_fserenet_loss with gain (100 as
 * inference), its gradient through the head only. acts: allocated for this patch size; grad
 * [head->num_params] scratch; dout [D][oh][ow] scratch. */
int slfm_fserenet_train_step(const slfm_serenet *base, slfm_fserenet_head *head, slfm_adam *adam,
                             slfm_fserenet_acts *acts, const float *input, const float *shift, const float *gt,
                             double gain, float *grad, float *dout, double *loss);
