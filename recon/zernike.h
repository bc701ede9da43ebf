/* Zernike polynomials in Noll's ordering and normalisation, for pupil aberrations.
 *
 * Z_j(rho, phi) = sqrt(n + 1) R_n^|m|(rho) * {1 (m = 0), sqrt(2) cos(m phi) (m > 0, even j),
 * sqrt(2) sin(|m| phi) (m < 0, odd j)}, orthonormal over the unit disc (mean of Z_j Z_k = delta_jk), so a
 * coefficient is the RMS of that term. j = 1 piston, 2/3 tilt, 4 defocus, 5/6 astigmatism, 7/8 coma,
 * 11 spherical.
 * Pupil coordinates in slfm: rho = sin(theta) / sin(alpha) (normalised pupil radius), phi measured from
 * the +x axis (volume columns) towards +y (volume rows, downwards), in the image-side frame of the
 * volume grid (recon/psf.h).
 */
#ifndef SLFM_RECON_ZERNIKE_H
#define SLFM_RECON_ZERNIKE_H

#include <stdbool.h>

/* Radial order n and signed azimuthal frequency m of Noll index j >= 1. */
void slfm_zernike_noll(int j, int *n, int *m);

/* Z_j at (rho, phi), rho in [0, 1]. */
double slfm_zernike(int j, double rho, double phi);

/* Wavefront in waves: sum_j coef[j] Z_j (coef[0] unused, j = 1 .. jmax). */
double slfm_zernike_wavefront(const double *coef, int jmax, double rho, double phi);

/* A wavefront regrouped by azimuthal order, for evaluation at many pupil points: with (px, py) =
 * rho (cos phi, sin phi), W = sum_m sum_p rho^p (a[m][p] cos(m phi) + b[m][p] sin(m phi)). */
enum { SLFM_ZERNIKE_NMAX = 12 };
typedef struct {
    int nmax;
    double a[SLFM_ZERNIKE_NMAX + 1][SLFM_ZERNIKE_NMAX + 1], b[SLFM_ZERNIKE_NMAX + 1][SLFM_ZERNIKE_NMAX + 1];
} slfm_wavefront;

/* coef[1..jmax] (waves); jmax must keep the radial order <= SLFM_ZERNIKE_NMAX (j <= 91). */
void slfm_wavefront_init(slfm_wavefront *w, const double *coef, int jmax);
/* W at pupil point (px, py) with rho^2 = px^2 + py^2 <= 1. */
double slfm_wavefront_eval(const slfm_wavefront *w, double px, double py);

/* True if any coefficient j >= 2 is nonzero (piston changes nothing measurable). */
bool slfm_zernike_any(const double *coef, int jmax);

#endif
