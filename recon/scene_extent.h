/* Modelling only what a scene needs (issue 9, §3): which depths of a measurement hold signal, how high
 * its noise floor is, and SeReNet run over an occupied depth range only.
 *
 * Occupied depths (depth from focus along the views' disparity). A structure at depth d shows in view
 * a displaced by that view's PSF centroid shift s_(a,d); shifted back by s_(a,d) (the depth
 * decomposition), opposite views agree where the structure is in focus and their copies fall apart
 * where it is not, fastest for the widest baselines. The per-pixel coherence at depth d is the mean,
 * over the P antipodal view pairs (u, v), (-u, -v) with u^2 + v^2 >= 2, of the products
 * y_a(p + s_(a,d)) y_b(p + s_(b,d)), y = the view minus its mean (Keys cubic interpolation: bilinear
 * smooths more at half-pixel shifts than at whole ones and would bias the peaks; 0 outside), averaged
 * over 3 x 3 pixels. Each pixel votes for the depth where its coherence peaks, if that peak exceeds
 * noise_sigmas times the coherence's noise deviation sigma^2 / sqrt(9 P) (sigma: the views' noise, below)
 * and local_fraction of the largest peak within +-2 pixels (the skirts of a bright point reach far in
 * depth, their peaks are weak next to its own). A depth with a vote is occupied when the votes within
 * +-W planes of it number at least min_pixels, W the coherence's depth resolution: the box mean keeps a
 * pixel-sized structure coherent within +-1 pixel of misalignment, so its pixels vote anywhere over the
 * planes in which the widest pair's relative displacement changes by one pixel, W = ceil(1 / that
 * change per plane) (63x-1.4: 0.58 pixel per plane, W = 2). Counting each plane alone dropped the
 * planes of tubes that cross depths (each plane holds 1-2 of their votes: tubes at 20 photons on 15^2
 * views lost 0.016 MS-SSIM under SeReNet, docs/trade-63x-1.4.md). A point's coherence peaks at its own depth
 * whatever its brightness, so dim layers beside bright ones are kept; a uniform background adds
 * nothing (the means are removed); structures below the noise floor are not seen (they are the
 * noise). The range [first occupied, last occupied] is widened by `margin` planes on each side. No
 * occupied depth: the scene is empty (count 0). A noise estimate of 0 (e.g. sparse integer counts)
 * makes every positive coherence vote, which only widens the estimate.
 *
 * Noise floor: sigma of the views estimated robustly from horizontal neighbour differences
 * (1.4826 * median |v(y, x+1) - v(y, x)| / sqrt 2, pooled over all views): structures are smooth at the
 * sample spacing and cover a minority of the differences.
 *
 * Scale: the mean-free views are divided by their largest |value| first, so denormal or 1e30 inputs give
 * the same votes as any other scale (no underflow or overflow in the products).
 *
 * Thread count: each depth is summed in a fixed order and the per-pixel peaks merged by a total order
 * (value, then the smaller depth), so results do not depend on it.
 */
#ifndef SLFM_RECON_SCENE_EXTENT_H
#define SLFM_RECON_SCENE_EXTENT_H

#include "recon/progress.h"
#include "recon/serenet.h"
#include "recon/views.h"

#include <jansson.h>
#include <stdbool.h>

typedef struct {
    double noise_sigmas;  /* a pixel votes above this many coherence noise deviations; 0: 12. The
                             products' heavy tails, the correlation that interpolation and the box mean
                             bring and the maximum over depths put pure-noise peaks at up to ~13 of the
                             Gaussian estimate's deviations (test scenes, after excluding the border);
                             at 10 a few stray votes passed, at 20 planes of dim single-voxel beads got
                             none (tests/bench_scene_extent.c): 12 keeps the misses within the margin */
    long long min_pixels; /* votes that make a depth occupied (stray single pixels do not); 0: 3 */
    int margin;           /* planes added on each side of the occupied range; < 0: 2 */
    double local_fraction;/* a pixel whose peak is below this fraction of the largest within +-2 pixels
                             does not vote (the skirt of a brighter neighbour); 0: 0.25 */
    int vote_window;      /* votes within this many planes on each side count towards a plane's
                             min_pixels; 0: the coherence's depth resolution (see above); < 0: each plane
                             alone (the rule before session 6, which dropped the planes of tubes crossing
                             depths: 1-2 votes on each) */
} slfm_depth_extent_options;

typedef struct {
    int ndepths;                     /* depths examined */
    int signal_first, signal_last;   /* occupied depths before the margin; -1, -1 when none */
    int first, count;                /* the range to model: occupied plus margin, clipped; count 0: empty */
    double noise_sigma;              /* per-sample noise estimate of the views */
    double coherence_noise;          /* the per-pixel coherence's noise deviation, in units of the largest
                                        |view - its mean| squared (the views are normalised by it) */
    int pairs;                       /* antipodal view pairs used */
    long long pixels;                /* pixels that voted */
    int vote_window;                 /* the vote window used (planes on each side; 0: each plane alone) */
} slfm_depth_extent;

void slfm_depth_extent_options_default(slfm_depth_extent_options *opt);

/* views [nviews][vh][vw] (finite) with their angles [nviews] (u, v); shift [nviews][ndepths][2] (dy, dx)
 * in measurement pixels (SeReNet's table; for RL the psf centroids times scan / nnum). histogram: NULL
 * or [ndepths] receiving the votes per depth. opt may be NULL. Fails on non-finite views, bad sizes or
 * views without an opposite pair. */
int slfm_depth_extent_estimate(const float *views, const slfm_view *angles, int nviews, int vh, int vw,
                               const float *shift, int ndepths, const slfm_depth_extent_options *opt,
                               slfm_depth_extent *out, double *histogram);

/* The range from votes [ndepths] per depth (the estimate's last step, see above): a depth with a vote is
 * occupied when the votes within +-window planes (0: itself alone) number at least min_pixels; sets
 * out->signal_first/last (-1, -1: none), first/count (occupied plus margin on each side, clipped; count 0:
 * empty) and leaves out's other fields. */
void slfm_depth_votes_range(const long long *votes, int ndepths, long long min_pixels, int window, int margin,
                            slfm_depth_extent *out);

/* For callers that distrust non-finite samples (RL): replaces each NaN/Inf of views [nviews][plane] by the
 * mean of its view's finite samples (0 when none), which the estimate's mean removal makes neutral (a
 * clipped value would be a spike that outweighs the scene). Returns how many were replaced. */
long long slfm_views_fill_nonfinite(float *views, int nviews, size_t plane);

/* The whole range (depth skipping off): first 0, count ndepths. */
void slfm_depth_extent_full(int ndepths, slfm_depth_extent *out);

/* Robust per-sample noise sigma of views [nviews][vh][vw] (see above); 0 for views narrower than 2. */
double slfm_views_noise_sigma(const float *views, int nviews, int vh, int vw);

/* The level SeReNet's empty-tile skipping compares a patch's input with (slfm_serenet_options.empty_level,
 * in the units of the views minus their 1 % quantile): `sigmas` (0: 10) noise sigmas. On a pure-noise
 * background the 1 % quantile lies about 2.3 sigma below its mean, so the default is ~7.7 sigma above the
 * background: the largest of a million Gaussian samples is ~5 sigma. */
float slfm_serenet_noise_floor(const float *views, int nviews, int vh, int vw, double sigmas);

/* Depth planes on each side whose input an output plane of SeReNet depends on: nine 3x3x3 convolutions,
 * no resampling in depth. */
int slfm_serenet_depth_radius(void);

/* SeReNet over the depths [first, first + count) of the table plus the receptive radius on each side
 * (the planes needed for those outputs to equal a run over all depths), written into a malloc'd volume
 * [ndepths][*oh][*ow] (the caller frees) whose other planes are background (0). count 0: nothing is
 * computed and the volume is all background. net_first/net_count: NULL or the depths of the table the
 * network ran over; where they reach an end of the table it also ran over opt->depth_margin planes beyond
 * it (recon/serenet.h), an inner end has the real planes beyond for context. opt->work (when set) counts
 * the work done, and as macs_full the work of all ndepths with the margin at both ends. */
int slfm_serenet_reconstruct_depths(const slfm_serenet *net, const float *views, int vh, int vw, const float *shift,
                                    int ndepths, int first, int count, const slfm_serenet_options *opt,
                                    const slfm_progress *progress, float **out, int *oh, int *ow, int *net_first,
                                    int *net_count);

/* What was skipped, for volume metadata: {"depths": {"enabled", "examined", "signal_um": [first, last] or
 * null, "modelled_um": [first, last] or null, "modelled_planes", "margin_planes", "noise_sigma"}}; z_um
 * [ndepths]. New reference. */
json_t *slfm_depth_extent_json(const slfm_depth_extent *e, bool enabled, const double *z_um, int margin);

#endif
