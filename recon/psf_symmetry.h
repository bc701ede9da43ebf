/* Mirror symmetries between the views of a PSF set, found numerically.
 *
 * For an aberration-free objective behind a lenslet centred on the axis, the kernel of view (-u, v) is
 * the kernel of (u, v) flipped top-bottom, (u, -v) flipped left-right and (-u, -v) rotated by 180°.
 * Aberrated pupils or a decentred MLA break this, so nothing is assumed: every view is compared with
 * the earlier class representatives under each transform, kernel by kernel, and shares a class only
 * where all its kernels match. The projector uses the classes to keep one OTF per class.
 */
#ifndef SLFM_RECON_PSF_SYMMETRY_H
#define SLFM_RECON_PSF_SYMMETRY_H

#include "recon/psf.h"

typedef enum {
    SLFM_MIRROR_NONE = 0,   /* K_a = K_rep */
    SLFM_MIRROR_FLIP_Y = 1, /* K_a[ky][kx] = K_rep[2r - ky][kx] */
    SLFM_MIRROR_FLIP_X = 2, /* K_a[ky][kx] = K_rep[ky][2r - kx] */
    SLFM_MIRROR_ROT180 = 3, /* K_a[ky][kx] = K_rep[2r - ky][2r - kx] */
} slfm_mirror;

/* Fills rep[a] (the representative view of a's class, rep[rep[a]] = rep[a], representatives are the
 * first view of their class in psf order) and how[a] (K_a = how[a](K_rep[a])) for every view, comparing
 * depths [depth_first, depth_first + depth_count): kernels match when every element differs by at most
 * rel_tol times the representative kernel's largest magnitude. Returns the number of classes, or -1
 * (out of memory). */
int slfm_psf_mirror_classes(const slfm_psf *psf, int depth_first, int depth_count, double rel_tol, int *rep,
                            slfm_mirror *how);

#endif
