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

/* Sets FFTW up once per process, before any plan: fftwf_init_threads (it changes the global planner, so it
 * cannot run beside another thread's planning) and the planner hook. slfm_fftw_lock calls it. */
void slfm_fftw_init(void);

/* Reproducible planning. FFTW_MEASURE times candidate algorithms while planning and keeps the fastest;
 * which one wins depends on timing noise and on buffer addresses (ASLR), and the candidates round
 * differently. So two runs of the same RL reconstruction can differ (by up to ~2e-4 of the peak after one
 * iteration: RL's ratio y / Hx amplifies the last-bit differences at nearly dark pixels). In reproducible
 * mode every plan that would be measured is made with FFTW_ESTIMATE instead, a deterministic choice: the
 * same input, build and machine give the same bytes, at some speed (RL ~25 % slower at 48^2 views).
 * Process-wide; affects plans made after the call (set it before creating projectors or RL operators).
 * The environment variable SLFM_FFT_REPRODUCIBLE=1 turns it on at the first slfm_fftw_init().
 * One projector can plan by estimate in any mode (slfm_projector_options.plan_by_estimate): the
 * simulators of data do, so that their output is the same bytes in every process. */
void slfm_fft_set_reproducible(int on);
int slfm_fft_reproducible(void);
/* For commands whose promise is determinism (training: the same seed, data and thread count give the
 * same weights bit for bit, across processes and through resume): reproducible mode unless the
 * environment sets SLFM_FFT_REPRODUCIBLE (=0: measured plans). */
void slfm_fft_default_reproducible(void);
/* FFTW_MEASURE, or FFTW_ESTIMATE in reproducible mode: the flag for plans worth measuring. */
unsigned slfm_fft_measure_flag(void);

/* The process-wide planner lock (a plain mutex: do not nest). */
void slfm_fftw_lock(void);
void slfm_fftw_unlock(void);
/* For helpers whose callers hold the lock: aborts when the calling thread does not hold it (planner
 * misuse is heap corruption, so it is caught at once, not later). tests/py/test_fftw_planner_lock.py
 * takes the planner calls after it, up to the next slfm_fftw_unlock(), as locked. */
void slfm_fftw_assert_locked(void);

/* Smallest n' >= n that FFTW transforms fast: 2^a 3^b 5^c 7^d with a multiple of 8 for n > 64 (and any
 * 2^a 3^b 5^c 7^d below that). */
int slfm_fft_good_size(int n);

/* The even size m >= n (n >= 1) of the form 2^a 3^b 5^c 7^d that minimises an estimate of the
 * projector's cost per grid axis: FFTW's single-precision time (m log m weighted by the odd factors,
 * fitted to FFTW 3.3.10 r2c/c2r timings: 576 = 2^6 3^2 transforms ~1.4x faster than 560 = 2^4 5 7, odd
 * sizes 2-3x slower) plus work proportional to m (the multiply-accumulates and OTF bytes). Searches
 * [n, 2n + 2]; -1 if n < 1 or n > 2^28. docs/projector.md. */
int slfm_fft_fast_size(int n);

#endif
