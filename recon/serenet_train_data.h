/* Training patches from stored light fields (`slfm train --data DIR`): every *.tif / *.tiff in DIR is a
 * realigned light field (all nnum^2 views as pages, page (u+c)*nnum+(v+c), or exactly the model's V views
 * in channel order; any pixel type tifffile writes, read as float), all of one size. Each patch:
 *   1. picks a file and an h x w crop at any offset (the same in every view);
 *   2. random intensity scaling s ~ U(scale_lo, scale_hi) of the signal above the camera offset:
 *      meas = mu + s (y - mu) (the reference's U(0.1, 1));
 *   3. input = meas - (1 % quantile of meas over the V views) + N(0, input_noise_sigma^2).
 * A crop's views also hold light from sources outside it that the crop's volume cannot explain (the
 * reference trains the same way); the simulated source (sim/train_source.h) avoids that.
 * All randomness from the generator passed to next().
 */
#ifndef SLFM_RECON_SERENET_TRAIN_DATA_H
#define SLFM_RECON_SERENET_TRAIN_DATA_H

#include "recon/serenet.h"
#include "recon/serenet_train.h"

typedef struct {
    double scale_lo, scale_hi; /* 0.1, 1 */
    double mu;                 /* camera offset (ADU), 100 */
    double input_noise_sigma;  /* 3 */
} slfm_stored_train_options;

void slfm_stored_train_options_default(slfm_stored_train_options *o);

typedef struct slfm_stored_train_source slfm_stored_train_source;

/* net: for its channel list (view_index) and nnum. Files are read into memory at creation (sorted by
 * name); errors name the file. */
int slfm_stored_train_source_create(const slfm_stored_train_options *o, const char *dir, const slfm_serenet *net,
                                    int patch, slfm_stored_train_source **out);
void slfm_stored_train_source_free(slfm_stored_train_source *s);
slfm_train_source slfm_stored_train_source_iface(slfm_stored_train_source *s);

#endif
