/* The streaming SeReNet pass against the whole-volume plain-layout forward (a second, independent
 * composition of the same layers: plain conv3d per volume, resample.h for the upsamplings), stage by
 * stage; the reference scaling of slfm_serenet_reconstruct; input checks. PyTorch comparisons are in
 * tests/py/test_serenet_torch.py. */
#include "recon/error.h"
#include "recon/array_util.h"
#include "recon/conv3d_bf16.h"
#include "recon/rng.h"
#include "recon/serenet.h"
#include "tests/check.h"

#include <omp.h>
#include <string.h>

typedef struct {
    const slfm_serenet_acts *acts;
    double worst[SLFM_SERENET_STAGES];
    int seen[SLFM_SERENET_STAGES];
} compare_ctx;

static void compare_hook(void *vctx, slfm_serenet_stage s, int d, int channels, int h, int w, const float *plane)
{
    compare_ctx *c = vctx;
    const slfm_serenet_acts *a = c->acts;
    if (channels != a->channels[s] || h != a->height[s] || w != a->width[s]) {
        c->worst[s] = 1e9;
        return;
    }
    const float *ref = a->mem + a->offset[s];
    double emax = 0, vmax = 1e-30;
    for (int k = 0; k < channels; k++)
        for (int i = 0; i < h * w; i++) {
            const double r = ref[((size_t)k * a->ndepths + d) * h * w + i], g = plane[(size_t)k * h * w + i];
            emax = fmax(emax, fabs(r - g));
            vmax = fmax(vmax, fabs(r));
        }
    c->worst[s] = fmax(c->worst[s], emax / vmax);
    c->seen[s]++;
}

static void check_case(int nviews, int D, int H, int W, uint64_t seed)
{
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, nviews) == 0);
    slfm_serenet_init_random(&net, seed);
    CHECK(slfm_serenet_prepare(&net) == 0);
    slfm_rng r;
    slfm_rng_seed(&r, seed + 1);
    float *views = malloc(sizeof(float) * (size_t)nviews * H * W), *shift = malloc(sizeof(float) * (size_t)nviews * D * 2);
    for (int i = 0; i < nviews * H * W; i++)
        views[i] = (float)slfm_rng_range(&r, 0, 10);
    for (int i = 0; i < nviews * D * 2; i++)
        shift[i] = (float)slfm_rng_range(&r, -2.5, 2.5);
    slfm_serenet_acts acts;
    CHECK(slfm_serenet_acts_alloc(&acts, &net, D, H, W) == 0);
    CHECK(slfm_serenet_forward_plain(&net, &acts, views, shift) == 0);
    const int oh = acts.height[SLFM_SERENET_STAGE_OUTPUT], ow = acts.width[SLFM_SERENET_STAGE_OUTPUT];
    slfm_resize_plan fp;
    CHECK(slfm_resize_plan_init(&fp, 4 * H, 4 * W, oh, ow) == 0);
    float *out = malloc(sizeof(float) * (size_t)D * oh * ow);
    compare_ctx c = {.acts = &acts};
    slfm_serenet_window win = {.views = views, .vh = H, .vw = W, .shift = shift, .ndepths = D, .h = H, .w = W,
                               .final = &fp, .oy1 = oh, .ox1 = ow, .out = out, .hook = compare_hook, .hook_ctx = &c};
    CHECK_MSG(slfm_serenet_forward_window(&net, &win) == 0, "%s", slfm_error());
    for (int s = 0; s < SLFM_SERENET_STAGES; s++) {
        CHECK_INT(c.seen[s], D);
        CHECK_MSG(c.worst[s] < 1e-5, "views %d D %d %dx%d stage %d: rel max err %g", nviews, D, H, W, s, c.worst[s]);
    }
    /* The reconstruction: same network on views minus their 1 % quantile, clamped at 0, x100; without a
     * depth margin it is the published network over the table's depths. */
    float *vol;
    int vh2, vw2;
    slfm_serenet_options opt;
    slfm_serenet_options_default(&opt);
    CHECK_INT(opt.depth_margin, SLFM_SERENET_DEPTH_MARGIN_DEFAULT);
    opt.depth_margin = 0;
    CHECK(slfm_serenet_reconstruct(&net, views, H, W, shift, D, &opt, NULL, &vol, &vh2, &vw2) == 0);
    CHECK_INT(vh2, oh);
    CHECK_INT(vw2, ow);
    float q;
    CHECK(slfm_quantile(views, (size_t)nviews * H * W, 0.01, &q) == 0);
    float *scaled = malloc(sizeof(float) * (size_t)nviews * H * W);
    for (int i = 0; i < nviews * H * W; i++)
        scaled[i] = views[i] - q;
    CHECK(slfm_serenet_forward_plain(&net, &acts, scaled, shift) == 0);
    const float *ref = acts.mem + acts.offset[SLFM_SERENET_STAGE_OUTPUT];
    double emax = 0, vmax = 1e-30;
    for (int i = 0; i < D * oh * ow; i++) {
        const double want = ref[i] > 0 ? 100.0 * ref[i] : 0.0;
        emax = fmax(emax, fabs(vol[i] - want));
        vmax = fmax(vmax, fabs(want));
        CHECK(vol[i] >= 0);
    }
    CHECK_MSG(emax / vmax < 1e-5, "reconstruction rel max err %g", emax / vmax);
    free(vol);

    /* With a depth margin of m: the network over the extended table of D + 2m depths, planes m .. m + D - 1. */
    const int m = 3, E = D + 2 * m;
    float *ext = malloc(sizeof(float) * (size_t)nviews * E * 2);
    slfm_serenet_extend_shifts(shift, nviews, D, m, ext);
    slfm_serenet_acts wide;
    CHECK(slfm_serenet_acts_alloc(&wide, &net, E, H, W) == 0);
    CHECK(slfm_serenet_forward_plain(&net, &wide, scaled, ext) == 0);
    opt.depth_margin = m;
    CHECK(slfm_serenet_reconstruct(&net, views, H, W, shift, D, &opt, NULL, &vol, &vh2, &vw2) == 0);
    const float *wref = wide.mem + wide.offset[SLFM_SERENET_STAGE_OUTPUT] + (size_t)m * oh * ow;
    emax = 0, vmax = 1e-30;
    for (int i = 0; i < D * oh * ow; i++) {
        const double want = wref[i] > 0 ? 100.0 * wref[i] : 0.0;
        emax = fmax(emax, fabs(vol[i] - want));
        vmax = fmax(vmax, fabs(want));
    }
    CHECK_MSG(emax / vmax < 1e-5, "depth margin %d, D %d: rel max err %g", m, D, emax / vmax);
    free(vol);
    free(ext);
    slfm_serenet_acts_free(&wide);
    free(scaled);
    free(out);
    free(views);
    free(shift);
    slfm_resize_plan_free(&fp);
    slfm_serenet_acts_free(&acts);
    slfm_serenet_free(&net);
}

/* The extended shift table: exact on a linear table (the centroids of an angular view move linearly with
 * depth), the mean of the end's last 4 steps on a noisy one, constant for a single depth. */
static void extend_shifts(void)
{
    enum { V = 2, D = 9, M = 5, E = D + 2 * M };
    float shift[V * D * 2], ext[V * E * 2];
    for (int a = 0; a < V; a++)
        for (int d = 0; d < D; d++) {
            shift[(a * D + d) * 2] = 1.5f - 0.25f * (float)d * (float)(a + 1);
            shift[(a * D + d) * 2 + 1] = 0.125f * (float)d;
        }
    slfm_serenet_extend_shifts(shift, V, D, M, ext);
    for (int a = 0; a < V; a++)
        for (int e = 0; e < E; e++) {
            const double d = e - M;
            CHECK_CLOSE(ext[(a * E + e) * 2], 1.5 - 0.25 * d * (a + 1), 1e-6);
            CHECK_CLOSE(ext[(a * E + e) * 2 + 1], 0.125 * d, 1e-6);
        }
    /* Noisy ends: the first plane's step beyond is (s[4] - s[0]) / 4, the last's (s[8] - s[4]) / 4. */
    const float noisy[D] = {0, 1.1f, 1.9f, 3.2f, 4.0f, 5.3f, 5.9f, 7.0f, 8.4f};
    float one[D * 2], out[E * 2];
    for (int d = 0; d < D; d++)
        one[2 * d] = one[2 * d + 1] = noisy[d];
    slfm_serenet_extend_shifts(one, 1, D, M, out);
    CHECK_CLOSE(out[2 * (M - 2)], 0 - 2 * (4.0 / 4), 1e-6);
    CHECK_CLOSE(out[2 * (M + D - 1)], 8.4, 1e-6);
    CHECK_CLOSE(out[2 * (M + D + 2)], 8.4 + 3 * ((8.4 - 4.0) / 4), 1e-5);
    /* One depth: no slope to extend. Two: its one step. */
    const float single[2] = {0.7f, -0.2f};
    float s_out[(1 + 2 * M) * 2];
    slfm_serenet_extend_shifts(single, 1, 1, M, s_out);
    for (int e = 0; e < 1 + 2 * M; e++) {
        CHECK_CLOSE(s_out[2 * e], 0.7, 1e-7);
        CHECK_CLOSE(s_out[2 * e + 1], -0.2, 1e-7);
    }
    const float two[4] = {1, 0, 2, 0};
    float t_out[(2 + 2 * M) * 2];
    slfm_serenet_extend_shifts(two, 1, 2, M, t_out);
    CHECK_CLOSE(t_out[0], 1 - M, 1e-6);
    CHECK_CLOSE(t_out[2 * (2 + 2 * M - 1)], 2 + M, 1e-6);
}

/* The work of a run whose outputs are some of its depths: layer i runs over the kept depths and 8 - i
 * beyond each side, clipped to the table; all depths kept is slfm_serenet_macs. */
static void macs_kept(void)
{
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, 49) == 0);
    const int level[9] = {0, 0, 0, 0, 1, 1, 2, 2, 2};
    double want = 0;
    for (int i = 0; i < 9; i++) {
        const int lo = 10 - (8 - i) > 0 ? 10 - (8 - i) : 0, hi = 13 + (8 - i) < 30 ? 13 + (8 - i) : 30;
        want += slfm_conv3d_macs(net.cin[i], net.cout[i], hi - lo, 7 << level[i], 9 << level[i]);
    }
    CHECK_CLOSE(slfm_serenet_macs_kept(&net, 30, 10, 3, 7, 9), want, 1e-12);
    CHECK_CLOSE(slfm_serenet_macs_kept(&net, 30, 0, 30, 7, 9), slfm_serenet_macs(&net, 30, 7, 9), 1e-12);
    CHECK(slfm_serenet_macs_kept(&net, 30, 0, 1, 7, 9) < slfm_serenet_macs_kept(&net, 30, 10, 1, 7, 9));
    slfm_serenet_free(&net);
}

/* A non-finite centroid shift is refused naming its view and depth in the caller's table, with and without
 * the depth margin (which extends the table before the network sees it). */
static void bad_shift(void)
{
    enum { V = 3, D = 5, H = 6, W = 7 };
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, V) == 0);
    slfm_serenet_init_random(&net, 4);
    CHECK(slfm_serenet_prepare(&net) == 0);
    float views[V * H * W], shift[V * D * 2];
    for (int i = 0; i < V * H * W; i++)
        views[i] = (float)(i % 13);
    for (int i = 0; i < V * D * 2; i++)
        shift[i] = 0.1f * (float)(i % 7);
    shift[(2 * D + 3) * 2 + 1] = NAN;
    for (int margin = 0; margin <= 6; margin += 6) {
        slfm_serenet_options opt;
        slfm_serenet_options_default(&opt);
        opt.depth_margin = margin;
        float *vol = NULL;
        int oh, ow;
        CHECK(slfm_serenet_reconstruct(&net, views, H, W, shift, D, &opt, NULL, &vol, &oh, &ow) != 0 && !vol);
        CHECK_MSG(strstr(slfm_error(), "centroid shift of view 2, depth 3 is not finite") != NULL, "margin %d: %s",
                  margin, slfm_error());
    }
    slfm_serenet_free(&net);
}

/* The streaming pass without a hook (one barrier per depth step, every stage's work split among the team
 * with no barrier between stages) against the plain forward, at depth counts shorter and longer than its
 * pipeline (13 stages, 2 steps apart) and at team sizes 1 to 7 on however many cores there are: the
 * volume is the same bit for bit at every team size (the tiles and their arithmetic do not depend on it, so
 * a stage reading a plane before its producer finished shows as a difference), with and without a depth
 * margin, and with the bf16 layers where the CPU has them (their pair planes are rounded by the producing
 * stage). */
static void team_sizes(void)
{
    enum { V = 7, H = 11, W = 13 };
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, V) == 0);
    slfm_serenet_init_random(&net, 31);
    CHECK(slfm_serenet_prepare(&net) == 0);
    const int saved = omp_get_max_threads();
    const int depths[3] = {1, 3, 40}, teams[5] = {1, 2, 3, 4, 7};
    const unsigned masks[3] = {0, SLFM_SERENET_BF16_LAYERS, 0x15};
    const int nmasks = slfm_conv_bf16_available() ? 3 : 1;
    slfm_rng r;
    slfm_rng_seed(&r, 32);
    float *views = malloc(sizeof(float) * V * H * W), *shift = malloc(sizeof(float) * V * 40 * 2);
    for (int i = 0; i < V * H * W; i++)
        views[i] = (float)slfm_rng_range(&r, 0, 10);
    for (int i = 0; i < V * 40 * 2; i++)
        shift[i] = (float)slfm_rng_range(&r, -2.5, 2.5);
    for (int di = 0; di < 3; di++) {
        const int D = depths[di];
        /* The plain reference (float32) for mask 0. */
        slfm_serenet_acts acts;
        CHECK(slfm_serenet_acts_alloc(&acts, &net, D, H, W) == 0);
        CHECK(slfm_serenet_forward_plain(&net, &acts, views, shift) == 0);
        const int oh = acts.height[SLFM_SERENET_STAGE_OUTPUT], ow = acts.width[SLFM_SERENET_STAGE_OUTPUT];
        const size_t n = (size_t)D * oh * ow;
        slfm_resize_plan fp;
        CHECK(slfm_resize_plan_init(&fp, 4 * H, 4 * W, oh, ow) == 0);
        for (int mi = 0; mi < nmasks; mi++) {
            CHECK(slfm_serenet_set_bf16_layers(&net, masks[mi]) == 0);
            for (int kept = 0; kept < 2; kept++) {
                float *first = malloc(sizeof(float) * n), *out = malloc(sizeof(float) * n);
                for (int ti = 0; ti < 5; ti++) {
                    omp_set_num_threads(teams[ti]);
                    memset(out, 0xff, sizeof(float) * n);
                    slfm_serenet_window win = {.views = views, .vh = H, .vw = W, .shift = shift, .ndepths = D,
                                               .h = H, .w = W, .final = &fp, .oy1 = oh, .ox1 = ow, .out = out};
                    if (kept && D > 2) { /* the middle planes only, the rest context */
                        win.keep_first = 1;
                        win.keep_count = D - 2;
                    }
                    CHECK_MSG(slfm_serenet_forward_window(&net, &win) == 0, "%s", slfm_error());
                    const size_t k0 = (size_t)win.keep_first * oh * ow;
                    const size_t k1 = win.keep_count ? k0 + (size_t)win.keep_count * oh * ow : n;
                    if (ti == 0)
                        memcpy(first, out, sizeof(float) * n);
                    else
                        CHECK_MSG(memcmp(first + k0, out + k0, sizeof(float) * (k1 - k0)) == 0,
                                  "D %d mask 0x%x kept %d: %d threads differ from 1", D, masks[mi], kept, teams[ti]);
                    if (masks[mi] == 0) {
                        const float *ref = acts.mem + acts.offset[SLFM_SERENET_STAGE_OUTPUT];
                        double emax = 0, vmax = 1e-30;
                        for (size_t i = k0; i < k1; i++) {
                            emax = fmax(emax, fabs((double)out[i] - ref[i]));
                            vmax = fmax(vmax, fabs(ref[i]));
                        }
                        CHECK_MSG(emax / vmax < 1e-5, "D %d kept %d, %d threads: rel max err %g", D, kept, teams[ti],
                                  emax / vmax);
                    }
                }
                free(first);
                free(out);
            }
        }
        CHECK(slfm_serenet_set_bf16_layers(&net, 0) == 0);
        slfm_resize_plan_free(&fp);
        slfm_serenet_acts_free(&acts);
    }
    omp_set_num_threads(saved);
    free(views);
    free(shift);
    slfm_serenet_free(&net);
}

int main(void)
{
    team_sizes();
    extend_shifts();
    bad_shift();
    macs_kept();
    check_case(49, 4, 6, 5, 1);
    check_case(7, 9, 11, 13, 2);
    check_case(3, 1, 1, 1, 3);

    /* Working memory: tens of MB for a 99 x 99 window, independent of depth. */
    {
        slfm_serenet n49;
        CHECK(slfm_serenet_init(&n49, 49) == 0);
        const size_t b = slfm_serenet_window_bytes(&n49, 99, 99);
        CHECK_MSG(b > (20u << 20) && b < (150u << 20), "%zu bytes", b);
        slfm_serenet_free(&n49);
    }
    /* Automatic patches under a small memory budget reproduce the whole-image pass. */
    {
        slfm_serenet n;
        CHECK(slfm_serenet_init(&n, 3) == 0);
        slfm_serenet_init_random(&n, 4);
        CHECK(slfm_serenet_prepare(&n) == 0);
        const int H = 41, W = 37, D = 2;
        slfm_rng r;
        slfm_rng_seed(&r, 5);
        float *v = malloc(sizeof(float) * 3 * H * W), *sh = malloc(sizeof(float) * 3 * D * 2);
        for (int i = 0; i < 3 * H * W; i++)
            v[i] = (float)slfm_rng_range(&r, 0, 5);
        for (int i = 0; i < 3 * D * 2; i++)
            sh[i] = (float)slfm_rng_range(&r, -1.5, 1.5);
        slfm_serenet_options o;
        slfm_serenet_options_default(&o);
        o.raw_output = true;
        float *whole, *patched;
        int h1, w1, h2, w2;
        CHECK(slfm_serenet_reconstruct(&n, v, H, W, sh, D, &o, NULL, &whole, &h1, &w1) == 0);
        o.max_bytes = slfm_serenet_window_bytes(&n, 24, 24);
        CHECK(slfm_serenet_reconstruct(&n, v, H, W, sh, D, &o, NULL, &patched, &h2, &w2) == 0);
        CHECK(h1 == h2 && w1 == w2);
        double emax = 0, vmax = 1e-30;
        for (int i = 0; i < D * h1 * w1; i++) {
            emax = fmax(emax, fabs((double)whole[i] - patched[i]));
            vmax = fmax(vmax, fabs(whole[i]));
        }
        CHECK_MSG(emax / vmax < 1e-5, "auto patches: rel max err %g", emax / vmax);
        free(whole);
        free(patched);
        free(v);
        free(sh);
        slfm_serenet_free(&n);
    }

    /* The engine kept between calls changes nothing: a volume is the same bit for bit after calls on other
     * data, other depth counts, a patch run, another thread count and a release of the kept buffers. */
    {
        slfm_serenet n;
        CHECK(slfm_serenet_init(&n, 3) == 0);
        slfm_serenet_init_random(&n, 6);
        CHECK(slfm_serenet_prepare(&n) == 0);
        const int H = 19, W = 17, D = 4;
        slfm_rng r;
        slfm_rng_seed(&r, 8);
        float *va = malloc(sizeof(float) * 3 * H * W), *vb = malloc(sizeof(float) * 3 * H * W);
        float *sh = malloc(sizeof(float) * 3 * D * 2);
        for (int i = 0; i < 3 * H * W; i++) {
            va[i] = (float)slfm_rng_range(&r, 0, 5);
            vb[i] = (float)slfm_rng_range(&r, 0, 500);
        }
        for (int i = 0; i < 3 * D * 2; i++)
            sh[i] = (float)slfm_rng_range(&r, -1.5, 1.5);
        slfm_serenet_options o;
        slfm_serenet_options_default(&o);
        o.raw_output = true;
        float *first, *other, *again;
        int h, w;
        const size_t n_out = (size_t)D * (size_t)((H * 13 + 1) / 3) * (size_t)((W * 13 + 1) / 3);
        CHECK(slfm_serenet_reconstruct(&n, va, H, W, sh, D, &o, NULL, &first, &h, &w) == 0);
        CHECK((size_t)D * h * w == n_out);
        const int saved = omp_get_max_threads();
        for (int step = 0; step < 5; step++) {
            slfm_serenet_options po = o;
            int dd = D;
            if (step == 1)
                dd = 2; /* fewer depths: the kept rings hold the brighter data's planes */
            if (step == 2)
                po.patch = 9;
            if (step == 3)
                omp_set_num_threads(saved > 1 ? 1 : 2);
            if (step == 4)
                slfm_serenet_release_scratch(&n);
            CHECK(slfm_serenet_reconstruct(&n, vb, H, W, sh, dd, &po, NULL, &other, &h, &w) == 0);
            free(other);
            CHECK(slfm_serenet_reconstruct(&n, va, H, W, sh, D, &o, NULL, &again, &h, &w) == 0);
            CHECK_MSG(memcmp(first, again, sizeof(float) * n_out) == 0, "step %d: the volume changed after reuse", step);
            free(again);
        }
        omp_set_num_threads(saved);
        free(first);
        free(va);
        free(vb);
        free(sh);
        slfm_serenet_free(&n);
    }

    /* Input checks: NaN in a view, a bad shift, a window outside the views. */
    slfm_serenet net;
    CHECK(slfm_serenet_init(&net, 2) == 0);
    slfm_serenet_init_random(&net, 9);
    CHECK(slfm_serenet_prepare(&net) == 0);
    float views[2 * 3 * 3] = {0}, shift[2 * 2 * 2] = {0};
    float *vol;
    int oh, ow;
    views[9 + 4] = NAN;
    CHECK(slfm_serenet_reconstruct(&net, views, 3, 3, shift, 2, NULL, NULL, &vol, &oh, &ow) == -1);
    CHECK(strstr(slfm_error(), "input view 1 has a non-finite value") && strstr(slfm_error(), "(1, 1)"));
    views[9 + 4] = 0;
    shift[5] = INFINITY;
    CHECK(slfm_serenet_reconstruct(&net, views, 3, 3, shift, 2, NULL, NULL, &vol, &oh, &ow) == -1);
    CHECK(strstr(slfm_error(), "view 1, depth 0") != NULL);
    shift[5] = 0;
    slfm_serenet_options opt;
    slfm_serenet_options_default(&opt);
    opt.patch = 2;
    opt.overlap = 2;
    CHECK(slfm_serenet_reconstruct(&net, views, 3, 3, shift, 2, &opt, NULL, &vol, &oh, &ow) == -1);
    CHECK(strstr(slfm_error(), "overlap") != NULL);
    slfm_serenet_free(&net);
    return check_exit();
}
