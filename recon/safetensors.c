#include "recon/safetensors.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <jansson.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

struct slfm_st_file {
    char *path;
    char *bytes;          /* the whole file */
    size_t len;
    size_t data_start;    /* 8 + header length */
    slfm_st_tensor *tensors;
    int count;
    json_t *metadata;     /* object or NULL */
};

static size_t dtype_size(const char *d)
{
    static const struct { const char *name; size_t size; } types[] = {
        {"F64", 8}, {"F32", 4}, {"F16", 2}, {"BF16", 2}, {"I64", 8}, {"I32", 4}, {"I16", 2},
        {"I8", 1}, {"U64", 8}, {"U32", 4}, {"U16", 2}, {"U8", 1}, {"BOOL", 1},
    };
    for (size_t i = 0; i < sizeof types / sizeof types[0]; i++)
        if (strcmp(types[i].name, d) == 0)
            return types[i].size;
    return 0;
}

static int cmp_begin(const void *a, const void *b)
{
    const slfm_st_tensor *x = *(const slfm_st_tensor *const *)a, *y = *(const slfm_st_tensor *const *)b;
    return x->begin < y->begin ? -1 : x->begin > y->begin;
}

static int parse_entry(slfm_st_file *f, const char *name, json_t *e, slfm_st_tensor *t, size_t data_len)
{
    memset(t, 0, sizeof *t);
    if (!json_is_object(e))
        return slfm_fail("%s: tensor '%s': entry is not an object", f->path, name);
    json_t *dt = json_object_get(e, "dtype"), *sh = json_object_get(e, "shape");
    json_t *off = json_object_get(e, "data_offsets");
    if (!json_is_string(dt) || !json_is_array(sh) || !json_is_array(off) || json_array_size(off) != 2)
        return slfm_fail("%s: tensor '%s': needs dtype (string), shape (array), data_offsets ([begin, end])",
                         f->path, name);
    const char *d = json_string_value(dt);
    size_t esize = dtype_size(d);
    if (esize == 0 || strlen(d) >= sizeof t->dtype)
        return slfm_fail("%s: tensor '%s': unknown dtype '%s'", f->path, name, d);
    strcpy(t->dtype, d);
    if (json_array_size(sh) > SLFM_ST_MAX_DIMS)
        return slfm_fail("%s: tensor '%s': %zu dimensions (at most %d)", f->path, name, json_array_size(sh),
                         SLFM_ST_MAX_DIMS);
    t->ndim = (int)json_array_size(sh);
    size_t count = 1;
    for (int i = 0; i < t->ndim; i++) {
        json_t *v = json_array_get(sh, (size_t)i);
        if (!json_is_integer(v) || json_integer_value(v) < 0)
            return slfm_fail("%s: tensor '%s': shape[%d] is not a non-negative integer", f->path, name, i);
        t->shape[i] = json_integer_value(v);
        if (t->shape[i] != 0 && count > SIZE_MAX / (size_t)t->shape[i])
            return slfm_fail("%s: tensor '%s': shape too large", f->path, name);
        count *= (size_t)t->shape[i];
    }
    t->count = count;
    json_t *b = json_array_get(off, 0), *en = json_array_get(off, 1);
    if (!json_is_integer(b) || !json_is_integer(en) || json_integer_value(b) < 0 ||
        json_integer_value(en) < json_integer_value(b))
        return slfm_fail("%s: tensor '%s': bad data_offsets", f->path, name);
    t->begin = (size_t)json_integer_value(b);
    t->end = (size_t)json_integer_value(en);
    if (t->end > data_len)
        return slfm_fail("%s: tensor '%s': data_offsets end %zu beyond the %zu data bytes (truncated file?)",
                         f->path, name, t->end, data_len);
    if (count > SIZE_MAX / esize || t->end - t->begin != count * esize)
        return slfm_fail("%s: tensor '%s': %zu bytes for %zu elements of %s", f->path, name, t->end - t->begin,
                         count, d);
    t->name = strdup(name);
    if (!t->name)
        return slfm_fail("%s: out of memory", f->path);
    return 0;
}

int slfm_st_open(const char *path, size_t max_bytes, slfm_st_file **out)
{
    *out = NULL;
    if (max_bytes == 0)
        max_bytes = (size_t)4 << 30;
    slfm_st_file *f = calloc(1, sizeof *f);
    if (!f || !(f->path = strdup(path))) {
        free(f);
        return slfm_fail("%s: out of memory", path);
    }
    if (slfm_read_file(path, max_bytes, &f->bytes, &f->len) != 0) {
        slfm_st_close(f);
        return -1;
    }
    if (f->len < 8) {
        slfm_fail("%s: %zu bytes, too short for a safetensors file", path, f->len);
        slfm_st_close(f);
        return -1;
    }
    uint64_t hlen = 0;
    for (int i = 7; i >= 0; i--)
        hlen = (hlen << 8) | (unsigned char)f->bytes[i];
    if (hlen > f->len - 8 || hlen > ((uint64_t)100 << 20)) {
        slfm_fail("%s: header length %llu does not fit the %zu-byte file (not a safetensors file?)", path,
                  (unsigned long long)hlen, f->len);
        slfm_st_close(f);
        return -1;
    }
    f->data_start = 8 + (size_t)hlen;
    json_error_t jerr;
    json_t *root = json_loadb(f->bytes + 8, (size_t)hlen, JSON_REJECT_DUPLICATES, &jerr);
    if (!root || !json_is_object(root)) {
        slfm_fail("%s: header: %s", path, root ? "not a JSON object" : jerr.text);
        json_decref(root);
        slfm_st_close(f);
        return -1;
    }
    size_t n = json_object_size(root);
    f->tensors = calloc(n ? n : 1, sizeof *f->tensors);
    if (!f->tensors) {
        json_decref(root);
        slfm_st_close(f);
        return slfm_fail("%s: out of memory", path);
    }
    const size_t data_len = f->len - f->data_start;
    const char *key;
    json_t *val;
    json_object_foreach(root, key, val) {
        if (strcmp(key, "__metadata__") == 0) {
            if (!json_is_object(val)) {
                slfm_fail("%s: __metadata__ is not an object", path);
                goto fail;
            }
            const char *mk;
            json_t *mv;
            json_object_foreach(val, mk, mv) {
                if (!json_is_string(mv)) {
                    slfm_fail("%s: __metadata__ '%s' is not a string", path, mk);
                    goto fail;
                }
            }
            f->metadata = json_incref(val);
            continue;
        }
        if (parse_entry(f, key, val, &f->tensors[f->count], data_len) != 0)
            goto fail;
        f->count++;
    }
    /* No two tensors may share bytes. */
    {
        const slfm_st_tensor **sorted = malloc(sizeof *sorted * (size_t)(f->count ? f->count : 1));
        if (!sorted) {
            slfm_fail("%s: out of memory", path);
            goto fail;
        }
        for (int i = 0; i < f->count; i++)
            sorted[i] = &f->tensors[i];
        qsort(sorted, (size_t)f->count, sizeof *sorted, cmp_begin);
        for (int i = 1; i < f->count; i++)
            if (sorted[i]->begin < sorted[i - 1]->end) {
                slfm_fail("%s: tensors '%s' and '%s' overlap", path, sorted[i - 1]->name, sorted[i]->name);
                free(sorted);
                goto fail;
            }
        free(sorted);
    }
    json_decref(root);
    *out = f;
    return 0;
fail:
    json_decref(root);
    slfm_st_close(f);
    return -1;
}

void slfm_st_close(slfm_st_file *f)
{
    if (!f)
        return;
    for (int i = 0; i < f->count; i++)
        free(f->tensors[i].name);
    free(f->tensors);
    json_decref(f->metadata);
    free(f->bytes);
    free(f->path);
    free(f);
}

int slfm_st_count(const slfm_st_file *f) { return f->count; }

const slfm_st_tensor *slfm_st_at(const slfm_st_file *f, int i)
{
    return i >= 0 && i < f->count ? &f->tensors[i] : NULL;
}

const slfm_st_tensor *slfm_st_find(const slfm_st_file *f, const char *name)
{
    for (int i = 0; i < f->count; i++)
        if (strcmp(f->tensors[i].name, name) == 0)
            return &f->tensors[i];
    return NULL;
}

const char *slfm_st_metadata(const slfm_st_file *f, const char *key)
{
    if (!f->metadata)
        return NULL;
    return json_string_value(json_object_get(f->metadata, key));
}

const void *slfm_st_data(const slfm_st_file *f, const slfm_st_tensor *t)
{
    return f->bytes + f->data_start + t->begin;
}

static float half_to_float(uint16_t h)
{
    const int sign = h >> 15, exp = (h >> 10) & 31, mant = h & 1023;
    float v;
    if (exp == 0)
        v = ldexpf((float)mant, -24);
    else if (exp == 31)
        v = mant ? NAN : INFINITY;
    else
        v = ldexpf((float)(mant | 1024), exp - 25);
    return sign ? -v : v;
}

static void shape_text(const int64_t *s, int n, char *buf, size_t cap)
{
    size_t used = 0;
    buf[0] = 0;
    used += (size_t)snprintf(buf, cap, "[");
    for (int i = 0; i < n && used < cap; i++)
        used += (size_t)snprintf(buf + used, cap - used, "%s%lld", i ? ", " : "", (long long)s[i]);
    if (used < cap)
        snprintf(buf + used, cap - used, "]");
}

int slfm_st_read_f32(const slfm_st_file *f, const char *name, const int64_t *shape, int ndim, float *out)
{
    const slfm_st_tensor *t = slfm_st_find(f, name);
    if (!t)
        return slfm_fail("%s: no tensor '%s'", f->path, name);
    if (ndim > 0) {
        int same = t->ndim == ndim;
        for (int i = 0; same && i < ndim; i++)
            same = t->shape[i] == shape[i];
        if (!same) {
            char want[160], got[160];
            shape_text(shape, ndim, want, sizeof want);
            shape_text(t->shape, t->ndim, got, sizeof got);
            return slfm_fail("%s: tensor '%s' has shape %s, expected %s", f->path, name, got, want);
        }
    }
    const unsigned char *src = slfm_st_data(f, t);
    for (size_t i = 0; i < t->count; i++) {
        if (strcmp(t->dtype, "F32") == 0) {
            uint32_t u = (uint32_t)src[4 * i] | (uint32_t)src[4 * i + 1] << 8 | (uint32_t)src[4 * i + 2] << 16 |
                         (uint32_t)src[4 * i + 3] << 24;
            memcpy(&out[i], &u, 4);
        } else if (strcmp(t->dtype, "F64") == 0) {
            uint64_t u = 0;
            for (int b = 7; b >= 0; b--)
                u = (u << 8) | src[8 * i + (size_t)b];
            double d;
            memcpy(&d, &u, 8);
            out[i] = (float)d;
        } else if (strcmp(t->dtype, "F16") == 0) {
            out[i] = half_to_float((uint16_t)(src[2 * i] | src[2 * i + 1] << 8));
        } else if (strcmp(t->dtype, "BF16") == 0) {
            uint32_t u = (uint32_t)(src[2 * i] | src[2 * i + 1] << 8) << 16;
            memcpy(&out[i], &u, 4);
        } else {
            return slfm_fail("%s: tensor '%s' has dtype %s, not a floating-point type", f->path, name, t->dtype);
        }
    }
    return 0;
}

/* Writer. */
typedef struct {
    char *name;
    int ndim;
    int64_t shape[SLFM_ST_MAX_DIMS];
    size_t count;
    float *data;
} writer_entry;

struct slfm_st_writer {
    writer_entry *entries;
    int count, cap;
    json_t *metadata;
};

slfm_st_writer *slfm_st_writer_new(void)
{
    slfm_st_writer *w = calloc(1, sizeof *w);
    if (w && !(w->metadata = json_object())) {
        free(w);
        w = NULL;
    }
    if (!w)
        slfm_fail("safetensors writer: out of memory");
    return w;
}

void slfm_st_writer_free(slfm_st_writer *w)
{
    if (!w)
        return;
    for (int i = 0; i < w->count; i++) {
        free(w->entries[i].name);
        free(w->entries[i].data);
    }
    free(w->entries);
    json_decref(w->metadata);
    free(w);
}

int slfm_st_writer_add_f32(slfm_st_writer *w, const char *name, const int64_t *shape, int ndim, const float *data)
{
    if (ndim < 0 || ndim > SLFM_ST_MAX_DIMS)
        return slfm_fail("safetensors: tensor '%s': %d dimensions", name, ndim);
    if (strcmp(name, "__metadata__") == 0 || !*name)
        return slfm_fail("safetensors: '%s' is not a valid tensor name", name);
    for (int i = 0; i < w->count; i++)
        if (strcmp(w->entries[i].name, name) == 0)
            return slfm_fail("safetensors: tensor '%s' added twice", name);
    if (w->count == w->cap) {
        int cap = w->cap ? 2 * w->cap : 16;
        writer_entry *e = realloc(w->entries, sizeof *e * (size_t)cap);
        if (!e)
            return slfm_fail("safetensors: out of memory");
        w->entries = e;
        w->cap = cap;
    }
    writer_entry *e = &w->entries[w->count];
    memset(e, 0, sizeof *e);
    e->ndim = ndim;
    e->count = 1;
    for (int i = 0; i < ndim; i++) {
        if (shape[i] < 0)
            return slfm_fail("safetensors: tensor '%s': negative dimension", name);
        e->shape[i] = shape[i];
        e->count *= (size_t)shape[i];
    }
    e->name = strdup(name);
    e->data = malloc(sizeof(float) * (e->count ? e->count : 1));
    if (!e->name || !e->data) {
        free(e->name);
        free(e->data);
        return slfm_fail("safetensors: out of memory for tensor '%s'", name);
    }
    memcpy(e->data, data, sizeof(float) * e->count);
    w->count++;
    return 0;
}

int slfm_st_writer_set_metadata(slfm_st_writer *w, const char *key, const char *value)
{
    if (json_object_set_new(w->metadata, key, json_string(value)) != 0)
        return slfm_fail("safetensors: metadata '%s': not valid UTF-8 or out of memory", key);
    return 0;
}

int slfm_st_writer_write(const slfm_st_writer *w, const char *path)
{
    json_t *root = json_object();
    if (!root)
        return slfm_fail("%s: out of memory", path);
    if (json_object_size(w->metadata) > 0)
        json_object_set(root, "__metadata__", w->metadata);
    size_t offset = 0;
    for (int i = 0; i < w->count; i++) {
        const writer_entry *e = &w->entries[i];
        json_t *shape = json_array();
        for (int d = 0; d < e->ndim; d++)
            json_array_append_new(shape, json_integer(e->shape[d]));
        const size_t bytes = e->count * 4;
        json_t *entry = json_pack("{s:s, s:o, s:[I, I]}", "dtype", "F32", "shape", shape, "data_offsets",
                                  (json_int_t)offset, (json_int_t)(offset + bytes));
        if (!entry || json_object_set_new(root, e->name, entry) != 0) {
            json_decref(root);
            return slfm_fail("%s: out of memory building the header", path);
        }
        offset += bytes;
    }
    char *header = json_dumps(root, JSON_COMPACT | JSON_PRESERVE_ORDER);
    json_decref(root);
    if (!header)
        return slfm_fail("%s: out of memory building the header", path);
    size_t hlen = strlen(header);
    const size_t padded = (hlen + 7) / 8 * 8;
    const size_t total = 8 + padded + offset;
    unsigned char *buf = malloc(total);
    if (!buf) {
        free(header);
        return slfm_fail("%s: out of memory (%zu bytes)", path, total);
    }
    for (int b = 0; b < 8; b++)
        buf[b] = (unsigned char)((uint64_t)padded >> (8 * b));
    memcpy(buf + 8, header, hlen);
    memset(buf + 8 + hlen, ' ', padded - hlen);
    free(header);
    unsigned char *p = buf + 8 + padded;
    for (int i = 0; i < w->count; i++) {
        const writer_entry *e = &w->entries[i];
        for (size_t k = 0; k < e->count; k++) {
            uint32_t u;
            memcpy(&u, &e->data[k], 4);
            p[0] = (unsigned char)u;
            p[1] = (unsigned char)(u >> 8);
            p[2] = (unsigned char)(u >> 16);
            p[3] = (unsigned char)(u >> 24);
            p += 4;
        }
    }
    int rc = slfm_write_file_atomic(path, buf, total);
    free(buf);
    return rc;
}
