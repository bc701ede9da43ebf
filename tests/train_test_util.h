/* A small synthetic PSF for the trainer tests: the "test" optics (nnum 13, scan 3), a few views and
 * depths with random non-negative kernels normalised to unit sum per (view, depth), centroids from the
 * kernels. */
#ifndef SLFM_TESTS_TRAIN_TEST_UTIL_H
#define SLFM_TESTS_TRAIN_TEST_UTIL_H

#include "recon/psf.h"
#include "recon/rng.h"
#include "recon/views.h"

static inline slfm_psf *train_test_psf(int nviews, int ndepths, const int *radius, uint64_t seed)
{
    slfm_optics o;
    if (slfm_optics_preset("test", &o) != 0)
        return NULL;
    slfm_view all[64];
    const int n = slfm_views_select(o.nnum, o.view_radius, all, 64);
    if (n < nviews)
        return NULL;
    double z[64];
    for (int d = 0; d < ndepths; d++)
        z[d] = o.z_min_um + d * o.z_step_um;
    slfm_psf *psf;
    if (slfm_psf_alloc(&o, nviews, all, ndepths, z, radius, &psf) != 0)
        return NULL;
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int a = 0; a < nviews; a++)
        for (int d = 0; d < ndepths; d++) {
            float *k = psf->data + psf->offset[(size_t)a * ndepths + d];
            const int side = 2 * radius[d] + 1;
            double s = 0;
            for (int i = 0; i < side * side; i++)
                s += (k[i] = (float)slfm_rng_uniform(&r));
            for (int i = 0; i < side * side; i++)
                k[i] = (float)(k[i] / s);
        }
    slfm_psf_update_centroids(psf);
    return psf;
}

#endif
