/* Simulated sLFM measurements: a volume through the forward model to the 9 (scan^2) raw camera frames,
 * with photon scaling, shot and read noise, 16-bit saturation and optional sample motion.
 *
 * Pipeline (docs/simulator.md):
 *  1. Forward model: volume [D][H][W] (volume grid) -> all nnum^2 views [nnum^2][N rows][N cols] on the
 *     measurement grid, page order (u + c) * nnum + (v + c) (sim/forward.h wraps recon's projector).
 *     Without motion one projection serves every phase; with motion frame t is projected from the volume
 *     warped to time t (sim/motion.h) and only its phase order[t] is kept, so the realigned views mix
 *     9 instants: the stripe / checkerboard artifacts that motion correction removes.
 *  2. Views -> raw frames (recon/realign.h inverse; integer lenslet grid unless a grid is given).
 *  3. Photon scale: the bright_quantile (0.999) of the noise-free frames is mapped to `photons`
 *     expected photo-electrons; background_photons is added to every pixel.
 *  4. Noise: Poisson shot noise on the expected count, times gain (ADU per electron), plus Gaussian read
 *     noise N(read_offset_adu, read_sigma_adu^2); rounded to the nearest integer and clipped to
 *     [0, 65535] (saturation). Each (frame, row) draws from its own forked stream: deterministic for a
 *     seed whatever the thread count.
 */
#ifndef SLFM_SIM_MEASURE_H
#define SLFM_SIM_MEASURE_H

#include "recon/lenslet_grid.h"
#include "recon/optics.h"
#include "sim/motion.h"

#include <jansson.h>
#include <stdbool.h>
#include <stdint.h>

/* A forward model from volumes to all views (page order). */
typedef struct {
    void *ctx;
    int depth, height, width;   /* volume it accepts */
    int mheight, mwidth;        /* views it returns: [nnum^2][mheight][mwidth] */
    int (*forward)(void *ctx, const float *volume, float *views);
} slfm_sim_forward;

typedef struct {
    double photons;            /* expected photo-electrons at the bright quantile; > 0 */
    double bright_quantile;    /* 0: 0.999 */
    double background_photons; /* per pixel, >= 0 */
    double gain;               /* ADU per photo-electron; 0: 1 */
    double read_offset_adu;    /* camera offset mu */
    double read_sigma_adu;     /* read noise sigma, >= 0 */
    bool noiseless;            /* true: expected counts (scaled, offset added, rounded, clipped), no noise */
    uint64_t seed;
    slfm_motion_options motion;
    const slfm_lenslet_grid *grid; /* NULL: the integer grid of exactly rows x cols lenslets */
    int frame_height, frame_width; /* with a grid: the sensor size */
    const int *order;          /* acquisition order (scan^2 phases); NULL: the default */
} slfm_measure_options;

void slfm_measure_options_default(slfm_measure_options *o); /* 1000 photons, offset 100, sigma 2 */
/* Checks the photon, noise and motion fields (the message names the field). */
int slfm_measure_options_validate(const slfm_measure_options *o);

typedef struct {
    int frames, frame_height, frame_width;
    float *expected;      /* [frames][h][w] expected photo-electrons (noise-free, incl. background) */
    uint16_t *raw;        /* [frames][h][w] ADU */
    double photon_scale;  /* electrons per unit of forward-model output */
    long long saturated;  /* pixels clipped at 65535 */
    json_t *meta;         /* photons, noise, motion (the true displacements), grid, order */
} slfm_measurement;

int slfm_measure(const slfm_optics *optics, const slfm_sim_forward *fwd, const float *volume,
                 const slfm_measure_options *opt, slfm_measurement *out);
void slfm_measurement_free(slfm_measurement *m);

#endif
