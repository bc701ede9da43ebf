#include "recon/fft2r.h"

#include "recon/error.h"
#include "recon/fft_util.h"

#include <stdlib.h>
#include <string.h>

/* FFTW's planner thread count is global: if any part of the process turned FFTW's threads on, our plans
 * must still be single-threaded (they run concurrently on OpenMP threads): saved and restored under the
 * planner lock. (FFTW's threads are initialised by slfm_fftw_init, before any plan.) */

static void destroy_plans(slfm_fft2r *f);

static int bucket_of(int rows) { return (rows + SLFM_FFT2R_BUCKET - 1) / SLFM_FFT2R_BUCKET - 1; }

/* Measuring plans pays off only on grids large enough for the choice of algorithm to matter. */
static unsigned plan_flags(const slfm_fft2r *f)
{
    if (f->by_estimate || (size_t)f->nh * f->nw < 128 * 128)
        return FFTW_ESTIMATE;
    return slfm_fft_measure_flag();
}

static fftwf_plan row_r2c(const slfm_fft2r *f, int rows, float *real, fftwf_complex *spec)
{
    slfm_fftw_assert_locked();
    int n[1] = {f->nw};
    return fftwf_plan_many_dft_r2c(1, n, rows, real, NULL, 1, f->nw, spec, NULL, 1, f->ld, plan_flags(f));
}

static int plan_all(slfm_fft2r *f, int nh, int nw, int data_rows, const int *sparse_rows, int nsparse,
                    int by_estimate, float *real, fftwf_complex *spec, fftwf_complex *tmp)
{
    slfm_fftw_assert_locked();
    f->by_estimate = by_estimate != 0;
    /* FFTW_ESTIMATE uses whatever wisdom earlier plans left, measured wisdom included, for the problem and
     * for its sub-problems: with it, an estimated plan would follow this process's measurements. So it is
     * planned on empty wisdom. Existing plans do not depend on wisdom; later measured plans of sizes already
     * measured pay their planning again (seconds, once). */
    if (f->by_estimate)
        fftwf_forget_wisdom();
    f->nh = nh;
    f->nw = nw;
    f->nwc = nw / 2 + 1;
    f->ld = (f->nwc + 3) & ~3;
    f->data_rows = data_rows;
    int ncol[1] = {nh}, nrow[1] = {nw};
    f->data_fwd = row_r2c(f, data_rows, real, spec);
    const unsigned flags = plan_flags(f);
    f->data_inv = fftwf_plan_many_dft_c2r(1, nrow, data_rows, spec, NULL, 1, f->ld, real, NULL, 1, nw, flags);
    f->cols_fwd = fftwf_plan_many_dft(1, ncol, f->nwc, spec, NULL, f->ld, 1, spec, NULL, f->ld, 1, FFTW_FORWARD, flags);
    f->cols_inv = fftwf_plan_many_dft(1, ncol, f->nwc, spec, NULL, f->ld, 1, spec, NULL, f->ld, 1, FFTW_BACKWARD, flags);
    f->nbuckets = bucket_of(nh) + 1;
    f->bucket_fwd = calloc((size_t)f->nbuckets, sizeof *f->bucket_fwd);
    if (!f->data_fwd || !f->data_inv || !f->cols_fwd || !f->cols_inv || !f->bucket_fwd) {
        destroy_plans(f);
        return slfm_fail("fft2r: FFTW could not plan %d x %d transforms", nh, nw);
    }
    for (int i = 0; i < nsparse; i++) {
        if (sparse_rows[i] < 1 || sparse_rows[i] > nh) {
            destroy_plans(f);
            return slfm_fail("fft2r: %d sparse rows on a %d-row grid", sparse_rows[i], nh);
        }
        const int b = bucket_of(sparse_rows[i]);
        if (f->bucket_fwd[b])
            continue;
        int rows = (b + 1) * SLFM_FFT2R_BUCKET;
        rows = rows < nh ? rows : nh;
        if (!(f->bucket_fwd[b] = row_r2c(f, rows, real, tmp))) {
            destroy_plans(f);
            return slfm_fail("fft2r: FFTW could not plan %d rows of %d", rows, nw);
        }
    }
    return 0;
}

int slfm_fft2r_init(slfm_fft2r *f, int nh, int nw, int data_rows, const int *sparse_rows, int nsparse,
                    int by_estimate, float *real, fftwf_complex *spec, fftwf_complex *tmp)
{
    memset(f, 0, sizeof *f);
    if (nh < 1 || nw < 2 || nw % 2 || data_rows < 1 || data_rows > nh)
        return slfm_fail("fft2r: bad grid %d x %d with %d data rows", nh, nw, data_rows);
    slfm_fftw_init();
    slfm_fftw_lock();
    const int saved = fftwf_planner_nthreads();
    fftwf_plan_with_nthreads(1);
    int rc = plan_all(f, nh, nw, data_rows, sparse_rows, nsparse, by_estimate, real, spec, tmp);
    fftwf_plan_with_nthreads(saved);
    slfm_fftw_unlock();
    return rc;
}

static void destroy_plans(slfm_fft2r *f)
{
    slfm_fftw_assert_locked();
    fftwf_plan plans[4] = {f->data_fwd, f->data_inv, f->cols_fwd, f->cols_inv};
    for (int i = 0; i < 4; i++)
        if (plans[i])
            fftwf_destroy_plan(plans[i]);
    for (int b = 0; f->bucket_fwd && b < f->nbuckets; b++)
        if (f->bucket_fwd[b])
            fftwf_destroy_plan(f->bucket_fwd[b]);
    free(f->bucket_fwd);
    memset(f, 0, sizeof *f);
}

void slfm_fft2r_free(slfm_fft2r *f)
{
    slfm_fftw_lock();
    destroy_plans(f);
    slfm_fftw_unlock();
}

void slfm_fft2r_forward_data(const slfm_fft2r *f, const float *real, fftwf_complex *spec)
{
    fftwf_execute_dft_r2c(f->data_fwd, (float *)real, spec);
    memset(spec + (size_t)f->data_rows * f->ld, 0, sizeof(fftwf_complex) * (size_t)(f->nh - f->data_rows) * f->ld);
    fftwf_execute_dft(f->cols_fwd, spec, spec);
}

void slfm_fft2r_inverse_data(const slfm_fft2r *f, fftwf_complex *spec, float *real)
{
    fftwf_execute_dft(f->cols_inv, spec, spec);
    fftwf_execute_dft_c2r(f->data_inv, spec, real);
}

void slfm_fft2r_forward_sparse(const slfm_fft2r *f, const float *rows, int nrows, int first, fftwf_complex *tmp,
                               fftwf_complex *spec)
{
    fftwf_execute_dft_r2c(f->bucket_fwd[bucket_of(nrows)], (float *)rows, tmp);
    const size_t row_bytes = sizeof(fftwf_complex) * (size_t)f->nwc;
    for (int y = 0; y < f->nh; y++) {
        /* Grid row y holds input row i = (y - first) mod nh when i < nrows. */
        const int i = ((y - first) % f->nh + f->nh) % f->nh;
        fftwf_complex *dst = spec + (size_t)y * f->ld;
        if (i < nrows)
            memcpy(dst, tmp + (size_t)i * f->ld, row_bytes);
        else
            memset(dst, 0, row_bytes);
    }
    fftwf_execute_dft(f->cols_fwd, spec, spec);
}
