/* Writing volumes as OME-TIFF or ImageJ hyperstacks (layout in recon/ome_tiff.h and docs/metrics.md). */
#include "recon/ome_tiff.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"

#include <jansson.h>
#include <math.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* A growing NUL-terminated string; `failed` latches an allocation failure. */
typedef struct {
    char *s;
    size_t len, cap;
    bool failed;
} strbuf;

static void sb_append(strbuf *b, const char *text, size_t n)
{
    if (b->failed)
        return;
    if (b->len + n + 1 > b->cap) {
        size_t cap = b->cap ? b->cap : 1024;
        while (cap < b->len + n + 1)
            cap *= 2;
        char *s = realloc(b->s, cap);
        if (!s) {
            b->failed = true;
            return;
        }
        b->s = s;
        b->cap = cap;
    }
    memcpy(b->s + b->len, text, n);
    b->len += n;
    b->s[b->len] = '\0';
}

SLFM_PRINTF(2, 3)
static void sb_printf(strbuf *b, const char *fmt, ...)
{
    char small[512];
    va_list ap;
    va_start(ap, fmt);
    int n = vsnprintf(small, sizeof small, fmt, ap);
    va_end(ap);
    if (n < 0) {
        b->failed = true;
        return;
    }
    if ((size_t)n < sizeof small) {
        sb_append(b, small, (size_t)n);
        return;
    }
    char *big = malloc((size_t)n + 1);
    if (!big) {
        b->failed = true;
        return;
    }
    va_start(ap, fmt);
    vsnprintf(big, (size_t)n + 1, fmt, ap);
    va_end(ap);
    sb_append(b, big, (size_t)n);
    free(big);
}

/* XML text/attribute escaping. TIFF descriptions are ASCII: bytes >= 0x80 (UTF-8) and control
 * characters become numeric character references, so the XML stays 7-bit. */
static void sb_xml(strbuf *b, const char *text)
{
    const unsigned char *p = (const unsigned char *)text;
    while (*p) {
        unsigned c = *p;
        if (c == '&')
            sb_append(b, "&amp;", 5);
        else if (c == '<')
            sb_append(b, "&lt;", 4);
        else if (c == '>')
            sb_append(b, "&gt;", 4);
        else if (c == '"')
            sb_append(b, "&quot;", 6);
        else if (c >= 0x80) {
            /* Decode one UTF-8 sequence; invalid bytes become U+FFFD. */
            unsigned cp = 0xFFFD;
            int len = c >= 0xF0 ? 4 : c >= 0xE0 ? 3 : c >= 0xC0 ? 2 : 1;
            bool ok = len > 1;
            for (int k = 1; k < len && ok; k++)
                ok = (p[k] & 0xC0) == 0x80;
            if (ok) {
                cp = len == 2 ? c & 0x1F : len == 3 ? c & 0x0F : c & 0x07;
                for (int k = 1; k < len; k++)
                    cp = (cp << 6) | (p[k] & 0x3F);
            } else {
                len = 1;
            }
            sb_printf(b, "&#%u;", cp);
            p += len;
            continue;
        } else if (c < 0x20 && c != '\t' && c != '\n' && c != '\r') {
            sb_append(b, "?", 1); /* not representable in XML 1.0 */
        } else if (c < 0x20) {
            sb_printf(b, "&#%u;", c);
        } else {
            sb_append(b, (const char *)p, 1);
        }
        p++;
    }
}

static int parse_metadata(const char *text, json_t **out)
{
    *out = NULL;
    if (!text)
        return 0;
    return slfm_json_parse_object(text, strlen(text), "volume metadata", out);
}

char *slfm_ome_xml(int depth, int height, int width, const slfm_volume_write_options *opt, double u16_scale,
                   double u16_offset)
{
    json_t *meta = NULL;
    if (parse_metadata(opt->metadata_json, &meta) != 0)
        return NULL;
    strbuf b = {0};
    sb_printf(&b, "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
                  "<OME xmlns=\"http://www.openmicroscopy.org/Schemas/OME/2016-06\" "
                  "xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" "
                  "xsi:schemaLocation=\"http://www.openmicroscopy.org/Schemas/OME/2016-06 "
                  "http://www.openmicroscopy.org/Schemas/OME/2016-06/ome.xsd\" Creator=\"slfm\">\n");
    sb_printf(&b, "  <Image ID=\"Image:0\" Name=\"");
    sb_xml(&b, opt->name ? opt->name : "slfm volume");
    sb_printf(&b, "\">\n    <Pixels ID=\"Pixels:0\" DimensionOrder=\"XYZCT\" Type=\"%s\" SizeX=\"%d\" SizeY=\"%d\" "
                  "SizeZ=\"%d\" SizeC=\"1\" SizeT=\"1\" BigEndian=\"false\"",
              opt->type == SLFM_PIXEL_U16 ? "uint16" : "float", width, height, depth);
    static const char axis[3] = {'X', 'Y', 'Z'};
    for (int a = 0; a < 3; a++)
        if (opt->voxel_um[a] > 0)
            sb_printf(&b, " PhysicalSize%c=\"%.15g\"", axis[a], opt->voxel_um[a]);
    sb_printf(&b, ">\n      <Channel ID=\"Channel:0:0\" SamplesPerPixel=\"1\"/>\n"
                  "      <TiffData IFD=\"0\" PlaneCount=\"%d\"/>\n    </Pixels>\n", depth);
    bool annotate = meta || opt->type == SLFM_PIXEL_U16;
    if (annotate)
        sb_printf(&b, "    <AnnotationRef ID=\"Annotation:0\"/>\n");
    sb_printf(&b, "  </Image>\n");
    if (annotate) {
        sb_printf(&b, "  <StructuredAnnotations>\n    <MapAnnotation ID=\"Annotation:0\" "
                      "Namespace=\"slfm/reconstruction\">\n      <Value>\n");
        if (meta) {
            char *all = slfm_json_dump(meta);
            if (!all)
                b.failed = true;
            else {
                sb_printf(&b, "        <M K=\"json\">");
                sb_xml(&b, all);
                sb_printf(&b, "</M>\n");
                free(all);
            }
            /* Each top-level member on its own, in sorted key order (as slfm_json_dump sorts). */
            size_t nkeys = json_object_size(meta), k = 0;
            const char **keys = malloc((nkeys ? nkeys : 1) * sizeof *keys);
            if (!keys)
                b.failed = true;
            const char *key;
            json_t *value;
            json_object_foreach(meta, key, value)
                if (keys)
                    keys[k++] = key;
            for (size_t i = 1; keys && i < nkeys; i++)
                for (size_t j = i; j > 0 && strcmp(keys[j - 1], keys[j]) > 0; j--) {
                    const char *t = keys[j];
                    keys[j] = keys[j - 1];
                    keys[j - 1] = t;
                }
            for (size_t i = 0; keys && i < nkeys; i++) {
                if (strcmp(keys[i], "json") == 0 || strcmp(keys[i], "uint16_scale") == 0 ||
                    strcmp(keys[i], "uint16_offset") == 0)
                    continue; /* reserved keys */
                json_t *v = json_object_get(meta, keys[i]);
                sb_printf(&b, "        <M K=\"");
                sb_xml(&b, keys[i]);
                sb_printf(&b, "\">");
                if (json_is_string(v)) {
                    sb_xml(&b, json_string_value(v));
                } else {
                    char *text = json_dumps(v, JSON_COMPACT | JSON_SORT_KEYS | JSON_ENCODE_ANY);
                    if (!text)
                        b.failed = true;
                    else
                        sb_xml(&b, text);
                    free(text);
                }
                sb_printf(&b, "</M>\n");
            }
            free(keys);
        }
        if (opt->type == SLFM_PIXEL_U16)
            sb_printf(&b, "        <M K=\"uint16_scale\">%.17g</M>\n        <M K=\"uint16_offset\">%.17g</M>\n",
                      u16_scale, u16_offset);
        sb_printf(&b, "      </Value>\n    </MapAnnotation>\n  </StructuredAnnotations>\n");
    }
    sb_printf(&b, "</OME>\n");
    json_decref(meta);
    if (b.failed) {
        free(b.s);
        slfm_fail("OME-XML: out of memory");
        return NULL;
    }
    return b.s;
}

static char *imagej_description(int depth, const slfm_volume_write_options *opt, double lo, double hi,
                                double u16_scale, double u16_offset)
{
    json_t *meta = NULL;
    if (parse_metadata(opt->metadata_json, &meta) != 0)
        return NULL;
    strbuf b = {0};
    sb_printf(&b, "ImageJ=1.11a\nimages=%d\nslices=%d\nunit=micron\n", depth, depth);
    if (opt->voxel_um[2] > 0)
        sb_printf(&b, "spacing=%.15g\n", opt->voxel_um[2]);
    sb_printf(&b, "loop=false\nmin=%.9g\nmax=%.9g\n", lo, hi);
    if (opt->type == SLFM_PIXEL_U16)
        sb_printf(&b, "cf=0\nc0=%.17g\nc1=%.17g\n", u16_offset, u16_scale);
    if (meta) {
        /* Compact JSON has no raw newlines (they are escaped inside strings): one line. */
        char *text = slfm_json_dump(meta);
        if (!text)
            b.failed = true;
        else
            sb_printf(&b, "slfm=%s\n", text);
        free(text);
    }
    json_decref(meta);
    if (b.failed) {
        free(b.s);
        slfm_fail("ImageJ description: out of memory");
        return NULL;
    }
    return b.s;
}

int slfm_volume_write(const char *path, const float *data, int depth, int height, int width,
                      const slfm_volume_write_options *opt)
{
    if (depth < 1 || height < 1 || width < 1)
        return slfm_fail("%s: cannot write an empty volume (%dx%dx%d)", path, depth, height, width);
    if (opt->type != SLFM_PIXEL_F32 && opt->type != SLFM_PIXEL_U16)
        return slfm_fail("%s: unknown pixel type %d", path, (int)opt->type);
    if (opt->format != SLFM_VOLUME_OME_TIFF && opt->format != SLFM_VOLUME_IMAGEJ)
        return slfm_fail("%s: unknown volume format %d", path, (int)opt->format);
    for (int a = 0; a < 3; a++)
        if (!(opt->voxel_um[a] >= 0) || !isfinite(opt->voxel_um[a]))
            return slfm_fail("%s: voxel size %c = %g µm: must be positive (or 0: unknown)", path, "xyz"[a],
                             opt->voxel_um[a]);
    const size_t n = (size_t)depth * height * width;
    long long bad = slfm_find_nonfinite(data, n);
    if (bad >= 0) {
        long long plane = (long long)height * width;
        return slfm_fail("%s: non-finite value %g at (z %lld, y %lld, x %lld)", path, (double)data[bad],
                         bad / plane, (bad % plane) / width, bad % width);
    }
    float lo, hi;
    slfm_minmax(data, n, &lo, &hi);
    double offset = 0, scale = 1;
    uint16_t *u16 = NULL;
    const void *pixels = data;
    if (opt->type == SLFM_PIXEL_U16) {
        offset = lo < 0 ? lo : 0;
        scale = hi > offset ? ((double)hi - offset) / 65535.0 : 1.0;
        u16 = malloc(n * sizeof *u16);
        if (!u16)
            return slfm_fail("%s: out of memory for the uint16 conversion", path);
#pragma omp parallel for schedule(static)
        for (size_t i = 0; i < n; i++) {
            double v = nearbyint(((double)data[i] - offset) / scale);
            u16[i] = (uint16_t)(v < 0 ? 0 : v > 65535 ? 65535 : v);
        }
        pixels = u16;
    }
    char *desc;
    if (opt->format == SLFM_VOLUME_OME_TIFF)
        desc = slfm_ome_xml(depth, height, width, opt, scale, offset);
    else if (opt->type == SLFM_PIXEL_U16)
        desc = imagej_description(depth, opt, 0, 65535, scale, offset);
    else
        desc = imagej_description(depth, opt, lo, hi, scale, offset);
    if (!desc) {
        free(u16);
        return slfm_error_prefix("%s", path);
    }
    slfm_tiff_write_options t = {.type = opt->type, .bigtiff = opt->bigtiff, .description = desc,
                                 .pixel_um = opt->voxel_um[0], .pixel_um_y = opt->voxel_um[1],
                                 .resolution_per_um = opt->format == SLFM_VOLUME_IMAGEJ};
    if (!(opt->voxel_um[0] > 0 && opt->voxel_um[1] > 0))
        t.pixel_um = t.pixel_um_y = 0;
    int rc = slfm_tiff_write(path, pixels, depth, height, width, &t);
    free(desc);
    free(u16);
    return rc;
}
