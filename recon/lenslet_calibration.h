/* Lenslet-grid calibration: estimates the offset, pitch and rotation of the microlens array on the sensor
 * from one reasonably bright raw frame (a white-light image, or any sample frame: every lenslet images
 * the objective's pupil, so the frame is periodic with the lenslet pitch whatever the sample).
 *
 * Method (Fourier peaks of the periodic pattern):
 *  1. The frame, minus its mean, times a separable Hann window, is Fourier transformed (FFTW r2c).
 *  2. The two fundamental peaks of the lattice are found in the power spectrum near |f| = 1/pitch_guess
 *     (within the relative tolerance) and within 12 degrees of the row and column axes: among the 8
 *     strongest local maxima near each axis, the strongest pair that forms a square lattice
 *     (f_row = (f_col.x, -f_col.y) within 2 bins), so the sample's own structure is not taken for it.
 *  3. Each peak frequency is refined on the continuous spectrum (a direct windowed DFT at non-integer
 *     frequencies) by successive three-point parabolic fits of log |F| along each axis, to ~1e-4 of a bin.
 *     The sample modulates the lattice and puts sidebands next to every harmonic, which pull the
 *     fundamental by a fraction of a bin; the estimate therefore moves on to the 2nd and 3rd harmonics
 *     (refined from k times the previous estimate) while they keep >= 10 % of the fundamental's
 *     magnitude: the same absolute pull is k times smaller in f.
 *  4. pitch = 1 / |f| and the rotation from the peaks' directions (averaged over the two peaks).
 *  5. The offset from the peaks' phases: a lenslet image is symmetric about its centre, so the lattice's
 *     fundamental Fourier coefficient is real and positive up to the phase exp(-2 pi i f . o); the two
 *     phases give o modulo the lattice (refined with the highest harmonic used in step 3, whose phase
 *     gives it modulo 1/(2k) of a period: the branch nearest the fundamental's estimate), which
 *     slfm_lenslet_grid_fit then anchors on the first whole lenslet in the frame.
 * On the synthetic frames of tests/test_calibration.c (pitch 13.27 px, rotation 0.6 deg, 30+ lenslets
 * per axis, Poisson noise) the estimates are within 0.002 px (pitch), 0.01 deg and 0.05 px (offset).
 */
#ifndef SLFM_RECON_LENSLET_CALIBRATION_H
#define SLFM_RECON_LENSLET_CALIBRATION_H

#include "recon/lenslet_grid.h"

typedef struct {
    double pitch_guess;     /* expected pitch in sensor pixels; 0: nnum */
    double pitch_tolerance; /* relative search range around it; 0: 0.15 */
} slfm_calibration_options;

typedef struct {
    double peak_contrast;   /* weaker peak's magnitude over the median magnitude of its search region */
    double pitch_y, pitch_x;/* pitch measured along each lattice direction (their mean is grid.pitch) */
} slfm_calibration_report;

/* frame[h][w] -> *grid (fitted to the frame). opt and report may be NULL. Fails (naming why) for frames
 * too small for 3 lenslets per axis, non-finite or constant frames, and when no periodic pattern stands
 * out (peak contrast below 4). */
int slfm_lenslet_calibrate(const float *frame, int h, int w, int nnum, const slfm_calibration_options *opt,
                           slfm_lenslet_grid *grid, slfm_calibration_report *report);

#endif
