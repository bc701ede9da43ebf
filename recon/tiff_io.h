/* Multi-page TIFF stacks, one sample per pixel: stacks whose pages share one size (slfm_tiff_write,
 * slfm_tiff_read_f32, ...) and stacks whose pages have their own sizes (slfm_tiff_write_pages,
 * slfm_tiff_read_layout, slfm_tiff_read_each_f32; e.g. PSF kernels whose side grows with depth).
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
     * it. Worth it for sparse data such as PSF kernels (mostly zeros outside each view's light). */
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

/* Reads pages [first, first+count) only (one seek to page first, then along the directory chain). */
int slfm_tiff_read_pages_f32(const char *path, int first, int count, float *out, const slfm_tiff_info *info);

/* ---- pages of their own sizes ---- */

/* Writes pages[p] of heights[p] x widths[p] samples, produced by fill(ctx, p, buf) into a buffer of that
 * size (opt->type samples), atomically; page 0 carries opt->description. */
int slfm_tiff_write_pages(const char *path, int pages, const int *heights, const int *widths,
                          const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx);

typedef struct {
    int height, width;
    int bits_per_sample, sample_format; /* as stored (libtiff SAMPLEFORMAT_*) */
    uint64_t dir_offset;                /* file offset of the page's directory */
} slfm_tiff_page_info;

typedef struct {
    int pages;
    slfm_tiff_page_info *page; /* [pages] */
    bool bigtiff;
    char *description;         /* page 0's ImageDescription or NULL */
} slfm_tiff_layout;

/* Walks the directory chain once and records every page's size, pixel type and directory offset (no
 * pixels are read). Fails on an unreadable chain or an unsupported page. Free with slfm_tiff_layout_free. */
int slfm_tiff_read_layout(const char *path, slfm_tiff_layout *layout);
void slfm_tiff_layout_free(slfm_tiff_layout *layout);

/* Receives page `page` converted to float32 (height x width, row-major, in a buffer owned by the reader
 * and valid during the call). Returns 0, or -1 with an slfm error to stop the reading. */
typedef int (*slfm_tiff_page_sink)(void *ctx, int page, const float *data, int height, int width);

/* Optionally names where page `page` (height x width floats) is decoded, so that it lands in its final
 * place without a copy; NULL: a buffer of the reader's. */
typedef float *(*slfm_tiff_page_dest)(void *ctx, int page, int height, int width);

/* Reads every page of a layout from slfm_tiff_read_layout(path), decoding it into dest(ctx, ...) (dest may
 * be NULL) and handing it to sink once (data then points to that destination). The pages
 * are split into contiguous runs (balanced by pixel count) over up to `threads` threads (0: the OpenMP
 * default); each thread opens its own handle, jumps to its run's first directory by its offset and
 * follows the chain from there, so no page is reached by a walk from the file's start. sink is called
 * concurrently for different pages (each thread's pages in file order) and must be thread-safe across
 * pages. Errors (truncated data, a page that differs from the layout, a sink failure) are one line
 * naming the file and the page; the first one wins. */
int slfm_tiff_read_each_f32(const char *path, const slfm_tiff_layout *layout, int threads, slfm_tiff_page_dest dest,
                            slfm_tiff_page_sink sink, void *ctx);

#endif
