/* Planned forward and back projection through the angular PSFs by FFT convolution.
 *
 * Grid: every depth plane is zero-padded to one FFT size nh x nw >= (H + r) x (W + r), r the largest
 * kernel radius of the depth subset (capped at H - 1, W - 1: kernel taps farther out never reach the
 * volume), so that circular convolution equals linear convolution on the H x W volume: an output
 * pixel y and an input pixel x differ by at most H - 1, and every tap that aliases onto such an offset
 * lies at least nh - (H - 1) > r away, outside the kernel. The kernel is placed with its centre at the
 * origin (circular shift), so the output needs no shift, only the crop to [0, H) x [0, W).
 *
 * Forward, one call: r2c of every volume plane (once, shared by all views); per view the products
 * OTF(view, depth) * plane spectrum accumulated over depths in the Fourier domain; one c2r per view;
 * crop; bilinear resize to the measurement grid. Backward (the exact adjoint): resize adjoint, one r2c
 * per view, conj(OTF) * view spectrum accumulated per depth over the views, one c2r per depth, crop.
 * Transforms skip the zero rows of the padding and of the kernels (recon/fft2r.h).
 * Fourier-domain accumulation is in float: the sum over ~100 depths of products of O(1) magnitudes loses
 * ~1e-6 relative (checked against a double-precision direct convolution in tests/test_projector.c).
 * Repeated views are projected once (forward) or have their measurements summed first (backward).
 *
 * The work is split into (OTF class, depth) items, processed in batches: the OTFs a batch misses in the
 * cache are computed in parallel (single-threaded FFTW plans executed on per-thread buffers: 1.5-1.9x
 * faster than FFTW's own threads on 2 cores), then all of the batch's multiply-accumulates run in
 * parallel over blocks of spectrum rows, so the accumulators of a class stay in cache across depths and
 * every output element is summed by one thread in a fixed order: results are bitwise independent of the
 * thread count and of what the cache holds.
 *
 * Mirror sharing: when view a's kernels are mirror images of view b's (psf_symmetry.h), OTF_a is read
 * from OTF_b: flip top-bottom is ky -> -ky (row (nh - ky) % nh of the half spectrum), a 180° rotation is
 * the complex conjugate (real kernels), left-right is both (conj(O(-ky, kx)) = O(ky, -kx)).
 */
#include "recon/projector.h"

#include "recon/error.h"
#include "recon/fft2r.h"
#include "recon/fft_util.h"
#include "recon/huge_alloc.h"
#include "recon/otf_cache.h"
#include "recon/psf_symmetry.h"
#include "recon/resample.h"

#include <fftw3.h>
#include <math.h>
#include <omp.h>
#include <stdbool.h>
#include <stdint.h>
#include <stdlib.h>
#include <string.h>

enum { MAX_GRID = 1 << 16 };
static const size_t DEFAULT_CACHE_BYTES = (size_t)1 << 30;
/* Kernels within this fraction of the representative's peak count as mirror images: the wave-optics
 * PSF's mirror pairs agree to ~1e-6 (float rounding), an aberration breaks them by orders more. */
static const double MIRROR_TOLERANCE = 1e-5;

typedef struct {
    int cls, depth;      /* OTF class, local depth index */
    fftwf_complex *otf;  /* where the OTF is (or is computed into) for this batch */
    int scratch;         /* index of the scratch buffer it was computed into, or -1 */
} work_item;

struct slfm_projector {
    const slfm_psf *psf;
    int d0, nd;                    /* created range: psf depths [d0, d0 + nd), "local" depth 0..nd-1 */
    int a0, an;                    /* active window (slfm_projector_set_depths): local depths [a0, a0 + an) */
    int h, w, mh, mw;
    bool resize;
    int nh, nw, nwc, ld;           /* FFT grid, half-spectrum width, spectrum row stride */
    size_t spec_len, real_len;
    int threads;
    int row_block;
    slfm_fft2r fft;

    float *real_arena;             /* 3 * threads real buffers of real_len floats */
    fftwf_complex *tmp_arena;      /* threads spectra: row-pass scratch of the OTF transforms */
    fftwf_complex *depth_spec;     /* [nd][spec_len] */
    fftwf_complex *view_spec;      /* [nviews][spec_len] */
    float *view_full;              /* [nviews][h][w] when resizing */
    float *resize_rows;            /* [threads][w] scratch of the resize adjoint */
    float *view_meas;              /* [nviews][mh][mw] sums of repeated measurements */
    slfm_resize_plan rp;

    int nclasses;
    int *class_of, *class_rep;     /* [nviews], [nclasses] */
    unsigned char *flip_rows, *conj;

    slfm_otf_cache cache;
    int batch_cap;
    fftwf_complex *scratch_arena;
    fftwf_complex **scratch;       /* [batch_cap] */
    int *miss;                     /* [nclasses * nd] item indices of a batch's misses */

    /* Per-call bookkeeping, sized in create. */
    int *slot_of_view, *slot_view, *slot_next, *slot_first_pos, *slot_count;
    int *class_head, *class_order, *class_seen;
    const float **slot_meas;
    work_item *items;              /* [nclasses * nd] */
    int *mac_order;                /* [nclasses * nd] a batch's items in depth order */
    int *depth_start;              /* [nd + 1] counting-sort bins */
    size_t work_bytes;
};

static inline float *pad_in(const slfm_projector *p, int t) { return p->real_arena + (size_t)(3 * t) * p->real_len; }
static inline float *pad_out(const slfm_projector *p, int t) { return p->real_arena + (size_t)(3 * t + 1) * p->real_len; }
static inline float *kernel_buf(const slfm_projector *p, int t) { return p->real_arena + (size_t)(3 * t + 2) * p->real_len; }

/* acc += o * x (conj_o: acc += conj(o) * x) over n interleaved complex values. */
__attribute__((target_clones("avx512f", "avx2", "default")))
static void mac_row(float *restrict acc, const float *restrict o, const float *restrict x, int n, int conj_o)
{
    if (conj_o) {
        for (int i = 0; i < n; i++) {
            const float orr = o[2 * i], oi = o[2 * i + 1], xr = x[2 * i], xi = x[2 * i + 1];
            acc[2 * i] += orr * xr + oi * xi;
            acc[2 * i + 1] += orr * xi - oi * xr;
        }
    } else {
        for (int i = 0; i < n; i++) {
            const float orr = o[2 * i], oi = o[2 * i + 1], xr = x[2 * i], xi = x[2 * i + 1];
            acc[2 * i] += orr * xr - oi * xi;
            acc[2 * i + 1] += orr * xi + oi * xr;
        }
    }
}

static void *xalloc(size_t bytes, size_t *total)
{
    *total += bytes;
    return slfm_huge_alloc(bytes ? bytes : 1);
}

void slfm_projector_free(slfm_projector *p)
{
    if (!p)
        return;
    slfm_fft2r_free(&p->fft);
    free(p->real_arena);
    free(p->tmp_arena);
    free(p->depth_spec);
    free(p->view_spec);
    free(p->view_full);
    free(p->resize_rows);
    free(p->view_meas);
    slfm_resize_plan_free(&p->rp);
    free(p->class_of);
    free(p->class_rep);
    free(p->flip_rows);
    free(p->conj);
    slfm_otf_cache_free(&p->cache);
    free(p->scratch_arena);
    free(p->scratch);
    free(p->miss);
    free(p->slot_of_view);
    free(p->slot_view);
    free(p->slot_next);
    free(p->slot_first_pos);
    free(p->slot_count);
    free(p->class_head);
    free(p->class_order);
    free(p->class_seen);
    free(p->slot_meas);
    free(p->items);
    free(p->mac_order);
    free(p->depth_start);
    free(p);
}

static int check_kernels(const slfm_psf *psf, int d0, int nd)
{
    long long bad = -1;
#pragma omp parallel for collapse(2) schedule(dynamic) reduction(max : bad)
    for (int a = 0; a < psf->nviews; a++)
        for (int d = d0; d < d0 + nd; d++) {
            const int side = slfm_psf_side(psf, d);
            const float *k = slfm_psf_kernel(psf, a, d);
            for (size_t i = 0; i < (size_t)side * side; i++)
                if (!isfinite(k[i])) {
                    bad = (long long)a * psf->ndepths + d;
                    break;
                }
        }
    if (bad >= 0)
        return slfm_fail("projector: the psf kernel of view %lld at depth %lld has a non-finite value",
                         bad / psf->ndepths, bad % psf->ndepths);
    return 0;
}

/* The padded grid for depths [d0, d0 + nd) on an h x w volume (see the top of the file). */
static int grid_of(const slfm_psf *psf, int d0, int nd, int h, int w, int *nh, int *nw)
{
    int rmax = 0;
    for (int d = d0; d < d0 + nd; d++)
        rmax = psf->radius[d] > rmax ? psf->radius[d] : rmax;
    *nh = slfm_fft_fast_size(h + (rmax < h - 1 ? rmax : h - 1));
    *nw = slfm_fft_fast_size(w + (rmax < w - 1 ? rmax : w - 1));
    if (*nh < 0 || *nw < 0)
        return slfm_fail("projector: no FFT size for %d x %d with kernel radius %d", h, w, rmax);
    return 0;
}

int slfm_projector_grid(const slfm_psf *psf, const slfm_projector_options *opt, int *fft_h, int *fft_w)
{
    if (!psf || !opt || opt->height < 1 || opt->width < 1 || opt->height > MAX_GRID || opt->width > MAX_GRID ||
        opt->depth_first < 0 || opt->depth_first >= psf->ndepths || opt->depth_count < 0 ||
        opt->depth_count > psf->ndepths - opt->depth_first)
        return slfm_fail("projector: grid: bad options (volume %d x %d, depths %d + %d of %d)", opt ? opt->height : 0,
                         opt ? opt->width : 0, opt ? opt->depth_first : 0, opt ? opt->depth_count : 0,
                         psf ? psf->ndepths : 0);
    const int nd = opt->depth_count ? opt->depth_count : psf->ndepths - opt->depth_first;
    return grid_of(psf, opt->depth_first, nd, opt->height, opt->width, fft_h, fft_w);
}

int slfm_projector_set_depths(slfm_projector *p, int depth_first, int depth_count)
{
    const int count = depth_count ? depth_count : p->d0 + p->nd - depth_first;
    if (depth_first < p->d0 || count < 1 || depth_first + count > p->d0 + p->nd)
        return slfm_fail("projector: depths %d + %d outside the created range %d..%d", depth_first, depth_count, p->d0,
                         p->d0 + p->nd - 1);
    p->a0 = depth_first - p->d0;
    p->an = count;
    return 0;
}

void slfm_projector_get_depths(const slfm_projector *p, int *depth_first, int *depth_count)
{
    *depth_first = p->d0 + p->a0;
    *depth_count = p->an;
}

int slfm_projector_create(const slfm_psf *psf, const slfm_projector_options *opt, slfm_projector **out)
{
    *out = NULL;
    if (!psf || !opt)
        return slfm_fail("projector: no psf or options");
    if (psf->nviews < 1 || psf->ndepths < 1 || !psf->data || !psf->radius || !psf->offset)
        return slfm_fail("projector: the psf has no kernels");
    if (opt->height < 1 || opt->width < 1 || opt->height > MAX_GRID || opt->width > MAX_GRID)
        return slfm_fail("projector: volume size %d x %d must be within 1..%d", opt->height, opt->width, MAX_GRID);
    if (opt->mheight < 0 || opt->mwidth < 0 || opt->mheight > MAX_GRID || opt->mwidth > MAX_GRID)
        return slfm_fail("projector: measurement size %d x %d must be within 0..%d (0: the volume grid)",
                         opt->mheight, opt->mwidth, MAX_GRID);
    if (opt->depth_first < 0 || opt->depth_first >= psf->ndepths)
        return slfm_fail("projector: depth_first %d outside the psf's depths 0..%d", opt->depth_first,
                         psf->ndepths - 1);
    if (opt->depth_count < 0 || opt->depth_count > psf->ndepths - opt->depth_first)
        return slfm_fail("projector: depth_count %d from depth_first %d exceeds the psf's %d depths",
                         opt->depth_count, opt->depth_first, psf->ndepths);
    if (opt->threads < 0 || opt->threads > 1024)
        return slfm_fail("projector: threads %d must be within 0..1024 (0: OpenMP's default)", opt->threads);

    slfm_projector *p = calloc(1, sizeof *p);
    if (!p)
        return slfm_fail("projector: out of memory");
    int rc;
    p->psf = psf;
    p->d0 = opt->depth_first;
    p->nd = opt->depth_count ? opt->depth_count : psf->ndepths - opt->depth_first;
    p->h = opt->height;
    p->w = opt->width;
    p->mh = opt->mheight ? opt->mheight : p->h;
    p->mw = opt->mwidth ? opt->mwidth : p->w;
    p->resize = p->mh != p->h || p->mw != p->w;
    p->threads = opt->threads ? opt->threads : omp_get_max_threads();
    if (check_kernels(psf, p->d0, p->nd) != 0)
        goto fail;

    p->a0 = 0;
    p->an = p->nd;
    if (grid_of(psf, p->d0, p->nd, p->h, p->w, &p->nh, &p->nw) != 0)
        goto fail;
    p->nwc = p->nw / 2 + 1;
    p->ld = (p->nwc + 3) & ~3; /* as slfm_fft2r chooses */
    p->spec_len = ((size_t)p->nh * p->ld + 7) & ~(size_t)7;
    p->real_len = ((size_t)p->nh * p->nw + 15) & ~(size_t)15;
    p->row_block = 8192 / (p->ld * (int)sizeof(fftwf_complex));
    if (p->row_block < 1)
        p->row_block = 1;
    const size_t spec_bytes = p->spec_len * sizeof(fftwf_complex);
    const int nv = psf->nviews;

    /* Mirror classes. */
    p->class_of = malloc(sizeof(int) * (size_t)nv);
    p->class_rep = malloc(sizeof(int) * (size_t)nv);
    p->flip_rows = malloc((size_t)nv);
    p->conj = malloc((size_t)nv);
    int *rep = malloc(sizeof(int) * (size_t)nv);
    slfm_mirror *how = malloc(sizeof *how * (size_t)nv);
    if (!p->class_of || !p->class_rep || !p->flip_rows || !p->conj || !rep || !how) {
        free(rep);
        free(how);
        slfm_fail("projector: out of memory");
        goto fail;
    }
    if (opt->mirror_sharing >= 0) {
        if (slfm_psf_mirror_classes(psf, p->d0, p->nd, MIRROR_TOLERANCE, rep, how) < 0) {
            free(rep);
            free(how);
            goto fail;
        }
    } else {
        for (int a = 0; a < nv; a++) {
            rep[a] = a;
            how[a] = SLFM_MIRROR_NONE;
        }
    }
    p->nclasses = 0;
    for (int a = 0; a < nv; a++) {
        if (rep[a] == a) {
            p->class_rep[p->nclasses] = a;
            p->class_of[a] = p->nclasses++;
        } else {
            p->class_of[a] = p->class_of[rep[a]];
        }
        p->flip_rows[a] = how[a] == SLFM_MIRROR_FLIP_Y || how[a] == SLFM_MIRROR_FLIP_X;
        p->conj[a] = how[a] == SLFM_MIRROR_FLIP_X || how[a] == SLFM_MIRROR_ROT180;
    }
    free(rep);
    free(how);

    /* Buffers. */
    size_t total = 0;
    p->real_arena = xalloc(sizeof(float) * p->real_len * 3 * (size_t)p->threads, &total);
    p->tmp_arena = xalloc(spec_bytes * (size_t)p->threads, &total);
    p->depth_spec = xalloc(spec_bytes * (size_t)p->nd, &total);
    p->view_spec = xalloc(spec_bytes * (size_t)nv, &total);
    p->view_meas = xalloc(sizeof(float) * (size_t)nv * p->mh * p->mw, &total);
    if (p->resize) {
        p->view_full = xalloc(sizeof(float) * (size_t)nv * p->h * p->w, &total);
        p->resize_rows = malloc(sizeof(float) * (size_t)p->w * (size_t)p->threads);
    }
    /* OTFs computed into scratch per batch. Each batch costs two barriers, which on a busy machine
     * cost a preempted thread's time slice: ~32 MB of scratch, at least 4 per thread, at most 64. */
    p->batch_cap = (int)(((size_t)32 << 20) / spec_bytes);
    p->batch_cap = p->batch_cap < 4 * p->threads ? 4 * p->threads : p->batch_cap > 64 ? 64 : p->batch_cap;
    p->scratch_arena = xalloc(spec_bytes * (size_t)p->batch_cap, &total);
    p->scratch = malloc(sizeof *p->scratch * (size_t)p->batch_cap);
    p->miss = malloc(sizeof(int) * (size_t)p->nclasses * p->nd);
    p->slot_of_view = malloc(sizeof(int) * (size_t)nv);
    p->slot_view = malloc(sizeof(int) * (size_t)nv);
    p->slot_next = malloc(sizeof(int) * (size_t)nv);
    p->slot_first_pos = malloc(sizeof(int) * (size_t)nv);
    p->slot_count = malloc(sizeof(int) * (size_t)nv);
    p->slot_meas = malloc(sizeof *p->slot_meas * (size_t)nv);
    p->class_head = malloc(sizeof(int) * (size_t)p->nclasses);
    p->class_order = malloc(sizeof(int) * (size_t)p->nclasses);
    p->class_seen = malloc(sizeof(int) * (size_t)p->nclasses);
    p->items = malloc(sizeof *p->items * (size_t)p->nclasses * p->nd);
    p->mac_order = malloc(sizeof(int) * (size_t)p->nclasses * p->nd);
    p->depth_start = malloc(sizeof(int) * (size_t)(p->nd + 1));
    if (!p->real_arena || !p->tmp_arena || !p->depth_spec || !p->view_spec || !p->view_meas || (p->resize && (!p->view_full || !p->resize_rows)) ||
        !p->scratch_arena || !p->scratch || !p->miss || !p->slot_of_view || !p->slot_view || !p->slot_next ||
        !p->slot_first_pos || !p->slot_count || !p->slot_meas || !p->class_head || !p->class_order ||
        !p->class_seen || !p->items || !p->mac_order || !p->depth_start) {
        slfm_fail("projector: out of memory for %zu MB of FFT buffers", total >> 20);
        goto fail;
    }
    p->work_bytes = total;
    for (int i = 0; i < p->batch_cap; i++)
        p->scratch[i] = p->scratch_arena + (size_t)i * p->spec_len;
    for (int a = 0; a < nv; a++)
        p->slot_of_view[a] = -1;
    for (int c = 0; c < p->nclasses; c++)
        p->class_seen[c] = 0;
    if (p->resize && slfm_resize_plan_init(&p->rp, p->h, p->w, p->mh, p->mw) != 0)
        goto fail;

    size_t budget = opt->otf_cache_bytes ? opt->otf_cache_bytes : DEFAULT_CACHE_BYTES;
    if (slfm_otf_cache_init(&p->cache, p->nclasses * p->nd, p->spec_len, budget, p->nd) != 0)
        goto fail;

    /* Plans: single-threaded (the projector runs independent transforms in parallel), measured once
     * under the process-wide planner lock; FFTW keeps the wisdom, so later projectors of the same size
     * plan at once. */
    int *sparse_rows = malloc(sizeof(int) * (size_t)p->nd);
    if (!sparse_rows) {
        slfm_fail("projector: out of memory");
        goto fail;
    }
    for (int d = 0; d < p->nd; d++) {
        const int r = psf->radius[p->d0 + d];
        sparse_rows[d] = 2 * (r < p->h - 1 ? r : p->h - 1) + 1;
    }
    rc = slfm_fft2r_init(&p->fft, p->nh, p->nw, p->h, sparse_rows, p->nd, opt->plan_by_estimate, pad_out(p, 0),
                         p->depth_spec, p->tmp_arena);
    free(sparse_rows);
    if (rc != 0 || p->fft.ld != p->ld) {
        if (rc == 0)
            slfm_fail("projector: FFT row stride %d, expected %d", p->fft.ld, p->ld);
        goto fail;
    }
    /* Padding regions must be zero; kernel buffers are cleared after each use. */
    memset(p->real_arena, 0, sizeof(float) * p->real_len * 3 * (size_t)p->threads);
    *out = p;
    return 0;
fail:
    slfm_projector_free(p);
    return -1;
}

void slfm_projector_get_stats(const slfm_projector *p, slfm_projector_stats *s)
{
    memset(s, 0, sizeof *s);
    s->otf_bytes_cached = slfm_otf_cache_bytes_used(&p->cache);
    s->otf_cache_limit = slfm_otf_cache_bytes_limit(&p->cache);
    s->otf_hits = p->cache.hits;
    s->otf_misses = p->cache.misses;
    s->fft_h = p->nh;
    s->fft_w = p->nw;
    s->otf_classes = p->nclasses;
    s->otf_entries = (long long)p->nclasses * p->nd;
    s->otf_bytes_all = (size_t)s->otf_entries * p->spec_len * sizeof(fftwf_complex);
    s->work_bytes = p->work_bytes;
}

/* OTF of the representative view of class c at local depth d, scaled by 1 / (nh nw) (the unnormalised
 * inverse FFT's factor), into dst. The kernel's rows go compactly into buf (zero, and zeroed again on
 * return), its columns centred by a circular shift; the sparse transform puts row oy at grid row oy mod nh.
 * tmp: row-pass scratch. */
static void compute_otf(const slfm_projector *p, int c, int d, fftwf_complex *dst, float *buf, fftwf_complex *tmp)
{
    const int depth = p->d0 + d, r = p->psf->radius[depth], side = 2 * r + 1;
    const float *k = slfm_psf_kernel(p->psf, p->class_rep[c], depth);
    const int ly = r < p->h - 1 ? r : p->h - 1, lx = r < p->w - 1 ? r : p->w - 1, rows = 2 * ly + 1;
    const float scale = 1.0f / ((float)p->nh * (float)p->nw);
    for (int oy = -ly; oy <= ly; oy++) {
        const float *krow = k + (size_t)(oy + r) * side + r;
        float *row = buf + (size_t)(oy + ly) * p->nw;
        for (int ox = -lx; ox <= lx; ox++)
            row[(ox + p->nw) % p->nw] = scale * krow[ox];
    }
    slfm_fft2r_forward_sparse(&p->fft, buf, rows, p->nh - ly, tmp, dst);
    memset(buf, 0, sizeof(float) * (size_t)rows * p->nw);
}

/* Sets up the distinct slots of a call's view list and the classes they belong to (in order of first
 * appearance). Returns the number of classes used, or -1 on a bad view index. */
static int map_views(slfm_projector *p, const int *views, int nviews, int *nslots)
{
    for (int i = 0; i < nviews; i++)
        if (views[i] < 0 || views[i] >= p->psf->nviews)
            return slfm_fail("projector: view index %d (position %d) outside 0..%d", views[i], i,
                             p->psf->nviews - 1);
    int ns = 0, ncls = 0;
    for (int i = 0; i < nviews; i++) {
        const int a = views[i];
        if (p->slot_of_view[a] >= 0) {
            p->slot_count[p->slot_of_view[a]]++;
            continue;
        }
        const int s = ns++, c = p->class_of[a];
        p->slot_of_view[a] = s;
        p->slot_view[s] = a;
        p->slot_first_pos[s] = i;
        p->slot_count[s] = 1;
        p->slot_next[s] = -1;
        if (!p->class_seen[c]) {
            p->class_seen[c] = 1;
            p->class_order[ncls++] = c;
            p->class_head[c] = s;
        } else {
            int t = p->class_head[c];
            while (p->slot_next[t] >= 0)
                t = p->slot_next[t];
            p->slot_next[t] = s;
        }
    }
    *nslots = ns;
    return ncls;
}

static void unmap_views(slfm_projector *p, int nslots, int nclasses)
{
    for (int s = 0; s < nslots; s++)
        p->slot_of_view[p->slot_view[s]] = -1;
    for (int i = 0; i < nclasses; i++)
        p->class_seen[p->class_order[i]] = 0;
}

/* Gathers the next batch from items[i...]: hits, and misses pointed at a pinned slot (any number) or a
 * scratch buffer (up to batch_cap). Returns the end of the batch. */
static int gather_batch(slfm_projector *p, int i, int nitems, int *nmiss_out)
{
    int nmiss = 0, nscratch = 0;
    for (; i < nitems && nscratch < p->batch_cap; i++) {
        work_item *it = &p->items[i];
        const int key = it->cls * p->nd + it->depth;
        it->scratch = -1;
        it->otf = slfm_otf_cache_lookup(&p->cache, key);
        if (!it->otf) {
            it->otf = slfm_otf_cache_pin(&p->cache, key);
            if (!it->otf) {
                it->scratch = nscratch;
                it->otf = p->scratch[nscratch++];
            }
            p->miss[nmiss++] = i;
        }
    }
    *nmiss_out = nmiss;
    return i;
}

/* mac_order[i0..i1) = the batch's items sorted by depth, stably. Depth-major, a row block's plane
 * spectrum (forward) or depth accumulator (backward) is loaded once for all classes, while the blocks of
 * the views (~50 x 8 KB) stay in L2. Each accumulator still sums in the item list's order, so batching
 * does not change a bit of the result. */
static void order_by_depth(slfm_projector *p, int i0, int i1)
{
    int *start = p->depth_start;
    memset(start, 0, sizeof(int) * (size_t)(p->nd + 1));
    for (int j = i0; j < i1; j++)
        start[p->items[j].depth + 1]++;
    for (int d = 0; d < p->nd; d++)
        start[d + 1] += start[d];
    for (int j = i0; j < i1; j++)
        p->mac_order[i0 + start[p->items[j].depth]++] = j;
}

/* The multiply-accumulates of items [i0, i1) on spectrum rows [y0, y1). backward:
 * depth_spec[d] += conj(O_a) view_spec[a]; else view_spec[a] += O_a depth_spec[d]. */
static void mac_rows(const slfm_projector *p, int i0, int i1, int y0, int y1, bool backward)
{
    const int nh = p->nh, nwc = p->nwc, ld = p->ld;
    for (int j = i0; j < i1; j++) {
        const work_item *it = &p->items[p->mac_order[j]];
        const float *o = (const float *)it->otf;
        float *dspec = (float *)(p->depth_spec + (size_t)it->depth * p->spec_len);
        for (int s = p->class_head[it->cls]; s >= 0; s = p->slot_next[s]) {
            const int a = p->slot_view[s];
            float *vspec = (float *)(p->view_spec + (size_t)s * p->spec_len);
            const int flip = p->flip_rows[a], cj = p->conj[a] ^ backward;
            float *acc = backward ? dspec : vspec;
            const float *x = backward ? vspec : dspec;
            for (int y = y0; y < y1; y++) {
                const int oy = flip ? (nh - y) % nh : y;
                mac_row(acc + (size_t)2 * y * ld, o + (size_t)2 * oy * ld, x + (size_t)2 * y * ld, nwc, cj);
            }
        }
    }
}

/* Runs the items in batches: the misses of a batch computed in parallel (one transform per thread),
 * then its multiply-accumulates in parallel over row blocks; OTFs computed into scratch go to the
 * ring afterwards. */
static void run_items(slfm_projector *p, int nitems, bool backward)
{
    const int rb = p->row_block, nblocks = (p->nh + rb - 1) / rb;
    for (int i0 = 0, i1, nmiss; i0 < nitems; i0 = i1) {
        i1 = gather_batch(p, i0, nitems, &nmiss);
        order_by_depth(p, i0, i1);
#pragma omp parallel num_threads(p->threads)
        {
#pragma omp for schedule(dynamic, 1)
            for (int m = 0; m < nmiss; m++) {
                const work_item *it = &p->items[p->miss[m]];
                const int t = omp_get_thread_num();
                compute_otf(p, it->cls, it->depth, it->otf, kernel_buf(p, t), p->tmp_arena + (size_t)t * p->spec_len);
            }
#pragma omp for schedule(static)
            for (int b = 0; b < nblocks; b++)
                mac_rows(p, i0, i1, b * rb, b * rb + rb < p->nh ? b * rb + rb : p->nh, backward);
        }
        for (int j = i0; j < i1; j++) {
            work_item *it = &p->items[j];
            if (it->scratch >= 0)
                slfm_otf_cache_ring_insert(&p->cache, it->cls * p->nd + it->depth, &p->scratch[it->scratch]);
        }
    }
}

/* Copies an h x w image into the top-left of a zero-padded FFT buffer; false if it holds NaN or Inf. */
static bool load_padded(const slfm_projector *p, const float *img, float *buf)
{
    bool finite = true;
    for (int y = 0; y < p->h; y++) {
        const float *src = img + (size_t)y * p->w;
        float *dst = buf + (size_t)y * p->nw;
        float bad = 0;
        for (int x = 0; x < p->w; x++) {
            dst[x] = src[x];
            bad += src[x] * 0.0f; /* NaN if any value is NaN or Inf */
        }
        finite &= bad == 0;
    }
    return finite;
}

static void store_cropped(const slfm_projector *p, const float *buf, float *img)
{
    for (int y = 0; y < p->h; y++)
        memcpy(img + (size_t)y * p->w, buf + (size_t)y * p->nw, sizeof(float) * (size_t)p->w);
}

static int report_nonfinite(const float *data, int planes, size_t plane_len, const char *what)
{
    for (int k = 0; k < planes; k++)
        for (size_t i = 0; i < plane_len; i++)
            if (!isfinite(data[(size_t)k * plane_len + i]))
                return slfm_fail("projector: %s %d has a non-finite value (%g) at offset %zu", what, k,
                                 (double)data[(size_t)k * plane_len + i], i);
    return slfm_fail("projector: %s holds a non-finite value", what);
}

int slfm_projector_forward(slfm_projector *p, const float *volume, const int *views, int nviews, float *out)
{
    if (nviews < 0)
        return slfm_fail("projector: negative view count %d", nviews);
    if (nviews == 0)
        return 0;
    int nslots;
    const int ncls = map_views(p, views, nviews, &nslots);
    if (ncls < 0)
        return -1;
    const size_t plane = (size_t)p->h * p->w, mplane = (size_t)p->mh * p->mw;
    int finite = 1;
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads) reduction(& : finite)
    for (int d = 0; d < p->an; d++) {
        float *buf = pad_in(p, omp_get_thread_num());
        finite &= load_padded(p, volume + (size_t)d * plane, buf);
        slfm_fft2r_forward_data(&p->fft, buf, p->depth_spec + (size_t)(p->a0 + d) * p->spec_len);
    }
    if (!finite) {
        unmap_views(p, nslots, ncls);
        return report_nonfinite(volume, p->an, plane, "volume plane");
    }
#pragma omp parallel for schedule(static) num_threads(p->threads)
    for (int s = 0; s < nslots; s++)
        memset(p->view_spec + (size_t)s * p->spec_len, 0, sizeof(fftwf_complex) * p->spec_len);
    int nitems = 0;
    for (int k = 0; k < ncls; k++)
        for (int d = p->a0; d < p->a0 + p->an; d++)
            p->items[nitems++] = (work_item){.cls = p->class_order[k], .depth = d};
    run_items(p, nitems, false);
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads)
    for (int s = 0; s < nslots; s++) {
        float *buf = pad_out(p, omp_get_thread_num());
        slfm_fft2r_inverse_data(&p->fft, p->view_spec + (size_t)s * p->spec_len, buf);
        float *dst = out + (size_t)p->slot_first_pos[s] * mplane;
        if (p->resize) {
            float *full = p->view_full + (size_t)s * plane;
            store_cropped(p, buf, full);
            slfm_resize_forward(&p->rp, full, 1, dst);
        } else {
            store_cropped(p, buf, dst);
        }
    }
    for (int i = 0; i < nviews; i++) {
        const int s = p->slot_of_view[views[i]];
        if (p->slot_first_pos[s] != i)
            memcpy(out + (size_t)i * mplane, out + (size_t)p->slot_first_pos[s] * mplane, sizeof(float) * mplane);
    }
    unmap_views(p, nslots, ncls);
    return 0;
}

int slfm_projector_backward(slfm_projector *p, const float *meas, const int *views, int nviews, float *volume_out)
{
    const size_t plane = (size_t)p->h * p->w, mplane = (size_t)p->mh * p->mw;
    if (nviews < 0)
        return slfm_fail("projector: negative view count %d", nviews);
    if (nviews == 0) {
        memset(volume_out, 0, sizeof(float) * plane * (size_t)p->an);
        return 0;
    }
    int nslots;
    const int ncls = map_views(p, views, nviews, &nslots);
    if (ncls < 0)
        return -1;
    /* Repeated views: A^T y1 + A^T y2 = A^T (y1 + y2). */
    for (int s = 0; s < nslots; s++)
        p->slot_meas[s] = meas + (size_t)p->slot_first_pos[s] * mplane;
    for (int i = 0; i < nviews; i++) {
        const int s = p->slot_of_view[views[i]];
        if (p->slot_count[s] == 1 || p->slot_first_pos[s] == i)
            continue;
        float *sum = p->view_meas + (size_t)s * mplane;
        if (p->slot_meas[s] != sum) {
            memcpy(sum, p->slot_meas[s], sizeof(float) * mplane);
            p->slot_meas[s] = sum;
        }
        const float *m = meas + (size_t)i * mplane;
        for (size_t k = 0; k < mplane; k++)
            sum[k] += m[k];
    }
    int finite = 1;
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads) reduction(& : finite)
    for (int s = 0; s < nslots; s++) {
        const float *img = p->slot_meas[s];
        if (p->resize) {
            float *full = p->view_full + (size_t)s * plane;
            slfm_resize_adjoint_plane(&p->rp, img, full, p->resize_rows + (size_t)omp_get_thread_num() * p->w);
            img = full;
        }
        float *buf = pad_in(p, omp_get_thread_num());
        finite &= load_padded(p, img, buf);
        slfm_fft2r_forward_data(&p->fft, buf, p->view_spec + (size_t)s * p->spec_len);
    }
    if (!finite) {
        unmap_views(p, nslots, ncls);
        return report_nonfinite(meas, nviews, mplane, "measurement of view position");
    }
#pragma omp parallel for schedule(static) num_threads(p->threads)
    for (int d = p->a0; d < p->a0 + p->an; d++)
        memset(p->depth_spec + (size_t)d * p->spec_len, 0, sizeof(fftwf_complex) * p->spec_len);
    /* Reverse order of the forward's items: what a forward call computed last is still in the ring. */
    int nitems = 0;
    for (int k = ncls - 1; k >= 0; k--)
        for (int d = p->a0 + p->an - 1; d >= p->a0; d--)
            p->items[nitems++] = (work_item){.cls = p->class_order[k], .depth = d};
    run_items(p, nitems, true);
#pragma omp parallel for schedule(dynamic, 1) num_threads(p->threads)
    for (int d = 0; d < p->an; d++) {
        float *buf = pad_out(p, omp_get_thread_num());
        slfm_fft2r_inverse_data(&p->fft, p->depth_spec + (size_t)(p->a0 + d) * p->spec_len, buf);
        store_cropped(p, buf, volume_out + (size_t)d * plane);
    }
    unmap_views(p, nslots, ncls);
    return 0;
}
