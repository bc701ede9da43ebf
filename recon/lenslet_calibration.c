#include "recon/lenslet_calibration.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/fft_util.h"

#include <complex.h>
#include <stdbool.h>
#include <fftw3.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* FFTW's planner is not thread-safe. */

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
    /* Threads only pay off for camera-sized frames (each evaluation is one pass over the frame). */
#pragma omp parallel for schedule(static) if ((size_t)c->h * c->w >= ((size_t)1 << 20))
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

/* Parabolic refinement of a spectral peak, axis by axis, with a shrinking step (first step `bins`). */
static void refine_peak(dft_ctx *c, double *fy, double *fx, double bins)
{
    double dy = bins / c->h, dx = bins / c->w;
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

/* The sample modulates the lattice, which puts sidebands a few bins from every harmonic; they pull the
 * fundamental's peak by a fraction of a bin, but the k-th harmonic's by the same absolute amount, i.e.
 * k times less in f. So the estimate moves up to the 2nd and 3rd harmonics while they stay clearly
 * visible (at least 10 % of the fundamental's magnitude). */
static int refine_harmonics(dft_ctx *c, double *fy, double *fx)
{
    const double m1 = cabs(dft_at(c, *fy, *fx));
    int used = 1;
    for (int k = 2; k <= 3; k++) {
        double gy = k * *fy, gx = k * *fx;
        refine_peak(c, &gy, &gx, 1.0);
        if (!(cabs(dft_at(c, gy, gx)) >= 0.1 * m1) || gy >= 0.5 || fabs(gx) >= 0.5)
            break;
        *fy = gy / k;
        *fx = gx / k;
        used = k;
    }
    return used;
}

/* f . o (mod 1) from the phases: the fundamental's gives it coarsely; the k-th harmonic's gives k (f . o)
 * mod 1 up to the sign of that harmonic's coefficient (a lenslet image's k-th coefficient is real but may
 * be negative), i.e. f . o modulo 1/(2k): the branch nearest the coarse value wins. */
static double lattice_phase(dft_ctx *c, double fy, double fx, int k)
{
    const double coarse = -carg(dft_at(c, fy, fx)) / (2 * M_PI);
    if (k < 2)
        return coarse;
    const double fine = -carg(dft_at(c, k * fy, k * fx)) / (2 * M_PI);
    double best = coarse, err = 1;
    for (int m = -2 * k - 2; m <= 2 * k + 2; m++) {
        const double cand = (fine + 0.5 * m) / k;
        double d = cand - coarse;
        d -= nearbyint(d);
        if (fabs(d) < err) {
            err = fabs(d);
            best = coarse + d;
        }
    }
    return best;
}

static int cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

enum { MAX_CANDIDATES = 8 };

typedef struct {
    double fy, fx, mag;
} peak;

/* The strongest local maxima (over their 8 neighbours) with |f| in [fmin, fmax] within max_angle of the
 * direction `axis` (0: the row-frequency axis fy, 1: the column axis fx) in the half spectrum [h][w/2+1],
 * strongest first, and the median magnitude of that region. */
static int find_peaks(const fftwf_complex *spec, int h, int w, int axis, double fmin, double fmax,
                      double max_angle, peak *out, int *count, double *median)
{
    const int wc = w / 2 + 1;
    size_t nreg = 0, cap = 1024;
    double *region = malloc(sizeof(double) * cap);
    if (!region)
        return slfm_fail("calibration: out of memory");
    *count = 0;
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
            bool is_max = true;
            for (int dy = -1; dy <= 1 && is_max; dy++)
                for (int dx = -1; dx <= 1; dx++) {
                    const int y2 = (ky + dy + h) % h, x2 = kx + dx;
                    if ((dy || dx) && x2 >= 0 && x2 < wc && cabsf(spec[(size_t)y2 * wc + x2]) > m) {
                        is_max = false;
                        break;
                    }
                }
            if (!is_max)
                continue;
            int pos = *count < MAX_CANDIDATES ? (*count)++ : MAX_CANDIDATES;
            while (pos > 0 && out[pos - 1].mag < m) {
                if (pos < MAX_CANDIDATES)
                    out[pos] = out[pos - 1];
                pos--;
            }
            if (pos < MAX_CANDIDATES)
                out[pos] = (peak){vy, vx, m};
        }
    }
    if (nreg < 3 || *count == 0) {
        free(region);
        return slfm_fail("calibration: the frame is too small to resolve the lenslet frequency");
    }
    qsort(region, nreg, sizeof(double), cmp_double);
    *median = region[nreg / 2];
    free(region);
    return 0;
}

/* A square lattice has f1 = (f2x, -f2y) (or its negative): choose the strongest pair of candidates that
 * agree within 2 bins, so a strong peak of the sample's own structure on one axis is not mistaken for
 * the lattice. */
static int choose_lattice(const peak *c1, int n1, const peak *c2, int n2, int h, int w, peak *f1, peak *f2)
{
    double best = -1;
    for (int i = 0; i < n1; i++)
        for (int j = 0; j < n2; j++) {
            peak a = c1[i];
            if (a.fy < 0) {
                a.fy = -a.fy;
                a.fx = -a.fx;
            }
            const double ey = (a.fy - c2[j].fx) * h, ex = (a.fx + c2[j].fy) * w;
            const double score = fmin(a.mag, c2[j].mag);
            if (fabs(ey) <= 2 && fabs(ex) <= 2 && score > best) {
                best = score;
                *f1 = a;
                *f2 = c2[j];
            }
        }
    return best > 0 ? 0 : -1;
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
    slfm_fftw_lock();
    fftwf_plan plan = fftwf_plan_dft_r2c_2d(h, w, g, spec, FFTW_ESTIMATE);
    slfm_fftw_unlock();
    if (!plan) {
        slfm_fail("calibration: FFTW could not plan a %dx%d transform", h, w);
        goto out;
    }
    /* FFTW_ESTIMATE leaves the input intact. */
    fftwf_execute(plan);
    slfm_fftw_lock();
    fftwf_destroy_plan(plan);
    slfm_fftw_unlock();

    const double f_lo = 1.0 / (pitch0 * (1 + tol)), f_hi = 1.0 / (pitch0 * (1 - tol));
    const double max_angle = 12.0 * M_PI / 180.0;
    peak cand1[MAX_CANDIDATES], cand2[MAX_CANDIDATES], p1k = {0, 0, 0}, p2k = {0, 0, 0};
    int n1, n2;
    double med1, med2;
    if (find_peaks(spec, h, w, 0, f_lo, f_hi, max_angle, cand1, &n1, &med1) != 0 ||
        find_peaks(spec, h, w, 1, f_lo, f_hi, max_angle, cand2, &n2, &med2) != 0)
        goto out;
    if (choose_lattice(cand1, n1, cand2, n2, h, w, &p1k, &p2k) != 0) {
        slfm_fail("calibration: no square lenslet lattice near pitch %.2f px (the strongest row and column "
                  "peaks, at %.2f and %.2f px, disagree); use a brighter frame or give the grid",
                  pitch0, 1 / hypot(cand1[0].fy, cand1[0].fx), 1 / hypot(cand2[0].fy, cand2[0].fx));
        goto out;
    }
    const double contrast = fmin(med1 > 0 ? p1k.mag / med1 : INFINITY, med2 > 0 ? p2k.mag / med2 : INFINITY);
    if (!(contrast >= 4)) {
        slfm_fail("calibration: no periodic lenslet pattern near pitch %.2f px (peak contrast %.2f < 4); "
                  "use a brighter frame or give the grid",
                  pitch0, contrast);
        goto out;
    }
    /* The row-direction peak has fy > 0: f1 = (cos t, -sin t) / pitch. */
    double f1y = p1k.fy, f1x = p1k.fx, f2y = p2k.fy, f2x = p2k.fx;
    dft_ctx ctx = {.g = g, .h = h, .w = w, .rowsum = rowsum, .phx = phx};
    refine_peak(&ctx, &f1y, &f1x, 0.5);
    refine_peak(&ctx, &f2y, &f2x, 0.5);
    const int k1 = refine_harmonics(&ctx, &f1y, &f1x), k2 = refine_harmonics(&ctx, &f2y, &f2x);
    const double p1 = 1.0 / hypot(f1y, f1x), p2 = 1.0 / hypot(f2y, f2x);
    const double t1 = atan2(-f1x, f1y), t2 = atan2(f2y, f2x);
    slfm_lenslet_grid est = {0};
    est.pitch = 0.5 * (p1 + p2);
    est.rotation = 0.5 * (t1 + t2);
    /* Phases -> offset: f_k . o = -arg F(f_k) / 2 pi (mod 1), evaluated at the measured peaks. */
    const double ph1 = lattice_phase(&ctx, f1y, f1x, k1), ph2 = lattice_phase(&ctx, f2y, f2x, k2);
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
