/* F-SeReNet's fine-tuning loss (slfm_fserenet_loss): the value against the Poisson NLL written out
 * (lgamma), the gradient against central finite differences of the value wherever lambda > 0, and at the
 * clamp: an empty voxel at or below background gets no push (the old +1 there drove fine-tunes to an
 * all-background volume), a lit one is pushed up in proportion to its brightness; non-finite inputs are
 * refused naming the voxel. */
#include "recon/error.h"
#include "recon/fserenet.h"
#include "recon/nll_mpg.h"
#include "tests/check.h"

#include <math.h>
#include <string.h>

static double loss_of(const float *out, const float *gt, size_t n, double gain)
{
    float d[64];
    double l = NAN;
    CHECK(slfm_fserenet_loss(out, gt, n, gain, d, &l) == 0);
    return l;
}

int main(void)
{
    enum { N = 8 };
    const double gain = 100, eps = SLFM_NLL_LAMBDA_EPS;
    /* lambda = 100 out: 0.5 .. 300 photo-electrons against truths 0 .. 400, and the clamp. */
    float out[N] = {0.005f, 0.3f, 1.2f, 3.0f, 0.02f, -0.4f, -0.4f, 0.0f};
    float gt[N] = {0.0f, 25.0f, 118.0f, 400.0f, 0.0f, 0.0f, 60.0f, 3.0f};
    float d[N];
    double l;
    CHECK(slfm_fserenet_loss(out, gt, N, gain, d, &l) == 0);
    double want = 0;
    for (int i = 0; i < N; i++) {
        const double lam = fmax(gain * out[i], 0), x = gt[i];
        want += lam - (x > 0 ? x * log(lam + eps) : 0) + lgamma(x + 1);
    }
    CHECK_CLOSE(l, want / N, 1e-9);
    /* Finite differences where lambda > 0 (a step well inside the positive side). */
    for (int i = 0; i < 5; i++) {
        float p[N], m[N];
        memcpy(p, out, sizeof p);
        memcpy(m, out, sizeof m);
        const float h = 1e-3f * out[i];
        p[i] += h;
        m[i] -= h;
        const double fd = (loss_of(p, gt, N, gain) - loss_of(m, gt, N, gain)) / ((double)p[i] - m[i]);
        CHECK_MSG(fabs(d[i] - fd) <= 1e-3 * fabs(fd) + 1e-6, "voxel %d: gradient %g, finite differences %g", i, d[i], fd);
    }
    /* The clamp: an empty voxel below (5) or at (none here: 7 is lit) zero is left alone; lit ones below
     * zero are pushed up by gain (1 - x / (1 + eps)) / n. */
    CHECK(d[5] == 0.0f);
    CHECK_CLOSE(d[6], gain * (1 - 60 / (1 + eps)) / N, 1e-6);
    CHECK(d[6] < 0 && d[7] < 0);
    /* An empty voxel exactly at zero output: no push either. */
    float z[1] = {0.0f}, g0[1] = {0.0f}, dz[1] = {1.0f};
    CHECK(slfm_fserenet_loss(z, g0, 1, gain, dz, &l) == 0 && dz[0] == 0.0f && l == 0.0);
    /* Non-finite values are refused, naming the voxel. */
    out[3] = NAN;
    CHECK(slfm_fserenet_loss(out, gt, N, gain, d, &l) == -1);
    CHECK_MSG(strstr(slfm_error(), "voxel 3") && strstr(slfm_error(), "output"), "%s", slfm_error());
    out[3] = 3.0f;
    gt[2] = INFINITY;
    CHECK(slfm_fserenet_loss(out, gt, N, gain, d, &l) == -1);
    CHECK_MSG(strstr(slfm_error(), "voxel 2") && strstr(slfm_error(), "truth"), "%s", slfm_error());
    return check_exit();
}
