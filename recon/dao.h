/* Digital adaptive optics inside iterative reconstruction (DAO; Wu et al., Cell 2021).
 *
 * An aberration displaces each view's image by the local wavefront slope over that view's sub-aperture;
 * the displacement varies slowly across the field. Given the current forward projections of the volume
 * (the "model") and the measured views, DAO estimates per view and per tile a shift map and resamples
 * the measured views so that the reconstruction sees an aberration-free light field:
 *  1. every view is cut into tiles x tiles tiles; each tile's correlation window extends `overlap` of a
 *     tile beyond it on each side (clipped to the view); the measured tile's displacement against the
 *     model tile is estimated by normalised cross-correlation with a sub-pixel peak (recon/xcorr.h:
 *     Tukey window, Fourier-interpolant Newton peak, `passes` correlations re-centred on the estimate);
 *  2. per tile, the centre view's shift and the defocus component kappa_t (u, v) are removed across the
 *     views (recon/shift_field.h); tiles whose correlation is below min_confidence (or whose centre-view
 *     tile is) get no weight in the fit;
 *  3. the maps are smoothed over neighbouring tiles (3 x 3 binomial, confidence-weighted, so unreliable
 *     tiles take their neighbours' values), clamped to max_correction, and upsampled to every pixel by
 *     bilinear interpolation between the window centres (where each estimate applies: the tile centres,
 *     moved inwards where a window is clipped at the view's border; constant beyond the outer ones);
 *  4. the measured view is warped, out(p) = in(p + s(p)), by cubic interpolation (recon/warp.h), clamped
 *     at 0 below (measurements are counts) and at the view's maximum above.
 * Shifts are in measurement samples: s is where the measured view shows what the model shows at p - s.
 *
 * Planned: create allocates every buffer and plan; estimate and warp allocate nothing. estimate runs in
 * parallel over (view, tile); warp handles one view and may be called concurrently for different views.
 * Inputs must be finite (the caller, RL, sanitises).
 */
#ifndef SLFM_RECON_DAO_H
#define SLFM_RECON_DAO_H

#include "recon/views.h"
#include "recon/xcorr.h"

#include <jansson.h>
#include <stdbool.h>

typedef struct {
    int tiles;               /* Nb: tiles per axis; 0: 3, reduced so that a tile keeps >= 16 samples */
    int max_shift;           /* search range per axis, samples; 0: 3 */
    double max_correction;   /* bound on |applied shift|, samples; 0: max_shift */
    double taper;            /* Tukey fraction of each correlation window; < 0: 0.5 */
    double overlap;          /* window margin beyond the tile per side, in tiles; < 0: 0.25 */
    int passes;              /* correlations per tile; 0: 2 */
    double min_confidence;   /* < 0: 0.2 */
    double whitening;        /* spectral whitening of the correlation (xcorr.h), [0, 1] */
    bool mean_reference;     /* remove the views' mean shift instead of the centre view's (shift_field.h) */
    int smooth_passes;       /* < 0: 1; 0 disables smoothing */
    bool keep_defocus;       /* true: do not remove kappa_t (u, v) */
    int threads;             /* 0: OpenMP default */
} slfm_dao_options;

typedef struct slfm_dao slfm_dao;

void slfm_dao_options_default(slfm_dao_options *opt);

/* views: [nviews] (u, v), one of them (0, 0); views are height x width. */
int slfm_dao_create(const slfm_view *views, int nviews, int height, int width, const slfm_dao_options *opt,
                    slfm_dao **out);
void slfm_dao_free(slfm_dao *d);

/* Estimates the maps of views[0..nviews) from model and measured ([nviews][h][w] each). */
int slfm_dao_estimate(slfm_dao *d, const float *model, const float *measured);

/* Clears the maps (no correction). */
void slfm_dao_reset(slfm_dao *d);

/* out (h x w) = view a of `in` warped by its map; out must not alias in. A view whose map is zero is
 * copied. */
void slfm_dao_warp(const slfm_dao *d, int a, const float *in, float *out);

int slfm_dao_tiles(const slfm_dao *d);
/* Node positions (window centres, samples) along y and x: [tiles] each. */
const double *slfm_dao_nodes_y(const slfm_dao *d);
const double *slfm_dao_nodes_x(const slfm_dao *d);

/* Applied map of view a: [tiles][tiles][2] (dy, dx). measured: the raw estimates; confidence [tiles^2]. */
const float *slfm_dao_map(const slfm_dao *d, int a);
const float *slfm_dao_measured(const slfm_dao *d, int a);
const float *slfm_dao_confidence(const slfm_dao *d, int a);
/* RMS over views and tiles of the applied shifts (samples). */
double slfm_dao_rms(const slfm_dao *d);

/* {"tiles":Nb,"units":...,"estimates":n,"defocus_per_u":[per tile],"views":[{"u","v","index",
 *  "applied":[[dy,dx] x Nb^2 row-major],"measured":[...],"confidence":[...]}]} (new reference). */
json_t *slfm_dao_maps_json(const slfm_dao *d);

#endif
