#include "recon/rng.h"

#include <math.h>

static uint64_t splitmix64(uint64_t *x)
{
    uint64_t z = (*x += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    return z ^ (z >> 31);
}

void slfm_rng_seed(slfm_rng *r, uint64_t seed)
{
    uint64_t x = seed;
    for (int i = 0; i < 4; i++)
        r->s[i] = splitmix64(&x);
}

slfm_rng slfm_rng_fork(const slfm_rng *parent, uint64_t item)
{
    uint64_t x = parent->s[0] ^ (parent->s[1] << 1) ^ (parent->s[2] << 2) ^ (parent->s[3] << 3);
    x ^= splitmix64(&item);
    slfm_rng child;
    slfm_rng_seed(&child, x);
    return child;
}

static inline uint64_t rotl(uint64_t x, int k) { return (x << k) | (x >> (64 - k)); }

uint64_t slfm_rng_u64(slfm_rng *r)
{
    uint64_t *s = r->s;
    uint64_t result = rotl(s[1] * 5, 7) * 9;
    uint64_t t = s[1] << 17;
    s[2] ^= s[0];
    s[3] ^= s[1];
    s[1] ^= s[2];
    s[0] ^= s[3];
    s[2] ^= t;
    s[3] = rotl(s[3], 45);
    return result;
}

double slfm_rng_uniform(slfm_rng *r) { return (double)(slfm_rng_u64(r) >> 11) * 0x1.0p-53; }

double slfm_rng_range(slfm_rng *r, double lo, double hi) { return lo + (hi - lo) * slfm_rng_uniform(r); }

uint32_t slfm_rng_below(slfm_rng *r, uint32_t n)
{
    /* Lemire's multiply-shift with rejection. */
    uint64_t m = (uint64_t)(uint32_t)(slfm_rng_u64(r) >> 32) * n;
    uint32_t low = (uint32_t)m;
    if (low < n) {
        uint32_t threshold = (uint32_t)(-n) % n;
        while (low < threshold) {
            m = (uint64_t)(uint32_t)(slfm_rng_u64(r) >> 32) * n;
            low = (uint32_t)m;
        }
    }
    return (uint32_t)(m >> 32);
}

double slfm_rng_normal(slfm_rng *r)
{
    /* Box-Muller; one value per call keeps the stream position independent of call history. */
    double u1 = slfm_rng_uniform(r);
    double u2 = slfm_rng_uniform(r);
    if (u1 < 1e-300)
        u1 = 1e-300;
    return sqrt(-2.0 * log(u1)) * cos(2.0 * M_PI * u2);
}

double slfm_rng_poisson(slfm_rng *r, double lambda)
{
    if (!(lambda > 0))
        return 0;
    if (lambda < 30) {
        /* Knuth's multiplication method. */
        double limit = exp(-lambda), p = 1.0;
        double k = -1;
        do {
            k += 1;
            p *= slfm_rng_uniform(r);
        } while (p > limit);
        return k;
    }
    /* Hörmann's PTRS (transformed rejection with squeeze). */
    const double slam = sqrt(lambda), loglam = log(lambda);
    const double b = 0.931 + 2.53 * slam;
    const double a = -0.059 + 0.02483 * b;
    const double invalpha = 1.1239 + 1.1328 / (b - 3.4);
    const double vr = 0.9277 - 3.6224 / (b - 2);
    for (;;) {
        double u = slfm_rng_uniform(r) - 0.5;
        double v = slfm_rng_uniform(r);
        double us = 0.5 - fabs(u);
        double k = floor((2 * a / us + b) * u + lambda + 0.43);
        if (us >= 0.07 && v <= vr)
            return k;
        if (k < 0 || (us < 0.013 && v > us))
            continue;
        if (log(v) + log(invalpha) - log(a / (us * us) + b) <= -lambda + k * loglam - lgamma(k + 1))
            return k;
    }
}
