#include "recon/depth_decompose.h"

#include "recon/conv3d_bf16.h"
#include "recon/team_share.h"

#include <math.h>
#include <string.h>

/* One output row of one view: out[x] = w0 * (wx0 * r0[c] + wx1 * r0[c + 1]) + w1 * (...r1...), c = x0 + x + fx,
 * with absent rows (NULL) and columns outside [0, vw) reading 0. The interior, where both columns exist,
 * is a plain vector loop; only the few edge columns test bounds. */
static float tap(const float *r, int c, int vw) { return (r && c >= 0 && c < vw) ? r[c] : 0.0f; }

static void decompose_row(const float *r0, const float *r1, float wy0, float wy1, int vw, int x0, int n,
                          int fx, float wx0, float wx1, float *out)
{
    const int off = x0 + fx;
    int lo = -off, hi = vw - 1 - off; /* interior: 0 <= x + off and x + off + 1 <= vw - 1 */
    lo = lo < 0 ? 0 : lo > n ? n : lo;
    hi = hi < lo ? lo : hi > n ? n : hi;
    for (int x = 0; x < lo; x++)
        out[x] = wy0 * (wx0 * tap(r0, x + off, vw) + wx1 * tap(r0, x + off + 1, vw)) +
                 wy1 * (wx0 * tap(r1, x + off, vw) + wx1 * tap(r1, x + off + 1, vw));
    if (r0 && r1) {
        const float *a = r0 + off, *b = r1 + off;
        for (int x = lo; x < hi; x++)
            out[x] = wy0 * (wx0 * a[x] + wx1 * a[x + 1]) + wy1 * (wx0 * b[x] + wx1 * b[x + 1]);
    } else {
        const float *r = r0 ? r0 + off : r1 + off;
        const float wy = r0 ? wy0 : wy1;
        for (int x = lo; x < hi; x++)
            out[x] = wy * (wx0 * r[x] + wx1 * r[x + 1]);
    }
    for (int x = hi; x < n; x++)
        out[x] = wy0 * (wx0 * tap(r0, x + off, vw) + wx1 * tap(r0, x + off + 1, vw)) +
                 wy1 * (wx0 * tap(r1, x + off, vw) + wx1 * tap(r1, x + off + 1, vw));
}

static void view_plane(const float *view, int vh, int vw, float sy, float sx, int y0, int x0, int h, int w,
                       float *out, size_t pitch)
{
    /* Source coordinate of output (y, x): (y0 + y + sy, x0 + x + sx); its integer part moves with the
     * pixel, its fraction is the shift's. */
    const double fy_d = floor((double)sy), fx_d = floor((double)sx);
    const float ty = (float)((double)sy - fy_d), tx = (float)((double)sx - fx_d);
    const float wy0 = 1.0f - ty, wy1 = ty, wx0 = 1.0f - tx, wx1 = tx;
    /* Shifts beyond any image read only zeros; clamp before converting to int. */
    const double lim = 4.0 * ((double)vh + vw + h + w) + 8;
    const int fy = (int)fmax(-lim, fmin(lim, fy_d)), fx = (int)fmax(-lim, fmin(lim, fx_d));
    for (int y = 0; y < h; y++) {
        const int r0 = y0 + y + fy, r1 = r0 + 1;
        const float *p0 = (r0 >= 0 && r0 < vh) ? view + (size_t)r0 * vw : NULL;
        const float *p1 = (r1 >= 0 && r1 < vh) ? view + (size_t)r1 * vw : NULL;
        float *o = out + (size_t)y * pitch;
        if (!p0 && !p1) {
            memset(o, 0, sizeof(float) * (size_t)w);
            continue;
        }
        decompose_row(p0, p1, wy0, wy1, vw, x0, w, fx, wx0, wx1, o);
    }
}

void slfm_depth_decompose_plane(const float *views, int nviews, int vh, int vw, const float *shift,
                                int ndepths, int d, int y0, int x0, const slfm_plane_geom *g, float *out)
{
#pragma omp parallel
    slfm_depth_decompose_plane_team(views, nviews, vh, vw, shift, ndepths, d, y0, x0, g, out);
}

void slfm_depth_decompose_plane_team(const float *views, int nviews, int vh, int vw, const float *shift,
                                     int ndepths, int d, int y0, int x0, const slfm_plane_geom *g, float *out)
{
#pragma omp for schedule(static)
    for (int a = 0; a < nviews; a++) {
        const float *s = shift + ((size_t)a * ndepths + d) * 2;
        view_plane(views + (size_t)a * vh * vw, vh, vw, s[0], s[1], y0, x0, g->h, g->w,
                   out + (size_t)a * g->cstride + g->origin, (size_t)g->wp);
    }
}

void slfm_depth_decompose_plane_share(const float *views, int nviews, int vh, int vw, const float *shift,
                                      int ndepths, int d, int y0, int x0, const slfm_plane_geom *g, float *out,
                                      uint32_t *pairs)
{
    const size_t cs = g->cstride;
    long p0, p1;
    slfm_team_share((nviews + 1) / 2, &p0, &p1);
    const slfm_bf16_pairs_fn round_pairs = pairs ? slfm_bf16_pairs_kernel() : NULL;
    for (long p = p0; p < p1; p++) {
        for (int a = (int)(2 * p); a < nviews && a <= 2 * p + 1; a++) {
            const float *s = shift + ((size_t)a * ndepths + d) * 2;
            view_plane(views + (size_t)a * vh * vw, vh, vw, s[0], s[1], y0, x0, g->h, g->w,
                       out + (size_t)a * cs + g->origin, (size_t)g->wp);
        }
        if (pairs)
            round_pairs(out + (size_t)(2 * p) * cs, 2 * p + 1 < nviews ? out + (size_t)(2 * p + 1) * cs : NULL,
                        pairs + (size_t)p * cs, cs);
    }
}

void slfm_depth_decompose(const float *views, int nviews, int vh, int vw, const float *shift, int ndepths,
                          float *out)
{
#pragma omp parallel for collapse(2) schedule(static)
    for (int a = 0; a < nviews; a++)
        for (int d = 0; d < ndepths; d++) {
            const float *s = shift + ((size_t)a * ndepths + d) * 2;
            view_plane(views + (size_t)a * vh * vw, vh, vw, s[0], s[1], 0, 0, vh, vw,
                       out + ((size_t)a * ndepths + d) * vh * vw, (size_t)vw);
        }
}
