/* Simulated bead scenes for modelling only what a scene needs (recon/scene_extent.h): beads in a chosen
 * block of planes and columns of the volume grid, seen through the synthetic 49-view PSF of
 * rl_test_util.h (scan 3), with background and noise. Shared by test_scene_extent and its benchmark. */
#ifndef SLFM_TESTS_SCENE_TEST_UTIL_H
#define SLFM_TESTS_SCENE_TEST_UTIL_H

#include "recon/projector.h"
#include "recon/rng.h"
#include "tests/check.h"
#include "tests/rl_test_util.h"

#include <stdbool.h>
#include <stdlib.h>

typedef struct {
    slfm_psf *psf;
    int nd, h, w, mh, mw;
    float *truth; /* [nd][h][w] */
    float *meas;  /* [49][mh][mw], counts with background and noise */
    float *shift; /* [49][nd][2] measurement pixels */
} scene;

/* The scene's psf (nd planes over mh x mh measurement pixels) and an empty truth [nd][h][w] to fill before
 * observe_scene. */
static inline void new_scene(scene *s, int nd, int mh)
{
    const synth_psf_spec sp = {.scan = 3, .ndepths = nd, .radius = 26, .slope = 0.3, .sigma0 = 1.2,
                               .sigma_per_depth = 0.1};
    s->psf = synth_psf(&sp);
    s->mh = s->mw = mh;
    s->h = s->w = mh * 13 / 3;
    s->nd = nd;
    s->truth = calloc((size_t)nd * s->h * s->w, sizeof(float));
    s->meas = NULL;
    s->shift = NULL;
}

/* Images the truth: counts = signal x 20000 (~1000 at the brightest bead) + background 20 + Gaussian noise
 * of sigma 2 (from r), clamped at 0; and the views' centroid shifts. */
static inline void observe_scene(scene *s, slfm_rng *r)
{
    const int nv = s->psf->nviews, mh = s->mh;
    s->meas = malloc(sizeof(float) * (size_t)nv * mh * mh);
    slfm_projector *pr;
    const slfm_projector_options po = {.height = s->h, .width = s->w, .mheight = mh, .mwidth = mh};
    CHECK(slfm_projector_create(s->psf, &po, &pr) == 0);
    int views[64];
    for (int a = 0; a < nv; a++)
        views[a] = a;
    CHECK(slfm_projector_forward(pr, s->truth, views, nv, s->meas) == 0);
    slfm_projector_free(pr);
    for (size_t i = 0; i < (size_t)nv * mh * mh; i++) {
        slfm_rng g = slfm_rng_fork(r, i);
        const float v = (s->meas[i] > 0 ? s->meas[i] : 0) * 20000.0f + 20.0f + 2.0f * (float)slfm_rng_normal(&g);
        s->meas[i] = v > 0 ? v : 0;
    }
    s->shift = malloc(sizeof(float) * 2 * (size_t)nv * s->nd);
    for (size_t i = 0; i < 2 * (size_t)nv * s->nd; i++)
        s->shift[i] = s->psf->centroid[i] * 3.0f / 13.0f;
}

/* `beads` beads in planes [z0, z1] and columns [x0, x1) of an nd-plane volume over mh x mh measurement
 * pixels; cross: 3x3x1 crosses instead of single voxels (observe_scene's counts). Free with free_scene. */
static inline void make_scene(scene *s, int nd, int mh, int z0, int z1, int x0, int x1, int beads, uint64_t seed,
                              bool cross)
{
    new_scene(s, nd, mh);
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int b = 0; b < beads; b++) {
        const int z = z0 + (int)slfm_rng_below(&r, (uint32_t)(z1 - z0 + 1));
        const int y = 4 + (int)slfm_rng_below(&r, (uint32_t)(s->h - 8));
        const int x = x0 + (int)slfm_rng_below(&r, (uint32_t)(x1 - x0));
        const float amp = (float)slfm_rng_range(&r, 0.5, 1.0);
        float *p = s->truth + ((size_t)z * s->h + y) * s->w + x;
        p[0] += amp;
        if (cross) {
            p[-1] += amp / 2;
            p[1] += amp / 2;
            p[-s->w] += amp / 2;
            p[s->w] += amp / 2;
        }
    }
    observe_scene(s, &r);
}

static inline void free_scene(scene *s)
{
    slfm_psf_free(s->psf);
    free(s->truth);
    free(s->meas);
    free(s->shift);
}

#endif
