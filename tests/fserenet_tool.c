/* Test helper for tests/py/test_fserenet_torch.py: F-SeReNet's forward output and head gradient.
 *   fserenet_tool NV ND H W BASE.f32 HEAD.f32 VIEWS.f32 SHIFT.f32 DOUT.f32 OUTDIR
 * BASE.f32: SeReNet's flat parameters (PyTorch state-dict order); HEAD.f32: the head's (axial.0 ... 5);
 * VIEWS [NV][H][W]; SHIFT [NV][ND][2] (measurement pixels); DOUT [ND][OH][OW] (dL/d out).
 * Writes OUTDIR/out.f32 [ND][OH][OW] and OUTDIR/grad.f32 [head params] (the gradient of <out, DOUT>). */
#include "recon/error.h"
#include "recon/fserenet.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static float *read_raw(const char *path, size_t n)
{
    FILE *f = fopen(path, "rb");
    float *a = malloc(sizeof(float) * (n ? n : 1));
    if (!f || !a || fread(a, sizeof(float), n, f) != n || fgetc(f) != EOF) {
        fprintf(stderr, "cannot read exactly %zu floats from %s\n", n, path);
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

int main(int argc, char **argv)
{
    if (argc != 11) {
        fprintf(stderr, "usage: see tests/fserenet_tool.c\n");
        return 2;
    }
    const int nv = atoi(argv[1]), nd = atoi(argv[2]), h = atoi(argv[3]), w = atoi(argv[4]);
    slfm_serenet base;
    slfm_fserenet_head head;
    if (slfm_serenet_init(&base, nv) != 0 || slfm_fserenet_head_init(&head, base.slope, 1) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    float *bp = read_raw(argv[5], base.num_params), *hp = read_raw(argv[6], head.num_params);
    memcpy(base.params, bp, sizeof(float) * base.num_params);
    memcpy(head.params, hp, sizeof(float) * head.num_params);
    float *views = read_raw(argv[7], (size_t)nv * h * w), *shift = read_raw(argv[8], (size_t)nv * nd * 2);
    slfm_fserenet_acts a;
    if (slfm_fserenet_acts_alloc(&a, &base, nd, h, w) != 0 || slfm_fserenet_forward(&base, &head, &a, views, shift) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    const size_t nout = (size_t)nd * a.oh * a.ow;
    float *dout = read_raw(argv[9], nout), *grad = calloc(head.num_params, sizeof(float));
    if (slfm_fserenet_backward(&head, &a, dout, grad) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    write_raw(argv[10], "out.f32", a.out, nout);
    write_raw(argv[10], "grad.f32", grad, head.num_params);
    slfm_fserenet_acts_free(&a);
    slfm_fserenet_head_free(&head);
    slfm_serenet_free(&base);
    free(bp), free(hp), free(views), free(shift), free(dout), free(grad);
    return 0;
}
