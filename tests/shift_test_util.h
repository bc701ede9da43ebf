/* Synthetic images with exactly known sub-pixel displacements for the shift-estimation tests: sums of
 * Gaussian spots (sigma >= 1.2 px, so the sampled images are nearly band-limited) evaluated at displaced
 * centres, so a "shifted" image is computed, not interpolated. */
#ifndef SLFM_TESTS_SHIFT_TEST_UTIL_H
#define SLFM_TESTS_SHIFT_TEST_UTIL_H

#include "recon/rng.h"

#include <math.h>
#include <stdint.h>

typedef struct {
    int n;
    double y[400], x[400], s[400], amp[400];
} spot_texture;

static inline void texture_init(spot_texture *t, int n, int h, int w, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    t->n = n > 400 ? 400 : n;
    for (int i = 0; i < t->n; i++) {
        t->y[i] = slfm_rng_range(&r, -4, h + 4);
        t->x[i] = slfm_rng_range(&r, -4, w + 4);
        t->s[i] = slfm_rng_range(&r, 1.2, 3.0);
        t->amp[i] = slfm_rng_range(&r, 0.2, 1.0);
    }
}

/* img(p) = sum_i amp_i exp(-|p - c_i - shift|^2 / 2 s_i^2) + background: the texture displaced by
 * (dy, dx). */
static inline void texture_render(const spot_texture *t, int h, int w, double dy, double dx, double background,
                                  float *img)
{
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++) {
            double v = background;
            for (int i = 0; i < t->n; i++) {
                const double ey = y - t->y[i] - dy, ex = x - t->x[i] - dx;
                const double d2 = (ey * ey + ex * ex) / (2 * t->s[i] * t->s[i]);
                if (d2 < 30)
                    v += t->amp[i] * exp(-d2);
            }
            img[(size_t)y * w + x] = (float)v;
        }
}

#endif
