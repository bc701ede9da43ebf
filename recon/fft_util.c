#include "recon/fft_util.h"

#include <complex.h>
#include <fftw3.h>
#include <pthread.h>

static pthread_once_t fftw_once = PTHREAD_ONCE_INIT;

static void fftw_setup(void) { fftwf_make_planner_thread_safe(); }

void slfm_fftw_init(void) { pthread_once(&fftw_once, fftw_setup); }

static pthread_mutex_t planner = PTHREAD_MUTEX_INITIALIZER;

void slfm_fftw_lock(void) { pthread_mutex_lock(&planner); }

void slfm_fftw_unlock(void) { pthread_mutex_unlock(&planner); }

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
