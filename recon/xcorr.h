/* Planned FFT cross-correlation of image pairs with a sub-pixel peak: the shift estimator of preDAO
 * (whole views against the centre view) and DAO (tiles of a measured view against its forward
 * projection).
 *
 * Grid and windowing. Both images (h x w, any row stride) have their window-weighted mean removed and
 * are multiplied by a separable Tukey window (cosine tapers over `taper` / 2 of each side, flat in
 * between; taper 1 is a Hann window), then zero-padded to P_y x P_x = good_size(h + L) x good_size(w + L) (fft_util.h, even),
 * L = max_shift, so that every lag |s| <= L is a linear (not circular) correlation:
 *     c(s) = sum_p a(p) b(p + s),
 * maximal at the shift s with b(p) ~ a(p - s) ("b is a displaced by s"). The integer peak is searched
 * over |s_y|, |s_x| <= L.
 *
 * Sub-pixel peak (SLFM_PEAK_FOURIER, the default): c is band-limited, so its trigonometric interpolant
 *     c(s) = (1 / P_y P_x) sum_k C(k) exp(2 pi i k . s / P),   C = conj(A) B   (Nyquist bins dropped)
 * is the correlation on an infinitely upsampled grid. Newton's method on it (gradient and Hessian are
 * the same sums with factors 2 pi i k / P, evaluated separably: O(P_y P_x) per step) starts from the
 * parabolic estimate and converges in 2-4 steps. The reference implementation upsamples the views 13/3x
 * and stops at the integer peak (a 0.23-sample quantisation); this has none. SLFM_PEAK_PARABOLIC fits
 * a parabola through the peak and its two neighbours per axis; SLFM_PEAK_INTEGER keeps the integer peak.
 * When Newton fails (an indefinite Hessian, a step leaving the +-1 neighbourhood) the parabolic value is
 * kept and `refined` says so.
 *
 * Confidence: the peak value divided by sqrt(E_a E_b), E the windowed images' energies: the Pearson
 * coefficient of the windowed images at the peak lag (for small lags), in [-1, 1]; 0 when either image
 * is flat.
 *
 * The plan owns single-threaded FFTW plans (made and destroyed under fft_util.h's planner lock) and one
 * workspace per thread (`threads`); calls with
 * different thread slots may run concurrently. Spectra handed between calls live in caller buffers of
 * slfm_xcorr_spectrum_len() complex values, allocated with slfm_xcorr_spectrum_alloc (FFTW alignment).
 */
#ifndef SLFM_RECON_XCORR_H
#define SLFM_RECON_XCORR_H

#include <fftw3.h>
#include <stdbool.h>
#include <stddef.h>

typedef enum {
    SLFM_PEAK_FOURIER = 0,
    SLFM_PEAK_PARABOLIC = 1,
    SLFM_PEAK_INTEGER = 2,
} slfm_peak_method;

typedef struct {
    int height, width;       /* image size */
    int max_shift;           /* L: largest |lag| searched per axis, pixels (>= 1, < the image side) */
    double taper;            /* Tukey fraction in [0, 1]; 0: no window (mean removal only) */
    slfm_peak_method peak;
    int threads;             /* workspaces; 0: OpenMP's maximum */
    /* Spectral whitening: the cross-power spectrum C is divided by |C|^whitening before the peak search
     * (0: plain cross-correlation; 1: phase correlation). Partial whitening favours sharp (in-focus)
     * structure over the blurred out-of-focus light of a thick sample, whose parallax is not the shift
     * being measured. */
    double whitening;
} slfm_xcorr_options;

typedef struct {
    double dy, dx;           /* shift of b relative to a, pixels */
    int iy, ix;              /* integer peak */
    double confidence;       /* normalised peak value, see above */
    bool refined;            /* the requested sub-pixel method succeeded */
} slfm_xcorr_result;

typedef struct slfm_xcorr slfm_xcorr;

int slfm_xcorr_create(const slfm_xcorr_options *opt, slfm_xcorr **out);
void slfm_xcorr_free(slfm_xcorr *x);

size_t slfm_xcorr_spectrum_len(const slfm_xcorr *x);
/* fftwf_malloc'd, free with fftwf_free. NULL (message set) when out of memory. */
fftwf_complex *slfm_xcorr_spectrum_alloc(const slfm_xcorr *x, int count);
int slfm_xcorr_threads(const slfm_xcorr *x);

/* Windowed, mean-removed spectrum of img (height x width, row stride `stride` floats) into spec, using
 * thread slot t. Returns the windowed energy sum (w (img - mean))^2 (0 for a flat image). The image
 * must be finite. */
double slfm_xcorr_spectrum(slfm_xcorr *x, int t, const float *img, int stride, fftwf_complex *spec);

/* Correlates two prepared spectra (a the reference, b the displaced image) on thread slot t. */
void slfm_xcorr_match(slfm_xcorr *x, int t, const fftwf_complex *spec_a, double energy_a,
                      const fftwf_complex *spec_b, double energy_b, slfm_xcorr_result *res);

/* Displacement of the height x width tile at (y0, x0) of image b (bh x bw, row stride `stride`) against
 * the prepared reference: `passes` >= 1 correlations, each after the tile is resampled (cubic, reading b
 * beyond the tile, clamped at b's borders) by the estimate so far. A window multiplies both images, so
 * one correlation is pulled towards zero lag (by ~3 % of the shift for a Tukey 0.5 window over a tile
 * 16x the shift); the second pass measures only the small residual, whose pull is negligible. */
void slfm_xcorr_estimate(slfm_xcorr *x, int t, const fftwf_complex *spec_a, double energy_a, const float *b, int bh,
                         int bw, int stride, int y0, int x0, int passes, slfm_xcorr_result *res);

/* ---- translating prepared spectra (preDAO's refocused reference) ----
 * A spectrum is py x pxc complex values (r2c of the padded py x px image; slfm_xcorr_padded). The
 * translation out(p) = in(p + s) multiplies bin k by exp(i w(k) . s), w = 2 pi k / P signed, Nyquist bins
 * zeroed; it is exact for the padded, windowed image as long as |s| stays within the zero padding. */
void slfm_xcorr_padded(const slfm_xcorr *x, int *py, int *pxc);
/* ry[py], rx[pxc] <- the separable phase ramps of the translation (sy, sx). */
void slfm_xcorr_ramps(const slfm_xcorr *x, double sy, double sx, fftwf_complex *ry, fftwf_complex *rx);
/* acc += weight * in translated by the ramps (their conjugate, i.e. by -s, when `conjugate`). */
void slfm_xcorr_spectrum_add_shifted(const slfm_xcorr *x, const fftwf_complex *in, const fftwf_complex *ry,
                                     const fftwf_complex *rx, bool conjugate, float weight, fftwf_complex *acc);
/* Energy of the image whose spectrum this is (Parseval, the r2c half counted twice); spec is scaled to
 * unit energy when the energy is > 0. Returns the energy before scaling. */
double slfm_xcorr_spectrum_normalize(const slfm_xcorr *x, fftwf_complex *spec);

/* Vertex of the parabola through (-1, cm), (0, c0), (1, cp), clamped to [-0.5, 0.5]; 0 when the three
 * points do not make a maximum. */
double slfm_parabolic_peak(double cm, double c0, double cp);

#endif
