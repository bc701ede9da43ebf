#include "recon/lenslet_calibration.h"

#include "recon/array_util.h"
#include "recon/error.h"

#include <complex.h>
#include <fftw3.h>
#include <math.h>
#include <pthread.h>
#include <stdlib.h>
#include <string.h>

/* FFTW's planner is not thread-safe. */
static pthread_mutex_t plan_lock = PTHREAD_MUTEX_INITIALIZER;

typedef struct {
    const float *g;          /* windowed, mean-free frame */
    int h, w;
    double complex *rowsum;  /* [h] scratch */
    double complex *phx;     /* [w] scratch */
} dft_ctx;

/* F(f) = sum_{y,x} g[y][x] exp(-2 pi i (fy y + fx x)); rows in parallel, summed in a fixed order. */
static double complex dft_at(dft_ctx *c, double fy, double fx)
{
    for (int x = 0; x < c->w; x++)
        c->phx[x] = cexp(-2.0 * M_PI * I * fx * x);
#pragma omp parallel for schedule(static)
    for (int y = 0; y < c->h; y++) {
        const float *row = c->g + (size_t)y * c->w;
        double re = 0, im = 0;
        for (int x = 0; x < c->w; x++) {
            re += row[x] * creal(c->phx[x]);
            im += row[x] * cimag(c->phx[x]);
        }
        c->rowsum[y] = (re + I * im) * cexp(-2.0 * M_PI * I * fy * y);
    }
    double complex s = 0;
    for (int y = 0; y < c->h; y++)
        s += c->rowsum[y];
    return s;
}

static double log_mag(dft_ctx *c, double fy, double fx) { return log(cabs(dft_at(c, fy, fx)) + 1e-300); }

/* Parabolic refinement of a spectral peak, axis by axis, with a shrinking step. */
static void refine_peak(dft_ctx *c, double *fy, double *fx)
{
    double dy = 0.5 / c->h, dx = 0.5 / c->w;
    for (int it = 0; it < 7; it++) { /* step 0.5 bin / 3^7: ~2e-4 bin */
        for (int axis = 0; axis < 2; axis++) {
            const double d = axis == 0 ? dy : dx;
            const double ey = axis == 0 ? d : 0, ex = axis == 0 ? 0 : d;
            const double lm = log_mag(c, *fy - ey, *fx - ex), l0 = log_mag(c, *fy, *fx),
                         lp = log_mag(c, *fy + ey, *fx + ex);
            const double curv = lm - 2 * l0 + lp;
            double t = curv < 0 ? 0.5 * (lm - lp) / curv : (lp > lm ? 1.0 : -1.0);
            if (t > 1)
                t = 1;
            if (t < -1)
                t = -1;
            *fy += t * ey;
            *fx += t * ex;
        }
        dy /= 3;
        dx /= 3;
    }
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* Finds the strongest bin with |f| in [fmin, fmax] within max_angle of the direction `axis` (0: the row
 * frequency axis fy, 1: the column axis fx) in the half spectrum [h][w/2+1]. */
static int find_peak(const fftwf_complex *spec, int h, int w, int axis, double fmin, double fmax,
                     double max_angle, double *fy, double *fx, double *contrast)
{
    const int wc = w / 2 + 1;
    double best = -1;
    int by = 0, bx = 0;
    size_t nreg = 0, cap = 1024;
    double *region = malloc(sizeof(double) * cap);
    if (!region)
        return slfm_fail("calibration: out of memory");
    for (int ky = 0; ky < h; ky++) {
        const double vy = (ky <= h / 2 ? ky : ky - h) / (double)h;
        for (int kx = 0; kx < wc; kx++) {
            const double vx = kx / (double)w, r = hypot(vy, vx);
            if (r < fmin || r > fmax)
                continue;
            const double ang = axis == 0 ? atan2(fabs(vx), fabs(vy)) : atan2(fabs(vy), fabs(vx));
            if (ang > max_angle)
                continue;
            const double m = cabsf(spec[(size_t)ky * wc + kx]);
            if (nreg == cap) {
                double *bigger = realloc(region, sizeof(double) * (cap *= 2));
                if (!bigger) {
                    free(region);
                    return slfm_fail("calibration: out of memory");
                }
                region = bigger;
            }
            region[nreg++] = m;
            if (m > best) {
                best = m;
                by = ky;
                bx = kx;
            }
        }
    }
    if (nreg < 3) {
        free(region);
        return slfm_fail("calibration: the frame is too small to resolve the lenslet frequency");
    }
    qsort(region, nreg, sizeof(double), cmp_double);
    const double median = region[nreg / 2];
    free(region);
    *contrast = median > 0 ? best / median : (best > 0 ? INFINITY : 0);
    *fy = (by <= h / 2 ? by : by - h) / (double)h;
    *fx = bx / (double)w;
    return 0;
}

int slfm_lenslet_calibrate(const float *frame, int h, int w, int nnum, const slfm_calibration_options *opt,
                           slfm_lenslet_grid *grid, slfm_calibration_report *report)
{
    const double pitch0 = opt && opt->pitch_guess > 0 ? opt->pitch_guess : nnum;
    const double tol = opt && opt->pitch_tolerance > 0 ? opt->pitch_tolerance : 0.15;
    if (nnum < 1 || nnum % 2 == 0)
        return slfm_fail("calibration: nnum %d must be odd", nnum);
    if (!(tol < 0.5))
        return slfm_fail("calibration: pitch tolerance %g must be below 0.5", tol);
    if (h < 3 * pitch0 * (1 + tol) || w < 3 * pitch0 * (1 + tol))
        return slfm_fail("calibration: a %dx%d frame is too small (need 3 lenslets of pitch %.2f per axis)", h, w,
                         pitch0);
    const size_t n = (size_t)h * w;
    long long bad = slfm_find_nonfinite(frame, n);
    if (bad >= 0)
        return slfm_fail("calibration: frame pixel (%lld, %lld) is not finite", bad / w, bad % w);
    const double mean = slfm_sum(frame, n) / (double)n;

    float *g = fftwf_malloc(sizeof(float) * n);
    fftwf_complex *spec = fftwf_malloc(sizeof(fftwf_complex) * (size_t)h * (w / 2 + 1));
    double complex *rowsum = malloc(sizeof(double complex) * (size_t)h);
    double complex *phx = malloc(sizeof(double complex) * (size_t)w);
    double *wy = malloc(sizeof(double) * (size_t)h), *wx = malloc(sizeof(double) * (size_t)w);
    int rc = -1;
    if (!g || !spec || !rowsum || !phx || !wy || !wx) {
        slfm_fail("calibration: out of memory for a %dx%d frame", h, w);
        goto out;
    }
    for (int y = 0; y < h; y++)
        wy[y] = 0.5 - 0.5 * cos(2 * M_PI * (y + 0.5) / h);
    for (int x = 0; x < w; x++)
        wx[x] = 0.5 - 0.5 * cos(2 * M_PI * (x + 0.5) / w);
    double energy = 0;
    for (int y = 0; y < h; y++)
        for (int x = 0; x < w; x++) {
            double v = (frame[(size_t)y * w + x] - mean) * wy[y] * wx[x];
            g[(size_t)y * w + x] = (float)v;
            energy += v * v;
        }
    if (!(energy > 0)) {
        slfm_fail("calibration: the frame is constant; it shows no lenslet pattern");
        goto out;
    }
    pthread_mutex_lock(&plan_lock);
    fftwf_plan plan = fftwf_plan_dft_r2c_2d(h, w, g, spec, FFTW_ESTIMATE);
    pthread_mutex_unlock(&plan_lock);
    if (!plan) {
        slfm_fail("calibration: FFTW could not plan a %dx%d transform", h, w);
        goto out;
    }
    /* FFTW_ESTIMATE leaves the input intact. */
    fftwf_execute(plan);
    pthread_mutex_lock(&plan_lock);
    fftwf_destroy_plan(plan);
    pthread_mutex_unlock(&plan_lock);

    const double f_lo = 1.0 / (pitch0 * (1 + tol)), f_hi = 1.0 / (pitch0 * (1 - tol));
    const double max_angle = 12.0 * M_PI / 180.0;
    double f1y, f1x, f2y, f2x, c1, c2;
    if (find_peak(spec, h, w, 0, f_lo, f_hi, max_angle, &f1y, &f1x, &c1) != 0 ||
        find_peak(spec, h, w, 1, f_lo, f_hi, max_angle, &f2y, &f2x, &c2) != 0)
        goto out;
    const double contrast = fmin(c1, c2);
    if (!(contrast >= 4)) {
        slfm_fail("calibration: no periodic lenslet pattern near pitch %.2f px (peak contrast %.2f < 4); "
                  "use a brighter frame or give the grid",
                  pitch0, contrast);
        goto out;
    }
    /* The row-direction peak with fy > 0: f1 = (cos t, -sin t) / pitch. */
    if (f1y < 0) {
        f1y = -f1y;
        f1x = -f1x;
    }
    dft_ctx ctx = {.g = g, .h = h, .w = w, .rowsum = rowsum, .phx = phx};
    refine_peak(&ctx, &f1y, &f1x);
    refine_peak(&ctx, &f2y, &f2x);
    const double p1 = 1.0 / hypot(f1y, f1x), p2 = 1.0 / hypot(f2y, f2x);
    const double t1 = atan2(-f1x, f1y), t2 = atan2(f2y, f2x);
    slfm_lenslet_grid est = {0};
    est.pitch = 0.5 * (p1 + p2);
    est.rotation = 0.5 * (t1 + t2);
    /* Phases -> offset: f_k . o = -arg F(f_k) / 2 pi (mod 1), evaluated at the measured peaks. */
    const double ph1 = -carg(dft_at(&ctx, f1y, f1x)) / (2 * M_PI);
    const double ph2 = -carg(dft_at(&ctx, f2y, f2x)) / (2 * M_PI);
    const double det = f1y * f2x - f1x * f2y;
    if (!(fabs(det) > 0)) {
        slfm_fail("calibration: degenerate lattice peaks");
        goto out;
    }
    est.offset_y = (ph1 * f2x - f1x * ph2) / det;
    est.offset_x = (f1y * ph2 - ph1 * f2y) / det;
    if (slfm_lenslet_grid_fit(&est, nnum, h, w) != 0) {
        slfm_error_prefix("calibration");
        goto out;
    }
    *grid = est;
    if (report) {
        report->peak_contrast = contrast;
        report->pitch_y = p1;
        report->pitch_x = p2;
    }
    rc = 0;
out:
    fftwf_free(g);
    fftwf_free(spec);
    free(rowsum);
    free(phx);
    free(wy);
    free(wx);
    return rc;
}
