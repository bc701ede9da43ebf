/* slfm psf: compute the wave-optics angular PSFs of a preset (or a config file) and write psf.tif, and
 * optionally the centroid table c.json that SeReNet's depth decomposition uses. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "recon/centroids.h"
#include "recon/error.h"
#include "recon/optics.h"
#include "recon/psf.h"

#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

int cmd_psf(int argc, char **argv)
{
    const char *preset = "63x-1.4", *config = NULL, *output = NULL, *centroids = NULL;
    bool all_views = false, quiet = false, uncompressed = false;
    int threads = 0;
    double view_radius = -1, threshold = 0;
    cli_option options[] = {
        {"preset", 'p', CLI_STRING, &preset, "optics preset (63x-1.4, 20x-0.5, 25x-1.05, test)", false},
        {"config", 'c', CLI_STRING, &config, "JSON file whose fields override the preset", false},
        {"output", 'o', CLI_STRING, &output, "PSF file to write (float32 BigTIFF)", false},
        {"centroids", 0, CLI_STRING, &centroids, "also write the centroid table (c.json)", false},
        {"all-views", 0, CLI_FLAG, &all_views, "every nnum^2 view, not only the optics' view radius", false},
        {"view-radius", 0, CLI_DOUBLE, &view_radius, "views with u^2 + v^2 <= R^2 (default: the optics')", false},
        {"threshold", 0, CLI_DOUBLE, &threshold,
         "zero values below this fraction of each depth's maximum (default 0.005; 0 or negative: none)", false},
        {"uncompressed", 0, CLI_FLAG, &uncompressed,
         "write the kernels without deflate (files ~20x larger, quicker to write)", false},
        {"threads", 't', CLI_INT, &threads, "worker threads (default: all cores)", false},
        {"quiet", 'q', CLI_FLAG, &quiet, "no progress bar", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "psf",
                     .usage = "--preset P [--config F.json] -o psf.tif [--centroids c.json] [--all-views] "
                              "[--uncompressed] [--threads N]",
                     .options = options,
                     .max_positional = 0};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!output) {
        fprintf(stderr, "slfm psf: missing -o psf.tif\nusage: slfm psf %s (see --help)\n", spec.usage);
        return 2;
    }
    if (threads < 0) {
        fprintf(stderr, "slfm psf: --threads %d must be >= 0\n", threads);
        return 2;
    }
    if (all_views && cli_option_seen(&spec, "view-radius")) {
        fprintf(stderr, "slfm psf: --all-views and --view-radius exclude each other\n");
        return 2;
    }
    if (cli_option_seen(&spec, "view-radius") && view_radius < 0) {
        fprintf(stderr, "slfm psf: --view-radius %g must be >= 0\n", view_radius);
        return 2;
    }
    /* Fail before minutes of work if an output cannot be written. */
    const char *outs[2] = {output, centroids};
    for (int i = 0; i < 2; i++) {
        if (!outs[i])
            continue;
        char dir[4096];
        snprintf(dir, sizeof dir, "%s", outs[i]);
        char *slash = strrchr(dir, '/');
        if (slash == dir)
            dir[1] = '\0';
        else if (slash)
            *slash = '\0';
        else
            snprintf(dir, sizeof dir, ".");
        if (access(dir, W_OK) != 0) {
            fprintf(stderr, "slfm psf: %s: cannot write into directory %s: %s\n", outs[i], dir, strerror(errno));
            return 1;
        }
    }
    slfm_optics o;
    if (slfm_optics_preset(preset, &o) != 0)
        return cli_fail("psf", "--preset");
    if (config && slfm_optics_load(config, &o) != 0)
        return cli_fail("psf", NULL);
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    opt.threads = threads;
    opt.view_radius = all_views ? o.nnum : view_radius;
    if (cli_option_seen(&spec, "threshold"))
        opt.threshold = threshold == 0 ? -1 : threshold;
    cli_progress bar;
    cli_progress_init(&bar, "psf");
    slfm_progress progress = {quiet ? NULL : cli_progress_hook, &bar};
    slfm_psf *psf;
    if (slfm_psf_generate(&o, &opt, &progress, &psf) != 0)
        return cli_fail("psf", NULL);
    if (!quiet)
        cli_progress_finish(&bar);
    slfm_psf_save_options save;
    slfm_psf_save_options_default(&save);
    save.deflate = !uncompressed;
    if (slfm_psf_save_with(psf, output, &save) != 0) {
        slfm_psf_free(psf);
        return cli_fail("psf", NULL);
    }
    if (centroids) {
        slfm_centroids *c;
        if (slfm_centroids_from_psf(psf, &c) != 0 || slfm_centroids_save(c, centroids) != 0) {
            slfm_psf_free(psf);
            return cli_fail("psf", NULL);
        }
        slfm_centroids_free(c);
    }
    size_t floats = psf->data_len;
    if (!quiet)
        fprintf(stderr, "psf: %d views x %d depths, kernels %d..%d px, %.1f MB -> %s%s%s\n", psf->nviews,
                psf->ndepths, slfm_psf_side(psf, 0), slfm_psf_side(psf, psf->ndepths - 1), floats * 4 / 1e6, output,
                centroids ? ", " : "", centroids ? centroids : "");
    slfm_psf_free(psf);
    return 0;
}
