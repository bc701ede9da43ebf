#include "daemon/http_image.h"

#include "daemon/http_buf.h"

#include <math.h>
#include <png.h>
#include <stdlib.h>
#include <string.h>

int http_axis_parse(const char *name, http_axis *out)
{
    if (!name || strcmp(name, "xy") == 0)
        *out = HTTP_AXIS_XY;
    else if (strcmp(name, "xz") == 0)
        *out = HTTP_AXIS_XZ;
    else if (strcmp(name, "yz") == 0)
        *out = HTTP_AXIS_YZ;
    else
        return -1;
    return 0;
}

static int cmp_float(const void *a, const void *b)
{
    float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

static double sorted_percentile(const float *s, size_t m, double p)
{
    double pos = fmin(fmax(p, 0.0), 100.0) / 100.0 * (double)(m - 1);
    size_t i0 = (size_t)pos;
    size_t i1 = i0 + 1 < m ? i0 + 1 : i0;
    return s[i0] + (s[i1] - s[i0]) * (pos - (double)i0);   /* numpy's "linear" method */
}

void http_percentile_pair(const float *values, size_t n, double p_lo, double p_hi, double *lo, double *hi)
{
    enum { SAMPLE = 65536 };
    size_t m = n < SAMPLE ? n : SAMPLE;
    float *s = malloc(m * sizeof(float));
    if (!s) {
        *lo = *hi = values[0];
        return;
    }
    for (size_t i = 0; i < m; i++)
        s[i] = values[n <= SAMPLE ? i : (size_t)((double)i * (double)n / (double)m)];
    qsort(s, m, sizeof(float), cmp_float);
    *lo = sorted_percentile(s, m, p_lo);
    *hi = sorted_percentile(s, m, p_hi);
    free(s);
}

double http_percentile(const float *values, size_t n, double p)
{
    double a, b;
    http_percentile_pair(values, n, p, p, &a, &b);
    return a;
}

int http_mip_all(const slfmd_volume *v, float *out[3], int h[3], int w[3])
{
    int nz = v->nz, ny = v->ny, nx = v->nx;
    h[HTTP_AXIS_XY] = ny, w[HTTP_AXIS_XY] = nx;
    h[HTTP_AXIS_XZ] = nz, w[HTTP_AXIS_XZ] = nx;
    h[HTTP_AXIS_YZ] = nz, w[HTTP_AXIS_YZ] = ny;
    for (int a = 0; a < 3; a++) {
        out[a] = malloc((size_t)h[a] * (size_t)w[a] * sizeof(float));
        if (!out[a]) {
            for (int b = 0; b < a; b++)
                free(out[b]);
            return -1;
        }
        for (size_t i = 0; i < (size_t)h[a] * (size_t)w[a]; i++)
            out[a][i] = -INFINITY;
    }
    float *xy = out[HTTP_AXIS_XY], *xz = out[HTTP_AXIS_XZ], *yz = out[HTTP_AXIS_YZ];
    for (int z = 0; z < nz; z++)
        for (int y = 0; y < ny; y++) {
            const float *row = v->data + ((size_t)z * ny + y) * nx;
            float *oxy = xy + (size_t)y * nx, *oxz = xz + (size_t)z * nx;
            float m = -INFINITY;
            for (int x = 0; x < nx; x++) {
                oxy[x] = fmaxf(oxy[x], row[x]);
                oxz[x] = fmaxf(oxz[x], row[x]);
                m = fmaxf(m, row[x]);
            }
            yz[(size_t)z * ny + y] = m;
        }
    return 0;
}

void http_to_u8(const float *values, size_t n, double lo, double hi, uint8_t *out)
{
    double scale = hi > lo ? 255.0 / (hi - lo) : 0.0;
    for (size_t i = 0; i < n; i++) {
        double t = ((double)values[i] - lo) * scale;
        out[i] = t <= 0 ? 0 : t >= 255 ? 255 : (uint8_t)lrint(t);
    }
}

static void png_write_to_buf(png_structp png, png_bytep data, png_size_t len)
{
    http_buf_append(png_get_io_ptr(png), data, len);
}

static void png_flush_noop(png_structp png)
{
    (void)png;
}

int http_png_encode(const void *pixels, int h, int w, int bit_depth, uint8_t **out, size_t *len)
{
    *out = NULL;
    http_buf b = {0};
    png_structp png = png_create_write_struct(PNG_LIBPNG_VER_STRING, NULL, NULL, NULL);
    png_infop info = png ? png_create_info_struct(png) : NULL;
    if (!info) {
        png_destroy_write_struct(&png, NULL);
        return -1;
    }
    /* volatile: modified between setjmp and a possible longjmp. */
    png_bytep *volatile rows = NULL;
    if (setjmp(png_jmpbuf(png))) {
        png_destroy_write_struct(&png, &info);
        free((void *)rows);
        http_buf_free(&b);
        return -1;
    }
    png_set_write_fn(png, &b, png_write_to_buf, png_flush_noop);
    png_set_IHDR(png, info, (png_uint_32)w, (png_uint_32)h, bit_depth, PNG_COLOR_TYPE_GRAY, PNG_INTERLACE_NONE,
                 PNG_COMPRESSION_TYPE_DEFAULT, PNG_FILTER_TYPE_DEFAULT);
    png_set_compression_level(png, 3);   /* previews: speed over size */
    png_write_info(png, info);
    if (bit_depth == 16)
        png_set_swap(png);   /* PNG is big-endian; our samples are in host (little-endian) order */
    rows = malloc((size_t)h * sizeof(png_bytep));
    if (!rows)
        png_error(png, "out of memory");
    size_t stride = (size_t)w * (size_t)(bit_depth / 8);
    for (int y = 0; y < h; y++)
        rows[y] = (png_bytep)pixels + (size_t)y * stride;
    png_write_image(png, rows);
    png_write_end(png, NULL);
    png_destroy_write_struct(&png, &info);
    free((void *)rows);
    *out = (uint8_t *)http_buf_take(&b, len);
    return *out ? 0 : -1;
}

float *http_frame_preview(const slfmd_frame *f, int max_side, int *h, int *w)
{
    if (max_side < 16)
        max_side = 16;
    int big = f->height > f->width ? f->height : f->width;
    int bin = (big + max_side - 1) / max_side;
    if (bin < 1)
        bin = 1;
    *h = (f->height + bin - 1) / bin;
    *w = (f->width + bin - 1) / bin;
    float *img = calloc((size_t)*h * (size_t)*w, sizeof(float));
    if (!img)
        return NULL;
    for (int y = 0; y < f->height; y++) {
        const uint16_t *row = f->pixels + (size_t)y * f->width;
        float *o = img + (size_t)(y / bin) * *w;
        for (int x = 0; x < f->width; x++)
            if (row[x] > o[x / bin])
                o[x / bin] = row[x];
    }
    return img;
}
