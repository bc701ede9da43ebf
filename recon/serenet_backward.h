/* Backward pass of the SeReNet network over the activations of slfm_serenet_forward_plain (llm.c style:
 * one flat activation buffer in, one flat gradient buffer out, in the layout of net->params).
 *
 * Chain, from the output back: final bilinear resize (its exact adjoint, recon/resample.h), conv 9 ...
 * conv 1 (recon/conv3d_backward.h, LeakyReLU fused), the two x2 upsamplings (adjoints). The depth
 * decomposition is not differentiated (its input is data), nor is the first layer's input gradient
 * computed. Deterministic: bitwise independent of the thread count.
 */
#ifndef SLFM_RECON_SERENET_BACKWARD_H
#define SLFM_RECON_SERENET_BACKWARD_H

#include "recon/serenet.h"

#include <stddef.h>

/* Floats of each of the two scratch buffers slfm_serenet_backward needs for these activations (the
 * largest stage's gradient). */
size_t slfm_serenet_backward_scratch(const slfm_serenet_acts *acts);

/* dout: dL/d(output) [D][oh][ow] (may be NULL: zero); dconv9: an extra dL/d(conv 9's output)
 * [D][4h][4w] added before the resize adjoint's result is propagated (the non-negativity penalty acts on
 * it; NULL: none). grad [net->num_params] is accumulated into (+=). scratch: two buffers of
 * slfm_serenet_backward_scratch(acts) floats. */
int slfm_serenet_backward(const slfm_serenet *net, const slfm_serenet_acts *acts, const float *dout,
                          const float *dconv9, float *grad, float *scratch0, float *scratch1);

#endif
