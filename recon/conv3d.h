/* 3x3x3 convolution with PyTorch Conv3d semantics (stride 1, zero padding 1, bias), fused with an
 * optional LeakyReLU, on CPUs: the kernels behind SeReNet.
 *
 * Semantics: out[co][d][y][x] = act(bias[co] + sum_{ci,kd,ky,kx} w[co][ci][kd][ky][kx] *
 * in[ci][d+kd-1][y+ky-1][x+kx-1]) (a cross-correlation; samples outside the volume are 0), act(v) = v for
 * v > 0 and slope * v otherwise (slope 1 = no activation). Weights are PyTorch's [cout][cin][3][3][3].
 * The LeakyReLU's backward needs only the sign of its output (slope > 0), so the fused form loses nothing
 * for training.
 *
 * Two layouts:
 * - plain [c][D][H][W] volumes (slfm_conv3d_forward, slfm_conv3d_forward_naive): the llm.c-style layer
 *   over flat arrays, for training and tests;
 * - padded planes (slfm_plane_geom): what the fast kernels run on, one depth plane at a time, so that a
 *   network can stream through depth holding three planes per layer. A padded plane stores each channel
 *   as rows of wp = W + 1 floats (the extra column is zero and doubles as column -1 of the next row),
 *   with a zero row above and below, so a kernel reads every 3x3 neighbour at a fixed offset from a flat
 *   position p = y * wp + x and computes whole vectors of consecutive p without edge cases; the outputs
 *   at pad positions are masked to zero, keeping the padding valid for the next layer.
 *
 * Kernels: AVX-512, AVX2+FMA and portable C, chosen at run time from cpuid (SLFM_CONV_ISA=avx512|avx2|
 * generic overrides, for tests and comparisons); OpenMP over output tiles (spatial block x block of
 * output channels), register-blocked so each broadcast weight and each loaded input vector feed several
 * FMAs.
 */
#ifndef SLFM_RECON_CONV3D_H
#define SLFM_RECON_CONV3D_H

#include "recon/isa.h"

#include <stddef.h>
#include <stdint.h>

/* Geometry of a padded plane of h x w samples (per channel). All counts in floats. */
typedef struct {
    int h, w;
    int wp;          /* row pitch: w + 1 */
    size_t origin;   /* offset of sample (0, 0) from the channel's start; a multiple of 16 */
    size_t npos;     /* flat positions holding samples: h * wp */
    size_t cstride;  /* floats per channel (a multiple of 16, so every channel is 64-byte aligned) */
    int32_t *mask;   /* [npos + SLFM_CONV_MAX_BLOCK]: -1 where p < h*wp and p % wp < w, else 0 */
} slfm_plane_geom;

/* The longest run of positions one kernel tile computes; the last tile of a plane may run past npos by
 * up to this much into the zero slack that follows the bottom pad row (its outputs masked to zero). */
enum { SLFM_CONV_MAX_BLOCK = 256 };

int slfm_plane_geom_init(slfm_plane_geom *g, int h, int w);
void slfm_plane_geom_free(slfm_plane_geom *g);

/* Bytes of one padded plane of `channels` channels. */
static inline size_t slfm_plane_bytes(const slfm_plane_geom *g, int channels)
{
    return sizeof(float) * g->cstride * (size_t)channels;
}

/* 64-byte aligned, zeroed padded plane(s); free with slfm_plane_free. NULL (message set) on failure. */
float *slfm_plane_alloc(const slfm_plane_geom *g, int channels);
void slfm_plane_free(float *plane);

/* Copies between plain [c][h][w] data and a padded plane (pads untouched / left zero). */
void slfm_plane_pack(const slfm_plane_geom *g, const float *plain, int channels, float *padded);
void slfm_plane_unpack(const slfm_plane_geom *g, const float *padded, int channels, float *plain);

/* A layer ready for the fast kernels: weights repacked per block of output channels. */
typedef struct {
    int cin, cout;
    float slope;     /* LeakyReLU negative slope; 1 = identity */
    int isa;         /* kernel chosen at prepare time (slfm_conv_isa) */
    int mb;          /* output channels per register block */
    int kv;          /* vectors per register block */
    int vlen;        /* floats per vector */
    float *wpack;    /* [ceil(cout/mb)][cin][27][mb] */
    float *bias;     /* [ceil(cout/mb) * mb], zero-padded */
} slfm_conv3d_layer;

typedef slfm_isa slfm_conv_isa;

/* The kernel set this machine runs (after the SLFM_CONV_ISA override), and its name. */
slfm_conv_isa slfm_conv_isa_detect(void);
const char *slfm_conv_isa_name(slfm_conv_isa isa);

/* weight [cout][cin][3][3][3] and bias [cout] (PyTorch layout) are copied. isa < 0: detect. */
int slfm_conv3d_layer_init(slfm_conv3d_layer *L, const float *weight, const float *bias, int cin, int cout,
                           float slope, int isa);
void slfm_conv3d_layer_free(slfm_conv3d_layer *L);

/* One output plane from three input planes (depths d-1, d, d+1; NULL = a zero plane outside the volume).
 * in_*: padded planes of L->cin channels, out: L->cout channels, all with geometry g. Runs the OpenMP
 * loop itself (call from outside a parallel region). out must not alias an input. */
void slfm_conv3d_plane(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *in_prev,
                       const float *in_cur, const float *in_next, float *out);
/* Team variant: every thread of an enclosing OpenMP parallel region calls it with the same arguments;
 * the work is shared among them (an orphaned omp for) and ends at the team's barrier. Streaming passes
 * use it to run a whole window in one parallel region: a fork and join per plane and stage cost more than
 * the work at small planes (threads put to sleep and woken through the hypervisor). */
void slfm_conv3d_plane_team(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *in_prev,
                            const float *in_cur, const float *in_next, float *out);
/* The calling thread's share of slfm_conv3d_plane_team, without its closing barrier: the output is
 * complete only once every thread of the team has called it and passed a barrier. For streaming passes
 * that run several independent stages between two barriers (recon/serenet.c). pairs: NULL, or a bf16
 * pair plane (recon/conv3d_bf16.h, L->cout channels, geometry g) that receives the same output rounded,
 * each position by the thread that computed it (needs the bf16 kernels; L->cout must be even or 1). */
void slfm_conv3d_plane_share(const slfm_conv3d_layer *L, const slfm_plane_geom *g, const float *in_prev,
                             const float *in_cur, const float *in_next, float *out, uint32_t *pairs);

/* Whole volumes, plain layout: in [cin][D][H][W] -> out [cout][D][H][W]. Uses the fast kernels through
 * padded scratch planes (about 3 * cin + cout padded planes). Fails only if memory is short. */
int slfm_conv3d_forward(float *out, const float *in, const float *weight, const float *bias, int cin,
                        int cout, int D, int H, int W, float slope);

/* The definition, in plain loops with double accumulators: the reference the tests compare against. */
void slfm_conv3d_forward_naive(float *out, const float *in, const float *weight, const float *bias, int cin,
                               int cout, int D, int H, int W, float slope);

/* Multiply-adds of one layer: 27 * cin * cout * D * H * W. */
static inline double slfm_conv3d_macs(int cin, int cout, int D, int H, int W)
{
    return 27.0 * cin * cout * (double)D * H * W;
}

#endif
