/* Small FFTW helpers shared by the FFT users of recon.
 *
 * FFTW's planner is not thread-safe; slfm_fftw_init() (idempotent, thread-safe) makes it so, once per
 * process, so that plans can be created while other threads execute or plan. Executing an existing plan
 * (fftwf_execute_dft on arrays of the planned alignment) is always thread-safe.
 */
#ifndef SLFM_RECON_FFT_UTIL_H
#define SLFM_RECON_FFT_UTIL_H

void slfm_fftw_init(void);

/* Smallest n' >= n that FFTW transforms fast: 2^a 3^b 5^c 7^d with a multiple of 8 for n > 64 (and any
 * 2^a 3^b 5^c 7^d below that). */
int slfm_fft_good_size(int n);

#endif
