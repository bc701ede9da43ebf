/* Maximum-intensity projections of a volume [depth][height][width], laid out side by side in one image:
 *     XY (height x width) | XZ (transposed: width rows, z across) | YZ (height rows, z across)
 * separated by `gap` columns of zero, on a canvas max(height, width) tall. The z axis is stretched by
 * z_scale (axial / lateral voxel size) with nearest-neighbour sampling so the panels have physical aspect.
 * Used by `slfm demo` and the HTTP server's live view. */
#ifndef SLFM_DAEMON_MIP_H
#define SLFM_DAEMON_MIP_H

typedef struct {
    int height, width;   /* canvas */
    int zcols;           /* columns of each z panel = round(depth * z_scale) */
    float *pixels;       /* [height][width], malloc'd; free with mip_image_free */
} mip_image;

int mip_compose(const float *volume, int depth, int height, int width, double z_scale, int gap, mip_image *out);
void mip_image_free(mip_image *m);

/* Writes the composed MIPs as an 8-bit grey PNG (linear from 0 to the maximum, gamma 0.5 so dim objects
 * show; 4-column grey separators between the panels). */
int mip_write_png(const char *path, const float *volume, int depth, int height, int width, double z_scale);

#endif
