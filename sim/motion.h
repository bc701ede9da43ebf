/* Sample motion during a scan cycle: rigid drift plus a smooth non-rigid deformation, lateral only.
 *
 * Frame t = 0 .. T-1 of a cycle (T = scan^2) sees the sample displaced by
 *     d(y, x, t) = s(t) * (rigid_px * (sin a, cos a) + nonrigid_px * phi(y, x)),   s(t) = (t - tc) / tc,
 * tc = (T - 1) / 2, in volume-grid pixels (dy, dx); the ground truth is the sample at t = tc (the centre
 * of the cycle, the frame the time-weighted motion correction trusts most), and the displacement peaks
 * at the first and last frames. a is the drift direction (from +x towards +y). phi is a smooth random
 * vector field, a sum of 4 plane waves per component with wavelengths between 0.5 and 2 fields of view,
 * scaled so that max |phi| = 1 over the field. The same lateral field applies at every depth.
 * Warping: V_t(z, y, x) = V(z, y - dy, x - dx), bilinear, zero outside the volume.
 */
#ifndef SLFM_SIM_MOTION_H
#define SLFM_SIM_MOTION_H

#include <jansson.h>
#include <stdbool.h>
#include <stdint.h>

typedef struct {
    double rigid_px;        /* peak rigid displacement, volume pixels (>= 0) */
    double rigid_angle_deg; /* drift direction; NAN: random from the seed */
    double nonrigid_px;     /* peak non-rigid displacement, volume pixels (>= 0) */
    uint64_t seed;
} slfm_motion_options;

enum { SLFM_MOTION_MODES = 4 };

typedef struct {
    int frames;            /* T */
    int height, width;     /* field of view, volume pixels */
    double rigid_px, rigid_angle_rad, nonrigid_px;
    /* phi_c(y, x) = norm * sum_m amp[c][m] sin(2 pi (ky[c][m] y + kx[c][m] x) + phase[c][m]), c = 0 (dy), 1 (dx) */
    double amp[2][SLFM_MOTION_MODES], ky[2][SLFM_MOTION_MODES], kx[2][SLFM_MOTION_MODES], phase[2][SLFM_MOTION_MODES];
    double norm;
} slfm_motion;

void slfm_motion_options_default(slfm_motion_options *o); /* no motion, random direction */
int slfm_motion_init(const slfm_motion_options *opt, int frames, int height, int width, slfm_motion *m);
bool slfm_motion_is_static(const slfm_motion *m);
/* Displacement (volume pixels) at (y, x) in frame t. */
void slfm_motion_displacement(const slfm_motion *m, int t, double y, double x, double *dy, double *dx);
/* out[depth][height][width] = volume warped to frame t. */
int slfm_motion_warp(const slfm_motion *m, int t, const float *volume, int depth, float *out);
/* The true motion: parameters, modes, and per-frame rigid displacement and peak displacement. */
json_t *slfm_motion_to_json(const slfm_motion *m, const int *order);

#endif
