/* DAO: tiled shift maps between model and measured views, defocus removal, smoothing, cubic warps
 * (see dao.h). */
#include "recon/dao.h"

#include "recon/error.h"
#include "recon/shift_field.h"
#include "recon/warp.h"

#include <float.h>
#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

struct slfm_dao {
    int nviews, h, w, nb, ref, threads;
    slfm_view *views;
    slfm_dao_options opt;
    int win_h, win_w;          /* correlation window */
    int *win_y, *win_x;        /* [nb] window origins per tile row / column */
    double *node_y, *node_x;   /* [nb] window centres: where each estimate applies */
    slfm_xcorr *xc;
    fftwf_complex *spec;       /* [threads] model tile spectra */
    float *measured, *applied, *confidence; /* [nviews][nb^2][2], [nviews][nb^2][2], [nviews][nb^2] */
    float *fit, *fit_w;        /* [nviews][2], [nviews] per-tile scratch */
    float *kappa;              /* [nb^2] */
    float *smooth_tmp, *map_w; /* [nb^2][2], [nb^2] */
    long long estimates;
};

void slfm_dao_options_default(slfm_dao_options *opt)
{
    memset(opt, 0, sizeof *opt);
    opt->taper = 0.5;
    opt->overlap = 0.25;
    opt->min_confidence = 0.2;
    opt->smooth_passes = 1;
}

void slfm_dao_free(slfm_dao *d)
{
    if (!d)
        return;
    slfm_xcorr_free(d->xc);
    fftwf_free(d->spec);
    free(d->views);
    free(d->win_y);
    free(d->win_x);
    free(d->node_y);
    free(d->node_x);
    free(d->measured);
    free(d->applied);
    free(d->confidence);
    free(d->fit);
    free(d->fit_w);
    free(d->kappa);
    free(d->smooth_tmp);
    free(d->map_w);
    free(d);
}

/* Window origins of the nb tiles along an axis of n samples, and the window side. */
static int plan_windows(int n, int nb, double overlap, int *origin)
{
    const int tile = (n + nb - 1) / nb;
    int side = tile + 2 * (int)ceil(overlap * tile);
    if (side > n)
        side = n;
    for (int i = 0; i < nb; i++) {
        const double centre = (i + 0.5) * n / nb;
        int o = (int)lround(centre - side / 2.0);
        o = o < 0 ? 0 : o > n - side ? n - side : o;
        origin[i] = o;
    }
    return side;
}

int slfm_dao_create(const slfm_view *views, int nviews, int height, int width, const slfm_dao_options *opt,
                    slfm_dao **out)
{
    *out = NULL;
    slfm_dao_options o;
    if (opt)
        o = *opt;
    else
        slfm_dao_options_default(&o);
    if (nviews < 1 || !views)
        return slfm_fail("dao: no views");
    int ref = -1;
    for (int a = 0; a < nviews; a++)
        if (views[a].u == 0 && views[a].v == 0)
            ref = a;
    if (ref < 0)
        return slfm_fail("dao: the views do not include the centre view (0, 0)");
    if (o.tiles < 0 || o.tiles > 64)
        return slfm_fail("dao: tiles %d must be within 0..64", o.tiles);
    if (o.max_shift < 0 || o.passes < 0 || o.passes > 8 || o.threads < 0)
        return slfm_fail("dao: max_shift %d, passes %d and threads %d must be >= 0 (passes <= 8)", o.max_shift,
                         o.passes, o.threads);
    if (!(o.max_correction >= 0) || !isfinite(o.max_correction))
        return slfm_fail("dao: max_correction %g must be >= 0", o.max_correction);
    const int min_side = height < width ? height : width;
    if (o.tiles == 0) {
        o.tiles = 3;
        while (o.tiles > 1 && min_side / o.tiles < 16)
            o.tiles--;
    }
    if (o.max_shift == 0)
        o.max_shift = 3;
    if (o.max_correction == 0)
        o.max_correction = o.max_shift;
    if (o.taper < 0)
        o.taper = 0.5;
    if (o.overlap < 0)
        o.overlap = 0.25;
    if (o.passes == 0)
        o.passes = 2;
    if (o.min_confidence < 0)
        o.min_confidence = 0.2;
    if (o.smooth_passes < 0)
        o.smooth_passes = 1;
    if (!(o.taper <= 1) || !(o.overlap <= 4))
        return slfm_fail("dao: taper %g must be <= 1 and overlap %g <= 4", o.taper, o.overlap);

    slfm_dao *d = calloc(1, sizeof *d);
    if (!d)
        return slfm_fail("dao: out of memory");
    d->nviews = nviews;
    d->h = height;
    d->w = width;
    d->nb = o.tiles;
    d->ref = ref;
    d->opt = o;
    d->threads = o.threads ? o.threads : omp_get_max_threads();
    d->win_y = malloc(sizeof(int) * (size_t)d->nb);
    d->win_x = malloc(sizeof(int) * (size_t)d->nb);
    d->node_y = malloc(sizeof(double) * (size_t)d->nb);
    d->node_x = malloc(sizeof(double) * (size_t)d->nb);
    if (!d->win_y || !d->win_x || !d->node_y || !d->node_x) {
        slfm_dao_free(d);
        return slfm_fail("dao: out of memory");
    }
    d->win_h = plan_windows(height, d->nb, o.overlap, d->win_y);
    d->win_w = plan_windows(width, d->nb, o.overlap, d->win_x);
    for (int i = 0; i < d->nb; i++) {
        d->node_y[i] = d->win_y[i] + (d->win_h - 1) / 2.0;
        d->node_x[i] = d->win_x[i] + (d->win_w - 1) / 2.0;
    }
    if (o.max_shift >= d->win_h / 2 || o.max_shift >= d->win_w / 2) {
        slfm_fail("dao: max_shift %d must be below half the correlation window %d x %d (views %d x %d, %d tiles)",
                  o.max_shift, d->win_h, d->win_w, height, width, d->nb);
        slfm_dao_free(d);
        return -1;
    }
    const slfm_xcorr_options xo = {.height = d->win_h, .width = d->win_w, .max_shift = o.max_shift,
                                   .taper = o.taper, .peak = SLFM_PEAK_FOURIER, .threads = d->threads,
                                   .whitening = o.whitening};
    if (slfm_xcorr_create(&xo, &d->xc) != 0) {
        slfm_dao_free(d);
        return slfm_error_prefix("dao");
    }
    const size_t nt = (size_t)d->nb * d->nb;
    d->views = malloc(sizeof *views * (size_t)nviews);
    d->spec = slfm_xcorr_spectrum_alloc(d->xc, d->threads);
    d->measured = calloc((size_t)nviews * nt * 2, sizeof(float));
    d->applied = calloc((size_t)nviews * nt * 2, sizeof(float));
    d->confidence = calloc((size_t)nviews * nt, sizeof(float));
    d->fit = malloc(sizeof(float) * 2 * (size_t)nviews);
    d->fit_w = malloc(sizeof(float) * (size_t)nviews);
    d->kappa = calloc(nt, sizeof(float));
    d->smooth_tmp = malloc(sizeof(float) * nt * 2);
    d->map_w = malloc(sizeof(float) * nt);
    if (!d->views || !d->spec || !d->measured || !d->applied || !d->confidence || !d->fit || !d->fit_w || !d->kappa ||
        !d->smooth_tmp || !d->map_w) {
        slfm_dao_free(d);
        return slfm_fail("dao: out of memory");
    }
    memcpy(d->views, views, sizeof *views * (size_t)nviews);
    *out = d;
    return 0;
}

void slfm_dao_reset(slfm_dao *d)
{
    const size_t nt = (size_t)d->nb * d->nb;
    memset(d->measured, 0, sizeof(float) * (size_t)d->nviews * nt * 2);
    memset(d->applied, 0, sizeof(float) * (size_t)d->nviews * nt * 2);
    memset(d->confidence, 0, sizeof(float) * (size_t)d->nviews * nt);
    memset(d->kappa, 0, sizeof(float) * nt);
}

int slfm_dao_estimate(slfm_dao *d, const float *model, const float *measured)
{
    const int nb = d->nb, nt = nb * nb;
    const size_t plane = (size_t)d->h * d->w;
#pragma omp parallel for schedule(dynamic, 1) num_threads(d->threads)
    for (int job = 0; job < d->nviews * nt; job++) {
        const int a = job / nt, t = job % nt, ty = t / nb, tx = t % nb;
        const int th = omp_get_thread_num();
        fftwf_complex *spec = d->spec + (size_t)th * slfm_xcorr_spectrum_len(d->xc);
        const int y0 = d->win_y[ty], x0 = d->win_x[tx];
        const float *mv = model + (size_t)a * plane, *ms = measured + (size_t)a * plane;
        const double e = slfm_xcorr_spectrum(d->xc, th, mv + (size_t)y0 * d->w + x0, d->w, spec);
        slfm_xcorr_result r;
        slfm_xcorr_estimate(d->xc, th, spec, e, ms, d->h, d->w, d->w, y0, x0, d->opt.passes, &r);
        float *m = d->measured + ((size_t)a * nt + t) * 2;
        m[0] = (float)r.dy;
        m[1] = (float)r.dx;
        d->confidence[(size_t)a * nt + t] = (float)(r.confidence > 0 ? r.confidence : 0);
    }
    for (int t = 0; t < nt; t++) {
        const bool ref_ok = d->confidence[(size_t)d->ref * nt + t] >= d->opt.min_confidence;
        for (int a = 0; a < d->nviews; a++) {
            const float c = d->confidence[(size_t)a * nt + t];
            const bool ok = ref_ok && c >= d->opt.min_confidence && c > 0;
            d->fit_w[a] = ok ? 1.0f : 0.0f;
            d->fit[2 * a] = ok ? d->measured[((size_t)a * nt + t) * 2] : 0.0f;
            d->fit[2 * a + 1] = ok ? d->measured[((size_t)a * nt + t) * 2 + 1] : 0.0f;
        }
        d->kappa[t] = (float)slfm_shift_remove_defocus(d->views, d->nviews, d->opt.mean_reference ? -1 : d->ref,
                                                       d->fit_w, !d->opt.keep_defocus, d->fit, 2);
        for (int a = 0; a < d->nviews; a++) {
            float *ap = d->applied + ((size_t)a * nt + t) * 2;
            ap[0] = d->fit_w[a] > 0 ? d->fit[2 * a] : 0.0f;
            ap[1] = d->fit_w[a] > 0 ? d->fit[2 * a + 1] : 0.0f;
        }
    }
    for (int a = 0; a < d->nviews; a++) {
        float *map = d->applied + (size_t)a * nt * 2;
        for (int t = 0; t < nt; t++) {
            const float c = d->confidence[(size_t)a * nt + t];
            const bool ok = d->confidence[(size_t)d->ref * nt + t] >= d->opt.min_confidence &&
                            c >= d->opt.min_confidence;
            d->map_w[t] = ok ? c : 0.0f;
        }
        if (d->opt.smooth_passes > 0 && nb > 1)
            slfm_shift_smooth(map, d->map_w, nb, nb, d->opt.smooth_passes, d->smooth_tmp);
        slfm_shift_clamp(map, nt, 2, d->opt.max_correction);
        if (a == d->ref && !d->opt.mean_reference)
            memset(map, 0, sizeof(float) * (size_t)nt * 2);
    }
    d->estimates++;
    return 0;
}

void slfm_dao_warp(const slfm_dao *d, int a, const float *in, float *out)
{
    const int nt = d->nb * d->nb;
    const float *map = d->applied + (size_t)a * nt * 2;
    const size_t plane = (size_t)d->h * d->w;
    bool zero = true;
    for (int i = 0; i < 2 * nt; i++)
        zero &= map[i] == 0;
    if (zero) {
        memcpy(out, in, sizeof(float) * plane);
        return;
    }
    float hi = 0;
    for (size_t i = 0; i < plane; i++)
        hi = in[i] > hi ? in[i] : hi;
    slfm_warp_field(in, d->h, d->w, map, d->nb, d->nb, d->node_y, d->node_x, 0.0f, hi, out);
}

int slfm_dao_tiles(const slfm_dao *d) { return d->nb; }
const double *slfm_dao_nodes_y(const slfm_dao *d) { return d->node_y; }
const double *slfm_dao_nodes_x(const slfm_dao *d) { return d->node_x; }
const float *slfm_dao_map(const slfm_dao *d, int a) { return d->applied + (size_t)a * d->nb * d->nb * 2; }
const float *slfm_dao_measured(const slfm_dao *d, int a) { return d->measured + (size_t)a * d->nb * d->nb * 2; }
const float *slfm_dao_confidence(const slfm_dao *d, int a) { return d->confidence + (size_t)a * d->nb * d->nb; }

double slfm_dao_rms(const slfm_dao *d)
{
    const size_t n = (size_t)d->nviews * d->nb * d->nb;
    double s = 0;
    for (size_t i = 0; i < 2 * n; i++)
        s += (double)d->applied[i] * d->applied[i];
    return sqrt(s / (double)n);
}

static json_t *pairs_json(const float *p, int n)
{
    json_t *arr = json_array();
    for (int i = 0; arr && i < n; i++)
        json_array_append_new(arr, json_pack("[f,f]", (double)p[2 * i], (double)p[2 * i + 1]));
    return arr;
}

json_t *slfm_dao_maps_json(const slfm_dao *d)
{
    const int nt = d->nb * d->nb;
    json_t *root = json_object(), *views = json_array(), *kappa = json_array();
    if (!root || !views || !kappa) {
        json_decref(root);
        json_decref(views);
        json_decref(kappa);
        return NULL;
    }
    json_object_set_new(root, "tiles", json_integer(d->nb));
    json_t *ny = json_array(), *nx = json_array();
    for (int i = 0; i < d->nb; i++) {
        json_array_append_new(ny, json_real(d->node_y[i]));
        json_array_append_new(nx, json_real(d->node_x[i]));
    }
    json_object_set_new(root, "node_y", ny);
    json_object_set_new(root, "node_x", nx);
    json_object_set_new(root, "units", json_string("measurement samples (dy, dx); dy along u (rows); tiles row-major"));
    json_object_set_new(root, "estimates", json_integer(d->estimates));
    json_object_set_new(root, "defocus_removed", json_boolean(!d->opt.keep_defocus));
    json_object_set_new(root, "reference", json_string(d->opt.mean_reference ? "mean of the views" : "centre view"));
    json_object_set_new(root, "max_shift", json_integer(d->opt.max_shift));
    json_object_set_new(root, "max_correction", json_real(d->opt.max_correction));
    json_object_set_new(root, "rms_applied", json_real(slfm_dao_rms(d)));
    for (int t = 0; t < nt; t++)
        json_array_append_new(kappa, json_real(d->kappa[t]));
    json_object_set_new(root, "defocus_per_u", kappa);
    for (int a = 0; a < d->nviews; a++) {
        json_t *conf = json_array();
        for (int t = 0; t < nt; t++)
            json_array_append_new(conf, json_real(d->confidence[(size_t)a * nt + t]));
        json_t *v = json_pack("{s:i,s:i,s:i,s:o,s:o,s:o}", "u", d->views[a].u, "v", d->views[a].v, "index",
                              d->views[a].index, "applied", pairs_json(slfm_dao_map(d, a), nt), "measured",
                              pairs_json(slfm_dao_measured(d, a), nt), "confidence", conf);
        if (!v || json_array_append_new(views, v) != 0) {
            json_decref(root);
            json_decref(views);
            return NULL;
        }
    }
    json_object_set_new(root, "views", views);
    return root;
}
