/* Simulated training patches for SeReNet (recon/serenet_train.h's slfm_train_source): synthetic samples
 * (the "bubtub" mixture by default, sim/sample.h) imaged through the same forward model the loss uses.
 *
 * At creation, `count` volumes of depth D x size x size (the PSF's depths, volume grid) are generated
 * from seeds seed, seed + 1, ... and each gets a photon scale: its brightest clean view values (the
 * 99.9th percentile over the 49 views of a few projected crops) map to 1 photon.
 * Each patch then:
 *   1. picks a volume and a crop [D][OH][OW] at any offset (OH = round(patch * nnum / scan));
 *   2. projects the crop through all V views (the trainer's projector: the patch's own light, nothing
 *      from outside it, so the measurement is exactly explained by the crop -- no border inconsistency);
 *   3. peak photons p = P * s, P log-uniform in [photons_lo, photons_hi], s ~ U(scale_lo, scale_hi) (the
 *      reference's random intensity scaling U(0.1, 1)): expected counts lambda = p * scale_vol * clean;
 *   4. meas = clip(round(Poisson(lambda) + N(read_offset, read_sigma^2)), 0, 65535) (gain 1 ADU / e-);
 *   5. input = meas - (1 % quantile of meas over all views) + N(0, input_noise_sigma^2) (the reference's
 *      added Gaussian noise, variance 9).
 * All randomness from the generator passed to next() (forked per view row: independent of threads).
 * The source keeps pointers to the psf and the projector (which must outlive it).
 */
#ifndef SLFM_SIM_TRAIN_SOURCE_H
#define SLFM_SIM_TRAIN_SOURCE_H

#include "recon/projector.h"
#include "recon/psf.h"
#include "recon/serenet_train.h"
#include "sim/sample.h"

#include <stdint.h>

typedef struct {
    slfm_sample_kind kind;
    double bead_radius_um;      /* beads only (< 0: the default 0.25 um) */
    double depth_overhang_um;   /* objects placed this far beyond the depth range's ends (sim/sample.h; 0: none) */
    double blur_lo, blur_hi;    /* bubtub only: its blur factor's range (sim/sample.h; default 0.5, 3) */
    int count;                  /* volumes */
    int size;                   /* lateral volume-grid pixels of each volume (>= the patch's OH) */
    uint64_t seed;              /* of the first volume */
    double photons_lo, photons_hi;
    double scale_lo, scale_hi;
    double read_offset, read_sigma;
    double input_noise_sigma;
} slfm_sim_train_options;

/* bubtub, 4 volumes of 277 px (64 measurement pixels), seed 1000, photons 200..3000, scaling U(0.1, 1),
 * offset 100, read noise 2, input noise 3, no depth overhang, bubtub blur factor U(0.5, 3). */
void slfm_sim_train_options_default(slfm_sim_train_options *o);

typedef struct slfm_sim_train_source slfm_sim_train_source;

/* proj: volume grid oh x ow -> patch x patch, all the psf's depths and views (the trainer's). */
int slfm_sim_train_source_create(const slfm_sim_train_options *o, const slfm_psf *psf, slfm_projector *proj,
                                 int patch, slfm_sim_train_source **out);
void slfm_sim_train_source_free(slfm_sim_train_source *s);
/* Changes the peak photon range and the intensity scaling of the following patches (benchmarks draw one
 * sample at several photon levels). */
void slfm_sim_train_set_photons(slfm_sim_train_source *s, double lo, double hi, double scale_lo, double scale_hi);
slfm_train_source slfm_sim_train_source_iface(slfm_sim_train_source *s);

/* One patch with its truths (each may be NULL): expected [V][patch][patch], the noise-free expected
 * photo-electrons; gt [D][OH][OW], the volume in the units the projector maps to them (for the supervised
 * fine-tuning and the benchmarks). */
int slfm_sim_train_next(slfm_sim_train_source *s, slfm_rng *rng, float *input, float *meas, float *expected,
                        float *gt);

#endif
