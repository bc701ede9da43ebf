/* An in-memory simulated acquisition for the quality benchmarks (see sim_dataset.h). */
#include "daemon/sim_dataset.h"
#include "recon/error.h"
#include "recon/realign.h"
#include "sim/forward.h"
#include "sim/measure.h"

#include <stdlib.h>
#include <string.h>

int sim_dataset_make(const slfm_optics *op, const slfm_psf *sim_psf, const slfm_psf *rec_psf, slfm_sample_kind kind,
                     double photons, int size, uint64_t seed, double motion_px, sim_dataset *ds)
{
    memset(ds, 0, sizeof *ds);
    ds->moving = motion_px > 0;
    ds->photons = photons;
    ds->sample = slfm_sample_kind_name(kind);
    const int H = size / op->scan * op->nnum, W = H;
    ds->D = sim_psf->ndepths;
    ds->H = H;
    ds->W = W;
    const slfm_volume_geometry g = {.depth = ds->D, .height = H, .width = W,
                                    .pixel_um = slfm_optics_volume_pixel_um(op), .z_step_um = op->z_step_um};
    slfm_sample_options so;
    slfm_sample_options_default(&so);
    so.kind = kind;
    so.seed = seed;
    ds->truth = malloc(sizeof(float) * (size_t)ds->D * H * W);
    if (!ds->truth)
        return slfm_fail("out of memory");
    if (slfm_sample_generate(&so, &g, ds->truth, NULL) != 0)
        return -1;
    slfm_sim_forward fwd = {0};
    slfm_measurement m = {0};
    slfm_measure_options mo;
    slfm_measure_options_default(&mo);
    mo.photons = photons;
    mo.seed = seed ^ 0x9e3779b97f4a7c15ull;
    mo.motion.seed = seed;
    mo.motion.rigid_px = motion_px;
    mo.motion.nonrigid_px = 0.5 * motion_px;
    ds->background = mo.read_offset_adu;
    int rc = -1;
    float *rawf = NULL, *all = NULL;
    if (slfm_sim_forward_from_psf(sim_psf, H, W, 0, &fwd) != 0 || slfm_measure(op, &fwd, ds->truth, &mo, &m) != 0)
        goto out;
    slfm_realign_config cfg;
    if (slfm_realign_config_default(op, m.frame_height, m.frame_width, &cfg) != 0)
        goto out;
    const size_t flen = (size_t)m.frame_height * m.frame_width;
    rawf = malloc(sizeof(float) * flen * m.frames);
    all = malloc(sizeof(float) * slfm_realign_views_len(&cfg));
    if (!rawf || !all) {
        slfm_fail("out of memory");
        goto out;
    }
    for (size_t i = 0; i < flen * m.frames; i++)
        rawf[i] = m.raw[i];
    if (slfm_realign_frames(&cfg, rawf, m.frame_height, m.frame_width, all) != 0)
        goto out;
    ds->mh = slfm_realign_view_height(&cfg);
    ds->mw = slfm_realign_view_width(&cfg);
    const size_t plane = (size_t)ds->mh * ds->mw;
    ds->views = malloc(sizeof(float) * plane * rec_psf->nviews);
    if (!ds->views) {
        slfm_fail("out of memory");
        goto out;
    }
    for (int a = 0; a < rec_psf->nviews; a++)
        memcpy(ds->views + plane * a, all + plane * rec_psf->views[a].index, sizeof(float) * plane);
    rc = 0;
out:
    free(rawf);
    free(all);
    slfm_measurement_free(&m);
    slfm_sim_forward_free(&fwd);
    return rc;
}

void sim_dataset_free(sim_dataset *ds)
{
    free(ds->truth);
    free(ds->views);
}
