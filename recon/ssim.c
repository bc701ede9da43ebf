/* SSIM with a separable Gaussian window, over the valid region only.
 *
 * Only positions whose whole window lies inside the volume contribute to the mean, so every filter
 * pass needs no boundary handling: the z pass is evaluated for the output planes only, the y pass for
 * the output rows, the x pass for the output columns. Work is split into tasks of (output plane, block
 * of output rows); each task streams its rows through a ring of 11 z-filtered rows (five moments in
 * double: mean x, mean y, mean x^2, mean y^2, mean xy), so the working set stays in cache and memory
 * does not grow with the volume. Task sums are added in task order: the result does not depend on the
 * thread count.
 */
#include "recon/metrics.h"

#include "recon/error.h"

#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

enum { R = SLFM_SSIM_RADIUS, TAPS = SLFM_SSIM_WINDOW, MOMENTS = 5 };

/* scipy.ndimage's Gaussian kernel for sigma 1.5 and truncate 3.5: radius int(3.5 * 1.5 + 0.5) = 5. */
static void gaussian_weights(double w[TAPS])
{
    const double sigma = 1.5;
    double s = 0;
    for (int k = -R; k <= R; k++) {
        w[k + R] = exp(-0.5 * k * k / (sigma * sigma));
        s += w[k + R];
    }
    for (int k = 0; k < TAPS; k++)
        w[k] /= s;
}

typedef struct {
    const float *x, *y;
    int depth, height, width;
    int rz;                 /* axial window radius: R (3D) or 0 (2D per plane) */
    double c1, c2;
    double w[TAPS];
} ssim_job;

typedef struct {
    double *ring;           /* [TAPS][MOMENTS][width] z-filtered rows */
    double *yrow;           /* [MOMENTS][width] */
    double *xrow;           /* [MOMENTS][width] */
} ssim_scratch;

/* Moments of input row `row` of the planes around output plane zc, weighted along z, into dst. */
static inline void z_filtered_row(const ssim_job *job, int zc, int row, double *restrict dst)
{
    const int W = job->width;
    double *restrict mx = dst, *restrict my = dst + W, *restrict mxx = dst + 2 * W,
                     *restrict myy = dst + 3 * W, *restrict mxy = dst + 4 * W;
    for (int i = 0; i < MOMENTS * W; i++)
        dst[i] = 0;
    for (int k = -job->rz; k <= job->rz; k++) {
        const double wk = job->rz ? job->w[k + R] : 1.0;
        size_t off = ((size_t)(zc + k) * job->height + row) * W;
        const float *restrict a = job->x + off, *restrict b = job->y + off;
        for (int i = 0; i < W; i++) {
            double av = a[i], bv = b[i];
            double wa = wk * av, wb = wk * bv;
            mx[i] += wa;
            my[i] += wb;
            mxx[i] += wa * av;
            myy[i] += wb * bv;
            mxy[i] += wa * bv;
        }
    }
}

__attribute__((target_clones("avx512f", "avx2", "default")))
static void ssim_task(const ssim_job *job, int zc, int row_first, int row_end, ssim_scratch *s,
                      double *sum_ssim, double *sum_cs)
{
    const int W = job->width, WO = W - 2 * R;
    const size_t rowlen = (size_t)MOMENTS * W;
    const double *w = job->w;
    double total_ssim = 0, total_cs = 0;
    /* Output row yo needs input rows yo - R .. yo + R; fill the ring with the first 2R of them. */
    for (int row = row_first - R; row < row_first + R; row++)
        z_filtered_row(job, zc, row, s->ring + (size_t)(row % TAPS) * rowlen);
    for (int yo = row_first; yo < row_end; yo++) {
        z_filtered_row(job, zc, yo + R, s->ring + (size_t)((yo + R) % TAPS) * rowlen);
        /* y pass, folding the symmetric kernel. */
        const double *centre = s->ring + (size_t)(yo % TAPS) * rowlen;
        for (size_t i = 0; i < rowlen; i++)
            s->yrow[i] = w[R] * centre[i];
        for (int k = 1; k <= R; k++) {
            const double *restrict up = s->ring + (size_t)((yo - k) % TAPS) * rowlen;
            const double *restrict dn = s->ring + (size_t)((yo + k) % TAPS) * rowlen;
            const double wk = w[R + k];
            double *restrict acc = s->yrow;
            for (size_t i = 0; i < rowlen; i++)
                acc[i] += wk * (up[i] + dn[i]);
        }
        /* x pass for the valid columns. */
        for (int q = 0; q < MOMENTS; q++) {
            const double *restrict in = s->yrow + (size_t)q * W + R;
            double *restrict out = s->xrow + (size_t)q * W;
            for (int i = 0; i < WO; i++) {
                double acc = w[R] * in[i];
                for (int k = 1; k <= R; k++)
                    acc += w[R + k] * (in[i - k] + in[i + k]);
                out[i] = acc;
            }
        }
        const double *restrict mx = s->xrow, *restrict my = s->xrow + W, *restrict mxx = s->xrow + 2 * W,
                               *restrict myy = s->xrow + 3 * W, *restrict mxy = s->xrow + 4 * W;
        const double c1 = job->c1, c2 = job->c2;
        double row_ssim = 0, row_cs = 0;
        for (int i = 0; i < WO; i++) {
            double ux = mx[i], uy = my[i];
            double vx = mxx[i] - ux * ux, vy = myy[i] - uy * uy, vxy = mxy[i] - ux * uy;
            double a1 = 2 * ux * uy + c1, a2 = 2 * vxy + c2;
            double b1 = ux * ux + uy * uy + c1, b2 = vx + vy + c2;
            double cs = a2 / b2;
            row_cs += cs;
            row_ssim += cs * (a1 / b1);
        }
        total_ssim += row_ssim;
        total_cs += row_cs;
    }
    *sum_ssim = total_ssim;
    *sum_cs = total_cs;
}

int slfm_ssim(const float *ref, const float *test, int depth, int height, int width,
              const slfm_ssim_options *opt, slfm_ssim_result *out)
{
    slfm_ssim_options defaults = {0};
    if (!opt)
        opt = &defaults;
    if (depth < 1 || height < 1 || width < 1)
        return slfm_fail("ssim: empty volume %dx%dx%d", depth, height, width);
    int dims;
    switch (opt->window) {
    case SLFM_SSIM_WINDOW_AUTO: dims = depth >= TAPS ? 3 : 2; break;
    case SLFM_SSIM_WINDOW_3D: dims = 3; break;
    case SLFM_SSIM_WINDOW_2D: dims = 2; break;
    default: return slfm_fail("ssim: unknown window mode %d", (int)opt->window);
    }
    if (height < TAPS || width < TAPS || (dims == 3 && depth < TAPS))
        return slfm_fail("ssim: a %dx%dx%d volume (depth x height x width) is smaller than the %d-voxel %s "
                         "window", depth, height, width, TAPS, dims == 3 ? "3D" : "2D");
    if (slfm_metrics_check_finite(ref, depth, height, width, "reference") != 0 ||
        slfm_metrics_check_finite(test, depth, height, width, "test volume") != 0)
        return -1;
    double range;
    if (slfm_metrics_data_range(ref, (size_t)depth * height * width, opt->data_range, &range) != 0)
        return -1;

    ssim_job job = {.x = ref, .y = test, .depth = depth, .height = height, .width = width,
                    .rz = dims == 3 ? R : 0, .c1 = (0.01 * range) * (0.01 * range),
                    .c2 = (0.03 * range) * (0.03 * range)};
    gaussian_weights(job.w);
    const int planes = depth - 2 * job.rz, rows = height - 2 * R;
    /* Split planes into row blocks only when there are few planes; the split depends on the shape
     * alone, never on the thread count. */
    int blocks = 1;
    if (planes < 16) {
        blocks = (16 + planes - 1) / planes;
        int max_blocks = (rows + 15) / 16;
        if (blocks > max_blocks)
            blocks = max_blocks;
    }
    const int ntasks = planes * blocks;
    double *sums = calloc((size_t)ntasks * 2, sizeof *sums);
    if (!sums)
        return slfm_fail("ssim: out of memory");
    int failed = 0;
    int threads = opt->threads > 0 ? opt->threads : omp_get_max_threads();
#pragma omp parallel num_threads(threads) reduction(| : failed)
    {
        ssim_scratch s;
        size_t rowlen = (size_t)MOMENTS * width;
        s.ring = malloc(sizeof(double) * rowlen * (TAPS + 2));
        s.yrow = s.ring ? s.ring + rowlen * TAPS : NULL;
        s.xrow = s.ring ? s.yrow + rowlen : NULL;
        if (!s.ring)
            failed = 1;
#pragma omp for schedule(dynamic, 1)
        for (int t = 0; t < ntasks; t++) {
            if (!s.ring)
                continue;
            int plane = t / blocks, blk = t % blocks;
            int first = R + (int)((long long)rows * blk / blocks);
            int end = R + (int)((long long)rows * (blk + 1) / blocks);
            ssim_task(&job, plane + job.rz, first, end, &s, &sums[2 * t], &sums[2 * t + 1]);
        }
        free(s.ring);
    }
    if (failed) {
        free(sums);
        return slfm_fail("ssim: out of memory for the row buffers");
    }
    double sum_ssim = 0, sum_cs = 0;
    for (int t = 0; t < ntasks; t++) {
        sum_ssim += sums[2 * t];
        sum_cs += sums[2 * t + 1];
    }
    free(sums);
    double count = (double)planes * rows * (width - 2 * R);
    out->ssim = sum_ssim / count;
    out->cs = sum_cs / count;
    out->data_range = range;
    out->window_dims = dims;
    return 0;
}
