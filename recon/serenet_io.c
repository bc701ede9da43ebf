/* SeReNet model files (safetensors with PyTorch state-dict names and slfm metadata). */
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/safetensors.h"
#include "recon/serenet.h"

#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int parse_int_meta(const slfm_safetensors *st, const char *source, const char *key, int lo, int hi,
                          int *out)
{
    const char *v = slfm_safetensors_meta(st, key);
    if (!v)
        return 0;
    char *end;
    errno = 0;
    long x = strtol(v, &end, 10);
    if (errno || end == v || *end || x < lo || x > hi)
        return slfm_fail("%s: metadata '%s' = '%.40s': expected an integer in [%d, %d]", source, key, v, lo, hi);
    *out = (int)x;
    return 1;
}

int slfm_serenet_from_safetensors(const void *stv, const char *source, slfm_serenet *net)
{
    const slfm_safetensors *st = stv;
    memset(net, 0, sizeof *net);
    const char *fmt = slfm_safetensors_meta(st, "format");
    if (fmt && strcmp(fmt, "slfm-serenet") != 0)
        return slfm_fail("%s: metadata 'format' is '%.40s', not 'slfm-serenet'", source, fmt);
    const char *first = slfm_serenet_tensor_name(0);
    const slfm_st_tensor *t0 = slfm_safetensors_find(st, first);
    if (!t0)
        return slfm_fail("%s: missing tensor '%s'", source, first);
    if (t0->ndim != 5 || t0->shape[1] < 1 || t0->shape[1] > SLFM_SERENET_MAX_VIEWS)
        return slfm_fail("%s: tensor '%s' must be [64, views, 3, 3, 3]", source, first);
    if (slfm_serenet_init(net, (int)t0->shape[1]) != 0)
        return slfm_error_prefix("%s", source);
    int rc = 0;
    for (int t = 0; t < SLFM_SERENET_TENSORS && rc == 0; t++) {
        const char *name = slfm_serenet_tensor_name(t);
        const slfm_st_tensor *x = slfm_safetensors_find(st, name);
        const int i = t / 2;
        int64_t want[5] = {net->cout[i], net->cin[i], 3, 3, 3};
        const int ndim = t % 2 ? 1 : 5;
        if (!x) {
            rc = slfm_fail("%s: missing tensor '%s'", source, name);
            break;
        }
        if (strcmp(x->dtype, "F32") != 0) {
            rc = slfm_fail("%s: tensor '%s' has dtype %s; only F32 is supported", source, name, x->dtype);
            break;
        }
        bool ok = x->ndim == ndim;
        for (int k = 0; ok && k < ndim; k++)
            ok = x->shape[k] == want[k];
        if (!ok) {
            char got[128] = "", exp[64] = "";
            size_t gl = 0, el = 0;
            for (int k = 0; k < x->ndim && gl < sizeof got - 24; k++)
                gl += (size_t)snprintf(got + gl, sizeof got - gl, "%s%lld", k ? ", " : "", (long long)x->shape[k]);
            for (int k = 0; k < ndim; k++)
                el += (size_t)snprintf(exp + el, sizeof exp - el, "%s%lld", k ? ", " : "", (long long)want[k]);
            rc = slfm_fail("%s: tensor '%s' has shape [%s], expected [%s]", source, name, got, exp);
            break;
        }
        float *dst = net->params + net->offset[t];
        slfm_safetensors_read_f32(st, x, dst);
        const size_t n = (x->end - x->begin) / 4;
        for (size_t k = 0; k < n; k++)
            if (!isfinite(dst[k])) {
                rc = slfm_fail("%s: tensor '%s' element %zu is not finite", source, name, k);
                break;
            }
    }
    for (size_t k = 0; rc == 0 && k < st->ntensors; k++) {
        bool known = false;
        for (int t = 0; t < SLFM_SERENET_TENSORS && !known; t++)
            known = strcmp(st->tensors[k].name, slfm_serenet_tensor_name(t)) == 0;
        if (!known)
            rc = slfm_fail("%s: unexpected tensor '%.80s' (not part of SeReNet)", source, st->tensors[k].name);
    }
    /* Metadata. */
    if (rc == 0) {
        const char *v;
        if ((v = slfm_safetensors_meta(st, "preset")))
            snprintf(net->preset, sizeof net->preset, "%s", v);
        if (parse_int_meta(st, source, "nnum", 1, 99, &net->nnum) < 0 || parse_int_meta(st, source, "scan", 1, 99, &net->scan) < 0)
            rc = -1;
    }
    if (rc == 0) {
        const char *v = slfm_safetensors_meta(st, "trained");
        if (v && strcmp(v, "true") != 0 && strcmp(v, "false") != 0)
            rc = slfm_fail("%s: metadata 'trained' = '%.40s': expected 'true' or 'false'", source, v);
        net->trained = v && strcmp(v, "true") == 0;
    }
    if (rc == 0) {
        const char *v = slfm_safetensors_meta(st, "scaling");
        if (v && strcmp(v, "reference") != 0)
            rc = slfm_fail("%s: metadata 'scaling' = '%.40s': only 'reference' is implemented", source, v);
    }
    if (rc == 0) {
        const char *v = slfm_safetensors_meta(st, "negative_slope");
        if (v) {
            char *end;
            double s = strtod(v, &end);
            if (end == v || *end || !(s > 0) || !(s < 1e3))
                rc = slfm_fail("%s: metadata 'negative_slope' = '%.40s': expected a positive number", source, v);
            else
                net->slope = (float)s;
        }
    }
    if (rc == 0) {
        const char *v = slfm_safetensors_meta(st, "views");
        if (v) {
            json_error_t err;
            json_t *a = json_loads(v, 0, &err);
            if (!a || !json_is_array(a) || json_array_size(a) != (size_t)net->nviews)
                rc = slfm_fail("%s: metadata 'views' must be a JSON list of %d page indices", source, net->nviews);
            for (int k = 0; rc == 0 && k < net->nviews; k++) {
                json_t *e = json_array_get(a, (size_t)k);
                const int lim = net->nnum * net->nnum;
                if (!json_is_integer(e) || json_integer_value(e) < 0 || json_integer_value(e) >= lim)
                    rc = slfm_fail("%s: metadata 'views'[%d] must be a page index in [0, %d)", source, k, lim);
                else
                    net->view_index[k] = (int)json_integer_value(e);
            }
            json_decref(a);
        }
    }
    if (rc == 0)
        rc = slfm_serenet_prepare(net);
    if (rc != 0) {
        slfm_serenet_free(net);
        return -1;
    }
    return 0;
}

int slfm_serenet_load(const char *path, slfm_serenet *net)
{
    memset(net, 0, sizeof *net);
    slfm_safetensors st;
    if (slfm_safetensors_load(path, (size_t)1 << 30, &st) != 0)
        return -1;
    int rc = slfm_serenet_from_safetensors(&st, path, net);
    slfm_safetensors_free(&st);
    return rc;
}

int slfm_serenet_save(const slfm_serenet *net, const char *path)
{
    slfm_st_entry e[SLFM_SERENET_TENSORS];
    for (int t = 0; t < SLFM_SERENET_TENSORS; t++) {
        const int i = t / 2;
        memset(&e[t], 0, sizeof e[t]);
        e[t].name = slfm_serenet_tensor_name(t);
        e[t].data = net->params + net->offset[t];
        if (t % 2) {
            e[t].ndim = 1;
            e[t].shape[0] = net->cout[i];
        } else {
            e[t].ndim = 5;
            e[t].shape[0] = net->cout[i];
            e[t].shape[1] = net->cin[i];
            e[t].shape[2] = e[t].shape[3] = e[t].shape[4] = 3;
        }
    }
    char nnum[16], scan[16], slope[32];
    snprintf(nnum, sizeof nnum, "%d", net->nnum);
    snprintf(scan, sizeof scan, "%d", net->scan);
    snprintf(slope, sizeof slope, "%.9g", (double)net->slope);
    char *views = NULL;
    bool have_views = net->view_index[0] >= 0;
    if (have_views) {
        json_t *a = json_array();
        for (int k = 0; k < net->nviews; k++)
            json_array_append_new(a, json_integer(net->view_index[k]));
        views = json_dumps(a, JSON_COMPACT);
        json_decref(a);
        if (!views)
            return slfm_fail("%s: cannot serialise the view list", path);
    }
    const char *keys[] = {"format", "version", "preset", "nnum", "scan", "negative_slope", "scaling", "trained", "views"};
    const char *vals[] = {"slfm-serenet", "1", net->preset, nnum, scan, slope, net->scaling,
                          net->trained ? "true" : "false", views};
    int rc = slfm_safetensors_write_f32(path, e, SLFM_SERENET_TENSORS, keys, vals, have_views ? 9 : 8);
    free(views);
    return rc;
}
