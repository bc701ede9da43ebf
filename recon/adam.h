/* Adam over one flat parameter buffer and one gradient buffer (PyTorch's torch.optim.Adam without weight
 * decay or amsgrad, the same arithmetic order):
 *     t += 1;  m = b1 m + (1 - b1) g;  v = b2 v + (1 - b2) g^2
 *     p -= (lr / (1 - b1^t)) * m / (sqrt(v) / sqrt(1 - b2^t) + eps)
 * m and v are float32 like the parameters; the bias corrections are computed in double. Single-threaded
 * and deterministic. Shared by the TW-Net and SeReNet trainers. */
#ifndef SLFM_RECON_ADAM_H
#define SLFM_RECON_ADAM_H

#include <stddef.h>

typedef struct {
    size_t n;
    double lr, beta1, beta2, eps;
    long long t;   /* steps taken */
    float *m, *v;  /* [n], owned */
} slfm_adam;

/* Zero moments, t = 0. Checks 0 < lr, 0 <= beta < 1, eps > 0. */
int slfm_adam_init(slfm_adam *a, size_t n, double lr, double beta1, double beta2, double eps);
void slfm_adam_free(slfm_adam *a);

/* One update of params[n] from grad[n]. Non-finite gradients are refused (nothing changes). */
int slfm_adam_step(slfm_adam *a, float *params, const float *grad);

/* The cosine learning-rate schedule: lr at step 0, lr_final at step >= total (> 0), half a cosine between.
 * The trainers set a->lr to it before each step. */
double slfm_lr_cosine(double lr, double lr_final, long long step, long long total);

#endif
