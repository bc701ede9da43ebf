/* slfm train-twnet: self-supervised training of TW-Net (recon/twnet_train.h) on the centre views of
 * stored or simulated light fields. A separate command from SeReNet's `slfm train`: different data,
 * loss and network. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/tiff_io.h"
#include "recon/twnet_train.h"

#include <dirent.h>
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
        slfm_twnet_dataset_add(d, view, info.height, info.width) != 0) {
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

static int save_model(const slfm_twnet_trainer *t, const char *path)
{
    char *cfg = slfm_twnet_train_config_json(&t->config);
    char step[32];
    snprintf(step, sizeof step, "%lld", t->step);
    const char *meta[] = {"training_config", cfg ? cfg : "", "training_steps", step, NULL};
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
    double lr = c.lr, reg = c.reg_weight, thr = c.outlier_threshold, tail = c.tail_bias;
    cli_option options[] = {
        {"steps", 0, CLI_INT, &steps, "train until this many steps in total (default 2000)", false},
        {"crop", 0, CLI_INT, &crop, "crop side in lenslets, a multiple of 16 (default 48: 144 x 144 pixels)", false},
        {"batch", 0, CLI_INT, &batch, "crops per step (default 8)", false},
        {"lr", 0, CLI_DOUBLE, &lr, "Adam learning rate (default 1e-3; betas 0.9, 0.999, eps 1e-8)", false},
        {"reg", 0, CLI_DOUBLE, &reg, "weight of the -log r regulariser (default 1e-3)", false},
        {"outlier-threshold", 0, CLI_DOUBLE, &thr, "relative deviation from the 8-neighbour mean that marks an "
                                                    "outlier in the target (default 0.2)", false},
        {"init-r-logit", 0, CLI_DOUBLE, &tail, "initial tail bias, logit of the starting r (default 2)", false},
        {"seed", 0, CLI_INT, &seed, "random seed for the initial weights and the crops (default 1)", false},
        {"resume", 0, CLI_STRING, &resume, "continue from this checkpoint (its configuration wins; --steps may extend it)", false},
        {"checkpoint", 0, CLI_STRING, &ckpt_path, "checkpoint file (default OUTPUT.ckpt)", false},
        {"checkpoint-every", 0, CLI_INT, &every, "steps between checkpoints (default 500)", false},
        {"log", 0, CLI_STRING, &log_path, "CSV log of every step (default OUTPUT.csv)", false},
        {"print-every", 0, CLI_INT, &print_every, "steps between progress lines when not on a terminal (default 10)", false},
        {"output", 'o', CLI_STRING, &output, "the trained model (safetensors)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "train-twnet",
                     .usage = "[--steps N] [--crop C] [--batch B] [--seed S] [--resume CKPT] DATA... -o model.safetensors",
                     .options = options, .min_positional = 1, .max_positional = 8};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!output) {
        fprintf(stderr, "slfm train-twnet: -o model.safetensors is required\n");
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
    if (nviews == 0) {
        fprintf(stderr, "slfm train-twnet: no TIFF views found in the data paths\n");
        return 1;
    }

    slfm_twnet_trainer t;
    if (resume) {
        const bool conflicting = cli_option_seen(&spec, "crop") || cli_option_seen(&spec, "batch") ||
                                 cli_option_seen(&spec, "lr") || cli_option_seen(&spec, "reg") ||
                                 cli_option_seen(&spec, "seed") || cli_option_seen(&spec, "outlier-threshold") ||
                                 cli_option_seen(&spec, "init-r-logit");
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
    fprintf(stderr, "slfm train-twnet: %d views, %d threads, from step %lld to %lld, config %s\n", nviews, t.threads,
            t.step, t.config.steps, cfg_json ? cfg_json : "?");
    free(cfg_json);

    struct sigaction sa = {0};
    sa.sa_handler = on_signal;
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGTERM, &sa, NULL);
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
