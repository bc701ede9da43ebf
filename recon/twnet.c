#include "recon/twnet.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/motion_tw.h"
#include "recon/nn2d.h"
#include "recon/rng.h"
#include "recon/safetensors.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* Offsets: each layer's weight then bias, in table order (checked at init against SLFM_TWNET_PARAMS). */
const slfm_twnet_layer slfm_twnet_layers[SLFM_TWNET_LAYERS] = {
    {"head", 9, 16, 3, 0, 1296},
    {"enc1", 16, 16, 3, 1312, 3616},
    {"enc2", 16, 32, 3, 3632, 8240},
    {"enc3", 32, 32, 3, 8272, 17488},
    {"enc4", 32, 64, 3, 17520, 35952},
    {"bottleneck", 64, 64, 3, 36016, 72880},
    {"dec4", 128, 32, 3, 72944, 109808},
    {"dec3", 64, 32, 3, 109840, 128272},
    {"dec2", 64, 16, 3, 128304, 137520},
    {"dec1", 32, 16, 3, 137536, 142144},
    {"expand", 16, 144, 1, 142160, 144464},
    {"tail", 16, 1, 3, 144608, 144752},
};
enum { L_HEAD, L_ENC1, L_ENC2, L_ENC3, L_ENC4, L_BOT, L_DEC4, L_DEC3, L_DEC2, L_DEC1, L_EXPAND, L_TAIL };

static int check_layout(void)
{
    size_t off = 0;
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        if (L->weight_offset != off)
            return -1;
        off += (size_t)L->cout * L->cin * L->k * L->k;
        if (L->bias_offset != off)
            return -1;
        off += (size_t)L->cout;
    }
    return off == SLFM_TWNET_PARAMS ? 0 : -1;
}

int slfm_twnet_init(slfm_twnet *n)
{
    memset(n, 0, sizeof *n);
    if (check_layout() != 0)
        return slfm_fail("twnet: internal parameter layout is inconsistent");
    n->params = calloc(SLFM_TWNET_PARAMS, sizeof(float));
    if (!n->params)
        return slfm_fail("twnet: out of memory");
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        if (slfm_conv2d_plan_init(&n->fwd[l], L->cin, L->cout, L->k) != 0 ||
            slfm_conv2d_plan_init(&n->bwd[l], L->cout, L->cin, L->k) != 0) {
            slfm_twnet_free(n);
            return slfm_error_prefix("twnet layer %s", L->name);
        }
    }
    slfm_twnet_pack(n);
    return 0;
}

void slfm_twnet_free(slfm_twnet *n)
{
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        slfm_conv2d_plan_free(&n->fwd[l]);
        slfm_conv2d_plan_free(&n->bwd[l]);
    }
    free(n->params);
    memset(n, 0, sizeof *n);
}

void slfm_twnet_init_random(slfm_twnet *n, uint64_t seed, float tail_bias)
{
    slfm_rng root;
    slfm_rng_seed(&root, seed);
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        slfm_rng r = slfm_rng_fork(&root, (uint64_t)l);
        const double bound = 1.0 / sqrt((double)L->cin * L->k * L->k);
        const size_t nw = (size_t)L->cout * L->cin * L->k * L->k;
        for (size_t i = 0; i < nw; i++)
            n->params[L->weight_offset + i] = (float)slfm_rng_range(&r, -bound, bound);
        for (int i = 0; i < L->cout; i++)
            n->params[L->bias_offset + (size_t)i] = (float)slfm_rng_range(&r, -bound, bound);
    }
    n->params[slfm_twnet_layers[L_TAIL].bias_offset] = tail_bias;
    slfm_twnet_pack(n);
}

void slfm_twnet_pack(slfm_twnet *n)
{
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        slfm_conv2d_plan_pack(&n->fwd[l], n->params + L->weight_offset, n->params + L->bias_offset);
        slfm_conv2d_plan_pack_transposed(&n->bwd[l], n->params + L->weight_offset);
    }
    n->packed = true;
}

void slfm_twnet_param_name(int tensor, char *buf, size_t cap)
{
    snprintf(buf, cap, "%s.%s", slfm_twnet_layers[tensor / 2].name, tensor % 2 ? "bias" : "weight");
}

static void shape_text(const int64_t *s, int n, char *buf, size_t cap)
{
    size_t used = (size_t)snprintf(buf, cap, "[");
    for (int i = 0; i < n && used < cap; i++)
        used += (size_t)snprintf(buf + used, cap - used, "%s%lld", i ? ", " : "", (long long)s[i]);
    if (used < cap)
        snprintf(buf + used, cap - used, "]");
}

int slfm_st_read_checked(const slfm_safetensors *st, const char *source, const char *name, const int64_t *shape,
                         int ndim, float *out)
{
    const slfm_st_tensor *t = slfm_safetensors_find(st, name);
    if (!t)
        return slfm_fail("%s: no tensor '%s'", source, name);
    if (strcmp(t->dtype, "F32") != 0)
        return slfm_fail("%s: tensor '%s' is %s, expected F32", source, name, t->dtype);
    int same = t->ndim == ndim;
    for (int i = 0; same && i < ndim; i++)
        same = t->shape[i] == shape[i];
    if (!same) {
        char want[160], got[160];
        shape_text(shape, ndim, want, sizeof want);
        shape_text(t->shape, t->ndim, got, sizeof got);
        return slfm_fail("%s: tensor '%s' has shape %s, expected %s", source, name, got, want);
    }
    slfm_safetensors_read_f32(st, t, out);
    return 0;
}

void slfm_twnet_st_entries(const float *params, char names[][32], slfm_st_entry *entries)
{
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        slfm_st_entry *w = &entries[2 * l], *b = &entries[2 * l + 1];
        snprintf(names[2 * l], 32, "%s.weight", L->name);
        snprintf(names[2 * l + 1], 32, "%s.bias", L->name);
        memset(w, 0, sizeof *w);
        memset(b, 0, sizeof *b);
        w->name = names[2 * l];
        w->ndim = 4;
        w->shape[0] = L->cout;
        w->shape[1] = L->cin;
        w->shape[2] = L->k;
        w->shape[3] = L->k;
        w->data = params + L->weight_offset;
        b->name = names[2 * l + 1];
        b->ndim = 1;
        b->shape[0] = L->cout;
        b->data = params + L->bias_offset;
    }
}

int slfm_twnet_load_params(const slfm_safetensors *st, const char *source, float *params)
{
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        char name[64];
        const int64_t wshape[4] = {L->cout, L->cin, L->k, L->k}, bshape[1] = {L->cout};
        snprintf(name, sizeof name, "%s.weight", L->name);
        if (slfm_st_read_checked(st, source, name, wshape, 4, params + L->weight_offset) != 0)
            return -1;
        snprintf(name, sizeof name, "%s.bias", L->name);
        if (slfm_st_read_checked(st, source, name, bshape, 1, params + L->bias_offset) != 0)
            return -1;
    }
    long long bad = slfm_find_nonfinite(params, SLFM_TWNET_PARAMS);
    if (bad >= 0)
        return slfm_fail("%s: parameter %lld is not finite", source, bad);
    return 0;
}

int slfm_twnet_load(slfm_twnet *n, const char *path)
{
    slfm_safetensors st;
    if (slfm_safetensors_load(path, (size_t)64 << 20, &st) != 0)
        return -1;
    float *params = malloc(sizeof(float) * SLFM_TWNET_PARAMS);
    if (!params) {
        slfm_safetensors_free(&st);
        return slfm_fail("%s: out of memory", path);
    }
    const char *net = slfm_safetensors_meta(&st, "network");
    int rc = 0;
    if (net && strcmp(net, "twnet") != 0)
        rc = slfm_fail("%s: a '%s' model, not a TW-Net", path, net);
    if (rc == 0)
        rc = slfm_twnet_load_params(&st, path, params);
    if (rc == 0) {
        memcpy(n->params, params, sizeof(float) * SLFM_TWNET_PARAMS);
        slfm_twnet_pack(n);
    }
    free(params);
    slfm_safetensors_free(&st);
    return rc;
}

int slfm_twnet_save(const slfm_twnet *n, const char *path, const char *const *metadata)
{
    char names[2 * SLFM_TWNET_LAYERS][32];
    slfm_st_entry entries[2 * SLFM_TWNET_LAYERS];
    slfm_twnet_st_entries(n->params, names, entries);
    const char *keys[34] = {"format", "network"}, *values[34] = {"pt", "twnet"};
    size_t nmeta = 2;
    for (int i = 0; metadata && metadata[i] && metadata[i + 1] && nmeta < 34; i += 2) {
        keys[nmeta] = metadata[i];
        values[nmeta++] = metadata[i + 1];
    }
    return slfm_safetensors_write_f32(path, entries, 2 * SLFM_TWNET_LAYERS, keys, values, nmeta);
}

int slfm_twnet_view_range(const float *view, int h, int w, float *lo, float *hi)
{
    const size_t sub = (size_t)h * w;
    float *centre = malloc(sizeof(float) * (sub ? sub : 1));
    if (!centre)
        return slfm_fail("twnet: out of memory");
    const int W = 3 * w;
    for (int p = 0; p < h; p++)
        for (int q = 0; q < w; q++)
            centre[(size_t)p * w + q] = view[(size_t)(3 * p + 1) * W + 3 * q + 1];
    int rc = slfm_quantile(centre, sub, 0.05, lo);
    if (rc == 0)
        rc = slfm_quantile(centre, sub, 0.99, hi);
    free(centre);
    return rc;
}

double slfm_twnet_range_scale(float lo, float hi)
{
    const double range = (double)hi - (double)lo;
    return range > 1e-6 * fmax(fabs((double)hi), 1.0) ? 1.0 / range : 0.0;
}

int slfm_twnet_normalise(const float *view, int h, int w, float *phases, float *lo_out, float *hi_out)
{
    float lo, hi;
    if (slfm_twnet_view_range(view, h, w, &lo, &hi) != 0)
        return -1;
    const size_t sub = (size_t)h * w;
    slfm_tw_split_phases(view, h, w, phases);
    const double scale = slfm_twnet_range_scale(lo, hi);
    for (size_t i = 0; i < 9 * sub; i++) {
        const double v = ((double)phases[i] - lo) * scale;
        phases[i] = v > 0 ? (float)v : 0.0f;
    }
    if (lo_out)
        *lo_out = lo;
    if (hi_out)
        *hi_out = hi;
    return 0;
}

/* ---- Activations ---- */
enum {
    A_IN, A_HEAD, A_S1, A_P1, A_S2, A_P2, A_S3, A_P3, A_S4, A_P4, A_BOT,
    A_U4, A_D4, A_U3, A_D3, A_U2, A_D2, A_U1, A_D1, A_EXP, A_PS, A_Z, A_COUNT
};
static const char *const act_names[A_COUNT] = {
    "input", "head", "enc1", "pool1", "enc2", "pool2", "enc3", "pool3", "enc4", "pool4", "bottleneck",
    "up4", "dec4", "up3", "dec3", "up2", "dec2", "up1", "dec1", "expand", "shuffle", "tail",
};
/* Channels and resolution level (0: Hp x Wp, l: / 2^l; -1: 3 Hp x 3 Wp). */
static const int act_channels[A_COUNT] = {9, 16, 16, 16, 32, 32, 32, 32, 64, 64, 64,
                                          64, 32, 32, 32, 32, 16, 16, 16, 144, 16, 1};
static const int act_level[A_COUNT] = {0, 0, 0, 1, 1, 2, 2, 3, 3, 4, 4, 3, 3, 2, 2, 1, 1, 0, 0, 0, -1, -1};

struct slfm_twnet_work {
    int h, w, Hp, Wp;
    slfm_twnet_mode mode;
    int ah[A_COUNT], aw[A_COUNT];
    float *act[A_COUNT];    /* the expand, shuffle and tail activations exist only from FULL up */
    float *grad[A_COUNT];   /* TRAIN only; decoder (up, skip) pairs are contiguous */
    float *scratch;
    /* slfm_twnet_infer's activations, input to dec1, in the padded layout of recon/conv2d.h
     * ([c][h + 2][pstride], zero halo; each decoder's (up, skip) pair contiguous), so that no layer
     * copies its input. */
    float *pad[A_COUNT];
    size_t pstride[A_COUNT];
    /* The fused tail of slfm_twnet_infer: three E rows [144][tail_stride] and a zero row, and the nine
     * sub-pixel planes of one output sub-row. */
    size_t tail_stride;
    float *tail_rows[3], *tail_zero, *tail_out;
    float *block;           /* the one allocation everything above points into */
};

int slfm_twnet_activation_count(void) { return A_COUNT; }

static size_t act_size(const slfm_twnet_work *wk, int a) { return (size_t)act_channels[a] * wk->ah[a] * wk->aw[a]; }

static size_t round_up(size_t n, size_t a) { return (n + a - 1) / a * a; }

int slfm_twnet_work_create(int h, int w, slfm_twnet_mode mode, slfm_twnet_work **out)
{
    *out = NULL;
    if (h < 1 || w < 1 || h > 16384 || w > 16384)
        return slfm_fail("twnet: input %dx%d out of range", h, w);
    if (mode < SLFM_TWNET_INFER || mode > SLFM_TWNET_TRAIN)
        return slfm_fail("twnet: unknown work mode %d", (int)mode);
    slfm_twnet_work *wk = calloc(1, sizeof *wk);
    if (!wk)
        return slfm_fail("twnet: out of memory");
    wk->h = h;
    wk->w = w;
    wk->Hp = (int)round_up((size_t)h, SLFM_TWNET_ALIGN);
    wk->Wp = (int)round_up((size_t)w, SLFM_TWNET_ALIGN);
    wk->mode = mode;
    const bool full = mode >= SLFM_TWNET_FULL, training = mode == SLFM_TWNET_TRAIN;
    for (int a = 0; a < A_COUNT; a++) {
        if (act_level[a] < 0) {
            wk->ah[a] = 3 * wk->Hp;
            wk->aw[a] = 3 * wk->Wp;
        } else {
            wk->ah[a] = wk->Hp >> act_level[a];
            wk->aw[a] = wk->Wp >> act_level[a];
        }
    }
    /* Scratch: the largest staging any forward, transposed or weight-gradient convolution needs. */
    static const int out_act[SLFM_TWNET_LAYERS] = {A_HEAD, A_S1, A_S2, A_S3, A_S4, A_BOT,
                                                   A_D4, A_D3, A_D2, A_D1, A_EXP, A_Z};
    size_t scratch = 0;
    for (int l = 0; l < SLFM_TWNET_LAYERS; l++) {
        const slfm_twnet_layer *L = &slfm_twnet_layers[l];
        const int H = wk->ah[out_act[l]], Wd = wk->aw[out_act[l]];
        size_t s = slfm_conv2d_scratch_bound(L->cin, L->k, Wd);
        if (training) {
            s = s > slfm_conv2d_scratch_bound(L->cout, L->k, Wd) ? s : slfm_conv2d_scratch_bound(L->cout, L->k, Wd);
            size_t sd = slfm_conv2d_dw_scratch_floats(L->cin, L->k, H, Wd);
            s = s > sd ? s : sd;
        }
        scratch = s > scratch ? s : scratch;
    }
    /* One block, every array 64-byte aligned. */
    const size_t align = 16;
    size_t total = 0, offs[A_COUNT], goff[A_COUNT];
    for (int a = 0; a < A_COUNT; a++) {
        offs[a] = SIZE_MAX;
        goff[a] = SIZE_MAX;
        if (!full)
            continue;
        offs[a] = total;
        total += round_up(act_size(wk, a), align);
    }
    if (training) {
        /* Gradients: decoder pairs (up_k, skip_k) contiguous, so the transposed convolution of dec_k writes
         * both at once. */
        static const int pair_up[4] = {A_U4, A_U3, A_U2, A_U1}, pair_skip[4] = {A_S4, A_S3, A_S2, A_S1};
        for (int p = 0; p < 4; p++) {
            goff[pair_up[p]] = total;
            total += act_size(wk, pair_up[p]);
            goff[pair_skip[p]] = total;
            total = round_up(total + act_size(wk, pair_skip[p]), align);
        }
        for (int a = 1; a < A_COUNT; a++)
            if (goff[a] == SIZE_MAX) {
                goff[a] = total;
                total += round_up(act_size(wk, a), align);
            }
    }
    /* Padded inference tensors, input to dec1; (up_k, skip_k) adjacent. */
    size_t poff[A_COUNT];
    static const int pad_order[] = {A_IN, A_HEAD, A_U1, A_S1, A_P1, A_U2, A_S2, A_P2, A_U3, A_S3, A_P3,
                                    A_U4, A_S4, A_P4, A_BOT, A_D4, A_D3, A_D2, A_D1};
    for (int a = 0; a < A_COUNT; a++)
        poff[a] = SIZE_MAX;
    for (size_t i = 0; i < sizeof pad_order / sizeof pad_order[0]; i++) {
        const int a = pad_order[i];
        wk->pstride[a] = slfm_conv2d_padded_stride(wk->aw[a]);
        poff[a] = total;
        total += (size_t)act_channels[a] * (wk->ah[a] + 2) * wk->pstride[a];
        /* An up tensor is followed directly by its skip; pad everything else to the alignment. */
        if (a != A_U1 && a != A_U2 && a != A_U3 && a != A_U4)
            total = round_up(total, align);
    }
    const size_t scratch_off = total;
    total += round_up(scratch, align);
    wk->tail_stride = round_up(slfm_conv2d_shuffle3_stride(wk->Wp), align);
    const size_t tail_row = (size_t)slfm_twnet_layers[L_EXPAND].cout * wk->tail_stride;
    const size_t tail_off = total;
    total += 4 * tail_row + round_up((size_t)9 * wk->Wp + 64, align);
    wk->block = aligned_alloc(64, round_up(total * sizeof(float), 64));
    if (!wk->block) {
        free(wk);
        return slfm_fail("twnet: out of memory for %.1f MB of activations", total * 4.0 / 1e6);
    }
    memset(wk->block, 0, total * sizeof(float));
    for (int a = 0; a < A_COUNT; a++) {
        wk->act[a] = offs[a] != SIZE_MAX ? wk->block + offs[a] : NULL;
        wk->grad[a] = goff[a] != SIZE_MAX ? wk->block + goff[a] : NULL;
        wk->pad[a] = poff[a] != SIZE_MAX ? wk->block + poff[a] : NULL;
    }
    wk->scratch = wk->block + scratch_off;
    for (int i = 0; i < 3; i++)
        wk->tail_rows[i] = wk->block + tail_off + (size_t)i * tail_row;
    wk->tail_zero = wk->block + tail_off + 3 * tail_row;
    wk->tail_out = wk->block + tail_off + 4 * tail_row;
    *out = wk;
    return 0;
}

void slfm_twnet_work_free(slfm_twnet_work *wk)
{
    if (!wk)
        return;
    free(wk->block);
    free(wk);
}

const float *slfm_twnet_activation(const slfm_twnet_work *wk, int index, const char **name, int *c, int *h, int *w)
{
    if (index < 0 || index >= A_COUNT || !wk->act[index])
        return NULL;
    if (name)
        *name = act_names[index];
    if (c)
        *c = act_channels[index];
    if (h)
        *h = wk->ah[index];
    if (w)
        *w = wk->aw[index];
    return wk->act[index];
}

void slfm_twnet_logits(const slfm_twnet_work *wk, float *z)
{
    if (!wk->act[A_Z])
        return;
    slfm_nn_crop(wk->act[A_Z], 1, wk->ah[A_Z], wk->aw[A_Z], 3 * wk->h, 3 * wk->w, z);
}

static void conv(const slfm_twnet *n, slfm_twnet_work *wk, int layer, int in_a, int in_b, int out, bool relu)
{
    const slfm_conv2d_plan *p = &n->fwd[layer];
    const int H = wk->ah[out], W = wk->aw[out];
    const int ca = act_channels[in_a];
    slfm_conv2d_run(p, wk->act[in_a], ca, in_b >= 0 ? wk->act[in_b] : NULL, H, W, wk->act[out],
                    relu ? SLFM_CONV_RELU : 0, wk->scratch, 0, H);
}

/* Head, encoder, bottleneck and decoder: everything up to dec1. */
static void trunk(const slfm_twnet *n, slfm_twnet_work *wk, const float *phases)
{
    slfm_nn_pad_replicate(phases, 9, wk->h, wk->w, wk->Hp, wk->Wp, wk->act[A_IN]);
    conv(n, wk, L_HEAD, A_IN, -1, A_HEAD, false);
    static const int enc_layer[4] = {L_ENC1, L_ENC2, L_ENC3, L_ENC4};
    static const int enc_in[4] = {A_HEAD, A_P1, A_P2, A_P3}, enc_out[4] = {A_S1, A_S2, A_S3, A_S4};
    static const int pool_out[4] = {A_P1, A_P2, A_P3, A_P4};
    for (int e = 0; e < 4; e++) {
        conv(n, wk, enc_layer[e], enc_in[e], -1, enc_out[e], true);
        slfm_nn_maxpool2_forward(wk->act[enc_out[e]], act_channels[enc_out[e]], wk->ah[enc_out[e]],
                                 wk->aw[enc_out[e]], wk->act[pool_out[e]]);
    }
    conv(n, wk, L_BOT, A_P4, -1, A_BOT, true);
    static const int dec_layer[4] = {L_DEC4, L_DEC3, L_DEC2, L_DEC1};
    static const int dec_from[4] = {A_BOT, A_D4, A_D3, A_D2}, dec_up[4] = {A_U4, A_U3, A_U2, A_U1};
    static const int dec_skip[4] = {A_S4, A_S3, A_S2, A_S1}, dec_out[4] = {A_D4, A_D3, A_D2, A_D1};
    for (int d = 0; d < 4; d++) {
        const int f = dec_from[d];
        slfm_nn_upsample2_forward(wk->act[f], act_channels[f], wk->ah[f], wk->aw[f], wk->act[dec_up[d]]);
        conv(n, wk, dec_layer[d], dec_up[d], dec_skip[d], dec_out[d], true);
    }
}

void slfm_twnet_forward(const slfm_twnet *n, slfm_twnet_work *wk, const float *phases, float *r)
{
    if (wk->mode < SLFM_TWNET_FULL) {
        slfm_twnet_infer(n, wk, phases, r);
        return;
    }
    trunk(n, wk, phases);
    conv(n, wk, L_EXPAND, A_D1, -1, A_EXP, false);
    slfm_nn_pixel_shuffle(wk->act[A_EXP], 16, 3, wk->Hp, wk->Wp, wk->act[A_PS]);
    {
        float *ps = wk->act[A_PS];
        const size_t np = act_size(wk, A_PS);
        for (size_t i = 0; i < np; i++)
            ps[i] = ps[i] > 0 ? ps[i] : 0.0f;
    }
    conv(n, wk, L_TAIL, A_PS, -1, A_Z, false);
    /* Crop to 3h x 3w and squash. */
    const int Hf = 3 * wk->h, Wf = 3 * wk->w, Wz = wk->aw[A_Z];
    for (int y = 0; y < Hf; y++)
        slfm_nn_sigmoid(wk->act[A_Z] + (size_t)y * Wz, (size_t)Wf, r + (size_t)y * Wf);
}

/* Weight and bias gradients of a layer, and optionally the gradient of its input (through the packed
 * transposed weights) into dx. */
static void conv_backward(const slfm_twnet *n, slfm_twnet_work *wk, int layer, int in_a, int in_b, int out,
                          float *grad, float *dx)
{
    const slfm_twnet_layer *L = &slfm_twnet_layers[layer];
    const int H = wk->ah[out], W = wk->aw[out];
    slfm_conv2d_backward_weights(L->cin, L->cout, L->k, wk->act[in_a], act_channels[in_a],
                                 in_b >= 0 ? wk->act[in_b] : NULL, H, W, wk->grad[out], grad + L->weight_offset,
                                 grad + L->bias_offset, wk->scratch);
    if (dx)
        slfm_conv2d_run(&n->bwd[layer], wk->grad[out], L->cout, NULL, H, W, dx, 0, wk->scratch, 0, H);
}

static void relu_back(slfm_twnet_work *wk, int a)
{
    slfm_nn_relu_backward(wk->act[a], wk->grad[a], act_size(wk, a), wk->grad[a]);
}

void slfm_twnet_backward(const slfm_twnet *n, slfm_twnet_work *wk, const float *dz, float *grad)
{
    if (wk->mode != SLFM_TWNET_TRAIN)
        return;
    slfm_nn_uncrop(dz, 1, 3 * wk->h, 3 * wk->w, wk->ah[A_Z], wk->aw[A_Z], wk->grad[A_Z]);
    conv_backward(n, wk, L_TAIL, A_PS, -1, A_Z, grad, wk->grad[A_PS]);
    relu_back(wk, A_PS);
    slfm_nn_pixel_unshuffle(wk->grad[A_PS], 16, 3, wk->Hp, wk->Wp, wk->grad[A_EXP]);
    conv_backward(n, wk, L_EXPAND, A_D1, -1, A_EXP, grad, wk->grad[A_D1]);
    static const int dec_layer[4] = {L_DEC1, L_DEC2, L_DEC3, L_DEC4};
    static const int dec_out[4] = {A_D1, A_D2, A_D3, A_D4}, dec_up[4] = {A_U1, A_U2, A_U3, A_U4};
    static const int dec_skip[4] = {A_S1, A_S2, A_S3, A_S4}, dec_from[4] = {A_D2, A_D3, A_D4, A_BOT};
    for (int d = 0; d < 4; d++) {
        relu_back(wk, dec_out[d]);
        /* The transposed convolution writes d(up) and d(skip), contiguous in memory. */
        conv_backward(n, wk, dec_layer[d], dec_up[d], dec_skip[d], dec_out[d], grad, wk->grad[dec_up[d]]);
        const int f = dec_from[d];
        slfm_nn_upsample2_backward(wk->grad[dec_up[d]], act_channels[f], wk->ah[f], wk->aw[f], wk->grad[f]);
    }
    relu_back(wk, A_BOT);
    conv_backward(n, wk, L_BOT, A_P4, -1, A_BOT, grad, wk->grad[A_P4]);
    static const int enc_layer[4] = {L_ENC4, L_ENC3, L_ENC2, L_ENC1};
    static const int enc_out[4] = {A_S4, A_S3, A_S2, A_S1}, enc_in[4] = {A_P3, A_P2, A_P1, A_HEAD};
    static const int pool_out[4] = {A_P4, A_P3, A_P2, A_P1};
    for (int e = 0; e < 4; e++) {
        const int s = enc_out[e];
        slfm_nn_maxpool2_backward_acc(wk->act[s], act_channels[s], wk->ah[s], wk->aw[s], wk->grad[pool_out[e]],
                                      wk->grad[s]);
        relu_back(wk, s);
        conv_backward(n, wk, enc_layer[e], enc_in[e], -1, s, grad, wk->grad[enc_in[e]]);
    }
    conv_backward(n, wk, L_HEAD, A_IN, -1, A_HEAD, grad, NULL);
}

/* Padded-layout helpers: the interior origin and the channel stride of tensor a. */
static inline float *pin(const slfm_twnet_work *wk, int a) { return wk->pad[a] + wk->pstride[a] + 1; }
static inline size_t pcs(const slfm_twnet_work *wk, int a) { return (size_t)(wk->ah[a] + 2) * wk->pstride[a]; }

static void pconv(const slfm_twnet *n, slfm_twnet_work *wk, int layer, int in, int out, int flags)
{
    slfm_conv2d_run_padded(&n->fwd[layer], wk->pad[in], wk->ah[out], wk->aw[out], wk->pstride[in], pin(wk, out),
                           pcs(wk, out), wk->pstride[out], flags, 0, wk->ah[out]);
}

void slfm_twnet_infer(const slfm_twnet *n, slfm_twnet_work *wk, const float *phases, float *r)
{
    const int Hp = wk->Hp, Wp = wk->Wp, h = wk->h, w = wk->w, Wf = 3 * w;
    /* Replicate padding to Hp x Wp into the padded input (its zero halo is the convolution's padding). */
    {
        const size_t sw = wk->pstride[A_IN], cs = pcs(wk, A_IN);
        float *dst0 = pin(wk, A_IN);
        for (int ch = 0; ch < 9; ch++)
            for (int y = 0; y < Hp; y++) {
                const float *src = phases + ((size_t)ch * h + (y < h ? y : h - 1)) * w;
                float *d = dst0 + ch * cs + (size_t)y * sw;
                memcpy(d, src, sizeof(float) * (size_t)w);
                for (int x = w; x < Wp; x++)
                    d[x] = src[w - 1];
            }
    }
    pconv(n, wk, L_HEAD, A_IN, A_HEAD, 0);
    static const int enc_layer[4] = {L_ENC1, L_ENC2, L_ENC3, L_ENC4};
    static const int enc_in[4] = {A_HEAD, A_P1, A_P2, A_P3}, enc_out[4] = {A_S1, A_S2, A_S3, A_S4};
    static const int pool_out[4] = {A_P1, A_P2, A_P3, A_P4};
    for (int e = 0; e < 4; e++) {
        const int s = enc_out[e], p = pool_out[e];
        pconv(n, wk, enc_layer[e], enc_in[e], s, SLFM_CONV_RELU);
        slfm_nn_maxpool2_forward_strided(pin(wk, s), pcs(wk, s), wk->pstride[s], act_channels[s], wk->ah[s],
                                         wk->aw[s], pin(wk, p), pcs(wk, p), wk->pstride[p]);
    }
    pconv(n, wk, L_BOT, A_P4, A_BOT, SLFM_CONV_RELU);
    static const int dec_layer[4] = {L_DEC4, L_DEC3, L_DEC2, L_DEC1};
    static const int dec_from[4] = {A_BOT, A_D4, A_D3, A_D2}, dec_up[4] = {A_U4, A_U3, A_U2, A_U1};
    static const int dec_out[4] = {A_D4, A_D3, A_D2, A_D1};
    for (int d = 0; d < 4; d++) {
        const int f = dec_from[d], u = dec_up[d];
        slfm_nn_upsample2_forward_strided(pin(wk, f), pcs(wk, f), wk->pstride[f], act_channels[f], wk->ah[f],
                                          wk->aw[f], pin(wk, u), pcs(wk, u), wk->pstride[u]);
        /* cat([up, skip]): the skip's planes follow the up tensor's in memory, in the same layout. */
        pconv(n, wk, dec_layer[d], u, dec_out[d], SLFM_CONV_RELU);
    }
    /* The tail, sub-row by sub-row: E = ReLU(expand(dec1)) (ReLU commutes with the shuffle), then the
     * shuffle and the 3x3 convolution together, on three E rows in a ring. */
    const slfm_conv2d_plan *ex = &n->fwd[L_EXPAND];
    const slfm_twnet_layer *T = &slfm_twnet_layers[L_TAIL];
    const float *tail_w = n->params + T->weight_offset, tail_b = n->params[T->bias_offset];
    const size_t S = wk->tail_stride;
    float *const *ring = wk->tail_rows;
#define E_ROW(y)                                                                                         \
    slfm_conv2d_run_padded(ex, wk->pad[A_D1], Hp, Wp, wk->pstride[A_D1], ring[(y) % 3] + 1, S, 0,         \
                           SLFM_CONV_RELU, (y), (y) + 1)
    E_ROW(0);
    for (int Y = 0; Y < h; Y++) {
        if (Y + 1 < Hp)
            E_ROW(Y + 1);
        const float *rows[3] = {Y > 0 ? ring[(Y + 2) % 3] : wk->tail_zero, ring[Y % 3],
                                Y + 1 < Hp ? ring[(Y + 1) % 3] : wk->tail_zero};
        slfm_conv2d_shuffle3_row(16, rows, S, w, tail_w, wk->tail_out);
        for (int a = 0; a < 3; a++) {
            float *dst = r + (size_t)(3 * Y + a) * Wf;
            for (int b = 0; b < 3; b++) {
                const float *src = wk->tail_out + (size_t)(3 * a + b) * w;
                for (int X = 0; X < w; X++)
                    dst[3 * X + b] = src[X] + tail_b;
            }
            slfm_nn_sigmoid(dst, (size_t)Wf, dst);
        }
    }
#undef E_ROW
}
