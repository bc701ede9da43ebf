/* Reconstructed volumes on disk: OME-TIFF (or an ImageJ hyperstack) with physical voxel sizes and the
 * reconstruction's metadata, and a reader for those and for plain TIFF stacks. Layout: docs/metrics.md.
 *
 * A volume is [depth][height][width] float32 (ZYX), one TIFF page per plane, written atomically through
 * recon/tiff_io.h (BigTIFF when the pixels exceed ~3.9 GB, or on request).
 *
 * OME-TIFF: page 0's ImageDescription holds OME-XML (2016-06 schema) with one Image whose Pixels are
 * DimensionOrder XYZCT, SizeC = SizeT = 1, Type float or uint16, PhysicalSizeX/Y/Z in µm (the schema's
 * default unit), and a TiffData covering the planes. The metadata (a JSON object: method and parameters)
 * is a MapAnnotation with Namespace "slfm/reconstruction": key "json" holds the whole object, and each
 * top-level member is repeated under its own key for viewers (strings as text, other values as JSON).
 *
 * ImageJ hyperstack: "ImageJ=1.11a" description with images=, slices=, spacing=, unit=micron, min=,
 * max=, the metadata as one line slfm=<JSON>, and X/YResolution in pixels per µm.
 *
 * uint16: stored = round((v - offset) / scale) clamped to [0, 65535], with offset = min(0, min v) and
 * scale = (max v - offset) / 65535 (1 for a constant volume), so that the maximum maps to 65535; the
 * file records physical = offset + scale * stored (MapAnnotation keys "uint16_offset", "uint16_scale";
 * ImageJ's calibration cf=0, c0=offset, c1=scale) and slfm_volume_read() applies it.
 */
#ifndef SLFM_RECON_OME_TIFF_H
#define SLFM_RECON_OME_TIFF_H

#include "recon/tiff_io.h"

#include <stdbool.h>
#include <stddef.h>

typedef enum {
    SLFM_VOLUME_OME_TIFF = 0,
    SLFM_VOLUME_IMAGEJ = 1,
} slfm_volume_format;

typedef struct {
    slfm_volume_format format;
    slfm_pixel_type type;      /* SLFM_PIXEL_F32 (default) or SLFM_PIXEL_U16 (scaled as above) */
    bool bigtiff;              /* force BigTIFF */
    double voxel_um[3];        /* x, y, z sizes in µm; 0: unknown (omitted) */
    const char *metadata_json; /* a JSON object (method and parameters), or NULL */
    const char *name;          /* the OME Image Name; NULL: "slfm volume" */
} slfm_volume_write_options;

/* Writes data [depth][height][width]. Fails on non-finite values (naming the voxel), on metadata that
 * is not a JSON object, and on negative or non-finite voxel sizes. */
int slfm_volume_write(const char *path, const float *data, int depth, int height, int width,
                      const slfm_volume_write_options *opt);

typedef enum {
    SLFM_VOLUME_FILE_TIFF = 0,  /* a plain TIFF stack */
    SLFM_VOLUME_FILE_OME = 1,
    SLFM_VOLUME_FILE_IMAGEJ = 2,
} slfm_volume_file_kind;

typedef struct {
    int depth, height, width;
    float *data;               /* [depth][height][width], malloc'd */
    double voxel_um[3];        /* x, y, z in µm; 0 where the file does not say */
    char *metadata_json;       /* our metadata object (compact JSON), malloc'd, or NULL */
    slfm_volume_file_kind kind;
    bool scaled;               /* a uint16 calibration was applied */
    double scale, offset;      /* physical = offset + scale * stored (1, 0 when not scaled) */
} slfm_volume;

/* Reads an OME-TIFF (one channel, one time point; ZYX), an ImageJ hyperstack (one channel, one frame)
 * or a plain TIFF stack (pages = planes). Voxel sizes come from OME PhysicalSize*, from ImageJ's
 * spacing and resolution (unit micron, um or µm; nm and mm are converted), from a JSON description's
 * "voxel_um": [x, y, z], or laterally from resolution tags in centimetres or inches. Fails with a clear
 * message on other layouts (several channels, time points, non-ZYX order), on truncated files and on
 * non-finite pixels. max_bytes bounds the float output (0: 16 GiB). The caller frees with
 * slfm_volume_free. */
int slfm_volume_read(const char *path, size_t max_bytes, slfm_volume *out);
void slfm_volume_free(slfm_volume *v);

/* The OME-XML that slfm_volume_write puts in the description (malloc'd; NULL with a message on
 * failure). Exposed for tests and the HTTP API. */
char *slfm_ome_xml(int depth, int height, int width, const slfm_volume_write_options *opt, double u16_scale,
                   double u16_offset);

#endif
