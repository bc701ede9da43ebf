#include "sim/train_source.h"

#include "recon/array_util.h"
#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

struct slfm_sim_train_source {
    slfm_sim_train_options opt;
    const slfm_psf *psf;
    slfm_projector *proj;
    int V, D, patch, oh, ow, size;
    float **vol;        /* [count][D][size][size] */
    double *vol_scale;  /* [count] photons per unit of clean view at the bright quantile */
    float *crop, *clean;
    int *all_views;
};

void slfm_sim_train_options_default(slfm_sim_train_options *o)
{
    memset(o, 0, sizeof *o);
    o->kind = SLFM_SAMPLE_BUBTUB;
    o->bead_radius_um = -1;
    o->count = 4;
    o->size = 277;
    o->seed = 1000;
    o->photons_lo = 200;
    o->photons_hi = 3000;
    o->scale_lo = 0.1;
    o->scale_hi = 1.0;
    o->read_offset = 100;
    o->read_sigma = 2;
    o->input_noise_sigma = 3;
    o->blur_lo = 0.5;
    o->blur_hi = 3;
}

void slfm_sim_train_source_free(slfm_sim_train_source *s)
{
    if (!s)
        return;
    for (int i = 0; s->vol && i < s->opt.count; i++)
        free(s->vol[i]);
    free(s->vol);
    free(s->vol_scale);
    free(s->crop);
    free(s->clean);
    free(s->all_views);
    free(s);
}

void slfm_sim_train_set_photons(slfm_sim_train_source *s, double lo, double hi, double scale_lo, double scale_hi)
{
    s->opt.photons_lo = lo;
    s->opt.photons_hi = hi;
    s->opt.scale_lo = scale_lo;
    s->opt.scale_hi = scale_hi;
}

static void extract_crop(const slfm_sim_train_source *s, int i, int y0, int x0, float *crop)
{
    const size_t plane = (size_t)s->size * s->size;
#pragma omp parallel for schedule(static)
    for (int d = 0; d < s->D; d++)
        for (int y = 0; y < s->oh; y++)
            memcpy(crop + ((size_t)d * s->oh + y) * s->ow, s->vol[i] + d * plane + (size_t)(y0 + y) * s->size + x0,
                   sizeof(float) * (size_t)s->ow);
}

int slfm_sim_train_source_create(const slfm_sim_train_options *o, const slfm_psf *psf, slfm_projector *proj,
                                 int patch, slfm_sim_train_source **out)
{
    *out = NULL;
    const int nnum = psf->optics.nnum, scan = psf->optics.scan;
    const int oh = (int)nearbyint((double)patch * nnum / scan);
    if (o->count < 1 || o->count > 4096)
        return slfm_fail("simulated training data: %d volumes (1..4096)", o->count);
    if (o->size < oh)
        return slfm_fail("simulated training data: volumes of %d px are smaller than the %d px patch volume", o->size, oh);
    if (!(o->photons_lo > 0) || !(o->photons_hi >= o->photons_lo) || !isfinite(o->photons_hi))
        return slfm_fail("simulated training data: photon range %g..%g", o->photons_lo, o->photons_hi);
    if (!(o->scale_lo > 0) || !(o->scale_hi >= o->scale_lo) || !isfinite(o->scale_hi))
        return slfm_fail("simulated training data: intensity scaling %g..%g", o->scale_lo, o->scale_hi);
    if (!(o->read_sigma >= 0) || !(o->input_noise_sigma >= 0) || !isfinite(o->read_offset))
        return slfm_fail("simulated training data: noise levels must be finite and >= 0");
    slfm_sim_train_source *s = calloc(1, sizeof *s);
    if (!s)
        return slfm_fail("out of memory");
    s->opt = *o;
    s->psf = psf;
    s->proj = proj;
    s->V = psf->nviews;
    s->D = psf->ndepths;
    s->patch = patch;
    s->oh = s->ow = oh;
    s->size = o->size;
    const size_t nvol = (size_t)s->D * s->size * s->size;
    s->vol = calloc((size_t)o->count, sizeof(float *));
    s->vol_scale = calloc((size_t)o->count, sizeof(double));
    s->crop = malloc(sizeof(float) * (size_t)s->D * oh * oh);
    s->clean = malloc(sizeof(float) * (size_t)s->V * patch * patch);
    s->all_views = malloc(sizeof(int) * (size_t)s->V);
    if (!s->vol || !s->vol_scale || !s->crop || !s->clean || !s->all_views)
        goto oom;
    for (int a = 0; a < s->V; a++)
        s->all_views[a] = a;
    slfm_volume_geometry g = {.depth = s->D, .height = s->size, .width = s->size,
                              .pixel_um = slfm_optics_volume_pixel_um(&psf->optics),
                              .z_step_um = psf->optics.z_step_um};
    const size_t nclean = (size_t)s->V * patch * patch;
    float *probe = malloc(sizeof(float) * nclean * 4);
    if (!probe)
        goto oom;
    for (int i = 0; i < o->count; i++) {
        if (!(s->vol[i] = malloc(sizeof(float) * nvol))) {
            free(probe);
            goto oom;
        }
        memset(s->vol[i], 0, sizeof(float) * nvol);
        slfm_sample_options so;
        slfm_sample_options_default(&so);
        so.kind = o->kind;
        so.seed = o->seed + (uint64_t)i;
        if (o->kind == SLFM_SAMPLE_BEADS)
            so.bead_radius_um = o->bead_radius_um;
        so.depth_overhang_um = o->depth_overhang_um;
        so.bubtub_blur_lo = o->blur_lo;
        so.bubtub_blur_hi = o->blur_hi;
        if (slfm_sample_generate(&so, &g, s->vol[i], NULL) != 0) {
            free(probe);
            slfm_error_prefix("simulated training volume %d (seed %llu)", i, (unsigned long long)so.seed);
            goto fail;
        }
        /* Photon scale from the four corner crops' clean views (the bright quantile over them). */
        const int far = s->size - oh;
        const int ys[4] = {0, 0, far, far}, xs[4] = {0, far, 0, far};
        for (int c = 0; c < 4; c++) {
            extract_crop(s, i, ys[c], xs[c], s->crop);
            if (slfm_projector_forward(proj, s->crop, s->all_views, s->V, probe + nclean * (size_t)c) != 0) {
                free(probe);
                goto fail;
            }
        }
        float q;
        if (slfm_quantile(probe, nclean * 4, 0.999, &q) != 0) {
            free(probe);
            goto fail;
        }
        if (!(q > 0)) {
            float mx, mn;
            slfm_minmax(probe, nclean * 4, &mn, &mx);
            q = mx > 0 ? mx : 1.0f;
        }
        s->vol_scale[i] = 1.0 / q;
    }
    free(probe);
    *out = s;
    return 0;
oom:
    slfm_fail("simulated training data: out of memory for %d volumes of %d x %d x %d", o->count, s->D, s->size, s->size);
fail:
    slfm_sim_train_source_free(s);
    return -1;
}

int slfm_sim_train_next(slfm_sim_train_source *s, slfm_rng *rng, float *input, float *meas, float *expected,
                        float *gt)
{
    const slfm_sim_train_options *o = &s->opt;
    const int i = (int)slfm_rng_below(rng, (uint32_t)o->count);
    const int far = s->size - s->oh;
    const int y0 = (int)slfm_rng_below(rng, (uint32_t)far + 1), x0 = (int)slfm_rng_below(rng, (uint32_t)far + 1);
    const double P = o->photons_lo * pow(o->photons_hi / o->photons_lo, slfm_rng_uniform(rng));
    const double photons = P * slfm_rng_range(rng, o->scale_lo, o->scale_hi);
    const slfm_rng noise = slfm_rng_fork(rng, slfm_rng_u64(rng));
    extract_crop(s, i, y0, x0, s->crop);
    if (slfm_projector_forward(s->proj, s->crop, s->all_views, s->V, s->clean) != 0)
        return -1;
    const double k = photons * s->vol_scale[i];
    if (gt) {
        const size_t n = (size_t)s->D * s->oh * s->ow;
        for (size_t j = 0; j < n; j++)
            gt[j] = (float)(k * s->crop[j]);
    }
    const int p = s->patch;
    const size_t plane = (size_t)p * p;
#pragma omp parallel for collapse(2) schedule(static)
    for (int a = 0; a < s->V; a++)
        for (int y = 0; y < p; y++) {
            slfm_rng r = slfm_rng_fork(&noise, (uint64_t)a * 65536u + (uint64_t)y);
            for (int x = 0; x < p; x++) {
                const size_t j = (size_t)a * plane + (size_t)y * p + x;
                double lam = k * s->clean[j];
                if (!(lam > 0))
                    lam = 0;
                if (expected)
                    expected[j] = (float)lam;
                double v = slfm_rng_poisson(&r, lam) + o->read_offset + o->read_sigma * slfm_rng_normal(&r);
                v = nearbyint(v);
                meas[j] = (float)(v < 0 ? 0 : v > 65535 ? 65535 : v);
            }
        }
    float q;
    if (slfm_quantile(meas, (size_t)s->V * plane, 0.01, &q) != 0)
        return -1;
    const slfm_rng aug = slfm_rng_fork(&noise, (uint64_t)1 << 40);
#pragma omp parallel for collapse(2) schedule(static)
    for (int a = 0; a < s->V; a++)
        for (int y = 0; y < p; y++) {
            slfm_rng r = slfm_rng_fork(&aug, (uint64_t)a * 65536u + (uint64_t)y);
            for (int x = 0; x < p; x++) {
                const size_t j = (size_t)a * plane + (size_t)y * p + x;
                input[j] = (float)(meas[j] - q + (o->input_noise_sigma > 0 ? o->input_noise_sigma * slfm_rng_normal(&r) : 0));
            }
        }
    return 0;
}

static int iface_next(void *ctx, slfm_rng *rng, float *input, float *meas, float *expected)
{
    if (slfm_sim_train_next(ctx, rng, input, meas, expected, NULL) != 0)
        return -1;
    return expected ? 1 : 0;
}

slfm_train_source slfm_sim_train_source_iface(slfm_sim_train_source *s)
{
    return (slfm_train_source){.ctx = s, .next = iface_next};
}
