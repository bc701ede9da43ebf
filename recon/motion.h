/* The motion-correction stage: every view of one 3x3-scanned light field corrected by the time-weighted
 * algorithm (recon/motion_tw.h), with r from TW-Net (recon/twnet.h) when a model is configured and a
 * global r (the classic algorithm) otherwise, or with r estimated per pixel from the view itself
 * (recon/motion_adaptive.h), optionally after removing each raw pixel's estimated motion error
 * (compensation, recon/motion_adaptive.h), or by that compensation alone with no fusion (r = 1, the
 * streamed estimator of recon/motion_compensated.h), or by flow compensation (a fitted velocity, the view
 * solved for the scene at the central exposure: recon/motion_flow.h), alone or as TW-Net's raw term. Used by
 * `slfm motion` and by slfmd's pipeline.
 *
 * Views are [nviews][H][W] float32 with H, W multiples of 3 (a realigned light field, any number of
 * views, e.g. all 169 or the 49 selected ones). Views are processed in parallel (OpenMP), each by one
 * thread; the result does not depend on the thread count.
 */
#ifndef SLFM_RECON_MOTION_H
#define SLFM_RECON_MOTION_H

#include "recon/motion_adaptive.h"
#include "recon/motion_flow.h"
#include "recon/motion_tw.h"

#include <stdbool.h>

typedef enum {
    SLFM_MOTION_OFF = 0,     /* copy through */
    SLFM_MOTION_TW = 1,      /* classic: one global r */
    SLFM_MOTION_TWNET = 2,   /* r per pixel from TW-Net */
    SLFM_MOTION_ADAPTIVE = 3, /* r per pixel estimated from the view itself (recon/motion_adaptive.h) */
    SLFM_MOTION_COMPENSATE = 4, /* X1 - c alone, no fusion (recon/motion_compensated.h; adaptive.window, kappa) */
    SLFM_MOTION_FLOW = 5,    /* the scene at the central exposure from a fitted velocity, no fusion
                              * (recon/motion_flow.h; flow) */
} slfm_motion_method;

/* The kappa of SLFM_MOTION_COMPENSATE unless one is given: the setting measured for compensation alone
 * (docs/motion.md, "Compensation"); adaptive TW's default is 2.5. */
#define SLFM_MOTION_COMPENSATE_KAPPA 5.0f

/* Default global r of the classic algorithm (see docs/motion.md for how it was chosen). */
#define SLFM_MOTION_DEFAULT_R 0.5

typedef struct {
    slfm_motion_method method;
    double r;                     /* SLFM_MOTION_TW: in [0, 1] */
    const char *model_path;       /* SLFM_MOTION_TWNET: a TW-Net safetensors file */
    slfm_tw_adaptive_params adaptive; /* SLFM_MOTION_ADAPTIVE (default slfm_tw_adaptive_defaults), and window
                                       * and kappa of SLFM_MOTION_COMPENSATE; windows larger than a view are
                                       * narrowed to the largest that fits it (2 min(H, W) - 3), so small
                                       * views still run */
    slfm_tw_flow_params flow;     /* SLFM_MOTION_FLOW, and TW-Net's raw term with twnet_flow (default
                                   * slfm_tw_flow_defaults; windows narrowed to the view as adaptive's) */
    bool twnet_flow;              /* SLFM_MOTION_TWNET: the network reads the flow-compensated view, and its
                                   * r fuses that view with the X_t (in place of X1, or of X1 - c for a
                                   * compensated model) */
    int order[SLFM_TW_PHASES];    /* acquisition order (order[t] = phase at time t) */
} slfm_motion_config;

/* method TWNET when model_path is given, else TW with the default r; the default order. */
void slfm_motion_config_default(slfm_motion_config *c, const char *model_path);

const char *slfm_motion_method_name(slfm_motion_method m);
/* "off", "tw", "twnet", "adaptive", "compensate", "flow" -> method; fails naming the value. */
int slfm_motion_method_parse(const char *name, slfm_motion_method *out);

typedef struct slfm_motion_corrector slfm_motion_corrector;

/* Validates the configuration and loads the model (errors name the file). The corrector keeps its own
 * copy of everything; per-size buffers are allocated on first use and reused. */
int slfm_motion_corrector_create(const slfm_motion_config *c, slfm_motion_corrector **out);
void slfm_motion_corrector_free(slfm_motion_corrector *mc);
slfm_motion_method slfm_motion_corrector_method(const slfm_motion_corrector *mc);
/* Whether the raw term of the fusion is X1 - c, each pixel's estimated motion error removed
 * (recon/motion_adaptive.h): adaptive with compensate, a TW-Net model trained so (its metadata
 * "motion_compensation" = {"window", "kappa"} gives the estimator's parameters), or compensate; false for
 * flow and twnet_flow, whose raw term is the flow-compensated view. */
bool slfm_motion_corrector_compensates(const slfm_motion_corrector *mc);
/* Whether TW-Net fuses the flow-compensated view (method twnet with twnet_flow). */
bool slfm_motion_corrector_fuses_flow(const slfm_motion_corrector *mc);

/* Corrects views [nviews][height][width] into out (which may be views itself: in place). r_maps, if not
 * NULL, receives the r used at every pixel ([nviews][height][width]; the constant r for the classic
 * algorithm, 1 for compensate and flow). Non-finite input is refused naming the view; one call at a time per
 * corrector. */
int slfm_motion_correct(slfm_motion_corrector *mc, const float *views, int nviews, int height, int width,
                        float *out, float *r_maps);

#endif
