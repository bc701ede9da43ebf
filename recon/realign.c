#include "recon/realign.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

void slfm_scan_default_order(int scan, int *order)
{
    /* Inward spiral from the bottom-left phase: right, up, left, down, turning when the next phase is
     * outside the scan or already taken. For N = 3 it is the reference's [6,7,8,5,2,1,0,3,4]. */
    static const int dir[4][2] = {{0, 1}, {-1, 0}, {0, -1}, {1, 0}};
    bool taken[SLFM_SCAN_PHASES_MAX] = {false};
    int i = scan - 1, j = 0, d = 0;
    for (int t = 0; t < scan * scan; t++) {
        order[t] = i * scan + j;
        taken[order[t]] = true;
        for (int turns = 0; turns < 4 && t + 1 < scan * scan; turns++) {
            int ni = i + dir[d][0], nj = j + dir[d][1];
            if (ni >= 0 && ni < scan && nj >= 0 && nj < scan && !taken[ni * scan + nj]) {
                i = ni;
                j = nj;
                break;
            }
            d = (d + 1) % 4;
        }
    }
}

int slfm_scan_order_validate(int scan, const int *order)
{
    if (scan < 1 || scan > SLFM_SCAN_MAX)
        return slfm_fail("scan order: scan %d must be in [1, %d]", scan, SLFM_SCAN_MAX);
    bool seen[SLFM_SCAN_PHASES_MAX] = {false};
    for (int t = 0; t < scan * scan; t++) {
        if (order[t] < 0 || order[t] >= scan * scan)
            return slfm_fail("scan order: entry %d is %d, not a phase in [0, %d)", t, order[t], scan * scan);
        if (seen[order[t]])
            return slfm_fail("scan order: phase %d appears twice", order[t]);
        seen[order[t]] = true;
    }
    return 0;
}

void slfm_scan_phase_offset(int scan, int phase, double *dy, double *dx)
{
    const double centre = (scan - 1) / 2.0;
    *dy = phase / scan - centre;
    *dx = phase % scan - centre;
}

int slfm_realign_config_default(const slfm_optics *o, int frame_h, int frame_w, slfm_realign_config *c)
{
    memset(c, 0, sizeof *c);
    c->nnum = o->nnum;
    c->scan = o->scan;
    if (c->scan < 1 || c->scan > SLFM_SCAN_MAX)
        return slfm_fail("realign: scan %d must be in [1, %d]", c->scan, SLFM_SCAN_MAX);
    slfm_scan_default_order(c->scan, c->order);
    return slfm_lenslet_grid_integer(c->nnum, frame_h, frame_w, &c->grid);
}

int slfm_realign_config_validate(const slfm_realign_config *c, int frame_h, int frame_w)
{
    if (c->nnum < 1 || c->nnum % 2 == 0 || c->nnum > 63)
        return slfm_fail("realign: nnum %d must be odd and in [1, 63]", c->nnum);
    if (slfm_scan_order_validate(c->scan, c->order) != 0)
        return -1;
    return slfm_lenslet_grid_validate(&c->grid, c->nnum, frame_h, frame_w);
}

/* Scatters one phase of a lenslet image (mosaic rows of `stride` floats) into the views. Loop order keeps
 * the writes sequential (stride scan) along a view row and the reads within one cached source row. */
static void scatter_phase(int nnum, int scan, int rows, int cols, const float *src, size_t stride, int phase,
                          float *views)
{
    const int vh = scan * rows, vw = scan * cols, pi = phase / scan, pj = phase % scan;
    const size_t page = (size_t)vh * vw;
#pragma omp parallel for schedule(static)
    for (int P = 0; P < rows * nnum; P++) {
        const int p = P / nnum, U = P % nnum;
        const float *row = src + (size_t)P * stride;
        for (int V = 0; V < nnum; V++) {
            float *dst = views + (size_t)(U * nnum + V) * page + (size_t)(scan * p + pi) * vw + pj;
            const float *s = row + V;
            for (int q = 0; q < cols; q++)
                dst[(size_t)scan * q] = s[(size_t)q * nnum];
        }
    }
}

static void gather_phase(int nnum, int scan, int rows, int cols, const float *views, int phase, float *mosaic)
{
    const int vh = scan * rows, vw = scan * cols, mw = cols * nnum, pi = phase / scan, pj = phase % scan;
    const size_t page = (size_t)vh * vw;
#pragma omp parallel for schedule(static)
    for (int P = 0; P < rows * nnum; P++) {
        const int p = P / nnum, U = P % nnum;
        float *row = mosaic + (size_t)P * mw;
        for (int V = 0; V < nnum; V++) {
            const float *src = views + (size_t)(U * nnum + V) * page + (size_t)(scan * p + pi) * vw + pj;
            float *d = row + V;
            for (int q = 0; q < cols; q++)
                d[(size_t)q * nnum] = src[(size_t)scan * q];
        }
    }
}

void slfm_realign_mosaic_phase(int nnum, int scan, int rows, int cols, const float *mosaic, int phase,
                               float *views)
{
    scatter_phase(nnum, scan, rows, cols, mosaic, (size_t)cols * nnum, phase, views);
}

void slfm_unrealign_mosaic_phase(int nnum, int scan, int rows, int cols, const float *views, int phase,
                                 float *mosaic)
{
    gather_phase(nnum, scan, rows, cols, views, phase, mosaic);
}

/* Realigns one frame's phase: straight from the frame on an integer grid, through the mosaic otherwise. */
static void realign_frame_phase(const slfm_realign_config *c, const float *frame, int frame_w, float *mosaic,
                                int frame_h, int phase, float *views)
{
    const slfm_lenslet_grid *g = &c->grid;
    if (slfm_lenslet_grid_is_integer(g, c->nnum)) {
        const long y0 = lround(g->offset_y) - c->nnum / 2, x0 = lround(g->offset_x) - c->nnum / 2;
        scatter_phase(c->nnum, c->scan, g->rows, g->cols, frame + (size_t)y0 * frame_w + x0, (size_t)frame_w, phase,
                      views);
        return;
    }
    slfm_lenslet_rectify(g, c->nnum, frame, frame_h, frame_w, mosaic);
    scatter_phase(c->nnum, c->scan, g->rows, g->cols, mosaic, (size_t)g->cols * c->nnum, phase, views);
}

static size_t mosaic_len(const slfm_realign_config *c)
{
    return (size_t)c->grid.rows * c->nnum * c->grid.cols * c->nnum;
}

int slfm_realign_frames(const slfm_realign_config *c, const float *frames, int frame_h, int frame_w, float *views)
{
    float *mosaic = malloc(sizeof(float) * mosaic_len(c));
    if (!mosaic)
        return slfm_fail("realign: out of memory for a %dx%d lenslet mosaic", c->grid.rows, c->grid.cols);
    const size_t frame_len = (size_t)frame_h * frame_w;
    for (int t = 0; t < c->scan * c->scan; t++)
        realign_frame_phase(c, frames + t * frame_len, frame_w, mosaic, frame_h, c->order[t], views);
    free(mosaic);
    return 0;
}

int slfm_unrealign_frames(const slfm_realign_config *c, const float *views, float *frames, int frame_h,
                          int frame_w)
{
    float *mosaic = malloc(sizeof(float) * mosaic_len(c));
    if (!mosaic)
        return slfm_fail("realign: out of memory for a %dx%d lenslet mosaic", c->grid.rows, c->grid.cols);
    const size_t frame_len = (size_t)frame_h * frame_w;
    for (int t = 0; t < c->scan * c->scan; t++) {
        slfm_unrealign_mosaic_phase(c->nnum, c->scan, c->grid.rows, c->grid.cols, views, c->order[t], mosaic);
        slfm_lenslet_render(&c->grid, c->nnum, mosaic, frames + t * frame_len, frame_h, frame_w);
    }
    free(mosaic);
    return 0;
}

struct slfm_realigner {
    slfm_realign_config config;
    int frame_h, frame_w;
    float *mosaic;
    float *views;
    bool seen[SLFM_SCAN_PHASES_MAX];
    int nseen;
};

int slfm_realigner_create(const slfm_realign_config *c, int frame_h, int frame_w, slfm_realigner **out)
{
    *out = NULL;
    if (slfm_realign_config_validate(c, frame_h, frame_w) != 0)
        return -1;
    slfm_realigner *r = calloc(1, sizeof *r);
    if (!r)
        return slfm_fail("realign: out of memory");
    r->config = *c;
    r->frame_h = frame_h;
    r->frame_w = frame_w;
    r->mosaic = malloc(sizeof(float) * mosaic_len(c));
    r->views = calloc(slfm_realign_views_len(c), sizeof(float));
    if (!r->mosaic || !r->views) {
        slfm_realigner_free(r);
        return slfm_fail("realign: out of memory for a %zu-float light field", slfm_realign_views_len(c));
    }
    *out = r;
    return 0;
}

void slfm_realigner_free(slfm_realigner *r)
{
    if (!r)
        return;
    free(r->mosaic);
    free(r->views);
    free(r);
}

int slfm_realigner_push_phase(slfm_realigner *r, const float *frame, int phase)
{
    const slfm_realign_config *c = &r->config;
    if (phase < 0 || phase >= c->scan * c->scan)
        return slfm_fail("realign: phase %d is not in [0, %d)", phase, c->scan * c->scan);
    realign_frame_phase(c, frame, r->frame_w, r->mosaic, r->frame_h, phase, r->views);
    if (!r->seen[phase]) {
        r->seen[phase] = true;
        r->nseen++;
    }
    return 0;
}

int slfm_realigner_push(slfm_realigner *r, const float *frame, int t)
{
    if (t < 0)
        return slfm_fail("realign: frame time %d must be >= 0", t);
    const int n = r->config.scan * r->config.scan;
    return slfm_realigner_push_phase(r, frame, r->config.order[t % n]);
}

bool slfm_realigner_complete(const slfm_realigner *r) { return r->nseen == r->config.scan * r->config.scan; }

const float *slfm_realigner_views(const slfm_realigner *r) { return r->views; }

void slfm_realigner_reset(slfm_realigner *r)
{
    memset(r->seen, 0, sizeof r->seen);
    r->nseen = 0;
}
