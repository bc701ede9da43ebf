/* Geometry of the microlens array on the camera sensor, and the resampling between a raw sensor frame
 * and its rectified "lenslet mosaic".
 *
 * Sensor coordinates: (y, x) in pixels, y the row (downwards), pixel centres at integers.
 * Lattice coordinates: (a, b) in lenslet pitches; lenslet (p, q) has its centre at (a, b) = (p, q).
 * The map from lattice to sensor is
 *     (y, x) = (offset_y, offset_x) + pitch * R(rotation) * (a, b)
 *     R(t) * (a, b) = (a cos t + b sin t,  -a sin t + b cos t)
 * so a positive rotation turns the lenslet columns' direction (+b) from +x towards +y (clockwise on a
 * screen with y downwards). pitch is in sensor pixels and need not be an integer (nominally nnum).
 *
 * The lenslet mosaic is the frame rectified to exactly nnum x nnum samples per lenslet:
 * mosaic[P][Q], P = p * nnum + c + u, Q = q * nnum + c + v (c = nnum / 2, u, v in -c..c) is the sensor
 * at lattice coordinates ((P - c) / nnum, (Q - c) / nnum), i.e. angle (u, v) behind lenslet (p, q).
 * rows x cols lenslets are used: [rows * nnum][cols * nnum] mosaic samples.
 *
 * Interpolation: an integer-aligned grid (pitch == nnum, rotation == 0, integral offset) is an exact
 * copy. Otherwise rectification samples the frame bilinearly at each mosaic sample's sensor position
 * (point sampling; bilinear never overshoots, so lenslet edges do not ring and values stay >= 0), and
 * rendering (the inverse, used by the simulator's camera) samples the mosaic bilinearly at each sensor
 * pixel's lattice position (the edge samples extended by one sample), zero farther out.
 */
#ifndef SLFM_RECON_LENSLET_GRID_H
#define SLFM_RECON_LENSLET_GRID_H

#include <jansson.h>
#include <stdbool.h>

typedef struct {
    double offset_y, offset_x; /* sensor position of lenslet (0, 0)'s centre, pixels */
    double pitch;              /* lenslet pitch, sensor pixels */
    double rotation;           /* radians, see above */
    int rows, cols;            /* lenslets used, starting at (0, 0) */
} slfm_lenslet_grid;

/* The integer-aligned grid with lenslet (0,0) covering pixels [0, nnum) x [0, nnum) and as many whole
 * lenslets as fit in the frame. Fails if not even one lenslet fits. */
int slfm_lenslet_grid_integer(int nnum, int frame_h, int frame_w, slfm_lenslet_grid *g);

/* True if the grid is an exact pixel copy (pitch == nnum, no rotation, integral offset, to 1e-9). */
bool slfm_lenslet_grid_is_integer(const slfm_lenslet_grid *g, int nnum);

/* Sensor position of lattice coordinates (a, b), and the inverse. */
void slfm_lenslet_grid_to_sensor(const slfm_lenslet_grid *g, double a, double b, double *y, double *x);
void slfm_lenslet_grid_to_lattice(const slfm_lenslet_grid *g, double y, double x, double *a, double *b);

/* Re-anchors the grid on the lattice (offset moved by whole lenslets) so that (0, 0) is the first
 * lenslet whose whole footprint (every mosaic sample) lies inside the frame, and sets rows x cols to the
 * largest block of whole lenslets from there. Fails if none fits. */
int slfm_lenslet_grid_fit(slfm_lenslet_grid *g, int nnum, int frame_h, int frame_w);

/* Checks the fields and that every used lenslet lies inside the frame; the message names the field. */
int slfm_lenslet_grid_validate(const slfm_lenslet_grid *g, int nnum, int frame_h, int frame_w);

/* mosaic[rows * nnum][cols * nnum] from frame[frame_h][frame_w]. The grid must be valid for the frame. */
void slfm_lenslet_rectify(const slfm_lenslet_grid *g, int nnum, const float *frame, int frame_h, int frame_w,
                          float *mosaic);

/* frame[frame_h][frame_w] (overwritten) from mosaic[rows * nnum][cols * nnum]; zero off the lenslets
 * (beyond one sample on a non-integer grid). */
void slfm_lenslet_render(const slfm_lenslet_grid *g, int nnum, const float *mosaic, float *frame, int frame_h,
                         int frame_w);

/* JSON object {"offset_y","offset_x","pitch","rotation_deg","rows","cols"}; the caller decrefs. */
json_t *slfm_lenslet_grid_to_json(const slfm_lenslet_grid *g);
/* Reads that object; errors name `source` and the field. */
int slfm_lenslet_grid_from_json(const json_t *obj, const char *source, slfm_lenslet_grid *g);

#endif
