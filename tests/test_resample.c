/* Bilinear resize (align_corners=False): analytic cases and the exact adjoint. The PyTorch cross-check
 * is in tests/py/test_resample_torch.py. */
#include "recon/resample.h"
#include "recon/rng.h"
#include "tests/check.h"

static void adjoint_check(int ih, int iw, int oh, int ow)
{
    slfm_resize_plan p;
    CHECK(slfm_resize_plan_init(&p, ih, iw, oh, ow) == 0);
    slfm_rng r;
    slfm_rng_seed(&r, (uint64_t)(ih * 1000 + oh));
    float *x = malloc(sizeof(float) * 2 * ih * iw), *ax = malloc(sizeof(float) * 2 * oh * ow);
    float *y = malloc(sizeof(float) * 2 * oh * ow), *aty = malloc(sizeof(float) * 2 * ih * iw);
    for (int i = 0; i < 2 * ih * iw; i++)
        x[i] = (float)slfm_rng_normal(&r);
    for (int i = 0; i < 2 * oh * ow; i++)
        y[i] = (float)slfm_rng_normal(&r);
    slfm_resize_forward(&p, x, 2, ax);
    CHECK(slfm_resize_adjoint(&p, y, 2, aty) == 0);
    double lhs = 0, rhs = 0;
    for (int i = 0; i < 2 * oh * ow; i++)
        lhs += (double)ax[i] * y[i];
    for (int i = 0; i < 2 * ih * iw; i++)
        rhs += (double)x[i] * aty[i];
    CHECK_CLOSE(lhs, rhs, 1e-5 * (fabs(lhs) + 1));
    free(x);
    free(ax);
    free(y);
    free(aty);
    slfm_resize_plan_free(&p);
}

int main(void)
{
    /* Identity size is the identity. */
    slfm_resize_plan p;
    CHECK(slfm_resize_plan_init(&p, 3, 4, 3, 4) == 0);
    float in[12], out[12];
    for (int i = 0; i < 12; i++)
        in[i] = (float)i;
    slfm_resize_forward(&p, in, 1, out);
    for (int i = 0; i < 12; i++)
        CHECK_CLOSE(out[i], in[i], 0);
    slfm_resize_plan_free(&p);
    /* x2 upsampling of a ramp 0,1,2: PyTorch gives 0, .25, .75, 1.25, 1.75, 2. */
    CHECK(slfm_resize_plan_init(&p, 1, 3, 1, 6) == 0);
    float ramp[3] = {0, 1, 2}, up[6];
    slfm_resize_forward(&p, ramp, 1, up);
    const float expect[6] = {0, 0.25f, 0.75f, 1.25f, 1.75f, 2};
    for (int i = 0; i < 6; i++)
        CHECK_CLOSE(up[i], expect[i], 1e-7);
    slfm_resize_plan_free(&p);
    /* A constant stays constant at any ratio (weights sum to one). */
    CHECK(slfm_resize_plan_init(&p, 429, 13, 99, 5) == 0);
    float *cst = malloc(sizeof(float) * 429 * 13), *small = malloc(sizeof(float) * 99 * 5);
    for (int i = 0; i < 429 * 13; i++)
        cst[i] = 7.5f;
    slfm_resize_forward(&p, cst, 1, small);
    for (int i = 0; i < 99 * 5; i++)
        CHECK_CLOSE(small[i], 7.5, 1e-6);
    free(cst);
    free(small);
    slfm_resize_plan_free(&p);
    adjoint_check(429, 429, 99, 99);
    adjoint_check(99, 99, 198, 198);
    adjoint_check(396, 396, 429, 429);
    adjoint_check(7, 5, 3, 11);
    CHECK(slfm_resize_plan_init(&p, 0, 3, 1, 1) != 0);
    return check_exit();
}
