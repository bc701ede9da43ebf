/* Scores of reconstructions against a simulation's truth (see rl_assess.h). */
#include "daemon/rl_assess.h"
#include "recon/dao.h"
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/metrics.h"
#include "recon/shift_field.h"
#include "recon/xcorr.h"

#include <fftw3.h>
#include <math.h>
#include <stdlib.h>

int rl_assess_score(const float *gt, const float *x, int d, int h, int w, float *scratch, double *ms_ssim,
                    double *psnr)
{
    const size_t n = (size_t)d * h * w;
    double gx = 0, xx = 0;
    for (size_t i = 0; i < n; i++) {
        gx += (double)gt[i] * x[i];
        xx += (double)x[i] * x[i];
    }
    const double s = xx > 0 ? gx / xx : 0;
    for (size_t i = 0; i < n; i++)
        scratch[i] = (float)(s * x[i]);
    slfm_ms_ssim_result r;
    if (slfm_ms_ssim(gt, scratch, d, h, w, NULL, &r) != 0 || slfm_psnr(gt, scratch, n, 0, psnr) != 0)
        return -1;
    *ms_ssim = r.ms_ssim;
    return 0;
}

int rl_assess_register(const float *gt, const float *x, int d, int h, int w, float *out, double shift[3])
{
    const int wc = w / 2 + 1;
    const size_t n = (size_t)d * h * w, nc = (size_t)d * h * wc;
    float *a = fftwf_malloc(sizeof(float) * n), *b = fftwf_malloc(sizeof(float) * n);
    fftwf_complex *fa = fftwf_malloc(sizeof(fftwf_complex) * nc), *fb = fftwf_malloc(sizeof(fftwf_complex) * nc);
    fftwf_plan p1 = NULL, p2 = NULL;
    int rc = -1;
    if (!a || !b || !fa || !fb) {
        slfm_fail("out of memory registering a %d x %d x %d volume", d, h, w);
        goto out;
    }
    double ma = 0, mb = 0;
    for (size_t i = 0; i < n; i++) {
        ma += gt[i];
        mb += x[i];
    }
    for (size_t i = 0; i < n; i++) {
        a[i] = (float)(gt[i] - ma / n);
        b[i] = (float)(x[i] - mb / n);
    }
    slfm_fftw_lock();
    p1 = fftwf_plan_dft_r2c_3d(d, h, w, a, fa, FFTW_ESTIMATE);
    p2 = fftwf_plan_dft_c2r_3d(d, h, w, fb, a, FFTW_ESTIMATE);
    slfm_fftw_unlock();
    if (!p1 || !p2) {
        slfm_fail("FFTW could not plan a %d x %d x %d registration", d, h, w);
        goto out;
    }
    fftwf_execute_dft_r2c(p1, a, fa);
    fftwf_execute_dft_r2c(p1, b, fb);
    for (size_t k = 0; k < nc; k++) {
        const float ar = fa[k][0], ai = fa[k][1], br = fb[k][0], bi = fb[k][1];
        fb[k][0] = ar * br + ai * bi;
        fb[k][1] = ar * bi - ai * br;
    }
    fftwf_execute(p2);
#define AT(z, y, xx) a[((size_t)(((z) + d) % d) * h + ((y) + h) % h) * w + ((xx) + w) % w]
    int bz = 0, by = 0, bx = 0;
    float best = -INFINITY;
    const int lz = d / 2 < 4 ? d / 2 : 4, ll = 8;
    for (int z = -lz; z <= lz; z++)
        for (int y = -ll; y <= ll; y++)
            for (int xx = -ll; xx <= ll; xx++)
                if (AT(z, y, xx) > best) {
                    best = AT(z, y, xx);
                    bz = z;
                    by = y;
                    bx = xx;
                }
    const double fz = slfm_parabolic_peak(AT(bz - 1, by, bx), best, AT(bz + 1, by, bx));
    const double fy = slfm_parabolic_peak(AT(bz, by - 1, bx), best, AT(bz, by + 1, bx));
    const double fx = slfm_parabolic_peak(AT(bz, by, bx - 1), best, AT(bz, by, bx + 1));
#undef AT
    /* x displaced by s relative to the truth: out(p) = x(p + s) */
    shift[0] = bz + fz;
    shift[1] = by + fy;
    shift[2] = bx + fx;
    for (int z = 0; z < d; z++)
        for (int y = 0; y < h; y++)
            for (int xx = 0; xx < w; xx++) {
                const double pz = z + shift[0], py = y + shift[1], px = xx + shift[2];
                const int z0 = (int)floor(pz), y0 = (int)floor(py), x0 = (int)floor(px);
                const double tz = pz - z0, ty = py - y0, tx = px - x0;
                double v = 0;
                for (int k = 0; k < 8; k++) {
                    const int zz = z0 + (k >> 2), yy = y0 + ((k >> 1) & 1), xk = x0 + (k & 1);
                    const double wt = ((k >> 2) ? tz : 1 - tz) * (((k >> 1) & 1) ? ty : 1 - ty) * ((k & 1) ? tx : 1 - tx);
                    const int cz = zz < 0 ? 0 : zz >= d ? d - 1 : zz, cy = yy < 0 ? 0 : yy >= h ? h - 1 : yy;
                    const int cx = xk < 0 ? 0 : xk >= w ? w - 1 : xk;
                    v += wt * x[((size_t)cz * h + cy) * w + cx];
                }
                out[((size_t)z * h + y) * w + xx] = (float)v;
            }
    rc = 0;
out:
    slfm_fftw_lock();
    if (p1)
        fftwf_destroy_plan(p1);
    if (p2)
        fftwf_destroy_plan(p2);
    slfm_fftw_unlock();
    fftwf_free(a);
    fftwf_free(b);
    fftwf_free(fa);
    fftwf_free(fb);
    return rc;
}

double rl_assess_pearson(const float *a, const float *b, int n)
{
    double ma = 0, mb = 0, sab = 0, saa = 0, sbb = 0;
    for (int i = 0; i < n; i++) {
        ma += a[i];
        mb += b[i];
    }
    ma /= n;
    mb /= n;
    for (int i = 0; i < n; i++) {
        sab += (a[i] - ma) * (b[i] - mb);
        saa += (a[i] - ma) * (a[i] - ma);
        sbb += (b[i] - mb) * (b[i] - mb);
    }
    return saa > 0 && sbb > 0 ? sab / sqrt(saa * sbb) : 0;
}

double rl_assess_rms_diff(const float *a, const float *b, int n)
{
    double s = 0;
    for (int i = 0; i < n; i++)
        s += (a[i] - b[i]) * (a[i] - b[i]);
    return n > 0 ? sqrt(s / n) : 0;
}

int rl_assess_true_shifts(const slfm_psf *ideal, const slfm_psf *ab, const int *used, int n, bool mean_ref,
                          float *out, slfm_view *views)
{
    if (ideal->ndepths != ab->ndepths)
        return slfm_fail("the aberrated PSF has %d depths, the ideal one %d", ab->ndepths, ideal->ndepths);
    const double to_samples = (double)ideal->optics.scan / ideal->optics.nnum;
    int ref = -1;
    for (int k = 0; k < n; k++) {
        const int a = used[k];
        int b = -1;
        for (int j = 0; j < ab->nviews; j++)
            if (ab->views[j].index == ideal->views[a].index)
                b = j;
        if (b < 0)
            return slfm_fail("the aberrated PSF lacks view (%d, %d)", ideal->views[a].u, ideal->views[a].v);
        double sy = 0, sx = 0;
        for (int d = 0; d < ideal->ndepths; d++) {
            sy += ab->centroid[((size_t)b * ab->ndepths + d) * 2] - ideal->centroid[((size_t)a * ideal->ndepths + d) * 2];
            sx += ab->centroid[((size_t)b * ab->ndepths + d) * 2 + 1] -
                  ideal->centroid[((size_t)a * ideal->ndepths + d) * 2 + 1];
        }
        out[2 * k] = (float)(sy / ideal->ndepths * to_samples);
        out[2 * k + 1] = (float)(sx / ideal->ndepths * to_samples);
        views[k] = ideal->views[a];
        if (views[k].u == 0 && views[k].v == 0)
            ref = k;
    }
    if (ref < 0)
        return slfm_fail("the used views lack the centre view");
    slfm_shift_remove_defocus(views, n, mean_ref ? -1 : ref, NULL, true, out, 2);
    return 0;
}

void rl_assess_add_dao_shifts(const slfm_rl *rl, int nused, float *est)
{
    const slfm_dao *d = slfm_rl_dao(rl);
    const int nt = slfm_dao_tiles(d) * slfm_dao_tiles(d);
    for (int k = 0; k < nused; k++) {
        double sy = 0, sx = 0;
        for (int t = 0; t < nt; t++) {
            sy += slfm_dao_map(d, k)[2 * t];
            sx += slfm_dao_map(d, k)[2 * t + 1];
        }
        est[2 * k] += (float)(sy / nt);
        est[2 * k + 1] += (float)(sx / nt);
    }
}
