/* Richardson-Lucy reconstruction along angular PSFs ("iterative tomography", Wu et al., Cell 2021),
 * optionally with digital adaptive optics (recon/dao.h).
 *
 * Model: the selected views y_a (measurement grid) of a volume X (volume grid, the psf's depths or a
 * subset) are Poisson with means H_a X (recon/projector.h). A trust mask m_a in [0, 1] per measured
 * sample says which samples enter the likelihood (0: unknown - NaN/Inf input, saturated, or the margin
 * around the field); s_a = H_a^T m_a is view a's sensitivity.
 *
 * Variants (one "iteration" visits every selected view once):
 *  - SEQUENTIAL (default): views in the psf's order, which is the centre-out spiral of recon/views.h;
 *    for each view
 *        c = H_a^T (m_a y_a / H_a X) / s_a,        X <- max(X (1 - w_a + w_a c), floor)
 *    a relaxed single-view RL step (an ordered-subsets EM with one view per subset).
 *  - SIMULTANEOUS: one update per iteration from all views, each weighted by w_a:
 *        X <- max(X sum_a w_a H_a^T (m_a y_a / H_a X) / sum_a w_a s_a, floor)
 *  - STANDARD: SIMULTANEOUS with every w_a = 1: textbook ML-EM for the joint Poisson likelihood with the
 *    trust mask, which decreases the negative log-likelihood at every iteration.
 * View weight: w_a = relaxation * E_a / max_b E_b, E_a = sum over the reconstructed depths of view a's
 * kernel sums (the fraction of a point's light view a collects). Outer views collect less light, so
 * their noisier ratios move the volume less. Views are skipped when outside the optics' pupil mask
 * (u^2 + v^2 > view_radius^2), when E_a < min_view_energy * max E, beyond the first max_views of the
 * spiral, or when their trust mask is all zero.
 *
 * Start: a uniform volume X0 = sum m y / sum_a <m_a, H_a 1> (the predicted flux equals the measured),
 * or, with warm = true, the volume passed in (the previous frame of a time series), floored.
 * Stop: after `iterations`, or earlier when ||X_k - X_(k-1)||_1 / ||X_(k-1)||_1 < tolerance.
 * Limits: a subset of the psf's depths (depth_first, depth_count) and a region of the input views
 * (roi_*, plus `margin` samples of context around it that are reconstructed but not returned, trusted
 * where the input has data and untrusted beyond its border).
 *
 * Numerics (the epsilon policy). Measurements have the background subtracted and are clamped at 0, then
 * divided by their largest trusted value (RL is scale-equivariant, so this changes nothing but keeps
 * float sums far from overflow and denormals; the result is scaled back). Forward projections are
 * floored at 1e-7 (of the brightest measurement) before dividing; voxels whose sensitivity is below
 * 1e-6 of the view's (variant's) largest are left unchanged; the volume is floored at floor_rel times
 * the uniform start (so every voxel can still grow). Sums accumulate in double.
 * Input policy: NaN and +-Inf measurements are sanitised with a warning (slfm_warn): they get trust 0
 * and so carry no information. Samples >= `saturation` (when set) get trust 0 too. A frame with no
 * trusted signal (all zero) gives an all-zero volume. The output is finite: scaled-back values above
 * FLT_MAX are clamped there (with a warning).
 *
 * Planned: create validates, selects views, builds the projector (FFT plans, OTF cache) and allocates
 * every buffer, including the per-view sensitivities when they fit sensitivity_cache_bytes (otherwise
 * each is recomputed when used: one more back projection per view update). run allocates nothing and
 * can be called frame after frame (sensitivities are reused while the trust mask is all ones).
 * Not reentrant on one object. Ownership: the psf must outlive the object.
 */
#ifndef SLFM_RECON_RL_H
#define SLFM_RECON_RL_H

#include "recon/dao.h"
#include "recon/progress.h"
#include "recon/psf.h"

#include <jansson.h>
#include <stdbool.h>
#include <stddef.h>

typedef enum {
    SLFM_RL_SEQUENTIAL = 0,
    SLFM_RL_SIMULTANEOUS = 1,
    SLFM_RL_STANDARD = 2,
} slfm_rl_variant;

typedef struct slfm_rl slfm_rl;

typedef struct {
    slfm_rl_variant variant;
    int iterations;              /* maximum number of iterations (>= 1); 0: 10 */
    double tolerance;            /* relative-change stop; 0: run every iteration */
    int mheight, mwidth;         /* input views' size (measurement grid), required */
    int depth_first, depth_count;/* psf depths reconstructed; count 0: all from depth_first */
    int roi_y, roi_x, roi_h, roi_w; /* region of the input views, samples (multiples of the scan: whole
                                       lenslets); roi_h = roi_w = 0: all */
    int margin;                  /* context samples around the roi (a multiple of the scan) */
    int max_views;               /* the first K views of the psf's spiral; 0: all */
    double min_view_energy;      /* < 0: 0.02 */
    double relaxation;           /* 0: 1; within (0, 1] */
    double background;           /* subtracted from every measurement */
    double saturation;           /* samples >= this get trust 0; 0: no limit */
    double floor_rel;            /* 0: 1e-6 */
    bool dao;                    /* digital adaptive optics from iteration dao_first_iteration on */
    int dao_first_iteration;     /* 0: 2 (the first iteration's volume is the first model) */
    slfm_dao_options dao_options;
    size_t sensitivity_cache_bytes; /* 0: 2 GiB */
    size_t otf_cache_bytes;      /* the projector's; 0: its default */
    int threads;                 /* 0: OpenMP default */
    /* Called after every iteration (not timed); nonzero stops the run (it then succeeds with the
     * iterations so far). slfm_rl_current_volume gives the volume. */
    int (*on_iteration)(void *ctx, const slfm_rl *rl, int iteration);
    void *on_iteration_ctx;
} slfm_rl_options;

typedef struct {
    int iterations;              /* done */
    bool converged;              /* stopped by the tolerance */
    bool empty;                  /* no trusted signal: the volume is all zero */
    bool output_clamped;         /* values above FLT_MAX were clamped */
    int views_used;
    long long nonfinite_samples, saturated_samples, untrusted_samples;
    double scale;                /* the normalisation divisor (largest trusted measurement) */
    double initial_value;        /* the uniform start, in output units */
    double setup_seconds;        /* masks, sensitivities, start */
    bool sensitivities_cached;
    const double *rel_change;    /* [iterations]: ||X_k - X_(k-1)||_1 / ||X_(k-1)||_1 */
    const double *nll;           /* [iterations]: Poisson NLL sum m (f - y ln f) of the forward projections
                                    used by iteration k, on the normalised data (affine in the true NLL);
                                    for SIMULTANEOUS/STANDARD it is the NLL of X_(k-1), for SEQUENTIAL a
                                    running sum over the sweep */
    const double *seconds;       /* [iterations]: cumulative wall time after iteration k, setup included */
    double dao_rms;              /* RMS of the last applied DAO maps (samples); 0 without DAO */
} slfm_rl_report;

void slfm_rl_options_default(slfm_rl_options *opt);

int slfm_rl_create(const slfm_psf *psf, const slfm_rl_options *opt, slfm_rl **out);
void slfm_rl_free(slfm_rl *rl);

/* Re-targets a planned RL object to opt without planning again (issue 9 §3: RL over the occupied depths
 * after a full-depth pilot pays the setup once). opt's depths must lie within those rl was created for;
 * besides them, only iterations, tolerance, max_views, min_view_energy, relaxation, background,
 * saturation, floor_rel, the DAO settings and the callback may differ from create's options (variant,
 * views' size, roi, margin, threads and the cache sizes are planned: a difference fails, named).
 * The views and their weights are selected again over the new depths, exactly as create would; the
 * projector keeps its FFT grid, plans and cached OTFs (slfm_projector_set_depths); the per-view
 * sensitivities of an all-ones trust mask (SEQUENTIAL, cached) are kept as the new depths' slices of
 * the old ones, so the next run's setup skips its back projections (any other case recomputes them
 * there). DAO is created anew over the selected views when opt asks for it. The next run starts from
 * scratch or from the warm volume passed to it (shape: the new geometry); slfm_rl_current_volume gives
 * zeros until then. Results equal those of slfm_rl_create(psf, opt) followed by the same run bitwise
 * when a projector over the new depths alone would choose the same FFT grid (slfm_projector_grid: kernels
 * of the new depths reaching the volume's size, as on the 63x-1.4 trade grid) and mirror classes,
 * otherwise to float rounding. Allocates only when the selection grows or iterations exceed what was
 * allocated. On failure rl is unchanged (still usable as before). */
int slfm_rl_narrow(slfm_rl *rl, const slfm_rl_options *opt);

/* What create planned: slfm_rl_narrow may use any sub-range of these depths. */
typedef struct {
    int depth_first, depth_count; /* psf depths */
    int height, width;            /* the volume grid of the roi plus its margin (the projector's), pixels */
    int fft_h, fft_w;             /* the projector's padded FFT grid */
} slfm_rl_plan;

void slfm_rl_planned(const slfm_rl *rl, slfm_rl_plan *plan);

/* Shape of the returned volume: [depth][height][width] (the roi on the volume grid). */
void slfm_rl_geometry(const slfm_rl *rl, int *depth, int *height, int *width);
int slfm_rl_views_used(const slfm_rl *rl);
/* psf view index of the k-th used view, and its weight w. */
int slfm_rl_view(const slfm_rl *rl, int k, double *weight);

/* measured: [psf->nviews][mheight][mwidth], views in the psf's order (unused views are ignored).
 * trust: NULL or the same shape, weights in [0, 1] (multiplied into the mask).
 * volume: [depth][height][width] of slfm_rl_geometry; read when warm, written with the result.
 * report: may be NULL; its arrays stay valid until the next run or free. */
int slfm_rl_run(slfm_rl *rl, const float *measured, const float *trust, float *volume, bool warm,
                const slfm_progress *progress, slfm_rl_report *report);

/* The current volume (output units, roi only) into out [depth][height][width]: for on_iteration. */
void slfm_rl_current_volume(const slfm_rl *rl, float *out);

/* The DAO state (maps of the last estimate), or NULL without DAO. */
const slfm_dao *slfm_rl_dao(const slfm_rl *rl);

/* The options and report as JSON (for volume metadata); new reference. */
json_t *slfm_rl_report_json(const slfm_rl *rl, const slfm_rl_report *report);

#endif
