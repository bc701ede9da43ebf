/* A deterministic test image whose every pixel is known, so a test (or the daemon's self-check) can
 * verify that a frame is intact and which frame it is.
 *
 * Layout (any of Mono8/Mono12/Mono16, one value per pixel, width >= SLFM_TEST_PATTERN_MIN_WIDTH):
 *   row 0, pixels 0..47: a header, one byte per pixel (the pixel's value is the byte, 0..255):
 *       0..3   'S' 'L' 'T' 'P'            magic
 *       4      1                          layout version
 *       5      pixel format (0 Mono8, 1 Mono12, 2 Mono16)
 *       6..7   scan index, u16 little-endian
 *       8..15  frame id (64-bit, unwrapped), u64 LE
 *       16..23 raw frame id, u64 LE
 *       24..31 camera timestamp in ns, u64 LE
 *       32..35 width, u32 LE;  36..39 height, u32 LE
 *       40..47 FNV-1a 64 of bytes 0..39, u64 LE
 *   every other pixel (x, y): (x + 131 y + 977 id) & mask, mask = 255 / 4095 / 65535.
 * The body depends on the frame id, so a stale slot from an earlier frame fails the check.
 */
#ifndef SLFM_DRIVERS_TEST_PATTERN_H
#define SLFM_DRIVERS_TEST_PATTERN_H

#include "drivers/camera.h"
#include "drivers/camera_sim.h"

#include <stddef.h>
#include <stdint.h>

#define SLFM_TEST_PATTERN_MIN_WIDTH 48u

typedef struct {
    uint64_t id, raw_id, camera_timestamp_ns;
    uint32_t scan_index, width, height;
    slfm_pixel_format format;
} slfm_test_pattern_header;

/* Writes the pattern for `h` into dst (h->width * h->height pixels, no row padding).
 * dst_size must hold it; width >= SLFM_TEST_PATTERN_MIN_WIDTH, height >= 1. */
int slfm_test_pattern_write(const slfm_test_pattern_header *h, void *dst, size_t dst_size);

/* Checks every pixel of an image of the given geometry and decodes its header into *out.
 * -1 with a message naming the first wrong field or pixel ("pixel (17,3) = 5, expected 90"). */
int slfm_test_pattern_check(const void *data, size_t size, uint32_t width, uint32_t height,
                            slfm_pixel_format format, slfm_test_pattern_header *out);

/* The camera simulator's built-in frame source (an slfm_frame_source_fn). ctx is an
 * slfm_test_pattern_source (or NULL: scan index = id mod 9). */
typedef struct {
    /* Scan index to encode for a frame; NULL: id % 9. Called from the camera's thread. */
    uint32_t (*scan_index)(void *ctx, const slfm_frame_request *req);
    void *scan_ctx;
} slfm_test_pattern_source;

int slfm_test_pattern_source_fill(void *ctx, const slfm_frame_request *req, void *dst, size_t dst_size);

#endif
