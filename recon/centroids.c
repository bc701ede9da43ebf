/* The centroid table c.json (see recon/centroids.h). */
#include "recon/centroids.h"

#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"

#include <jansson.h>
#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static slfm_centroids *centroids_alloc(int nviews, int ndepths)
{
    slfm_centroids *c = calloc(1, sizeof *c);
    if (!c)
        return NULL;
    c->nviews = nviews;
    c->ndepths = ndepths;
    c->views = malloc(sizeof *c->views * (size_t)nviews);
    c->z_um = malloc(sizeof *c->z_um * (size_t)ndepths);
    c->shift = malloc(sizeof *c->shift * (size_t)nviews * ndepths * 2);
    if (!c->views || !c->z_um || !c->shift) {
        slfm_centroids_free(c);
        return NULL;
    }
    return c;
}

void slfm_centroids_free(slfm_centroids *c)
{
    if (!c)
        return;
    free(c->views);
    free(c->z_um);
    free(c->shift);
    free(c);
}

int slfm_centroids_from_psf(const slfm_psf *psf, slfm_centroids **out)
{
    *out = NULL;
    slfm_centroids *c = centroids_alloc(psf->nviews, psf->ndepths);
    if (!c)
        return slfm_fail("centroids: out of memory");
    memcpy(c->views, psf->views, sizeof *c->views * (size_t)psf->nviews);
    memcpy(c->z_um, psf->z_um, sizeof *c->z_um * (size_t)psf->ndepths);
    memcpy(c->shift, psf->centroid, sizeof *c->shift * (size_t)psf->nviews * psf->ndepths * 2);
    c->nnum = psf->optics.nnum;
    c->scan = psf->optics.scan;
    c->volume_pixel_um = slfm_optics_volume_pixel_um(&psf->optics);
    *out = c;
    return 0;
}

int slfm_centroids_save(const slfm_centroids *c, const char *path)
{
    for (size_t i = 0; i < (size_t)c->nviews * c->ndepths * 2; i++)
        if (!isfinite(c->shift[i]))
            return slfm_fail("%s: refusing to write a non-finite shift (view %zu, depth %zu)", path,
                             i / 2 / (size_t)c->ndepths, i / 2 % (size_t)c->ndepths);
    json_t *root = json_object(), *views = json_array(), *z = json_array(), *shift = json_array();
    if (!root || !views || !z || !shift) {
        json_decref(root);
        json_decref(views);
        json_decref(z);
        json_decref(shift);
        return slfm_fail("%s: out of memory", path);
    }
    for (int a = 0; a < c->nviews; a++) {
        json_array_append_new(views, json_pack("{s:i, s:i, s:i}", "u", c->views[a].u, "v", c->views[a].v, "index",
                                               c->views[a].index));
        json_t *per_depth = json_array();
        for (int d = 0; d < c->ndepths; d++) {
            const float *s = c->shift + ((size_t)a * c->ndepths + d) * 2;
            json_array_append_new(per_depth, json_pack("[f, f]", (double)s[0], (double)s[1]));
        }
        json_array_append_new(shift, per_depth);
    }
    for (int d = 0; d < c->ndepths; d++)
        json_array_append_new(z, json_real(c->z_um[d]));
    json_object_set_new(root, "views", views);
    json_object_set_new(root, "z_um", z);
    json_object_set_new(root, "shift_px", shift);
    json_object_set_new(root, "nnum", json_integer(c->nnum));
    json_object_set_new(root, "scan", json_integer(c->scan));
    json_object_set_new(root, "volume_pixel_um", json_real(c->volume_pixel_um));
    /* Keys in the documented order; float32 values round-trip with 9 significant digits. */
    char *text = json_dumps(root, JSON_PRESERVE_ORDER | JSON_REAL_PRECISION(9));
    json_decref(root);
    if (!text)
        return slfm_fail("%s: JSON serialisation failed", path);
    size_t len = strlen(text);
    char *withnl = realloc(text, len + 2);
    if (!withnl) {
        free(text);
        return slfm_fail("%s: out of memory", path);
    }
    withnl[len] = '\n';
    withnl[len + 1] = '\0';
    int rc = slfm_write_file_atomic(path, withnl, len + 1);
    free(withnl);
    return rc;
}

static const char *const centroid_fields[] = {"views", "z_um", "shift_px", "nnum", "scan", "volume_pixel_um", NULL};

int slfm_centroids_load(const char *path, slfm_centroids **out)
{
    *out = NULL;
    char *text;
    size_t len;
    if (slfm_read_file(path, (size_t)256 << 20, &text, &len) != 0)
        return -1;
    json_t *root;
    int prc = slfm_json_parse_object(text, len, path, &root);
    free(text);
    if (prc != 0)
        return -1;
    int rc = -1;
    slfm_centroids *c = NULL;
    long long nnum = 0, scan = 0;
    double vox = 0;
    json_t *jv = json_object_get(root, "views"), *jz = json_object_get(root, "z_um"),
           *js = json_object_get(root, "shift_px");
    if (slfm_json_reject_unknown(root, centroid_fields, path) != 0 ||
        slfm_json_int(root, "nnum", true, path, &nnum) != 1 || slfm_json_int(root, "scan", true, path, &scan) != 1 ||
        slfm_json_number(root, "volume_pixel_um", true, path, &vox) != 1)
        goto out;
    if (nnum < 1 || nnum > 63 || nnum % 2 == 0) {
        slfm_fail("%s: field 'nnum': %lld must be odd and in [1, 63]", path, nnum);
        goto out;
    }
    if (scan < 1 || scan > nnum) {
        slfm_fail("%s: field 'scan': %lld must be in [1, nnum]", path, scan);
        goto out;
    }
    if (!(vox > 0)) {
        slfm_fail("%s: field 'volume_pixel_um': %g must be positive", path, vox);
        goto out;
    }
    if (!json_is_array(jv) || json_array_size(jv) < 1 || json_array_size(jv) > (size_t)(nnum * nnum)) {
        slfm_fail("%s: field 'views' must be an array of 1 to %lld views", path, nnum * nnum);
        goto out;
    }
    if (!json_is_array(jz) || json_array_size(jz) < 1 || json_array_size(jz) > 4097) {
        slfm_fail("%s: field 'z_um' must be an array of 1 to 4097 depths", path);
        goto out;
    }
    const int nviews = (int)json_array_size(jv), ndepths = (int)json_array_size(jz);
    if (!json_is_array(js) || json_array_size(js) != (size_t)nviews) {
        slfm_fail("%s: field 'shift_px' must hold one entry per view (%d)", path, nviews);
        goto out;
    }
    c = centroids_alloc(nviews, ndepths);
    if (!c) {
        slfm_fail("%s: out of memory", path);
        goto out;
    }
    c->nnum = (int)nnum;
    c->scan = (int)scan;
    c->volume_pixel_um = vox;
    for (int d = 0; d < ndepths; d++) {
        json_t *e = json_array_get(jz, (size_t)d);
        if (!json_is_number(e) || !isfinite(json_number_value(e))) {
            slfm_fail("%s: field 'z_um'[%d] is not a finite number", path, d);
            goto out;
        }
        c->z_um[d] = json_number_value(e);
        if (d > 0 && !(c->z_um[d] > c->z_um[d - 1])) {
            slfm_fail("%s: field 'z_um' must increase (entry %d)", path, d);
            goto out;
        }
    }
    const int half = (int)nnum / 2;
    for (int a = 0; a < nviews; a++) {
        json_t *e = json_array_get(jv, (size_t)a);
        char src[600];
        snprintf(src, sizeof src, "%s: field 'views'[%d]", path, a);
        long long u, v, index;
        if (!json_is_object(e)) {
            slfm_fail("%s: must be an object {u, v, index}", src);
            goto out;
        }
        if (slfm_json_int(e, "u", true, src, &u) != 1 || slfm_json_int(e, "v", true, src, &v) != 1 ||
            slfm_json_int(e, "index", true, src, &index) != 1)
            goto out;
        if (llabs(u) > half || llabs(v) > half || index != slfm_view_index((int)nnum, (int)u, (int)v)) {
            slfm_fail("%s: view (%lld, %lld) with index %lld does not fit nnum %lld", src, u, v, index, nnum);
            goto out;
        }
        for (int b = 0; b < a; b++)
            if (c->views[b].index == index) {
                slfm_fail("%s: view (%lld, %lld) appears twice", src, u, v);
                goto out;
            }
        c->views[a] = (slfm_view){(int)u, (int)v, (int)index};
        json_t *row = json_array_get(js, (size_t)a);
        if (!json_is_array(row) || json_array_size(row) != (size_t)ndepths) {
            slfm_fail("%s: field 'shift_px'[%d] must hold one [dy, dx] per depth (%d)", path, a, ndepths);
            goto out;
        }
        for (int d = 0; d < ndepths; d++) {
            json_t *pair = json_array_get(row, (size_t)d);
            json_t *y = json_array_get(pair, 0), *x = json_array_get(pair, 1);
            if (!json_is_array(pair) || json_array_size(pair) != 2 || !json_is_number(y) || !json_is_number(x) ||
                !isfinite(json_number_value(y)) || !isfinite(json_number_value(x))) {
                slfm_fail("%s: field 'shift_px'[%d][%d] must be a finite [dy, dx] pair", path, a, d);
                goto out;
            }
            c->shift[((size_t)a * ndepths + d) * 2] = (float)json_number_value(y);
            c->shift[((size_t)a * ndepths + d) * 2 + 1] = (float)json_number_value(x);
        }
    }
    *out = c;
    c = NULL;
    rc = 0;
out:
    slfm_centroids_free(c);
    json_decref(root);
    return rc;
}
