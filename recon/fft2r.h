/* Two-dimensional real FFTs of zero-padded data on an nh x nw grid, as a row pass and a column pass of
 * one-dimensional FFTW plans, skipping what is known: rows that are zero on input are not transformed
 * (forward), rows that are not wanted on output are not produced (inverse). For the projector's
 * 429-row planes on a 576-row grid that saves ~12 % of a full 2D transform, and 40-50 % for a kernel
 * with 39..247 nonzero rows (measured against fftwf_plan_dft_r2c_2d on FFTW 3.3.10, docs/projector.md).
 *
 * Spectra are the r2c half spectrum, nh rows of nwc = nw / 2 + 1 complex values with row stride ld
 * (nwc rounded up to a multiple of 4: 32-byte aligned rows); the ld - nwc padding values are never
 * read or written. Real grids are nh rows of nw floats. All buffers passed in must be 64-byte aligned
 * (slfm_huge_alloc, fftwf_malloc); the plans are single-threaded and may be executed concurrently on
 * different buffers. Transforms are unnormalised, as FFTW's.
 */
#ifndef SLFM_RECON_FFT2R_H
#define SLFM_RECON_FFT2R_H

#include <fftw3.h>
#include <stddef.h>

enum { SLFM_FFT2R_BUCKET = 32 };  /* row counts of the sparse forward transforms are rounded up to this */

typedef struct {
    int nh, nw, nwc, ld;
    int data_rows;                  /* rows of the dense data transforms */
    int by_estimate;                /* plans made with FFTW_ESTIMATE whatever the process-wide mode */
    fftwf_plan data_fwd, data_inv;  /* row passes over data_rows rows */
    fftwf_plan cols_fwd, cols_inv;  /* column passes over nwc columns, in place */
    int nbuckets;
    fftwf_plan *bucket_fwd;         /* [nbuckets]: row pass over (b + 1) * SLFM_FFT2R_BUCKET rows, or NULL */
} slfm_fft2r;

/* Plans for an nh x nw grid (nw even) with data in rows [0, data_rows) and sparse inputs of at most the
 * row counts in sparse_rows[0..nsparse). real (nh * nw floats), spec and tmp (nh * ld complex) are
 * overwritten while planning. Plans are measured (slfm_fft_measure_flag: FFTW_MEASURE unless the process
 * is in reproducible mode), except below 128 x 128, where measuring costs more than it saves, and when
 * by_estimate is nonzero: FFTW_ESTIMATE on empty wisdom (fftwf_forget_wisdom: otherwise ESTIMATE takes up
 * the wisdom of this process's measured plans), whatever the process-wide mode, so that the transforms are
 * the same bytes in every process and whatever was planned before (simulators of data want that; setting
 * the process-wide mode around one plan would race with another thread's planning). */
int slfm_fft2r_init(slfm_fft2r *f, int nh, int nw, int data_rows, const int *sparse_rows, int nsparse,
                    int by_estimate, float *real, fftwf_complex *spec, fftwf_complex *tmp);
void slfm_fft2r_free(slfm_fft2r *f);

static inline size_t slfm_fft2r_spec_len(const slfm_fft2r *f) { return (size_t)f->nh * f->ld; }

/* spec = FFT2(real) where real's rows [data_rows, nh) are zero (only rows [0, data_rows) are read). */
void slfm_fft2r_forward_data(const slfm_fft2r *f, const float *real, fftwf_complex *spec);

/* Rows [0, data_rows) of real (stride nw) = inverse FFT2(spec); spec is destroyed. */
void slfm_fft2r_inverse_data(const slfm_fft2r *f, fftwf_complex *spec, float *real);

/* spec = FFT2 of the grid whose only nonzero rows are rows[i] (i < nrows, stride nw) at grid row
 * (first + i) mod nh. rows must hold nrows rounded up to SLFM_FFT2R_BUCKET rows, zero past nrows;
 * tmp is scratch of nh * ld complex. nrows must not exceed the largest sparse_rows given to init. */
void slfm_fft2r_forward_sparse(const slfm_fft2r *f, const float *rows, int nrows, int first, fftwf_complex *tmp,
                               fftwf_complex *spec);

#endif
