#include "daemon/motion_sim.h"

#include "daemon/psf_cache.h"
#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/motion_tw.h"
#include "recon/projector.h"
#include "recon/psf.h"
#include "recon/rng.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

void motion_sim_options_default(motion_sim_options *o)
{
    memset(o, 0, sizeof *o);
    o->lenslets = 51;
    slfm_sample_options_default(&o->sample);
    o->sample.kind = SLFM_SAMPLE_BUBTUB;
    o->sample.seed = 1;
    slfm_motion_options_default(&o->motion);
    o->photons = 1000;
    o->background_photons = 2;
    o->gain = 1;
    o->read_offset_adu = 100;
    o->read_sigma_adu = 2;
    o->noise_seed = 1;
    memcpy(o->order, slfm_tw_default_order, sizeof o->order);
}

int motion_sim_view_index(const slfm_psf *psf, int u, int v)
{
    for (int i = 0; i < psf->nviews; i++)
        if (psf->views[i].u == u && psf->views[i].v == v)
            return i;
    return -1;
}

int motion_sim_psf(const slfm_optics *o, const char *psf_path, slfm_psf **out)
{
    *out = NULL;
    if (psf_path) {
        if (slfm_psf_load(psf_path, out) != 0)
            return -1;
        if (!slfm_optics_equal(&(*out)->optics, o)) {
            slfm_psf_free(*out);
            *out = NULL;
            return slfm_fail("%s: field 'optics' does not match the preset or config given", psf_path);
        }
        return 0;
    }
    /* The same options as `slfm sim` (every view), so both share one cache file. */
    slfm_psf_options po;
    slfm_psf_options_default(&po);
    po.view_radius = o->nnum;
    bool cached;
    char path[4200];
    return psf_cache_get(o, &po, NULL, true, NULL, out, &cached, path, sizeof path);
}

void motion_sim_result_free(motion_sim_result *r)
{
    free(r->moving);
    free(r->static_noisy);
    free(r->static_clean);
    json_decref(r->meta);
    memset(r, 0, sizeof *r);
}

/* counts ~ Poisson(scale * v + background) * gain + N(offset, sigma^2), rounded, clipped; or, without
 * noise, the expectation. Stream per (array, view, row). */
static void measure(const float *clean, int nviews, int h, int w, const motion_sim_options *o, double scale,
                    uint64_t array, bool noise, float *out)
{
    slfm_rng root;
    slfm_rng_seed(&root, o->noise_seed);
    const slfm_rng stream = slfm_rng_fork(&root, array);
#pragma omp parallel for collapse(2) schedule(static)
    for (int v = 0; v < nviews; v++)
        for (int y = 0; y < h; y++) {
            slfm_rng r = slfm_rng_fork(&stream, (uint64_t)v * (uint64_t)h + (uint64_t)y);
            const size_t row = ((size_t)v * h + y) * w;
            for (int x = 0; x < w; x++) {
                const double lambda = fmax(clean[row + x], 0.0f) * scale + o->background_photons;
                double adu = noise ? o->gain * slfm_rng_poisson(&r, lambda) + o->read_offset_adu +
                                         o->read_sigma_adu * slfm_rng_normal(&r)
                                   : o->gain * lambda + o->read_offset_adu;
                if (noise)
                    adu = nearbyint(adu);
                out[row + x] = (float)(adu < 0 ? 0 : adu > 65535 ? 65535 : adu);
            }
        }
}

struct motion_sim {
    slfm_optics optics;
    const slfm_psf *psf;
    int lenslets, H, mh, nviews;
    int *views;
    slfm_projector *proj;
    float *volume, *warped;
};

void motion_sim_free(motion_sim *s)
{
    if (!s)
        return;
    slfm_projector_free(s->proj);
    free(s->views);
    free(s->volume);
    free(s->warped);
    free(s);
}

const float *motion_sim_sample_volume(const motion_sim *s, int *depth, int *height, int *width)
{
    *depth = s->psf->ndepths;
    *height = *width = s->H;
    return s->volume;
}

int motion_sim_create(const slfm_optics *o, const slfm_psf *psf, int lenslets, const int *views, int nviews,
                      motion_sim **out)
{
    *out = NULL;
    if (o->scan != 3)
        return slfm_fail("motion simulation: needs a 3x3 scan (the preset has %d)", o->scan);
    if (lenslets < 1 || lenslets > 512)
        return slfm_fail("motion simulation: %d lenslets per side (1..512)", lenslets);
    if (nviews < 1)
        return slfm_fail("motion simulation: no views");
    for (int i = 0; i < nviews; i++)
        if (views[i] < 0 || views[i] >= psf->nviews)
            return slfm_fail("motion simulation: view index %d not in the PSF (%d views)", views[i], psf->nviews);
    motion_sim *s = calloc(1, sizeof *s);
    if (!s)
        return slfm_fail("motion simulation: out of memory");
    s->optics = *o;
    s->psf = psf;
    s->lenslets = lenslets;
    s->H = lenslets * o->nnum;
    s->mh = lenslets * o->scan;
    s->nviews = nviews;
    const size_t vol_len = (size_t)psf->ndepths * s->H * s->H;
    s->views = malloc(sizeof(int) * (size_t)nviews);
    s->volume = malloc(sizeof(float) * vol_len);
    s->warped = malloc(sizeof(float) * vol_len);
    if (!s->views || !s->volume || !s->warped) {
        motion_sim_free(s);
        return slfm_fail("motion simulation: out of memory for a %dx%dx%d volume", psf->ndepths, s->H, s->H);
    }
    memcpy(s->views, views, sizeof(int) * (size_t)nviews);
    /* Cache every OTF the views need (the same ones serve every sample and frame), up to 6 GB. */
    /* Planned by estimate: the held-out views are the same bytes in every process. */
    slfm_projector_options po = {.height = s->H, .width = s->H, .mheight = s->mh, .mwidth = s->mh,
                                 .plan_by_estimate = 1};
    slfm_projector *probe;
    if (slfm_projector_create(psf, &po, &probe) != 0) {
        motion_sim_free(s);
        return -1;
    }
    slfm_projector_stats st;
    slfm_projector_get_stats(probe, &st);
    slfm_projector_free(probe);
    const double per_view = st.otf_classes > 0 ? (double)st.otf_bytes_all / st.otf_classes : 0;
    const double want = per_view * nviews * 1.05;
    po.otf_cache_bytes = want > 0 && want < 6e9 ? (size_t)want : (size_t)6e9;
    if (slfm_projector_create(psf, &po, &s->proj) != 0) {
        motion_sim_free(s);
        return -1;
    }
    *out = s;
    return 0;
}

int motion_sim_run(motion_sim *s, const motion_sim_options *opt, motion_sim_result *out)
{
    memset(out, 0, sizeof *out);
    if (opt->lenslets != s->lenslets)
        return slfm_fail("motion simulation: options for %d lenslets, simulator for %d", opt->lenslets, s->lenslets);
    if (!(opt->photons > 0) || opt->background_photons < 0 || opt->read_sigma_adu < 0 || !(opt->gain > 0))
        return slfm_fail("motion simulation: photons %g must be > 0, gain %g > 0, background and read noise >= 0",
                         opt->photons, opt->gain);
    if (slfm_tw_order_validate(opt->order) != 0)
        return -1;
    const slfm_psf *psf = s->psf;
    const int H = s->H, mh = s->mh, nviews = s->nviews;
    const slfm_volume_geometry g = {.depth = psf->ndepths, .height = H, .width = H,
                                    .pixel_um = slfm_optics_volume_pixel_um(&s->optics),
                                    .z_step_um = s->optics.z_step_um};
    const size_t plane = (size_t)mh * mh, n = plane * (size_t)nviews;
    float *proj = malloc(sizeof(float) * n), *stat = malloc(sizeof(float) * n);
    float *moving_clean = malloc(sizeof(float) * n);
    out->moving = malloc(sizeof(float) * n);
    out->static_noisy = malloc(sizeof(float) * n);
    out->static_clean = malloc(sizeof(float) * n);
    json_t *sample_meta = NULL;
    int rc = -1;
    if (!proj || !stat || !moving_clean || !out->moving || !out->static_noisy || !out->static_clean) {
        slfm_fail("motion simulation: out of memory");
        goto done;
    }
    if (slfm_sample_generate(&opt->sample, &g, s->volume, &sample_meta) != 0 ||
        slfm_projector_forward(s->proj, s->volume, s->views, nviews, stat) != 0)
        goto done;
    slfm_motion m;
    if (slfm_motion_init(&opt->motion, 9, H, H, &m) != 0)
        goto done;
    if (slfm_motion_is_static(&m)) {
        memcpy(moving_clean, stat, sizeof(float) * n);
    } else {
        for (int t = 0; t < 9; t++) {
            const int k = opt->order[t], i = k / 3, j = k % 3;
            if (slfm_motion_warp(&m, t, s->volume, g.depth, s->warped) != 0 ||
                slfm_projector_forward(s->proj, s->warped, s->views, nviews, proj) != 0)
                goto done;
            for (int v = 0; v < nviews; v++)
                for (int y = i; y < mh; y += 3)
                    for (int x = j; x < mh; x += 3) {
                        const size_t idx = (size_t)v * plane + (size_t)y * mh + x;
                        moving_clean[idx] = proj[idx];
                    }
        }
    }
    if (slfm_find_nonfinite(stat, n) >= 0 || slfm_find_nonfinite(moving_clean, n) >= 0) {
        slfm_fail("motion simulation: the projector produced a non-finite value");
        goto done;
    }
    float bright;
    if (slfm_quantile(stat, n, 0.999, &bright) != 0)
        goto done;
    if (!(bright > 0)) {
        float mn, mx;
        slfm_minmax(stat, n, &mn, &mx);
        if (!(mx > 0)) {
            slfm_fail("motion simulation: the sample gives no light in the selected views");
            goto done;
        }
        bright = mx;
    }
    out->photon_scale = opt->photons / bright;
    measure(stat, nviews, mh, mh, opt, out->photon_scale, 0, false, out->static_clean);
    measure(stat, nviews, mh, mh, opt, out->photon_scale, 1, true, out->static_noisy);
    measure(moving_clean, nviews, mh, mh, opt, out->photon_scale, 2, true, out->moving);
    out->nviews = nviews;
    out->height = out->width = mh;
    out->meta = json_object();
    json_t *vj = json_array();
    for (int v = 0; v < nviews; v++)
        json_array_append_new(vj, json_pack("[i, i]", psf->views[s->views[v]].u, psf->views[s->views[v]].v));
    json_object_set_new(out->meta, "views_uv", vj);
    json_object_set_new(out->meta, "sample", sample_meta);
    sample_meta = NULL;
    json_object_set_new(out->meta, "motion", slfm_motion_to_json(&m, opt->order));
    json_object_set_new(out->meta, "photons", json_real(opt->photons));
    json_object_set_new(out->meta, "photon_scale", json_real(out->photon_scale));
    json_object_set_new(out->meta, "noise", json_pack("{s:f, s:f, s:f, s:f}", "background_photons",
                                                      opt->background_photons, "gain", opt->gain, "offset_adu",
                                                      opt->read_offset_adu, "read_sigma_adu", opt->read_sigma_adu));
    rc = 0;
done:
    json_decref(sample_meta);
    free(proj);
    free(stat);
    free(moving_clean);
    if (rc != 0)
        motion_sim_result_free(out);
    return rc;
}
