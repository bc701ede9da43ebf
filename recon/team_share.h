/* Work sharing inside an OpenMP team without a barrier: the calling thread's contiguous part of n
 * equal tasks, the split `omp for schedule(static)` makes (the first n % T threads one task more).
 * Streaming passes (recon/serenet.c) use it to run several independent stages between two barriers. */
#ifndef SLFM_RECON_TEAM_SHARE_H
#define SLFM_RECON_TEAM_SHARE_H

#include <omp.h>

/* Tasks [*lo, *hi) of [0, n) for the calling thread (all of them outside a parallel region). */
static inline void slfm_team_share(long n, long *lo, long *hi)
{
    const long T = omp_get_num_threads(), k = omp_get_thread_num(), q = n / T, r = n % T;
    *lo = k * q + (k < r ? k : r);
    *hi = *lo + q + (k < r);
}

#endif
