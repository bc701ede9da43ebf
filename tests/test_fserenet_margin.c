/* F-SeReNet inference with a depth margin (slfm_fserenet_reconstruct): with margin m the volume is the
 * network over the table extended by m planes beyond each end (slfm_serenet_extend_shifts), planes
 * m .. m + D - 1, with the reference scaling; margin 0 is the network over the table itself; the margin
 * changes the end planes (so the test would notice it being ignored); bad margins and non-finite shifts
 * are refused naming the caller's view and depth. */
#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/fserenet.h"
#include "recon/rng.h"
#include "tests/check.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* 100 * max(a->out, 0) over planes [m, m + D) against vol: the largest difference relative to the peak. */
static double rel_err_against(const slfm_fserenet_acts *a, int m, int D, const float *vol)
{
    const size_t plane = (size_t)a->oh * a->ow;
    double emax = 0, vmax = 1e-30;
    for (size_t i = 0; i < (size_t)D * plane; i++) {
        const double o = a->out[(size_t)m * plane + i], want = o > 0 ? 100 * o : 0;
        emax = fmax(emax, fabs(vol[i] - want));
        vmax = fmax(vmax, fabs(want));
    }
    return emax / vmax;
}

int main(void)
{
    enum { V = 5, D = 6, H = 7, W = 8, M = 3, E = D + 2 * M };
    slfm_fserenet f;
    memset(&f, 0, sizeof f);
    CHECK(slfm_serenet_init(&f.base, V) == 0);
    slfm_serenet_init_random(&f.base, 11);
    CHECK(slfm_serenet_prepare(&f.base) == 0);
    CHECK(slfm_fserenet_head_init(&f.head, f.base.slope, 12) == 0);
    slfm_rng r;
    slfm_rng_seed(&r, 13);
    float views[V * H * W], scaled[V * H * W], shift[V * D * 2], ext[V * E * 2];
    for (int i = 0; i < V * H * W; i++)
        views[i] = (float)slfm_rng_range(&r, 100, 400);
    for (int a = 0; a < V; a++)
        for (int d = 0; d < D; d++) { /* centroids move linearly with depth, as real ones */
            shift[(a * D + d) * 2] = (float)(0.4 * (d - D / 2) * (a - 2) + slfm_rng_range(&r, -0.1, 0.1));
            shift[(a * D + d) * 2 + 1] = (float)(0.3 * (d - D / 2) * (2 - a));
        }
    float q;
    CHECK(slfm_quantile(views, V * H * W, 0.01, &q) == 0);
    for (int i = 0; i < V * H * W; i++)
        scaled[i] = views[i] - q;

    float *vol0 = NULL, *volm = NULL;
    int oh, ow;
    CHECK_MSG(slfm_fserenet_reconstruct(&f, views, H, W, shift, D, 0, &vol0, &oh, &ow) == 0, "%s", slfm_error());
    CHECK_MSG(slfm_fserenet_reconstruct(&f, views, H, W, shift, D, M, &volm, &oh, &ow) == 0, "%s", slfm_error());
    slfm_fserenet_acts a;
    CHECK(slfm_fserenet_acts_alloc(&a, &f.base, D, H, W) == 0);
    CHECK(slfm_fserenet_forward(&f.base, &f.head, &a, scaled, shift) == 0);
    CHECK_INT(oh, a.oh);
    CHECK_INT(ow, a.ow);
    const double e0 = rel_err_against(&a, 0, D, vol0);
    CHECK_MSG(e0 < 1e-6, "margin 0: rel max err %g", e0);
    /* The margin changes the volume (the end planes most). */
    double diff = 0;
    for (int i = 0; i < D * oh * ow; i++)
        diff = fmax(diff, fabs(vol0[i] - volm[i]));
    CHECK_MSG(diff > 0, "the margin changed nothing");
    slfm_fserenet_acts_free(&a);
    slfm_serenet_extend_shifts(shift, V, D, M, ext);
    CHECK(slfm_fserenet_acts_alloc(&a, &f.base, E, H, W) == 0);
    CHECK(slfm_fserenet_forward(&f.base, &f.head, &a, scaled, ext) == 0);
    const double em = rel_err_against(&a, M, D, volm);
    CHECK_MSG(em < 1e-6, "margin %d: rel max err %g", M, em);
    slfm_fserenet_acts_free(&a);
    free(vol0);
    free(volm);

    /* Refusals. */
    float *v = NULL;
    CHECK(slfm_fserenet_reconstruct(&f, views, H, W, shift, D, -1, &v, &oh, &ow) == -1 && !v);
    CHECK(strstr(slfm_error(), "depth margin -1") != NULL);
    CHECK(slfm_fserenet_reconstruct(&f, views, H, W, shift, D, 1001, &v, &oh, &ow) == -1 && !v);
    shift[(3 * D + 4) * 2] = NAN;
    for (int m = 0; m <= M; m += M) {
        CHECK(slfm_fserenet_reconstruct(&f, views, H, W, shift, D, m, &v, &oh, &ow) == -1 && !v);
        CHECK_MSG(strstr(slfm_error(), "centroid shift of view 3, depth 4 is not finite") != NULL, "margin %d: %s", m,
                  slfm_error());
    }
    slfm_fserenet_free(&f);
    return check_exit();
}
