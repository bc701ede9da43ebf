/* Streaming OME-TIFF writer for raw frames (see raw_tiff.h for the layout and failure model). */
#include "daemon/raw_tiff.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <errno.h>
#include <fcntl.h>
#include <stdbool.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

#define HEADER_BYTES 8
#define MAX_FILE 0xFFFFFFF0ull /* classic TIFF offsets are 32-bit */

enum { T_SHORT = 3, T_LONG = 4, T_ASCII = 2 };

struct raw_tiff_writer {
    char path[1024], tmp[1100];
    int fd;
    raw_tiff_options opt;
    char *metadata;              /* copy of opt.metadata_json */
    char *name;
    uint32_t reserve;            /* bytes reserved for page 0's description (incl. NUL) */
    uint64_t end;                /* end of the last valid page */
    uint64_t link_at;            /* where the next IFD's offset goes (header or last IFD's next field) */
    uint32_t pages;
    bool failed;
};

static void put16(unsigned char *p, uint16_t v)
{
    p[0] = (unsigned char)v;
    p[1] = (unsigned char)(v >> 8);
}

static void put32(unsigned char *p, uint32_t v)
{
    for (int i = 0; i < 4; i++)
        p[i] = (unsigned char)(v >> (8 * i));
}

static int pwrite_all(raw_tiff_writer *w, const void *buf, size_t len, uint64_t off)
{
    const unsigned char *p = buf;
    while (len) {
        ssize_t n = pwrite(w->fd, p, len, (off_t)off);
        if (n < 0) {
            if (errno == EINTR)
                continue;
            return slfm_fail_errno("%s: write at %llu", w->path, (unsigned long long)off);
        }
        if (n == 0) {
            errno = EIO;
            return slfm_fail_errno("%s: write at %llu", w->path, (unsigned long long)off);
        }
        p += n;
        len -= (size_t)n;
        off += (uint64_t)n;
    }
    return 0;
}

/* Appends XML-escaped text (the metadata is JSON: ASCII with quotes and maybe <, >, &). */
static size_t xml_escape(char *dst, size_t cap, const char *s)
{
    size_t n = 0;
    for (; *s; s++) {
        const char *rep = NULL;
        char one[2] = {*s, 0};
        switch (*s) {
        case '&': rep = "&amp;"; break;
        case '<': rep = "&lt;"; break;
        case '>': rep = "&gt;"; break;
        case '"': rep = "&quot;"; break;
        default:
            one[0] = ((unsigned char)*s < 0x20 || (unsigned char)*s >= 0x7f) ? '?' : *s;
            rep = one;
        }
        size_t l = strlen(rep);
        if (dst && n + l < cap)
            memcpy(dst + n, rep, l);
        n += l;
    }
    if (dst && cap)
        dst[n < cap ? n : cap - 1] = '\0';
    return n;
}

/* The OME-XML for `pages` planes into buf (cap bytes); returns its length (may exceed cap). */
static size_t ome_xml(const raw_tiff_writer *w, uint32_t pages, char *buf, size_t cap)
{
    size_t name_len = xml_escape(NULL, 0, w->name);
    size_t meta_len = w->metadata ? xml_escape(NULL, 0, w->metadata) : 0;
    char *name = malloc(name_len + 1), *meta = malloc(meta_len + 1);
    if (!name || !meta) {
        free(name);
        free(meta);
        return (size_t)-1;
    }
    xml_escape(name, name_len + 1, w->name);
    if (w->metadata)
        xml_escape(meta, meta_len + 1, w->metadata);
    else
        meta[0] = '\0';
    char phys[96] = "";
    if (w->opt.pixel_um > 0)
        snprintf(phys, sizeof phys, " PhysicalSizeX=\"%.9g\" PhysicalSizeY=\"%.9g\"", w->opt.pixel_um, w->opt.pixel_um);
    int n = snprintf(
        buf, cap,
        "<?xml version=\"1.0\" encoding=\"UTF-8\"?>\n"
        "<OME xmlns=\"http://www.openmicroscopy.org/Schemas/OME/2016-06\" "
        "xmlns:xsi=\"http://www.w3.org/2001/XMLSchema-instance\" "
        "xsi:schemaLocation=\"http://www.openmicroscopy.org/Schemas/OME/2016-06 "
        "http://www.openmicroscopy.org/Schemas/OME/2016-06/ome.xsd\" Creator=\"slfmd\">\n"
        "  <Image ID=\"Image:0\" Name=\"%s\">\n"
        "    <Pixels ID=\"Pixels:0\" DimensionOrder=\"XYZCT\" Type=\"%s\" SizeX=\"%u\" SizeY=\"%u\" SizeZ=\"1\" "
        "SizeC=\"1\" SizeT=\"%u\" BigEndian=\"false\"%s>\n"
        "      <Channel ID=\"Channel:0:0\" SamplesPerPixel=\"1\"/>\n"
        "      <TiffData IFD=\"0\" PlaneCount=\"%u\"/>\n"
        "    </Pixels>\n"
        "    <AnnotationRef ID=\"Annotation:0\"/>\n"
        "  </Image>\n"
        "  <StructuredAnnotations>\n"
        "    <MapAnnotation ID=\"Annotation:0\" Namespace=\"slfm/raw-frames\">\n"
        "      <Value>\n"
        "        <M K=\"json\">%s</M>\n"
        "        <M K=\"frame_metadata\">each page's PageName tag (285): that frame's metadata as JSON</M>\n"
        "      </Value>\n"
        "    </MapAnnotation>\n"
        "  </StructuredAnnotations>\n"
        "</OME>\n",
        name, w->opt.bits == 8 ? "uint8" : "uint16", w->opt.width, w->opt.height, pages, phys, pages, meta);
    free(name);
    free(meta);
    return n < 0 ? (size_t)-1 : (size_t)n;
}

/* Rewrites page 0's description for the current page count, space-padded to the reserved size. */
static int write_description(raw_tiff_writer *w)
{
    char *buf = malloc(w->reserve);
    if (!buf)
        return slfm_fail("%s: out of memory", w->path);
    size_t n = ome_xml(w, w->pages, buf, w->reserve);
    if (n == (size_t)-1 || n >= w->reserve) {
        free(buf);
        return slfm_fail("%s: OME-XML outgrew its reserved %u bytes", w->path, w->reserve);
    }
    memset(buf + n, ' ', w->reserve - 1 - n);
    buf[w->reserve - 1] = '\0';
    int rc = pwrite_all(w, buf, w->reserve, HEADER_BYTES);
    free(buf);
    return rc;
}

int raw_tiff_open(const char *path, const raw_tiff_options *opt, raw_tiff_writer **out)
{
    *out = NULL;
    if (opt->bits != 8 && opt->bits != 16)
        return slfm_fail("%s: %d bits per pixel (8 or 16)", path, opt->bits);
    if (opt->width == 0 || opt->height == 0)
        return slfm_fail("%s: empty frames", path);
    raw_tiff_writer *w = calloc(1, sizeof *w);
    if (!w)
        return slfm_fail("%s: out of memory", path);
    w->fd = -1;
    if (snprintf(w->path, sizeof w->path, "%s", path) >= (int)sizeof w->path ||
        slfm_atomic_temp_path(path, w->tmp, sizeof w->tmp) < 0) {
        free(w);
        return slfm_fail("%s: path too long", path);
    }
    w->opt = *opt;
    w->name = strdup(opt->name ? opt->name : "slfmd raw frames");
    w->metadata = opt->metadata_json ? strdup(opt->metadata_json) : NULL;
    if (!w->name || (opt->metadata_json && !w->metadata)) {
        raw_tiff_abort(w);
        return slfm_fail("%s: out of memory", path);
    }
    /* Room for the XML with a 10-digit count, rounded up, at least 16 KiB. */
    size_t need = ome_xml(w, 4000000000u, NULL, 0);
    if (need == (size_t)-1) {
        raw_tiff_abort(w);
        return slfm_fail("%s: out of memory", path);
    }
    size_t reserve = (need + 64 + 4095) / 4096 * 4096;
    w->reserve = (uint32_t)(reserve < 16384 ? 16384 : reserve);
    w->fd = open(w->tmp, O_RDWR | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
    if (w->fd < 0) {
        int e = errno;
        raw_tiff_abort(w);
        errno = e;
        return slfm_fail_errno("%s: create", w->tmp);
    }
    unsigned char hdr[HEADER_BYTES] = {'I', 'I', 42, 0, 0, 0, 0, 0}; /* no IFD yet */
    if (pwrite_all(w, hdr, sizeof hdr, 0) < 0 || write_description(w) < 0) {
        int e = errno;
        raw_tiff_abort(w);
        errno = e;
        return -1;
    }
    w->end = HEADER_BYTES + w->reserve;
    w->link_at = 4;
    *out = w;
    return 0;
}

uint32_t raw_tiff_pages(const raw_tiff_writer *w) { return w->pages; }
uint64_t raw_tiff_bytes(const raw_tiff_writer *w) { return w->end; }

static uint64_t align8(uint64_t v) { return (v + 7) & ~7ull; }

static unsigned ifd_entries(const raw_tiff_writer *w) { return w->pages == 0 ? 13u : 12u; }

uint64_t raw_tiff_bytes_after(const raw_tiff_writer *w, size_t bytes, size_t meta_len)
{
    uint64_t off = align8(w->end) + bytes;
    off = align8(off) + meta_len + 1;
    off = align8(off) + 2 + 12 * ifd_entries(w) + 4;
    return off;
}

static unsigned char *entry(unsigned char *p, uint16_t tag, uint16_t type, uint32_t count, uint32_t value)
{
    put16(p, tag);
    put16(p + 2, type);
    put32(p + 4, count);
    if (type == T_SHORT && count == 1) {
        put16(p + 8, (uint16_t)value);
        put16(p + 10, 0);
    } else {
        put32(p + 8, value);
    }
    return p + 12;
}

int raw_tiff_append(raw_tiff_writer *w, const void *pixels, size_t bytes, const char *page_json)
{
    size_t want = (size_t)w->opt.width * w->opt.height * (size_t)(w->opt.bits / 8);
    if (bytes != want)
        return slfm_fail("%s: a page of %zu bytes (expected %zu)", w->path, bytes, want);
    if (w->failed) {
        errno = EIO;
        return slfm_fail("%s: an earlier write failed; finish the file first", w->path);
    }
    const char *meta = page_json ? page_json : "{}";
    size_t meta_len = strlen(meta);
    uint64_t data_at = align8(w->end);
    uint64_t meta_at = align8(data_at + bytes);
    uint64_t ifd_at = align8(meta_at + meta_len + 1);
    unsigned n = ifd_entries(w);
    uint64_t ifd_end = ifd_at + 2 + 12 * n + 4;
    if (ifd_end > MAX_FILE) {
        errno = EFBIG;
        return slfm_fail("%s: a page would pass the 4 GiB limit of classic TIFF", w->path);
    }
    unsigned char ifd[2 + 12 * 13 + 4];
    unsigned char *p = ifd;
    put16(p, (uint16_t)n);
    p += 2;
    p = entry(p, 256, T_LONG, 1, w->opt.width);
    p = entry(p, 257, T_LONG, 1, w->opt.height);
    p = entry(p, 258, T_SHORT, 1, (uint32_t)w->opt.bits);
    p = entry(p, 259, T_SHORT, 1, 1);  /* no compression */
    p = entry(p, 262, T_SHORT, 1, 1);  /* min-is-black */
    if (w->pages == 0)
        p = entry(p, 270, T_ASCII, w->reserve, HEADER_BYTES);
    p = entry(p, 273, T_LONG, 1, (uint32_t)data_at);
    p = entry(p, 277, T_SHORT, 1, 1);
    p = entry(p, 278, T_LONG, 1, w->opt.height);
    p = entry(p, 279, T_LONG, 1, (uint32_t)bytes);
    p = entry(p, 284, T_SHORT, 1, 1);  /* contiguous */
    p = entry(p, 285, T_ASCII, (uint32_t)meta_len + 1, (uint32_t)meta_at);
    p = entry(p, 339, T_SHORT, 1, 1);  /* unsigned integers */
    put32(p, 0);                       /* the last page, until another is linked */
    p += 4;
    unsigned char link[4];
    put32(link, (uint32_t)ifd_at);
    if (pwrite_all(w, pixels, bytes, data_at) < 0 || pwrite_all(w, meta, meta_len + 1, meta_at) < 0 ||
        pwrite_all(w, ifd, (size_t)(p - ifd), ifd_at) < 0 || pwrite_all(w, link, 4, w->link_at) < 0) {
        int e = errno;
        w->failed = true;
        errno = e;
        return -1;
    }
    w->pages++;
    w->end = ifd_end;
    w->link_at = ifd_end - 4;
    /* Keep the OME-XML true for the pages written (an in-place rewrite: it needs no new space). */
    if (write_description(w) < 0) {
        int e = errno;
        w->failed = true;
        errno = e;
        return -1;
    }
    return 0;
}

static void free_writer(raw_tiff_writer *w)
{
    if (w->fd >= 0)
        close(w->fd);
    free(w->metadata);
    free(w->name);
    free(w);
}

int raw_tiff_finish(raw_tiff_writer *w, int *kept)
{
    *kept = 0;
    if (w->pages == 0) {
        raw_tiff_abort(w);
        return 0;
    }
    /* Drop whatever a failed append left beyond the last complete page; on a full disk this gives the
     * space back before the description is rewritten. */
    int rc = 0;
    if (ftruncate(w->fd, (off_t)w->end) != 0)
        rc = slfm_fail_errno("%s: truncate to %llu bytes", w->tmp, (unsigned long long)w->end);
    if (rc == 0)
        rc = write_description(w);
    if (rc == 0 && fsync(w->fd) != 0)
        rc = slfm_fail_errno("%s: fsync", w->tmp);
    if (rc == 0 && rename(w->tmp, w->path) != 0)
        rc = slfm_fail_errno("%s: rename from %s", w->path, w->tmp);
    if (rc == 0) {
        /* Durability of the rename; failing here does not undo the complete file. */
        char dir[1024];
        snprintf(dir, sizeof dir, "%s", w->path);
        char *slash = strrchr(dir, '/');
        if (slash) {
            *slash = '\0';
            int dfd = open(slash == dir ? "/" : dir, O_RDONLY | O_DIRECTORY | O_CLOEXEC);
            if (dfd >= 0) {
                (void)fsync(dfd);
                close(dfd);
            }
        }
        *kept = 1;
    }
    /* On failure the temporary file stays: it is a consistent OME-TIFF of every page written, and
     * the message names it, so nothing recorded is lost. */
    free_writer(w);
    return rc;
}

void raw_tiff_abort(raw_tiff_writer *w)
{
    if (!w)
        return;
    if (w->fd >= 0 || w->tmp[0])
        unlink(w->tmp);
    free_writer(w);
}
