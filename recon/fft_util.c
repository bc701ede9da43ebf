#include "recon/fft_util.h"

#include <complex.h>
#include <fftw3.h>
#include <math.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static pthread_once_t fftw_once = PTHREAD_ONCE_INIT;
static atomic_int reproducible;

/* Once per process, before any plan: fftwf_init_threads() installs the threaded solvers into FFTW's global
 * planner, so run later beside another thread's planning it corrupted the planner (slfmd crashed, twice, in
 * FFTW's twiddle code while its simulated sample's PSF and the RL stage's planner started together). */
static void fftw_setup(void)
{
    fftwf_init_threads();
    fftwf_make_planner_thread_safe();
    const char *env = getenv("SLFM_FFT_REPRODUCIBLE");
    if (env && *env && strcmp(env, "0") != 0)
        atomic_store(&reproducible, 1);
}

void slfm_fft_set_reproducible(int on)
{
    slfm_fftw_init(); /* so that the environment, read once, cannot undo this call later */
    atomic_store(&reproducible, on != 0);
}

int slfm_fft_reproducible(void)
{
    slfm_fftw_init();
    return atomic_load(&reproducible);
}

void slfm_fft_default_reproducible(void)
{
    slfm_fftw_init();
    const char *env = getenv("SLFM_FFT_REPRODUCIBLE");
    if (!env || !*env)
        atomic_store(&reproducible, 1);
}

unsigned slfm_fft_measure_flag(void) { return slfm_fft_reproducible() ? FFTW_ESTIMATE : FFTW_MEASURE; }

void slfm_fftw_init(void) { pthread_once(&fftw_once, fftw_setup); }

static pthread_mutex_t planner = PTHREAD_MUTEX_INITIALIZER;

/* Whether this thread holds the planner lock (for slfm_fftw_assert_locked). */
static _Thread_local int holding;

void slfm_fftw_lock(void)
{
    slfm_fftw_init(); /* every planner call comes here first: FFTW is set up before any plan */
    pthread_mutex_lock(&planner);
    holding = 1;
}

void slfm_fftw_unlock(void)
{
    holding = 0;
    pthread_mutex_unlock(&planner);
}

void slfm_fftw_assert_locked(void)
{
    if (!holding) {
        fprintf(stderr, "slfm: FFTW planner called without slfm_fftw_lock() (recon/fft_util.h)\n");
        abort();
    }
}

static int smooth(int n)
{
    while (n % 2 == 0)
        n /= 2;
    while (n % 3 == 0)
        n /= 3;
    while (n % 5 == 0)
        n /= 5;
    while (n % 7 == 0)
        n /= 7;
    return n == 1;
}

int slfm_fft_good_size(int n)
{
    if (n < 1)
        n = 1;
    for (int m = n;; m++)
        if (smooth(m) && (m <= 64 || m % 8 == 0))
            return m;
}

/* Relative cost of a 7-smooth even size, or -1 if m is not of that form. The transform's part: powers of
 * two are fastest per point, each factor 3 adds ~5 %, 5 ~8 %, 7 ~15 %, and a real transform of m is a
 * complex one of m / 2, so a single factor 2 (450 = 2 3^2 5^2: 1.4x slower than 480) adds 30 %, two
 * factors 10 % (2D square transforms, 448..648, AVX2/AVX-512). Plus a per-point part as large as a
 * transform's (log2 m ~ 9 units): the projector's multiply-accumulates and OTF memory grow with the
 * grid's area, whatever its factors. */
static double size_cost(int m)
{
    int a = 0, b = 0, c = 0, d = 0, k = m;
    while (k % 2 == 0) { k /= 2; a++; }
    while (k % 3 == 0) { k /= 3; b++; }
    while (k % 5 == 0) { k /= 5; c++; }
    while (k % 7 == 0) { k /= 7; d++; }
    if (k != 1 || a == 0)
        return -1;
    const double twos = a == 1 ? 0.3 : a == 2 ? 0.1 : 0;
    return m * (log2((double)m + 1) * (1 + 0.05 * b + 0.08 * c + 0.15 * d + twos) + 9.0);
}

int slfm_fft_fast_size(int n)
{
    if (n < 1 || n > (1 << 28))
        return -1;
    int best = -1;
    double best_cost = 0;
    for (int m = n; m <= 2 * n + 2; m++) {
        double c = size_cost(m);
        if (c >= 0 && (best < 0 || c < best_cost)) {
            best = m;
            best_cost = c;
        }
    }
    return best;
}
