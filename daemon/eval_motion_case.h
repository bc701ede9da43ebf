/* One held-out case of the motion-correction evaluation (`slfm eval-motion`, views and volumes): the
 * sample, motion and noise of sample index s under condition c, shared by the view-level and the
 * volume-level halves so that both score the very same cases.
 *
 * Sample kinds cycle bubtub, beads, tubes, bubbles with s; the sample, noise and motion seeds are all
 * seed + s; condition 0 is static, 1 rigid drift of rigid_px, 2 the non-rigid field of nonrigid_px. */
#ifndef SLFM_DAEMON_EVAL_MOTION_CASE_H
#define SLFM_DAEMON_EVAL_MOTION_CASE_H

#include "daemon/motion_sim.h"

enum { EVAL_MOTION_CONDITIONS = 3 };

/* "static", "rigid", "non-rigid". */
extern const char *const eval_motion_condition_names[EVAL_MOTION_CONDITIONS];

typedef struct {
    int lenslets;     /* view side in lenslets */
    int seed;         /* of sample 0 */
    double photons;   /* at the bright quantile (daemon/motion_sim.h) */
    double rigid_px, nonrigid_px;
} eval_motion_cases;

/* Fills *out (overwritten) with the simulator options of sample s, condition c (0 <= c < 3). */
void eval_motion_case_options(const eval_motion_cases *cases, int s, int c, motion_sim_options *out);

#endif
