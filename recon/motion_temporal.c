#include "recon/motion_temporal.h"

#include "recon/box_filter.h"
#include "recon/error.h"
#include "recon/motion_tw.h"

#include <stdlib.h>

/* A time is "far" from the centre when |t - 4| is even (2 or 4), "near" when odd (1 or 3). */
static int is_far(int t)
{
    const int d = abs(t - SLFM_TW_CENTRE_TIME);
    return d > 0 && d % 2 == 0;
}

int slfm_tw_temporal_order_check(const int *order)
{
    if (slfm_tw_order_validate(order) != 0)
        return -1;
    const int c = order[SLFM_TW_CENTRE_TIME];
    int axial_far = 0, axial_near = 0;
    for (int t = 0; t < SLFM_TW_PHASES; t++) {
        if (t == SLFM_TW_CENTRE_TIME)
            continue;
        /* The offset of phase order[t] from the central phase on the periodic 3x3 lattice, in {-1, 0, 1}^2:
         * axial when one component is zero. */
        const int di = ((order[t] / 3 - c / 3) % 3 + 3) % 3, dj = ((order[t] % 3 - c % 3) % 3 + 3) % 3;
        const int axial = (di == 0) != (dj == 0);
        if (is_far(t))
            axial_far += axial;
        else
            axial_near += axial;
    }
    if (axial_far != axial_near)
        return slfm_fail("temporal motion test: scan order puts %d axial offsets among the far times (|t - 4| = 2, 4) "
                         "and %d among the near ones (1, 3): a still scene would look like motion",
                         axial_far, axial_near);
    return 0;
}

size_t slfm_tw_temporal_outlier_mask(const float *x, int H, int W, int window, float kappa, unsigned char *mask,
                                     float *scratch)
{
    const size_t n = (size_t)H * W;
    float *far = scratch, *near = scratch + n, *tmp = scratch + 2 * n;
    const float *xc = x + (size_t)SLFM_TW_CENTRE_TIME * n;
    for (size_t p = 0; p < n; p++) {
        float f = 0, e = 0;
        for (int t = 0; t < SLFM_TW_PHASES; t++) {
            if (t == SLFM_TW_CENTRE_TIME)
                continue;
            const float d = x[(size_t)t * n + p] - xc[p];
            if (is_far(t))
                f += d * d;
            else
                e += d * d;
        }
        far[p] = f;
        near[p] = e;
    }
    if (window > 1) {
        slfm_box_filter(far, H, W, window, tmp, far);
        slfm_box_filter(near, H, W, window, tmp, near);
    }
    size_t count = 0;
    const float k1 = 1 + kappa;
    for (size_t p = 0; p < n; p++) {
        const unsigned char m = far[p] > k1 * near[p];
        mask[p] = m;
        count += m;
    }
    return count;
}
