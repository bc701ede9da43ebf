#include "recon/serenet.h"

#include "recon/array_util.h"
#include "recon/depth_decompose.h"
#include "recon/error.h"
#include "recon/rng.h"
#include "recon/team_share.h"

#include <math.h>
#include <omp.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>

/* Output channels of the nine convolutions (their Sequential indices are in slfm_serenet_tensor_name). */
static const int conv_out[SLFM_SERENET_CONVS] = {64, 32, 32, 16, 16, 8, 8, 4, 1};
/* Resolution level (0: measurement grid, 1: x2, 2: x4) each convolution runs at. */
static const int conv_level[SLFM_SERENET_CONVS] = {0, 0, 0, 0, 1, 1, 2, 2, 2};

static int scratch_new(slfm_serenet *net);
static void scratch_delete(slfm_serenet *net);

const char *slfm_serenet_tensor_name(int t)
{
    static const char *const names[SLFM_SERENET_TENSORS] = {
        "fusion.0.weight",  "fusion.0.bias",  "fusion.2.weight",  "fusion.2.bias",  "fusion.4.weight",
        "fusion.4.bias",    "fusion.6.weight", "fusion.6.bias",   "fusion.9.weight", "fusion.9.bias",
        "fusion.11.weight", "fusion.11.bias", "fusion.14.weight", "fusion.14.bias", "fusion.16.weight",
        "fusion.16.bias",   "fusion.18.weight", "fusion.18.bias",
    };
    return t >= 0 && t < SLFM_SERENET_TENSORS ? names[t] : NULL;
}

int slfm_serenet_init(slfm_serenet *net, int nviews)
{
    memset(net, 0, sizeof *net);
    if (nviews < 1 || nviews > SLFM_SERENET_MAX_VIEWS)
        return slfm_fail("serenet: %d input views (1..%d)", nviews, SLFM_SERENET_MAX_VIEWS);
    net->nviews = nviews;
    net->slope = 0.1f;
    net->nnum = 13;
    net->scan = 3;
    snprintf(net->scaling, sizeof net->scaling, "reference");
    size_t n = 0;
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        net->cin[i] = i == 0 ? nviews : conv_out[i - 1];
        net->cout[i] = conv_out[i];
        net->offset[2 * i] = n;
        n += (size_t)net->cout[i] * net->cin[i] * 27;
        net->offset[2 * i + 1] = n;
        n += (size_t)net->cout[i];
    }
    net->num_params = n;
    net->params = calloc(n, sizeof(float));
    if (!net->params)
        return slfm_fail("serenet: out of memory for %zu parameters", n);
    for (int i = 0; i < nviews; i++)
        net->view_index[i] = -1;
    if (scratch_new(net) != 0) {
        free(net->params);
        net->params = NULL;
        return -1;
    }
    return 0;
}

void slfm_serenet_free(slfm_serenet *net)
{
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        slfm_conv3d_layer_free(&net->layer[i]);
        slfm_conv3d_bf16_layer_free(&net->layer_bf16[i]);
    }
    free(net->params);
    scratch_delete(net);
    memset(net, 0, sizeof *net);
}

void slfm_serenet_init_random(slfm_serenet *net, unsigned long long seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        const double bound = 1.0 / sqrt(27.0 * net->cin[i]);
        float *w = net->params + net->offset[2 * i], *b = net->params + net->offset[2 * i + 1];
        for (size_t k = 0; k < (size_t)net->cout[i] * net->cin[i] * 27; k++)
            w[k] = (float)slfm_rng_range(&r, -bound, bound);
        for (int k = 0; k < net->cout[i]; k++)
            b[k] = (float)slfm_rng_range(&r, -bound, bound);
    }
    net->trained = false;
    net->prepared = false;
}

int slfm_serenet_prepare(slfm_serenet *net)
{
    slfm_serenet_release_scratch(net); /* its pair rings follow the layer precision */
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        slfm_conv3d_layer_free(&net->layer[i]);
        if (slfm_conv3d_layer_init(&net->layer[i], net->params + net->offset[2 * i],
                                   net->params + net->offset[2 * i + 1], net->cin[i], net->cout[i], net->slope,
                                   -1) != 0)
            return slfm_error_prefix("serenet: layer %s", slfm_serenet_tensor_name(2 * i));
        slfm_conv3d_bf16_layer_free(&net->layer_bf16[i]);
        if ((net->bf16_layers >> i & 1) && slfm_conv3d_bf16_layer_init(&net->layer_bf16[i], net->params + net->offset[2 * i],
                                                     net->params + net->offset[2 * i + 1], net->cin[i],
                                                     net->cout[i], net->slope) != 0) {
            net->bf16 = false;
            net->bf16_layers = 0;
            return slfm_error_prefix("serenet: layer %s", slfm_serenet_tensor_name(2 * i));
        }
    }
    net->prepared = true;
    return 0;
}

int slfm_serenet_set_bf16_layers(slfm_serenet *net, unsigned mask)
{
    if (mask >> SLFM_SERENET_CONVS)
        return slfm_fail("serenet: bfloat16 layer mask 0x%x names layers beyond the %d convolutions", mask,
                         SLFM_SERENET_CONVS);
    if (mask && !slfm_conv_bf16_available())
        return slfm_fail("serenet: bfloat16 inference needs AVX-512 BF16, which this CPU (or SLFM_CONV_ISA) lacks");
    net->bf16 = mask != 0;
    net->bf16_layers = mask;
    return slfm_serenet_prepare(net);
}

/* Appends ", <name> (conv(s) a-b, c)" for the convs whose mask bit equals `bit`. */
static void append_convs(char *buf, size_t len, unsigned mask, unsigned bit, const char *name)
{
    size_t n = strlen(buf);
    int count = 0;
    for (int i = 0; i < SLFM_SERENET_CONVS; i++)
        count += (mask >> i & 1) == bit;
    if (!count)
        return;
    n += (size_t)snprintf(buf + n, n < len ? len - n : 0, "%s%s (conv%s ", n ? ", " : "", name, count > 1 ? "s" : "");
    bool first = true;
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        if ((mask >> i & 1) != bit || (i > 0 && (mask >> (i - 1) & 1) == bit))
            continue;
        int j = i;
        while (j + 1 < SLFM_SERENET_CONVS && (mask >> (j + 1) & 1) == bit)
            j++;
        n += (size_t)snprintf(buf + n, n < len ? len - n : 0, j > i ? "%s%d-%d" : "%s%d", first ? "" : ", ", i + 1, j + 1);
        first = false;
    }
    snprintf(buf + n, n < len ? len - n : 0, ")");
}

const char *slfm_serenet_precision(const slfm_serenet *net, char *buf, size_t len)
{
    const unsigned all = (1u << SLFM_SERENET_CONVS) - 1, m = net->bf16 ? net->bf16_layers & all : 0;
    if (len == 0)
        return buf;
    buf[0] = 0;
    if (m == 0 || m == all) {
        snprintf(buf, len, "%s", m ? "bfloat16" : "float32");
        return buf;
    }
    append_convs(buf, len, m, 1, "bfloat16");
    append_convs(buf, len, m, 0, "float32");
    return buf;
}

int slfm_serenet_set_bf16(slfm_serenet *net, bool on)
{
    return slfm_serenet_set_bf16_layers(net, on ? SLFM_SERENET_BF16_LAYERS : 0);
}

double slfm_serenet_macs(const slfm_serenet *net, int ndepths, int h, int w)
{
    return slfm_serenet_macs_kept(net, ndepths, 0, ndepths, h, w);
}

double slfm_serenet_macs_kept(const slfm_serenet *net, int ndepths, int keep_first, int keep_count, int h, int w)
{
    double m = 0;
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        const int f = 1 << conv_level[i], reach = 8 - i;
        const int lo = keep_first - reach > 0 ? keep_first - reach : 0;
        const int hi = keep_first + keep_count + reach < ndepths ? keep_first + keep_count + reach : ndepths;
        m += slfm_conv3d_macs(net->cin[i], net->cout[i], hi - lo, h * f, w * f);
    }
    return m;
}

/* ---- The streaming pass ------------------------------------------------------------------------- */

/* Ring buffers: slot k of a ring holds depth plane d with d % RING == k. Four slots: a convolution reads
 * depths d - 1 .. d + 1 of its input while, in the same step, its producer writes d + 2 (window_steps). */
enum { RING = 4 };

typedef struct {
    slfm_plane_geom g[3];          /* levels 0, 1, 2 */
    float *in_ring;                /* decomposed input, nviews channels, level 0 */
    float *ring[SLFM_SERENET_CONVS]; /* ring of each conv's output */
    float *up_ring[2];             /* upsampled conv4 (lvl 1) and conv6 (lvl 2) outputs */
    uint32_t *pair_ring[SLFM_SERENET_CONVS]; /* bf16 only: each conv's input rounded to pair planes, by its producer */
    float *plain;                  /* hook scratch: the largest plane unpadded */
    float *rows;                   /* one level-2 row per thread for the resampling passes */
    int *cols;                     /* final resize column tables: 2 x (output width) */
    slfm_linear_axis up_y[2], up_x[2];
    int threads;                   /* rows holds one row per thread of this many */
    unsigned bf16_layers;          /* the pair rings allocated for these convs */
} engine;

/* The engine kept between calls (slfm_serenet.scratch). */
struct slfm_serenet_scratch {
    pthread_mutex_t lock;
    bool held;
    engine e;
};

static size_t plane_floats(const slfm_plane_geom *g, int c) { return g->cstride * (size_t)c; }

static void engine_free(engine *e)
{
    for (int i = 0; i < 3; i++)
        slfm_plane_geom_free(&e->g[i]);
    slfm_plane_free(e->in_ring);
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        slfm_plane_free(e->ring[i]);
        slfm_plane_free((float *)e->pair_ring[i]);
    }
    for (int i = 0; i < 2; i++) {
        slfm_plane_free(e->up_ring[i]);
        slfm_linear_axis_free(&e->up_y[i]);
        slfm_linear_axis_free(&e->up_x[i]);
    }
    free(e->plain);
    free(e->rows);
    free(e->cols);
    memset(e, 0, sizeof *e);
}

static int engine_init(engine *e, const slfm_serenet *net, int h, int w, bool hook)
{
    memset(e, 0, sizeof *e);
    for (int l = 0; l < 3; l++)
        if (slfm_plane_geom_init(&e->g[l], h << l, w << l) != 0) {
            engine_free(e);
            return -1;
        }
    e->in_ring = slfm_plane_alloc(&e->g[0], RING * net->nviews);
    bool ok = e->in_ring != NULL;
    for (int i = 0; i < SLFM_SERENET_CONVS && ok; i++)
        ok = (e->ring[i] = slfm_plane_alloc(&e->g[conv_level[i]], RING * net->cout[i])) != NULL;
    if (ok)
        ok = (e->up_ring[0] = slfm_plane_alloc(&e->g[1], RING * net->cout[3])) &&
             (e->up_ring[1] = slfm_plane_alloc(&e->g[2], RING * net->cout[5]));
    for (int i = 0; i < SLFM_SERENET_CONVS && ok; i++)
        if (net->bf16_layers >> i & 1)
            ok = (e->pair_ring[i] = slfm_pair_plane_alloc(&e->g[conv_level[i]], RING * 2 * ((net->cin[i] + 1) / 2))) != NULL;
    if (ok) {
        /* A window's output columns: at most round(w * nnum / scan) + 1. */
        const size_t ncols = (size_t)((double)(w + 2) * net->nnum / net->scan) + 2;
        e->threads = omp_get_max_threads();
        e->bf16_layers = net->bf16_layers;
        ok = (e->rows = malloc(sizeof(float) * (size_t)e->threads * (size_t)((w << 2) + 16))) != NULL &&
             (e->cols = malloc(sizeof(int) * 2 * ncols)) != NULL;
        if (!ok)
            slfm_fail("serenet: out of memory for row buffers");
    }
    if (ok && hook) {
        size_t most = (size_t)net->nviews * h * w;
        for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
            size_t s = (size_t)net->cout[i] * ((size_t)h << conv_level[i]) * ((size_t)w << conv_level[i]);
            if (s > most)
                most = s;
        }
        ok = (e->plain = malloc(sizeof(float) * most)) != NULL;
        if (!ok)
            slfm_fail("serenet: out of memory for the hook's plane");
    }
    /* x2 upsampling, PyTorch's scale_factor=2: source = 0.5 * (i + 0.5) - 0.5. */
    for (int u = 0; ok && u < 2; u++)
        ok = slfm_linear_axis_init(&e->up_y[u], h << u, h << (u + 1), 0.5) == 0 &&
             slfm_linear_axis_init(&e->up_x[u], w << u, w << (u + 1), 0.5) == 0;
    if (!ok) {
        engine_free(e);
        return -1;
    }
    return 0;
}

static int scratch_new(slfm_serenet *net)
{
    net->scratch = calloc(1, sizeof *net->scratch);
    if (!net->scratch || pthread_mutex_init(&net->scratch->lock, NULL) != 0) {
        free(net->scratch);
        net->scratch = NULL;
        return slfm_fail("serenet: out of memory");
    }
    return 0;
}

void slfm_serenet_release_scratch(const slfm_serenet *net)
{
    struct slfm_serenet_scratch *c = net->scratch;
    if (!c)
        return;
    pthread_mutex_lock(&c->lock);
    if (c->held)
        engine_free(&c->e);
    c->held = false;
    pthread_mutex_unlock(&c->lock);
}

static void scratch_delete(slfm_serenet *net)
{
    if (!net->scratch)
        return;
    slfm_serenet_release_scratch(net);
    pthread_mutex_destroy(&net->scratch->lock);
    free(net->scratch);
    net->scratch = NULL;
}

/* An engine for an h x w window: the kept one when it fits (same size, precision and thread count, a
 * hook plane if asked for), else a new one. Every plane of a kept engine is written before it is read
 * and its pads stay zero (window_pass), so reuse changes no result. */
static int engine_acquire(engine *e, const slfm_serenet *net, int h, int w, bool hook)
{
    struct slfm_serenet_scratch *c = net->scratch;
    if (c) {
        pthread_mutex_lock(&c->lock);
        const bool fits = c->held && c->e.g[0].h == h && c->e.g[0].w == w && (!hook || c->e.plain) &&
                          c->e.threads == omp_get_max_threads() && c->e.bf16_layers == net->bf16_layers;
        if (fits) {
            *e = c->e;
            c->held = false;
        }
        pthread_mutex_unlock(&c->lock);
        if (fits)
            return 0;
    }
    return engine_init(e, net, h, w, hook);
}

/* Keeps e for the next call (replacing an older one), or frees it when the net keeps none. */
static void engine_release(engine *e, const slfm_serenet *net)
{
    struct slfm_serenet_scratch *c = net->scratch;
    if (!c) {
        engine_free(e);
        return;
    }
    pthread_mutex_lock(&c->lock);
    if (c->held)
        engine_free(&c->e);
    c->e = *e;
    c->held = true;
    pthread_mutex_unlock(&c->lock);
    memset(e, 0, sizeof *e);
}

size_t slfm_serenet_window_bytes(const slfm_serenet *net, int h, int w)
{
    slfm_plane_geom g[3];
    size_t floats = 0;
    for (int l = 0; l < 3; l++) {
        if (slfm_plane_geom_init(&g[l], h << l, w << l) != 0) {
            for (int k = 0; k < l; k++)
                slfm_plane_geom_free(&g[k]);
            return SIZE_MAX;
        }
        floats += g[l].npos + SLFM_CONV_MAX_BLOCK + 16; /* the mask */
    }
    floats += plane_floats(&g[0], RING * net->nviews);
    for (int i = 0; i < SLFM_SERENET_CONVS; i++)
        floats += plane_floats(&g[conv_level[i]], RING * net->cout[i]);
    floats += plane_floats(&g[1], RING * net->cout[3]) + plane_floats(&g[2], RING * net->cout[5]);
    for (int i = 0; i < SLFM_SERENET_CONVS; i++)
        if (net->bf16_layers >> i & 1)
            floats += RING * slfm_pair_plane_elems(&g[conv_level[i]], net->cin[i]);
    for (int l = 0; l < 3; l++)
        slfm_plane_geom_free(&g[l]);
    return floats * sizeof(float);
}

static float *slot(float *ring, const slfm_plane_geom *g, int channels, int d)
{
    return ring + plane_floats(g, channels) * (size_t)(d % RING);
}

/* The three input planes of depth d from a ring of `channels` channels over `ndepths` depths. */
static void ring_inputs(float *ring, const slfm_plane_geom *g, int channels, int d, int ndepths,
                        const float **prev, const float **cur, const float **next)
{
    *prev = d > 0 ? slot(ring, g, channels, d - 1) : NULL;
    *cur = slot(ring, g, channels, d);
    *next = d + 1 < ndepths ? slot(ring, g, channels, d + 1) : NULL;
}

/* Slot d of conv k's input pair ring, or NULL where conv k runs in float32 (its producer then writes no
 * pairs). */
static uint32_t *pair_slot(const slfm_serenet *net, const engine *e, int k, int d)
{
    if (!(net->bf16_layers >> k & 1))
        return NULL;
    const size_t ps = slfm_pair_plane_elems(&e->g[conv_level[k]], net->cin[k]);
    return e->pair_ring[k] + ps * (size_t)(d % RING);
}

/* (Called by every thread of window_pass's team, as the functions below: each does its share, with no
 * barrier.) Conv k's output plane at depth d, slot d of ring[k], from its input ring src (float32) or its
 * input pair ring (bf16, written by the producer); pairs: NULL, or where the next conv wants this output
 * rounded. */
static void run_conv(const slfm_serenet *net, engine *e, int k, const slfm_plane_geom *g, float *src, int d, int D,
                     uint32_t *pairs)
{
    float *o = slot(e->ring[k], g, net->cout[k], d);
    if (!(net->bf16_layers >> k & 1)) {
        const float *pv, *cu, *nx;
        ring_inputs(src, g, net->cin[k], d, D, &pv, &cu, &nx);
        slfm_conv3d_plane_share(&net->layer[k], g, pv, cu, nx, o, pairs);
        return;
    }
    const uint32_t *pv = d > 0 ? pair_slot(net, e, k, d - 1) : NULL;
    const uint32_t *cu = pair_slot(net, e, k, d);
    const uint32_t *nx = d + 1 < D ? pair_slot(net, e, k, d + 1) : NULL;
    slfm_conv3d_bf16_plane_share(&net->layer_bf16[k], g, pv, cu, nx, o, pairs);
}

/* x2 bilinear upsampling of a padded plane into a padded plane of twice the size (PyTorch's
 * interpolate(scale_factor=2, align_corners=False) weights from the axis plans: interior outputs
 * 2k+1 and 2k+2 are 3/4 : 1/4 and 1/4 : 3/4 of inputs k and k+1, the edges clamp). Vertical blend of two
 * rows into the calling thread's row buffer t first (one vector loop), then the fixed horizontal
 * pattern, so both loops vectorise. The thread's share: output rows of channel pairs, each pair's two
 * rows rounded into `pairs` (NULL: none) by the same thread. */
static void upsample2x(const slfm_plane_geom *gi, const float *in, const slfm_plane_geom *go, float *out,
                       int channels, const slfm_linear_axis *ay, const slfm_linear_axis *ax, float *t,
                       uint32_t *pairs)
{
    const int oh = go->h, ow = go->w, iw = gi->w, npairs = (channels + 1) / 2;
    const float a = ax->w0[1], b = ax->w1[1]; /* 0.75, 0.25 */
    long k0, k1;
    slfm_team_share((long)npairs * oh, &k0, &k1);
    const slfm_bf16_pairs_fn round_pairs = pairs ? slfm_bf16_pairs_kernel() : NULL;
    for (long task = k0; task < k1; task++) {
        const int p = (int)(task / oh), y = (int)(task % oh);
        const size_t row = go->origin + (size_t)y * go->wp;
        for (int c = 2 * p; c < channels && c <= 2 * p + 1; c++) {
            const float *base = in + (size_t)c * gi->cstride + gi->origin;
            const float *r0 = base + (size_t)ay->i0[y] * gi->wp, *r1 = base + (size_t)ay->i1[y] * gi->wp;
            const float h0 = ay->w0[y], h1 = ay->w1[y];
            for (int x = 0; x < iw; x++)
                t[x] = h0 * r0[x] + h1 * r1[x];
            float *o = out + (size_t)c * go->cstride + row;
            o[0] = ax->w0[0] * t[ax->i0[0]] + ax->w1[0] * t[ax->i1[0]];
            for (int k = 0; k + 1 < iw; k++) {
                o[2 * k + 1] = a * t[k] + b * t[k + 1];
                o[2 * k + 2] = b * t[k] + a * t[k + 1];
            }
            o[ow - 1] = ax->w0[ow - 1] * t[ax->i0[ow - 1]] + ax->w1[ow - 1] * t[ax->i1[ow - 1]];
        }
        if (pairs)
            round_pairs(out + (size_t)(2 * p) * go->cstride + row,
                        2 * p + 1 < channels ? out + (size_t)(2 * p + 1) * go->cstride + row : NULL,
                        pairs + (size_t)p * go->cstride + row, (size_t)ow);
    }
}

/* The hook runs on one thread of the team (the others wait at the end of the single). */
static void call_hook(const slfm_serenet_window *win, engine *e, slfm_serenet_stage stage, int d,
                      const slfm_plane_geom *g, const float *padded, int channels)
{
    if (!win->hook)
        return;
#pragma omp single
    {
        slfm_plane_unpack(g, padded, channels, e->plain);
        win->hook(win->hook_ctx, stage, d, channels, g->h, g->w, e->plain);
    }
}

/* Stage clocks, kept by thread 0 of the team: its own share of each stage (its waits at the step barrier
 * are in no stage). */
static double tick(const slfm_serenet_window *win) { return win->seconds ? omp_get_wtime() : 0; }

static void tock(const slfm_serenet_window *win, slfm_serenet_stage stage, double t0)
{
    if (win->seconds && omp_get_thread_num() == 0)
        win->seconds[stage] += omp_get_wtime() - t0;
}

static int clampi(int v, int lo, int hi) { return v < lo ? lo : v > hi ? hi : v; }

/* Final resize of conv9's plane (level 2, window-local) into rows [oy0, oy1) x [ox0, ox1) of the global
 * resize, whose source indices are global level-2 pixels: shift them by the window's origin. The two
 * source rows are blended first (a vector loop), then each output column gathers two samples through
 * the column tables of resize_columns. The calling thread's share of the rows. */
static void resize_columns(const slfm_serenet_window *win, const slfm_plane_geom *g, int *cols)
{
    const slfm_resize_plan *p = win->final;
    const int nx = win->ox1 - win->ox0, sx = 4 * win->x0, wmax = g->w - 1;
    for (int i = 0; i < nx; i++) {
        cols[i] = clampi(p->x.i0[win->ox0 + i] - sx, 0, wmax);
        cols[nx + i] = clampi(p->x.i1[win->ox0 + i] - sx, 0, wmax);
    }
}

static void final_resize(const slfm_serenet_window *win, const slfm_plane_geom *g, const float *plane, float *out,
                         float *t, const int *cols)
{
    const slfm_resize_plan *p = win->final;
    const int ny = win->oy1 - win->oy0, nx = win->ox1 - win->ox0;
    const int sy = 4 * win->y0, hmax = g->h - 1, w = g->w;
    const float *base = plane + g->origin;
    const int *c0 = cols, *c1 = cols + nx;
    const float *w0 = p->x.w0 + win->ox0, *w1 = p->x.w1 + win->ox0;
    long j0, j1;
    slfm_team_share(ny, &j0, &j1);
    for (long j = j0; j < j1; j++) {
        const int gy = win->oy0 + (int)j;
        const float *r0 = base + (size_t)clampi(p->y.i0[gy] - sy, 0, hmax) * g->wp;
        const float *r1 = base + (size_t)clampi(p->y.i1[gy] - sy, 0, hmax) * g->wp;
        const float h0 = p->y.w0[gy], h1 = p->y.w1[gy];
        for (int x = 0; x < w; x++)
            t[x] = h0 * r0[x] + h1 * r1[x];
        float *o = out + (size_t)j * nx;
        for (int i = 0; i < nx; i++)
            o[i] = w0[i] * t[c0[i]] + w1[i] * t[c1[i]];
    }
}

static int window_check(const slfm_serenet *net, const slfm_serenet_window *win)
{
    if (!net->prepared)
        return slfm_fail("serenet: kernels not prepared (call slfm_serenet_prepare)");
    if (win->h < 1 || win->w < 1 || win->ndepths < 1 || win->y0 < 0 || win->x0 < 0 || win->y0 + win->h > win->vh ||
        win->x0 + win->w > win->vw)
        return slfm_fail("serenet: window %d x %d at (%d, %d) outside the %d x %d views", win->h, win->w, win->y0,
                         win->x0, win->vh, win->vw);
    const slfm_resize_plan *fp = win->final;
    if (!fp || fp->in_h != 4 * win->vh || fp->in_w != 4 * win->vw || win->oy0 < 0 || win->ox0 < 0 ||
        win->oy1 > fp->out_h || win->ox1 > fp->out_w || win->oy1 <= win->oy0 || win->ox1 <= win->ox0)
        return slfm_fail("serenet: output window does not match the final resize");
    return 0;
}

/* The pass's stages, in order; each reads the previous one's output (PASS_UP1 and PASS_UP2 the convs
 * before them, conv 5 and conv 7 the upsampled rings). */
enum {
    PASS_INPUT = 0,  /* depth decomposition */
    PASS_CONV1 = 1,  /* ... PASS_CONV1 + 3 = conv4 */
    PASS_UP1 = 5,
    PASS_CONV5 = 6,  /* and conv6 */
    PASS_UP2 = 8,
    PASS_CONV7 = 9,  /* conv7, conv8, conv9 */
    PASS_OUTPUT = 12,
    PASS_STAGES = 13,
    PASS_LAG = 2,    /* stage s runs depth t - PASS_LAG * s at step t */
};

/* The convolution a pass stage runs (-1: none), and its stage for hooks and clocks. */
static int pass_conv(int s)
{
    return s >= PASS_CONV1 && s < PASS_UP1 ? s - PASS_CONV1 : s == PASS_CONV5 || s == PASS_CONV5 + 1 ? s - 2
           : s >= PASS_CONV7 && s < PASS_OUTPUT                                                      ? s - 3
                                                                                                   : -1;
}

static slfm_serenet_stage pass_stage(int s)
{
    const int k = pass_conv(s);
    return k >= 0 ? (slfm_serenet_stage)(SLFM_SERENET_STAGE_CONV1 + k)
           : s == PASS_INPUT ? SLFM_SERENET_STAGE_INPUT
           : s == PASS_UP1   ? SLFM_SERENET_STAGE_UP1
           : s == PASS_UP2   ? SLFM_SERENET_STAGE_UP2
                             : SLFM_SERENET_STAGE_OUTPUT;
}

/* Convolutions still to run after a stage's output: how far in depth beyond the kept planes the stage
 * must compute for the kept outputs to be exact. */
static int pass_context(int s)
{
    const int k = pass_conv(s);
    return s == PASS_INPUT ? 9 : k >= 0 ? 8 - k : s == PASS_UP1 ? 5 : s == PASS_UP2 ? 3 : 0;
}

/* window_pass's steps, run by every thread of its team.
 *
 * Software-pipelined through depth: at step t stage s computes depth d = t - 2 s. Its inputs, depths
 * d - 1 .. d + 1 of the stage before, were computed at steps t - 5, t - 3 and t - 1, so they are complete
 * when the step starts; what the stage before writes in this step (depth d + 2) goes to a ring slot no
 * reader of this step uses (RING = 4). So the stages of a step are independent: each thread does its share
 * of every stage and the team meets once per step, at one barrier. (With a lag of 1, as before, every
 * stage needed its own barrier, ~22 per depth plane; with OMP_WAIT_POLICY=passive each is a sleep and a
 * wake-up, and at 18 x 18 views they took a third of the pass.) Nothing else may be shared between the
 * stages of a step: each thread has its own row buffer, bf16 pair planes are rounded by the producing
 * stage, each position by the thread that wrote it. A hook adds a barrier after each stage (it reads
 * whole planes). */
static void window_steps(const slfm_serenet *net, const slfm_serenet_window *win, engine *e)
{
    const int D = win->ndepths, V = net->nviews;
    const size_t out_plane = (size_t)(win->oy1 - win->oy0) * (win->ox1 - win->ox0);
    const slfm_plane_geom *g0 = &e->g[0], *g2 = &e->g[2];
    const slfm_conv3d_layer *L = net->layer;
    /* Depths whose output is wanted, and per stage the depths computed. */
    const int keep0 = win->keep_count ? win->keep_first : 0, keep1 = win->keep_count ? keep0 + win->keep_count : D;
    int lo[PASS_STAGES], hi[PASS_STAGES];
    for (int s = 0; s < PASS_STAGES; s++) {
        const int c = pass_context(s);
        lo[s] = keep0 - c > 0 ? keep0 - c : 0;
        hi[s] = keep1 + c < D ? keep1 + c : D;
    }
    /* This thread's row buffer for the resamplings, which may run beside each other in one step. */
    float *row = e->rows + (size_t)omp_get_thread_num() * ((size_t)g2->w + 16);
#pragma omp single
    resize_columns(win, g2, e->cols);
    for (int t = 0; t < D + PASS_LAG * (PASS_STAGES - 1); t++) {
        for (int s = 0; s < PASS_STAGES; s++) {
            const int d = t - PASS_LAG * s;
            if (d < lo[s] || d >= hi[s])
                continue;
            const double t0 = tick(win);
            const int k = pass_conv(s);
            const slfm_plane_geom *g = NULL;
            const float *plane = NULL;
            int channels = 0;
            if (s == PASS_INPUT) {
                g = g0, channels = V;
                float *o = slot(e->in_ring, g0, V, d);
                slfm_depth_decompose_plane_share(win->views, V, win->vh, win->vw, win->shift, D, d, win->y0, win->x0,
                                                 g0, o, pair_slot(net, e, 0, d));
                plane = o;
            } else if (k >= 0) {
                g = &e->g[conv_level[k]], channels = L[k].cout;
                float *src = k == 0 ? e->in_ring : k == 4 ? e->up_ring[0] : k == 6 ? e->up_ring[1] : e->ring[k - 1];
                /* Pairs for the next conv, unless an upsampling comes first (conv4, conv6) or none follows. */
                uint32_t *pairs = k == 3 || k == 5 || k == 8 ? NULL : pair_slot(net, e, k + 1, d);
                run_conv(net, e, k, g, src, d, D, pairs);
                plane = slot(e->ring[k], g, channels, d);
            } else if (s == PASS_UP1 || s == PASS_UP2) {
                const int u = s == PASS_UP2, kin = u ? 5 : 3;
                const slfm_plane_geom *gi = &e->g[u], *go = &e->g[u + 1];
                g = go, channels = L[kin].cout;
                float *o = slot(e->up_ring[u], go, channels, d);
                upsample2x(gi, slot(e->ring[kin], gi, channels, d), go, o, channels, &e->up_y[u], &e->up_x[u], row,
                           pair_slot(net, e, kin + 1, d));
                plane = o;
            } else {
                final_resize(win, g2, slot(e->ring[8], g2, 1, d), win->out + (size_t)d * out_plane, row, e->cols);
            }
            tock(win, pass_stage(s), t0);
            if (win->hook) {
#pragma omp barrier
                if (s == PASS_OUTPUT) {
#pragma omp single
                    win->hook(win->hook_ctx, SLFM_SERENET_STAGE_OUTPUT, d, 1, win->oy1 - win->oy0,
                              win->ox1 - win->ox0, win->out + (size_t)d * out_plane);
                } else
                    call_hook(win, e, pass_stage(s), d, g, plane, channels);
            }
        }
#pragma omp barrier
    }
}

/* One pass through depth over a window with an engine sized for it (its planes may hold a previous
 * pass's data: every plane is written before it is read), in one OpenMP parallel region: every thread
 * walks the same steps and shares each stage's loop (the team functions), so the team forks once per
 * window instead of about twenty times per depth plane. */
static int window_pass(const slfm_serenet *net, const slfm_serenet_window *win, engine *e)
{
#pragma omp parallel num_threads(e->threads)
    window_steps(net, win, e);
    return 0;
}

int slfm_serenet_forward_window(const slfm_serenet *net, const slfm_serenet_window *win)
{
    if (window_check(net, win) != 0)
        return -1;
    engine e;
    if (engine_acquire(&e, net, win->h, win->w, win->hook != NULL) != 0)
        return slfm_error_prefix("serenet: %d x %d window", win->h, win->w);
    const int rc = window_pass(net, win, &e);
    engine_release(&e, net);
    return rc;
}

static int out_coord(int x, int nnum, int scan);

/* ---- Whole-volume forward (plain layouts) ------------------------------------------------------- */

int slfm_serenet_acts_alloc(slfm_serenet_acts *a, const slfm_serenet *net, int ndepths, int h, int w)
{
    memset(a, 0, sizeof *a);
    if (ndepths < 1 || h < 1 || w < 1)
        return slfm_fail("serenet: activations for %d x %d x %d", ndepths, h, w);
    a->ndepths = ndepths;
    const int oh = out_coord(h, net->nnum, net->scan), ow = out_coord(w, net->nnum, net->scan);
    for (int s = 0; s < SLFM_SERENET_STAGES; s++) {
        int c, l;
        if (s == SLFM_SERENET_STAGE_INPUT)
            c = net->nviews, l = 0;
        else if (s <= SLFM_SERENET_CONVS)
            c = net->cout[s - 1], l = conv_level[s - 1];
        else if (s == SLFM_SERENET_STAGE_UP1)
            c = net->cout[3], l = 1;
        else if (s == SLFM_SERENET_STAGE_UP2)
            c = net->cout[5], l = 2;
        else
            c = 1, l = -1;
        a->channels[s] = c;
        a->height[s] = l < 0 ? oh : h << l;
        a->width[s] = l < 0 ? ow : w << l;
        a->offset[s] = a->num;
        a->num += (size_t)c * ndepths * a->height[s] * a->width[s];
    }
    a->mem = malloc(sizeof(float) * a->num);
    if (!a->mem)
        return slfm_fail("serenet: out of memory for %zu activations", a->num);
    return 0;
}

void slfm_serenet_acts_free(slfm_serenet_acts *a)
{
    free(a->mem);
    memset(a, 0, sizeof *a);
}

int slfm_serenet_forward_plain(const slfm_serenet *net, slfm_serenet_acts *a, const float *views,
                               const float *shift)
{
    const int D = a->ndepths, h = a->height[0], w = a->width[0];
    float *x = a->mem + a->offset[SLFM_SERENET_STAGE_INPUT];
    slfm_depth_decompose(views, net->nviews, h, w, shift, D, x);
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        const int s = SLFM_SERENET_STAGE_CONV1 + i;
        float *y = a->mem + a->offset[s];
        if (slfm_conv3d_forward(y, x, net->params + net->offset[2 * i], net->params + net->offset[2 * i + 1],
                                net->cin[i], net->cout[i], D, a->height[s], a->width[s], net->slope) != 0)
            return -1;
        x = y;
        if (i == 3 || i == 5) {
            /* x2 in H and W per (channel, depth) plane: PyTorch's scale 0.5 equals the size ratio. */
            const int u = i == 3 ? SLFM_SERENET_STAGE_UP1 : SLFM_SERENET_STAGE_UP2;
            slfm_resize_plan p;
            if (slfm_resize_plan_init(&p, a->height[s], a->width[s], a->height[u], a->width[u]) != 0)
                return -1;
            float *z = a->mem + a->offset[u];
            slfm_resize_forward(&p, x, a->channels[s] * D, z);
            slfm_resize_plan_free(&p);
            x = z;
        }
    }
    const int o = SLFM_SERENET_STAGE_OUTPUT;
    slfm_resize_plan p;
    if (slfm_resize_plan_init(&p, a->height[SLFM_SERENET_STAGE_CONV1 + 8], a->width[SLFM_SERENET_STAGE_CONV1 + 8],
                              a->height[o], a->width[o]) != 0)
        return -1;
    slfm_resize_forward(&p, x, D, a->mem + a->offset[o]);
    slfm_resize_plan_free(&p);
    return 0;
}

/* ---- Patches ------------------------------------------------------------------------------------ */

void slfm_serenet_options_default(slfm_serenet_options *opt)
{
    memset(opt, 0, sizeof *opt);
    opt->halo = -1;
    opt->depth_margin = SLFM_SERENET_DEPTH_MARGIN_DEFAULT;
}

int slfm_serenet_receptive_radius(void)
{
    /* Four 3x3x3 convolutions at the measurement grid (4 px), two at x2 (2 px at x2 = 1 px), three at x4
     * (0.75 px), the two x2 upsamplings and the final resize (each under 1 px): 8 px covers it. */
    return 8;
}

/* The output volume: malloc-compatible (the caller frees it), 2 MiB aligned with a transparent-huge-page
 * hint, because first-touch page faults of ~100 MB cost more than the final resize itself on a VM. */
static float *alloc_volume(size_t bytes)
{
    const size_t huge = (size_t)2 << 20;
    void *p = NULL;
    if (posix_memalign(&p, huge, bytes) != 0)
        return NULL;
#ifdef MADV_HUGEPAGE
    if (bytes >= huge)
        madvise(p, bytes & ~(huge - 1), MADV_HUGEPAGE);
#endif
    return p;
}

/* Largest value of all views [nviews][vh][vw] over rows [y0, y1) x columns [x0, x1), clipped to the views. */
static float region_max(const float *views, int nviews, int vh, int vw, int y0, int x0, int y1, int x1)
{
    y0 = clampi(y0, 0, vh);
    y1 = clampi(y1, 0, vh);
    x0 = clampi(x0, 0, vw);
    x1 = clampi(x1, 0, vw);
    float m = -INFINITY;
    for (int a = 0; a < nviews; a++)
        for (int y = y0; y < y1; y++) {
            const float *row = views + ((size_t)a * vh + y) * vw;
            for (int x = x0; x < x1; x++)
                m = row[x] > m ? row[x] : m;
        }
    return m;
}

/* Patch starts along one axis: 0, step, 2 step, ... with the last one moved back so the patch ends at
 * the image edge (never truncated). */
static int patch_starts(int n, int patch, int overlap, int *starts, int max)
{
    if (patch >= n) {
        starts[0] = 0;
        return 1;
    }
    const int step = patch - overlap;
    int k = 0;
    for (int s = 0;; s += step) {
        if (k >= max)
            return -1;
        if (s + patch >= n) {
            starts[k++] = n - patch;
            break;
        }
        starts[k++] = s;
    }
    return k;
}

/* Output-pixel position of a measurement-grid coordinate, as the reference: round(x * nnum / scan). */
static int out_coord(int x, int nnum, int scan) { return (int)nearbyint((double)x * nnum / scan); }

/* The reference's blending profile over a patch of n output pixels: sigmoid edges over ov pixels, flat
 * (at the edge's maximum) between. */
static void blend_profile(int n, int ov, float *wgt)
{
    if (ov <= 0 || 2 * ov > n) {
        for (int i = 0; i < n; i++)
            wgt[i] = 1.0f;
        return;
    }
    float emax = 0;
    for (int i = 0; i < ov; i++) {
        const float e = (float)(1.0 / (1.0 + exp(-15.0 * (i - (ov - 1) / 2.0) / ov)));
        wgt[i] = e;
        wgt[n - 1 - i] = e;
        if (e > emax)
            emax = e;
    }
    for (int i = ov; i < n - ov; i++)
        wgt[i] = emax;
}

void slfm_serenet_extend_shifts(const float *shift, int V, int D, int m, float *ext)
{
    const int k = D - 1 < 4 ? D - 1 : 4, E = D + 2 * m;
    for (int a = 0; a < V; a++) {
        const float *s = shift + (size_t)a * D * 2;
        float *e = ext + (size_t)a * E * 2;
        for (int c = 0; c < 2; c++) {
            const double lo = k ? (s[2 * k + c] - s[c]) / k : 0;
            const double hi = k ? (s[2 * (D - 1) + c] - s[2 * (D - 1 - k) + c]) / k : 0;
            for (int d = -m; d < D + m; d++) {
                const double v = d < 0 ? s[c] + d * lo : d >= D ? s[2 * (D - 1) + c] + (d - D + 1) * hi
                                                                : s[2 * d + c];
                e[2 * (d + m) + c] = (float)v;
            }
        }
    }
}

static int reconstruct_with_depth_margin(const slfm_serenet *net, const float *views, int vh, int vw,
                                         const float *shift, int ndepths, const slfm_serenet_options *opt,
                                         const slfm_progress *progress, float **out, int *oh_out, int *ow_out)
{
    const int m = opt->depth_margin, V = net->nviews, E = ndepths + 2 * m;
    /* Checked here, before the extension spreads a bad value and shifts the depth the error would name. */
    const long long bad = slfm_find_nonfinite(shift, (size_t)V * ndepths * 2);
    if (bad >= 0)
        return slfm_fail("serenet: centroid shift of view %lld, depth %lld is not finite", bad / 2 / ndepths,
                         (bad / 2) % ndepths);
    float *ext = malloc(sizeof(float) * 2 * (size_t)V * E);
    if (!ext)
        return slfm_fail("serenet: out of memory");
    slfm_serenet_extend_shifts(shift, V, ndepths, m, ext);
    float *full = NULL;
    int oh, ow;
    const int rc = slfm_serenet_reconstruct_kept(net, views, vh, vw, ext, E, m, ndepths, opt, progress, &full, &oh, &ow);
    free(ext);
    if (rc != 0)
        return -1;
    const size_t plane = (size_t)oh * ow;
    memmove(full, full + (size_t)m * plane, sizeof(float) * plane * (size_t)ndepths);
    *out = full; /* the allocation keeps its 2m spare planes: not worth a copy */
    *oh_out = oh;
    *ow_out = ow;
    return 0;
}

int slfm_serenet_reconstruct(const slfm_serenet *net, const float *views, int vh, int vw, const float *shift,
                             int ndepths, const slfm_serenet_options *opt_in, const slfm_progress *progress,
                             float **out, int *oh_out, int *ow_out)
{
    *out = NULL;
    slfm_serenet_options opt;
    if (opt_in)
        opt = *opt_in;
    else
        slfm_serenet_options_default(&opt);
    if (opt.depth_margin < 0 || opt.depth_margin > 1000)
        return slfm_fail("serenet: depth margin %d must be in [0, 1000]", opt.depth_margin);
    if (ndepths >= 1 && opt.depth_margin > 0)
        return reconstruct_with_depth_margin(net, views, vh, vw, shift, ndepths, &opt, progress, out, oh_out,
                                             ow_out);
    return slfm_serenet_reconstruct_kept(net, views, vh, vw, shift, ndepths, 0, ndepths, &opt, progress, out, oh_out,
                                         ow_out);
}

int slfm_serenet_reconstruct_kept(const slfm_serenet *net, const float *views, int vh, int vw, const float *shift,
                                  int ndepths, int keep_first, int keep_count, const slfm_serenet_options *opt_in,
                                  const slfm_progress *progress, float **out, int *oh_out, int *ow_out)
{
    *out = NULL;
    slfm_serenet_options opt;
    if (opt_in)
        opt = *opt_in;
    else
        slfm_serenet_options_default(&opt);
    const int V = net->nviews;
    if (vh < 1 || vw < 1 || ndepths < 1)
        return slfm_fail("serenet: views %d x %d, %d depths: sizes must be positive", vh, vw, ndepths);
    if (keep_first < 0 || keep_count < 1 || keep_first + keep_count > ndepths)
        return slfm_fail("serenet: kept depths %d + %d outside the %d depths", keep_first, keep_count, ndepths);
    if (strcmp(net->scaling, "reference") != 0)
        return slfm_fail("serenet: scaling '%s' is not implemented (only 'reference')", net->scaling);
    const size_t npix = (size_t)V * vh * vw;
    long long bad = slfm_find_nonfinite(views, npix);
    if (bad >= 0) {
        const size_t b = (size_t)bad, hw = (size_t)vh * vw;
        return slfm_fail("serenet: input view %zu has a non-finite value (%g) at pixel (%zu, %zu)", b / hw,
                         (double)views[b], (b % hw) / (size_t)vw, b % (size_t)vw);
    }
    bad = slfm_find_nonfinite(shift, (size_t)V * ndepths * 2);
    if (bad >= 0)
        return slfm_fail("serenet: centroid shift of view %lld, depth %lld is not finite", bad / 2 / ndepths,
                         (bad / 2) % ndepths);
    const int oh = out_coord(vh, net->nnum, net->scan), ow = out_coord(vw, net->nnum, net->scan);
    if (oh < 1 || ow < 1)
        return slfm_fail("serenet: output size %d x %d", oh, ow);
    /* Patch geometry. */
    int patch = opt.patch, overlap = opt.overlap;
    const int halo = opt.halo < 0 ? slfm_serenet_receptive_radius() : opt.halo;
    const size_t budget = opt.max_bytes ? opt.max_bytes : ((size_t)1 << 30);
    if (patch < 0 || overlap < 0)
        return slfm_fail("serenet: patch %d and overlap %d must not be negative", patch, overlap);
    if (patch == 0) {
        patch = vh > vw ? vh : vw;
        while (patch > 16 && slfm_serenet_window_bytes(net, patch + 2 * halo, patch + 2 * halo) > budget)
            patch = patch * 7 / 8;
        if (overlap == 0 && patch < (vh > vw ? vh : vw))
            overlap = patch / 8 > 2 ? patch / 8 : 2;
    }
    if (patch < (vh > vw ? vh : vw) && overlap >= patch)
        return slfm_fail("serenet: overlap %d must be smaller than the patch %d", overlap, patch);
    const int ph = patch < vh ? patch : vh, pw = patch < vw ? patch : vw;
    int ys[4096], xs[4096];
    const int ny = patch_starts(vh, ph, overlap < ph ? overlap : 0, ys, 4096);
    const int nx = patch_starts(vw, pw, overlap < pw ? overlap : 0, xs, 4096);
    if (ny < 0 || nx < 0)
        return slfm_fail("serenet: more than 4096 patches along one axis (patch %d, overlap %d)", patch, overlap);

    /* Scaling: subtract the 1 % quantile of the whole stack. */
    float q;
    if (slfm_quantile(views, npix, 0.01, &q) != 0)
        return -1;
    const bool single = ny == 1 && nx == 1;
    float *scaled = malloc(sizeof(float) * npix);
    float *vol = alloc_volume(sizeof(float) * (size_t)ndepths * oh * ow);
    /* One patch writes the volume directly; several are blended through a patch buffer. */
    const int pmax_h = out_coord(ph, net->nnum, net->scan) + 2, pmax_w = out_coord(pw, net->nnum, net->scan) + 2;
    float *base = single ? NULL : calloc((size_t)oh * ow, sizeof(float));
    float *pbuf = single ? NULL : malloc(sizeof(float) * (size_t)ndepths * pmax_h * pmax_w);
    float *pw2d = single ? NULL : malloc(sizeof(float) * (size_t)pmax_h * pmax_w);
    float *wy = malloc(sizeof(float) * (size_t)pmax_h), *wx = malloc(sizeof(float) * (size_t)pmax_w);
    slfm_resize_plan final;
    memset(&final, 0, sizeof final);
    engine eng;
    bool have_engine = false;
    int rc = -1;
    if (!scaled || !vol || !wy || !wx || (!single && (!base || !pbuf || !pw2d))) {
        slfm_fail("serenet: out of memory for a %d x %d x %d volume", ndepths, oh, ow);
        goto done;
    }
    for (size_t i = 0; i < npix; i++)
        scaled[i] = views[i] - q;
    if (slfm_resize_plan_init(&final, 4 * vh, 4 * vw, oh, ow) != 0)
        goto done;
    if (!single)
        memset(vol, 0, sizeof(float) * (size_t)ndepths * oh * ow);
    /* The decomposition of a window reads the views up to the largest shift beyond it (bilinear: +1). */
    int reach = 0;
    if (opt.empty_level > 0)
        for (size_t i = 0; i < (size_t)V * ndepths * 2; i++) {
            const int r = (int)ceil(fabs((double)shift[i])) + 1;
            reach = r > reach ? r : reach;
        }
    slfm_serenet_work work = {.patches = ny * nx};
    const int ov = (int)nearbyint((double)overlap * net->nnum / net->scan);
    const double total = (double)ny * nx;
    const size_t plane = (size_t)oh * ow;
    for (int iy = 0; iy < ny; iy++)
        for (int ix = 0; ix < nx; ix++) {
            const int py = ys[iy], px = xs[ix];
            const int wy0 = py - halo > 0 ? py - halo : 0, wx0 = px - halo > 0 ? px - halo : 0;
            const int wy1 = py + ph + halo < vh ? py + ph + halo : vh, wx1 = px + pw + halo < vw ? px + pw + halo : vw;
            slfm_serenet_window win = {
                .views = scaled, .vh = vh, .vw = vw, .shift = shift, .ndepths = ndepths,
                .y0 = wy0, .x0 = wx0, .h = wy1 - wy0, .w = wx1 - wx0, .final = &final,
                .oy0 = out_coord(py, net->nnum, net->scan), .oy1 = out_coord(py + ph, net->nnum, net->scan),
                .ox0 = out_coord(px, net->nnum, net->scan), .ox1 = out_coord(px + pw, net->nnum, net->scan),
                .out = single ? vol : pbuf, .seconds = opt.seconds,
                .keep_first = keep_first, .keep_count = keep_count,
            };
            if (win.oy1 > oh)
                win.oy1 = oh;
            if (win.ox1 > ow)
                win.ox1 = ow;
            if (single) {
                win.oy0 = win.ox0 = 0;
                win.oy1 = oh;
                win.ox1 = ow;
            }
            /* Reuse the engine while the window size stays (interior patches); re-make it at the edges. */
            if (window_check(net, &win) != 0)
                goto done;
            const double macs = slfm_serenet_macs_kept(net, ndepths, keep_first, keep_count, win.h, win.w);
            work.macs_full += macs;
            if (opt.empty_level > 0 &&
                region_max(scaled, V, vh, vw, wy0 - reach, wx0 - reach, wy1 + reach, wx1 + reach) <= opt.empty_level) {
                work.patches_skipped++;
                if (single)
                    memset(vol, 0, sizeof(float) * (size_t)ndepths * oh * ow);
                if (slfm_progress_report(progress, iy * nx + ix + 1, total, "serenet")) {
                    slfm_fail("serenet: cancelled");
                    goto done;
                }
                continue;
            }
            work.macs_done += macs;
            if (!have_engine || eng.g[0].h != win.h || eng.g[0].w != win.w) {
                if (have_engine)
                    engine_free(&eng);
                have_engine = false;
                if (engine_acquire(&eng, net, win.h, win.w, false) != 0) {
                    slfm_error_prefix("serenet: %d x %d window", win.h, win.w);
                    goto done;
                }
                have_engine = true;
            }
            if (window_pass(net, &win, &eng) != 0)
                goto done;
            if (single) { /* the context planes were not written */
                memset(vol, 0, sizeof(float) * plane * (size_t)keep_first);
                memset(vol + plane * (size_t)(keep_first + keep_count), 0,
                       sizeof(float) * plane * (size_t)(ndepths - keep_first - keep_count));
            } else {
                /* Accumulate weight * patch and the weights: outer product of the two profiles + 1e-3. */
                const int n_y = win.oy1 - win.oy0, n_x = win.ox1 - win.ox0;
                blend_profile(n_y, ny > 1 ? ov : 0, wy);
                blend_profile(n_x, nx > 1 ? ov : 0, wx);
                for (int j = 0; j < n_y; j++)
                    for (int i = 0; i < n_x; i++) {
                        pw2d[(size_t)j * n_x + i] = wy[j] * wx[i] + 1e-3f;
                        base[(size_t)(win.oy0 + j) * ow + win.ox0 + i] += pw2d[(size_t)j * n_x + i];
                    }
#pragma omp parallel for collapse(2) schedule(static)
                for (int d = keep_first; d < keep_first + keep_count; d++) /* context planes stay 0 */
                    for (int j = 0; j < n_y; j++) {
                        float *o = vol + (size_t)d * plane + (size_t)(win.oy0 + j) * ow + win.ox0;
                        const float *p = pbuf + ((size_t)d * n_y + j) * n_x, *w = pw2d + (size_t)j * n_x;
                        for (int i = 0; i < n_x; i++)
                            o[i] += w[i] * p[i];
                    }
            }
            if (slfm_progress_report(progress, iy * nx + ix + 1, total, "serenet")) {
                slfm_fail("serenet: cancelled");
                goto done;
            }
        }
    /* Divide by the accumulated weights (several patches); the reference scaling: clamp at 0, x100. */
#pragma omp parallel for schedule(static)
    for (int d = 0; d < ndepths; d++) {
        float *o = vol + (size_t)d * plane;
        for (size_t k = 0; k < plane; k++) {
            /* base 0: only skipped patches cover the pixel, which is background. */
            float v = base ? (base[k] > 0 ? o[k] / base[k] : 0.0f) : o[k];
            if (!opt.raw_output)
                v = v > 0 ? v * 100.0f : 0.0f;
            o[k] = v;
        }
    }
    if (slfm_find_nonfinite(vol, (size_t)ndepths * plane) >= 0) {
        slfm_fail("serenet: the network produced non-finite values (weights too large for this input?)");
        goto done;
    }
    if (opt.work)
        *opt.work = work;
    *out = vol;
    vol = NULL;
    *oh_out = oh;
    *ow_out = ow;
    rc = 0;
done:
    free(scaled);
    free(vol);
    free(base);
    free(pbuf);
    free(pw2d);
    if (have_engine)
        engine_release(&eng, net);
    free(wy);
    free(wx);
    slfm_resize_plan_free(&final);
    return rc;
}
