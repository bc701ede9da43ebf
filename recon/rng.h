/* Deterministic pseudo-random numbers (xoshiro256**, seeded by splitmix64).
 *
 * Every random choice in slfm (simulated samples, noise, training crops, view subsets, weight init)
 * draws from an explicitly seeded slfm_rng, so the same seed gives the same result bit for bit.
 * For parallel loops, derive one stream per work item with slfm_rng_fork(parent, item) rather than
 * sharing a generator, so results do not depend on the thread count.
 */
#ifndef SLFM_RECON_RNG_H
#define SLFM_RECON_RNG_H

#include <stdint.h>

typedef struct {
    uint64_t s[4];
} slfm_rng;

void slfm_rng_seed(slfm_rng *r, uint64_t seed);
/* An independent stream for work item `item`, determined by the parent's state and the item only. */
slfm_rng slfm_rng_fork(const slfm_rng *parent, uint64_t item);
uint64_t slfm_rng_u64(slfm_rng *r);
double slfm_rng_uniform(slfm_rng *r);               /* [0, 1) with 53 random bits */
double slfm_rng_range(slfm_rng *r, double lo, double hi);
uint32_t slfm_rng_below(slfm_rng *r, uint32_t n);   /* uniform in [0, n), unbiased; n > 0 */
double slfm_rng_normal(slfm_rng *r);                /* standard normal */
/* Poisson-distributed count with mean lambda >= 0 (exact for small lambda, PTRS for large). */
double slfm_rng_poisson(slfm_rng *r, double lambda);

#endif
