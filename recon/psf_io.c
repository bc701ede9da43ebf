/* PSF files, format version 2 (see recon/psf.h): float32 BigTIFF, one page per kernel in its own size.
 *
 * Page a * ndepths + d holds the kernel of view a at depth d, (2 radius[d] + 1)^2, nothing around it.
 * Page 0's ImageDescription is a JSON object:
 *   {"slfm": {"kind": "psf", "version": 2}, "layout": "...", "model": "...",
 *    "nviews", "ndepths", "optics": {...slfm_optics_to_json...},
 *    "views": [{"u", "v", "index"}...], "z_um": [...], "radius": [...],
 *    "volume_pixel_um", "sensor_pixel_um", "measure_pixel_um", "z_step_um",
 *    "centroid_px": [[[dy, dx] per depth] per view], "centroid_of": "light" | "kernels",
 *    "zernike_waves": [38 values, index = Noll j]}
 * It never contains the key "shape": tifffile would take the file for one shaped array (its
 * "shaped" series), which pages of several sizes are not.
 * Version 1 padded every page to the largest side and needed deflate to stay small; loading one meant
 * decompressing ~13.5 GB for the 169-view 63x-1.4 PSF, with a fresh seek from the file's start per view.
 */
#include "recon/psf.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/pupil_field.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <math.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <tiffio.h>

enum { PSF_FORMAT_VERSION = 2 };

void slfm_psf_save_options_default(slfm_psf_save_options *opt)
{
    memset(opt, 0, sizeof *opt);
    opt->deflate = true;
}

static json_t *build_metadata(const slfm_psf *psf)
{
    char *optics_text = slfm_optics_to_json(&psf->optics);
    if (!optics_text)
        return NULL;
    json_t *optics = json_loads(optics_text, 0, NULL);
    free(optics_text);
    json_t *root = json_object(), *views = json_array(), *z = json_array(), *radius = json_array();
    json_t *cent = json_array(), *zern = json_array(), *tag = json_object();
    if (!optics || !root || !views || !z || !radius || !cent || !zern || !tag)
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
    json_object_set_new(tag, "kind", json_string("psf"));
    json_object_set_new(tag, "version", json_integer(PSF_FORMAT_VERSION));
    json_object_set_new(root, "slfm", tag);
    json_object_set_new(root, "layout",
                        json_string("page = view * ndepths + depth holds that kernel, (2 radius[depth] + 1) "
                                    "pixels square; kernel [ky][kx] is the light a unit point at volume (y0, x0) "
                                    "puts into the view at (y0 + ky - r, x0 + kx - r)"));
    json_object_set_new(root, "model",
                        json_string("scalar Debye objective (sqrt(cos) aplanatic apodization), microlens "
                                    "array, angular-spectrum propagation over f_ml, binned, unit sum per "
                                    "source position, thresholded per depth (docs/psf.md)"));
    json_object_set_new(root, "nviews", json_integer(psf->nviews));
    json_object_set_new(root, "ndepths", json_integer(psf->ndepths));
    json_object_set_new(root, "optics", optics);
    json_object_set_new(root, "views", views);
    json_object_set_new(root, "z_um", z);
    json_object_set_new(root, "radius", radius);
    json_object_set_new(root, "volume_pixel_um", json_real(slfm_optics_volume_pixel_um(&psf->optics)));
    json_object_set_new(root, "sensor_pixel_um", json_real(psf->optics.mla_pitch_um / psf->optics.nnum));
    json_object_set_new(root, "measure_pixel_um", json_real(slfm_optics_measure_pixel_um(&psf->optics)));
    json_object_set_new(root, "z_step_um", json_real(psf->optics.z_step_um));
    json_object_set_new(root, "centroid_px", cent);
    json_object_set_new(root, "centroid_of", json_string(psf->centroid_of_kernels ? "kernels" : "light"));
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
    json_decref(tag);
    slfm_fail("psf: out of memory for the metadata");
    return NULL;
}

static int fill_page(void *ctx, int page, void *buf)
{
    const slfm_psf *psf = ctx;
    const int a = page / psf->ndepths, d = page % psf->ndepths, side = slfm_psf_side(psf, d);
    memcpy(buf, slfm_psf_kernel(psf, a, d), sizeof(float) * (size_t)side * side);
    return 0;
}

int slfm_psf_save_with(const slfm_psf *psf, const char *path, const slfm_psf_save_options *opt)
{
    long long bad = slfm_find_nonfinite(psf->data, psf->data_len);
    if (bad >= 0)
        return slfm_fail("%s: refusing to write a PSF with a non-finite value (element %lld)", path, bad);
    for (size_t i = 0; i < (size_t)psf->nviews * psf->ndepths * 2; i++)
        if (!isfinite(psf->centroid[i]))
            return slfm_fail("%s: refusing to write a non-finite centroid (view %zu, depth %zu)", path,
                             i / 2 / (size_t)psf->ndepths, i / 2 % (size_t)psf->ndepths);
    json_t *meta = build_metadata(psf);
    if (!meta)
        return slfm_error_prefix("%s", path);
    char *desc = slfm_json_dump(meta);
    json_decref(meta);
    if (!desc)
        return slfm_error_prefix("%s", path);
    const int pages = psf->nviews * psf->ndepths;
    int *sides = malloc(sizeof *sides * (size_t)pages);
    if (!sides) {
        free(desc);
        return slfm_fail("%s: out of memory", path);
    }
    for (int p = 0; p < pages; p++)
        sides[p] = slfm_psf_side(psf, p % psf->ndepths);
    slfm_tiff_write_options topt = {.type = SLFM_PIXEL_F32, .bigtiff = true, .description = desc,
                                    .pixel_um = slfm_optics_volume_pixel_um(&psf->optics),
                                    .deflate = opt->deflate};
    int rc = slfm_tiff_write_pages(path, pages, sides, sides, &topt, fill_page, (void *)psf);
    free(sides);
    free(desc);
    return rc;
}

int slfm_psf_save(const slfm_psf *psf, const char *path)
{
    slfm_psf_save_options opt;
    slfm_psf_save_options_default(&opt);
    return slfm_psf_save_with(psf, path, &opt);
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

/* Parses and checks the metadata against the file's pages; allocates *out with the right geometry
 * (kernels still zero) and fills its centroid table. */
static int parse_metadata(const char *path, const slfm_tiff_layout *layout, slfm_psf **out)
{
    *out = NULL;
    const char *desc = layout->description;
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
    long long version = 0;
    if (!json_is_object(tag) || !json_is_string(json_object_get(tag, "kind")) ||
        strcmp(json_string_value(json_object_get(tag, "kind")), "psf") != 0) {
        slfm_fail("%s: metadata: field 'slfm' must be {\"kind\": \"psf\", ...}: not an slfm PSF file", path);
        goto out;
    }
    if (!json_is_integer(json_object_get(tag, "version")) ||
        (version = json_integer_value(json_object_get(tag, "version"))) != PSF_FORMAT_VERSION) {
        if (version == 1)
            slfm_fail("%s: metadata: field 'slfm.version' is 1 (padded pages, an earlier format): regenerate it "
                      "with slfm psf, which writes version %d",
                      path, PSF_FORMAT_VERSION);
        else
            slfm_fail("%s: metadata: field 'slfm.version' must be %d", path, PSF_FORMAT_VERSION);
        goto out;
    }
    int nviews = 0, ndepths = 0;
    if (get_int(root, "nviews", 1, 4096, path, &nviews) || get_int(root, "ndepths", 1, 4097, path, &ndepths))
        goto out;
    if (layout->pages != nviews * ndepths) {
        slfm_fail("%s: %d pages, but the metadata declare %d views x %d depths = %d", path, layout->pages, nviews,
                  ndepths, nviews * ndepths);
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
        if (r != floor(r) || r < 0 || r > 4096) {
            slfm_fail("%s: metadata: field 'radius'[%d] = %g must be an integer in [0, 4096]", path, d, r);
            goto out;
        }
        radius[d] = (int)r;
    }
    /* Every page's size against its depth's radius, before any pixel is read. */
    for (int pg = 0; pg < layout->pages; pg++) {
        const slfm_tiff_page_info *pi = &layout->page[pg];
        const int d = pg % ndepths, side = 2 * radius[d] + 1;
        if (pi->height != side || pi->width != side) {
            slfm_fail("%s: page %d (view %d, depth %d) is %dx%d, but field 'radius'[%d] = %d makes it %dx%d", path,
                      pg, pg / ndepths, d, pi->height, pi->width, d, radius[d], side, side);
            goto out;
        }
        if (pi->sample_format != SAMPLEFORMAT_IEEEFP || pi->bits_per_sample != 32) {
            slfm_fail("%s: page %d must be float32 (found %d-bit, format %d)", path, pg, pi->bits_per_sample,
                      pi->sample_format);
            goto out;
        }
    }
    const char *cof = NULL;
    if (slfm_json_string(root, "centroid_of", true, msrc, &cof) != 1)
        goto out;
    if (strcmp(cof, "light") != 0 && strcmp(cof, "kernels") != 0) {
        slfm_fail("%s: metadata: field 'centroid_of' = '%s' must be 'light' or 'kernels'", path, cof);
        goto out;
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
    memcpy(psf->centroid, cent, sizeof *cent * (size_t)nviews * ndepths * 2);
    psf->centroid_of_kernels = strcmp(cof, "kernels") == 0;
    *out = psf;
    psf = NULL;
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

typedef struct {
    slfm_psf *psf;
    double *moments; /* [pages][3]: sum, sum dy, sum dx of each kernel (for a "kernels" centroid table) */
} load_ctx;

/* Pages decode straight into their kernels (their sizes were checked against the radii). */
static float *page_dest(void *ctx, int page, int height, int width)
{
    slfm_psf *psf = ((const load_ctx *)ctx)->psf;
    const int nd = psf->ndepths, d = page % nd, side = slfm_psf_side(psf, d);
    if (height != side || width != side)
        return NULL; /* take_page reports it */
    return psf->data + psf->offset[(size_t)(page / nd) * nd + d];
}

/* One page, in its kernel: finite and non-negative values, and its moments (called concurrently for
 * different pages). */
static int take_page(void *ctx, int page, const float *data, int height, int width)
{
    const load_ctx *lc = ctx;
    slfm_psf *psf = lc->psf;
    const int nd = psf->ndepths, a = page / nd, d = page % nd, r = psf->radius[d], side = 2 * r + 1;
    if (height != side || width != side)
        return slfm_fail("view %d, depth %d: %dx%d, not the %dx%d of its radius", a, d, height, width, side, side);
    double s = 0, sy = 0, sx = 0;
    for (int y = 0; y < side; y++) {
        const float *row = data + (size_t)y * side;
        double rs = 0, rx = 0;
        bool ok = true;
        for (int x = 0; x < side; x++) {
            const float v = row[x];
            ok &= isfinite(v) && v >= 0;
            rs += v;
            rx += (double)v * (x - r);
        }
        if (!ok)
            for (int x = 0; x < side; x++) {
                if (!isfinite(row[x]))
                    return slfm_fail("view %d, depth %d: non-finite value at pixel (%d, %d)", a, d, y, x);
                if (row[x] < 0)
                    return slfm_fail("view %d, depth %d: negative value %g at pixel (%d, %d)", a, d, row[x], y, x);
            }
        s += rs;
        sy += rs * (y - r);
        sx += rx;
    }
    double *m = lc->moments + (size_t)page * 3;
    m[0] = s;
    m[1] = sy;
    m[2] = sx;
    return 0;
}

/* The stored centroid table against the kernels: exactly (to float rounding) for a "kernels" table; for
 * the un-thresholded light's, which the kernels cannot reproduce, within the objective's geometric cone
 * at that depth (plus the pupil's ray deviation) or the kernel, plus two lenslets. */
static int check_centroids(const char *path, const slfm_psf *psf, const double *moments)
{
    const slfm_optics *o = &psf->optics;
    const double vox = slfm_optics_volume_pixel_um(o), tan_a = tan(asin(o->na / o->n));
    const double dev = slfm_pupil_ray_deviation_um(o, psf->zernike_waves, SLFM_ZERNIKE_MAX);
    const int nd = psf->ndepths;
    for (int a = 0; a < psf->nviews; a++)
        for (int d = 0; d < nd; d++) {
            const size_t at = (size_t)a * nd + d;
            const float *c = psf->centroid + at * 2;
            const double *m = moments + at * 3;
            if (psf->centroid_of_kernels) {
                const double ky = m[0] > 0 ? m[1] / m[0] : 0, kx = m[0] > 0 ? m[2] / m[0] : 0;
                if (fabs(c[0] - ky) > 1e-3 * (1 + fabs(ky)) || fabs(c[1] - kx) > 1e-3 * (1 + fabs(kx)))
                    return slfm_fail("%s: metadata: field 'centroid_px'[%d][%d] = [%g, %g] disagrees with the kernel's "
                                     "centre of mass [%g, %g] (field 'centroid_of' is 'kernels')",
                                     path, a, d, c[0], c[1], ky, kx);
            } else {
                double bound = (fabs(psf->z_um[d]) * tan_a + dev) / vox;
                if (psf->radius[d] > bound)
                    bound = psf->radius[d];
                bound += 2 * o->nnum;
                if (fabs(c[0]) > bound || fabs(c[1]) > bound)
                    return slfm_fail("%s: metadata: field 'centroid_px'[%d][%d] = [%g, %g] lies outside the light's "
                                     "reach at z %g um (%.0f px)",
                                     path, a, d, c[0], c[1], psf->z_um[d], bound);
            }
        }
    return 0;
}

int slfm_psf_load(const char *path, slfm_psf **out)
{
    *out = NULL;
    slfm_tiff_layout layout;
    if (slfm_tiff_read_layout(path, &layout) != 0)
        return -1;
    slfm_psf *psf = NULL;
    load_ctx lc = {0};
    int rc = -1;
    if (parse_metadata(path, &layout, &psf) != 0)
        goto out;
    lc.psf = psf;
    lc.moments = malloc(sizeof *lc.moments * (size_t)layout.pages * 3);
    if (!lc.moments) {
        slfm_fail("%s: out of memory", path);
        goto out;
    }
    if (slfm_tiff_read_each_f32(path, &layout, 0, page_dest, take_page, &lc) != 0 || check_centroids(path, psf, lc.moments) != 0)
        goto out;
    *out = psf;
    psf = NULL;
    rc = 0;
out:
    free(lc.moments);
    slfm_psf_free(psf);
    slfm_tiff_layout_free(&layout);
    return rc;
}
