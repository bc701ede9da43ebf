/* NLL-MPG and the alternative losses at the extremes: y = 0, lambda = 0, lambda >> y, y >> lambda,
 * sigma = 0, sigma large, y below the offset, values near 65535; the loss and its gradient are finite
 * everywhere and the gradient matches central finite differences (in double) away from the clamps.
 * Also: log x! against lgamma, the Poisson limit, the mixture against a direct sum, the mean's
 * thread-count independence and its errors. */
#include "recon/error.h"
#include "recon/nll_mpg.h"
#include "tests/check.h"

#include <float.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

static double fd(const slfm_loss_params *p, double y, double lam, double h)
{
    return (slfm_loss_pixel(p, y, lam + h, NULL) - slfm_loss_pixel(p, y, lam - h, NULL)) / (2 * h);
}

/* The mixture written out directly (no shift, long double): the definition the log-sum-exp evaluates. */
static double direct_mpg(double y, double lam, double mu, double sigma)
{
    long double wsum = 0, s = 0;
    for (int k = 0; k < 19; k++) {
        const double u = -3.0 + k / 3.0;
        const long double w = expl(-0.5L * u * u);
        wsum += w;
        double x = y - mu + sigma * u;
        x = x > 0 ? x : 0;
        const long double lp = (x > 0 ? x * logl(lam + SLFM_NLL_LAMBDA_EPS) : 0) - lam - lgammal(x + 1.0L);
        s += w * expl(lp);
    }
    return (double)-logl(s / wsum);
}

static void check_log_factorial(void)
{
    for (double x = 0; x < 200; x += 0.0371) {
        const double want = lgamma(x + 1);
        CHECK_MSG(fabs(slfm_log_factorial(x) - want) <= 1e-9 * fmax(1, fabs(want)), "log %g! = %.15g, lgamma %.15g",
                  x, slfm_log_factorial(x), want);
    }
    CHECK(slfm_log_factorial(0) == 0);
    for (int n = 1; n <= 20; n++) {
        double f = 0;
        for (int i = 2; i <= n; i++)
            f += log(i);
        CHECK_CLOSE(slfm_log_factorial(n), f, 1e-10);
    }
    CHECK_CLOSE(slfm_log_factorial(1e6), lgamma(1e6 + 1), 1e-13);
    CHECK_CLOSE(slfm_log_factorial(3e38), lgamma(3e38 + 1), 1e-13);
}

static void check_case(const char *what, const slfm_loss_params *p, double y, double lam)
{
    double g;
    const double L = slfm_loss_pixel(p, y, lam, &g);
    CHECK_MSG(isfinite(L) && isfinite(g), "%s: y %g lambda %g sigma %g: loss %g, gradient %g", what, y, lam, p->sigma,
              L, g);
    /* Finite differences away from the clamp at lambda = 0 (and L1's kink). */
    if (lam > 1e-2 && !(p->kind == SLFM_LOSS_L1 && fabs(lam - (y - p->mu)) < 1e-2)) {
        const double h = fmin(1e-4 * fmax(lam, 1), 0.25 * lam);
        const double f = fd(p, y, lam, h);
        CHECK_MSG(fabs(f - g) <= 1e-5 * fmax(1, fabs(g)), "%s: y %g lambda %g sigma %g: gradient %.12g, finite difference %.12g",
                  what, y, lam, p->sigma, g, f);
    }
}

static void check_extremes(void)
{
    const double sigmas[] = {0, 0.5, 2, 3, 7.5, 100, 5000};
    const double ys[] = {0, 1, 50, 99, 100, 100.5, 101, 103, 130, 1000, 30000, 65434, 65535};
    const double lams[] = {0, 1e-9, 1e-3, 0.1, 1, 3, 29.7, 400, 1e4, 65435, 65535, 1e6, 1e9};
    for (int k = 0; k < 3; k++) {
        slfm_loss_params p = {.kind = (slfm_loss_kind)k, .mu = 100};
        for (size_t s = 0; s < sizeof sigmas / sizeof *sigmas; s++) {
            p.sigma = sigmas[s];
            for (size_t i = 0; i < sizeof ys / sizeof *ys; i++)
                for (size_t j = 0; j < sizeof lams / sizeof *lams; j++)
                    check_case(slfm_loss_kind_name(p.kind), &p, ys[i], lams[j]);
        }
    }
    /* Named extremes of the NLL-MPG. */
    slfm_loss_params p = {.kind = SLFM_LOSS_NLL_MPG, .mu = 100, .sigma = 2};
    double g;
    /* y below the offset by more than 3 sigma: every x_k is 0, L = lambda, dL/dlambda = 1. */
    CHECK_CLOSE(slfm_loss_pixel(&p, 50, 7.25, &g), 7.25, 1e-12);
    CHECK_CLOSE(g, 1.0, 1e-12);
    /* lambda = 0 and y = mu exactly: the x = 0 terms have Poisson(0 | 0) = 1, the others e^(x log eps):
     * a small posterior mean of x (about eps) and a gradient of order 1; the one-sided difference at 0+
     * agrees. Far below the offset the posterior is all x = 0 and the gradient exactly 1. */
    CHECK(isfinite(slfm_loss_pixel(&p, 100, 0, &g)) && fabs(g) < 2);
    const double h0 = 1e-7;
    const double one_sided = (slfm_loss_pixel(&p, 100, h0, NULL) - slfm_loss_pixel(&p, 100, 0, NULL)) / h0;
    CHECK_MSG(fabs(one_sided - g) < 1e-3, "gradient at 0+ %.9g, one-sided difference %.9g", g, one_sided);
    slfm_loss_pixel(&p, 90, 0, &g);
    CHECK(g == 1.0);
    /* lambda >> y: L ~ lambda, gradient ~ 1. */
    slfm_loss_pixel(&p, 110, 1e6, &g);
    CHECK_CLOSE(g, 1.0, 1e-4);
    /* y >> lambda: gradient ~ -x / lambda, large and finite. */
    slfm_loss_pixel(&p, 65535, 1e-3, &g);
    CHECK(isfinite(g) && g < -1e7);
    /* Negative predictions: clamped (L = the loss at 0); the gradient is the one at 0+ (straight
     * through) bounded below by -1: a bright pixel (derivative at 0+ about -3e4) gets exactly -1, a
     * unit pull up; a pixel whose derivative at 0+ is above -1 keeps it (a dark pixel: +1). */
    double g0;
    CHECK_CLOSE(slfm_loss_pixel(&p, 130, -5, &g), slfm_loss_pixel(&p, 130, 0, NULL), 1e-15);
    slfm_loss_pixel(&p, 130, 1e-12, &g0);
    CHECK(g0 < -1e4 && g == SLFM_NLL_STRAIGHT_THROUGH_MIN);
    slfm_loss_pixel(&p, 90, -5, &g);
    CHECK(g == 1.0);
    p.sigma = 0;
    CHECK_CLOSE(slfm_loss_pixel(&p, 130, -5, &g), slfm_loss_pixel(&p, 130, 0, NULL), 1e-15);
    CHECK(g == SLFM_NLL_STRAIGHT_THROUGH_MIN);
    slfm_loss_pixel(&p, 100.0005, -5, &g); /* x = 5e-4: derivative at 0+ = 1 - 0.5, inside the bound */
    CHECK_CLOSE(g, 0.5, 1e-9);
    p.sigma = 2;
    /* Against the mixture written out directly. */
    const double cases[][3] = {{130, 29.7, 2}, {101, 0.5, 3}, {100, 3, 0.5}, {2000, 1850, 7.5}, {105, 4.2, 2}};
    for (size_t c = 0; c < sizeof cases / sizeof *cases; c++) {
        p.sigma = cases[c][2];
        const double got = slfm_loss_pixel(&p, cases[c][0], cases[c][1], NULL);
        const double want = direct_mpg(cases[c][0], cases[c][1], 100, p.sigma);
        CHECK_MSG(fabs(got - want) <= 1e-10 * fmax(1, fabs(want)), "mixture y %g lambda %g sigma %g: %.15g vs %.15g",
                  cases[c][0], cases[c][1], p.sigma, got, want);
    }
    /* sigma = 0 is the Poisson NLL, and a small sigma tends to it for integer data. */
    p.sigma = 0;
    const double pois = slfm_loss_pixel(&p, 130, 29.7, NULL);
    CHECK_CLOSE(pois, 29.7 - 30 * log(29.7 + SLFM_NLL_LAMBDA_EPS) + lgamma(31), 1e-12);
    p.sigma = 1e-6;
    CHECK_CLOSE(slfm_loss_pixel(&p, 130, 29.7, NULL), pois, 1e-5);
    /* L1 and MSE. */
    slfm_loss_params l1 = {.kind = SLFM_LOSS_L1, .mu = 100}, l2 = {.kind = SLFM_LOSS_MSE, .mu = 100};
    CHECK_CLOSE(slfm_loss_pixel(&l1, 130, 25, &g), 5, 1e-15);
    CHECK_CLOSE(g, -1, 0);
    CHECK_CLOSE(slfm_loss_pixel(&l2, 130, 25, &g), 25, 1e-15);
    CHECK_CLOSE(g, -10, 1e-15);
}

static void check_mean(void)
{
    enum { N = 100003 };
    float *pred = malloc(sizeof(float) * N), *meas = malloc(sizeof(float) * N);
    float *g1 = malloc(sizeof(float) * N), *g2 = malloc(sizeof(float) * N);
    for (int i = 0; i < N; i++) {
        pred[i] = (float)(i % 977) * 0.37f - 20;
        meas[i] = (float)(90 + (i * 7919) % 400);
    }
    slfm_loss_params p = {.kind = SLFM_LOSS_NLL_MPG, .mu = 100, .sigma = 2};
    double l1, l2;
    const int saved = omp_get_max_threads();
    omp_set_num_threads(1);
    CHECK(slfm_loss_mean(&p, pred, meas, N, &l1, g1) == 0);
    omp_set_num_threads(3);
    CHECK(slfm_loss_mean(&p, pred, meas, N, &l2, g2) == 0);
    omp_set_num_threads(saved);
    CHECK(l1 == l2);
    CHECK(memcmp(g1, g2, sizeof(float) * N) == 0);
    /* The mean and the per-pixel gradient scaled by 1/n. */
    double s = 0, g;
    for (int i = 0; i < N; i++)
        s += slfm_loss_pixel(&p, meas[i], pred[i], NULL);
    CHECK_CLOSE(l1, s / N, 1e-12);
    slfm_loss_pixel(&p, meas[12345], pred[12345], &g);
    CHECK_CLOSE(g1[12345], g / N, 1e-6);
    /* Errors name the pixel. */
    pred[777] = NAN;
    CHECK(slfm_loss_mean(&p, pred, meas, N, &l1, g1) == -1);
    CHECK(strstr(slfm_error(), "pixel 777") != NULL);
    pred[777] = 0;
    meas[5] = INFINITY;
    CHECK(slfm_loss_mean(&p, pred, meas, N, &l1, NULL) == -1);
    CHECK(strstr(slfm_error(), "pixel 5 has a non-finite measurement") != NULL);
    p.sigma = -1;
    CHECK(slfm_loss_mean(&p, pred, meas, 10, &l1, NULL) == -1);
    CHECK(slfm_loss_mean(&p, pred, meas, 0, &l1, NULL) == -1);
    p.sigma = 2;
    CHECK(slfm_loss_mean(&p, pred, meas, 0, &l1, NULL) == 0 && l1 == 0);
    slfm_loss_kind k;
    CHECK(slfm_loss_kind_parse("nll-mpg", &k) == 0 && k == SLFM_LOSS_NLL_MPG);
    CHECK(slfm_loss_kind_parse("mse", &k) == 0 && k == SLFM_LOSS_MSE);
    CHECK(slfm_loss_kind_parse("l2", &k) == -1);
    free(pred);
    free(meas);
    free(g1);
    free(g2);
}

int main(void)
{
    check_log_factorial();
    check_extremes();
    check_mean();
    return check_exit();
}
