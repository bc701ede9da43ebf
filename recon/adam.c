#include "recon/adam.h"

#include "recon/array_util.h"
#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int slfm_adam_init(slfm_adam *a, size_t n, double lr, double beta1, double beta2, double eps)
{
    memset(a, 0, sizeof *a);
    if (!(lr > 0) || !isfinite(lr))
        return slfm_fail("adam: learning rate %g must be positive", lr);
    if (!(beta1 >= 0 && beta1 < 1) || !(beta2 >= 0 && beta2 < 1))
        return slfm_fail("adam: betas (%g, %g) must lie in [0, 1)", beta1, beta2);
    if (!(eps > 0))
        return slfm_fail("adam: eps %g must be positive", eps);
    a->m = calloc(n ? n : 1, sizeof(float));
    a->v = calloc(n ? n : 1, sizeof(float));
    if (!a->m || !a->v) {
        slfm_adam_free(a);
        return slfm_fail("adam: out of memory for %zu parameters", n);
    }
    a->n = n;
    a->lr = lr;
    a->beta1 = beta1;
    a->beta2 = beta2;
    a->eps = eps;
    return 0;
}

void slfm_adam_free(slfm_adam *a)
{
    free(a->m);
    free(a->v);
    memset(a, 0, sizeof *a);
}

int slfm_adam_step(slfm_adam *a, float *params, const float *grad)
{
    long long bad = slfm_find_nonfinite(grad, a->n);
    if (bad >= 0)
        return slfm_fail("adam: gradient %lld is not finite (step %lld skipped)", bad, a->t + 1);
    a->t++;
    const float b1 = (float)a->beta1, b2 = (float)a->beta2;
    const float one_b1 = (float)(1 - a->beta1), one_b2 = (float)(1 - a->beta2);
    const double bc1 = 1 - pow(a->beta1, (double)a->t), bc2 = 1 - pow(a->beta2, (double)a->t);
    const float step_size = (float)(a->lr / bc1);
    const float bc2_sqrt = (float)sqrt(bc2);
    const float eps = (float)a->eps;
    for (size_t i = 0; i < a->n; i++) {
        const float g = grad[i];
        a->m[i] = a->m[i] * b1 + one_b1 * g;
        a->v[i] = a->v[i] * b2 + one_b2 * g * g;
        const float denom = sqrtf(a->v[i]) / bc2_sqrt + eps;
        params[i] -= step_size * (a->m[i] / denom);
    }
    return 0;
}

double slfm_lr_cosine(double lr, double lr_final, long long step, long long total)
{
    double f = (double)step / (double)total;
    if (f > 1)
        f = 1;
    return lr_final + 0.5 * (lr - lr_final) * (1 + cos(M_PI * f));
}
