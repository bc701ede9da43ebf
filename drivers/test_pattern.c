#include "drivers/test_pattern.h"

#include "recon/error.h"

#include <string.h>

#define HEADER_BYTES 48u
#define PATTERN_VERSION 1u

static uint64_t fnv1a64(const uint8_t *p, size_t n)
{
    uint64_t h = UINT64_C(0xcbf29ce484222325);
    for (size_t i = 0; i < n; i++) {
        h ^= p[i];
        h *= UINT64_C(0x100000001b3);
    }
    return h;
}

static void put_le(uint8_t *p, uint64_t v, int n)
{
    for (int i = 0; i < n; i++)
        p[i] = (uint8_t)(v >> (8 * i));
}

static uint64_t get_le(const uint8_t *p, int n)
{
    uint64_t v = 0;
    for (int i = 0; i < n; i++)
        v |= (uint64_t)p[i] << (8 * i);
    return v;
}

static void encode_header(const slfm_test_pattern_header *h, uint8_t b[HEADER_BYTES])
{
    memset(b, 0, HEADER_BYTES);
    memcpy(b, "SLTP", 4);
    b[4] = PATTERN_VERSION;
    b[5] = (uint8_t)h->format;
    put_le(b + 6, h->scan_index, 2);
    put_le(b + 8, h->id, 8);
    put_le(b + 16, h->raw_id, 8);
    put_le(b + 24, h->camera_timestamp_ns, 8);
    put_le(b + 32, h->width, 4);
    put_le(b + 36, h->height, 4);
    put_le(b + 40, fnv1a64(b, 40), 8);
}

/* Body value of pixel (x, y) of frame `id`. */
static inline uint32_t body_value(uint32_t x, uint32_t y, uint64_t id, uint32_t mask)
{
    return (uint32_t)(((uint64_t)x + 131u * (uint64_t)y + 977u * id) & mask);
}

static int check_geometry(uint32_t width, uint32_t height, slfm_pixel_format format, size_t size)
{
    if ((unsigned)format > SLFM_PIXEL_MONO16)
        return slfm_fail("test pattern: unknown pixel format %d", (int)format);
    if (width < SLFM_TEST_PATTERN_MIN_WIDTH || height < 1)
        return slfm_fail("test pattern: image %ux%u is too small (width >= %u)", width, height,
                         SLFM_TEST_PATTERN_MIN_WIDTH);
    size_t need = (size_t)width * height * slfm_pixel_format_bytes(format);
    if (size < need)
        return slfm_fail("test pattern: %zu bytes cannot hold a %ux%u %s image (%zu bytes)", size, width, height,
                         slfm_pixel_format_name(format), need);
    return 0;
}

int slfm_test_pattern_write(const slfm_test_pattern_header *h, void *dst, size_t dst_size)
{
    if (check_geometry(h->width, h->height, h->format, dst_size) < 0)
        return -1;
    uint8_t hdr[HEADER_BYTES];
    encode_header(h, hdr);
    uint32_t mask = slfm_pixel_format_max(h->format);
    const uint32_t w = h->width;
    if (h->format == SLFM_PIXEL_MONO8) {
        uint8_t *p = dst;
        for (uint32_t y = 0; y < h->height; y++) {
            uint8_t *row = p + (size_t)y * w;
            uint32_t base = body_value(0, y, h->id, mask);
            for (uint32_t x = 0; x < w; x++)
                row[x] = (uint8_t)((base + x) & mask);
        }
        memcpy(p, hdr, HEADER_BYTES);
    } else {
        uint16_t *p = dst;
        for (uint32_t y = 0; y < h->height; y++) {
            uint16_t *row = p + (size_t)y * w;
            uint32_t base = body_value(0, y, h->id, mask);
            for (uint32_t x = 0; x < w; x++)
                row[x] = (uint16_t)((base + x) & mask);
        }
        for (uint32_t i = 0; i < HEADER_BYTES; i++)
            p[i] = hdr[i];
    }
    return 0;
}

int slfm_test_pattern_check(const void *data, size_t size, uint32_t width, uint32_t height,
                            slfm_pixel_format format, slfm_test_pattern_header *out)
{
    if (check_geometry(width, height, format, size) < 0)
        return -1;
    const bool wide = format != SLFM_PIXEL_MONO8;
    const uint8_t *p8 = data;
    const uint16_t *p16 = data;
    uint8_t hdr[HEADER_BYTES];
    for (uint32_t i = 0; i < HEADER_BYTES; i++) {
        uint32_t v = wide ? p16[i] : p8[i];
        if (v > 255)
            return slfm_fail("test pattern: header pixel %u = %u is not a byte", i, v);
        hdr[i] = (uint8_t)v;
    }
    if (memcmp(hdr, "SLTP", 4) != 0)
        return slfm_fail("test pattern: no SLTP magic in row 0 (got %02x %02x %02x %02x)", hdr[0], hdr[1], hdr[2],
                         hdr[3]);
    if (hdr[4] != PATTERN_VERSION)
        return slfm_fail("test pattern: layout version %u, expected %u", hdr[4], PATTERN_VERSION);
    if (get_le(hdr + 40, 8) != fnv1a64(hdr, 40))
        return slfm_fail("test pattern: header checksum mismatch");
    slfm_test_pattern_header h = {
        .scan_index = (uint32_t)get_le(hdr + 6, 2),
        .id = get_le(hdr + 8, 8),
        .raw_id = get_le(hdr + 16, 8),
        .camera_timestamp_ns = get_le(hdr + 24, 8),
        .width = (uint32_t)get_le(hdr + 32, 4),
        .height = (uint32_t)get_le(hdr + 36, 4),
        .format = (slfm_pixel_format)hdr[5],
    };
    if (h.format != format || h.width != width || h.height != height)
        return slfm_fail("test pattern: header says %ux%u %s, image is %ux%u %s", h.width, h.height,
                         slfm_pixel_format_name(h.format), width, height, slfm_pixel_format_name(format));
    uint32_t mask = slfm_pixel_format_max(format);
    for (uint32_t y = 0; y < height; y++) {
        uint32_t base = body_value(0, y, h.id, mask);
        for (uint32_t x = y == 0 ? HEADER_BYTES : 0; x < width; x++) {
            size_t i = (size_t)y * width + x;
            uint32_t v = wide ? p16[i] : p8[i];
            uint32_t want = (base + x) & mask;
            if (v != want)
                return slfm_fail("test pattern: frame %llu: pixel (%u,%u) = %u, expected %u",
                                 (unsigned long long)h.id, x, y, v, want);
        }
    }
    if (out)
        *out = h;
    return 0;
}

int slfm_test_pattern_source_fill(void *ctx, const slfm_frame_request *req, void *dst, size_t dst_size)
{
    const slfm_test_pattern_source *src = ctx;
    slfm_test_pattern_header h = {
        .id = req->id,
        .raw_id = req->raw_id,
        .camera_timestamp_ns = req->camera_timestamp_ns,
        .scan_index = src && src->scan_index ? src->scan_index(src->scan_ctx, req) : (uint32_t)(req->id % 9),
        .width = req->width,
        .height = req->height,
        .format = req->format,
    };
    return slfm_test_pattern_write(&h, dst, dst_size);
}
