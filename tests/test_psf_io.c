/* PSF files and centroid tables: exact round trips, and one-line errors naming the file and the field for
 * truncated files, wrong page counts and sizes, wrong or missing metadata, non-finite and negative values,
 * pages of the wrong size for their depth, and tampered centroid tables (both definitions). With an argument, leaves a small
 * PSF and its c.json in that directory for the tifffile cross-check (tests/py/test_psf_files.py). */
#include "recon/centroids.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/psf.h"
#include "recon/psf_model.h"
#include "recon/tiff_io.h"
#include "tests/check.h"
#include "tests/psf_test_optics.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

/* The PSF tests' small optics over z -1..1.5 um (6 planes) and 5 views. */
static slfm_optics io_optics(void)
{
    slfm_optics o = small_optics();
    o.z_min_um = -1;
    o.z_max_um = 1.5;
    o.z_step_um = 0.5;
    o.view_radius = 1;
    return o;
}

static slfm_psf *make_psf(void)
{
    slfm_optics o = io_optics();
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    opt.zernike_waves[7] = 0.05; /* a pupil to round-trip */
    slfm_psf_tuning t;
    slfm_psf_tuning_default(&t);
    t.measure_plans = false;
    slfm_psf *psf = NULL;
    if (slfm_psf_generate_tuned(&o, &opt, &t, NULL, &psf, NULL) != 0) {
        fprintf(stderr, "generate: %s\n", slfm_error());
        exit(1);
    }
    return psf;
}

static void expect_load_error(const char *path, const char *what, const char *needle)
{
    slfm_psf *back = (slfm_psf *)1;
    int rc = slfm_psf_load(path, &back);
    CHECK_MSG(rc != 0 && back == NULL, "%s: loaded", what);
    const char *msg = slfm_error();
    CHECK_MSG(strstr(msg, path) != NULL, "%s: message does not name the file: %s", what, msg);
    CHECK_MSG(strstr(msg, needle) != NULL, "%s: message lacks '%s': %s", what, needle, msg);
    CHECK_MSG(strchr(msg, '\n') == NULL, "%s: message is not one line", what);
    printf("%-52s %s\n", what, msg);
    if (rc == 0)
        slfm_psf_free(back);
}

/* Rewrites the file with a modified description and/or pages (pages of sides[p]^2 floats, one after the
 * other, as psf->data holds them). */
typedef void (*json_edit)(json_t *root);

typedef struct {
    const float *data;
    const size_t *start;
    const int *sides;
} pages_src;

static int copy_page(void *ctx, int page, void *buf)
{
    const pages_src *ps = ctx;
    memcpy(buf, ps->data + ps->start[page], sizeof(float) * (size_t)ps->sides[page] * ps->sides[page]);
    return 0;
}

static void write_variant(const char *path, const float *data, int pages, const int *sides, const char *desc)
{
    size_t *start = malloc(sizeof *start * (size_t)pages);
    size_t at = 0;
    for (int p = 0; p < pages; p++) {
        start[p] = at;
        at += (size_t)sides[p] * sides[p];
    }
    pages_src ps = {data, start, sides};
    slfm_tiff_write_options opt = {.type = SLFM_PIXEL_F32, .bigtiff = true, .description = desc};
    CHECK_MSG(slfm_tiff_write_pages(path, pages, sides, sides, &opt, copy_page, &ps) == 0, "%s", slfm_error());
    free(start);
}

static char *edited(const char *desc, json_edit edit)
{
    json_t *root = json_loads(desc, 0, NULL);
    edit(root);
    char *s = json_dumps(root, JSON_COMPACT);
    json_decref(root);
    return s;
}

static void drop_radius(json_t *r) { json_object_del(r, "radius"); }
static void bad_na(json_t *r) { json_object_set_new(json_object_get(r, "optics"), "na", json_real(1.2)); }
static void big_radius(json_t *r) { json_array_set_new(json_object_get(r, "radius"), 0, json_integer(500)); }
static void small_radius(json_t *r)
{
    json_t *a = json_object_get(r, "radius");
    json_array_set_new(a, 5, json_integer(json_integer_value(json_array_get(a, 5)) - 2));
}
static void shifted_z(json_t *r) { json_array_set_new(json_object_get(r, "z_um"), 1, json_real(0.123)); }
static void bad_view(json_t *r)
{
    json_object_set_new(json_array_get(json_object_get(r, "views"), 1), "index", json_integer(3));
}
static void not_psf(json_t *r) { json_object_set_new(json_object_get(r, "slfm"), "kind", json_string("volume")); }
static void version_1(json_t *r) { json_object_set_new(json_object_get(r, "slfm"), "version", json_integer(1)); }
static void far_centroid(json_t *r)
{
    json_t *pair = json_array_get(json_array_get(json_object_get(r, "centroid_px"), 2), 1);
    json_array_set_new(pair, 0, json_real(json_real_value(json_array_get(pair, 0)) + 500));
}
static void nan_centroid(json_t *r)
{
    json_t *pair = json_array_get(json_array_get(json_object_get(r, "centroid_px"), 2), 1);
    json_array_set_new(pair, 1, json_string("NaN"));
}
static void moved_centroid(json_t *r)
{
    json_t *pair = json_array_get(json_array_get(json_object_get(r, "centroid_px"), 2), 1);
    json_array_set_new(pair, 0, json_real(json_real_value(json_array_get(pair, 0)) + 0.5));
}
static void claims_kernels(json_t *r) { json_object_set_new(r, "centroid_of", json_string("kernels")); }
static void bad_centroid_of(json_t *r) { json_object_set_new(r, "centroid_of", json_string("mean")); }
static void string_depths(json_t *r) { json_object_set_new(r, "ndepths", json_string("six")); }

static void check_same(const slfm_psf *psf, const slfm_psf *back)
{
    CHECK(slfm_optics_equal(&psf->optics, &back->optics));
    CHECK_INT(back->nviews, psf->nviews);
    CHECK_INT(back->ndepths, psf->ndepths);
    CHECK(memcmp(back->views, psf->views, sizeof *psf->views * psf->nviews) == 0);
    CHECK(memcmp(back->z_um, psf->z_um, sizeof *psf->z_um * psf->ndepths) == 0);
    CHECK(memcmp(back->radius, psf->radius, sizeof *psf->radius * psf->ndepths) == 0);
    CHECK_INT(back->data_len, psf->data_len);
    bool same = back->data_len == psf->data_len;
    for (int a = 0; same && a < psf->nviews; a++)
        for (int d = 0; d < psf->ndepths; d++) {
            size_t sq = (size_t)slfm_psf_side(psf, d) * slfm_psf_side(psf, d);
            same &= memcmp(slfm_psf_kernel(psf, a, d), slfm_psf_kernel(back, a, d), sq * sizeof(float)) == 0;
        }
    CHECK_MSG(same, "kernels differ after the round trip");
    CHECK(memcmp(back->centroid, psf->centroid, sizeof(float) * 2 * psf->nviews * psf->ndepths) == 0);
    CHECK_INT(back->centroid_of_kernels, psf->centroid_of_kernels);
    CHECK(memcmp(back->zernike_waves, psf->zernike_waves, sizeof psf->zernike_waves) == 0);
}

static void test_roundtrip_and_errors(const char *dir)
{
    slfm_psf *psf = make_psf();
    char path[600], bad[600];
    snprintf(path, sizeof path, "%s/psf.tif", dir);
    snprintf(bad, sizeof bad, "%s/bad.tif", dir);
    /* Both encodings round-trip exactly; each page has its own depth's size. */
    for (int deflate = 0; deflate < 2; deflate++) {
        slfm_psf_save_options so;
        slfm_psf_save_options_default(&so);
        so.deflate = deflate;
        CHECK_MSG(slfm_psf_save_with(psf, path, &so) == 0, "%s", slfm_error());
        slfm_psf *back = NULL;
        CHECK_MSG(slfm_psf_load(path, &back) == 0, "%s", slfm_error());
        if (back)
            check_same(psf, back);
        slfm_psf_free(back);
    }
    slfm_tiff_layout layout;
    CHECK_MSG(slfm_tiff_read_layout(path, &layout) == 0, "%s", slfm_error());
    const int pages = psf->nviews * psf->ndepths;
    CHECK_INT(layout.pages, pages);
    CHECK(layout.bigtiff);
    if (layout.pages != pages) {
        slfm_tiff_layout_free(&layout);
        slfm_psf_free(psf);
        return;
    }
    int *sides = malloc(sizeof *sides * (size_t)pages);
    bool sizes_differ = false;
    for (int p = 0; p < pages; p++) {
        sides[p] = slfm_psf_side(psf, p % psf->ndepths);
        CHECK_INT(layout.page[p].height, sides[p]);
        CHECK_INT(layout.page[p].width, sides[p]);
        sizes_differ |= sides[p] != sides[0];
    }
    CHECK_MSG(sizes_differ, "the fixture should have kernels of several sizes");
    CHECK(strstr(layout.description, "\"shape\":") == NULL); /* tifffile would take it for one shaped array */
    const char *desc = layout.description;
    float *data = malloc(sizeof *data * psf->data_len);
    memcpy(data, psf->data, sizeof *data * psf->data_len);

    /* Truncated files: in the middle, and inside the last page. */
    char *bytes;
    size_t len;
    CHECK(slfm_read_file(path, (size_t)1 << 30, &bytes, &len) == 0);
    CHECK(slfm_write_file_atomic(bad, bytes, len * 6 / 10) == 0);
    expect_load_error(bad, "truncated", "truncated");
    CHECK(slfm_write_file_atomic(bad, bytes, len - 64) == 0);
    expect_load_error(bad, "truncated at the end", "bad.tif");
    free(bytes);

    /* Wrong page count; a page of the wrong size for its depth. */
    write_variant(bad, data, pages - 1, sides, desc);
    expect_load_error(bad, "page count", "pages");
    {
        int *wrong = malloc(sizeof *wrong * (size_t)pages);
        memcpy(wrong, sides, sizeof *wrong * (size_t)pages);
        wrong[3] += 2;
        float *more = calloc(psf->data_len + 4 * (size_t)sides[3] + 4, sizeof *more);
        write_variant(bad, more, pages, wrong, desc);
        expect_load_error(bad, "page size", "page 3 (view 0, depth 3)");
        expect_load_error(bad, "page size", "'radius'[3]");
        free(more);
        free(wrong);
    }

    /* Metadata. */
    struct {
        json_edit edit;
        const char *what, *needle;
    } cases[] = {
        {drop_radius, "missing radius", "'radius'"},
        {bad_na, "invalid optics", "na 1.2"},
        {big_radius, "radius beyond the page", "'radius'[0]"},
        {small_radius, "radius smaller than the page", "'radius'[5]"},
        {shifted_z, "z list", "'z_um'[1]"},
        {bad_view, "view index", "'views'[1]"},
        {not_psf, "not a PSF", "'slfm'"},
        {version_1, "the padded format", "regenerate"},
        {far_centroid, "centroid beyond the light", "'centroid_px'[2][1]"},
        {nan_centroid, "centroid not a number", "'centroid_px'[2][1]"},
        {claims_kernels, "centroid table of the light said to be the kernels'", "'centroid_px'"},
        {bad_centroid_of, "centroid definition", "'centroid_of'"},
        {string_depths, "typed field", "'ndepths'"},
    };
    for (size_t i = 0; i < sizeof cases / sizeof cases[0]; i++) {
        char *d = edited(desc, cases[i].edit);
        write_variant(bad, data, pages, sides, d);
        expect_load_error(bad, cases[i].what, cases[i].needle);
        free(d);
    }
    write_variant(bad, data, pages, sides, "{\"oops\": ");
    expect_load_error(bad, "broken JSON", "invalid JSON");
    write_variant(bad, data, pages, sides, NULL);
    expect_load_error(bad, "no description", "ImageDescription");

    /* Values: one pixel of page 3 (view 0, depth 3). */
    const size_t at = psf->offset[3] + (size_t)sides[3] * sides[3] / 2;
    const float saved = data[at];
    data[at] = NAN;
    write_variant(bad, data, pages, sides, desc);
    expect_load_error(bad, "NaN", "non-finite");
    data[at] = INFINITY;
    write_variant(bad, data, pages, sides, desc);
    expect_load_error(bad, "Inf", "page 3");
    data[at] = -saved - 1;
    write_variant(bad, data, pages, sides, desc);
    expect_load_error(bad, "negative", "negative");
    data[at] = saved;
    /* The unmodified data through the same writer loads (the variants failed for their reason only). */
    write_variant(bad, data, pages, sides, desc);
    slfm_psf *back = NULL;
    CHECK_MSG(slfm_psf_load(bad, &back) == 0, "%s", slfm_error());
    slfm_psf_free(back);

    /* Kernels edited in memory: their own centres of mass, which the loader checks exactly. */
    psf->data[psf->offset[2 * psf->ndepths + 1] + 3] += 0.05f;
    slfm_psf_update_centroids(psf);
    CHECK(psf->centroid_of_kernels);
    CHECK_MSG(slfm_psf_save(psf, path) == 0, "%s", slfm_error());
    back = NULL;
    CHECK_MSG(slfm_psf_load(path, &back) == 0, "%s", slfm_error());
    if (back)
        check_same(psf, back);
    slfm_psf_free(back);
    slfm_tiff_layout_free(&layout);
    CHECK_MSG(slfm_tiff_read_layout(path, &layout) == 0, "%s", slfm_error());
    memcpy(data, psf->data, sizeof *data * psf->data_len);
    char *d = edited(layout.description, moved_centroid);
    write_variant(bad, data, pages, sides, d);
    expect_load_error(bad, "kernel centroid moved by 0.5 px", "'centroid_px'[2][1]");
    free(d);

    free(data);
    free(sides);
    slfm_tiff_layout_free(&layout);
    slfm_psf_free(psf);
}

static void write_text(const char *path, const char *text) { CHECK(slfm_write_file_atomic(path, text, strlen(text)) == 0); }

static void expect_centroid_error(const char *path, const char *text, const char *needle)
{
    write_text(path, text);
    slfm_centroids *c = (slfm_centroids *)1;
    CHECK_MSG(slfm_centroids_load(path, &c) != 0 && c == NULL, "loaded %s", text);
    CHECK_MSG(strstr(slfm_error(), path) && strstr(slfm_error(), needle), "for %s: %s", text, slfm_error());
}

static void test_centroid_table(const char *dir)
{
    slfm_psf *psf = make_psf();
    char path[600];
    snprintf(path, sizeof path, "%s/c.json", dir);
    slfm_centroids *c = NULL, *back = NULL;
    CHECK(slfm_centroids_from_psf(psf, &c) == 0);
    CHECK_MSG(slfm_centroids_save(c, path) == 0, "%s", slfm_error());
    CHECK_MSG(slfm_centroids_load(path, &back) == 0, "%s", slfm_error());
    if (c && back) {
        CHECK_INT(back->nviews, psf->nviews);
        CHECK_INT(back->ndepths, psf->ndepths);
        CHECK_INT(back->nnum, 7);
        CHECK_INT(back->scan, 1);
        CHECK_CLOSE(back->volume_pixel_um, slfm_optics_volume_pixel_um(&psf->optics), 1e-8); /* 9 digits */
        CHECK(memcmp(back->views, psf->views, sizeof *psf->views * psf->nviews) == 0);
        CHECK(memcmp(back->shift, psf->centroid, sizeof(float) * 2 * psf->nviews * psf->ndepths) == 0);
        for (int d = 0; d < psf->ndepths; d++)
            CHECK_CLOSE(back->z_um[d], psf->z_um[d], 1e-8);
    }
    /* The documented format, key by key. */
    char *text;
    size_t len;
    CHECK(slfm_read_file(path, 1 << 24, &text, &len) == 0);
    json_t *root = json_loads(text, 0, NULL);
    free(text);
    CHECK(root && json_is_object(root));
    if (root) {
        json_t *views = json_object_get(root, "views"), *shift = json_object_get(root, "shift_px");
        CHECK(json_array_size(views) == (size_t)psf->nviews);
        CHECK(json_integer_value(json_object_get(json_array_get(views, 0), "index")) == 24);
        CHECK(json_array_size(json_object_get(root, "z_um")) == (size_t)psf->ndepths);
        CHECK(json_array_size(shift) == (size_t)psf->nviews);
        CHECK(json_array_size(json_array_get(shift, 0)) == (size_t)psf->ndepths);
        CHECK(json_array_size(json_array_get(json_array_get(shift, 0), 0)) == 2);
        CHECK(json_integer_value(json_object_get(root, "nnum")) == 7);
        json_decref(root);
    }
    slfm_centroids_free(c);
    slfm_centroids_free(back);

    const char *good_view = "{\"u\":0,\"v\":0,\"index\":24}";
    char buf[1024];
    snprintf(buf, sizeof buf,
             "{\"views\":[%s],\"z_um\":[0],\"shift_px\":[[[0,0]]],\"nnum\":7,\"scan\":1,\"volume_pixel_um\":0.3}",
             good_view);
    write_text(path, buf);
    CHECK_MSG(slfm_centroids_load(path, &c) == 0, "%s", slfm_error());
    slfm_centroids_free(c);
    expect_centroid_error(path, "{\"views\":[{\"u\":0,\"v\":0,\"index\":24}],\"z_um\":[0],\"nnum\":7,\"scan\":1,\"volume_pixel_um\":0.3}",
                          "shift_px");
    expect_centroid_error(path,
                          "{\"views\":[{\"u\":0,\"v\":0,\"index\":24}],\"z_um\":[0,1],\"shift_px\":[[[0,0]]],\"nnum\":7,\"scan\":1,"
                          "\"volume_pixel_um\":0.3}",
                          "'shift_px'[0]");
    expect_centroid_error(path,
                          "{\"views\":[{\"u\":0,\"v\":0,\"index\":25}],\"z_um\":[0],\"shift_px\":[[[0,0]]],\"nnum\":7,\"scan\":1,"
                          "\"volume_pixel_um\":0.3}",
                          "'views'[0]");
    expect_centroid_error(path,
                          "{\"views\":[{\"u\":0,\"v\":0,\"index\":24}],\"z_um\":[0],\"shift_px\":[[[0,\"x\"]]],\"nnum\":7,\"scan\":1,"
                          "\"volume_pixel_um\":0.3}",
                          "'shift_px'[0][0]");
    expect_centroid_error(path,
                          "{\"views\":[{\"u\":0,\"v\":0,\"index\":24}],\"z_um\":[0],\"shift_px\":[[[0,0]]],\"nnum\":8,\"scan\":1,"
                          "\"volume_pixel_um\":0.3}",
                          "'nnum'");
    expect_centroid_error(path,
                          "{\"views\":[],\"z_um\":[0],\"shift_px\":[],\"nnum\":7,\"scan\":1,\"volume_pixel_um\":0.3,\"extra\":1}",
                          "'extra'");
    slfm_psf_free(psf);
}

static void rm_rf(const char *dir)
{
    const char *names[] = {"psf.tif", "bad.tif", "c.json"};
    char p[600];
    for (size_t i = 0; i < 3; i++) {
        snprintf(p, sizeof p, "%s/%s", dir, names[i]);
        unlink(p);
    }
    rmdir(dir);
}

int main(int argc, char **argv)
{
    if (argc > 1) {
        /* Fixture for the Python cross-check. */
        slfm_psf *psf = make_psf();
        char p[600];
        snprintf(p, sizeof p, "%s/psf.tif", argv[1]);
        int rc = slfm_psf_save(psf, p);
        slfm_centroids *c = NULL;
        snprintf(p, sizeof p, "%s/c.json", argv[1]);
        rc |= slfm_centroids_from_psf(psf, &c) | slfm_centroids_save(c, p);
        if (rc)
            fprintf(stderr, "%s\n", slfm_error());
        slfm_centroids_free(c);
        slfm_psf_free(psf);
        return rc ? 1 : 0;
    }
    char dir[] = "/tmp/slfm-test-psf-io-XXXXXX";
    CHECK(mkdtemp(dir) != NULL);
    test_roundtrip_and_errors(dir);
    test_centroid_table(dir);
    rm_rf(dir);
    return check_exit();
}
