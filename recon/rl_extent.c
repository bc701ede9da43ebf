/* Occupied depths for RL: coherence votes unioned with a pilot RL (recon/rl_extent.h). */
#include "recon/rl_extent.h"

#include "recon/error.h"
#include "recon/projector.h"

#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

void slfm_rl_extent_options_default(slfm_rl_extent_options *opt)
{
    memset(opt, 0, sizeof *opt);
    slfm_depth_extent_options_default(&opt->votes);
    opt->pilot_iterations = 1;
    opt->plane_fraction = 0.1;
    opt->dim_fraction = 0.02;
    opt->noise_factor = 8;
}

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

static int cmp_float(const void *a, const void *b)
{
    const float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

/* P_d = max - median of each plane of vol [nd][plane]; tmp [plane]. */
static void plane_measures(const float *vol, int nd, size_t plane, float *tmp, double *p)
{
    for (int d = 0; d < nd; d++) {
        memcpy(tmp, vol + (size_t)d * plane, sizeof(float) * plane);
        qsort(tmp, plane, sizeof(float), cmp_float);
        const double med = (plane % 2) ? tmp[plane / 2] : 0.5 * ((double)tmp[plane / 2 - 1] + tmp[plane / 2]);
        p[d] = (double)tmp[plane - 1] - med;
    }
}

/* The votes' estimate (finite copies of the views, centroid shifts in measurement pixels). */
static int vote(const slfm_psf *psf, const float *views, int mh, int mw, const slfm_depth_extent_options *vo,
                slfm_depth_extent *e, double *hist)
{
    const size_t nin = (size_t)psf->nviews * mh * mw, ns = 2 * (size_t)psf->nviews * psf->ndepths;
    float *shift = malloc(sizeof(float) * ns), *clean = malloc(sizeof(float) * nin);
    if (!shift || !clean) {
        free(shift);
        free(clean);
        return slfm_fail("occupied depths: out of memory");
    }
    const float to_measure = (float)psf->optics.scan / (float)psf->optics.nnum;
    for (size_t i = 0; i < ns; i++)
        shift[i] = psf->centroid[i] * to_measure;
    memcpy(clean, views, sizeof(float) * nin);
    slfm_views_fill_nonfinite(clean, psf->nviews, (size_t)mh * mw);
    const int rc = slfm_depth_extent_estimate(clean, psf->views, psf->nviews, mh, mw, shift, psf->ndepths, vo, e, hist);
    free(shift);
    free(clean);
    return rc;
}

int slfm_rl_extent_estimate(const slfm_psf *psf, const slfm_rl_options *rl_opt, const float *views,
                            const slfm_rl_extent_options *opt, slfm_rl_extent *out, double *plane_measure,
                            double *votes, float *pilot_volume)
{
    return slfm_rl_extent_estimate_keep(psf, rl_opt, views, opt, out, plane_measure, votes, pilot_volume, NULL);
}

int slfm_rl_extent_estimate_keep(const slfm_psf *psf, const slfm_rl_options *rl_opt, const float *views,
                                 const slfm_rl_extent_options *opt_in, slfm_rl_extent *out, double *plane_measure,
                                 double *votes, float *pilot_volume, slfm_rl **pilot_rl)
{
    if (pilot_rl)
        *pilot_rl = NULL;
    slfm_rl_extent_options opt;
    slfm_rl_extent_options_default(&opt);
    if (opt_in) {
        opt.votes = opt_in->votes;
        if (opt_in->pilot_iterations != 0)
            opt.pilot_iterations = opt_in->pilot_iterations;
        if (opt_in->plane_fraction > 0)
            opt.plane_fraction = opt_in->plane_fraction;
        if (opt_in->dim_fraction > 0)
            opt.dim_fraction = opt_in->dim_fraction;
        if (opt_in->noise_factor > 0)
            opt.noise_factor = opt_in->noise_factor;
        opt.no_votes = opt_in->no_votes;
    }
    if (opt.pilot_iterations > SLFM_RL_EXTENT_MAX_PILOT)
        return slfm_fail("occupied depths: pilot_iterations %d: at most %d", opt.pilot_iterations, SLFM_RL_EXTENT_MAX_PILOT);
    if (!(opt.plane_fraction < 1) || !(opt.dim_fraction <= opt.plane_fraction) || !isfinite(opt.noise_factor))
        return slfm_fail("occupied depths: plane_fraction %g must be in (0, 1), dim_fraction %g at most plane_fraction, "
                         "noise_factor %g finite", opt.plane_fraction, opt.dim_fraction, opt.noise_factor);
    const int D = psf->ndepths;
    memset(out, 0, sizeof *out);
    out->votes_first = out->votes_last = out->pilot_first = out->pilot_last = -1;
    slfm_depth_extent *e = &out->extent;
    if (plane_measure)
        memset(plane_measure, 0, sizeof(double) * (size_t)D);
    const double tv = omp_get_wtime();
    if (vote(psf, views, rl_opt->mheight, rl_opt->mwidth, &opt.votes, e, votes) != 0)
        return -1;
    out->votes_seconds = omp_get_wtime() - tv;
    out->votes_first = e->signal_first;
    out->votes_last = e->signal_last;
    if (out->votes_first < 0)
        return 0; /* nothing above the noise floor: empty, and no pilot run */
    if (opt.pilot_iterations > 0) {
        const double t0 = omp_get_wtime();
        slfm_rl_options o = *rl_opt;
        o.iterations = opt.pilot_iterations;
        o.tolerance = 0;
        o.depth_first = 0;
        o.depth_count = 0;
        o.dao = false;
        o.on_iteration = NULL;
        o.on_iteration_ctx = NULL;
        slfm_rl *rl = NULL;
        if (slfm_rl_create(psf, &o, &rl) != 0) {
            slfm_error_prefix("occupied depths: pilot");
            return -1;
        }
        const double t_created = omp_get_wtime();
        int d, h, w;
        slfm_rl_geometry(rl, &d, &h, &w);
        const size_t plane = (size_t)h * w;
        float *vol = pilot_volume ? pilot_volume : malloc(sizeof(float) * plane * D);
        float *tmp = malloc(sizeof(float) * plane);
        double *p = malloc(sizeof(double) * D), *q = malloc(sizeof(double) * D);
        slfm_rl_report rep;
        int rc = -1;
        if (!vol || !tmp || !p || !q)
            slfm_fail("occupied depths: pilot: out of memory");
        else if (slfm_rl_run(rl, views, NULL, vol, false, NULL, &rep) != 0)
            slfm_error_prefix("occupied depths: pilot");
        else
            rc = 0;
        if (rc == 0) { /* the report's arrays live in the RL object */
            out->pilot_setup_seconds = t_created - t0 + rep.setup_seconds;
            out->pilot_iterate_seconds = rep.iterations && !rep.empty ? rep.seconds[rep.iterations - 1] - rep.setup_seconds : 0;
        }
        if (rc == 0)
            for (int k = 0; k < rep.iterations && !rep.empty; k++) {
                out->pilot_rel_change[k] = rep.rel_change[k];
                out->pilot_iteration_seconds[k] = rep.seconds[k];
            }
        if (rc == 0 && pilot_rl)
            *pilot_rl = rl; /* the caller's now */
        else
            slfm_rl_free(rl);
        if (rc == 0) {
            out->pilot_iterations = rep.iterations;
            plane_measures(vol, D, plane, tmp, p);
            double hi = 0;
            for (int k = 0; k < D; k++)
                hi = fmax(hi, p[k]);
            /* The typical empty plane: the lower quartile of the measures. */
            memcpy(q, p, sizeof(double) * (size_t)D);
            qsort(q, (size_t)D, sizeof(double), cmp_double);
            out->pilot_peak = hi;
            out->pilot_quartile = q[D / 4];
            if (!rep.empty && hi > opt.noise_factor * out->pilot_quartile) {
                const double thr = fmin(opt.plane_fraction * hi, fmax(opt.dim_fraction * hi, opt.noise_factor * out->pilot_quartile));
                out->pilot_threshold = thr;
                for (int k = 0; k < D; k++)
                    if (p[k] > thr) {
                        if (out->pilot_first < 0)
                            out->pilot_first = k;
                        out->pilot_last = k;
                    }
            }
            if (plane_measure)
                memcpy(plane_measure, p, sizeof(double) * (size_t)D);
        }
        if (!pilot_volume)
            free(vol);
        free(tmp);
        free(p);
        free(q);
        if (rc != 0)
            return -1;
        out->pilot_seconds = omp_get_wtime() - t0;
    }
    /* The range: the votes' and the pilot's (or the pilot's alone), widened by the margin. */
    int first = out->votes_first, last = out->votes_last;
    if (out->pilot_first >= 0) {
        if (opt.no_votes || out->pilot_first < first)
            first = out->pilot_first;
        if (opt.no_votes || out->pilot_last > last)
            last = out->pilot_last;
    }
    const int margin = opt.votes.margin >= 0 ? opt.votes.margin : 2;
    e->signal_first = first;
    e->signal_last = last;
    e->first = first - margin > 0 ? first - margin : 0;
    const int top = last + margin < D - 1 ? last + margin : D - 1;
    e->count = top - e->first + 1;
    return 0;
}

/* A new RL object's setup (create, the sensitivities' back projections and OTFs) in iterations over the
 * same depths: measured 2.6 on the 63x-1.4 trade data (15^2 views, 67 of 101 planes: 0.53 s against
 * 0.21 s an iteration, one thread); 2 errs towards sharing. */
static const double FRESH_SETUP_ITERATIONS = 2.0;

int slfm_rl_extent_continue(const slfm_psf *psf, slfm_rl **pilot_rl, const slfm_rl_options *o,
                            slfm_rl_continue_mode mode, slfm_rl **out, bool *shared)
{
    *out = NULL;
    if (shared)
        *shared = false;
    if (mode < SLFM_RL_CONTINUE_AUTO || mode > SLFM_RL_CONTINUE_FRESH)
        return slfm_fail("occupied depths: unknown continuation mode %d", (int)mode);
    bool share = pilot_rl && *pilot_rl && mode != SLFM_RL_CONTINUE_FRESH;
    if (share && mode == SLFM_RL_CONTINUE_AUTO) {
        /* The pilot's grid fits its largest kernel; the modelled depths' own may be smaller (a central range
         * on a large frame), and every remaining iteration then costs the area ratio more. */
        slfm_rl_plan plan;
        slfm_rl_planned(*pilot_rl, &plan);
        const slfm_projector_options po = {.depth_first = o->depth_first, .depth_count = o->depth_count,
                                           .height = plan.height, .width = plan.width};
        int fh, fw;
        if (slfm_projector_grid(psf, &po, &fh, &fw) != 0)
            return slfm_error_prefix("occupied depths: continuation");
        const double ratio = (double)plan.fft_h * plan.fft_w / ((double)fh * fw);
        const int iters = o->iterations ? o->iterations : 10;
        share = iters * (ratio - 1) <= FRESH_SETUP_ITERATIONS;
    }
    if (share) {
        if (slfm_rl_narrow(*pilot_rl, o) == 0) {
            *out = *pilot_rl;
            *pilot_rl = NULL;
            if (shared)
                *shared = true;
            return 0;
        }
        if (mode == SLFM_RL_CONTINUE_SHARED)
            return slfm_error_prefix("occupied depths: continuation");
        /* AUTO: a new object (e.g. the pilot's buffers could not grow). */
    }
    if (pilot_rl) {
        slfm_rl_free(*pilot_rl);
        *pilot_rl = NULL;
    }
    if (slfm_rl_create(psf, o, out) != 0)
        return slfm_error_prefix("occupied depths: continuation");
    return 0;
}

json_t *slfm_rl_extent_json(const slfm_rl_extent *e, const double *z_um)
{
    json_t *j = json_object();
    json_object_set_new(j, "pilot_iterations", json_integer(e->pilot_iterations));
    json_object_set_new(j, "votes_seconds", json_real(e->votes_seconds));
    json_object_set_new(j, "pilot_seconds", json_real(e->pilot_seconds));
    json_object_set_new(j, "votes_um", e->votes_first >= 0 ? json_pack("[ff]", z_um[e->votes_first], z_um[e->votes_last])
                                                          : json_null());
    json_object_set_new(j, "pilot_um", e->pilot_first >= 0 ? json_pack("[ff]", z_um[e->pilot_first], z_um[e->pilot_last])
                                                          : json_null());
    return j;
}
