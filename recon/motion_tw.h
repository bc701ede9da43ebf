/* The time-weighted (TW) motion correction of 3x3-scanned light-field views.
 *
 * A view of a 3x3 sLFM light field is [3h][3w]: pixel (3p + i, 3q + j) is lenslet (p, q) seen in scan
 * phase k = 3i + j (recon/realign.h). The nine phases are exposed one after the other; a sample that
 * moves between exposures leaves checkerboard and stripe artifacts in the interleaved view.
 *
 * Phase sub-images. phases[k][p][q] = view[3p + i][3q + j], k = 3i + j, each [h][w].
 *
 * Acquisition order. order[t] is the phase exposed at time t = 0..8 (a permutation of 0..8). The default
 * is the rig's path [6, 7, 8, 5, 2, 1, 0, 3, 4] (it ends on the centre phase 4); any permutation is
 * accepted. Time t = 4 is the temporally central exposure.
 *
 * ShiftCubic. X_t = the phase sub-image order[t] = (i, j) resampled x3 onto the full [3h][3w] grid at
 * its true position: its sample (p, q) sits at full-grid pixel (3p + i, 3q + j), so
 *     X_t[Y][X] = bicubic(phase, sy = (Y - i) / 3, sx = (X - j) / 3)        (sub-image pixel units)
 * with the cubic-convolution kernel a = -0.75, taps floor(s) - 1 .. floor(s) + 2 and weights
 * k(s - tap), indices outside 0..n-1 reflected about the edges (-1 -> 0, -2 -> 1, n -> n-1: half-sample
 * "symmetric" reflection). This is torch.nn.functional.grid_sample(mode='bicubic',
 * padding_mode='reflection', align_corners=False) on the grid the reference builds (checked in
 * tests/py/test_motion_torch.py). At its own pixels X_t reproduces the phase's samples exactly.
 *
 * Fusion. With X1 the interleaved view and d_t = |t - 4|:
 *     TW(r) = r X1 + (1 - r) sum_t w_t(r) X_t,     w_t(r) = r^d_t / sum_s r^d_s   (0^0 = 1)
 * r = 1 keeps the raw view; r -> 0 keeps X_4, the temporally central frame's interpolation. r is one
 * global number (the classic algorithm) or one value per full-resolution pixel (TW-Net).
 *
 * All arrays are caller-owned, row-major float32; nothing here allocates unless it says so.
 */
#ifndef SLFM_RECON_MOTION_TW_H
#define SLFM_RECON_MOTION_TW_H

#include <stddef.h>

enum {
    SLFM_TW_SCAN = 3,         /* scan positions per axis */
    SLFM_TW_PHASES = 9,       /* phases per scan cycle = time points */
    SLFM_TW_CENTRE_TIME = 4,  /* the temporally central exposure */
};

/* The rig's acquisition order, order[t] = phase exposed at time t. */
extern const int slfm_tw_default_order[SLFM_TW_PHASES];

/* Fails (naming the value) unless order[0..9) is a permutation of 0..8. */
int slfm_tw_order_validate(const int *order);

/* view [3h][3w] -> phases [9][h][w] (phase order k = 3i + j), and the inverse. */
void slfm_tw_split_phases(const float *view, int h, int w, float *phases);
void slfm_tw_interleave_phases(const float *phases, int h, int w, float *view);

/* Bicubic coefficients for a fractional offset t in [0, 1): taps at floor - 1, floor, floor + 1,
 * floor + 2. Exposed for the tests. */
void slfm_tw_cubic_coeffs(double t, float c[4]);

/* X = ShiftCubic of one phase sub-image [h][w] of phase (i, j) = (k / 3, k % 3): out [3h][3w].
 * h, w >= 1. Allocates 3 h w floats of scratch; fails only for lack of memory. */
int slfm_tw_shift_cubic(const float *sub, int h, int w, int phase, float *out);

/* All nine: x [9][3h][3w] with x[t] = ShiftCubic of phase order[t] of the view [3h][3w]. Needs
 * 9 h w floats of scratch (allocated; fails only for lack of memory). */
int slfm_tw_shift_cubic_all(const float *view, int h, int w, const int *order, float *x);

/* Time weights w[0..9) for a global r in [0, 1]. */
void slfm_tw_weights(double r, double w[SLFM_TW_PHASES]);

/* out[n] = TW(r) from x1[n] and x[9][n] (n = 3h * 3w), with a global r in [0, 1] or a per-pixel map
 * r_map[n] (values in [0, 1]). out may alias x1 (and r_map: the map is read pixel by pixel). */
void slfm_tw_fuse(const float *x1, const float *x, size_t n, double r, float *out);
void slfm_tw_fuse_map(const float *x1, const float *x, size_t n, const float *r_map, float *out);

/* d TW / d r at every pixel, for training: dr[n] = dout[n] * dTW(r_map[n]) / dr. */
void slfm_tw_fuse_map_backward(const float *x1, const float *x, size_t n, const float *r_map,
                               const float *dout, float *dr);

/* Outliers of an image x [H][W]: mask[p] = 1 where x differs from the mean m of its 8 neighbours by more
 * than threshold * m (|x - m| > threshold * m; edges reflected without repeating the edge pixel,
 * -1 -> 1), else 0. Returns the count. H, W >= 2. */
size_t slfm_tw_outlier_mask(const float *x, int H, int W, float threshold, unsigned char *mask);

/* The self-supervised target: a copy of x1 [H][W] in which every outlier of `test` (the same image in the
 * units the relative test is meant for; x1 itself when NULL) is replaced by x_centre's pixel (the central
 * frame's ShiftCubic). Returns the number of pixels replaced. target must not alias x1; mask is scratch
 * [H][W]. */
size_t slfm_tw_outlier_target(const float *test, const float *x1, const float *x_centre, int H, int W,
                              float threshold, unsigned char *mask, float *target);

/* A plan for whole views of one size and order (the interpolation tables), reusable across views and
 * threads; every call brings its own scratch (slfm_tw_plan_scratch_floats, about 36 h w floats). */
typedef struct slfm_tw_plan slfm_tw_plan;
int slfm_tw_plan_create(int h, int w, const int *order, slfm_tw_plan **out);
void slfm_tw_plan_free(slfm_tw_plan *p);
size_t slfm_tw_plan_scratch_floats(const slfm_tw_plan *p);
/* out [3h][3w] = TW of view [3h][3w] with the per-pixel r_map [3h][3w], or the global r (in [0, 1])
 * when r_map is NULL. Single-threaded; out may alias view. */
void slfm_tw_plan_correct(const slfm_tw_plan *p, const float *view, double r, const float *r_map, float *out,
                          float *scratch);

/* The plan's X_t row by row, for fusions of its own (recon/motion_compensated.h): geometry gives its
 * sub-image size and, when order is not NULL, its order [9]; prepare splits the view and interpolates its
 * phases along x into scratch (the view may change after); rows then returns the nine rows X_t[Y][0..3w) of
 * output row Y, [9][3w] in time order, in scratch (valid until the next call). */
void slfm_tw_plan_geometry(const slfm_tw_plan *p, int *h, int *w, int *order);
void slfm_tw_plan_prepare(const slfm_tw_plan *p, const float *view, float *scratch);
const float *slfm_tw_plan_rows(const slfm_tw_plan *p, float *scratch, int Y);

/* Whole-view correction with a global r: out [3h][3w] = TW(r) of view. Allocates a plan and its scratch;
 * out may alias view. */
int slfm_tw_correct_view(const float *view, int h, int w, const int *order, double r, float *out);

/* Whole-view correction with a per-pixel map r_map [3h][3w]. out may alias view. */
int slfm_tw_correct_view_map(const float *view, int h, int w, const int *order, const float *r_map,
                             float *out);

#endif
