/* TIFF stacks through libtiff (recon/tiff_io.h). Pages are read strip by strip (whole strips let libtiff's
 * deflate codec use libdeflate); stacks of pages of their own sizes are read on several handles, each
 * entering the directory chain once by offset; deflated pages are compressed on all threads. */
#include "recon/tiff_io.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <errno.h>
#include <math.h>
#include <omp.h>
#include <pthread.h>
#include <stdatomic.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include <libdeflate.h>
#include <tiffio.h>

/* libtiff reports problems through global handlers. Ours record them as the calling thread's slfm
 * error (the handler runs on the thread that called libtiff) and drop warnings about private tags. */
static void tiff_error_handler(const char *module, const char *fmt, va_list ap)
{
    char msg[512];
    vsnprintf(msg, sizeof msg, fmt, ap);
    slfm_fail("%s%s%s", module ? module : "", module ? ": " : "", msg);
}

static void tiff_warning_handler(const char *module, const char *fmt, va_list ap)
{
    (void)module;
    (void)fmt;
    (void)ap;
}

static pthread_once_t handlers_once = PTHREAD_ONCE_INIT;

static void install_handlers(void)
{
    TIFFSetErrorHandler(tiff_error_handler);
    TIFFSetWarningHandler(tiff_warning_handler);
}

static void ensure_handlers(void) { pthread_once(&handlers_once, install_handlers); }

static uint32_t strip_rows(int w, int h, int bytes)
{
    uint32_t rows = (uint32_t)(65536 / ((size_t)w * bytes));
    if (rows < 1)
        rows = 1;
    if (rows > (uint32_t)h)
        rows = (uint32_t)h;
    return rows;
}

static void set_page_tags(TIFF *tif, int p, int pages, int h, int w, const slfm_tiff_write_options *opt)
{
    const int bytes = opt->type == SLFM_PIXEL_F32 ? 4 : 2;
    TIFFSetField(tif, TIFFTAG_IMAGEWIDTH, (uint32_t)w);
    TIFFSetField(tif, TIFFTAG_IMAGELENGTH, (uint32_t)h);
    TIFFSetField(tif, TIFFTAG_SAMPLESPERPIXEL, 1);
    TIFFSetField(tif, TIFFTAG_BITSPERSAMPLE, bytes * 8);
    TIFFSetField(tif, TIFFTAG_SAMPLEFORMAT, opt->type == SLFM_PIXEL_F32 ? SAMPLEFORMAT_IEEEFP : SAMPLEFORMAT_UINT);
    TIFFSetField(tif, TIFFTAG_PHOTOMETRIC, PHOTOMETRIC_MINISBLACK);
    TIFFSetField(tif, TIFFTAG_PLANARCONFIG, PLANARCONFIG_CONTIG);
    TIFFSetField(tif, TIFFTAG_COMPRESSION, opt->deflate ? COMPRESSION_ADOBE_DEFLATE : COMPRESSION_NONE);
    TIFFSetField(tif, TIFFTAG_ROWSPERSTRIP, strip_rows(w, h, bytes));
    if (pages > 1) {
        TIFFSetField(tif, TIFFTAG_SUBFILETYPE, FILETYPE_PAGE);
        TIFFSetField(tif, TIFFTAG_PAGENUMBER, (uint16_t)(p < 65535 ? p : 65535),
                     (uint16_t)(pages < 65535 ? pages : 65535));
    }
    if (opt->pixel_um > 0) {
        /* Resolution in pixels per centimetre, or per micrometre with no unit (ImageJ). */
        const double per = opt->resolution_per_um ? 1.0 : 1e4;
        const double py = opt->pixel_um_y > 0 ? opt->pixel_um_y : opt->pixel_um;
        TIFFSetField(tif, TIFFTAG_XRESOLUTION, (float)(per / opt->pixel_um));
        TIFFSetField(tif, TIFFTAG_YRESOLUTION, (float)(per / py));
        TIFFSetField(tif, TIFFTAG_RESOLUTIONUNIT, opt->resolution_per_um ? RESUNIT_NONE : RESUNIT_CENTIMETER);
    }
    const char *desc = NULL;
    if (p == 0 && opt->description)
        desc = opt->description; /* page 0 has room for one description: the file-level one wins */
    else if (opt->page_descriptions && opt->page_descriptions[p])
        desc = opt->page_descriptions[p];
    if (desc)
        TIFFSetField(tif, TIFFTAG_IMAGEDESCRIPTION, desc);
}

/* Deflated pages are produced in batches: the caller's fill runs page by page (it need not be
 * thread-safe), the batch's strips are compressed on all threads (libdeflate, zlib format at level 1,
 * what libtiff's own codec writes), and written in order as raw strips. */
enum { BATCH_BYTES = 32 << 20, BATCH_PAGES = 1024 };

typedef struct {
    size_t raw_at, raw_len, comp_at, comp_cap, comp_len;
} strip_job;

typedef struct {
    int nthreads;
    struct libdeflate_compressor **comp; /* [nthreads] */
    unsigned char *raw, *out;
    size_t raw_cap, out_cap;
    strip_job *jobs;
    size_t jobs_cap;
} deflate_batch;

static void batch_free(deflate_batch *b)
{
    if (b->comp)
        for (int i = 0; i < b->nthreads; i++)
            if (b->comp[i])
                libdeflate_free_compressor(b->comp[i]);
    free(b->comp);
    free(b->raw);
    free(b->out);
    free(b->jobs);
    memset(b, 0, sizeof *b);
}

static int batch_init(deflate_batch *b, size_t largest_page)
{
    memset(b, 0, sizeof *b);
    b->nthreads = omp_get_max_threads();
    b->comp = calloc((size_t)b->nthreads, sizeof *b->comp);
    b->raw_cap = largest_page > BATCH_BYTES ? largest_page : BATCH_BYTES;
    b->raw = malloc(b->raw_cap);
    if (!b->comp || !b->raw)
        return -1;
    for (int i = 0; i < b->nthreads; i++)
        if (!(b->comp[i] = libdeflate_alloc_compressor(1)))
            return -1;
    return 0;
}

static int write_deflated(TIFF *tif, const char *path, int pages, const int *heights, const int *widths, int height,
                          int width, const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx,
                          deflate_batch *b)
{
    const int bytes = opt->type == SLFM_PIXEL_F32 ? 4 : 2;
    for (int p0 = 0; p0 < pages;) {
        /* Fill a batch of whole pages. */
        size_t used = 0, njobs = 0;
        int p1 = p0;
        while (p1 < pages && p1 - p0 < BATCH_PAGES) {
            const int h = heights ? heights[p1] : height, w = widths ? widths[p1] : width;
            const size_t pb = (size_t)h * w * bytes;
            if (p1 > p0 && used + pb > b->raw_cap)
                break;
            if (fill(ctx, p1, b->raw + used) != 0)
                return slfm_error_prefix("%s: page %d", path, p1);
            const uint32_t rps = strip_rows(w, h, bytes);
            const size_t nstrips = ((size_t)h + rps - 1) / rps;
            if (njobs + nstrips > b->jobs_cap) {
                size_t cap = 2 * (njobs + nstrips);
                strip_job *j = realloc(b->jobs, sizeof *j * cap);
                if (!j)
                    return slfm_fail("%s: out of memory", path);
                b->jobs = j;
                b->jobs_cap = cap;
            }
            for (size_t s = 0; s < nstrips; s++) {
                const size_t rows = (s + 1) * rps > (size_t)h ? (size_t)h - s * rps : rps;
                b->jobs[njobs++] = (strip_job){used + s * rps * (size_t)w * bytes, rows * (size_t)w * bytes, 0, 0, 0};
            }
            used += pb;
            p1++;
        }
        size_t out_need = 0;
        for (size_t j = 0; j < njobs; j++) {
            b->jobs[j].comp_at = out_need;
            b->jobs[j].comp_cap = libdeflate_zlib_compress_bound(b->comp[0], b->jobs[j].raw_len);
            out_need += b->jobs[j].comp_cap;
        }
        if (out_need > b->out_cap) {
            free(b->out);
            b->out = malloc(out_need);
            b->out_cap = b->out ? out_need : 0;
            if (!b->out)
                return slfm_fail("%s: out of memory for %zu compressed bytes", path, out_need);
        }
        atomic_int failed = 0;
#pragma omp parallel for schedule(dynamic, 4) num_threads(b->nthreads)
        for (size_t j = 0; j < njobs; j++) {
            strip_job *sj = &b->jobs[j];
            sj->comp_len = libdeflate_zlib_compress(b->comp[omp_get_thread_num()], b->raw + sj->raw_at, sj->raw_len,
                                                    b->out + sj->comp_at, sj->comp_cap);
            if (sj->comp_len == 0)
                atomic_store(&failed, 1);
        }
        if (atomic_load(&failed))
            return slfm_fail("%s: deflate failed", path);
        size_t j = 0;
        for (int p = p0; p < p1; p++) {
            const int h = heights ? heights[p] : height, w = widths ? widths[p] : width;
            set_page_tags(tif, p, pages, h, w, opt);
            const uint32_t rps = strip_rows(w, h, bytes), nstrips = ((uint32_t)h + rps - 1) / rps;
            for (uint32_t s = 0; s < nstrips; s++, j++)
                if (TIFFWriteRawStrip(tif, s, b->out + b->jobs[j].comp_at, (tmsize_t)b->jobs[j].comp_len) < 0)
                    return slfm_error_prefix("%s: write page %d", path, p);
            if (!TIFFWriteDirectory(tif))
                return slfm_error_prefix("%s: write directory of page %d", path, p);
        }
        p0 = p1;
    }
    return 0;
}

static int write_plain(TIFF *tif, const char *path, int pages, const int *heights, const int *widths, int height,
                       int width, const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx,
                       unsigned char *page)
{
    const int bytes = opt->type == SLFM_PIXEL_F32 ? 4 : 2;
    for (int p = 0; p < pages; p++) {
        const int h = heights ? heights[p] : height, w = widths ? widths[p] : width;
        if (fill(ctx, p, page) != 0)
            return slfm_error_prefix("%s: page %d", path, p);
        set_page_tags(tif, p, pages, h, w, opt);
        const uint32_t rows_per_strip = strip_rows(w, h, bytes);
        for (uint32_t row = 0; row < (uint32_t)h; row += rows_per_strip) {
            uint32_t n = rows_per_strip;
            if (row + n > (uint32_t)h)
                n = (uint32_t)h - row;
            tmsize_t len = (tmsize_t)((size_t)n * w * bytes);
            if (TIFFWriteEncodedStrip(tif, row / rows_per_strip, page + (size_t)row * w * bytes, len) < 0)
                return slfm_error_prefix("%s: write page %d", path, p);
        }
        if (!TIFFWriteDirectory(tif))
            return slfm_error_prefix("%s: write directory of page %d", path, p);
    }
    return 0;
}

/* Writes pages of heights[p] x widths[p] (or all height x width when heights is NULL). */
static int write_impl(const char *path, int pages, const int *heights, const int *widths, int height, int width,
                      const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx)
{
    ensure_handlers();
    if (pages < 1)
        return slfm_fail("%s: cannot write an empty stack (%d pages)", path, pages);
    const int bytes = opt->type == SLFM_PIXEL_F32 ? 4 : 2;
    size_t total = 0, largest = 0;
    for (int p = 0; p < pages; p++) {
        const int h = heights ? heights[p] : height, w = widths ? widths[p] : width;
        if (h < 1 || w < 1 || h > 1 << 20 || w > 1 << 20)
            return slfm_fail("%s: cannot write page %d of %d x %d", path, p, h, w);
        const size_t b = (size_t)h * w * bytes;
        total += b;
        if (b > largest)
            largest = b;
    }
    const bool big = opt->bigtiff || total > (size_t)3900 * 1024 * 1024;
    unsigned char *page = NULL;
    deflate_batch batch = {0};
    if (opt->deflate ? batch_init(&batch, largest) != 0 : !(page = malloc(largest))) {
        batch_free(&batch);
        return slfm_fail("%s: out of memory for pages of up to %zu bytes", path, largest);
    }
    char tmp[4096];
    if (slfm_atomic_temp_path(path, tmp, sizeof tmp) != 0) {
        free(page);
        batch_free(&batch);
        return -1;
    }
    slfm_error_clear();
    TIFF *tif = TIFFOpen(tmp, big ? "w8" : "w");
    if (!tif) {
        free(page);
        batch_free(&batch);
        return slfm_error_prefix("%s: cannot create", path);
    }
    errno = 0;
    int rc = opt->deflate ? write_deflated(tif, path, pages, heights, widths, height, width, opt, fill, ctx, &batch)
                          : write_plain(tif, path, pages, heights, widths, height, width, opt, fill, ctx, page);
    /* libtiff's messages do not say why a write failed, and closing after a failure reports more errors
     * that would replace the one naming the file and page: keep it, with the system's reason. */
    char why[1024] = "";
    const int err = errno;
    const bool io_reason = err == EFBIG || err == ENOSPC || err == EIO || err == EDQUOT;
    if (rc != 0)
        snprintf(why, sizeof why, "%s%s%s", slfm_error(), io_reason ? ": " : "", io_reason ? strerror(err) : "");
    free(page);
    batch_free(&batch);
    TIFFClose(tif);
    if (rc != 0) {
        slfm_atomic_abort(tmp);
        return slfm_fail("%s", why);
    }
    /* A full disk can surface only at close; re-open to be sure the file is complete. */
    slfm_tiff_layout check;
    if (slfm_tiff_read_layout(tmp, &check) != 0) {
        slfm_atomic_abort(tmp);
        return slfm_error_prefix("%s: verification after writing", path);
    }
    const int found = check.pages;
    int bad = -1;
    for (int p = 0; found == pages && bad < 0 && p < pages; p++)
        if (check.page[p].height != (heights ? heights[p] : height) || check.page[p].width != (widths ? widths[p] : width))
            bad = p;
    slfm_tiff_layout_free(&check);
    if (found != pages) {
        slfm_atomic_abort(tmp);
        return slfm_fail("%s: verification after writing found %d of %d pages", path, found, pages);
    }
    if (bad >= 0) {
        slfm_atomic_abort(tmp);
        return slfm_fail("%s: verification after writing found page %d of the wrong size", path, bad);
    }
    return slfm_atomic_commit(tmp, path);
}

int slfm_tiff_write_stream(const char *path, int pages, int height, int width,
                           const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx)
{
    if (pages < 1 || height < 1 || width < 1)
        return slfm_fail("%s: cannot write an empty stack (%d x %d x %d)", path, pages, height, width);
    return write_impl(path, pages, NULL, NULL, height, width, opt, fill, ctx);
}

int slfm_tiff_write_pages(const char *path, int pages, const int *heights, const int *widths,
                          const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx)
{
    if (pages < 1 || !heights || !widths)
        return slfm_fail("%s: cannot write an empty stack (%d pages)", path, pages);
    return write_impl(path, pages, heights, widths, 0, 0, opt, fill, ctx);
}

typedef struct {
    const unsigned char *data;
    size_t page_bytes;
} array_pages;

static int copy_page(void *ctx, int page, void *buf)
{
    const array_pages *a = ctx;
    memcpy(buf, a->data + a->page_bytes * page, a->page_bytes);
    return 0;
}

int slfm_tiff_write(const char *path, const void *data, int pages, int height, int width,
                    const slfm_tiff_write_options *opt)
{
    array_pages a = {data, (size_t)height * width * (opt->type == SLFM_PIXEL_F32 ? 4 : 2)};
    return slfm_tiff_write_stream(path, pages, height, width, opt, copy_page, &a);
}

void slfm_tiff_info_free(slfm_tiff_info *info)
{
    free(info->description);
    info->description = NULL;
}

/* The current directory's size and pixel type, checked to be something slfm reads. */
static int page_header(TIFF *tif, const char *path, int page, slfm_tiff_page_info *pi)
{
    uint32_t w = 0, h = 0;
    uint16_t bps = 0, spp = 1, fmt = SAMPLEFORMAT_UINT;
    if (!TIFFGetField(tif, TIFFTAG_IMAGEWIDTH, &w) || !TIFFGetField(tif, TIFFTAG_IMAGELENGTH, &h))
        return slfm_fail("%s: page %d has no image size", path, page);
    TIFFGetFieldDefaulted(tif, TIFFTAG_BITSPERSAMPLE, &bps);
    TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLESPERPIXEL, &spp);
    TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLEFORMAT, &fmt);
    if (spp != 1)
        return slfm_fail("%s: page %d has %u samples per pixel (need 1: greyscale)", path, page, spp);
    bool ok = (fmt == SAMPLEFORMAT_UINT && (bps == 8 || bps == 16 || bps == 32)) ||
              (fmt == SAMPLEFORMAT_INT && bps == 16) ||
              (fmt == SAMPLEFORMAT_IEEEFP && (bps == 32 || bps == 64));
    if (!ok)
        return slfm_fail("%s: page %d has an unsupported pixel type (%u bits, format %u)", path, page, bps,
                         fmt);
    if (w == 0 || h == 0 || w > 1u << 20 || h > 1u << 20)
        return slfm_fail("%s: page %d has an invalid size %ux%u", path, page, w, h);
    if (TIFFIsTiled(tif))
        return slfm_fail("%s: page %d is tiled (slfm reads strip-organised pages)", path, page);
    pi->width = (int)w;
    pi->height = (int)h;
    pi->bits_per_sample = bps;
    pi->sample_format = fmt;
    pi->dir_offset = TIFFCurrentDirOffset(tif);
    return 0;
}

static void read_file_fields(TIFF *tif, char **description, bool *bigtiff)
{
    *bigtiff = TIFFIsBigTIFF(tif) != 0;
    char *desc = NULL;
    if (TIFFGetField(tif, TIFFTAG_IMAGEDESCRIPTION, &desc) && desc)
        *description = strdup(desc);
}

static int read_page_header(TIFF *tif, const char *path, int page, slfm_tiff_info *info)
{
    slfm_tiff_page_info pi;
    if (page_header(tif, path, page, &pi) != 0)
        return -1;
    if (page == 0) {
        info->width = pi.width;
        info->height = pi.height;
        info->bits_per_sample = pi.bits_per_sample;
        info->sample_format = pi.sample_format;
        read_file_fields(tif, &info->description, &info->bigtiff);
        float xres = 0, yres = 0;
        uint16_t unit = RESUNIT_INCH;
        if (TIFFGetField(tif, TIFFTAG_XRESOLUTION, &xres) && isfinite(xres) && xres > 0)
            info->x_resolution = xres;
        if (TIFFGetField(tif, TIFFTAG_YRESOLUTION, &yres) && isfinite(yres) && yres > 0)
            info->y_resolution = yres;
        TIFFGetFieldDefaulted(tif, TIFFTAG_RESOLUTIONUNIT, &unit);
        info->resolution_unit = unit;
    } else if (pi.width != info->width || pi.height != info->height) {
        return slfm_fail("%s: page %d is %dx%d but page 0 is %dx%d", path, page, pi.height, pi.width, info->height,
                         info->width);
    } else if (pi.bits_per_sample != info->bits_per_sample || pi.sample_format != info->sample_format) {
        return slfm_fail("%s: page %d has a different pixel type from page 0", path, page);
    }
    return 0;
}

static TIFF *open_for_read_mode(const char *path, const char *mode)
{
    ensure_handlers();
    slfm_error_clear();
    TIFF *tif = TIFFOpen(path, mode);
    if (!tif) {
        if (slfm_error()[0] == '\0')
            slfm_fail("cannot open");
        slfm_error_prefix("%s", path);
    }
    return tif;
}

static TIFF *open_for_read(const char *path) { return open_for_read_mode(path, "r"); }

int slfm_tiff_read_info(const char *path, slfm_tiff_info *info)
{
    memset(info, 0, sizeof *info);
    TIFF *tif = open_for_read(path);
    if (!tif)
        return -1;
    int page = 0;
    do {
        if (read_page_header(tif, path, page, info) != 0) {
            TIFFClose(tif);
            slfm_tiff_info_free(info);
            return -1;
        }
        page++;
    } while (TIFFReadDirectory(tif));
    info->pages = page;
    TIFFClose(tif);
    return 0;
}

static void convert_row(const void *src, float *dst, int n, int bps, int fmt)
{
    if (fmt == SAMPLEFORMAT_IEEEFP && bps == 32) {
        memcpy(dst, src, (size_t)n * sizeof(float));
    } else if (fmt == SAMPLEFORMAT_IEEEFP) {
        const double *s = src;
        for (int i = 0; i < n; i++)
            dst[i] = (float)s[i];
    } else if (bps == 8) {
        const uint8_t *s = src;
        for (int i = 0; i < n; i++)
            dst[i] = s[i];
    } else if (bps == 16 && fmt == SAMPLEFORMAT_INT) {
        const int16_t *s = src;
        for (int i = 0; i < n; i++)
            dst[i] = s[i];
    } else if (bps == 16) {
        const uint16_t *s = src;
        for (int i = 0; i < n; i++)
            dst[i] = s[i];
    } else {
        const uint32_t *s = src;
        for (int i = 0; i < n; i++)
            dst[i] = (float)s[i];
    }
}

/* A growable byte buffer for decoded strips of non-float32 pages. */
typedef struct {
    unsigned char *p;
    size_t cap;
} scratch_buf;

/* Decodes the current directory (a page described by pi) into out [height][width] as float32, strip by
 * strip: whole strips let libtiff's deflate codec use libdeflate, and float32 strips land in out directly. */
static int decode_page(TIFF *tif, const char *path, int page, const slfm_tiff_page_info *pi, float *out,
                       scratch_buf *scratch)
{
    uint32_t rps = 0;
    TIFFGetFieldDefaulted(tif, TIFFTAG_ROWSPERSTRIP, &rps);
    if (rps == 0 || rps > (uint32_t)pi->height)
        rps = (uint32_t)pi->height;
    const size_t row_bytes = (size_t)pi->width * (pi->bits_per_sample / 8);
    const uint32_t strips = TIFFNumberOfStrips(tif);
    if (strips != ((uint32_t)pi->height + rps - 1) / rps)
        return slfm_fail("%s: page %d has %u strips for %d rows of %u", path, page, strips, pi->height, rps);
    const bool direct = pi->sample_format == SAMPLEFORMAT_IEEEFP && pi->bits_per_sample == 32;
    if (!direct && scratch->cap < rps * row_bytes) {
        unsigned char *p = realloc(scratch->p, rps * row_bytes);
        if (!p)
            return slfm_fail("%s: out of memory", path);
        scratch->p = p;
        scratch->cap = rps * row_bytes;
    }
    for (uint32_t s = 0; s < strips; s++) {
        const uint32_t row0 = s * rps, rows = row0 + rps > (uint32_t)pi->height ? (uint32_t)pi->height - row0 : rps;
        const tmsize_t want = (tmsize_t)(rows * row_bytes);
        void *dst = direct ? (void *)(out + (size_t)row0 * pi->width) : (void *)scratch->p;
        slfm_error_clear();
        if (TIFFReadEncodedStrip(tif, s, dst, want) != want) {
            if (slfm_error()[0] == '\0')
                slfm_fail("read error");
            return slfm_error_prefix("%s: page %d rows %u..%u (file truncated?)", path, page, row0, row0 + rows - 1);
        }
        if (!direct)
            for (uint32_t y = 0; y < rows; y++)
                convert_row(scratch->p + y * row_bytes, out + (size_t)(row0 + y) * pi->width, pi->width,
                            pi->bits_per_sample, pi->sample_format);
    }
    return 0;
}

int slfm_tiff_read_pages_f32(const char *path, int first, int count, float *out, const slfm_tiff_info *info)
{
    if (first < 0 || count < 0 || first + count > info->pages)
        return slfm_fail("%s: pages [%d, %d) outside the file's %d pages", path, first, first + count,
                         info->pages);
    TIFF *tif = open_for_read(path);
    if (!tif)
        return -1;
    int rc = -1;
    scratch_buf scratch = {0};
    for (int p = 0; p < count; p++) {
        /* Seek once, then walk the directory chain: TIFFSetDirectory per page would be quadratic. */
        int moved = p == 0 ? (first == 0 || TIFFSetDirectory(tif, (tdir_t)first)) : TIFFReadDirectory(tif);
        if (!moved) {
            slfm_error_prefix("%s: page %d", path, first + p);
            goto out;
        }
        slfm_tiff_page_info pi;
        if (page_header(tif, path, first + p, &pi) != 0)
            goto out;
        if (pi.width != info->width || pi.height != info->height || pi.bits_per_sample != info->bits_per_sample ||
            pi.sample_format != info->sample_format) {
            slfm_fail("%s: page %d changed size or type while reading", path, first + p);
            goto out;
        }
        if (decode_page(tif, path, first + p, &pi, out + (size_t)p * info->height * info->width, &scratch) != 0)
            goto out;
    }
    rc = 0;
out:
    free(scratch.p);
    TIFFClose(tif);
    return rc;
}

void slfm_tiff_layout_free(slfm_tiff_layout *layout)
{
    free(layout->page);
    free(layout->description);
    layout->page = NULL;
    layout->description = NULL;
}

int slfm_tiff_read_layout(const char *path, slfm_tiff_layout *layout)
{
    memset(layout, 0, sizeof *layout);
    TIFF *tif = open_for_read(path);
    if (!tif)
        return -1;
    int cap = 0;
    read_file_fields(tif, &layout->description, &layout->bigtiff);
    for (;;) {
        if (layout->pages == cap) {
            cap = cap ? 2 * cap : 64;
            slfm_tiff_page_info *p = cap <= (1 << 26) ? realloc(layout->page, sizeof *p * (size_t)cap) : NULL;
            if (!p) {
                slfm_fail("%s: out of memory for the page list", path);
                goto fail;
            }
            layout->page = p;
        }
        if (page_header(tif, path, layout->pages, &layout->page[layout->pages]) != 0)
            goto fail;
        layout->pages++;
        if (TIFFLastDirectory(tif))
            break;
        /* There is a next directory: failing to read it is an error, not the end of the file. */
        slfm_error_clear();
        if (!TIFFReadDirectory(tif)) {
            if (slfm_error()[0] == '\0')
                slfm_fail("cannot read its directory");
            slfm_error_prefix("%s: page %d (file truncated?)", path, layout->pages);
            goto fail;
        }
    }
    TIFFClose(tif);
    return 0;
fail:
    TIFFClose(tif);
    slfm_tiff_layout_free(layout);
    layout->pages = 0;
    return -1;
}

/* Reads pages [first, last) of a layout on one handle: one jump by directory offset, then the chain. */
static int read_run(const char *path, const slfm_tiff_layout *layout, int first, int last, slfm_tiff_page_dest dest,
                    slfm_tiff_page_sink sink, void *ctx)
{
    float *buf = NULL;
    size_t buf_cap = 0;
    /* Without memory mapping, uncompressed strips are read() straight into the destination: one copy
     * from the page cache, no page faults on the mapped file. */
    TIFF *tif = open_for_read_mode(path, "rm");
    if (!tif) {
        free(buf);
        return -1;
    }
    int rc = -1;
    scratch_buf scratch = {0};
    for (int p = first; p < last; p++) {
        const slfm_tiff_page_info *want = &layout->page[p];
        slfm_error_clear();
        int moved = p > first                              ? TIFFReadDirectory(tif)
                    : TIFFCurrentDirOffset(tif) == want->dir_offset ? 1
                                                                    : TIFFSetSubDirectory(tif, want->dir_offset);
        if (!moved) {
            if (slfm_error()[0] == '\0')
                slfm_fail("cannot read its directory");
            slfm_error_prefix("%s: page %d", path, p);
            goto out;
        }
        slfm_tiff_page_info pi;
        if (page_header(tif, path, p, &pi) != 0)
            goto out;
        if (pi.dir_offset != want->dir_offset || pi.width != want->width || pi.height != want->height ||
            pi.bits_per_sample != want->bits_per_sample || pi.sample_format != want->sample_format) {
            slfm_fail("%s: page %d differs from the file's layout (changed while reading?)", path, p);
            goto out;
        }
        float *to = dest ? dest(ctx, p, pi.height, pi.width) : NULL;
        const size_t n = (size_t)pi.height * pi.width;
        if (!to && n > buf_cap) {
            free(buf);
            buf = malloc(sizeof *buf * n);
            buf_cap = buf ? n : 0;
            if (!buf) {
                slfm_fail("%s: out of memory for page %d (%zu values)", path, p, n);
                goto out;
            }
        }
        if (!to)
            to = buf;
        if (decode_page(tif, path, p, &pi, to, &scratch) != 0)
            goto out;
        if (sink(ctx, p, to, pi.height, pi.width) != 0) {
            slfm_error_prefix("%s: page %d", path, p);
            goto out;
        }
    }
    rc = 0;
out:
    free(scratch.p);
    free(buf);
    TIFFClose(tif);
    return rc;
}

int slfm_tiff_read_each_f32(const char *path, const slfm_tiff_layout *layout, int threads, slfm_tiff_page_dest dest,
                            slfm_tiff_page_sink sink, void *ctx)
{
    if (layout->pages < 1)
        return slfm_fail("%s: no pages to read", path);
    int nt = threads > 0 ? threads : omp_get_max_threads();
    if (nt > layout->pages)
        nt = layout->pages;
    if (nt < 1)
        nt = 1;
    /* Contiguous runs of about equal pixel counts: run t starts at the first page whose cumulative
     * pixel count reaches t / nt of the total. */
    int *start = malloc(sizeof *start * (size_t)(nt + 1));
    if (!start)
        return slfm_fail("%s: out of memory", path);
    double total = 0;
    for (int p = 0; p < layout->pages; p++)
        total += (double)layout->page[p].height * layout->page[p].width;
    double cum = 0;
    int t = 1;
    start[0] = 0;
    for (int p = 0; p < layout->pages && t < nt; p++) {
        while (t < nt && cum >= total * t / nt)
            start[t++] = p;
        cum += (double)layout->page[p].height * layout->page[p].width;
    }
    while (t < nt)
        start[t++] = layout->pages;
    start[nt] = layout->pages;
    if (nt == 1) {
        int rc = read_run(path, layout, 0, layout->pages, dest, sink, ctx);
        free(start);
        return rc;
    }
    atomic_int failed = 0;
    char first_error[1024] = "";
#pragma omp parallel for num_threads(nt) schedule(static, 1)
    for (int r = 0; r < nt; r++) {
        if (start[r] < start[r + 1] && read_run(path, layout, start[r], start[r + 1], dest, sink, ctx) != 0) {
#pragma omp critical(slfm_tiff_read_each_error)
            {
                if (atomic_fetch_add(&failed, 1) == 0)
                    snprintf(first_error, sizeof first_error, "%s", slfm_error());
            }
        }
    }
    free(start);
    if (atomic_load(&failed))
        return slfm_fail("%s", first_error);
    return 0;
}

int slfm_tiff_read_f32(const char *path, size_t max_bytes, float **data, slfm_tiff_info *info)
{
    *data = NULL;
    if (slfm_tiff_read_info(path, info) != 0)
        return -1;
    if (max_bytes == 0)
        max_bytes = (size_t)16 << 30;
    size_t n = (size_t)info->pages * info->height * info->width;
    if (n > max_bytes / sizeof(float)) {
        slfm_fail("%s: %d pages of %dx%d exceed the limit of %zu bytes", path, info->pages, info->height,
                  info->width, max_bytes);
        slfm_tiff_info_free(info);
        return -1;
    }
    float *buf = malloc(n * sizeof *buf);
    if (!buf) {
        slfm_tiff_info_free(info);
        return slfm_fail("%s: out of memory for %zu values", path, n);
    }
    if (slfm_tiff_read_pages_f32(path, 0, info->pages, buf, info) != 0) {
        free(buf);
        slfm_tiff_info_free(info);
        return -1;
    }
    *data = buf;
    return 0;
}
