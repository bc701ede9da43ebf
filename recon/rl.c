/* Richardson-Lucy along angular PSFs: sequential, simultaneous and standard variants, trust masks, DAO
 * (see rl.h for the model, the variants and the epsilon policy). */
#include "recon/rl.h"

#include "recon/error.h"
#include "recon/projector.h"

#include <float.h>
#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

enum { SUM_BLOCK = 16384 };
/* Loops over fewer elements run on one thread: a parallel region's barrier costs more than the work
 * (and far more on a loaded machine, where spinning threads get descheduled). */
static const size_t PAR_MIN = 1 << 15;
static const float FORWARD_EPS = 1e-7f;     /* of the brightest (normalised) measurement */
static const double SENSITIVITY_EPS = 1e-6; /* of the largest sensitivity */
static const size_t DEFAULT_SENS_CACHE = (size_t)2 << 30;

struct slfm_rl {
    const slfm_psf *psf;
    slfm_rl_options opt;
    int d0, nd;                  /* the depths reconstructed (slfm_rl_narrow may narrow them) */
    int cd0, cnd;                /* the depths planned in create */
    size_t cap_meas, cap_vol, cap_S, cap_smax, cap_blocks; /* allocated elements (narrow reuses them) */
    int cap_iters;
    int ch, cw, cy0, cx0;        /* canvas (measurement grid) and its origin in the input */
    int H, W;                    /* canvas volume grid */
    int rh, rw, rvy0, rvx0;      /* roi on the volume grid and its offset in the canvas volume */
    int nsel, *sel;              /* used views (psf indices), spiral order */
    double *weight, *energy;     /* [nsel] */
    unsigned char *active;       /* [nsel] any trusted sample in this run */
    slfm_projector *proj;
    slfm_dao *dao;
    size_t mplane, vsize;
    float *y, *m, *f, *q, *yw;   /* [nsel][mplane] (yw only with DAO) */
    float *X, *B, *Xprev, *S;    /* volumes; S [nsel] volumes when cached, else 1 */
    float *smax;                 /* [nsel] or [1] */
    bool sens_cached;            /* per-view sensitivities kept */
    bool sens_valid_ones;        /* S holds the sensitivities of an all-ones mask */
    double *blocks;              /* deterministic reduction scratch */
    double *rel, *nll, *secs;    /* [iterations] */
    double scale, floor_value;
    bool have_volume;
    slfm_rl_report report;
};

static double now_s(void)
{
    struct timespec t;
    clock_gettime(CLOCK_MONOTONIC, &t);
    return (double)t.tv_sec + 1e-9 * (double)t.tv_nsec;
}

void slfm_rl_options_default(slfm_rl_options *opt)
{
    memset(opt, 0, sizeof *opt);
    opt->variant = SLFM_RL_SEQUENTIAL;
    opt->iterations = 10;
    opt->min_view_energy = 0.02;
    opt->relaxation = 1;
    opt->floor_rel = 1e-6;
    opt->dao_first_iteration = 2;
    slfm_dao_options_default(&opt->dao_options);
}

void slfm_rl_free(slfm_rl *rl)
{
    if (!rl)
        return;
    slfm_projector_free(rl->proj);
    slfm_dao_free(rl->dao);
    free(rl->sel);
    free(rl->weight);
    free(rl->energy);
    free(rl->active);
    free(rl->y);
    free(rl->m);
    free(rl->f);
    free(rl->q);
    free(rl->yw);
    free(rl->X);
    free(rl->B);
    free(rl->Xprev);
    free(rl->S);
    free(rl->smax);
    free(rl->blocks);
    free(rl->rel);
    free(rl->nll);
    free(rl->secs);
    free(rl);
}

static int threads_of(const slfm_rl *rl) { return rl->opt.threads ? rl->opt.threads : omp_get_max_threads(); }

static int select_views(slfm_rl *rl)
{
    const slfm_psf *psf = rl->psf;
    const double r2 = psf->optics.view_radius * psf->optics.view_radius;
    int limit = rl->opt.max_views > 0 && rl->opt.max_views < psf->nviews ? rl->opt.max_views : psf->nviews;
    double emax = 0;
    for (int a = 0; a < psf->nviews; a++) {
        double e = 0;
        for (int d = rl->d0; d < rl->d0 + rl->nd; d++) {
            const float *k = slfm_psf_kernel(psf, a, d);
            const size_t n = (size_t)slfm_psf_side(psf, d) * slfm_psf_side(psf, d);
            for (size_t i = 0; i < n; i++)
                e += k[i];
        }
        rl->energy[a] = e;
        if (a < limit && e > emax)
            emax = e;
    }
    if (!(emax > 0))
        return slfm_fail("rl: the psf's kernels hold no light over depths %d..%d", rl->d0, rl->d0 + rl->nd - 1);
    rl->nsel = 0;
    for (int a = 0; a < limit; a++) {
        const slfm_view *v = &psf->views[a];
        if ((double)v->u * v->u + (double)v->v * v->v > r2 + 1e-9)
            continue;
        if (rl->energy[a] < rl->opt.min_view_energy * emax)
            continue;
        rl->sel[rl->nsel] = a;
        rl->weight[rl->nsel] = rl->opt.variant == SLFM_RL_STANDARD ? 1.0 : rl->opt.relaxation * rl->energy[a] / emax;
        rl->nsel++;
    }
    if (rl->nsel == 0)
        return slfm_fail("rl: no view passes the pupil mask (radius %g) and the energy threshold %g",
                         psf->optics.view_radius, rl->opt.min_view_energy);
    return 0;
}

/* Validates opt (NULL: the defaults) into *o with the defaults filled in. */
static int normalize_options(const slfm_psf *psf, const slfm_rl_options *opt, slfm_rl_options *o)
{
    if (opt)
        *o = *opt;
    else
        slfm_rl_options_default(o);
    if (o->variant < SLFM_RL_SEQUENTIAL || o->variant > SLFM_RL_STANDARD)
        return slfm_fail("rl: unknown variant %d", (int)o->variant);
    if (o->iterations == 0)
        o->iterations = 10;
    if (o->iterations < 1 || o->iterations > 100000)
        return slfm_fail("rl: iterations %d must be within 1..100000", o->iterations);
    if (!(o->tolerance >= 0) || !isfinite(o->tolerance))
        return slfm_fail("rl: tolerance %g must be >= 0", o->tolerance);
    if (o->mheight < 1 || o->mwidth < 1)
        return slfm_fail("rl: the input views' size %d x %d must be positive", o->mheight, o->mwidth);
    if (o->depth_first < 0 || o->depth_first >= psf->ndepths || o->depth_count < 0 ||
        o->depth_count > psf->ndepths - o->depth_first)
        return slfm_fail("rl: depths %d + %d outside the psf's %d depths", o->depth_first, o->depth_count, psf->ndepths);
    if (o->min_view_energy < 0)
        o->min_view_energy = 0.02;
    if (o->relaxation == 0)
        o->relaxation = 1;
    if (!(o->relaxation > 0 && o->relaxation <= 1))
        return slfm_fail("rl: relaxation %g must be within (0, 1]", o->relaxation);
    if (o->floor_rel == 0)
        o->floor_rel = 1e-6;
    if (!(o->floor_rel > 0 && o->floor_rel < 1))
        return slfm_fail("rl: floor_rel %g must be within (0, 1)", o->floor_rel);
    if (!isfinite(o->background) || !(o->saturation >= 0) || !isfinite(o->saturation))
        return slfm_fail("rl: background %g and saturation %g must be finite (saturation >= 0)", o->background,
                         o->saturation);
    if (o->dao_first_iteration == 0)
        o->dao_first_iteration = 2;
    if (o->dao_first_iteration < 1)
        return slfm_fail("rl: dao_first_iteration %d must be >= 1", o->dao_first_iteration);
    if (o->threads < 0)
        return slfm_fail("rl: threads %d must be >= 0", o->threads);
    const int scan = psf->optics.scan, nnum = psf->optics.nnum;
    if (o->roi_h == 0 && o->roi_w == 0) {
        if (o->roi_y || o->roi_x)
            return slfm_fail("rl: roi origin (%d, %d) given without a size", o->roi_y, o->roi_x);
        o->roi_h = o->mheight;
        o->roi_w = o->mwidth;
    }
    if (o->roi_h < 1 || o->roi_w < 1 || o->roi_y < 0 || o->roi_x < 0 || o->roi_y + o->roi_h > o->mheight ||
        o->roi_x + o->roi_w > o->mwidth)
        return slfm_fail("rl: roi %d x %d at (%d, %d) does not fit the %d x %d views", o->roi_h, o->roi_w, o->roi_y,
                         o->roi_x, o->mheight, o->mwidth);
    if (o->roi_y % scan || o->roi_x % scan)
        return slfm_fail("rl: roi origin (%d, %d) must be a multiple of the scan %d (the sampling phase of the "
                         "volume grid)", o->roi_y, o->roi_x, scan);
    if (o->margin < 0 || o->margin % scan)
        return slfm_fail("rl: margin %d must be a non-negative multiple of the scan %d", o->margin, scan);
    if ((o->roi_h * nnum) % scan || (o->roi_w * nnum) % scan)
        return slfm_fail("rl: roi %d x %d must be whole scan cycles (multiples of %d) so that the volume grid is "
                         "integral", o->roi_h, o->roi_w, scan);
    return 0;
}

/* DAO over the selected views into *out. */
static int create_dao(const slfm_rl *rl, slfm_dao **out)
{
    slfm_view *v = malloc(sizeof *v * (size_t)rl->nsel);
    if (!v)
        return slfm_fail("rl: out of memory");
    for (int k = 0; k < rl->nsel; k++)
        v[k] = rl->psf->views[rl->sel[k]];
    slfm_dao_options dopt = rl->opt.dao_options;
    if (dopt.threads == 0)
        dopt.threads = rl->opt.threads;
    const int rc = slfm_dao_create(v, rl->nsel, rl->ch, rl->cw, &dopt, out);
    free(v);
    return rc != 0 ? slfm_error_prefix("rl") : 0;
}

/* Reallocates *buf to n elements of size bytes (contents kept); on failure *buf is unchanged. */
static int grow_to(void **buf, size_t n, size_t size)
{
    void *b = realloc(*buf, size * n);
    if (!b)
        return slfm_fail("rl: narrow: out of memory");
    *buf = b;
    return 0;
}

int slfm_rl_create(const slfm_psf *psf, const slfm_rl_options *opt, slfm_rl **out)
{
    *out = NULL;
    slfm_rl_options o;
    if (!psf)
        return slfm_fail("rl: no psf");
    if (normalize_options(psf, opt, &o) != 0)
        return -1;
    const int nnum = psf->optics.nnum, scan = psf->optics.scan;

    slfm_rl *rl = calloc(1, sizeof *rl);
    if (!rl)
        return slfm_fail("rl: out of memory");
    rl->psf = psf;
    rl->opt = o;
    rl->d0 = o.depth_first;
    rl->nd = o.depth_count ? o.depth_count : psf->ndepths - o.depth_first;
    rl->ch = o.roi_h + 2 * o.margin;
    rl->cw = o.roi_w + 2 * o.margin;
    rl->cy0 = o.roi_y - o.margin;
    rl->cx0 = o.roi_x - o.margin;
    rl->H = rl->ch * nnum / scan;
    rl->W = rl->cw * nnum / scan;
    rl->rh = o.roi_h * nnum / scan;
    rl->rw = o.roi_w * nnum / scan;
    rl->rvy0 = rl->rvx0 = o.margin * nnum / scan;
    rl->sel = malloc(sizeof(int) * (size_t)psf->nviews);
    rl->weight = malloc(sizeof(double) * (size_t)psf->nviews);
    rl->energy = malloc(sizeof(double) * (size_t)psf->nviews);
    rl->active = malloc((size_t)psf->nviews);
    if (!rl->sel || !rl->weight || !rl->energy || !rl->active) {
        slfm_rl_free(rl);
        return slfm_fail("rl: out of memory");
    }
    if (select_views(rl) != 0) {
        slfm_rl_free(rl);
        return -1;
    }
    const slfm_projector_options po = {.depth_first = rl->d0, .depth_count = rl->nd, .height = rl->H,
                                       .width = rl->W, .mheight = rl->ch, .mwidth = rl->cw,
                                       .otf_cache_bytes = o.otf_cache_bytes, .threads = o.threads};
    if (slfm_projector_create(psf, &po, &rl->proj) != 0) {
        slfm_rl_free(rl);
        return slfm_error_prefix("rl");
    }
    if (o.dao && create_dao(rl, &rl->dao) != 0) {
        slfm_rl_free(rl);
        return -1;
    }
    rl->mplane = (size_t)rl->ch * rl->cw;
    rl->vsize = (size_t)rl->nd * rl->H * rl->W;
    const size_t meas = rl->mplane * (size_t)rl->nsel;
    const size_t sens_bytes = sizeof(float) * rl->vsize * (size_t)rl->nsel;
    const size_t budget = o.sensitivity_cache_bytes ? o.sensitivity_cache_bytes : DEFAULT_SENS_CACHE;
    rl->sens_cached = o.variant == SLFM_RL_SEQUENTIAL && sens_bytes <= budget;
    const size_t nS = o.variant == SLFM_RL_SEQUENTIAL && rl->sens_cached ? (size_t)rl->nsel : 1;
    rl->y = malloc(sizeof(float) * meas);
    rl->m = malloc(sizeof(float) * meas);
    rl->f = malloc(sizeof(float) * meas);
    rl->q = malloc(sizeof(float) * meas);
    if (o.dao)
        rl->yw = malloc(sizeof(float) * meas);
    rl->X = malloc(sizeof(float) * rl->vsize);
    rl->B = malloc(sizeof(float) * rl->vsize);
    rl->Xprev = malloc(sizeof(float) * rl->vsize);
    rl->S = malloc(sizeof(float) * rl->vsize * nS);
    rl->smax = malloc(sizeof(float) * nS);
    const size_t big = rl->vsize > meas ? rl->vsize : meas;
    rl->blocks = malloc(sizeof(double) * (big / SUM_BLOCK + 2));
    rl->rel = malloc(sizeof(double) * (size_t)o.iterations);
    rl->nll = malloc(sizeof(double) * (size_t)o.iterations);
    rl->secs = malloc(sizeof(double) * (size_t)o.iterations);
    if (!rl->y || !rl->m || !rl->f || !rl->q || (o.dao && !rl->yw) || !rl->X || !rl->B || !rl->Xprev || !rl->S ||
        !rl->smax || !rl->blocks || !rl->rel || !rl->nll || !rl->secs) {
        slfm_rl_free(rl);
        return slfm_fail("rl: out of memory for a %d x %d x %d volume and %d views", rl->nd, rl->H, rl->W, rl->nsel);
    }
    rl->cd0 = rl->d0;
    rl->cnd = rl->nd;
    rl->cap_meas = meas;
    rl->cap_vol = rl->vsize;
    rl->cap_S = rl->vsize * nS;
    rl->cap_smax = nS;
    rl->cap_blocks = big / SUM_BLOCK + 2;
    rl->cap_iters = o.iterations;
    *out = rl;
    return 0;
}

static float max_of(const float *x, size_t n, int threads);

int slfm_rl_narrow(slfm_rl *rl, const slfm_rl_options *opt)
{
    slfm_rl_options o;
    if (!opt)
        return slfm_fail("rl: narrow: no options");
    if (normalize_options(rl->psf, opt, &o) != 0)
        return slfm_error_prefix("rl: narrow");
    const slfm_rl_options *c = &rl->opt;
    if (o.variant != c->variant || o.mheight != c->mheight || o.mwidth != c->mwidth || o.roi_y != c->roi_y ||
        o.roi_x != c->roi_x || o.roi_h != c->roi_h || o.roi_w != c->roi_w || o.margin != c->margin ||
        o.threads != c->threads || o.otf_cache_bytes != c->otf_cache_bytes ||
        o.sensitivity_cache_bytes != c->sensitivity_cache_bytes)
        return slfm_fail("rl: narrow: only the depths, iterations, tolerance, view selection, relaxation, levels, "
                         "floor, DAO and callback may change (variant, views' size, roi, margin, threads and "
                         "cache sizes are planned)");
    const int d0 = o.depth_first, nd = o.depth_count ? o.depth_count : rl->psf->ndepths - o.depth_first;
    if (d0 < rl->cd0 || d0 + nd > rl->cd0 + rl->cnd)
        return slfm_fail("rl: narrow: depths %d..%d outside the planned %d..%d", d0, d0 + nd - 1, rl->cd0,
                         rl->cd0 + rl->cnd - 1);
    /* The old selection, to restore on failure and to find the sensitivities to keep. */
    const int nv = rl->psf->nviews, old_nsel = rl->nsel, old_d0 = rl->d0, old_nd = rl->nd;
    int *old_sel = malloc(sizeof(int) * (size_t)nv);
    double *old_w = malloc(sizeof(double) * (size_t)nv), *old_e = malloc(sizeof(double) * (size_t)nv);
    if (!old_sel || !old_w || !old_e) {
        free(old_sel);
        free(old_w);
        free(old_e);
        return slfm_fail("rl: narrow: out of memory");
    }
    memcpy(old_sel, rl->sel, sizeof(int) * (size_t)nv);
    memcpy(old_w, rl->weight, sizeof(double) * (size_t)nv);
    memcpy(old_e, rl->energy, sizeof(double) * (size_t)nv);
    const slfm_rl_options old_opt = rl->opt;
    rl->opt = o;
    rl->d0 = d0;
    rl->nd = nd;
    int rc = select_views(rl);
    const size_t plane = (size_t)rl->H * rl->W, vsize = (size_t)nd * plane;
    const size_t meas = rl->mplane * (size_t)rl->nsel;
    const size_t sens_bytes = sizeof(float) * vsize * (size_t)rl->nsel;
    const size_t budget = o.sensitivity_cache_bytes ? o.sensitivity_cache_bytes : DEFAULT_SENS_CACHE;
    const bool seq = o.variant == SLFM_RL_SEQUENTIAL;
    const bool cache = seq && sens_bytes <= budget;
    const size_t nS = cache ? (size_t)rl->nsel : 1;
    const size_t big = vsize > meas ? vsize : meas;
    /* Buffers grow only when the selection does (the volume can only shrink). */
    if (rc == 0 && meas > rl->cap_meas) {
        rc = grow_to((void **)&rl->y, meas, sizeof(float)) || grow_to((void **)&rl->m, meas, sizeof(float)) ||
                     grow_to((void **)&rl->f, meas, sizeof(float)) || grow_to((void **)&rl->q, meas, sizeof(float)) ||
                     (rl->yw && grow_to((void **)&rl->yw, meas, sizeof(float)))
                 ? -1 : 0;
        if (rc == 0)
            rl->cap_meas = meas;
    }
    if (rc == 0 && big / SUM_BLOCK + 2 > rl->cap_blocks) {
        rc = grow_to((void **)&rl->blocks, big / SUM_BLOCK + 2, sizeof(double));
        if (rc == 0)
            rl->cap_blocks = big / SUM_BLOCK + 2;
    }
    if (rc == 0 && o.iterations > rl->cap_iters) {
        rc = grow_to((void **)&rl->rel, (size_t)o.iterations, sizeof(double)) ||
                     grow_to((void **)&rl->nll, (size_t)o.iterations, sizeof(double)) ||
                     grow_to((void **)&rl->secs, (size_t)o.iterations, sizeof(double))
                 ? -1 : 0;
        if (rc == 0)
            rl->cap_iters = o.iterations;
    }
    if (rc == 0 && nS > rl->cap_smax) {
        rc = grow_to((void **)&rl->smax, nS, sizeof(float));
        if (rc == 0)
            rl->cap_smax = nS;
    }
    /* Sensitivities kept: each view's over the new depths is a slice of its old one (the projector's
     * back projection is per depth plane). Views keep their spiral order, so every slice moves down. */
    bool keep = rc == 0 && seq && rl->sens_cached && cache && rl->sens_valid_ones && d0 >= old_d0 &&
                d0 + nd <= old_d0 + old_nd; /* slices exist only within the depths they were computed for */
    int *from = NULL;
    if (keep) {
        from = malloc(sizeof(int) * (size_t)rl->nsel);
        if (!from) {
            rc = slfm_fail("rl: narrow: out of memory");
            keep = false;
        }
        for (int k = 0, j = 0; keep && k < rl->nsel; k++) {
            while (j < old_nsel && old_sel[j] != rl->sel[k])
                j++;
            if (j == old_nsel)
                keep = false; /* a view the old depths did not select: recompute them all */
            else
                from[k] = j;
        }
    }
    if (rc == 0 && vsize * nS > rl->cap_S) {
        rc = grow_to((void **)&rl->S, vsize * nS, sizeof(float));
        if (rc == 0)
            rl->cap_S = vsize * nS;
    }
    if (rc == 0)
        rc = slfm_projector_set_depths(rl->proj, d0, nd) != 0 ? slfm_error_prefix("rl: narrow") : 0;
    slfm_dao *dao = NULL;
    if (rc == 0 && o.dao) {
        if (!rl->yw) {
            rl->yw = malloc(sizeof(float) * rl->cap_meas);
            if (!rl->yw)
                rc = slfm_fail("rl: narrow: out of memory");
        }
        if (rc == 0)
            rc = create_dao(rl, &dao);
    }
    if (rc != 0) {
        /* Back to the old depths and selection (the grown buffers stay: they are only larger). */
        free(from);
        rl->opt = old_opt;
        rl->d0 = old_d0;
        rl->nd = old_nd;
        rl->nsel = old_nsel;
        memcpy(rl->sel, old_sel, sizeof(int) * (size_t)nv);
        memcpy(rl->weight, old_w, sizeof(double) * (size_t)nv);
        memcpy(rl->energy, old_e, sizeof(double) * (size_t)nv);
        slfm_projector_set_depths(rl->proj, old_d0, old_nd);
        free(old_sel);
        free(old_w);
        free(old_e);
        return -1;
    }
    slfm_dao_free(rl->dao);
    rl->dao = dao;
    if (keep) {
        const size_t off = (size_t)(d0 - old_d0) * plane;
        for (int k = 0; k < rl->nsel; k++) {
            memmove(rl->S + (size_t)k * vsize, rl->S + (size_t)from[k] * rl->vsize + off, sizeof(float) * vsize);
            rl->smax[k] = max_of(rl->S + (size_t)k * vsize, vsize, threads_of(rl));
        }
    } else {
        rl->sens_valid_ones = false;
    }
    rl->sens_cached = cache;
    rl->vsize = vsize;
    rl->have_volume = false;
    free(from);
    free(old_sel);
    free(old_w);
    free(old_e);
    return 0;
}

void slfm_rl_planned(const slfm_rl *rl, slfm_rl_plan *plan)
{
    slfm_projector_stats st;
    slfm_projector_get_stats(rl->proj, &st);
    *plan = (slfm_rl_plan){.depth_first = rl->cd0, .depth_count = rl->cnd, .height = rl->H, .width = rl->W,
                           .fft_h = st.fft_h, .fft_w = st.fft_w};
}

void slfm_rl_geometry(const slfm_rl *rl, int *depth, int *height, int *width)
{
    *depth = rl->nd;
    *height = rl->rh;
    *width = rl->rw;
}

int slfm_rl_views_used(const slfm_rl *rl) { return rl->nsel; }

int slfm_rl_view(const slfm_rl *rl, int k, double *weight)
{
    if (weight)
        *weight = rl->weight[k];
    return rl->sel[k];
}

const slfm_dao *slfm_rl_dao(const slfm_rl *rl) { return rl->dao; }

/* ---- Deterministic reductions: fixed blocks, summed in order (independent of the thread count). ---- */

static double sum_blocks(const slfm_rl *rl, size_t n)
{
    double s = 0;
    for (size_t b = 0; b < (n + SUM_BLOCK - 1) / SUM_BLOCK; b++)
        s += rl->blocks[b];
    return s;
}

/* Returns sum |X - Xprev| and sets *base = sum |Xprev|. */
static double rel_change(slfm_rl *rl, double *base)
{
    const size_t n = rl->vsize, nb = (n + SUM_BLOCK - 1) / SUM_BLOCK;
    double *tmp = rl->blocks;
#pragma omp parallel for schedule(static) num_threads(threads_of(rl)) if (n > PAR_MIN)
    for (size_t b = 0; b < nb; b++) {
        const size_t i1 = (b + 1) * SUM_BLOCK < n ? (b + 1) * SUM_BLOCK : n;
        double d = 0;
        for (size_t i = b * SUM_BLOCK; i < i1; i++)
            d += fabsf(rl->X[i] - rl->Xprev[i]);
        tmp[b] = d;
    }
    const double diff = sum_blocks(rl, n);
#pragma omp parallel for schedule(static) num_threads(threads_of(rl)) if (n > PAR_MIN)
    for (size_t b = 0; b < nb; b++) {
        const size_t i1 = (b + 1) * SUM_BLOCK < n ? (b + 1) * SUM_BLOCK : n;
        double d = 0;
        for (size_t i = b * SUM_BLOCK; i < i1; i++)
            d += fabsf(rl->Xprev[i]);
        tmp[b] = d;
    }
    *base = sum_blocks(rl, n);
    return diff;
}

/* For views [k0, k1): q = wq * m * meas / max(f, eps), returning the Poisson NLL sum m (f - y ln f).
 * Views are consecutive in the [nsel][mplane] arrays. */
static double ratio_and_nll(slfm_rl *rl, int k0, int k1, const float *meas, bool weighted)
{
    const size_t n0 = (size_t)k0 * rl->mplane, n = (size_t)(k1 - k0) * rl->mplane;
    const size_t nb = (n + SUM_BLOCK - 1) / SUM_BLOCK;
#pragma omp parallel for schedule(static) num_threads(threads_of(rl)) if (n > PAR_MIN)
    for (size_t b = 0; b < nb; b++) {
        const size_t i1 = (b + 1) * SUM_BLOCK < n ? (b + 1) * SUM_BLOCK : n;
        double nll = 0;
        for (size_t j = b * SUM_BLOCK; j < i1; j++) {
            const size_t i = n0 + j;
            const float mi = rl->m[i];
            const float fi = rl->f[i] > FORWARD_EPS ? rl->f[i] : FORWARD_EPS;
            const float wq = weighted ? (float)rl->weight[i / rl->mplane] : 1.0f;
            rl->q[i] = mi > 0 ? wq * mi * meas[i] / fi : 0.0f;
            if (mi > 0)
                nll += mi * ((double)fi - (rl->y[i] > 0 ? (double)rl->y[i] * log((double)fi) : 0.0));
        }
        rl->blocks[b] = nll;
    }
    return sum_blocks(rl, n);
}

static float max_of(const float *x, size_t n, int threads)
{
    float mx = 0;
#pragma omp parallel for schedule(static) num_threads(threads) reduction(max : mx) if (n > PAR_MIN)
    for (size_t i = 0; i < n; i++)
        mx = x[i] > mx ? x[i] : mx;
    return mx;
}

/* X <- max(X (1 - w + w c), floor), c = B / S where S > eps, else 1. */
static void update_volume(slfm_rl *rl, const float *S, float smax, double w)
{
    const float eps = (float)(SENSITIVITY_EPS * smax), fl = (float)rl->floor_value;
    const float wf = (float)w, keep = (float)(1 - w);
    float *X = rl->X;
    const float *B = rl->B;
#pragma omp parallel for schedule(static) num_threads(threads_of(rl)) if (rl->vsize > PAR_MIN)
    for (size_t i = 0; i < rl->vsize; i++) {
        const float c = S[i] > eps ? B[i] / S[i] : 1.0f;
        const float x = X[i] * (keep + wf * c);
        X[i] = x > fl ? x : fl;
    }
}

/* ---- Per-run steps ---- */

typedef struct {
    long long nonfinite, saturated, untrusted;
    float ymax;
    bool all_ones;
} prep_stats;

static void prepare(slfm_rl *rl, const float *measured, const float *trust, prep_stats *st)
{
    const int mh = rl->opt.mheight, mw = rl->opt.mwidth;
    const float bg = (float)rl->opt.background, sat = (float)rl->opt.saturation;
    long long nonfinite = 0, saturated = 0, untrusted = 0, not_one = 0;
    float ymax = 0;
#pragma omp parallel for schedule(static) num_threads(threads_of(rl)) if (rl->mplane * rl->nsel > PAR_MIN) \
    reduction(+ : nonfinite, saturated, untrusted, not_one) reduction(max : ymax)
    for (int k = 0; k < rl->nsel; k++) {
        const size_t in_off = (size_t)rl->sel[k] * mh * mw;
        float *y = rl->y + (size_t)k * rl->mplane, *m = rl->m + (size_t)k * rl->mplane;
        bool any = false;
        for (int i = 0; i < rl->ch; i++) {
            const int iy = rl->cy0 + i;
            for (int j = 0; j < rl->cw; j++) {
                const int ix = rl->cx0 + j;
                const size_t o = (size_t)i * rl->cw + j;
                float yv = 0, mv = 0;
                if (iy >= 0 && iy < mh && ix >= 0 && ix < mw) {
                    const float v = measured[in_off + (size_t)iy * mw + ix];
                    if (!isfinite(v)) {
                        nonfinite++;
                    } else if (sat > 0 && v >= sat) {
                        saturated++;
                    } else {
                        float t = trust ? trust[in_off + (size_t)iy * mw + ix] : 1.0f;
                        t = isfinite(t) ? (t < 0 ? 0 : t > 1 ? 1 : t) : 0;
                        mv = t;
                        yv = v - bg > 0 ? v - bg : 0;
                    }
                }
                if (!(mv > 0)) {
                    untrusted++;
                    yv = 0;
                }
                not_one += mv != 1;
                y[o] = yv;
                m[o] = mv;
                any |= mv > 0;
                if (mv > 0 && yv > ymax)
                    ymax = yv;
            }
        }
        rl->active[k] = any;
    }
    st->nonfinite = nonfinite;
    st->saturated = saturated;
    st->untrusted = untrusted;
    st->ymax = ymax;
    st->all_ones = not_one == 0;
}

static int compute_sensitivities(slfm_rl *rl)
{
    const int T = threads_of(rl);
    if (rl->opt.variant == SLFM_RL_SEQUENTIAL) {
        if (!rl->sens_cached)
            return 0;
        for (int k = 0; k < rl->nsel; k++) {
            float *S = rl->S + (size_t)k * rl->vsize;
            if (slfm_projector_backward(rl->proj, rl->m + (size_t)k * rl->mplane, &rl->sel[k], 1, S) != 0)
                return -1;
            rl->smax[k] = max_of(S, rl->vsize, T);
        }
        return 0;
    }
    const size_t meas = rl->mplane * (size_t)rl->nsel;
#pragma omp parallel for schedule(static) num_threads(T) if (meas > PAR_MIN)
    for (size_t i = 0; i < meas; i++)
        rl->q[i] = (float)rl->weight[i / rl->mplane] * rl->m[i];
    if (slfm_projector_backward(rl->proj, rl->q, rl->sel, rl->nsel, rl->S) != 0)
        return -1;
    rl->smax[0] = max_of(rl->S, rl->vsize, T);
    return 0;
}

/* Uniform start: c = sum m y / sum_a <m_a, H_a 1>. */
static int uniform_start(slfm_rl *rl, double *c)
{
    const int T = threads_of(rl);
#pragma omp parallel for schedule(static) num_threads(T) if (rl->vsize > PAR_MIN)
    for (size_t i = 0; i < rl->vsize; i++)
        rl->B[i] = 1.0f;
    if (slfm_projector_forward(rl->proj, rl->B, rl->sel, rl->nsel, rl->f) != 0)
        return -1;
    const size_t n = rl->mplane * (size_t)rl->nsel, nb = (n + SUM_BLOCK - 1) / SUM_BLOCK;
    double my = 0;
#pragma omp parallel for schedule(static) num_threads(T) if (n > PAR_MIN)
    for (size_t b = 0; b < nb; b++) {
        const size_t i1 = (b + 1) * SUM_BLOCK < n ? (b + 1) * SUM_BLOCK : n;
        double s = 0;
        for (size_t i = b * SUM_BLOCK; i < i1; i++)
            s += (double)rl->m[i] * rl->f[i];
        rl->blocks[b] = s;
    }
    const double mf = sum_blocks(rl, n);
#pragma omp parallel for schedule(static) num_threads(T) if (n > PAR_MIN)
    for (size_t b = 0; b < nb; b++) {
        const size_t i1 = (b + 1) * SUM_BLOCK < n ? (b + 1) * SUM_BLOCK : n;
        double s = 0;
        for (size_t i = b * SUM_BLOCK; i < i1; i++)
            s += (double)rl->m[i] * rl->y[i];
        rl->blocks[b] = s;
    }
    my = sum_blocks(rl, n);
    if (!(mf > 0))
        return slfm_fail("rl: the forward model puts no light on the trusted samples");
    *c = my / mf;
    return 0;
}

static void write_output(const slfm_rl *rl, float *out, bool *clamped)
{
    bool cl = false;
    const double s = rl->scale;
#pragma omp parallel for schedule(static) num_threads(threads_of(rl)) reduction(| : cl) if (rl->vsize > PAR_MIN)
    for (int z = 0; z < rl->nd; z++)
        for (int y = 0; y < rl->rh; y++) {
            const float *src = rl->X + ((size_t)z * rl->H + y + rl->rvy0) * rl->W + rl->rvx0;
            float *dst = out + ((size_t)z * rl->rh + y) * rl->rw;
            for (int x = 0; x < rl->rw; x++) {
                double v = src[x] * s;
                if (!(v <= FLT_MAX)) { /* also catches NaN, which the floor and the epsilons exclude */
                    cl |= true;
                    v = isnan(v) ? 0 : FLT_MAX;
                }
                dst[x] = (float)v;
            }
        }
    if (clamped)
        *clamped = cl;
}

void slfm_rl_current_volume(const slfm_rl *rl, float *out)
{
    if (!rl->have_volume) {
        memset(out, 0, sizeof(float) * (size_t)rl->nd * rl->rh * rl->rw);
        return;
    }
    write_output(rl, out, NULL);
}

static int warm_start(slfm_rl *rl, const float *volume)
{
    const size_t n = (size_t)rl->nd * rl->rh * rl->rw;
    for (size_t i = 0; i < n; i++)
        if (!isfinite(volume[i]) || volume[i] < 0)
            return slfm_fail("rl: the warm-start volume has an invalid value (%g) at %zu", (double)volume[i], i);
    const float inv = (float)(1 / rl->scale), fl = (float)rl->floor_value;
#pragma omp parallel for schedule(static) num_threads(threads_of(rl)) if (rl->vsize > PAR_MIN)
    for (int z = 0; z < rl->nd; z++)
        for (int y = 0; y < rl->rh; y++) {
            float *dst = rl->X + ((size_t)z * rl->H + y + rl->rvy0) * rl->W + rl->rvx0;
            const float *src = volume + ((size_t)z * rl->rh + y) * rl->rw;
            for (int x = 0; x < rl->rw; x++) {
                const float v = src[x] * inv;
                dst[x] = v > fl ? v : fl;
            }
        }
    return 0;
}

/* DAO: model = H X for all views, measurements with untrusted samples filled from the model, maps
 * estimated, every view warped into yw. */
static int dao_step(slfm_rl *rl)
{
    const int T = threads_of(rl);
    if (slfm_projector_forward(rl->proj, rl->X, rl->sel, rl->nsel, rl->f) != 0)
        return -1;
    const size_t n = rl->mplane * (size_t)rl->nsel;
#pragma omp parallel for schedule(static) num_threads(T) if (n > PAR_MIN)
    for (size_t i = 0; i < n; i++)
        rl->q[i] = rl->m[i] * rl->y[i] + (1 - rl->m[i]) * rl->f[i];
    if (slfm_dao_estimate(rl->dao, rl->f, rl->q) != 0)
        return -1;
#pragma omp parallel for schedule(dynamic, 1) num_threads(T) if (n > PAR_MIN)
    for (int k = 0; k < rl->nsel; k++)
        slfm_dao_warp(rl->dao, k, rl->q + (size_t)k * rl->mplane, rl->yw + (size_t)k * rl->mplane);
    return 0;
}

static int run(slfm_rl *rl, const float *measured, const float *trust, float *volume, bool warm,
               const slfm_progress *progress, slfm_rl_report *report);

int slfm_rl_run(slfm_rl *rl, const float *measured, const float *trust, float *volume, bool warm,
                const slfm_progress *progress, slfm_rl_report *report)
{
    /* The thread count applies to everything underneath, including parallel regions that name no
     * count (the resize inside the projector's single-view calls would otherwise start a full team). */
    const int saved = omp_get_max_threads();
    omp_set_num_threads(threads_of(rl));
    const int rc = run(rl, measured, trust, volume, warm, progress, report);
    omp_set_num_threads(saved);
    return rc;
}

static int run(slfm_rl *rl, const float *measured, const float *trust, float *volume, bool warm,
               const slfm_progress *progress, slfm_rl_report *report)
{
    const double t0 = now_s();
    const int T = threads_of(rl);
    slfm_rl_report *rep = &rl->report;
    memset(rep, 0, sizeof *rep);
    rep->rel_change = rl->rel;
    rep->nll = rl->nll;
    rep->seconds = rl->secs;
    rep->views_used = rl->nsel;
    rep->sensitivities_cached = rl->sens_cached;
    rl->have_volume = false;
    if (report)
        *report = *rep;

    prep_stats st;
    prepare(rl, measured, trust, &st);
    rep->nonfinite_samples = st.nonfinite;
    rep->saturated_samples = st.saturated;
    rep->untrusted_samples = st.untrusted;
    if (st.nonfinite)
        slfm_warn("rl: %lld non-finite measurement sample(s) sanitised: trust 0 (excluded from the likelihood)",
                  st.nonfinite);
    if (!(st.ymax > 0)) {
        memset(volume, 0, sizeof(float) * (size_t)rl->nd * rl->rh * rl->rw);
        rep->empty = true;
        rep->setup_seconds = now_s() - t0;
        if (report)
            *report = *rep;
        return 0;
    }
    rl->scale = st.ymax;
    rep->scale = st.ymax;
    const size_t meas = rl->mplane * (size_t)rl->nsel;
    /* In double: 1 / ymax overflows float for denormal inputs. */
    const double inv = 1.0 / st.ymax;
#pragma omp parallel for schedule(static) num_threads(T) if (meas > PAR_MIN)
    for (size_t i = 0; i < meas; i++)
        rl->y[i] = (float)(rl->y[i] * inv);
    if (!(st.all_ones && rl->sens_valid_ones)) {
        rl->sens_valid_ones = false;
        if (compute_sensitivities(rl) != 0)
            return slfm_error_prefix("rl: sensitivities");
        rl->sens_valid_ones = st.all_ones && (rl->sens_cached || rl->opt.variant != SLFM_RL_SEQUENTIAL);
    }
    double c;
    if (uniform_start(rl, &c) != 0)
        return -1;
    rl->floor_value = rl->opt.floor_rel * c;
    rep->initial_value = c * rl->scale;
#pragma omp parallel for schedule(static) num_threads(T) if (rl->vsize > PAR_MIN)
    for (size_t i = 0; i < rl->vsize; i++)
        rl->X[i] = (float)c;
    if (warm && warm_start(rl, volume) != 0)
        return -1;
    rl->have_volume = true;
    if (rl->dao)
        slfm_dao_reset(rl->dao);
    rep->setup_seconds = now_s() - t0;

    const bool seq = rl->opt.variant == SLFM_RL_SEQUENTIAL;
    int nactive = 0;
    for (int k = 0; k < rl->nsel; k++)
        nactive += rl->active[k];
    const double total = (double)rl->opt.iterations * (seq ? nactive : 1);
    double done = 0, excluded = 0;
    for (int it = 1; it <= rl->opt.iterations; it++) {
        memcpy(rl->Xprev, rl->X, sizeof(float) * rl->vsize);
        const bool use_dao = rl->dao && it >= rl->opt.dao_first_iteration;
        const float *meas_all = rl->y;
        if (use_dao) {
            if (dao_step(rl) != 0)
                return slfm_error_prefix("rl: iteration %d: dao", it);
            meas_all = rl->yw;
            rep->dao_rms = slfm_dao_rms(rl->dao);
        }
        double nll = 0;
        if (seq) {
            for (int k = 0; k < rl->nsel; k++) {
                if (!rl->active[k])
                    continue;
                float *fk = rl->f + (size_t)k * rl->mplane;
                if (slfm_projector_forward(rl->proj, rl->X, &rl->sel[k], 1, fk) != 0)
                    return slfm_error_prefix("rl: iteration %d, view %d", it, rl->sel[k]);
                nll += ratio_and_nll(rl, k, k + 1, meas_all, false);
                if (slfm_projector_backward(rl->proj, rl->q + (size_t)k * rl->mplane, &rl->sel[k], 1, rl->B) != 0)
                    return slfm_error_prefix("rl: iteration %d, view %d", it, rl->sel[k]);
                const float *S;
                float smax;
                if (rl->sens_cached) {
                    S = rl->S + (size_t)k * rl->vsize;
                    smax = rl->smax[k];
                } else {
                    if (slfm_projector_backward(rl->proj, rl->m + (size_t)k * rl->mplane, &rl->sel[k], 1, rl->S) != 0)
                        return slfm_error_prefix("rl: iteration %d, view %d", it, rl->sel[k]);
                    S = rl->S;
                    smax = max_of(rl->S, rl->vsize, T);
                }
                update_volume(rl, S, smax, rl->weight[k]);
                done += 1;
                const double tp = now_s();
                if (slfm_progress_report(progress, done, total, "rl") != 0)
                    return slfm_fail("rl: cancelled");
                excluded += now_s() - tp;
            }
        } else {
            if (!use_dao && slfm_projector_forward(rl->proj, rl->X, rl->sel, rl->nsel, rl->f) != 0)
                return slfm_error_prefix("rl: iteration %d", it);
            nll = ratio_and_nll(rl, 0, rl->nsel, meas_all, true);
            if (slfm_projector_backward(rl->proj, rl->q, rl->sel, rl->nsel, rl->B) != 0)
                return slfm_error_prefix("rl: iteration %d", it);
            update_volume(rl, rl->S, rl->smax[0], 1.0);
            done += 1;
            const double tp = now_s();
            if (slfm_progress_report(progress, done, total, "rl") != 0)
                return slfm_fail("rl: cancelled");
            excluded += now_s() - tp;
        }
        double base;
        const double diff = rel_change(rl, &base);
        rl->rel[it - 1] = base > 0 ? diff / base : 0;
        rl->nll[it - 1] = nll;
        rl->secs[it - 1] = now_s() - t0 - excluded;
        rep->iterations = it;
        const bool stop_tol = rl->opt.tolerance > 0 && rl->rel[it - 1] < rl->opt.tolerance;
        if (rl->opt.on_iteration) {
            const double tc = now_s();
            const int stop = rl->opt.on_iteration(rl->opt.on_iteration_ctx, rl, it);
            excluded += now_s() - tc;
            if (stop)
                break;
        }
        if (stop_tol) {
            rep->converged = true;
            break;
        }
    }
    write_output(rl, volume, &rep->output_clamped);
    if (rep->output_clamped)
        slfm_warn("rl: volume values beyond the float range were clamped to %g", (double)FLT_MAX);
    if (report)
        *report = *rep;
    return 0;
}

static const char *variant_name(slfm_rl_variant v)
{
    return v == SLFM_RL_SEQUENTIAL ? "sequential" : v == SLFM_RL_SIMULTANEOUS ? "simultaneous" : "standard";
}

json_t *slfm_rl_report_json(const slfm_rl *rl, const slfm_rl_report *r)
{
    const slfm_rl_options *o = &rl->opt;
    json_t *views = json_array(), *rel = json_array(), *secs = json_array();
    for (int k = 0; views && k < rl->nsel; k++)
        json_array_append_new(views, json_integer(rl->psf->views[rl->sel[k]].index));
    for (int i = 0; r && i < r->iterations; i++) {
        json_array_append_new(rel, json_real(r->rel_change[i]));
        json_array_append_new(secs, json_real(r->seconds[i]));
    }
    json_t *root = json_pack(
        "{s:s,s:s,s:i,s:i,s:f,s:b,s:b,s:o,s:f,s:{s:i,s:i,s:f,s:f},s:{s:i,s:i,s:i,s:i,s:i},s:f,s:f,s:f,s:f,s:b}",
        "method", "rl", "variant", variant_name(o->variant), "iterations_max", o->iterations, "iterations",
        r ? r->iterations : 0, "tolerance", o->tolerance, "converged", r && r->converged, "empty", r && r->empty,
        "views", views, "relaxation", o->relaxation, "depths", "first", rl->d0, "count", rl->nd, "z_first_um",
        rl->psf->z_um[rl->d0], "z_last_um", rl->psf->z_um[rl->d0 + rl->nd - 1], "roi", "y", o->roi_y, "x",
        o->roi_x, "height", o->roi_h, "width", o->roi_w, "margin", o->margin, "background", o->background,
        "saturation", o->saturation, "floor_rel", o->floor_rel, "scale", r ? r->scale : 0.0, "dao", o->dao);
    if (!root)
        return NULL;
    json_object_set_new(root, "rel_change", rel);
    json_object_set_new(root, "seconds", secs);
    if (r) {
        json_object_set_new(root, "nonfinite_samples", json_integer(r->nonfinite_samples));
        json_object_set_new(root, "saturated_samples", json_integer(r->saturated_samples));
        json_object_set_new(root, "output_clamped", json_boolean(r->output_clamped));
    }
    if (o->dao) {
        json_object_set_new(root, "dao_tiles", json_integer(slfm_dao_tiles(rl->dao)));
        json_object_set_new(root, "dao_first_iteration", json_integer(o->dao_first_iteration));
        json_object_set_new(root, "dao_rms_samples", json_real(r ? r->dao_rms : 0));
    }
    return root;
}
