/* slfm train-twnet: self-supervised training of TW-Net (recon/twnet_train.h) on the centre views of
 * stored or simulated light fields. A separate command from SeReNet's `slfm train`: different data,
 * loss and network. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/motion_sim.h"
#include "daemon/progress.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/rng.h"
#include "recon/tiff_io.h"
#include "recon/twnet_train.h"

#include <dirent.h>
#include <jansson.h>
#include <stdbool.h>
#include <math.h>
#include <signal.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static volatile sig_atomic_t stop_requested;
static void on_signal(int sig)
{
    (void)sig;
    stop_requested = 1;
}

/* Whether a stored view is known to be motion-free: its description (the simulator's metadata) has a
 * "motion" record whose every frame has zero rigid and zero peak non-rigid displacement. A view without
 * that record (a real recording) is not assumed still. */
static bool description_says_still(const char *description)
{
    if (!description)
        return false;
    json_error_t err;
    json_t *o = json_loads(description, 0, &err);
    if (!o)
        return false;
    json_t *frames = json_object_get(json_object_get(o, "motion"), "frames");
    bool still = json_is_array(frames) && json_array_size(frames) > 0;
    for (size_t i = 0; still && i < json_array_size(frames); i++) {
        json_t *f = json_array_get(frames, i), *rigid = json_object_get(f, "rigid_px");
        const double peak = json_number_value(json_object_get(f, "peak_px"));
        still = json_is_number(json_object_get(f, "peak_px")) && peak == 0 && json_is_array(rigid);
        for (size_t k = 0; still && k < json_array_size(rigid); k++)
            still = json_number_value(json_array_get(rigid, k)) == 0;
    }
    json_decref(o);
    return still;
}

/* The centre view of a light-field TIFF (nnum^2 pages, nnum odd: page (c, c)), or the only page of a
 * single-page TIFF. */
static int load_centre_view(const char *path, slfm_twnet_dataset *d, int *count)
{
    slfm_tiff_info info;
    if (slfm_tiff_read_info(path, &info) != 0)
        return -1;
    int nnum = (int)lround(sqrt((double)info.pages)), page;
    if (info.pages == 1)
        page = 0;
    else if (nnum * nnum == info.pages && nnum % 2 == 1)
        page = (nnum / 2) * nnum + nnum / 2;
    else {
        slfm_tiff_info_free(&info);
        return slfm_fail("%s: %d pages: expected one view or a light field of nnum^2 views (nnum odd)", path,
                         info.pages);
    }
    if (info.height % 3 || info.width % 3) {
        slfm_tiff_info_free(&info);
        return slfm_fail("%s: views of %dx%d are not made of whole 3x3 scans", path, info.height, info.width);
    }
    float *view = malloc(sizeof(float) * (size_t)info.height * info.width);
    if (!view) {
        slfm_tiff_info_free(&info);
        return slfm_fail("%s: out of memory", path);
    }
    if (slfm_tiff_read_pages_f32(path, page, 1, view, &info) != 0 ||
        slfm_twnet_dataset_add(d, view, info.height, info.width, description_says_still(info.description)) != 0) {
        free(view);
        slfm_tiff_info_free(&info);
        return slfm_error_prefix("%s", path);
    }
    slfm_tiff_info_free(&info);
    (*count)++;
    return 0;
}

static int cmp_str(const void *a, const void *b) { return strcmp(*(char *const *)a, *(char *const *)b); }

/* A file, or every *.tif / *.tiff in a directory and its subdirectories (sorted, so the order and hence
 * the training run do not depend on the file system). */
static int load_path(const char *path, slfm_twnet_dataset *d, int *count, int depth)
{
    struct stat st;
    if (stat(path, &st) != 0)
        return slfm_fail_errno("%s", path);
    if (!S_ISDIR(st.st_mode))
        return load_centre_view(path, d, count);
    if (depth > 4)
        return 0;
    DIR *dir = opendir(path);
    if (!dir)
        return slfm_fail_errno("%s", path);
    char **names = NULL;
    size_t n = 0, cap = 0;
    struct dirent *e;
    int rc = 0;
    while ((e = readdir(dir))) {
        if (e->d_name[0] == '.')
            continue;
        if (n == cap) {
            cap = cap ? 2 * cap : 64;
            char **g = realloc(names, sizeof *g * cap);
            if (!g) {
                rc = slfm_fail("out of memory");
                break;
            }
            names = g;
        }
        size_t len = strlen(path) + strlen(e->d_name) + 2;
        names[n] = malloc(len);
        if (!names[n]) {
            rc = slfm_fail("out of memory");
            break;
        }
        snprintf(names[n], len, "%s/%s", path, e->d_name);
        n++;
    }
    closedir(dir);
    qsort(names, n, sizeof *names, cmp_str);
    for (size_t i = 0; i < n && rc == 0; i++) {
        struct stat s2;
        const char *nm = names[i];
        size_t len = strlen(nm);
        if (stat(nm, &s2) != 0)
            continue;
        if (S_ISDIR(s2.st_mode))
            rc = load_path(nm, d, count, depth + 1);
        else if ((len > 4 && strcmp(nm + len - 4, ".tif") == 0) || (len > 5 && strcmp(nm + len - 5, ".tiff") == 0))
            rc = load_centre_view(nm, d, count);
    }
    for (size_t i = 0; i < n; i++)
        free(names[i]);
    free(names);
    return rc;
}

/* Simulated training views: the centre view of moving (75 %) and static (25 %) samples with random
 * content, photon level and motion; optionally kept as TIFFs in save_dir for later runs. */
typedef struct {
    int count, lenslets, seed;
    const char *save_dir, *psf_path, *preset;
    slfm_sample_kind kinds[8];  /* drawn uniformly from this list (default bubtub twice, beads, tubes, bubbles) */
    int nkinds;
    int motion;                 /* 0: any (static, rigid, non-rigid, both at 1/4 each); 1: static only;
                                 * 2: moving only (rigid, non-rigid, both at 1/3 each) */
} sim_request;

/* --sim-kinds: a comma-separated list of sample kinds (repeats weight a kind). */
static int parse_sim_kinds(const char *list, sim_request *rq)
{
    rq->nkinds = 0;
    const char *p = list;
    while (*p) {
        const char *e = strchr(p, ',');
        size_t len = e ? (size_t)(e - p) : strlen(p);
        char name[32];
        if (len == 0 || len >= sizeof name || rq->nkinds == 8)
            return slfm_fail("--sim-kinds '%s': expected up to 8 comma-separated kinds (bubtub, beads, tubes, bubbles)",
                             list);
        memcpy(name, p, len);
        name[len] = 0;
        if (slfm_sample_kind_parse(name, &rq->kinds[rq->nkinds]) != 0)
            return slfm_error_prefix("--sim-kinds");
        rq->nkinds++;
        p += len + (e ? 1 : 0);
        if (e && !*p)
            return slfm_fail("--sim-kinds '%s': trailing comma", list);
    }
    if (rq->nkinds == 0)
        return slfm_fail("--sim-kinds: empty list");
    return 0;
}

static int simulate_views(const sim_request *rq, slfm_twnet_dataset *d, int *count)
{
    slfm_optics o;
    if (slfm_optics_preset(rq->preset, &o) != 0)
        return -1;
    slfm_psf *psf;
    const double t0 = cli_now_s();
    if (motion_sim_psf(&o, rq->psf_path, &psf) != 0)
        return -1;
    const int centre = motion_sim_view_index(psf, 0, 0);
    if (centre < 0) {
        slfm_psf_free(psf);
        return slfm_fail("the PSF has no centre view");
    }
    fprintf(stderr, "slfm train-twnet: PSF ready (%.1f s); simulating %d centre views of %d lenslets\n",
            cli_now_s() - t0, rq->count, rq->lenslets);
    if (rq->save_dir && slfm_mkdir_p(rq->save_dir) != 0) {
        slfm_psf_free(psf);
        return -1;
    }
    motion_sim *ms;
    if (motion_sim_create(&o, psf, rq->lenslets, &centre, 1, &ms) != 0) {
        slfm_psf_free(psf);
        return -1;
    }
    slfm_rng root;
    slfm_rng_seed(&root, (uint64_t)rq->seed);
    int rc = 0;
    for (int i = 0; i < rq->count && rc == 0 && !stop_requested; i++) {
        slfm_rng r = slfm_rng_fork(&root, (uint64_t)i);
        motion_sim_options so;
        motion_sim_options_default(&so);
        so.lenslets = rq->lenslets;
        so.sample.kind = rq->kinds[slfm_rng_below(&r, (uint32_t)rq->nkinds)];
        so.sample.seed = slfm_rng_u64(&r) >> 1;
        so.noise_seed = slfm_rng_u64(&r);
        so.photons = exp(slfm_rng_range(&r, log(100.0), log(3000.0)));
        /* 0 static, 1 rigid, 2 non-rigid, 3 both */
        const int motion = rq->motion == 0 ? (int)slfm_rng_below(&r, 4)
                           : rq->motion == 1 ? 0 : 1 + (int)slfm_rng_below(&r, 3);
        so.motion.seed = slfm_rng_u64(&r) >> 1;
        so.motion.rigid_px = motion & 1 ? slfm_rng_range(&r, 1, 8) : 0;
        so.motion.nonrigid_px = motion & 2 ? slfm_rng_range(&r, 1, 6) : 0;
        motion_sim_result res;
        const double ts = cli_now_s();
        if (motion_sim_run(ms, &so, &res) != 0) {
            rc = -1;
            break;
        }
        float *view = malloc(sizeof(float) * (size_t)res.height * res.width);
        if (!view) {
            motion_sim_result_free(&res);
            rc = slfm_fail("out of memory");
            break;
        }
        memcpy(view, res.moving, sizeof(float) * (size_t)res.height * res.width);
        if (rq->save_dir) {
            char path[4200];
            snprintf(path, sizeof path, "%s/sim-%04d.tif", rq->save_dir, i);
            char *desc = slfm_json_dump(res.meta);
            slfm_tiff_write_options wo = {.type = SLFM_PIXEL_F32, .description = desc};
            rc = slfm_tiff_write(path, view, 1, res.height, res.width, &wo);
            free(desc);
        }
        if (rc == 0)
            rc = slfm_twnet_dataset_add(d, view, res.height, res.width,
                                        so.motion.rigid_px == 0 && so.motion.nonrigid_px == 0);
        else
            free(view);
        if (rc == 0)
            (*count)++;
        fprintf(stderr, "slfm train-twnet: simulated view %d/%d (%s, %.0f photons, rigid %.1f px, non-rigid %.1f px) in %.1f s\n",
                i + 1, rq->count, slfm_sample_kind_name(so.sample.kind), so.photons, so.motion.rigid_px,
                so.motion.nonrigid_px, cli_now_s() - ts);
        motion_sim_result_free(&res);
    }
    motion_sim_free(ms);
    slfm_psf_free(psf);
    return rc;
}

static int save_model(const slfm_twnet_trainer *t, const char *path)
{
    char *cfg = slfm_twnet_train_config_json(&t->config);
    char step[32];
    snprintf(step, sizeof step, "%lld", t->step);
    /* A model trained on compensated views must be run on them: the corrector reads this entry. */
    char comp[128];
    const slfm_tw_adaptive_params *ap = &t->config.adaptive;
    snprintf(comp, sizeof comp, "{\"window\": %d, \"kappa\": %.9g}", ap->window, (double)ap->kappa);
    const bool compensated = t->config.target_adaptive && ap->compensate;
    const char *meta[] = {"training_config", cfg ? cfg : "", "training_steps", step,
                          compensated ? "motion_compensation" : NULL, comp, NULL};
    int rc = slfm_twnet_save(&t->net, path, meta);
    free(cfg);
    return rc;
}

int cmd_train_twnet(int argc, char **argv)
{
    slfm_twnet_train_config c;
    slfm_twnet_train_defaults(&c);
    const char *output = NULL, *resume = NULL, *ckpt_path = NULL, *log_path = NULL;
    int steps = (int)c.steps, crop = c.crop, batch = c.batch, seed = (int)c.seed, every = 500, print_every = 10;
    sim_request sim = {.count = 0, .lenslets = 51, .seed = 1000, .preset = "63x-1.4",
                       .kinds = {SLFM_SAMPLE_BUBTUB, SLFM_SAMPLE_BUBTUB, SLFM_SAMPLE_BEADS, SLFM_SAMPLE_TUBES,
                                 SLFM_SAMPLE_BUBBLES},
                       .nkinds = 5};
    const char *sim_kinds = NULL, *sim_motion = "any";
    double lr = c.lr, reg = c.reg_weight, thr = c.outlier_threshold, tail = c.tail_bias, sub_r = c.substitute_r;
    double still_fraction = c.still_fraction, reg_out = c.reg_weight_outliers, kappa = c.temporal_kappa;
    int window = c.temporal_window;
    const char *still_views = "input", *outlier_test = "spatial", *target = "outliers";
    int adaptive_window = c.adaptive.window, adaptive_smooth = c.adaptive.smooth;
    double adaptive_kappa = c.adaptive.kappa, adaptive_blur = c.adaptive.blur_weight;
    bool adaptive_compensate = c.adaptive.compensate;
    cli_option options[] = {
        {"steps", 0, CLI_INT, &steps, "train until this many steps in total (default 2000)", false},
        {"crop", 0, CLI_INT, &crop, "crop side in lenslets, a multiple of 16 (default 48: 144 x 144 pixels)", false},
        {"batch", 0, CLI_INT, &batch, "crops per step (default 8)", false},
        {"lr", 0, CLI_DOUBLE, &lr, "Adam learning rate (default 1e-3; betas 0.9, 0.999, eps 1e-8)", false},
        {"reg", 0, CLI_DOUBLE, &reg, "weight of the -log r regulariser (default 1e-3)", false},
        {"reg-outliers", 0, CLI_DOUBLE, &reg_out, "weight of the -log r regulariser on the target's outliers (default "
                                                  "-1: the same as --reg)", false},
        {"outlier-test", 0, CLI_STRING, &outlier_test, "what marks the target's outliers: spatial (the issue's rule, "
                                                       "default: contrast against the 8-neighbour mean) or temporal "
                                                       "(disagreement with X_4 growing with time, recon/motion_temporal.h)",
         false},
        {"temporal-window", 0, CLI_INT, &window, "temporal test: window side in pixels, odd (default 31)", false},
        {"temporal-kappa", 0, CLI_DOUBLE, &kappa, "temporal test: outlier where E_far > (1 + kappa) E_near (default 0.3)",
         false},
        {"outlier-threshold", 0, CLI_DOUBLE, &thr, "relative deviation from the 8-neighbour mean that marks an "
                                                    "outlier in the target (default 0.2)", false},
        {"substitute-r", 0, CLI_DOUBLE, &sub_r, "outliers of the target take the classic TW(R) (R in 0..1) instead of "
                                                "the central frame X_4 (default -1: X_4)", false},
        {"target", 0, CLI_STRING, &target, "self-supervised target of views not known to be still: outliers (the "
                                           "outlier rule above, default) or adaptive (TW with the per-pixel r estimated "
                                           "from the crop, recon/motion_adaptive.h)", false},
        {"adaptive-window", 0, CLI_INT, &adaptive_window, "adaptive target: averaging window in pixels, odd "
                                                          "(default 91)", false},
        {"adaptive-kappa", 0, CLI_DOUBLE, &adaptive_kappa, "adaptive target: interpolation floor removed from the "
                                                           "slope energy (default 2.5)", false},
        {"adaptive-smooth", 0, CLI_INT, &adaptive_smooth, "adaptive target: box smoothing of the r map, odd "
                                                          "(default 1: none)", false},
        {"adaptive-compensate", 0, CLI_FLAG, &adaptive_compensate, "adaptive target: remove each raw pixel's "
                                                                   "estimated motion error first (the model is then "
                                                                   "used so)", false},
        {"adaptive-blur-weight", 0, CLI_DOUBLE, &adaptive_blur, "adaptive target: weight of the interpolation blur "
                                                                "in the choice of r (default 1)", false},
        {"still-views", 0, CLI_STRING, &still_views, "target of views known to be motion-free (simulator metadata): "
                                                     "input (the raw view, default) or outliers (the outlier rule, "
                                                     "as the first shipped model)", false},
        {"still-fraction", 0, CLI_DOUBLE, &still_fraction, "draw a crop from a still view with this probability "
                                                           "(default 0: uniformly over all views)", false},
        {"init-r-logit", 0, CLI_DOUBLE, &tail, "initial tail bias, logit of the starting r (default 2)", false},
        {"seed", 0, CLI_INT, &seed, "random seed for the initial weights and the crops (default 1)", false},
        {"resume", 0, CLI_STRING, &resume, "continue from this checkpoint (its configuration wins; --steps may extend it)", false},
        {"checkpoint", 0, CLI_STRING, &ckpt_path, "checkpoint file (default OUTPUT.ckpt)", false},
        {"checkpoint-every", 0, CLI_INT, &every, "steps between checkpoints (default 500)", false},
        {"log", 0, CLI_STRING, &log_path, "CSV log of every step (default OUTPUT.csv)", false},
        {"print-every", 0, CLI_INT, &print_every, "steps between progress lines when not on a terminal (default 10)", false},
        {"simulate", 0, CLI_INT, &sim.count, "add this many simulated centre views (moving and static samples)", false},
        {"sim-lenslets", 0, CLI_INT, &sim.lenslets, "side of the simulated views in lenslets (default 51: 153 pixels)", false},
        {"sim-seed", 0, CLI_INT, &sim.seed, "seed of the simulated set (default 1000)", false},
        {"sim-kinds", 0, CLI_STRING, &sim_kinds, "sample kinds of the simulated views, comma-separated, drawn "
                                                 "uniformly (default bubtub,bubtub,beads,tubes,bubbles)", false},
        {"sim-motion", 0, CLI_STRING, &sim_motion, "motion of the simulated views: any (default: static, rigid, "
                                                   "non-rigid, both at 1/4 each), static or moving", false},
        {"sim-save", 0, CLI_STRING, &sim.save_dir, "keep the simulated views as TIFFs in this directory", false},
        {"preset", 'p', CLI_STRING, &sim.preset, "optics preset of the simulation (default 63x-1.4)", false},
        {"psf", 0, CLI_STRING, &sim.psf_path, "PSF of every view for the simulation (default: the PSF cache)", false},
        {"output", 'o', CLI_STRING, &output, "the trained model (safetensors)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "train-twnet",
                     .usage = "[--steps N] [--crop C] [--batch B] [--seed S] [--resume CKPT] [--simulate N] [DATA...] -o model.safetensors",
                     .options = options, .min_positional = 0, .max_positional = 8};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!output) {
        fprintf(stderr, "slfm train-twnet: -o model.safetensors is required\n");
        return 2;
    }
    if (strcmp(outlier_test, "spatial") != 0 && strcmp(outlier_test, "temporal") != 0) {
        fprintf(stderr, "slfm train-twnet: --outlier-test must be spatial or temporal, not '%s'\n", outlier_test);
        return 2;
    }
    if (strcmp(target, "outliers") != 0 && strcmp(target, "adaptive") != 0) {
        fprintf(stderr, "slfm train-twnet: --target must be outliers or adaptive, not '%s'\n", target);
        return 2;
    }
    if (strcmp(still_views, "input") != 0 && strcmp(still_views, "outliers") != 0) {
        fprintf(stderr, "slfm train-twnet: --still-views must be input or outliers, not '%s'\n", still_views);
        return 2;
    }
    if (every < 1 || print_every < 1 || steps < 0 || seed < 0) {
        fprintf(stderr, "slfm train-twnet: --steps, --seed must be >= 0 and --checkpoint-every, --print-every >= 1\n");
        return 2;
    }
    char ckpt_default[4096], log_default[4096];
    snprintf(ckpt_default, sizeof ckpt_default, "%s.ckpt", output);
    snprintf(log_default, sizeof log_default, "%s.csv", output);
    if (!ckpt_path)
        ckpt_path = ckpt_default;
    if (!log_path)
        log_path = log_default;

    slfm_twnet_dataset data = {0};
    int nviews = 0;
    for (int i = 0; i < spec.npositional; i++)
        if (load_path(spec.positional[i], &data, &nviews, 0) != 0) {
            slfm_twnet_dataset_free(&data);
            return cli_fail("train-twnet", NULL);
        }
    if (sim_kinds && parse_sim_kinds(sim_kinds, &sim) != 0) {
        slfm_twnet_dataset_free(&data);
        return cli_fail("train-twnet", NULL);
    }
    if (strcmp(sim_motion, "any") == 0)
        sim.motion = 0;
    else if (strcmp(sim_motion, "static") == 0)
        sim.motion = 1;
    else if (strcmp(sim_motion, "moving") == 0)
        sim.motion = 2;
    else {
        fprintf(stderr, "slfm train-twnet: --sim-motion must be any, static or moving, not '%s'\n", sim_motion);
        slfm_twnet_dataset_free(&data);
        return 2;
    }
    if (sim.count < 0 || sim.seed < 0) {
        fprintf(stderr, "slfm train-twnet: --simulate and --sim-seed must be >= 0\n");
        slfm_twnet_dataset_free(&data);
        return 2;
    }
    struct sigaction sa = {0};
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
    if (sim.count > 0 && simulate_views(&sim, &data, &nviews) != 0) {
        slfm_twnet_dataset_free(&data);
        return cli_fail("train-twnet", NULL);
    }
    if (nviews == 0) {
        fprintf(stderr, "slfm train-twnet: no training views: give DATA paths (TIFF views) or --simulate N\n");
        slfm_twnet_dataset_free(&data);
        return 1;
    }

    slfm_twnet_trainer t;
    if (resume) {
        const bool conflicting = cli_option_seen(&spec, "crop") || cli_option_seen(&spec, "batch") ||
                                 cli_option_seen(&spec, "lr") || cli_option_seen(&spec, "reg") ||
                                 cli_option_seen(&spec, "seed") || cli_option_seen(&spec, "outlier-threshold") ||
                                 cli_option_seen(&spec, "init-r-logit") || cli_option_seen(&spec, "substitute-r") ||
                                 cli_option_seen(&spec, "still-views") || cli_option_seen(&spec, "still-fraction") ||
                                 cli_option_seen(&spec, "reg-outliers") || cli_option_seen(&spec, "outlier-test") ||
                                 cli_option_seen(&spec, "temporal-window") || cli_option_seen(&spec, "temporal-kappa") ||
                                 cli_option_seen(&spec, "target") || cli_option_seen(&spec, "adaptive-window") ||
                                 cli_option_seen(&spec, "adaptive-kappa") || cli_option_seen(&spec, "adaptive-smooth") ||
                                 cli_option_seen(&spec, "adaptive-compensate") ||
                                 cli_option_seen(&spec, "adaptive-blur-weight");
        if (conflicting) {
            fprintf(stderr, "slfm train-twnet: --resume continues the checkpoint's run; only --steps may change\n");
            slfm_twnet_dataset_free(&data);
            return 2;
        }
        if (slfm_twnet_trainer_resume(&t, resume, &c) != 0) {
            slfm_twnet_dataset_free(&data);
            return cli_fail("train-twnet", NULL);
        }
        if (cli_option_seen(&spec, "steps"))
            t.config.steps = steps;
    } else {
        c.steps = steps;
        c.crop = crop;
        c.batch = batch;
        c.lr = lr;
        c.reg_weight = reg;
        c.outlier_threshold = (float)thr;
        c.tail_bias = (float)tail;
        c.substitute_r = (float)sub_r;
        c.still_target_input = strcmp(still_views, "input") == 0;
        c.still_fraction = still_fraction;
        c.reg_weight_outliers = reg_out;
        c.outlier_test = strcmp(outlier_test, "temporal") == 0 ? SLFM_TWNET_OUTLIERS_TEMPORAL : SLFM_TWNET_OUTLIERS_SPATIAL;
        c.temporal_window = window;
        c.temporal_kappa = (float)kappa;
        c.target_adaptive = strcmp(target, "adaptive") == 0;
        c.adaptive.window = adaptive_window;
        c.adaptive.kappa = (float)adaptive_kappa;
        c.adaptive.smooth = adaptive_smooth;
        c.adaptive.compensate = adaptive_compensate;
        c.adaptive.blur_weight = (float)adaptive_blur;
        c.seed = (uint64_t)seed;
        if (slfm_twnet_trainer_init(&t, &c) != 0) {
            slfm_twnet_dataset_free(&data);
            return cli_fail("train-twnet", NULL);
        }
    }
    /* The log: appended on resume, so one file holds the whole run. */
    FILE *log = fopen(log_path, resume ? "a" : "w");
    if (!log) {
        slfm_fail_errno("%s", log_path);
        slfm_twnet_trainer_free(&t);
        slfm_twnet_dataset_free(&data);
        return cli_fail("train-twnet", NULL);
    }
    if (!resume)
        fprintf(log, "step,loss,mse,reg,mean_r,seconds\n");
    char *cfg_json = slfm_twnet_train_config_json(&t.config);
    int nstill = 0;
    for (int i = 0; i < data.count; i++)
        nstill += data.still[i];
    fprintf(stderr, "slfm train-twnet: %d views (%d known still), %d threads, from step %lld to %lld, config %s\n", nviews, nstill, t.threads,
            t.step, t.config.steps, cfg_json ? cfg_json : "?");
    free(cfg_json);

    const bool tty = isatty(fileno(stderr));
    const double t0 = cli_now_s();
    const long long first = t.step;
    rc = 0;
    while (t.step < t.config.steps && !stop_requested) {
        slfm_twnet_loss_terms terms;
        if (slfm_twnet_trainer_step(&t, &data, &terms) != 0) {
            rc = cli_fail("train-twnet", NULL);
            break;
        }
        const double el = cli_now_s() - t0;
        fprintf(log, "%lld,%.8g,%.8g,%.8g,%.6f,%.3f\n", t.step, terms.loss, terms.mse, terms.reg, terms.mean_r, el);
        const double rate = (double)(t.step - first) / (el > 0 ? el : 1e-9);
        const double eta = rate > 0 ? (double)(t.config.steps - t.step) / rate : 0;
        if (tty || t.step % print_every == 0 || t.step == t.config.steps)
            fprintf(stderr, "%sstep %lld/%lld  loss %.5g  mse %.5g  -log r %.4f  mean r %.4f  %.2f steps/s  ETA %.0f s%s",
                    tty ? "\r" : "", t.step, t.config.steps, terms.loss, terms.mse, terms.reg, terms.mean_r, rate, eta,
                    tty ? "   " : "\n");
        if (t.step % every == 0) {
            fflush(log);
            if (slfm_twnet_trainer_save_checkpoint(&t, ckpt_path) != 0) {
                rc = cli_fail("train-twnet", NULL);
                break;
            }
        }
    }
    if (tty)
        fputc('\n', stderr);
    if (fclose(log) != 0 && rc == 0) {
        slfm_fail_errno("%s", log_path);
        rc = cli_fail("train-twnet", NULL);
    }
    if (rc == 0 && slfm_twnet_trainer_save_checkpoint(&t, ckpt_path) != 0)
        rc = cli_fail("train-twnet", NULL);
    if (rc == 0 && save_model(&t, output) != 0)
        rc = cli_fail("train-twnet", NULL);
    if (rc == 0)
        fprintf(stderr, "slfm train-twnet: %s at step %lld (%.1f s); checkpoint %s, log %s\n",
                stop_requested ? "stopped" : "done", t.step, cli_now_s() - t0, ckpt_path, log_path);
    slfm_twnet_trainer_free(&t);
    slfm_twnet_dataset_free(&data);
    return rc;
}
