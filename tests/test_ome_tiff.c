/* Volume files: OME-TIFF and ImageJ round trips (values, voxel sizes, metadata, uint16 scaling), plain
 * TIFF stacks with JSON or resolution tags, and the errors for bad input. (tifffile reads our files in
 * tests/py/test_ome_tiff_tifffile.py.) */
#include "recon/error.h"
#include "recon/ome_tiff.h"
#include "recon/tiff_io.h"
#include "tests/check.h"

#include <jansson.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

enum { D = 4, H = 9, W = 11, N = D * H * W };

static void fill(float *v)
{
    for (int i = 0; i < N; i++)
        v[i] = (float)(sin(i * 0.37) * 300 + 20);
}

static bool json_equal_text(const char *a, const char *b)
{
    json_t *ja = json_loads(a, 0, NULL), *jb = json_loads(b, 0, NULL);
    bool eq = ja && jb && json_equal(ja, jb);
    json_decref(ja);
    json_decref(jb);
    return eq;
}

static void roundtrip(const char *dir, slfm_volume_format fmt, slfm_pixel_type type)
{
    char path[512];
    snprintf(path, sizeof path, "%s/v_%d_%d.tif", dir, (int)fmt, (int)type);
    float data[N];
    fill(data);
    const char *meta = "{\"method\":\"rl\",\"iterations\":3,\"name\":\"<a & b>\",\"views\":[1,2]}";
    slfm_volume_write_options opt = {.format = fmt, .type = type, .voxel_um = {0.1221, 0.125, 0.2},
                                     .metadata_json = meta, .name = "x<y>&\"z\""};
    CHECK_MSG(slfm_volume_write(path, data, D, H, W, &opt) == 0, "%s", slfm_error());
    slfm_volume v;
    CHECK_MSG(slfm_volume_read(path, 0, &v) == 0, "%s", slfm_error());
    if (!v.data)
        return;
    CHECK_INT(v.kind, fmt == SLFM_VOLUME_OME_TIFF ? SLFM_VOLUME_FILE_OME : SLFM_VOLUME_FILE_IMAGEJ);
    CHECK_INT(v.depth, D);
    CHECK_INT(v.height, H);
    CHECK_INT(v.width, W);
    /* OME carries the sizes as decimal text; ImageJ's lateral sizes pass through float rationals. */
    const double tol = fmt == SLFM_VOLUME_OME_TIFF ? 1e-14 : 1e-6;
    CHECK_CLOSE(v.voxel_um[0], 0.1221, tol);
    CHECK_CLOSE(v.voxel_um[1], 0.125, tol);
    CHECK_CLOSE(v.voxel_um[2], 0.2, 1e-14);
    CHECK(v.metadata_json && json_equal_text(v.metadata_json, meta));
    if (type == SLFM_PIXEL_F32) {
        CHECK(memcmp(v.data, data, sizeof data) == 0);
        CHECK(!v.scaled);
    } else {
        float lo = data[0], hi = data[0];
        for (int i = 0; i < N; i++)
            lo = data[i] < lo ? data[i] : lo, hi = data[i] > hi ? data[i] : hi;
        double scale = (hi - (lo < 0 ? lo : 0)) / 65535.0;
        CHECK(v.scaled);
        CHECK_CLOSE(v.scale, scale, 1e-12);
        double worst = 0;
        for (int i = 0; i < N; i++)
            worst = fabs(v.data[i] - data[i]) > worst ? fabs(v.data[i] - data[i]) : worst;
        CHECK_MSG(worst <= 0.5 * scale * 1.001 + 1e-4, "uint16 error %g, half step %g", worst, 0.5 * scale);
    }
    slfm_volume_free(&v);
}

static void plain_tiffs(const char *dir)
{
    float data[N];
    fill(data);
    char path[512];
    snprintf(path, sizeof path, "%s/plain_json.tif", dir);
    slfm_tiff_write_options t = {.type = SLFM_PIXEL_F32, .description = "{\"voxel_um\":[0.3,0.4,1.5],\"k\":1}"};
    CHECK(slfm_tiff_write(path, data, D, H, W, &t) == 0);
    slfm_volume v;
    CHECK_MSG(slfm_volume_read(path, 0, &v) == 0, "%s", slfm_error());
    CHECK_INT(v.kind, SLFM_VOLUME_FILE_TIFF);
    CHECK_CLOSE(v.voxel_um[0], 0.3, 1e-15);
    CHECK_CLOSE(v.voxel_um[2], 1.5, 1e-15);
    CHECK(v.metadata_json && json_equal_text(v.metadata_json, "{\"voxel_um\":[0.3,0.4,1.5],\"k\":1}"));
    slfm_volume_free(&v);
    /* Resolution tags in centimetres give the lateral size; depth stays unknown. */
    slfm_tiff_write_options r = {.type = SLFM_PIXEL_F32, .description = "free text", .pixel_um = 0.5};
    CHECK(slfm_tiff_write(path, data, D, H, W, &r) == 0);
    CHECK(slfm_volume_read(path, 0, &v) == 0);
    CHECK_CLOSE(v.voxel_um[0], 0.5, 1e-6);
    CHECK_CLOSE(v.voxel_um[1], 0.5, 1e-6);
    CHECK(v.voxel_um[2] == 0);
    CHECK(v.metadata_json == NULL);
    slfm_volume_free(&v);
    /* A bad voxel_um field is named. */
    slfm_tiff_write_options b = {.type = SLFM_PIXEL_F32, .description = "{\"voxel_um\":[0.3,\"x\",1]}"};
    CHECK(slfm_tiff_write(path, data, D, H, W, &b) == 0);
    CHECK(slfm_volume_read(path, 0, &v) != 0);
    CHECK(strstr(slfm_error(), "voxel_um") != NULL);
    /* Non-finite pixels are rejected on reading, naming the voxel. */
    data[2 * H * W + 3 * W + 4] = NAN;
    CHECK(slfm_tiff_write(path, data, D, H, W, &t) == 0);
    CHECK(slfm_volume_read(path, 0, &v) != 0);
    CHECK(strstr(slfm_error(), "(z 2, y 3, x 4)") != NULL);
}

static void errors(const char *dir)
{
    float data[N];
    fill(data);
    char path[512];
    snprintf(path, sizeof path, "%s/err.ome.tif", dir);
    slfm_volume_write_options opt = {.voxel_um = {0.1, 0.1, 0.2}, .metadata_json = "[1]"};
    CHECK(slfm_volume_write(path, data, D, H, W, &opt) != 0);
    CHECK(access(path, F_OK) != 0);
    opt.metadata_json = "{\"a\": ";
    CHECK(slfm_volume_write(path, data, D, H, W, &opt) != 0);
    opt.metadata_json = NULL;
    opt.voxel_um[2] = -1;
    CHECK(slfm_volume_write(path, data, D, H, W, &opt) != 0);
    CHECK(strstr(slfm_error(), "voxel size z") != NULL);
    opt.voxel_um[2] = 0.2;
    data[5] = INFINITY;
    CHECK(slfm_volume_write(path, data, D, H, W, &opt) != 0);
    CHECK(strstr(slfm_error(), "(z 0, y 0, x 5)") != NULL);
    data[5] = 0;
    /* A file cut short is an error, not a short volume. */
    CHECK(slfm_volume_write(path, data, D, H, W, &opt) == 0);
    FILE *f = fopen(path, "rb");
    char buf[8192];
    size_t len = f ? fread(buf, 1, sizeof buf, f) : 0;
    if (f)
        fclose(f);
    char cut[512];
    snprintf(cut, sizeof cut, "%s/cut.ome.tif", dir);
    f = fopen(cut, "wb");
    if (f) {
        fwrite(buf, 1, len / 2, f);
        fclose(f);
    }
    slfm_volume v;
    CHECK(slfm_volume_read(cut, 0, &v) != 0);
    CHECK(strstr(slfm_error(), "cut.ome.tif") != NULL);
    CHECK(slfm_volume_read("/nonexistent/v.tif", 0, &v) != 0);
    /* OME-XML that disagrees with the pages. */
    slfm_volume_write_options o = {.voxel_um = {0.1, 0.1, 0.2}};
    char *xml = slfm_ome_xml(D + 1, H, W, &o, 1, 0);
    CHECK(xml != NULL);
    slfm_tiff_write_options t = {.type = SLFM_PIXEL_F32, .description = xml};
    CHECK(slfm_tiff_write(path, data, D, H, W, &t) == 0);
    free(xml);
    CHECK(slfm_volume_read(path, 0, &v) != 0);
    CHECK(strstr(slfm_error(), "says 5x9x11 (ZxYxX) but the file has 4 pages") != NULL);
}

int main(void)
{
    char dir[] = "/tmp/slfm-test-ome-XXXXXX";
    CHECK(mkdtemp(dir) != NULL);
    roundtrip(dir, SLFM_VOLUME_OME_TIFF, SLFM_PIXEL_F32);
    roundtrip(dir, SLFM_VOLUME_OME_TIFF, SLFM_PIXEL_U16);
    roundtrip(dir, SLFM_VOLUME_IMAGEJ, SLFM_PIXEL_F32);
    roundtrip(dir, SLFM_VOLUME_IMAGEJ, SLFM_PIXEL_U16);
    plain_tiffs(dir);
    errors(dir);
    char cmd[600];
    snprintf(cmd, sizeof cmd, "rm -rf '%s'", dir);
    if (system(cmd) != 0)
        fprintf(stderr, "could not remove %s\n", dir);
    return check_exit();
}
