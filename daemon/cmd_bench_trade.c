/* slfm bench trade: the speed/accuracy trade of the reconstruction modes, measured (issue 9 §1).
 *
 * On simulated held-out data (sim/: sample, forward model, noise, realignment; the seeds differ from any
 * training seed), every available mode reconstructs every sample at every photon level; each run's
 * wall time, the process's peak resident memory during it, MS-SSIM and PSNR against the ground truth
 * (after a least-squares intensity scale: the modes' outputs have arbitrary units), bead FWHM and the
 * information throughput (recon/metrics.h: sum over axial blocks of 16 Dx Dy Dz / (r_xy^2 r_z), per
 * second) are recorded. Writes DIR/trade.json (every run and a per-mode summary: median seconds, mean
 * quality), DIR/trade.md (the summary table) and DIR/trade.svg (log time against MS-SSIM, one curve
 * per family, the Pareto front marked). Timings are figures, never pass/fail.
 *
 * Modes: RL 1/3/10/30 iterations (--rl-iters; one run, the volume taken after each count, time from the
 * run's own per-iteration clock), RL 10 + DAO, preDAO + RL 10 (preDAO on/off), RL 10 modelling only the
 * occupied depths (10, or the largest count when 10 is not listed; the estimate's votes and pilot RL are
 * in its time and its pilot in its work, recon/rl_extent.h); with --model: SeReNet (whole image),
 * SeReNet in patches (three patch sizes/overlaps), preDAO + SeReNet, SeReNet in patches with depth and
 * tile skipping (compare with the same patches without); with --fmodel: F-SeReNet (recon/fserenet.h,
 * one whole-volume pass). With --twnet: a second, moving data set per sample and photon level (the same
 * sample, noise seeds and ground truth, sim/motion.h's drift and deformation during the scan cycle) on
 * which RL 10 (and SeReNet with --model) run without motion correction and after TW-Net's
 * (recon/motion.h, its time counted). Rows on moving data carry "moving": true, have their own Pareto
 * front and are never an auto pick (daemon/modes.h): they measure the correction, not a mode choice.
 * A mode whose model is not given is listed under "unavailable" with the reason.
 */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "daemon/psf_cache.h"
#include "daemon/sim_dataset.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/fserenet.h"
#include "recon/metrics.h"
#include "recon/motion.h"
#include "recon/predao.h"
#include "recon/psf.h"
#include "recon/realign.h"
#include "recon/rl.h"
#include "recon/rl_extent.h"
#include "recon/scene_extent.h"
#include "recon/serenet.h"
#include "sim/forward.h"
#include "sim/measure.h"
#include "sim/sample.h"

#include <jansson.h>
#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <unistd.h>

enum { MAX_LIST = 16, RL_COUNTS = 4 };

/* ---- memory -------------------------------------------------------------------------------------- */

/* Resets the kernel's peak-RSS mark (VmHWM) so the next reading is the peak of one run. */
static bool reset_peak(void)
{
    FILE *f = fopen("/proc/self/clear_refs", "w");
    if (!f)
        return false;
    const bool ok = fputs("5", f) >= 0;
    return fclose(f) == 0 && ok;
}

static double peak_mb(void)
{
    FILE *f = fopen("/proc/self/status", "r");
    char line[256];
    double kb = -1;
    while (f && fgets(line, sizeof line, f))
        if (strncmp(line, "VmHWM:", 6) == 0)
            kb = atof(line + 6);
    if (f)
        fclose(f);
    if (kb < 0) {
        struct rusage ru;
        getrusage(RUSAGE_SELF, &ru);
        kb = (double)ru.ru_maxrss;
    }
    return kb / 1024.0;
}

/* The 1, 5 and 15 minute load averages (/proc/loadavg; -1 where unreadable): the report says how busy
 * the machine was, since timings on a shared host depend on it. */
static json_t *load_average(void)
{
    double l[3] = {-1, -1, -1};
    FILE *f = fopen("/proc/loadavg", "r");
    if (f) {
        if (fscanf(f, "%lf %lf %lf", &l[0], &l[1], &l[2]) != 3)
            l[0] = l[1] = l[2] = -1;
        fclose(f);
    }
    return json_pack("[f,f,f]", l[0], l[1], l[2]);
}

/* ---- quality of one result ------------------------------------------------------------------------- */

typedef struct {
    double seconds, peak_mb, ms_ssim, psnr, fwhm_xy, fwhm_z, info_per_s;
    int beads;
    double work_fraction; /* MACs or plane-iterations done / those of full modelling; 1 without skipping */
    bool all_zero;        /* the result was all background (its scores are the zero baseline's) */
} run_result;

static int assess(const sim_dataset *ds, const slfm_optics *op, float *vol, run_result *r)
{
    /* Scored after the least-squares intensity scale onto the truth (in place). */
    const size_t n = (size_t)ds->D * ds->H * ds->W;
    r->all_zero = true;
    for (size_t i = 0; i < n && r->all_zero; i++)
        r->all_zero = vol[i] == 0;
    slfm_scaled_quality q;
    if (slfm_quality_scaled(ds->truth, vol, ds->D, ds->H, ds->W, vol, &q) != 0)
        return -1;
    r->ms_ssim = q.ms_ssim;
    r->psnr = q.psnr;
    const double px = slfm_optics_volume_pixel_um(op);
    slfm_bead_options bo = {.voxel_um = {px, px, op->z_step_um}};
    r->fwhm_xy = r->fwhm_z = r->info_per_s = 0;
    r->beads = 0;
    /* Bead FWHM and the information content need point sources: only the bead sample has them (blobs found
     * in bubbles or tubes are structure, not resolution). */
    if (ds->D >= 7 && strcmp(ds->sample, "beads") == 0) {
        slfm_information_result info;
        slfm_bead_result br;
        if (slfm_bead_fwhm(vol, ds->D, ds->H, ds->W, &bo, &br) == 0) {
            r->beads = br.beads_used;
            r->fwhm_xy = br.fwhm_lateral_um;
            r->fwhm_z = br.fwhm_axial_um;
            slfm_bead_result_free(&br);
        }
        if (r->beads > 0 && slfm_information_content(vol, ds->D, ds->H, ds->W, &bo, 1, &info) == 0 && r->seconds > 0)
            r->info_per_s = info.content / r->seconds;
    }
    return 0;
}

/* ---- the modes ------------------------------------------------------------------------------------- */

typedef struct {
    const slfm_psf *psf;
    const slfm_serenet *net;
    const slfm_serenet *net_bf16; /* the same weights with bfloat16 convolutions; NULL without AVX-512 BF16 */
    const slfm_fserenet *fnet;
    slfm_motion_corrector *twnet; /* applied first on moving data when a mode asks for it */
    int threads;
} mode_ctx;

/* The views a mode starts from: a copy of the data set's, TW-Net-corrected when asked (time in *seconds). */
static float *input_views(const mode_ctx *mc, const sim_dataset *ds, const float *src, int nviews, bool twnet,
                          double *seconds)
{
    const size_t n = (size_t)ds->mh * ds->mw * nviews;
    float *views = malloc(sizeof(float) * n);
    *seconds = 0;
    if (!views) {
        slfm_fail("out of memory");
        return NULL;
    }
    const double t0 = omp_get_wtime();
    if (twnet) {
        if (slfm_motion_correct(mc->twnet, src, nviews, ds->mh, ds->mw, views, NULL) != 0) {
            slfm_error_prefix("twnet");
            free(views);
            return NULL;
        }
    } else {
        memcpy(views, src, sizeof(float) * n);
    }
    *seconds = twnet ? omp_get_wtime() - t0 : 0;
    return views;
}

/* RL with snapshots after the given iteration counts. vols[k]: [D][H][W] each (the psf's depths). */
typedef struct {
    const int *counts;
    int ncounts;
    float **vols;
    int D, H, W, first;
    int offset; /* iterations done before this run (a pilot's) */
} rl_snap;

static int rl_snapshot(void *ctx, const slfm_rl *rl, int iteration)
{
    rl_snap *s = ctx;
    for (int k = 0; k < s->ncounts; k++)
        if (s->counts[k] == iteration + s->offset)
            slfm_rl_current_volume(rl, s->vols[k] + (size_t)s->first * s->H * s->W);
    return 0;
}

/* Where an RL run's time went: setup (RL create and each run's masks, sensitivities and start; with
 * skipping also the votes and the pilot's setup), the rest is iterations (seconds[k] - setup). */
typedef struct {
    double setup;
    double pilot;   /* the occupied-depth estimate: votes and pilot, its setup included */
    bool shared;    /* skipping: RL over the modelled depths reused the pilot's setup (slfm_rl_narrow) */
} rl_timing;

/* Plans RL's FFTs on the first data set before any run is timed: FFTW keeps the plans' wisdom for the
 * process, so without this the first RL mode measured alone would pay the planning (FFTW_MEASURE, about
 * a second) that every later RL run gets for free. Returns the seconds it took (printed, not counted). */
static double warm_up_rl(const mode_ctx *mc, const sim_dataset *ds)
{
    const double t0 = omp_get_wtime();
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.iterations = 1;
    o.mheight = ds->mh;
    o.mwidth = ds->mw;
    o.background = ds->background;
    o.saturation = 65535;
    o.threads = mc->threads;
    slfm_rl *rl = NULL;
    float *vol = malloc(sizeof(float) * (size_t)ds->D * ds->H * ds->W);
    const bool ok = vol && slfm_rl_create(mc->psf, &o, &rl) == 0 && slfm_rl_run(rl, ds->views, NULL, vol, false, NULL, NULL) == 0;
    slfm_rl_free(rl);
    free(vol);
    return ok ? omp_get_wtime() - t0 : -1;
}

/* Runs RL (opt. preDAO, DAO, depth skipping; cont: how RL continues after the pilot) and fills one result
 * per count. */
static int run_rl(const mode_ctx *mc, const sim_dataset *ds, bool predao, bool dao, bool skip, bool twnet,
                  slfm_rl_continue_mode cont, const int *counts, int ncounts, float **vols, double *seconds,
                  double *work, rl_timing *timing)
{
    memset(timing, 0, sizeof *timing);
    double pre_setup = 0; /* the estimate's setup part, and the pilot's */
    double t_motion;
    float *views = input_views(mc, ds, ds->views, mc->psf->nviews, twnet, &t_motion);
    if (!views)
        return -1;
    const double t0 = omp_get_wtime() - t_motion;
    slfm_predao *pd = NULL;
    slfm_rl *rl = NULL, *pilot_rl = NULL;
    float *pilot = NULL; /* the pilot RL's volume (skipping) */
    int offset = 0;      /* its iterations, when RL continues from it */
    int rc = -1;
    if (predao) {
        slfm_predao_options po;
        slfm_predao_options_default(&po);
        po.threads = mc->threads;
        if (slfm_predao_create(mc->psf->views, mc->psf->nviews, ds->mh, ds->mw, &po, &pd) != 0 ||
            slfm_predao_run(pd, views, views) != 0)
            goto out;
    }
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.iterations = counts[ncounts - 1];
    o.mheight = ds->mh;
    o.mwidth = ds->mw;
    o.background = ds->background;
    o.saturation = 65535;
    o.dao = dao;
    o.threads = mc->threads;
    *work = 1;
    if (skip) {
        /* Coherence votes and a 1-iteration pilot RL over every depth (recon/rl_extent.h), both timed; RL
         * over the modelled depths starts from the pilot's volume and runs the remaining iterations. */
        slfm_rl_extent ex;
        const size_t plane = (size_t)ds->H * ds->W;
        pilot = malloc(sizeof(float) * plane * ds->D);
        if (!pilot) {
            slfm_fail("out of memory");
            goto out;
        }
        if (slfm_rl_extent_estimate_keep(mc->psf, &o, views, NULL, &ex, NULL, NULL, pilot, &pilot_rl) != 0)
            goto out;
        timing->pilot = ex.votes_seconds + ex.pilot_seconds;
        pre_setup = timing->pilot - ex.pilot_iterate_seconds; /* votes, the pilot's setup and plane measures */
        const slfm_depth_extent e = ex.extent;
        const bool warm = ex.pilot_iterations > 0 && ex.pilot_iterations < o.iterations;
        if (warm)
            offset = ex.pilot_iterations;
        /* Work in plane-iterations: the pilot's over every depth, the rest over the modelled ones. */
        const double pilot_work = (double)ex.pilot_iterations / o.iterations;
        if (e.count == 0) { /* nothing to model: background */
            for (int k = 0; k < ncounts; k++) {
                memset(vols[k], 0, sizeof(float) * (size_t)ds->D * ds->H * ds->W);
                seconds[k] = omp_get_wtime() - t0;
            }
            *work = pilot_work;
            timing->setup = pre_setup;
            rc = 0;
            goto out;
        }
        o.depth_first = e.first;
        o.depth_count = e.count;
        *work = pilot_work + (double)(o.iterations - offset) / o.iterations * e.count / ds->D;
        o.iterations -= offset;
    }
    rl_snap snap = {.counts = counts, .ncounts = ncounts, .vols = vols, .D = ds->D, .H = ds->H, .W = ds->W,
                    .first = o.depth_first, .offset = offset};
    o.on_iteration = rl_snapshot;
    o.on_iteration_ctx = &snap;
    for (int k = 0; k < ncounts; k++)
        memset(vols[k], 0, sizeof(float) * (size_t)ds->D * ds->H * ds->W);
    if (skip ? slfm_rl_extent_continue(mc->psf, &pilot_rl, &o, cont, &rl, &timing->shared) != 0
             : slfm_rl_create(mc->psf, &o, &rl) != 0)
        goto out;
    const double t_pre = omp_get_wtime() - t0;
    /* preDAO and motion correction count as setup (before any iteration); the pilot's iterations do not */
    timing->setup = t_pre - (skip ? timing->pilot : 0) + pre_setup;
    float *last = vols[ncounts - 1] + (size_t)o.depth_first * ds->H * ds->W;
    if (offset)
        memcpy(last, pilot + (size_t)o.depth_first * ds->H * ds->W, sizeof(float) * (size_t)o.depth_count * ds->H * ds->W);
    slfm_rl_report rep;
    if (slfm_rl_run(rl, views, NULL, last, offset > 0, NULL, &rep) != 0)
        goto out;
    /* create's setup, preDAO and the occupied-depth estimate, then RL's own clock after each iteration (the
     * snapshots are not timed). Counts up to the pilot's (none listed with skipping) take the setup's time. */
    for (int k = 0; k < ncounts; k++) {
        const int it = (counts[k] <= rep.iterations + offset ? counts[k] : rep.iterations + offset) - offset;
        seconds[k] = t_pre + (it > 0 ? rep.seconds[it - 1] : rep.setup_seconds);
    }
    timing->setup += rep.setup_seconds;
    rc = 0;
out:
    if (rc)
        slfm_error_prefix("rl");
    slfm_rl_free(rl);
    slfm_rl_free(pilot_rl);
    slfm_predao_free(pd);
    free(pilot);
    free(views);
    return rc;
}

/* SeReNet (bf16: mc->net_bf16), or F-SeReNet (axial: mc->fnet, one whole-volume pass: no patches, preDAO or
 * skipping). */
static int run_serenet(const mode_ctx *mc, const sim_dataset *ds, bool axial, bool bf16, bool predao, bool skip, bool twnet,
                       int patch, int overlap, float **vol, double *seconds, double *work)
{
    const slfm_serenet *net = axial ? &mc->fnet->base : bf16 ? mc->net_bf16 : mc->net;
    const int V = net->nviews, D = mc->psf->ndepths;
    const size_t plane = (size_t)ds->mh * ds->mw;
    float *chans = malloc(sizeof(float) * plane * V), *shift = malloc(sizeof(float) * 2 * (size_t)V * D);
    float *views = NULL;
    slfm_predao *pd = NULL;
    int rc = -1;
    *vol = NULL;
    if (!chans || !shift) {
        slfm_fail("out of memory");
        goto out;
    }
    /* The model's channels from the psf's views (by page index), and their centroid shifts. */
    for (int k = 0; k < V; k++) {
        int a = net->view_index[0] >= 0 ? -1 : k;
        for (int j = 0; a < 0 && j < mc->psf->nviews; j++)
            if (mc->psf->views[j].index == net->view_index[k])
                a = j;
        if (a < 0 || a >= mc->psf->nviews) {
            slfm_fail("serenet: the psf has no view %d (channel %d of the model)", net->view_index[k], k);
            goto out;
        }
        memcpy(chans + plane * k, ds->views + plane * a, sizeof(float) * plane);
        for (int d = 0; d < D; d++)
            for (int i = 0; i < 2; i++)
                shift[((size_t)k * D + d) * 2 + i] = mc->psf->centroid[((size_t)a * D + d) * 2 + i] *
                                                     (float)mc->psf->optics.scan / (float)mc->psf->optics.nnum;
    }
    double t_motion;
    views = input_views(mc, ds, chans, V, twnet, &t_motion);
    if (!views)
        goto out;
    const double t0 = omp_get_wtime() - t_motion;
    if (axial) {
        int oh, ow;
        if (slfm_fserenet_reconstruct(mc->fnet, views, ds->mh, ds->mw, shift, D, SLFM_SERENET_DEPTH_MARGIN_DEFAULT, vol, &oh, &ow) != 0)
            goto out;
        *seconds = omp_get_wtime() - t0;
        *work = 1;
        if (oh != ds->H || ow != ds->W) {
            slfm_fail("fserenet: output %d x %d, the truth is %d x %d", oh, ow, ds->H, ds->W);
            goto out;
        }
        rc = 0;
        goto out;
    }
    if (predao) {
        slfm_view angles[SLFM_SERENET_MAX_VIEWS];
        for (int k = 0; k < V; k++) {
            const int idx = net->view_index[0] >= 0 ? net->view_index[k] : mc->psf->views[k].index;
            angles[k] = (slfm_view){.u = idx / net->nnum - net->nnum / 2, .v = idx % net->nnum - net->nnum / 2,
                                    .index = idx};
        }
        slfm_predao_options po;
        slfm_predao_options_default(&po);
        po.threads = mc->threads;
        if (slfm_predao_create(angles, V, ds->mh, ds->mw, &po, &pd) != 0 || slfm_predao_run(pd, views, views) != 0)
            goto out;
    }
    slfm_serenet_options so;
    slfm_serenet_options_default(&so);
    so.patch = patch;
    so.overlap = overlap;
    slfm_serenet_work wk;
    so.work = &wk;
    slfm_depth_extent e;
    slfm_depth_extent_full(D, &e);
    if (skip) {
        slfm_view angles[SLFM_SERENET_MAX_VIEWS];
        for (int k = 0; k < V; k++) {
            const int idx = net->view_index[0] >= 0 ? net->view_index[k] : mc->psf->views[k].index;
            angles[k] = (slfm_view){.u = idx / net->nnum - net->nnum / 2, .v = idx % net->nnum - net->nnum / 2,
                                    .index = idx};
        }
        if (slfm_depth_extent_estimate(views, angles, V, ds->mh, ds->mw, shift, D, NULL, &e, NULL) != 0)
            goto out;
        so.empty_level = slfm_serenet_noise_floor(views, V, ds->mh, ds->mw, 0);
    }
    int oh, ow;
    if (slfm_serenet_reconstruct_depths(net, views, ds->mh, ds->mw, shift, D, e.first, e.count, &so, NULL, vol, &oh,
                                        &ow, NULL, NULL) != 0)
        goto out;
    *seconds = omp_get_wtime() - t0;
    *work = wk.macs_full > 0 ? wk.macs_done / wk.macs_full : 1;
    if (oh != ds->H || ow != ds->W) {
        slfm_fail("serenet: output %d x %d, the truth is %d x %d", oh, ow, ds->H, ds->W);
        goto out;
    }
    rc = 0;
out:
    if (rc) {
        free(*vol);
        *vol = NULL;
    }
    slfm_predao_free(pd);
    free(chans);
    free(views);
    free(shift);
    return rc;
}

/* ---- outputs --------------------------------------------------------------------------------------- */

static int parse_list(const char *text, double *v, int max, const char *option)
{
    int n = 0;
    const char *p = text;
    while (*p) {
        char *end;
        const double x = strtod(p, &end);
        if (end == p || !(x > 0) || n == max)
            return slfm_fail("--%s '%s': expected up to %d positive numbers separated by commas", option, text, max);
        v[n++] = x;
        p = *end == ',' ? end + 1 : end;
        if (*end && *end != ',')
            return slfm_fail("--%s '%s': expected numbers separated by commas", option, text);
    }
    return n ? n : slfm_fail("--%s: empty list", option);
}

/* Whether `family` is in the comma-separated list. */
static bool selected(const char *list, const char *mode, const char *family)
{
    (void)mode;
    const size_t n = strlen(family);
    for (const char *p = list; p && *p;) {
        const char *e = strchr(p, ',');
        const size_t len = e ? (size_t)(e - p) : strlen(p);
        if (len == n && strncmp(p, family, n) == 0)
            return true;
        p = e ? e + 1 : NULL;
    }
    return false;
}

static int write_text(const char *dir, const char *name, const char *text)
{
    char path[4200];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    return slfm_write_file_atomic(path, text, strlen(text)) ? slfm_error_prefix("%s", path) : 0;
}

/* Marks the Pareto-optimal summary rows: no other row on the same data (static, or moving) is at least as
 * fast and at least as good, and strictly better in one. */
static void pareto(json_t *modes)
{
    const size_t n = json_array_size(modes);
    for (size_t i = 0; i < n; i++) {
        json_t *a = json_array_get(modes, i);
        const double ta = json_real_value(json_object_get(a, "seconds")), qa = json_real_value(json_object_get(a, "ms_ssim"));
        bool dominated = false;
        for (size_t j = 0; j < n && !dominated; j++) {
            json_t *b = json_array_get(modes, j);
            const double tb = json_real_value(json_object_get(b, "seconds")), qb = json_real_value(json_object_get(b, "ms_ssim"));
            const bool same_data = json_is_true(json_object_get(a, "moving")) == json_is_true(json_object_get(b, "moving"));
            dominated = j != i && same_data && tb <= ta && qb >= qa && (tb < ta || qb > qa);
        }
        json_object_set_new(a, "pareto", json_boolean(!dominated));
    }
}

static const char *family_colour(const char *f)
{
    static const char *fam[] = {"rl",           "rl+dao",         "predao+rl",     "rl+skip",
                                "serenet",      "serenet+patch",  "predao+serenet", "serenet+skip",
                                "fserenet",     "moving+rl",      "twnet+rl",       "moving+serenet",
                                "twnet+serenet", "serenet-bf16"};
    static const char *col[] = {"#1f77b4", "#ff7f0e", "#2ca02c", "#17becf", "#d62728", "#9467bd", "#8c564b",
                                "#e377c2", "#bcbd22", "#aec7e8", "#0b3d91", "#ff9896", "#8b0000",
                                "#ff1493"};
    for (size_t i = 0; i < sizeof fam / sizeof *fam; i++)
        if (strcmp(f, fam[i]) == 0)
            return col[i];
    return "#7f7f7f";
}

static char *svg_plot(json_t *modes)
{
    const size_t n = json_array_size(modes);
    double tmin = INFINITY, tmax = -INFINITY, qmin = 1, qmax = 0;
    for (size_t i = 0; i < n; i++) {
        json_t *m = json_array_get(modes, i);
        const double t = log10(fmax(json_real_value(json_object_get(m, "seconds")), 1e-6));
        const double q = json_real_value(json_object_get(m, "ms_ssim"));
        tmin = fmin(tmin, t);
        tmax = fmax(tmax, t);
        qmin = fmin(qmin, q);
        qmax = fmax(qmax, q);
    }
    if (!(tmax > tmin)) {
        tmin -= 0.5;
        tmax += 0.5;
    }
    tmin = floor(tmin);
    tmax = ceil(tmax);
    if (!(qmax > qmin)) {
        qmin -= 0.05;
        qmax += 0.05;
    }
    const double L = 70, R = 760, T = 30, B = 430;
#define X(t) (L + ((t) - tmin) / (tmax - tmin) * (R - L))
#define Y(q) (B - ((q) - qmin) / (qmax - qmin) * (B - T))
    size_t cap = 65536, len = 0;
    char *s = malloc(cap);
    if (!s)
        return NULL;
#define OUT(...) do { int k_ = snprintf(s + len, cap - len, __VA_ARGS__); if (k_ > 0) len += (size_t)k_ < cap - len ? (size_t)k_ : cap - len - 1; } while (0)
    OUT("<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"960\" height=\"480\" font-family=\"sans-serif\" font-size=\"11\">\n");
    OUT("<rect width=\"960\" height=\"480\" fill=\"white\"/>\n");
    OUT("<line x1=\"%g\" y1=\"%g\" x2=\"%g\" y2=\"%g\" stroke=\"black\"/><line x1=\"%g\" y1=\"%g\" x2=\"%g\" y2=\"%g\" stroke=\"black\"/>\n",
        L, B, R, B, L, B, L, T);
    for (int e = (int)tmin; e <= (int)tmax; e++)
        OUT("<text x=\"%g\" y=\"%g\" text-anchor=\"middle\">1e%d s</text>\n", X(e), B + 15, e);
    for (int k = 0; k <= 4; k++) {
        const double q = qmin + (qmax - qmin) * k / 4;
        OUT("<text x=\"%g\" y=\"%g\" text-anchor=\"end\">%.3f</text>\n", L - 4, Y(q) + 4, q);
    }
    OUT("<text x=\"%g\" y=\"%g\" text-anchor=\"middle\">wall time per volume (log)</text>\n", (L + R) / 2, B + 35.0);
    OUT("<text x=\"15\" y=\"%g\" transform=\"rotate(-90 15 %g)\" text-anchor=\"middle\">MS-SSIM vs ground truth</text>\n",
        (T + B) / 2, (T + B) / 2);
    /* One curve per family, points in time order. */
    const char *seen[32];
    int nseen = 0;
    for (size_t i = 0; i < n; i++) {
        const char *f = json_string_value(json_object_get(json_array_get(modes, i), "family"));
        bool dup = false;
        for (int k = 0; k < nseen; k++)
            dup = dup || strcmp(seen[k], f) == 0;
        if (dup || nseen == 32)
            continue;
        seen[nseen++] = f;
        double pt[64][2];
        int np = 0;
        for (size_t j = 0; j < n && np < 64; j++) {
            json_t *m = json_array_get(modes, j);
            if (strcmp(json_string_value(json_object_get(m, "family")), f) != 0)
                continue;
            pt[np][0] = log10(fmax(json_real_value(json_object_get(m, "seconds")), 1e-6));
            pt[np][1] = json_real_value(json_object_get(m, "ms_ssim"));
            np++;
        }
        for (int a = 1; a < np; a++)
            for (int b = a; b > 0 && pt[b][0] < pt[b - 1][0]; b--) {
                double t0 = pt[b][0], t1 = pt[b][1];
                pt[b][0] = pt[b - 1][0];
                pt[b][1] = pt[b - 1][1];
                pt[b - 1][0] = t0;
                pt[b - 1][1] = t1;
            }
        OUT("<polyline fill=\"none\" stroke=\"%s\" stroke-width=\"1.5\" points=\"", family_colour(f));
        for (int k = 0; k < np; k++)
            OUT("%.1f,%.1f ", X(pt[k][0]), Y(pt[k][1]));
        OUT("\"/>\n");
        OUT("<text x=\"780\" y=\"%d\" fill=\"%s\">&#9632; %s</text>\n", 40 + 16 * (nseen - 1), family_colour(f), f);
    }
    /* Points, labels, and the Pareto fronts (dashed, points circled): one over the static data set, one
     * over the moving one (rows measured on different data are not compared). */
    for (size_t i = 0; i < n; i++) {
        json_t *m = json_array_get(modes, i);
        const double t = log10(fmax(json_real_value(json_object_get(m, "seconds")), 1e-6));
        const double q = json_real_value(json_object_get(m, "ms_ssim"));
        const char *f = json_string_value(json_object_get(m, "family"));
        OUT("<circle cx=\"%.1f\" cy=\"%.1f\" r=\"3\" fill=\"%s\"/>\n", X(t), Y(q), family_colour(f));
        OUT("<text x=\"%.1f\" y=\"%.1f\">%s</text>\n", X(t) + 5, Y(q) - 5, json_string_value(json_object_get(m, "mode")));
        if (json_is_true(json_object_get(m, "pareto")))
            OUT("<circle class=\"pareto\" cx=\"%.1f\" cy=\"%.1f\" r=\"7\" fill=\"none\" stroke=\"black\"/>\n", X(t), Y(q));
    }
    int legend = nseen;
    for (int moving = 0; moving <= 1; moving++) {
        double front[64][2];
        int nf = 0;
        for (size_t i = 0; i < n; i++) {
            json_t *m = json_array_get(modes, i);
            if (json_is_true(json_object_get(m, "moving")) != (moving == 1) || !json_is_true(json_object_get(m, "pareto")) ||
                nf == 64)
                continue;
            front[nf][0] = log10(fmax(json_real_value(json_object_get(m, "seconds")), 1e-6));
            front[nf][1] = json_real_value(json_object_get(m, "ms_ssim"));
            nf++;
        }
        if (nf == 0)
            continue;
        for (int a = 1; a < nf; a++)
            for (int b = a; b > 0 && front[b][0] < front[b - 1][0]; b--) {
                double t0 = front[b][0], t1 = front[b][1];
                front[b][0] = front[b - 1][0];
                front[b][1] = front[b - 1][1];
                front[b - 1][0] = t0;
                front[b - 1][1] = t1;
            }
        OUT("<polyline id=\"%s\" fill=\"none\" stroke=\"black\" stroke-dasharray=\"%s\" points=\"",
            moving ? "pareto-front-moving" : "pareto-front", moving ? "1 3" : "4 3");
        for (int k = 0; k < nf; k++)
            OUT("%.1f,%.1f ", X(front[k][0]), Y(front[k][1]));
        OUT("\"/>\n<text x=\"780\" y=\"%d\">%s</text>\n", 40 + 16 * legend++,
            moving ? ". . Pareto front, moving" : "- - Pareto front");
    }
    OUT("</svg>\n");
#undef OUT
#undef X
#undef Y
    return s;
}

static char *markdown(json_t *root)
{
    size_t cap = 65536, len = 0;
    char *s = malloc(cap);
    if (!s)
        return NULL;
#define OUT(...) do { int k_ = snprintf(s + len, cap - len, __VA_ARGS__); if (k_ > 0) len += (size_t)k_ < cap - len ? (size_t)k_ : cap - len - 1; } while (0)
    OUT("# Speed/accuracy trade: %s\n\n", json_string_value(json_object_get(root, "preset")));
    OUT("%s\n\n", json_string_value(json_object_get(root, "conditions")));
    {
        json_t *la = json_object_get(root, "load_average"), *a = json_object_get(la, "start"), *b = json_object_get(la, "end");
        OUT("The whole bench took %.0f s of wall time (the PSF load and the simulations included); load average "
            "(1/5/15 min) %.2f %.2f %.2f at the start, %.2f %.2f %.2f at the end.\n\n",
            json_real_value(json_object_get(root, "bench_seconds")), json_real_value(json_array_get(a, 0)),
            json_real_value(json_array_get(a, 1)), json_real_value(json_array_get(a, 2)),
            json_real_value(json_array_get(b, 0)), json_real_value(json_array_get(b, 1)),
            json_real_value(json_array_get(b, 2)));
    }
    json_t *modes = json_object_get(root, "modes"), *m;
    size_t i;
    for (int moving = 0; moving <= 1; moving++) {
        int rows = 0;
        json_array_foreach(modes, i, m) {
            if (json_is_true(json_object_get(m, "moving")) != (moving == 1))
                continue;
            if (rows++ == 0) {
                if (moving)
                    OUT("\nMoving samples (%s): the same samples, noise seeds and ground truth, the sample moving during "
                        "the scan cycle; each mode without and with TW-Net motion correction (its time included). Their "
                        "own Pareto front; never an auto pick.\n\n",
                        json_string_value(json_object_get(json_object_get(root, "motion"), "description")));
                OUT("| mode | family | seconds (median) | peak MB | MS-SSIM | PSNR dB | FWHM xy µm | FWHM z µm | info/s | work | Pareto |\n");
                OUT("| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n");
            }
            OUT("| %s | %s | %.3f | %.0f | %.4f | %.2f | %.3f | %.3f | %.3g | %.2f | %s |\n",
                json_string_value(json_object_get(m, "mode")), json_string_value(json_object_get(m, "family")),
                json_real_value(json_object_get(m, "seconds")), json_real_value(json_object_get(m, "peak_mb")),
                json_real_value(json_object_get(m, "ms_ssim")), json_real_value(json_object_get(m, "psnr_db")),
                json_real_value(json_object_get(m, "fwhm_xy_um")), json_real_value(json_object_get(m, "fwhm_z_um")),
                json_real_value(json_object_get(m, "info_per_s")), json_real_value(json_object_get(m, "work_fraction")),
                json_is_true(json_object_get(m, "pareto")) ? "yes" : "");
        }
    }
    /* MS-SSIM per data set: the means above average very different samples. */
    json_t *zb = json_object_get(root, "zero_baseline"), *runs = json_object_get(root, "runs");
    if (json_array_size(zb) > 1) {
        OUT("\nMS-SSIM per data set (sample, photons; the last row: an all-background volume):\n\n| mode |");
        json_array_foreach(zb, i, m)
            OUT(" %s %g |", json_string_value(json_object_get(m, "sample")), json_real_value(json_object_get(m, "photons")));
        OUT("\n| --- |");
        for (size_t k = 0; k < json_array_size(zb); k++)
            OUT(" --- |");
        OUT("\n");
        json_t *mm;
        size_t mi;
        json_array_foreach(modes, mi, mm) {
            const char *name = json_string_value(json_object_get(mm, "mode"));
            OUT("| %s |", name);
            json_array_foreach(zb, i, m) {
                double q = NAN;
                json_t *r;
                size_t ri;
                json_array_foreach(runs, ri, r)
                    if (strcmp(json_string_value(json_object_get(r, "mode")), name) == 0 &&
                        strcmp(json_string_value(json_object_get(r, "sample")), json_string_value(json_object_get(m, "sample"))) == 0 &&
                        json_real_value(json_object_get(r, "photons")) == json_real_value(json_object_get(m, "photons")))
                        q = json_real_value(json_object_get(r, "ms_ssim"));
                if (isnan(q))
                    OUT(" – |");
                else
                    OUT(" %.4f |", q);
            }
            OUT("\n");
        }
        OUT("| (all background) |");
        json_array_foreach(zb, i, m)
            OUT(" %.4f |", json_real_value(json_object_get(m, "ms_ssim")));
        OUT("\n");
    }
    if (json_array_size(zb)) {
        OUT("\nAn all-background volume scores (the floor a result must beat; sparse samples score high):\n\n");
        json_array_foreach(zb, i, m)
            OUT("- %s, %g photons: MS-SSIM %.4f, PSNR %.2f dB\n", json_string_value(json_object_get(m, "sample")),
                json_real_value(json_object_get(m, "photons")), json_real_value(json_object_get(m, "ms_ssim")),
                json_real_value(json_object_get(m, "psnr_db")));
    }
    json_t *u = json_object_get(root, "unavailable");
    if (json_array_size(u)) {
        OUT("\nNot measured on this build:\n\n");
        json_array_foreach(u, i, m)
            OUT("- %s: %s\n", json_string_value(json_object_get(m, "mode")), json_string_value(json_object_get(m, "reason")));
    }
    OUT("\nFWHM and information throughput are medians/means over the bead samples where beads were found "
        "(0: none measured). MS-SSIM and PSNR are against the ground truth after a least-squares intensity "
        "scale. `work` is the fraction of full modelling's work done (skipping modes).\n");
#undef OUT
    return s;
}

/* ---- the command ----------------------------------------------------------------------------------- */

typedef struct {
    char mode[48], family[24];
    bool moving;
    int n;
    double *seconds;        /* [n] for the median */
    double peak_mb, ms_ssim, psnr, fwhm_xy, fwhm_z, info, work;
    int nbeads_runs;
} summary;

static void summary_add(summary *s, const run_result *r)
{
    s->seconds[s->n++] = r->seconds;
    s->peak_mb = fmax(s->peak_mb, r->peak_mb);
    s->ms_ssim += r->ms_ssim;
    s->psnr += r->psnr;
    s->work += r->work_fraction;
    if (r->beads > 0) {
        s->fwhm_xy += r->fwhm_xy;
        s->fwhm_z += r->fwhm_z;
        s->info += r->info_per_s;
        s->nbeads_runs++;
    }
}

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* rl+skip against full RL on one data set, and summed over the data sets. */
typedef struct {
    double seconds, setup, work;
    bool shared, have;
} rl_split;

typedef struct {
    int n, shared;
    double work, skip_s, skip_setup, full_s, full_setup;
} skip_vs_full;

static void skip_vs_full_add(skip_vs_full *q, const rl_split *full, const rl_split *skip)
{
    q->n++;
    q->shared += skip->shared;
    q->work += skip->work;
    q->skip_s += skip->seconds;
    q->skip_setup += skip->setup;
    q->full_s += full->seconds;
    q->full_setup += full->setup;
}

int cmd_bench_trade(int argc, char **argv)
{
    const char *preset = NULL, *samples = "beads,bubbles,tubes", *photons_text = "20,200,2000", *model = NULL,
               *fmodel = NULL, *twnet_model = NULL, *out_dir = NULL, *cache = NULL;
    const char *rl_iters_text = "1,3,10,30", *only = NULL, *cont_text = "auto";
    int size = 0, threads = 0, seed = 9001;
    double motion_px = 4;
    bool allow_untrained = false, quiet = false;
    cli_option options[] = {
        {"preset", 0, CLI_STRING, &preset, "optics preset (63x-1.4, test, ...)", false},
        {"samples", 0, CLI_STRING, &samples, "sample kinds, comma-separated (default beads,bubbles,tubes)", false},
        {"photons", 0, CLI_STRING, &photons_text, "photon levels at the bright quantile (default 20,200,2000)", false},
        {"model", 0, CLI_STRING, &model, "SeReNet model (safetensors); without it the SeReNet modes are skipped", false},
        {"fmodel", 0, CLI_STRING, &fmodel, "F-SeReNet model (safetensors); without it F-SeReNet is skipped", false},
        {"twnet", 0, CLI_STRING, &twnet_model, "TW-Net model: adds moving samples, measured without and with it", false},
        {"motion-px", 0, CLI_DOUBLE, &motion_px, "moving samples: peak drift in volume pixels (deformation half; default 4)", false},
        {"allow-untrained", 0, CLI_FLAG, &allow_untrained, "accept a model not marked trained (tests)", false},
        {"only", 0, CLI_STRING, &only, "measure only these families (comma-separated: rl, rl+dao, serenet, ...)", false},
        {"rl-iters", 0, CLI_STRING, &rl_iters_text, "RL iteration counts measured (default 1,3,10,30)", false},
        {"skip-setup", 0, CLI_STRING, &cont_text,
         "rl+skip after its pilot: auto (reuse the pilot's setup unless a smaller FFT grid repays a new one), shared, "
         "or fresh (a second setup over the modelled depths: the behaviour before session 5)", false},
        {"size", 0, CLI_INT, &size, "measurement pixels per view side (multiple of the scan; default 33)", false},
        {"seed", 0, CLI_INT, &seed, "first sample seed (held out from training seeds; default 9001)", false},
        {"threads", 0, CLI_INT, &threads, "threads (0: all)", false},
        {"psf-cache", 0, CLI_STRING, &cache, "PSF cache directory (default: the user cache)", false},
        {"quiet", 'q', CLI_FLAG, &quiet, "no per-run lines", false},
        {"output", 'o', CLI_STRING, &out_dir, "output directory (trade.json, trade.md, trade.svg)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "bench trade",
                     .usage = "--preset P [--samples beads,bubbles,tubes] [--photons 20,200,2000] [--model M] "
                              "[--fmodel F] [--twnet T [--motion-px PX]] [--rl-iters 1,3,10,30] [--skip-setup auto] [--size N] -o DIR",
                     .options = options, .min_positional = 0, .max_positional = 0};
    int prc = cli_parse(&spec, argc, argv);
    if (prc)
        return prc == 1 ? 0 : prc;
    if (!preset || !out_dir) {
        fprintf(stderr, "slfm bench trade: --preset and -o are required\nusage: slfm bench trade %s\n", spec.usage);
        return 2;
    }
    slfm_optics op;
    if (slfm_optics_preset(preset, &op) != 0)
        return cli_fail("bench trade", NULL);
    if (size == 0)
        size = 11 * op.scan;
    if (!(motion_px > 0) || motion_px > 50) {
        fprintf(stderr, "slfm bench trade: --motion-px %g: expected a peak displacement in (0, 50] volume pixels\n", motion_px);
        return 2;
    }
    if (size < 3 * op.scan || size % op.scan || size > 600 || threads < 0) {
        fprintf(stderr, "slfm bench trade: --size %d: a multiple of the scan (%d), at least %d; --threads >= 0\n", size,
                op.scan, 3 * op.scan);
        return 2;
    }
    if (threads > 0)
        omp_set_num_threads(threads);
    double photons[MAX_LIST];
    const int nphot = parse_list(photons_text, photons, MAX_LIST, "photons");
    if (nphot < 0)
        return cli_fail("bench trade", NULL);
    double rl_list[RL_COUNTS];
    const int nrl = parse_list(rl_iters_text, rl_list, RL_COUNTS, "rl-iters");
    if (nrl < 0)
        return cli_fail("bench trade", NULL);
    int rl_counts[RL_COUNTS], rl_main = 0;
    for (int k = 0; k < nrl; k++) {
        rl_counts[k] = (int)rl_list[k];
        if (rl_counts[k] < 1 || rl_counts[k] > 1000 || rl_counts[k] != rl_list[k] || (k && rl_counts[k] <= rl_counts[k - 1])) {
            fprintf(stderr, "slfm bench trade: --rl-iters '%s': increasing whole counts 1..1000\n", rl_iters_text);
            return 2;
        }
        if (rl_counts[k] == 10 || !rl_main)
            rl_main = rl_counts[k];
    }
    if (rl_main != 10)
        rl_main = rl_counts[nrl - 1];
    char name_dao[32], name_predao[32], name_skip[32], name_moving[32], name_twnet[32], name_main[32];
    snprintf(name_main, sizeof name_main, "rl-%d", rl_main);
    slfm_rl_continue_mode cont;
    if (strcmp(cont_text, "auto") == 0)
        cont = SLFM_RL_CONTINUE_AUTO;
    else if (strcmp(cont_text, "shared") == 0)
        cont = SLFM_RL_CONTINUE_SHARED;
    else if (strcmp(cont_text, "fresh") == 0)
        cont = SLFM_RL_CONTINUE_FRESH;
    else {
        fprintf(stderr, "slfm bench trade: --skip-setup '%s': expected auto, shared or fresh\n", cont_text);
        return 2;
    }
    skip_vs_full skip_sum = {0};
    snprintf(name_dao, sizeof name_dao, "rl-%d+dao", rl_main);
    snprintf(name_predao, sizeof name_predao, "predao+rl-%d", rl_main);
    snprintf(name_skip, sizeof name_skip, "rl-%d+skip", rl_main);
    snprintf(name_moving, sizeof name_moving, "moving+rl-%d", rl_main);
    snprintf(name_twnet, sizeof name_twnet, "twnet+rl-%d", rl_main);
    slfm_sample_kind kinds[MAX_LIST];
    int nkinds = 0;
    {
        char buf[256];
        snprintf(buf, sizeof buf, "%s", samples);
        for (char *tok = strtok(buf, ","); tok; tok = strtok(NULL, ","))
            if (nkinds == MAX_LIST || slfm_sample_kind_parse(tok, &kinds[nkinds++]) != 0)
                return cli_fail("bench trade", "--samples");
    }
    int rc = 1;
    slfm_psf *sim_psf = NULL, *rec_psf = NULL;
    slfm_serenet net, net_bf16;
    slfm_fserenet fnet;
    slfm_motion_corrector *twnet = NULL;
    bool have_net = false, have_fnet = false, have_bf16 = false;
    json_t *root = json_object(), *runs = json_array(), *unavailable = json_array(), *baselines = json_array();
    json_t *load_start = load_average();
    const double bench_t0 = omp_get_wtime();
    summary sums[32];
    int nsums = 0;
    memset(sums, 0, sizeof sums);
    const int ndata = nkinds * nphot;
    for (int i = 0; i < 32; i++)
        sums[i].seconds = calloc((size_t)ndata, sizeof(double));

    if (model) {
        if (slfm_serenet_load(model, &net) != 0)
            goto done;
        have_net = true;
        if (!net.trained && !allow_untrained) {
            slfm_fail("%s: the model is not marked as trained; --allow-untrained measures it anyway (tests)", model);
            goto done;
        }
        if (slfm_conv_bf16_available()) {
            if (slfm_serenet_load(model, &net_bf16) != 0)
                goto done;
            have_bf16 = true;
            if (slfm_serenet_set_bf16(&net_bf16, true) != 0)
                goto done;
        } else {
            json_array_append_new(unavailable, json_pack("{s:s,s:s}", "mode", "serenet-bf16", "reason",
                                                         "this CPU has no AVX-512 BF16"));
        }
    } else {
        json_array_append_new(unavailable, json_pack("{s:s,s:s}", "mode", "serenet", "reason", "no --model given"));
    }
    if (fmodel) {
        if (slfm_fserenet_load(fmodel, &fnet) != 0)
            goto done;
        have_fnet = true;
        if (!fnet.trained && !allow_untrained) {
            slfm_fail("%s: the model is not marked as trained; --allow-untrained measures it anyway (tests)", fmodel);
            goto done;
        }
    } else {
        char shipped[96], reason[256];
        snprintf(shipped, sizeof shipped, "models/fserenet-%s.safetensors", preset);
        snprintf(reason, sizeof reason, "no --fmodel given%s%s%s", access(shipped, R_OK) == 0 ? " (" : " (no trained F-SeReNet "
                 "model ships for this preset: no ", shipped, access(shipped, R_OK) == 0 ? " ships: pass it)" : ")");
        json_array_append_new(unavailable, json_pack("{s:s,s:s}", "mode", "fserenet", "reason", reason));
    }
    if (twnet_model && op.scan != SLFM_TW_SCAN) {
        slfm_fail("--twnet: TW-Net corrects %dx%d-scanned light fields; preset %s scans %dx%d", SLFM_TW_SCAN,
                  SLFM_TW_SCAN, preset, op.scan, op.scan);
        goto done;
    }
    if (twnet_model) {
        slfm_motion_config mcfg;
        slfm_motion_config_default(&mcfg, twnet_model);
        if (slfm_motion_corrector_create(&mcfg, &twnet) != 0)
            goto done;
    } else {
        json_array_append_new(unavailable, json_pack("{s:s,s:s}", "mode", "twnet", "reason",
                                                     "no --twnet given: moving samples not measured"));
    }
    {
        slfm_psf_options po;
        slfm_psf_options_default(&po);
        bool cached;
        po.view_radius = op.nnum;
        if (psf_cache_get(&op, &po, cache, true, NULL, &sim_psf, &cached, NULL, 0) != 0)
            goto done;
        slfm_psf_options_default(&po);
        if (psf_cache_get(&op, &po, cache, true, NULL, &rec_psf, &cached, NULL, 0) != 0)
            goto done;
    }
    if (have_net && (net.nnum != op.nnum || net.scan != op.scan)) {
        slfm_fail("%s: model made for nnum %d / scan %d, the preset has %d / %d", model, net.nnum, net.scan, op.nnum,
                  op.scan);
        goto done;
    }
    if (have_fnet && (fnet.base.nnum != op.nnum || fnet.base.scan != op.scan)) {
        slfm_fail("%s: model made for nnum %d / scan %d, the preset has %d / %d", fmodel, fnet.base.nnum,
                  fnet.base.scan, op.nnum, op.scan);
        goto done;
    }
    const mode_ctx mc = {.psf = rec_psf, .net = have_net ? &net : NULL, .net_bf16 = have_bf16 ? &net_bf16 : NULL, .fnet = have_fnet ? &fnet : NULL,
                         .twnet = twnet, .threads = threads};
    const bool can_reset = reset_peak();
    for (int ki = 0; ki < nkinds; ki++)
        for (int pi = 0; pi < nphot; pi++)
            for (int moving = 0; moving <= (twnet ? 1 : 0); moving++) {
            sim_dataset ds;
            if (sim_dataset_make(&op, sim_psf, rec_psf, kinds[ki], photons[pi], size, (uint64_t)seed + ki * 1000 + pi,
                                 moving ? motion_px : 0, &ds) != 0) {
                sim_dataset_free(&ds);
                goto done;
            }
            if (ki == 0 && pi == 0 && !moving) {
                const double w = warm_up_rl(&mc, &ds);
                if (w < 0) {
                    sim_dataset_free(&ds);
                    slfm_error_prefix("rl warm-up");
                    goto done;
                }
                fprintf(stderr, "warm-up: one untimed RL iteration on the first data set plans the FFTs (%.2f s)\n", w);
            }
            /* The scores of an all-background volume: what a result must beat (sparse samples score high). The
             * moving data set has the same truth. */
            if (!moving) {
                float *zero = calloc((size_t)ds.D * ds.H * ds.W, sizeof(float));
                run_result z = {.seconds = 1};
                if (!zero || assess(&ds, &op, zero, &z) != 0) {
                    free(zero);
                    sim_dataset_free(&ds);
                    goto done;
                }
                free(zero);
                json_array_append_new(baselines, json_pack("{s:s,s:f,s:f,s:f}", "sample", ds.sample, "photons",
                                                           ds.photons, "ms_ssim", z.ms_ssim, "psnr_db", z.psnr));
            }
            /* Every mode: name, family, and how to run it. The static data set gets every mode; the moving one
             * RL and whole SeReNet, each without and with TW-Net. */
            typedef struct {
                const char *mode, *family;
                int kind; /* 0 rl (all counts), 1 serenet, 2 fserenet, 3 serenet with bfloat16 convolutions */
                bool predao, dao, skip;
                int patch, overlap;
                int motion; /* 0 static data, 1 moving data uncorrected, 2 moving data after TW-Net */
            } spec_t;
            const int half = (size / 2 / op.scan) * op.scan;
            const int third = (size / 3 / op.scan) * op.scan < half ? (size / 3 / op.scan) * op.scan : 0; /* 0: none */
            const int ov1 = half / 6 > 1 ? half / 6 : 1, ov2 = half / 3 > ov1 ? half / 3 : ov1 + 1;
            const int ov3 = third / 3 > 1 ? third / 3 : 1;
            const spec_t specs[] = {
                {"rl", "rl", 0, false, false, false, 0, 0, 0},
                {name_dao, "rl+dao", 0, false, true, false, 0, 0, 0},
                {name_predao, "predao+rl", 0, true, false, false, 0, 0, 0},
                {name_skip, "rl+skip", 0, false, false, true, 0, 0, 0},
                {"serenet", "serenet", 1, false, false, false, 0, 0, 0},
                {"serenet-bf16", "serenet-bf16", 3, false, false, false, 0, 0, 0},
                {"serenet-p%d-o%d", "serenet+patch", 1, false, false, false, half, ov1, 0},
                {"serenet-p%d-o%d", "serenet+patch", 1, false, false, false, half, ov2, 0},
                {"serenet-p%d-o%d", "serenet+patch", 1, false, false, false, third, ov3, 0},
                {"predao+serenet", "predao+serenet", 1, true, false, false, 0, 0, 0},
                {"serenet-p%d-o%d+skip", "serenet+skip", 1, false, false, true, half, ov1, 0}, /* tiles need patches */
                {"fserenet", "fserenet", 2, false, false, false, 0, 0, 0},
                {name_moving, "moving+rl", 0, false, false, false, 0, 0, 1},
                {name_twnet, "twnet+rl", 0, false, false, false, 0, 0, 2},
                {"moving+serenet", "moving+serenet", 1, false, false, false, 0, 0, 1},
                {"twnet+serenet", "twnet+serenet", 1, false, false, false, 0, 0, 2},
            };
            rl_split main_t = {0}, skip_t = {0}; /* rl-10 and rl-10+skip on this data set */
            for (size_t si = 0; si < sizeof specs / sizeof *specs; si++) {
                const spec_t *sp = &specs[si];
                if ((sp->kind == 1 && !have_net) || (sp->kind == 2 && !have_fnet) || (sp->kind == 3 && !have_bf16) || (sp->motion > 0) != (moving == 1) ||
                    (strcmp(sp->family, "serenet+patch") == 0 && sp->patch < op.scan))
                    continue;
                if (only && !selected(only, sp->mode, sp->family))
                    continue;
                float *vols[RL_COUNTS] = {0};
                double secs[RL_COUNTS] = {0}, work = 1;
                rl_timing timing = {0};
                int nres = 0;
                const char *names[RL_COUNTS] = {sp->mode};
                char namebuf[RL_COUNTS][48];
                if (can_reset)
                    reset_peak();
                int r;
                if (sp->kind == 0) {
                    const bool all_counts = strcmp(sp->mode, "rl") == 0;
                    const int *counts = all_counts ? rl_counts : &rl_main;
                    nres = all_counts ? nrl : 1;
                    for (int k = 0; k < nres; k++) {
                        vols[k] = malloc(sizeof(float) * (size_t)ds.D * ds.H * ds.W);
                        if (!vols[k]) {
                            slfm_fail("out of memory");
                            goto fail_mode;
                        }
                        if (all_counts) {
                            snprintf(namebuf[k], sizeof namebuf[k], "rl-%d", counts[k]);
                            names[k] = namebuf[k];
                        } else {
                            names[k] = sp->mode;
                        }
                    }
                    r = run_rl(&mc, &ds, sp->predao, sp->dao, sp->skip, sp->motion == 2, cont, counts, nres, vols, secs,
                               &work, &timing);
                } else {
                    nres = 1;
                    if (sp->patch) {
                        snprintf(namebuf[0], sizeof namebuf[0], sp->mode, sp->patch, sp->overlap);
                        names[0] = namebuf[0];
                    } else {
                        names[0] = sp->mode;
                    }
                    r = run_serenet(&mc, &ds, sp->kind == 2, sp->kind == 3, sp->predao, sp->skip, sp->motion == 2, sp->patch, sp->overlap,
                                    &vols[0], &secs[0], &work);
                }
                if (r != 0)
                    goto fail_mode;
                const double mem = peak_mb();
                for (int k = 0; k < nres; k++) {
                    run_result res = {.seconds = secs[k], .peak_mb = mem, .work_fraction = work};
                    if (assess(&ds, &op, vols[k], &res) != 0)
                        goto fail_mode;
                    json_array_append_new(
                        runs, json_pack("{s:s,s:s,s:s,s:f,s:b,s:f,s:f,s:f,s:f,s:i,s:f,s:f,s:f,s:f,s:b}", "mode", names[k], "family",
                                        sp->family, "sample", ds.sample, "photons", ds.photons, "moving", ds.moving,
                                        "seconds", res.seconds,
                                        "peak_mb", res.peak_mb, "ms_ssim", res.ms_ssim, "psnr_db", res.psnr, "beads",
                                        res.beads, "fwhm_xy_um", res.fwhm_xy, "fwhm_z_um", res.fwhm_z, "info_per_s",
                                        res.info_per_s, "work_fraction", res.work_fraction, "all_zero", res.all_zero));
                    if (sp->kind == 0) {
                        /* Where RL's time went (for the time-against-work comparison below). */
                        json_t *row = json_array_get(runs, json_array_size(runs) - 1);
                        json_object_set_new(row, "setup_seconds", json_real(timing.setup));
                        json_object_set_new(row, "iteration_seconds", json_real(res.seconds - timing.setup));
                        if (sp->skip) {
                            json_object_set_new(row, "estimate_seconds", json_real(timing.pilot));
                            json_object_set_new(row, "setup_shared", json_boolean(timing.shared));
                            skip_t = (rl_split){res.seconds, timing.setup, res.work_fraction, timing.shared, true};
                        } else if (strcmp(sp->family, "rl") == 0 && strcmp(names[k], name_main) == 0) {
                            main_t = (rl_split){res.seconds, timing.setup, 1, false, true};
                        }
                    }
                    if (!quiet)
                        fprintf(stderr, "slfm bench trade: %-8s %6g photons %-16s %8.3f s %6.0f MB MS-SSIM %.4f PSNR %.2f dB\n",
                                ds.sample, ds.photons, names[k], res.seconds, res.peak_mb, res.ms_ssim, res.psnr);
                    int at = -1;
                    for (int k2 = 0; k2 < nsums; k2++)
                        if (strcmp(sums[k2].mode, names[k]) == 0)
                            at = k2;
                    if (at < 0 && nsums < 32) {
                        at = nsums++;
                        snprintf(sums[at].mode, sizeof sums[at].mode, "%s", names[k]);
                        snprintf(sums[at].family, sizeof sums[at].family, "%s", sp->family);
                        sums[at].moving = ds.moving;
                    }
                    if (at >= 0)
                        summary_add(&sums[at], &res);
                }
                for (int k = 0; k < nres; k++)
                    free(vols[k]);
                continue;
            fail_mode:
                for (int k = 0; k < nres; k++)
                    free(vols[k]);
                slfm_error_prefix("%s, %g photons, %s", ds.sample, ds.photons, names[0]);
                sim_dataset_free(&ds);
                goto done;
            }
            if (main_t.have && skip_t.have) {
                skip_vs_full_add(&skip_sum, &main_t, &skip_t);
                if (!quiet)
                    fprintf(stderr, "slfm bench trade: %-8s %6g photons %s: work %.2f, time %.2f of %s (setup %.3f + "
                            "iterations %.3f s against %.3f + %.3f s; setup %s)\n", ds.sample, ds.photons, name_skip,
                            skip_t.work, skip_t.seconds / main_t.seconds, name_main, skip_t.setup,
                            skip_t.seconds - skip_t.setup, main_t.setup, main_t.seconds - main_t.setup,
                            skip_t.shared ? "shared with the pilot" : "twice (pilot and main)");
            }
            sim_dataset_free(&ds);
        }
    json_t *modes = json_array();
    for (int k = 0; k < nsums; k++) {
        summary *s = &sums[k];
        qsort(s->seconds, (size_t)s->n, sizeof(double), cmp_double);
        const double med = s->n % 2 ? s->seconds[s->n / 2] : 0.5 * (s->seconds[s->n / 2 - 1] + s->seconds[s->n / 2]);
        const int nb = s->nbeads_runs ? s->nbeads_runs : 1;
        json_array_append_new(modes, json_pack("{s:s,s:s,s:b,s:i,s:f,s:f,s:f,s:f,s:f,s:f,s:f,s:f}", "mode", s->mode, "family",
                                               s->family, "moving", s->moving, "runs", s->n, "seconds", med, "peak_mb", s->peak_mb, "ms_ssim",
                                               s->ms_ssim / s->n, "psnr_db", s->psnr / s->n, "fwhm_xy_um", s->fwhm_xy / nb,
                                               "fwhm_z_um", s->fwhm_z / nb, "info_per_s", s->info / nb, "work_fraction",
                                               s->work / s->n));
    }
    pareto(modes);
    char cond[512];
    snprintf(cond, sizeof cond,
             "Preset %s, %d x %d measurement pixels per view (volume %d planes of %d x %d), samples %s, photons %s, "
             "seeds from %d, %d threads, peak memory %s. Timings come from a shared machine: figures, not pass/fail.",
             preset, size, size, rec_psf->ndepths, size / op.scan * op.nnum, size / op.scan * op.nnum, samples,
             photons_text, seed, omp_get_max_threads(),
             can_reset ? "per run (VmHWM reset before each)" : "process-wide (VmHWM reset unavailable)");
    json_object_set_new(root, "format", json_string("slfm-trade"));
    json_object_set_new(root, "version", json_integer(1));
    json_object_set_new(root, "preset", json_string(preset));
    json_object_set_new(root, "conditions", json_string(cond));
    json_object_set_new(root, "bench_seconds", json_real(omp_get_wtime() - bench_t0));
    json_object_set_new(root, "load_average", json_pack("{s:o,s:o}", "start", load_start, "end", load_average()));
    load_start = NULL;
    json_object_set_new(root, "model", model ? json_string(model) : json_null());
    json_object_set_new(root, "model_trained", json_boolean(have_net && net.trained));
    if (twnet) {
        char desc[200];
        snprintf(desc, sizeof desc, "peak drift %g, deformation %g volume pixels (%.3f µm each) over the scan cycle; TW-Net %s",
                 motion_px, 0.5 * motion_px, slfm_optics_volume_pixel_um(&op), twnet_model);
        json_object_set_new(root, "motion", json_pack("{s:f,s:f,s:s,s:s}", "rigid_px", motion_px, "nonrigid_px",
                                                      0.5 * motion_px, "twnet_model", twnet_model, "description", desc));
    }
    json_object_set_new(root, "fmodel", fmodel ? json_string(fmodel) : json_null());
    json_object_set_new(root, "fmodel_trained", json_boolean(have_fnet && fnet.trained));
    json_object_set_new(root, "modes", modes);
    if (skip_sum.n) {
        const skip_vs_full *q = &skip_sum;
        json_object_set_new(root, "rl_skip_time",
                            json_pack("{s:s,s:s,s:s,s:i,s:f,s:f,s:f,s:f,s:f,s:f,s:i}", "mode", name_skip, "baseline",
                                      name_main, "continuation", cont_text, "data_sets", q->n, "work_fraction_mean",
                                      q->work / q->n, "time_fraction_of_sums", q->skip_s / q->full_s, "skip_seconds",
                                      q->skip_s, "skip_setup_seconds", q->skip_setup, "full_seconds", q->full_s,
                                      "full_setup_seconds", q->full_setup, "shared_runs", q->shared));
        fprintf(stderr, "slfm bench trade: %s over %d data sets: work %.2f (mean), time %.2f of %s (sums: setup %.2f + "
                "iterations %.2f s against %.2f + %.2f s; setup shared in %d)\n", name_skip, q->n, q->work / q->n,
                q->skip_s / q->full_s, name_main, q->skip_setup, q->skip_s - q->skip_setup, q->full_setup,
                q->full_s - q->full_setup, q->shared);
    }
    json_object_set_new(root, "runs", runs);
    runs = NULL;
    json_object_set_new(root, "unavailable", unavailable);
    unavailable = NULL;
    json_object_set_new(root, "zero_baseline", baselines);
    baselines = NULL;
    if (slfm_mkdir_p(out_dir) != 0)
        goto done;
    char *text = json_dumps(root, JSON_INDENT(1) | JSON_REAL_PRECISION(6));
    char *md = markdown(root), *svg = svg_plot(modes);
    const int wrc = (!text || !md || !svg) ? slfm_fail("out of memory")
                    : (write_text(out_dir, "trade.json", text) || write_text(out_dir, "trade.md", md) ||
                       write_text(out_dir, "trade.svg", svg)) ? -1 : 0;
    free(text);
    free(md);
    free(svg);
    if (wrc != 0)
        goto done;
    fprintf(stderr, "slfm bench trade: %zu modes measured -> %s/trade.{json,md,svg}\n", json_array_size(modes), out_dir);
    rc = 0;
done:
    if (rc)
        cli_fail("bench trade", NULL);
    for (int i = 0; i < 32; i++)
        free(sums[i].seconds);
    json_decref(root);
    json_decref(runs);
    json_decref(unavailable);
    json_decref(baselines);
    json_decref(load_start);
    if (have_net)
        slfm_serenet_free(&net);
    if (have_bf16)
        slfm_serenet_free(&net_bf16);
    if (have_fnet)
        slfm_fserenet_free(&fnet);
    slfm_motion_corrector_free(twnet);
    slfm_psf_free(sim_psf);
    slfm_psf_free(rec_psf);
    return rc;
}
