#include "daemon/eval_motion_volumes.h"

#include "daemon/eval_motion_case.h"
#include "daemon/motion_sim.h"
#include "daemon/progress.h"
#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/metrics.h"
#include "recon/serenet.h"

#include <math.h>
#include <stdbool.h>
#include <stdlib.h>
#include <string.h>

enum { N_COND = EVAL_MOTION_CONDITIONS };
static const char *const *const cond_names = eval_motion_condition_names;

/* Methods, in this order: 0 the still noise-free views (the ceiling), 1 no correction, 2.. the classic
 * sweep, then the models. */
enum { M_STILL = 0, M_NONE = 1, M_SWEEP0 = 2, M_MODEL0 = M_SWEEP0 + EVAL_VOLUMES_SWEEP,
       M_COUNT = M_MODEL0 + EVAL_VOLUMES_MAX_MODELS };

typedef struct {
    double psnr, ms_ssim, corr;
    int n; /* samples summed (a still reconstruction that is all zero cannot be a reference: skipped) */
} score;

/* Sums over samples per condition and method: [0] against the truth, [1] against the still reconstruction;
 * and every sample's PSNR and MS-SSIM (NaN where not scored), for the paired comparisons. */
typedef struct {
    score s[N_COND][M_COUNT][2];
    int samples;
    double *per_sample; /* [N_COND][M_COUNT][2 references][2 metrics][samples] */
} score_sums;

static double *sample_slot(const score_sums *sums, int c, int m, int ref, int metric)
{
    return sums->per_sample + ((((size_t)c * M_COUNT + m) * 2 + ref) * 2 + metric) * (size_t)sums->samples;
}

/* The paired difference method a - method b over the samples both were scored on: its mean, standard error
 * (NaN below 2 samples) and how many samples a is above b. */
typedef struct {
    double mean, se;
    int above, n;
} paired;

static paired paired_difference(const score_sums *sums, int c, int a, int b, int ref, int metric)
{
    const double *x = sample_slot(sums, c, a, ref, metric), *y = sample_slot(sums, c, b, ref, metric);
    double sum = 0, sum2 = 0;
    paired p = {NAN, NAN, 0, 0};
    for (int k = 0; k < sums->samples; k++)
        if (isfinite(x[k]) && isfinite(y[k])) {
            const double d = x[k] - y[k];
            sum += d;
            p.above += d > 0;
            p.n++;
        }
    if (p.n == 0)
        return p;
    p.mean = sum / p.n;
    for (int k = 0; k < sums->samples; k++)
        if (isfinite(x[k]) && isfinite(y[k]))
            sum2 += (x[k] - y[k] - p.mean) * (x[k] - y[k] - p.mean);
    if (p.n > 1)
        p.se = sqrt(sum2 / (p.n - 1) / p.n);
    return p;
}

/* The mean of a sum (NaN when no sample counted). */
static score mean_of(const score *s)
{
    if (s->n == 0)
        return (score){NAN, NAN, NAN, 0};
    return (score){s->psnr / s->n, s->ms_ssim / s->n, s->corr / s->n, s->n};
}

typedef struct {
    slfm_serenet net;
    const float *shift;
    int vh, D, H, W;
    const float *truth, *still; /* this case's references */
    slfm_serenet_options opt;
    bool still_usable;          /* the still reconstruction has a positive peak (else it is no reference) */
    float *scaled;
} reconstructor;

/* Reconstructs views and adds its scores (sample s) to sums[c][m]. */
static int reconstruct_and_score(reconstructor *r, const float *views, int s_index, int c, int m, score_sums *sums)
{
    float *vol = NULL;
    int oh, ow;
    if (slfm_serenet_reconstruct(&r->net, views, r->vh, r->vh, r->shift, r->D, &r->opt, NULL, &vol, &oh, &ow) != 0)
        return -1;
    int rc = 0;
    if (oh != r->H || ow != r->W)
        rc = slfm_fail("eval-motion volumes: SeReNet gave %dx%d planes, the sample has %dx%d", oh, ow, r->H, r->W);
    for (int ref = 0; ref < 2 && rc == 0; ref++) {
        if (ref == 1 && (m == M_STILL || !r->still_usable))
            break; /* the still reconstruction against itself, or one with no peak */
        slfm_scaled_quality q;
        rc = slfm_quality_scaled(ref ? r->still : r->truth, vol, r->D, r->H, r->W, r->scaled, &q);
        if (rc == 0) {
            score *s = &sums->s[c][m][ref];
            s->psnr += q.psnr;
            s->ms_ssim += q.ms_ssim;
            s->corr += q.corr;
            s->n++;
            sample_slot(sums, c, m, ref, 0)[s_index] = q.psnr;
            sample_slot(sums, c, m, ref, 1)[s_index] = q.ms_ssim;
        }
    }
    free(vol);
    return rc;
}

/* A sample's value, or null where it was not scored. */
static json_t *value_json(double v) { return isfinite(v) ? json_real(v) : json_null(); }

/* The mean scores of sums[c][m][ref], with every sample's PSNR and MS-SSIM ("per_sample"). */
static json_t *score_json(const score_sums *sums, int c, int m, int ref)
{
    const score s = mean_of(&sums->s[c][m][ref]);
    json_t *j = s.n == 0 ? json_pack("{s:n, s:n, s:n, s:i}", "psnr", "ms_ssim", "corr", "samples", 0)
                         : json_pack("{s:f, s:f, s:f, s:i}", "psnr", s.psnr, "ms_ssim", s.ms_ssim, "corr", s.corr,
                                     "samples", s.n);
    json_t *psnr = json_array(), *msssim = json_array();
    for (int k = 0; k < sums->samples; k++) {
        json_array_append_new(psnr, value_json(sample_slot(sums, c, m, ref, 0)[k]));
        json_array_append_new(msssim, value_json(sample_slot(sums, c, m, ref, 1)[k]));
    }
    json_object_set_new(j, "per_sample", json_pack("{s:o, s:o}", "psnr", psnr, "ms_ssim", msssim));
    return j;
}

static json_t *paired_json(paired p)
{
    return json_pack("{s:o, s:o, s:i, s:i}", "mean", value_json(p.mean), "standard_error", value_json(p.se), "above",
                     p.above, "samples", p.n);
}

/* Against the truth, each per-pixel column (and the classic oracle) minus a baseline over the same samples:
 * whether a difference of means is beyond the samples' spread. */
static void report_paired(FILE *report, const score_sums *sums, const eval_volumes_options *opt, const int *best,
                          bool against_oracle)
{
    fprintf(report, "\npaired against the truth: each column minus %s on the same samples (mean +- standard error; "
                    "samples above)\n",
            against_oracle ? "the classic TW at its best r" : "no correction");
    for (int metric = 0; metric < 2; metric++) {
        fprintf(report, "%-10s |", metric ? "MS-SSIM" : "PSNR (dB)");
        if (!against_oracle)
            fprintf(report, " %26s", "TW (best r)");
        for (int mi = 0; mi < opt->nmodels; mi++)
            fprintf(report, " %26s", opt->labels[mi]);
        fprintf(report, "\n");
        for (int c = 0; c < N_COND; c++) {
            fprintf(report, "%-10s |", cond_names[c]);
            const int base = against_oracle ? M_SWEEP0 + best[c] : M_NONE;
            for (int col = against_oracle ? 0 : -1; col < opt->nmodels; col++) {
                const int m = col < 0 ? M_SWEEP0 + best[c] : M_MODEL0 + col;
                const paired p = paired_difference(sums, c, m, base, 0, metric);
                char cell[64];
                if (metric)
                    snprintf(cell, sizeof cell, "%+.5f +- %.5f %2d/%-2d", p.mean, p.se, p.above, p.n);
                else
                    snprintf(cell, sizeof cell, "%+.3f +- %.3f %2d/%-2d", p.mean, p.se, p.above, p.n);
                fprintf(report, " %26s", cell);
            }
            fprintf(report, "\n");
        }
    }
}

/* The sweep's best r per condition against reference ref, by PSNR. */
static int best_sweep(const score_sums *sums, int c, int ref)
{
    int best = 0;
    for (int k = 1; k < EVAL_VOLUMES_SWEEP; k++)
        if (mean_of(&sums->s[c][M_SWEEP0 + k][ref]).psnr > mean_of(&sums->s[c][M_SWEEP0 + best][ref]).psnr)
            best = k;
    return best;
}

int eval_motion_volumes(const slfm_optics *o, const slfm_psf *psf, const eval_volumes_options *opt, FILE *report,
                        json_t **out)
{
    *out = NULL;
    if (opt->nmodels < 0 || opt->nmodels > EVAL_VOLUMES_MAX_MODELS || opt->samples < 1 || opt->lenslets < 1)
        return slfm_fail("eval-motion volumes: %d models (0..%d), %d samples, %d lenslets", opt->nmodels,
                         EVAL_VOLUMES_MAX_MODELS, opt->samples, opt->lenslets);
    reconstructor r;
    memset(&r, 0, sizeof r);
    slfm_serenet_options_default(&r.opt);
    r.opt.depth_margin = opt->depth_margin;
    if (slfm_serenet_load(opt->serenet_path, &r.net) != 0)
        return -1;
    int rc = -1;
    const int V = r.net.nviews, D = psf->ndepths, c0 = o->nnum / 2;
    int *views = malloc(sizeof(int) * (size_t)V);
    float *shift = malloc(sizeof(float) * (size_t)V * D * 2);
    motion_sim *ms = NULL;
    float *work = NULL;
    float *still = NULL;
    score_sums *sums = calloc(1, sizeof *sums);
    const size_t nper = (size_t)N_COND * M_COUNT * 2 * 2 * opt->samples;
    if (sums)
        sums->per_sample = malloc(sizeof(double) * nper);
    if (!views || !shift || !sums || !sums->per_sample) {
        slfm_fail("eval-motion volumes: out of memory");
        goto done;
    }
    sums->samples = opt->samples;
    for (size_t k = 0; k < nper; k++)
        sums->per_sample[k] = NAN;
    if (r.net.nnum != o->nnum || r.net.scan != o->scan) {
        slfm_fail("eval-motion volumes: %s is for nnum %d, scan %d; the preset has %d, %d", opt->serenet_path,
                  r.net.nnum, r.net.scan, o->nnum, o->scan);
        goto done;
    }
    /* The model's channels, in its order, as indices into the PSF's views; their centroid shifts in
     * measurement pixels. */
    for (int ch = 0; ch < V; ch++) {
        const int u = r.net.view_index[ch] / o->nnum - c0, v = r.net.view_index[ch] % o->nnum - c0;
        if ((views[ch] = motion_sim_view_index(psf, u, v)) < 0) {
            slfm_fail("eval-motion volumes: the PSF lacks view (%d, %d) that %s reads", u, v, opt->serenet_path);
            goto done;
        }
        for (int d = 0; d < D; d++)
            for (int k = 0; k < 2; k++)
                shift[((size_t)ch * D + d) * 2 + k] =
                    psf->centroid[((size_t)views[ch] * D + d) * 2 + k] * (float)o->scan / (float)o->nnum;
    }
    if (motion_sim_create(o, psf, opt->lenslets, views, V, &ms) != 0)
        goto done;
    const int mh = opt->lenslets * o->scan;
    const size_t n = (size_t)V * mh * mh;
    r.shift = shift;
    r.vh = mh;
    r.D = D;
    r.H = r.W = opt->lenslets * o->nnum;
    const size_t nvol = (size_t)D * r.H * r.W;
    work = malloc(sizeof(float) * n);
    r.scaled = malloc(sizeof(float) * nvol);
    if (!work || !r.scaled) {
        slfm_fail("eval-motion volumes: out of memory for %d views of %dx%d", V, mh, mh);
        goto done;
    }
    const eval_motion_cases cases = {.lenslets = opt->lenslets, .seed = opt->seed, .photons = opt->photons,
                                     .rigid_px = opt->rigid_px, .nonrigid_px = opt->nonrigid_px};
    const double t0 = cli_now_s();
    rc = 0;
    for (int s = 0; s < opt->samples && rc == 0; s++)
        for (int c = 0; c < N_COND && rc == 0; c++) {
            /* The view-level evaluation's cases, on this view size. */
            motion_sim_options so;
            eval_motion_case_options(&cases, s, c, &so);
            motion_sim_result res;
            if ((rc = motion_sim_run(ms, &so, &res)) != 0)
                break;
            int d, h, w;
            r.truth = motion_sim_sample_volume(ms, &d, &h, &w);
            int oh, ow;
            rc = slfm_serenet_reconstruct(&r.net, res.static_clean, mh, mh, shift, D, &r.opt, NULL, &still, &oh, &ow);
            r.still = still;
            if (rc == 0) {
                float mn, mx;
                slfm_minmax(still, nvol, &mn, &mx);
                r.still_usable = mx > 0;
                if (!r.still_usable)
                    fprintf(stderr, "slfm eval-motion: volumes, sample %d: SeReNet's still reconstruction is all zero: "
                                    "left out of the comparison against it\n", s + 1);
            }
            if (rc == 0 && (d != D || h != r.H || w != r.W || oh != r.H || ow != r.W))
                rc = slfm_fail("eval-motion volumes: volume %dx%dx%d, reconstruction %dx%d, expected %dx%dx%d", d, h,
                               w, oh, ow, D, r.H, r.W);
            const float *input = c == 0 ? res.static_noisy : res.moving;
            if (rc == 0)
                rc = reconstruct_and_score(&r, res.static_clean, s, c, M_STILL, sums);
            if (rc == 0)
                rc = reconstruct_and_score(&r, input, s, c, M_NONE, sums);
            for (int k = 0; k < EVAL_VOLUMES_SWEEP && rc == 0; k++) {
                rc = slfm_motion_correct(opt->classic[k], input, V, mh, mh, work, NULL);
                if (rc == 0)
                    rc = reconstruct_and_score(&r, work, s, c, M_SWEEP0 + k, sums);
            }
            for (int mi = 0; mi < opt->nmodels && rc == 0; mi++) {
                rc = slfm_motion_correct(opt->nets[mi], input, V, mh, mh, work, NULL);
                if (rc == 0)
                    rc = reconstruct_and_score(&r, work, s, c, M_MODEL0 + mi, sums);
            }
            if (rc == 0)
                fprintf(stderr, "slfm eval-motion: volumes, sample %d (%s) %s done (%.0f s)\n", s + 1,
                        slfm_sample_kind_name(so.sample.kind), cond_names[c], cli_now_s() - t0);
            free(still);
            still = NULL;
            r.still = r.truth = NULL;
            motion_sim_result_free(&res);
        }
    if (rc != 0)
        goto done;

    fprintf(report, "\nVolumes: SeReNet %s (depth margin %d) on all %d views of %dx%d (%d lenslets) -> %dx%dx%d; the "
                    "same samples, motion and noise seeds at this view size\n",
            opt->serenet_path, opt->depth_margin, V, mh, mh, opt->lenslets, D, r.H, r.W);
    fprintf(report, "scored after the least-squares intensity scale; classic TW at its best global r per condition and "
                    "reference (by PSNR)\n");
    json_t *jr = json_array();
    for (int ref = 0; ref < 2; ref++) {
        fprintf(report, "\n%s\n", ref ? "against SeReNet's reconstruction of the still, noise-free views (motion and "
                                        "noise only)"
                                      : "against the truth (the unwarped sample volume)");
        for (int metric = 0; metric < 2; metric++) {
            fprintf(report, "%-10s | %9s %8s %13s", metric ? "MS-SSIM" : "PSNR (dB)", ref ? "" : "still", "none",
                    "TW (best r)");
            for (int mi = 0; mi < opt->nmodels; mi++)
                fprintf(report, " %8s", opt->labels[mi]);
            fprintf(report, "\n");
            for (int c = 0; c < N_COND; c++) {
                const int b = best_sweep(sums, c, ref);
                const score st_m = mean_of(&sums->s[c][M_STILL][0]), no_m = mean_of(&sums->s[c][M_NONE][ref]),
                            tw_m = mean_of(&sums->s[c][M_SWEEP0 + b][ref]);
                const score *st = &st_m, *no = &no_m, *tw = &tw_m;
                if (metric == 0) {
                    if (ref)
                        fprintf(report, "%-10s | %9s %8.2f %7.2f r=%.1f", cond_names[c], "", no->psnr, tw->psnr, b / 10.0);
                    else
                        fprintf(report, "%-10s | %9.2f %8.2f %7.2f r=%.1f", cond_names[c], st->psnr, no->psnr, tw->psnr,
                                b / 10.0);
                } else {
                    if (ref)
                        fprintf(report, "%-10s | %9s %8.4f %7.4f r=%.1f", cond_names[c], "", no->ms_ssim, tw->ms_ssim,
                                b / 10.0);
                    else
                        fprintf(report, "%-10s | %9.4f %8.4f %7.4f r=%.1f", cond_names[c], st->ms_ssim, no->ms_ssim,
                                tw->ms_ssim, b / 10.0);
                }
                for (int mi = 0; mi < opt->nmodels; mi++) {
                    const score ns = mean_of(&sums->s[c][M_MODEL0 + mi][ref]);
                    fprintf(report, metric ? " %8.4f" : " %8.2f", metric ? ns.ms_ssim : ns.psnr);
                }
                fprintf(report, "\n");
            }
        }
        if (ref)
            for (int c = 0; c < N_COND; c++)
                if (sums->s[c][M_NONE][1].n < opt->samples)
                    fprintf(report, "(%s: %d of %d samples; the others' still reconstructions are all zero)\n",
                            cond_names[c], sums->s[c][M_NONE][1].n, opt->samples);
    }
    int best[N_COND];
    for (int c = 0; c < N_COND; c++)
        best[c] = best_sweep(sums, c, 0);
    report_paired(report, sums, opt, best, false);
    report_paired(report, sums, opt, best, true);
    for (int c = 0; c < N_COND; c++) {
        json_t *row = json_pack("{s:s}", "condition", cond_names[c]);
        json_object_set_new(row, "still_clean", json_pack("{s:o}", "truth", score_json(sums, c, M_STILL, 0)));
        json_object_set_new(row, "none", json_pack("{s:o, s:o}", "truth", score_json(sums, c, M_NONE, 0), "still",
                                                   score_json(sums, c, M_NONE, 1)));
        json_t *sweep = json_array();
        for (int k = 0; k < EVAL_VOLUMES_SWEEP; k++)
            json_array_append_new(sweep, json_pack("{s:f, s:o, s:o}", "r", k / 10.0, "truth",
                                                   score_json(sums, c, M_SWEEP0 + k, 0), "still",
                                                   score_json(sums, c, M_SWEEP0 + k, 1)));
        json_object_set_new(row, "tw_sweep", sweep);
        json_object_set_new(row, "best_r_truth", json_real(best_sweep(sums, c, 0) / 10.0));
        json_object_set_new(row, "best_r_still", json_real(best_sweep(sums, c, 1) / 10.0));
        const int oracle = M_SWEEP0 + best[c];
        json_object_set_new(row, "best_r_truth_paired_none",
                            json_pack("{s:o, s:o}", "psnr", paired_json(paired_difference(sums, c, oracle, M_NONE, 0, 0)),
                                      "ms_ssim", paired_json(paired_difference(sums, c, oracle, M_NONE, 0, 1))));
        json_t *jm = json_array();
        for (int mi = 0; mi < opt->nmodels; mi++) {
            const int m = M_MODEL0 + mi;
            json_t *pairs = json_pack(
                "{s:{s:o, s:o}, s:{s:o, s:o}}", "none", "psnr", paired_json(paired_difference(sums, c, m, M_NONE, 0, 0)),
                "ms_ssim", paired_json(paired_difference(sums, c, m, M_NONE, 0, 1)), "tw_best", "psnr",
                paired_json(paired_difference(sums, c, m, oracle, 0, 0)), "ms_ssim",
                paired_json(paired_difference(sums, c, m, oracle, 0, 1)));
            json_array_append_new(jm, json_pack("{s:s, s:s, s:o, s:o, s:o}", "model", opt->model_names[mi], "label",
                                                opt->labels[mi], "truth", score_json(sums, c, m, 0), "still",
                                                score_json(sums, c, m, 1), "truth_paired", pairs));
        }
        json_object_set_new(row, "twnet", jm);
        json_array_append_new(jr, row);
    }
    *out = json_pack("{s:s, s:i, s:i, s:i, s:i, s:[i, i, i], s:o}", "serenet", opt->serenet_path, "depth_margin",
                     opt->depth_margin, "views", V, "view_size", mh, "lenslets", opt->lenslets, "volume", D, r.H, r.W,
                     "results", jr);
    if (!*out) {
        rc = slfm_fail("eval-motion volumes: out of memory for the JSON");
        goto done;
    }
    rc = 0;
done:
    free(still);
    free(work);
    free(r.scaled);
    free(views);
    free(shift);
    if (sums)
        free(sums->per_sample);
    free(sums);
    motion_sim_free(ms);
    slfm_serenet_free(&r.net);
    return rc;
}
