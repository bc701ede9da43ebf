/* slfm train --finetune-axial --base M: supervised fine-tuning of F-SeReNet's axial head
 * (recon/fserenet.h) on simulated volumes with their ground truth. The base SeReNet is frozen. A short
 * run (few steps): a CSV log and the model at the end; no checkpoints. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "daemon/psf_cache.h"
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/fserenet.h"
#include "recon/projector.h"
#include "sim/train_source.h"

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int cmd_train_axial(int argc, char **argv)
{
    const char *preset = "63x-1.4", *psf_path = NULL, *cache_dir = NULL, *base_path = NULL, *simulate = "bubtub";
    const char *output = NULL, *log_path = NULL, *blur = NULL;
    int patch = 16, steps = 200, seed = 1, threads = 0, sim_size = 0, count = 4;
    double lr = 1e-4, lr_final = -1, bead_radius = -1, overhang = 0;
    bool axial = false, quiet = false;
    cli_option options[] = {
        {"finetune-axial", 0, CLI_FLAG, &axial, "fine-tune F-SeReNet's axial head (this mode)", false},
        {"base", 0, CLI_STRING, &base_path, "trained SeReNet model (frozen base)", false},
        {"preset", 'p', CLI_STRING, &preset, "optics preset of the PSF (default 63x-1.4)", false},
        {"psf", 0, CLI_STRING, &psf_path, "PSF file (default: the preset's, cached)", false},
        {"psf-cache", 0, CLI_STRING, &cache_dir, "PSF cache directory", false},
        {"simulate", 0, CLI_STRING, &simulate, "sample kind of the simulated volumes (default bubtub)", false},
        {"volumes", 0, CLI_INT, &count, "simulated volumes (default 4)", false},
        {"bead-radius", 0, CLI_DOUBLE, &bead_radius, "beads: radius in um (default 0.25; 0.05 = the benchmarks' 100 nm beads)",
         false},
        {"sim-blur", 0, CLI_STRING, &blur, "bubtub's blur factor range LO:HI (sim/sample.h; default 0.5:3, the seed's)", false},
        {"sim-depth-overhang", 0, CLI_DOUBLE, &overhang, "um: objects also placed this far beyond the depth range's ends (default 0)", false},
        {"sim-size", 0, CLI_INT, &sim_size, "lateral volume-grid size of each simulated volume (default 277)", false},
        {"patch", 0, CLI_INT, &patch, "patch side in measurement pixels (default 16)", false},
        {"steps", 0, CLI_INT, &steps, "steps (default 200)", false},
        {"seed", 0, CLI_INT, &seed, "seed of the head's weights and the data (default 1)", false},
        {"lr", 0, CLI_DOUBLE, &lr, "Adam learning rate (default 1e-4)", false},
        {"lr-final", 0, CLI_DOUBLE, &lr_final, "cosine schedule from --lr to this over the steps (default: constant --lr)", false},
        {"log", 0, CLI_STRING, &log_path, "CSV log (default: OUTPUT with .csv)", false},
        {"threads", 't', CLI_INT, &threads, "worker threads (0: all cores)", false},
        {"quiet", 'q', CLI_FLAG, &quiet, "no progress line", false},
        {"output", 'o', CLI_STRING, &output, "F-SeReNet model (safetensors)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "train --finetune-axial",
                     .usage = "--base serenet.safetensors [--psf psf.tif] [--simulate KIND] [--patch PX] "
                              "[--steps N] [--seed S] [--lr LR [--lr-final LR]] [--bead-radius UM] [--sim-blur LO:HI] "
                              "[--sim-depth-overhang UM] -o fserenet.safetensors",
                     .options = options};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!base_path || !output) {
        fprintf(stderr, "slfm train --finetune-axial: need --base and -o\nusage: slfm %s %s\n", spec.command, spec.usage);
        return 2;
    }
    if (bead_radius != -1 && !(bead_radius > 0 && bead_radius <= 5)) {
        fprintf(stderr, "slfm train --finetune-axial: --bead-radius %g: expected 0 < um <= 5\n", bead_radius);
        return 2;
    }
    if (patch < 2 || steps < 1 || count < 1 || seed < 0 || threads < 0 || !(lr > 0)) {
        fprintf(stderr, "slfm train --finetune-axial: need --patch >= 2, --steps >= 1, --volumes >= 1, --seed >= 0, --lr > 0\n");
        return 2;
    }
    const bool cosine = cli_option_seen(&spec, "lr-final");
    if (cosine && !(lr_final > 0 && lr_final <= lr)) {
        fprintf(stderr, "slfm train --finetune-axial: --lr-final %g: expected 0 < lr-final <= --lr %g\n", lr_final, lr);
        return 2;
    }
    /* Estimated FFT plans: measured ones let the simulated data and the projection differ from process to
     * process (recon/fft_util.h), and training promises the same weights for the same seed. */
    slfm_fft_default_reproducible();
    if (threads > 0)
        omp_set_num_threads(threads);
    char log_buf[4200];
    if (!log_path) {
        snprintf(log_buf, sizeof log_buf, "%s", output);
        char *dot = strrchr(log_buf, '.');
        if (dot && !strchr(dot, '/'))
            *dot = '\0';
        strncat(log_buf, ".csv", sizeof log_buf - strlen(log_buf) - 1);
        log_path = log_buf;
    }
    slfm_sim_train_options so;
    slfm_sim_train_options_default(&so);
    if (slfm_sample_kind_parse(simulate, &so.kind) != 0)
        return cli_fail("train", "--simulate");
    if (blur && (cli_parse_range(blur, "--sim-blur", true, &so.blur_lo, &so.blur_hi) != 0))
        return cli_fail("train", NULL);
    if (blur && so.kind != SLFM_SAMPLE_BUBTUB) {
        fprintf(stderr, "slfm train --finetune-axial: --sim-blur only applies to --simulate bubtub\n");
        return 2;
    }
    if (!(overhang >= 0 && overhang <= 1000)) {
        fprintf(stderr, "slfm train --finetune-axial: --sim-depth-overhang %g: must be in [0, 1000] um\n", overhang);
        return 2;
    }
    so.depth_overhang_um = overhang;
    so.count = count;
    so.bead_radius_um = bead_radius;
    so.seed = (uint64_t)seed * 1000003ull + 500000; /* apart from the self-supervised runs' ~1e6 + 1000 */
    if (sim_size)
        so.size = sim_size;

    slfm_serenet base;
    if (slfm_serenet_load(base_path, &base) != 0)
        return cli_fail("train", NULL);
    if (!base.trained)
        fprintf(stderr, "slfm train: warning: the base %s is not marked trained\n", base_path);
    slfm_psf *psf = NULL;
    if (psf_path) {
        rc = slfm_psf_load(psf_path, &psf);
    } else {
        slfm_optics o;
        slfm_psf_options po;
        slfm_psf_options_default(&po);
        bool cached;
        rc = slfm_optics_preset(preset, &o);
        if (rc == 0)
            rc = psf_cache_get(&o, &po, cache_dir, true, NULL, &psf, &cached, NULL, 0);
    }
    if (rc != 0) {
        slfm_serenet_free(&base);
        return cli_fail("train", NULL);
    }
    slfm_fserenet_head head;
    slfm_adam adam;
    slfm_fserenet_acts acts;
    slfm_projector *proj = NULL;
    slfm_sim_train_source *src = NULL;
    memset(&head, 0, sizeof head);
    memset(&adam, 0, sizeof adam);
    memset(&acts, 0, sizeof acts);
    float *input = NULL, *meas = NULL, *gt = NULL, *grad = NULL, *dout = NULL, *shift = NULL;
    FILE *log = NULL;
    int exit_code = 1;
    const int V = psf->nviews, D = psf->ndepths;
    const int OH = (int)nearbyint((double)patch * psf->optics.nnum / psf->optics.scan);
    if (base.nviews != V) {
        slfm_fail("%s: %d views, the PSF %d", base_path, base.nviews, V);
        goto fail;
    }
    slfm_projector_options po = {.depth_count = D, .height = OH, .width = OH, .mheight = patch, .mwidth = patch,
                                 .otf_cache_bytes = (size_t)1 << 30};
    if (slfm_fserenet_head_init(&head, base.slope, (uint64_t)seed) != 0 ||
        slfm_adam_init(&adam, head.num_params, lr, 0.9, 0.999, 1e-8) != 0 ||
        slfm_fserenet_acts_alloc(&acts, &base, D, patch, patch) != 0 || slfm_projector_create(psf, &po, &proj) != 0 ||
        slfm_sim_train_source_create(&so, psf, proj, patch, &src) != 0)
        goto fail;
    if (acts.oh != OH) {
        slfm_fail("patch %d: output %d, projector %d", patch, acts.oh, OH);
        goto fail;
    }
    const size_t nin = (size_t)V * patch * patch, nvol = (size_t)D * OH * OH;
    input = malloc(sizeof(float) * nin);
    meas = malloc(sizeof(float) * nin);
    gt = malloc(sizeof(float) * nvol);
    dout = malloc(sizeof(float) * nvol);
    grad = malloc(sizeof(float) * head.num_params);
    shift = malloc(sizeof(float) * (size_t)V * D * 2);
    if (!input || !meas || !gt || !dout || !grad || !shift) {
        slfm_fail("out of memory");
        goto fail;
    }
    for (size_t i = 0; i < (size_t)V * D * 2; i++)
        shift[i] = psf->centroid[i] * (float)psf->optics.scan / (float)psf->optics.nnum;
    log = fopen(log_path, "w");
    if (!log) {
        slfm_fail_errno("%s", log_path);
        goto fail;
    }
    fprintf(log, "step,loss,step_seconds,elapsed_seconds,lr\n");
    slfm_rng rng;
    slfm_rng_seed(&rng, (uint64_t)seed * 7919u + 17u);
    const double start = cli_now_s();
    double ema = NAN;
    for (int s = 1; s <= steps; s++) {
        const double t0 = cli_now_s();
        double loss;
        if (cosine)
            adam.lr = slfm_lr_cosine(lr, lr_final, s - 1, steps);
        if (slfm_sim_train_next(src, &rng, input, meas, NULL, gt) != 0 ||
            slfm_fserenet_train_step(&base, &head, &adam, &acts, input, shift, gt, 100.0, grad, dout, &loss) != 0)
            goto fail;
        const double now = cli_now_s();
        fprintf(log, "%d,%.9g,%.4f,%.2f,%.9g\n", s, loss, now - t0, now - start, adam.lr);
        fflush(log);
        ema = isnan(ema) ? loss : 0.95 * ema + 0.05 * loss;
        if (!quiet)
            fprintf(stderr, "axial step %d/%d loss %.5g (avg %.5g) %.2f s/step\n", s, steps, loss, ema, (now - start) / s);
    }
    const char *slash = strrchr(base_path, '/');
    if (slfm_fserenet_save(&base, &head, base.trained, slash ? slash + 1 : base_path, output) != 0)
        goto fail;
    if (!quiet)
        fprintf(stderr, "slfm train: %s after %d axial steps (%.1f s)\n", output, steps, cli_now_s() - start);
    exit_code = 0;
    goto done;
fail:
    cli_fail("train", NULL);
done:
    if (log)
        fclose(log);
    free(input), free(meas), free(gt), free(dout), free(grad), free(shift);
    slfm_sim_train_source_free(src);
    slfm_projector_free(proj);
    slfm_fserenet_acts_free(&acts);
    slfm_adam_free(&adam);
    slfm_fserenet_head_free(&head);
    slfm_psf_free(psf);
    slfm_serenet_free(&base);
    return exit_code;
}
