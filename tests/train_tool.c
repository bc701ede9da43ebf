/* Test helper for tests/py/test_train_torch.py: the SeReNet trainer's loss and parameter gradient on a
 * small synthetic PSF (tests/train_test_util.h), for PyTorch autograd to check.
 *   train_tool grad NV ND R0,R1,.. PSFSEED PARAMS.f32 INPUT.f32 MEAS.f32 PATCH LOSS MU SIGMA NONNEG GAIN V0,V1,.. OUTDIR
 * PARAMS.f32: the flat parameter buffer (PyTorch state-dict order); INPUT/MEAS [NV][PATCH][PATCH].
 * Writes OUTDIR/kernels.f32 (kernel (a, d) after (a, d-1), each (2r+1)^2), shift.f32 [NV][ND][2]
 * (measurement pixels), loss.txt, grad.f32, vol.f32 [ND][OH][OW] (the network's output, before the gain),
 * lam.f32 [k][PATCH][PATCH]. */
#include "recon/error.h"
#include "recon/projector.h"
#include "recon/serenet_train.h"
#include "tests/train_test_util.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static float *read_raw(const char *path, size_t n)
{
    FILE *f = fopen(path, "rb");
    float *a = malloc(sizeof(float) * (n ? n : 1));
    if (!f || !a || fread(a, sizeof(float), n, f) != n) {
        fprintf(stderr, "cannot read %zu floats from %s\n", n, path);
        exit(1);
    }
    fclose(f);
    return a;
}

static void write_raw(const char *dir, const char *name, const float *a, size_t n)
{
    char path[4096];
    snprintf(path, sizeof path, "%s/%s", dir, name);
    FILE *f = fopen(path, "wb");
    if (!f || fwrite(a, sizeof(float), n, f) != n || fclose(f) != 0) {
        fprintf(stderr, "cannot write %s\n", path);
        exit(1);
    }
}

static int parse_list(const char *s, int *out, int max)
{
    int n = 0;
    for (char *end; *s && n < max; s = *end ? end + 1 : end) {
        out[n++] = (int)strtol(s, &end, 10);
        if (end == s)
            return -1;
    }
    return n;
}

int main(int argc, char **argv)
{
    if (argc != 17 || strcmp(argv[1], "grad") != 0) {
        fprintf(stderr, "usage: see tests/train_tool.c\n");
        return 2;
    }
    int radius[64], views[64];
    const int nv = atoi(argv[2]), nd = atoi(argv[3]);
    if (parse_list(argv[4], radius, 64) != nd)
        return 2;
    const unsigned long long seed = strtoull(argv[5], NULL, 10);
    const int patch = atoi(argv[9]);
    const int k = parse_list(argv[15], views, 64);
    const char *dir = argv[16];
    slfm_psf *psf = train_test_psf(nv, nd, radius, seed);
    if (!psf)
        return 1;
    slfm_train_config c;
    slfm_train_config_default(&c);
    c.patch = patch;
    c.views_per_step = k;
    if (slfm_loss_kind_parse(argv[10], &c.loss.kind) != 0)
        return 2;
    c.loss.mu = atof(argv[11]);
    c.loss.sigma = atof(argv[12]);
    c.nonneg_weight = atof(argv[13]);
    c.output_gain = atof(argv[14]);
    slfm_serenet_trainer *t;
    if (slfm_trainer_create(&c, psf, NULL, &t) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    slfm_serenet *net = slfm_trainer_net_mut(t);
    float *params = read_raw(argv[6], net->num_params);
    memcpy(net->params, params, sizeof(float) * net->num_params);
    const size_t nin = (size_t)nv * patch * patch;
    float *input = read_raw(argv[7], nin), *meas = read_raw(argv[8], nin);
    float *grad = malloc(sizeof(float) * net->num_params);
    double loss;
    if (slfm_trainer_loss_grad(t, input, meas, views, k, &loss, grad) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    /* The kernels, the shifts, the loss, the gradient; the volume and projection for diagnosis. */
    write_raw(dir, "kernels.f32", psf->data, psf->data_len);
    write_raw(dir, "shift.f32", slfm_trainer_shift(t), (size_t)nv * nd * 2);
    write_raw(dir, "grad.f32", grad, net->num_params);
    char path[4096];
    snprintf(path, sizeof path, "%s/loss.txt", dir);
    FILE *f = fopen(path, "w");
    fprintf(f, "%.17g\n", loss);
    fclose(f);
    const int oh = (int)((double)patch * psf->optics.nnum / psf->optics.scan + 0.5);
    float *vol = malloc(sizeof(float) * (size_t)nd * oh * oh), *lam = malloc(sizeof(float) * (size_t)k * patch * patch);
    /* Re-run the forward to export the volume and the projection. */
    slfm_serenet_acts acts;
    if (slfm_serenet_acts_alloc(&acts, net, nd, patch, patch) != 0 ||
        slfm_serenet_forward_plain(net, &acts, input, slfm_trainer_shift(t)) != 0)
        return 1;
    memcpy(vol, acts.mem + acts.offset[SLFM_SERENET_STAGE_OUTPUT], sizeof(float) * (size_t)nd * oh * oh);
    float *scaled = malloc(sizeof(float) * (size_t)nd * oh * oh);
    for (size_t i = 0; i < (size_t)nd * oh * oh; i++)
        scaled[i] = (float)c.output_gain * vol[i];
    if (slfm_projector_forward(slfm_trainer_projector(t), scaled, views, k, lam) != 0)
        return 1;
    free(scaled);
    write_raw(dir, "vol.f32", vol, (size_t)nd * oh * oh);
    write_raw(dir, "lam.f32", lam, (size_t)k * patch * patch);
    slfm_serenet_acts_free(&acts);
    free(vol);
    free(lam);
    free(params);
    free(input);
    free(meas);
    free(grad);
    slfm_trainer_free(t);
    slfm_psf_free(psf);
    return 0;
}
