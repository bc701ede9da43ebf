#include "recon/lenslet_grid.h"

#include "recon/error.h"
#include "recon/json_util.h"

#include <math.h>
#include <string.h>

static const double max_rotation_rad = 10.0 * M_PI / 180.0;

int slfm_lenslet_grid_integer(int nnum, int frame_h, int frame_w, slfm_lenslet_grid *g)
{
    if (nnum < 1 || nnum % 2 == 0)
        return slfm_fail("lenslet grid: nnum %d must be odd and positive", nnum);
    memset(g, 0, sizeof *g);
    g->offset_y = g->offset_x = nnum / 2;
    g->pitch = nnum;
    g->rows = frame_h / nnum;
    g->cols = frame_w / nnum;
    if (g->rows < 1 || g->cols < 1)
        return slfm_fail("lenslet grid: a %dx%d frame holds no whole %dx%d lenslet", frame_h, frame_w, nnum, nnum);
    return 0;
}

bool slfm_lenslet_grid_is_integer(const slfm_lenslet_grid *g, int nnum)
{
    return fabs(g->pitch - nnum) < 1e-9 && fabs(g->rotation) < 1e-12 &&
           fabs(g->offset_y - nearbyint(g->offset_y)) < 1e-9 && fabs(g->offset_x - nearbyint(g->offset_x)) < 1e-9;
}

void slfm_lenslet_grid_to_sensor(const slfm_lenslet_grid *g, double a, double b, double *y, double *x)
{
    const double c = cos(g->rotation), s = sin(g->rotation);
    *y = g->offset_y + g->pitch * (a * c + b * s);
    *x = g->offset_x + g->pitch * (-a * s + b * c);
}

void slfm_lenslet_grid_to_lattice(const slfm_lenslet_grid *g, double y, double x, double *a, double *b)
{
    const double c = cos(g->rotation), s = sin(g->rotation);
    const double dy = (y - g->offset_y) / g->pitch, dx = (x - g->offset_x) / g->pitch;
    *a = dy * c - dx * s;
    *b = dy * s + dx * c;
}

/* How far lenslet (p, q)'s footprint leaves the frame: bit 1 above/below, bit 2 left/right. */
static int footprint_violation(const slfm_lenslet_grid *g, int nnum, int frame_h, int frame_w, int p, int q)
{
    /* Samples up to half a pixel outside the frame are allowed (clamped to the edge pixel). */
    const double half = (double)(nnum / 2) / nnum, eps = 0.5;
    int bad = 0;
    for (int cy = -1; cy <= 1; cy += 2)
        for (int cx = -1; cx <= 1; cx += 2) {
            double y, x;
            slfm_lenslet_grid_to_sensor(g, p + cy * half, q + cx * half, &y, &x);
            if (y < -eps || y > frame_h - 1 + eps)
                bad |= 1;
            if (x < -eps || x > frame_w - 1 + eps)
                bad |= 2;
        }
    return bad;
}

int slfm_lenslet_grid_fit(slfm_lenslet_grid *g, int nnum, int frame_h, int frame_w)
{
    if (!(g->pitch > 1) || !isfinite(g->pitch) || !isfinite(g->offset_y) || !isfinite(g->offset_x) ||
        !(fabs(g->rotation) <= max_rotation_rad))
        return slfm_fail("lenslet grid: pitch %g, offset (%g, %g), rotation %g rad cannot be fitted", g->pitch,
                         g->offset_y, g->offset_x, g->rotation);
    /* Lattice range covered by the frame's corners. */
    double amin = INFINITY, amax = -INFINITY, bmin = INFINITY, bmax = -INFINITY;
    for (int cy = 0; cy <= 1; cy++)
        for (int cx = 0; cx <= 1; cx++) {
            double a, b;
            slfm_lenslet_grid_to_lattice(g, cy * (frame_h - 1.0), cx * (frame_w - 1.0), &a, &b);
            amin = fmin(amin, a), amax = fmax(amax, a), bmin = fmin(bmin, b), bmax = fmax(bmax, b);
        }
    int p0 = (int)ceil(amin), p1 = (int)floor(amax), q0 = (int)ceil(bmin), q1 = (int)floor(bmax);
    /* The lenslets that fit form a convex set: shrink the index block until its four corners fit. */
    while (p0 <= p1 && q0 <= q1) {
        int v00 = footprint_violation(g, nnum, frame_h, frame_w, p0, q0);
        int v01 = footprint_violation(g, nnum, frame_h, frame_w, p0, q1);
        int v10 = footprint_violation(g, nnum, frame_h, frame_w, p1, q0);
        int v11 = footprint_violation(g, nnum, frame_h, frame_w, p1, q1);
        if (!(v00 | v01 | v10 | v11))
            break;
        if ((v00 | v01) & 1)
            p0++;
        if (((v10 | v11) & 1) && p1 >= p0)
            p1--;
        if ((v00 | v10) & 2)
            q0++;
        if (((v01 | v11) & 2) && q1 >= q0)
            q1--;
    }
    if (p0 > p1 || q0 > q1)
        return slfm_fail("lenslet grid: no whole lenslet of pitch %.3f fits in the %dx%d frame", g->pitch,
                         frame_h, frame_w);
    double y, x;
    slfm_lenslet_grid_to_sensor(g, p0, q0, &y, &x);
    g->offset_y = y;
    g->offset_x = x;
    g->rows = p1 - p0 + 1;
    g->cols = q1 - q0 + 1;
    return 0;
}

int slfm_lenslet_grid_validate(const slfm_lenslet_grid *g, int nnum, int frame_h, int frame_w)
{
    if (!isfinite(g->pitch) || g->pitch < 0.5 * nnum || g->pitch > 2.0 * nnum)
        return slfm_fail("lenslet grid: pitch %g must be within [%g, %g] sensor pixels (nnum %d)", g->pitch,
                         0.5 * nnum, 2.0 * nnum, nnum);
    if (!isfinite(g->rotation) || fabs(g->rotation) > max_rotation_rad)
        return slfm_fail("lenslet grid: rotation %g deg must be within +-10 deg", g->rotation * 180 / M_PI);
    if (!isfinite(g->offset_y) || !isfinite(g->offset_x))
        return slfm_fail("lenslet grid: offset must be finite");
    if (g->rows < 1 || g->cols < 1 || g->rows > 100000 || g->cols > 100000)
        return slfm_fail("lenslet grid: rows %d, cols %d must be positive", g->rows, g->cols);
    const int corners[4][2] = {{0, 0}, {0, g->cols - 1}, {g->rows - 1, 0}, {g->rows - 1, g->cols - 1}};
    for (int k = 0; k < 4; k++)
        if (footprint_violation(g, nnum, frame_h, frame_w, corners[k][0], corners[k][1]))
            return slfm_fail("lenslet grid: lenslet (%d, %d) of %dx%d lies outside the %dx%d frame", corners[k][0],
                             corners[k][1], g->rows, g->cols, frame_h, frame_w);
    return 0;
}

void slfm_lenslet_rectify(const slfm_lenslet_grid *g, int nnum, const float *frame, int frame_h, int frame_w,
                          float *mosaic)
{
    const int mh = g->rows * nnum, mw = g->cols * nnum, c = nnum / 2;
    if (slfm_lenslet_grid_is_integer(g, nnum)) {
        const long y0 = lround(g->offset_y) - c, x0 = lround(g->offset_x) - c;
#pragma omp parallel for schedule(static)
        for (int P = 0; P < mh; P++)
            memcpy(mosaic + (size_t)P * mw, frame + (size_t)(y0 + P) * frame_w + x0, sizeof(float) * (size_t)mw);
        return;
    }
    const double cr = cos(g->rotation), sr = sin(g->rotation), step = g->pitch / nnum;
    /* Along a mosaic row the sensor position moves linearly: (y, x) = row start + Q * (dyq, dxq). Samples
     * whose 2x2 neighbourhood lies inside the frame take the fast path; the rest are clamped. */
    const double dyq = step * sr, dxq = step * cr;
#pragma omp parallel for schedule(static)
    for (int P = 0; P < mh; P++) {
        const double a = (double)(P - c);
        const double y0 = g->offset_y + step * (a * cr - c * sr), x0 = g->offset_x + step * (-a * sr - c * cr);
        float *out = mosaic + (size_t)P * mw;
        for (int Q = 0; Q < mw; Q++) {
            double y = y0 + Q * dyq, x = x0 + Q * dxq;
            if (y >= 0 && x >= 0 && y < frame_h - 1 && x < frame_w - 1) {
                const int iy = (int)y, ix = (int)x;
                const float fy = (float)(y - iy), fx = (float)(x - ix);
                const float *r0 = frame + (size_t)iy * frame_w + ix, *r1 = r0 + frame_w;
                const float top = r0[0] + fx * (r0[1] - r0[0]), bot = r1[0] + fx * (r1[1] - r1[0]);
                out[Q] = top + fy * (bot - top);
                continue;
            }
            y = fmin(fmax(y, 0.0), frame_h - 1.0);
            x = fmin(fmax(x, 0.0), frame_w - 1.0);
            int iy = (int)floor(y), ix = (int)floor(x);
            const double fy = y - iy, fx = x - ix;
            const int iy1 = iy + 1 < frame_h ? iy + 1 : iy, ix1 = ix + 1 < frame_w ? ix + 1 : ix;
            const float *r0 = frame + (size_t)iy * frame_w, *r1 = frame + (size_t)iy1 * frame_w;
            out[Q] = (float)((1 - fy) * ((1 - fx) * r0[ix] + fx * r0[ix1]) + fy * ((1 - fx) * r1[ix] + fx * r1[ix1]));
        }
    }
}

void slfm_lenslet_render(const slfm_lenslet_grid *g, int nnum, const float *mosaic, float *frame, int frame_h,
                         int frame_w)
{
    const int mh = g->rows * nnum, mw = g->cols * nnum, c = nnum / 2;
    if (slfm_lenslet_grid_is_integer(g, nnum)) {
        const long y0 = lround(g->offset_y) - c, x0 = lround(g->offset_x) - c;
        memset(frame, 0, sizeof(float) * (size_t)frame_h * frame_w);
#pragma omp parallel for schedule(static)
        for (int P = 0; P < mh; P++) {
            long y = y0 + P;
            if (y < 0 || y >= frame_h)
                continue;
            for (int Q = 0; Q < mw; Q++) {
                long x = x0 + Q;
                if (x >= 0 && x < frame_w)
                    frame[(size_t)y * frame_w + x] = mosaic[(size_t)P * mw + Q];
            }
        }
        return;
    }
    const double cr = cos(g->rotation), sr = sin(g->rotation), scale = nnum / g->pitch;
#pragma omp parallel for schedule(static)
    for (int y = 0; y < frame_h; y++) {
        const double dy = y - g->offset_y;
        for (int x = 0; x < frame_w; x++) {
            const double dx = x - g->offset_x;
            double P = scale * (dy * cr - dx * sr) + c, Q = scale * (dy * sr + dx * cr) + c;
            float value = 0;
            if (P > -1 && P < mh && Q > -1 && Q < mw) { /* edge samples extend one sample outwards */
                P = fmin(fmax(P, 0.0), mh - 1.0);
                Q = fmin(fmax(Q, 0.0), mw - 1.0);
                int i = (int)floor(P), j = (int)floor(Q);
                const double fi = P - i, fj = Q - j;
                const int i1 = i + 1 < mh ? i + 1 : i, j1 = j + 1 < mw ? j + 1 : j;
                const float *r0 = mosaic + (size_t)i * mw, *r1 = mosaic + (size_t)i1 * mw;
                value = (float)((1 - fi) * ((1 - fj) * r0[j] + fj * r0[j1]) + fi * ((1 - fj) * r1[j] + fj * r1[j1]));
            }
            frame[(size_t)y * frame_w + x] = value;
        }
    }
}

json_t *slfm_lenslet_grid_to_json(const slfm_lenslet_grid *g)
{
    return json_pack("{s:f, s:f, s:f, s:f, s:i, s:i}", "offset_y", g->offset_y, "offset_x", g->offset_x, "pitch",
                     g->pitch, "rotation_deg", g->rotation * 180.0 / M_PI, "rows", g->rows, "cols", g->cols);
}

int slfm_lenslet_grid_from_json(const json_t *obj, const char *source, slfm_lenslet_grid *g)
{
    static const char *const known[] = {"offset_y", "offset_x", "pitch", "rotation_deg", "rows", "cols", NULL};
    if (!json_is_object(obj))
        return slfm_fail("%s: lenslet grid must be a JSON object", source);
    if (slfm_json_reject_unknown(obj, known, source) != 0)
        return -1;
    slfm_lenslet_grid t = {0};
    double rot = 0;
    long long rows = 0, cols = 0;
    if (slfm_json_number(obj, "offset_y", true, source, &t.offset_y) < 0 ||
        slfm_json_number(obj, "offset_x", true, source, &t.offset_x) < 0 ||
        slfm_json_number(obj, "pitch", true, source, &t.pitch) < 0 ||
        slfm_json_number(obj, "rotation_deg", false, source, &rot) < 0 ||
        slfm_json_int(obj, "rows", true, source, &rows) < 0 || slfm_json_int(obj, "cols", true, source, &cols) < 0)
        return -1;
    if (rows < 1 || rows > 100000 || cols < 1 || cols > 100000)
        return slfm_fail("%s: field 'rows'/'cols' (%lld, %lld) must be in [1, 100000]", source, rows, cols);
    t.rotation = rot * M_PI / 180.0;
    t.rows = (int)rows;
    t.cols = (int)cols;
    *g = t;
    return 0;
}
