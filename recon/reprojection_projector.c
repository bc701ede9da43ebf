/* The reprojection error through a planned projector. Kept apart from the formula (reprojection.c) so
 * that programs using only the formula do not link the projector. */
#include "recon/metrics.h"

#include "recon/error.h"
#include "recon/projector.h"

#include <stdlib.h>

int slfm_reprojection_error(slfm_projector *projector, const float *volume, const float *measured,
                            const int *views, int nviews, int mheight, int mwidth, bool fit_scale,
                            slfm_reprojection_result *out, double *per_view)
{
    if (nviews < 1 || mheight < 1 || mwidth < 1)
        return slfm_fail("reprojection error: %d views of %dx%d", nviews, mheight, mwidth);
    const size_t per = (size_t)mheight * mwidth;
    float *forward = malloc(sizeof(float) * per * (size_t)nviews);
    if (!forward)
        return slfm_fail("reprojection error: out of memory for %d forward views", nviews);
    int rc = slfm_projector_forward(projector, volume, views, nviews, forward);
    if (rc == 0)
        rc = slfm_reprojection_error_arrays(forward, measured, nviews, per, fit_scale, out, per_view);
    else
        slfm_error_prefix("reprojection error: forward projection");
    free(forward);
    return rc;
}
