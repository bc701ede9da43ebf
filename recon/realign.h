/* Realignment of scanned light fields: raw sensor frames <-> spatial-angular views.
 *
 * Scan phases. An N x N scan (N = optics.scan; 3 for sLFM, 1 for unscanned LFM) has N^2 phases
 * k = N * i + j, i the row phase, j the column phase, 0 <= i, j < N. In phase (i, j) the galvo displaces
 * the image on the MLA so that lenslet (p, q) sees the object point at
 *     (p + (i - (N-1)/2) / N,  q + (j - (N-1)/2) / N)   lenslet pitches
 * i.e. the scan offset of phase k is (dy, dx) = (k / N - (N-1)/2, k % N - (N-1)/2) in units of pitch / N
 * (for N = 3: (k // 3, k % 3) - (1, 1); the reference lists the same offsets as (x, y) = (k % 3, k // 3)
 * - (1, 1)). The centre phase ((N-1)/2, (N-1)/2) sees the lenslet centres; this matches the projector's
 * volume-to-measurement resampling (recon/projector.h), whose sample m = N p + i reads the volume at
 * nnum p + c + (nnum / N)(i - (N-1)/2).
 *
 * Acquisition order. A cycle of N^2 camera frames acquires phase order[t] at time t. The default is the
 * reference's path for N = 3, order = [6, 7, 8, 5, 2, 1, 0, 3, 4]: along the bottom row left to right,
 * up the right column, along the top row right to left, down the left column, ending on the centre
 * phase 4 (the reference calls it serpentine; it is an inward spiral). For other N the same inward spiral
 * (start bottom-left, first move right, turning counter-clockwise on screen) ends on the centre for odd N.
 * Raw files hold the frames in time order.
 *
 * Views. A realigned light field is [nnum^2][N * rows][N * cols] floats, page index (u + c) * nnum + (v + c)
 * (recon/views.h), and
 *     view(u, v)[N p + i][N q + j] = pixel (u, v) behind lenslet (p, q) in the frame of phase (i, j),
 * where "pixel (u, v) behind lenslet (p, q)" is mosaic sample (p nnum + c + u, q nnum + c + v) of the
 * rectified frame (recon/lenslet_grid.h).
 */
#ifndef SLFM_RECON_REALIGN_H
#define SLFM_RECON_REALIGN_H

#include "recon/lenslet_grid.h"
#include "recon/optics.h"

#include <stdbool.h>
#include <stddef.h>

enum { SLFM_SCAN_MAX = 15, SLFM_SCAN_PHASES_MAX = SLFM_SCAN_MAX * SLFM_SCAN_MAX };

/* The default acquisition order for an N x N scan into order[0..N^2). */
void slfm_scan_default_order(int scan, int *order);

/* Fails unless order[0..N^2) is a permutation of the phases. */
int slfm_scan_order_validate(int scan, const int *order);

/* Scan offset of a phase in units of pitch / N (see above). */
void slfm_scan_phase_offset(int scan, int phase, double *dy, double *dx);

typedef struct {
    int nnum, scan;
    int order[SLFM_SCAN_PHASES_MAX]; /* order[t]: phase acquired at time t */
    slfm_lenslet_grid grid;
} slfm_realign_config;

/* nnum and scan from the optics, the default order and the integer grid for frames of this size. */
int slfm_realign_config_default(const slfm_optics *o, int frame_h, int frame_w, slfm_realign_config *c);
int slfm_realign_config_validate(const slfm_realign_config *c, int frame_h, int frame_w);

/* Shape of the views of a configuration: nnum^2 pages of (scan * rows) x (scan * cols). */
static inline int slfm_realign_view_height(const slfm_realign_config *c) { return c->scan * c->grid.rows; }
static inline int slfm_realign_view_width(const slfm_realign_config *c) { return c->scan * c->grid.cols; }
static inline size_t slfm_realign_views_len(const slfm_realign_config *c)
{
    return (size_t)c->nnum * c->nnum * slfm_realign_view_height(c) * slfm_realign_view_width(c);
}

/* Writes one phase's samples of a rectified mosaic [rows * nnum][cols * nnum] into views, and the
 * inverse (reads that phase's samples of views into the mosaic). Other phases' samples are untouched. */
void slfm_realign_mosaic_phase(int nnum, int scan, int rows, int cols, const float *mosaic, int phase,
                               float *views);
void slfm_unrealign_mosaic_phase(int nnum, int scan, int rows, int cols, const float *views, int phase,
                                 float *mosaic);

/* frames: scan^2 frames [scan^2][frame_h][frame_w] in time order -> views (slfm_realign_views_len).
 * The config must be valid for the frame size. Fails only for lack of memory. On an integer grid this is
 * a permutation: every value, NaN, Inf and denormals included, is carried bit for bit (the stages after
 * it decide: RL sanitises non-finite samples, SeReNet and preDAO reject them; tests/test_extremes.c). */
int slfm_realign_frames(const slfm_realign_config *c, const float *frames, int frame_h, int frame_w, float *views);

/* The inverse: views -> scan^2 raw frames in time order (lenslet_render of each phase's mosaic; pixels off
 * the used lenslets are 0). Exact inverse of slfm_realign_frames on an integer grid. */
int slfm_unrealign_frames(const slfm_realign_config *c, const float *views, float *frames, int frame_h,
                          int frame_w);

/* Sliding-window realignment: one light field per camera frame. Each pushed frame replaces its phase's
 * samples in a persistent light field; once every phase has been seen the light field is complete and
 * every later frame yields a new one (frames t-N^2+1 .. t). */
typedef struct slfm_realigner slfm_realigner;

int slfm_realigner_create(const slfm_realign_config *c, int frame_h, int frame_w, slfm_realigner **out);
void slfm_realigner_free(slfm_realigner *r);
/* Pushes the frame acquired at time t of the cycle (phase order[t % scan^2]). */
int slfm_realigner_push(slfm_realigner *r, const float *frame, int t);
/* Pushes a frame by its phase directly (e.g. from the galvo's reported position). */
int slfm_realigner_push_phase(slfm_realigner *r, const float *frame, int phase);
bool slfm_realigner_complete(const slfm_realigner *r);
/* The current light field (slfm_realign_views_len floats), owned by the realigner. */
const float *slfm_realigner_views(const slfm_realigner *r);
/* Resets to "no phase seen" (e.g. after a broken scan cycle). */
void slfm_realigner_reset(slfm_realigner *r);

#endif
