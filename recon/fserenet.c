/* F-SeReNet's axial head: forward and backward over plain volumes (recon/fserenet.h). */
#include "recon/fserenet.h"

#include "recon/conv3d.h"
#include "recon/conv3d_backward.h"
#include "recon/depth_decompose.h"
#include "recon/error.h"
#include "recon/resample.h"
#include "recon/rng.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

static const int head_cin[SLFM_FSERENET_CONVS] = {8, 8, 16, 32, 16, 8};
static const int head_cout[SLFM_FSERENET_CONVS] = {8, 16, 16, 8, 8, 1};

const char *slfm_fserenet_tensor_name(int t)
{
    static const char *const names[SLFM_FSERENET_TENSORS] = {
        "axial.0.weight", "axial.0.bias", "axial.1.weight", "axial.1.bias", "axial.2.weight", "axial.2.bias",
        "axial.3.weight", "axial.3.bias", "axial.4.weight", "axial.4.bias", "axial.5.weight", "axial.5.bias"};
    return t >= 0 && t < SLFM_FSERENET_TENSORS ? names[t] : NULL;
}

int slfm_fserenet_head_init(slfm_fserenet_head *h, float slope, unsigned long long seed)
{
    memset(h, 0, sizeof *h);
    h->slope = slope;
    for (int i = 0; i < SLFM_FSERENET_CONVS; i++) {
        h->cin[i] = head_cin[i];
        h->cout[i] = head_cout[i];
        h->offset[2 * i] = h->num_params;
        h->num_params += (size_t)h->cout[i] * h->cin[i] * 27;
        h->offset[2 * i + 1] = h->num_params;
        h->num_params += (size_t)h->cout[i];
    }
    h->params = malloc(sizeof(float) * h->num_params);
    if (!h->params)
        return slfm_fail("fserenet: out of memory");
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int i = 0; i < SLFM_FSERENET_CONVS; i++) {
        const double bound = 1.0 / sqrt(27.0 * h->cin[i]);
        const size_t n = (size_t)h->cout[i] * h->cin[i] * 27 + (size_t)h->cout[i];
        for (size_t k = 0; k < n; k++)
            h->params[h->offset[2 * i] + k] = (float)slfm_rng_range(&r, -bound, bound);
    }
    return 0;
}

void slfm_fserenet_head_free(slfm_fserenet_head *h)
{
    free(h->params);
    memset(h, 0, sizeof *h);
}

static int round4(int n) { return (n + 3) / 4 * 4; }

int slfm_fserenet_acts_alloc(slfm_fserenet_acts *a, const slfm_serenet *base, int ndepths, int h, int w)
{
    memset(a, 0, sizeof *a);
    if (base->cout[SLFM_FSERENET_BASE_CONVS - 1] != head_cin[0])
        return slfm_fail("fserenet: the base's conv %d has %d channels, the head needs %d", SLFM_FSERENET_BASE_CONVS,
                         base->cout[SLFM_FSERENET_BASE_CONVS - 1], head_cin[0]);
    if (slfm_serenet_acts_alloc(&a->base, base, ndepths, h, w) != 0)
        return -1;
    const int s6 = SLFM_SERENET_STAGE_CONV1 + SLFM_FSERENET_BASE_CONVS - 1;
    a->D = ndepths;
    a->h2 = a->base.height[s6];
    a->w2 = a->base.width[s6];
    a->Dp = round4(a->D);
    a->Hp = round4(a->h2);
    a->Wp = round4(a->w2);
    a->oh = a->base.height[SLFM_SERENET_STAGE_OUTPUT];
    a->ow = a->base.width[SLFM_SERENET_STAGE_OUTPUT];
    const size_t v1 = (size_t)a->Dp * a->Hp * a->Wp, v2 = v1 / 8, v4 = v2 / 8;
    const size_t sizes[] = {8 * v1, 16 * v1, 8 * v2, 32 * v2, 16 * v4, 16 * v4, 8 * v2, 8 * v1, v1,
                            (size_t)a->D * a->oh * a->ow};
    float **ptrs[] = {&a->x0, &a->c1, &a->p1, &a->c2, &a->p2, &a->bt, &a->d2, &a->d1, &a->f, &a->out};
    for (size_t k = 0; k < sizeof sizes / sizeof *sizes; k++)
        a->num += sizes[k];
    a->mem = calloc(a->num, sizeof(float));
    a->i1 = malloc(sizeof(int) * 8 * v2);
    a->i2 = malloc(sizeof(int) * 16 * v4);
    if (!a->mem || !a->i1 || !a->i2) {
        slfm_fserenet_acts_free(a);
        return slfm_fail("fserenet: out of memory for %zu activations", (size_t)8 * v1 * 12);
    }
    size_t off = 0;
    for (size_t k = 0; k < sizeof sizes / sizeof *sizes; k++) {
        *ptrs[k] = a->mem + off;
        off += sizes[k];
    }
    return 0;
}

void slfm_fserenet_acts_free(slfm_fserenet_acts *a)
{
    slfm_serenet_acts_free(&a->base);
    free(a->mem);
    free(a->i1);
    free(a->i2);
    memset(a, 0, sizeof *a);
}

/* 2x2x2 max pool, stride 2: in [C][D][H][W] (all even) -> out [C][D/2][H/2][W/2], idx the flat input
 * index of each maximum (the first in d, y, x order on ties, as PyTorch). */
static void maxpool2(const float *in, int C, int D, int H, int W, float *out, int *idx)
{
    const int d2 = D / 2, h2 = H / 2, w2 = W / 2;
#pragma omp parallel for collapse(2) schedule(static)
    for (int c = 0; c < C; c++)
        for (int z = 0; z < d2; z++)
            for (int y = 0; y < h2; y++)
                for (int x = 0; x < w2; x++) {
                    float best = -INFINITY;
                    int bi = 0;
                    for (int dz = 0; dz < 2; dz++)
                        for (int dy = 0; dy < 2; dy++)
                            for (int dx = 0; dx < 2; dx++) {
                                const int i = ((c * D + 2 * z + dz) * H + 2 * y + dy) * W + 2 * x + dx;
                                if (in[i] > best || (dz | dy | dx) == 0)
                                    best = in[i], bi = i;
                            }
                    const size_t o = (((size_t)c * d2 + z) * h2 + y) * w2 + x;
                    out[o] = best;
                    idx[o] = bi;
                }
}

/* din[idx[o]] += dout[o] (each input position is the maximum of at most one window: no races). */
static void maxpool2_backward(const float *dout, const int *idx, size_t n, float *din)
{
#pragma omp parallel for schedule(static)
    for (size_t o = 0; o < n; o++)
        din[idx[o]] += dout[o];
}

/* Linear x2 along D of [C][D][P] planes (P = H * W): out [C][2D][P]. */
static void up2_depth(const slfm_linear_axis *ax, const float *in, int C, int D, size_t P, float *out)
{
#pragma omp parallel for collapse(2) schedule(static)
    for (int c = 0; c < C; c++)
        for (int o = 0; o < 2 * D; o++) {
            const float *a = in + ((size_t)c * D + ax->i0[o]) * P, *b = in + ((size_t)c * D + ax->i1[o]) * P;
            float *y = out + ((size_t)c * 2 * D + o) * P;
            const float w0 = ax->w0[o], w1 = ax->w1[o];
            for (size_t p = 0; p < P; p++)
                y[p] = w0 * a[p] + w1 * b[p];
        }
}

/* Its adjoint: din [C][D][P] = A^T dout (overwritten); every input plane gathers its outputs in order. */
static void up2_depth_adjoint(const slfm_linear_axis *ax, const float *dout, int C, int D, size_t P, float *din)
{
#pragma omp parallel for collapse(2) schedule(static)
    for (int c = 0; c < C; c++)
        for (int z = 0; z < D; z++) {
            float *y = din + ((size_t)c * D + z) * P;
            memset(y, 0, sizeof(float) * P);
            for (int o = 0; o < 2 * D; o++) {
                const float *g = dout + ((size_t)c * 2 * D + o) * P;
                float w = 0;
                if (ax->i0[o] == z)
                    w += ax->w0[o];
                if (ax->i1[o] == z)
                    w += ax->w1[o];
                if (w != 0)
                    for (size_t p = 0; p < P; p++)
                        y[p] += w * g[p];
            }
        }
}

/* Trilinear x2 of in [C][D][H][W] into out [C][2D][2H][2W]: H and W per plane, then D. tmp holds
 * C * D * 4HW floats. */
static int up2(const float *in, int C, int D, int H, int W, float *out, float *tmp)
{
    slfm_resize_plan p;
    slfm_linear_axis ax;
    if (slfm_resize_plan_init(&p, H, W, 2 * H, 2 * W) != 0)
        return -1;
    if (slfm_linear_axis_init(&ax, D, 2 * D, 0) != 0) {
        slfm_resize_plan_free(&p);
        return -1;
    }
    slfm_resize_forward(&p, in, C * D, tmp);
    up2_depth(&ax, tmp, C, D, (size_t)4 * H * W, out);
    slfm_resize_plan_free(&p);
    slfm_linear_axis_free(&ax);
    return 0;
}

static int up2_adjoint(const float *dout, int C, int D, int H, int W, float *din, float *tmp)
{
    slfm_resize_plan p;
    slfm_linear_axis ax;
    if (slfm_resize_plan_init(&p, H, W, 2 * H, 2 * W) != 0)
        return -1;
    if (slfm_linear_axis_init(&ax, D, 2 * D, 0) != 0) {
        slfm_resize_plan_free(&p);
        return -1;
    }
    up2_depth_adjoint(&ax, dout, C, D, (size_t)4 * H * W, tmp);
    const int rc = slfm_resize_adjoint(&p, tmp, C * D, din);
    slfm_resize_plan_free(&p);
    slfm_linear_axis_free(&ax);
    return rc;
}

static const float *W_(const slfm_fserenet_head *h, int i) { return h->params + h->offset[2 * i]; }
static const float *B_(const slfm_fserenet_head *h, int i) { return h->params + h->offset[2 * i + 1]; }

int slfm_fserenet_forward(const slfm_serenet *base, const slfm_fserenet_head *head, slfm_fserenet_acts *a,
                          const float *views, const float *shift)
{
    slfm_serenet_acts *b = &a->base;
    const int D = a->D, h = b->height[0], w = b->width[0];
    /* SeReNet up to conv 6 (as slfm_serenet_forward_plain, stopping there). */
    float *x = b->mem + b->offset[SLFM_SERENET_STAGE_INPUT];
    slfm_depth_decompose(views, base->nviews, h, w, shift, D, x);
    for (int i = 0; i < SLFM_FSERENET_BASE_CONVS; i++) {
        const int s = SLFM_SERENET_STAGE_CONV1 + i;
        float *y = b->mem + b->offset[s];
        if (slfm_conv3d_forward(y, x, base->params + base->offset[2 * i], base->params + base->offset[2 * i + 1],
                                base->cin[i], base->cout[i], D, b->height[s], b->width[s], base->slope) != 0)
            return -1;
        x = y;
        if (i == 3) {
            const int u = SLFM_SERENET_STAGE_UP1;
            slfm_resize_plan p;
            if (slfm_resize_plan_init(&p, b->height[s], b->width[s], b->height[u], b->width[u]) != 0)
                return -1;
            float *z = b->mem + b->offset[u];
            slfm_resize_forward(&p, x, b->channels[s] * D, z);
            slfm_resize_plan_free(&p);
            x = z;
        }
    }
    /* Pad into x0 (the padding stays zero: only the interior is ever written). */
    const int Dp = a->Dp, Hp = a->Hp, Wp = a->Wp, h2 = a->h2, w2 = a->w2;
    for (int c = 0; c < 8; c++)
        for (int d = 0; d < D; d++)
            for (int y = 0; y < h2; y++)
                memcpy(a->x0 + (((size_t)c * Dp + d) * Hp + y) * Wp, x + (((size_t)c * D + d) * h2 + y) * w2,
                       sizeof(float) * (size_t)w2);
    const size_t v1 = (size_t)Dp * Hp * Wp, v2 = v1 / 8;
    const float s = head->slope;
    float *e1 = a->c1 + 8 * v1, *e2 = a->c2 + 16 * v2;
    /* Encoder. */
    if (slfm_conv3d_forward(e1, a->x0, W_(head, 0), B_(head, 0), 8, 8, Dp, Hp, Wp, s) != 0)
        return -1;
    maxpool2(e1, 8, Dp, Hp, Wp, a->p1, a->i1);
    if (slfm_conv3d_forward(e2, a->p1, W_(head, 1), B_(head, 1), 8, 16, Dp / 2, Hp / 2, Wp / 2, s) != 0)
        return -1;
    maxpool2(e2, 16, Dp / 2, Hp / 2, Wp / 2, a->p2, a->i2);
    if (slfm_conv3d_forward(a->bt, a->p2, W_(head, 2), B_(head, 2), 16, 16, Dp / 4, Hp / 4, Wp / 4, s) != 0)
        return -1;
    /* Decoder: the upsampled tensors go straight into the first halves of the concatenations. Scratch:
     * the upsamplings' H-W pass (at most 8 channels x Dp/2 x Hp x Wp = 4 v1) and the crop (< v1). */
    float *scratch = malloc(sizeof(float) * 4 * v1);
    if (!scratch)
        return slfm_fail("fserenet: out of memory");
    int rc = up2(a->bt, 16, Dp / 4, Hp / 4, Wp / 4, a->c2, scratch);
    if (rc == 0)
        rc = slfm_conv3d_forward(a->d2, a->c2, W_(head, 3), B_(head, 3), 32, 8, Dp / 2, Hp / 2, Wp / 2, s);
    if (rc == 0)
        rc = up2(a->d2, 8, Dp / 2, Hp / 2, Wp / 2, a->c1, scratch);
    if (rc == 0)
        rc = slfm_conv3d_forward(a->d1, a->c1, W_(head, 4), B_(head, 4), 16, 8, Dp, Hp, Wp, s);
    if (rc == 0)
        rc = slfm_conv3d_forward(a->f, a->d1, W_(head, 5), B_(head, 5), 8, 1, Dp, Hp, Wp, s);
    /* Crop and resize. */
    if (rc == 0) {
        for (int d = 0; d < D; d++)
            for (int y = 0; y < h2; y++)
                memcpy(scratch + ((size_t)d * h2 + y) * w2, a->f + ((size_t)d * Hp + y) * Wp, sizeof(float) * (size_t)w2);
        slfm_resize_plan p;
        rc = slfm_resize_plan_init(&p, h2, w2, a->oh, a->ow);
        if (rc == 0) {
            slfm_resize_forward(&p, scratch, D, a->out);
            slfm_resize_plan_free(&p);
        }
    }
    free(scratch);
    return rc;
}

int slfm_fserenet_backward(const slfm_fserenet_head *head, const slfm_fserenet_acts *a, const float *dout,
                           float *grad)
{
    const int D = a->D, Dp = a->Dp, Hp = a->Hp, Wp = a->Wp, h2 = a->h2, w2 = a->w2;
    const size_t v1 = (size_t)Dp * Hp * Wp, v2 = v1 / 8, v4 = v2 / 8;
    const float s = head->slope;
    /* Gradient buffers: g_a (16 v1), g_b (16 v1), g_e1 (8 v1), g_e2 (16 v2), scratch (4 v1). */
    float *mem = calloc((size_t)48 * v1 + 16 * v2, sizeof(float));
    if (!mem)
        return slfm_fail("fserenet: out of memory for the backward pass");
    float *ga = mem, *gb = mem + 16 * v1, *ge1 = mem + 32 * v1, *ge2 = mem + 40 * v1, *scratch = ge2 + 16 * v2;
    float *gw[SLFM_FSERENET_CONVS], *gbias[SLFM_FSERENET_CONVS];
    for (int i = 0; i < SLFM_FSERENET_CONVS; i++) {
        gw[i] = grad + head->offset[2 * i];
        gbias[i] = grad + head->offset[2 * i + 1];
    }
    const float *e1 = a->c1 + 8 * v1, *e2 = a->c2 + 16 * v2;
    int rc = 0;
    /* Resize adjoint into the cropped plane stack, then into df (zero on the padding). */
    slfm_resize_plan p;
    rc = slfm_resize_plan_init(&p, h2, w2, a->oh, a->ow);
    if (rc == 0) {
        rc = slfm_resize_adjoint(&p, dout, D, scratch);
        slfm_resize_plan_free(&p);
    }
    float *df = gb; /* [1][Dp][Hp][Wp], zero */
    if (rc == 0)
        for (int d = 0; d < D; d++)
            for (int y = 0; y < h2; y++)
                memcpy(df + ((size_t)d * Hp + y) * Wp, scratch + ((size_t)d * h2 + y) * w2, sizeof(float) * (size_t)w2);
    /* f = conv(d1): dd1 -> ga [8 v1]. */
    if (rc == 0)
        rc = slfm_conv3d_backward(a->d1, a->f, df, W_(head, 5), 8, 1, Dp, Hp, Wp, s, gw[5], gbias[5], ga);
    /* d1 = conv(c1): dc1 -> gb [16 v1] = [d up(d2) | d e1]. */
    if (rc == 0)
        rc = slfm_conv3d_backward(a->c1, a->d1, ga, W_(head, 4), 16, 8, Dp, Hp, Wp, s, gw[4], gbias[4], gb);
    if (rc == 0) {
        memcpy(ge1, gb + 8 * v1, sizeof(float) * 8 * v1);
        rc = up2_adjoint(gb, 8, Dp / 2, Hp / 2, Wp / 2, ga, scratch); /* dd2 -> ga [8 v2] */
    }
    /* d2 = conv(c2): dc2 -> gb [32 v2] = [d up(bt) | d e2]. */
    if (rc == 0)
        rc = slfm_conv3d_backward(a->c2, a->d2, ga, W_(head, 3), 32, 8, Dp / 2, Hp / 2, Wp / 2, s, gw[3], gbias[3], gb);
    if (rc == 0) {
        memcpy(ge2, gb + 16 * v2, sizeof(float) * 16 * v2);
        rc = up2_adjoint(gb, 16, Dp / 4, Hp / 4, Wp / 4, ga, scratch); /* dbt -> ga [16 v4] */
    }
    /* bt = conv(p2): dp2 -> gb [16 v4]; the pool routes it into e2's gradient. */
    if (rc == 0)
        rc = slfm_conv3d_backward(a->p2, a->bt, ga, W_(head, 2), 16, 16, Dp / 4, Hp / 4, Wp / 4, s, gw[2], gbias[2], gb);
    if (rc == 0) {
        maxpool2_backward(gb, a->i2, 16 * v4, ge2);
        rc = slfm_conv3d_backward(a->p1, e2, ge2, W_(head, 1), 8, 16, Dp / 2, Hp / 2, Wp / 2, s, gw[1], gbias[1], gb);
    }
    if (rc == 0) {
        maxpool2_backward(gb, a->i1, 8 * v2, ge1);
        rc = slfm_conv3d_backward(a->x0, e1, ge1, W_(head, 0), 8, 8, Dp, Hp, Wp, s, gw[0], gbias[0], NULL);
    }
    free(mem);
    return rc;
}
