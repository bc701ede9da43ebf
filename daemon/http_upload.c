#include "daemon/http_upload.h"

#include "daemon/http_json.h"

#include <math.h>

_Static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "the fast paths assume a little-endian host");
#include <stdlib.h>
#include <string.h>

typedef struct {
    const uint8_t *buf;
    size_t len;
    bool big_endian;
    bool bigtiff;
} tiff_reader;

typedef struct {
    uint64_t width, height, bits, compression, samples, rows_per_strip, planar, sample_format;
    uint64_t strip_offsets_at, strip_counts_at, nstrips, nstrip_counts;
    unsigned strip_offsets_type, strip_counts_type;
    uint64_t desc_at, desc_len;
    bool tiled;
} tiff_page;

static uint64_t rd(const tiff_reader *r, size_t at, unsigned size)
{
    uint64_t v = 0;
    for (unsigned i = 0; i < size; i++) {
        unsigned shift = r->big_endian ? 8 * (size - 1 - i) : 8 * i;
        v |= (uint64_t)r->buf[at + i] << shift;
    }
    return v;
}

static bool in_bounds(const tiff_reader *r, uint64_t at, uint64_t size)
{
    return at <= r->len && size <= r->len - at;
}

static unsigned type_size(unsigned type)
{
    switch (type) {
    case 1: case 2: case 6: case 7: return 1;   /* BYTE ASCII SBYTE UNDEFINED */
    case 3: case 8: return 2;                   /* SHORT SSHORT */
    case 4: case 9: case 11: case 13: return 4; /* LONG SLONG FLOAT IFD */
    case 5: case 10: case 12: return 8;         /* RATIONAL SRATIONAL DOUBLE */
    case 16: case 17: case 18: return 8;        /* LONG8 SLONG8 IFD8 */
    default: return 0;
    }
}

static bool integer_type(unsigned type)
{
    return type == 1 || type == 3 || type == 4 || type == 16;
}

#define FAIL(code, ...) slfmd_api_fail(err, SLFMD_ERR_INVALID, code, "", __VA_ARGS__)

/* Reads one IFD at `at`; *next gets the next IFD's offset. */
static int read_ifd(const tiff_reader *r, uint64_t at, int page, tiff_page *p, uint64_t *next,
                    slfmd_api_error *err)
{
    memset(p, 0, sizeof *p);
    p->samples = 1;
    p->planar = 1;
    p->sample_format = 1;
    p->compression = 1;
    p->rows_per_strip = UINT64_MAX;
    unsigned count_size = r->bigtiff ? 8 : 2, entry_size = r->bigtiff ? 20 : 12, inline_size = r->bigtiff ? 8 : 4;
    if (at < 8 || !in_bounds(r, at, count_size))
        return FAIL("bad_tiff", "page %d: IFD offset %llu is outside the file", page, (unsigned long long)at);
    uint64_t n = rd(r, (size_t)at, count_size);
    if (n == 0 || n > 4096 || !in_bounds(r, at + count_size, n * entry_size + inline_size))
        return FAIL("bad_tiff", "page %d: IFD with %llu entries does not fit the file", page,
                    (unsigned long long)n);
    uint32_t seen_structural = 0;   /* bit per structural tag: each may appear once */
    for (uint64_t e = 0; e < n; e++) {
        size_t ent = (size_t)(at + count_size + e * entry_size);
        unsigned tag = (unsigned)rd(r, ent, 2), type = (unsigned)rd(r, ent + 2, 2);
        uint64_t count = rd(r, ent + 4, r->bigtiff ? 8 : 4);
        size_t value_at = ent + 4 + (r->bigtiff ? 8 : 4);
        /* Writers do not always sort their tags or keep them unique (tifffile repeats ImageDescription):
         * any order is read, the first ImageDescription wins, a repeated structural tag is an error. */
        static const unsigned structural[] = {256, 257, 258, 259, 273, 277, 278, 279, 284, 339};
        for (unsigned k = 0; k < sizeof structural / sizeof structural[0]; k++)
            if (tag == structural[k]) {
                if (seen_structural & (1u << k))
                    return FAIL("bad_tiff", "page %d: tag %u appears twice", page, tag);
                seen_structural |= 1u << k;
            }
        unsigned ts = type_size(type);
        if (ts == 0)
            continue;   /* unknown types are skipped, as the TIFF spec asks */
        if (count > r->len / ts + 1)
            return FAIL("bad_tiff", "page %d: tag %u: count %llu exceeds the file", page, tag,
                        (unsigned long long)count);
        uint64_t bytes = count * ts;
        uint64_t data_at = bytes <= inline_size ? value_at : rd(r, value_at, inline_size);
        if (!in_bounds(r, data_at, bytes))
            return FAIL("bad_tiff", "page %d: tag %u: data at %llu+%llu is outside the file", page, tag,
                        (unsigned long long)data_at, (unsigned long long)bytes);
        uint64_t scalar = count >= 1 && integer_type(type) ? rd(r, (size_t)data_at, ts) : 0;
        bool is_scalar = count == 1 && integer_type(type);
        switch (tag) {
        case 256: case 257: case 258: case 259: case 277: case 278: case 284: case 339:
            if (tag == 258 || tag == 339) {
                /* Per-sample values: all samples must agree; we accept one sample anyway. */
                if (count < 1 || !integer_type(type))
                    return FAIL("bad_tiff", "page %d: tag %u must be an integer", page, tag);
            } else if (!is_scalar) {
                return FAIL("bad_tiff", "page %d: tag %u must be one integer", page, tag);
            }
            if (tag == 256) p->width = scalar;
            if (tag == 257) p->height = scalar;
            if (tag == 258) p->bits = scalar;
            if (tag == 259) p->compression = scalar;
            if (tag == 277) p->samples = scalar;
            if (tag == 278) p->rows_per_strip = scalar;
            if (tag == 284) p->planar = scalar;
            if (tag == 339) p->sample_format = scalar;
            break;
        case 270:
            if (type == 2 && !p->desc_len) {
                p->desc_at = data_at;
                p->desc_len = count;
            }
            break;
        case 273: case 279:
            if (!integer_type(type) || type == 1 || count == 0)
                return FAIL("bad_tiff", "page %d: tag %u must be SHORT, LONG or LONG8 values", page, tag);
            if (tag == 273) {
                p->strip_offsets_at = data_at;
                p->nstrips = count;
                p->strip_offsets_type = ts;
            } else {
                p->strip_counts_at = data_at;
                p->nstrip_counts = count;
                p->strip_counts_type = ts;
            }
            break;
        case 322: case 323: case 324: case 325:
            p->tiled = true;
            break;
        default:
            break;
        }
    }
    *next = rd(r, (size_t)(at + count_size + n * entry_size), inline_size);
    return 0;
}

static int check_page(const tiff_page *p, int page, slfmd_api_error *err)
{
    if (p->tiled)
        return FAIL("unsupported_tiff", "page %d: tiled TIFF is not supported (use strips)", page);
    if (p->compression != 1)
        return FAIL("unsupported_tiff", "page %d: compression %llu is not supported (send uncompressed)",
                    page, (unsigned long long)p->compression);
    if (p->samples != 1)
        return FAIL("unsupported_tiff", "page %d: %llu samples per pixel (one is supported)", page,
                    (unsigned long long)p->samples);
    if (p->planar != 1)
        return FAIL("unsupported_tiff", "page %d: planar configuration %llu", page,
                    (unsigned long long)p->planar);
    if (p->width == 0 || p->height == 0 || p->width > 65536 || p->height > 65536)
        return FAIL("bad_tiff", "page %d: size %llux%llu (1 to 65536 per side)", page,
                    (unsigned long long)p->width, (unsigned long long)p->height);
    bool ok = (p->sample_format == 1 || p->sample_format == 2)
                  ? (p->bits == 8 || p->bits == 16 || p->bits == 32)
                  : p->sample_format == 3 && (p->bits == 32 || p->bits == 64);
    if (!ok)
        return FAIL("unsupported_tiff", "page %d: %llu-bit samples of format %llu are not supported", page,
                    (unsigned long long)p->bits, (unsigned long long)p->sample_format);
    if (!p->nstrips || p->nstrips != p->nstrip_counts)
        return FAIL("bad_tiff", "page %d: %llu strip offsets but %llu strip byte counts", page,
                    (unsigned long long)p->nstrips, (unsigned long long)p->nstrip_counts);
    uint64_t rps = p->rows_per_strip > p->height || p->rows_per_strip == 0 ? p->height : p->rows_per_strip;
    if ((p->height + rps - 1) / rps != p->nstrips)
        return FAIL("bad_tiff", "page %d: %llu strips for %llu rows of %llu", page,
                    (unsigned long long)p->nstrips, (unsigned long long)p->height, (unsigned long long)rps);
    return 0;
}

static double sample_at(const tiff_reader *r, size_t at, unsigned bytes, uint64_t format)
{
    uint64_t raw = rd(r, at, bytes);
    if (format == 3) {
        if (bytes == 4) {
            uint32_t u = (uint32_t)raw;
            float f;
            memcpy(&f, &u, 4);
            return f;
        }
        double d;
        memcpy(&d, &raw, 8);
        return d;
    }
    if (format == 2) {
        switch (bytes) {
        case 1: return (int8_t)raw;
        case 2: return (int16_t)raw;
        default: return (int32_t)raw;
        }
    }
    return (double)raw;
}

/* Converts n samples at buf[off] to float; -1 if any is not finite in float32. Little-endian uint16
 * and float32 (what cameras and slfm write) take a direct path; the rest go through sample_at. */
static int convert_strip(const tiff_reader *r, size_t off, size_t n, unsigned bytes, uint64_t format, float *d)
{
    const uint8_t *src = r->buf + off;
    if (!r->big_endian && bytes == 2 && format == 1) {
        for (size_t i = 0; i < n; i++)
            d[i] = (float)((unsigned)src[2 * i] | (unsigned)src[2 * i + 1] << 8);
        return 0;
    }
    if (!r->big_endian && bytes == 4 && format == 3) {
        memcpy(d, src, n * 4);
        bool finite = true;
        for (size_t i = 0; i < n; i++)
            finite &= isfinite(d[i]);
        return finite ? 0 : -1;
    }
    for (size_t i = 0; i < n; i++) {
        double v = sample_at(r, off + i * bytes, bytes, format);
        if (!isfinite(v) || fabs(v) > 3.4e38)
            return -1;
        d[i] = (float)v;
    }
    return 0;
}

int http_tiff_decode(const uint8_t *buf, size_t len, size_t max_values, slfmd_stack *out,
                     slfmd_api_error *err)
{
    memset(out, 0, sizeof *out);
    if (len < 8)
        return FAIL("bad_tiff", "not a TIFF: %zu bytes", len);
    tiff_reader r = {buf, len, false, false};
    if (buf[0] == 'M' && buf[1] == 'M')
        r.big_endian = true;
    else if (!(buf[0] == 'I' && buf[1] == 'I'))
        return FAIL("bad_tiff", "not a TIFF: no II/MM byte-order mark");
    uint64_t magic = rd(&r, 2, 2), first;
    if (magic == 42) {
        first = rd(&r, 4, 4);
    } else if (magic == 43) {
        if (len < 16 || rd(&r, 4, 2) != 8 || rd(&r, 6, 2) != 0)
            return FAIL("bad_tiff", "BigTIFF header is malformed");
        r.bigtiff = true;
        first = rd(&r, 8, 8);
    } else {
        return FAIL("bad_tiff", "not a TIFF: magic %llu", (unsigned long long)magic);
    }

    uint64_t offsets[HTTP_TIFF_MAX_PAGES];
    tiff_page *pages = malloc(sizeof(tiff_page) * HTTP_TIFF_MAX_PAGES);
    if (!pages)
        return slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    int npages = 0;
    uint64_t at = first;
    while (at != 0) {
        if (npages == HTTP_TIFF_MAX_PAGES) {
            int rc_ = FAIL("unsupported_tiff", "more than %d pages", HTTP_TIFF_MAX_PAGES);
            free(pages);
            return rc_;
        }
        for (int i = 0; i < npages; i++)
            if (offsets[i] == at) {
                int rc_ = FAIL("bad_tiff", "page %d: the IFD chain loops back to page %d", npages, i);
                free(pages);
                return rc_;
            }
        offsets[npages] = at;
        uint64_t next = 0;
        if (read_ifd(&r, at, npages, &pages[npages], &next, err) < 0 ||
            check_page(&pages[npages], npages, err) < 0) {
            free(pages);
            return -1;
        }
        const tiff_page *p0 = &pages[0], *p = &pages[npages];
        if (npages && (p->width != p0->width || p->height != p0->height || p->bits != p0->bits ||
                       p->sample_format != p0->sample_format)) {
            int rc_ = FAIL("bad_tiff", "page %d: %llux%llu %llu-bit differs from page 0 (%llux%llu %llu-bit)",
                        npages, (unsigned long long)p->width, (unsigned long long)p->height,
                        (unsigned long long)p->bits, (unsigned long long)p0->width,
                        (unsigned long long)p0->height, (unsigned long long)p0->bits);
            free(pages);
            return rc_;
        }
        npages++;
        at = next;
    }
    if (npages == 0) {
        int rc_ = FAIL("bad_tiff", "the TIFF has no pages");
        free(pages);
        return rc_;
    }
    const tiff_page *p0 = &pages[0];
    uint64_t plane = p0->width * p0->height;
    if (plane > max_values / (uint64_t)npages) {
        int rc_ = FAIL("unsupported_tiff", "%d pages of %llux%llu exceed the upload limit of %zu values", npages,
                    (unsigned long long)p0->width, (unsigned long long)p0->height, max_values);
        free(pages);
        return rc_;
    }
    unsigned bytes = (unsigned)(p0->bits / 8);
    uint64_t row_bytes = p0->width * bytes;
    /* The pixel data must be in the file before anything is allocated for it. */
    for (int k = 0; k < npages; k++) {
        const tiff_page *p = &pages[k];
        uint64_t rps = p->rows_per_strip > p->height || p->rows_per_strip == 0 ? p->height : p->rows_per_strip;
        for (uint64_t s = 0; s < p->nstrips; s++) {
            uint64_t off = rd(&r, (size_t)(p->strip_offsets_at + s * p->strip_offsets_type), p->strip_offsets_type);
            uint64_t cnt = rd(&r, (size_t)(p->strip_counts_at + s * p->strip_counts_type), p->strip_counts_type);
            uint64_t rows = s + 1 < p->nstrips ? rps : p->height - s * rps;
            if (cnt < rows * row_bytes || !in_bounds(&r, off, rows * row_bytes)) {
                int rc_ = FAIL("bad_tiff", "page %d: strip %llu (%llu bytes at %llu) is short or outside the file",
                            k, (unsigned long long)s, (unsigned long long)cnt, (unsigned long long)off);
                free(pages);
                return rc_;
            }
        }
    }
    float *data = malloc((size_t)plane * (size_t)npages * sizeof(float));
    if (!data) {
        free(pages);
        return slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    }
    for (int k = 0; k < npages; k++) {
        const tiff_page *p = &pages[k];
        uint64_t rps = p->rows_per_strip > p->height || p->rows_per_strip == 0 ? p->height : p->rows_per_strip;
        float *dst = data + (size_t)k * plane;
        for (uint64_t s = 0; s < p->nstrips; s++) {
            size_t off = (size_t)rd(&r, (size_t)(p->strip_offsets_at + s * p->strip_offsets_type), p->strip_offsets_type);
            uint64_t rows = s + 1 < p->nstrips ? rps : p->height - s * rps;
            size_t n = (size_t)(rows * p->width);
            float *d = dst + (size_t)(s * rps * p->width);
            if (convert_strip(&r, off, n, bytes, p->sample_format, d) < 0) {
                free(data);
                int rc_ = FAIL("bad_tiff", "page %d: strip %llu holds NaN, infinite or out-of-range values", k,
                            (unsigned long long)s);
                free(pages);
                return rc_;
            }
        }
    }
    if (p0->desc_len) {
        size_t dl = (size_t)p0->desc_len;
        const char *desc = (const char *)buf + p0->desc_at;
        while (dl && desc[dl - 1] == '\0')
            dl--;
        if (dl && memchr(desc, '\0', dl) == NULL) {
            json_t *meta = NULL;
            slfmd_api_error ignored;
            if (desc[0] == '{' && http_json_parse_body(desc, dl, 1 << 20, false, &meta, &ignored) == 0)
                out->metadata = meta;
        }
    }
    out->kind = SLFMD_STACK_AUTO;
    out->pages = npages;
    out->height = (int)p0->height;
    out->width = (int)p0->width;
    out->data = data;
    free(pages);
    return 0;
}
