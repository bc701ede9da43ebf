/* Synthetic light-field PSFs for the RL and DAO tests: the 49 views (u^2 + v^2 <= 16) of a 13 x 13
 * light field, each kernel a sampled Gaussian spot displaced along the view's ray, z * slope * (u, v)
 * volume pixels, wider with |z|, with a per-view energy that falls towards the pupil's rim (as the
 * vignetting of a real rig does); optionally every kernel of view a displaced by a further shift
 * (an "aberration", constant over depth). */
#ifndef SLFM_TESTS_RL_TEST_UTIL_H
#define SLFM_TESTS_RL_TEST_UTIL_H

#include "recon/optics.h"
#include "recon/psf.h"
#include "recon/rng.h"
#include "tests/check.h"

#include <math.h>
#include <stdlib.h>

typedef struct {
    int scan;            /* 3: a scanned light field (volume 13/3 x the measurement grid); 13: no resize */
    int ndepths;
    int radius;          /* kernel half-size */
    const int *radii;    /* NULL, or [ndepths] per-depth half-sizes instead (a grid that depends on the depths) */
    double slope;        /* displacement per unit u per depth step, volume px */
    double sigma0, sigma_per_depth;
    const float *aberration; /* NULL or [49][2] (dy, dx) volume px added to every kernel of each view */
} synth_psf_spec;

static inline slfm_psf *synth_psf(const synth_psf_spec *sp)
{
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    o.scan = sp->scan;
    o.z_min_um = -(sp->ndepths / 2) * 0.5;
    o.z_step_um = 0.5;
    o.z_max_um = o.z_min_um + (sp->ndepths - 1) * 0.5;
    const int nv = slfm_views_select(o.nnum, o.view_radius, NULL, 0);
    double z[64];
    int radius[64];
    for (int d = 0; d < sp->ndepths; d++) {
        z[d] = o.z_min_um + d * o.z_step_um;
        radius[d] = sp->radii ? sp->radii[d] : sp->radius;
    }
    slfm_psf *psf;
    CHECK(slfm_psf_alloc(&o, nv, NULL, sp->ndepths, z, radius, &psf) == 0);
    const int c = sp->ndepths / 2;
    for (int a = 0; a < nv; a++) {
        const double u = psf->views[a].u, v = psf->views[a].v;
        const double energy = (1.0 - 0.5 * (u * u + v * v) / 16.0) / nv;
        for (int d = 0; d < sp->ndepths; d++) {
            const int r = radius[d], side = 2 * r + 1;
            const double cy = (d - c) * sp->slope * u + (sp->aberration ? sp->aberration[2 * a] : 0);
            const double cx = (d - c) * sp->slope * v + (sp->aberration ? sp->aberration[2 * a + 1] : 0);
            const double s = sp->sigma0 + sp->sigma_per_depth * fabs((double)(d - c));
            float *k = psf->data + psf->offset[(size_t)a * sp->ndepths + d];
            double sum = 0;
            for (int y = 0; y < side; y++)
                for (int x = 0; x < side; x++) {
                    const double dy = y - r - cy, dx = x - r - cx;
                    const double g = exp(-(dy * dy + dx * dx) / (2 * s * s));
                    k[y * side + x] = (float)g;
                    sum += g;
                }
            for (int i = 0; i < side * side; i++)
                k[i] = (float)(k[i] / sum * energy);
        }
    }
    slfm_psf_update_centroids(psf);
    return psf;
}

/* Sparse beads (single voxels with a 3x3 cross) on a low background, away from the borders. */
static inline void synth_volume(int nd, int h, int w, int beads, uint64_t seed, float *vol)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (size_t i = 0; i < (size_t)nd * h * w; i++)
        vol[i] = 0.01f;
    for (int b = 0; b < beads; b++) {
        const int z = (int)slfm_rng_below(&r, (uint32_t)nd);
        const int y = 3 + (int)slfm_rng_below(&r, (uint32_t)(h - 6)), x = 3 + (int)slfm_rng_below(&r, (uint32_t)(w - 6));
        const float amp = (float)slfm_rng_range(&r, 0.5, 1.0);
        float *p = vol + ((size_t)z * h + y) * w + x;
        p[0] += amp;
        p[-1] += amp / 2;
        p[1] += amp / 2;
        p[-w] += amp / 2;
        p[w] += amp / 2;
    }
}

#endif
