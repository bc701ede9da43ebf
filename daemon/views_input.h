/* Reading a light field's views for the reconstruction commands (slfm recon, slfm predao).
 *
 * views.tif holds either all nnum^2 views as pages (page (u + c) * nnum + (v + c), what slfm realign and
 * slfm sim write) or just the selected views in the psf's (spiral) channel order; the page count tells
 * which. The views are returned in the psf's order, [psf->nviews][height][width] float32.
 *
 * Camera levels, from the file's JSON metadata when it has any (slfm sim records them):
 *  - background: simulation.measurement.noise.read_offset_adu + background_photons * gain_adu_per_e;
 *    without metadata, the 1 % quantile of the selected views (the dark level of a sparse sample, as the
 *    reference's inference subtracts);
 *  - saturation: 65535 when the pages are 16-bit integers or the metadata names the 16-bit camera model
 *    (slfm sim clips there); none otherwise.
 */
#ifndef SLFM_DAEMON_VIEWS_INPUT_H
#define SLFM_DAEMON_VIEWS_INPUT_H

#include "recon/psf.h"

#include <jansson.h>
#include <stdbool.h>

typedef struct {
    int pages, height, width;
    bool all_views;        /* the file held all nnum^2 views */
    float *views;          /* [psf->nviews][height][width], malloc'd */
    float *all;            /* all pages as read, [pages][height][width] (for writing every page back) */
    json_t *meta;          /* page 0's description as JSON, or NULL */
    bool integer_pixels;   /* stored as 16-bit (or narrower) integers */
    double background;     /* as above (auto) */
    const char *background_source;
    double saturation;     /* 0: none */
} views_input;

int views_input_read(const char *path, const slfm_psf *psf, views_input *out);
void views_input_free(views_input *v);

/* Parses "auto", "none" or a number for --background / --saturation; value stays at the auto value for
 * "auto". Returns 0, or -1 with a message. */
int views_input_level(const char *text, const char *option, double auto_value, double *value);

#endif
