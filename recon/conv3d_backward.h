/* Backward pass of the fused 3x3x3 convolution + LeakyReLU layer of recon/conv3d.h, over plain
 * [c][D][H][W] volumes (llm.c style): what the SeReNet trainer runs for every layer.
 *
 * Forward: z = conv(in, weight) + bias, out = act(z) with act(v) = v (v > 0), slope * v (else).
 * Given dout = dL/dout:
 *     dz      = dout * (out > 0 ? 1 : slope)          (slope > 0, so out's sign is z's; PyTorch's choice
 *                                                      of the slope at z = 0 too)
 *     dbias  += sum over D, H, W of dz
 *     dweight[co][ci][kd][ky][kx] += sum_{d,y,x} dz[co][d][y][x] * in[ci][d+kd-1][y+ky-1][x+kx-1]
 *     din     = conv with the transposed, flipped kernel: sum_{co,k} w[co][ci][k] dz[co][. - k + 1]
 * (samples outside the volume are 0).
 *
 * Kernels: the input gradient runs the forward plane kernels of recon/conv3d.h on a transposed layer;
 * the weight gradient has its own register-blocked tiles (recon/conv3d_wgrad.inc: 3 output channels x
 * 9 taps of one input channel per AVX-512 tile), OpenMP over (input channel, output-channel block) tasks
 * one depth plane at a time. Every weight is summed by one task, over depths in order, in double:
 * results are bitwise independent of the thread count (no atomics, no thread-dependent reductions).
 */
#ifndef SLFM_RECON_CONV3D_BACKWARD_H
#define SLFM_RECON_CONV3D_BACKWARD_H

/* in [cin][D][H][W], out [cout][D][H][W] (the layer's activated output; may be NULL when slope == 1),
 * dout [cout][D][H][W], weight [cout][cin][3][3][3].
 * dweight [cout][cin][27] and dbias [cout] are accumulated into (+=); din [cin][D][H][W] is overwritten
 * (NULL: not computed, e.g. for the first layer whose input is data). Fails only if memory is short. */
int slfm_conv3d_backward(const float *in, const float *out, const float *dout, const float *weight, int cin,
                         int cout, int D, int H, int W, float slope, float *dweight, float *dbias, float *din);

/* The definition in plain loops with double accumulators: the reference tests compare against. Same
 * accumulate / overwrite contract. */
void slfm_conv3d_backward_naive(const float *in, const float *out, const float *dout, const float *weight,
                                int cin, int cout, int D, int H, int W, float slope, float *dweight,
                                float *dbias, float *din);

#endif
