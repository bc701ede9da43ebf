/* Helpers shared by the conv3d forward and backward tests: random fills and the relative error that
 * both compare kernels with. */
#ifndef SLFM_TESTS_CONV3D_TEST_UTIL_H
#define SLFM_TESTS_CONV3D_TEST_UTIL_H

#include "recon/conv3d.h"
#include "recon/rng.h"

#include <math.h>
#include <omp.h>
#include <stddef.h>
#include <stdint.h>
#include <stdlib.h>

/* a[i] = scale * N(0, 1) from r. */
static inline void fill(float *a, size_t n, slfm_rng *r, double scale)
{
    for (size_t i = 0; i < n; i++)
        a[i] = (float)(scale * slfm_rng_normal(r));
}

/* max |a - b| / max |b| (1 where b is all zero); a NaN in a counts as an infinite error. */
static inline double rel_max_err(const float *a, const float *b, size_t n)
{
    double emax = 0, bmax = 0;
    for (size_t i = 0; i < n; i++) {
        double e = fabs((double)a[i] - b[i]);
        if (!(e <= emax))
            emax = e;
        if (fabs(b[i]) > bmax)
            bmax = fabs(b[i]);
    }
    return emax / (bmax > 0 ? bmax : 1);
}

/* The balanced tiling's cases (recon/conv3d_internal.h): planes of 1 to 26 vectors give every block length
 * of both register shapes (1 .. kv vectors); for teams of 1, 2, 3 and 5 threads, shape(cin, cout, D, H, W,
 * slope, seed) on 3 -> 8 and 2 -> 1 channel layers of each plane size, then team(T, &seed) (NULL: none).
 * Restores the thread count. */
static inline void sweep_tilings(void (*shape)(int, int, int, int, int, float, uint64_t),
                                 void (*team)(int, uint64_t *))
{
    const int saved = omp_get_max_threads();
    const int hs[4] = {1, 2, 3, 5}, ws[4] = {3, 8, 15, 31};
    uint64_t seed = 100;
    for (int T = 1; T <= 5; T += T < 3 ? 1 : 2) {
        omp_set_num_threads(T);
        for (int i = 0; i < 4; i++)
            for (int j = 0; j < 4; j++) {
                shape(3, 8, 2, hs[i], ws[j], 0.1f, seed++);
                shape(2, 1, 2, hs[i], ws[j], 0.1f, seed++);
            }
        if (team)
            team(T, &seed);
    }
    omp_set_num_threads(saved);
}

/* One plane's worth of a random layer for the share tests: geometry H x W, weights [cout][cin][27] and
 * bias [cout] (malloc'd), and three padded input planes of cin channels each (depths d - 1, d, d + 1) in
 * one allocation (slfm_plane_alloc). share_case_free releases it all. */
typedef struct {
    slfm_plane_geom g;
    float *w, *b, *in;
} share_case;

static inline void share_case_init(share_case *c, int cin, int cout, int H, int W, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    slfm_plane_geom_init(&c->g, H, W);
    c->w = malloc(sizeof(float) * (size_t)cout * cin * 27);
    c->b = malloc(sizeof(float) * (size_t)cout);
    fill(c->w, (size_t)cout * cin * 27, &r, 1.0 / sqrt(27.0 * cin));
    fill(c->b, (size_t)cout, &r, 0.1);
    c->in = slfm_plane_alloc(&c->g, 3 * cin);
    float *plain = malloc(sizeof(float) * (size_t)3 * cin * H * W);
    fill(plain, (size_t)3 * cin * H * W, &r, 1);
    slfm_plane_pack(&c->g, plain, 3 * cin, c->in);
    free(plain);
}

static inline void share_case_free(share_case *c)
{
    free(c->w);
    free(c->b);
    slfm_plane_free(c->in);
    slfm_plane_geom_free(&c->g);
}

#endif
