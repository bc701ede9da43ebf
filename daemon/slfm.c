/* slfm: the offline command line over the reconstruction library. */
#include "daemon/commands.h"

#include <stdio.h>
#include <string.h>

#ifndef SLFM_VERSION
#define SLFM_VERSION "unknown"
#endif

const slfm_command slfm_commands[] = {
    {"metrics", cmd_metrics, "quality of a volume against a reference: RMSE, PSNR, SSIM, MS-SSIM, bead FWHM (JSON)"},
    {"optics", cmd_optics, "print a preset's optical configuration (or a validated config file) as JSON"},
    {"devices", cmd_devices, "open the camera, galvo and trigger lines by address, exercise them, report as JSON"},
    {"serve-mock", cmd_serve_mock, "serve the HTTP API and live view over a simulated rig (for tests and trials)"},
    {"psf", cmd_psf, "compute the wave-optics angular PSFs (psf.tif) and their centroid table (c.json)"},
    {NULL, NULL, NULL},
};

static void usage(FILE *out)
{
    fprintf(out, "usage: slfm <command> [options]   (slfm <command> --help for details)\n\ncommands:\n");
    for (const slfm_command *c = slfm_commands; c->name; c++)
        fprintf(out, "  %-10s %s\n", c->name, c->summary);
}

int main(int argc, char **argv)
{
    if (argc < 2) {
        usage(stderr);
        return 2;
    }
    if (strcmp(argv[1], "--help") == 0 || strcmp(argv[1], "-h") == 0 || strcmp(argv[1], "help") == 0) {
        usage(stdout);
        return 0;
    }
    if (strcmp(argv[1], "--version") == 0) {
        printf("slfm %s\n", SLFM_VERSION);
        return 0;
    }
    for (const slfm_command *c = slfm_commands; c->name; c++)
        if (strcmp(c->name, argv[1]) == 0)
            return c->run(argc - 1, argv + 1);
    fprintf(stderr, "slfm: unknown command '%s'\n", argv[1]);
    usage(stderr);
    return 2;
}
