/* slfm_psf_generate: wave-optics angular PSFs of a (scanning) light-field microscope.
 *
 * Per depth z and source position (a, b) (volume pixels from the centre of the on-axis lenslet):
 *   1. the objective's field at the native image plane, U(x - M (a, b) vox; z) (debye.h / pupil_field.h),
 *      computed once per depth on a centred window and shifted by whole fine samples;
 *   2. times the microlens array (mla.h), FFT, times the angular-spectrum transfer function over f_ml
 *      (propagate.h), FFT again (the inverse transform as a forward one of the conjugate: only |.|^2 is
 *      needed), |.|^2, binned oversampling x oversampling into sensor pixels;
 *   3. normalised to unit sum over the grid's whole lenslets (the light-field image of that source);
 * then per depth: zero values below threshold x (the largest value of any source's light-field image at
 * that depth, all views), find the support, and re-index into angular PSFs:
 *   H_view(u,v)[Nnum i - a][Nnum j - b] = image of source (a, b) at sensor pixel (u, v) behind lenslet (i, j)
 * (kernel offsets from its centre). A source at the centre of the on-axis lenslet, in focus, thus lands at
 * the centre of the centre view's kernel. The centroid table comes from the same images before the
 * threshold (the light's centre of mass, recon/psf.h).
 * Symmetries: square or circular lenslets on a square grid with an on-axis lenslet, a perfect pupil and
 * the disc of selected views are invariant under the 8 mirrors/rotations of the square (D4) applied to
 * source, lenslet and view alike, so one source per orbit is computed (28 of 169 for Nnum 13) and the
 * others read mirrored; the Debye field is computed for |z| and conjugated for -z. The FFT grid is
 * periodic and centred on the axis, so the discrete problem is exactly D4-symmetric. An aberrated pupil
 * keeps the D4 elements that leave its wavefront unchanged (a subgroup), loses the conjugation, and
 * each depth has its own 2-D pupil integral.
 * Work is grouped by |z| (sizes ascend, so every FFT size is planned once), parallel over (depth, source).
 */
#include "recon/psf.h"
#include "recon/psf_model.h"

#include "recon/debye.h"
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/mla.h"
#include "recon/propagate.h"
#include "recon/pupil_field.h"
#include "recon/zernike.h"

#include <complex.h>
#include <fftw3.h>
#include <math.h>
#include <omp.h>
#include <stddef.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <time.h>

enum {
    MAX_FFT = 4608,    /* largest n x n transform (about 170 MB per buffer) */
    RADIAL_SUB = 4,    /* radial Debye samples per fine sample (cubic interpolation in between) */
};

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

static inline int floordiv(int a, int b)
{
    int q = a / b;
    return (a % b != 0 && ((a < 0) != (b < 0))) ? q - 1 : q;
}

void slfm_psf_tuning_default(slfm_psf_tuning *t)
{
    memset(t, 0, sizeof *t);
    t->margin_pitches = 3;
    t->symmetry = true;
    t->measure_plans = false;
}

/* ---- the model: optics-derived constants, source set and symmetry map ---- */

typedef struct {
    slfm_optics o;
    slfm_psf_tuning tune;
    int nnum, c, osr, period, shift;   /* shift: largest source offset in fine samples (c * osr) */
    double dx_img, dx_obj, tan_a, ray_dev_um;
    double field_energy;               /* integral of |U|^2 over the whole plane, object um^2 (Parseval) */
    const double *zern;
    bool aberrated, symmetric, radial;
    int group_order;                   /* D4 elements that leave the problem invariant */
    int nsrc;
    int (*src)[2];                     /* [nsrc] computed source positions (a, b) */
    int *map_src;                      /* [(a + c) nnum + b + c]: computed source holding (a, b) ... */
    unsigned char *map_g;              /* ... and the D4 element g with g(src) = (a, b) */
    slfm_mla mla;
} model_t;

/* D4 element g = bits (swap << 2 | flip_y << 1 | flip_x) acting on (y, x): g(p) = S P p, P the optional
 * transpose, S the sign flips. The inverse is g^-1(q) = P S q. */
static inline void d4_apply(int g, double py, double px, double *qy, double *qx)
{
    if (g & 4) {
        const double t = py;
        py = px;
        px = t;
    }
    *qy = g & 2 ? -py : py;
    *qx = g & 1 ? -px : px;
}

static inline void d4_inverse(int g, int qy, int qx, int *py, int *px)
{
    if (g & 2)
        qy = -qy;
    if (g & 1)
        qx = -qx;
    if (g & 4) {
        *py = qx;
        *px = qy;
    } else {
        *py = qy;
        *px = qx;
    }
}

static void model_free(model_t *m)
{
    free(m->src);
    free(m->map_src);
    free(m->map_g);
    slfm_mla_free(&m->mla);
}

static int check_sampling(const slfm_optics *o)
{
    /* Highest spatial frequency per axis behind the MLA: the image-side field (NA / M) plus the
     * lenslet chirp at the cell edge (pitch / 2 / (lambda f)). */
    const double dx = o->mla_pitch_um / (o->nnum * o->oversampling);
    const double fmax = o->na / (o->magnification * o->wavelength_um) +
                        o->mla_pitch_um / (2 * o->wavelength_um * o->mla_focal_um);
    const double dx_max = 1 / (2 * fmax);
    if (dx > dx_max) {
        int need = (int)ceil(o->mla_pitch_um / (o->nnum * dx_max));
        if (need % 2 == 0)
            need++;
        return slfm_fail("optics: oversampling %d undersamples the field behind the microlenses (fine sample "
                         "%.3g um, the image-side NA and the lenslet chirp need <= %.3g um): use oversampling "
                         ">= %d",
                         o->oversampling, dx, dx_max, need);
    }
    return 0;
}

static int check_options(const slfm_psf_options *opt)
{
    if (!isfinite(opt->view_radius))
        return slfm_fail("psf options: view_radius must be finite");
    if (!isfinite(opt->threshold) || opt->threshold >= 1)
        return slfm_fail("psf options: threshold %g must be below 1 (0: default 0.005, negative: none)",
                         opt->threshold);
    if (opt->threads < 0 || opt->threads > 4096)
        return slfm_fail("psf options: threads %d must be in [0, 4096]", opt->threads);
    for (int j = 0; j <= SLFM_ZERNIKE_MAX; j++)
        if (!isfinite(opt->zernike_waves[j]) || fabs(opt->zernike_waves[j]) > 10)
            return slfm_fail("psf options: zernike_waves[%d] = %g must be finite and within +-10 waves", j,
                             opt->zernike_waves[j]);
    return 0;
}

static int model_init(model_t *m, const slfm_optics *o, const slfm_psf_options *opt, const slfm_psf_tuning *t)
{
    memset(m, 0, sizeof *m);
    if (slfm_optics_validate(o) != 0 || check_sampling(o) != 0 || check_options(opt) != 0)
        return -1;
    if (!(t->margin_pitches >= 0.5) || t->margin_pitches > 100)
        return slfm_fail("psf tuning: margin %g pitches must be in [0.5, 100]", t->margin_pitches);
    m->o = *o;
    m->tune = *t;
    m->nnum = o->nnum;
    m->c = o->nnum / 2;
    m->osr = o->oversampling;
    m->period = o->nnum * o->oversampling;
    m->shift = m->c * m->osr;
    m->dx_img = o->mla_pitch_um / m->period;
    m->dx_obj = m->dx_img / o->magnification;
    m->tan_a = tan(asin(o->na / o->n));
    {
        /* integral |U|^2 d^2x = (1/(k^2 N))^2 integral over the pupil of |A|^2 d^2k_t = 2 pi (1 - cos a) / (k N)^2,
         * |A|^2 = 1/cos t, d^2k_t = k^2 cos t dOmega; N = (2/3)(1 - cos^1.5 a) (recon/debye.h). */
        const double ca = sqrt(1 - pow(o->na / o->n, 2)), k = 2 * M_PI * o->n / o->wavelength_um;
        const double nn = 2.0 / 3.0 * (1 - pow(ca, 1.5));
        m->field_energy = 2 * M_PI * (1 - ca) / (k * k * nn * nn);
    }
    m->zern = opt->zernike_waves;
    m->aberrated = slfm_zernike_any(opt->zernike_waves, SLFM_ZERNIKE_MAX);
    m->ray_dev_um = slfm_pupil_ray_deviation_um(o, opt->zernike_waves, SLFM_ZERNIKE_MAX);
    m->radial = !m->aberrated && !t->pupil_quadrature;
    if (slfm_mla_init(&m->mla, o) != 0)
        return -1;
    const int nnum = m->nnum, c = m->c;
    m->src = malloc(sizeof *m->src * (size_t)nnum * nnum);
    m->map_src = malloc(sizeof *m->map_src * (size_t)nnum * nnum);
    m->map_g = malloc((size_t)nnum * nnum);
    if (!m->src || !m->map_src || !m->map_g) {
        model_free(m);
        return slfm_fail("psf: out of memory");
    }
    /* The symmetry group: the D4 elements that leave the pupil's wavefront unchanged (all 8 for a
     * perfect pupil, e.g. 4 for astigmatism cos 2 phi, 2 for x coma, 1 for a general aberration). The
     * lens array, the square grid and the disc of selected views are invariant under all of D4. */
    int group[8], ngroup = 0;
    slfm_wavefront wf;
    slfm_wavefront_init(&wf, opt->zernike_waves, SLFM_ZERNIKE_MAX);
    for (int g = 0; g < 8; g++) {
        bool keep = g == 0 || t->symmetry;
        for (int i = 0; keep && m->aberrated && i < 97; i++) {
            /* Points spread over the pupil (a golden-angle spiral), compared with their images. */
            const double rho = sqrt((i + 0.5) / 97), phi = 2.399963229728653 * i;
            const double py = rho * sin(phi), px = rho * cos(phi);
            double qy = py, qx = px;
            if (g & 4) {
                qy = px;
                qx = py;
            }
            if (g & 2)
                qy = -qy;
            if (g & 1)
                qx = -qx;
            const double w0 = slfm_wavefront_eval(&wf, px, py), w1 = slfm_wavefront_eval(&wf, qx, qy);
            keep = fabs(w0 - w1) <= 1e-9 * (1 + fabs(w0));
        }
        if (keep)
            group[ngroup++] = g;
    }
    m->symmetric = ngroup > 1;
    m->group_order = ngroup;
    /* One computed source per orbit (its first position in row-major order); every position maps to it
     * and to the element carrying it there. */
    for (int i = 0; i < nnum * nnum; i++)
        m->map_src[i] = -1;
    for (int a = -c; a <= c; a++)
        for (int b = -c; b <= c; b++) {
            if (m->map_src[(a + c) * nnum + b + c] >= 0)
                continue;
            const int idx = m->nsrc++;
            m->src[idx][0] = a;
            m->src[idx][1] = b;
            for (int k = 0; k < ngroup; k++) {
                const int g = group[k];
                int y = a, x = b;
                if (g & 4) {
                    y = b;
                    x = a;
                }
                if (g & 2)
                    y = -y;
                if (g & 1)
                    x = -x;
                const int cell = (y + c) * nnum + x + c;
                if (m->map_src[cell] < 0) {
                    m->map_src[cell] = idx;
                    m->map_g[cell] = (unsigned char)g;
                }
            }
        }
    return 0;
}

/* ---- the grid of one depth ---- */

typedef struct {
    int n, hi;       /* FFT size; fine offsets from the axis run -n/2 .. hi */
    int k, s;        /* whole lenslets on each side of the on-axis one; sensor image side (2k + 1) nnum */
    int hf, side_f;  /* centred field window: offsets -hf .. hf */
} grid_t;

static int grid_for(const model_t *m, double z_abs, grid_t *g)
{
    /* Geometric support of the field at the MLA (marginal ray, plus the aberration's ray deviation),
     * the half-lenslet source offset, and the margin. */
    const double support = m->o.magnification * (z_abs * m->tan_a + m->ray_dev_um);
    const double half = support + m->shift * m->dx_img + m->tune.margin_pitches * m->o.mla_pitch_um;
    double need = 2 * ceil(half / m->dx_img) + 1;
    if (need < 3 * m->period)
        need = 3 * m->period;
    if (need > MAX_FFT)
        return slfm_fail("psf: depth %g um needs a %.0f^2 FFT (more than %d^2): narrow z_min_um/z_max_um",
                         z_abs, need, MAX_FFT);
    g->n = slfm_fft_good_size((int)need);
    g->hi = g->n - 1 - g->n / 2;
    g->k = (g->hi - (m->period - 1) / 2) / m->period;
    g->s = (2 * g->k + 1) * m->nnum;
    g->hf = g->n / 2 + m->shift;
    g->side_f = 2 * g->hf + 1;
    return 0;
}

/* Radial samples needed to fill a window of half-size hf (corner distance, cubic stencil). */
static int radial_count(int hf) { return (int)ceil(hf * M_SQRT2 * RADIAL_SUB) + 4; }

/* Fills the centred window [2 hf + 1]^2 from radial samples u[m] at m / RADIAL_SUB fine samples, by
 * 4-point Lagrange interpolation (u is even in r), using the octant symmetry. */
static void fill_radial(const double complex *u, int hf, float complex *f)
{
    const int side = 2 * hf + 1;
#pragma omp parallel for schedule(dynamic, 16)
    for (int y = 0; y <= hf; y++)
        for (int x = 0; x <= y; x++) {
            double t = sqrt((double)y * y + (double)x * x) * RADIAL_SUB;
            int i = (int)t;
            double q = t - i;
            double complex p0 = u[i > 0 ? i - 1 : 1], p1 = u[i], p2 = u[i + 1], p3 = u[i + 2];
            double w0 = -q * (q - 1) * (q - 2) / 6, w1 = (q + 1) * (q - 1) * (q - 2) / 2;
            double w2 = -(q + 1) * q * (q - 2) / 2, w3 = (q + 1) * q * (q - 1) / 6;
            float complex v = (float complex)(w0 * p0 + w1 * p1 + w2 * p2 + w3 * p3);
            const int ys[2] = {hf + y, hf - y}, xs[2] = {hf + x, hf - x};
            for (int sy = 0; sy < 2; sy++)
                for (int sx = 0; sx < 2; sx++) {
                    f[(size_t)ys[sy] * side + xs[sx]] = v;
                    f[(size_t)xs[sx] * side + ys[sy]] = v;
                }
        }
}

/* ---- per-FFT-size context ---- */

/* Buffers are allocated once for the largest size (so that changing sizes costs no page faults); the
 * plan, transfer function and MLA columns are redone per size. Rows are ld = n + ROW_PAD elements apart:
 * with a power-of-two-rich n the column passes of an unpadded n x n array hit the same cache sets, which
 * made FFTW_ESTIMATE plans up to 20x slower (1536^2: 100-170 ns per point, padded 10); padded, ESTIMATE
 * plans run about as fast as FFTW_MEASURE ones, which cost 1-3 s of planning per size. */
enum { ROW_PAD = 8 };
typedef struct {
    int n, ld, cap_n;
    fftwf_plan plan;        /* forward, in place, n x n */
    unsigned flags;
    float complex *tf;      /* [n][ld] angular spectrum over f_ml, FFTW order */
    int *cell;              /* [n] lenslet-cell index of fine offset (p - n/2) */
    float complex *tcol;    /* [n] lenslet phase of column p */
    int nworkers;
    float complex **work;   /* [nworkers][n][ld] */
} size_ctx;

static void size_ctx_free(size_ctx *z)
{
    if (z->plan) {
        slfm_fftw_lock();
        fftwf_destroy_plan(z->plan);
        slfm_fftw_unlock();
    }
    fftwf_free(z->tf);
    free(z->cell);
    free(z->tcol);
    if (z->work)
        for (int i = 0; i < z->nworkers; i++)
            fftwf_free(z->work[i]);
    free(z->work);
    memset(z, 0, sizeof *z);
}

static int size_ctx_init(size_ctx *z, int cap_n, int nworkers)
{
    memset(z, 0, sizeof *z);
    z->cap_n = cap_n;
    z->nworkers = nworkers;
    const size_t nn = (size_t)cap_n * (cap_n + ROW_PAD);
    z->tf = fftwf_malloc(sizeof *z->tf * nn);
    z->cell = malloc(sizeof *z->cell * (size_t)cap_n);
    z->tcol = malloc(sizeof *z->tcol * (size_t)cap_n);
    z->work = calloc((size_t)nworkers, sizeof *z->work);
    if (!z->tf || !z->cell || !z->tcol || !z->work)
        goto oom;
    for (int i = 0; i < nworkers; i++)
        if (!(z->work[i] = fftwf_malloc(sizeof **z->work * nn)))
            goto oom;
    return 0;
oom:
    size_ctx_free(z);
    return slfm_fail("psf: out of memory for %d^2 transforms on %d threads", cap_n, nworkers);
}

static int size_ctx_set(size_ctx *z, const model_t *m, int n)
{
    if (n > z->cap_n)
        return slfm_fail("psf: internal: transform %d beyond the buffers' %d", n, z->cap_n);
    if (z->plan) {
        slfm_fftw_lock();
        fftwf_destroy_plan(z->plan);
        slfm_fftw_unlock();
        z->plan = NULL;
    }
    z->n = n;
    z->ld = m->tune.unpadded_rows ? n : n + ROW_PAD;
    for (int p = 0; p < n; p++) {
        z->cell[p] = slfm_mla_cell(&m->mla, p - n / 2);
        z->tcol[p] = m->mla.phase[z->cell[p]];
    }
    slfm_angular_spectrum(n, m->dx_img, m->o.wavelength_um, m->o.mla_focal_um, z->tf);
    if (z->ld != n) /* spread the rows out to the padded stride, last row first */
        for (int py = n - 1; py > 0; py--)
            memmove(z->tf + (size_t)py * z->ld, z->tf + (size_t)py * n, sizeof *z->tf * (size_t)n);
    z->flags = m->tune.measure_plans && !m->tune.plan_per_call ? slfm_fft_measure_flag() : FFTW_ESTIMATE;
    if (!m->tune.plan_per_call) {
        /* Planned on worker 0's buffer (FFTW_MEASURE overwrites it); executed on every worker's. */
        const int dims[2] = {n, n}, embed[2] = {n, z->ld};
        slfm_fftw_lock();
        z->plan = fftwf_plan_many_dft(2, dims, 1, z->work[0], embed, 1, 0, z->work[0], embed, 1, 0, FFTW_FORWARD,
                                      z->flags);
        slfm_fftw_unlock();
        if (!z->plan)
            return slfm_fail("psf: FFTW could not plan a %d^2 transform", n);
    }
    return 0;
}

static void fft_forward(const size_ctx *z, float complex *buf)
{
    if (z->plan) {
        fftwf_execute_dft(z->plan, buf, buf);
        return;
    }
    /* Naive baseline: plan every call (under the planner lock, as any concurrent planning must be). */
    const int dims[2] = {z->n, z->n}, embed[2] = {z->n, z->ld};
    slfm_fftw_lock();
    fftwf_plan p = fftwf_plan_many_dft(2, dims, 1, buf, embed, 1, 0, buf, embed, 1, 0, FFTW_FORWARD, FFTW_ESTIMATE);
    slfm_fftw_unlock();
    fftwf_execute(p);
    slfm_fftw_lock();
    fftwf_destroy_plan(p);
    slfm_fftw_unlock();
}

/* One source's light-field image: fills img [g->s]^2, normalised to the source's total light; returns the
 * fraction of the light on the grid that fell outside its whole lenslets, or -1 if there is no light. */
static double source_image(const model_t *m, const grid_t *g, const size_ctx *z, const float complex *f,
                           bool conj_field, int a, int b, float complex *w, float *img)
{
    const int n = g->n, ld = z->ld, c0 = n / 2, sa = a * m->osr, sb = b * m->osr;
    const int period = m->period;
    /* 1. Shifted objective field times the MLA. Complex products written out in reals: C's complex
     * multiply carries NaN recovery that keeps the compiler from vectorising. */
    const float sign = conj_field ? -1.0f : 1.0f;
    const float *tc = (const float *)z->tcol;
    for (int py = 0; py < n; py++) {
        const int my = py - c0, cy = z->cell[py];
        const float tyr = crealf(m->mla.phase[cy]), tyi = cimagf(m->mla.phase[cy]);
        const float *fr = (const float *)(f + (size_t)(my - sa + g->hf) * g->side_f + (g->hf - c0 - sb));
        float *wr = (float *)(w + (size_t)py * ld);
#pragma omp simd
        for (int px = 0; px < n; px++) {
            const float ar = fr[2 * px], ai = sign * fr[2 * px + 1];
            const float tr = tyr * tc[2 * px] - tyi * tc[2 * px + 1], ti = tyr * tc[2 * px + 1] + tyi * tc[2 * px];
            wr[2 * px] = ar * tr - ai * ti;
            wr[2 * px + 1] = ar * ti + ai * tr;
        }
        if (m->mla.circular) {
            const unsigned char *open = m->mla.open + (size_t)cy * period;
            for (int px = 0; px < n; px++)
                if (!open[z->cell[px]])
                    wr[2 * px] = wr[2 * px + 1] = 0;
        }
    }
    /* An even grid has one unpaired row and column (offset -n/2, its own mirror image under the periodic
     * m -> -m); clearing them makes the discrete problem exactly mirror-symmetric. The margin keeps the
     * field there negligible. */
    if (n % 2 == 0) {
        memset(w, 0, sizeof *w * (size_t)n);
        for (int py = 0; py < n; py++)
            w[(size_t)py * ld] = 0;
    }
    /* 2. Propagate over f_ml: F^-1[H F[w]] = conj(F[conj(H F[w])]); the outer conj is irrelevant to |.|^2. */
    fft_forward(z, w);
    for (int py = 0; py < n; py++) {
        float *wf = (float *)(w + (size_t)py * ld);
        const float *hf = (const float *)(z->tf + (size_t)py * ld);
#pragma omp simd
        for (int px = 0; px < n; px++) {
            const float xr = wf[2 * px], xi = wf[2 * px + 1], hr = hf[2 * px], hi = hf[2 * px + 1];
            wf[2 * px] = xr * hr - xi * hi;
            wf[2 * px + 1] = -(xr * hi + xi * hr);
        }
    }
    fft_forward(z, w);
    /* 3. Intensity, binned into sensor pixels over the whole lenslets, in one pass over the rows. */
    const int osr = m->osr, h = osr / 2, s = g->s, kn = g->k * m->nnum + m->c;
    const int row0 = c0 - osr * kn - h; /* first fine row (and column) of the sensor image */
    memset(img, 0, sizeof *img * (size_t)s * s);
    double total = 0, inside = 0;
    for (int py = 0; py < n; py++) {
        const float complex *wr = w + (size_t)py * ld;
        float rsum = 0;
        for (int px = 0; px < n; px++)
            rsum += crealf(wr[px]) * crealf(wr[px]) + cimagf(wr[px]) * cimagf(wr[px]);
        total += rsum;
        const int y = floordiv(py - row0, osr);
        if (y < 0 || y >= s)
            continue;
        float *orow = img + (size_t)y * s;
        const float complex *wb = wr + row0;
        for (int x = 0; x < s; x++) {
            float acc = 0;
            for (int q = 0; q < osr; q++) {
                const float complex v = wb[osr * x + q];
                acc += crealf(v) * crealf(v) + cimagf(v) * cimagf(v);
            }
            orow[x] += acc;
        }
    }
    for (size_t i = 0; i < (size_t)s * s; i++)
        inside += img[i];
    if (!(inside > 0) || !isfinite(inside))
        return -1;
    /* Normalise to the source's whole light: the two unnormalised DFTs scale energy by n^4, and the field's
     * energy over the whole plane is m->field_energy, so the image holds the fraction of the source's
     * photons reaching each sensor pixel, independent of how far the grid reaches (the far diffraction
     * tails beyond it, light blocked between circular lenslets, are lost as in the microscope). */
    const double full = (double)n * n * (double)n * n * m->field_energy / (m->dx_obj * m->dx_obj);
    const float inv = (float)(1 / full);
    for (size_t i = 0; i < (size_t)s * s; i++)
        img[i] *= inv;
    return total > inside ? 1 - inside / total : 0;
}

/* ---- objective fields ---- */

typedef struct {
    slfm_debye *debye;   /* shared J0 table (radial path) */
    slfm_pupil_field *pupil; /* edge-following pupil quadrature (aberrated path) */
    double complex *radial;
    int radial_cap;
} field_ctx;

static void field_ctx_free(field_ctx *fc)
{
    slfm_debye_free(fc->debye);
    slfm_pupil_field_free(fc->pupil);
    free(fc->radial);
    memset(fc, 0, sizeof *fc);
}

/* The centred window [g->side_f]^2 of the objective field at depth z into f. */
static int objective_field(const model_t *m, field_ctx *fc, const grid_t *g, double z, float complex *f)
{
    if (!m->radial)
        return slfm_pupil_field_eval(fc->pupil, z, g->hf, f);
    const int count = radial_count(g->hf);
    if (count > fc->radial_cap) {
        free(fc->radial);
        fc->radial = malloc(sizeof *fc->radial * (size_t)count);
        fc->radial_cap = fc->radial ? count : 0;
        if (!fc->radial)
            return slfm_fail("psf: out of memory");
    }
    const double dr = m->dx_obj / RADIAL_SUB;
    if (m->tune.direct_debye) {
        if (slfm_debye_profile_direct(&m->o, z, dr, count, fc->radial) != 0)
            return -1;
    } else if (slfm_debye_radial(fc->debye, z, count, fc->radial) != 0) {
        return -1;
    }
    fill_radial(fc->radial, g->hf, f);
    return 0;
}

/* ---- per-depth kernels ---- */

typedef struct {
    int radius;
    size_t floats;
    float *data;   /* [nviews][side][side], mmap'd so that it returns to the system when released */
    float *centroid; /* [nviews][2] (dy, dx) of the un-thresholded light, volume pixels */
} depth_kernels;

static float *big_alloc(size_t floats)
{
    void *p = mmap(NULL, floats * sizeof(float) + 1, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS, -1, 0);
    return p == MAP_FAILED ? NULL : p;
}

static void big_free(float *p, size_t floats)
{
    if (p)
        munmap(p, floats * sizeof(float) + 1);
}

/* The centre of mass of each selected view's light at one depth, from the un-thresholded light-field
 * images over the grid's whole lenslets: the physical PSF's centroid (recon/psf.h), which the threshold
 * would bias (it removes the low inner skirt of an off-axis view and keeps the higher outer one).
 * Per computed source and sensor pixel P, S0 = sum over lenslets L of img[L][P] and S1 = sum of L img[L][P];
 * the kernel of view V holds, for the cell (a, b) = g(src), img[g^-1 L][g^-1 V] at offset nnum L - (a, b),
 * so its moments are S0 and nnum g(S1) - (a, b) S0 at P = g^-1 V (g a signed permutation, linear). */
static int depth_centroids(const model_t *m, const grid_t *g, float *const *imgs, const slfm_view *views, int nviews,
                           float *centroid)
{
    const int nnum = m->nnum, c = m->c, s = g->s, k = g->k, npx = nnum * nnum;
    double *mom = malloc(sizeof *mom * (size_t)m->nsrc * npx * 3); /* [src][pixel]{S0, S1y, S1x} */
    if (!mom)
        return slfm_fail("psf: out of memory for the centroid moments");
#pragma omp parallel for schedule(dynamic)
    for (int i = 0; i < m->nsrc; i++) {
        double *mi = mom + (size_t)i * npx * 3;
        memset(mi, 0, sizeof *mi * (size_t)npx * 3);
        for (int y = 0; y < s; y++) {
            const int li = y / nnum - k, pu = y % nnum;
            const float *row = imgs[i] + (size_t)y * s;
            for (int lj = -k; lj <= k; lj++) {
                const float *cell = row + (size_t)(lj + k) * nnum;
                for (int pv = 0; pv < nnum; pv++) {
                    double *e = mi + ((size_t)pu * nnum + pv) * 3;
                    const double val = cell[pv];
                    e[0] += val;
                    e[1] += li * val;
                    e[2] += lj * val;
                }
            }
        }
    }
    for (int va = 0; va < nviews; va++) {
        double s0 = 0, sy = 0, sx = 0;
        for (int cell = 0; cell < npx; cell++) {
            const int ap = cell / nnum - c, bp = cell % nnum - c, gg = m->map_g[cell];
            int pu, pv;
            d4_inverse(gg, views[va].u, views[va].v, &pu, &pv);
            const double *e = mom + ((size_t)m->map_src[cell] * npx + (size_t)(pu + c) * nnum + pv + c) * 3;
            double gy, gx;
            d4_apply(gg, e[1], e[2], &gy, &gx);
            s0 += e[0];
            sy += nnum * gy - ap * e[0];
            sx += nnum * gx - bp * e[0];
        }
        centroid[2 * va] = s0 > 0 ? (float)(sy / s0) : 0.0f;
        centroid[2 * va + 1] = s0 > 0 ? (float)(sx / s0) : 0.0f;
    }
    free(mom);
    return 0;
}

/* Threshold, support and re-indexing of one depth from its nsrc light-field images. */
static int assemble_depth(const model_t *m, const grid_t *g, float *const *imgs, double rel_threshold,
                          const slfm_view *views, int nviews, depth_kernels *out)
{
    const int nnum = m->nnum, c = m->c, s = g->s, k = g->k;
    const size_t npix = (size_t)s * s;
    float vmax = 0;
#pragma omp parallel for reduction(max : vmax) schedule(static)
    for (int i = 0; i < m->nsrc; i++)
        for (size_t p = 0; p < npix; p++)
            if (imgs[i][p] > vmax)
                vmax = imgs[i][p];
    const float t = (float)(rel_threshold * vmax);
    /* Support: largest Chebyshev offset of a kept value in a selected view. The selected views are a
     * disc, so the D4 images of the computed sources have the same support. */
    int radius = 0;
#pragma omp parallel for reduction(max : radius) schedule(dynamic)
    for (int i = 0; i < m->nsrc; i++) {
        const int a = m->src[i][0], b = m->src[i][1];
        for (int va = 0; va < nviews; va++) {
            const int u = views[va].u, v = views[va].v;
            for (int li = -k; li <= k; li++) {
                const float *row = imgs[i] + (size_t)((li + k) * nnum + u + c) * s + (v + c);
                const int dy = abs(nnum * li - a);
                for (int lj = -k; lj <= k; lj++) {
                    float val = row[(size_t)(lj + k) * nnum];
                    if (val > 0 && val >= t) {
                        int d = dy > abs(nnum * lj - b) ? dy : abs(nnum * lj - b);
                        if (d > radius)
                            radius = d;
                    }
                }
            }
        }
    }
    out->centroid = malloc(sizeof *out->centroid * (size_t)nviews * 2);
    if (!out->centroid || depth_centroids(m, g, imgs, views, nviews, out->centroid) != 0)
        return out->centroid ? -1 : slfm_fail("psf: out of memory");
    const int side = 2 * radius + 1;
    out->radius = radius;
    out->floats = (size_t)nviews * side * side;
    out->data = big_alloc(out->floats);
    if (!out->data)
        return slfm_fail("psf: out of memory for %d kernels of %dx%d", nviews, side, side);
    /* Gather: kernel offset (dy, dx) = (nnum li - ap, nnum lj - bp) holds source (ap, bp) = g(src) at
     * lenslet (li, lj), view (u, v), i.e. the computed image of src at view g^-1(u, v), lenslet
     * g^-1(li, lj). g^-1 is a signed permutation, so the address in that image is affine in (li, lj):
     * base + li * step_i + lj * step_j, and |g^-1(li, lj)| <= k iff |li|, |lj| <= k. */
    const int ncell = nnum * nnum;
#pragma omp parallel for schedule(dynamic)
    for (int va = 0; va < nviews; va++) {
        const int u = views[va].u, v = views[va].v;
        float *kern = out->data + (size_t)va * side * side;
        for (int cell = 0; cell < ncell; cell++) {
            const int ap = cell / nnum - c, bp = cell % nnum - c, gg = m->map_g[cell];
            const float *img = imgs[m->map_src[cell]];
            int pu, pv, iy0, ix0, iy1, ix1;
            d4_inverse(gg, u, v, &pu, &pv);
            d4_inverse(gg, 1, 0, &iy0, &ix0); /* image of the unit lenslet steps */
            d4_inverse(gg, 0, 1, &iy1, &ix1);
            const ptrdiff_t base = (ptrdiff_t)(k * nnum + pu + c) * s + (k * nnum + pv + c);
            const ptrdiff_t step_i = (ptrdiff_t)iy0 * nnum * s + (ptrdiff_t)ix0 * nnum;
            const ptrdiff_t step_j = (ptrdiff_t)iy1 * nnum * s + (ptrdiff_t)ix1 * nnum;
            /* Lenslets whose offset lies inside the kernel: |nnum li - ap| <= radius. */
            const int li_lo = -floordiv(radius - ap, nnum), li_hi = floordiv(radius + ap, nnum);
            const int lj_lo = -floordiv(radius - bp, nnum), lj_hi = floordiv(radius + bp, nnum);
            for (int li = li_lo > -k ? li_lo : -k; li <= (li_hi < k ? li_hi : k); li++) {
                const int ky = nnum * li - ap + radius;
                float *krow = kern + (size_t)ky * side;
                const float *src_row = img + base + li * step_i;
                for (int lj = lj_lo > -k ? lj_lo : -k; lj <= (lj_hi < k ? lj_hi : k); lj++) {
                    const float val = src_row[lj * step_j];
                    krow[nnum * lj - bp + radius] = val >= t ? val : 0;
                }
            }
        }
    }
    return 0;
}

/* ---- the generator ---- */

typedef struct {
    int d[2];          /* depth indices (d[1] = -1 if single) */
    bool conj[2];      /* the depth uses conj of the group's field */
    double z_field;    /* depth at which the field is computed */
    double z_abs;
    double work;       /* progress units per item (the transforms' n^2) */
} group_t;

static int cmp_group(const void *pa, const void *pb)
{
    const group_t *a = pa, *b = pb;
    if (a->z_abs != b->z_abs)
        return a->z_abs < b->z_abs ? -1 : 1;
    return a->d[0] - b->d[0];
}

static int resolve_threads(const slfm_psf_options *opt)
{
    return opt->threads > 0 ? opt->threads : omp_get_max_threads();
}

static double resolve_threshold(const slfm_psf_options *opt)
{
    return opt->threshold == 0 ? 0.005 : opt->threshold < 0 ? 0 : opt->threshold;
}

static int generate(const slfm_optics *optics, const slfm_psf_options *opt, const slfm_psf_tuning *tuning,
                    const slfm_progress *progress, slfm_psf **out, slfm_psf_stats *stats)
{
    *out = NULL;
    slfm_psf_tuning tune;
    if (tuning)
        tune = *tuning;
    else
        slfm_psf_tuning_default(&tune);
    slfm_psf_stats st;
    memset(&st, 0, sizeof st);
    slfm_fftw_init();
    model_t m;
    if (model_init(&m, optics, opt, &tune) != 0)
        return slfm_error_prefix("psf");
    st.sources_per_depth = m.nsrc;

    int rc = -1;
    const int nd = slfm_optics_num_depths(optics), nthreads = resolve_threads(opt);
    const double threshold = resolve_threshold(opt);
    double *z = malloc(sizeof *z * (size_t)nd);
    group_t *groups = malloc(sizeof *groups * (size_t)nd);
    depth_kernels *dk = calloc((size_t)nd, sizeof *dk);
    int *radius = malloc(sizeof *radius * (size_t)nd);
    float **imgs = NULL;
    float complex *field = NULL;
    size_t field_cap = 0, img_cap = 0;
    field_ctx fc = {0};
    size_ctx sz = {0};
    slfm_view *views = NULL;
    slfm_psf *psf = NULL;
    int ngroups = 0;
    if (!z || !groups || !dk || !radius) {
        slfm_fail("psf: out of memory");
        goto done;
    }
    const double vr = opt->view_radius < 0 ? optics->view_radius : opt->view_radius;
    const int nviews = slfm_views_select(optics->nnum, vr, NULL, 0);
    if (nviews < 1) {
        slfm_fail("psf: view radius %g selects no view", vr);
        goto done;
    }
    views = malloc(sizeof *views * (size_t)nviews);
    if (!views) {
        slfm_fail("psf: out of memory");
        goto done;
    }
    slfm_views_select(optics->nnum, vr, views, nviews);

    /* Depth groups: +-z pairs share one field (conjugated) when symmetric and radial. */
    double zmax = 0;
    for (int d = 0; d < nd; d++) {
        z[d] = slfm_optics_depth_um(optics, d);
        if (fabs(z[d]) < 1e-9 * optics->z_step_um)
            z[d] = 0;
        if (fabs(z[d]) > zmax)
            zmax = fabs(z[d]);
    }
    {
        bool *used = calloc((size_t)nd, 1);
        if (!used) {
            slfm_fail("psf: out of memory");
            goto done;
        }
        for (int d = 0; d < nd; d++) {
            if (used[d])
                continue;
            group_t gr = {.d = {d, -1}, .conj = {false, false}, .z_field = z[d], .z_abs = fabs(z[d])};
            used[d] = true;
            if (m.symmetric && m.radial) { /* perfect pupil: U(-z) = conj U(z) */
                gr.z_field = fabs(z[d]);
                gr.conj[0] = z[d] < 0;
                for (int e = d + 1; e < nd; e++)
                    if (!used[e] && fabs(z[e] + z[d]) <= 1e-9 * optics->z_step_um && z[d] != 0) {
                        gr.d[1] = e;
                        gr.conj[1] = z[e] < 0;
                        used[e] = true;
                        break;
                    }
            }
            groups[ngroups++] = gr;
        }
        free(used);
    }
    qsort(groups, (size_t)ngroups, sizeof *groups, cmp_group);

    /* The radial Debye table, shared by every depth. */
    double t0 = now_s();
    grid_t gmax;
    if (grid_for(&m, zmax, &gmax) != 0)
        goto done;
    if (m.radial && !tune.direct_debye) {
        if (slfm_progress_report(progress, 0, 1, "objective field")) {
            slfm_fail("psf: cancelled");
            goto done;
        }
        const double dr = m.dx_obj / RADIAL_SUB;
        if (slfm_debye_create(optics, radial_count(gmax.hf) * dr, dr, zmax, &fc.debye) != 0)
            goto done;
        st.debye_nodes = slfm_debye_nodes(fc.debye);
    } else if (!m.radial) {
        if (slfm_progress_report(progress, 0, 1, "objective field")) {
            slfm_fail("psf: cancelled");
            goto done;
        }
        if (slfm_pupil_field_create(optics, opt->zernike_waves, SLFM_ZERNIKE_MAX, m.dx_obj, gmax.hf, &fc.pupil) != 0)
            goto done;
    }
    st.seconds_field += now_s() - t0;

    /* Progress in units of transform work (n^2 per item), so that the ETA holds while sizes grow. */
    double total_work = 0, done_work = 0;
    for (int i = 0; i < ngroups; i++) {
        grid_t gi;
        if (grid_for(&m, groups[i].z_abs, &gi) != 0)
            goto done;
        groups[i].work = (double)gi.n * gi.n;
        total_work += groups[i].work * m.nsrc * (groups[i].d[1] >= 0 ? 2 : 1);
    }
    atomic_int cancelled = 0;
    st.fft_size_min = 1 << 30;
    double lost_max = 0;

    for (int gi = 0; gi < ngroups && !atomic_load(&cancelled); gi++) {
        const group_t *gr = &groups[gi];
        grid_t g;
        if (grid_for(&m, gr->z_abs, &g) != 0)
            goto done;
        if (g.n != sz.n) {
            t0 = now_s();
            if (sz.cap_n == 0 && size_ctx_init(&sz, gmax.n, nthreads) != 0)
                goto done;
            if (size_ctx_set(&sz, &m, g.n) != 0)
                goto done;
            st.seconds_plans += now_s() - t0;
            st.fft_sizes++;
            if (g.n < st.fft_size_min)
                st.fft_size_min = g.n;
            if (g.n > st.fft_size_max)
                st.fft_size_max = g.n;
        }
        /* Objective field of this group. */
        t0 = now_s();
        const size_t fneed = (size_t)g.side_f * g.side_f;
        if (fneed > field_cap) {
            free(field);
            field = malloc(sizeof *field * fneed);
            field_cap = field ? fneed : 0;
            if (!field) {
                slfm_fail("psf: out of memory for the objective field (%d^2)", g.side_f);
                goto done;
            }
        }
        if (objective_field(&m, &fc, &g, gr->z_field, field) != 0)
            goto done;
        st.seconds_field += now_s() - t0;

        /* Light-field images of every (depth, source) of the group. */
        t0 = now_s();
        const int ndg = gr->d[1] >= 0 ? 2 : 1, nitems = ndg * m.nsrc;
        const size_t npix = (size_t)g.s * g.s;
        if ((size_t)nitems * npix > img_cap) {
            if (imgs)
                free(imgs[0]);
            free(imgs);
            imgs = malloc(sizeof *imgs * (size_t)2 * m.nsrc);
            float *block = imgs ? malloc(sizeof *block * (size_t)nitems * npix) : NULL;
            if (!block) {
                free(imgs);
                imgs = NULL;
                img_cap = 0;
                slfm_fail("psf: out of memory for %d light-field images of %dx%d", nitems, g.s, g.s);
                goto done;
            }
            imgs[0] = block;
            img_cap = (size_t)nitems * npix;
        }
        for (int i = 1; i < nitems; i++)
            imgs[i] = imgs[0] + (size_t)i * npix;
        atomic_int failed = 0, items_done = 0;
        double group_lost = 0;
#pragma omp parallel for schedule(dynamic, 1) num_threads(nthreads) reduction(max : group_lost)
        for (int it = 0; it < nitems; it++) {
            if (atomic_load(&cancelled) || atomic_load(&failed))
                continue;
            const int which = it / m.nsrc, si = it % m.nsrc, tid = omp_get_thread_num();
            double lost = source_image(&m, &g, &sz, field, gr->conj[which], m.src[si][0], m.src[si][1],
                                       sz.work[tid], imgs[it]);
            if (lost < 0)
                atomic_store(&failed, 1);
            else if (lost > group_lost)
                group_lost = lost;
            int finished = atomic_fetch_add(&items_done, 1) + 1;
            if (tid == 0 && slfm_progress_report(progress, done_work + finished * gr->work, total_work, "light field"))
                atomic_store(&cancelled, 1);
        }
        if (group_lost > lost_max)
            lost_max = group_lost;
        st.transforms += 2LL * nitems;
        st.seconds_light_field += now_s() - t0;
        if (atomic_load(&failed)) {
            slfm_fail("psf: depth %g um: a light-field image received no light", z[gr->d[0]]);
            goto done;
        }
        if (atomic_load(&cancelled))
            break;
        done_work += nitems * gr->work;
        /* Kernels of the group's depths. */
        t0 = now_s();
        for (int w = 0; w < ndg; w++) {
            const int d = gr->d[w];
            if (assemble_depth(&m, &g, imgs + (size_t)w * m.nsrc, threshold, views, nviews, &dk[d]) != 0)
                goto done;
            radius[d] = dk[d].radius;
        }
        st.seconds_kernels += now_s() - t0;
        if (slfm_progress_report(progress, done_work, total_work, "light field"))
            atomic_store(&cancelled, 1);
    }
    if (atomic_load(&cancelled)) {
        slfm_fail("psf: cancelled");
        goto done;
    }
    st.lost_fraction_max = lost_max;

    /* Into the container; each depth's block is released as soon as it is copied. */
    t0 = now_s();
    if (slfm_psf_alloc(optics, nviews, views, nd, z, radius, &psf) != 0)
        goto done;
    for (int d = 0; d < nd; d++) {
        const size_t sq = (size_t)slfm_psf_side(psf, d) * slfm_psf_side(psf, d);
        for (int a = 0; a < nviews; a++)
            memcpy(psf->data + psf->offset[(size_t)a * nd + d], dk[d].data + (size_t)a * sq, sq * sizeof(float));
        big_free(dk[d].data, dk[d].floats);
        dk[d].data = NULL;
        for (int a = 0; a < nviews; a++) {
            psf->centroid[((size_t)a * nd + d) * 2] = dk[d].centroid[2 * a];
            psf->centroid[((size_t)a * nd + d) * 2 + 1] = dk[d].centroid[2 * a + 1];
        }
    }
    memcpy(psf->zernike_waves, opt->zernike_waves, sizeof psf->zernike_waves);
    st.seconds_kernels += now_s() - t0;
    slfm_progress_report(progress, total_work, total_work, "done");
    *out = psf;
    psf = NULL;
    rc = 0;
done:
    if (rc != 0 && strncmp(slfm_error(), "psf", 3) != 0)
        slfm_error_prefix("psf");
    slfm_psf_free(psf);
    if (dk)
        for (int d = 0; d < nd; d++) {
            big_free(dk[d].data, dk[d].floats);
            free(dk[d].centroid);
        }
    free(dk);
    if (imgs)
        free(imgs[0]);
    free(imgs);
    free(field);
    field_ctx_free(&fc);
    size_ctx_free(&sz);
    free(views);
    free(radius);
    free(groups);
    free(z);
    model_free(&m);
    if (stats) {
        if (st.fft_size_min == 1 << 30)
            st.fft_size_min = 0;
        *stats = st;
    }
    return rc;
}

int slfm_psf_generate_tuned(const slfm_optics *optics, const slfm_psf_options *opt,
                            const slfm_psf_tuning *tuning, const slfm_progress *progress, slfm_psf **out,
                            slfm_psf_stats *stats)
{
    /* opt->threads bounds every parallel region of the call (the calling thread's OpenMP setting is
     * restored afterwards). */
    const int saved = omp_get_max_threads();
    if (opt->threads > 0)
        omp_set_num_threads(opt->threads);
    int rc = generate(optics, opt, tuning, progress, out, stats);
    if (opt->threads > 0)
        omp_set_num_threads(saved);
    return rc;
}

int slfm_psf_generate(const slfm_optics *optics, const slfm_psf_options *opt, const slfm_progress *progress,
                      slfm_psf **out)
{
    return slfm_psf_generate_tuned(optics, opt, NULL, progress, out, NULL);
}

/* ---- single-source access for tests and the simulator ---- */

int slfm_psf_source_image(const slfm_optics *optics, const slfm_psf_options *opt,
                          const slfm_psf_tuning *tuning, double z_um, int a, int b, float **img, int *side,
                          int *lenslets_k, double *lost)
{
    *img = NULL;
    slfm_psf_tuning tune;
    if (tuning)
        tune = *tuning;
    else
        slfm_psf_tuning_default(&tune);
    slfm_fftw_init();
    model_t m;
    if (model_init(&m, optics, opt, &tune) != 0)
        return slfm_error_prefix("psf");
    int rc = -1;
    const int c = m.c;
    grid_t g;
    size_ctx sz = {0};
    field_ctx fc = {0};
    float complex *field = NULL;
    float *out = NULL;
    if (abs(a) > c || abs(b) > c || !isfinite(z_um)) {
        slfm_fail("psf: source (%d, %d) at %g um is not inside the on-axis lenslet (|a|, |b| <= %d)", a, b, z_um, c);
        goto done;
    }
    if (grid_for(&m, fabs(z_um), &g) != 0 || size_ctx_init(&sz, g.n, 1) != 0 || size_ctx_set(&sz, &m, g.n) != 0)
        goto done;
    field = malloc(sizeof *field * (size_t)g.side_f * g.side_f);
    out = malloc(sizeof *out * (size_t)g.s * g.s);
    if (!field || !out) {
        slfm_fail("psf: out of memory");
        goto done;
    }
    if (m.radial && !tune.direct_debye) {
        const double dr = m.dx_obj / RADIAL_SUB;
        if (slfm_debye_create(optics, radial_count(g.hf) * dr, dr, fabs(z_um), &fc.debye) != 0)
            goto done;
    } else if (!m.radial &&
               slfm_pupil_field_create(optics, opt->zernike_waves, SLFM_ZERNIKE_MAX, m.dx_obj, g.hf, &fc.pupil) != 0) {
        goto done;
    }
    if (objective_field(&m, &fc, &g, z_um, field) != 0)
        goto done;
    double l = source_image(&m, &g, &sz, field, false, a, b, sz.work[0], out);
    if (l < 0) {
        slfm_fail("psf: the light-field image received no light");
        goto done;
    }
    if (lost)
        *lost = l;
    *img = out;
    out = NULL;
    *side = g.s;
    *lenslets_k = g.k;
    rc = 0;
done:
    free(out);
    free(field);
    field_ctx_free(&fc);
    size_ctx_free(&sz);
    model_free(&m);
    return rc;
}

int slfm_psf_objective_intensity(const slfm_optics *optics, const slfm_psf_options *opt,
                                 const slfm_psf_tuning *tuning, double z_um, int half, float *out)
{
    slfm_psf_tuning tune;
    if (tuning)
        tune = *tuning;
    else
        slfm_psf_tuning_default(&tune);
    model_t m;
    if (half < 0 || half > MAX_FFT / 2)
        return slfm_fail("psf: objective window half-size %d out of range", half);
    if (model_init(&m, optics, opt, &tune) != 0)
        return slfm_error_prefix("psf");
    int rc = -1;
    field_ctx fc = {0};
    grid_t g;
    float complex *field = NULL;
    if (grid_for(&m, fabs(z_um), &g) != 0)
        goto done;
    /* A window of the requested half-size. */
    const int side = 2 * half + 1;
    field = malloc(sizeof *field * (size_t)side * side);
    if (!field) {
        slfm_fail("psf: out of memory");
        goto done;
    }
    if (m.radial) {
        g.hf = half;
        g.side_f = side;
        if (!tune.direct_debye) {
            const double dr = m.dx_obj / RADIAL_SUB;
            if (slfm_debye_create(optics, radial_count(half) * dr, dr, fabs(z_um), &fc.debye) != 0)
                goto done;
        }
        if (objective_field(&m, &fc, &g, z_um, field) != 0)
            goto done;
    } else {
        if (slfm_pupil_field_create(optics, opt->zernike_waves, SLFM_ZERNIKE_MAX, m.dx_obj, half, &fc.pupil) != 0 ||
            slfm_pupil_field_eval(fc.pupil, z_um, half, field) != 0)
            goto done;
    }
    for (size_t i = 0; i < (size_t)side * side; i++)
        out[i] = crealf(field[i]) * crealf(field[i]) + cimagf(field[i]) * cimagf(field[i]);
    rc = 0;
done:
    free(field);
    field_ctx_free(&fc);
    model_free(&m);
    return rc;
}
