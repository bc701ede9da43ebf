/* Small FFTW helpers shared by the FFT users of recon.
 *
 * FFTW's planner (every fftwf_plan_* and fftwf_destroy_plan) is not thread-safe, and
 * fftwf_make_planner_thread_safe() does not take effect with Debian's fftw3f_omp (concurrent planning
 * still corrupts the heap; it does with fftw3f_threads). So every planner call in slfm holds
 * slfm_fftw_lock(). Executing an existing plan (fftwf_execute_dft on arrays of the planned alignment) is
 * thread-safe and needs no lock.
 */
#ifndef SLFM_RECON_FFT_UTIL_H
#define SLFM_RECON_FFT_UTIL_H

void slfm_fftw_init(void);

/* The process-wide planner lock (a plain mutex: do not nest). */
void slfm_fftw_lock(void);
void slfm_fftw_unlock(void);

/* Smallest n' >= n that FFTW transforms fast: 2^a 3^b 5^c 7^d with a multiple of 8 for n > 64 (and any
 * 2^a 3^b 5^c 7^d below that). */
int slfm_fft_good_size(int n);

#endif
