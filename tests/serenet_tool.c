/* Test helper for tests/py/test_serenet_torch.py: runs slfm's SeReNet (or parts of it) on raw float32
 * arrays and writes every stage's output as raw float32, for comparison with PyTorch.
 *   serenet_tool layers MODEL views.f32 shift.f32 V D H W OUTDIR   every stage of one window pass over
 *                                                                  the whole image (views as given) and
 *                                                                  the full reconstruction (recon.f32,
 *                                                                  without a depth margin)
 *   serenet_tool patch MODEL views.f32 shift.f32 V D H W PATCH OVERLAP HALO out.f32   raw network output
 *                                                                  (no depth margin)
 *   serenet_tool decompose views.f32 shift.f32 V D H W out.f32    depth decomposition only
 */
#include "recon/depth_decompose.h"
#include "recon/error.h"
#include "recon/serenet.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static float *read_raw(const char *path, size_t n)
{
    FILE *f = fopen(path, "rb");
    float *a = malloc(sizeof(float) * n);
    if (!f || !a || fread(a, sizeof(float), n, f) != n) {
        fprintf(stderr, "cannot read %zu floats from %s\n", n, path);
        exit(1);
    }
    fclose(f);
    return a;
}

static void write_raw(const char *path, const float *a, size_t n)
{
    FILE *f = fopen(path, "wb");
    if (!f || fwrite(a, sizeof(float), n, f) != n || fclose(f) != 0) {
        fprintf(stderr, "cannot write %s\n", path);
        exit(1);
    }
}

typedef struct {
    float *stage[SLFM_SERENET_STAGES];
    int channels[SLFM_SERENET_STAGES], h[SLFM_SERENET_STAGES], w[SLFM_SERENET_STAGES];
    int ndepths;
} capture;

static void hook(void *ctx, slfm_serenet_stage s, int d, int channels, int h, int w, const float *plane)
{
    capture *c = ctx;
    if (!c->stage[s]) {
        c->stage[s] = calloc((size_t)channels * c->ndepths * h * w, sizeof(float));
        c->channels[s] = channels;
        c->h[s] = h;
        c->w[s] = w;
    }
    /* [channels][h][w] plane of depth d into [channels][D][h][w]. */
    const size_t hw = (size_t)h * w;
    for (int k = 0; k < channels; k++)
        memcpy(c->stage[s] + ((size_t)k * c->ndepths + d) * hw, plane + (size_t)k * hw, sizeof(float) * hw);
}

int main(int argc, char **argv)
{
    if (argc >= 9 && strcmp(argv[1], "decompose") == 0) {
        int V = atoi(argv[4]), D = atoi(argv[5]), H = atoi(argv[6]), W = atoi(argv[7]);
        float *views = read_raw(argv[2], (size_t)V * H * W), *shift = read_raw(argv[3], (size_t)V * D * 2);
        float *out = malloc(sizeof(float) * (size_t)V * D * H * W);
        slfm_depth_decompose(views, V, H, W, shift, D, out);
        write_raw(argv[8], out, (size_t)V * D * H * W);
        free(views);
        free(shift);
        free(out);
        return 0;
    }
    if (argc < 10) {
        fprintf(stderr, "usage: see the comment in tests/serenet_tool.c\n");
        return 2;
    }
    const char *mode = argv[1];
    slfm_serenet net;
    if (slfm_serenet_load(argv[2], &net) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    int V = atoi(argv[5]), D = atoi(argv[6]), H = atoi(argv[7]), W = atoi(argv[8]);
    if (V != net.nviews) {
        fprintf(stderr, "model has %d views, input %d\n", net.nviews, V);
        return 1;
    }
    float *views = read_raw(argv[3], (size_t)V * H * W), *shift = read_raw(argv[4], (size_t)V * D * 2);
    int rc = 0;
    if (strcmp(mode, "layers") == 0) {
        const char *dir = argv[9];
        capture c;
        memset(&c, 0, sizeof c);
        c.ndepths = D;
        const int OH = (int)nearbyint(H * (double)net.nnum / net.scan), OW = (int)nearbyint(W * (double)net.nnum / net.scan);
        slfm_resize_plan fp;
        slfm_resize_plan_init(&fp, 4 * H, 4 * W, OH, OW);
        float *out = malloc(sizeof(float) * (size_t)D * OH * OW);
        slfm_serenet_window win = {.views = views, .vh = H, .vw = W, .shift = shift, .ndepths = D, .y0 = 0,
                                   .x0 = 0, .h = H, .w = W, .final = &fp, .oy0 = 0, .oy1 = OH, .ox0 = 0,
                                   .ox1 = OW, .out = out, .hook = hook, .hook_ctx = &c};
        if (slfm_serenet_forward_window(&net, &win) != 0) {
            fprintf(stderr, "%s\n", slfm_error());
            return 1;
        }
        char path[4096];
        for (int s = 0; s < SLFM_SERENET_STAGES; s++) {
            snprintf(path, sizeof path, "%s/stage_%02d.f32", dir, s);
            write_raw(path, c.stage[s], (size_t)c.channels[s] * D * c.h[s] * c.w[s]);
            free(c.stage[s]);
        }
        free(out);
        slfm_resize_plan_free(&fp);
        float *vol;
        int oh, ow;
        slfm_serenet_options opt;
        slfm_serenet_options_default(&opt);
        opt.depth_margin = 0; /* the published network over the given depths, as PyTorch runs it */
        if (slfm_serenet_reconstruct(&net, views, H, W, shift, D, &opt, NULL, &vol, &oh, &ow) != 0) {
            fprintf(stderr, "%s\n", slfm_error());
            return 1;
        }
        snprintf(path, sizeof path, "%s/recon.f32", dir);
        write_raw(path, vol, (size_t)D * oh * ow);
        free(vol);
    } else if (strcmp(mode, "patch") == 0 && argc >= 13) {
        slfm_serenet_options opt;
        slfm_serenet_options_default(&opt);
        opt.patch = atoi(argv[9]);
        opt.overlap = atoi(argv[10]);
        opt.halo = atoi(argv[11]);
        opt.raw_output = true;
        opt.depth_margin = 0; /* the published network, as PyTorch runs it */
        float *vol;
        int oh, ow;
        if (slfm_serenet_reconstruct(&net, views, H, W, shift, D, &opt, NULL, &vol, &oh, &ow) != 0) {
            fprintf(stderr, "%s\n", slfm_error());
            rc = 1;
        } else {
            write_raw(argv[12], vol, (size_t)D * oh * ow);
            free(vol);
        }
    } else {
        fprintf(stderr, "unknown mode %s\n", mode);
        rc = 2;
    }
    free(views);
    free(shift);
    slfm_serenet_free(&net);
    return rc;
}
