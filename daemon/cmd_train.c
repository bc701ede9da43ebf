/* slfm train: self-supervised SeReNet training (recon/serenet_train.h) on simulated bubtub data or on
 * stored light fields, with a progress line, a CSV log, a PNG loss curve, and atomic checkpoints (every
 * N steps and on SIGINT / SIGTERM) from which a run resumes exactly. See docs/training.md. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/loss_plot.h"
#include "daemon/progress.h"
#include "daemon/psf_cache.h"
#include "recon/error.h"
#include "recon/fft_util.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/serenet_train.h"
#include "recon/serenet_train_data.h"
#include "sim/train_source.h"

#include <errno.h>
#include <jansson.h>
#include <math.h>
#include <omp.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static volatile sig_atomic_t stop_signal;

static void on_signal(int sig) { stop_signal = sig; }

/* What the data source is: stored with the checkpoint so that a resume rebuilds the same one. */
typedef struct {
    char kind[16];              /* "simulate" or "data" */
    slfm_sim_train_options sim;
    char data_dir[4096];
    slfm_stored_train_options stored;
    char preset[32];
    char psf[4096];
} data_spec;

static json_t *data_spec_json(const data_spec *d)
{
    json_t *o = json_object();
    json_object_set_new(o, "kind", json_string(d->kind));
    json_object_set_new(o, "preset", json_string(d->preset));
    json_object_set_new(o, "psf", json_string(d->psf));
    if (strcmp(d->kind, "simulate") == 0) {
        const slfm_sim_train_options *s = &d->sim;
        json_object_set_new(o, "sample", json_string(slfm_sample_kind_name(s->kind)));
        json_object_set_new(o, "volumes", json_integer(s->count));
        json_object_set_new(o, "size", json_integer(s->size));
        json_object_set_new(o, "seed", json_integer((json_int_t)s->seed));
        json_object_set_new(o, "photons_lo", json_real(s->photons_lo));
        json_object_set_new(o, "photons_hi", json_real(s->photons_hi));
        json_object_set_new(o, "scale_lo", json_real(s->scale_lo));
        json_object_set_new(o, "scale_hi", json_real(s->scale_hi));
        json_object_set_new(o, "read_offset", json_real(s->read_offset));
        json_object_set_new(o, "read_sigma", json_real(s->read_sigma));
        json_object_set_new(o, "input_noise_sigma", json_real(s->input_noise_sigma));
        json_object_set_new(o, "depth_overhang_um", json_real(s->depth_overhang_um));
        json_object_set_new(o, "blur_lo", json_real(s->blur_lo));
        json_object_set_new(o, "blur_hi", json_real(s->blur_hi));
    } else {
        json_object_set_new(o, "dir", json_string(d->data_dir));
        json_object_set_new(o, "scale_lo", json_real(d->stored.scale_lo));
        json_object_set_new(o, "scale_hi", json_real(d->stored.scale_hi));
        json_object_set_new(o, "mu", json_real(d->stored.mu));
        json_object_set_new(o, "input_noise_sigma", json_real(d->stored.input_noise_sigma));
    }
    return o;
}

static int data_spec_from_json(data_spec *d, const char *text, const char *source)
{
    json_t *o;
    if (slfm_json_parse_object(text, strlen(text), source, &o) != 0)
        return -1;
    const char *s;
    double v;
    long long i;
    int rc = 0;
    memset(d, 0, sizeof *d);
    slfm_sim_train_options_default(&d->sim);
    slfm_stored_train_options_default(&d->stored);
    if (slfm_json_string(o, "kind", true, source, &s) == 1)
        snprintf(d->kind, sizeof d->kind, "%s", s);
    else
        rc = -1;
    if (rc == 0 && slfm_json_string(o, "preset", false, source, &s) == 1)
        snprintf(d->preset, sizeof d->preset, "%s", s);
    if (rc == 0 && slfm_json_string(o, "psf", false, source, &s) == 1)
        snprintf(d->psf, sizeof d->psf, "%s", s);
    if (rc == 0 && strcmp(d->kind, "simulate") == 0) {
        slfm_sim_train_options *t = &d->sim;
        if (slfm_json_string(o, "sample", true, source, &s) != 1 || slfm_sample_kind_parse(s, &t->kind) != 0)
            rc = -1;
        if (rc == 0 && slfm_json_int(o, "volumes", true, source, &i) == 1)
            t->count = (int)i;
        if (rc == 0 && slfm_json_int(o, "size", true, source, &i) == 1)
            t->size = (int)i;
        if (rc == 0 && slfm_json_int(o, "seed", true, source, &i) == 1)
            t->seed = (uint64_t)i;
        struct { const char *k; double *p; } nums[] = {
            {"photons_lo", &t->photons_lo}, {"photons_hi", &t->photons_hi}, {"scale_lo", &t->scale_lo},
            {"scale_hi", &t->scale_hi}, {"read_offset", &t->read_offset}, {"read_sigma", &t->read_sigma},
            {"input_noise_sigma", &t->input_noise_sigma}};
        for (size_t k = 0; rc == 0 && k < sizeof nums / sizeof nums[0]; k++)
            if (slfm_json_number(o, nums[k].k, true, source, &v) == 1)
                *nums[k].p = v;
            else
                rc = -1;
        /* Absent in checkpoints written before the option existed: those runs had none. */
        if (rc == 0) {
            const int got = slfm_json_number(o, "depth_overhang_um", false, source, &v);
            if (got < 0)
                rc = -1;
            else if (got == 1)
                t->depth_overhang_um = v;
        }
        /* Likewise: older runs had the default blur range. */
        for (int k = 0; rc == 0 && k < 2; k++) {
            const int got = slfm_json_number(o, k ? "blur_hi" : "blur_lo", false, source, &v);
            if (got < 0)
                rc = -1;
            else if (got == 1)
                *(k ? &t->blur_hi : &t->blur_lo) = v;
        }
    } else if (rc == 0 && strcmp(d->kind, "data") == 0) {
        if (slfm_json_string(o, "dir", true, source, &s) == 1)
            snprintf(d->data_dir, sizeof d->data_dir, "%s", s);
        else
            rc = -1;
        struct { const char *k; double *p; } nums[] = {{"scale_lo", &d->stored.scale_lo},
                                                      {"scale_hi", &d->stored.scale_hi},
                                                      {"mu", &d->stored.mu},
                                                      {"input_noise_sigma", &d->stored.input_noise_sigma}};
        for (size_t k = 0; rc == 0 && k < sizeof nums / sizeof nums[0]; k++)
            if (slfm_json_number(o, nums[k].k, true, source, &v) == 1)
                *nums[k].p = v;
            else
                rc = -1;
    } else if (rc == 0) {
        rc = slfm_fail("%s: data kind '%s' is neither 'simulate' nor 'data'", source, d->kind);
    }
    json_decref(o);
    return rc;
}

/* "bubtub", "bubtub:8", "beads:3". */
static int parse_simulate(const char *arg, slfm_sim_train_options *s)
{
    char name[32];
    const char *colon = strchr(arg, ':');
    size_t n = colon ? (size_t)(colon - arg) : strlen(arg);
    if (n >= sizeof name)
        return slfm_fail("--simulate '%s': expected KIND[:N]", arg);
    memcpy(name, arg, n);
    name[n] = '\0';
    if (slfm_sample_kind_parse(name, &s->kind) != 0)
        return slfm_error_prefix("--simulate");
    if (colon) {
        char *end;
        long v = strtol(colon + 1, &end, 10);
        if (end == colon + 1 || *end || v < 1 || v > 4096)
            return slfm_fail("--simulate '%s': N must be an integer in 1..4096", arg);
        s->count = (int)v;
    }
    return 0;
}

/* Keeps the CSV rows of steps <= last (a run resumed from a checkpoint redoes the later ones). */
static int trim_log(const char *path, long long last)
{
    char *text;
    size_t len;
    if (slfm_read_file(path, (size_t)1 << 30, &text, &len) != 0)
        return -1;
    size_t keep = 0;
    char *line = text;
    while (line < text + len) {
        char *nl = memchr(line, '\n', (size_t)(text + len - line));
        const size_t ll = nl ? (size_t)(nl - line + 1) : (size_t)(text + len - line);
        char *end;
        long long step = strtoll(line, &end, 10);
        if (end != line && step > last)
            break;
        keep += ll;
        line += ll;
    }
    const int rc = slfm_write_file_atomic(path, text, keep);
    free(text);
    return rc;
}

typedef struct {
    long long step;
    double loss, oracle;
} loss_point;

int cmd_train(int argc, char **argv)
{
    for (int i = 1; i < argc; i++)
        if (strcmp(argv[i], "--finetune-axial") == 0)
            return cmd_train_axial(argc, argv);
    const char *preset = "63x-1.4", *psf_path = NULL, *data_dir = NULL, *simulate = NULL, *resume = NULL;
    const char *output = NULL, *ckpt_path = NULL, *log_path = NULL, *plot_path = NULL, *config_path = NULL;
    const char *loss_name = NULL, *schedule = NULL, *photons = NULL, *blur = NULL, *cache_dir = NULL, *init = NULL;
    const char *init_model = NULL;
    int views_per_step = 0, patch = 0, steps = 0, threads = 0, ckpt_every = 100, sim_size = 0;
    int seed = -1;
    double lr = 0, lr_final = -1, mu = NAN, sigma = NAN, nonneg = -1, input_noise = -1, overhang = NAN;
    bool quiet = false;
    cli_option options[] = {
        {"preset", 'p', CLI_STRING, &preset, "optics preset of the PSF (default 63x-1.4)", false},
        {"psf", 0, CLI_STRING, &psf_path, "PSF file (psf.tif; default: the preset's, generated or cached)", false},
        {"psf-cache", 0, CLI_STRING, &cache_dir, "PSF cache directory (default $SLFM_CACHE_DIR or ~/.cache/slfm)", false},
        {"data", 0, CLI_STRING, &data_dir, "directory of stored light fields (views TIFFs) to crop", false},
        {"simulate", 0, CLI_STRING, &simulate, "KIND[:N]: N simulated volumes (bubtub, beads, bubbles, tubes)", false},
        {"sim-size", 0, CLI_INT, &sim_size, "lateral volume-grid size of each simulated volume (default 277)", false},
        {"sim-depth-overhang", 0, CLI_DOUBLE, &overhang, "um: simulated objects also placed this far beyond the depth range's ends (default 0)", false},
        {"sim-blur", 0, CLI_STRING, &blur, "bubtub's blur factor range LO:HI (sim/sample.h; default 0.5:3, the seed's)", false},
        {"photons", 0, CLI_STRING, &photons, "simulated peak photons LO:HI, log-uniform (default 200:3000)", false},
        {"config", 'c', CLI_STRING, &config_path, "training config JSON (e.g. from slfm noise-estimate)", false},
        {"views-per-step", 'k', CLI_INT, &views_per_step, "views compared per step (default 13)", false},
        {"patch", 0, CLI_INT, &patch, "patch side in measurement pixels (default 32)", false},
        {"steps", 0, CLI_INT, &steps, "total steps (default 1000; with --resume: where to stop)", false},
        {"seed", 0, CLI_INT, &seed, "seed of the weights, view choices and data (default 1)", false},
        {"lr", 0, CLI_DOUBLE, &lr, "Adam learning rate (default 1e-4)", false},
        {"lr-final", 0, CLI_DOUBLE, &lr_final, "final learning rate of the cosine schedule (default 1e-5)", false},
        {"schedule", 0, CLI_STRING, &schedule, "learning-rate schedule: constant (default) or cosine", false},
        {"init", 0, CLI_STRING, &init, "initial weights: default (PyTorch's, zero biases) or refocus (shift-and-add)", false},
        {"init-model", 0, CLI_STRING, &init_model, "start a new run from this model's weights (fresh optimiser; e.g. another patch size)", false},
        {"loss", 0, CLI_STRING, &loss_name, "nll-mpg (default), l1 or mse", false},
        {"mu", 0, CLI_DOUBLE, &mu, "camera offset in ADU for the loss (default: config, else 100)", false},
        {"sigma", 0, CLI_DOUBLE, &sigma, "read noise in ADU for the loss (default: config, else 2)", false},
        {"nonneg", 0, CLI_DOUBLE, &nonneg, "weight of the non-negativity penalty (default 1000)", false},
        {"input-noise", 0, CLI_DOUBLE, &input_noise, "sigma of the Gaussian noise added to the input (default 3)", false},
        {"resume", 0, CLI_STRING, &resume, "continue from this checkpoint (its settings are used)", false},
        {"checkpoint", 0, CLI_STRING, &ckpt_path, "checkpoint file (default: OUTPUT with .ckpt.safetensors)", false},
        {"checkpoint-every", 0, CLI_INT, &ckpt_every, "steps between checkpoints (default 100)", false},
        {"log", 0, CLI_STRING, &log_path, "CSV log (default: OUTPUT with .csv)", false},
        {"plot", 0, CLI_STRING, &plot_path, "PNG loss curve (default: OUTPUT with .png)", false},
        {"threads", 't', CLI_INT, &threads, "worker threads (0: all cores)", false},
        {"quiet", 'q', CLI_FLAG, &quiet, "no progress line", false},
        {"output", 'o', CLI_STRING, &output, "trained model (safetensors)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "train",
                     .usage = "--preset P --data DIR|--simulate bubtub[:N] [--views-per-step K] [--patch PX] "
                              "[--steps N] [--seed S] [--resume ckpt] -o model.safetensors",
                     .options = options};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!output) {
        fprintf(stderr, "slfm train: missing -o model.safetensors\nusage: slfm train %s\n", spec.usage);
        return 2;
    }
    if (threads < 0 || ckpt_every < 1 || steps < 0) {
        fprintf(stderr, "slfm train: --threads, --steps must be >= 0 and --checkpoint-every >= 1\n");
        return 2;
    }
    /* Estimated FFT plans: measured ones let the simulated data and the projection differ from process to
     * process (recon/fft_util.h), and training promises the same weights for the same seed. */
    slfm_fft_default_reproducible();
    if (threads > 0)
        omp_set_num_threads(threads);
    static const char *const run_options[] = {"data", "simulate", "sim-size", "sim-depth-overhang", "sim-blur", "photons", "config",
                                              "views-per-step", "patch", "seed", "lr", "lr-final", "schedule", "init",
                                              "init-model", "loss", "mu", "sigma", "nonneg", "input-noise", NULL};
    if (resume) {
        for (int i = 0; run_options[i]; i++)
            if (cli_option_seen(&spec, run_options[i])) {
                fprintf(stderr, "slfm train: --%s cannot be combined with --resume (the checkpoint's settings are used)\n",
                        run_options[i]);
                return 2;
            }
    } else if (!!data_dir == !!simulate) {
        fprintf(stderr, "slfm train: give exactly one of --data DIR and --simulate KIND[:N]\n");
        return 2;
    } else if (!isnan(overhang) && (!simulate || !(overhang >= 0 && overhang <= 1000))) {
        fprintf(stderr, "slfm train: --sim-depth-overhang %g: %s\n", overhang,
                simulate ? "must be in [0, 1000] um" : "only applies to --simulate");
        return 2;
    }
    if (!resume && blur && !simulate) {
        fprintf(stderr, "slfm train: --sim-blur only applies to --simulate bubtub\n");
        return 2;
    }

    /* Derived file names. */
    char stem[4096], ckpt_buf[4200], log_buf[4200], plot_buf[4200];
    snprintf(stem, sizeof stem, "%s", output);
    char *dot = strrchr(stem, '.');
    if (dot && !strchr(dot, '/') && strcmp(dot, ".safetensors") == 0)
        *dot = '\0';
    snprintf(ckpt_buf, sizeof ckpt_buf, "%s.ckpt.safetensors", stem);
    snprintf(log_buf, sizeof log_buf, "%s.csv", stem);
    snprintf(plot_buf, sizeof plot_buf, "%s.png", stem);
    if (!ckpt_path)
        ckpt_path = ckpt_buf;
    if (!log_path)
        log_path = log_buf;
    if (!plot_path)
        plot_path = plot_buf;

    /* Configuration: defaults, then the config file, then the options; or the checkpoint's. */
    slfm_train_config cfg;
    slfm_train_config_default(&cfg);
    data_spec ds;
    memset(&ds, 0, sizeof ds);
    slfm_sim_train_options_default(&ds.sim);
    slfm_stored_train_options_default(&ds.stored);
    char *extra = NULL;
    if (resume) {
        if (slfm_checkpoint_read_config(resume, &cfg, &extra) != 0)
            return cli_fail("train", NULL);
        if (!extra || data_spec_from_json(&ds, extra, resume) != 0) {
            if (!extra)
                slfm_fail("%s: the checkpoint does not describe its data source (metadata 'extra')", resume);
            free(extra);
            return cli_fail("train", NULL);
        }
        free(extra);
        extra = NULL;
        if (!cli_option_seen(&spec, "psf") && ds.psf[0])
            psf_path = ds.psf;
        if (!cli_option_seen(&spec, "preset") && ds.preset[0])
            preset = ds.preset;
    } else {
        if (config_path) {
            char *text;
            size_t len;
            if (slfm_read_file(config_path, (size_t)1 << 20, &text, &len) != 0)
                return cli_fail("train", NULL);
            json_t *root;
            rc = slfm_json_parse_object(text, len, config_path, &root);
            free(text);
            if (rc != 0)
                return cli_fail("train", NULL);
            json_t *tr = json_object_get(root, "train");
            char *sub = tr ? json_dumps(tr, JSON_COMPACT) : NULL;
            rc = sub ? slfm_train_config_from_json(&cfg, sub, config_path) : 0;
            free(sub);
            json_t *noise = json_object_get(root, "noise");
            double v;
            if (rc == 0 && noise) {
                if (slfm_json_number(noise, "mu", false, config_path, &v) == 1)
                    cfg.loss.mu = v, ds.stored.mu = v;
                if (slfm_json_number(noise, "sigma", false, config_path, &v) == 1)
                    cfg.loss.sigma = v;
            }
            json_decref(root);
            if (rc != 0)
                return cli_fail("train", NULL);
        }
        if (views_per_step)
            cfg.views_per_step = views_per_step;
        if (patch)
            cfg.patch = patch;
        if (seed >= 0)
            cfg.seed = (uint64_t)seed;
        if (lr > 0)
            cfg.lr = lr;
        if (lr_final >= 0)
            cfg.lr_final = lr_final;
        if (schedule) {
            if (strcmp(schedule, "cosine") == 0)
                cfg.schedule = SLFM_LR_COSINE;
            else if (strcmp(schedule, "constant") == 0)
                cfg.schedule = SLFM_LR_CONSTANT;
            else {
                fprintf(stderr, "slfm train: --schedule '%s': constant or cosine\n", schedule);
                return 2;
            }
        }
        if (init) {
            if (strcmp(init, "refocus") == 0)
                cfg.init = SLFM_INIT_REFOCUS;
            else if (strcmp(init, "default") == 0)
                cfg.init = SLFM_INIT_DEFAULT;
            else {
                fprintf(stderr, "slfm train: --init '%s': default or refocus\n", init);
                return 2;
            }
        }
        if (loss_name && slfm_loss_kind_parse(loss_name, &cfg.loss.kind) != 0)
            return cli_fail("train", "--loss");
        if (!isnan(mu))
            cfg.loss.mu = mu, ds.stored.mu = mu;
        if (!isnan(sigma))
            cfg.loss.sigma = sigma;
        if (nonneg >= 0)
            cfg.nonneg_weight = nonneg;
        if (steps)
            cfg.total_steps = steps;
        snprintf(ds.preset, sizeof ds.preset, "%s", preset);
        if (psf_path)
            snprintf(ds.psf, sizeof ds.psf, "%s", psf_path);
        if (simulate) {
            snprintf(ds.kind, sizeof ds.kind, "simulate");
            ds.sim.seed = cfg.seed * 1000003ull + 1000;
            if (parse_simulate(simulate, &ds.sim) != 0)
                return cli_fail("train", NULL);
            if (sim_size)
                ds.sim.size = sim_size;
            if (!isnan(overhang))
                ds.sim.depth_overhang_um = overhang;
            if (photons && cli_parse_range(photons, "--photons", false, &ds.sim.photons_lo, &ds.sim.photons_hi) != 0)
                return cli_fail("train", NULL);
            if (blur && cli_parse_range(blur, "--sim-blur", true, &ds.sim.blur_lo, &ds.sim.blur_hi) != 0)
                return cli_fail("train", NULL);
            if (blur && ds.sim.kind != SLFM_SAMPLE_BUBTUB) {
                fprintf(stderr, "slfm train: --sim-blur only applies to --simulate bubtub (the other kinds are not blurred)\n");
                return 2;
            }
            /* The simulated camera is the loss's camera. */
            ds.sim.read_offset = cfg.loss.mu;
            ds.sim.read_sigma = cfg.loss.sigma;
            if (input_noise >= 0)
                ds.sim.input_noise_sigma = input_noise;
        } else {
            snprintf(ds.kind, sizeof ds.kind, "data");
            snprintf(ds.data_dir, sizeof ds.data_dir, "%s", data_dir);
            if (input_noise >= 0)
                ds.stored.input_noise_sigma = input_noise;
        }
    }
    if (resume && steps)
        cfg.total_steps = steps > cfg.total_steps ? steps : cfg.total_steps;
    const long long target = resume && steps ? steps : cfg.total_steps;

    /* PSF. */
    double t0 = cli_now_s();
    slfm_psf *psf = NULL;
    if (psf_path) {
        if (slfm_psf_load(psf_path, &psf) != 0)
            return cli_fail("train", NULL);
    } else {
        slfm_optics o;
        if (slfm_optics_preset(preset, &o) != 0)
            return cli_fail("train", NULL);
        slfm_psf_options po;
        slfm_psf_options_default(&po);
        cli_progress bar;
        cli_progress_init(&bar, "psf");
        slfm_progress prog = {quiet ? NULL : cli_progress_hook, &bar};
        bool cached;
        char path[4200];
        if (psf_cache_get(&o, &po, cache_dir, true, &prog, &psf, &cached, path, sizeof path) != 0)
            return cli_fail("train", NULL);
    }
    if (!quiet)
        fprintf(stderr, "slfm train: PSF %s: %d views x %d depths (%.1f s)\n", psf_path ? psf_path : preset, psf->nviews,
                psf->ndepths, cli_now_s() - t0);

    slfm_serenet_trainer *tr = NULL;
    slfm_sim_train_source *sim = NULL;
    slfm_stored_train_source *stored = NULL;
    slfm_train_source src;
    FILE *log = NULL;
    loss_point *curve = NULL;
    size_t ncurve = 0, capcurve = 0;
    int exit_code = 1;
    t0 = cli_now_s();
    slfm_serenet start_net;
    memset(&start_net, 0, sizeof start_net);
    if (init_model) {
        if (init) {
            fprintf(stderr, "slfm train: --init and --init-model exclude each other\n");
            exit_code = 2;
            goto done;
        }
        if (slfm_serenet_load(init_model, &start_net) != 0)
            goto fail;
        if (!quiet)
            fprintf(stderr, "slfm train: starting from the weights of %s\n", init_model);
    }
    rc = slfm_trainer_create(&cfg, psf, init_model ? &start_net : NULL, &tr);
    if (init_model)
        slfm_serenet_free(&start_net);
    if (rc != 0)
        goto fail;
    if (strcmp(ds.kind, "simulate") == 0) {
        if (slfm_sim_train_source_create(&ds.sim, psf, slfm_trainer_projector(tr), cfg.patch, &sim) != 0)
            goto fail;
        src = slfm_sim_train_source_iface(sim);
    } else {
        if (slfm_stored_train_source_create(&ds.stored, ds.data_dir, slfm_trainer_net(tr), cfg.patch, &stored) != 0)
            goto fail;
        src = slfm_stored_train_source_iface(stored);
    }
    json_t *dj = data_spec_json(&ds);
    extra = slfm_json_dump(dj);
    json_decref(dj);
    if (!extra)
        goto fail;
    if (resume) {
        if (slfm_trainer_load_checkpoint(tr, resume, NULL) != 0)
            goto fail;
        if (access(log_path, F_OK) == 0 && trim_log(log_path, slfm_trainer_steps_done(tr)) != 0)
            goto fail;
        /* The loss curve so far, from the log. */
        char *text;
        size_t len;
        if (access(log_path, F_OK) == 0 && slfm_read_file(log_path, (size_t)1 << 30, &text, &len) == 0) {
            for (char *line = text; line && *line;) {
                char *end;
                long long s = strtoll(line, &end, 10);
                if (end != line && *end == ',') {
                    /* step,loss,data_loss,nonneg_loss,oracle_loss,... */
                    char *q = end + 1;
                    double l = strtod(q, &q), o = NAN;
                    for (int f = 0; f < 3 && q && *q == ','; f++)
                        o = strtod(q + 1, &q);
                    if (ncurve == capcurve) {
                        capcurve = capcurve ? 2 * capcurve : 1024;
                        curve = realloc(curve, sizeof *curve * capcurve);
                    }
                    curve[ncurve++] = (loss_point){s, l, o};
                }
                line = strchr(line, '\n');
                if (line)
                    line++;
            }
            free(text);
        }
    }
    const bool fresh_log = !resume || access(log_path, F_OK) != 0;
    log = fopen(log_path, fresh_log ? "w" : "a");
    if (!log) {
        slfm_fail_errno("%s", log_path);
        goto fail;
    }
    if (fresh_log)
        fprintf(log, "step,loss,data_loss,nonneg_loss,oracle_loss,lr,step_seconds,data_seconds,forward_seconds,project_seconds,"
                     "backward_seconds,elapsed_seconds\n");
    if (!quiet)
        fprintf(stderr, "slfm train: %s, patch %d, %d of %d views per step, %s (mu %g, sigma %g), steps %lld -> %lld "
                        "(setup %.1f s)\n",
                ds.kind, cfg.patch, cfg.views_per_step, psf->nviews, slfm_loss_kind_name(cfg.loss.kind), cfg.loss.mu,
                cfg.loss.sigma, slfm_trainer_steps_done(tr), target, cli_now_s() - t0);

    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    const double start = cli_now_s();
    const long long first = slfm_trainer_steps_done(tr);
    double ema = NAN;
    while (slfm_trainer_steps_done(tr) < target && !stop_signal) {
        const double s0 = cli_now_s();
        slfm_train_stats st;
        memset(&st, 0, sizeof st);
        if (slfm_trainer_step_source(tr, &src, &st) != 0)
            goto fail;
        const double now = cli_now_s(), dt = now - s0;
        fprintf(log, "%lld,%.9g,%.9g,%.9g,%.9g,%.6g,%.4f,%.4f,%.4f,%.4f,%.4f,%.2f\n", st.step, st.loss, st.data_loss,
                st.nonneg_loss, st.oracle_loss, st.lr, dt, st.seconds_data, st.seconds_forward, st.seconds_project, st.seconds_backward,
                now - start);
        fflush(log);
        if (ncurve == capcurve) {
            capcurve = capcurve ? 2 * capcurve : 1024;
            loss_point *nc = realloc(curve, sizeof *curve * capcurve);
            if (!nc) {
                slfm_fail("out of memory");
                goto fail;
            }
            curve = nc;
        }
        curve[ncurve++] = (loss_point){st.step, st.loss, st.oracle_loss};
        ema = isnan(ema) ? st.loss : 0.98 * ema + 0.02 * st.loss;
        const double rate = (double)(st.step - first) / (now - start);
        if (!quiet) {
            const double eta = rate > 0 ? (double)(target - st.step) / rate : -1;
            char truth[48] = "";
            if (isfinite(st.oracle_loss))
                snprintf(truth, sizeof truth, ", truth %.5g", st.oracle_loss);
            fprintf(stderr, "step %lld/%lld loss %.5g (data %.5g%s, avg %.5g) %.3f steps/s ETA %dh%02dm\n", st.step,
                    target, st.loss, st.data_loss, truth, ema, rate, (int)(eta / 3600), ((int)eta / 60) % 60);
        }
        if (st.step % ckpt_every == 0 || st.step == target) {
            if (slfm_trainer_save_checkpoint(tr, ckpt_path, extra) != 0)
                goto fail;
            long long *xs = malloc(sizeof(long long) * (ncurve ? ncurve : 1));
            double *ys = malloc(sizeof(double) * (ncurve ? ncurve : 1)), *fl = malloc(sizeof(double) * (ncurve ? ncurve : 1));
            if (xs && ys && fl) {
                bool have_floor = false;
                for (size_t i = 0; i < ncurve; i++) {
                    xs[i] = curve[i].step, ys[i] = curve[i].loss, fl[i] = curve[i].oracle;
                    have_floor |= isfinite(fl[i]);
                }
                if (loss_plot_write(plot_path, xs, ys, have_floor ? fl : NULL, ncurve, "SERENET TRAINING LOSS") != 0)
                    fprintf(stderr, "slfm train: warning: %s\n", slfm_error());
            }
            free(xs);
            free(ys);
            free(fl);
        }
    }
    if (stop_signal) {
        if (slfm_trainer_save_checkpoint(tr, ckpt_path, extra) != 0)
            goto fail;
        fprintf(stderr, "slfm train: signal %d: checkpoint %s at step %lld; continue with --resume %s\n",
                (int)stop_signal, ckpt_path, slfm_trainer_steps_done(tr), ckpt_path);
        exit_code = 130;
    } else {
        if (slfm_trainer_save_model(tr, output) != 0)
            goto fail;
        if (!quiet)
            fprintf(stderr, "slfm train: %s after %lld steps (%.1f s)\n", output, slfm_trainer_steps_done(tr),
                    cli_now_s() - start);
        exit_code = 0;
    }
    goto done;
fail:
    cli_fail("train", NULL);
    exit_code = 1;
done:
    if (log)
        fclose(log);
    free(curve);
    free(extra);
    slfm_sim_train_source_free(sim);
    slfm_stored_train_source_free(stored);
    slfm_trainer_free(tr);
    slfm_psf_free(psf);
    return exit_code;
}
