/* Reprojection error: how well a volume explains the measured views through the forward model. */
#include "recon/metrics.h"

#include "recon/array_util.h"
#include "recon/error.h"

#include <math.h>
#include <stdlib.h>

int slfm_reprojection_error_arrays(const float *forward, const float *measured, int nviews, size_t n_per_view,
                                   bool fit_scale, slfm_reprojection_result *out, double *per_view)
{
    if (nviews < 1 || n_per_view == 0)
        return slfm_fail("reprojection error: no views (%d views of %zu pixels)", nviews, n_per_view);
    const size_t n = (size_t)nviews * n_per_view;
    long long bad = slfm_find_nonfinite(forward, n);
    if (bad >= 0)
        return slfm_fail("reprojection error: forward projection has a non-finite value at view %lld pixel %lld",
                         bad / (long long)n_per_view, bad % (long long)n_per_view);
    bad = slfm_find_nonfinite(measured, n);
    if (bad >= 0)
        return slfm_fail("reprojection error: measured views have a non-finite value at view %lld pixel %lld",
                         bad / (long long)n_per_view, bad % (long long)n_per_view);
    /* Per view: <f, f>, <f, y>, <y, y> in double; everything else follows from these. */
    double *dots = malloc(sizeof(double) * 3 * (size_t)nviews);
    if (!dots)
        return slfm_fail("reprojection error: out of memory");
#pragma omp parallel for schedule(static)
    for (int a = 0; a < nviews; a++) {
        const float *f = forward + (size_t)a * n_per_view, *y = measured + (size_t)a * n_per_view;
        double ff = 0, fy = 0, yy = 0;
        for (size_t i = 0; i < n_per_view; i++) {
            ff += (double)f[i] * f[i];
            fy += (double)f[i] * y[i];
            yy += (double)y[i] * y[i];
        }
        dots[3 * a] = ff, dots[3 * a + 1] = fy, dots[3 * a + 2] = yy;
    }
    double ff = 0, fy = 0, yy = 0;
    for (int a = 0; a < nviews; a++)
        ff += dots[3 * a], fy += dots[3 * a + 1], yy += dots[3 * a + 2];
    if (!(yy > 0)) {
        free(dots);
        return slfm_fail("reprojection error: the measured views are all zero");
    }
    double s = 1;
    if (fit_scale && ff > 0)
        s = fy / ff;
    /* The residual in a second pass: expanding s^2 <f,f> - 2 s <f,y> + <y,y> would cancel badly when
     * the volume explains the views well. */
#pragma omp parallel for schedule(static)
    for (int a = 0; a < nviews; a++) {
        const float *f = forward + (size_t)a * n_per_view, *y = measured + (size_t)a * n_per_view;
        double rr = 0;
        for (size_t i = 0; i < n_per_view; i++) {
            double r = s * f[i] - (double)y[i];
            rr += r * r;
        }
        dots[3 * a] = rr;
    }
    double rr = 0;
    for (int a = 0; a < nviews; a++)
        rr += dots[3 * a];
    out->error = sqrt(rr / yy);
    out->scale = s;
    out->forward_norm = sqrt(ff);
    out->measured_norm = sqrt(yy);
    if (per_view) {
        double mean_view = yy / nviews;
        for (int a = 0; a < nviews; a++)
            per_view[a] = sqrt(dots[3 * a] / mean_view);
    }
    free(dots);
    return 0;
}
