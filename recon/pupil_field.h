/* The objective's field at its native image plane for any pupil (Zernike aberrations), by the 2-D pupil
 * integral evaluated with a quadrature that follows the pupil's circular edge exactly:
 *
 *   U(x, y; z) = 1 / (2 pi k^2 N) * integral over |k_t| < k sin(alpha) of
 *                cos(t)^(-1/2) exp(i k z cos t) exp(i 2 pi W(rho, phi)) exp(i (kx x + ky y)) dkx dky
 *
 * k = 2 pi n / lambda, k_t = (kx, ky) = k sin t (cos phi, sin phi), rho = sin t / sin alpha, W the wavefront
 * in waves (recon/zernike.h), N as in recon/debye.h so that U(0, 0; 0) = 1 for a perfect pupil. The
 * Cartesian pupil amplitude cos(t)^(-1/2) is the aplanatic (sine-condition) apodization of debye.h per unit
 * pupil area (d^2 k_t = k^2 cos t dOmega); with a perfect pupil this is the radial Debye integral.
 * Quadrature: kx = kmax sin s (the substitution removes the square-root behaviour at the edge), ky =
 * kmax cos s * u, Gauss-Legendre in s and u, about one node per radian of the largest phase excursion
 * kmax * (window half-width) in each. The sums over the nodes are evaluated on the output grid by two
 * passes of 1-D non-uniform FFTs (Gaussian gridding, oversampling 2, about 1e-9), so the field is neither
 * periodised nor aliased: unlike point samples on an FFT grid, no diffraction tail of a neighbouring
 * period folds back (docs/psf.md).
 * Orientation: x along volume columns, y along rows (downwards), phi from +x towards +y.
 * Ownership: slfm_pupil_field_create returns an evaluator (nodes and pupil values for one wavefront)
 * released with slfm_pupil_field_free; evaluation is thread-safe and parallel inside.
 */
#ifndef SLFM_RECON_PUPIL_FIELD_H
#define SLFM_RECON_PUPIL_FIELD_H

#include "recon/optics.h"

#include <complex.h>

typedef struct slfm_pupil_field slfm_pupil_field;

/* zernike_waves: [jmax + 1] (index = Noll j) or NULL (perfect pupil). Output grids have spacing dx_um
 * (object space) and half-size <= max_half samples. */
int slfm_pupil_field_create(const slfm_optics *o, const double *zernike_waves, int jmax, double dx_um,
                            int max_half, slfm_pupil_field **out);
void slfm_pupil_field_free(slfm_pupil_field *p);

/* out: [2 half + 1]^2, element (half + my, half + mx) = U at object offset (my dx, mx dx). */
int slfm_pupil_field_eval(const slfm_pupil_field *p, double z_um, int half, float complex *out);

/* Largest transverse ray deviation of the wavefront, object-space micrometres: (lambda / NA) max |grad W|
 * over the pupil (W in waves, gradient in normalised pupil coordinates). Sizes the field's support. */
double slfm_pupil_ray_deviation_um(const slfm_optics *o, const double *zernike_waves, int jmax);

#endif
