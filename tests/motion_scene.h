/* A synthetic scanned view for the motion tests (test_motion_temporal.c, test_motion_adaptive.c): beads and
 * two thin lines about one lenslet wide on a dim background, rendered with each scan phase seeing the scene
 * at its own exposure time, optionally displaced. */
#ifndef SLFM_TESTS_MOTION_SCENE_H
#define SLFM_TESTS_MOTION_SCENE_H

#include "recon/rng.h"

#include <math.h>

enum { LENSLETS = 33, SIDE = 3 * LENSLETS, N = SIDE * SIDE, BEADS = 40 };
/* Features about one lenslet wide: beads and lines of sigma 1.2 pixels (FWHM 2.8 pixels, the lenslet pitch
 * is 3), sharp enough that the spatial rule marks over a third of a still view. (Sharper ones, sigma 0.8,
 * are undersampled by the phase sub-images: their interpolation error outweighs a 1.5-pixel drift and the
 * temporal test cannot tell them from motion; see recon/motion_temporal.h.) */
#ifndef SIGMA
#define SIGMA 1.2
#endif

typedef struct {
    double y[BEADS], x[BEADS];
} scene;

static inline void scene_make(scene *s, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int b = 0; b < BEADS; b++) {
        s->y[b] = slfm_rng_range(&r, 4, SIDE - 4);
        s->x[b] = slfm_rng_range(&r, 4, SIDE - 4);
    }
}

/* Beads and two thin lines (a horizontal and a diagonal one) on a dim background. */
static inline double scene_value(const scene *s, double y, double x)
{
    double v = 0.05;
    for (int b = 0; b < BEADS; b++) {
        const double dy = y - s->y[b], dx = x - s->x[b];
        v += exp(-(dy * dy + dx * dx) / (2 * SIGMA * SIGMA));
    }
    const double dl = y - 30.3, dd = (y - x - 10.0) / sqrt(2.0);
    v += 0.7 * exp(-dl * dl / (2 * SIGMA * SIGMA)) + 0.7 * exp(-dd * dd / (2 * SIGMA * SIGMA));
    return v;
}

/* view [SIDE][SIDE]: pixel (3p + i, 3q + j) of phase order[t] sees the scene displaced by m[t] (dy, dx);
 * only pixels with x >= x_from move. */
static inline void render_times(const scene *s, const int *order, const double *m, double dy, double dx, int x_from,
                         float *view)
{
    int time_of[9];
    for (int t = 0; t < 9; t++)
        time_of[order[t]] = t;
    for (int y = 0; y < SIDE; y++)
        for (int x = 0; x < SIDE; x++) {
            const double mt = x >= x_from ? m[time_of[3 * (y % 3) + x % 3]] : 0;
            view[y * SIDE + x] = (float)scene_value(s, y - mt * dy, x - mt * dx);
        }
}

/* A steady drift: m[t] = s(t) = (t - 4) / 4 (sim/motion.h's time profile). */
static inline void render(const scene *s, const int *order, double dy, double dx, int x_from, float *view)
{
    double m[9];
    for (int t = 0; t < 9; t++)
        m[t] = (t - 4) / 4.0;
    render_times(s, order, m, dy, dx, x_from, view);
}

#endif
