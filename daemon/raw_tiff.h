/* A streaming OME-TIFF writer for raw camera frames: one page per frame, appended as frames arrive,
 * with the file valid after every page and only renamed into place when complete.
 *
 * Layout (classic little-endian TIFF, so files stay below 4 GiB; the recorder rotates well before):
 *   header | page 0's ImageDescription: OME-XML in a fixed reserved area | then per page:
 *   pixels (one strip) | the page's metadata JSON (tag 285 PageName) | the page's IFD.
 * A page's IFD is linked from the previous one (or the header) only after the page's bytes were
 * written, so the chain always describes complete pages: a write that fails (disk full, EFBIG) leaves
 * every earlier page intact and linked, and raw_tiff_finish() still produces a readable file of them
 * (it truncates the partial page away, which frees the space it took). The OME-XML (SizeT, PlaneCount)
 * is rewritten in place after every page, padded with spaces to its reserved length, so even the
 * temporary file is always a consistent OME-TIFF.
 *
 * OME: Pixels DimensionOrder XYZCT, SizeZ = SizeC = 1, SizeT = frames, Type uint8/uint16; a
 * MapAnnotation (Namespace "slfm/raw-frames") holds the acquisition's JSON metadata under "json"
 * and explains that each page's PageName tag holds that frame's metadata as JSON.
 */
#ifndef SLFM_DAEMON_RAW_TIFF_H
#define SLFM_DAEMON_RAW_TIFF_H

#include <stddef.h>
#include <stdint.h>

typedef struct raw_tiff_writer raw_tiff_writer;

typedef struct {
    uint32_t width, height;
    int bits;                   /* 8 or 16 (Mono12 is stored in 16) */
    double pixel_um;            /* sensor pixel in object space (OME PhysicalSizeX/Y); 0: omitted */
    const char *name;           /* OME Image Name */
    const char *metadata_json;  /* acquisition metadata (a JSON object) or NULL */
} raw_tiff_options;

/* Creates the temporary file next to `path` and writes the header and page 0's reserved
 * description. */
int raw_tiff_open(const char *path, const raw_tiff_options *opt, raw_tiff_writer **out);

/* Appends one page: `bytes` = width * height * bits / 8 of pixels (little-endian), and its metadata
 * (a JSON text, or NULL). On failure errno tells why (ENOSPC, EFBIG, ...), the message names the file,
 * and the file still holds every earlier page; call raw_tiff_finish() to keep them. */
int raw_tiff_append(raw_tiff_writer *w, const void *pixels, size_t bytes, const char *page_json);

uint32_t raw_tiff_pages(const raw_tiff_writer *w);
uint64_t raw_tiff_bytes(const raw_tiff_writer *w);   /* file size so far (valid pages) */
/* Bytes the file would have after appending one more page of `bytes` pixels with `meta_len` bytes of
 * metadata (for size-based rotation). */
uint64_t raw_tiff_bytes_after(const raw_tiff_writer *w, size_t bytes, size_t meta_len);

/* Completes the file: removes any partial page, writes the final OME-XML, fsyncs and renames it to
 * its path (a file with no page is removed instead and 0 returned with *kept = 0). Frees w. */
int raw_tiff_finish(raw_tiff_writer *w, int *kept);
/* Removes the temporary file and frees w. */
void raw_tiff_abort(raw_tiff_writer *w);

#endif
