/* preDAO: one-shot digital adaptive optics on a light field before any reconstruction.
 *
 * An aberrated pupil displaces each view's image roughly uniformly (each view sees the wavefront slope
 * over its own sub-aperture). preDAO estimates, per view, one global shift against the centre view and
 * resamples the views to undo it:
 *  1. shift s_a of view a against the centre view (0, 0) by FFT cross-correlation with a sub-pixel peak
 *     (recon/xcorr.h: Tukey window, linear correlation up to max_shift, Newton on the trigonometric
 *     interpolant, i.e. the peak on an infinitely upsampled grid; a second pass on the view resampled by
 *     the first estimate removes the window's bias);
 *  2. the defocus component kappa (u, v) and the centre view's shift (0 here) removed
 *     (recon/shift_field.h), views with a weak correlation (confidence < min_confidence) given no weight
 *     in the fit and no correction;
 *  3. the residual clamped to max_correction and each view resampled, out(p) = in(p + r_a), by
 *     separable cubic interpolation (recon/warp.h), clamped to the view's input range (no overshoot).
 * Shifts are in measurement-grid samples (the views' own pixels); multiply by nnum / scan for volume-grid
 * pixels.
 *
 * Thick samples. A thick sample's views are not one displaced image: structure at depth z moves by
 * kappa_z (u, v), so against the centre view the correlation is a ridge along (u, v) whose peak mixes
 * parallax with the aberration. With refocus_planes > 0 each view a is instead compared with a reference
 * that has its own parallax: the light field refocused to each parallax kappa_j (the mean over views b
 * of view b moved back by kappa_j (u_b, v_b)), moved out again by kappa_j (u_a, v_a) and summed over j,
 * with view a's own contribution left out. Every view's depth structure then lines up with its
 * reference, and what remains is its aberration shift (less the views' mean, removed with the centre
 * view's and the defocus part as above).
 *
 * Input policy: views must be finite; a NaN or Inf fails naming the view and pixel (preDAO does not
 * invent data; upstream stages sanitise). All-flat views (zero energy) get confidence 0 and no
 * correction.
 *
 * Planned: create makes the FFTW plans and every buffer; run allocates nothing and may be called for
 * every frame (not reentrant on one plan). Work is parallel over views; results do not depend on the
 * thread count.
 */
#ifndef SLFM_RECON_PREDAO_H
#define SLFM_RECON_PREDAO_H

#include "recon/psf.h"
#include "recon/views.h"
#include "recon/xcorr.h"

#include <jansson.h>
#include <stdbool.h>

typedef struct {
    int max_shift;           /* search range per axis in samples; 0: max(2, min(h, w) / 8) */
    double max_correction;   /* bound on |applied shift| in samples; 0: max_shift */
    double taper;            /* Tukey fraction of the window; < 0: 0.5 */
    slfm_peak_method peak;   /* SLFM_PEAK_FOURIER (default) */
    int passes;              /* correlations per view, each after resampling by the estimate so far
                                (xcorr.h: removes the window's pull to zero); 0: 2 */
    double min_confidence;   /* views below it are not corrected; < 0: 0.1 */
    double whitening;        /* spectral whitening of the correlation (xcorr.h), [0, 1] */
    bool mean_reference;     /* remove the views' mean shift instead of the centre view's (shift_field.h) */
    bool keep_defocus;       /* true: do not remove kappa (u, v) */
    int threads;             /* 0: OpenMP default */
    /* Reference of each view (see "Thick samples" above). refocus_planes 0: the centre view. >= 2: the
     * leave-one-out refocused reprojection over refocus_planes parallaxes evenly spaced in
     * [parallax_min, parallax_max] (samples per unit of u; slfm_predao_parallax_range gives the PSF's). */
    int refocus_planes;
    double parallax_min, parallax_max;
} slfm_predao_options;

typedef struct {
    float measured[2];       /* (dy, dx) against the centre view */
    float applied[2];        /* the correction applied: after defocus removal and clamping */
    float confidence;
    bool refined;            /* sub-pixel refinement succeeded */
} slfm_predao_shift;

typedef struct slfm_predao slfm_predao;

void slfm_predao_options_default(slfm_predao_options *opt);

/* views: [nviews] (u, v) of the input's channels, one of them (0, 0). Views are height x width. */
int slfm_predao_create(const slfm_view *views, int nviews, int height, int width, const slfm_predao_options *opt,
                       slfm_predao **out);
void slfm_predao_free(slfm_predao *p);

/* in, out: [nviews][height][width]; out may equal in. */
int slfm_predao_run(slfm_predao *p, const float *in, float *out);

/* The parallax range of a PSF's depths: per depth, kappa_d = the least-squares slope of its views'
 * centroids against (u, v), in measurement samples per unit of u; *lo, *hi the extremes over the depths.
 * Fails when no view is off-centre. */
int slfm_predao_parallax_range(const slfm_psf *psf, double *lo, double *hi);

/* Shifts of the last run: [nviews], valid until the next run or free. */
const slfm_predao_shift *slfm_predao_shifts(const slfm_predao *p);
double slfm_predao_defocus(const slfm_predao *p); /* kappa, samples per unit of u */

/* {"units":"measurement samples","defocus_per_u":k,"reference":{"u":0,"v":0},"views":[{"u","v","index",
 *  "measured":[dy,dx],"applied":[dy,dx],"confidence","refined"}...]} (new reference). volume_px_per_sample
 * (nnum / scan) > 0 adds "volume_px_per_sample" so readers can convert. */
json_t *slfm_predao_shifts_json(const slfm_predao *p, double volume_px_per_sample);

#endif
