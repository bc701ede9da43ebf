/* The PSF centroid table: for every selected view and depth, the (dy, dx) shift of the view's angular PSF
 * in volume-grid pixels (psf->centroid: the centre of mass of the view's un-thresholded light for a
 * generated PSF, see recon/psf.h). SeReNet's depth decomposition needs only this, so it travels on its own as
 * c.json:
 *   {"views":[{"u":0,"v":0,"index":84}, ...], "z_um":[...], "shift_px":[[[dy,dx] per depth] per view],
 *    "nnum":13, "scan":3, "volume_pixel_um":0.1221}
 * Views in spiral order (recon/views.h).
 * Ownership: loaders return a table the caller frees with slfm_centroids_free.
 */
#ifndef SLFM_RECON_CENTROIDS_H
#define SLFM_RECON_CENTROIDS_H

#include "recon/psf.h"
#include "recon/views.h"

typedef struct {
    int nviews;
    slfm_view *views;   /* [nviews] */
    int ndepths;
    double *z_um;       /* [ndepths] */
    float *shift;       /* [nviews * ndepths * 2]: (dy, dx) of view a, depth d at (a * ndepths + d) * 2 */
    int nnum, scan;
    double volume_pixel_um;
} slfm_centroids;

int slfm_centroids_from_psf(const slfm_psf *psf, slfm_centroids **out);
int slfm_centroids_load(const char *path, slfm_centroids **out);
int slfm_centroids_save(const slfm_centroids *c, const char *path);
void slfm_centroids_free(slfm_centroids *c);

#endif
