#include "daemon/http_volume.h"

#include "daemon/http_buf.h"

#include <stdlib.h>
#include <string.h>

_Static_assert(__BYTE_ORDER__ == __ORDER_LITTLE_ENDIAN__, "volume data are streamed as little-endian");

struct http_volume_stream {
    slfmd_volume *vol;
    char *header;
    size_t header_len;   /* bytes before the pixel data (including padding) */
    uint64_t data_len;
};

int http_volume_format_parse(const char *name, http_volume_format *out)
{
    if (!name || strcmp(name, "ome-tiff") == 0 || strcmp(name, "tiff") == 0)
        *out = HTTP_VOLUME_OME_TIFF;
    else if (strcmp(name, "raw") == 0)
        *out = HTTP_VOLUME_RAW;
    else if (strcmp(name, "npy") == 0)
        *out = HTTP_VOLUME_NPY;
    else
        return -1;
    return 0;
}

const char *http_volume_content_type(http_volume_format f)
{
    switch (f) {
    case HTTP_VOLUME_OME_TIFF: return "image/tiff";
    case HTTP_VOLUME_NPY: return "application/x-npy";
    default: return "application/octet-stream";
    }
}

const char *http_volume_extension(http_volume_format f)
{
    switch (f) {
    case HTTP_VOLUME_OME_TIFF: return "ome.tif";
    case HTTP_VOLUME_NPY: return "npy";
    default: return "slfmraw";
    }
}

json_t *http_volume_describe(const slfmd_volume *v)
{
    return json_pack("{s:I, s:s, s:[i,i,i], s:[f,f,f], s:f, s:f, s:O}", "id", (json_int_t)v->id, "mode",
                     v->mode, "shape", v->nz, v->ny, v->nx, "voxel_um", v->voxel_um[0], v->voxel_um[1],
                     v->voxel_um[2], "created", v->created_unix_s, "latency_ms", v->latency_ms, "metadata",
                     v->metadata);
}

static void xml_escape(http_buf *b, const char *s)
{
    for (; *s; s++) {
        switch (*s) {
        case '&': http_buf_puts(b, "&amp;"); break;
        case '<': http_buf_puts(b, "&lt;"); break;
        case '>': http_buf_puts(b, "&gt;"); break;
        case '"': http_buf_puts(b, "&quot;"); break;
        case '\'': http_buf_puts(b, "&apos;"); break;
        default:
            if ((unsigned char)*s < 0x20 && *s != '\t' && *s != '\n' && *s != '\r')
                break;   /* not allowed in XML 1.0 */
            http_buf_append(b, s, 1);
        }
    }
}

char *http_volume_ome_xml(const slfmd_volume *v, const char *version)
{
    http_buf b = {0};
    http_buf_printf(&b,
                    "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
                    "<OME xmlns=\"http://www.openmicroscopy.org/Schemas/OME/2016-06\" "
                    "xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" "
                    "xsi:schemaLocation=\"http://www.openmicroscopy.org/Schemas/OME/2016-06 "
                    "http://www.openmicroscopy.org/Schemas/OME/2016-06/ome.xsd\" Creator=\"slfmd ");
    xml_escape(&b, version ? version : "unknown");
    http_buf_printf(&b, "\"><Image ID=\"Image:0\" Name=\"volume %llu\">", (unsigned long long)v->id);
    http_buf_printf(&b,
                    "<Pixels ID=\"Pixels:0\" DimensionOrder=\"XYZCT\" Type=\"float\" BigEndian=\"false\" "
                    "SizeX=\"%d\" SizeY=\"%d\" SizeZ=\"%d\" SizeC=\"1\" SizeT=\"1\" "
                    "PhysicalSizeX=\"%.9g\" PhysicalSizeY=\"%.9g\" PhysicalSizeZ=\"%.9g\">"
                    "<Channel ID=\"Channel:0:0\" SamplesPerPixel=\"1\"/>"
                    "<TiffData IFD=\"0\" PlaneCount=\"%d\"/></Pixels>"
                    "<AnnotationRef ID=\"Annotation:0\"/></Image>",
                    v->nx, v->ny, v->nz, v->voxel_um[2], v->voxel_um[1], v->voxel_um[0], v->nz);
    json_t *desc = http_volume_describe(v);
    char *js = desc ? json_dumps(desc, JSON_COMPACT | JSON_SORT_KEYS) : NULL;
    json_decref(desc);
    http_buf_puts(&b, "<StructuredAnnotations><MapAnnotation ID=\"Annotation:0\" Namespace=\"slfm\"><Value>"
                      "<M K=\"slfm.volume\">");
    xml_escape(&b, js ? js : "{}");
    free(js);
    http_buf_puts(&b, "</M></Value></MapAnnotation></StructuredAnnotations></OME>");
    return http_buf_take(&b, NULL);
}

static void put16(http_buf *b, unsigned v)
{
    uint8_t x[2] = {(uint8_t)v, (uint8_t)(v >> 8)};
    http_buf_append(b, x, 2);
}

static void put32(http_buf *b, uint64_t v)
{
    uint8_t x[4] = {(uint8_t)v, (uint8_t)(v >> 8), (uint8_t)(v >> 16), (uint8_t)(v >> 24)};
    http_buf_append(b, x, 4);
}

static void entry(http_buf *b, unsigned tag, unsigned type, uint64_t count, uint64_t value)
{
    put16(b, tag);
    put16(b, type);
    put32(b, count);
    if (type == 3 && count == 1) {   /* SHORT values sit left-justified in the 4-byte field */
        put16(b, (unsigned)value);
        put16(b, 0);
    } else {
        put32(b, value);
    }
}

static int tiff_header(http_volume_stream *s, const char *version, slfmd_api_error *err)
{
    const slfmd_volume *v = s->vol;
    char *xml = http_volume_ome_xml(v, version);
    if (!xml)
        return slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    uint64_t desc_len = strlen(xml) + 1;   /* ASCII count includes the NUL */
    uint64_t desc_at = 8;
    uint64_t ifd0 = (desc_at + desc_len + 1) & ~(uint64_t)1;   /* IFDs start on a word boundary */
    const unsigned n0 = 12, n = 11;   /* entries of page 0 (with ImageDescription) and of the others */
    uint64_t ifd_bytes = (2 + 12 * n0 + 4) + (uint64_t)(v->nz - 1) * (2 + 12 * n + 4);
    uint64_t data_at = (ifd0 + ifd_bytes + 63) & ~(uint64_t)63;
    uint64_t plane = (uint64_t)v->ny * (uint64_t)v->nx * 4;
    if (data_at + s->data_len > UINT32_MAX) {
        free(xml);
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "too_large_for_tiff", "format",
                              "volume of %llu bytes is too large for classic TIFF; use format=raw or npy",
                              (unsigned long long)s->data_len);
    }
    http_buf b = {0};
    http_buf_append(&b, "II", 2);
    put16(&b, 42);
    put32(&b, ifd0);
    http_buf_append(&b, xml, desc_len);
    free(xml);
    while (b.len < ifd0)
        http_buf_append(&b, "", 1);
    uint64_t at = ifd0;
    for (int z = 0; z < v->nz; z++) {
        unsigned count = z == 0 ? n0 : n;
        uint64_t next = z + 1 < v->nz ? at + 2 + 12 * count + 4 : 0;
        put16(&b, count);
        entry(&b, 256, 4, 1, (uint64_t)v->nx);           /* ImageWidth */
        entry(&b, 257, 4, 1, (uint64_t)v->ny);           /* ImageLength */
        entry(&b, 258, 3, 1, 32);                        /* BitsPerSample */
        entry(&b, 259, 3, 1, 1);                         /* Compression: none */
        entry(&b, 262, 3, 1, 1);                         /* Photometric: min-is-black */
        if (z == 0)
            entry(&b, 270, 2, desc_len, desc_at);        /* ImageDescription: OME-XML */
        entry(&b, 273, 4, 1, data_at + (uint64_t)z * plane); /* StripOffsets */
        entry(&b, 277, 3, 1, 1);                         /* SamplesPerPixel */
        entry(&b, 278, 4, 1, (uint64_t)v->ny);           /* RowsPerStrip: one strip */
        entry(&b, 279, 4, 1, plane);                     /* StripByteCounts */
        entry(&b, 284, 3, 1, 1);                         /* PlanarConfiguration: contiguous */
        entry(&b, 339, 3, 1, 3);                         /* SampleFormat: IEEE float */
        put32(&b, next);
        at = next;
    }
    while (b.len < data_at)
        http_buf_append(&b, "", 1);
    s->header = http_buf_take(&b, &s->header_len);
    return s->header ? 0 : slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
}

static int npy_header(http_volume_stream *s, slfmd_api_error *err)
{
    const slfmd_volume *v = s->vol;
    char dict[160];
    int n = snprintf(dict, sizeof dict, "{'descr': '<f4', 'fortran_order': False, 'shape': (%d, %d, %d), }",
                     v->nz, v->ny, v->nx);
    size_t total = (10 + (size_t)n + 1 + 63) & ~(size_t)63;   /* magic(6) ver(2) len(2) dict '\n' */
    size_t hlen = total - 10;
    char *h = malloc(total);
    if (!h)
        return slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    memcpy(h, "\x93NUMPY\x01\x00", 8);
    h[8] = (char)(hlen & 0xff);
    h[9] = (char)(hlen >> 8);
    memset(h + 10, ' ', hlen);
    memcpy(h + 10, dict, (size_t)n);
    h[total - 1] = '\n';
    s->header = h;
    s->header_len = total;
    return 0;
}

static int raw_header(http_volume_stream *s, slfmd_api_error *err)
{
    json_t *d = http_volume_describe(s->vol);
    if (d) {
        json_object_set_new(d, "dtype", json_string("float32"));
        json_object_set_new(d, "byte_order", json_string("little"));
        json_object_set_new(d, "order", json_string("C"));
        json_object_set_new(d, "axes", json_string("ZYX"));
    }
    char *js = d ? json_dumps(d, JSON_COMPACT | JSON_SORT_KEYS) : NULL;
    json_decref(d);
    if (!js)
        return slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    size_t jl = strlen(js);
    size_t total = (12 + jl + 63) & ~(size_t)63;
    size_t L = total - 12;
    char *h = malloc(total);
    if (!h) {
        free(js);
        return slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    }
    memcpy(h, "SLFMRAW1", 8);
    for (int i = 0; i < 4; i++)
        h[8 + i] = (char)((L >> (8 * i)) & 0xff);
    memset(h + 12, ' ', L);
    memcpy(h + 12, js, jl);
    free(js);
    s->header = h;
    s->header_len = total;
    return 0;
}

http_volume_stream *http_volume_stream_new(slfmd_volume *v, http_volume_format f, const char *version,
                                           slfmd_api_error *err)
{
    http_volume_stream *s = calloc(1, sizeof *s);
    if (!s) {
        slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
        return NULL;
    }
    s->vol = slfmd_volume_ref(v);
    s->data_len = (uint64_t)v->nz * (uint64_t)v->ny * (uint64_t)v->nx * sizeof(float);
    int rc = f == HTTP_VOLUME_OME_TIFF ? tiff_header(s, version, err)
           : f == HTTP_VOLUME_NPY      ? npy_header(s, err)
                                       : raw_header(s, err);
    if (rc < 0) {
        http_volume_stream_free(s);
        return NULL;
    }
    return s;
}

uint64_t http_volume_stream_size(const http_volume_stream *s)
{
    return s->header_len + s->data_len;
}

ssize_t http_volume_stream_read(void *stream, uint64_t pos, char *buf, size_t max)
{
    http_volume_stream *s = stream;
    uint64_t total = http_volume_stream_size(s);
    if (pos >= total)
        return -1;   /* MHD_CONTENT_READER_END_OF_STREAM */
    size_t done = 0;
    if (pos < s->header_len) {
        size_t n = s->header_len - (size_t)pos;
        if (n > max)
            n = max;
        memcpy(buf, s->header + pos, n);
        done = n;
        pos += n;
    }
    if (done < max && pos < total) {
        uint64_t off = pos - s->header_len;
        size_t n = max - done;
        if (n > s->data_len - off)
            n = (size_t)(s->data_len - off);
        memcpy(buf + done, (const char *)s->vol->data + off, n);
        done += n;
    }
    return (ssize_t)done;
}

void http_volume_stream_free(void *stream)
{
    http_volume_stream *s = stream;
    if (!s)
        return;
    slfmd_volume_unref(s->vol);
    free(s->header);
    free(s);
}
