/* MIP composition (daemon/mip.c): panel layout XY | XZ (x down, z across) | YZ (y down, z across), z
 * stretched by the voxel aspect, maxima taken along the right axes; and a PNG that libpng reads back. */
#include "daemon/mip.h"
#include "daemon/png_image.h"
#include "recon/error.h"
#include "tests/check.h"

#include <png.h>
#include <string.h>

int main(void)
{
    enum { D = 4, H = 6, W = 8 };
    float vol[D * H * W] = {0};
    vol[(1 * H + 2) * W + 3] = 5;  /* z 1, y 2, x 3 */
    vol[(3 * H + 2) * W + 3] = 2;  /* same (y, x), deeper and dimmer */
    vol[(2 * H + 5) * W + 7] = 9;  /* z 2, y 5, x 7 */
    mip_image m;
    CHECK(mip_compose(vol, D, H, W, 1.5, 2, &m) == 0);
    CHECK_INT(m.zcols, 6);
    CHECK_INT(m.height, W);
    CHECK_INT(m.width, W + 2 * (2 + 6));
    /* XY */
    CHECK(m.pixels[2 * m.width + 3] == 5);
    CHECK(m.pixels[5 * m.width + 7] == 9);
    CHECK(m.pixels[0] == 0);
    /* XZ: row x, column W + gap + k with z = floor((k + 0.5) / 1.5): z 1 -> k 1..2, z 3 -> k 4..5 */
    const int xz = W + 2, yz = W + 2 * 2 + 6;
    CHECK(m.pixels[3 * m.width + xz + 1] == 5 && m.pixels[3 * m.width + xz + 2] == 5);
    CHECK(m.pixels[3 * m.width + xz + 5] == 2);
    CHECK(m.pixels[7 * m.width + xz + 3] == 9);
    /* YZ */
    CHECK(m.pixels[2 * m.width + yz + 1] == 5 && m.pixels[2 * m.width + yz + 4] == 2);
    CHECK(m.pixels[5 * m.width + yz + 3] == 9);
    /* gaps stay empty */
    for (int y = 0; y < m.height; y++)
        CHECK(m.pixels[y * m.width + W] == 0 && m.pixels[y * m.width + W + 2 + 6 + 1] == 0);
    mip_image_free(&m);
    CHECK(mip_compose(vol, 0, H, W, 1, 2, &m) != 0);

    /* PNG: encode, decode with libpng's simplified API, compare. */
    uint8_t px[3 * 5 * 3];
    for (int i = 0; i < 45; i++)
        px[i] = (uint8_t)(i * 5);
    uint8_t *data;
    size_t len;
    CHECK(png_encode(px, 3, 5, 3, &data, &len) == 0);
    png_image img;
    memset(&img, 0, sizeof img);
    img.version = PNG_IMAGE_VERSION;
    CHECK(png_image_begin_read_from_memory(&img, data, len) != 0);
    CHECK_INT(img.width, 5);
    CHECK_INT(img.height, 3);
    img.format = PNG_FORMAT_RGB;
    uint8_t back[45];
    CHECK(png_image_finish_read(&img, NULL, back, 0, NULL) != 0);
    CHECK(memcmp(back, px, 45) == 0);
    free(data);
    float f[4] = {-1, 0.25f, 1, NAN};
    uint8_t u[4];
    png_map_to_u8(f, 4, 0, 1, 0.5, u);
    CHECK(u[0] == 0 && u[1] == 128 && u[2] == 255 && u[3] == 0);
    return check_exit();
}
