/* Objective field by an edge-following pupil quadrature and 1-D non-uniform FFTs (see pupil_field.h). */
#include "recon/pupil_field.h"

#include "recon/debye.h"
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/zernike.h"

#include <fftw3.h>
#include <math.h>
#include <omp.h>
#include <stddef.h>
#include <stdlib.h>
#include <string.h>

enum { SPREAD = 10 }; /* Gaussian gridding half-width in grid points (Greengard-Lee: ~1e-10 at R = 2) */

struct slfm_pupil_field {
    double k, kmax, dx;
    int max_half;
    int ns, nu;            /* nodes in s (columns, kx) and u (rows, ky) */
    double *kx;            /* [ns] */
    double *ky;            /* [ns][nu] */
    double *cos_t;         /* [ns][nu] */
    double complex *p0;    /* [ns][nu] weight * apodization * exp(i 2 pi W) / (2 pi k^2 N) */
};

void slfm_pupil_field_free(slfm_pupil_field *p)
{
    if (!p)
        return;
    free(p->kx);
    free(p->ky);
    free(p->cos_t);
    free(p->p0);
    free(p);
}

int slfm_pupil_field_create(const slfm_optics *o, const double *zernike_waves, int jmax, double dx_um,
                            int max_half, slfm_pupil_field **out)
{
    *out = NULL;
    if (!(dx_um > 0) || max_half < 1 || max_half > 1 << 16)
        return slfm_fail("pupil field: bad grid (dx %g um, half-size %d)", dx_um, max_half);
    if (zernike_waves && jmax > 91)
        return slfm_fail("pupil field: Zernike index %d beyond the supported 91", jmax);
    slfm_pupil_field *p = calloc(1, sizeof *p);
    if (!p)
        return slfm_fail("pupil field: out of memory");
    const double sin_a = o->na / o->n;
    p->k = 2 * M_PI * o->n / o->wavelength_um;
    p->kmax = p->k * sin_a;
    p->dx = dx_um;
    p->max_half = max_half;
    if (p->kmax * dx_um >= M_PI) {
        slfm_pupil_field_free(p);
        return slfm_fail("pupil field: sample %g um is coarser than the field's Nyquist limit %g um", dx_um,
                         M_PI / p->kmax);
    }
    /* Phase excursion across the window: kmax * X in each direction (radians per unit s or u, over a span
     * of pi or 2). The defocus and aberration phases move light within the window, so they are covered. */
    const double omega = p->kmax * max_half * dx_um;
    p->ns = (int)ceil(1.1 * omega) + 48;
    p->nu = (int)ceil(1.1 * omega) + 48;
    const size_t nn = (size_t)p->ns * p->nu;
    double *s = malloc(sizeof *s * (size_t)p->ns), *ws = malloc(sizeof *ws * (size_t)p->ns);
    double *u = malloc(sizeof *u * (size_t)p->nu), *wu = malloc(sizeof *wu * (size_t)p->nu);
    p->kx = malloc(sizeof *p->kx * (size_t)p->ns);
    p->ky = malloc(sizeof *p->ky * nn);
    p->cos_t = malloc(sizeof *p->cos_t * nn);
    p->p0 = malloc(sizeof *p->p0 * nn);
    if (!s || !ws || !u || !wu || !p->kx || !p->ky || !p->cos_t || !p->p0) {
        free(s);
        free(ws);
        free(u);
        free(wu);
        slfm_pupil_field_free(p);
        return slfm_fail("pupil field: out of memory for %d x %d nodes", p->ns, p->nu);
    }
    slfm_gauss_legendre(p->ns, -M_PI / 2, M_PI / 2, s, ws);
    slfm_gauss_legendre(p->nu, -1, 1, u, wu);
    slfm_wavefront wf;
    const bool aberrated = zernike_waves && slfm_zernike_any(zernike_waves, jmax);
    if (aberrated)
        slfm_wavefront_init(&wf, zernike_waves, jmax);
    const double norm = 2.0 / 3.0 * (1 - pow(sqrt(1 - sin_a * sin_a), 1.5));
    const double pre = 1 / (2 * M_PI * p->k * p->k * norm);
    for (int i = 0; i < p->ns; i++) {
        const double cs = cos(s[i]);
        p->kx[i] = p->kmax * sin(s[i]);
        const double half_width = p->kmax * cs; /* |ky| <= kmax cos s */
        for (int j = 0; j < p->nu; j++) {
            const size_t at = (size_t)i * p->nu + j;
            const double ky = half_width * u[j];
            const double kt2 = p->kx[i] * p->kx[i] + ky * ky;
            const double ct = sqrt(1 - kt2 / (p->k * p->k));
            /* d kx d ky = (kmax cos s ds) (kmax cos s du) */
            const double w = ws[i] * wu[j] * p->kmax * p->kmax * cs * cs * pre / sqrt(ct);
            double phase = 0;
            if (aberrated)
                phase = 2 * M_PI * slfm_wavefront_eval(&wf, p->kx[i] / p->kmax, ky / p->kmax);
            p->ky[at] = ky;
            p->cos_t[at] = ct;
            p->p0[at] = w * cexp(I * phase);
        }
    }
    free(s);
    free(ws);
    free(u);
    free(wu);
    *out = p;
    return 0;
}

/* 1-D type-1 NUFFT by Gaussian gridding (Greengard & Lee 2004): f[m] = sum_j c_j exp(i m tau_j) for
 * m = -half .. half, |tau_j| < pi. */
typedef struct {
    int half, modes, grid;
    double h, tau, deconv0;
    double e3[2 * SPREAD + 1];   /* exp(-(l h)^2 / (4 tau)), l = -SPREAD .. SPREAD */
    double *deconv;              /* [modes]: sqrt(pi / tau) exp(m^2 tau) / grid */
    fftwf_plan plan;
} nufft_t;

static int nufft_init(nufft_t *t, int half, float complex *scratch)
{
    t->half = half;
    t->modes = 2 * half + 1;
    t->grid = slfm_fft_good_size(2 * t->modes);
    t->h = 2 * M_PI / t->grid;
    const double r = (double)t->grid / t->modes;
    t->tau = M_PI * SPREAD / ((double)t->modes * t->modes * r * (r - 0.5));
    for (int l = -SPREAD; l <= SPREAD; l++)
        t->e3[l + SPREAD] = exp(-(l * t->h) * (l * t->h) / (4 * t->tau));
    t->deconv = malloc(sizeof *t->deconv * (size_t)t->modes);
    if (!t->deconv)
        return slfm_fail("pupil field: out of memory");
    for (int m = -half; m <= half; m++)
        t->deconv[m + half] = sqrt(M_PI / t->tau) * exp((double)m * m * t->tau) / t->grid;
    slfm_fftw_lock();
    t->plan = fftwf_plan_dft_1d(t->grid, scratch, scratch, FFTW_BACKWARD, FFTW_ESTIMATE);
    slfm_fftw_unlock();
    if (!t->plan) {
        free(t->deconv);
        return slfm_fail("pupil field: FFTW could not plan %d points", t->grid);
    }
    return 0;
}

static void nufft_free(nufft_t *t)
{
    free(t->deconv);
    if (t->plan) {
        slfm_fftw_lock();
        fftwf_destroy_plan(t->plan);
        slfm_fftw_unlock();
    }
}

/* Adds c exp(-(tau0 - l h)^2 / (4 tau)) to grid[l mod G] for the grid points near tau0. */
static inline void spread(const nufft_t *t, float complex *grid, double tau0, double complex c)
{
    const double pos = tau0 / t->h;
    const int l0 = (int)lround(pos);
    const double d = (pos - l0) * t->h;
    const double e1 = exp(-d * d / (4 * t->tau)), e2 = exp(d * t->h / (2 * t->tau));
    double e2p = 1;
    /* weight(l0 + l) = e1 * e2^l * e3[l]; walk outwards in both directions from l = 0. */
    double complex ce = c * e1;
    int g0 = l0 % t->grid;
    if (g0 < 0)
        g0 += t->grid;
    grid[g0] += (float complex)ce;
    double e2m = 1;
    const double e2i = 1 / e2;
    for (int l = 1; l <= SPREAD; l++) {
        e2p *= e2;
        e2m *= e2i;
        int gp = g0 + l, gm = g0 - l;
        if (gp >= t->grid)
            gp -= t->grid;
        if (gm < 0)
            gm += t->grid;
        grid[gp] += (float complex)(ce * (e2p * t->e3[SPREAD + l]));
        grid[gm] += (float complex)(ce * (e2m * t->e3[SPREAD - l]));
    }
}

/* grid -> f[0 .. modes-1] (f[m + half]). The grid is overwritten. */
static void finish(const nufft_t *t, float complex *grid, double complex *f, ptrdiff_t stride)
{
    fftwf_execute_dft(t->plan, grid, grid);
    for (int m = -t->half; m <= t->half; m++) {
        int g = m < 0 ? m + t->grid : m;
        f[(ptrdiff_t)(m + t->half) * stride] = grid[g] * t->deconv[m + t->half];
    }
}

int slfm_pupil_field_eval(const slfm_pupil_field *p, double z_um, int half, float complex *out)
{
    if (half < 0 || half > p->max_half)
        return slfm_fail("pupil field: window half-size %d beyond the evaluator's %d", half, p->max_half);
    slfm_fftw_init();
    const int ns = p->ns, nu = p->nu, side = 2 * half + 1;
    nufft_t t;
    float complex *probe = fftwf_malloc(sizeof *probe * (size_t)slfm_fft_good_size(2 * side));
    if (!probe)
        return slfm_fail("pupil field: out of memory");
    if (nufft_init(&t, half, probe) != 0) {
        fftwf_free(probe);
        return -1;
    }
    fftwf_free(probe);
    /* Pass 1 (rows, ky): g[i][m] = sum_j c_ij exp(i ky_ij y_m). */
    double complex *g = malloc(sizeof *g * (size_t)ns * side);
    if (!g) {
        nufft_free(&t);
        return slfm_fail("pupil field: out of memory for %d x %d", ns, side);
    }
    int failed = 0;
#pragma omp parallel
    {
        float complex *grid = fftwf_malloc(sizeof *grid * (size_t)t.grid);
        double complex *col = malloc(sizeof *col * (size_t)side);
        if (!grid || !col) {
#pragma omp atomic write
            failed = 1;
        }
#pragma omp for schedule(static)
        for (int i = 0; i < ns; i++) {
            if (!grid || !col)
                continue;
            memset(grid, 0, sizeof *grid * (size_t)t.grid);
            for (int j = 0; j < nu; j++) {
                const size_t at = (size_t)i * nu + j;
                spread(&t, grid, p->ky[at] * p->dx, p->p0[at] * cexp(I * p->k * z_um * p->cos_t[at]));
            }
            finish(&t, grid, g + (size_t)i * side, 1);
        }
        /* Pass 2 (columns, kx): U[m][n] = sum_i exp(i kx_i x_n) g[i][m]. */
#pragma omp for schedule(static)
        for (int m = 0; m < side; m++) {
            if (!grid || !col)
                continue;
            memset(grid, 0, sizeof *grid * (size_t)t.grid);
            for (int i = 0; i < ns; i++)
                spread(&t, grid, p->kx[i] * p->dx, g[(size_t)i * side + m]);
            finish(&t, grid, col, 1);
            for (int n = 0; n < side; n++)
                out[(size_t)m * side + n] = (float complex)col[n];
        }
        fftwf_free(grid);
        free(col);
    }
    free(g);
    nufft_free(&t);
    return failed ? slfm_fail("pupil field: out of memory") : 0;
}

double slfm_pupil_ray_deviation_um(const slfm_optics *o, const double *zernike_waves, int jmax)
{
    if (!zernike_waves || !slfm_zernike_any(zernike_waves, jmax))
        return 0;
    slfm_wavefront wf;
    slfm_wavefront_init(&wf, zernike_waves, jmax);
    /* Gradient on a polar grid by central differences. */
    const double h = 1e-4;
    double gmax = 0;
    for (int ir = 0; ir <= 64; ir++) {
        const double rho = ir / 64.0 * (1 - 2 * h);
        for (int ip = 0; ip < 128; ip++) {
            const double phi = 2 * M_PI * ip / 128, x = rho * cos(phi), y = rho * sin(phi);
            const double gx = slfm_wavefront_eval(&wf, x + h, y) - slfm_wavefront_eval(&wf, x - h, y);
            const double gy = slfm_wavefront_eval(&wf, x, y + h) - slfm_wavefront_eval(&wf, x, y - h);
            const double gr = hypot(gx, gy) / (2 * h);
            if (gr > gmax)
                gmax = gr;
        }
    }
    return o->wavelength_um / o->na * gmax;
}
