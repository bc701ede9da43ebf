#include "recon/serenet_backward.h"

#include "recon/conv3d_backward.h"
#include "recon/error.h"
#include "recon/resample.h"

#include <string.h>

size_t slfm_serenet_backward_scratch(const slfm_serenet_acts *a)
{
    size_t most = 0;
    for (int s = SLFM_SERENET_STAGE_CONV1; s < SLFM_SERENET_STAGES; s++) {
        const size_t n = (size_t)a->channels[s] * a->ndepths * a->height[s] * a->width[s];
        if (n > most)
            most = n;
    }
    return most;
}

static const float *stage(const slfm_serenet_acts *a, int s) { return a->mem + a->offset[s]; }

/* Adjoint of a resize from stage `from` (its size) to stage `to` over channels * D planes. */
static int resize_adjoint(const slfm_serenet_acts *a, int from, int to, const float *g_to, float *g_from)
{
    slfm_resize_plan p;
    if (slfm_resize_plan_init(&p, a->height[from], a->width[from], a->height[to], a->width[to]) != 0)
        return -1;
    const int rc = slfm_resize_adjoint(&p, g_to, a->channels[from] * a->ndepths, g_from);
    slfm_resize_plan_free(&p);
    return rc;
}

int slfm_serenet_backward(const slfm_serenet *net, const slfm_serenet_acts *a, const float *dout,
                          const float *dconv9, float *grad, float *s0, float *s1)
{
    const int D = a->ndepths, last = SLFM_SERENET_STAGE_CONV1 + 8;
    const size_t n9 = (size_t)D * a->height[last] * a->width[last];
    float *g = s0, *other = s1;
    if (dout) {
        if (resize_adjoint(a, last, SLFM_SERENET_STAGE_OUTPUT, dout, g) != 0)
            return -1;
    } else {
        memset(g, 0, sizeof(float) * n9);
    }
    if (dconv9)
        for (size_t i = 0; i < n9; i++)
            g[i] += dconv9[i];
    for (int i = SLFM_SERENET_CONVS - 1; i >= 0; i--) {
        const int s = SLFM_SERENET_STAGE_CONV1 + i;
        const int in_stage = i == 0   ? SLFM_SERENET_STAGE_INPUT
                             : i == 4 ? SLFM_SERENET_STAGE_UP1
                             : i == 6 ? SLFM_SERENET_STAGE_UP2
                                      : s - 1;
        float *din = i > 0 ? other : NULL;
        if (slfm_conv3d_backward(stage(a, in_stage), stage(a, s), g, net->params + net->offset[2 * i], net->cin[i],
                                 net->cout[i], D, a->height[s], a->width[s], net->slope, grad + net->offset[2 * i],
                                 grad + net->offset[2 * i + 1], din) != 0)
            return slfm_error_prefix("serenet backward: %s", slfm_serenet_tensor_name(2 * i));
        if (i == 0)
            break;
        /* din is the gradient wrt this conv's input; through an upsampling it goes back to the conv before. */
        float *t = g;
        g = other;
        other = t;
        if (i == 4 || i == 6) {
            const int from = i == 4 ? SLFM_SERENET_STAGE_CONV1 + 3 : SLFM_SERENET_STAGE_CONV1 + 5;
            if (resize_adjoint(a, from, in_stage, g, other) != 0)
                return -1;
            t = g;
            g = other;
            other = t;
        }
    }
    return 0;
}
