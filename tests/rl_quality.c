/* rl_quality: how good Richardson-Lucy is on a simulated acquisition (slfm sim's gt.tif and views.tif):
 * MS-SSIM and PSNR against the ground truth after chosen iterations, with the wall time (setup and
 * preDAO included), bead FWHM of the final volume beside the diffraction limits, and, given the PSF the
 * data were made with (an aberrated one), how well DAO's maps and preDAO's shifts match the true
 * per-view shifts. One line of JSON per reported iteration and one summary line.
 *
 * Conventions. The reconstruction is in measurement units and the ground truth in the simulator's, so
 * MS-SSIM and PSNR are taken after the least-squares scale s* = <gt, x> / <x, x> (data range max(gt)):
 * they measure structure, not the photon scale. The true shift of view a is the depth average of its
 * aberrated PSF's centroid minus the aberration-free one's, in measurement samples, with the centre
 * view's shift and the defocus component removed like the estimators do; DAO maps are averaged over
 * tiles (and added to preDAO's when both run: DAO then measures what preDAO left). Correlation is
 * Pearson's over the (dy, dx) pairs of the used views. MS-SSIM is also given after a rigid translation of
 * the volume onto the truth (daemon/rl_assess.h).
 *
 * usage: rl_quality --psf ideal.tif --views views.tif --gt gt.tif [--iters 10] [--at 1,3,10] [--dao]
 *        [--predao] [--psf-true aberrated.tif] [--beads] [--variant sequential|simultaneous|standard]
 *        [--threads T] [--label NAME]
 */
#include "daemon/rl_assess.h"
#include "daemon/views_input.h"
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/predao.h"
#include "recon/psf.h"
#include "recon/rl.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

static double now(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

typedef struct {
    const float *gt;
    int d, h, w;
    float *vol, *scaled, *reg;
    int at[32], nat;
    double t0, excluded, predao_s;
    const char *label;
    double last_ms_ssim, last_ms_ssim_reg;
} ctx;

static int hook(void *vctx, const slfm_rl *rl, int iteration)
{
    ctx *c = vctx;
    const double t = now();
    bool report = false;
    for (int i = 0; i < c->nat; i++)
        report |= c->at[i] == iteration;
    if (report) {
        slfm_rl_current_volume(rl, c->vol);
        double ms = 0, psnr = 0;
        if (rl_assess_score(c->gt, c->vol, c->d, c->h, c->w, c->scaled, &ms, &psnr) != 0) {
            fprintf(stderr, "rl_quality: %s\n", slfm_error());
            return 1;
        }
        double shift[3], ms_reg = 0, psnr_reg = 0;
        if (rl_assess_register(c->gt, c->vol, c->d, c->h, c->w, c->reg, shift) != 0 ||
            rl_assess_score(c->gt, c->reg, c->d, c->h, c->w, c->scaled, &ms_reg, &psnr_reg) != 0) {
            fprintf(stderr, "rl_quality: %s\n", slfm_error());
            return 1;
        }
        c->last_ms_ssim = ms;
        c->last_ms_ssim_reg = ms_reg;
        printf("{\"label\":\"%s\",\"iteration\":%d,\"seconds\":%.3f,\"ms_ssim\":%.4f,\"psnr\":%.2f,"
               "\"ms_ssim_registered\":%.4f,\"registration_shift\":[%.2f,%.2f,%.2f]}\n",
               c->label, iteration, t - c->t0 - c->excluded, ms, psnr, ms_reg, shift[0], shift[1], shift[2]);
        fflush(stdout);
    }
    c->excluded += now() - t;
    return 0;
}

static int parse_list(const char *s, int *v, int max)
{
    int n = 0;
    while (*s && n < max) {
        char *end;
        v[n++] = (int)strtol(s, &end, 10);
        if (end == s)
            return -1;
        s = *end == ',' ? end + 1 : end;
    }
    return n;
}

int main(int argc, char **argv)
{
    const char *psf_path = NULL, *views_path = NULL, *gt_path = NULL, *true_path = NULL, *label = "rl",
               *variant = "sequential", *at = "1,3,10";
    int iters = 10, threads = 0;
    double pw = -1, dw = -1;
    bool dao = false, predao = false, beads = false, mean_ref = false;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i], *v = i + 1 < argc ? argv[i + 1] : NULL;
        if (strcmp(a, "--psf") == 0 && v)
            psf_path = argv[++i];
        else if (strcmp(a, "--views") == 0 && v)
            views_path = argv[++i];
        else if (strcmp(a, "--gt") == 0 && v)
            gt_path = argv[++i];
        else if (strcmp(a, "--psf-true") == 0 && v)
            true_path = argv[++i];
        else if (strcmp(a, "--label") == 0 && v)
            label = argv[++i];
        else if (strcmp(a, "--variant") == 0 && v)
            variant = argv[++i];
        else if (strcmp(a, "--at") == 0 && v)
            at = argv[++i];
        else if (strcmp(a, "--iters") == 0 && v)
            iters = atoi(argv[++i]);
        else if (strcmp(a, "--threads") == 0 && v)
            threads = atoi(argv[++i]);
        else if (strcmp(a, "--predao-whitening") == 0 && v)
            pw = atof(argv[++i]);
        else if (strcmp(a, "--dao-whitening") == 0 && v)
            dw = atof(argv[++i]);
        else if (strcmp(a, "--mean-reference") == 0)
            mean_ref = true;
        else if (strcmp(a, "--dao") == 0)
            dao = true;
        else if (strcmp(a, "--predao") == 0)
            predao = true;
        else if (strcmp(a, "--beads") == 0)
            beads = true;
        else {
            fprintf(stderr, "usage: rl_quality --psf ideal.tif --views views.tif --gt gt.tif [--iters N] [--at 1,3,10] "
                            "[--dao] [--predao] [--psf-true aberrated.tif] [--beads] [--variant V] [--threads T] "
                            "[--label L]\n");
            return 2;
        }
    }
    if (!psf_path || !views_path || !gt_path || iters < 1) {
        fprintf(stderr, "rl_quality: --psf, --views and --gt are required\n");
        return 2;
    }
    ctx c = {.label = label};
    c.nat = parse_list(at, c.at, 32);
    if (c.nat < 0) {
        fprintf(stderr, "rl_quality: --at '%s': expected iterations separated by commas\n", at);
        return 2;
    }
    slfm_psf *psf = NULL, *ab = NULL;
    views_input in = {0};
    slfm_tiff_info gi;
    float *gt = NULL;
    if (slfm_psf_load(psf_path, &psf) != 0 || views_input_read(views_path, psf, &in) != 0 ||
        slfm_tiff_read_f32(gt_path, 0, &gt, &gi) != 0 || (true_path && slfm_psf_load(true_path, &ab) != 0)) {
        fprintf(stderr, "rl_quality: %s\n", slfm_error());
        return 1;
    }
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.variant = strcmp(variant, "simultaneous") == 0 ? SLFM_RL_SIMULTANEOUS
                : strcmp(variant, "standard") == 0   ? SLFM_RL_STANDARD
                                                     : SLFM_RL_SEQUENTIAL;
    o.iterations = iters;
    o.mheight = in.height;
    o.mwidth = in.width;
    o.background = in.background;
    o.saturation = in.saturation;
    o.threads = threads;
    o.dao = dao;
    if (dw >= 0)
        o.dao_options.whitening = dw;
    o.dao_options.mean_reference = mean_ref;
    o.on_iteration = hook;
    o.on_iteration_ctx = &c;
    c.t0 = now();
    slfm_predao *pd = NULL;
    if (predao) {
        slfm_predao_options po;
        slfm_predao_options_default(&po);
        po.threads = threads;
        if (pw >= 0)
            po.whitening = pw;
        po.mean_reference = mean_ref;
        const double tp = now();
        if (slfm_predao_create(psf->views, psf->nviews, in.height, in.width, &po, &pd) != 0 ||
            slfm_predao_run(pd, in.views, in.views) != 0) {
            fprintf(stderr, "rl_quality: %s\n", slfm_error());
            return 1;
        }
        c.predao_s = now() - tp;
    }
    slfm_rl *rl;
    if (slfm_rl_create(psf, &o, &rl) != 0) {
        fprintf(stderr, "rl_quality: %s\n", slfm_error());
        return 1;
    }
    slfm_rl_geometry(rl, &c.d, &c.h, &c.w);
    if (gi.pages != c.d || gi.height != c.h || gi.width != c.w) {
        fprintf(stderr, "rl_quality: %s is %d x %d x %d, the reconstruction %d x %d x %d\n", gt_path, gi.pages,
                gi.height, gi.width, c.d, c.h, c.w);
        return 1;
    }
    c.gt = gt;
    const size_t n = (size_t)c.d * c.h * c.w;
    c.vol = malloc(sizeof(float) * n);
    c.scaled = malloc(sizeof(float) * n);
    c.reg = malloc(sizeof(float) * n);
    slfm_rl_report rep;
    if (slfm_rl_run(rl, in.views, NULL, c.vol, false, NULL, &rep) != 0) {
        fprintf(stderr, "rl_quality: %s\n", slfm_error());
        return 1;
    }
    json_t *sum = json_pack("{s:s,s:s,s:i,s:b,s:b,s:f,s:f,s:f,s:f}", "label", label, "variant", variant,
                            "iterations", rep.iterations, "dao", dao, "predao", predao, "seconds",
                            rep.seconds[rep.iterations - 1] + c.predao_s, "predao_seconds", c.predao_s,
                            "ms_ssim", c.last_ms_ssim, "ms_ssim_registered", c.last_ms_ssim_reg);
    if (beads) {
        const double px = slfm_optics_volume_pixel_um(&psf->optics);
        slfm_bead_options bo = {.voxel_um = {px, px, psf->optics.z_step_um}};
        slfm_bead_result br;
        if (slfm_bead_fwhm(c.vol, c.d, c.h, c.w, &bo, &br) == 0) {
            json_object_set_new(sum, "beads", json_integer(br.beads_used));
            json_object_set_new(sum, "fwhm_lateral_um", json_real(br.fwhm_lateral_um));
            json_object_set_new(sum, "fwhm_axial_um", json_real(br.fwhm_axial_um));
            json_object_set_new(sum, "bead_candidates", json_integer(br.candidates));
            json_t *why = json_object();
            for (int b = 0; b < br.nbeads; b++)
                if (br.beads[b].rejected) {
                    json_t *cnt = json_object_get(why, br.beads[b].rejected);
                    json_object_set_new(why, br.beads[b].rejected, json_integer(cnt ? json_integer_value(cnt) + 1 : 1));
                }
            json_object_set_new(sum, "bead_rejections", why);
            slfm_bead_result_free(&br);
        } else {
            json_object_set_new(sum, "beads_error", json_string(slfm_error()));
        }
        const slfm_optics *op = &psf->optics;
        json_object_set_new(sum, "limit_lateral_um", json_real(0.61 * op->wavelength_um / op->na));
        json_object_set_new(sum, "limit_axial_um", json_real(op->n * op->wavelength_um / (op->na * op->na)));
    }
    if (ab) {
        const int nu = slfm_rl_views_used(rl);
        float *truth = malloc(sizeof(float) * 2 * nu), *est = malloc(sizeof(float) * 2 * nu);
        slfm_view *views = malloc(sizeof *views * nu);
        int *used = malloc(sizeof(int) * nu);
        for (int k = 0; k < nu; k++)
            used[k] = slfm_rl_view(rl, k, NULL);
        if (rl_assess_true_shifts(psf, ab, used, nu, mean_ref, truth, views) != 0) {
            fprintf(stderr, "rl_quality: %s\n", slfm_error());
            return 1;
        }
        double tr = 0;
        for (int i = 0; i < 2 * nu; i++)
            tr += truth[i] * truth[i];
        json_object_set_new(sum, "true_shift_rms", json_real(sqrt(tr / (2 * nu))));
        if (pd) {
            for (int k = 0; k < nu; k++) {
                const int a = slfm_rl_view(rl, k, NULL);
                est[2 * k] = slfm_predao_shifts(pd)[a].applied[0];
                est[2 * k + 1] = slfm_predao_shifts(pd)[a].applied[1];
            }
            json_object_set_new(sum, "predao_correlation", json_real(rl_assess_pearson(est, truth, 2 * nu)));
            json_object_set_new(sum, "predao_rms_error", json_real(rl_assess_rms_diff(est, truth, 2 * nu)));
        } else {
            memset(est, 0, sizeof(float) * 2 * nu);
        }
        if (dao) {
            rl_assess_add_dao_shifts(rl, nu, est);
            json_object_set_new(sum, "dao_correlation", json_real(rl_assess_pearson(est, truth, 2 * nu)));
            json_object_set_new(sum, "dao_rms_error", json_real(rl_assess_rms_diff(est, truth, 2 * nu)));
        }
        free(truth);
        free(est);
        free(views);
        free(used);
    }
    char *text = json_dumps(sum, JSON_COMPACT | JSON_REAL_PRECISION(5));
    printf("%s\n", text);
    free(text);
    json_decref(sum);
    slfm_rl_free(rl);
    slfm_predao_free(pd);
    views_input_free(&in);
    slfm_tiff_info_free(&gi);
    free(gt);
    free(c.vol);
    free(c.scaled);
    free(c.reg);
    slfm_psf_free(psf);
    slfm_psf_free(ab);
    return 0;
}
