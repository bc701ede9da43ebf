/* The simulator's forward model over recon's planned projector: a volume on the PSF's depths ->
 * every one of the nnum^2 views in page order ((u + c) * nnum + (v + c)), on the measurement grid
 * (volume size * scan / nnum). The PSF must hold all nnum^2 views (slfm_psf_options.view_radius = nnum):
 * a raw frame needs every pixel behind every lenslet.
 * Ownership: the model keeps a pointer to psf (which must outlive it); free with slfm_sim_forward_free. */
#ifndef SLFM_SIM_FORWARD_H
#define SLFM_SIM_FORWARD_H

#include "recon/psf.h"
#include "sim/measure.h"

#include <stddef.h>

/* height, width: volume grid, whole lenslets (multiples of nnum). otf_cache_bytes 0: the projector's default. */
int slfm_sim_forward_from_psf(const slfm_psf *psf, int height, int width, size_t otf_cache_bytes,
                              slfm_sim_forward *out);
void slfm_sim_forward_free(slfm_sim_forward *f);

/* Fails (naming the counts) unless psf holds every one of the nnum^2 views. */
int slfm_sim_check_psf_views(const slfm_psf *psf);

#endif
