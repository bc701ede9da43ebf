/* The reader for POST /reconstruct uploads: a TIFF (classic or BigTIFF, either byte order) of
 * uncompressed, single-sample, stripped pages, all the same size: uint8/int8, uint16/int16,
 * uint32/int32, float32 or float64. Written for hostile input: every offset and count is
 * bounds-checked against the buffer, page and pixel counts are capped before anything is allocated,
 * IFD loops are detected, and NaN/Inf pixels are rejected. Fuzzed (tests/fuzz/fuzz_tiff_upload.c). */
#ifndef SLFM_DAEMON_HTTP_UPLOAD_H
#define SLFM_DAEMON_HTTP_UPLOAD_H

#include "daemon/api.h"

#include <stddef.h>
#include <stdint.h>

#define HTTP_TIFF_MAX_PAGES 1024

/* Decodes buf[0, len) into out (kind AUTO; data and metadata owned by out afterwards, free with
 * slfmd_stack_free). max_values caps pages*height*width. Errors: kind INVALID, code "bad_tiff" or
 * "unsupported_tiff", message naming the page and tag. */
int http_tiff_decode(const uint8_t *buf, size_t len, size_t max_values, slfmd_stack *out,
                     slfmd_api_error *err);

#endif
