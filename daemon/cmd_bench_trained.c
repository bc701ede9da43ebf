/* slfm bench trained: the shipped SeReNet (and optionally F-SeReNet) against Richardson-Lucy with 1, 3
 * and 10 iterations on held-out simulated data: beads, bubbles and tubes (seeds never used in training)
 * at several photon levels. For every case: MS-SSIM and PSNR against the ground truth (after the
 * least-squares intensity scale s* = <gt, x> / <x, x>, data range max(gt), as RL's quality runs do),
 * wall time, and for beads the median lateral / axial FWHM. All methods run in the same process on the
 * same measurement; the speed ratio RL-10 / SeReNet is measured there too.
 *
 * The measurement: the sample (sim/sample.h) on the 63x-1.4 volume grid, projected through the 49 views
 * (recon/projector.h), its 99.9th-percentile clean value mapped to P photons, Poisson shot noise plus
 * N(100, 2^2) ADU read noise, rounded and clipped to 16 bits (sim/train_source.h without the training
 * augmentation). */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/fserenet.h"
#include "recon/metrics.h"
#include "recon/ome_tiff.h"
#include "recon/psf.h"
#include "recon/rl.h"
#include "recon/serenet.h"
#include "sim/train_source.h"

#include <jansson.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { MAX_LEVELS = 8, MAX_KINDS = 4, MAX_METHODS = 8 };

typedef struct {
    const char *name;
    double ms_ssim, psnr, seconds;
    double corr; /* Pearson correlation with the truth over all voxels (0 for a constant volume) */
    double fwhm_lat, fwhm_ax;
    int beads;
} method_result;

typedef struct {
    const float *gt;
    int d, h, w;
    float *scaled;
    bool beads;
    double voxel_xy_um, voxel_z_um; /* for the bead fits */
    const char *save_dir;           /* --save: each scored volume, after the intensity scale, as a TIFF */
    char case_tag[64];              /* "<sample>-<photons>" of the current case */
} scorer;

/* Each scored volume (after its intensity scale) and the truth, as DIR/<case>-<name>.tif. */
static int save_volume(const scorer *sc, const float *v, const char *name)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/%s-%s.tif", sc->save_dir, sc->case_tag, name);
    slfm_volume_write_options wo = {.voxel_um = {sc->voxel_xy_um, sc->voxel_xy_um, sc->voxel_z_um}, .name = name};
    return slfm_volume_write(path, v, sc->d, sc->h, sc->w, &wo);
}

static int score(scorer *sc, const float *x, const char *method, method_result *r)
{
    slfm_scaled_quality q;
    if (slfm_quality_scaled(sc->gt, x, sc->d, sc->h, sc->w, sc->scaled, &q) != 0)
        return -1;
    r->ms_ssim = q.ms_ssim;
    r->psnr = q.psnr;
    r->corr = q.corr;
    if (sc->save_dir && save_volume(sc, sc->scaled, method) != 0)
        return -1;
    r->fwhm_lat = r->fwhm_ax = 0;
    r->beads = 0;
    if (sc->beads) {
        slfm_bead_options bo = {.voxel_um = {sc->voxel_xy_um, sc->voxel_xy_um, sc->voxel_z_um}};
        slfm_bead_result br;
        if (slfm_bead_fwhm(x, sc->d, sc->h, sc->w, &bo, &br) == 0) {
            r->fwhm_lat = br.fwhm_lateral_um;
            r->fwhm_ax = br.fwhm_axial_um;
            r->beads = br.beads_used;
            slfm_bead_result_free(&br);
        }
    }
    return 0;
}

typedef struct {
    float *vol[11];
    double seconds[11];
    const slfm_rl *rl;
    int d, h, w;
} rl_capture;

static int on_rl_iteration(void *ctx, const slfm_rl *rl, int iteration)
{
    rl_capture *c = ctx;
    (void)rl;
    if (iteration == 1 || iteration == 3 || iteration == 10)
        slfm_rl_current_volume(rl, c->vol[iteration]);
    return 0;
}

static int parse_doubles(const char *s, double *out, int max)
{
    int n = 0;
    for (char *end; *s && n < max; s = *end ? end + 1 : end) {
        out[n++] = strtod(s, &end);
        if (end == s || !(out[n - 1] > 0))
            return -1;
    }
    return n;
}

int cmd_bench_trained(int argc, char **argv)
{
    const char *model = NULL, *fmodel = NULL, *psf_path = NULL, *samples = "beads,bubbles,tubes", *photons = "20,200,2000";
    const char *json_out = NULL, *save_dir = NULL;
    int size = 48, seed = 700000000, threads = 0, depth_margin = SLFM_SERENET_DEPTH_MARGIN_DEFAULT;
    double overhang = 0;
    bool bf16 = false;
    cli_option options[] = {
        {"bf16", 0, CLI_FLAG, &bf16, "also SeReNet with bfloat16 convolutions (serenet-bf16)", false},
        {"model", 0, CLI_STRING, &model, "SeReNet model (models/serenet-63x-1.4.safetensors)", false},
        {"fserenet", 0, CLI_STRING, &fmodel, "also an F-SeReNet model (models/fserenet-63x-1.4.safetensors)", false},
        {"psf", 0, CLI_STRING, &psf_path, "the 49-view PSF the model was trained with (slfm psf --preset 63x-1.4)", false},
        {"samples", 0, CLI_STRING, &samples, "comma-separated sample kinds (beads,bubbles,tubes)", false},
        {"photons", 0, CLI_STRING, &photons, "comma-separated peak photon levels (20,200,2000)", false},
        {"size", 0, CLI_INT, &size, "measurement pixels per side (48: a 208 x 208 x 101 volume)", false},
        {"seed", 0, CLI_INT, &seed, "first held-out sample seed (700000000; training uses ~1e6)", false},
        {"depth-overhang", 0, CLI_DOUBLE, &overhang, "um: samples also hold objects centred up to this far beyond the "
                                                    "depth range's ends (sim/sample.h; default 0)", false},
        {"depth-margin", 0, CLI_INT, &depth_margin, "SeReNet also runs over N planes beyond each end of the depth "
                                                   "range, cropped from its volume (recon/serenet.h; default 6)", false},
        {"threads", 't', CLI_INT, &threads, "threads (0: all cores)", false},
        {"json", 0, CLI_STRING, &json_out, "also write the results as JSON", false},
        {"save", 0, CLI_STRING, &save_dir, "also write every case's volumes (the truth, and each method's after its "
                                           "intensity scale) as DIR/SAMPLE-PHOTONS-METHOD.tif", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "bench trained",
                     .usage = "--model M.safetensors --psf psf.tif [--fserenet F.safetensors] [--samples beads,bubbles,tubes] "
                              "[--photons 20,200,2000] [--size N] [--bf16]",
                     .options = options};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!model || !psf_path) {
        fprintf(stderr, "slfm bench trained: need --model and --psf\nusage: slfm bench trained %s\n", spec.usage);
        return 2;
    }
    if (bf16 && !slfm_conv_bf16_available()) {
        fprintf(stderr, "slfm bench trained: --bf16: this CPU has no AVX-512 BF16\n");
        return 2;
    }
    if (!(overhang >= 0 && overhang <= 1000)) {
        fprintf(stderr, "slfm bench trained: --depth-overhang %g: must be in [0, 1000] um\n", overhang);
        return 2;
    }
    if (depth_margin < 0 || depth_margin > 1000) {
        fprintf(stderr, "slfm bench trained: --depth-margin %d: must be in [0, 1000] planes\n", depth_margin);
        return 2;
    }
    if (threads > 0)
        omp_set_num_threads(threads);
    slfm_serenet_options sopt;
    slfm_serenet_options_default(&sopt);
    sopt.depth_margin = depth_margin;
    double levels[MAX_LEVELS];
    const int nlevels = parse_doubles(photons, levels, MAX_LEVELS);
    if (nlevels < 1) {
        fprintf(stderr, "slfm bench trained: --photons '%s': comma-separated positive numbers\n", photons);
        return 2;
    }
    slfm_sample_kind kinds[MAX_KINDS];
    int nkinds = 0;
    char kbuf[256];
    snprintf(kbuf, sizeof kbuf, "%s", samples);
    for (char *tok = strtok(kbuf, ","); tok && nkinds < MAX_KINDS; tok = strtok(NULL, ","))
        if (slfm_sample_kind_parse(tok, &kinds[nkinds++]) != 0)
            return cli_fail("bench trained", "--samples");

    /* Everything the cleanup at the end frees, so that every failure can jump there. */
    slfm_psf *psf = NULL;
    slfm_serenet net, net_bf16; /* the same weights; two nets, so each keeps its own pass buffers */
    slfm_fserenet fnet;
    memset(&net, 0, sizeof net);
    memset(&net_bf16, 0, sizeof net_bf16);
    memset(&fnet, 0, sizeof fnet);
    float *shift = NULL, *meas = NULL, *input = NULL, *gt = NULL, *rlvol = NULL, *vol = NULL;
    slfm_projector *proj = NULL;
    slfm_rl *rl = NULL;
    slfm_sim_train_source *src = NULL;
    json_t *all = NULL;
    rl_capture cap;
    memset(&cap, 0, sizeof cap);
    scorer sc;
    memset(&sc, 0, sizeof sc);
    int exit_code = 1;
    const double t_load = cli_now_s();
    if (slfm_psf_load(psf_path, &psf) != 0 || slfm_serenet_load(model, &net) != 0)
        goto fail;
    /* bf16's kernels packed here, outside every timing. */
    if (bf16 && (slfm_serenet_load(model, &net_bf16) != 0 || slfm_serenet_set_bf16(&net_bf16, true) != 0))
        goto fail;
    if (!net.trained)
        fprintf(stderr, "slfm bench trained: warning: %s is not marked trained\n", model);
    if (fmodel && slfm_fserenet_load(fmodel, &fnet) != 0)
        goto fail;
    if (fmodel && fnet.base.nviews != psf->nviews) {
        slfm_fail("%s: %d views, the PSF %d", fmodel, fnet.base.nviews, psf->nviews);
        goto fail;
    }
    if (net.nviews != psf->nviews) {
        slfm_fail("%s: %d views, the PSF %d", model, net.nviews, psf->nviews);
        goto fail;
    }
    if (size < 1 || size % psf->optics.scan != 0) {
        fprintf(stderr, "slfm bench trained: --size %d: must be a positive multiple of the scan (%d)\n", size,
                psf->optics.scan);
        exit_code = 2;
        goto done;
    }
    const int D = psf->ndepths, S = (int)nearbyint((double)size * psf->optics.nnum / psf->optics.scan), V = psf->nviews;
    fprintf(stderr, "slfm bench trained: PSF and models loaded in %.1f s; %d x %d x %d volumes, %d views of %d x %d\n",
            cli_now_s() - t_load, D, S, S, V, size, size);
    shift = malloc(sizeof(float) * (size_t)V * D * 2);
    if (!shift) {
        slfm_fail("out of memory");
        goto fail;
    }
    for (size_t i = 0; i < (size_t)V * D * 2; i++)
        shift[i] = psf->centroid[i] * (float)psf->optics.scan / (float)psf->optics.nnum;
    /* The held-out measurement must be the same bytes in every process: with measured plans its last bits
     * vary, the Poisson draws then diverge, and RL-1's mean over the 9 cases at 18^2 moved by 0.0013. So the
     * data projector plans by estimate; RL keeps measured plans, whose times it reports. */
    slfm_projector_options po = {.depth_count = D, .height = S, .width = S, .mheight = size, .mwidth = size,
                                 .otf_cache_bytes = (size_t)1 << 30, .plan_by_estimate = 1};
    if (slfm_projector_create(psf, &po, &proj) != 0)
        goto fail;
    slfm_rl_options ro;
    slfm_rl_options_default(&ro);
    ro.iterations = 10;
    ro.mheight = ro.mwidth = size;
    ro.background = 100;
    cap.d = D, cap.h = S, cap.w = S;
    const size_t nvol = (size_t)D * S * S, nmeas = (size_t)V * size * size;
    for (int k = 0; k < 11; k++)
        cap.vol[k] = (k == 1 || k == 3 || k == 10) ? malloc(sizeof(float) * nvol) : NULL;
    ro.on_iteration = on_rl_iteration;
    ro.on_iteration_ctx = &cap;
    if (slfm_rl_create(psf, &ro, &rl) != 0)
        goto fail;
    meas = malloc(sizeof(float) * nmeas), input = malloc(sizeof(float) * nmeas);
    gt = malloc(sizeof(float) * nvol), rlvol = malloc(sizeof(float) * nvol);
    sc = (scorer){.gt = gt, .d = D, .h = S, .w = S, .scaled = malloc(sizeof(float) * nvol),
                  .voxel_xy_um = slfm_optics_volume_pixel_um(&psf->optics), .voxel_z_um = psf->optics.z_step_um, .save_dir = save_dir};
    if (save_dir && slfm_mkdir_p(save_dir) != 0)
        goto fail;
    all = json_array();
    if (!meas || !input || !gt || !rlvol || !sc.scaled || !all || !cap.vol[1] || !cap.vol[3] || !cap.vol[10]) {
        slfm_fail("out of memory for %d x %d x %d volumes", D, S, S);
        goto fail;
    }
    double sum_ms[MAX_METHODS] = {0}, sum_t[MAX_METHODS] = {0};
    double level_ms[MAX_LEVELS][MAX_METHODS] = {{0}};
    /* The ground truth itself is scored for beads: the FWHM floor of the 100 nm beads on this grid. */
    /* "empty" is the all-zero volume: the floor a reconstruction must beat on these mostly-empty samples. */
    const char *names[MAX_METHODS] = {"serenet", "rl-1", "rl-3", "rl-10", "fserenet", "truth", "empty", "serenet-bf16"};
    const int truth = 5, empty = 6, sbf16 = 7;
    /* The reconstructions scored and averaged (truth is only scored, for the beads' FWHM floor). */
    bool method_on[MAX_METHODS] = {true, true, true, true, fmodel != NULL, false, true, bf16};
    /* Printed in this order: serenet-bf16 beside serenet. */
    const int order[MAX_METHODS] = {0, sbf16, 1, 2, 3, 4, truth, empty};
    double sum_corr[MAX_METHODS] = {0};
    int ncases = 0;
    printf("| sample | photons | method | MS-SSIM | PSNR dB | r | seconds | bead FWHM lat / ax um |\n");
    printf("|---|---|---|---|---|---|---|---|\n");
    for (int ki = 0; ki < nkinds; ki++) {
        slfm_sim_train_options so;
        slfm_sim_train_options_default(&so);
        so.kind = kinds[ki];
        so.bead_radius_um = 0.05; /* 100 nm beads, as the paper's resolution measurements */
        so.count = 1;
        so.size = S;
        so.seed = (uint64_t)seed + (uint64_t)ki;
        so.input_noise_sigma = 0;
        so.depth_overhang_um = overhang;
        if (slfm_sim_train_source_create(&so, psf, proj, size, &src) != 0)
            goto fail;
        sc.beads = kinds[ki] == SLFM_SAMPLE_BEADS;
        for (int li = 0; li < nlevels; li++) {
            slfm_sim_train_set_photons(src, levels[li], levels[li], 1, 1);
            snprintf(sc.case_tag, sizeof sc.case_tag, "%s-%g", slfm_sample_kind_name(kinds[ki]), levels[li]);
            slfm_rng r;
            slfm_rng_seed(&r, (uint64_t)seed * 31 + (uint64_t)ki * 7 + (uint64_t)li);
            if (slfm_sim_train_next(src, &r, input, meas, NULL, gt) != 0)
                goto fail;
            if (save_dir && save_volume(&sc, gt, "truth") != 0)
                goto fail;
            method_result res[MAX_METHODS];
            memset(res, 0, sizeof res);
            int oh, ow;
            if (ki == 0 && li == 0) {
                /* Untimed warm-up on the first case, so every timing is the per-volume time of a series: RL's
                 * first run computes and keeps its sensitivities and touches its OTFs for the first time
                 * (several seconds at 48^2 views), SeReNet's first call allocates the buffers it keeps. */
                const double tw = cli_now_s();
                if (slfm_rl_run(rl, meas, NULL, rlvol, false, NULL, NULL) != 0 ||
                    slfm_serenet_reconstruct(&net, meas, size, size, shift, D, &sopt, NULL, &vol, &oh, &ow) != 0)
                    goto fail;
                free(vol);
                vol = NULL;
                if (bf16) {
                    if (slfm_serenet_reconstruct(&net_bf16, meas, size, size, shift, D, &sopt, NULL, &vol, &oh, &ow) != 0)
                        goto fail;
                    free(vol);
                    vol = NULL;
                }
                fprintf(stderr, "slfm bench trained: warm-up (RL and SeReNet once on the first case, untimed): %.2f s\n",
                        cli_now_s() - tw);
            }
            /* SeReNet (the reference scaling: raw counts in, clamped x100 out). */
            double t0 = cli_now_s();
            if (slfm_serenet_reconstruct(&net, meas, size, size, shift, D, &sopt, NULL, &vol, &oh, &ow) != 0)
                goto fail;
            res[0].seconds = cli_now_s() - t0;
            if (score(&sc, vol, names[0], &res[0]) != 0)
                goto fail;
            free(vol);
            vol = NULL;
            if (bf16) {
                /* The same network with bfloat16 convolutions. */
                t0 = cli_now_s();
                if (slfm_serenet_reconstruct(&net_bf16, meas, size, size, shift, D, &sopt, NULL, &vol, &oh, &ow) != 0)
                    goto fail;
                res[sbf16].seconds = cli_now_s() - t0;
                if (score(&sc, vol, names[sbf16], &res[sbf16]) != 0)
                    goto fail;
                free(vol);
                vol = NULL;
            }
            /* RL: one 10-iteration run, volumes captured after 1, 3 and 10 (capturing is not timed). */
            slfm_rl_report rep;
            if (slfm_rl_run(rl, meas, NULL, rlvol, false, NULL, &rep) != 0)
                goto fail;
            const int its[3] = {1, 3, 10};
            for (int j = 0; j < 3; j++) {
                res[1 + j].seconds = rep.seconds[its[j] - 1];
                if (score(&sc, cap.vol[its[j]], names[1 + j], &res[1 + j]) != 0)
                    goto fail;
            }
            if (fmodel) {
                t0 = cli_now_s();
                if (slfm_fserenet_reconstruct(&fnet, meas, size, size, shift, D, depth_margin, &vol, &oh, &ow) != 0)
                    goto fail;
                res[4].seconds = cli_now_s() - t0;
                if (score(&sc, vol, names[4], &res[4]) != 0)
                    goto fail;
                free(vol);
            vol = NULL;
            }
            if (sc.beads && score(&sc, gt, names[truth], &res[truth]) != 0)
                goto fail;
            memset(rlvol, 0, sizeof(float) * nvol);
            if (score(&sc, rlvol, names[empty], &res[empty]) != 0)
                goto fail;
            for (int oi = 0; oi < MAX_METHODS; oi++) {
                const int m = order[oi];
                if (!method_on[m] && !(m == truth && sc.beads))
                    continue;
                res[m].name = names[m];
                char fw[64] = "";
                if (sc.beads)
                    snprintf(fw, sizeof fw, "%.3f / %.3f (%d)", res[m].fwhm_lat, res[m].fwhm_ax, res[m].beads);
                printf("| %s | %g | %s | %.4f | %.2f | %.3f | %.2f | %s |\n", slfm_sample_kind_name(kinds[ki]),
                       levels[li], names[m], res[m].ms_ssim, res[m].psnr, res[m].corr, res[m].seconds, fw);
                json_t *o = json_object();
                json_object_set_new(o, "sample", json_string(slfm_sample_kind_name(kinds[ki])));
                json_object_set_new(o, "photons", json_real(levels[li]));
                json_object_set_new(o, "method", json_string(names[m]));
                json_object_set_new(o, "ms_ssim", json_real(res[m].ms_ssim));
                json_object_set_new(o, "psnr_db", json_real(res[m].psnr));
                json_object_set_new(o, "correlation", json_real(res[m].corr));
                json_object_set_new(o, "seconds", json_real(res[m].seconds));
                if (sc.beads) {
                    json_object_set_new(o, "fwhm_lateral_um", json_real(res[m].fwhm_lat));
                    json_object_set_new(o, "fwhm_axial_um", json_real(res[m].fwhm_ax));
                    json_object_set_new(o, "beads", json_integer(res[m].beads));
                }
                json_array_append_new(all, o);
                if (method_on[m]) {
                    sum_corr[m] += res[m].corr;
                    sum_ms[m] += res[m].ms_ssim;
                    sum_t[m] += res[m].seconds;
                    level_ms[li][m] += res[m].ms_ssim;
                }
            }
            fflush(stdout);
            ncases++;
        }
        slfm_sim_train_source_free(src);
        src = NULL;
    }
    /* The targets. */
    printf("\nmean over %d cases:", ncases);
    for (int oi = 0; oi < MAX_METHODS; oi++) {
        const int m = order[oi];
        if (method_on[m] && m != empty)
            printf(" %s MS-SSIM %.4f r %.3f (%.2f s)", names[m], sum_ms[m] / ncases, sum_corr[m] / ncases,
                   sum_t[m] / ncases);
    }
    printf("; the all-zero volume scores MS-SSIM %.4f\n", sum_ms[empty] / ncases);
    bool ge_rl1 = true;
    for (int li = 0; li < nlevels; li++) {
        const bool ok = level_ms[li][0] >= level_ms[li][1];
        ge_rl1 &= ok;
        printf("photons %g: SeReNet mean MS-SSIM %.4f vs RL-1 %.4f (%s)\n", levels[li], level_ms[li][0] / nkinds,
               level_ms[li][1] / nkinds, ok ? ">=" : "below");
    }
    const double gap = (sum_ms[3] - sum_ms[0]) / ncases, speed = sum_t[3] / sum_t[0];
    printf("target SeReNet >= RL-1 at every photon level: %s\n", ge_rl1 ? "met" : "missed");
    printf("target within 0.05 MS-SSIM of RL-10 on average: RL-10 - SeReNet = %.4f (%s)\n", gap, gap <= 0.05 ? "met" : "missed");
    printf("target >= 50x faster than RL-10: %.1fx (%s; same process, same inputs)\n", speed, speed >= 50 ? "met" : "missed");
    double speed_bf16 = 0, gap_bf16 = 0;
    bool ge_rl1_bf16 = true;
    if (bf16) {
        speed_bf16 = sum_t[3] / sum_t[sbf16];
        gap_bf16 = (sum_ms[3] - sum_ms[sbf16]) / ncases;
        for (int li = 0; li < nlevels; li++)
            ge_rl1_bf16 &= level_ms[li][sbf16] >= level_ms[li][1];
        printf("serenet-bf16: >= RL-1 at every photon level %s; RL-10 - serenet-bf16 = %.4f (%s); %.1fx faster than "
               "RL-10 (%s); mean |MS-SSIM bf16 - float32| %.5f\n",
               ge_rl1_bf16 ? "met" : "missed", gap_bf16, gap_bf16 <= 0.05 ? "met" : "missed", speed_bf16,
               speed_bf16 >= 50 ? "met" : "missed", fabs(sum_ms[sbf16] - sum_ms[0]) / ncases);
    }
    exit_code = 0;
    if (json_out) {
        json_t *root = json_object();
        json_object_set_new(root, "model", json_string(model));
        json_object_set_new(root, "size", json_integer(size));
        json_object_set_new(root, "seed", json_integer(seed));
        json_object_set_new(root, "depth_overhang_um", json_real(overhang));
        json_object_set_new(root, "depth_margin", json_integer(depth_margin));
        json_object_set_new(root, "cases", json_integer(ncases));
        json_object_set_new(root, "results", all);
        all = NULL;
        json_t *means = json_object(), *lv = json_array();
        for (int m = 0; m < MAX_METHODS; m++) {
            if (!method_on[m] || m == empty)
                continue;
            json_t *o = json_object();
            json_object_set_new(o, "ms_ssim", json_real(sum_ms[m] / ncases));
            json_object_set_new(o, "correlation", json_real(sum_corr[m] / ncases));
            json_object_set_new(o, "seconds", json_real(sum_t[m] / ncases));
            json_object_set_new(means, names[m], o);
        }
        json_t *eo = json_object();
        json_object_set_new(eo, "ms_ssim", json_real(sum_ms[empty] / ncases));
        json_object_set_new(means, names[empty], eo);
        for (int li = 0; li < nlevels; li++) {
            json_t *o = json_object();
            json_object_set_new(o, "photons", json_real(levels[li]));
            for (int m = 0; m < MAX_METHODS; m++)
                if (method_on[m] && m != empty)
                    json_object_set_new(o, names[m], json_real(level_ms[li][m] / nkinds));
            json_array_append_new(lv, o);
        }
        json_object_set_new(root, "mean", means);
        json_object_set_new(root, "levels", lv);
        json_object_set_new(root, "speed_rl10_over_serenet", json_real(speed));
        json_object_set_new(root, "ms_ssim_gap_rl10_minus_serenet", json_real(gap));
        json_t *targets = json_object();
        json_object_set_new(targets, "serenet_ge_rl1_every_level", json_boolean(ge_rl1));
        json_object_set_new(targets, "within_0.05_of_rl10", json_boolean(gap <= 0.05));
        json_object_set_new(targets, "50x_faster_than_rl10", json_boolean(speed >= 50));
        if (bf16) {
            json_object_set_new(root, "speed_rl10_over_serenet_bf16", json_real(speed_bf16));
            json_object_set_new(root, "ms_ssim_gap_rl10_minus_serenet_bf16", json_real(gap_bf16));
            json_object_set_new(targets, "bf16_ge_rl1_every_level", json_boolean(ge_rl1_bf16));
            json_object_set_new(targets, "bf16_within_0.05_of_rl10", json_boolean(gap_bf16 <= 0.05));
            json_object_set_new(targets, "bf16_50x_faster_than_rl10", json_boolean(speed_bf16 >= 50));
        }
        json_object_set_new(root, "targets", targets);
        char *text = json_dumps(root, JSON_INDENT(1) | JSON_REAL_PRECISION(6));
        json_decref(root);
        if (!text || slfm_write_file_atomic(json_out, text, strlen(text)) != 0) {
            if (!text)
                slfm_fail("%s: out of memory", json_out);
            cli_fail("bench trained", NULL);
            exit_code = 1;
        }
        free(text);
    }
    goto done;
fail:
    cli_fail("bench trained", NULL);
    exit_code = 1;
done:
    json_decref(all);
    free(vol);
    slfm_sim_train_source_free(src);
    for (int k = 0; k < 11; k++)
        free(cap.vol[k]);
    free(meas);
    free(input);
    free(gt);
    free(rlvol);
    free(sc.scaled);
    free(shift);
    slfm_rl_free(rl);
    slfm_projector_free(proj);
    slfm_serenet_free(&net);
    slfm_serenet_free(&net_bf16);
    if (fmodel)
        slfm_fserenet_free(&fnet);
    slfm_psf_free(psf);
    return exit_code;
}
