/* Camera pixel formats (drivers/camera.h): names, parsing, sizes. Apart from the camera layer so that
 * configuration code (and its fuzzer) can use them without the camera backends. */
#include "drivers/camera.h"
#include "recon/error.h"

#include <string.h>

const char *slfm_pixel_format_name(slfm_pixel_format f)
{
    switch (f) {
    case SLFM_PIXEL_MONO8: return "Mono8";
    case SLFM_PIXEL_MONO12: return "Mono12";
    case SLFM_PIXEL_MONO16: return "Mono16";
    }
    return "?";
}

int slfm_pixel_format_parse(const char *name, slfm_pixel_format *out)
{
    static const slfm_pixel_format all[] = {SLFM_PIXEL_MONO8, SLFM_PIXEL_MONO12, SLFM_PIXEL_MONO16};
    for (size_t i = 0; i < sizeof all / sizeof all[0]; i++)
        if (name && strcmp(name, slfm_pixel_format_name(all[i])) == 0) {
            *out = all[i];
            return 0;
        }
    return slfm_fail("pixel format '%s' is not one of Mono8, Mono12, Mono16", name ? name : "(null)");
}

size_t slfm_pixel_format_bytes(slfm_pixel_format f)
{
    return f == SLFM_PIXEL_MONO8 ? 1 : 2;
}

uint32_t slfm_pixel_format_max(slfm_pixel_format f)
{
    return f == SLFM_PIXEL_MONO8 ? 255u : f == SLFM_PIXEL_MONO12 ? 4095u : 65535u;
}
