/* Self-supervised SeReNet training (the physics-driven module of Lu, Jin et al., Nature Methods 2025):
 * the network's volume is forward-projected through the angular PSFs of k randomly chosen views and
 * compared with those measured views under the mixed Poisson-Gaussian likelihood (recon/nll_mpg.h).
 *
 * One step, on one patch of h x w measurement pixels (batch 1, as the reference):
 *   1. forward: input views [V][h][w] -> depth decomposition -> network -> b (conv 9, [D][4h][4w])
 *      -> bilinear resize -> output [D][OH][OW], OH = round(h * nnum / scan) (recon/serenet.h); the
 *      volume is output_gain (100) times the output: the factor the reference scaling of inference
 *      multiplies by, so that `slfm recon` gives the volume in the forward model's units (expected
 *      photo-electrons per unit of projection), and an initial network (outputs ~0.01) starts within
 *      a decade or two of the data's scale instead of four;
 *   2. k of the V views, drawn without replacement from the trainer's generator;
 *   3. lambda = projector forward of the volume through those views (convolution with H_{a,d} summed
 *      over depths, bilinear resize OH -> h, align_corners=False: recon/projector.h);
 *   4. loss = mean over k h w pixels of L(meas, lambda) + nonneg_weight * mean(|b| - b);
 *   5. backward: loss gradient -> projector adjoint -> resize adjoint -> network (recon/serenet_backward.h);
 *   6. Adam (recon/adam.h) on the flat parameter buffer.
 * Not differentiated: the depth decomposition (its input is data).
 *
 * Determinism: every random choice (views per step, and the data source's crops, scalings and noise)
 * draws from the trainer's one generator, whose state is part of the checkpoint; every parallel
 * reduction has a fixed order. The same seed, data and thread count give the same weights bit for bit,
 * and a run resumed from a checkpoint continues exactly as the uninterrupted run.
 *
 * Ownership: the trainer keeps a pointer to the psf (which must outlive it) and owns its network,
 * optimiser state, projector and buffers.
 */
#ifndef SLFM_RECON_SERENET_TRAIN_H
#define SLFM_RECON_SERENET_TRAIN_H

#include "recon/adam.h"
#include "recon/nll_mpg.h"
#include "recon/projector.h"
#include "recon/psf.h"
#include "recon/rng.h"
#include "recon/serenet.h"

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef enum { SLFM_LR_CONSTANT = 0, SLFM_LR_COSINE = 1 } slfm_lr_schedule;

/* How a fresh run's weights start (ignored when the trainer is given starting weights):
 * DEFAULT: PyTorch's default weights, biases zero.
 * REFOCUS: the network starts as shift-and-add refocusing. Channel 0 of conv 1 is the mean of the V
 *   depth-decomposed views (the refocused stack), each later conv passes channel 0 on through its centre
 *   tap, and conv 9 carries the gain 1 / (output_gain * mean_a sum_d sum H_{a,d}) that makes the
 *   volume's projection match the views' mean; every other weight is PyTorch's default scaled by
 *   SLFM_REFOCUS_PERTURB (so every path has a gradient), biases zero. Training then starts from a
 *   volume that holds the sample's light at every depth it could come from, the same start as a
 *   back-projection, instead of from a random map. */
typedef enum { SLFM_INIT_DEFAULT = 0, SLFM_INIT_REFOCUS = 1 } slfm_init_kind;
#define SLFM_REFOCUS_PERTURB 0.1

typedef struct {
    int patch;                 /* measurement pixels per side of a training patch (h = w) */
    int views_per_step;        /* k views compared per step (reference code 13, paper 21); 1..V */
    slfm_loss_params loss;     /* NLL-MPG with the camera's (mu, sigma), or L1 / MSE */
    double nonneg_weight;      /* weight of mean(|b| - b) on conv 9's output (reference 1000) */
    double output_gain;        /* volume = output_gain * network output (100, as inference's scaling) */
    double lr, beta1, beta2, eps; /* Adam (1e-4, 0.9, 0.999, 1e-8) */
    slfm_lr_schedule schedule; /* constant, or cosine from lr to lr_final over total_steps */
    double lr_final;
    long long total_steps;     /* for the cosine schedule (and progress); > 0 */
    uint64_t seed;             /* weight initialisation and the trainer's generator */
    slfm_init_kind init;       /* a fresh run's initial weights (default: SLFM_INIT_DEFAULT) */
    size_t otf_cache_bytes;    /* projector OTF cache; 0: everything (stats.otf_bytes_all) */
} slfm_train_config;

/* The defaults above: patch 32, k 13, NLL-MPG with mu 100, sigma 2, nonneg 1000, Adam 1e-4, constant,
 * output gain 100, total 1000 steps, seed 1. */
void slfm_train_config_default(slfm_train_config *c);
int slfm_train_config_validate(const slfm_train_config *c, int nviews);
/* JSON object of every field (the caller frees); and back (absent fields keep their value). */
char *slfm_train_config_to_json(const slfm_train_config *c);
int slfm_train_config_from_json(slfm_train_config *c, const char *json, const char *source);

/* A source of training patches. next() fills input [V][h][w] (the network's input, scaled as at
 * inference: the 1 % quantile subtracted, plus any augmentation noise) and meas [V][h][w] (what the loss
 * compares with: ADU, camera offset included) drawing all its randomness from rng. A simulated source
 * may also fill expected [V][h][w], the noise-free expected photo-electrons (when expected is not NULL;
 * it returns 1 then, 0 if it does not know them): the trainer then reports the loss of the truth, the
 * floor the data loss approaches. */
typedef struct {
    void *ctx;
    int (*next)(void *ctx, slfm_rng *rng, float *input, float *meas, float *expected);
} slfm_train_source;

typedef struct {
    long long step;            /* after this step */
    double loss, data_loss, nonneg_loss;
    double oracle_loss;        /* data loss of the true expected counts on the same views (NAN: unknown) */
    double lr;
    double seconds_data, seconds_forward, seconds_project, seconds_backward; /* wall seconds of the parts */
} slfm_train_stats;

typedef struct slfm_serenet_trainer slfm_serenet_trainer;

/* init: the starting weights (copied; their V must equal psf->nviews), or NULL for cfg->init's
 * initialisation from cfg->seed. Model metadata (preset, views, nnum, scan) comes from the psf. */
int slfm_trainer_create(const slfm_train_config *cfg, const slfm_psf *psf, const slfm_serenet *init,
                        slfm_serenet_trainer **out);
void slfm_trainer_free(slfm_serenet_trainer *t);

/* One step on an explicit patch (input and meas as slfm_train_source describes; expected may be NULL). */
int slfm_trainer_step(slfm_serenet_trainer *t, const float *input, const float *meas, const float *expected,
                      slfm_train_stats *stats);
/* Draws a patch from the source (with the trainer's generator), then steps. */
int slfm_trainer_step_source(slfm_serenet_trainer *t, const slfm_train_source *src, slfm_train_stats *stats);

/* Loss and its parameter gradient for a patch with a given view subset, without updating anything (for
 * tests): *loss as in step 4, grad [num_params] overwritten. */
int slfm_trainer_loss_grad(slfm_serenet_trainer *t, const float *input, const float *meas, const int *views,
                           int k, double *loss, float *grad);

const slfm_serenet *slfm_trainer_net(const slfm_serenet_trainer *t);
slfm_serenet *slfm_trainer_net_mut(slfm_serenet_trainer *t); /* params may be edited (tests) */
const slfm_train_config *slfm_trainer_config(const slfm_serenet_trainer *t);
long long slfm_trainer_steps_done(const slfm_serenet_trainer *t);
slfm_rng *slfm_trainer_rng(slfm_serenet_trainer *t);
/* The trainer's projector (geometry: the patch's volume grid -> h x w), shared with data sources that
 * simulate measurements of the same geometry. Not reentrant: use it between steps only. */
slfm_projector *slfm_trainer_projector(slfm_serenet_trainer *t);
/* Shift table of the depth decomposition [V][D][2] in measurement pixels (from the psf's centroids). */
const float *slfm_trainer_shift(const slfm_serenet_trainer *t);

/* Checkpoints: safetensors with the model's tensors (PyTorch names), "adam.m" and "adam.v" [num_params],
 * and metadata {"format": "slfm-serenet-checkpoint", "version": "1", the model's metadata, "step",
 * "adam_t", "rng" (the generator's state, hex), "config" (slfm_train_config JSON), "extra" (the caller's
 * JSON string, e.g. the data source; may be NULL)}. Written atomically. */
int slfm_trainer_save_checkpoint(const slfm_serenet_trainer *t, const char *path, const char *extra);
/* Restores weights, optimiser state, generator and step count into a trainer created with the same
 * configuration (checked field by field against the file's; total_steps and lr_final may differ, e.g. to
 * extend a run). *extra (may be NULL) receives the file's extra string (malloc'd, NULL if none). */
int slfm_trainer_load_checkpoint(slfm_serenet_trainer *t, const char *path, char **extra);
/* Reads only the configuration and extra string of a checkpoint (to re-create its trainer). */
int slfm_checkpoint_read_config(const char *path, slfm_train_config *cfg, char **extra);

/* Writes the trained model (marked trained, the psf's metadata) as a model file (recon/serenet.h). */
int slfm_trainer_save_model(const slfm_serenet_trainer *t, const char *path);

#endif
