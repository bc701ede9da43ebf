/* Free-space propagation by the angular spectrum (Rayleigh-Sommerfeld) transfer function:
 *
 *   H(fy, fx) = exp(i k0 d (sqrt(1 - lambda^2 (fx^2 + fy^2)) - 1)),   zero for evanescent frequencies,
 *
 * the constant phase exp(i k0 d) dropped. Frequencies on an n-point FFT grid of spacing dx: f_q = q /
 * (n dx) for q < (n+1)/2, (q - n) / (n dx) above (FFTW's order). Exact for band-limited fields, unlike
 * the Fresnel approximation exp(-i pi lambda d f^2), from which it differs by k0 d (lambda f)^4 / 8
 * (0.04 rad at the largest angles behind a 63x/1.4 MLA). Convention: plane waves exp(+i 2 pi f x)
 * travel towards +x; a converging lens is exp(-i k0 r^2 / (2 f)).
 */
#ifndef SLFM_RECON_PROPAGATE_H
#define SLFM_RECON_PROPAGATE_H

#include <complex.h>

/* out: [n][n] in FFTW order. */
void slfm_angular_spectrum(int n, double dx_um, double wavelength_um, double distance_um, float complex *out);

#endif
