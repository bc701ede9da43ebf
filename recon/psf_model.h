/* The wave-optics light-field model behind slfm_psf_generate, exposed for tests, benchmarks and the
 * simulator: tuning knobs (the optimisations can be switched off for a naive baseline), statistics, and
 * the light-field image of a single point source.
 *
 * The model (docs/psf.md): objective field at the native image plane (recon/debye.h, or the 2-D pupil integral of
 * recon/pupil_field.h when aberrated), times the microlens array (recon/mla.h), propagated over f_ml by
 * the angular spectrum (recon/propagate.h), |.|^2, binned by the oversampling factor into sensor pixels,
 * normalised to unit sum per source, thresholded per depth, re-indexed into angular PSFs.
 */
#ifndef SLFM_RECON_PSF_MODEL_H
#define SLFM_RECON_PSF_MODEL_H

#include "recon/psf.h"

#include <stdbool.h>

typedef struct {
    /* Margin of the fine grid beyond the field's geometric support (plus the half-lenslet source
     * offset), in lenslet pitches. Covers the diffraction tails of the objective's field and the
     * spread of light over f_ml (about one pitch), so that FFT wrap-around is negligible. Default 3. */
    double margin_pitches;
    bool symmetry;        /* D4 mirror symmetry of source positions and U(-z) = conj U(z); default true */
    bool plan_per_call;   /* naive baseline: a new FFTW plan for every transform; default false */
    bool measure_plans;   /* FFTW_MEASURE plans (one per FFT size, 1-3 s of planning each) instead of
                             FFTW_ESTIMATE; default false: with padded rows ESTIMATE plans are as fast */
    bool pupil_quadrature; /* objective field by the 2-D pupil integral even for a perfect pupil (cross-check) */
    bool direct_debye;    /* naive baseline: Debye quadrature recomputed per depth, no shared J0 table */
    bool unpadded_rows;   /* benchmark: n x n arrays without the row padding that keeps ESTIMATE plans fast */
} slfm_psf_tuning;

void slfm_psf_tuning_default(slfm_psf_tuning *t);

typedef struct {
    double lost_fraction_max;   /* largest fraction of a source's light outside the grid's whole lenslets */
    int fft_size_min, fft_size_max, fft_sizes;  /* transform sizes used (n x n) and how many distinct */
    long long transforms;       /* 2-D FFTs executed */
    int sources_per_depth;      /* source positions computed per depth (28 of 169 with symmetry) */
    int debye_nodes;            /* Gauss-Legendre nodes of the radial Debye integral (0 if unused) */
    double seconds_field;       /* objective fields (Debye tables, 2-D pupil integrals) */
    double seconds_plans;       /* FFTW planning and transfer functions */
    double seconds_light_field; /* MLA, propagation, binning */
    double seconds_kernels;     /* normalisation, threshold, support, re-indexing */
} slfm_psf_stats;

/* slfm_psf_generate with tuning (NULL: defaults) and statistics (may be NULL). */
int slfm_psf_generate_tuned(const slfm_optics *optics, const slfm_psf_options *opt,
                            const slfm_psf_tuning *tuning, const slfm_progress *progress, slfm_psf **out,
                            slfm_psf_stats *stats);

/* The light-field (sensor) image of one point source at depth z_um and volume-grid offset (a, b)
 * (rows, columns) from the centre of the on-axis lenslet, |a|, |b| <= nnum/2, normalised to unit sum,
 * before any threshold. *img is malloc'd [side][side], side = (2 K + 1) nnum: sensor pixel (u, v) behind
 * lenslet (i, j) (i, j in -K..K, u, v in -c..c, c = nnum/2) is element
 * [(i + K) nnum + u + c][(j + K) nnum + v + c]. *lost: the fraction of the light that fell outside those
 * whole lenslets (may be NULL). The caller frees *img. */
int slfm_psf_source_image(const slfm_optics *optics, const slfm_psf_options *opt,
                          const slfm_psf_tuning *tuning, double z_um, int a, int b, float **img, int *side,
                          int *lenslets_k, double *lost);

/* The objective's intensity PSF |U|^2 on the volume grid's fine sampling at the native image plane
 * (object-space spacing pitch / (nnum oversampling M)), centred, [side][side] with side = 2 half + 1,
 * normalised to 1 at the focus of a perfect pupil. Same field as the generator uses. */
int slfm_psf_objective_intensity(const slfm_optics *optics, const slfm_psf_options *opt,
                                 const slfm_psf_tuning *tuning, double z_um, int half, float *out);

#endif
