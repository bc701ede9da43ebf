/* preDAO: per-view global shifts (against the centre view or a refocused reference), defocus removal, resampling. */
#include "recon/predao.h"

#include "recon/error.h"
#include "recon/shift_field.h"
#include "recon/warp.h"

#include <float.h>
#include <limits.h>
#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

struct slfm_predao {
    int nviews, h, w, ref, threads;
    slfm_view *views;
    slfm_predao_options opt;
    slfm_xcorr *xc;
    fftwf_complex *ref_spec;            /* the centre view's */
    float *tmp, *res;                   /* [threads][h][w] each */
    float *shift2, *weight;             /* [nviews][2], [nviews] */
    /* the refocused reference (refocus_planes > 0), all as spectra of the windowed, padded views */
    fftwf_complex *view_specs;          /* [nviews][spectrum] */
    fftwf_complex *plane_specs;         /* [refocus_planes][spectrum]: the refocused light field */
    fftwf_complex *ref_specs;           /* [threads][spectrum]: a view's reference */
    fftwf_complex *ramp_y, *ramp_x;     /* [refocus_planes][nviews][py], [..][pxc]: kappa_j (u_a, v_a) */
    double *plane_coef;                 /* [refocus_planes] */
    int py, pxc;
    slfm_predao_shift *shifts;
    double kappa;
};

void slfm_predao_options_default(slfm_predao_options *opt)
{
    memset(opt, 0, sizeof *opt);
    opt->taper = 0.5;
    opt->peak = SLFM_PEAK_FOURIER;
    opt->min_confidence = 0.1;
}

void slfm_predao_free(slfm_predao *p)
{
    if (!p)
        return;
    slfm_xcorr_free(p->xc);
    fftwf_free(p->ref_spec);
    free(p->tmp);
    free(p->res);
    free(p->shift2);
    free(p->weight);
    fftwf_free(p->view_specs);
    fftwf_free(p->plane_specs);
    fftwf_free(p->ref_specs);
    fftwf_free(p->ramp_y);
    fftwf_free(p->ramp_x);
    free(p->plane_coef);
    free(p->shifts);
    free(p->views);
    free(p);
}

int slfm_predao_create(const slfm_view *views, int nviews, int height, int width, const slfm_predao_options *opt,
                       slfm_predao **out)
{
    *out = NULL;
    slfm_predao_options o;
    if (opt)
        o = *opt;
    else
        slfm_predao_options_default(&o);
    if (nviews < 1 || !views)
        return slfm_fail("predao: no views");
    if (height < 8 || width < 8)
        return slfm_fail("predao: views of %d x %d are too small (at least 8 x 8)", height, width);
    int ref = -1;
    for (int a = 0; a < nviews; a++)
        if (views[a].u == 0 && views[a].v == 0)
            ref = a;
    if (ref < 0)
        return slfm_fail("predao: the views do not include the centre view (0, 0)");
    if (o.max_shift < 0)
        return slfm_fail("predao: max_shift %d must be >= 0", o.max_shift);
    if (o.max_shift == 0) {
        o.max_shift = (height < width ? height : width) / 8;
        if (o.max_shift < 2)
            o.max_shift = 2;
    }
    if (o.max_shift >= height / 2 || o.max_shift >= width / 2)
        return slfm_fail("predao: max_shift %d must be below half the view size %d x %d", o.max_shift, height,
                         width);
    if (!(o.max_correction >= 0) || !isfinite(o.max_correction))
        return slfm_fail("predao: max_correction %g must be >= 0", o.max_correction);
    if (o.max_correction == 0)
        o.max_correction = o.max_shift;
    if (o.taper < 0)
        o.taper = 0.5;
    if (o.min_confidence < 0)
        o.min_confidence = 0.1;
    if (!(o.whitening >= 0 && o.whitening <= 1))
        return slfm_fail("predao: whitening %g must be within [0, 1]", o.whitening);
    if (o.passes < 0 || o.passes > 8)
        return slfm_fail("predao: passes %d must be within 0..8", o.passes);
    if (o.passes == 0)
        o.passes = 2;
    if (o.threads < 0)
        return slfm_fail("predao: threads %d must be >= 0", o.threads);
    if (o.refocus_planes < 0 || o.refocus_planes == 1 || o.refocus_planes > 256)
        return slfm_fail("predao: refocus_planes %d must be 0 (centre-view reference) or 2..256", o.refocus_planes);
    if (o.refocus_planes && !(isfinite(o.parallax_min) && isfinite(o.parallax_max) && o.parallax_min < o.parallax_max))
        return slfm_fail("predao: parallax range [%g, %g] must be finite and increasing", o.parallax_min,
                         o.parallax_max);

    slfm_predao *p = calloc(1, sizeof *p);
    if (!p)
        return slfm_fail("predao: out of memory");
    p->nviews = nviews;
    p->h = height;
    p->w = width;
    p->ref = ref;
    p->opt = o;
    p->threads = o.threads ? o.threads : omp_get_max_threads();
    const slfm_xcorr_options xo = {.height = height, .width = width, .max_shift = o.max_shift, .taper = o.taper,
                                   .peak = o.peak, .threads = p->threads, .whitening = o.whitening};
    if (slfm_xcorr_create(&xo, &p->xc) != 0) {
        slfm_predao_free(p);
        return slfm_error_prefix("predao");
    }
    const size_t plane = (size_t)height * width;
    p->views = malloc(sizeof *views * (size_t)nviews);
    p->ref_spec = slfm_xcorr_spectrum_alloc(p->xc, 1);
    p->tmp = malloc(sizeof(float) * plane * (size_t)p->threads);
    p->res = malloc(sizeof(float) * plane * (size_t)p->threads);
    p->shift2 = malloc(sizeof(float) * 2 * (size_t)nviews);
    p->weight = malloc(sizeof(float) * (size_t)nviews);
    p->shifts = calloc((size_t)nviews, sizeof *p->shifts);
    if (o.refocus_planes) {
        const int np = o.refocus_planes;
        slfm_xcorr_padded(p->xc, &p->py, &p->pxc);
        p->view_specs = slfm_xcorr_spectrum_alloc(p->xc, nviews);
        p->plane_specs = slfm_xcorr_spectrum_alloc(p->xc, np);
        p->ref_specs = slfm_xcorr_spectrum_alloc(p->xc, p->threads);
        p->ramp_y = fftwf_malloc(sizeof(fftwf_complex) * (size_t)np * nviews * p->py);
        p->ramp_x = fftwf_malloc(sizeof(fftwf_complex) * (size_t)np * nviews * p->pxc);
        p->plane_coef = malloc(sizeof(double) * (size_t)np);
        if (!p->view_specs || !p->plane_specs || !p->ref_specs || !p->ramp_y || !p->ramp_x || !p->plane_coef) {
            slfm_predao_free(p);
            return slfm_fail("predao: out of memory for %d refocused planes", np);
        }
        for (int j = 0; j < np; j++) {
            const double k = o.parallax_min + (o.parallax_max - o.parallax_min) * j / (np - 1);
            for (int a = 0; a < nviews; a++)
                slfm_xcorr_ramps(p->xc, k * views[a].u, k * views[a].v,
                                 p->ramp_y + ((size_t)j * nviews + a) * p->py,
                                 p->ramp_x + ((size_t)j * nviews + a) * p->pxc);
        }
    }
    if (!p->views || !p->ref_spec || !p->tmp || !p->res || !p->shift2 || !p->weight || !p->shifts) {
        slfm_predao_free(p);
        return slfm_fail("predao: out of memory");
    }
    memcpy(p->views, views, sizeof *views * (size_t)nviews);
    *out = p;
    return 0;
}

/* Every view against the centre view. */
static void estimate_centre(slfm_predao *p, const float *in)
{
    const size_t plane = (size_t)p->h * p->w;
    const double ref_energy = slfm_xcorr_spectrum(p->xc, 0, in + (size_t)p->ref * plane, p->w, p->ref_spec);
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads)
    for (int a = 0; a < p->nviews; a++) {
        slfm_predao_shift *s = &p->shifts[a];
        if (a == p->ref) {
            *s = (slfm_predao_shift){.confidence = ref_energy > 0 ? 1.0f : 0.0f, .refined = true};
            continue;
        }
        slfm_xcorr_result r;
        slfm_xcorr_estimate(p->xc, omp_get_thread_num(), p->ref_spec, ref_energy, in + (size_t)a * plane, p->h, p->w,
                            p->w, 0, 0, p->opt.passes, &r);
        s->measured[0] = (float)r.dy;
        s->measured[1] = (float)r.dx;
        s->confidence = (float)r.confidence;
        s->refined = r.refined;
    }
}

/* Every view against its leave-one-out refocused reprojection (predao.h, "Thick samples"), in the
 * Fourier domain of the correlator's padded, windowed views (translations are phase ramps, so the
 * round trip of a view's own share is exact and is removed exactly). View b shows depth j's structure
 * displaced by k_j (u_b, v_b): moving it by s = k_j (u_b, v_b), out(p) = in(p + s), lines that depth up;
 * moving the refocused plane back by -k_j (u_a, v_a) gives it view a's parallax again. Every plane
 * counts alike (weighting planes by their contrast, depth from focus, lowered MS-SSIM after RL on the
 * simulated thick tubes: 0.910 against 0.933). Each plane is summed by one thread in view order:
 * thread-count independent. */
static void estimate_refocused(slfm_predao *p, const float *in)
{
    const size_t plane = (size_t)p->h * p->w, len = slfm_xcorr_spectrum_len(p->xc);
    const int np = p->opt.refocus_planes, nv = p->nviews;
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads)
    for (int a = 0; a < nv; a++) {
        fftwf_complex *sp = p->view_specs + (size_t)a * len;
        const double e = slfm_xcorr_spectrum(p->xc, omp_get_thread_num(), in + (size_t)a * plane, p->w, sp);
        const float scale = (float)sqrt(e); /* back to the windowed view's own scale: bright views count more */
        for (size_t i = 0; i < len; i++) {
            sp[i][0] *= scale;
            sp[i][1] *= scale;
        }
    }
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads)
    for (int j = 0; j < np; j++) {
        fftwf_complex *f = p->plane_specs + (size_t)j * len;
        memset(f, 0, sizeof(fftwf_complex) * len);
        for (int b = 0; b < nv; b++)
            slfm_xcorr_spectrum_add_shifted(p->xc, p->view_specs + (size_t)b * len,
                                            p->ramp_y + ((size_t)j * nv + b) * p->py,
                                            p->ramp_x + ((size_t)j * nv + b) * p->pxc, false, 1.0f, f);
        /* unit energy (float range for any input scale); plane_coef restores the scale */
        p->plane_coef[j] = slfm_xcorr_spectrum_normalize(p->xc, f);
    }
    for (int j = 0; j < np; j++)
        p->plane_coef[j] = sqrt(p->plane_coef[j]);
    const double own = np; /* view a's own share: once per plane */
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads)
    for (int a = 0; a < nv; a++) {
        const int t = omp_get_thread_num();
        fftwf_complex *ref = p->ref_specs + (size_t)t * len;
        const fftwf_complex *sa = p->view_specs + (size_t)a * len;
        for (size_t i = 0; i < len; i++) {
            ref[i][0] = (float)(-own) * sa[i][0];
            ref[i][1] = (float)(-own) * sa[i][1];
        }
        for (int j = 0; j < np; j++)
            slfm_xcorr_spectrum_add_shifted(p->xc, p->plane_specs + (size_t)j * len,
                                            p->ramp_y + ((size_t)j * nv + a) * p->py,
                                            p->ramp_x + ((size_t)j * nv + a) * p->pxc, true, (float)p->plane_coef[j], ref);
        const double energy = slfm_xcorr_spectrum_normalize(p->xc, ref);
        slfm_predao_shift *s = &p->shifts[a];
        slfm_xcorr_result r;
        slfm_xcorr_estimate(p->xc, t, ref, energy, in + (size_t)a * plane, p->h, p->w, p->w, 0, 0, p->opt.passes, &r);
        s->measured[0] = (float)r.dy;
        s->measured[1] = (float)r.dx;
        s->confidence = (float)r.confidence;
        s->refined = r.refined;
    }
}

int slfm_predao_parallax_range(const slfm_psf *psf, double *lo, double *hi)
{
    const double to_samples = (double)psf->optics.scan / psf->optics.nnum;
    bool any = false;
    for (int d = 0; d < psf->ndepths; d++) {
        double num = 0, den = 0;
        for (int a = 0; a < psf->nviews; a++) {
            const double u = psf->views[a].u, v = psf->views[a].v;
            const float *c = psf->centroid + ((size_t)a * psf->ndepths + d) * 2;
            num += u * c[0] + v * c[1];
            den += u * u + v * v;
        }
        if (!(den > 0))
            continue;
        const double k = num / den * to_samples;
        if (!any || k < *lo)
            *lo = k;
        if (!any || k > *hi)
            *hi = k;
        any = true;
    }
    if (!any)
        return slfm_fail("predao: the PSF has no off-centre view to measure parallax with");
    return 0;
}

int slfm_predao_run(slfm_predao *p, const float *in, float *out)
{
    const size_t plane = (size_t)p->h * p->w;
    /* The first non-finite sample (a min reduction: the message must not depend on the thread count). */
    long long bad = LLONG_MAX;
#pragma omp parallel for schedule(static) num_threads(p->threads) reduction(min : bad)
    for (int a = 0; a < p->nviews; a++)
        for (size_t i = 0; i < plane; i++)
            if (!isfinite(in[(size_t)a * plane + i])) {
                const long long k = (long long)a * (long long)plane + (long long)i;
                bad = k < bad ? k : bad;
                break;
            }
    if (bad != LLONG_MAX) {
        const int a = (int)(bad / (long long)plane);
        const long long i = bad % (long long)plane;
        return slfm_fail("predao: view %d (u %d, v %d) has a non-finite value (%g) at pixel (%lld, %lld)", a,
                         p->views[a].u, p->views[a].v, (double)in[bad], i / p->w, i % p->w);
    }
    if (p->opt.refocus_planes)
        estimate_refocused(p, in);
    else
        estimate_centre(p, in);
    for (int a = 0; a < p->nviews; a++) {
        const bool ok = p->shifts[a].confidence >= p->opt.min_confidence && p->shifts[a].confidence > 0;
        p->weight[a] = ok ? 1.0f : 0.0f;
        p->shift2[2 * a] = ok ? p->shifts[a].measured[0] : 0.0f;
        p->shift2[2 * a + 1] = ok ? p->shifts[a].measured[1] : 0.0f;
    }
    p->kappa = slfm_shift_remove_defocus(p->views, p->nviews, p->opt.mean_reference ? -1 : p->ref, p->weight,
                                         !p->opt.keep_defocus, p->shift2, 2);
    slfm_shift_clamp(p->shift2, p->nviews, 2, p->opt.max_correction);
    for (int a = 0; a < p->nviews; a++) {
        const bool ok = p->weight[a] > 0;
        p->shifts[a].applied[0] = ok ? p->shift2[2 * a] : 0.0f;
        p->shifts[a].applied[1] = ok ? p->shift2[2 * a + 1] : 0.0f;
    }
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads)
    for (int a = 0; a < p->nviews; a++) {
        const float *src = in + (size_t)a * plane;
        float *dst = out + (size_t)a * plane;
        const float sy = p->shifts[a].applied[0], sx = p->shifts[a].applied[1];
        if (sy == 0 && sx == 0) {
            if (dst != src)
                memcpy(dst, src, sizeof(float) * plane);
            continue;
        }
        float lo = FLT_MAX, hi = -FLT_MAX;
        for (size_t i = 0; i < plane; i++) {
            lo = src[i] < lo ? src[i] : lo;
            hi = src[i] > hi ? src[i] : hi;
        }
        const int t = omp_get_thread_num();
        float *tmp = p->tmp + (size_t)t * plane, *res = p->res + (size_t)t * plane;
        slfm_warp_translate(src, p->h, p->w, sy, sx, lo, hi, tmp, res);
        memcpy(dst, res, sizeof(float) * plane);
    }
    return 0;
}

const slfm_predao_shift *slfm_predao_shifts(const slfm_predao *p) { return p->shifts; }
double slfm_predao_defocus(const slfm_predao *p) { return p->kappa; }

json_t *slfm_predao_shifts_json(const slfm_predao *p, double volume_px_per_sample)
{
    json_t *root = json_object(), *arr = json_array();
    if (!root || !arr) {
        json_decref(root);
        json_decref(arr);
        return NULL;
    }
    json_object_set_new(root, "units", json_string("measurement samples (dy, dx); dy along u (rows)"));
    if (volume_px_per_sample > 0)
        json_object_set_new(root, "volume_px_per_sample", json_real(volume_px_per_sample));
    json_object_set_new(root, "defocus_per_u", json_real(p->kappa));
    json_object_set_new(root, "defocus_removed", json_boolean(!p->opt.keep_defocus));
    json_object_set_new(root, "reference", json_string(p->opt.mean_reference ? "mean of the views" : "centre view"));
    json_object_set_new(root, "max_shift", json_integer(p->opt.max_shift));
    json_object_set_new(root, "max_correction", json_real(p->opt.max_correction));
    json_object_set_new(root, "min_confidence", json_real(p->opt.min_confidence));
    json_object_set_new(root, "view_reference",
                        json_string(p->opt.refocus_planes ? "refocused light field" : "centre view"));
    if (p->opt.refocus_planes) {
        json_object_set_new(root, "refocus_planes", json_integer(p->opt.refocus_planes));
        json_object_set_new(root, "parallax_per_u", json_pack("[f,f]", p->opt.parallax_min, p->opt.parallax_max));
    }
    for (int a = 0; a < p->nviews; a++) {
        const slfm_predao_shift *s = &p->shifts[a];
        json_t *v = json_pack("{s:i,s:i,s:i,s:[f,f],s:[f,f],s:f,s:b}", "u", p->views[a].u, "v", p->views[a].v,
                              "index", p->views[a].index, "measured", (double)s->measured[0],
                              (double)s->measured[1], "applied", (double)s->applied[0], (double)s->applied[1],
                              "confidence", (double)s->confidence, "refined", s->refined);
        if (!v || json_array_append_new(arr, v) != 0) {
            json_decref(root);
            json_decref(arr);
            return NULL;
        }
    }
    json_object_set_new(root, "views", arr);
    return root;
}
