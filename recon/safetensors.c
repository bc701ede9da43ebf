#include "recon/safetensors.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static const struct {
    const char *name;
    size_t size;
} dtypes[] = {
    {"F64", 8}, {"F32", 4}, {"F16", 2}, {"BF16", 2}, {"I64", 8}, {"I32", 4}, {"I16", 2},
    {"I8", 1},  {"U64", 8}, {"U32", 4}, {"U16", 2},  {"U8", 1},  {"BOOL", 1},
};

static size_t dtype_size(const char *name)
{
    for (size_t i = 0; i < sizeof dtypes / sizeof dtypes[0]; i++)
        if (strcmp(dtypes[i].name, name) == 0)
            return dtypes[i].size;
    return 0;
}

void slfm_safetensors_free(slfm_safetensors *st)
{
    for (size_t i = 0; i < st->ntensors; i++)
        free(st->tensors[i].name);
    free(st->tensors);
    for (size_t i = 0; i < st->nmeta; i++) {
        free(st->meta_keys[i]);
        free(st->meta_values[i]);
    }
    free(st->meta_keys);
    free(st->meta_values);
    free(st->owned);
    memset(st, 0, sizeof *st);
}

static int cmp_begin(const void *a, const void *b)
{
    const slfm_st_tensor *x = a, *y = b;
    if (x->begin != y->begin)
        return x->begin < y->begin ? -1 : 1;
    return x->end < y->end ? -1 : x->end > y->end;
}

/* Reads a JSON integer in [0, max] into *out. */
static int json_uint(const json_t *v, uint64_t max, uint64_t *out)
{
    if (!json_is_integer(v))
        return -1;
    json_int_t i = json_integer_value(v);
    if (i < 0 || (uint64_t)i > max)
        return -1;
    *out = (uint64_t)i;
    return 0;
}

static int parse_tensor(const char *source, const char *name, json_t *e, size_t data_len, slfm_st_tensor *t)
{
    if (!json_is_object(e))
        return slfm_fail("%s: tensor '%s': expected an object", source, name);
    const char *k;
    json_t *v;
    json_object_foreach(e, k, v) {
        if (strcmp(k, "dtype") != 0 && strcmp(k, "shape") != 0 && strcmp(k, "data_offsets") != 0)
            return slfm_fail("%s: tensor '%s': unknown field '%s'", source, name, k);
    }
    json_t *dt = json_object_get(e, "dtype"), *sh = json_object_get(e, "shape"),
           *off = json_object_get(e, "data_offsets");
    if (!json_is_string(dt))
        return slfm_fail("%s: tensor '%s': field 'dtype' missing or not a string", source, name);
    const size_t esize = dtype_size(json_string_value(dt));
    if (!esize)
        return slfm_fail("%s: tensor '%s': unknown dtype '%.16s'", source, name, json_string_value(dt));
    snprintf(t->dtype, sizeof t->dtype, "%s", json_string_value(dt));
    if (!json_is_array(sh))
        return slfm_fail("%s: tensor '%s': field 'shape' missing or not an array", source, name);
    if (json_array_size(sh) > SLFM_SAFETENSORS_MAX_DIMS)
        return slfm_fail("%s: tensor '%s': %zu dimensions (at most %d)", source, name, json_array_size(sh),
                         SLFM_SAFETENSORS_MAX_DIMS);
    t->ndim = (int)json_array_size(sh);
    uint64_t count = 1;
    for (int i = 0; i < t->ndim; i++) {
        uint64_t dim;
        if (json_uint(json_array_get(sh, (size_t)i), (uint64_t)1 << 40, &dim) != 0)
            return slfm_fail("%s: tensor '%s': shape[%d] is not an integer in [0, 2^40]", source, name, i);
        t->shape[i] = (int64_t)dim;
        if (dim && count > (UINT64_MAX / 8) / dim)
            return slfm_fail("%s: tensor '%s': element count overflows", source, name);
        count *= dim;
    }
    if (!json_is_array(off) || json_array_size(off) != 2)
        return slfm_fail("%s: tensor '%s': field 'data_offsets' must be [begin, end]", source, name);
    uint64_t b, en;
    if (json_uint(json_array_get(off, 0), UINT64_MAX / 2, &b) != 0 ||
        json_uint(json_array_get(off, 1), UINT64_MAX / 2, &en) != 0)
        return slfm_fail("%s: tensor '%s': data_offsets must be non-negative integers", source, name);
    if (en < b)
        return slfm_fail("%s: tensor '%s': data_offsets [%llu, %llu] end before begin", source, name,
                         (unsigned long long)b, (unsigned long long)en);
    if (en > data_len)
        return slfm_fail("%s: tensor '%s': data_offsets [%llu, %llu] beyond the %zu-byte buffer (truncated file?)",
                         source, name, (unsigned long long)b, (unsigned long long)en, data_len);
    if (count * esize != en - b)
        return slfm_fail("%s: tensor '%s': shape needs %llu bytes of %s but data_offsets span %llu", source, name,
                         (unsigned long long)(count * esize), t->dtype, (unsigned long long)(en - b));
    t->begin = (size_t)b;
    t->end = (size_t)en;
    t->name = strdup(name);
    if (!t->name)
        return slfm_fail("%s: out of memory", source);
    return 0;
}

int slfm_safetensors_parse(const uint8_t *bytes, size_t len, const char *source, slfm_safetensors *out)
{
    memset(out, 0, sizeof *out);
    if (len < 8)
        return slfm_fail("%s: %zu bytes: too short for a safetensors header", source, len);
    uint64_t n = 0;
    for (int i = 7; i >= 0; i--)
        n = (n << 8) | bytes[i];
    if (n > SLFM_SAFETENSORS_MAX_HEADER)
        return slfm_fail("%s: header of %llu bytes is too large (at most %llu)", source, (unsigned long long)n,
                         (unsigned long long)SLFM_SAFETENSORS_MAX_HEADER);
    if (n > len - 8)
        return slfm_fail("%s: header of %llu bytes runs past the end of the %zu-byte file (truncated?)", source,
                         (unsigned long long)n, len);
    if (n < 2 || bytes[8] != '{')
        return slfm_fail("%s: header does not start with a JSON object", source);
    json_error_t err;
    json_t *root = json_loadb((const char *)bytes + 8, (size_t)n, JSON_REJECT_DUPLICATES | JSON_DISABLE_EOF_CHECK,
                              &err);
    if (!root)
        return slfm_fail("%s: header is not valid JSON (column %d: %s)", source, err.column, err.text);
    /* Only spaces may follow the object inside the header. */
    for (size_t i = err.position; i < (size_t)n; i++)
        if (bytes[8 + i] != ' ') {
            json_decref(root);
            return slfm_fail("%s: header has trailing bytes after its JSON object", source);
        }
    if (!json_is_object(root)) {
        json_decref(root);
        return slfm_fail("%s: header is not a JSON object", source);
    }
    slfm_safetensors st;
    memset(&st, 0, sizeof st);
    st.data = bytes + 8 + n;
    st.data_len = len - 8 - (size_t)n;
    const size_t nkeys = json_object_size(root);
    st.tensors = calloc(nkeys ? nkeys : 1, sizeof *st.tensors);
    if (!st.tensors) {
        json_decref(root);
        return slfm_fail("%s: out of memory", source);
    }
    const char *key;
    json_t *val;
    int rc = 0;
    json_object_foreach(root, key, val) {
        if (strcmp(key, "__metadata__") == 0) {
            if (!json_is_object(val)) {
                rc = slfm_fail("%s: __metadata__ must be an object of strings", source);
                break;
            }
            const size_t m = json_object_size(val);
            st.meta_keys = calloc(m ? m : 1, sizeof(char *));
            st.meta_values = calloc(m ? m : 1, sizeof(char *));
            if (!st.meta_keys || !st.meta_values) {
                rc = slfm_fail("%s: out of memory", source);
                break;
            }
            const char *mk;
            json_t *mv;
            json_object_foreach(val, mk, mv) {
                if (!json_is_string(mv)) {
                    rc = slfm_fail("%s: __metadata__ field '%s' must be a string", source, mk);
                    break;
                }
                st.meta_keys[st.nmeta] = strdup(mk);
                st.meta_values[st.nmeta] = strdup(json_string_value(mv));
                st.nmeta++;
                if (!st.meta_keys[st.nmeta - 1] || !st.meta_values[st.nmeta - 1]) {
                    rc = slfm_fail("%s: out of memory", source);
                    break;
                }
            }
            if (rc)
                break;
            continue;
        }
        if (parse_tensor(source, key, val, st.data_len, &st.tensors[st.ntensors]) != 0) {
            rc = -1;
            break;
        }
        st.ntensors++;
    }
    json_decref(root);
    if (rc == 0 && st.ntensors > 1)
        qsort(st.tensors, st.ntensors, sizeof *st.tensors, cmp_begin);
    /* Contiguous cover of the buffer: each tensor starts where the previous ended. */
    size_t pos = 0;
    for (size_t i = 0; rc == 0 && i < st.ntensors; i++) {
        const slfm_st_tensor *t = &st.tensors[i];
        if (t->begin < pos)
            rc = slfm_fail("%s: tensor '%s' [%zu, %zu) overlaps tensor '%s'", source, t->name, t->begin, t->end,
                           st.tensors[i - 1].name);
        else if (t->begin > pos)
            rc = slfm_fail("%s: hole in the data buffer at bytes [%zu, %zu) before tensor '%s'", source, pos,
                           t->begin, t->name);
        pos = t->end;
    }
    if (rc == 0 && pos != st.data_len)
        rc = slfm_fail("%s: %zu bytes after the last tensor are not indexed", source, st.data_len - pos);
    if (rc != 0) {
        slfm_safetensors_free(&st);
        return -1;
    }
    *out = st;
    return 0;
}

int slfm_safetensors_load(const char *path, size_t max_bytes, slfm_safetensors *out)
{
    memset(out, 0, sizeof *out);
    char *buf;
    size_t len;
    if (slfm_read_file(path, max_bytes ? max_bytes : ((size_t)4 << 30), &buf, &len) != 0)
        return -1;
    if (slfm_safetensors_parse((const uint8_t *)buf, len, path, out) != 0) {
        free(buf);
        return -1;
    }
    out->owned = (uint8_t *)buf;
    return 0;
}

const slfm_st_tensor *slfm_safetensors_find(const slfm_safetensors *st, const char *name)
{
    for (size_t i = 0; i < st->ntensors; i++)
        if (strcmp(st->tensors[i].name, name) == 0)
            return &st->tensors[i];
    return NULL;
}

const char *slfm_safetensors_meta(const slfm_safetensors *st, const char *key)
{
    for (size_t i = 0; i < st->nmeta; i++)
        if (strcmp(st->meta_keys[i], key) == 0)
            return st->meta_values[i];
    return NULL;
}

void slfm_safetensors_read_f32(const slfm_safetensors *st, const slfm_st_tensor *t, float *out)
{
    const uint8_t *p = st->data + t->begin;
    const size_t n = (t->end - t->begin) / 4;
    for (size_t i = 0; i < n; i++) {
        uint32_t u = (uint32_t)p[4 * i] | (uint32_t)p[4 * i + 1] << 8 | (uint32_t)p[4 * i + 2] << 16 |
                     (uint32_t)p[4 * i + 3] << 24;
        memcpy(&out[i], &u, 4);
    }
}

int slfm_safetensors_write_f32(const char *path, const slfm_st_entry *entries, size_t n,
                               const char *const *meta_keys, const char *const *meta_values, size_t nmeta)
{
    json_t *root = json_object();
    size_t offset = 0;
    int rc = 0;
    if (!root)
        return slfm_fail("%s: out of memory", path);
    if (nmeta) {
        json_t *m = json_object();
        for (size_t i = 0; i < nmeta; i++)
            json_object_set_new(m, meta_keys[i], json_string(meta_values[i]));
        json_object_set_new(root, "__metadata__", m);
    }
    for (size_t i = 0; i < n && rc == 0; i++) {
        json_t *e = json_object(), *shape = json_array();
        size_t count = 1;
        for (int k = 0; k < entries[i].ndim; k++) {
            json_array_append_new(shape, json_integer(entries[i].shape[k]));
            count *= (size_t)entries[i].shape[k];
        }
        json_object_set_new(e, "dtype", json_string("F32"));
        json_object_set_new(e, "shape", shape);
        json_t *off = json_array();
        json_array_append_new(off, json_integer((json_int_t)offset));
        json_array_append_new(off, json_integer((json_int_t)(offset + 4 * count)));
        json_object_set_new(e, "data_offsets", off);
        if (json_object_set_new(root, entries[i].name, e) != 0)
            rc = slfm_fail("%s: cannot add tensor '%s'", path, entries[i].name);
        offset += 4 * count;
    }
    char *text = rc == 0 ? json_dumps(root, JSON_COMPACT | JSON_SORT_KEYS) : NULL;
    json_decref(root);
    if (rc != 0)
        return -1;
    if (!text)
        return slfm_fail("%s: cannot serialise the header", path);
    /* Pad the header with spaces so the buffer starts 8-byte aligned. */
    const size_t hlen = (strlen(text) + 7) / 8 * 8;
    const size_t total = 8 + hlen + offset;
    uint8_t *buf = malloc(total);
    if (!buf) {
        free(text);
        return slfm_fail("%s: out of memory for %zu bytes", path, total);
    }
    for (int i = 0; i < 8; i++)
        buf[i] = (uint8_t)((uint64_t)hlen >> (8 * i));
    memset(buf + 8, ' ', hlen);
    memcpy(buf + 8, text, strlen(text));
    free(text);
    uint8_t *p = buf + 8 + hlen;
    for (size_t i = 0; i < n; i++) {
        size_t count = 1;
        for (int k = 0; k < entries[i].ndim; k++)
            count *= (size_t)entries[i].shape[k];
        for (size_t j = 0; j < count; j++) {
            uint32_t u;
            memcpy(&u, &entries[i].data[j], 4);
            for (int b = 0; b < 4; b++)
                *p++ = (uint8_t)(u >> (8 * b));
        }
    }
    rc = slfm_write_file_atomic(path, buf, total);
    free(buf);
    return rc;
}
