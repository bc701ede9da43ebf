/* The 3x3x3 convolution of recon/conv3d.h in bfloat16: weights and input samples rounded to bfloat16
 * (8 significant bits, round to nearest even), every product summed in float32, bias, LeakyReLU and the
 * output in float32. On CPUs with AVX-512 BF16 one vdpbf16ps does 32 multiply-adds where an FMA does 16,
 * so the layer runs up to twice as fast as the float32 kernels (measured in `slfm bench conv3d`).
 *
 * Accuracy: each product's inputs carry a relative rounding error of at most 2^-8 (half a unit in the
 * last of the 7 stored mantissa bits), so
 *     |out_bf16 - out_exact| <= (2^-7 + 2^-16) * sum |w| |x| + (float32 accumulation)
 * per output before the activation; tests/test_conv3d_bf16.c checks this bound and, exactly, the sums of
 * the rounded inputs. What it costs a whole SeReNet volume is measured in `slfm bench trained`
 * (docs/serenet.md); float32 stays the default everywhere.
 *
 * Layout: a bf16 pair plane holds channels (2k, 2k+1) of a padded float plane (same slfm_plane_geom) as
 * one uint32 per position, channel 2k in the low half: ceil(channels / 2) pair-channels of g->cstride
 * uint32 each (an odd last channel is paired with zeros). The kernels read every 3x3 neighbour at the
 * same fixed offsets as the float kernels.
 */
#ifndef SLFM_RECON_CONV3D_BF16_H
#define SLFM_RECON_CONV3D_BF16_H

#include "recon/conv3d.h"

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef struct {
    int cin, cout;
    int cpairs;        /* ceil(cin / 2) */
    float slope;       /* LeakyReLU negative slope; 1 = identity */
    int mb, kv;        /* register block: mb output channels x kv vectors of 16 positions */
    uint32_t *wpack;   /* [ceil(cout/mb)][cpairs][27][mb]: (bf16 w[co][2k], bf16 w[co][2k+1]) */
    float *bias;       /* [ceil(cout/mb) * mb], zero-padded */
} slfm_conv3d_bf16_layer;

/* True when this CPU runs the bfloat16 kernels (AVX-512F + AVX-512 BF16) and SLFM_CONV_ISA does not ask
 * for less than AVX-512. */
bool slfm_conv_bf16_available(void);

/* The bfloat16 bits of x, rounded to nearest even (NaN stays NaN); and their value as a float. */
uint16_t slfm_bf16_bits(float x);
float slfm_bf16_round(float x);

/* weight [cout][cin][3][3][3] and bias [cout] (PyTorch layout) are copied and rounded. Fails when the
 * CPU lacks the kernels (slfm_conv_bf16_available). */
int slfm_conv3d_bf16_layer_init(slfm_conv3d_bf16_layer *L, const float *weight, const float *bias, int cin, int cout,
                                float slope);
void slfm_conv3d_bf16_layer_free(slfm_conv3d_bf16_layer *L);

/* A zeroed pair plane for `channels` float channels of geometry g (slfm_plane_alloc's memory: free with
 * slfm_plane_free). NULL (message set) on failure. */
uint32_t *slfm_pair_plane_alloc(const slfm_plane_geom *g, int channels);
/* uint32 elements of one pair plane of `channels` channels. */
static inline size_t slfm_pair_plane_elems(const slfm_plane_geom *g, int channels)
{
    return g->cstride * (size_t)((channels + 1) / 2);
}

/* Rounds a padded float plane of `channels` channels (all g->cstride samples of each, pads included)
 * into a pair plane. Runs its own OpenMP loop. */
void slfm_plane_to_bf16_pairs(const slfm_plane_geom *g, const float *plane, int channels, uint32_t *pairs);
/* Team variant (see slfm_conv3d_plane_team). */
void slfm_plane_to_bf16_pairs_team(const slfm_plane_geom *g, const float *plane, int channels, uint32_t *pairs);

/* One output plane (float, L->cout channels, padded, pads written as 0) from three pair planes of depths
 * d-1, d, d+1 (NULL = zero plane outside the volume). Same contract as slfm_conv3d_plane. */
void slfm_conv3d_bf16_plane(const slfm_conv3d_bf16_layer *L, const slfm_plane_geom *g, const uint32_t *in_prev,
                            const uint32_t *in_cur, const uint32_t *in_next, float *out);
/* Team variant (see slfm_conv3d_plane_team). */
void slfm_conv3d_bf16_plane_team(const slfm_conv3d_bf16_layer *L, const slfm_plane_geom *g, const uint32_t *in_prev,
                                 const uint32_t *in_cur, const uint32_t *in_next, float *out);
/* Share variant, without the closing barrier, and with an optional pair plane for the output rounded
 * (see slfm_conv3d_plane_share). */
void slfm_conv3d_bf16_plane_share(const slfm_conv3d_bf16_layer *L, const slfm_plane_geom *g, const uint32_t *in_prev,
                                  const uint32_t *in_cur, const uint32_t *in_next, float *out, uint32_t *pairs);

/* Rounds n floats of a (the pairs' low halves) and b (high halves; NULL: zeros) into o[0 .. n), nothing
 * beyond: the calling thread alone, no OpenMP. The kernels' rounding where the CPU has them, else the
 * scalar slfm_bf16_bits. */
void slfm_bf16_pairs_span(const float *a, const float *b, uint32_t *o, size_t n);
/* The function slfm_bf16_pairs_span dispatches to (the kernels' rounding or the scalar one), for loops
 * that round many spans: the choice reads cpuid and SLFM_CONV_ISA, so make it once per loop. */
typedef void (*slfm_bf16_pairs_fn)(const float *a, const float *b, uint32_t *o, size_t n);
slfm_bf16_pairs_fn slfm_bf16_pairs_kernel(void);

/* Whole volumes in the plain layout, in [cin][D][H][W] -> out [cout][D][H][W] (for tests). */
int slfm_conv3d_bf16_forward(float *out, const float *in, const float *weight, const float *bias, int cin, int cout,
                             int D, int H, int W, float slope);

#endif
