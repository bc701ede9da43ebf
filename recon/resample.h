/* Linear resampling with PyTorch's semantics (interpolate(mode='bilinear'/'trilinear',
 * align_corners=False)): output sample i reads the input at src = scale * (i + 0.5) - 0.5, clamped
 * below at 0, between floor(src) and the next sample (clamped at the last), with scale = n_in / n_out
 * (or 1 / scale_factor when PyTorch is given a factor: the same for the x2 upsampling SeReNet uses).
 *
 * A plan precomputes both axes once; forward and adjoint run over [channels][h][w] stacks, in parallel
 * over channels and rows. The adjoint is exact: <R x, y> = <x, R^T y>.
 */
#ifndef SLFM_RECON_RESAMPLE_H
#define SLFM_RECON_RESAMPLE_H

typedef struct {
    int n_in, n_out;
    int *i0, *i1;       /* [n_out] source indices */
    float *w0, *w1;     /* [n_out] weights, w0 + w1 = 1 */
} slfm_linear_axis;

typedef struct {
    int in_h, in_w, out_h, out_w;
    slfm_linear_axis y, x;
} slfm_resize_plan;

/* scale <= 0: n_in / n_out. */
int slfm_linear_axis_init(slfm_linear_axis *a, int n_in, int n_out, double scale);
void slfm_linear_axis_free(slfm_linear_axis *a);

int slfm_resize_plan_init(slfm_resize_plan *p, int in_h, int in_w, int out_h, int out_w);
void slfm_resize_plan_free(slfm_resize_plan *p);

/* out[c][out_h][out_w] = bilinear resize of in[c][in_h][in_w]. */
void slfm_resize_forward(const slfm_resize_plan *p, const float *in, int channels, float *out);

/* in_grad[c][in_h][in_w] = R^T out_grad (overwritten). Fails only if scratch memory is unavailable. */
int slfm_resize_adjoint(const slfm_resize_plan *p, const float *out_grad, int channels, float *in_grad);

/* The same for one channel on the calling thread, with the caller's scratch row (in_w floats): no
 * allocation, for callers that run many small adjoints inside their own parallel loops (the projector). */
void slfm_resize_adjoint_plane(const slfm_resize_plan *p, const float *out_grad, float *in_grad, float *row);

#endif
