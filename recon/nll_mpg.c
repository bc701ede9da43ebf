#include "recon/nll_mpg.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { MPG_TERMS = 19 };

int slfm_loss_kind_parse(const char *name, slfm_loss_kind *out)
{
    if (strcmp(name, "nll-mpg") == 0 || strcmp(name, "mpg") == 0)
        *out = SLFM_LOSS_NLL_MPG;
    else if (strcmp(name, "l1") == 0)
        *out = SLFM_LOSS_L1;
    else if (strcmp(name, "mse") == 0)
        *out = SLFM_LOSS_MSE;
    else
        return slfm_fail("unknown loss '%s' (nll-mpg, l1, mse)", name);
    return 0;
}

const char *slfm_loss_kind_name(slfm_loss_kind kind)
{
    switch (kind) {
    case SLFM_LOSS_L1: return "l1";
    case SLFM_LOSS_MSE: return "mse";
    default: return "nll-mpg";
    }
}

/* Stirling's series for log Gamma(z + 1), used at z >= 8: the first omitted term, 1/(1188 z^9), bounds
 * the error (< 1e-11 there). */
static double stirling(double z)
{
    const double iz = 1.0 / z, iz2 = iz * iz;
    return z * log(z) - z + 0.5 * log(2.0 * M_PI * z) +
           iz * (1.0 / 12 - iz2 * (1.0 / 360 - iz2 * (1.0 / 1260 - iz2 / 1680)));
}

double slfm_log_factorial(double x)
{
    if (!(x > 0))
        return 0.0; /* 0! = 1 (and the clamp's x = max(., 0) never goes below) */
    if (x >= 8)
        return stirling(x);
    /* log Gamma(x + 1) = log Gamma(x + 9) - log((x + 1)(x + 2) ... (x + 8)). */
    double prod = 1;
    for (int i = 1; i <= 8; i++)
        prod *= x + i;
    return stirling(x + 8) - log(prod);
}

/* The renormalised Gaussian weights of the 19 offsets (independent of sigma: t_k / sigma = -3 + k/3). */
static const double *mpg_log_weights(void)
{
    static double lw[MPG_TERMS];
    static int ready;
    if (!__atomic_load_n(&ready, __ATOMIC_ACQUIRE)) {
        double tmp[MPG_TERMS], sum = 0;
        for (int k = 0; k < MPG_TERMS; k++) {
            const double u = -3.0 + k / 3.0;
            tmp[k] = exp(-0.5 * u * u);
            sum += tmp[k];
        }
        for (int k = 0; k < MPG_TERMS; k++)
            lw[k] = log(tmp[k] / sum);
        __atomic_store_n(&ready, 1, __ATOMIC_RELEASE);
    }
    return lw;
}

/* Below the clamp the loss is flat; the gradient passed instead is the one at 0+ bounded below by -1
 * (SLFM_NLL_STRAIGHT_THROUGH_MIN): a unit push up for a negative projection of a bright pixel, as
 * strong as the push down where lambda >> y. Unbounded (about -x / eps = -3e4 for 30 photons) the few
 * negative pixels outweighed every other pixel's gradient and training diverged. */
static double straight_through(double lambda, double g0)
{
    return lambda > 0 ? g0 : g0 > SLFM_NLL_STRAIGHT_THROUGH_MIN ? g0 : SLFM_NLL_STRAIGHT_THROUGH_MIN;
}

double slfm_loss_pixel(const slfm_loss_params *p, double y, double lambda, double *dlambda)
{
    const double r = y - p->mu;
    switch (p->kind) {
    case SLFM_LOSS_L1:
        if (dlambda)
            *dlambda = lambda > r ? 1.0 : lambda < r ? -1.0 : 0.0;
        return fabs(lambda - r);
    case SLFM_LOSS_MSE:
        if (dlambda)
            *dlambda = 2.0 * (lambda - r);
        return (lambda - r) * (lambda - r);
    default: break;
    }
    const double lc = lambda > 0 ? lambda : 0.0;
    const double ll = log(lc + SLFM_NLL_LAMBDA_EPS);
    const double inv = 1.0 / (lc + SLFM_NLL_LAMBDA_EPS);
    if (!(p->sigma > 0)) {
        /* Poisson NLL of x = max(y - mu, 0). */
        const double x = r > 0 ? r : 0.0;
        if (dlambda)
            *dlambda = straight_through(lambda, 1.0 - x * inv);
        return lc - (x > 0 ? x * ll : 0.0) + slfm_log_factorial(x);
    }
    const double *lw = mpg_log_weights();
    double a[MPG_TERMS], xs[MPG_TERMS], m = -INFINITY;
    for (int k = 0; k < MPG_TERMS; k++) {
        double x = r + p->sigma * (-3.0 + k / 3.0);
        x = x > 0 ? x : 0.0;
        xs[k] = x;
        a[k] = lw[k] + (x > 0 ? x * ll : 0.0) - lc - slfm_log_factorial(x);
        if (a[k] > m)
            m = a[k];
    }
    double s = 0, sx = 0;
    for (int k = 0; k < MPG_TERMS; k++) {
        const double e = exp(a[k] - m);
        s += e;
        sx += e * xs[k];
    }
    /* s >= 1 (the maximum term contributes exp(0)), so the logarithm and the division are safe. */
    if (dlambda)
        *dlambda = straight_through(lambda, 1.0 - (sx / s) * inv);
    return -(m + log(s));
}

int slfm_loss_mean(const slfm_loss_params *p, const float *pred, const float *meas, size_t n, double *loss,
                   float *grad)
{
    if (!(p->sigma >= 0) || !isfinite(p->sigma) || !isfinite(p->mu))
        return slfm_fail("loss: camera offset %g and read noise %g must be finite, the noise >= 0", p->mu, p->sigma);
    if (n == 0) {
        *loss = 0;
        return 0;
    }
    enum { BLOCK = 4096 };
    const size_t nblocks = (n + BLOCK - 1) / BLOCK;
    double *part = malloc(sizeof(double) * nblocks);
    if (!part)
        return slfm_fail("loss: out of memory");
    long long bad = -1;
    const double inv_n = 1.0 / (double)n;
#pragma omp parallel for schedule(static)
    for (size_t b = 0; b < nblocks; b++) {
        const size_t i0 = b * BLOCK, i1 = i0 + BLOCK < n ? i0 + BLOCK : n;
        double s = 0;
        for (size_t i = i0; i < i1; i++) {
            if (!isfinite(pred[i]) || !isfinite(meas[i])) {
#pragma omp critical(slfm_loss_bad)
                if (bad < 0 || (long long)i < bad)
                    bad = (long long)i;
                if (grad)
                    grad[i] = 0;
                continue;
            }
            double d;
            s += slfm_loss_pixel(p, meas[i], pred[i], grad ? &d : NULL);
            if (grad)
                grad[i] = (float)(d * inv_n);
        }
        part[b] = s;
    }
    if (bad >= 0) {
        free(part);
        return slfm_fail("loss: pixel %lld has a non-finite %s (%g)", bad, isfinite(pred[bad]) ? "measurement" : "prediction",
                         (double)(isfinite(pred[bad]) ? meas[bad] : pred[bad]));
    }
    double total = 0;
    for (size_t b = 0; b < nblocks; b++)
        total += part[b];
    free(part);
    *loss = total * inv_n;
    return 0;
}
