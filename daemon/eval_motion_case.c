/* The held-out cases of `slfm eval-motion` (daemon/eval_motion_case.h). */
#include "daemon/eval_motion_case.h"

const char *const eval_motion_condition_names[EVAL_MOTION_CONDITIONS] = {"static", "rigid", "non-rigid"};

void eval_motion_case_options(const eval_motion_cases *cases, int s, int c, motion_sim_options *out)
{
    static const slfm_sample_kind kinds[4] = {SLFM_SAMPLE_BUBTUB, SLFM_SAMPLE_BEADS, SLFM_SAMPLE_TUBES,
                                              SLFM_SAMPLE_BUBBLES};
    motion_sim_options_default(out);
    out->lenslets = cases->lenslets;
    out->sample.kind = kinds[s % 4];
    out->sample.seed = out->noise_seed = out->motion.seed = (uint64_t)cases->seed + (uint64_t)s;
    out->photons = cases->photons;
    out->motion.rigid_px = c == 1 ? cases->rigid_px : 0;
    out->motion.nonrigid_px = c == 2 ? cases->nonrigid_px : 0;
}
