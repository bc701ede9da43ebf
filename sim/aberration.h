/* Pupil aberrations for simulated measurements, as Zernike coefficients (Noll indices, waves RMS) for
 * slfm_psf_options.zernike_waves.
 *
 * The default mix for an RMS of W waves: coefficients of Noll indices 5..15 (astigmatism, coma, trefoil,
 * primary spherical, secondary astigmatism, quadrafoil; piston, tip, tilt and defocus are left out: they
 * only move or refocus the image), drawn N(0, 1) / n (n the radial order, so low orders dominate) from the
 * seed and scaled so that sqrt(sum c_j^2) = W (Noll-normalised Zernikes: this is the wavefront RMS).
 */
#ifndef SLFM_SIM_ABERRATION_H
#define SLFM_SIM_ABERRATION_H

#include "recon/psf.h"

#include <jansson.h>
#include <stdint.h>

enum { SLFM_ABERRATION_FIRST_NOLL = 5, SLFM_ABERRATION_LAST_NOLL = 15 };

/* Radial order n of Noll index j >= 1. */
int slfm_zernike_noll_order(int j);

/* zernike[0..SLFM_ZERNIKE_MAX] (index 0 unused) <- the default random mix with RMS rms_waves. */
int slfm_aberration_random(double rms_waves, uint64_t seed, double zernike[SLFM_ZERNIKE_MAX + 1]);

/* RMS of a coefficient set (excluding piston). */
double slfm_aberration_rms(const double zernike[SLFM_ZERNIKE_MAX + 1]);

/* {"rms_waves":..,"noll":{"5":c5,...}} with the non-zero coefficients; the caller decrefs. */
json_t *slfm_aberration_to_json(const double zernike[SLFM_ZERNIKE_MAX + 1]);

#endif
