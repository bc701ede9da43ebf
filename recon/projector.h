/* Planned forward and back projection through the angular PSFs (FFTW-style: plan once, execute many).
 *
 * Forward, for each requested view a:
 *     full_a = sum_d vol_d (*) H_{a,d}                   (volume grid, [H][W], zero outside the volume)
 *     out_a  = resize(full_a, mh, mw)                    (bilinear, PyTorch align_corners=False)
 * so the output is on the measurement grid ([mh][mw]; mh = H * scan / nnum for a scanned light field).
 * Backward is the exact adjoint of that whole operator (transposed resize, then correlation with
 * H_{a,d}), summed over the requested views: <A x, y> = <x, A^T y>.
 *
 * Volumes are [depth_count][H][W] float32, row-major, depths [depth_first, depth_first + depth_count)
 * of the PSF. Views are indices into psf->views. Measurements are [nviews][mh][mw], in the order the
 * view indices are given.
 *
 * The projector keeps a pointer to the psf (which must outlive it) and owns its FFT plans, buffers and a
 * bounded OTF cache. Execute calls are not reentrant on one projector (one caller at a time); they
 * parallelise internally with OpenMP, allocate nothing, and give results that are bitwise independent
 * of the thread count and of what the cache holds. Views may repeat (a repeated view's output is
 * copied; backward sums its measurements); nviews 0 is allowed (backward then writes zeros). A NaN or
 * Inf in the volume or the measurements fails the call with a message naming the plane.
 * Design, costs and the cache sizes RL and training want: docs/projector.md.
 */
#ifndef SLFM_RECON_PROJECTOR_H
#define SLFM_RECON_PROJECTOR_H

#include "recon/psf.h"

#include <stddef.h>

typedef struct {
    int depth_first, depth_count;   /* depth_count 0: all depths from depth_first */
    int height, width;              /* volume grid */
    int mheight, mwidth;            /* measurement grid; 0: the same as the volume grid (no resize) */
    size_t otf_cache_bytes;         /* bound on cached OTFs; 0: a default (1 GiB); below one OTF's size
                                       (stats.otf_bytes_all / stats.otf_entries): no caching at all */
    int threads;                    /* 0: OpenMP default */
    int mirror_sharing;             /* 0: views whose kernels are verified (in create) to be mirror images
                                       of another view's share its OTFs; < 0: never share */
    int plan_by_estimate;           /* nonzero: FFT plans by FFTW_ESTIMATE, so that the output is the same
                                       bytes in every process (simulators of data: their noise draws then
                                       follow); 0: the process-wide mode (recon/fft_util.h: measured plans
                                       unless reproducible), the faster choice for reconstruction */
} slfm_projector_options;

typedef struct slfm_projector slfm_projector;

int slfm_projector_create(const slfm_psf *psf, const slfm_projector_options *opt, slfm_projector **out);
void slfm_projector_free(slfm_projector *p);

/* out: [nviews][mh][mw] */
int slfm_projector_forward(slfm_projector *p, const float *volume, const int *views, int nviews, float *out);

/* volume_out: [depth_count][H][W], overwritten with sum over the views of A_a^T meas_a. */
int slfm_projector_backward(slfm_projector *p, const float *meas, const int *views, int nviews,
                            float *volume_out);

/* Restricts later forward and backward calls to the psf depths [depth_first, depth_first + depth_count)
 * (depth_count 0: to the end of the created range), which must lie within the range the projector was
 * created for; their volumes then have depth_count planes. Nothing is planned or allocated: the FFT
 * grid, the plans and the cached OTFs of the created range are kept, so a projector planned once over
 * every depth serves any sub-range (RL continuing over the occupied depths after a full-depth pilot,
 * recon/rl.h slfm_rl_narrow). The results equal those of a projector created for the sub-range bitwise
 * when that one would choose the same FFT grid (slfm_projector_grid; a sub-range whose kernels are all
 * smaller may get a smaller grid, then they agree to float rounding) and the same mirror classes.
 * Passing the created range restores it. Fails (named range) outside the created range. */
int slfm_projector_set_depths(slfm_projector *p, int depth_first, int depth_count);
/* The active range (psf depth indices). */
void slfm_projector_get_depths(const slfm_projector *p, int *depth_first, int *depth_count);

/* The padded FFT grid (rows, columns) a projector created with opt would use, without creating it. */
int slfm_projector_grid(const slfm_psf *psf, const slfm_projector_options *opt, int *fft_h, int *fft_w);

/* Sizes and counters; the OTF figures are those of the created range. */
typedef struct {
    size_t otf_bytes_cached, otf_cache_limit;
    long long otf_hits, otf_misses;
    int fft_h, fft_w;               /* padded FFT size */
    int otf_classes;                /* distinct OTF sets (views after mirror sharing) */
    long long otf_entries;          /* otf_classes * depth_count: OTFs that a full cache holds */
    size_t otf_bytes_all;           /* bytes of otf_entries OTFs (a cache bound that holds everything) */
    size_t work_bytes;              /* FFT buffers and spectra besides the cache (allocated in create) */
} slfm_projector_stats;

void slfm_projector_get_stats(const slfm_projector *p, slfm_projector_stats *stats);

#endif
