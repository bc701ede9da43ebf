#include "sim/measure.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/realign.h"
#include "recon/rng.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

void slfm_measure_options_default(slfm_measure_options *o)
{
    memset(o, 0, sizeof *o);
    o->photons = 1000;
    o->bright_quantile = 0.999;
    o->gain = 1;
    o->read_offset_adu = 100;
    o->read_sigma_adu = 2;
    o->seed = 1;
    slfm_motion_options_default(&o->motion);
}

void slfm_measurement_free(slfm_measurement *m)
{
    free(m->expected);
    free(m->raw);
    json_decref(m->meta);
    memset(m, 0, sizeof *m);
}

int slfm_measure_options_validate(const slfm_measure_options *o)
{
    if (!isfinite(o->photons) || o->photons <= 0 || o->photons > 1e9)
        return slfm_fail("measure: photons %g must be in (0, 1e9]", o->photons);
    if (!(o->bright_quantile >= 0 && o->bright_quantile <= 1))
        return slfm_fail("measure: bright quantile %g must be in [0, 1]", o->bright_quantile);
    if (!isfinite(o->background_photons) || o->background_photons < 0)
        return slfm_fail("measure: background %g photons must be >= 0", o->background_photons);
    if (!isfinite(o->gain) || o->gain < 0 || o->gain > 1000)
        return slfm_fail("measure: gain %g ADU/e must be in (0, 1000]", o->gain);
    if (!isfinite(o->read_offset_adu) || o->read_offset_adu < 0 || o->read_offset_adu > 65535)
        return slfm_fail("measure: read offset %g ADU must be in [0, 65535]", o->read_offset_adu);
    if (!isfinite(o->read_sigma_adu) || o->read_sigma_adu < 0 || o->read_sigma_adu > 10000)
        return slfm_fail("measure: read noise sigma %g ADU must be in [0, 10000]", o->read_sigma_adu);
    if (o->motion.rigid_px < 0 || o->motion.nonrigid_px < 0 || !isfinite(o->motion.rigid_px) ||
        !isfinite(o->motion.nonrigid_px))
        return slfm_fail("measure: motion displacements must be finite and >= 0");
    return 0;
}

int slfm_measure(const slfm_optics *optics, const slfm_sim_forward *fwd, const float *volume,
                 const slfm_measure_options *opt, slfm_measurement *out)
{
    memset(out, 0, sizeof *out);
    if (slfm_measure_options_validate(opt) != 0)
        return -1;
    const int nnum = optics->nnum, scan = optics->scan, T = scan * scan;
    if (fwd->mheight % scan || fwd->mwidth % scan || fwd->mheight < scan || fwd->mwidth < scan)
        return slfm_fail("measure: views of %dx%d are not whole lenslets of a %dx%d scan", fwd->mheight, fwd->mwidth,
                         scan, scan);
    const int rows = fwd->mheight / scan, cols = fwd->mwidth / scan;
    slfm_realign_config cfg = {.nnum = nnum, .scan = scan};
    int fh = rows * nnum, fw = cols * nnum;
    if (opt->order)
        memcpy(cfg.order, opt->order, sizeof(int) * (size_t)T);
    else
        slfm_scan_default_order(scan, cfg.order);
    if (opt->grid) {
        cfg.grid = *opt->grid;
        fh = opt->frame_height;
        fw = opt->frame_width;
        if (cfg.grid.rows != rows || cfg.grid.cols != cols)
            return slfm_fail("measure: the lenslet grid has %dx%d lenslets, the views need %dx%d", cfg.grid.rows,
                             cfg.grid.cols, rows, cols);
    } else if (slfm_lenslet_grid_integer(nnum, fh, fw, &cfg.grid) != 0) {
        return -1;
    }
    if (slfm_realign_config_validate(&cfg, fh, fw) != 0)
        return slfm_error_prefix("measure");

    slfm_motion motion;
    if (slfm_motion_init(&opt->motion, T, fwd->height, fwd->width, &motion) != 0)
        return -1;
    const size_t vlen = (size_t)nnum * nnum * fwd->mheight * fwd->mwidth;
    const size_t vol_len = (size_t)fwd->depth * fwd->height * fwd->width, flen = (size_t)fh * fw;
    float *views = malloc(sizeof(float) * vlen);
    float *mosaic = malloc(sizeof(float) * (size_t)rows * nnum * cols * nnum);
    float *frames = malloc(sizeof(float) * flen * T);
    uint16_t *raw = malloc(sizeof(uint16_t) * flen * T);
    float *warped = slfm_motion_is_static(&motion) ? NULL : malloc(sizeof(float) * vol_len);
    int rc = -1;
    if (!views || !mosaic || !frames || !raw || (!slfm_motion_is_static(&motion) && !warped)) {
        slfm_fail("measure: out of memory for %zu-float views and %d frames", vlen, T);
        goto out;
    }
    /* 1-2: forward model and raw frames. */
    if (slfm_motion_is_static(&motion)) {
        if (fwd->forward(fwd->ctx, volume, views) != 0 || slfm_unrealign_frames(&cfg, views, frames, fh, fw) != 0)
            goto out;
    } else {
        for (int t = 0; t < T; t++) {
            if (slfm_motion_warp(&motion, t, volume, fwd->depth, warped) != 0 ||
                fwd->forward(fwd->ctx, warped, views) != 0)
                goto out;
            slfm_unrealign_mosaic_phase(nnum, scan, rows, cols, views, cfg.order[t], mosaic);
            slfm_lenslet_render(&cfg.grid, nnum, mosaic, frames + (size_t)t * flen, fh, fw);
        }
    }
    long long bad = slfm_find_nonfinite(frames, flen * T);
    if (bad >= 0) {
        slfm_fail("measure: the forward model produced a non-finite value (frame %lld)", bad / (long long)flen);
        goto out;
    }
    /* 3: photon scale. */
    float bright;
    const double q = opt->bright_quantile > 0 ? opt->bright_quantile : 0.999;
    if (slfm_quantile(frames, flen * T, q, &bright) != 0)
        goto out;
    if (!(bright > 0)) {
        float mn, mx;
        slfm_minmax(frames, flen * T, &mn, &mx);
        if (!(mx > 0)) {
            slfm_fail("measure: the sample gives no light on the sensor (empty or outside the field)");
            goto out;
        }
        bright = mx; /* a sparse sample: fewer than 0.1 % bright pixels */
    }
    const double scale = opt->photons / bright, gain = opt->gain > 0 ? opt->gain : 1;
    long long saturated = 0;
    slfm_rng root;
    slfm_rng_seed(&root, opt->seed);
    const slfm_rng noise_root = slfm_rng_fork(&root, 0x6e6f697365ull); /* "noise" */
#pragma omp parallel for collapse(2) schedule(static) reduction(+ : saturated)
    for (int t = 0; t < T; t++)
        for (int y = 0; y < fh; y++) {
            slfm_rng r = slfm_rng_fork(&noise_root, (uint64_t)t * (uint64_t)fh + (uint64_t)y);
            float *e = frames + (size_t)t * flen + (size_t)y * fw;
            uint16_t *o = raw + (size_t)t * flen + (size_t)y * fw;
            for (int x = 0; x < fw; x++) {
                double lambda = fmax(e[x], 0.0f) * scale + opt->background_photons;
                e[x] = (float)lambda;
                double adu;
                if (opt->noiseless)
                    adu = gain * lambda + opt->read_offset_adu;
                else
                    adu = gain * slfm_rng_poisson(&r, lambda) + opt->read_offset_adu +
                          opt->read_sigma_adu * slfm_rng_normal(&r);
                adu = nearbyint(adu);
                if (adu >= 65535) {
                    adu = 65535;
                    saturated++;
                }
                o[x] = (uint16_t)(adu < 0 ? 0 : adu);
            }
        }
    json_t *meta = json_object();
    json_object_set_new(meta, "photons", json_real(opt->photons));
    json_object_set_new(meta, "bright_quantile", json_real(q));
    json_object_set_new(meta, "photon_scale", json_real(scale));
    json_object_set_new(meta, "background_photons", json_real(opt->background_photons));
    json_object_set_new(meta, "noise", json_pack("{s:b, s:s, s:f, s:f, s:f}", "enabled", !opt->noiseless, "model",
                                                 "adu = round(gain * Poisson(expected) + N(offset, sigma^2)), "
                                                 "clipped to [0, 65535]",
                                                 "gain_adu_per_e", gain, "read_offset_adu", opt->read_offset_adu,
                                                 "read_sigma_adu", opt->read_sigma_adu));
    char seed[32];
    snprintf(seed, sizeof seed, "%llu", (unsigned long long)opt->seed);
    json_object_set_new(meta, "noise_seed", json_string(seed));
    json_object_set_new(meta, "saturated_pixels", json_integer(saturated));
    json_t *order = json_array();
    for (int t = 0; t < T; t++)
        json_array_append_new(order, json_integer(cfg.order[t]));
    json_object_set_new(meta, "scan_order", order);
    json_object_set_new(meta, "lenslet_grid", slfm_lenslet_grid_to_json(&cfg.grid));
    json_object_set_new(meta, "motion", slfm_motion_is_static(&motion) ? json_null()
                                                                       : slfm_motion_to_json(&motion, cfg.order));
    out->frames = T;
    out->frame_height = fh;
    out->frame_width = fw;
    out->expected = frames;
    out->raw = raw;
    out->photon_scale = scale;
    out->saturated = saturated;
    out->meta = meta;
    frames = NULL;
    raw = NULL;
    rc = 0;
out:
    free(views);
    free(mosaic);
    free(frames);
    free(raw);
    free(warped);
    return rc;
}
