/* The psf container: allocation, release, centroids. Generation is in psf_generate.c, files in psf_io.c. */
#include "recon/psf.h"

#include "recon/error.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

/* Kernels are hundreds of MB to GB, written once when generated or loaded: on transparent huge pages the
 * first touch costs one page fault per 2 MB instead of per 4 kB (on the project's VM, loading the
 * 4.9 GB 169-view 63x-1.4 PSF took 15 s of CPU instead of 25 s, 1.2 million page faults fewer). calloc's
 * large blocks are fresh mappings not touched yet. */
static void advise_huge_pages(void *p, size_t bytes)
{
#ifdef MADV_HUGEPAGE
    const uintptr_t huge = (uintptr_t)2 << 20;
    if (bytes < 16 * huge)
        return;
    const uintptr_t lo = ((uintptr_t)p + huge - 1) & ~(huge - 1), hi = ((uintptr_t)p + bytes) & ~(huge - 1);
    if (hi > lo)
        madvise((void *)lo, hi - lo, MADV_HUGEPAGE); /* advice only: failure changes nothing */
#else
    (void)p;
    (void)bytes;
#endif
}

void slfm_psf_options_default(slfm_psf_options *opt)
{
    memset(opt, 0, sizeof *opt);
    opt->view_radius = -1;
    opt->threshold = 0.005;
}

void slfm_psf_free(slfm_psf *psf)
{
    if (!psf)
        return;
    free(psf->views);
    free(psf->z_um);
    free(psf->radius);
    free(psf->offset);
    free(psf->data);
    free(psf->centroid);
    free(psf);
}

int slfm_psf_alloc(const slfm_optics *optics, int nviews, const slfm_view *views, int ndepths,
                   const double *z_um, const int *radius, slfm_psf **out)
{
    *out = NULL;
    if (nviews < 1 || ndepths < 1)
        return slfm_fail("psf: need at least one view and one depth (got %d, %d)", nviews, ndepths);
    slfm_psf *psf = calloc(1, sizeof *psf);
    if (!psf)
        return slfm_fail("psf: out of memory");
    psf->optics = *optics;
    psf->nviews = nviews;
    psf->ndepths = ndepths;
    psf->views = malloc(sizeof *psf->views * (size_t)nviews);
    psf->z_um = malloc(sizeof *psf->z_um * (size_t)ndepths);
    psf->radius = malloc(sizeof *psf->radius * (size_t)ndepths);
    psf->offset = malloc(sizeof *psf->offset * (size_t)nviews * ndepths);
    psf->centroid = calloc((size_t)nviews * ndepths * 2, sizeof *psf->centroid);
    if (!psf->views || !psf->z_um || !psf->radius || !psf->offset || !psf->centroid)
        goto oom;
    if (views) {
        memcpy(psf->views, views, sizeof *views * (size_t)nviews);
    } else {
        int n = slfm_views_select(optics->nnum, optics->view_radius, psf->views, nviews);
        if (n != nviews) {
            slfm_psf_free(psf);
            return slfm_fail("psf: the optics select %d views, not %d", n, nviews);
        }
    }
    memcpy(psf->z_um, z_um, sizeof *z_um * (size_t)ndepths);
    size_t total = 0;
    for (int d = 0; d < ndepths; d++) {
        if (radius[d] < 0 || radius[d] > 4096) {
            slfm_psf_free(psf);
            return slfm_fail("psf: kernel radius %d at depth %d out of range", radius[d], d);
        }
        psf->radius[d] = radius[d];
    }
    for (int a = 0; a < nviews; a++)
        for (int d = 0; d < ndepths; d++) {
            size_t side = 2 * (size_t)radius[d] + 1;
            psf->offset[(size_t)a * ndepths + d] = total;
            total += side * side;
        }
    psf->data = calloc(total, sizeof *psf->data);
    if (!psf->data)
        goto oom;
    advise_huge_pages(psf->data, total * sizeof *psf->data);
    psf->data_len = total;
    *out = psf;
    return 0;
oom:
    slfm_psf_free(psf);
    return slfm_fail("psf: out of memory for %d views x %d depths", nviews, ndepths);
}

void slfm_psf_update_centroids(slfm_psf *psf)
{
#pragma omp parallel for collapse(2) schedule(dynamic)
    for (int a = 0; a < psf->nviews; a++)
        for (int d = 0; d < psf->ndepths; d++) {
            const int r = psf->radius[d], side = 2 * r + 1;
            const float *k = slfm_psf_kernel(psf, a, d);
            double s = 0, sy = 0, sx = 0;
            for (int y = 0; y < side; y++)
                for (int x = 0; x < side; x++) {
                    double v = k[(size_t)y * side + x];
                    s += v;
                    sy += v * (y - r);
                    sx += v * (x - r);
                }
            float *c = psf->centroid + ((size_t)a * psf->ndepths + d) * 2;
            c[0] = s > 0 ? (float)(sy / s) : 0.0f;
            c[1] = s > 0 ? (float)(sx / s) : 0.0f;
        }
    psf->centroid_of_kernels = true;
}
