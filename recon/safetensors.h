/* safetensors files: an 8-byte little-endian header length N, N bytes of JSON
 *   {"name": {"dtype": "F32", "shape": [..], "data_offsets": [begin, end]}, ...,
 *    "__metadata__": {"key": "string value", ...}}
 * (trailing spaces allowed), then the byte buffer the offsets index (relative to its start).
 *
 * The parser trusts nothing: the header must fit the file and SLFM_SAFETENSORS_MAX_HEADER, be a JSON object
 * without duplicate keys, every tensor entry must have exactly those three fields with a known dtype,
 * non-negative integer dims whose product times the dtype size equals end - begin (no overflow), offsets
 * inside the buffer, no two tensors overlapping, and the tensors must cover the buffer without holes
 * (as the format requires). Metadata values must be strings. Errors name the source and the field.
 */
#ifndef SLFM_RECON_SAFETENSORS_H
#define SLFM_RECON_SAFETENSORS_H

#include <stddef.h>
#include <stdint.h>

enum { SLFM_SAFETENSORS_MAX_DIMS = 8 };
#define SLFM_SAFETENSORS_MAX_HEADER ((uint64_t)16 << 20)

typedef struct {
    char *name;
    char dtype[8];          /* "F32", "F16", "BF16", "F64", "I64", "I32", "I16", "I8", "U8", "BOOL" */
    int ndim;
    int64_t shape[SLFM_SAFETENSORS_MAX_DIMS];
    size_t begin, end;      /* byte offsets into data */
} slfm_st_tensor;

typedef struct {
    size_t ntensors;
    slfm_st_tensor *tensors;    /* sorted by begin */
    size_t nmeta;
    char **meta_keys, **meta_values;
    const uint8_t *data;        /* the byte buffer (points into the parsed bytes) */
    size_t data_len;
    uint8_t *owned;             /* the file contents when loaded from a path */
} slfm_safetensors;

/* Parses bytes [0, len) (not copied: out->data points into them). `source` names them in errors.
 * On failure *out is left empty (nothing to free). */
int slfm_safetensors_parse(const uint8_t *bytes, size_t len, const char *source, slfm_safetensors *out);

/* Reads and parses a file (at most max_bytes; 0 = 4 GiB). */
int slfm_safetensors_load(const char *path, size_t max_bytes, slfm_safetensors *out);

void slfm_safetensors_free(slfm_safetensors *st);

const slfm_st_tensor *slfm_safetensors_find(const slfm_safetensors *st, const char *name);
/* NULL if absent. */
const char *slfm_safetensors_meta(const slfm_safetensors *st, const char *key);

/* Copies a float32 tensor out, little-endian on any host. */
void slfm_safetensors_read_f32(const slfm_safetensors *st, const slfm_st_tensor *t, float *out);

/* Writing: float32 tensors only (what slfm produces), metadata as string pairs. Atomic. */
typedef struct {
    const char *name;
    int ndim;
    int64_t shape[SLFM_SAFETENSORS_MAX_DIMS];
    const float *data;
} slfm_st_entry;

int slfm_safetensors_write_f32(const char *path, const slfm_st_entry *entries, size_t n,
                               const char *const *meta_keys, const char *const *meta_values, size_t nmeta);

#endif
