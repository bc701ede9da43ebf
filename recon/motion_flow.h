/* Flow compensation of one 3x3-scanned view: the motion estimated as a local velocity and the view solved for
 * the scene at the central exposure, at full resolution.
 *
 * The fusions of recon/motion_tw.h trade the raw pixel's motion error against the blur of the X_t (bicubic x3
 * upsamplings of one phase each); the compensation of recon/motion_adaptive.h removes a Wiener-shrunk share of
 * each pixel's fitted temporal slope, which on sharp features is mostly interpolation error and is shrunk
 * away. Here the motion is modelled instead of the intensity change: over t = 0..8 the scene moves with a
 * velocity v(y, x) (pixels per exposure) that is smooth in space, S_t(p) = S(p - (t - 4) v), S the scene at
 * the central exposure. Then:
 *
 * 1. Velocity (Lucas-Kanade on the temporal slope). Per pixel, over the nine X_t in time order: the mean
 *    M = sum_t X_t / 9, the slope g = sum_t (t - 4) X_t / 60 and the line's residual variance
 *    s2 = sum_t (X_t - M - (t - 4) g)^2 / 7. To first order g = -v . grad M, so v minimises
 *    box((g + v . grad M)^2) over a window x window box: the 2x2 system
 *        [box(Mx^2) box(Mx My); box(Mx My) box(My^2)] v = -[box(Mx g); box(My g)],
 *    regularised by 1e-3 of the trace on the diagonal (a window with gradient in one direction only gets no
 *    velocity along the other); a v above 2 pixels per exposure (8 at the ends of the cycle, beyond what a
 *    first-order fit can follow) is set to 0. grad M: central differences, one-sided at the edges
 *    (numpy.gradient).
 * 2. Significance. Without motion the slope still holds interpolation error (variance about s2 / 60 per pixel),
 *    and the fit explains a little of it. z = n box((v . grad M)^2) / (box(s2) / 60) compares the energy
 *    the velocity explains with that floor (plus (1e-6 M)^2, float rounding), n the distinct pixels under the
 *    window (window^2 inside the view; fewer where the box reflects, at the edges or when the window is wider
 *    than the view: counting the reflected copies passed false velocities on still 48x48 views, 0.8 dB lost
 *    where this loses 0.2 dB, docs/motion.md); v is kept in full above 3 gate,
 *    set to zero below gate and ramped linearly between. The velocity is not shrunk the Wiener way: a
 *    scaled-down v moves the samples to wrong places (measured: multiplying v by the Wiener gain of the slope
 *    cost 7-8 dB on rigidly drifting beads and tubes).
 *    Limits: features much narrower than the lenslet pitch are undersampled by the phase sub-images, and their
 *    interpolation error's slope over t follows the scan's own path: on beads of sigma 1.2 pixels a still view
 *    keeps a velocity on a quarter of its pixels (tests/test_motion_flow.c uses sigma 2). grad M is that of the
 *    motion-blurred mean, so v comes out 9-17 % high on that test's drifting beads (2 % low on the simulated
 *    views of docs/motion.md).
 * 3. The scene. The raw pixel p (of exposure time tau(p)) samples S at p - (tau - 4) v(p): raw = W S with W the
 *    bicubic sampling at those positions (Keys a = -0.75, taps reflected the half-sample way as ShiftCubic's:
 *    grid_sample(mode='bicubic', padding_mode='reflection', align_corners=False)). S minimises
 *        |D (W S - raw)|^2 + lambda |S - S1|^2,   S1 = raw + (tau - 4) v . grad M  (the first-order solution),
 *    D dropping the samples whose position falls outside the view (what they saw is not in it; reflecting it in
 *    made the edges the largest error),
 *    by `iterations` conjugate-gradient steps on the normal equations from S1 (dot products in double).
 *    lambda and the early stop regularise the directions the shifted samples do not determine (two samples
 *    moved close together leave a gap).
 *
 * Where v = 0 everywhere the output is the view, bit for bit. Defaults (window 61, gate 400, lambda 0.1,
 * 2 iterations) were chosen on simulated views of seeds 7000.. (docs/motion.md, "Flow compensation").
 * Units: any (the result is equivariant to an affine change of the view's units). Single-threaded; no
 * allocation; arrays caller-owned, row-major float32.
 */
#ifndef SLFM_RECON_MOTION_FLOW_H
#define SLFM_RECON_MOTION_FLOW_H

#include <jansson.h>
#include <stddef.h>

typedef struct {
    int window;     /* odd, pixels: the box the velocity is fitted over */
    float gate;     /* > 0, the significance threshold z0 of step 2 */
    float lambda;   /* >= 0, the weight pulling S towards the first-order solution */
    int iterations; /* >= 0, conjugate-gradient steps (0: the first-order solution) */
} slfm_tw_flow_params;

void slfm_tw_flow_defaults(slfm_tw_flow_params *p);
/* Fails naming the value (the window as adaptive TW's: odd, window / 2 <= min(H, W) - 2). */
int slfm_tw_flow_validate(const slfm_tw_flow_params *p, int H, int W);

/* As JSON {"window", "gate", "lambda", "iterations"}: a new reference, the caller's. */
json_t *slfm_tw_flow_params_to_json(const slfm_tw_flow_params *p);

/* Scratch floats slfm_tw_flow_compensate needs for an H x W view. */
size_t slfm_tw_flow_scratch_floats(int H, int W);

/* out [H][W] = the flow-compensated view (H = 3h, W = 3w) from view [H][W] and its X_t, x [9][H][W] in time
 * order (slfm_tw_shift_cubic_all with the same order), finite values; p validated. velocity [2][H][W]
 * receives (vy, vx) after the gate, pixels per exposure, when not NULL. out must not alias view or x. */
void slfm_tw_flow_compensate(const float *view, const float *x, int H, int W, const int *order,
                             const slfm_tw_flow_params *p, float *out, float *velocity, float *scratch);

#endif
