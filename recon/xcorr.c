/* Planned FFT cross-correlation with a sub-pixel peak (see xcorr.h). */
#include "recon/xcorr.h"

#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/warp.h"

#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

enum { MAX_NEWTON = 12 };

typedef struct {
    float *real;              /* [py][px], zero outside the h x w corner */
    fftwf_complex *prod;      /* [py][pxc] */
    float *cross;             /* [py][pxc] complex: conj(A) B of the last match */
    float *ex_re, *ex_im, *om_x; /* [pxc] column factors of the Newton step */
    fftwf_complex *specb;     /* [py][pxc] the displaced image's spectrum in slfm_xcorr_estimate */
    float *tile;              /* [h][w] the resampled tile in slfm_xcorr_estimate */
    float *rows;              /* [h + 3][w] its horizontally interpolated source rows */
} workspace;

struct slfm_xcorr {
    int h, w, max_shift, py, px, pxc;
    slfm_peak_method peak;
    double whitening;
    size_t spec_len;
    double *wy, *wx;          /* window */
    float *wxf;               /* wx in float */
    double window_sum;        /* sum of the 2D window */
    double *omega_y, *omega_x;/* 2 pi k / P, signed; NAN marks a dropped (Nyquist) bin */
    int threads;
    workspace *ws;
    fftwf_plan r2c, c2r;
};

static void tukey(double *w, int n, double taper)
{
    for (int i = 0; i < n; i++) {
        const double t = (i + 0.5) / n;
        double v = 1;
        if (taper > 0) {
            const double edge = taper / 2;
            if (t < edge)
                v = 0.5 * (1 - cos(M_PI * t / edge));
            else if (t > 1 - edge)
                v = 0.5 * (1 - cos(M_PI * (1 - t) / edge));
        }
        w[i] = v;
    }
}

void slfm_xcorr_free(slfm_xcorr *x)
{
    if (!x)
        return;
    if (x->r2c || x->c2r) {
        slfm_fftw_lock(); /* FFTW's planner (destroy included) is not thread-safe: fft_util.h */
        if (x->r2c)
            fftwf_destroy_plan(x->r2c);
        if (x->c2r)
            fftwf_destroy_plan(x->c2r);
        slfm_fftw_unlock();
    }
    if (x->ws)
        for (int t = 0; t < x->threads; t++) {
            fftwf_free(x->ws[t].real);
            fftwf_free(x->ws[t].prod);
            free(x->ws[t].cross);
            free(x->ws[t].ex_re);
            free(x->ws[t].ex_im);
            free(x->ws[t].om_x);
            fftwf_free(x->ws[t].specb);
            free(x->ws[t].tile);
            free(x->ws[t].rows);
        }
    free(x->ws);
    free(x->wy);
    free(x->wx);
    free(x->wxf);
    free(x->omega_y);
    free(x->omega_x);
    free(x);
}

int slfm_xcorr_create(const slfm_xcorr_options *opt, slfm_xcorr **out)
{
    *out = NULL;
    if (opt->height < 2 || opt->width < 2 || opt->height > 1 << 15 || opt->width > 1 << 15)
        return slfm_fail("xcorr: image size %d x %d must be within 2..32768", opt->height, opt->width);
    if (opt->max_shift < 1 || opt->max_shift >= opt->height || opt->max_shift >= opt->width)
        return slfm_fail("xcorr: max_shift %d must be at least 1 and below the image sides %d x %d",
                         opt->max_shift, opt->height, opt->width);
    if (!(opt->taper >= 0 && opt->taper <= 1))
        return slfm_fail("xcorr: taper %g must be within [0, 1]", opt->taper);
    if (!(opt->whitening >= 0 && opt->whitening <= 1))
        return slfm_fail("xcorr: whitening %g must be within [0, 1]", opt->whitening);
    if (opt->peak < SLFM_PEAK_FOURIER || opt->peak > SLFM_PEAK_INTEGER)
        return slfm_fail("xcorr: unknown peak method %d", (int)opt->peak);
    if (opt->threads < 0)
        return slfm_fail("xcorr: threads %d must be >= 0", opt->threads);
    slfm_xcorr *x = calloc(1, sizeof *x);
    if (!x)
        return slfm_fail("xcorr: out of memory");
    x->h = opt->height;
    x->w = opt->width;
    x->max_shift = opt->max_shift;
    x->peak = opt->peak;
    x->whitening = opt->whitening;
    x->py = slfm_fft_good_size(x->h + x->max_shift);
    x->px = slfm_fft_good_size(x->w + x->max_shift);
    x->py += x->py % 2; /* even: the Nyquist bins are dropped symmetrically */
    x->px += x->px % 2;
    x->pxc = x->px / 2 + 1;
    x->spec_len = (size_t)x->py * x->pxc;
    x->threads = opt->threads ? opt->threads : omp_get_max_threads();
    x->wy = malloc(sizeof(double) * (size_t)x->h);
    x->wx = malloc(sizeof(double) * (size_t)x->w);
    x->wxf = malloc(sizeof(float) * (size_t)x->w);
    x->omega_y = malloc(sizeof(double) * (size_t)x->py);
    x->omega_x = malloc(sizeof(double) * (size_t)x->pxc);
    x->ws = calloc((size_t)x->threads, sizeof *x->ws);
    if (!x->wy || !x->wx || !x->wxf || !x->omega_y || !x->omega_x || !x->ws)
        goto oom;
    tukey(x->wy, x->h, opt->taper);
    tukey(x->wx, x->w, opt->taper);
    double sy = 0, sx = 0;
    for (int c = 0; c < x->w; c++) {
        x->wxf[c] = (float)x->wx[c];
        sx += x->wx[c];
    }
    for (int y = 0; y < x->h; y++)
        sy += x->wy[y];
    x->window_sum = sx * sy;
    for (int j = 0; j < x->py; j++) {
        const int k = j < x->py / 2 ? j : j - x->py;
        x->omega_y[j] = j == x->py / 2 ? NAN : 2 * M_PI * k / x->py;
    }
    for (int k = 0; k < x->pxc; k++)
        x->omega_x[k] = k == x->px / 2 ? NAN : 2 * M_PI * k / x->px;
    for (int t = 0; t < x->threads; t++) {
        workspace *ws = &x->ws[t];
        ws->real = fftwf_malloc(sizeof(float) * (size_t)x->py * x->px);
        ws->prod = fftwf_malloc(sizeof(fftwf_complex) * x->spec_len);
        ws->cross = malloc(sizeof(float) * 2 * x->spec_len);
        ws->ex_re = malloc(sizeof(float) * (size_t)x->pxc);
        ws->ex_im = malloc(sizeof(float) * (size_t)x->pxc);
        ws->om_x = malloc(sizeof(float) * (size_t)x->pxc);
        ws->specb = fftwf_malloc(sizeof(fftwf_complex) * x->spec_len);
        ws->tile = malloc(sizeof(float) * (size_t)x->h * x->w);
        ws->rows = malloc(sizeof(float) * (size_t)(x->h + 3) * x->w);
        if (!ws->real || !ws->prod || !ws->cross || !ws->ex_re || !ws->ex_im || !ws->om_x || !ws->specb || !ws->tile || !ws->rows)
            goto oom;
    }
    slfm_fftw_init();
    slfm_fftw_lock();
    const int saved = fftwf_planner_nthreads();
    fftwf_plan_with_nthreads(1);
    x->r2c = fftwf_plan_dft_r2c_2d(x->py, x->px, x->ws[0].real, x->ws[0].prod, slfm_fft_measure_flag());
    x->c2r = fftwf_plan_dft_c2r_2d(x->py, x->px, x->ws[0].prod, x->ws[0].real, slfm_fft_measure_flag());
    fftwf_plan_with_nthreads(saved);
    slfm_fftw_unlock();
    if (!x->r2c || !x->c2r) {
        slfm_xcorr_free(x);
        return slfm_fail("xcorr: FFTW could not plan %d x %d transforms", x->py, x->px);
    }
    for (int t = 0; t < x->threads; t++) {
        memset(x->ws[t].real, 0, sizeof(float) * (size_t)x->py * x->px);
        for (int k = 0; k < x->pxc; k++)
            x->ws[t].om_x[k] = isnan(x->omega_x[k]) ? 0.0f : (float)x->omega_x[k];
    }
    *out = x;
    return 0;
oom:
    slfm_xcorr_free(x);
    return slfm_fail("xcorr: out of memory");
}

size_t slfm_xcorr_spectrum_len(const slfm_xcorr *x) { return x->spec_len; }
int slfm_xcorr_threads(const slfm_xcorr *x) { return x->threads; }

fftwf_complex *slfm_xcorr_spectrum_alloc(const slfm_xcorr *x, int count)
{
    fftwf_complex *s = fftwf_malloc(sizeof(fftwf_complex) * x->spec_len * (size_t)(count > 0 ? count : 1));
    if (!s)
        slfm_fail("xcorr: out of memory for %d spectra", count);
    return s;
}

double slfm_xcorr_spectrum(slfm_xcorr *x, int t, const float *img, int stride, fftwf_complex *spec)
{
    workspace *ws = &x->ws[t];
    const float *wx = x->wxf;
    double swi = 0, power = 0;
    for (int y = 0; y < x->h; y++) {
        const float *row = img + (size_t)y * stride;
        double r = 0, r2 = 0; /* double: squares of values near 1e20 and beyond overflow float */
        for (int c = 0; c < x->w; c++) {
            const double v = wx[c] * row[c];
            r += v;
            r2 += v * v;
        }
        swi += x->wy[y] * r;
        power += x->wy[y] * x->wy[y] * r2;
    }
    const float mean = (float)(swi / x->window_sum);
    double energy = 0;
    for (int y = 0; y < x->h; y++) {
        const float *row = img + (size_t)y * stride;
        float *dst = ws->real + (size_t)y * x->px;
        const float wy = (float)x->wy[y];
        double e = 0;
        for (int c = 0; c < x->w; c++) {
            const float v = (row[c] - mean) * wy * wx[c];
            dst[c] = v;
            e += (double)v * v;
        }
        energy += e;
    }
    /* Flat (up to rounding): nothing to correlate. */
    if (!(energy > 1e-10 * power) || !isfinite(energy)) {
        memset(spec, 0, sizeof(fftwf_complex) * x->spec_len);
        for (int y = 0; y < x->h; y++)
            memset(ws->real + (size_t)y * x->px, 0, sizeof(float) * (size_t)x->w);
        return 0;
    }
    /* Unit energy: the spectra's products stay far from float's range whatever the input scale. */
    const float scale = (float)(1 / sqrt(energy));
    for (int y = 0; y < x->h; y++) {
        float *dst = ws->real + (size_t)y * x->px;
        for (int c = 0; c < x->w; c++)
            dst[c] *= scale;
    }
    fftwf_execute_dft_r2c(x->r2c, ws->real, spec);
    return energy;
}

void slfm_xcorr_padded(const slfm_xcorr *x, int *py, int *pxc)
{
    *py = x->py;
    *pxc = x->pxc;
}

void slfm_xcorr_ramps(const slfm_xcorr *x, double sy, double sx, fftwf_complex *ry, fftwf_complex *rx)
{
    for (int j = 0; j < x->py; j++) {
        const double om = x->omega_y[j];
        ry[j][0] = isnan(om) ? 0.0f : (float)cos(om * sy);
        ry[j][1] = isnan(om) ? 0.0f : (float)sin(om * sy);
    }
    for (int k = 0; k < x->pxc; k++) {
        const double om = x->omega_x[k];
        rx[k][0] = isnan(om) ? 0.0f : (float)cos(om * sx);
        rx[k][1] = isnan(om) ? 0.0f : (float)sin(om * sx);
    }
}

void slfm_xcorr_spectrum_add_shifted(const slfm_xcorr *x, const fftwf_complex *in, const fftwf_complex *ry,
                                     const fftwf_complex *rx, bool conjugate, float weight, fftwf_complex *acc)
{
    const float sgn = conjugate ? -1.0f : 1.0f;
    for (int j = 0; j < x->py; j++) {
        const float yr = weight * ry[j][0], yi = weight * sgn * ry[j][1];
        const fftwf_complex *a = in + (size_t)j * x->pxc;
        fftwf_complex *o = acc + (size_t)j * x->pxc;
        for (int k = 0; k < x->pxc; k++) {
            const float xr = rx[k][0], xi = sgn * rx[k][1];
            const float er = yr * xr - yi * xi, ei = yr * xi + yi * xr;
            o[k][0] += a[k][0] * er - a[k][1] * ei;
            o[k][1] += a[k][0] * ei + a[k][1] * er;
        }
    }
}

double slfm_xcorr_spectrum_normalize(const slfm_xcorr *x, fftwf_complex *spec)
{
    double e = 0;
    for (int j = 0; j < x->py; j++)
        for (int k = 0; k < x->pxc; k++) {
            const fftwf_complex *c = spec + (size_t)j * x->pxc + k;
            const double wt = k == 0 || 2 * k == x->px ? 1.0 : 2.0;
            e += wt * ((double)(*c)[0] * (*c)[0] + (double)(*c)[1] * (*c)[1]);
        }
    e /= (double)x->py * x->px;
    if (e > 0 && isfinite(e)) {
        const float s = (float)(1 / sqrt(e));
        for (size_t i = 0; i < x->spec_len; i++) {
            spec[i][0] *= s;
            spec[i][1] *= s;
        }
    }
    return e;
}

double slfm_parabolic_peak(double cm, double c0, double cp)
{
    const double den = cm - 2 * c0 + cp;
    if (!(den < 0))
        return 0;
    double d = 0.5 * (cm - cp) / den;
    return d < -0.5 ? -0.5 : d > 0.5 ? 0.5 : d;
}

/* Value, gradient and Hessian of the trigonometric interpolant of the cross-power spectrum ws->cross at
 * (sy, sx). Separable: per spectrum row, sums over the columns with the factors exp(i w_x sx) (weighted
 * 2 for the conjugate half, 0 at Nyquist), times 1, i w_x, -w_x^2; then over the rows with exp(i w_y sy). */
static void interpolant(const slfm_xcorr *x, workspace *ws, double sy, double sx, double *c, double g[2],
                        double hess[3])
{
    const int n = x->pxc;
    float *er = ws->ex_re, *ei = ws->ex_im;
    for (int k = 0; k < n; k++) {
        const double om = x->omega_x[k], wt = k == 0 ? 1.0 : 2.0;
        er[k] = isnan(om) ? 0.0f : (float)(wt * cos(om * sx));
        ei[k] = isnan(om) ? 0.0f : (float)(wt * sin(om * sx));
    }
    const float *omx = ws->om_x;
    double v = 0, cy = 0, cx = 0, cyy = 0, cxx = 0, cxy = 0;
    for (int j = 0; j < x->py; j++) {
        const double omy = x->omega_y[j];
        if (isnan(omy))
            continue;
        const float *cr = ws->cross + (size_t)j * 2 * n;
        float s0r = 0, s0i = 0, s1r = 0, s1i = 0, s2r = 0, s2i = 0;
        for (int k = 0; k < n; k++) {
            const float pr = cr[2 * k] * er[k] - cr[2 * k + 1] * ei[k];
            const float pi = cr[2 * k] * ei[k] + cr[2 * k + 1] * er[k];
            const float o = omx[k];
            s0r += pr;
            s0i += pi;
            s1r -= o * pi; /* i o p */
            s1i += o * pr;
            s2r -= o * o * pr;
            s2i -= o * o * pi;
        }
        const double eyr = cos(omy * sy), eyi = sin(omy * sy);
        const double e0r = eyr * s0r - eyi * s0i, e0i = eyr * s0i + eyi * s0r;
        const double e1r = eyr * s1r - eyi * s1i, e1i = eyr * s1i + eyi * s1r;
        v += e0r;
        cx += e1r;
        cxx += eyr * s2r - eyi * s2i;
        cy -= omy * e0i;           /* Re(i w e0) */
        cyy -= omy * omy * e0r;
        cxy -= omy * e1i;
    }
    *c = v;
    g[0] = cy;
    g[1] = cx;
    hess[0] = cyy;
    hess[1] = cxy;
    hess[2] = cxx;
}

/* Newton from (sy, sx) on the interpolant; false when it fails (the caller keeps its start). */
static bool newton_peak(const slfm_xcorr *x, workspace *ws, int iy, int ix, double *sy, double *sx, double *value)
{
    double y = *sy, xx = *sx, c = 0;
    for (int it = 0; it < MAX_NEWTON; it++) {
        double g[2], h[3];
        interpolant(x, ws, y, xx, &c, g, h);
        const double det = h[0] * h[2] - h[1] * h[1];
        if (!(h[0] < 0 && h[2] < 0 && det > 0))
            return false;
        double dy = -(h[2] * g[0] - h[1] * g[1]) / det;
        double dx = -(-h[1] * g[0] + h[0] * g[1]) / det;
        const double len = hypot(dy, dx);
        if (len > 0.5) {
            dy *= 0.5 / len;
            dx *= 0.5 / len;
        }
        y += dy;
        xx += dx;
        if (fabs(y - iy) > 1 || fabs(xx - ix) > 1)
            return false;
        if (len < 1e-4) /* quadratic convergence: the next step would be ~1e-8 */
            break;
    }
    *sy = y;
    *sx = xx;
    *value = c;
    return true;
}

static void match(slfm_xcorr *x, int t, const fftwf_complex *spec_a, double energy_a, const fftwf_complex *spec_b,
                  double energy_b, slfm_peak_method method, slfm_xcorr_result *res)
{
    workspace *ws = &x->ws[t];
    memset(res, 0, sizeof *res);
    if (!(energy_a > 0) || !(energy_b > 0)) {
        res->refined = method == SLFM_PEAK_INTEGER;
        return;
    }
    const float *a = (const float *)spec_a, *b = (const float *)spec_b;
    float *p = (float *)ws->prod, *keep = ws->cross;
    for (size_t k = 0; k < x->spec_len; k++) {
        const float ar = a[2 * k], ai = a[2 * k + 1], br = b[2 * k], bi = b[2 * k + 1];
        keep[2 * k] = p[2 * k] = ar * br + ai * bi;
        keep[2 * k + 1] = p[2 * k + 1] = ar * bi - ai * br;
    }
    if (x->whitening > 0) {
        /* |C|^-alpha with a floor at 1e-4 of the largest |C| (bins with no signal stay small) */
        float cmax = 0;
        for (size_t k = 0; k < x->spec_len; k++)
            cmax = fmaxf(cmax, hypotf(keep[2 * k], keep[2 * k + 1]));
        const float fl = 1e-4f * cmax, alpha = (float)x->whitening;
        /* the energy normalisation of the peak value no longer holds: rescale so that a perfect match
         * still scores 1 (sum of |C|^(1 - alpha) over the full spectrum, Hermitian half counted twice) */
        double total = 0;
        for (size_t k = 0; k < x->spec_len; k++) {
            const float mag = hypotf(keep[2 * k], keep[2 * k + 1]);
            const float f = cmax > 0 ? powf(fmaxf(mag, fl), -alpha) : 0.0f;
            keep[2 * k] = p[2 * k] *= f;
            keep[2 * k + 1] = p[2 * k + 1] *= f;
            const int col = (int)(k % (size_t)x->pxc);
            total += (col == 0 || col == x->px / 2 ? 1.0 : 2.0) * mag * f;
        }
        const float r = total > 0 ? (float)((double)x->py * x->px / total) : 0.0f;
        for (size_t k = 0; k < 2 * x->spec_len; k++)
            keep[k] = p[k] *= r;
    }
    fftwf_execute_dft_c2r(x->c2r, ws->prod, ws->real);
    const float *c = ws->real;
    const int L = x->max_shift;
#define CAT(sy, sx) c[(size_t)(((sy) + x->py) % x->py) * x->px + ((sx) + x->px) % x->px]
    int by = 0, bx = 0;
    float best = CAT(0, 0);
    for (int sy = -L; sy <= L; sy++)
        for (int sx = -L; sx <= L; sx++) {
            const float v = CAT(sy, sx);
            if (v > best) {
                best = v;
                by = sy;
                bx = sx;
            }
        }
    const double py = slfm_parabolic_peak(CAT(by - 1, bx), best, CAT(by + 1, bx));
    const double px = slfm_parabolic_peak(CAT(by, bx - 1), best, CAT(by, bx + 1));
#undef CAT
    /* The c2r left the real buffer dirty: restore the zero padding the next spectrum relies on. */
    memset(ws->real, 0, sizeof(float) * (size_t)x->py * x->px);
    const double norm = 1.0 / ((double)x->py * x->px); /* spectra are of unit-energy images */
    res->iy = by;
    res->ix = bx;
    res->dy = by;
    res->dx = bx;
    res->confidence = best * norm;
    res->refined = true;
    if (method != SLFM_PEAK_INTEGER) {
        res->dy = by + py;
        res->dx = bx + px;
    }
    if (method == SLFM_PEAK_FOURIER) {
        double sy = res->dy, sx = res->dx, v;
        if (newton_peak(x, ws, by, bx, &sy, &sx, &v)) {
            res->dy = sy;
            res->dx = sx;
            res->confidence = v * norm;
        } else {
            res->refined = false;
        }
    }
    if (res->confidence > 1)
        res->confidence = 1;
}

void slfm_xcorr_match(slfm_xcorr *x, int t, const fftwf_complex *spec_a, double energy_a,
                      const fftwf_complex *spec_b, double energy_b, slfm_xcorr_result *res)
{
    match(x, t, spec_a, energy_a, spec_b, energy_b, x->peak, res);
}

static inline int clampi(int v, int lo, int hi) { return v < lo ? lo : v > hi ? hi : v; }

/* tile(p) = b(y0 + p_y + sy, x0 + p_x + sx), cubic, clamped to b's borders; separable (the shift is
 * constant): the h + 3 source rows interpolated horizontally into rows[], then vertically. */
static void resample_tile(const slfm_xcorr *x, workspace *ws, const float *b, int bh, int bw, int stride, int y0,
                          int x0, double sy, double sx, float *tile)
{
    const double fy = floor(sy), fx = floor(sx);
    const int oy = y0 + (int)fy, ox = x0 + (int)fx, w = x->w;
    float wy[4], wx[4];
    slfm_cubic_weights(sy - fy, wy);
    slfm_cubic_weights(sx - fx, wx);
    /* interior columns [c0, c1): all four taps inside b, ox + c - 1 >= 0 and ox + c + 2 <= bw - 1 */
    int c0 = 1 - ox, c1 = bw - 2 - ox;
    c0 = c0 < 0 ? 0 : c0 > w ? w : c0;
    c1 = c1 > w ? w : c1 < c0 ? c0 : c1;
    for (int k = 0; k < x->h + 3; k++) {
        const float *src = b + (size_t)clampi(oy - 1 + k, 0, bh - 1) * stride;
        float *dst = ws->rows + (size_t)k * w;
        for (int c = 0; c < c0; c++)
            dst[c] = wx[0] * src[clampi(ox + c - 1, 0, bw - 1)] + wx[1] * src[clampi(ox + c, 0, bw - 1)] +
                     wx[2] * src[clampi(ox + c + 1, 0, bw - 1)] + wx[3] * src[clampi(ox + c + 2, 0, bw - 1)];
        const float *s0 = src + ox - 1;
        for (int c = c0; c < c1; c++)
            dst[c] = wx[0] * s0[c] + wx[1] * s0[c + 1] + wx[2] * s0[c + 2] + wx[3] * s0[c + 3];
        for (int c = c1; c < w; c++)
            dst[c] = wx[0] * src[clampi(ox + c - 1, 0, bw - 1)] + wx[1] * src[clampi(ox + c, 0, bw - 1)] +
                     wx[2] * src[clampi(ox + c + 1, 0, bw - 1)] + wx[3] * src[clampi(ox + c + 2, 0, bw - 1)];
    }
    for (int y = 0; y < x->h; y++) {
        const float *r0 = ws->rows + (size_t)y * w, *r1 = r0 + w, *r2 = r1 + w, *r3 = r2 + w;
        float *dst = tile + (size_t)y * w;
        for (int c = 0; c < w; c++)
            dst[c] = wy[0] * r0[c] + wy[1] * r1[c] + wy[2] * r2[c] + wy[3] * r3[c];
    }
}

void slfm_xcorr_estimate(slfm_xcorr *x, int t, const fftwf_complex *spec_a, double energy_a, const float *b, int bh,
                         int bw, int stride, int y0, int x0, int passes, slfm_xcorr_result *res)
{
    workspace *ws = &x->ws[t];
    /* Passes before the last only re-centre: the parabolic peak is good enough for that. */
    const slfm_peak_method early = x->peak == SLFM_PEAK_FOURIER ? SLFM_PEAK_PARABOLIC : x->peak;
    double e = slfm_xcorr_spectrum(x, t, b + (size_t)y0 * stride + x0, stride, ws->specb);
    match(x, t, spec_a, energy_a, ws->specb, e, passes > 1 ? early : x->peak, res);
    if (!(res->confidence > 0))
        return;
    double sy = res->dy, sx = res->dx;
    for (int p = 1; p < passes; p++) {
        resample_tile(x, ws, b, bh, bw, stride, y0, x0, sy, sx, ws->tile);
        e = slfm_xcorr_spectrum(x, t, ws->tile, x->w, ws->specb);
        slfm_xcorr_result r;
        match(x, t, spec_a, energy_a, ws->specb, e, p + 1 < passes ? early : x->peak, &r);
        if (!(r.confidence > 0))
            break;
        sy += r.dy;
        sx += r.dx;
        res->confidence = r.confidence;
        res->refined = r.refined;
        if (fabs(r.dy) < 1e-3 && fabs(r.dx) < 1e-3)
            break;
    }
    res->dy = sy;
    res->dx = sx;
    res->iy = (int)lround(sy);
    res->ix = (int)lround(sx);
}
