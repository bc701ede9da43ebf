/* 8-bit PNG pictures (grey or RGB) written atomically with libpng, and a float-image-to-8-bit mapping.
 * Used by `slfm demo` and, later, by the HTTP server's live view. */
#ifndef SLFM_DAEMON_PNG_IMAGE_H
#define SLFM_DAEMON_PNG_IMAGE_H

#include <stddef.h>
#include <stdint.h>

/* pixels: [height][width][channels], channels 1 (grey) or 3 (RGB). Returns 0 or -1 (slfm_error). */
int png_write_file(const char *path, const uint8_t *pixels, int height, int width, int channels);

/* Encodes into a malloc'd buffer (*data, *len; the caller frees), e.g. for an HTTP response. */
int png_encode(const uint8_t *pixels, int height, int width, int channels, uint8_t **data, size_t *len);

/* out[i] = 255 * clamp((in[i] - lo) / (hi - lo), 0, 1)^gamma; NaN -> 0. hi <= lo maps everything to 0. */
void png_map_to_u8(const float *in, size_t n, float lo, float hi, double gamma, uint8_t *out);

#endif
