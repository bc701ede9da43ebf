#include "recon/psf_symmetry.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>

/* Elements of row (n values) that differ from ref's (read backwards when reversed) by more than tol, or
 * are NaN: counted branch-free so that the loop vectorises (the mirror pairs are compared in full). */
__attribute__((target_clones("avx512f", "avx2", "default")))
static int row_mismatches(const float *restrict row, const float *restrict ref, int n, int reversed, float tol)
{
    int bad = 0;
    if (reversed)
        for (int x = 0; x < n; x++)
            bad += !(fabsf(row[x] - ref[n - 1 - x]) <= tol);
    else
        for (int x = 0; x < n; x++)
            bad += !(fabsf(row[x] - ref[x]) <= tol);
    return bad;
}

/* The largest |value| of k[0..n) (0 for none; NaN values are skipped, as the comparison skips them). */
__attribute__((target_clones("avx512f", "avx2", "default")))
static float max_abs(const float *restrict k, size_t n)
{
    float m = 0;
    for (size_t i = 0; i < n; i++) {
        const float a = fabsf(k[i]);
        m = a > m ? a : m;
    }
    return m;
}

static int kernel_matches(const float *k, const float *ref, int r, slfm_mirror how, float tol)
{
    const int side = 2 * r + 1;
    const int flip_x = how == SLFM_MIRROR_FLIP_X || how == SLFM_MIRROR_ROT180;
    for (int y = 0; y < side; y++) {
        const int ry = (how == SLFM_MIRROR_FLIP_Y || how == SLFM_MIRROR_ROT180) ? 2 * r - y : y;
        if (row_mismatches(k + (size_t)y * side, ref + (size_t)ry * side, side, flip_x, tol))
            return 0;
    }
    return 1;
}

int slfm_psf_mirror_classes(const slfm_psf *psf, int depth_first, int depth_count, double rel_tol, int *rep,
                            slfm_mirror *how)
{
    const int nv = psf->nviews;
    float *maxabs = malloc(sizeof(float) * (size_t)nv * depth_count);
    if (!maxabs)
        return slfm_fail("psf symmetry: out of memory");
#pragma omp parallel for collapse(2) schedule(dynamic)
    for (int a = 0; a < nv; a++)
        for (int d = 0; d < depth_count; d++) {
            const int side = slfm_psf_side(psf, depth_first + d);
            const float *k = slfm_psf_kernel(psf, a, depth_first + d);
            maxabs[(size_t)a * depth_count + d] = max_abs(k, (size_t)side * side);
        }
    int classes = 0;
    for (int a = 0; a < nv; a++) {
        rep[a] = a;
        how[a] = SLFM_MIRROR_NONE;
        for (int b = 0; b < a && rep[a] == a; b++) {
            if (rep[b] != b)
                continue;
            /* Identity first: an exact duplicate is the cheapest sharing. */
            for (int t = SLFM_MIRROR_NONE; t <= SLFM_MIRROR_ROT180; t++) {
                int all = 1;
                for (int d = 0; d < depth_count && all; d++) {
                    const float tol = (float)(rel_tol * maxabs[(size_t)b * depth_count + d]);
                    all = kernel_matches(slfm_psf_kernel(psf, a, depth_first + d),
                                         slfm_psf_kernel(psf, b, depth_first + d), psf->radius[depth_first + d],
                                         (slfm_mirror)t, tol);
                }
                if (all) {
                    rep[a] = b;
                    how[a] = (slfm_mirror)t;
                    break;
                }
            }
        }
        classes += rep[a] == a;
    }
    free(maxabs);
    return classes;
}
