/* The centroid table (recon/centroids.h) and its c.json file. */
#include "recon/centroids.h"

#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

void slfm_centroids_free(slfm_centroids *c)
{
    if (!c)
        return;
    free(c->views);
    free(c->z_um);
    free(c->shift);
    free(c);
}

static slfm_centroids *centroids_alloc(int nviews, int ndepths)
{
    slfm_centroids *c = calloc(1, sizeof *c);
    if (!c)
        return NULL;
    c->nviews = nviews;
    c->ndepths = ndepths;
    c->views = calloc((size_t)nviews, sizeof *c->views);
    c->z_um = calloc((size_t)ndepths, sizeof *c->z_um);
    c->shift = calloc((size_t)nviews * ndepths * 2, sizeof *c->shift);
    if (!c->views || !c->z_um || !c->shift) {
        slfm_centroids_free(c);
        return NULL;
    }
    return c;
}

int slfm_centroids_from_psf(const slfm_psf *psf, slfm_centroids **out)
{
    *out = NULL;
    slfm_centroids *c = centroids_alloc(psf->nviews, psf->ndepths);
    if (!c)
        return slfm_fail("centroids: out of memory");
    memcpy(c->views, psf->views, sizeof *c->views * (size_t)psf->nviews);
    memcpy(c->z_um, psf->z_um, sizeof *c->z_um * (size_t)psf->ndepths);
    memcpy(c->shift, psf->centroid, sizeof(float) * 2 * (size_t)psf->nviews * psf->ndepths);
    c->nnum = psf->optics.nnum;
    c->scan = psf->optics.scan;
    c->volume_pixel_um = slfm_optics_volume_pixel_um(&psf->optics);
    *out = c;
    return 0;
}

int slfm_centroids_load(const char *path, slfm_centroids **out)
{
    *out = NULL;
    char *text;
    size_t len;
    if (slfm_read_file(path, (size_t)256 << 20, &text, &len) != 0)
        return -1;
    json_t *root;
    int rc = slfm_json_parse_object(text, len, path, &root);
    free(text);
    if (rc != 0)
        return -1;
    slfm_centroids *c = NULL;
    long long nnum = 0, scan = 0;
    double vpx = 0;
    json_t *views = json_object_get(root, "views"), *z = json_object_get(root, "z_um"),
           *sh = json_object_get(root, "shift_px");
    if (slfm_json_int(root, "nnum", true, path, &nnum) < 0 || slfm_json_int(root, "scan", true, path, &scan) < 0 ||
        slfm_json_number(root, "volume_pixel_um", true, path, &vpx) < 0)
        goto fail;
    if (nnum < 1 || nnum > 99 || nnum % 2 == 0 || scan < 1 || scan > 99 || !(vpx > 0)) {
        slfm_fail("%s: nnum %lld (odd, 1..99), scan %lld (1..99) or volume_pixel_um %g out of range", path, nnum,
                  scan, vpx);
        goto fail;
    }
    if (!json_is_array(views) || json_array_size(views) < 1 || json_array_size(views) > 100000) {
        slfm_fail("%s: field 'views': expected a non-empty array", path);
        goto fail;
    }
    if (!json_is_array(z) || json_array_size(z) < 1 || json_array_size(z) > 100000) {
        slfm_fail("%s: field 'z_um': expected a non-empty array of numbers", path);
        goto fail;
    }
    const int nv = (int)json_array_size(views), nd = (int)json_array_size(z);
    if (!json_is_array(sh) || json_array_size(sh) != (size_t)nv) {
        slfm_fail("%s: field 'shift_px': expected %d entries (one per view)", path, nv);
        goto fail;
    }
    c = centroids_alloc(nv, nd);
    if (!c) {
        slfm_fail("%s: out of memory", path);
        goto fail;
    }
    c->nnum = (int)nnum;
    c->scan = (int)scan;
    c->volume_pixel_um = vpx;
    const int half = (int)nnum / 2;
    for (int a = 0; a < nv; a++) {
        json_t *v = json_array_get(views, (size_t)a);
        long long u = 0, w = 0, idx = 0;
        char src[64 + 4096];
        snprintf(src, sizeof src, "%s: views[%d]", path, a);
        if (!json_is_object(v) || slfm_json_int(v, "u", true, src, &u) < 0 || slfm_json_int(v, "v", true, src, &w) < 0 ||
            slfm_json_int(v, "index", true, src, &idx) < 0) {
            if (!json_is_object(v))
                slfm_fail("%s: expected an object {u, v, index}", src);
            goto fail;
        }
        if (u < -half || u > half || w < -half || w > half || idx != slfm_view_index((int)nnum, (int)u, (int)w)) {
            slfm_fail("%s: (u %lld, v %lld, index %lld) is not a view of nnum %lld", src, u, w, idx, nnum);
            goto fail;
        }
        c->views[a] = (slfm_view){.u = (int)u, .v = (int)w, .index = (int)idx};
        json_t *row = json_array_get(sh, (size_t)a);
        if (!json_is_array(row) || json_array_size(row) != (size_t)nd) {
            slfm_fail("%s: shift_px[%d]: expected %d [dy, dx] pairs (one per depth)", path, a, nd);
            goto fail;
        }
        for (int d = 0; d < nd; d++) {
            json_t *p = json_array_get(row, (size_t)d);
            json_t *dy = json_array_get(p, 0), *dx = json_array_get(p, 1);
            if (!json_is_array(p) || json_array_size(p) != 2 || !json_is_number(dy) || !json_is_number(dx) ||
                !isfinite(json_number_value(dy)) || !isfinite(json_number_value(dx))) {
                slfm_fail("%s: shift_px[%d][%d]: expected [dy, dx], two finite numbers", path, a, d);
                goto fail;
            }
            c->shift[((size_t)a * nd + d) * 2] = (float)json_number_value(dy);
            c->shift[((size_t)a * nd + d) * 2 + 1] = (float)json_number_value(dx);
        }
    }
    for (int d = 0; d < nd; d++) {
        json_t *e = json_array_get(z, (size_t)d);
        if (!json_is_number(e) || !isfinite(json_number_value(e))) {
            slfm_fail("%s: z_um[%d]: expected a finite number", path, d);
            goto fail;
        }
        c->z_um[d] = json_number_value(e);
    }
    json_decref(root);
    *out = c;
    return 0;
fail:
    json_decref(root);
    slfm_centroids_free(c);
    return -1;
}

int slfm_centroids_save(const slfm_centroids *c, const char *path)
{
    json_t *root = json_object(), *views = json_array(), *z = json_array(), *sh = json_array();
    for (int a = 0; a < c->nviews; a++) {
        json_t *v = json_object();
        json_object_set_new(v, "u", json_integer(c->views[a].u));
        json_object_set_new(v, "v", json_integer(c->views[a].v));
        json_object_set_new(v, "index", json_integer(c->views[a].index));
        json_array_append_new(views, v);
        json_t *row = json_array();
        for (int d = 0; d < c->ndepths; d++) {
            json_t *p = json_array();
            json_array_append_new(p, json_real(c->shift[((size_t)a * c->ndepths + d) * 2]));
            json_array_append_new(p, json_real(c->shift[((size_t)a * c->ndepths + d) * 2 + 1]));
            json_array_append_new(row, p);
        }
        json_array_append_new(sh, row);
    }
    for (int d = 0; d < c->ndepths; d++)
        json_array_append_new(z, json_real(c->z_um[d]));
    json_object_set_new(root, "views", views);
    json_object_set_new(root, "z_um", z);
    json_object_set_new(root, "shift_px", sh);
    json_object_set_new(root, "nnum", json_integer(c->nnum));
    json_object_set_new(root, "scan", json_integer(c->scan));
    json_object_set_new(root, "volume_pixel_um", json_real(c->volume_pixel_um));
    char *text = json_dumps(root, JSON_COMPACT | JSON_REAL_PRECISION(9));
    json_decref(root);
    if (!text)
        return slfm_fail("%s: cannot serialise the centroid table", path);
    int rc = slfm_write_file_atomic(path, text, strlen(text));
    free(text);
    return rc;
}
