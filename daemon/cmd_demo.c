/* slfm demo: the optics demo (the README's main job until the daemon exists): generate the preset's PSF
 * (with a progress bar; cached for later runs), simulate a bead sample through it, and write
 * DIR/gt.tif, DIR/raw.tif, DIR/views.tif and DIR/mip.png (XY | XZ | YZ maximum-intensity projections). */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "daemon/sim_run.h"

#include <stdio.h>

int cmd_demo(int argc, char **argv)
{
    const char *preset = "63x-1.4", *config = NULL, *out = NULL, *cache = NULL;
    int seed = 1, size = 63;
    bool no_cache = false;
    cli_option options[] = {
        {"preset", 'p', CLI_STRING, &preset, "optics preset (default 63x-1.4)", false},
        {"config", 'c', CLI_STRING, &config, "JSON file whose fields override the preset", false},
        {"output", 'o', CLI_STRING, &out, "output directory", false},
        {"seed", 0, CLI_INT, &seed, "random seed (default 1)", false},
        {"size", 0, CLI_INT, &size, "views of N x N measurement pixels (default 63)", false},
        {"psf-cache", 0, CLI_STRING, &cache, "PSF cache directory (default $SLFM_CACHE_DIR or ~/.cache/slfm)", false},
        {"no-cache", 0, CLI_FLAG, &no_cache, "always generate the PSF", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "demo", .usage = "--preset P -o DIR", .options = options, .max_positional = 0};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!out || seed < 0) {
        fprintf(stderr, "slfm demo: %s\nusage: slfm demo %s\n", !out ? "missing -o DIR" : "--seed must be >= 0",
                spec.usage);
        return 2;
    }
    sim_run_options o = {.size = size, .cache_dir = cache, .use_cache = !no_cache, .out_dir = out, .write_mip = true,
                         .progress = true, .command = "slfm demo"};
    if (slfm_optics_preset(preset, &o.optics) != 0 || (config && slfm_optics_load(config, &o.optics) != 0))
        return cli_fail("demo", NULL);
    slfm_sample_options_default(&o.sample);
    o.sample.kind = SLFM_SAMPLE_BEADS;
    o.sample.seed = (uint64_t)seed;
    slfm_measure_options_default(&o.measure);
    o.measure.seed = (uint64_t)seed;
    const double t0 = cli_now_s();
    if (sim_run(&o) != 0)
        return cli_fail("demo", NULL);
    fprintf(stderr, "slfm demo: done in %.1f s; see %s/mip.png\n", cli_now_s() - t0, out);
    return 0;
}
