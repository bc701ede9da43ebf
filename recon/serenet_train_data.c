#include "recon/serenet_train_data.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/tiff_io.h"

#include <dirent.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

struct slfm_stored_train_source {
    slfm_stored_train_options opt;
    int V, patch, nfiles, vh, vw;
    float **lf; /* [nfiles][V][vh][vw] */
};

void slfm_stored_train_options_default(slfm_stored_train_options *o)
{
    o->scale_lo = 0.1;
    o->scale_hi = 1.0;
    o->mu = 100;
    o->input_noise_sigma = 3;
}

void slfm_stored_train_source_free(slfm_stored_train_source *s)
{
    if (!s)
        return;
    for (int i = 0; s->lf && i < s->nfiles; i++)
        free(s->lf[i]);
    free(s->lf);
    free(s);
}

static int cmp_str(const void *a, const void *b) { return strcmp(*(char *const *)a, *(char *const *)b); }

static bool is_tiff(const char *name)
{
    const size_t n = strlen(name);
    return (n > 4 && strcmp(name + n - 4, ".tif") == 0) || (n > 5 && strcmp(name + n - 5, ".tiff") == 0);
}

/* The model's channels of one light field file, [V][h][w]. */
static int load_views(const char *path, const slfm_serenet *net, float **out, int *vh, int *vw)
{
    slfm_tiff_info info;
    float *all;
    *out = NULL;
    if (slfm_tiff_read_f32(path, 0, &all, &info) != 0)
        return -1;
    const int full = net->nnum * net->nnum;
    const size_t plane = (size_t)info.height * info.width;
    int rc = 0;
    if (info.pages == net->nviews) {
        *out = all;
        all = NULL;
    } else if (info.pages == full) {
        float *sel = malloc(sizeof(float) * plane * (size_t)net->nviews);
        if (!sel)
            rc = slfm_fail("%s: out of memory", path);
        for (int k = 0; rc == 0 && k < net->nviews; k++)
            memcpy(sel + plane * (size_t)k, all + plane * (size_t)net->view_index[k], sizeof(float) * plane);
        if (rc == 0)
            *out = sel;
        else
            free(sel);
    } else {
        rc = slfm_fail("%s: %d pages; expected all %d views or the model's %d", path, info.pages, full, net->nviews);
    }
    if (rc == 0) {
        const long long bad = slfm_find_nonfinite(*out, plane * (size_t)net->nviews);
        if (bad >= 0) {
            rc = slfm_fail("%s: view %lld has a non-finite value", path, bad / (long long)plane);
            free(*out);
            *out = NULL;
        }
    }
    *vh = info.height;
    *vw = info.width;
    free(all);
    slfm_tiff_info_free(&info);
    return rc;
}

int slfm_stored_train_source_create(const slfm_stored_train_options *o, const char *dir, const slfm_serenet *net,
                                    int patch, slfm_stored_train_source **out)
{
    *out = NULL;
    if (!(o->scale_lo > 0) || !(o->scale_hi >= o->scale_lo) || !isfinite(o->scale_hi) || !isfinite(o->mu) ||
        !(o->input_noise_sigma >= 0))
        return slfm_fail("stored training data: scaling %g..%g, offset %g, noise %g", o->scale_lo, o->scale_hi, o->mu,
                         o->input_noise_sigma);
    for (int k = 0; k < net->nviews; k++)
        if (net->view_index[k] < 0)
            return slfm_fail("stored training data: the model does not list its views");
    DIR *d = opendir(dir);
    if (!d)
        return slfm_fail_errno("%s", dir);
    char **names = NULL;
    int n = 0, cap = 0;
    struct dirent *e;
    while ((e = readdir(d))) {
        if (!is_tiff(e->d_name))
            continue;
        if (n == cap) {
            cap = cap ? 2 * cap : 16;
            char **nn = realloc(names, sizeof *names * (size_t)cap);
            if (!nn)
                break;
            names = nn;
        }
        names[n++] = strdup(e->d_name);
    }
    closedir(d);
    slfm_stored_train_source *s = calloc(1, sizeof *s);
    int rc = 0;
    if (!s)
        rc = slfm_fail("out of memory");
    if (rc == 0 && n == 0)
        rc = slfm_fail("%s: no .tif light fields", dir);
    if (rc == 0) {
        qsort(names, (size_t)n, sizeof *names, cmp_str);
        s->opt = *o;
        s->V = net->nviews;
        s->patch = patch;
        s->lf = calloc((size_t)n, sizeof(float *));
        if (!s->lf)
            rc = slfm_fail("out of memory");
    }
    for (int i = 0; rc == 0 && i < n; i++) {
        char path[8192];
        snprintf(path, sizeof path, "%s/%s", dir, names[i]);
        int vh, vw;
        rc = load_views(path, net, &s->lf[i], &vh, &vw);
        s->nfiles = i + 1;
        if (rc == 0 && i == 0) {
            s->vh = vh;
            s->vw = vw;
        }
        if (rc == 0 && (vh != s->vh || vw != s->vw))
            rc = slfm_fail("%s: %d x %d views, the first file's are %d x %d", path, vh, vw, s->vh, s->vw);
        if (rc == 0 && (vh < patch || vw < patch))
            rc = slfm_fail("%s: %d x %d views are smaller than the %d px patch", path, vh, vw, patch);
    }
    for (int i = 0; i < n; i++)
        free(names[i]);
    free(names);
    if (rc != 0) {
        slfm_stored_train_source_free(s);
        return -1;
    }
    *out = s;
    return 0;
}

static int stored_next(void *ctx, slfm_rng *rng, float *input, float *meas, float *expected)
{
    (void)expected; /* unknown for measured data */
    slfm_stored_train_source *s = ctx;
    const int i = (int)slfm_rng_below(rng, (uint32_t)s->nfiles);
    const int y0 = (int)slfm_rng_below(rng, (uint32_t)(s->vh - s->patch + 1));
    const int x0 = (int)slfm_rng_below(rng, (uint32_t)(s->vw - s->patch + 1));
    const double sc = slfm_rng_range(rng, s->opt.scale_lo, s->opt.scale_hi), mu = s->opt.mu;
    const slfm_rng noise = slfm_rng_fork(rng, slfm_rng_u64(rng));
    const int p = s->patch;
    const size_t plane = (size_t)p * p;
    for (int a = 0; a < s->V; a++)
        for (int y = 0; y < p; y++) {
            const float *src = s->lf[i] + ((size_t)a * s->vh + y0 + y) * s->vw + x0;
            float *dst = meas + (size_t)a * plane + (size_t)y * p;
            for (int x = 0; x < p; x++)
                dst[x] = (float)(mu + sc * ((double)src[x] - mu));
        }
    float q;
    if (slfm_quantile(meas, (size_t)s->V * plane, 0.01, &q) != 0)
        return -1;
#pragma omp parallel for collapse(2) schedule(static)
    for (int a = 0; a < s->V; a++)
        for (int y = 0; y < p; y++) {
            slfm_rng r = slfm_rng_fork(&noise, (uint64_t)a * 65536u + (uint64_t)y);
            for (int x = 0; x < p; x++) {
                const size_t j = (size_t)a * plane + (size_t)y * p + x;
                input[j] = (float)(meas[j] - q + (s->opt.input_noise_sigma > 0 ? s->opt.input_noise_sigma * slfm_rng_normal(&r) : 0));
            }
        }
    return 0;
}

slfm_train_source slfm_stored_train_source_iface(slfm_stored_train_source *s)
{
    return (slfm_train_source){.ctx = s, .next = stored_next};
}
