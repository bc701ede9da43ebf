/* The self-supervised losses of SeReNet: the negative log-likelihood of a mixed Poisson-Gaussian camera
 * (NLL-MPG), its Poisson limit, and L1 / MSE for comparison. Per pixel, with y the measured value (ADU,
 * camera offset included), lambda the predicted expected photo-electron count (the projection of the
 * network's volume) and (mu, sigma) the camera offset and read noise in ADU (gain 1):
 *
 *   NLL-MPG  L = -log sum_k w_k Poisson(x_k | lambda_c),   x_k = max(y - mu + t_k, 0)
 *            t_k = sigma * (-3 + k / 3), k = 0..18 (19 offsets over +-3 sigma),
 *            w_k = exp(-t_k^2 / (2 sigma^2)) / sum_j exp(-t_j^2 / (2 sigma^2)) (renormalised),
 *            log Poisson(x | lambda) = x log(lambda_c + eps) - lambda_c - log Gamma(x + 1) for real x,
 *            lambda_c = max(lambda, 0), eps = SLFM_NLL_LAMBDA_EPS,
 *            evaluated as a max-shifted log-sum-exp in double.
 *   sigma = 0 gives the Poisson NLL of x = max(y - mu, 0).
 *   L1       |lambda - (y - mu)|,   MSE  (lambda - (y - mu))^2.
 *
 * log Gamma(x + 1) is Stirling's series for real x, x log x - x + log(2 pi x) / 2 + 1/(12x) - 1/(360x^3)
 * + 1/(1260x^5) - 1/(1680x^7), evaluated at x + 8 and brought back by the recurrence below 8 (absolute
 * error below 1e-10 for every x >= 0), and exactly 0 at x = 0: Poisson(0 | lambda) = exp(-lambda) with no epsilon term.
 * (The reference's plain Stirling term with an epsilon inside the log adds a constant at x = 0 and is
 * off by 0.08 at x = 1; these corrections make the real-x extension of log x! exact.)
 *
 * Derivative: dL/dlambda = -sum_k p_k (x_k / (lambda_c + eps) - 1) (p_k the normalised posterior weights
 * of the log-sum-exp) for lambda > 0. At and below 0, where the clamp makes the loss flat, a
 * straight-through gradient: the derivative at 0+ bounded below by SLFM_NLL_STRAIGHT_THROUGH_MIN (-1).
 * A negative projection of a bright pixel, which a zero gradient would freeze (at the start of training
 * about half the network's output is negative), gets a unit push up, as strong as the push down where
 * lambda >> y; a dark pixel keeps its +1. (Unbounded, about -x / eps, those few pixels outweighed all
 * others and training diverged.) Away from the clamp it is the exact derivative. Finite for every finite
 * input:
 * y = 0, lambda = 0, lambda >> y, y >> lambda, y below the offset (all x_k = 0: L = lambda_c), values up
 * to 65535 and beyond.
 */
#ifndef SLFM_RECON_NLL_MPG_H
#define SLFM_RECON_NLL_MPG_H

#include <stddef.h>

/* Added to lambda inside the logarithm (expected photo-electrons): keeps log lambda finite at
 * lambda = 0, where dL/dlambda is -x / eps + 1. */
#define SLFM_NLL_LAMBDA_EPS 1e-3
#define SLFM_NLL_STRAIGHT_THROUGH_MIN (-1.0) /* lower bound of the gradient below the clamp */

typedef enum {
    SLFM_LOSS_NLL_MPG = 0, /* the default; sigma = 0: Poisson NLL */
    SLFM_LOSS_L1 = 1,
    SLFM_LOSS_MSE = 2,
} slfm_loss_kind;

typedef struct {
    slfm_loss_kind kind;
    double mu;     /* camera offset, ADU */
    double sigma;  /* read noise, ADU; >= 0 */
} slfm_loss_params;

/* "nll-mpg", "l1", "mse" <-> kind. */
int slfm_loss_kind_parse(const char *name, slfm_loss_kind *out);
const char *slfm_loss_kind_name(slfm_loss_kind kind);

/* log Gamma(x + 1) for real x >= 0 (log x! extended to the reals), as described above. */
double slfm_log_factorial(double x);

/* One pixel's loss and dL/dlambda (dlambda may be NULL). */
double slfm_loss_pixel(const slfm_loss_params *p, double y, double lambda, double *dlambda);

/* Mean over n pixels: *loss = (1/n) sum_i L(meas[i], pred[i]); grad[i] = dL_i/dpred_i / n (grad may be
 * NULL). Parallel over pixels; the sum is taken in a fixed order (blocks of fixed size, then in order),
 * so the result does not depend on the thread count. Fails (naming the pixel) on a non-finite pred or
 * meas, or invalid parameters (sigma < 0 or not finite). */
int slfm_loss_mean(const slfm_loss_params *p, const float *pred, const float *meas, size_t n, double *loss,
                   float *grad);

#endif
