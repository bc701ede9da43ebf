/* SeReNet inference: the published network (Lu, Jin et al., Nature Methods 2025), exactly, on CPUs.
 *
 * Network (PyTorch names: the Sequential `fusion`):
 *   depth decomposition [V, D, H, W] (recon/depth_decompose.h), V = 49 views as channels
 *   fusion.0  Conv3d V->64, LeakyReLU(0.1)      fusion.2  64->32, LReLU     fusion.4  32->32, LReLU
 *   fusion.6  32->16, LReLU, trilinear x2 in H, W (align_corners=False; depth scale 1)
 *   fusion.9  16->16, LReLU                     fusion.11 16->8, LReLU, trilinear x2 in H, W
 *   fusion.14 8->8, LReLU                       fusion.16 8->4, LReLU       fusion.18 4->1, LReLU
 *   bilinear resize of every depth plane 4H x 4W -> round(H*nnum/scan) x round(W*nnum/scan)
 * Every Conv3d is 3x3x3, stride 1, zero padding 1, with bias: 194,689 parameters for V = 49.
 *
 * Parameters live in one flat float buffer (llm.c style): tensor t of the 18 (weight then bias of each
 * convolution, in order) at params + offset[t], in PyTorch's layout ([cout][cin][3][3][3], [cout]).
 *
 * Scaling (reference-compatible, the default): the 1 % quantile (linear interpolation) of the whole
 * V-view stack is subtracted from the views; the network's output is clamped at 0 and multiplied by
 * 100. Weights trained by the reference code expect exactly this.
 *
 * Inference streams through depth: each layer keeps three padded planes of its input, so memory is
 * independent of the number of depths and small (about 80 MB for a 99 x 99 window); larger images are
 * cut into overlapping patches (slfm_serenet_reconstruct), each computed with a halo of context so that
 * a patch's interior equals the unpatched result, and blended with the reference's sigmoid weights.
 */
#ifndef SLFM_RECON_SERENET_H
#define SLFM_RECON_SERENET_H

#include "recon/conv3d.h"
#include "recon/conv3d_bf16.h"
#include "recon/progress.h"
#include "recon/resample.h"

#include <stdbool.h>
#include <stddef.h>

enum {
    SLFM_SERENET_CONVS = 9,
    SLFM_SERENET_TENSORS = 18,
    SLFM_SERENET_MAX_VIEWS = 1024,
    /* Default depth margin (slfm_serenet_options.depth_margin). Trained with zero padding next to its end
     * planes, the network puts a false bright sheet 2-3 planes in from the last plane it computes when
     * structure reaches that end (63x-1.4, 48^2 bubbles: peak 22 against the interior's 16 and the truth's 0;
     * with a margin of 2 the sheet moved to planes 99-100 of 0-100, with 4 or more it is cropped away).
     * docs/serenet.md, "Depth margin". */
    SLFM_SERENET_DEPTH_MARGIN_DEFAULT = 6,
};

/* Hook stages: the decomposed input, each convolution's activated output, the two upsamplings, the
 * final resize (before scaling). */
typedef enum {
    SLFM_SERENET_STAGE_INPUT = 0,
    SLFM_SERENET_STAGE_CONV1 = 1, /* ... SLFM_SERENET_STAGE_CONV1 + 8 = conv 9 */
    SLFM_SERENET_STAGE_UP1 = 10,
    SLFM_SERENET_STAGE_UP2 = 11,
    SLFM_SERENET_STAGE_OUTPUT = 12,
    SLFM_SERENET_STAGES = 13,
} slfm_serenet_stage;

typedef struct {
    int nviews;                               /* input channels */
    float slope;                              /* LeakyReLU negative slope, 0.1 */
    float *params;                            /* [num_params], owned */
    size_t num_params;
    size_t offset[SLFM_SERENET_TENSORS];      /* weight of conv i at offset[2i], bias at offset[2i+1] */
    int cin[SLFM_SERENET_CONVS], cout[SLFM_SERENET_CONVS];
    /* Metadata carried by the model file. */
    char preset[32];                          /* optics preset the model was trained for ("" unknown) */
    int nnum, scan;                           /* output scale nnum / scan */
    int view_index[SLFM_SERENET_MAX_VIEWS];   /* [nviews] page index (u+c)*nnum+(v+c) of each channel */
    bool trained;                             /* false for random or test weights */
    char scaling[32];                         /* "reference" (the only one implemented) */
    /* Kernels prepared from params (slfm_serenet_prepare). */
    slfm_conv3d_layer layer[SLFM_SERENET_CONVS];
    bool prepared;
    /* bfloat16 inference (slfm_serenet_set_bf16): the streaming pass runs the convolutions in bf16_layers
     * (bit i: conv i) through recon/conv3d_bf16.h's kernels, the others in float32. Off by default;
     * training and forward_plain stay float32. bf16 == (bf16_layers != 0). */
    bool bf16;
    unsigned bf16_layers;
    /* Internal: the streaming pass's last buffers (its rings and planes, "engine"), kept for the next
     * call of the same window size, layer precision and thread count so that repeated reconstructions
     * do not pay its allocation and first-touch page faults again (about 5 % of a 48^2 pass). Owned by
     * the net: slfm_serenet_free releases it, slfm_serenet_release_scratch earlier. Thread-safe: a
     * concurrent call allocates its own. */
    struct slfm_serenet_scratch *scratch;
    slfm_conv3d_bf16_layer layer_bf16[SLFM_SERENET_CONVS];
} slfm_serenet;

/* The PyTorch state-dict name of tensor t ("fusion.0.weight", "fusion.0.bias", "fusion.2.weight", ...). */
const char *slfm_serenet_tensor_name(int t);

/* Shapes of the network for nviews inputs: params zeroed, metadata empty (nnum 13, scan 3, not trained). */
int slfm_serenet_init(slfm_serenet *net, int nviews);
void slfm_serenet_free(slfm_serenet *net);

/* Frees the buffers kept between calls (slfm_serenet.scratch) now; the next call allocates afresh. */
void slfm_serenet_release_scratch(const slfm_serenet *net);

/* PyTorch's default Conv3d initialisation (weights and biases U(-1/sqrt(fan_in), 1/sqrt(fan_in))) from
 * recon/rng.h; marks the model untrained. */
void slfm_serenet_init_random(slfm_serenet *net, unsigned long long seed);

/* Packs the kernels from params; call after changing params (load does it). */
int slfm_serenet_prepare(slfm_serenet *net);

/* Switches the streaming pass (forward_window, reconstruct) to bfloat16 convolutions on the layers where
 * they are faster (SLFM_SERENET_BF16_LAYERS), or back to float32, and prepares the kernels. Fails,
 * leaving float32, when the CPU lacks AVX-512 BF16. */
int slfm_serenet_set_bf16(slfm_serenet *net, bool on);

/* The convolutions that run in bfloat16 by default: the first eight. The last (4->1 at 4x) stays
 * float32: with one output channel each loaded pair vector feeds a single vdpbf16ps, so that kernel is
 * bound by its loads and bf16 gains nothing there (slfm bench serenet --bf16-layers 0x1ff,0xff at 48^2
 * views, 2 threads: 0.011 s against 0.010 s for that layer), while float32 keeps the layer that writes
 * the volume free of input rounding. */
#define SLFM_SERENET_BF16_LAYERS 0xFFu

/* As slfm_serenet_set_bf16 with an explicit layer mask (bit i: conv i; 0: all float32), for
 * measurements. Bits above the ninth are an error. */
int slfm_serenet_set_bf16_layers(slfm_serenet *net, unsigned mask);

/* What each convolution runs in, for volume metadata: "bfloat16" when every conv does, "float32" when
 * none does, else e.g. "bfloat16 (convs 1-8), float32 (conv 9)". Writes at most len bytes into buf. */
const char *slfm_serenet_precision(const slfm_serenet *net, char *buf, size_t len);

/* Model files: safetensors with the state-dict names above, float32, and __metadata__
 * {"format": "slfm-serenet", "version": "1", "preset", "nnum", "scan", "views" (JSON list of page
 * indices in channel order), "negative_slope", "scaling": "reference", "trained": "true"|"false"}.
 * Loading checks every tensor's presence, shape and dtype, rejects extra tensors, non-finite weights and
 * inconsistent metadata, with one-line errors naming the file and the field. */
int slfm_serenet_load(const char *path, slfm_serenet *net);
int slfm_serenet_from_safetensors(const void *st /* const slfm_safetensors * */, const char *source,
                                  slfm_serenet *net);
int slfm_serenet_save(const slfm_serenet *net, const char *path);

/* A callback that sees every stage's output plane by plane ([channels][h][w], plain layout, valid only
 * during the call), e.g. to compare each layer with PyTorch. */
typedef void (*slfm_serenet_hook_fn)(void *ctx, slfm_serenet_stage stage, int depth, int channels, int h,
                                     int w, const float *plane);

/* One network pass over a window of the views. */
typedef struct {
    const float *views;   /* [nviews][vh][vw], already scaled (quantile subtracted) */
    int vh, vw;
    const float *shift;   /* [nviews][ndepths][2] (dy, dx) in measurement-grid pixels */
    int ndepths;
    int y0, x0, h, w;     /* the window the network sees (decomposition samples the whole views) */
    /* Output: rows [oy0, oy1) x columns [ox0, ox1) of the full image's final resize `final`
     * (4*vh x 4*vw -> OH x OW), whose sources must lie in the window (else they are clamped to it). */
    const slfm_resize_plan *final;
    int oy0, oy1, ox0, ox1;
    float *out;           /* [ndepths][oy1-oy0][ox1-ox0], network output before scaling */
    /* Depths [keep_first, keep_first + keep_count) are the output; the others are context, computed by
     * each layer only within the reach of the kept ones (9 - s planes for stage s), and their output planes
     * are not written. keep_count 0: every depth. */
    int keep_first, keep_count;
    slfm_serenet_hook_fn hook;
    void *hook_ctx;
    /* NULL, or [SLFM_SERENET_STAGES]: wall seconds of thread 0's share of each stage, added (benchmarks;
     * its waits at the pass's barriers are in no stage). */
    double *seconds;
} slfm_serenet_window;

/* Bytes of working memory a pass over an h x w window takes (planes, not the output). */
size_t slfm_serenet_window_bytes(const slfm_serenet *net, int h, int w);

int slfm_serenet_forward_window(const slfm_serenet *net, const slfm_serenet_window *win);

/* Work counted by slfm_serenet_reconstruct (issue 9: what skipping saved). MACs are those of the nine
 * convolutions over each patch's window (halo included), slfm_serenet_macs. */
typedef struct {
    int patches, patches_skipped; /* patches of the grid; those written as background without a pass */
    double macs_done, macs_full;  /* multiply-adds run; those a run without skipping would have run */
} slfm_serenet_work;

typedef struct {
    int patch;        /* patch side in measurement pixels; 0 = automatic (whole image if it fits) */
    int overlap;      /* overlap between patches in measurement pixels (reference: blended over
                       * round(overlap * nnum / scan) output pixels); 0 = automatic */
    int halo;         /* extra context around each patch; -1 = the network's receptive field (exact) */
    size_t max_bytes; /* working-memory budget for automatic patches; 0 = 1 GiB */
    bool raw_output;  /* skip the output scaling (clamp at 0, x100); for tests */
    /* Empty-tile skipping: > 0 skips every patch whose input - all views over its window, halo and the
     * reach of the depth decomposition's shifts - stays at or below this level (in the units of the
     * views after the 1 % quantile is subtracted; recon/scene_extent.h estimates a noise floor). A skipped
     * patch takes no part in the blend; output pixels no computed patch covers are background (0).
     * 0: every patch is computed. */
    float empty_level;
    /* Depth planes the network also runs over beyond each end of the shift table, their shifts extended
     * linearly (slfm_serenet_extend_shifts), and cropped from the output: the zero padding of the 3x3x3
     * convolutions then lies that far from the kept end planes. Default SLFM_SERENET_DEPTH_MARGIN_DEFAULT;
     * 0: the published network exactly (its end planes next to the padding). Costs (D + 2m) / D the time. */
    int depth_margin;
    slfm_serenet_work *work; /* NULL, or filled with the work done and skipped */
    double *seconds;  /* NULL, or [SLFM_SERENET_STAGES]: as slfm_serenet_window.seconds (benchmarks) */
} slfm_serenet_options;

void slfm_serenet_options_default(slfm_serenet_options *opt);

/* The shift table extended by m planes beyond each end: ext [V][D + 2m][2], plane d + m of ext holding
 * depth d of shift [V][D][2] for 0 <= d < D, and beyond each end the end plane's shift plus the mean step of
 * that end's last min(D - 1, 4) plane steps per plane (one step alone carries the centroids' noise; the
 * centroid of an angular view moves linearly with depth). The caller owns both arrays. */
void slfm_serenet_extend_shifts(const float *shift, int V, int D, int m, float *ext);

/* The receptive field's half-width in measurement pixels (rounded up): the halo that makes patches exact. */
int slfm_serenet_receptive_radius(void);

/* Full reconstruction: views [nviews][vh][vw] (raw counts, any finite values), shift [nviews][ndepths][2]
 * in measurement pixels. Writes a malloc'd volume [ndepths][*oh][*ow] (the caller frees) with
 * *oh = round(vh * nnum / scan), *ow likewise. Fails on non-finite input, naming the view and pixel. */
int slfm_serenet_reconstruct(const slfm_serenet *net, const float *views, int vh, int vw, const float *shift,
                             int ndepths, const slfm_serenet_options *opt, const slfm_progress *progress,
                             float **out, int *oh, int *ow);

/* Whole-volume forward in plain layouts, every activation kept in one flat buffer (llm.c style): the
 * form training needs (a backward pass reads these), and an independent check of the streaming pass.
 * Stage s's output is acts->mem + acts->offset[s], shaped [channels[s]][ndepths][height[s]][width[s]]
 * (the input stage [nviews][D][h][w], conv i [cout][D][h<<l][w<<l] at level l, the upsamplings at their
 * level, the output [1][D][oh][ow]). Memory: about 150 floats per input voxel, so for training-size
 * patches only. */
typedef struct {
    float *mem;
    size_t num;
    size_t offset[SLFM_SERENET_STAGES];
    int channels[SLFM_SERENET_STAGES], height[SLFM_SERENET_STAGES], width[SLFM_SERENET_STAGES];
    int ndepths;
} slfm_serenet_acts;

int slfm_serenet_acts_alloc(slfm_serenet_acts *a, const slfm_serenet *net, int ndepths, int h, int w);
void slfm_serenet_acts_free(slfm_serenet_acts *a);

/* views [nviews][h][w] (already scaled), shift [nviews][ndepths][2]; fills every stage of acts. */
int slfm_serenet_forward_plain(const slfm_serenet *net, slfm_serenet_acts *acts, const float *views,
                               const float *shift);

/* Multiply-adds of the nine convolutions for an h x w window of ndepths depths. */
double slfm_serenet_macs(const slfm_serenet *net, int ndepths, int h, int w);
/* The same when only depths [keep_first, keep_first + keep_count) of the ndepths are output: layer i
 * (0-based) runs over the kept depths and 8 - i beyond each side, clipped to the table. */
double slfm_serenet_macs_kept(const slfm_serenet *net, int ndepths, int keep_first, int keep_count, int h, int w);

/* SeReNet over a shift table of ndepths depths of which only [keep_first, keep_first + keep_count) are
 * wanted: the others are context (the depth margin's planes, or real planes beyond a modelled range),
 * each layer computing them only as far as the kept outputs depend on them. Writes a malloc'd volume
 * [ndepths][*oh][*ow] (the caller frees) whose context planes are 0. No depth margin is added
 * (opt->depth_margin is ignored); otherwise as slfm_serenet_reconstruct. */
int slfm_serenet_reconstruct_kept(const slfm_serenet *net, const float *views, int vh, int vw, const float *shift,
                                  int ndepths, int keep_first, int keep_count, const slfm_serenet_options *opt,
                                  const slfm_progress *progress, float **out, int *oh, int *ow);

#endif
