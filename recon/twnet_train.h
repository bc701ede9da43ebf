/* Self-supervised training of TW-Net (recon/twnet.h).
 *
 * A training sample is a crop of 3h x 3w pixels (h, w multiples of 16; the crop starts on a lenslet
 * boundary, a multiple of 3) of the centre view of a light field, normalised with the whole view's
 * quantiles (slfm_twnet_normalise): x1 = (crop - lo) / (hi - lo). From it:
 *   phases  [9][h][w]       the network input, max(phase sub-images of x1, 0)
 *   x       [9][3h][3w]     ShiftCubic of every time point (recon/motion_tw.h)
 *   target  [3h][3w]        x1 with its outliers replaced by a motion-free estimate: x[4], the central
 *                           frame's interpolation (the rule), or the classic TW(r_sub) of the
 *                           crop when substitute_r is in [0, 1]; an outlier is, by the spatial test (the
 *                           issue's), a pixel of the crop as measured (camera units, offset included) that
 *                           differs from the mean m8 of its 8 neighbours by more than threshold * m8, or, by
 *                           the temporal test (recon/motion_temporal.h), a pixel whose neighbourhood's
 *                           disagreement with X_4 grows with the time from the centre. (On offset-subtracted values the
 *                           relative test is meaningless near a zero background: it marks about 70 % of
 *                           the pixels of static simulated views.)
 *                           A view known to be still (every exposure of the same motion-free scene: a
 *                           fixed sample, or a simulation without motion) has target = x1 exactly: the
 *                           outlier test cannot tell a sharp static feature (a bead, a thin tube) from a
 *                           motion artifact, and on static beads it marks 12 % of the pixels, whose
 *                           substitute is 23 dB worse than the raw view (docs/motion.md, "Why the first
 *                           model failed"). This is still no ground truth: the target is the raw view.
 *                           Target "adaptive" (adaptive = true): a view not known to be still has
 *                           target = TW(r_a) at every pixel, r_a the per-pixel r estimated from the crop
 *                           itself (recon/motion_adaptive.h); no pixel counts as an outlier. With its
 *                           compensation on, x1 becomes X1 - c (the estimated motion error removed) for the
 *                           target and for the network's fusion alike; a model so trained must be used
 *                           with the same compensation (recon/motion.h reads it from the model).
 * Loss, with r = sigmoid(z) the network output and n = 9 h w:
 *   L = (1/n) sum (TW(r) - target)^2 + lambda (1/n) sum -log r
 * The second term keeps r high (trust the raw view) where the data give no reason to lower it; -log r is
 * evaluated as softplus(-z). Default lambda: slfm_twnet_train_defaults.
 *
 * Determinism: crop i of step s is drawn from slfm_rng_fork(seed, s * batch + i), every sample's gradient
 * goes to its own buffer and the batch is summed in item order, so the same seed, data and
 * configuration give the same weights bit for bit, whatever the thread count. A checkpoint (parameters,
 * Adam moments, step) resumes the run exactly.
 */
#ifndef SLFM_RECON_TWNET_TRAIN_H
#define SLFM_RECON_TWNET_TRAIN_H

#include "recon/adam.h"
#include "recon/motion_adaptive.h"
#include "recon/motion_tw.h"
#include "recon/twnet.h"

#include <stdbool.h>
#include <stdint.h>

/* ---- One sample and its loss ---- */
typedef struct {
    int h, w;
    float *phases, *x1, *x, *target;
    float *scratch;       /* for the temporal test and the adaptive estimator */
    float *comp;          /* [3h][3w] the adaptive target's motion compensation (recon/motion_adaptive.h) */
    unsigned char *mask;  /* [3h][3w] the outliers */
    size_t outliers;      /* pixels of x1 the target replaced */
} slfm_twnet_sample;

int slfm_twnet_sample_alloc(slfm_twnet_sample *s, int h, int w);
void slfm_twnet_sample_free(slfm_twnet_sample *s);

/* Which test marks the outliers of the target. */
typedef enum {
    SLFM_TWNET_OUTLIERS_SPATIAL = 0,  /* the rule: |x - m8| > threshold m8 (slfm_tw_outlier_mask) */
    SLFM_TWNET_OUTLIERS_TEMPORAL = 1, /* phase-to-phase growth of the disagreement with X_4 over a window
                                       * (recon/motion_temporal.h): sharp static features are not marked */
} slfm_twnet_outlier_test;

/* How the self-supervised target is made (see the top of this file). */
typedef struct {
    slfm_twnet_outlier_test test;
    float outlier_threshold;  /* spatial test: relative deviation from the 8-neighbour mean (0.2) */
    int temporal_window;      /* temporal test: window side in pixels (odd) */
    float temporal_kappa;     /* temporal test: an outlier where E_far > (1 + kappa) E_near */
    float substitute_r;       /* < 0: outliers take X_4 (the rule); in [0, 1]: TW(substitute_r) */
    bool still;               /* the view is known to be motion-free: target = x1, no outliers */
    bool adaptive;            /* target = TW(adaptive r) (recon/motion_adaptive.h) instead of the outlier rule */
    slfm_tw_adaptive_params adaptive_params;
} slfm_twnet_target_rule;

/* Fills s from crop [3h][3w] (raw values) with the view's normalisation lo, hi. */
int slfm_twnet_sample_make(slfm_twnet_sample *s, const float *crop, float lo, float hi, const int *order,
                           const slfm_twnet_target_rule *rule);

typedef struct {
    double loss, mse, reg;  /* L, its MSE term and the mean of -log r */
    double mean_r;
} slfm_twnet_loss_terms;

/* The loss of a sample from the network's r and logits z [3h][3w], and dz = dL/dz [3h][3w]. The
 * regulariser's weight is lambda on the pixels the target keeps (mask 0) and lambda_outliers on the
 * outliers (lambda_outliers = lambda: the loss). */
void slfm_twnet_loss(const slfm_twnet_sample *s, const float *r, const float *z, double lambda,
                     double lambda_outliers, float *dz, slfm_twnet_loss_terms *terms);

/* ---- The training set: views held in memory ---- */
typedef struct {
    int count;
    float **views;        /* [count] views, owned: view i is heights[i] x widths[i] (multiples of 3) */
    int *heights, *widths;
    float *lo, *hi;       /* per view, from slfm_twnet_normalise */
    bool *still;          /* per view: known to be motion-free (its target is the raw view) */
} slfm_twnet_dataset;

/* Takes ownership of view (malloc'd) and computes its normalisation. still: the view is known to be
 * motion-free (a fixed sample; a simulation without motion). */
int slfm_twnet_dataset_add(slfm_twnet_dataset *d, float *view, int height, int width, bool still);
void slfm_twnet_dataset_free(slfm_twnet_dataset *d);

/* ---- The trainer ---- */
typedef struct {
    int crop;                 /* sub-image crop side (multiple of 16); crops are 3 crop x 3 crop pixels */
    int batch;                /* crops per step */
    long long steps;          /* train until this many steps in total */
    double lr, beta1, beta2, eps;
    double reg_weight;        /* lambda (on the pixels the target keeps) */
    double reg_weight_outliers; /* lambda on the target's outliers; < 0 (default -1): the same as reg_weight */
    slfm_twnet_outlier_test outlier_test; /* default spatial (the rule) */
    float outlier_threshold;  /* spatial test: 0.2 */
    int temporal_window;      /* temporal test: window in pixels, odd (default 31) */
    float temporal_kappa;     /* temporal test: threshold on E_far / E_near - 1 (default 0.3) */
    float substitute_r;       /* < 0 (default -1): outliers take X_4; in [0, 1]: the classic TW(substitute_r) */
    bool target_adaptive;     /* false (default): the outlier rule above; true: TW(adaptive r) on views not
                               * known to be still (recon/motion_adaptive.h) */
    slfm_tw_adaptive_params adaptive; /* its parameters (default slfm_tw_adaptive_defaults) */
    bool still_target_input;  /* still views: target = the raw view (default true; false: the outlier rule
                               * for every view, as the first shipped model was trained) */
    double still_fraction;    /* 0 (default): crops drawn uniformly over the views; in (0, 1): a crop comes
                               * from a still view with this probability (when there are still and moving
                               * views) */
    float tail_bias;          /* initial logit of r (fresh runs) */
    uint64_t seed;
    int order[SLFM_TW_PHASES];
} slfm_twnet_train_config;

void slfm_twnet_train_defaults(slfm_twnet_train_config *c);
int slfm_twnet_train_config_validate(const slfm_twnet_train_config *c);

typedef struct {
    slfm_twnet_train_config config;
    slfm_twnet net;
    slfm_adam adam;
    long long step;           /* steps done */
    int threads;              /* workers (OpenMP threads) */
    slfm_twnet_work **work;   /* [threads] */
    slfm_twnet_sample *samples; /* [threads] */
    float **item_grad;        /* [batch] per-item gradients */
    float *grad;              /* summed gradient */
    float *buffers;           /* [threads][4][9 crop^2]: crop, r, logits, dL/dlogits */
} slfm_twnet_trainer;

/* A fresh run: random initialisation from the seed. */
int slfm_twnet_trainer_init(slfm_twnet_trainer *t, const slfm_twnet_train_config *c);
/* Resume from a checkpoint written by slfm_twnet_trainer_save_checkpoint: its configuration replaces *c
 * (which, if not NULL, receives it). */
int slfm_twnet_trainer_resume(slfm_twnet_trainer *t, const char *checkpoint, slfm_twnet_train_config *c);
void slfm_twnet_trainer_free(slfm_twnet_trainer *t);

/* One step on the dataset; the mean loss terms over the batch are returned. */
int slfm_twnet_trainer_step(slfm_twnet_trainer *t, const slfm_twnet_dataset *d, slfm_twnet_loss_terms *terms);

/* Parameters + Adam state + step + configuration, written atomically (safetensors). */
int slfm_twnet_trainer_save_checkpoint(const slfm_twnet_trainer *t, const char *path);

/* The configuration as JSON (for metadata and logs); the caller frees. */
char *slfm_twnet_train_config_json(const slfm_twnet_train_config *c);

#endif
