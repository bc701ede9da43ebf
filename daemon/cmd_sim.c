/* slfm sim: simulate an sLFM acquisition of a synthetic sample -> DIR/gt.tif, DIR/raw.tif, DIR/views.tif. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/sim_run.h"
#include "recon/error.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

int cmd_sim(int argc, char **argv)
{
    const char *preset = "63x-1.4", *config = NULL, *sample = NULL, *out = NULL, *psf = NULL, *cache = NULL,
               *motion_model = "both";
    int seed = -1, size = 63;
    double photons = 1000, read_noise = 2, read_offset = 100, background = 0, aberration = 0, motion = 0,
           density = 1, bead_radius = -1, blur = 0;
    bool noiseless = false, no_cache = false, mip = false;
    cli_option options[] = {
        {"preset", 'p', CLI_STRING, &preset, "optics preset (63x-1.4, 20x-0.5, 25x-1.05, test)", false},
        {"config", 'c', CLI_STRING, &config, "JSON file whose fields override the preset", false},
        {"sample", 0, CLI_STRING, &sample, "beads | bubbles | tubes | bubtub", false},
        {"seed", 0, CLI_INT, &seed, "random seed (>= 0): same seed, same bytes", false},
        {"photons", 0, CLI_DOUBLE, &photons, "expected photons at the 99.9th percentile pixel (default 1000)", false},
        {"read-noise", 0, CLI_DOUBLE, &read_noise, "Gaussian read noise sigma, ADU (default 2)", false},
        {"read-offset", 0, CLI_DOUBLE, &read_offset, "camera offset, ADU (default 100)", false},
        {"background", 0, CLI_DOUBLE, &background, "background photons per pixel (default 0)", false},
        {"noiseless", 0, CLI_FLAG, &noiseless, "expected counts only (no shot or read noise)", false},
        {"aberration-rms", 0, CLI_DOUBLE, &aberration, "pupil aberration, waves RMS (random Zernike 5-15 mix)", false},
        {"motion", 0, CLI_DOUBLE, &motion, "peak sample displacement during the scan, volume pixels", false},
        {"motion-model", 0, CLI_STRING, &motion_model, "rigid | nonrigid | both (default both)", false},
        {"size", 0, CLI_INT, &size, "views of N x N measurement pixels (multiple of scan; default 63)", false},
        {"density", 0, CLI_DOUBLE, &density, "multiplies the sample's object counts (default 1)", false},
        {"bead-radius", 0, CLI_DOUBLE, &bead_radius, "bead radius in um (0: points; default 0.25)", false},
        {"blur", 0, CLI_DOUBLE, &blur, "extra isotropic Gaussian blur sigma, um", false},
        {"psf", 0, CLI_STRING, &psf, "use this PSF (all nnum^2 views) instead of generating one", false},
        {"psf-cache", 0, CLI_STRING, &cache, "PSF cache directory (default $SLFM_CACHE_DIR or ~/.cache/slfm)", false},
        {"no-cache", 0, CLI_FLAG, &no_cache, "generate the PSF without reading or writing the cache", false},
        {"mip", 0, CLI_FLAG, &mip, "also write DIR/mip.png", false},
        {"output", 'o', CLI_STRING, &out, "output directory", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "sim",
                     .usage = "--preset P --sample beads|bubbles|tubes|bubtub --seed S [--photons N] [--read-noise S] "
                              "[--aberration-rms W] [--motion PX] [--size N] [--psf psf.tif] -o DIR",
                     .options = options, .max_positional = 0};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!out || !sample || seed < 0) {
        fprintf(stderr, "slfm sim: %s\nusage: slfm sim %s\n",
                !sample ? "missing --sample" : seed < 0 ? "missing --seed (an integer >= 0)" : "missing -o DIR",
                spec.usage);
        return 2;
    }
    sim_run_options o = {.size = size, .psf_path = psf, .cache_dir = cache, .use_cache = !no_cache, .out_dir = out,
                         .write_mip = mip, .progress = true, .command = "slfm sim", .aberration_rms = aberration};
    if (slfm_optics_preset(preset, &o.optics) != 0 || (config && slfm_optics_load(config, &o.optics) != 0))
        return cli_fail("sim", NULL);
    slfm_sample_options_default(&o.sample);
    if (slfm_sample_kind_parse(sample, &o.sample.kind) != 0)
        return cli_fail("sim", "--sample");
    o.sample.seed = (uint64_t)seed;
    o.sample.density_scale = density;
    o.sample.bead_radius_um = bead_radius;
    if (!(blur >= 0) || !(density > 0) || !(aberration >= 0) || !(motion >= 0)) {
        fprintf(stderr, "slfm sim: --blur, --aberration-rms and --motion must be >= 0, --density > 0\n");
        return 2;
    }
    for (int k = 0; k < 3; k++)
        o.sample.blur_sigma_um[k] = blur;
    slfm_measure_options_default(&o.measure);
    o.measure.photons = photons;
    o.measure.read_sigma_adu = read_noise;
    o.measure.read_offset_adu = read_offset;
    o.measure.background_photons = background;
    o.measure.noiseless = noiseless;
    o.measure.seed = (uint64_t)seed;
    o.measure.motion.seed = (uint64_t)seed;
    if (strcmp(motion_model, "rigid") == 0) {
        o.measure.motion.rigid_px = motion;
    } else if (strcmp(motion_model, "nonrigid") == 0) {
        o.measure.motion.nonrigid_px = motion;
    } else if (strcmp(motion_model, "both") == 0) {
        o.measure.motion.rigid_px = motion;
        o.measure.motion.nonrigid_px = 0.5 * motion;
    } else {
        fprintf(stderr, "slfm sim: --motion-model '%s' must be rigid, nonrigid or both\n", motion_model);
        return 2;
    }
    if (sim_run(&o) != 0)
        return cli_fail("sim", NULL);
    return 0;
}
