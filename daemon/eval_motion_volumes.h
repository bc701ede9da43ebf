/* The volume-level half of `slfm eval-motion` (issue 6 §3): how motion and its correction show in the
 * reconstructed volume, not only in the views.
 *
 * For each held-out sample and condition (static, rigid drift, non-rigid field) every view the SeReNet
 * model reads is simulated (daemon/motion_sim.h, the same sample, motion and noise seeds as the view-level
 * evaluation, on a smaller view: `lenslets`), corrected by each method (no correction, the classic
 * time-weighted algorithm at every r of the sweep, each TW-Net model), and reconstructed by SeReNet. Each
 * volume is scored (after the least-squares intensity scale, recon/metrics.h slfm_quality_scaled) against
 * two references:
 *   - the truth: the unwarped sample volume the views were simulated from;
 *   - the same SeReNet's reconstruction of the still, noise-free views: what the network would give with
 *     no motion and no noise, so that the reconstruction's own error is left out and only the effect of
 *     motion (and noise) remains.
 * The classic algorithm is reported at its best global r per condition (by PSNR against the truth: an
 * oracle choice, as at the view level). Every score keeps its samples, and two more tables give, against
 * the truth, each column minus no correction and minus that oracle on the same samples (mean, standard
 * error, samples above): a difference of means can then be told from the samples' spread.
 */
#ifndef SLFM_DAEMON_EVAL_MOTION_VOLUMES_H
#define SLFM_DAEMON_EVAL_MOTION_VOLUMES_H

#include "recon/motion.h"
#include "recon/optics.h"
#include "recon/psf.h"

#include <jansson.h>
#include <stdio.h>

enum { EVAL_VOLUMES_MAX_MODELS = 8, EVAL_VOLUMES_SWEEP = 11 };

typedef struct {
    const char *serenet_path;  /* the SeReNet model that reconstructs every volume */
    int lenslets;              /* view side in lenslets (views of 3 * lenslets pixels) */
    int samples, seed;         /* samples per condition (kinds cycle bubtub, beads, tubes, bubbles), first seed */
    double photons, rigid_px, nonrigid_px;
    slfm_motion_corrector *const *classic; /* [EVAL_VOLUMES_SWEEP] the classic algorithm at r = k / 10 */
    slfm_motion_corrector *const *nets;    /* [nmodels] per-pixel correctors (TW-Net models, adaptive TW) */
    const char *const *model_names;        /* [nmodels] the model file, or "adaptive" */
    const char *const *labels;             /* [nmodels] column headers ("TW-Net1", "adaptive") */
    int nmodels;
    int depth_margin;                      /* SeReNet's depth margin (slfm_serenet_options.depth_margin) */
} eval_volumes_options;

/* Runs the evaluation with the PSF of every view (psf must hold each view the model reads), prints its
 * table to `report` and progress to stderr, and returns its results as a JSON object in *out (the caller
 * owns it). Fails naming what was wrong (a model for other optics, a view the PSF lacks). */
int eval_motion_volumes(const slfm_optics *o, const slfm_psf *psf, const eval_volumes_options *opt, FILE *report,
                        json_t **out);

#endif
