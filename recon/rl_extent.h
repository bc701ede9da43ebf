/* Occupied depths for RL (issue 9 §3): the view-coherence votes of recon/scene_extent.h, unioned with the
 * planes a cheap pilot reconstruction finds bright.
 *
 * Why a pilot: the coherence votes once per view pixel, for the depth where the pixel's coherence peaks,
 * so a structure that runs steeply in z (a near-axial tube: few measurement pixels over many planes)
 * leaves fewer than min_pixels votes on each of its depths and those planes were dropped (tubes at 15^2
 * views: 0.88 MS-SSIM against 0.99 with full modelling, docs/trade-63x-1.4.md). A pilot RL over every
 * depth does not count pixels: it puts each structure's light at its depths, however few pixels it
 * covers laterally.
 *
 * Signal at all: the votes decide (their noise threshold is calibrated, tests/bench_scene_extent.c); no
 * vote: the scene is empty (count 0) and no pilot is run, so a blank or noise-only frame costs the votes
 * only. A pilot alone cannot tell noise from a dim scene: RL puts noise somewhere.
 *
 * Pilot: `pilot_iterations` RL iterations (the caller's RL options: variant, background, saturation,
 * roi; no DAO, no tolerance stop) over every depth of the psf, from the uniform start. Per plane d its
 * measure P_d = max over the plane of X_d minus the plane's median (the median is the plane's
 * background; the light of a structure in focus piles up at its voxels, out of focus it spreads). With
 * Q the lower quartile of the P_d (a typical empty plane, assuming a quarter of the depths hold no
 * structure; when they do, Q is signal and the cap below applies), a plane is occupied when
 *     P_d > min(plane_fraction max P, max(dim_fraction max P, noise_factor Q))
 * i.e. well above the empty planes (noise_factor Q), but never required above plane_fraction of the
 * peak (noisy data, or a sample filling the depth) and always above dim_fraction of it (the skirts of a
 * bright structure). The pilot counts only when it sees contrast: max P > noise_factor Q.
 * Measured (docs/trade-63x-1.4.md, 15^2 views of the wave-optics 63x-1.4 PSF): the pilot located every
 * sample's planes at 200 and 2000 photons (bubbles at 2000: planes 0..19, truth 0..11, where the votes
 * said 13..49), while the votes alone missed a steep tube's planes 72..100 and a dim bead layer; at 20
 * photons it misses dim ends whose measure is at the noise's.
 * Known weakness: RL piles noise at a PSF's degenerate depths (in the synthetic PSF of the tests, the
 * focal plane where every view's kernel coincides), which then look occupied: modelled, never dropped.
 *
 * The range modelled is [first occupied, last occupied] of the union of both estimates (no_votes: the
 * pilot's alone when it found planes), widened by the votes' margin.
 *
 * Cost: the pilot is its setup plus pilot_iterations x ndepths plane-iterations and must be counted in
 * any time or work figure (pilot_seconds). Callers continue RL over the modelled depths from the
 * pilot's volume (warm start) and run pilot_iterations fewer, so its iterations are not lost: `slfm
 * recon --method rl` and `slfm bench trade`'s rl+skip do, and their work is (pilot_iterations x ndepths
 * + (iterations - pilot_iterations) x count) / (iterations x ndepths). They continue on the pilot's own RL
 * object (slfm_rl_extent_estimate_keep, slfm_rl_extent_continue), narrowed to the modelled depths, so its
 * setup (projector, FFT plans, OTFs, sensitivities) is not paid a second time: on the 63x-1.4 trade grid
 * the time went from 0.77 of full RL-10's (a second setup) to 0.69 for 0.61 of the work, the rest being the
 * setup full RL pays too (docs/trade-63x-1.4.md).
 */
#ifndef SLFM_RECON_RL_EXTENT_H
#define SLFM_RECON_RL_EXTENT_H

#include "recon/psf.h"
#include "recon/rl.h"
#include "recon/scene_extent.h"

enum { SLFM_RL_EXTENT_MAX_PILOT = 8 };

typedef struct {
    slfm_depth_extent_options votes; /* the coherence estimate's (its margin is the range's) */
    int pilot_iterations;  /* full-depth RL iterations of the pilot (<= SLFM_RL_EXTENT_MAX_PILOT); 0: 1; < 0: no
                              pilot (votes only) */
    double plane_fraction; /* the threshold's cap, a fraction of the peak measure; 0: 0.1 */
    double dim_fraction;   /* the threshold's least value, a fraction of the peak; 0: 0.02 */
    double noise_factor;   /* the threshold over the measures' lower quartile; 0: 8 */
    bool no_votes;         /* the pilot's planes alone set the range (the votes still say whether there is
                              any signal, and are reported) */
} slfm_rl_extent_options;

typedef struct {
    slfm_depth_extent extent;      /* the union: signal_first/last, first/count (the range to model) */
    int votes_first, votes_last;   /* the coherence votes alone; -1, -1 when none */
    int pilot_first, pilot_last;   /* the pilot alone; -1, -1 when none (or no pilot) */
    int pilot_iterations;          /* done (0: no pilot) */
    double pilot_peak;             /* the largest plane measure P (output units) */
    double pilot_quartile;         /* the lower quartile Q of the P_d */
    double pilot_threshold;        /* a plane above it is occupied; 0 when the pilot saw no contrast */
    double votes_seconds;          /* the votes' wall time */
    double pilot_seconds;          /* the pilot's wall time, setup included */
    double pilot_setup_seconds;    /* of which its RL create and its run's setup (masks, sensitivities, start) */
    double pilot_iterate_seconds;  /* and its iterations */
    double pilot_rel_change[SLFM_RL_EXTENT_MAX_PILOT]; /* its slfm_rl_report rel_change per iteration */
    double pilot_iteration_seconds[SLFM_RL_EXTENT_MAX_PILOT]; /* its cumulative seconds (slfm_rl_report) */
} slfm_rl_extent;

void slfm_rl_extent_options_default(slfm_rl_extent_options *opt);

/* views: [psf->nviews][rl_opt->mheight][rl_opt->mwidth] as slfm_rl_run takes them (NaN/Inf allowed:
 * they are distrusted by the pilot and neutral for the votes). rl_opt: the RL the caller will run
 * (required: mheight, mwidth; its depth range, iterations, DAO, tolerance and callback are not used:
 * every depth is examined). opt may be NULL. plane_measure: NULL or [psf->ndepths] receiving P_d (0
 * without pilot); votes: NULL or [psf->ndepths] receiving the coherence votes. pilot_volume: NULL or
 * [psf->ndepths][h][w] of the RL geometry receiving the pilot's volume (written only when the pilot
 * ran). Fails on bad options (named), or when the votes or the pilot RL fail. */
int slfm_rl_extent_estimate(const slfm_psf *psf, const slfm_rl_options *rl_opt, const float *views,
                            const slfm_rl_extent_options *opt, slfm_rl_extent *out, double *plane_measure,
                            double *votes, float *pilot_volume);

/* As slfm_rl_extent_estimate, and hands the pilot's planned RL object to the caller in *pilot_rl (NULL
 * when no pilot ran; the caller frees it with slfm_rl_free, or passes it to slfm_rl_extent_continue). */
int slfm_rl_extent_estimate_keep(const slfm_psf *psf, const slfm_rl_options *rl_opt, const float *views,
                                 const slfm_rl_extent_options *opt, slfm_rl_extent *out, double *plane_measure,
                                 double *votes, float *pilot_volume, slfm_rl **pilot_rl);

/* How RL continues over the modelled depths after the pilot. */
typedef enum {
    SLFM_RL_CONTINUE_AUTO = 0, /* SHARED, unless a projector over o's depths alone would have a smaller FFT
                                  grid that saves more time over o's iterations than its own setup costs
                                  (about 2 iterations): iterations x (area ratio - 1) > 2 */
    SLFM_RL_CONTINUE_SHARED,   /* the pilot's object narrowed (slfm_rl_narrow): no second setup */
    SLFM_RL_CONTINUE_FRESH,    /* a new slfm_rl_create over o's depths (the pilot's object is freed) */
} slfm_rl_continue_mode;

/* The RL object for o (the caller's options over the modelled depths, its iterations those left after
 * the pilot): *pilot_rl narrowed (its setup - projector, FFT plans, OTFs, per-view sensitivities - reused)
 * or a new one, per mode. pilot_rl may be NULL or point to NULL (no pilot: a new object). On return
 * *pilot_rl is NULL (moved into *out or freed), also on failure; *out is the caller's (slfm_rl_free).
 * shared: NULL or set to whether the pilot's setup was reused. Both ways give the same volume from the
 * same warm start: bitwise when the grids agree (slfm_rl_narrow), else to float rounding. */
int slfm_rl_extent_continue(const slfm_psf *psf, slfm_rl **pilot_rl, const slfm_rl_options *o,
                            slfm_rl_continue_mode mode, slfm_rl **out, bool *shared);

/* The pilot's part of the metadata: {"pilot_iterations", "pilot_seconds", "votes_um": [first, last] or
 * null, "pilot_um": [first, last] or null} (z_um [psf->ndepths]); new reference. */
json_t *slfm_rl_extent_json(const slfm_rl_extent *e, const double *z_um);

#endif
