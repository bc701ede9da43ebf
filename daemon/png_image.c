#include "daemon/png_image.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <math.h>
#include <png.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    uint8_t *data;
    size_t len, cap;
    int failed;
} mem_sink;

static void mem_write(png_structp png, png_bytep buf, png_size_t n)
{
    mem_sink *s = png_get_io_ptr(png);
    if (s->failed)
        return;
    if (s->len + n > s->cap) {
        size_t cap = s->cap ? s->cap : 4096;
        while (cap < s->len + n)
            cap *= 2;
        uint8_t *d = realloc(s->data, cap);
        if (!d) {
            s->failed = 1;
            return;
        }
        s->data = d;
        s->cap = cap;
    }
    memcpy(s->data + s->len, buf, n);
    s->len += n;
}

static void mem_flush(png_structp png) { (void)png; }

int png_encode(const uint8_t *pixels, int height, int width, int channels, uint8_t **data, size_t *len)
{
    *data = NULL;
    *len = 0;
    if (height < 1 || width < 1 || (channels != 1 && channels != 3))
        return slfm_fail("png: invalid image %dx%d with %d channels", height, width, channels);
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
    png_infop info = png ? png_create_info_struct(png) : NULL;
    mem_sink sink = {0};
    if (!png || !info) {
        png_destroy_write_struct(&png, &info);
        return slfm_fail("png: out of memory");
    }
    png_bytep *rows = malloc(sizeof(png_bytep) * (size_t)height);
    if (!rows) {
        png_destroy_write_struct(&png, &info);
        return slfm_fail("png: out of memory");
    }
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        free(rows);
        free(sink.data);
        return slfm_fail("png: libpng failed to encode a %dx%d image", height, width);
    }
    png_set_write_fn(png, &sink, mem_write, mem_flush);
    png_set_IHDR(png, info, (png_uint_32)width, (png_uint_32)height, 8,
                 channels == 1 ? PNG_COLOR_TYPE_GRAY : PNG_COLOR_TYPE_RGB, PNG_INTERLACE_NONE,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    for (int y = 0; y < height; y++)
        rows[y] = (png_bytep)(pixels + (size_t)y * width * channels);
    png_set_rows(png, info, rows);
    png_write_png(png, info, PNG_TRANSFORM_IDENTITY, NULL);
    png_destroy_write_struct(&png, &info);
    free(rows);
    if (sink.failed) {
        free(sink.data);
        return slfm_fail("png: out of memory");
    }
    *data = sink.data;
    *len = sink.len;
    return 0;
}

int png_write_file(const char *path, const uint8_t *pixels, int height, int width, int channels)
{
    uint8_t *data;
    size_t len;
    if (png_encode(pixels, height, width, channels, &data, &len) != 0)
        return slfm_error_prefix("%s", path);
    int rc = slfm_write_file_atomic(path, data, len);
    free(data);
    return rc;
}

void png_map_to_u8(const float *in, size_t n, float lo, float hi, double gamma, uint8_t *out)
{
    const double span = (double)hi - lo;
    for (size_t i = 0; i < n; i++) {
        double t = span > 0 ? (in[i] - lo) / span : 0;
        if (!(t > 0))
            t = 0;
        if (t > 1)
            t = 1;
        if (gamma != 1)
            t = pow(t, gamma);
        out[i] = (uint8_t)lround(255 * t);
    }
}
