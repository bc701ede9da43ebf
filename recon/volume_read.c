/* Reading volumes back: OME-TIFF, ImageJ hyperstacks and plain TIFF stacks, with voxel sizes and
 * slfm's metadata. The OME-XML reader understands exactly what it needs (the Pixels element's
 * attributes, the Image count and slfm's MapAnnotation), with namespace prefixes and entities. */
#include "recon/ome_tiff.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"

#include <ctype.h>
#include <errno.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* ---- minimal XML scanning ---- */

/* Appends code point cp as UTF-8. */
static size_t put_utf8(char *dst, unsigned cp)
{
    if (cp < 0x80) {
        dst[0] = (char)cp;
        return 1;
    }
    if (cp < 0x800) {
        dst[0] = (char)(0xC0 | (cp >> 6));
        dst[1] = (char)(0x80 | (cp & 0x3F));
        return 2;
    }
    if (cp < 0x10000) {
        dst[0] = (char)(0xE0 | (cp >> 12));
        dst[1] = (char)(0x80 | ((cp >> 6) & 0x3F));
        dst[2] = (char)(0x80 | (cp & 0x3F));
        return 3;
    }
    dst[0] = (char)(0xF0 | (cp >> 18));
    dst[1] = (char)(0x80 | ((cp >> 12) & 0x3F));
    dst[2] = (char)(0x80 | ((cp >> 6) & 0x3F));
    dst[3] = (char)(0x80 | (cp & 0x3F));
    return 4;
}

/* Decodes XML entities of text[0..n) into a malloc'd string (UTF-8 never grows past the entity). */
static char *xml_unescape(const char *text, size_t n)
{
    char *out = malloc(n + 1);
    if (!out)
        return NULL;
    size_t o = 0;
    for (size_t i = 0; i < n;) {
        if (text[i] != '&') {
            out[o++] = text[i++];
            continue;
        }
        const char *semi = memchr(text + i, ';', n - i);
        size_t len = semi ? (size_t)(semi - (text + i)) + 1 : 0;
        static const struct { const char *name; char c; } named[] = {
            {"&amp;", '&'}, {"&lt;", '<'}, {"&gt;", '>'}, {"&quot;", '"'}, {"&apos;", '\''}};
        bool done = false;
        for (size_t k = 0; k < sizeof named / sizeof named[0] && len; k++)
            if (len == strlen(named[k].name) && memcmp(text + i, named[k].name, len) == 0) {
                out[o++] = named[k].c;
                done = true;
            }
        if (!done && len > 3 && text[i + 1] == '#') {
            char *end;
            bool hex = text[i + 2] == 'x' || text[i + 2] == 'X';
            unsigned long cp = strtoul(text + i + (hex ? 3 : 2), &end, hex ? 16 : 10);
            if (end == semi && cp > 0 && cp < 0x110000) {
                o += put_utf8(out + o, (unsigned)cp);
                done = true;
            }
        }
        if (done) {
            i += len;
        } else {
            out[o++] = text[i++]; /* a stray '&': keep it */
        }
    }
    out[o] = '\0';
    return out;
}

static bool is_name_end(char c) { return c == '\0' || isspace((unsigned char)c) || c == '/' || c == '>'; }

/* Next start tag with local name `name` at or after p: returns a pointer just past the name, the tag's
 * end ('>') in *end. NULL when none. */
static const char *find_tag(const char *p, const char *name, const char **end)
{
    size_t n = strlen(name);
    for (const char *lt = strchr(p, '<'); lt; lt = strchr(lt + 1, '<')) {
        const char *q = lt + 1;
        if (*q == '/' || *q == '?' || *q == '!')
            continue;
        const char *colon = q;
        while (!is_name_end(*colon) && *colon != ':')
            colon++;
        if (*colon == ':')
            q = colon + 1;
        if (strncmp(q, name, n) == 0 && is_name_end(q[n])) {
            const char *gt = strchr(q + n, '>');
            if (!gt)
                return NULL;
            *end = gt;
            return q + n;
        }
    }
    return NULL;
}

/* The value of attribute `name` (local name) in a tag's attribute text [p, end): malloc'd, or NULL. */
static char *tag_attr(const char *p, const char *end, const char *name)
{
    size_t n = strlen(name);
    while (p < end) {
        while (p < end && (isspace((unsigned char)*p) || *p == '/'))
            p++;
        const char *a = p;
        while (p < end && *p != '=' && !isspace((unsigned char)*p))
            p++;
        const char *aend = p;
        while (p < end && isspace((unsigned char)*p))
            p++;
        if (p >= end || *p != '=')
            return NULL;
        p++;
        while (p < end && isspace((unsigned char)*p))
            p++;
        if (p >= end || (*p != '"' && *p != '\''))
            return NULL;
        char quote = *p++;
        const char *v = p;
        while (p < end && *p != quote)
            p++;
        if (p >= end)
            return NULL;
        const char *local = a;
        for (const char *c = a; c < aend; c++)
            if (*c == ':')
                local = c + 1;
        if ((size_t)(aend - local) == n && memcmp(local, name, n) == 0)
            return xml_unescape(v, (size_t)(p - v));
        p++;
    }
    return NULL;
}

/* Micrometres per unit for OME / ImageJ length units; 0 when unknown. */
static double unit_um(const char *unit)
{
    if (!unit || !*unit)
        return 1;
    static const struct { const char *name; double um; } units[] = {
        {"\xC2\xB5m", 1}, {"um", 1}, {"micron", 1}, {"microns", 1}, {"\\u00B5m", 1}, {"\xCE\xBCm", 1},
        {"nm", 1e-3}, {"mm", 1e3}, {"cm", 1e4}, {"m", 1e6}, {"pixel", 0}};
    for (size_t i = 0; i < sizeof units / sizeof units[0]; i++)
        if (strcmp(unit, units[i].name) == 0)
            return units[i].um;
    return 0;
}

static int parse_positive(const char *text, const char *what, const char *path, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(text, &end);
    while (*end && isspace((unsigned char)*end))
        end++;
    if (errno || end == text || *end || !isfinite(v) || v < 0)
        return slfm_fail("%s: %s = '%s' is not a non-negative number", path, what, text);
    *out = v;
    return 0;
}

static int parse_int_attr(const char *tag, const char *end, const char *name, const char *path, long *out)
{
    char *v = tag_attr(tag, end, name);
    if (!v)
        return slfm_fail("%s: OME-XML Pixels has no %s", path, name);
    char *e;
    errno = 0;
    long x = strtol(v, &e, 10);
    bool ok = !errno && e != v && *e == '\0' && x >= 1;
    if (!ok)
        slfm_fail("%s: OME-XML Pixels %s = '%s' is not a positive integer", path, name, v);
    free(v);
    if (!ok)
        return -1;
    *out = x;
    return 0;
}

static int canonical_json(const char *text, const char *path, char **out)
{
    json_t *obj;
    if (slfm_json_parse_object(text, strlen(text), path, &obj) != 0)
        return -1;
    *out = slfm_json_dump(obj);
    json_decref(obj);
    return *out ? 0 : -1;
}

static int read_ome(const char *xml, const char *path, const slfm_tiff_info *info, slfm_volume *v,
                    bool *u16_scaled)
{
    const char *end;
    const char *img = find_tag(xml, "Image", &end);
    if (!img)
        return slfm_fail("%s: OME-XML without an Image", path);
    const char *end2;
    if (find_tag(end, "Image", &end2))
        return slfm_fail("%s: OME-XML with several Images (slfm reads single-image files)", path);
    const char *pix = find_tag(xml, "Pixels", &end);
    if (!pix)
        return slfm_fail("%s: OME-XML without Pixels", path);
    long sx, sy, sz, sc, st;
    if (parse_int_attr(pix, end, "SizeX", path, &sx) || parse_int_attr(pix, end, "SizeY", path, &sy) ||
        parse_int_attr(pix, end, "SizeZ", path, &sz) || parse_int_attr(pix, end, "SizeC", path, &sc) ||
        parse_int_attr(pix, end, "SizeT", path, &st))
        return -1;
    if (sc != 1 || st != 1)
        return slfm_fail("%s: OME image has %ld channels and %ld time points (slfm reads one of each: ZYX)", path,
                         sc, st);
    /* tifffile and Bio-Formats may store samples per pixel as C; we need one plane per page. */
    if (sx != info->width || sy != info->height || sz != info->pages)
        return slfm_fail("%s: OME-XML says %ldx%ldx%ld (ZxYxX) but the file has %d pages of %dx%d", path, sz, sy,
                         sx, info->pages, info->height, info->width);
    static const char *const size_attr[3] = {"PhysicalSizeX", "PhysicalSizeY", "PhysicalSizeZ"};
    static const char *const unit_attr[3] = {"PhysicalSizeXUnit", "PhysicalSizeYUnit", "PhysicalSizeZUnit"};
    for (int a = 0; a < 3; a++) {
        char *val = tag_attr(pix, end, size_attr[a]);
        if (!val)
            continue;
        char *unit = tag_attr(pix, end, unit_attr[a]);
        double x, f = unit_um(unit);
        int rc = parse_positive(val, size_attr[a], path, &x);
        if (rc == 0 && f == 0)
            rc = slfm_fail("%s: OME %s has an unsupported unit '%s'", path, unit_attr[a], unit);
        free(val);
        free(unit);
        if (rc)
            return -1;
        v->voxel_um[a] = x * f;
    }
    char *type = tag_attr(pix, end, "Type");
    bool is_u16 = type && strcmp(type, "uint16") == 0;
    free(type);
    /* slfm's MapAnnotation. */
    const char *p = xml;
    const char *ann;
    while ((ann = find_tag(p, "MapAnnotation", &end)) != NULL) {
        char *ns = tag_attr(ann, end, "Namespace");
        bool ours = ns && strcmp(ns, "slfm/reconstruction") == 0;
        free(ns);
        p = end;
        if (!ours)
            continue;
        const char *close = strstr(end, "MapAnnotation>");
        const char *m = end, *mend;
        double scale = 0, offset = 0;
        bool have_scale = false, have_offset = false;
        while ((m = find_tag(m, "M", &mend)) != NULL && (!close || m < close)) {
            char *key = tag_attr(m, mend, "K");
            const char *text = mend + 1;
            const char *stop = strchr(text, '<');
            char *value = stop ? xml_unescape(text, (size_t)(stop - text)) : NULL;
            int rc = 0;
            if (key && value && strcmp(key, "json") == 0 && !v->metadata_json)
                rc = canonical_json(value, path, &v->metadata_json);
            else if (key && value && strcmp(key, "uint16_scale") == 0)
                rc = parse_positive(value, "uint16_scale", path, &scale), have_scale = rc == 0;
            else if (key && value && strcmp(key, "uint16_offset") == 0) {
                char *e;
                offset = strtod(value, &e);
                have_offset = e != value && *e == '\0' && isfinite(offset);
                if (!have_offset)
                    rc = slfm_fail("%s: uint16_offset '%s' is not a number", path, value);
            }
            free(key);
            free(value);
            if (rc)
                return -1;
            m = mend;
        }
        if (is_u16 && have_scale && have_offset && scale > 0) {
            v->scale = scale;
            v->offset = offset;
            *u16_scaled = true;
        }
        break;
    }
    return 0;
}

/* ImageJ's description: key=value lines. */
static int read_imagej(const char *desc, const char *path, const slfm_tiff_info *info, slfm_volume *v,
                       bool *u16_scaled)
{
    double spacing = 0, c0 = 0, c1 = 0;
    long channels = 1, frames = 1, slices = 0;
    bool have_cf = false, have_c0 = false, have_c1 = false;
    char unit[64] = "";
    const char *line = desc;
    while (line && *line) {
        const char *nl = strchr(line, '\n');
        size_t len = nl ? (size_t)(nl - line) : strlen(line);
        const char *eq = memchr(line, '=', len);
        if (eq) {
            size_t klen = (size_t)(eq - line);
            char key[32];
            if (klen < sizeof key) {
                memcpy(key, line, klen);
                key[klen] = '\0';
                char *val = strndup(eq + 1, len - klen - 1);
                if (!val)
                    return slfm_fail("%s: out of memory", path);
                int rc = 0;
                if (strcmp(key, "spacing") == 0)
                    rc = parse_positive(val, "ImageJ spacing", path, &spacing);
                else if (strcmp(key, "unit") == 0)
                    snprintf(unit, sizeof unit, "%s", val);
                else if (strcmp(key, "channels") == 0)
                    channels = strtol(val, NULL, 10);
                else if (strcmp(key, "frames") == 0)
                    frames = strtol(val, NULL, 10);
                else if (strcmp(key, "slices") == 0)
                    slices = strtol(val, NULL, 10);
                else if (strcmp(key, "cf") == 0)
                    have_cf = strcmp(val, "0") == 0;
                else if (strcmp(key, "c0") == 0)
                    c0 = strtod(val, NULL), have_c0 = isfinite(c0);
                else if (strcmp(key, "c1") == 0)
                    c1 = strtod(val, NULL), have_c1 = isfinite(c1);
                else if (strcmp(key, "slfm") == 0 && !v->metadata_json)
                    rc = canonical_json(val, path, &v->metadata_json);
                free(val);
                if (rc)
                    return -1;
            }
        }
        line = nl ? nl + 1 : NULL;
    }
    if (channels > 1 || frames > 1)
        return slfm_fail("%s: ImageJ hyperstack with %ld channels and %ld frames (slfm reads one of each: ZYX)",
                         path, channels, frames);
    if (slices > 0 && slices != info->pages)
        return slfm_fail("%s: ImageJ says slices=%ld but the file has %d pages", path, slices, info->pages);
    double f = unit_um(unit);
    if (f > 0) {
        if (info->x_resolution > 0)
            v->voxel_um[0] = f / info->x_resolution;
        if (info->y_resolution > 0)
            v->voxel_um[1] = f / info->y_resolution;
        v->voxel_um[2] = spacing * f;
    }
    /* ImageJ applies a straight-line calibration (cf=0) to integer images only. */
    if (have_cf && have_c0 && have_c1 && c1 > 0 && info->sample_format != 3 /* IEEEFP */) {
        v->offset = c0;
        v->scale = c1;
        *u16_scaled = true;
    }
    return 0;
}

static int read_json_description(const char *desc, const char *path, slfm_volume *v)
{
    json_t *obj;
    if (slfm_json_parse_object(desc, strlen(desc), path, &obj) != 0) {
        /* Not ours after all: a free-text description. */
        slfm_error_clear();
        return 0;
    }
    json_t *vox = json_object_get(obj, "voxel_um");
    if (vox) {
        if (!json_is_array(vox) || json_array_size(vox) != 3) {
            json_decref(obj);
            return slfm_fail("%s: description field 'voxel_um': expected [x, y, z] in µm", path);
        }
        for (int a = 0; a < 3; a++) {
            json_t *e = json_array_get(vox, (size_t)a);
            if (!json_is_number(e) || !(json_number_value(e) >= 0) || !isfinite(json_number_value(e))) {
                json_decref(obj);
                return slfm_fail("%s: description field 'voxel_um'[%d]: expected a non-negative number", path, a);
            }
            v->voxel_um[a] = json_number_value(e);
        }
    }
    v->metadata_json = slfm_json_dump(obj);
    json_decref(obj);
    return v->metadata_json ? 0 : -1;
}

int slfm_volume_read(const char *path, size_t max_bytes, slfm_volume *out)
{
    memset(out, 0, sizeof *out);
    out->scale = 1;
    slfm_tiff_info info;
    float *data;
    if (slfm_tiff_read_f32(path, max_bytes, &data, &info) != 0)
        return -1;
    out->data = data;
    out->depth = info.pages;
    out->height = info.height;
    out->width = info.width;
    const char *desc = info.description ? info.description : "";
    while (isspace((unsigned char)*desc))
        desc++;
    bool scaled = false;
    int rc = 0;
    if (strncmp(desc, "<?xml", 5) == 0 || strncmp(desc, "<OME", 4) == 0 || strstr(desc, "<OME ") ||
        strstr(desc, ":OME ")) {
        out->kind = SLFM_VOLUME_FILE_OME;
        rc = read_ome(desc, path, &info, out, &scaled);
    } else if (strncmp(desc, "ImageJ=", 7) == 0) {
        out->kind = SLFM_VOLUME_FILE_IMAGEJ;
        rc = read_imagej(desc, path, &info, out, &scaled);
    } else {
        out->kind = SLFM_VOLUME_FILE_TIFF;
        if (desc[0] == '{')
            rc = read_json_description(desc, path, out);
        if (rc == 0 && out->voxel_um[0] == 0 && info.resolution_unit == 3 /* centimetre */) {
            if (info.x_resolution > 0)
                out->voxel_um[0] = 1e4 / info.x_resolution;
            if (info.y_resolution > 0)
                out->voxel_um[1] = 1e4 / info.y_resolution;
        }
    }
    const size_t n = (size_t)out->depth * out->height * out->width;
    if (rc == 0 && scaled) {
        out->scaled = true;
        const double s = out->scale, o = out->offset;
        for (size_t i = 0; i < n; i++)
            data[i] = (float)(o + s * data[i]);
    } else {
        out->scale = 1;
        out->offset = 0;
    }
    if (rc == 0) {
        long long bad = slfm_find_nonfinite(data, n);
        if (bad >= 0) {
            long long plane = (long long)out->height * out->width;
            rc = slfm_fail("%s: non-finite value %g at (z %lld, y %lld, x %lld)", path, (double)data[bad],
                           bad / plane, (bad % plane) / out->width, bad % out->width);
        }
    }
    slfm_tiff_info_free(&info);
    if (rc != 0)
        slfm_volume_free(out);
    return rc;
}

void slfm_volume_free(slfm_volume *v)
{
    free(v->data);
    free(v->metadata_json);
    v->data = NULL;
    v->metadata_json = NULL;
}
