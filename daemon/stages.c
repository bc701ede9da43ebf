/* The reconstruction stages built into this slfmd.
 *
 * Each stage wraps one module of the reconstruction library. A module that is not part of the build
 * yet is listed with the reason, so the status reports the stage as unavailable instead of pretending:
 * realignment (recon/realign.h), motion correction (recon/motion.h), preDAO (recon/predao.h), SeReNet
 * (recon/serenet.h) and RL (recon/rl.h) land on main separately; each gets its stage here when it does.
 */
#include "daemon/pipeline.h"

#include <stddef.h>

static const stage_ops realign_stage = {
    .name = "realign",
    .role = STAGE_REALIGN,
    .optional = false,
    .not_built = "realignment of raw frames into views (recon/realign.h) is not part of this build yet",
};

static const stage_ops motion_stage = {
    .name = "motion",
    .role = STAGE_CORRECT,
    .optional = true,
    .not_built = "motion correction (recon/motion.h: TW / TW-Net) is not part of this build yet",
};

static const stage_ops predao_stage = {
    .name = "predao",
    .role = STAGE_CORRECT,
    .optional = true,
    .not_built = "preDAO (recon/predao.h) is not part of this build yet",
};

static const stage_ops serenet_stage = {
    .name = "reconstruct_serenet",
    .role = STAGE_RECON_SERENET,
    .optional = false,
    .not_built = "SeReNet inference (recon/serenet.h) is not part of this build yet",
};

static const stage_ops rl_stage = {
    .name = "reconstruct_rl",
    .role = STAGE_RECON_RL,
    .optional = false,
    .not_built = "Richardson-Lucy reconstruction (recon/rl.h) and PSF generation are not part of this build yet",
};

const stage_ops *const pipeline_default_stages[] = {&realign_stage, &motion_stage, &predao_stage, &serenet_stage,
                                                    &rl_stage, NULL};
