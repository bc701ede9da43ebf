#include "recon/error.h"
#include "recon/metrics.h"

#include <math.h>

int slfm_quality_scaled(const float *ref, const float *test, int depth, int height, int width, float *scaled,
                        slfm_scaled_quality *out)
{
    if (slfm_metrics_check_shapes(depth, height, width, depth, height, width, "scaled quality") != 0 ||
        slfm_metrics_check_finite(ref, depth, height, width, "reference") != 0 ||
        slfm_metrics_check_finite(test, depth, height, width, "test volume") != 0)
        return -1;
    const size_t n = (size_t)depth * height * width;
    double xy = 0, yy = 0, sx = 0, sy = 0, xx = 0;
    for (size_t i = 0; i < n; i++) {
        xy += (double)ref[i] * test[i];
        yy += (double)test[i] * test[i];
        sy += test[i];
        sx += ref[i];
        xx += (double)ref[i] * ref[i];
    }
    const double s = yy > 0 ? xy / yy : 1.0;
    const double cov = xy - sx * sy / (double)n, vy = yy - sy * sy / (double)n, vx = xx - sx * sx / (double)n;
    out->scale = s;
    out->corr = vx > 0 && vy > 0 ? cov / sqrt(vx * vy) : 0;
    for (size_t i = 0; i < n; i++)
        scaled[i] = (float)(s * test[i]);
    slfm_ms_ssim_result ms;
    if (slfm_ms_ssim(ref, scaled, depth, height, width, NULL, &ms) != 0 || slfm_psnr(ref, scaled, n, 0, &out->psnr) != 0)
        return -1;
    out->ms_ssim = ms.ms_ssim;
    return 0;
}
