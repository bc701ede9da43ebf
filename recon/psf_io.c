/* PSF files: float32 BigTIFF, deflate-compressed, one page per kernel (see recon/psf.h).
 *
 * Page a * ndepths + d holds the kernel of view a at depth d, (2 radius[d] + 1)^2, centred in a
 * side x side page (side = the largest kernel side) and zero around it. Page 0's ImageDescription is a
 * JSON object:
 *   {"slfm": {"kind": "psf", "version": 1},
 *    "shape": [nviews, ndepths, side, side],       (tifffile reads the file as that 4-D array)
 *    "layout": "...", "model": "...",
 *    "nviews", "ndepths", "side", "optics": {...slfm_optics_to_json...},
 *    "views": [{"u", "v", "index"}...], "z_um": [...], "radius": [...],
 *    "volume_pixel_um", "sensor_pixel_um", "measure_pixel_um", "z_step_um",
 *    "centroid_px": [[[dy, dx] per depth] per view], "zernike_waves": [38 values, index = Noll j]}
 * The loader checks all of it against the pages: count, size, pixel type, finite non-negative values,
 * zero padding outside each kernel, and the centroid table against the kernels.
 */
#include "recon/psf.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <tiffio.h>

enum { PSF_FORMAT_VERSION = 1 };

static int largest_side(const slfm_psf *psf)
{
    int side = 1;
    for (int d = 0; d < psf->ndepths; d++)
        if (slfm_psf_side(psf, d) > side)
            side = slfm_psf_side(psf, d);
    return side;
}

static json_t *build_metadata(const slfm_psf *psf, int side)
{
    char *optics_text = slfm_optics_to_json(&psf->optics);
    if (!optics_text)
        return NULL;
    json_t *optics = json_loads(optics_text, 0, NULL);
    free(optics_text);
    json_t *root = json_object(), *views = json_array(), *z = json_array(), *radius = json_array();
    json_t *cent = json_array(), *zern = json_array(), *shape = json_array(), *tag = json_object();
    if (!optics || !root || !views || !z || !radius || !cent || !zern || !shape || !tag)
        goto oom;
    for (int a = 0; a < psf->nviews; a++) {
        json_array_append_new(views, json_pack("{s:i, s:i, s:i}", "u", psf->views[a].u, "v", psf->views[a].v,
                                               "index", psf->views[a].index));
        json_t *per_depth = json_array();
        for (int d = 0; d < psf->ndepths; d++) {
            const float *c = psf->centroid + ((size_t)a * psf->ndepths + d) * 2;
            json_array_append_new(per_depth, json_pack("[f, f]", (double)c[0], (double)c[1]));
        }
        json_array_append_new(cent, per_depth);
    }
    for (int d = 0; d < psf->ndepths; d++) {
        json_array_append_new(z, json_real(psf->z_um[d]));
        json_array_append_new(radius, json_integer(psf->radius[d]));
    }
    for (int j = 0; j <= SLFM_ZERNIKE_MAX; j++)
        json_array_append_new(zern, json_real(psf->zernike_waves[j]));
    json_array_append_new(shape, json_integer(psf->nviews));
    json_array_append_new(shape, json_integer(psf->ndepths));
    json_array_append_new(shape, json_integer(side));
    json_array_append_new(shape, json_integer(side));
    json_object_set_new(tag, "kind", json_string("psf"));
    json_object_set_new(tag, "version", json_integer(PSF_FORMAT_VERSION));
    json_object_set_new(root, "slfm", tag);
    json_object_set_new(root, "shape", shape);
    json_object_set_new(root, "layout",
                        json_string("page = view * ndepths + depth; the (2 radius[depth] + 1)^2 kernel is "
                                    "centred in each side x side page, zero around it; kernel [ky][kx] is "
                                    "the light a unit point at volume (y0, x0) puts into the view at "
                                    "(y0 + ky - r, x0 + kx - r)"));
    json_object_set_new(root, "model",
                        json_string("scalar Debye objective (sqrt(cos) aplanatic apodization), microlens "
                                    "array, angular-spectrum propagation over f_ml, binned, unit sum per "
                                    "source position, thresholded per depth (docs/psf.md)"));
    json_object_set_new(root, "nviews", json_integer(psf->nviews));
    json_object_set_new(root, "ndepths", json_integer(psf->ndepths));
    json_object_set_new(root, "side", json_integer(side));
    json_object_set_new(root, "optics", optics);
    json_object_set_new(root, "views", views);
    json_object_set_new(root, "z_um", z);
    json_object_set_new(root, "radius", radius);
    json_object_set_new(root, "volume_pixel_um", json_real(slfm_optics_volume_pixel_um(&psf->optics)));
    json_object_set_new(root, "sensor_pixel_um", json_real(psf->optics.mla_pitch_um / psf->optics.nnum));
    json_object_set_new(root, "measure_pixel_um", json_real(slfm_optics_measure_pixel_um(&psf->optics)));
    json_object_set_new(root, "z_step_um", json_real(psf->optics.z_step_um));
    json_object_set_new(root, "centroid_px", cent);
    json_object_set_new(root, "zernike_waves", zern);
    return root;
oom:
    json_decref(optics);
    json_decref(root);
    json_decref(views);
    json_decref(z);
    json_decref(radius);
    json_decref(cent);
    json_decref(zern);
    json_decref(shape);
    json_decref(tag);
    slfm_fail("psf: out of memory for the metadata");
    return NULL;
}

typedef struct {
    const slfm_psf *psf;
    int side;
} save_ctx;

static int fill_page(void *ctx, int page, void *buf)
{
    const save_ctx *s = ctx;
    const slfm_psf *psf = s->psf;
    const int a = page / psf->ndepths, d = page % psf->ndepths;
    const int ks = slfm_psf_side(psf, d), off = (s->side - ks) / 2;
    float *out = buf;
    memset(out, 0, sizeof *out * (size_t)s->side * s->side);
    const float *k = slfm_psf_kernel(psf, a, d);
    for (int y = 0; y < ks; y++)
        memcpy(out + (size_t)(y + off) * s->side + off, k + (size_t)y * ks, sizeof *k * (size_t)ks);
    return 0;
}

int slfm_psf_save(const slfm_psf *psf, const char *path)
{
    long long bad = slfm_find_nonfinite(psf->data, psf->data_len);
    if (bad >= 0)
        return slfm_fail("%s: refusing to write a PSF with a non-finite value (element %lld)", path, bad);
    const int side = largest_side(psf);
    json_t *meta = build_metadata(psf, side);
    if (!meta)
        return slfm_error_prefix("%s", path);
    char *desc = slfm_json_dump(meta);
    json_decref(meta);
    if (!desc)
        return slfm_error_prefix("%s", path);
    slfm_tiff_write_options opt = {.type = SLFM_PIXEL_F32, .bigtiff = true, .description = desc,
                                   .pixel_um = slfm_optics_volume_pixel_um(&psf->optics), .deflate = true};
    save_ctx ctx = {psf, side};
    int rc = slfm_tiff_write_stream(path, psf->nviews * psf->ndepths, side, side, &opt, fill_page, &ctx);
    free(desc);
    return rc;
}

/* ---- loading ---- */

static int get_array(const json_t *root, const char *key, size_t len, const char *path, json_t **out)
{
    json_t *a = json_object_get(root, key);
    if (!a)
        return slfm_fail("%s: metadata: missing field '%s'", path, key);
    if (!json_is_array(a))
        return slfm_fail("%s: metadata: field '%s' must be an array", path, key);
    if (len && json_array_size(a) != len)
        return slfm_fail("%s: metadata: field '%s' has %zu entries, expected %zu", path, key,
                         json_array_size(a), len);
    *out = a;
    return 0;
}

static int get_int(const json_t *root, const char *key, long long lo, long long hi, const char *path, int *out)
{
    long long v;
    char src[600];
    snprintf(src, sizeof src, "%s: metadata", path);
    if (slfm_json_int(root, key, true, src, &v) != 1)
        return -1;
    if (v < lo || v > hi)
        return slfm_fail("%s: metadata: field '%s' = %lld out of range [%lld, %lld]", path, key, v, lo, hi);
    *out = (int)v;
    return 0;
}

static int array_number(const json_t *a, size_t i, const char *key, const char *path, double *out)
{
    json_t *v = json_array_get(a, i);
    if (!json_is_number(v) || !isfinite(json_number_value(v)))
        return slfm_fail("%s: metadata: field '%s'[%zu] is not a finite number", path, key, i);
    *out = json_number_value(v);
    return 0;
}

/* Parses and checks the metadata; allocates *out with the right geometry (kernels still zero). */
static int parse_metadata(const char *path, const char *desc, const slfm_tiff_info *info, slfm_psf **out,
                          float **centroids, int *side_out)
{
    *out = NULL;
    *centroids = NULL;
    if (!desc)
        return slfm_fail("%s: no ImageDescription: not an slfm PSF file", path);
    json_t *root;
    char msrc[600];
    snprintf(msrc, sizeof msrc, "%s: metadata", path);
    if (slfm_json_parse_object(desc, strlen(desc), msrc, &root) != 0)
        return -1;
    int rc = -1;
    slfm_psf *psf = NULL;
    slfm_view *views = NULL;
    double *z = NULL;
    int *radius = NULL;
    float *cent = NULL;
    json_t *tag = json_object_get(root, "slfm");
    const char *kind = "";
    long long version = 0;
    if (!json_is_object(tag) || !json_is_string(json_object_get(tag, "kind")) ||
        strcmp((kind = json_string_value(json_object_get(tag, "kind"))), "psf") != 0) {
        slfm_fail("%s: metadata: field 'slfm' must be {\"kind\": \"psf\", ...}: not an slfm PSF file", path);
        goto out;
    }
    if (!json_is_integer(json_object_get(tag, "version")) ||
        (version = json_integer_value(json_object_get(tag, "version"))) != PSF_FORMAT_VERSION) {
        slfm_fail("%s: metadata: field 'slfm.version' must be %d", path, PSF_FORMAT_VERSION);
        goto out;
    }
    int nviews = 0, ndepths = 0, side = 0;
    if (get_int(root, "nviews", 1, 4096, path, &nviews) || get_int(root, "ndepths", 1, 4097, path, &ndepths) ||
        get_int(root, "side", 1, 8193, path, &side))
        goto out;
    if (info->pages != nviews * ndepths) {
        slfm_fail("%s: %d pages, but the metadata declare %d views x %d depths = %d", path, info->pages, nviews,
                  ndepths, nviews * ndepths);
        goto out;
    }
    if (info->width != side || info->height != side) {
        slfm_fail("%s: pages are %dx%d, but field 'side' is %d", path, info->height, info->width, side);
        goto out;
    }
    if (info->sample_format != SAMPLEFORMAT_IEEEFP || info->bits_per_sample != 32) {
        slfm_fail("%s: pages must be float32 (found %d-bit, format %d)", path, info->bits_per_sample,
                  info->sample_format);
        goto out;
    }
    json_t *jopt = json_object_get(root, "optics");
    if (!json_is_object(jopt)) {
        slfm_fail("%s: metadata: field 'optics' must be an object", path);
        goto out;
    }
    slfm_optics optics;
    slfm_optics_preset("63x-1.4", &optics);
    {
        /* A custom configuration carries "preset": "", which names no preset to reset to. */
        json_t *copy = json_deep_copy(jopt);
        json_t *pre = copy ? json_object_get(copy, "preset") : NULL;
        if (json_is_string(pre) && json_string_value(pre)[0] == '\0')
            json_object_del(copy, "preset");
        char *text = copy ? slfm_json_dump(copy) : NULL;
        json_decref(copy);
        char src[600];
        snprintf(src, sizeof src, "%s: metadata 'optics'", path);
        int orc = text ? slfm_optics_apply_json(&optics, text, strlen(text), src) : -1;
        free(text);
        if (orc != 0)
            goto out;
    }
    if (slfm_optics_num_depths(&optics) != ndepths) {
        slfm_fail("%s: metadata: the optics' z range has %d planes, field 'ndepths' is %d", path,
                  slfm_optics_num_depths(&optics), ndepths);
        goto out;
    }
    json_t *jv, *jz, *jr, *jc, *jzern;
    if (get_array(root, "views", (size_t)nviews, path, &jv) || get_array(root, "z_um", (size_t)ndepths, path, &jz) ||
        get_array(root, "radius", (size_t)ndepths, path, &jr) ||
        get_array(root, "centroid_px", (size_t)nviews, path, &jc) ||
        get_array(root, "zernike_waves", SLFM_ZERNIKE_MAX + 1, path, &jzern))
        goto out;
    views = malloc(sizeof *views * (size_t)nviews);
    z = malloc(sizeof *z * (size_t)ndepths);
    radius = malloc(sizeof *radius * (size_t)ndepths);
    cent = malloc(sizeof *cent * (size_t)nviews * ndepths * 2);
    if (!views || !z || !radius || !cent) {
        slfm_fail("%s: out of memory", path);
        goto out;
    }
    const int c = optics.nnum / 2;
    for (int a = 0; a < nviews; a++) {
        json_t *e = json_array_get(jv, (size_t)a);
        long long u, v, index;
        char src[600];
        snprintf(src, sizeof src, "%s: metadata 'views'[%d]", path, a);
        if (!json_is_object(e) || slfm_json_int(e, "u", true, src, &u) != 1 ||
            slfm_json_int(e, "v", true, src, &v) != 1 || slfm_json_int(e, "index", true, src, &index) != 1) {
            if (!json_is_object(e))
                slfm_fail("%s: must be an object {u, v, index}", src);
            goto out;
        }
        if (llabs(u) > c || llabs(v) > c || index != slfm_view_index(optics.nnum, (int)u, (int)v)) {
            slfm_fail("%s: view (%lld, %lld) index %lld does not fit nnum %d", src, u, v, index, optics.nnum);
            goto out;
        }
        for (int b = 0; b < a; b++)
            if (views[b].index == index) {
                slfm_fail("%s: view (%lld, %lld) appears twice", src, u, v);
                goto out;
            }
        views[a] = (slfm_view){(int)u, (int)v, (int)index};
        json_t *row = json_array_get(jc, (size_t)a);
        if (!json_is_array(row) || json_array_size(row) != (size_t)ndepths) {
            slfm_fail("%s: metadata: field 'centroid_px'[%d] must hold %d [dy, dx] pairs", path, a, ndepths);
            goto out;
        }
        for (int d = 0; d < ndepths; d++) {
            json_t *pair = json_array_get(row, (size_t)d);
            double dy, dx;
            if (!json_is_array(pair) || json_array_size(pair) != 2 ||
                array_number(pair, 0, "centroid_px", path, &dy) || array_number(pair, 1, "centroid_px", path, &dx)) {
                slfm_fail("%s: metadata: field 'centroid_px'[%d][%d] must be a finite [dy, dx] pair", path, a, d);
                goto out;
            }
            cent[((size_t)a * ndepths + d) * 2] = (float)dy;
            cent[((size_t)a * ndepths + d) * 2 + 1] = (float)dx;
        }
    }
    for (int d = 0; d < ndepths; d++) {
        double r;
        if (array_number(jz, (size_t)d, "z_um", path, &z[d]) || array_number(jr, (size_t)d, "radius", path, &r))
            goto out;
        if (fabs(z[d] - slfm_optics_depth_um(&optics, d)) > 1e-6 * (1 + fabs(z[d]))) {
            slfm_fail("%s: metadata: field 'z_um'[%d] = %g differs from the optics' plane %g", path, d, z[d],
                      slfm_optics_depth_um(&optics, d));
            goto out;
        }
        if (r != floor(r) || r < 0 || 2 * r + 1 > side) {
            slfm_fail("%s: metadata: field 'radius'[%d] = %g must be an integer with 2 r + 1 <= side %d", path, d,
                      r, side);
            goto out;
        }
        radius[d] = (int)r;
    }
    double vox;
    if (slfm_json_number(root, "volume_pixel_um", true, msrc, &vox) != 1)
        goto out;
    if (fabs(vox - slfm_optics_volume_pixel_um(&optics)) > 1e-9 * vox) {
        slfm_fail("%s: metadata: field 'volume_pixel_um' = %g disagrees with the optics (%g)", path, vox,
                  slfm_optics_volume_pixel_um(&optics));
        goto out;
    }
    if (slfm_psf_alloc(&optics, nviews, views, ndepths, z, radius, &psf) != 0) {
        slfm_error_prefix("%s", path);
        goto out;
    }
    for (int j = 0; j <= SLFM_ZERNIKE_MAX; j++)
        if (array_number(jzern, (size_t)j, "zernike_waves", path, &psf->zernike_waves[j]))
            goto out;
    *out = psf;
    psf = NULL;
    *centroids = cent;
    cent = NULL;
    *side_out = side;
    rc = 0;
out:
    slfm_psf_free(psf);
    free(views);
    free(z);
    free(radius);
    free(cent);
    json_decref(root);
    return rc;
}

int slfm_psf_load(const char *path, slfm_psf **out)
{
    *out = NULL;
    slfm_tiff_info info;
    if (slfm_tiff_read_info(path, &info) != 0)
        return -1;
    slfm_psf *psf;
    float *centroids;
    int side;
    if (parse_metadata(path, info.description, &info, &psf, &centroids, &side) != 0) {
        slfm_tiff_info_free(&info);
        return -1;
    }
    /* Read a view's pages at a time (about ndepths x side^2 floats), crop, and check. */
    const int nd = psf->ndepths;
    const size_t page = (size_t)side * side;
    float *buf = malloc(sizeof *buf * page * nd);
    int rc = -1;
    if (!buf) {
        slfm_fail("%s: out of memory for %d pages of %dx%d", path, nd, side, side);
        goto out;
    }
    for (int a = 0; a < psf->nviews; a++) {
        if (slfm_tiff_read_pages_f32(path, a * nd, nd, buf, &info) != 0)
            goto out;
        for (int d = 0; d < nd; d++) {
            const float *p = buf + page * d;
            const int pg = a * nd + d;
            long long bad = slfm_find_nonfinite(p, page);
            if (bad >= 0) {
                slfm_fail("%s: page %d (view %d, depth %d): non-finite value at pixel (%lld, %lld)", path, pg, a, d,
                          bad / side, bad % side);
                goto out;
            }
            const int ks = slfm_psf_side(psf, d), off = (side - ks) / 2;
            float *k = psf->data + psf->offset[(size_t)a * nd + d];
            for (int y = 0; y < side; y++)
                for (int x = 0; x < side; x++) {
                    const float v = p[(size_t)y * side + x];
                    if (v < 0) {
                        slfm_fail("%s: page %d (view %d, depth %d): negative value %g at pixel (%d, %d)", path, pg,
                                  a, d, v, y, x);
                        goto out;
                    }
                    const bool inside = y >= off && y < off + ks && x >= off && x < off + ks;
                    if (inside)
                        k[(size_t)(y - off) * ks + (x - off)] = v;
                    else if (v != 0) {
                        slfm_fail("%s: page %d (view %d, depth %d): light at pixel (%d, %d), outside the kernel "
                                  "radius %d of field 'radius'",
                                  path, pg, a, d, y, x, psf->radius[d]);
                        goto out;
                    }
                }
        }
    }
    slfm_psf_update_centroids(psf);
    for (int a = 0; a < psf->nviews; a++)
        for (int d = 0; d < nd; d++)
            for (int i = 0; i < 2; i++) {
                const size_t at = ((size_t)a * nd + d) * 2 + i;
                if (fabs(psf->centroid[at] - centroids[at]) > 1e-3 * (1 + fabs(centroids[at]))) {
                    slfm_fail("%s: metadata: field 'centroid_px'[%d][%d] = [%g, %g] disagrees with the kernel's "
                              "centre of mass [%g, %g]",
                              path, a, d, centroids[at - i], centroids[at - i + 1], psf->centroid[at - i],
                              psf->centroid[at - i + 1]);
                    goto out;
                }
            }
    *out = psf;
    psf = NULL;
    rc = 0;
out:
    free(buf);
    free(centroids);
    slfm_psf_free(psf);
    slfm_tiff_info_free(&info);
    return rc;
}
