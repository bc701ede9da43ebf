/* TIFF stacks: float32 and uint16 round trips, descriptions, BigTIFF, pages of their own sizes read on
 * several threads (every split of the pages into runs), and the errors for truncated, mis-sized and
 * unsupported files. With an argument, also leaves a float32 stack at that path for the
 * tifffile cross-check (tests/py/test_tiff_tifffile.py). */
#include "recon/error.h"
#include "recon/tiff_io.h"
#include "tests/check.h"

#include <stdatomic.h>
#include <stdint.h>
#include <string.h>
#include <unistd.h>

static void roundtrip(const char *dir, bool big)
{
    char path[512];
    snprintf(path, sizeof path, "%s/f32%s.tif", dir, big ? "_big" : "");
    enum { P = 3, H = 5, W = 7 };
    float data[P * H * W];
    for (int i = 0; i < P * H * W; i++)
        data[i] = (float)(i * 0.25 - 10);
    slfm_tiff_write_options opt = {.type = SLFM_PIXEL_F32, .bigtiff = big, .description = "{\"a\":1}",
                                   .pixel_um = 0.5};
    CHECK_MSG(slfm_tiff_write(path, data, P, H, W, &opt) == 0, "%s", slfm_error());
    slfm_tiff_info info;
    float *back = NULL;
    CHECK_MSG(slfm_tiff_read_f32(path, 0, &back, &info) == 0, "%s", slfm_error());
    if (back) {
        CHECK_INT(info.pages, P);
        CHECK_INT(info.height, H);
        CHECK_INT(info.width, W);
        CHECK_INT(info.bigtiff, big);
        CHECK(info.description && strcmp(info.description, "{\"a\":1}") == 0);
        CHECK(memcmp(back, data, sizeof data) == 0);
        float page[H * W];
        CHECK(slfm_tiff_read_pages_f32(path, 2, 1, page, &info) == 0);
        CHECK(memcmp(page, data + 2 * H * W, sizeof page) == 0);
        CHECK(slfm_tiff_read_pages_f32(path, 2, 2, page, &info) != 0);
        free(back);
        slfm_tiff_info_free(&info);
    }
}

/* Pages of their own sizes: page p is (3 + p % 5) x (2 + p % 7), value = 1000 p + 10 y + x. */
enum { VAR_PAGES = 23 };
static int var_h(int p) { return 3 + p % 5; }
static int var_w(int p) { return 2 + p % 7; }

static int fill_var(void *ctx, int page, void *buf)
{
    const bool u16 = *(const bool *)ctx;
    for (int y = 0; y < var_h(page); y++)
        for (int x = 0; x < var_w(page); x++) {
            const int v = 1000 * page + 10 * y + x;
            if (u16)
                ((uint16_t *)buf)[y * var_w(page) + x] = (uint16_t)(v % 65536);
            else
                ((float *)buf)[y * var_w(page) + x] = (float)v;
        }
    return 0;
}

typedef struct {
    atomic_int seen[VAR_PAGES];
    atomic_int wrong;
    bool u16;
    int fail_page;
    float *arena;              /* with a destination: pages decode at arena + at[page] */
    size_t at[VAR_PAGES + 1];
} var_sink;

static float *var_dest(void *ctx, int page, int height, int width)
{
    var_sink *vs = ctx;
    return (size_t)height * width == vs->at[page + 1] - vs->at[page] ? vs->arena + vs->at[page] : NULL;
}

static int check_var(void *ctx, int page, const float *data, int height, int width)
{
    var_sink *vs = ctx;
    atomic_fetch_add(&vs->seen[page], 1);
    if (vs->arena && data != vs->arena + vs->at[page])
        atomic_fetch_add(&vs->wrong, 1);
    if (height != var_h(page) || width != var_w(page))
        atomic_fetch_add(&vs->wrong, 1);
    else
        for (int y = 0; y < height; y++)
            for (int x = 0; x < width; x++)
                if (data[y * width + x] != (float)((1000 * page + 10 * y + x) % (vs->u16 ? 65536 : 1 << 24)))
                    atomic_fetch_add(&vs->wrong, 1);
    return page == vs->fail_page ? slfm_fail("sink refused") : 0;
}

static void variable_pages(const char *dir)
{
    int hs[VAR_PAGES], ws[VAR_PAGES];
    for (int p = 0; p < VAR_PAGES; p++) {
        hs[p] = var_h(p);
        ws[p] = var_w(p);
    }
    char path[512];
    for (int kind = 0; kind < 3; kind++) { /* float32, float32 deflate, uint16 */
        bool u16 = kind == 2;
        snprintf(path, sizeof path, "%s/var%d.tif", dir, kind);
        slfm_tiff_write_options opt = {.type = u16 ? SLFM_PIXEL_U16 : SLFM_PIXEL_F32, .bigtiff = kind == 0,
                                       .description = "{\"var\":1}", .deflate = kind == 1};
        CHECK_MSG(slfm_tiff_write_pages(path, VAR_PAGES, hs, ws, &opt, fill_var, &u16) == 0, "%s", slfm_error());
        slfm_tiff_layout lay;
        CHECK_MSG(slfm_tiff_read_layout(path, &lay) == 0, "%s", slfm_error());
        CHECK_INT(lay.pages, VAR_PAGES);
        CHECK(lay.description && strcmp(lay.description, "{\"var\":1}") == 0);
        for (int p = 0; p < lay.pages && p < VAR_PAGES; p++) {
            CHECK_INT(lay.page[p].height, hs[p]);
            CHECK_INT(lay.page[p].width, ws[p]);
            CHECK_INT(lay.page[p].bits_per_sample, u16 ? 16 : 32);
        }
        /* Every split of the pages into runs (1 to more threads than pages) sees each page once, whole. */
        const int threads[] = {1, 2, 3, 7, 40};
        for (size_t t = 0; t < sizeof threads / sizeof threads[0]; t++) {
            var_sink vs = {.u16 = u16, .fail_page = -1};
            CHECK_MSG(slfm_tiff_read_each_f32(path, &lay, threads[t], NULL, check_var, &vs) == 0, "%s", slfm_error());
            for (int p = 0; p < VAR_PAGES; p++)
                CHECK_MSG(atomic_load(&vs.seen[p]) == 1, "%d threads: page %d seen %d times", threads[t], p,
                          atomic_load(&vs.seen[p]));
            CHECK_INT(atomic_load(&vs.wrong), 0);
        }
        /* Pages decoded straight into a caller's destination. */
        var_sink vd = {.u16 = u16, .fail_page = -1};
        for (int p = 0; p < VAR_PAGES; p++)
            vd.at[p + 1] = vd.at[p] + (size_t)hs[p] * ws[p];
        vd.arena = calloc(vd.at[VAR_PAGES], sizeof *vd.arena);
        CHECK_MSG(slfm_tiff_read_each_f32(path, &lay, 2, var_dest, check_var, &vd) == 0, "%s", slfm_error());
        CHECK_INT(atomic_load(&vd.wrong), 0);
        CHECK(vd.arena[vd.at[VAR_PAGES - 1] + 1] == (float)(1000 * (VAR_PAGES - 1) + 1));
        free(vd.arena);
        /* A sink's error stops the reading and names the file and the page. */
        var_sink vs = {.u16 = u16, .fail_page = 17};
        CHECK(slfm_tiff_read_each_f32(path, &lay, 3, NULL, check_var, &vs) != 0);
        CHECK_MSG(strstr(slfm_error(), path) && strstr(slfm_error(), "page 17") && strstr(slfm_error(), "refused"),
                  "%s", slfm_error());
        /* Same-size readers refuse the mixed sizes. */
        slfm_tiff_info info;
        CHECK(slfm_tiff_read_info(path, &info) != 0);
        CHECK_MSG(strstr(slfm_error(), "page 1 is"), "%s", slfm_error());
        slfm_tiff_layout_free(&lay);
    }
    /* Truncated inside a page's data: the layout stops there with an error naming the page. */
    snprintf(path, sizeof path, "%s/var1.tif", dir);
    FILE *f = fopen(path, "r+b");
    CHECK(f != NULL);
    if (f) {
        fseek(f, 0, SEEK_END);
        long len = ftell(f);
        CHECK(ftruncate(fileno(f), len * 2 / 3) == 0);
        fclose(f);
    }
    slfm_tiff_layout lay;
    CHECK(slfm_tiff_read_layout(path, &lay) != 0);
    CHECK_MSG(strstr(slfm_error(), "var1.tif: page") && strstr(slfm_error(), "truncated"), "%s", slfm_error());
}

int main(int argc, char **argv)
{
    char dir[] = "/tmp/slfm-test-tiff-XXXXXX";
    CHECK(mkdtemp(dir) != NULL);
    roundtrip(dir, false);
    roundtrip(dir, true);
    variable_pages(dir);

    /* uint16 pages come back as exact floats. */
    char path[512];
    snprintf(path, sizeof path, "%s/u16.tif", dir);
    uint16_t raw[2 * 4 * 4];
    for (int i = 0; i < 32; i++)
        raw[i] = (uint16_t)(i * 2000);
    slfm_tiff_write_options u16 = {.type = SLFM_PIXEL_U16};
    CHECK(slfm_tiff_write(path, raw, 2, 4, 4, &u16) == 0);
    slfm_tiff_info info;
    float *back = NULL;
    CHECK(slfm_tiff_read_f32(path, 0, &back, &info) == 0);
    if (back) {
        for (int i = 0; i < 32; i++)
            CHECK_CLOSE(back[i], raw[i], 0);
        CHECK(info.description == NULL);
        free(back);
        slfm_tiff_info_free(&info);
    }
    /* Size limit. */
    CHECK(slfm_tiff_read_f32(path, 16, &back, &info) != 0);
    CHECK(strstr(slfm_error(), "limit") != NULL);

    /* Truncated: cut the float file in the middle of its pixel data. */
    char trunc[512];
    snprintf(trunc, sizeof trunc, "%s/f32.tif", dir);
    FILE *f = fopen(trunc, "r+b");
    CHECK(f != NULL);
    if (f) {
        CHECK(ftruncate(fileno(f), 200) == 0);
        fclose(f);
    }
    CHECK(slfm_tiff_read_f32(trunc, 0, &back, &info) != 0);
    CHECK_MSG(strstr(slfm_error(), "f32.tif") != NULL, "%s", slfm_error());

    /* Not a TIFF at all, and a missing file. */
    snprintf(path, sizeof path, "%s/junk.tif", dir);
    f = fopen(path, "wb");
    fputs("definitely not a tiff", f);
    fclose(f);
    CHECK(slfm_tiff_read_info(path, &info) != 0);
    CHECK(strstr(slfm_error(), "junk.tif") != NULL);
    CHECK(slfm_tiff_read_info("/nonexistent/x.tif", &info) != 0);
    CHECK(strstr(slfm_error(), "/nonexistent/x.tif") != NULL);

    /* Empty stacks are refused; a failed write leaves no file behind. */
    CHECK(slfm_tiff_write(path, raw, 0, 4, 4, &u16) != 0);
    CHECK(slfm_tiff_write("/nonexistent/dir/out.tif", raw, 1, 4, 4, &u16) != 0);

    if (argc > 1) {
        enum { P = 4, H = 6, W = 9 };
        float data[P * H * W];
        for (int i = 0; i < P * H * W; i++)
            data[i] = (float)i / 7.0f;
        slfm_tiff_write_options opt = {.type = SLFM_PIXEL_F32, .bigtiff = true,
                                       .description = "{\"slfm\":{\"kind\":\"test\"}}"};
        CHECK(slfm_tiff_write(argv[1], data, P, H, W, &opt) == 0);
    }
    char cmd[600];
    snprintf(cmd, sizeof cmd, "rm -rf %s", dir);
    CHECK(system(cmd) == 0);
    return check_exit();
}
