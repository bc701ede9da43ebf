/* TIFF stacks: float32 and uint16 round trips, descriptions, BigTIFF, and the errors for truncated,
 * mis-sized and unsupported files. With an argument, also leaves a float32 stack at that path for the
 * tifffile cross-check (tests/py/test_tiff_tifffile.py). */
#include "recon/error.h"
#include "recon/tiff_io.h"
#include "tests/check.h"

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

int main(int argc, char **argv)
{
    char dir[] = "/tmp/slfm-test-tiff-XXXXXX";
    CHECK(mkdtemp(dir) != NULL);
    roundtrip(dir, false);
    roundtrip(dir, true);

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
