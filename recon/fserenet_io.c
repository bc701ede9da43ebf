/* F-SeReNet model files, inference and the supervised training step (recon/fserenet.h). */
#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/fserenet.h"
#include "recon/nll_mpg.h"
#include "recon/safetensors.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static bool is_head_tensor(const char *name) { return strncmp(name, "axial.", 6) == 0; }

int slfm_fserenet_load(const char *path, slfm_fserenet *f)
{
    memset(f, 0, sizeof *f);
    slfm_safetensors st;
    if (slfm_safetensors_load(path, (size_t)1 << 30, &st) != 0)
        return -1;
    int rc = 0;
    const char *fmt = slfm_safetensors_meta(&st, "format");
    if (!fmt || strcmp(fmt, "slfm-fserenet") != 0) {
        slfm_fail("%s: metadata 'format' is '%.40s', not 'slfm-fserenet'", path, fmt ? fmt : "(none)");
        slfm_safetensors_free(&st);
        return -1;
    }
    /* The base: a view of the file without the head's tensors, read by the SeReNet loader. */
    slfm_safetensors view = st;
    view.tensors = malloc(sizeof *view.tensors * (st.ntensors ? st.ntensors : 1));
    view.meta_values = malloc(sizeof *view.meta_values * (st.nmeta ? st.nmeta : 1));
    view.owned = NULL;
    if (!view.tensors || !view.meta_values)
        rc = slfm_fail("%s: out of memory", path);
    view.ntensors = 0;
    for (size_t k = 0; rc == 0 && k < st.ntensors; k++)
        if (!is_head_tensor(st.tensors[k].name))
            view.tensors[view.ntensors++] = st.tensors[k];
    for (size_t k = 0; rc == 0 && k < st.nmeta; k++)
        view.meta_values[k] = strcmp(st.meta_keys[k], "format") == 0 ? (char *)"slfm-serenet" : st.meta_values[k];
    bool have_base = false;
    if (rc == 0) {
        rc = slfm_serenet_from_safetensors(&view, path, &f->base);
        have_base = rc == 0;
    }
    free(view.tensors);
    free(view.meta_values);
    if (rc == 0)
        rc = slfm_fserenet_head_init(&f->head, f->base.slope, 0);
    for (int t = 0; rc == 0 && t < SLFM_FSERENET_TENSORS; t++) {
        const char *name = slfm_fserenet_tensor_name(t);
        const slfm_st_tensor *x = slfm_safetensors_find(&st, name);
        const int i = t / 2, ndim = t % 2 ? 1 : 5;
        const int64_t want[5] = {f->head.cout[i], f->head.cin[i], 3, 3, 3};
        if (!x) {
            rc = slfm_fail("%s: missing tensor '%s'", path, name);
            break;
        }
        if (strcmp(x->dtype, "F32") != 0) {
            rc = slfm_fail("%s: tensor '%s' has dtype %s; only F32 is supported", path, name, x->dtype);
            break;
        }
        bool ok = x->ndim == ndim;
        for (int k = 0; ok && k < ndim; k++)
            ok = x->shape[k] == want[k];
        if (!ok) {
            rc = slfm_fail("%s: tensor '%s' has the wrong shape (expected [%lld%s])", path, name, (long long)want[0],
                           ndim == 5 ? (i == 0 ? ", 8, 3, 3, 3" : ", cin, 3, 3, 3") : "");
            break;
        }
        float *dst = f->head.params + f->head.offset[t];
        slfm_safetensors_read_f32(&st, x, dst);
        for (size_t k = 0; k < (x->end - x->begin) / 4; k++)
            if (!isfinite(dst[k])) {
                rc = slfm_fail("%s: tensor '%s' element %zu is not finite", path, name, k);
                break;
            }
    }
    if (rc == 0) {
        size_t heads = 0;
        for (size_t k = 0; k < st.ntensors; k++)
            heads += is_head_tensor(st.tensors[k].name);
        if (heads != SLFM_FSERENET_TENSORS)
            rc = slfm_fail("%s: %zu 'axial.' tensors; the head has exactly %d", path, heads, SLFM_FSERENET_TENSORS);
    }
    if (rc == 0)
        f->trained = f->base.trained;
    slfm_safetensors_free(&st);
    if (rc != 0) {
        if (have_base)
            slfm_serenet_free(&f->base);
        slfm_fserenet_head_free(&f->head);
        memset(f, 0, sizeof *f);
        return -1;
    }
    return 0;
}

void slfm_fserenet_free(slfm_fserenet *f)
{
    slfm_serenet_free(&f->base);
    slfm_fserenet_head_free(&f->head);
    memset(f, 0, sizeof *f);
}

int slfm_fserenet_save(const slfm_serenet *base, const slfm_fserenet_head *head, bool trained, const char *base_name,
                       const char *path)
{
    slfm_st_entry e[SLFM_SERENET_TENSORS + SLFM_FSERENET_TENSORS];
    memset(e, 0, sizeof e);
    for (int t = 0; t < SLFM_SERENET_TENSORS + SLFM_FSERENET_TENSORS; t++) {
        const bool h = t >= SLFM_SERENET_TENSORS;
        const int u = h ? t - SLFM_SERENET_TENSORS : t, i = u / 2;
        e[t].name = h ? slfm_fserenet_tensor_name(u) : slfm_serenet_tensor_name(u);
        e[t].data = h ? head->params + head->offset[u] : base->params + base->offset[u];
        e[t].ndim = u % 2 ? 1 : 5;
        e[t].shape[0] = h ? head->cout[i] : base->cout[i];
        if (!(u % 2)) {
            e[t].shape[1] = h ? head->cin[i] : base->cin[i];
            e[t].shape[2] = e[t].shape[3] = e[t].shape[4] = 3;
        }
    }
    char nnum[16], scan[16], slope[32];
    snprintf(nnum, sizeof nnum, "%d", base->nnum);
    snprintf(scan, sizeof scan, "%d", base->scan);
    snprintf(slope, sizeof slope, "%.9g", (double)base->slope);
    char *views = NULL;
    const bool have_views = base->view_index[0] >= 0;
    if (have_views) {
        json_t *a = json_array();
        for (int k = 0; k < base->nviews; k++)
            json_array_append_new(a, json_integer(base->view_index[k]));
        views = json_dumps(a, JSON_COMPACT);
        json_decref(a);
        if (!views)
            return slfm_fail("%s: cannot serialise the view list", path);
    }
    const char *keys[] = {"format", "version", "preset", "nnum", "scan", "negative_slope", "scaling", "trained", "base",
                          "views"};
    const char *vals[] = {"slfm-fserenet", "1", base->preset, nnum, scan, slope, "reference",
                          trained ? "true" : "false", base_name ? base_name : "", views};
    const int rc = slfm_safetensors_write_f32(path, e, SLFM_SERENET_TENSORS + SLFM_FSERENET_TENSORS, keys, vals,
                                              have_views ? 10 : 9);
    free(views);
    return rc;
}

int slfm_fserenet_reconstruct(const slfm_fserenet *f, const float *views, int vh, int vw, const float *shift,
                              int ndepths, int depth_margin, float **out, int *oh, int *ow)
{
    *out = NULL;
    const int V = f->base.nviews, m = depth_margin, E = ndepths + 2 * m;
    if (vh < 1 || vw < 1 || ndepths < 1)
        return slfm_fail("fserenet: views %d x %d, %d depths: sizes must be positive", vh, vw, ndepths);
    if (m < 0 || m > 1000)
        return slfm_fail("fserenet: depth margin %d must be in [0, 1000]", m);
    /* Checked before the extension spreads a bad value (and moves the depth the message names). */
    const long long bad = slfm_find_nonfinite(shift, (size_t)V * ndepths * 2);
    if (bad >= 0)
        return slfm_fail("fserenet: centroid shift of view %lld, depth %lld is not finite", bad / 2 / ndepths,
                         (bad / 2) % ndepths);
    const size_t npix = (size_t)V * vh * vw;
    float q;
    if (slfm_quantile(views, npix, 0.01, &q) != 0)
        return -1;
    float *scaled = malloc(sizeof(float) * npix), *ext = malloc(sizeof(float) * 2 * (size_t)V * E);
    if (!scaled || !ext) {
        free(scaled);
        free(ext);
        return slfm_fail("fserenet: out of memory");
    }
    for (size_t i = 0; i < npix; i++)
        scaled[i] = views[i] - q;
    slfm_serenet_extend_shifts(shift, V, ndepths, m, ext);
    slfm_fserenet_acts a;
    int rc = slfm_fserenet_acts_alloc(&a, &f->base, E, vh, vw);
    if (rc == 0)
        rc = slfm_fserenet_forward(&f->base, &f->head, &a, scaled, ext);
    free(scaled);
    free(ext);
    if (rc == 0) {
        /* Planes m .. m + ndepths - 1 of the extended pass: the caller's depths. */
        const size_t plane = (size_t)a.oh * a.ow, n = (size_t)ndepths * plane;
        float *v = malloc(sizeof(float) * n);
        if (!v)
            rc = slfm_fail("fserenet: out of memory for the volume");
        const float *src = a.out + (size_t)m * plane;
        for (size_t i = 0; rc == 0 && i < n; i++)
            v[i] = src[i] > 0 ? src[i] * 100.0f : 0.0f;
        *out = v;
        *oh = a.oh;
        *ow = a.ow;
    }
    slfm_fserenet_acts_free(&a);
    return rc;
}

int slfm_fserenet_loss(const float *out, const float *gt, size_t n, double gain, float *dout, double *loss)
{
    /* (A +1 on the empty voxels below 0, the derivative at 1 they would get like the lit ones, kept
     * pushing an output already at background further down; summed over the many empty voxels it
     * outweighed the few lit ones and the fine-tune drifted to an all-background volume. The
     * self-supervised loss's straight-through bound of -1 did the same, in the first fine-tune.) */
    const double eps = SLFM_NLL_LAMBDA_EPS, inv_n = 1.0 / (double)n;
    double total = 0;
    for (size_t i = 0; i < n; i++) {
        const double lam = gain * out[i], x = gt[i] > 0 ? gt[i] : 0.0;
        if (!isfinite(lam) || !isfinite(gt[i]))
            return slfm_fail("fserenet fine-tuning: voxel %zu: non-finite %s", i, isfinite(lam) ? "truth" : "output");
        const double lc = lam > 0 ? lam : 0.0;
        total += lc - (x > 0 ? x * log(lc + eps) : 0.0) + slfm_log_factorial(x);
        const double d = lam > 0 ? 1.0 - x / (lam + eps) : x > 0 ? 1.0 - x / (1.0 + eps) : 0.0;
        dout[i] = (float)(gain * d * inv_n);
    }
    *loss = total * inv_n;
    return 0;
}

int slfm_fserenet_train_step(const slfm_serenet *base, slfm_fserenet_head *head, slfm_adam *adam,
                             slfm_fserenet_acts *acts, const float *input, const float *shift, const float *gt,
                             double gain, float *grad, float *dout, double *loss)
{
    if (slfm_fserenet_forward(base, head, acts, input, shift) != 0)
        return -1;
    if (slfm_fserenet_loss(acts->out, gt, (size_t)acts->D * acts->oh * acts->ow, gain, dout, loss) != 0)
        return -1;
    memset(grad, 0, sizeof(float) * head->num_params);
    if (slfm_fserenet_backward(head, acts, dout, grad) != 0)
        return -1;
    return slfm_adam_step(adam, head->params, grad);
}
