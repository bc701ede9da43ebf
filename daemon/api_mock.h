/* A simulated rig behind api.h, so the HTTP server, the Python client and the browser test run
 * without the rest of slfmd (and so they have a ground truth to compare against).
 *
 * While acquiring, a rig thread runs 3x3 scan cycles at acquisition.rate_hz: each cycle counts 9
 * camera frames (the newest is rendered as a preview frame) and publishes one volume per mode. A volume
 * is a synthetic bead field: background + sum of anisotropic Gaussian beads, plus seeded Gaussian noise
 * (sd 2 % of the bead amplitude for "serenet", 0.5 % for "rl", imitating the fast and the accurate
 * mode); metadata.ground_truth lists every bead ([z, y, x, amplitude, sigma_xy, sigma_z] in voxels)
 * and the background, so a client can render the truth independently and measure the match. RL volumes
 * are held back rl_iterations x 2 ms to imitate their cost.
 *
 * An uploaded light field is "reconstructed" into a one-plane volume holding the mean over its pages
 * (a transform the tests can check exactly), once per requested mode. */
#ifndef SLFM_DAEMON_API_MOCK_H
#define SLFM_DAEMON_API_MOCK_H

#include "daemon/api.h"
#include "daemon/modes.h"

typedef struct slfmd_mock slfmd_mock;

typedef struct {
    uint64_t seed;          /* the bead fields and noise derive from it (and the cycle number) */
    const char *version;    /* reported in status; NULL = "mock" */
    size_t retain;          /* volumes kept for download; 0 = 32 */
    /* The measured mode table (slfm bench trade's trade.json; borrowed, must outlive the mock), or NULL:
     * GET /api/v1/modes then serves it with the auto pick for auto_target (MS-SSIM; 0 = 0.9), and an
     * acquisition in mode "auto" publishes the picked mode's kind (an "rl..." pick: rl, else serenet). */
    const slfmd_mode_table *modes;
    double auto_target;
} slfmd_mock_options;

slfmd_mock *slfmd_mock_new(const slfmd_mock_options *opt);
const slfmd_api *slfmd_mock_api(slfmd_mock *m);
/* Stops the rig and job threads and frees everything; the HTTP server must be stopped first. */
void slfmd_mock_free(slfmd_mock *m);

#endif
