#include "daemon/mip.h"

#include "daemon/png_image.h"
#include "recon/array_util.h"
#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

int mip_compose(const float *volume, int depth, int height, int width, double z_scale, int gap, mip_image *out)
{
    memset(out, 0, sizeof *out);
    if (depth < 1 || height < 1 || width < 1 || !(z_scale > 0) || z_scale > 100 || gap < 0)
        return slfm_fail("mip: invalid volume %dx%dx%d or z scale %g", depth, height, width, z_scale);
    const int zc = (int)lround(depth * z_scale) > 0 ? (int)lround(depth * z_scale) : 1;
    const int H = height > width ? height : width, W = width + 2 * (gap + zc);
    float *xy = calloc((size_t)height * width, sizeof(float));
    float *xz = calloc((size_t)depth * width, sizeof(float));  /* [z][x] */
    float *yz = calloc((size_t)depth * height, sizeof(float)); /* [z][y] */
    out->pixels = calloc((size_t)H * W, sizeof(float));
    if (!xy || !xz || !yz || !out->pixels) {
        free(xy), free(xz), free(yz), free(out->pixels);
        out->pixels = NULL;
        return slfm_fail("mip: out of memory");
    }
    for (int i = 0; i < height * width; i++)
        xy[i] = -INFINITY;
    for (int i = 0; i < depth * width; i++)
        xz[i] = -INFINITY;
    for (int i = 0; i < depth * height; i++)
        yz[i] = -INFINITY;
    for (int z = 0; z < depth; z++)
        for (int y = 0; y < height; y++) {
            const float *row = volume + ((size_t)z * height + y) * width;
            for (int x = 0; x < width; x++) {
                const float v = row[x];
                if (v > xy[y * width + x]) xy[y * width + x] = v;
                if (v > xz[z * width + x]) xz[z * width + x] = v;
                if (v > yz[z * height + y]) yz[z * height + y] = v;
            }
        }
    out->height = H;
    out->width = W;
    out->zcols = zc;
    for (int y = 0; y < height; y++)
        for (int x = 0; x < width; x++)
            out->pixels[(size_t)y * W + x] = xy[y * width + x];
    for (int k = 0; k < zc; k++) {
        int z = (int)floor((k + 0.5) / z_scale);
        if (z >= depth)
            z = depth - 1;
        for (int x = 0; x < width; x++)
            out->pixels[(size_t)x * W + width + gap + k] = xz[z * width + x];
        for (int y = 0; y < height; y++)
            out->pixels[(size_t)y * W + width + 2 * gap + zc + k] = yz[z * height + y];
    }
    free(xy);
    free(xz);
    free(yz);
    return 0;
}

void mip_image_free(mip_image *m)
{
    free(m->pixels);
    memset(m, 0, sizeof *m);
}

int mip_write_png(const char *path, const float *volume, int depth, int height, int width, double z_scale)
{
    mip_image m;
    if (mip_compose(volume, depth, height, width, z_scale, 4 /* gap, as below */, &m) != 0)
        return -1;
    const size_t n = (size_t)m.height * m.width;
    float lo, hi;
    slfm_minmax(m.pixels, n, &lo, &hi);
    uint8_t *px = malloc(n);
    if (!px) {
        mip_image_free(&m);
        return slfm_fail("mip: out of memory");
    }
    png_map_to_u8(m.pixels, n, 0, hi, 0.5, px);
    /* Grey separators between the panels. */
    const int gap = 4, xy_w = width, z0 = width + gap;
    for (int y = 0; y < m.height; y++)
        for (int k = 0; k < gap; k++) {
            px[(size_t)y * m.width + xy_w + k] = 96;
            px[(size_t)y * m.width + z0 + m.zcols + k] = 96;
        }
    int rc = png_write_file(path, px, m.height, m.width, 1);
    free(px);
    mip_image_free(&m);
    return rc;
}
