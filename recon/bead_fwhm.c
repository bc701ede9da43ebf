/* Bead FWHM: isolated bright maxima, 1D Gaussian + offset fits along x, y and z by Levenberg-Marquardt. */
#include "recon/metrics.h"

#include "recon/array_util.h"
#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define FWHM_PER_SIGMA 2.3548200450309493 /* 2 sqrt(2 ln 2) */

enum { NMS_RADIUS = 2 };

/* ---- 1D Gaussian fit ---- */

static double gauss_cost(const double *y, int n, int center, const double p[4])
{
    double c = 0;
    for (int i = 0; i < n; i++) {
        double t = i - center - p[1];
        double r = p[3] + p[0] * exp(-t * t / (2 * p[2] * p[2])) - y[i];
        c += r * r;
    }
    return c;
}

/* Solves the 4x4 system a x = b in place (Gaussian elimination, partial pivoting). */
static int solve4(double a[4][4], double b[4], double x[4])
{
    for (int c = 0; c < 4; c++) {
        int piv = c;
        for (int r = c + 1; r < 4; r++)
            if (fabs(a[r][c]) > fabs(a[piv][c]))
                piv = r;
        if (!(fabs(a[piv][c]) > 0))
            return -1;
        if (piv != c) {
            for (int k = 0; k < 4; k++) {
                double t = a[c][k];
                a[c][k] = a[piv][k];
                a[piv][k] = t;
            }
            double t = b[c];
            b[c] = b[piv];
            b[piv] = t;
        }
        for (int r = c + 1; r < 4; r++) {
            double f = a[r][c] / a[c][c];
            for (int k = c; k < 4; k++)
                a[r][k] -= f * a[c][k];
            b[r] -= f * b[c];
        }
    }
    for (int r = 3; r >= 0; r--) {
        double s = b[r];
        for (int k = r + 1; k < 4; k++)
            s -= a[r][k] * x[k];
        x[r] = s / a[r][r];
    }
    for (int r = 0; r < 4; r++)
        if (!isfinite(x[r]))
            return -1;
    return 0;
}

static void initial_guess(const double *y, int n, int center, double p[4])
{
    double left = n >= 2 ? 0.5 * (y[0] + y[1]) : y[0];
    double right = n >= 2 ? 0.5 * (y[n - 1] + y[n - 2]) : y[n - 1];
    double b = left < right ? left : right;
    double a = y[center] - b;
    double half = b + 0.5 * a;
    /* Half-maximum crossings either side of the centre, linearly interpolated. */
    double lo = 0, hi = n - 1;
    for (int i = center; i > 0; i--)
        if (y[i - 1] < half) {
            lo = (i - 1) + (half - y[i - 1]) / (y[i] - y[i - 1]);
            break;
        }
    for (int i = center; i < n - 1; i++)
        if (y[i + 1] < half) {
            hi = i + (y[i] - half) / (y[i] - y[i + 1]);
            break;
        }
    double s = (hi - lo) / FWHM_PER_SIGMA;
    if (!(s >= 0.5))
        s = 0.5;
    if (s > 0.25 * n)
        s = 0.25 * n;
    p[0] = a;
    p[1] = 0;
    p[2] = s;
    p[3] = b;
}

int slfm_gauss1d_fit(const double *y, int n, int center, double p[4])
{
    if (n < 5 || center < 0 || center >= n)
        return slfm_fail("gaussian fit: %d samples with centre %d (need >= 5)", n, center);
    for (int i = 0; i < n; i++)
        if (!isfinite(y[i]))
            return slfm_fail("gaussian fit: non-finite sample %d", i);
    if (!(p[2] > 0))
        initial_guess(y, n, center, p);
    if (!(p[0] > 0))
        return slfm_fail("gaussian fit: no peak above the background");
    double cost = gauss_cost(y, n, center, p);
    double lambda = 1e-3;
    for (int iter = 0; iter < 200; iter++) {
        double jtj[4][4] = {{0}}, jtr[4] = {0};
        for (int i = 0; i < n; i++) {
            double t = i - center - p[1];
            double s2 = p[2] * p[2];
            double e = exp(-t * t / (2 * s2));
            double r = p[3] + p[0] * e - y[i];
            double j[4] = {e, p[0] * e * t / s2, p[0] * e * t * t / (s2 * p[2]), 1.0};
            for (int a = 0; a < 4; a++) {
                jtr[a] += j[a] * r;
                for (int b = 0; b < 4; b++)
                    jtj[a][b] += j[a] * j[b];
            }
        }
        /* Marquardt's damping scales with the diagonal: invariant to the intensity scale. */
        for (;;) {
            double m[4][4], rhs[4], step[4], trial[4];
            for (int a = 0; a < 4; a++) {
                for (int b = 0; b < 4; b++)
                    m[a][b] = jtj[a][b];
                m[a][a] += lambda * (jtj[a][a] > 0 ? jtj[a][a] : 1e-30);
                rhs[a] = -jtr[a];
            }
            bool ok = solve4(m, rhs, step) == 0;
            if (ok) {
                for (int a = 0; a < 4; a++)
                    trial[a] = p[a] + step[a];
                ok = trial[2] > 0 && trial[2] < 10.0 * n;
            }
            double tc = ok ? gauss_cost(y, n, center, trial) : INFINITY;
            if (ok && tc <= cost) {
                double rel = (cost - tc) / (cost > 0 ? cost : 1);
                memcpy(p, trial, sizeof trial);
                double old = cost;
                cost = tc;
                lambda = lambda * 0.1 > 1e-12 ? lambda * 0.1 : 1e-12;
                if (rel < 1e-12 || old == 0)
                    goto done;
                break;
            }
            lambda *= 10;
            if (lambda > 1e12)
                goto done; /* no step lowers the cost: a minimum */
        }
    }
    return slfm_fail("gaussian fit: no convergence in 200 iterations");
done:
    if (!isfinite(p[0]) || !isfinite(p[1]) || !isfinite(p[2]) || !isfinite(p[3]))
        return slfm_fail("gaussian fit: diverged");
    return 0;
}

/* ---- bead detection ---- */

typedef struct {
    int x, y, z;
    float v;
    size_t index;
} candidate;

static int by_brightness(const void *a, const void *b)
{
    const candidate *p = a, *q = b;
    if (p->v != q->v)
        return p->v > q->v ? -1 : 1;
    return p->index < q->index ? -1 : p->index > q->index;
}

static int by_double(const void *a, const void *b)
{
    double p = *(const double *)a, q = *(const double *)b;
    return (p > q) - (p < q);
}

static double median(double *v, int n)
{
    if (n == 0)
        return 0;
    qsort(v, (size_t)n, sizeof *v, by_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* Is (x, y, z) the maximum of its +-NMS_RADIUS box? Ties go to the first voxel in memory order. */
static bool is_box_maximum(const float *vol, int D, int H, int W, int x, int y, int z)
{
    const size_t idx = ((size_t)z * H + y) * W + x;
    const float v = vol[idx];
    for (int zz = z - NMS_RADIUS; zz <= z + NMS_RADIUS; zz++) {
        if (zz < 0 || zz >= D)
            continue;
        for (int yy = y - NMS_RADIUS; yy <= y + NMS_RADIUS; yy++) {
            if (yy < 0 || yy >= H)
                continue;
            for (int xx = x - NMS_RADIUS; xx <= x + NMS_RADIUS; xx++) {
                if (xx < 0 || xx >= W)
                    continue;
                size_t j = ((size_t)zz * H + yy) * W + xx;
                if (vol[j] > v || (vol[j] == v && j < idx))
                    return false;
            }
        }
    }
    return true;
}

static int find_candidates(const float *vol, int D, int H, int W, float threshold, candidate **out, int *count)
{
    /* Per-plane lists, concatenated in plane order: deterministic for any thread count. */
    candidate **lists = calloc((size_t)D, sizeof *lists);
    int *counts = calloc((size_t)D, sizeof *counts);
    int failed = 0;
    if (!lists || !counts) {
        free(lists);
        free(counts);
        return slfm_fail("bead fwhm: out of memory");
    }
#pragma omp parallel for schedule(dynamic, 1) reduction(| : failed)
    for (int z = 0; z < D; z++) {
        int cap = 0;
        for (int y = 0; y < H; y++)
            for (int x = 0; x < W; x++) {
                size_t idx = ((size_t)z * H + y) * W + x;
                if (!(vol[idx] > threshold) || !is_box_maximum(vol, D, H, W, x, y, z))
                    continue;
                if (counts[z] == cap) {
                    cap = cap ? 2 * cap : 16;
                    candidate *grown = realloc(lists[z], (size_t)cap * sizeof *grown);
                    if (!grown) {
                        failed = 1;
                        goto next_plane;
                    }
                    lists[z] = grown;
                }
                lists[z][counts[z]++] = (candidate){x, y, z, vol[idx], idx};
            }
    next_plane:;
    }
    size_t total = 0;
    for (int z = 0; z < D; z++)
        total += (size_t)counts[z];
    candidate *all = failed ? NULL : malloc((total ? total : 1) * sizeof *all);
    if (all) {
        size_t k = 0;
        for (int z = 0; z < D; z++) {
            if (counts[z])
                memcpy(all + k, lists[z], (size_t)counts[z] * sizeof *all);
            k += (size_t)counts[z];
        }
    }
    for (int z = 0; z < D; z++)
        free(lists[z]);
    free(lists);
    free(counts);
    if (!all)
        return slfm_fail("bead fwhm: out of memory for the candidate list");
    if (total > (size_t)1 << 30) {
        free(all);
        return slfm_fail("bead fwhm: %zu candidates: raise the threshold", total);
    }
    qsort(all, total, sizeof *all, by_brightness);
    *out = all;
    *count = (int)total;
    return 0;
}

/* Candidates binned in a coarse grid (counting sort by cell), so that the neighbour queries cost the
 * candidates near a bead rather than all of them. */
typedef struct {
    int cell[3], n[3];      /* cell size and cell count per axis (x, y, z) */
    int *start;             /* [cells + 1] offsets into order */
    int *order;             /* candidate indices grouped by cell */
} cand_grid;

static int coord(const candidate *c, int axis) { return axis == 0 ? c->x : axis == 1 ? c->y : c->z; }

static size_t cell_of(const cand_grid *g, const candidate *c)
{
    return ((size_t)(c->z / g->cell[2]) * g->n[1] + (size_t)(c->y / g->cell[1])) * g->n[0] +
           (size_t)(c->x / g->cell[0]);
}

static int grid_build(cand_grid *g, const candidate *cand, int ncand, const int dims[3], const int cell[3])
{
    size_t cells = 1;
    for (int a = 0; a < 3; a++) {
        g->cell[a] = cell[a] > 0 ? cell[a] : 1;
        g->n[a] = (dims[a] + g->cell[a] - 1) / g->cell[a];
        cells *= (size_t)g->n[a];
    }
    g->start = calloc(cells + 1, sizeof *g->start);
    g->order = malloc(sizeof *g->order * (size_t)(ncand ? ncand : 1));
    if (!g->start || !g->order) {
        free(g->start);
        free(g->order);
        return slfm_fail("bead fwhm: out of memory for the candidate grid");
    }
    for (int k = 0; k < ncand; k++)
        g->start[cell_of(g, &cand[k]) + 1]++;
    for (size_t c = 0; c < cells; c++)
        g->start[c + 1] += g->start[c];
    int *fill = malloc(sizeof *fill * cells);
    if (!fill) {
        free(g->start);
        free(g->order);
        return slfm_fail("bead fwhm: out of memory for the candidate grid");
    }
    for (size_t c = 0; c < cells; c++)
        fill[c] = g->start[c];
    for (int k = 0; k < ncand; k++)
        g->order[fill[cell_of(g, &cand[k])]++] = k;
    free(fill);
    return 0;
}

static void grid_free(cand_grid *g)
{
    free(g->start);
    free(g->order);
}

typedef struct {
    const float *vol;
    int dims[3];            /* x, y, z sizes */
    const candidate *cand;
    int ncand;
    int max_half;
    cand_grid grid;
} bead_ctx;

/* Calls visit(ctx, k, arg) for every candidate k != self whose position p satisfies
 * |p_a - c_a| <= reach[a] on every axis; stops early when visit returns true. */
static void for_each_near(const bead_ctx *ctx, int self, const int reach[3],
                          bool (*visit)(const bead_ctx *, int, int, void *), void *arg)
{
    const candidate *c = &ctx->cand[self];
    const cand_grid *g = &ctx->grid;
    int lo[3], hi[3];
    for (int a = 0; a < 3; a++) {
        int p = coord(c, a);
        lo[a] = (p - reach[a] < 0 ? 0 : p - reach[a]) / g->cell[a];
        int top = p + reach[a] > ctx->dims[a] - 1 ? ctx->dims[a] - 1 : p + reach[a];
        hi[a] = top / g->cell[a];
    }
    for (int cz = lo[2]; cz <= hi[2]; cz++)
        for (int cy = lo[1]; cy <= hi[1]; cy++)
            for (int cx = lo[0]; cx <= hi[0]; cx++) {
                size_t cell = ((size_t)cz * g->n[1] + cy) * g->n[0] + cx;
                for (int i = g->start[cell]; i < g->start[cell + 1]; i++) {
                    int k = g->order[i];
                    if (k == self)
                        continue;
                    bool inside = true;
                    for (int a = 0; a < 3; a++)
                        if (abs(coord(&ctx->cand[k], a) - coord(c, a)) > reach[a])
                            inside = false;
                    if (inside && visit(ctx, self, k, arg))
                        return;
                }
            }
}

static bool found_one(const bead_ctx *ctx, int self, int k, void *arg)
{
    (void)ctx, (void)self, (void)k;
    *(bool *)arg = true;
    return true;
}

typedef struct {
    int axis, best;
} line_query;

static bool nearer_on_line(const bead_ctx *ctx, int self, int k, void *arg)
{
    line_query *q = arg;
    int d = abs(coord(&ctx->cand[k], q->axis) - coord(&ctx->cand[self], q->axis));
    if (d < q->best)
        q->best = d;
    return false;
}

/* Distance along `axis` to the nearest other candidate within NMS_RADIUS of the profile line (looking
 * as far as 2 max_half: farther ones never limit the window). */
static int nearest_on_line(const bead_ctx *ctx, int self, int axis)
{
    int reach[3] = {NMS_RADIUS, NMS_RADIUS, NMS_RADIUS};
    reach[axis] = 2 * ctx->max_half;
    line_query q = {axis, 1 << 30};
    for_each_near(ctx, self, reach, nearer_on_line, &q);
    return q.best;
}

/* Fits the profile through candidate `self` along `axis` with half-window h (grown once if the bead is
 * wide). Returns the fitted sigma in voxels and the centre offset, or a rejection reason. */
static const char *fit_axis(const bead_ctx *ctx, int self, int axis, int h, double *sigma, double *mu,
                            double *scratch)
{
    const candidate *c = &ctx->cand[self];
    const int pos = coord(c, axis), n_axis = ctx->dims[axis];
    const size_t stride = axis == 0 ? 1 : axis == 1 ? (size_t)ctx->dims[0] : (size_t)ctx->dims[0] * ctx->dims[1];
    const size_t base = c->index - (size_t)pos * stride;
    for (int attempt = 0; attempt < 2; attempt++) {
        for (int i = -h; i <= h; i++)
            scratch[i + h] = ctx->vol[base + (size_t)(pos + i) * stride];
        double p[4] = {0, 0, 0, 0};
        if (slfm_gauss1d_fit(scratch, 2 * h + 1, h, p) != 0)
            return "fit did not converge";
        if (!(p[0] > 0))
            return "fit amplitude not positive";
        if (fabs(p[1]) > 1.5)
            return "fit centre more than 1.5 voxels from the peak";
        double s = fabs(p[2]);
        if (attempt == 0 && 3.5 * s > h) {
            int grown = (int)ceil(3.5 * s);
            int room = pos < n_axis - 1 - pos ? pos : n_axis - 1 - pos;
            int neighbour = nearest_on_line(ctx, self, axis) / 2;
            if (grown > ctx->max_half)
                grown = ctx->max_half;
            if (grown > room)
                grown = room;
            if (grown > neighbour)
                grown = neighbour;
            if (grown > h) {
                h = grown;
                continue;
            }
        }
        if (s < 0.3)
            return "narrower than 0.3 voxels (a hot pixel?)";
        if (s > h / 2.5)
            return "wider than the profile window allows";
        *sigma = s;
        *mu = p[1];
        return NULL;
    }
    return "fit failed";
}

int slfm_bead_fwhm(const float *volume, int depth, int height, int width, const slfm_bead_options *opt,
                   slfm_bead_result *out)
{
    memset(out, 0, sizeof *out);
    if (depth < 1 || height < 1 || width < 1)
        return slfm_fail("bead fwhm: empty volume %dx%dx%d", depth, height, width);
    for (int a = 0; a < 3; a++)
        if (!(opt->voxel_um[a] > 0) || !isfinite(opt->voxel_um[a]))
            return slfm_fail("bead fwhm: voxel size %c = %g µm: must be positive", "xyz"[a], opt->voxel_um[a]);
    if (opt->threshold < 0 || !isfinite(opt->threshold) || opt->threshold_rel < 0 || opt->threshold_rel >= 1)
        return slfm_fail("bead fwhm: threshold %g / relative threshold %g out of range", opt->threshold,
                         opt->threshold_rel);
    if (slfm_metrics_check_finite(volume, depth, height, width, "volume") != 0)
        return -1;
    int hxy = opt->half_window_xy > 0 ? opt->half_window_xy : 8;
    int hz = opt->half_window_z > 0 ? opt->half_window_z : 8;
    int hmax = opt->max_half_window > 0 ? opt->max_half_window : 24;
    int max_beads = opt->max_beads > 0 ? opt->max_beads : 2000;
    if (hz > (depth - 1) / 2)
        hz = (depth - 1) / 2;
    const bool axial = hz >= 3; /* thinner volumes get lateral fits only */
    if (hxy < 3 || hmax < hxy || hmax < hz)
        return slfm_fail("bead fwhm: half-windows %d (lateral), %d (axial), max %d: need 3 <= half-window <= max",
                         hxy, hz, hmax);

    const size_t n = (size_t)depth * height * width;
    float lo, hi, med;
    slfm_minmax(volume, n, &lo, &hi);
    if (slfm_quantile(volume, n, 0.5, &med) != 0)
        return -1;
    double rel = opt->threshold_rel > 0 ? opt->threshold_rel : 0.3;
    double threshold = opt->threshold > 0 ? opt->threshold : med + rel * ((double)hi - med);
    out->threshold = threshold;
    if (!(hi > threshold))
        return 0; /* nothing above the threshold (a constant volume): no beads */

    candidate *cand = NULL;
    int ncand = 0;
    if (find_candidates(volume, depth, height, width, (float)threshold, &cand, &ncand) != 0)
        return -1;
    out->candidates = ncand;
    int nexam = ncand < max_beads ? ncand : max_beads;
    out->beads = calloc((size_t)(nexam ? nexam : 1), sizeof *out->beads);
    double *fw[3];
    for (int a = 0; a < 3; a++)
        fw[a] = malloc(sizeof(double) * (size_t)(nexam ? nexam : 1));
    double *pooled = malloc(sizeof(double) * (size_t)(2 * nexam + 1));
    if (!out->beads || !fw[0] || !fw[1] || !fw[2] || !pooled) {
        free(cand);
        for (int a = 0; a < 3; a++)
            free(fw[a]);
        free(pooled);
        slfm_bead_result_free(out);
        return slfm_fail("bead fwhm: out of memory");
    }
    out->nbeads = nexam;
    bead_ctx ctx = {.vol = volume, .dims = {width, height, depth}, .cand = cand, .ncand = ncand, .max_half = hmax};
    const int half[3] = {hxy, hxy, axial ? hz : 0};
    const int iso[3] = {2 * hxy, 2 * hxy, axial ? 2 * hz : NMS_RADIUS};
    const int cell[3] = {iso[0] + 1, iso[1] + 1, iso[2] + 1};
    if (grid_build(&ctx.grid, cand, ncand, ctx.dims, cell) != 0) {
        free(cand);
        for (int a = 0; a < 3; a++)
            free(fw[a]);
        free(pooled);
        slfm_bead_result_free(out);
        return -1;
    }

#pragma omp parallel
    {
        double *scratch = malloc(sizeof(double) * (size_t)(2 * hmax + 1));
#pragma omp for schedule(dynamic, 4)
        for (int b = 0; b < nexam; b++) {
            const candidate *c = &cand[b];
            slfm_bead *bead = &out->beads[b];
            bead->x = c->x, bead->y = c->y, bead->z = c->z, bead->peak = c->v;
            const char *why = NULL;
            if (!scratch)
                why = "out of memory";
            for (int a = 0; a < 3 && !why; a++) {
                if (half[a] == 0)
                    continue;
                int p = coord(c, a);
                if (p < half[a] || p > ctx.dims[a] - 1 - half[a])
                    why = "too close to the border";
            }
            if (!why) {
                bool near = false;
                for_each_near(&ctx, b, iso, found_one, &near);
                if (near)
                    why = "another bead nearby";
            }
            for (int a = 0; a < 3 && !why; a++) {
                if (half[a] == 0)
                    continue;
                double s, mu;
                why = fit_axis(&ctx, b, a, half[a], &s, &mu, scratch);
                if (!why) {
                    bead->fwhm_um[a] = FWHM_PER_SIGMA * s * opt->voxel_um[a];
                    bead->center[a] = coord(c, a) + mu;
                }
            }
            if (!axial && !why)
                bead->center[2] = c->z;
            bead->used = why == NULL;
            bead->rejected = why;
        }
        free(scratch);
    }
    int used = 0;
    for (int b = 0; b < nexam; b++) {
        if (!out->beads[b].used)
            continue;
        for (int a = 0; a < 3; a++)
            fw[a][used] = out->beads[b].fwhm_um[a];
        pooled[2 * used] = fw[0][used];
        pooled[2 * used + 1] = fw[1][used];
        used++;
    }
    out->beads_used = used;
    out->fwhm_lateral_um = median(pooled, 2 * used);
    out->fwhm_x_um = median(fw[0], used);
    out->fwhm_y_um = median(fw[1], used);
    out->fwhm_z_um = axial ? median(fw[2], used) : 0;
    out->fwhm_axial_um = out->fwhm_z_um;
    grid_free(&ctx.grid);
    free(cand);
    for (int a = 0; a < 3; a++)
        free(fw[a]);
    free(pooled);
    return 0;
}

void slfm_bead_result_free(slfm_bead_result *r)
{
    free(r->beads);
    r->beads = NULL;
    r->nbeads = 0;
}
