/* FFT sizes that FFTW transforms fast. */
#ifndef SLFM_RECON_FFT_SIZE_H
#define SLFM_RECON_FFT_SIZE_H

/* The size m >= n (n >= 1) of the form 2^a 3^b 5^c 7^d with a >= 1 (even, so that real-to-complex
 * transforms split evenly) that minimises an estimate of FFTW's single-precision time, m log m times a
 * weight for the odd factors (measured on FFTW 3.3.10: 576 = 2^6 3^2 beats 560 = 2^4 5 7 by ~1.4x;
 * odd sizes are 2-3x slower). Searches [n, 2n]; returns -1 if n < 1 or n > 2^28. */
int slfm_fft_size(int n);

#endif
