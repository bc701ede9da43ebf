/* Lenslet-grid calibration on synthetic raw frames with a known non-integer pitch, offset and a small
 * rotation: every lenslet is a smooth-edged disc (the pupil image) whose brightness and inner structure
 * vary from lenslet to lenslet like a sample's, with Poisson noise.
 * Tolerances: pitch 0.002 px, rotation 0.01 deg, and every estimated lenslet centre within 0.05 px of a
 * true one (this checks offset, pitch and rotation together over the whole frame); for a sparse sample
 * (a quarter of the lenslets lit) in a 21-lenslet frame, 0.01 px and 0.15 px. */
#include "recon/error.h"
#include "recon/lenslet_calibration.h"
#include "recon/rng.h"
#include "tests/check.h"

#include <string.h>

static float *synth_frame(const slfm_lenslet_grid *g, int h, int w, double photons, uint64_t seed, double lit)
{
    float *f = malloc(sizeof(float) * (size_t)h * w);
    slfm_rng rng;
    slfm_rng_seed(&rng, seed);
    for (int y = 0; y < h; y++) {
        slfm_rng row = slfm_rng_fork(&rng, (uint64_t)y);
        for (int x = 0; x < w; x++) {
            double a, b;
            slfm_lenslet_grid_to_lattice(g, y, x, &a, &b);
            double p = nearbyint(a), q = nearbyint(b);
            double da = a - p, db = b - q, r = hypot(da, db) * g->pitch;
            /* Per-lenslet brightness and a tilt of the pupil image (the sample's angular structure). */
            uint64_t key = (uint64_t)((long long)p * 7919 + (long long)q * 104729 + 1000003);
            slfm_rng lr;
            slfm_rng_seed(&lr, key);
            double bright = 0.3 + slfm_rng_uniform(&lr), tilt = slfm_rng_range(&lr, -0.5, 0.5);
            if (slfm_rng_uniform(&lr) >= lit)
                bright = 0; /* a sparse sample: most lenslets dark */
            double disc = 0.5 * (1 - tanh((r - 0.44 * g->pitch) / 0.7));
            double mean = photons * bright * disc * (1 + tilt * da) + 2;
            f[(size_t)y * w + x] = (float)slfm_rng_poisson(&row, mean);
        }
    }
    return f;
}

static void check_case(int h, int w, slfm_lenslet_grid truth, double photons, double lit, double pitch_tol,
                       double centre_tol)
{
    const int nnum = 13;
    float *frame = synth_frame(&truth, h, w, photons, 11, lit);
    slfm_lenslet_grid est;
    slfm_calibration_report rep;
    int rc = slfm_lenslet_calibrate(frame, h, w, nnum, NULL, &est, &rep);
    CHECK_MSG(rc == 0, "%s", slfm_error());
    if (rc == 0) {
        printf("true pitch %.4f rot %.4f deg offset (%.3f, %.3f); estimated pitch %.4f rot %.4f deg offset "
               "(%.3f, %.3f), %dx%d lenslets, contrast %.1f\n",
               truth.pitch, truth.rotation * 180 / M_PI, truth.offset_y, truth.offset_x, est.pitch,
               est.rotation * 180 / M_PI, est.offset_y, est.offset_x, est.rows, est.cols, rep.peak_contrast);
        CHECK_CLOSE(est.pitch, truth.pitch, pitch_tol / truth.pitch);
        CHECK(fabs(est.rotation - truth.rotation) * 180 / M_PI < 0.01);
        CHECK(slfm_lenslet_grid_validate(&est, nnum, h, w) == 0);
        double worst = 0;
        for (int p = 0; p < est.rows; p += est.rows - 1)
            for (int q = 0; q < est.cols; q += est.cols - 1) {
                double y, x, a, b, ty, tx;
                slfm_lenslet_grid_to_sensor(&est, p, q, &y, &x);
                slfm_lenslet_grid_to_lattice(&truth, y, x, &a, &b);
                slfm_lenslet_grid_to_sensor(&truth, nearbyint(a), nearbyint(b), &ty, &tx);
                worst = fmax(worst, hypot(y - ty, x - tx));
            }
        CHECK_MSG(worst < centre_tol, "lenslet centre error %.4f px", worst);
        /* The first whole lenslet is used: the one before it in each direction does not fit. */
        slfm_lenslet_grid before = est;
        slfm_lenslet_grid_to_sensor(&est, -1, 0, &before.offset_y, &before.offset_x);
        CHECK(slfm_lenslet_grid_validate(&before, nnum, h, w) != 0);
    }
    free(frame);
}

int main(void)
{
    check_case(420, 460, (slfm_lenslet_grid){.offset_y = 4.6, .offset_x = 9.3, .pitch = 13.27,
                                             .rotation = 0.6 * M_PI / 180}, 200, 1, 0.002, 0.05);
    check_case(400, 400, (slfm_lenslet_grid){.offset_y = 12.1, .offset_x = 2.45, .pitch = 12.81,
                                             .rotation = -0.35 * M_PI / 180}, 50, 1, 0.002, 0.05);
    /* The integer grid is recovered to a fraction of a pixel. */
    check_case(390, 390, (slfm_lenslet_grid){.offset_y = 6, .offset_x = 6, .pitch = 13, .rotation = 0}, 100, 1, 0.002,
               0.05);
    /* A sparse sample in a small frame (21 lenslets, a quarter of them lit): the modulation puts strong
     * sidebands next to the lattice peaks; the harmonics keep the estimate close. */
    check_case(273, 273, (slfm_lenslet_grid){.offset_y = 6.3, .offset_x = 5.8, .pitch = 13.1, .rotation = 0.2 * M_PI / 180},
               300, 0.25, 0.01, 0.15);

    /* Bad frames. */
    float flat[64 * 64];
    for (int i = 0; i < 64 * 64; i++)
        flat[i] = 5;
    slfm_lenslet_grid g;
    CHECK(slfm_lenslet_calibrate(flat, 64, 64, 13, NULL, &g, NULL) != 0);
    CHECK(strstr(slfm_error(), "constant") != NULL);
    CHECK(slfm_lenslet_calibrate(flat, 20, 64, 13, NULL, &g, NULL) != 0);
    CHECK(strstr(slfm_error(), "too small") != NULL);
    slfm_rng rng;
    slfm_rng_seed(&rng, 3);
    for (int i = 0; i < 64 * 64; i++)
        flat[i] = (float)slfm_rng_normal(&rng);
    CHECK(slfm_lenslet_calibrate(flat, 64, 64, 13, NULL, &g, NULL) != 0);
    CHECK(strstr(slfm_error(), "lenslet") != NULL);
    flat[100] = NAN;
    CHECK(slfm_lenslet_calibrate(flat, 64, 64, 13, NULL, &g, NULL) != 0);
    CHECK(strstr(slfm_error(), "finite") != NULL);
    return check_exit();
}
