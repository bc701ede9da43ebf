/* The small optics the PSF tests generate quickly: an air objective (NA 0.5, 20x, 500 nm) behind a
 * 7x7-pixel MLA (pitch 50 um, f 1000 um), so the image-side NA 0.025 matches the MLA's 50 / (2 1000);
 * unscanned, z -2..2 um in 1 um steps, view radius 2, oversampling 3. Callers change what they need. */
#ifndef SLFM_TESTS_PSF_TEST_OPTICS_H
#define SLFM_TESTS_PSF_TEST_OPTICS_H

#include "recon/optics.h"

static inline slfm_optics small_optics(void)
{
    slfm_optics o;
    slfm_optics_preset("test", &o);
    o.preset[0] = '\0';
    o.na = 0.5;
    o.n = 1.0;
    o.wavelength_um = 0.5;
    o.magnification = 20;
    o.mla_pitch_um = 50;
    o.mla_focal_um = 1000;
    o.nnum = 7;
    o.scan = 1;
    o.z_min_um = -2;
    o.z_max_um = 2;
    o.z_step_um = 1;
    o.view_radius = 2;
    o.oversampling = 3;
    return o;
}

#endif
