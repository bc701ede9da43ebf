/* slfm eval-motion: how well motion correction restores the views of moving samples, on simulated data
 * with known motion (daemon/motion_sim.h), against the same samples held still.
 *
 * For each held-out sample and each condition (static, rigid drift, non-rigid field) the selected views
 * are measured (noise included), corrected by no correction, the classic time-weighted algorithm at
 * every global r of a sweep, and TW-Net; PSNR and MS-SSIM (recon/metrics.h) of each view against the
 * noise-free static views, offset removed, data range the reference view's maximum. The table reports
 * the means over views and samples, the classic algorithm at its best global r per condition (an oracle
 * choice, the most favourable to it).
 *
 * With --volume-model, the same comparison on the reconstructed volumes (daemon/eval_motion_volumes.h):
 * every view the SeReNet model reads, on a smaller view, reconstructed and scored against the truth and
 * against the reconstruction of the still, noise-free views. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/eval_motion_case.h"
#include "daemon/eval_motion_volumes.h"
#include "daemon/motion_sim.h"
#include "daemon/progress.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/metrics.h"
#include "recon/motion.h"
#include "recon/serenet.h"
#include "recon/fileio.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { N_R = 11, N_COND = EVAL_MOTION_CONDITIONS, MAX_MODELS = 4, MAX_ADAPTIVE = 4,
       MAX_COLS = 2 * MAX_MODELS + MAX_ADAPTIVE + 2 };
static const char *const *const cond_names = eval_motion_condition_names;

typedef struct {
    double psnr, msssim;
} quality;

/* Mean quality of nviews corrected views against the clean static ones (offset removed from both). */
static int view_quality(const float *ref, const float *test, int nviews, int h, int w, double offset, float *a,
                        float *b, quality *q)
{
    q->psnr = q->msssim = 0;
    const size_t plane = (size_t)h * w;
    for (int v = 0; v < nviews; v++) {
        for (size_t i = 0; i < plane; i++) {
            a[i] = (float)(ref[v * plane + i] - offset);
            b[i] = (float)(test[v * plane + i] - offset);
        }
        double p;
        slfm_ms_ssim_result ms;
        slfm_ssim_options so = {.window = SLFM_SSIM_WINDOW_2D};
        if (slfm_psnr(a, b, plane, 0, &p) != 0 || slfm_ms_ssim(a, b, 1, h, w, &so, &ms) != 0)
            return -1;
        q->psnr += p / nviews;
        q->msssim += ms.ms_ssim / nviews;
    }
    return 0;
}

int cmd_eval_motion(int argc, char **argv)
{
    const char *model = NULL, *preset = "63x-1.4", *psf_path = NULL, *json_path = NULL, *views_name = "ring";
    const char *save_dir = NULL, *volume_model = NULL, *adaptive_kappas = NULL;
    int lenslets = 51, samples = 2, seed = 5000, volume_lenslets = 16, depth_margin = SLFM_SERENET_DEPTH_MARGIN_DEFAULT;
    double photons = 1000, rigid = 6, nonrigid = 5;
    bool adaptive = false, compensate = false, flow = false, twnet_flow = false;
    slfm_tw_adaptive_params ap;
    slfm_tw_adaptive_defaults(&ap);
    slfm_tw_flow_params fp;
    slfm_tw_flow_defaults(&fp);
    double fgate = fp.gate, flambda = fp.lambda;
    cli_option options[] = {
        {"model", 0, CLI_STRING, &model, "TW-Net model(s) to evaluate, comma-separated (up to 4; without: the classic "
                                         "algorithm only)", false},
        {"preset", 'p', CLI_STRING, &preset, "optics preset (default 63x-1.4)", false},
        {"psf", 0, CLI_STRING, &psf_path, "PSF of every view (default: the PSF cache)", false},
        {"lenslets", 0, CLI_INT, &lenslets, "view side in lenslets (default 51: 153 pixels)", false},
        {"samples", 0, CLI_INT, &samples, "samples per condition (kinds cycle bubtub, beads, tubes, bubbles; default 2)", false},
        {"seed", 0, CLI_INT, &seed, "first sample seed (default 5000: never used in training)", false},
        {"photons", 0, CLI_DOUBLE, &photons, "photons at the bright quantile (default 1000)", false},
        {"rigid", 0, CLI_DOUBLE, &rigid, "peak rigid drift, volume pixels (default 6)", false},
        {"nonrigid", 0, CLI_DOUBLE, &nonrigid, "peak non-rigid displacement, volume pixels (default 5)", false},
        {"views", 0, CLI_STRING, &views_name, "centre (view (0,0)) or ring (the centre and (+-2, +-2); default)", false},
        {"volume-model", 0, CLI_STRING, &volume_model, "SeReNet model: also compare the reconstructed volumes (every view "
                                                       "it reads, simulated at --volume-lenslets)", false},
        {"depth-margin", 0, CLI_INT, &depth_margin, "SeReNet's depth margin for the volumes (recon/serenet.h; default 6)",
         false},
        {"volume-lenslets", 0, CLI_INT, &volume_lenslets, "view side in lenslets for the volume comparison (default 16: "
                                                          "48 pixels, 208^2 volumes at 63x-1.4)", false},
        {"adaptive", 0, CLI_FLAG, &adaptive, "also evaluate adaptive TW (r per pixel estimated from the view, "
                                             "recon/motion_adaptive.h)", false},
        {"adaptive-kappa", 0, CLI_STRING, &adaptive_kappas, "adaptive TW's kappa, or up to 4 comma-separated: one "
                                                            "column each; a trailing c adds the motion compensation "
                                                            "and /B a blur weight (2.5,2.5c,5c/8; implies --adaptive; "
                                                            "default 2.5)", false},
        {"compensate", 0, CLI_FLAG, &compensate, "also evaluate compensation alone (each pixel's estimated motion "
                                                 "error removed, no fusion: slfm motion --method compensate)", false},
        {"flow", 0, CLI_FLAG, &flow, "also evaluate flow compensation (the scene at the central exposure from a fitted "
                                     "velocity, no fusion: slfm motion --method flow, default parameters)", false},
        {"twnet-flow", 0, CLI_FLAG, &twnet_flow, "also evaluate every --model with the flow-compensated view as its "
                                                 "raw term (slfm motion --twnet-flow)", false},
        {"adaptive-window", 0, CLI_INT, &ap.window, "adaptive TW's (and compensate's) averaging window, odd pixels "
                                                    "(default 91)", false},
        {"flow-window", 0, CLI_INT, &fp.window, "the flow's velocity window for --flow and --twnet-flow, odd pixels "
                                                "(default 61)", false},
        {"flow-gate", 0, CLI_DOUBLE, &fgate, "the flow's significance gate (default 400)", false},
        {"flow-lambda", 0, CLI_DOUBLE, &flambda, "the flow's pull towards the first-order scene (default 0.1)", false},
        {"flow-iterations", 0, CLI_INT, &fp.iterations, "the flow's conjugate-gradient steps (default 2)", false},
        {"adaptive-smooth", 0, CLI_INT, &ap.smooth, "adaptive TW's r smoothing, odd pixels (default 1: none)", false},
        {"json", 0, CLI_STRING, &json_path, "also write the results as JSON", false},
        {"save", 0, CLI_STRING, &save_dir, "also write every simulated light field (views as TIFF pages, uint16 ADU): "
                                          "DIR/s<sample>-<condition>-{measured,clean}.tif", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "eval-motion", .usage = "[--model M] [--samples N] [--seed S] [--json F]",
                     .options = options, .max_positional = 0};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (depth_margin < 0 || depth_margin > 1000) {
        fprintf(stderr, "slfm eval-motion: --depth-margin %d: must be in [0, 1000] planes\n", depth_margin);
        return 2;
    }
    if (samples < 1 || lenslets < 4 || volume_lenslets < 4 || seed < 0 || !(photons > 0) || rigid < 0 || nonrigid < 0) {
        fprintf(stderr, "slfm eval-motion: --samples >= 1, --lenslets and --volume-lenslets >= 4, --seed >= 0, "
                        "--photons > 0, motions >= 0\n");
        return 2;
    }
    fp.gate = (float)fgate;
    fp.lambda = (float)flambda;
    if (slfm_tw_flow_validate(&fp, 1 << 20, 1 << 20) != 0)
        return cli_fail("eval-motion", NULL);
    const bool ring = strcmp(views_name, "ring") == 0;
    if (!ring && strcmp(views_name, "centre") != 0) {
        fprintf(stderr, "slfm eval-motion: --views must be centre or ring\n");
        return 2;
    }
    slfm_optics o;
    if (slfm_optics_preset(preset, &o) != 0)
        return cli_fail("eval-motion", NULL);
    /* The models: a comma-separated list. */
    char models_buf[4096] = "";
    /* The per-pixel columns: the TW-Net models, then adaptive TW when asked for. */
    char *model_names[MAX_COLS];
    char labels[MAX_COLS][24];
    const char *label_ptr[MAX_COLS];
    int nmodels = 0;
    slfm_motion_corrector *nets[MAX_COLS] = {0};
    if (model) {
        snprintf(models_buf, sizeof models_buf, "%s", model);
        for (char *tok = strtok(models_buf, ","); tok; tok = strtok(NULL, ",")) {
            if (nmodels == MAX_MODELS) {
                fprintf(stderr, "slfm eval-motion: at most %d models\n", MAX_MODELS);
                return 2;
            }
            model_names[nmodels] = tok;
            snprintf(labels[nmodels], sizeof labels[nmodels], "TW-Net%d", nmodels + 1);
            slfm_motion_config mc;
            slfm_motion_config_default(&mc, tok);
            if (slfm_motion_corrector_create(&mc, &nets[nmodels]) != 0)
                return cli_fail("eval-motion", NULL);
            nmodels++;
        }
    }
    const int ntwnet = nmodels;
    /* Adaptive TW: one column per kappa asked for (the default kappa alone with a bare --adaptive). */
    float kappas[MAX_ADAPTIVE];
    bool compensated[MAX_ADAPTIVE];
    float blur[MAX_ADAPTIVE];
    int nkappa = 0;
    if (adaptive_kappas) {
        char buf[512], *end;
        snprintf(buf, sizeof buf, "%s", adaptive_kappas);
        for (char *tok = strtok(buf, ","); tok; tok = strtok(NULL, ",")) {
            const double k = strtod(tok, &end);
            const int slot = nkappa < MAX_ADAPTIVE ? nkappa : 0;
            compensated[slot] = *end == 'c';
            if (*end == 'c')
                end++;
            blur[slot] = ap.blur_weight;
            if (*end == '/') {
                const char *b = end + 1;
                blur[slot] = (float)strtod(b, &end);
                if (end == b)
                    end = (char *)b - 1; /* refused below */
            }
            if (end == tok || *end || nkappa == MAX_ADAPTIVE) {
                fprintf(stderr, "slfm eval-motion: --adaptive-kappa %s: want up to %d comma-separated numbers\n",
                        adaptive_kappas, MAX_ADAPTIVE);
                return 2;
            }
            kappas[nkappa++] = (float)k;
        }
        if (nkappa == 0) {
            fprintf(stderr, "slfm eval-motion: --adaptive-kappa '%s': no value\n", adaptive_kappas);
            return 2;
        }
        adaptive = true;
    } else if (adaptive) {
        compensated[nkappa] = ap.compensate;
        blur[nkappa] = ap.blur_weight;
        kappas[nkappa++] = ap.kappa;
    }
    for (int ki = 0; ki < nkappa; ki++) {
        slfm_motion_config mc;
        slfm_motion_config_default(&mc, NULL);
        mc.method = SLFM_MOTION_ADAPTIVE;
        mc.adaptive = ap;
        mc.adaptive.kappa = kappas[ki];
        mc.adaptive.compensate = compensated[ki];
        mc.adaptive.blur_weight = blur[ki];
        if (slfm_motion_corrector_create(&mc, &nets[nmodels]) != 0)
            return cli_fail("eval-motion", NULL);
        model_names[nmodels] = "adaptive";
        if (nkappa == 1)
            snprintf(labels[nmodels], sizeof labels[nmodels], "adaptive");
        else
            snprintf(labels[nmodels], sizeof labels[nmodels], "k=%.4g%s/%.3g", (double)kappas[ki], compensated[ki] ? "c" : "",
                     (double)blur[ki]);
        nmodels++;
    }
    if (compensate) {
        slfm_motion_config mc;
        slfm_motion_config_default(&mc, NULL);
        mc.method = SLFM_MOTION_COMPENSATE;
        mc.adaptive = ap;
        mc.adaptive.kappa = SLFM_MOTION_COMPENSATE_KAPPA;
        if (slfm_motion_corrector_create(&mc, &nets[nmodels]) != 0)
            return cli_fail("eval-motion", NULL);
        model_names[nmodels] = "compensate";
        snprintf(labels[nmodels], sizeof labels[nmodels], "compens.");
        nmodels++;
    }
    for (int mi = 0; twnet_flow && mi < ntwnet; mi++) {
        slfm_motion_config mc;
        slfm_motion_config_default(&mc, model_names[mi]);
        mc.twnet_flow = true;
        mc.flow = fp;
        if (slfm_motion_corrector_create(&mc, &nets[nmodels]) != 0)
            return cli_fail("eval-motion", NULL);
        model_names[nmodels] = model_names[mi];
        snprintf(labels[nmodels], sizeof labels[nmodels], "TW-Net%d+F", mi + 1);
        nmodels++;
    }
    if (flow) {
        slfm_motion_config mc;
        slfm_motion_config_default(&mc, NULL);
        mc.method = SLFM_MOTION_FLOW;
        mc.flow = fp;
        if (slfm_motion_corrector_create(&mc, &nets[nmodels]) != 0)
            return cli_fail("eval-motion", NULL);
        model_names[nmodels] = "flow";
        snprintf(labels[nmodels], sizeof labels[nmodels], "flow");
        nmodels++;
    }
    for (int mi = 0; mi < nmodels; mi++)
        label_ptr[mi] = labels[mi];
    slfm_psf *psf;
    if (motion_sim_psf(&o, psf_path, &psf) != 0)
        return cli_fail("eval-motion", NULL);
    static const int ring_uv[5][2] = {{0, 0}, {-2, -2}, {-2, 2}, {2, -2}, {2, 2}};
    const int nviews = ring ? 5 : 1;
    int views[5];
    for (int i = 0; i < nviews; i++)
        if ((views[i] = motion_sim_view_index(psf, ring_uv[i][0], ring_uv[i][1])) < 0) {
            slfm_psf_free(psf);
            fprintf(stderr, "slfm eval-motion: the PSF lacks view (%d, %d)\n", ring_uv[i][0], ring_uv[i][1]);
            return 1;
        }
    motion_sim *ms;
    if (motion_sim_create(&o, psf, lenslets, views, nviews, &ms) != 0) {
        slfm_psf_free(psf);
        return cli_fail("eval-motion", NULL);
    }
    slfm_motion_corrector *tw[N_R];
    for (int k = 0; k < N_R; k++) {
        slfm_motion_config mc;
        slfm_motion_config_default(&mc, NULL);
        mc.r = k / (double)(N_R - 1);
        if (slfm_motion_corrector_create(&mc, &tw[k]) != 0)
            return cli_fail("eval-motion", NULL);
    }
    /* Sums over samples: [condition][method], method 0 none, 1..N_R classic r = 0..1, N_R + 1 + m model m. */
    quality sum[N_COND][N_R + 1 + MAX_COLS];
    double mean_r[N_COND][MAX_COLS];
    memset(mean_r, 0, sizeof mean_r);
    memset(sum, 0, sizeof sum);
    const int mh = lenslets * o.scan;
    const size_t plane = (size_t)mh * mh, n = plane * nviews;
    float *work = malloc(sizeof(float) * n), *rmap = malloc(sizeof(float) * n);
    float *a = malloc(sizeof(float) * plane), *b = malloc(sizeof(float) * plane);
    const eval_motion_cases cases = {.lenslets = lenslets, .seed = seed, .photons = photons, .rigid_px = rigid,
                                     .nonrigid_px = nonrigid};
    const double t0 = cli_now_s();
    rc = 0;
    for (int s = 0; s < samples && rc == 0; s++)
        for (int c = 0; c < N_COND && rc == 0; c++) {
            motion_sim_options so;
            eval_motion_case_options(&cases, s, c, &so);
            motion_sim_result res;
            if (motion_sim_run(ms, &so, &res) != 0) {
                rc = -1;
                break;
            }
            const float *input = c == 0 ? res.static_noisy : res.moving;
            if (save_dir && rc == 0) {
                rc = slfm_mkdir_p(save_dir);
                for (int which = 0; which < 2 && rc == 0; which++) {
                    char path[4200];
                    snprintf(path, sizeof path, "%s/s%d-%s-%s.tif", save_dir, s, c == 2 ? "nonrigid" : cond_names[c],
                             which ? "clean" : "measured");
                    const float *src = which ? res.static_clean : input;
                    uint16_t *u16 = malloc(sizeof(uint16_t) * n);
                    if (!u16) {
                        rc = slfm_fail("out of memory");
                        break;
                    }
                    for (size_t i = 0; i < n; i++)
                        u16[i] = (uint16_t)lrintf(src[i] < 0 ? 0 : src[i] > 65535 ? 65535 : src[i]);
                    json_object_set_new(res.meta, "shape", json_pack("[i, i, i]", nviews, mh, mh));
                    char *desc = slfm_json_dump(res.meta);
                    slfm_tiff_write_options wo = {.type = SLFM_PIXEL_U16, .description = desc};
                    rc = slfm_tiff_write(path, u16, nviews, mh, mh, &wo);
                    free(desc);
                    free(u16);
                }
            }
            const double off = so.read_offset_adu;
            quality q;
            char line[512];
            int used = 0;
            rc = view_quality(res.static_clean, input, nviews, mh, mh, off, a, b, &q);
            if (rc == 0) {
                sum[c][0].psnr += q.psnr / samples;
                sum[c][0].msssim += q.msssim / samples;
                used = snprintf(line, sizeof line, "none %.2f", q.psnr);
            }
            for (int k = 0; k < N_R && rc == 0; k++) {
                rc = slfm_motion_correct(tw[k], input, nviews, mh, mh, work, NULL);
                if (rc == 0)
                    rc = view_quality(res.static_clean, work, nviews, mh, mh, off, a, b, &q);
                if (rc == 0) {
                    sum[c][1 + k].psnr += q.psnr / samples;
                    sum[c][1 + k].msssim += q.msssim / samples;
                    if (k == 5 && used < (int)sizeof line)
                        used += snprintf(line + used, sizeof line - (size_t)used, ", TW r=0.5 %.2f", q.psnr);
                }
            }
            for (int mi = 0; mi < nmodels && rc == 0; mi++) {
                rc = slfm_motion_correct(nets[mi], input, nviews, mh, mh, work, rmap);
                if (rc == 0)
                    rc = view_quality(res.static_clean, work, nviews, mh, mh, off, a, b, &q);
                if (rc == 0) {
                    sum[c][N_R + 1 + mi].psnr += q.psnr / samples;
                    sum[c][N_R + 1 + mi].msssim += q.msssim / samples;
                    double rs = 0;
                    for (size_t i = 0; i < n; i++)
                        rs += rmap[i];
                    mean_r[c][mi] += rs / (double)n / samples;
                    if (used < (int)sizeof line)
                        used += snprintf(line + used, sizeof line - (size_t)used, ", %s %.2f", labels[mi], q.psnr);
                }
            }
            if (rc == 0)
                fprintf(stderr, "slfm eval-motion: sample %d (%s) %s: PSNR %s (%.0f s)\n", s + 1,
                        slfm_sample_kind_name(so.sample.kind), cond_names[c], line, cli_now_s() - t0);
            motion_sim_result_free(&res);
        }
    if (rc != 0)
        rc = cli_fail("eval-motion", NULL);
    if (rc == 0) {
        printf("Motion correction on simulated %s (%d views of %dx%d, %d sample(s) per condition, seeds %d.., "
               "%.0f photons; rigid %.1f px, non-rigid %.1f px peak, volume pixels of %.4f um)\n",
               preset, nviews, mh, mh, samples, seed, photons, rigid, nonrigid, slfm_optics_volume_pixel_um(&o));
        printf("views against the same samples held still, noise-free; classic TW at its best global r (sweep 0..1 by 0.1)\n\n");
        for (int mi = 0; mi < ntwnet; mi++)
            printf("TW-Net model %d: %s\n", mi + 1, model_names[mi]);
        if (adaptive)
            printf("adaptive: TW with r per pixel estimated from the view (recon/motion_adaptive.h): window %d, kappa %s, "
                   "smooth %d\n", ap.window, adaptive_kappas ? adaptive_kappas : "2.5", ap.smooth);
        if (compensate)
            printf("compens.: compensation alone, X1 - c with no fusion (recon/motion_compensated.h): window %d, "
                   "kappa %g\n", ap.window, (double)SLFM_MOTION_COMPENSATE_KAPPA);
        if (twnet_flow)
            printf("TW-Net<k>+F: model k fusing the flow-compensated view (recon/motion_flow.h) with the X_t\n");
        if (flow)
            printf("flow: flow compensation alone, no fusion (recon/motion_flow.h)\n");
        if (flow || twnet_flow)
            printf("flow parameters: window %d, gate %g, lambda %g, %d iterations\n", fp.window, (double)fp.gate,
                   (double)fp.lambda, fp.iterations);
        printf("\n%-10s | %-7s %-13s", "condition", "", "");
        for (int mi = 0; mi < nmodels; mi++)
            printf(" %-8s", "");
        printf("\n");
        json_t *jr = json_array();
        for (int metric = 0; metric < 2; metric++) {
            printf("%-10s | %7s %13s", metric ? "MS-SSIM" : "PSNR (dB)", "none", "TW (best r)");
            for (int mi = 0; mi < nmodels; mi++)
                printf(" %8s", labels[mi]);
            printf("\n");
            for (int c = 0; c < N_COND; c++) {
                int best = 0;
                for (int k = 1; k < N_R; k++)
                    if (sum[c][1 + k].psnr > sum[c][1 + best].psnr)
                        best = k;
                const quality *none = &sum[c][0], *twq = &sum[c][1 + best];
                if (metric == 0)
                    printf("%-10s | %7.2f %7.2f r=%.1f", cond_names[c], none->psnr, twq->psnr, best / (double)(N_R - 1));
                else
                    printf("%-10s | %7.4f %7.4f r=%.1f", cond_names[c], none->msssim, twq->msssim, best / (double)(N_R - 1));
                for (int mi = 0; mi < nmodels; mi++)
                    printf(metric == 0 ? " %8.2f" : " %8.4f",
                           metric == 0 ? sum[c][N_R + 1 + mi].psnr : sum[c][N_R + 1 + mi].msssim);
                printf("\n");
                if (metric == 1)
                    continue;
                json_t *row = json_pack("{s:s, s:f, s:f, s:f, s:f, s:f}", "condition", cond_names[c], "psnr_none",
                                        none->psnr, "msssim_none", none->msssim, "psnr_tw_best", twq->psnr,
                                        "msssim_tw_best", twq->msssim, "best_r", best / (double)(N_R - 1));
                json_t *sweep = json_array();
                for (int k = 0; k < N_R; k++)
                    json_array_append_new(sweep, json_pack("{s:f, s:f, s:f}", "r", k / (double)(N_R - 1), "psnr",
                                                           sum[c][1 + k].psnr, "msssim", sum[c][1 + k].msssim));
                json_object_set_new(row, "tw_sweep", sweep);
                json_t *jm = json_array();
                for (int mi = 0; mi < nmodels; mi++)
                    json_array_append_new(jm, json_pack("{s:s, s:s, s:f, s:f, s:f}", "model", model_names[mi], "label",
                                                        labels[mi], "psnr",
                                                        sum[c][N_R + 1 + mi].psnr, "msssim",
                                                        sum[c][N_R + 1 + mi].msssim, "mean_r", mean_r[c][mi]));
                json_object_set_new(row, "twnet", jm);
                json_array_append_new(jr, row);
            }
        }
        if (nmodels) {
            printf("mean r per pixel (%s%s%s%s):", adaptive ? "TW-Net models, then adaptive" : "TW-Net models",
                   compensate ? ", then compensate" : "", twnet_flow ? ", then the models with flow" : "",
                   flow ? ", then flow" : "");
            for (int c = 0; c < N_COND; c++) {
                printf("  %s", cond_names[c]);
                for (int mi = 0; mi < nmodels; mi++)
                    printf(" %.3f", mean_r[c][mi]);
            }
            printf("\n");
        }
        /* The view-level simulator's OTF cache is released before the volume level builds its own. */
        motion_sim_free(ms);
        ms = NULL;
        json_t *jv = NULL;
        if (volume_model) {
            eval_volumes_options vo = {.serenet_path = volume_model, .lenslets = volume_lenslets, .samples = samples,
                                       .seed = seed, .photons = photons, .rigid_px = rigid, .nonrigid_px = nonrigid,
                                       .classic = tw, .nets = nets, .model_names = (const char *const *)model_names,
                                       .labels = label_ptr,
                                       .nmodels = nmodels, .depth_margin = depth_margin};
            if (eval_motion_volumes(&o, psf, &vo, stdout, &jv) != 0)
                rc = cli_fail("eval-motion", NULL);
        } else {
            printf("\nvolume-level: not measured (--volume-model M reconstructs every condition with SeReNet)\n");
        }
        printf("wall time %.0f s\n", cli_now_s() - t0);
        if (json_path && rc == 0) {
            json_t *root = json_pack("{s:s, s:i, s:i, s:i, s:i, s:f, s:f, s:f, s:o}", "preset", preset, "views",
                                     nviews, "size", mh, "samples", samples, "seed", seed, "photons", photons,
                                     "rigid_px", rigid, "nonrigid_px", nonrigid, "results", jr);
            if (model)
                json_object_set_new(root, "model", json_string(model));
            if (flow || twnet_flow)
                json_object_set_new(root, "flow", slfm_tw_flow_params_to_json(&fp));
            if (jv)
                json_object_set_new(root, "volumes", jv);
            jv = NULL;
            char *text = slfm_json_dump(root);
            json_decref(root);
            if (!text || slfm_write_file_atomic(json_path, text, strlen(text)) != 0)
                rc = cli_fail("eval-motion", json_path);
            free(text);
        } else {
            json_decref(jr);
            json_decref(jv);
        }
    }
    for (int k = 0; k < N_R; k++)
        slfm_motion_corrector_free(tw[k]);
    for (int mi = 0; mi < nmodels; mi++)
        slfm_motion_corrector_free(nets[mi]);
    motion_sim_free(ms);
    slfm_psf_free(psf);
    free(work);
    free(rmap);
    free(a);
    free(b);
    return rc;
}
