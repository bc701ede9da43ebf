/* safetensors files (the Hugging Face tensor container PyTorch users exchange weights in).
 *
 * Layout: an 8-byte little-endian header length N, N bytes of JSON
 *     {"<name>": {"dtype": "F32", "shape": [..], "data_offsets": [begin, end]}, ...,
 *      "__metadata__": {"<key>": "<string>", ...}}
 * then the tensor bytes (little-endian, row-major), offsets relative to the end of the header.
 *
 * The reader loads the whole file, checks every entry (known dtype, shape product x element size =
 * byte range, ranges inside the data and not overlapping) and converts F32/F64/F16/BF16 to float32 on
 * request. The writer stores float32 tensors in the order added and writes atomically; its header is
 * padded with spaces to a multiple of 8 bytes, as the reference implementation does.
 */
#ifndef SLFM_RECON_SAFETENSORS_H
#define SLFM_RECON_SAFETENSORS_H

#include <stddef.h>
#include <stdint.h>

enum { SLFM_ST_MAX_DIMS = 8 };

typedef struct {
    char *name;
    char dtype[8];                   /* "F32", "F64", "F16", "BF16", "I64", ... as stored */
    int ndim;
    int64_t shape[SLFM_ST_MAX_DIMS];
    size_t count;                    /* product of the shape */
    size_t begin, end;               /* byte range in the data section */
} slfm_st_tensor;

typedef struct slfm_st_file slfm_st_file;

/* Loads and validates path (at most max_bytes; 0 = 4 GiB). Errors name the file and the entry. */
int slfm_st_open(const char *path, size_t max_bytes, slfm_st_file **out);
void slfm_st_close(slfm_st_file *f);

int slfm_st_count(const slfm_st_file *f);
const slfm_st_tensor *slfm_st_at(const slfm_st_file *f, int i);
/* NULL when absent. */
const slfm_st_tensor *slfm_st_find(const slfm_st_file *f, const char *name);
/* A __metadata__ string, or NULL. Valid while f is open. */
const char *slfm_st_metadata(const slfm_st_file *f, const char *key);

/* Converts tensor `name` to float32 into out[count]. If ndim > 0 the stored shape must equal
 * shape[0..ndim); the error names the tensor and both shapes. */
int slfm_st_read_f32(const slfm_st_file *f, const char *name, const int64_t *shape, int ndim, float *out);

/* Raw bytes of a tensor (dtype as stored). */
const void *slfm_st_data(const slfm_st_file *f, const slfm_st_tensor *t);

/* Writer. Tensors and metadata are copied when added. */
typedef struct slfm_st_writer slfm_st_writer;

slfm_st_writer *slfm_st_writer_new(void);
void slfm_st_writer_free(slfm_st_writer *w);
int slfm_st_writer_add_f32(slfm_st_writer *w, const char *name, const int64_t *shape, int ndim, const float *data);
int slfm_st_writer_set_metadata(slfm_st_writer *w, const char *key, const char *value);
/* Writes atomically (recon/fileio.h). */
int slfm_st_writer_write(const slfm_st_writer *w, const char *path);

#endif
