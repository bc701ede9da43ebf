/* slfm bench rl: time against quality of Richardson-Lucy over iterations, with and without aberration
 * correction, measured in one run (issue 3 §6: "a table of time vs MS-SSIM over iterations, with and
 * without DAO").
 *
 * One simulated acquisition (daemon/sim_dataset.h: sample -> forward model through a PSF with a random
 * pupil aberration of --aberration waves RMS -> photons, noise, 16-bit camera -> realigned views) is
 * reconstructed with the aberration-free PSF by each mode (--modes): RL, RL+DAO, preDAO+RL and
 * preDAO+RL+DAO, sequential, every iteration run (no tolerance stop). After each iteration the volume is
 * copied out (not timed) and scored against the ground truth (daemon/rl_assess.h): MS-SSIM and PSNR
 * after the least-squares intensity scale, and MS-SSIM after a rigid registration onto the truth (the
 * corrections fix the volume's position to the centre view, which an aberration's tilt and defocus move;
 * see docs/reconstruction-rl.md). Time is cumulative wall clock from the mode's start: preDAO, RL's setup
 * and its iterations. The ratio of each mode's time to plain RL's at the same iteration is printed, both
 * measured in this run. The estimated shifts of DAO (final maps, tile-averaged) and preDAO are compared
 * with the true ones (the aberrated PSF's centroids).
 *
 * Output: a header naming the sizes and the machine's load, one Markdown table (one row per iteration),
 * and a summary line per mode. Timings are figures, never pass/fail.
 */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/progress.h"
#include "daemon/psf_cache.h"
#include "daemon/rl_assess.h"
#include "daemon/sim_dataset.h"
#include "recon/dao.h"
#include "recon/error.h"
#include "recon/predao.h"
#include "recon/psf.h"
#include "recon/rl.h"
#include "sim/aberration.h"

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

enum { MODE_RL, MODE_RL_DAO, MODE_PREDAO_RL, MODE_PREDAO_RL_DAO, NMODES };
static const char *const mode_names[NMODES] = {"RL", "RL+DAO", "preDAO+RL", "preDAO+RL+DAO"};

typedef struct {
    bool run;
    double *seconds;       /* [iters] cumulative */
    double *ms_ssim, *ms_ssim_reg, *psnr;
    double predao_s, setup_s;
    double dao_corr, predao_corr; /* shift correlations with the truth; NAN when not applicable */
    int views_used;
} mode_result;

typedef struct {
    float **vols; /* [iters][D*H*W] */
    size_t n;
} snapshots;

static int snapshot(void *ctx, const slfm_rl *rl, int iteration)
{
    snapshots *s = ctx;
    slfm_rl_current_volume(rl, s->vols[iteration - 1]);
    return 0;
}

/* Shift correlations of a finished mode with the truth (rl_assess.h); pd NULL without preDAO. */
static int shift_scores(const slfm_psf *ideal, const slfm_psf *aberrated, const slfm_rl *rl, const slfm_predao *pd,
                        bool dao, mode_result *m)
{
    const int nu = slfm_rl_views_used(rl);
    float *truth = malloc(sizeof(float) * 2 * nu), *est = calloc(2 * (size_t)nu, sizeof(float));
    int *used = malloc(sizeof(int) * nu);
    slfm_view *views = malloc(sizeof *views * nu);
    int rc = -1;
    if (!truth || !est || !used || !views) {
        slfm_fail("out of memory");
        goto out;
    }
    for (int k = 0; k < nu; k++)
        used[k] = slfm_rl_view(rl, k, NULL);
    if (rl_assess_true_shifts(ideal, aberrated, used, nu, false, truth, views) != 0)
        goto out;
    if (pd) {
        for (int k = 0; k < nu; k++) {
            est[2 * k] = slfm_predao_shifts(pd)[used[k]].applied[0];
            est[2 * k + 1] = slfm_predao_shifts(pd)[used[k]].applied[1];
        }
        m->predao_corr = rl_assess_pearson(est, truth, 2 * nu);
    }
    if (dao) {
        rl_assess_add_dao_shifts(rl, nu, est);
        m->dao_corr = rl_assess_pearson(est, truth, 2 * nu);
    }
    rc = 0;
out:
    free(truth);
    free(est);
    free(used);
    free(views);
    return rc;
}

static int run_mode(int mode, const slfm_psf *rec, const slfm_psf *sim, const sim_dataset *ds, int iters, int threads,
                    int refocus, const snapshots *snap, float *reg, float *scratch, mode_result *m)
{
    const bool predao = mode == MODE_PREDAO_RL || mode == MODE_PREDAO_RL_DAO;
    const bool dao = mode == MODE_RL_DAO || mode == MODE_PREDAO_RL_DAO;
    const size_t nviews = (size_t)ds->mh * ds->mw * rec->nviews;
    float *views = malloc(sizeof(float) * nviews);
    slfm_predao *pd = NULL;
    slfm_rl *rl = NULL;
    int rc = -1;
    if (!views) {
        slfm_fail("out of memory");
        goto out;
    }
    memcpy(views, ds->views, sizeof(float) * nviews);
    const double t0 = omp_get_wtime();
    if (predao) {
        slfm_predao_options po;
        slfm_predao_options_default(&po);
        po.threads = threads;
        po.refocus_planes = refocus;
        if (refocus && slfm_predao_parallax_range(rec, &po.parallax_min, &po.parallax_max) != 0)
            goto out;
        if (slfm_predao_create(rec->views, rec->nviews, ds->mh, ds->mw, &po, &pd) != 0 ||
            slfm_predao_run(pd, views, views) != 0)
            goto out;
    }
    m->predao_s = omp_get_wtime() - t0;
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.iterations = iters;
    o.tolerance = 0;
    o.mheight = ds->mh;
    o.mwidth = ds->mw;
    o.background = ds->background;
    o.saturation = 65535;
    o.dao = dao;
    o.threads = threads;
    o.on_iteration = snapshot;
    o.on_iteration_ctx = (void *)snap;
    if (slfm_rl_create(rec, &o, &rl) != 0)
        goto out;
    const double t_pre = omp_get_wtime() - t0;
    slfm_rl_report rep;
    if (slfm_rl_run(rl, views, NULL, snap->vols[iters - 1], false, NULL, &rep) != 0)
        goto out;
    if (rep.iterations != iters) {
        slfm_fail("RL stopped after %d of %d iterations", rep.iterations, iters);
        goto out;
    }
    m->setup_s = t_pre - m->predao_s + rep.setup_seconds;
    m->views_used = slfm_rl_views_used(rl);
    for (int k = 0; k < iters; k++) {
        double shift[3], psnr_reg;
        m->seconds[k] = t_pre + rep.seconds[k];
        if (rl_assess_score(ds->truth, snap->vols[k], ds->D, ds->H, ds->W, scratch, &m->ms_ssim[k], &m->psnr[k]) != 0 ||
            rl_assess_register(ds->truth, snap->vols[k], ds->D, ds->H, ds->W, reg, shift) != 0 ||
            rl_assess_score(ds->truth, reg, ds->D, ds->H, ds->W, scratch, &m->ms_ssim_reg[k], &psnr_reg) != 0)
            goto out;
    }
    m->dao_corr = m->predao_corr = NAN;
    if (sim != rec && shift_scores(rec, sim, rl, pd, dao, m) != 0)
        goto out;
    m->run = true;
    rc = 0;
out:
    if (rc)
        slfm_error_prefix("%s", mode_names[mode]);
    slfm_rl_free(rl);
    slfm_predao_free(pd);
    free(views);
    return rc;
}

/* FFTW plans its transforms once per process (measured plans, then remembered): the first mode would pay
 * for every mode's planning. Creating RL with DAO and preDAO once, untimed, puts all modes on equal terms. */
static int warm_up(const slfm_psf *rec, const sim_dataset *ds, int threads, int refocus)
{
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.iterations = 1;
    o.mheight = ds->mh;
    o.mwidth = ds->mw;
    o.dao = true;
    o.threads = threads;
    slfm_predao_options po;
    slfm_predao_options_default(&po);
    po.threads = threads;
    po.refocus_planes = refocus;
    if (refocus && slfm_predao_parallax_range(rec, &po.parallax_min, &po.parallax_max) != 0)
        return -1;
    slfm_rl *rl = NULL;
    slfm_predao *pd = NULL;
    const int rc = slfm_rl_create(rec, &o, &rl) != 0 || slfm_predao_create(rec->views, rec->nviews, ds->mh, ds->mw, &po, &pd) != 0;
    slfm_rl_free(rl);
    slfm_predao_free(pd);
    return rc ? slfm_error_prefix("warm-up") : 0;
}

static int parse_modes(const char *text, bool run[NMODES])
{
    static const char *const keys[NMODES] = {"rl", "rl+dao", "predao+rl", "predao+rl+dao"};
    char buf[128];
    if (strlen(text) >= sizeof buf)
        return slfm_fail("--modes '%s' is too long", text);
    snprintf(buf, sizeof buf, "%s", text);
    memset(run, 0, sizeof(bool) * NMODES);
    for (char *save = NULL, *tok = strtok_r(buf, ",", &save); tok; tok = strtok_r(NULL, ",", &save)) {
        int k = 0;
        while (k < NMODES && strcmp(tok, keys[k]) != 0)
            k++;
        if (k == NMODES)
            return slfm_fail("--modes: unknown mode '%s' (rl, rl+dao, predao+rl, predao+rl+dao)", tok);
        run[k] = true;
    }
    if (!run[MODE_RL])
        return slfm_fail("--modes '%s' must include rl (the baseline of the time ratios)", text);
    return 0;
}

static int parse_range(const char *text, double *lo, double *hi)
{
    char *end;
    *lo = strtod(text, &end);
    if (end == text || *end != ',')
        return slfm_fail("--z-um '%s': expected MIN,MAX in micrometres", text);
    const char *p = end + 1;
    *hi = strtod(p, &end);
    if (end == p || *end || !(*hi > *lo) || !isfinite(*lo) || !isfinite(*hi))
        return slfm_fail("--z-um '%s': expected MIN,MAX with MIN < MAX", text);
    return 0;
}

static void print_table(int iters, const mode_result *m)
{
    printf("\n| it |");
    for (int k = 0; k < NMODES; k++)
        if (m[k].run)
            printf(" %s s | MS-SSIM | reg. | PSNR |", mode_names[k]);
    for (int k = 1; k < NMODES; k++)
        if (m[k].run)
            printf(" %s / RL time |", mode_names[k]);
    printf("\n|---|");
    for (int k = 0; k < NMODES; k++)
        if (m[k].run)
            printf("---|---|---|---|");
    for (int k = 1; k < NMODES; k++)
        if (m[k].run)
            printf("---|");
    printf("\n");
    for (int i = 0; i < iters; i++) {
        printf("| %d |", i + 1);
        for (int k = 0; k < NMODES; k++)
            if (m[k].run)
                printf(" %.1f | %.4f | %.4f | %.2f |", m[k].seconds[i], m[k].ms_ssim[i], m[k].ms_ssim_reg[i], m[k].psnr[i]);
        for (int k = 1; k < NMODES; k++)
            if (m[k].run)
                printf(" %.2f |", m[k].seconds[i] / m[MODE_RL].seconds[i]);
        printf("\n");
    }
}

int cmd_bench_rl(int argc, char **argv)
{
    const char *preset = "63x-1.4", *sample = "tubes", *z_text = "-3,3", *modes_text = "rl,rl+dao,predao+rl,predao+rl+dao",
               *cache = NULL;
    int size = 33, iters = 10, seed = 2, threads = 0, refocus = 0;
    double aberration = 0.5, photons = 1000, z_step = 0.2;
    cli_option options[] = {
        {"preset", 0, CLI_STRING, &preset, "optics preset (default 63x-1.4)", false},
        {"sample", 0, CLI_STRING, &sample, "sample kind: beads, bubbles, tubes (default tubes)", false},
        {"size", 0, CLI_INT, &size, "measurement pixels per view side, a multiple of the scan (default 33)", false},
        {"z-um", 0, CLI_STRING, &z_text, "depth range MIN,MAX in um (default -3,3: a 6 um thick sample)", false},
        {"z-step", 0, CLI_DOUBLE, &z_step, "plane spacing in um (default 0.2)", false},
        {"aberration", 0, CLI_DOUBLE, &aberration, "pupil aberration, waves RMS (default 0.5; 0: none)", false},
        {"seed", 0, CLI_INT, &seed, "sample and aberration seed (default 2)", false},
        {"photons", 0, CLI_DOUBLE, &photons, "photo-electrons at the bright quantile (default 1000)", false},
        {"iters", 0, CLI_INT, &iters, "RL iterations, each reported (default 10)", false},
        {"modes", 0, CLI_STRING, &modes_text, "comma-separated subset of rl,rl+dao,predao+rl,predao+rl+dao (default all; rl required)", false},
        {"threads", 0, CLI_INT, &threads, "threads (0: all)", false},
        {"predao-refocus", 0, CLI_INT, &refocus, "preDAO's refocused reference over N parallax planes (0: centre view)", false},
        {"psf-cache", 0, CLI_STRING, &cache, "PSF cache directory (default: the user cache)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "bench rl",
                     .usage = "[--sample tubes] [--size 33] [--z-um -3,3] [--aberration 0.5] [--iters 10] "
                              "[--modes rl,rl+dao,predao+rl,predao+rl+dao] [--psf-cache DIR]",
                     .options = options};
    int prc = cli_parse(&spec, argc, argv);
    if (prc)
        return prc == 1 ? 0 : prc;
    bool run[NMODES];
    slfm_optics op;
    slfm_sample_kind kind;
    if (parse_modes(modes_text, run) != 0 || slfm_sample_kind_parse(sample, &kind) != 0 ||
        slfm_optics_preset(preset, &op) != 0 || parse_range(z_text, &op.z_min_um, &op.z_max_um) != 0)
        return cli_fail("bench rl", NULL);
    op.z_step_um = z_step;
    if (slfm_optics_validate(&op) != 0)
        return cli_fail("bench rl", "--z-um/--z-step");
    if (size < 3 * op.scan || size % op.scan || size > 600 || iters < 1 || iters > 200 || threads < 0 ||
        !(aberration >= 0 && aberration <= 5) || !(photons > 0) || seed < 0) {
        fprintf(stderr, "slfm bench rl: --size a multiple of the scan (%d) in %d..600, --iters 1..200, --threads >= 0, "
                        "--aberration 0..5, --photons > 0, --seed >= 0\n", op.scan, 3 * op.scan);
        return 2;
    }
    if (threads > 0)
        omp_set_num_threads(threads);
    const double load0 = cli_load_average();
    const double t_all = omp_get_wtime();
    slfm_psf *sim = NULL, *rec = NULL;
    sim_dataset ds = {0};
    mode_result m[NMODES];
    memset(m, 0, sizeof m);
    snapshots snap = {0};
    float *reg = NULL, *scratch = NULL;
    int rc = 1;
    {
        /* Every view for the simulator (a raw frame needs them all); the same view set for the
         * reconstruction, which skips the views outside the pupil mask. One PSF when there is no aberration. */
        slfm_psf_options po;
        slfm_psf_options_default(&po);
        po.view_radius = op.nnum;
        bool cached;
        cli_progress bar;
        cli_progress_init(&bar, "psf");
        slfm_progress prog = {cli_progress_hook, &bar};
        if (psf_cache_get(&op, &po, cache, true, &prog, &rec, &cached, NULL, 0) != 0)
            goto done;
        if (!cached)
            cli_progress_finish(&bar);
        if (aberration > 0) {
            double zernike[SLFM_ZERNIKE_MAX + 1] = {0};
            if (slfm_aberration_random(aberration, (uint64_t)seed, zernike) != 0)
                goto done;
            memcpy(po.zernike_waves, zernike, sizeof zernike);
            cli_progress_init(&bar, "aberrated psf");
            if (psf_cache_get(&op, &po, cache, true, &prog, &sim, &cached, NULL, 0) != 0)
                goto done;
            if (!cached)
                cli_progress_finish(&bar);
        }
    }
    const slfm_psf *sim_psf = sim ? sim : rec;
    if (sim_dataset_make(&op, sim_psf, rec, kind, photons, size, (uint64_t)seed, 0, &ds) != 0)
        goto done;
    const size_t n = (size_t)ds.D * ds.H * ds.W;
    snap.n = n;
    snap.vols = calloc((size_t)iters, sizeof(float *));
    reg = malloc(sizeof(float) * n);
    scratch = malloc(sizeof(float) * n);
    if (!snap.vols || !reg || !scratch) {
        slfm_fail("out of memory");
        goto done;
    }
    for (int i = 0; i < iters; i++)
        if (!(snap.vols[i] = malloc(sizeof(float) * n))) {
            slfm_fail("out of memory for %d volume snapshots", iters);
            goto done;
        }
    printf("slfm bench rl: %s, %s, %d x %d x %d volume (z %g..%g um, step %g), views %d x %d, aberration %g waves RMS "
           "(seed %d), %g photons; sequential RL, %d threads; load average %.2f at start\n",
           sample, preset, ds.D, ds.H, ds.W, op.z_min_um, op.z_max_um, op.z_step_um, ds.mh, ds.mw, aberration, seed,
           photons, omp_get_max_threads(), load0);
    fflush(stdout);
    const double t_warm = omp_get_wtime();
    if (warm_up(rec, &ds, threads, refocus) != 0)
        goto done;
    printf("warm-up (FFTW planning for every mode, not timed below): %.1f s\n", omp_get_wtime() - t_warm);
    for (int k = 0; k < NMODES; k++) {
        if (!run[k])
            continue;
        m[k].seconds = calloc((size_t)iters, sizeof(double));
        m[k].ms_ssim = calloc((size_t)iters, sizeof(double));
        m[k].ms_ssim_reg = calloc((size_t)iters, sizeof(double));
        m[k].psnr = calloc((size_t)iters, sizeof(double));
        if (!m[k].seconds || !m[k].ms_ssim || !m[k].ms_ssim_reg || !m[k].psnr) {
            slfm_fail("out of memory");
            goto done;
        }
        fprintf(stderr, "slfm bench rl: %s ...\n", mode_names[k]);
        if (run_mode(k, rec, sim_psf, &ds, iters, threads, refocus, &snap, reg, scratch, &m[k]) != 0)
            goto done;
        m[k].run = true;
    }
    print_table(iters, m);
    printf("\n");
    for (int k = 0; k < NMODES; k++)
        if (m[k].run) {
            printf("%s: %d views used; preDAO %.3f s, setup %.1f s, %d iterations %.1f s", mode_names[k], m[k].views_used,
                   m[k].predao_s, m[k].setup_s, iters, m[k].seconds[iters - 1]);
            if (isfinite(m[k].predao_corr))
                printf("; preDAO shifts vs truth r = %.3f", m[k].predao_corr);
            if (isfinite(m[k].dao_corr))
                printf("; %s shifts vs truth r = %.3f", k == MODE_PREDAO_RL_DAO ? "preDAO+DAO" : "DAO", m[k].dao_corr);
            printf("\n");
        }
    printf("MS-SSIM and PSNR after the least-squares intensity scale; reg.: MS-SSIM after a rigid registration onto "
           "the truth. Seconds: cumulative wall clock (preDAO and setup included). Whole run %.0f s; load average "
           "%.2f at the end (the machine is shared: times are noisy, ratios less so)\n",
           omp_get_wtime() - t_all, cli_load_average());
    rc = 0;
done:
    if (rc)
        cli_fail("bench rl", NULL);
    for (int k = 0; k < NMODES; k++) {
        free(m[k].seconds);
        free(m[k].ms_ssim);
        free(m[k].ms_ssim_reg);
        free(m[k].psnr);
    }
    if (snap.vols)
        for (int i = 0; i < iters; i++)
            free(snap.vols[i]);
    free(snap.vols);
    free(reg);
    free(scratch);
    sim_dataset_free(&ds);
    slfm_psf_free(sim);
    slfm_psf_free(rec);
    return rc;
}
