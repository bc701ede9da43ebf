/* Volume downloads: OME-TIFF, raw float32 with a JSON header, and NumPy .npy, streamed straight from
 * the volume's memory (the encoders lay out a header; the pixel bytes follow unchanged), so a download
 * costs no copy of the volume and holds only a reference to it.
 *
 * Layouts (all little-endian, float32, C order [z][y][x]):
 *  - ome-tiff: classic TIFF; page 0's ImageDescription is OME-XML (Pixels DimensionOrder XYZCT,
 *    SizeZ = nz, PhysicalSize{X,Y,Z} in µm, the volume's JSON description in a MapAnnotation); one
 *    uncompressed strip per page. Volumes over ~4 GiB are refused (classic TIFF offsets).
 *  - raw: "SLFMRAW1", a uint32 header length L, L bytes of JSON (http_volume_describe plus dtype,
 *    shape, byte_order, padded with spaces so the data start at a multiple of 64), the data.
 *  - npy: NPY 1.0, descr '<f4', shape (nz, ny, nx). */
#ifndef SLFM_DAEMON_HTTP_VOLUME_H
#define SLFM_DAEMON_HTTP_VOLUME_H

#include "daemon/api.h"

#include <stddef.h>
#include <stdint.h>
#include <sys/types.h>

typedef enum {
    HTTP_VOLUME_OME_TIFF = 0,
    HTTP_VOLUME_RAW,
    HTTP_VOLUME_NPY,
} http_volume_format;

int http_volume_format_parse(const char *name, http_volume_format *out);   /* NULL -> ome-tiff */
const char *http_volume_content_type(http_volume_format f);
const char *http_volume_extension(http_volume_format f);

/* The index entry: {"id", "mode", "shape": [nz,ny,nx], "voxel_um": [z,y,x], "created", "latency_ms",
 * "metadata": {...}} (new reference). */
json_t *http_volume_describe(const slfmd_volume *v);

typedef struct http_volume_stream http_volume_stream;

/* Builds the header for v in format f and takes a reference to v. NULL with *err filled on failure. */
http_volume_stream *http_volume_stream_new(slfmd_volume *v, http_volume_format f, const char *version,
                                           slfmd_api_error *err);
uint64_t http_volume_stream_size(const http_volume_stream *s);
/* Copies bytes [pos, pos+max) of the encoded file; returns the count (MHD content-reader shape). */
ssize_t http_volume_stream_read(void *stream, uint64_t pos, char *buf, size_t max);
void http_volume_stream_free(void *stream);

/* The OME-XML for v (malloc'd, NUL-terminated), exposed for tests. */
char *http_volume_ome_xml(const slfmd_volume *v, const char *version);

#endif
