#include "recon/resample.h"

#include "recon/error.h"

#include <omp.h>
#include <stdlib.h>
#include <string.h>

int slfm_linear_axis_init(slfm_linear_axis *a, int n_in, int n_out, double scale)
{
    memset(a, 0, sizeof *a);
    if (n_in < 1 || n_out < 1)
        return slfm_fail("resample: sizes %d -> %d must be positive", n_in, n_out);
    a->n_in = n_in;
    a->n_out = n_out;
    a->i0 = malloc(sizeof(int) * (size_t)n_out);
    a->i1 = malloc(sizeof(int) * (size_t)n_out);
    a->w0 = malloc(sizeof(float) * (size_t)n_out);
    a->w1 = malloc(sizeof(float) * (size_t)n_out);
    if (!a->i0 || !a->i1 || !a->w0 || !a->w1) {
        slfm_linear_axis_free(a);
        return slfm_fail("resample: out of memory");
    }
    /* As PyTorch 1.13 does for float tensors (checked against it in tests/py/test_resample_torch.py):
     * the scale in float, the source coordinate and its fractional part in double (its
     * "dst_index + 0.5" promotes), the two weights rounded to float. */
    const float s = scale > 0 ? (float)scale : (float)n_in / (float)n_out;
    for (int i = 0; i < n_out; i++) {
        double src = (double)s * (i + 0.5) - 0.5;
        if (src < 0)
            src = 0;
        int i0 = (int)src;
        if (i0 > n_in - 1)
            i0 = n_in - 1;
        int i1 = i0 < n_in - 1 ? i0 + 1 : i0;
        double l1 = src - i0;
        if (l1 > 1)
            l1 = 1;
        a->i0[i] = i0;
        a->i1[i] = i1;
        a->w1[i] = (float)l1;
        a->w0[i] = (float)(1.0 - l1);
    }
    return 0;
}

void slfm_linear_axis_free(slfm_linear_axis *a)
{
    free(a->i0);
    free(a->i1);
    free(a->w0);
    free(a->w1);
    memset(a, 0, sizeof *a);
}

int slfm_resize_plan_init(slfm_resize_plan *p, int in_h, int in_w, int out_h, int out_w)
{
    memset(p, 0, sizeof *p);
    p->in_h = in_h;
    p->in_w = in_w;
    p->out_h = out_h;
    p->out_w = out_w;
    if (slfm_linear_axis_init(&p->y, in_h, out_h, 0) != 0)
        return -1;
    if (slfm_linear_axis_init(&p->x, in_w, out_w, 0) != 0) {
        slfm_linear_axis_free(&p->y);
        return -1;
    }
    return 0;
}

void slfm_resize_plan_free(slfm_resize_plan *p)
{
    slfm_linear_axis_free(&p->y);
    slfm_linear_axis_free(&p->x);
}

void slfm_resize_forward(const slfm_resize_plan *p, const float *in, int channels, float *out)
{
    const int ih = p->in_h, iw = p->in_w, oh = p->out_h, ow = p->out_w;
    const slfm_linear_axis *ay = &p->y, *ax = &p->x;
#pragma omp parallel for collapse(2) schedule(static)
    for (int c = 0; c < channels; c++) {
        for (int y = 0; y < oh; y++) {
            const float *r0 = in + ((size_t)c * ih + ay->i0[y]) * iw;
            const float *r1 = in + ((size_t)c * ih + ay->i1[y]) * iw;
            const float wy0 = ay->w0[y], wy1 = ay->w1[y];
            float *o = out + ((size_t)c * oh + y) * ow;
            for (int x = 0; x < ow; x++) {
                const int x0 = ax->i0[x], x1 = ax->i1[x];
                /* Same association order as PyTorch: h0 * (w0 * a + w1 * b) + h1 * (w0 * c + w1 * d). */
                o[x] = wy0 * (ax->w0[x] * r0[x0] + ax->w1[x] * r0[x1]) +
                       wy1 * (ax->w0[x] * r1[x0] + ax->w1[x] * r1[x1]);
            }
        }
    }
}

void slfm_resize_adjoint_plane(const slfm_resize_plan *p, const float *out_grad, float *in_grad, float *row)
{
    const int ih = p->in_h, iw = p->in_w, oh = p->out_h, ow = p->out_w;
    const slfm_linear_axis *ay = &p->y, *ax = &p->x;
    /* First the x adjoint of each output row into the row buffer, then the y adjoint scatters whole rows. */
    memset(in_grad, 0, sizeof(float) * (size_t)ih * iw);
    for (int y = 0; y < oh; y++) {
        const float *o = out_grad + (size_t)y * ow;
        memset(row, 0, sizeof(float) * (size_t)iw);
        for (int x = 0; x < ow; x++) {
            row[ax->i0[x]] += ax->w0[x] * o[x];
            row[ax->i1[x]] += ax->w1[x] * o[x];
        }
        float *g0 = in_grad + (size_t)ay->i0[y] * iw, *g1 = in_grad + (size_t)ay->i1[y] * iw;
        const float wy0 = ay->w0[y], wy1 = ay->w1[y];
        for (int x = 0; x < iw; x++) {
            g0[x] += wy0 * row[x];
            g1[x] += wy1 * row[x];
        }
    }
}

int slfm_resize_adjoint(const slfm_resize_plan *p, const float *out_grad, int channels, float *in_grad)
{
    const int ih = p->in_h, iw = p->in_w, oh = p->out_h, ow = p->out_w;
    /* Scatter per channel (channels are independent, so no races), one row buffer per thread. */
    const int threads = omp_get_max_threads();
    float *rows = malloc(sizeof(float) * (size_t)iw * (size_t)threads);
    if (!rows)
        return slfm_fail("resample: out of memory for the adjoint's row buffers");
#pragma omp parallel num_threads(threads)
    {
        float *row = rows + (size_t)omp_get_thread_num() * iw;
#pragma omp for schedule(static)
        for (int c = 0; c < channels; c++)
            slfm_resize_adjoint_plane(p, out_grad + (size_t)c * oh * ow, in_grad + (size_t)c * ih * iw, row);
    }
    free(rows);
    return 0;
}
