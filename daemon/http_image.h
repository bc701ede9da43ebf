/* Preview images: maximum-intensity projections of a volume, camera-frame previews, percentile
 * contrast to 8 bits, and PNG encoding into memory (libpng). */
#ifndef SLFM_DAEMON_HTTP_IMAGE_H
#define SLFM_DAEMON_HTTP_IMAGE_H

#include "daemon/api.h"

#include <stddef.h>
#include <stdint.h>

typedef enum {
    HTTP_AXIS_XY = 0,   /* max over z: image [ny][nx] */
    HTTP_AXIS_XZ,       /* max over y: image [nz][nx] (rows are z) */
    HTTP_AXIS_YZ,       /* max over x: image [nz][ny] (rows are z) */
} http_axis;

int http_axis_parse(const char *name, http_axis *out);   /* NULL -> xy */

/* The p-th percentile (0..100) of n values, exact when n <= 65536, otherwise estimated from an evenly
 * strided sample of 65536 values (numpy's "linear" definition). n > 0. */
double http_percentile(const float *values, size_t n, double p);
/* Both percentiles from one sort. */
void http_percentile_pair(const float *values, size_t n, double p_lo, double p_hi, double *lo, double *hi);

/* All three projections in one pass over the volume (each malloc'd; NULL on failure, all freed). */
int http_mip_all(const slfmd_volume *v, float *out[3], int h[3], int w[3]);

/* Maps [lo, hi] linearly to 0..255 (clamped); lo == hi gives 0. */
void http_to_u8(const float *values, size_t n, double lo, double hi, uint8_t *out);

/* PNG of an 8- or 16-bit grayscale image (16-bit samples in host order) into a malloc'd buffer. */
int http_png_encode(const void *pixels, int h, int w, int bit_depth, uint8_t **png, size_t *len);

/* The camera frame binned down (by max) so that neither side exceeds max_side (>= 16), as float. */
float *http_frame_preview(const slfmd_frame *f, int max_side, int *h, int *w);

#endif
