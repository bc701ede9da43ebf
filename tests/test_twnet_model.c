/* The shipped TW-Net models (models/twnet-63x-1.4.safetensors, run 6, which must carry its motion
 * compensation, and twnet-63x-1.4-run5.safetensors, the default before session 15) on held-out simulated data
 * (tests/data/twnet-{bubtub,beads}-*.tif: the centre view of a bubtub sample, seed 5000, and of a bead
 * sample, seed 5001, 1000 photons, written by `slfm eval-motion --samples 2 --views centre --save DIR`):
 * bubtub held still, the corrected view stays within half a dB of the raw one (its r stays high: the model
 * trained on the adaptive target lowers r in flat regions, where averaging the exposures only removes noise,
 * so "r near 1 everywhere" is no longer the invariant); drifting (rigid, 6 volume pixels peak), r drops
 * and the corrected view is closer to the still sample than the raw one. Static beads are the case the first model broke
 * (its training target marked sharp static beads as motion: raw 47.35 -> 28.95 dB); the bound below is a
 * regression guard on this one view, not the 0.2 dB over the evaluation set
 * (models/twnet-63x-1.4.md). Skips (77) if the model is absent. */
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/motion.h"
#include "recon/tiff_io.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* Run 5 loses 0.66 dB on the static bead view and 0.22 dB on the still bubtub one (run 4: 0.68 and 0.00; run 3:
 * 0.18 dB on beads; run 2: 9.3 dB, the first model 18.4 dB); the shipped, compensated one (run 6) gains 0.23 dB
 * on the still bubtub view and loses 0.00 dB on the beads; drifting, +8.35 dB on bubtub (run 5 +6.19) and
 * +1.02 dB on the beads (run 5 +1.99). */
#define BEADS_STILL_MAX_LOSS_DB 1.0
#define BUBTUB_STILL_MAX_LOSS_DB 0.5

static float *load(const char *root, const char *name, slfm_tiff_info *info)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/tests/data/%s", root, name);
    float *d = NULL;
    if (slfm_tiff_read_f32(path, 0, &d, info) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return NULL;
    }
    return d;
}

static double psnr_offset(const float *ref, const float *x, size_t n, double offset)
{
    float *a = malloc(sizeof(float) * n), *b = malloc(sizeof(float) * n);
    for (size_t i = 0; i < n; i++) {
        a[i] = (float)(ref[i] - offset);
        b[i] = (float)(x[i] - offset);
    }
    double p = 0;
    if (slfm_psnr(a, b, n, 0, &p) != 0)
        p = -1;
    free(a);
    free(b);
    return p;
}

/* The guard for one model file; compensated: whether the model must carry its motion compensation. */
static void guard(const char *root, const char *model, bool compensated)
{
    printf("%s\n", model);
    slfm_tiff_info si, ri, ci;
    float *still = load(root, "twnet-bubtub-static.tif", &si), *drift = load(root, "twnet-bubtub-rigid.tif", &ri);
    float *clean = load(root, "twnet-bubtub-clean.tif", &ci);
    CHECK(still && drift && clean);
    if (!still || !drift || !clean)
        return;
    const int H = si.height, W = si.width;
    const size_t n = (size_t)H * W;
    slfm_motion_config c;
    slfm_motion_config_default(&c, model);
    slfm_motion_corrector *mc;
    CHECK(slfm_motion_corrector_create(&c, &mc) == 0);
    CHECK_MSG(slfm_motion_corrector_compensates(mc) == compensated, "%s: compensation %d, expected %d", model,
              (int)slfm_motion_corrector_compensates(mc), (int)compensated);
    float *out = malloc(sizeof(float) * n), *r_still = malloc(sizeof(float) * n), *r_drift = malloc(sizeof(float) * n);
    CHECK(slfm_motion_correct(mc, still, 1, H, W, out, r_still) == 0);
    const double p_still_raw = psnr_offset(clean, still, n, 100), p_still_net = psnr_offset(clean, out, n, 100);
    CHECK(slfm_motion_correct(mc, drift, 1, H, W, out, r_drift) == 0);
    const double p_drift_raw = psnr_offset(clean, drift, n, 100), p_drift_net = psnr_offset(clean, out, n, 100);
    double ms = 0, md = 0;
    size_t high = 0;
    for (size_t i = 0; i < n; i++) {
        ms += r_still[i] / n;
        md += r_drift[i] / n;
        high += r_still[i] > 0.9f;
    }
    printf("still: mean r %.3f (%.1f %% above 0.9), PSNR raw %.2f -> TW-Net %.2f dB\n", ms, 100.0 * high / n,
           p_still_raw, p_still_net);
    printf("drift: mean r %.3f, PSNR raw %.2f -> TW-Net %.2f dB\n", md, p_drift_raw, p_drift_net);
    CHECK_MSG(ms > 0.85, "a still sample should keep r high (mean %.3f)", ms);
    CHECK_MSG(p_still_net > p_still_raw - BUBTUB_STILL_MAX_LOSS_DB, "the still sample loses %.2f dB (at most %.1f)",
              p_still_raw - p_still_net, BUBTUB_STILL_MAX_LOSS_DB);
    CHECK_MSG(md < ms, "r should drop under motion (%.3f vs %.3f still)", md, ms);
    CHECK_MSG(p_drift_net > p_drift_raw + 1.0, "TW-Net should repair the drift (%.2f -> %.2f dB)", p_drift_raw,
              p_drift_net);
    /* Static and drifting beads. */
    slfm_tiff_info bsi, bri, bci;
    float *bstill = load(root, "twnet-beads-static.tif", &bsi), *bdrift = load(root, "twnet-beads-rigid.tif", &bri);
    float *bclean = load(root, "twnet-beads-clean.tif", &bci);
    CHECK(bstill && bdrift && bclean);
    if (bstill && bdrift && bclean) {
        CHECK(slfm_motion_correct(mc, bstill, 1, H, W, out, r_still) == 0);
        const double b_still_raw = psnr_offset(bclean, bstill, n, 100), b_still_net = psnr_offset(bclean, out, n, 100);
        CHECK(slfm_motion_correct(mc, bdrift, 1, H, W, out, r_drift) == 0);
        const double b_drift_raw = psnr_offset(bclean, bdrift, n, 100), b_drift_net = psnr_offset(bclean, out, n, 100);
        printf("beads still: PSNR raw %.2f -> TW-Net %.2f dB; drift: raw %.2f -> TW-Net %.2f dB\n", b_still_raw,
               b_still_net, b_drift_raw, b_drift_net);
        CHECK_MSG(b_still_net > b_still_raw - BEADS_STILL_MAX_LOSS_DB, "static beads lose %.2f dB (at most %.0f)",
                  b_still_raw - b_still_net, BEADS_STILL_MAX_LOSS_DB);
        CHECK_MSG(b_drift_net > b_drift_raw, "drifting beads: TW-Net %.2f dB is not above the raw %.2f dB", b_drift_net,
                  b_drift_raw);
        slfm_tiff_info_free(&bsi);
        slfm_tiff_info_free(&bri);
        slfm_tiff_info_free(&bci);
    }
    free(bstill);
    free(bdrift);
    free(bclean);
    slfm_motion_corrector_free(mc);
    free(still);
    free(drift);
    free(clean);
    free(out);
    free(r_still);
    free(r_drift);
    slfm_tiff_info_free(&si);
    slfm_tiff_info_free(&ri);
    slfm_tiff_info_free(&ci);
}

int main(void)
{
    const char *root = getenv("SLFM_SOURCE_ROOT");
    if (!root)
        root = ".";
    static const char *const names[2] = {"twnet-63x-1.4-run5.safetensors", "twnet-63x-1.4.safetensors"};
    int found = 0;
    for (int k = 0; k < 2; k++) {
        char model[4096];
        snprintf(model, sizeof model, "%s/models/%s", root, names[k]);
        if (access(model, R_OK) != 0) {
            printf("no %s\n", model);
            continue;
        }
        found++;
        guard(root, model, k == 1);
    }
    if (!found)
        SKIP_TEST("no model in %s/models", root);
    return check_exit();
}
