/* slfm: the offline command line over the reconstruction library. */
#include "daemon/commands.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#ifndef SLFM_VERSION
#define SLFM_VERSION "unknown"
#endif

const slfm_command slfm_commands[] = {
    {"metrics", cmd_metrics, "quality of a volume against a reference: RMSE, PSNR, SSIM, MS-SSIM, bead FWHM (JSON)"},
    {"optics", cmd_optics, "print a preset's optical configuration (or a validated config file) as JSON"},
    {"devices", cmd_devices, "open the camera, galvo and trigger lines by address, exercise them, report as JSON"},
    {"serve-mock", cmd_serve_mock, "serve the HTTP API and live view over a simulated rig (for tests and trials)"},
    {"recon", cmd_recon, "reconstruct a light field into a volume (--method serenet | fserenet | rl)"},
    {"bench", cmd_bench, "benchmarks with baselines measured in the same run (serenet, conv3d, trained)"},
    {"motion", cmd_motion, "motion correction of scanned views: time-weighted (--method tw) or TW-Net (twnet)"},
    {"train-twnet", cmd_train_twnet, "train TW-Net (self-supervised) on centre views of light fields"},
    {"eval-motion", cmd_eval_motion, "evaluate motion correction on simulated moving samples (PSNR, MS-SSIM)"},
    {"psf", cmd_psf, "compute the wave-optics angular PSFs (psf.tif) and their centroid table (c.json)"},
    {"realign", cmd_realign, "realign raw sLFM frames into spatial-angular views (optionally calibrating the lenslet grid)"},
    {"sim", cmd_sim, "simulate an sLFM acquisition of a synthetic sample (gt.tif, raw.tif, views.tif)"},
    {"demo", cmd_demo, "the optics demo: PSF, a simulated bead sample, its views and a MIP picture"},
    {"train", cmd_train, "train SeReNet self-supervised on simulated or stored light fields (checkpoints, resume, loss log)"},
    {"noise-estimate", cmd_noise_estimate, "camera offset and read noise (dark frames or corner views) into a training config"},
    {"project", cmd_project, "forward-project a volume through a PSF file onto the measurement grid (views.tif)"},
    {"predao", cmd_predao, "one-shot digital adaptive optics: per-view shifts against the centre view, views resampled"},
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
    /* OpenMP threads that spin at barriers steal the cores a shared or busy machine's other work needs,
     * and then wait a whole time slice for the descheduled thread: under load that made the per-plane
     * loops of SeReNet 3x slower. libgomp reads its policy before main runs, so set it and re-execute
     * once (an explicit OMP_WAIT_POLICY is respected). */
    if (!getenv("OMP_WAIT_POLICY") && setenv("OMP_WAIT_POLICY", "passive", 1) == 0)
        execv("/proc/self/exe", argv); /* only returns on failure: carry on with the default */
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
