/* Multi-page TIFF stacks: every page the same size, one sample per pixel.
 *
 * Written files are plain (or Big-) TIFF that tifffile and ImageJ read; page 0 carries a free-text
 * ImageDescription (slfm puts JSON metadata there, OME-XML for OME-TIFF). Writes are atomic.
 * Reading accepts uint8, uint16, int16, uint32, float32 and float64 pages and converts to float32.
 */
#ifndef SLFM_RECON_TIFF_IO_H
#define SLFM_RECON_TIFF_IO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

typedef enum {
    SLFM_PIXEL_F32 = 0,
    SLFM_PIXEL_U16 = 1,
} slfm_pixel_type;

typedef struct {
    int pages, height, width;
    int bits_per_sample;   /* as stored */
    int sample_format;     /* libtiff SAMPLEFORMAT_* as stored */
    bool bigtiff;
    char *description;     /* page 0 ImageDescription, malloc'd (may be NULL); free with slfm_tiff_info_free */
    /* Page 0's XResolution / YResolution (pixels per unit; 0 when absent) and ResolutionUnit
     * (libtiff RESUNIT_*: 1 none, 2 inch, 3 centimetre; 2 when absent, the TIFF default). */
    double x_resolution, y_resolution;
    int resolution_unit;
} slfm_tiff_info;

typedef struct {
    slfm_pixel_type type;
    bool bigtiff;            /* force BigTIFF; it is chosen anyway when the data exceed ~3.9 GB */
    const char *description; /* ImageDescription of page 0, or NULL */
    /* Optional per-page descriptions (NULL or an array of `pages` strings, entries may be NULL):
     * ImageJ and OME readers ignore them; slfm uses them for per-frame metadata. */
    const char *const *page_descriptions;
    /* Physical pixel size for the XResolution/YResolution tags (micrometres per pixel; 0 = none). */
    double pixel_um;
    /* false: the tags hold pixels per centimetre (ResolutionUnit 3). true: pixels per micrometre with
     * ResolutionUnit 1 (none), ImageJ's convention for a description that says unit=micron. */
    bool resolution_per_um;
    double pixel_um_y;       /* YResolution's pixel size when it differs from pixel_um; 0: pixel_um */
    /* Deflate (zlib) compression, fast level; libtiff, tifffile (no imagecodecs needed) and ImageJ read
     * it. Worth it for sparse data such as zero-padded PSF kernels. */
    bool deflate;
} slfm_tiff_write_options;

/* Writes `pages` pages of height x width samples (row-major, page after page) atomically.
 * data points to float (F32) or uint16_t (U16) values. */
int slfm_tiff_write(const char *path, const void *data, int pages, int height, int width,
                    const slfm_tiff_write_options *opt);

/* Streaming variant: page p's samples (height x width of opt->type) are produced by fill(ctx, p, buf)
 * just before the page is written, so a stack never has to be in memory at once. fill returns 0, or -1
 * with an slfm error to abort (the destination is then left untouched). */
typedef int (*slfm_tiff_page_fn)(void *ctx, int page, void *buf);
int slfm_tiff_write_stream(const char *path, int pages, int height, int width,
                           const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx);

/* Reads the header of every page (checks they agree) without reading pixels. */
int slfm_tiff_read_info(const char *path, slfm_tiff_info *info);
void slfm_tiff_info_free(slfm_tiff_info *info);

/* Reads every page converted to float32 into a malloc'd array [pages][height][width]; the caller frees
 * *data and calls slfm_tiff_info_free(info). Fails on truncated files, mixed page sizes, and on sizes
 * over max_bytes (of float output; 0 = 16 GiB). */
int slfm_tiff_read_f32(const char *path, size_t max_bytes, float **data, slfm_tiff_info *info);

/* Reads pages [first, first+count) only. */
int slfm_tiff_read_pages_f32(const char *path, int first, int count, float *out, const slfm_tiff_info *info);

#endif
