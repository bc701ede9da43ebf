/* Wave-optics angular (phase-space) PSFs of a scanning light-field microscope.
 *
 * Coordinates and conventions
 * - z (µm): axial offset of a point source from the native object plane; positive z is farther from
 *   the objective (deeper into the sample). Depth index d runs over optics.z_min_um + d * z_step_um.
 * - Lateral positions are on the volume grid (pixel = slfm_optics_volume_pixel_um(): sensor pixel / M),
 *   y the row (downwards, the direction of the view coordinate u), x the column (direction of v).
 * - Views are the selected angles in spiral order (recon/views.h); psf->views[a] is view a.
 * - The kernel of view a at depth d is a (2r+1) x (2r+1) row-major float array, r = radius[d]
 *   (the same support for every view at that depth), centred: element [ky][kx] is the light that a
 *   unit point source at volume position (y0, x0), depth d, puts into the full-resolution view a at
 *   (y0 + ky - r, x0 + kx - r). The forward model of one view on the volume grid is therefore the
 *   convolution  view_a = sum_d vol_d (*) H_{a,d}.
 * - Flux: each source position's light-field image is normalised to unit sum before thresholding
 *   (values below 0.5 % of the per-depth maximum are zeroed), so sampling the full-resolution view at
 *   the lenslet pitch (every nnum pixels) gives the fraction of the source's photons that reach
 *   sensor pixel (u, v): summed over all nnum^2 views and the nnum^2 sub-lenslet source positions,
 *   sum_a sum H_{a,d} <= nnum^2. The unit sum is over the whole sensor plane: the generator divides
 *   by the source's total light (Parseval on the pupil), so kernels do not depend on the extent of
 *   the computed grid; the faint diffraction tails beyond it (about 1 %) are the only light missing.
 * - centroid[(a * ndepths + d) * 2 + {0, 1}] = (dy, dx), volume pixels from the kernel's centre: the
 *   per-depth shifts SeReNet's depth decomposition uses. Two definitions, told apart by
 *   centroid_of_kernels:
 *   - false (slfm_psf_generate, and files written from it): the centre of mass of the view's physical,
 *     un-thresholded light over the whole computed grid. The threshold is a storage and compute
 *     optimisation of the kernels; it would bias the centroid (it removes the low inner skirt of an
 *     off-axis view and keeps the higher outer one: ~1.5 % of the slope for 63x-1.4), so the table
 *     does not depend on it.
 *   - true (after slfm_psf_update_centroids, for kernels edited in memory): the centre of mass of the
 *     stored kernels, sum k[ky][kx] (ky - r, kx - r) / sum k.
 *
 * Ownership: slfm_psf_generate and slfm_psf_load return a psf the caller releases with slfm_psf_free.
 */
#ifndef SLFM_RECON_PSF_H
#define SLFM_RECON_PSF_H

#include "recon/optics.h"
#include "recon/progress.h"
#include "recon/views.h"

#include <stdbool.h>
#include <stddef.h>

enum { SLFM_ZERNIKE_MAX = 37 };

typedef struct {
    /* View selection: views with u^2 + v^2 <= view_radius^2; < 0 means optics.view_radius.
     * The simulator asks for every view (radius = nnum) to synthesise complete raw frames. */
    double view_radius;
    /* Pupil aberration: Zernike coefficients in waves RMS, Noll indices 1..SLFM_ZERNIKE_MAX
     * (zernike_waves[j] multiplies Z_j; index 0 unused). All zero: an aberration-free objective. */
    double zernike_waves[SLFM_ZERNIKE_MAX + 1];
    /* Relative threshold on each depth's maximum below which kernel values are zeroed (default 0.005
     * when 0); negative disables it. */
    double threshold;
    int threads; /* 0: OpenMP default */
} slfm_psf_options;

typedef struct {
    slfm_optics optics;
    int nviews;
    slfm_view *views;    /* [nviews], spiral order */
    int ndepths;
    double *z_um;        /* [ndepths] */
    int *radius;         /* [ndepths] kernel half-size */
    size_t *offset;      /* [nviews * ndepths] start of kernel (a, d) in data, in floats */
    float *data;         /* all kernels */
    size_t data_len;     /* floats in data */
    float *centroid;     /* [nviews * ndepths * 2] (dy, dx), volume pixels */
    bool centroid_of_kernels; /* centroid[] is the stored kernels' centre of mass, not the light's (above) */
    double zernike_waves[SLFM_ZERNIKE_MAX + 1]; /* the pupil it was computed with */
} slfm_psf;

void slfm_psf_options_default(slfm_psf_options *opt);

/* Computes the angular PSFs of every selected view at every depth of the optics' z range. */
int slfm_psf_generate(const slfm_optics *optics, const slfm_psf_options *opt, const slfm_progress *progress,
                      slfm_psf **out);

static inline const float *slfm_psf_kernel(const slfm_psf *psf, int view, int depth)
{
    return psf->data + psf->offset[(size_t)view * psf->ndepths + depth];
}

static inline int slfm_psf_side(const slfm_psf *psf, int depth) { return 2 * psf->radius[depth] + 1; }

/* Allocates an empty psf with the given geometry (kernels zeroed, centroids zero, centroid_of_kernels
 * false: fill the table, or call slfm_psf_update_centroids once the kernels are set). For tests and loaders.
 * views may be NULL (then nviews views are taken from the optics' selection, which must match). */
int slfm_psf_alloc(const slfm_optics *optics, int nviews, const slfm_view *views, int ndepths,
                   const double *z_um, const int *radius, slfm_psf **out);

/* Recomputes centroid[] as the stored kernels' centres of mass and sets centroid_of_kernels (for
 * kernels edited in memory; a generated table is the un-thresholded light's, see above). */
void slfm_psf_update_centroids(slfm_psf *psf);

/* File (format version 2): float32 BigTIFF, one page per kernel in its own depth's size
 * (2 radius[d] + 1)^2, pages ordered view-major (page a * ndepths + d), no padding. Page 0's
 * ImageDescription is JSON: optics, views, z list, radii, pixel sizes, the centroid table and which
 * definition it follows ("centroid_of": "light" or "kernels"), the pupil. tifffile reads every page
 * with its own shape (pages of one size form a series). Deflate compression is optional (the kernels
 * are mostly zeros outside each view's light: 63x-1.4 files are 12-23x smaller; see docs/psf.md).
 * Loading reads the directory chain once, then the pages on parallel threads (each seeks once to its
 * run of pages and walks on), and checks page count, every page's size against its depth's radius,
 * pixel type, finite non-negative values and the metadata (optics re-validated, z list, views, radii;
 * a "kernels" centroid table against the kernels' centres of mass, a "light" table for plausibility:
 * within the objective's geometric cone at that depth or the kernel, plus two lenslets), with
 * one-line errors naming the file and the field or page. */
typedef struct {
    bool deflate; /* deflate (zlib) pages; default true */
} slfm_psf_save_options;

void slfm_psf_save_options_default(slfm_psf_save_options *opt);
int slfm_psf_save_with(const slfm_psf *psf, const char *path, const slfm_psf_save_options *opt);
int slfm_psf_save(const slfm_psf *psf, const char *path); /* default options */
int slfm_psf_load(const char *path, slfm_psf **out);

void slfm_psf_free(slfm_psf *psf);

#endif
