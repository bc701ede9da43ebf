#include "recon/tiff_io.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <math.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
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

int slfm_tiff_write_stream(const char *path, int pages, int height, int width,
                           const slfm_tiff_write_options *opt, slfm_tiff_page_fn fill, void *ctx)
{
    ensure_handlers();
    if (pages < 1 || height < 1 || width < 1)
        return slfm_fail("%s: cannot write an empty stack (%d x %d x %d)", path, pages, height, width);
    const int bytes = opt->type == SLFM_PIXEL_F32 ? 4 : 2;
    const size_t page_bytes = (size_t)height * width * bytes;
    const size_t total = page_bytes * pages;
    const bool big = opt->bigtiff || total > (size_t)3900 * 1024 * 1024;
    unsigned char *page = malloc(page_bytes);
    if (!page)
        return slfm_fail("%s: out of memory for a %dx%d page", path, height, width);
    char tmp[4096];
    if (slfm_atomic_temp_path(path, tmp, sizeof tmp) != 0) {
        free(page);
        return -1;
    }
    slfm_error_clear();
    TIFF *tif = TIFFOpen(tmp, big ? "w8" : "w");
    if (!tif) {
        free(page);
        return slfm_error_prefix("%s: cannot create", path);
    }
    uint32_t rows_per_strip = (uint32_t)(65536 / ((size_t)width * bytes));
    if (rows_per_strip < 1)
        rows_per_strip = 1;
    if (rows_per_strip > (uint32_t)height)
        rows_per_strip = (uint32_t)height;
    for (int p = 0; p < pages; p++) {
        if (fill(ctx, p, page) != 0) {
            TIFFClose(tif);
            slfm_atomic_abort(tmp);
            free(page);
            return slfm_error_prefix("%s: page %d", path, p);
        }
        TIFFSetField(tif, TIFFTAG_IMAGEWIDTH, (uint32_t)width);
        TIFFSetField(tif, TIFFTAG_IMAGELENGTH, (uint32_t)height);
        TIFFSetField(tif, TIFFTAG_SAMPLESPERPIXEL, 1);
        TIFFSetField(tif, TIFFTAG_BITSPERSAMPLE, bytes * 8);
        TIFFSetField(tif, TIFFTAG_SAMPLEFORMAT,
                     opt->type == SLFM_PIXEL_F32 ? SAMPLEFORMAT_IEEEFP : SAMPLEFORMAT_UINT);
        TIFFSetField(tif, TIFFTAG_PHOTOMETRIC, PHOTOMETRIC_MINISBLACK);
        TIFFSetField(tif, TIFFTAG_PLANARCONFIG, PLANARCONFIG_CONTIG);
        if (opt->deflate) {
            TIFFSetField(tif, TIFFTAG_COMPRESSION, COMPRESSION_ADOBE_DEFLATE);
            TIFFSetField(tif, TIFFTAG_ZIPQUALITY, 1);
        } else {
            TIFFSetField(tif, TIFFTAG_COMPRESSION, COMPRESSION_NONE);
        }
        TIFFSetField(tif, TIFFTAG_ROWSPERSTRIP, rows_per_strip);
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
            desc = opt->description;
        else if (opt->page_descriptions && opt->page_descriptions[p])
            desc = opt->page_descriptions[p];
        if (p == 0 && opt->description && opt->page_descriptions && opt->page_descriptions[0]) {
            /* Page 0 has room for one description: the file-level one wins. */
            desc = opt->description;
        }
        if (desc)
            TIFFSetField(tif, TIFFTAG_IMAGEDESCRIPTION, desc);
        for (uint32_t row = 0; row < (uint32_t)height; row += rows_per_strip) {
            uint32_t n = rows_per_strip;
            if (row + n > (uint32_t)height)
                n = (uint32_t)height - row;
            tmsize_t len = (tmsize_t)((size_t)n * width * bytes);
            if (TIFFWriteEncodedStrip(tif, row / rows_per_strip, page + (size_t)row * width * bytes, len) < 0) {
                slfm_error_prefix("%s: write page %d", path, p);
                TIFFClose(tif);
                slfm_atomic_abort(tmp);
                free(page);
                return -1;
            }
        }
        if (!TIFFWriteDirectory(tif)) {
            slfm_error_prefix("%s: write directory of page %d", path, p);
            TIFFClose(tif);
            slfm_atomic_abort(tmp);
            free(page);
            return -1;
        }
    }
    free(page);
    TIFFClose(tif);
    /* A full disk can surface only at close; re-open to be sure the file is complete. */
    slfm_tiff_info check;
    if (slfm_tiff_read_info(tmp, &check) != 0 || check.pages != pages) {
        if (check.pages != pages)
            slfm_fail("%s: verification after writing found %d of %d pages", path, check.pages, pages);
        slfm_atomic_abort(tmp);
        return slfm_error_prefix("%s", path);
    }
    slfm_tiff_info_free(&check);
    return slfm_atomic_commit(tmp, path);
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

static int read_page_header(TIFF *tif, const char *path, int page, slfm_tiff_info *info)
{
    uint32_t w = 0, h = 0;
    uint16_t bps = 0, spp = 1, fmt = SAMPLEFORMAT_UINT, planar = PLANARCONFIG_CONTIG;
    if (!TIFFGetField(tif, TIFFTAG_IMAGEWIDTH, &w) || !TIFFGetField(tif, TIFFTAG_IMAGELENGTH, &h))
        return slfm_fail("%s: page %d has no image size", path, page);
    TIFFGetFieldDefaulted(tif, TIFFTAG_BITSPERSAMPLE, &bps);
    TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLESPERPIXEL, &spp);
    TIFFGetFieldDefaulted(tif, TIFFTAG_SAMPLEFORMAT, &fmt);
    TIFFGetFieldDefaulted(tif, TIFFTAG_PLANARCONFIG, &planar);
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
    if (page == 0) {
        info->width = (int)w;
        info->height = (int)h;
        info->bits_per_sample = bps;
        info->sample_format = fmt;
        info->bigtiff = TIFFIsBigTIFF(tif) != 0;
        char *desc = NULL;
        if (TIFFGetField(tif, TIFFTAG_IMAGEDESCRIPTION, &desc) && desc)
            info->description = strdup(desc);
        float xres = 0, yres = 0;
        uint16_t unit = RESUNIT_INCH;
        if (TIFFGetField(tif, TIFFTAG_XRESOLUTION, &xres) && isfinite(xres) && xres > 0)
            info->x_resolution = xres;
        if (TIFFGetField(tif, TIFFTAG_YRESOLUTION, &yres) && isfinite(yres) && yres > 0)
            info->y_resolution = yres;
        TIFFGetFieldDefaulted(tif, TIFFTAG_RESOLUTIONUNIT, &unit);
        info->resolution_unit = unit;
    } else if ((int)w != info->width || (int)h != info->height) {
        return slfm_fail("%s: page %d is %ux%u but page 0 is %dx%d", path, page, w, h, info->width,
                         info->height);
    } else if (bps != info->bits_per_sample || fmt != info->sample_format) {
        return slfm_fail("%s: page %d has a different pixel type from page 0", path, page);
    }
    return 0;
}

static TIFF *open_for_read(const char *path)
{
    ensure_handlers();
    slfm_error_clear();
    TIFF *tif = TIFFOpen(path, "r");
    if (!tif) {
        if (slfm_error()[0] == '\0')
            slfm_fail("cannot open");
        slfm_error_prefix("%s", path);
    }
    return tif;
}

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

int slfm_tiff_read_pages_f32(const char *path, int first, int count, float *out, const slfm_tiff_info *info)
{
    if (first < 0 || count < 0 || first + count > info->pages)
        return slfm_fail("%s: pages [%d, %d) outside the file's %d pages", path, first, first + count,
                         info->pages);
    TIFF *tif = open_for_read(path);
    if (!tif)
        return -1;
    int rc = -1;
    tmsize_t scan = TIFFScanlineSize(tif);
    void *row = malloc((size_t)scan > 0 ? (size_t)scan : 1);
    if (!row) {
        slfm_fail("%s: out of memory", path);
        goto out;
    }
    for (int p = 0; p < count; p++) {
        /* Seek once, then walk the directory chain: TIFFSetDirectory per page would be quadratic. */
        int moved = p == 0 ? TIFFSetDirectory(tif, (tdir_t)first) : TIFFReadDirectory(tif);
        if (!moved) {
            slfm_error_prefix("%s: page %d", path, first + p);
            goto out;
        }
        uint32_t w = 0, h = 0;
        TIFFGetField(tif, TIFFTAG_IMAGEWIDTH, &w);
        TIFFGetField(tif, TIFFTAG_IMAGELENGTH, &h);
        if ((int)w != info->width || (int)h != info->height) {
            slfm_fail("%s: page %d changed size while reading", path, first + p);
            goto out;
        }
        if (TIFFScanlineSize(tif) > scan) {
            slfm_fail("%s: page %d has a larger row size than page 0", path, first + p);
            goto out;
        }
        float *dst = out + (size_t)p * info->height * info->width;
        for (uint32_t y = 0; y < h; y++) {
            slfm_error_clear();
            if (TIFFReadScanline(tif, row, y, 0) < 0) {
                if (slfm_error()[0] == '\0')
                    slfm_fail("read error");
                slfm_error_prefix("%s: page %d row %u (file truncated?)", path, first + p, y);
                goto out;
            }
            convert_row(row, dst + (size_t)y * w, (int)w, info->bits_per_sample, info->sample_format);
        }
    }
    rc = 0;
out:
    free(row);
    TIFFClose(tif);
    return rc;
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
