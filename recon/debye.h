/* The objective's field at its native image plane: scalar Debye integral of an aplanatic objective for a
 * point source on the axis at depth z, aberration-free (radially symmetric).
 *
 *   U(r, z) = (1/N) * integral_0^alpha sqrt(cos t) exp(i k z cos t) J0(k r sin t) sin t dt
 *
 * alpha = asin(NA / n), k = 2 pi n / lambda, r the lateral distance in object space (the field at image
 * radius M r), N = integral_0^alpha sqrt(cos t) sin t dt so that U(0, 0) = 1.
 * Apodization sqrt(cos t): the Abbe sine condition. For an emitting point the pupil amplitude per unit
 * pupil area is 1/sqrt(cos t) (uniform power per solid angle, pupil radius ~ sin t), and the image-side
 * integral over the pupil area (d area ~ sin t cos t dt) turns it into sqrt(cos t) sin t dt.
 * Sign of z (recon/psf.h): positive z is farther from the objective; its image forms before the native
 * image plane, so the field there diverges, phase +k0 rho^2 / (2 delta) with the convention of a
 * converging lens exp(-i k0 rho^2 / (2 f)) and plane waves exp(+i 2 pi f x).
 * Symmetry: U(r, -z) = conj(U(r, z)) exactly; the evaluator computes |z| once and conjugates.
 * The integral runs over [0, alpha] with Gauss-Legendre nodes chosen from the largest phase excursion
 * (k r_max sin alpha + k |z|_max (1 - cos alpha)), about one node per radian plus 48.
 *
 * Units: micrometres. Ownership: slfm_debye_create returns an evaluator freed with slfm_debye_free;
 * evaluation is thread-safe (read-only).
 */
#ifndef SLFM_RECON_DEBYE_H
#define SLFM_RECON_DEBYE_H

#include "recon/optics.h"

#include <complex.h>

typedef struct slfm_debye slfm_debye;

/* A radial evaluator on r_m = m * dr_um, m = 0 .. nr-1 (nr = floor(r_max_um / dr_um) + 2), for depths
 * |z| <= z_abs_max_um. It caches w_q sin t_q sqrt(cos t_q) J0(k r_m sin t_q) (nr x nodes doubles), so
 * every depth costs one complex matrix-vector product. */
int slfm_debye_create(const slfm_optics *o, double r_max_um, double dr_um, double z_abs_max_um,
                      slfm_debye **out);
void slfm_debye_free(slfm_debye *d);

int slfm_debye_count(const slfm_debye *d);    /* nr */
double slfm_debye_step_um(const slfm_debye *d);
int slfm_debye_nodes(const slfm_debye *d);    /* quadrature nodes */

/* U(r_m, z) for m = 0 .. count-1 (count <= nr) into out[count]. |z| must not exceed z_abs_max_um.
 * Returns 0, or -1 (count or z out of range, out of memory). */
int slfm_debye_radial(const slfm_debye *d, double z_um, int count, double complex *out);

/* Independent single-point evaluation with `nodes` Gauss-Legendre nodes (0: chosen from r and z), for
 * tests and the naive baseline. Same normalisation. */
double complex slfm_debye_point(const slfm_optics *o, double r_um, double z_um, int nodes);

/* U(m dr, z) for m = 0 .. count-1 by direct quadrature at this depth only (no table, no conjugation):
 * the naive baseline of the benchmark and a cross-check. Returns 0 or -1 (out of memory). */
int slfm_debye_profile_direct(const slfm_optics *o, double z_um, double dr_um, int count, double complex *out);

/* Gauss-Legendre nodes x[n] and weights w[n] on [a, b] (Newton iteration on P_n). */
void slfm_gauss_legendre(int n, double a, double b, double *x, double *w);

#endif
