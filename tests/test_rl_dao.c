/* Aberration correction end to end on a synthetic light field: the measurement is made through a PSF
 * whose every view is displaced by a known per-view shift (constant over depth: a pupil aberration's
 * signature, with its own defocus and centre-view parts removed so that it is exactly what DAO must
 * find), the reconstruction uses the aberration-free PSF. Checks:
 * - DAO inside RL recovers the per-view shifts (correlation > 0.95, RMS error < 0.12 samples) and lowers
 *   the error against the ground truth below uncorrected RL's;
 * - preDAO on a thin sample recovers them too (correlation > 0.9) and helps RL as well;
 * - with no aberration, DAO's maps stay near zero and do not degrade the reconstruction. */
#include "recon/error.h"
#include "recon/predao.h"
#include "recon/projector.h"
#include "recon/rl.h"
#include "recon/shift_field.h"
#include "tests/check.h"
#include "tests/rl_test_util.h"

#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

enum { MH = 18, ND = 5, NV = 49 };

static double rel_l2(const float *a, const float *b, size_t n)
{
    double d = 0, s = 0;
    for (size_t i = 0; i < n; i++) {
        d += ((double)a[i] - b[i]) * ((double)a[i] - b[i]);
        s += (double)b[i] * b[i];
    }
    return sqrt(d / s);
}

static double correlation(const float *a, const float *b, int n)
{
    double sa = 0, sb = 0, sab = 0, saa = 0, sbb = 0;
    for (int i = 0; i < n; i++) {
        sa += a[i];
        sb += b[i];
    }
    sa /= n;
    sb /= n;
    for (int i = 0; i < n; i++) {
        sab += (a[i] - sa) * (b[i] - sb);
        saa += (a[i] - sa) * (a[i] - sa);
        sbb += (b[i] - sb) * (b[i] - sb);
    }
    return saa > 0 && sbb > 0 ? sab / sqrt(saa * sbb) : 0;
}

static void measure(const slfm_psf *psf, const float *vol, int h, float *meas)
{
    slfm_projector *pr;
    const slfm_projector_options po = {.height = h, .width = h, .mheight = MH, .mwidth = MH, .threads = 1};
    CHECK(slfm_projector_create(psf, &po, &pr) == 0);
    int views[NV];
    for (int a = 0; a < NV; a++)
        views[a] = a;
    CHECK(slfm_projector_forward(pr, vol, views, NV, meas) == 0);
    for (size_t i = 0; i < (size_t)NV * MH * MH; i++)
        meas[i] = meas[i] > 0 ? meas[i] : 0;
    slfm_projector_free(pr);
}

static void reconstruct(const slfm_psf *psf, const float *meas, bool dao, float *vol, float *maps)
{
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.iterations = 8;
    o.mheight = o.mwidth = MH;
    o.threads = 1;
    o.dao = dao;
    o.dao_options.max_shift = 3;
    slfm_rl *rl;
    CHECK(slfm_rl_create(psf, &o, &rl) == 0);
    slfm_rl_report rep;
    CHECK(slfm_rl_run(rl, meas, NULL, vol, false, NULL, &rep) == 0);
    if (dao) {
        const slfm_dao *d = slfm_rl_dao(rl);
        CHECK_INT(slfm_dao_tiles(d), 1);
        for (int k = 0; k < NV; k++) {
            CHECK_INT(slfm_rl_view(rl, k, NULL), k);
            maps[2 * k] = slfm_dao_map(d, k)[0];
            maps[2 * k + 1] = slfm_dao_map(d, k)[1];
        }
    }
    slfm_rl_free(rl);
}

int main(void)
{
    omp_set_num_threads(1);
    const int h = MH * 13 / 3;
    const double samples_per_px = 3.0 / 13;
    float aberr[NV * 2], truth_samples[NV * 2];
    slfm_rng r;
    slfm_rng_seed(&r, 77);
    for (int i = 0; i < NV * 2; i++)
        aberr[i] = (float)slfm_rng_range(&r, -4, 4); /* volume px: about +-0.9 samples */
    synth_psf_spec sp = {.scan = 3, .ndepths = ND, .radius = 9, .slope = 1.0, .sigma0 = 1.2, .sigma_per_depth = 0.6};
    slfm_psf *ideal = synth_psf(&sp);
    slfm_shift_remove_defocus(ideal->views, NV, 0, NULL, true, aberr, 2);
    for (int i = 0; i < NV * 2; i++)
        truth_samples[i] = (float)(aberr[i] * samples_per_px);
    sp.aberration = aberr;
    slfm_psf *aberrated = synth_psf(&sp);

    const size_t nvox = (size_t)ND * h * h, nmeas = (size_t)NV * MH * MH;
    float *truth = malloc(sizeof(float) * nvox), *meas = malloc(sizeof(float) * nmeas);
    float *vol = malloc(sizeof(float) * nvox), *corr = malloc(sizeof(float) * nmeas);
    synth_volume(ND, h, h, 40, 9, truth);
    for (size_t i = 0; i < nvox; i++)
        truth[i] *= 1000;
    measure(aberrated, truth, h, meas);

    float maps[NV * 2];
    reconstruct(ideal, meas, false, vol, NULL);
    const double err_plain = rel_l2(vol, truth, nvox);
    reconstruct(ideal, meas, true, vol, maps);
    const double err_dao = rel_l2(vol, truth, nvox);
    double se = 0;
    for (int i = 0; i < NV * 2; i++)
        se += (maps[i] - truth_samples[i]) * (maps[i] - truth_samples[i]);
    double st = 0;
    for (int i = 0; i < NV * 2; i++)
        st += truth_samples[i] * truth_samples[i];
    const double rms = sqrt(se / (NV * 2)), cor = correlation(maps, truth_samples, NV * 2);
    fprintf(stderr, "DAO in RL: map vs true shifts: correlation %.3f, rms error %.3f samples (true rms %.3f); "
            "error vs ground truth %.4f without DAO, %.4f with\n", cor, rms,
            sqrt(st / (NV * 2)), err_plain, err_dao);
    CHECK_MSG(cor > 0.95, "DAO correlation %g", cor);
    CHECK_MSG(rms < 0.12, "DAO rms error %g", rms);
    CHECK(err_dao < err_plain);

    /* no aberration: DAO must not hurt */
    float *meas0 = malloc(sizeof(float) * nmeas);
    measure(ideal, truth, h, meas0);
    reconstruct(ideal, meas0, false, vol, NULL);
    const double err0 = rel_l2(vol, truth, nvox);
    reconstruct(ideal, meas0, true, vol, maps);
    const double err0_dao = rel_l2(vol, truth, nvox);
    double m0 = 0;
    for (int i = 0; i < NV * 2; i++)
        m0 = fmax(m0, fabs(maps[i]));
    fprintf(stderr, "DAO without aberration: largest map value %.3f samples; error %.4f -> %.4f\n", m0, err0,
            err0_dao);
    CHECK(m0 < 0.15);
    CHECK(err0_dao < err0 * 1.02);

    /* preDAO on a thin sample (beads in the central plane: views differ by the aberration alone) */
    float *thin = malloc(sizeof(float) * nvox);
    memset(thin, 0, sizeof(float) * nvox);
    synth_volume(1, h, h, 60, 10, thin + (size_t)(ND / 2) * h * h);
    for (size_t i = 0; i < nvox; i++)
        thin[i] *= 1000;
    measure(aberrated, thin, h, meas);
    slfm_predao_options po;
    slfm_predao_options_default(&po);
    po.max_shift = 3;
    po.threads = 1;
    slfm_predao *pd;
    CHECK(slfm_predao_create(ideal->views, NV, MH, MH, &po, &pd) == 0);
    CHECK(slfm_predao_run(pd, meas, corr) == 0);
    float pred[NV * 2];
    for (int a = 0; a < NV; a++) {
        pred[2 * a] = slfm_predao_shifts(pd)[a].applied[0];
        pred[2 * a + 1] = slfm_predao_shifts(pd)[a].applied[1];
    }
    const double pcor = correlation(pred, truth_samples, NV * 2);
    reconstruct(ideal, meas, false, vol, NULL);
    const double thin_plain = rel_l2(vol, thin, nvox);
    reconstruct(ideal, corr, false, vol, NULL);
    const double thin_predao = rel_l2(vol, thin, nvox);
    fprintf(stderr, "preDAO (thin sample): correlation with the true shifts %.3f; RL error %.4f -> %.4f with preDAO\n",
            pcor, thin_plain, thin_predao);
    CHECK_MSG(pcor > 0.9, "preDAO correlation %g", pcor);
    CHECK(thin_predao < thin_plain);
    slfm_predao_free(pd);
    free(thin);
    free(meas0);
    free(truth);
    free(meas);
    free(vol);
    free(corr);
    slfm_psf_free(ideal);
    slfm_psf_free(aberrated);
    return check_exit();
}
