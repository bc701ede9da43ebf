/* The planned projector against independent references: a double-precision direct convolution
 * (tests/projector_direct.c), the adjoint identity, delta kernels, linearity; and its own invariances:
 * results bitwise independent of the cache size and of the thread count; mirror sharing only where
 * the kernels really are mirror images; clear errors for bad options. */
#include "recon/error.h"
#include "recon/fft2r.h"
#include "recon/fft_util.h"
#include "recon/projector.h"
#include "recon/psf_symmetry.h"
#include "recon/rng.h"
#include "tests/check.h"
#include "tests/projector_direct.h"

#include <string.h>

/* Views (u, v) for a small PSF: includes mirror pairs so that sharing can be exercised. */
static const int VIEW_UV[][2] = {{0, 0}, {0, 1}, {1, 1}, {1, 0}, {-1, 1}, {0, -1}, {-1, -1}, {1, -1}, {-1, 0}};
enum { NVIEWS = 9 };

static slfm_psf *make_psf(int ndepths, const int *radius, uint64_t seed)
{
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    slfm_view views[NVIEWS];
    for (int a = 0; a < NVIEWS; a++) {
        views[a].u = VIEW_UV[a][0];
        views[a].v = VIEW_UV[a][1];
        views[a].index = slfm_view_index(o.nnum, views[a].u, views[a].v);
    }
    double z[16];
    for (int d = 0; d < ndepths; d++)
        z[d] = d;
    slfm_psf *psf;
    CHECK(slfm_psf_alloc(&o, NVIEWS, views, ndepths, z, radius, &psf) == 0);
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (size_t i = 0; i < psf->data_len; i++)
        psf->data[i] = (float)slfm_rng_uniform(&r);
    return psf;
}

static void fill_random(float *x, size_t n, uint64_t seed)
{
    slfm_rng r;
    slfm_rng_seed(&r, seed);
    for (size_t i = 0; i < n; i++)
        x[i] = (float)slfm_rng_normal(&r);
}

static double max_abs(const float *x, size_t n)
{
    double m = 0;
    for (size_t i = 0; i < n; i++)
        m = fmax(m, fabs(x[i]));
    return m;
}

static double max_diff(const float *a, const float *b, size_t n)
{
    double m = 0;
    for (size_t i = 0; i < n; i++)
        m = fmax(m, fabs((double)a[i] - b[i]));
    return m;
}

static double dot(const float *a, const float *b, size_t n)
{
    double s = 0;
    for (size_t i = 0; i < n; i++)
        s += (double)a[i] * b[i];
    return s;
}

static slfm_projector *make_projector(const slfm_psf *psf, int d0, int nd, int h, int w, int mh, int mw,
                                      size_t cache, int threads, int mirror)
{
    slfm_projector_options opt = {.depth_first = d0, .depth_count = nd, .height = h, .width = w,
                                  .mheight = mh, .mwidth = mw, .otf_cache_bytes = cache, .threads = threads,
                                  .mirror_sharing = mirror};
    slfm_projector *p = NULL;
    if (slfm_projector_create(psf, &opt, &p) != 0)
        fprintf(stderr, "create: %s\n", slfm_error());
    CHECK(p != NULL);
    return p;
}

/* FFT convolution against the direct reference, forward and backward, and the adjoint identity. */
static void against_direct(int h, int w, int mh, int mw, int d0, int nd, const int *views, int nviews)
{
    const int radius[5] = {0, 3, 6, 2, 9};
    slfm_psf *psf = make_psf(5, radius, 11);
    slfm_projector *p = make_projector(psf, d0, nd, h, w, mh, mw, 0, 0, -1);
    nd = nd ? nd : 5 - d0;
    const int eh = mh ? mh : h, ew = mw ? mw : w;
    const size_t nvol = (size_t)nd * h * w, nmeas = (size_t)nviews * eh * ew;
    float *x = malloc(sizeof(float) * nvol), *ax = malloc(sizeof(float) * nmeas);
    float *ref = malloc(sizeof(float) * nmeas), *y = malloc(sizeof(float) * nmeas);
    float *aty = malloc(sizeof(float) * nvol), *ref_t = malloc(sizeof(float) * nvol);
    fill_random(x, nvol, 1);
    fill_random(y, nmeas, 2);
    CHECK(slfm_projector_forward(p, x, views, nviews, ax) == 0);
    CHECK(direct_forward(psf, d0, nd, h, w, eh, ew, x, views, nviews, ref) == 0);
    double err = max_diff(ax, ref, nmeas), scale = max_abs(ref, nmeas);
    CHECK_MSG(err <= 2e-6 * scale, "forward %dx%d->%dx%d depths %d+%d: error %g of %g", h, w, eh, ew, d0, nd, err,
              scale);
    CHECK(slfm_projector_backward(p, y, views, nviews, aty) == 0);
    CHECK(direct_backward(psf, d0, nd, h, w, eh, ew, y, views, nviews, ref_t) == 0);
    err = max_diff(aty, ref_t, nvol);
    scale = max_abs(ref_t, nvol);
    CHECK_MSG(err <= 2e-6 * scale, "backward %dx%d->%dx%d depths %d+%d: error %g of %g", h, w, eh, ew, d0, nd, err,
              scale);
    /* Signed data: the dot products cancel, so float rounding is measured against sum |Ax_i y_i|. */
    double lhs = dot(ax, y, nmeas), rhs = dot(x, aty, nvol), mag = 0;
    for (size_t i = 0; i < nmeas; i++)
        mag += fabs((double)ax[i] * y[i]);
    CHECK_MSG(fabs(lhs - rhs) <= 1e-6 * mag, "adjoint %dx%d->%dx%d: <Ax,y> %.9g <x,A^T y> %.9g (scale %g)", h, w, eh,
              ew, lhs, rhs, mag);
    /* Non-negative data, as in the physics: no cancellation, 1e-5 of the value itself. */
    for (size_t i = 0; i < nvol; i++)
        x[i] = fabsf(x[i]);
    for (size_t i = 0; i < nmeas; i++)
        y[i] = fabsf(y[i]);
    CHECK(slfm_projector_forward(p, x, views, nviews, ax) == 0);
    CHECK(slfm_projector_backward(p, y, views, nviews, aty) == 0);
    lhs = dot(ax, y, nmeas);
    rhs = dot(x, aty, nvol);
    CHECK_MSG(fabs(lhs - rhs) <= 1e-5 * fabs(lhs), "adjoint (x, y >= 0) %dx%d->%dx%d: <Ax,y> %.9g <x,A^T y> %.9g", h,
              w, eh, ew, lhs, rhs);
    free(x);
    free(ax);
    free(ref);
    free(y);
    free(aty);
    free(ref_t);
    slfm_projector_free(p);
    slfm_psf_free(psf);
}

/* A delta kernel reproduces the plane; a shifted delta shifts it (zero where it comes from outside). */
static void delta_kernels(void)
{
    const int radius[2] = {4, 4}, h = 12, w = 9;
    slfm_psf *psf = make_psf(2, radius, 3);
    memset(psf->data, 0, sizeof(float) * psf->data_len);
    const int side = 9, dy = 2, dx = -3;
    for (int a = 0; a < NVIEWS; a++) {
        psf->data[psf->offset[(size_t)a * 2 + 0] + 4 * side + 4] = 1;                   /* centred, depth 0 */
        psf->data[psf->offset[(size_t)a * 2 + 1] + (4 + dy) * side + (4 + dx)] = 0.5f;   /* shifted, depth 1 */
    }
    slfm_projector *p = make_projector(psf, 0, 0, h, w, 0, 0, 0, 0, 0);
    float *x = malloc(sizeof(float) * 2 * h * w), out[12 * 9];
    fill_random(x, (size_t)2 * h * w, 5);
    const int view = 4;
    CHECK(slfm_projector_forward(p, x, &view, 1, out) == 0);
    double worst = 0;
    for (int y = 0; y < h; y++)
        for (int xx = 0; xx < w; xx++) {
            double expect = x[y * w + xx];
            const int sy = y - dy, sx = xx - dx;
            if (sy >= 0 && sy < h && sx >= 0 && sx < w)
                expect += 0.5 * x[h * w + sy * w + sx];
            worst = fmax(worst, fabs(out[y * w + xx] - expect));
        }
    CHECK_MSG(worst < 1e-6, "delta kernels: worst error %g", worst);
    slfm_projector_free(p);
    slfm_psf_free(psf);
    free(x);
}

static void linearity(void)
{
    const int radius[3] = {5, 1, 7}, h = 20, w = 14, views[3] = {2, 0, 5};
    slfm_psf *psf = make_psf(3, radius, 7);
    slfm_projector *p = make_projector(psf, 0, 0, h, w, 7, 5, 0, 0, 0);
    const size_t nvol = (size_t)3 * h * w, nmeas = (size_t)3 * 7 * 5;
    float *x = malloc(sizeof(float) * nvol), *z = malloc(sizeof(float) * nvol), *c = malloc(sizeof(float) * nvol);
    float ax[105], az[105], ac[105];
    fill_random(x, nvol, 8);
    fill_random(z, nvol, 9);
    for (size_t i = 0; i < nvol; i++)
        c[i] = 2.5f * x[i] - 0.75f * z[i];
    CHECK(slfm_projector_forward(p, x, views, 3, ax) == 0);
    CHECK(slfm_projector_forward(p, z, views, 3, az) == 0);
    CHECK(slfm_projector_forward(p, c, views, 3, ac) == 0);
    double worst = 0, scale = max_abs(ac, nmeas);
    for (size_t i = 0; i < nmeas; i++)
        worst = fmax(worst, fabs(ac[i] - (2.5 * ax[i] - 0.75 * az[i])));
    CHECK_MSG(worst <= 1e-5 * scale, "linearity: %g of %g", worst, scale);
    free(x);
    free(z);
    free(c);
    slfm_projector_free(p);
    slfm_psf_free(psf);
}

/* No cache, a cache smaller than the working set (pinned + ring), a full cache, one thread or two:
 * the same bits. Repeated calls reuse the full cache. */
static void cache_and_threads(void)
{
    const int radius[4] = {3, 8, 5, 11}, h = 24, w = 19, mh = 6, mw = 5;
    const int views[6] = {3, 1, 8, 1, 0, 6};
    slfm_psf *psf = make_psf(4, radius, 13);
    const size_t nvol = (size_t)4 * h * w, nmeas = (size_t)6 * mh * mw;
    float *x = malloc(sizeof(float) * nvol), *y = malloc(sizeof(float) * nmeas);
    fill_random(x, nvol, 14);
    fill_random(y, nmeas, 15);
    float *ref_f = malloc(sizeof(float) * nmeas), *ref_b = malloc(sizeof(float) * nvol);
    float *f = malloc(sizeof(float) * nmeas), *b = malloc(sizeof(float) * nvol);
    slfm_projector *full = make_projector(psf, 0, 0, h, w, mh, mw, (size_t)1 << 30, 2, -1);
    CHECK(slfm_projector_forward(full, x, views, 6, ref_f) == 0);
    CHECK(slfm_projector_backward(full, y, views, 6, ref_b) == 0);
    slfm_projector_stats st;
    slfm_projector_get_stats(full, &st);
    /* 5 distinct views x 4 depths, computed once in the forward call and found by the backward one. */
    CHECK_INT(st.otf_misses, 20);
    CHECK_INT(st.otf_hits, 20);
    CHECK_INT(st.otf_classes, NVIEWS);
    CHECK(st.otf_bytes_cached == 20 * st.otf_bytes_all / 36);
    CHECK(slfm_projector_forward(full, x, views, 6, f) == 0);
    CHECK(memcmp(f, ref_f, sizeof(float) * nmeas) == 0);
    slfm_projector_get_stats(full, &st);
    CHECK_INT(st.otf_misses, 20);
    const size_t entry = st.otf_bytes_all / (size_t)st.otf_entries;
    struct {
        size_t cache;
        int threads;
    } cases[] = {{1, 2}, {1, 1}, {5 * entry, 2}, {13 * entry, 1}, {0, 1}, {5 * entry, 3}};
    for (size_t k = 0; k < sizeof cases / sizeof cases[0]; k++) {
        slfm_projector *p = make_projector(psf, 0, 0, h, w, mh, mw, cases[k].cache, cases[k].threads, -1);
        for (int rep = 0; rep < 2; rep++) {
            CHECK(slfm_projector_forward(p, x, views, 6, f) == 0);
            CHECK(slfm_projector_backward(p, y, views, 6, b) == 0);
            CHECK_MSG(memcmp(f, ref_f, sizeof(float) * nmeas) == 0, "forward differs with cache %zu threads %d",
                      cases[k].cache, cases[k].threads);
            CHECK_MSG(memcmp(b, ref_b, sizeof(float) * nvol) == 0, "backward differs with cache %zu threads %d",
                      cases[k].cache, cases[k].threads);
        }
        slfm_projector_get_stats(p, &st);
        if (cases[k].cache == 1) {
            CHECK_INT(st.otf_hits, 0);
            CHECK_INT(st.otf_misses, 80);
            CHECK(st.otf_bytes_cached == 0);
        }
        if (cases[k].cache == 5 * entry) {
            /* 3 pinned (the first class's depths 0-2) + a ring of 2. Each backward finds the ring's
             * last two forward OTFs and the pinned three; the second forward finds the pinned three
             * and the last two that the backward computed (the first class's depth 3 and the
             * second class's depth 0). */
            CHECK(st.otf_cache_limit == 5 * entry);
            CHECK_INT(st.otf_hits, 0 + 5 + 5 + 5);
        }
        slfm_projector_free(p);
    }
    slfm_projector_free(full);
    slfm_psf_free(psf);
    free(x);
    free(y);
    free(ref_f);
    free(ref_b);
    free(f);
    free(b);
}

/* Mirror-image kernels share OTFs and give the same result as without sharing; a perturbation of one
 * kernel element breaks its view's sharing. */
static void mirror_sharing(void)
{
    const int radius[3] = {4, 7, 2}, h = 17, w = 22;
    slfm_psf *psf = make_psf(3, radius, 21);
    /* Views 1 (0,1), 2 (1,1), 3 (1,0) are representatives; make 5 (0,-1) = flip_x(1),
     * 4 (-1,1) = flip_y(2), 6 (-1,-1) = rot180(2), 7 (1,-1) = flip_x(2), 8 (-1,0) = flip_y(3). */
    const struct {
        int a, rep;
        slfm_mirror how;
    } pairs[] = {{5, 1, SLFM_MIRROR_FLIP_X}, {4, 2, SLFM_MIRROR_FLIP_Y}, {6, 2, SLFM_MIRROR_ROT180},
                 {7, 2, SLFM_MIRROR_FLIP_X}, {8, 3, SLFM_MIRROR_FLIP_Y}};
    for (size_t k = 0; k < sizeof pairs / sizeof pairs[0]; k++)
        for (int d = 0; d < 3; d++) {
            const int r = radius[d], side = 2 * r + 1;
            float *dst = psf->data + psf->offset[(size_t)pairs[k].a * 3 + d];
            const float *src = slfm_psf_kernel(psf, pairs[k].rep, d);
            for (int y = 0; y < side; y++)
                for (int x = 0; x < side; x++) {
                    const int fy = pairs[k].how == SLFM_MIRROR_FLIP_X ? y : 2 * r - y;
                    const int fx = pairs[k].how == SLFM_MIRROR_FLIP_Y ? x : 2 * r - x;
                    dst[y * side + x] = src[fy * side + fx];
                }
        }
    int rep[NVIEWS];
    slfm_mirror how[NVIEWS];
    CHECK_INT(slfm_psf_mirror_classes(psf, 0, 3, 1e-6, rep, how), 4);
    for (size_t k = 0; k < sizeof pairs / sizeof pairs[0]; k++) {
        CHECK_INT(rep[pairs[k].a], pairs[k].rep);
        CHECK_INT(how[pairs[k].a], pairs[k].how);
    }
    const int views[NVIEWS] = {0, 1, 2, 3, 4, 5, 6, 7, 8};
    const size_t nvol = (size_t)3 * h * w, nmeas = (size_t)NVIEWS * h * w;
    float *x = malloc(sizeof(float) * nvol), *y = malloc(sizeof(float) * nmeas);
    float *f0 = malloc(sizeof(float) * nmeas), *f1 = malloc(sizeof(float) * nmeas);
    float *b0 = malloc(sizeof(float) * nvol), *b1 = malloc(sizeof(float) * nvol);
    fill_random(x, nvol, 22);
    fill_random(y, nmeas, 23);
    slfm_projector *plain = make_projector(psf, 0, 0, h, w, 0, 0, 0, 0, -1);
    slfm_projector *shared = make_projector(psf, 0, 0, h, w, 0, 0, 0, 0, 0);
    slfm_projector_stats st;
    slfm_projector_get_stats(shared, &st);
    CHECK_INT(st.otf_classes, 4);
    CHECK(slfm_projector_forward(plain, x, views, NVIEWS, f0) == 0);
    CHECK(slfm_projector_forward(shared, x, views, NVIEWS, f1) == 0);
    CHECK(slfm_projector_backward(plain, y, views, NVIEWS, b0) == 0);
    CHECK(slfm_projector_backward(shared, y, views, NVIEWS, b1) == 0);
    CHECK_MSG(max_diff(f0, f1, nmeas) <= 2e-6 * max_abs(f0, nmeas), "shared forward differs by %g",
              max_diff(f0, f1, nmeas));
    CHECK_MSG(max_diff(b0, b1, nvol) <= 2e-6 * max_abs(b0, nvol), "shared backward differs by %g",
              max_diff(b0, b1, nvol));
    slfm_projector_get_stats(shared, &st);
    CHECK_INT(st.otf_misses, 12); /* 4 classes x 3 depths, each computed once per call */
    slfm_projector_free(shared);
    /* Break one element of view 6 at depth 1: it gets its own class, the others keep theirs. */
    psf->data[psf->offset[6 * 3 + 1] + 5] += 1e-3f;
    CHECK_INT(slfm_psf_mirror_classes(psf, 0, 3, 1e-6, rep, how), 5);
    CHECK_INT(rep[6], 6);
    CHECK_INT(rep[4], 2);
    /* ... but not when only depths outside the projector's subset are compared. */
    CHECK_INT(slfm_psf_mirror_classes(psf, 2, 1, 1e-6, rep, how), 4);
    slfm_projector_free(plain);
    slfm_psf_free(psf);
    free(x);
    free(y);
    free(f0);
    free(f1);
    free(b0);
    free(b1);
}

static void expect_create_error(const slfm_psf *psf, slfm_projector_options opt, const char *needle)
{
    slfm_projector *p = (slfm_projector *)1;
    CHECK(slfm_projector_create(psf, &opt, &p) != 0);
    CHECK(p == NULL);
    CHECK_MSG(strstr(slfm_error(), needle) != NULL, "message '%s' lacks '%s'", slfm_error(), needle);
}

static void errors(void)
{
    const int radius[2] = {2, 3};
    slfm_psf *psf = make_psf(2, radius, 31);
    const slfm_projector_options ok = {.height = 8, .width = 8};
    slfm_projector_options o = ok;
    o.height = 0;
    expect_create_error(psf, o, "volume size 0 x 8");
    o = ok;
    o.width = -3;
    expect_create_error(psf, o, "volume size 8 x -3");
    o = ok;
    o.mheight = -1;
    expect_create_error(psf, o, "measurement size -1 x 0");
    o = ok;
    o.depth_first = 2;
    expect_create_error(psf, o, "depth_first 2 outside");
    o = ok;
    o.depth_first = -1;
    expect_create_error(psf, o, "depth_first -1 outside");
    o = ok;
    o.depth_first = 1;
    o.depth_count = 2;
    expect_create_error(psf, o, "depth_count 2 from depth_first 1");
    o = ok;
    o.threads = -2;
    expect_create_error(psf, o, "threads -2");
    slfm_projector *p;
    CHECK(slfm_projector_create(psf, &ok, &p) == 0);
    float vol[2 * 64] = {0}, meas[2 * 64] = {0};
    const int bad[2] = {0, 9}, neg = -1;
    CHECK(slfm_projector_forward(p, vol, bad, 2, meas) != 0);
    CHECK_MSG(strstr(slfm_error(), "view index 9 (position 1) outside 0..8"), "%s", slfm_error());
    CHECK(slfm_projector_backward(p, meas, &neg, 1, vol) != 0);
    CHECK_MSG(strstr(slfm_error(), "view index -1"), "%s", slfm_error());
    CHECK(slfm_projector_forward(p, vol, bad, -1, meas) != 0);
    /* After an error the projector still works (its bookkeeping was reset). */
    const int good[2] = {0, 0};
    CHECK(slfm_projector_forward(p, vol, good, 2, meas) == 0);
    vol[64 + 17] = NAN;
    CHECK(slfm_projector_forward(p, vol, good, 1, meas) != 0);
    CHECK_MSG(strstr(slfm_error(), "volume plane 1 has a non-finite value"), "%s", slfm_error());
    meas[64 + 3] = INFINITY;
    CHECK(slfm_projector_backward(p, meas, good, 2, vol) != 0);
    CHECK_MSG(strstr(slfm_error(), "non-finite"), "%s", slfm_error());
    /* Zero views: nothing to write forward, a zero volume backward. */
    vol[0] = 5;
    CHECK(slfm_projector_backward(p, meas, good, 0, vol) == 0);
    CHECK(vol[0] == 0);
    slfm_projector_free(p);
    psf->data[psf->offset[1 * 2 + 1] + 4] = INFINITY;
    expect_create_error(psf, ok, "kernel of view 1 at depth 1 has a non-finite value");
    slfm_psf_free(psf);
}

/* The pruned 2D transforms against FFTW's own 2D plans, on a grid large enough to be measured. */
static void fft2r_against_fftw(void)
{
    const int nh = 150, nw = 162, data_rows = 97, sparse[2] = {33, 5};
    const int nwc = nw / 2 + 1;
    float *real = fftwf_malloc(sizeof(float) * nh * nw), *back = fftwf_malloc(sizeof(float) * nh * nw);
    fftwf_complex *ref = fftwf_malloc(sizeof(fftwf_complex) * nh * nwc);
    fftwf_complex *spec = fftwf_malloc(sizeof(fftwf_complex) * nh * 84), *tmp = fftwf_malloc(sizeof(fftwf_complex) * nh * 84);
    slfm_fft2r f;
    CHECK(slfm_fft2r_init(&f, nh, nw, data_rows, sparse, 2, 0, real, spec, tmp) == 0);
    CHECK_INT(f.ld, 84);
    slfm_fftw_lock();
    fftwf_plan p = fftwf_plan_dft_r2c_2d(nh, nw, real, ref, FFTW_ESTIMATE);
    slfm_fftw_unlock();
    for (int mode = 0; mode < 3; mode++) {
        /* mode 0: data rows; 1, 2: sparse rows (33 and 5) wrapping around the grid's end. */
        const int rows = mode == 0 ? data_rows : sparse[mode - 1], first = mode == 0 ? 0 : nh - 3 * mode;
        memset(real, 0, sizeof(float) * nh * nw);
        fill_random(real, (size_t)rows * nw, 40 + mode);
        float *compact = fftwf_malloc(sizeof(float) * nh * nw);
        memset(compact, 0, sizeof(float) * nh * nw);
        memcpy(compact, real, sizeof(float) * rows * nw);
        if (mode > 0) { /* move the rows to their grid positions for the reference */
            memset(real, 0, sizeof(float) * nh * nw);
            for (int i = 0; i < rows; i++)
                memcpy(real + (size_t)((first + i) % nh) * nw, compact + (size_t)i * nw, sizeof(float) * nw);
        }
        fftwf_execute(p);
        if (mode == 0)
            slfm_fft2r_forward_data(&f, real, spec);
        else
            slfm_fft2r_forward_sparse(&f, compact, rows, first, tmp, spec);
        double err = 0, scale = 0;
        for (int y = 0; y < nh; y++)
            for (int x = 0; x < nwc; x++)
                for (int c = 0; c < 2; c++) {
                    err = fmax(err, fabs(spec[y * 84 + x][c] - ref[y * nwc + x][c]));
                    scale = fmax(scale, fabs(ref[y * nwc + x][c]));
                }
        CHECK_MSG(err <= 1e-5 * scale, "fft2r mode %d: error %g of %g", mode, err, scale);
        if (mode == 0) { /* inverse: the data rows come back, times nh * nw */
            slfm_fft2r_inverse_data(&f, spec, back);
            double e = 0;
            for (int i = 0; i < data_rows * nw; i++)
                e = fmax(e, fabs(back[i] / (nh * nw) - real[i]));
            CHECK_MSG(e < 1e-5, "fft2r inverse: error %g", e);
        }
        fftwf_free(compact);
    }
    slfm_fftw_lock();
    fftwf_destroy_plan(p);
    slfm_fftw_unlock();
    slfm_fft2r_free(&f);
    fftwf_free(real);
    fftwf_free(back);
    fftwf_free(ref);
    fftwf_free(spec);
    fftwf_free(tmp);
}

/* plan_by_estimate: the same bytes whatever was planned before in the process. FFTW_ESTIMATE alone takes
 * up the wisdom of earlier measured plans (of the problem and of its sub-problems), so a projector planned
 * by estimate after measured ones of its size would follow this process's measurements. */
static void plan_by_estimate(void)
{
    const int radius[5] = {0, 3, 6, 2, 9}, h = 150, w = 140, views[NVIEWS] = {0, 1, 2, 3, 4, 5, 6, 7, 8};
    slfm_psf *psf = make_psf(5, radius, 23);
    const size_t nvol = (size_t)5 * h * w, nmeas = (size_t)NVIEWS * h * w;
    float *x = malloc(sizeof(float) * nvol), *first = malloc(sizeof(float) * nmeas);
    float *out = malloc(sizeof(float) * nmeas);
    fill_random(x, nvol, 5);
    const int was = slfm_fft_reproducible();
    slfm_fft_set_reproducible(0); /* measured plans for the projectors that do not ask for estimates */
    slfm_projector_options opt = {.height = h, .width = w, .plan_by_estimate = 1};
    for (int round = 0; round < 3; round++) {
        /* round 0: estimated on fresh wisdom; 1: measured (leaves measured wisdom); 2: estimated again. */
        opt.plan_by_estimate = round != 1;
        slfm_projector *p = NULL;
        CHECK(slfm_projector_create(psf, &opt, &p) == 0);
        CHECK(slfm_projector_forward(p, x, views, NVIEWS, round == 0 ? first : out) == 0);
        slfm_projector_free(p);
        if (round == 2) {
            size_t differ = 0;
            for (size_t i = 0; i < nmeas; i++)
                differ += memcmp(&first[i], &out[i], sizeof(float)) != 0;
            CHECK_MSG(differ == 0, "planned by estimate after measured plans: %zu of %zu values differ", differ,
                      nmeas);
        }
    }
    slfm_fft_set_reproducible(was);
    free(x);
    free(first);
    free(out);
    slfm_psf_free(psf);
}

static void fft_sizes(void)
{
    for (int n = 1; n < 3000; n += 7) {
        int m = slfm_fft_fast_size(n), k = m;
        CHECK(m >= n && m <= 2 * n + 2 && m % 2 == 0);
        for (int f = 2; f <= 7; f++)
            while (k % f == 0)
                k /= f;
        CHECK_MSG(k == 1, "fft size %d for %d is not 7-smooth", m, n);
    }
    CHECK_INT(slfm_fft_fast_size(552), 576);
    CHECK_INT(slfm_fft_fast_size(512), 512);
    CHECK_INT(slfm_fft_fast_size(0), -1);
}

int main(void)
{
    fft_sizes();
    fft2r_against_fftw();
    plan_by_estimate();
    const int all[NVIEWS] = {0, 1, 2, 3, 4, 5, 6, 7, 8}, some[5] = {4, 0, 4, 7, 2};
    against_direct(13, 17, 0, 0, 0, 5, all, NVIEWS);   /* odd sizes, no resize */
    against_direct(16, 10, 5, 4, 1, 3, some, 5);       /* even, resize down, depth subset, repeats */
    against_direct(9, 12, 14, 7, 2, 2, some + 1, 3);   /* upsample rows, downsample columns */
    against_direct(5, 4, 3, 0, 4, 1, some, 2);         /* volume smaller than the kernel (r = 9) */
    against_direct(21, 8, 0, 0, 3, 0, all + 8, 1);     /* depth_count 0: all from depth_first */
    delta_kernels();
    linearity();
    cache_and_threads();
    mirror_sharing();
    errors();
    return check_exit();
}
