/* The streaming raw-frame OME-TIFF writer: pages read back exactly through libtiff, the OME-XML counts
 * every page at every moment, and a write that fails mid-page (the file-size limit, like a full disk)
 * leaves a file of every earlier page, complete and readable. */
#include "daemon/raw_tiff.h"
#include "recon/tiff_io.h"
#include "tests/check.h"

#include <errno.h>
#include <signal.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <tiffio.h>
#include <unistd.h>

#define W 64
#define H 40

static void fill(uint16_t *px, int page)
{
    for (int i = 0; i < W * H; i++)
        px[i] = (uint16_t)(i * 7 + page * 1000 + 3);
}

/* Reads every page with libtiff and checks pixels and per-page JSON. */
static void check_file(const char *path, int pages)
{
    slfm_tiff_info info;
    CHECK(slfm_tiff_read_info(path, &info) == 0);
    CHECK_INT(info.pages, pages);
    CHECK_INT(info.width, W);
    CHECK_INT(info.height, H);
    CHECK_INT(info.bits_per_sample, 16);
    char want[64];
    snprintf(want, sizeof want, "SizeT=\"%d\"", pages);
    CHECK_MSG(info.description && strstr(info.description, want), "OME-XML lacks %s", want);
    CHECK(info.description && strstr(info.description, "slfm/raw-frames"));
    CHECK(info.description && strstr(info.description, "&quot;acquisition&quot;:7"));
    float *data;
    slfm_tiff_info info2;
    CHECK(slfm_tiff_read_f32(path, 0, &data, &info2) == 0);
    uint16_t ref[W * H];
    for (int p = 0; p < pages; p++) {
        fill(ref, p);
        for (int i = 0; i < W * H; i++)
            if (data[(size_t)p * W * H + i] != ref[i]) {
                CHECK_MSG(0, "page %d pixel %d = %g, expected %u", p, i, data[(size_t)p * W * H + i], ref[i]);
                break;
            }
    }
    free(data);
    slfm_tiff_info_free(&info);
    slfm_tiff_info_free(&info2);
    TIFF *t = TIFFOpen(path, "r");
    CHECK(t != NULL);
    for (int p = 0; t && p < pages; p++) {
        CHECK(TIFFSetDirectory(t, (tdir_t)p) == 1);
        char *name = NULL;
        CHECK(TIFFGetField(t, TIFFTAG_PAGENAME, &name) == 1);
        char json[64];
        snprintf(json, sizeof json, "{\"page\":%d}", p);
        CHECK_MSG(name && strcmp(name, json) == 0, "page %d: PageName '%s'", p, name ? name : "(none)");
    }
    if (t)
        TIFFClose(t);
}

static void test_round_trip(const char *dir)
{
    char path[512];
    snprintf(path, sizeof path, "%s/raw.ome.tif", dir);
    raw_tiff_options o = {.width = W, .height = H, .bits = 16, .pixel_um = 0.5, .name = "test <frames>",
                          .metadata_json = "{\"acquisition\":7,\"note\":\"a < b & c\"}"};
    raw_tiff_writer *w;
    CHECK(raw_tiff_open(path, &o, &w) == 0);
    uint16_t px[W * H];
    for (int p = 0; p < 25; p++) {
        fill(px, p);
        char json[64];
        snprintf(json, sizeof json, "{\"page\":%d}", p);
        uint64_t predicted = raw_tiff_bytes_after(w, sizeof px, strlen(json));
        CHECK(raw_tiff_append(w, px, sizeof px, json) == 0);
        CHECK_INT(raw_tiff_bytes(w), predicted);
    }
    CHECK(access(path, F_OK) != 0); /* not in place until finished */
    CHECK(raw_tiff_append(w, px, sizeof px - 2, NULL) < 0); /* wrong size: refused, nothing written */
    int kept;
    CHECK(raw_tiff_finish(w, &kept) == 0 && kept == 1);
    check_file(path, 25);
    unlink(path);

    /* No page: no file. */
    CHECK(raw_tiff_open(path, &o, &w) == 0);
    CHECK(raw_tiff_finish(w, &kept) == 0 && kept == 0);
    CHECK(access(path, F_OK) != 0);
}

static void test_write_failure(const char *dir)
{
    char path[512];
    snprintf(path, sizeof path, "%s/cut.ome.tif", dir);
    raw_tiff_options o = {.width = W, .height = H, .bits = 16, .metadata_json = "{\"acquisition\":7}"};
    raw_tiff_writer *w;
    CHECK(raw_tiff_open(path, &o, &w) == 0);
    uint16_t px[W * H];
    /* 10 pages, then a file-size limit half-way through the 11th page's pixels. */
    signal(SIGXFSZ, SIG_IGN);
    struct rlimit old, lim;
    getrlimit(RLIMIT_FSIZE, &old);
    int p = 0;
    for (; p < 10; p++) {
        fill(px, p);
        char json[64];
        snprintf(json, sizeof json, "{\"page\":%d}", p);
        CHECK(raw_tiff_append(w, px, sizeof px, json) == 0);
    }
    lim.rlim_cur = raw_tiff_bytes(w) + sizeof px / 2;
    lim.rlim_max = old.rlim_max;
    CHECK(setrlimit(RLIMIT_FSIZE, &lim) == 0);
    fill(px, p);
    errno = 0;
    CHECK(raw_tiff_append(w, px, sizeof px, "{\"page\":10}") < 0);
    CHECK_INT(errno, EFBIG);
    CHECK(raw_tiff_append(w, px, sizeof px, "{\"page\":10}") < 0); /* stays failed */
    CHECK(setrlimit(RLIMIT_FSIZE, &old) == 0);
    int kept;
    CHECK(raw_tiff_finish(w, &kept) == 0 && kept == 1);
    check_file(path, 10);
    struct stat st;
    CHECK(stat(path, &st) == 0);
    unlink(path);
}

int main(void)
{
    char dir[] = "/tmp/slfm-rawtiff-XXXXXX";
    if (!mkdtemp(dir))
        return 1;
    TIFFSetWarningHandler(NULL);
    test_round_trip(dir);
    test_write_failure(dir);
    rmdir(dir);
    return check_exit();
}
