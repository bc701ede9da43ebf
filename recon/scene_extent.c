/* Occupied depth range, noise floor, and SeReNet over a depth range (recon/scene_extent.h). */
#include "recon/scene_extent.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/warp.h"

#include <float.h>
#include <math.h>
#include <omp.h>
#include <stdlib.h>
#include <string.h>

void slfm_depth_extent_options_default(slfm_depth_extent_options *opt)
{
    opt->noise_sigmas = 12;
    opt->min_pixels = 3;
    opt->local_fraction = 0.25;
    opt->margin = 2;
    opt->vote_window = 0;
}

void slfm_depth_extent_full(int ndepths, slfm_depth_extent *out)
{
    memset(out, 0, sizeof *out);
    out->ndepths = ndepths;
    out->signal_first = 0;
    out->signal_last = ndepths - 1;
    out->first = 0;
    out->count = ndepths;
}

long long slfm_views_fill_nonfinite(float *views, int nviews, size_t plane)
{
    long long replaced = 0;
    for (int a = 0; a < nviews; a++) {
        float *v = views + (size_t)a * plane;
        double sum = 0;
        size_t n = 0;
        for (size_t i = 0; i < plane; i++)
            if (isfinite(v[i])) {
                sum += v[i];
                n++;
            }
        if (n == plane)
            continue;
        const float m = n ? (float)(sum / (double)n) : 0.0f;
        for (size_t i = 0; i < plane; i++)
            if (!isfinite(v[i])) {
                v[i] = m;
                replaced++;
            }
    }
    return replaced;
}

static int cmp_float(const void *a, const void *b)
{
    const float x = *(const float *)a, y = *(const float *)b;
    return (x > y) - (x < y);
}

double slfm_views_noise_sigma(const float *views, int nviews, int vh, int vw)
{
    if (vw < 2 || vh < 1 || nviews < 1)
        return 0;
    const size_t n = (size_t)nviews * vh * (vw - 1);
    float *d = malloc(sizeof(float) * n);
    if (!d)
        return 0;
    size_t k = 0;
    for (int a = 0; a < nviews; a++)
        for (int y = 0; y < vh; y++) {
            const float *row = views + ((size_t)a * vh + y) * vw;
            for (int x = 0; x + 1 < vw; x++)
                d[k++] = (float)fmin(fabs((double)row[x + 1] - row[x]), FLT_MAX);
        }
    qsort(d, n, sizeof(float), cmp_float);
    const double med = (n % 2) ? d[n / 2] : 0.5 * ((double)d[n / 2 - 1] + d[n / 2]);
    free(d);
    return 1.482602218505602 * med / sqrt(2.0);
}

float slfm_serenet_noise_floor(const float *views, int nviews, int vh, int vw, double sigmas)
{
    const double s = slfm_views_noise_sigma(views, nviews, vh, vw);
    return (float)((sigmas > 0 ? sigmas : 10.0) * s);
}

int slfm_serenet_depth_radius(void) { return SLFM_SERENET_CONVS; }

/* dst = view src shifted: dst(y, x) = src(y + sy, x + sx) by Keys cubic interpolation, 0 where the
 * sample lies outside the view. Cubic, not bilinear: bilinear interpolation smooths by an amount that
 * depends on the fractional shift (none at whole pixels, most at half pixels), which biases the peaks
 * towards depths whose shifts are whole pixels; Catmull-Rom's smoothing is far smaller. tmp: [vh][vw]. */
static void shift_view(const float *src, int vh, int vw, double sy, double sx, float *tmp, float *dst)
{
    slfm_warp_translate(src, vh, vw, sy, sx, -INFINITY, INFINITY, tmp, dst);
    for (int r = 0; r < vh; r++) {
        float *o = dst + (size_t)r * vw;
        const double yy = r + sy;
        if (yy < -0.5 || yy > vh - 0.5) {
            memset(o, 0, sizeof(float) * (size_t)vw);
            continue;
        }
        for (int c = 0; c < vw; c++) {
            const double xx = c + sx;
            if (xx < -0.5 || xx > vw - 0.5)
                o[c] = 0;
        }
    }
}

/* 3 x 3 box mean in place (edges: the mean of the samples inside). tmp: [vh][vw]. */
static void box3(float *a, int vh, int vw, float *tmp)
{
    for (int r = 0; r < vh; r++)
        for (int c = 0; c < vw; c++) {
            double s = 0;
            int n = 0;
            for (int k = c - 1; k <= c + 1; k++)
                if (k >= 0 && k < vw) {
                    s += a[(size_t)r * vw + k];
                    n++;
                }
            tmp[(size_t)r * vw + c] = (float)(s / n);
        }
    for (int r = 0; r < vh; r++)
        for (int c = 0; c < vw; c++) {
            double s = 0;
            int n = 0;
            for (int k = r - 1; k <= r + 1; k++)
                if (k >= 0 && k < vh) {
                    s += tmp[(size_t)k * vw + c];
                    n++;
                }
            a[(size_t)r * vw + c] = (float)(s / n);
        }
}

/* The coherence's depth resolution in planes: a pixel-sized structure keeps its coherence within +-1
 * measurement pixel of misalignment (the 3 x 3 box mean), so its pixels vote within the depths over which
 * the widest pair's relative displacement s_a - s_b changes by one pixel: ceil(1 / that pair's mean
 * change per plane), at most ndepths; 0 with one depth or shifts that do not change with depth. */
static int vote_window(const float *shift, int ndepths, const int (*pair)[2], int npairs)
{
    if (ndepths < 2)
        return 0;
    double rate = 0;
    for (int k = 0; k < npairs; k++) {
        const float *sa = shift + (size_t)pair[k][0] * ndepths * 2, *sb = shift + (size_t)pair[k][1] * ndepths * 2;
        double sum = 0;
        for (int d = 0; d + 1 < ndepths; d++) {
            const double dy = ((double)sa[2 * d + 2] - sb[2 * d + 2]) - ((double)sa[2 * d] - sb[2 * d]);
            const double dx = ((double)sa[2 * d + 3] - sb[2 * d + 3]) - ((double)sa[2 * d + 1] - sb[2 * d + 1]);
            sum += sqrt(dy * dy + dx * dx);
        }
        rate = fmax(rate, sum / (ndepths - 1));
    }
    if (!(rate > 1.0 / ndepths))
        return rate > 0 ? ndepths : 0;
    return (int)ceil(1.0 / rate - 1e-9);
}

int slfm_depth_extent_estimate(const float *views, const slfm_view *angles, int nviews, int vh, int vw,
                               const float *shift, int ndepths, const slfm_depth_extent_options *opt_in,
                               slfm_depth_extent *out, double *histogram)
{
    slfm_depth_extent_options opt;
    slfm_depth_extent_options_default(&opt);
    if (opt_in) {
        if (opt_in->noise_sigmas > 0)
            opt.noise_sigmas = opt_in->noise_sigmas;
        if (opt_in->min_pixels > 0)
            opt.min_pixels = opt_in->min_pixels;
        if (opt_in->margin >= 0)
            opt.margin = opt_in->margin;
        if (opt_in->local_fraction > 0)
            opt.local_fraction = opt_in->local_fraction;
        opt.vote_window = opt_in->vote_window;
    }
    if (nviews < 2 || vh < 1 || vw < 1 || ndepths < 1)
        return slfm_fail("depth extent: %d views of %d x %d, %d depths: needs >= 2 views and positive sizes", nviews,
                         vh, vw, ndepths);
    const size_t hw = (size_t)vh * vw, n = hw * (size_t)nviews;
    const long long bad = slfm_find_nonfinite(views, n);
    if (bad >= 0)
        return slfm_fail("depth extent: view %lld has a non-finite value at pixel (%lld, %lld)", bad / (long long)hw,
                         (bad % (long long)hw) / vw, bad % vw);
    if (slfm_find_nonfinite(shift, (size_t)nviews * ndepths * 2) >= 0)
        return slfm_fail("depth extent: a centroid shift is not finite");
    /* Antipodal pairs (u, v), (-u, -v) with u^2 + v^2 >= 2: the wide baselines, whose copies separate fastest. */
    int (*pair)[2] = malloc(sizeof(int[2]) * (size_t)nviews);
    int npairs = 0;
    for (int a = 0; pair && a < nviews; a++) {
        const int u = angles[a].u, v = angles[a].v;
        if (u * u + v * v < 2 || u < 0 || (u == 0 && v < 0))
            continue;
        for (int b = 0; b < nviews; b++)
            if (angles[b].u == -u && angles[b].v == -v) {
                pair[npairs][0] = a;
                pair[npairs][1] = b;
                npairs++;
                break;
            }
    }
    float *y = malloc(sizeof(float) * n);
    float *best = malloc(sizeof(float) * hw);
    int *arg = malloc(sizeof(int) * hw);
    if (!pair || !y || !best || !arg) {
        free(pair);
        free(y);
        free(best);
        free(arg);
        return slfm_fail("depth extent: out of memory");
    }
    if (npairs == 0) {
        free(pair);
        free(y);
        free(best);
        free(arg);
        return slfm_fail("depth extent: no pair of opposite views (u, v), (-u, -v) with u^2 + v^2 >= 2");
    }
    /* Mean-free views divided by the largest |value| (computed in double): the products then neither
     * underflow (denormal input) nor overflow (1e30 samples), and the votes do not depend on the scale. */
    double *mean = malloc(sizeof(double) * (size_t)nviews);
    double amax = 0;
    for (int a = 0; mean && a < nviews; a++) {
        const float *v = views + (size_t)a * hw;
        mean[a] = slfm_sum(v, hw) / (double)hw;
        for (size_t i = 0; i < hw; i++)
            amax = fmax(amax, fabs((double)v[i] - mean[a]));
    }
    const double inv = amax > 0 ? 1.0 / amax : 0;
    for (int a = 0; mean && a < nviews; a++) {
        const float *v = views + (size_t)a * hw;
        for (size_t i = 0; i < hw; i++)
            y[(size_t)a * hw + i] = (float)(((double)v[i] - mean[a]) * inv);
    }
    free(mean);
    for (size_t i = 0; i < hw; i++) {
        best[i] = -INFINITY;
        arg[i] = -1;
    }
    int failed = 0;
#pragma omp parallel
    {
        float *ya = malloc(sizeof(float) * hw), *yb = malloc(sizeof(float) * hw), *c = malloc(sizeof(float) * hw);
        float *tb = malloc(sizeof(float) * hw), *tb2 = malloc(sizeof(float) * hw);
        int *ta = malloc(sizeof(int) * hw);
        if (!ya || !yb || !c || !tb || !tb2 || !ta) {
#pragma omp atomic write
            failed = 1;
        } else {
            for (size_t i = 0; i < hw; i++) {
                tb[i] = -INFINITY;
                ta[i] = -1;
            }
        }
        /* Each thread keeps the best depth per pixel of its depths (ties: the smaller depth). */
#pragma omp for schedule(dynamic, 1)
        for (int d = 0; d < ndepths; d++) {
            if (!ta || !tb2)
                continue;
            memset(c, 0, sizeof(float) * hw);
            for (int k = 0; k < npairs; k++) {
                const int a = pair[k][0], b = pair[k][1];
                const float *sa = shift + ((size_t)a * ndepths + d) * 2, *sb = shift + ((size_t)b * ndepths + d) * 2;
                shift_view(y + (size_t)a * hw, vh, vw, sa[0], sa[1], tb2, ya);
                shift_view(y + (size_t)b * hw, vh, vw, sb[0], sb[1], tb2, yb);
                for (size_t i = 0; i < hw; i++)
                    c[i] += ya[i] * yb[i];
            }
            box3(c, vh, vw, ya);
            for (size_t i = 0; i < hw; i++) {
                const float v = c[i] / (float)npairs;
                if (v > tb[i] || (v == tb[i] && d < ta[i])) {
                    tb[i] = v;
                    ta[i] = d;
                }
            }
        }
        /* Merge: (value, then the smaller depth) is a total order, so the result does not depend on the
         * order of the merges or on the schedule. */
#pragma omp critical(slfm_depth_extent_merge)
        if (ta)
            for (size_t i = 0; i < hw; i++)
                if (ta[i] >= 0 && (tb[i] > best[i] || (tb[i] == best[i] && ta[i] < arg[i]))) {
                    best[i] = tb[i];
                    arg[i] = ta[i];
                }
        free(ya);
        free(yb);
        free(c);
        free(tb);
        free(tb2);
        free(ta);
    }
    free(y);
    const int w = opt.vote_window > 0 ? opt.vote_window : opt.vote_window < 0 ? 0 : vote_window(shift, ndepths, pair, npairs);
    free(pair);
    if (failed) {
        free(best);
        free(arg);
        return slfm_fail("depth extent: out of memory");
    }
    memset(out, 0, sizeof *out);
    out->ndepths = ndepths;
    out->noise_sigma = slfm_views_noise_sigma(views, nviews, vh, vw);
    out->pairs = npairs;
    /* Noise of a pixel's coherence: the mean of 9 npairs products of independent noises (in the
     * normalised units of y). */
    const double sn = out->noise_sigma * inv;
    out->coherence_noise = sn * sn / sqrt(9.0 * npairs);
    const double thr = opt.noise_sigmas * out->coherence_noise;
    long long *count = calloc((size_t)ndepths, sizeof(long long));
    if (!count) {
        free(best);
        free(arg);
        return slfm_fail("depth extent: out of memory");
    }
    /* A pixel votes when its peak is significant and not just the skirt of a stronger neighbour
     * (below local_fraction of the largest peak within +-2 pixels). */
    for (int r = 0; r < vh; r++)
        for (int c = 0; c < vw; c++) {
            const size_t i = (size_t)r * vw + c;
            if (arg[i] < 0 || !(best[i] > thr) || r == 0 || c == 0 || r == vh - 1 || c == vw - 1)
                continue; /* the border's box means hold fewer samples */
            float local = best[i];
            for (int yy = r - 2; yy <= r + 2; yy++)
                for (int xx = c - 2; xx <= c + 2; xx++)
                    if (yy >= 0 && yy < vh && xx >= 0 && xx < vw && best[(size_t)yy * vw + xx] > local)
                        local = best[(size_t)yy * vw + xx];
            if (best[i] < opt.local_fraction * local)
                continue;
            count[arg[i]]++;
            out->pixels++;
        }
    free(best);
    free(arg);
    /* Votes are counted over the coherence's depth resolution (a structure's pixels vote anywhere within
     * it, so per plane a structure crossing depths, or a dim one, may leave fewer than min_pixels on
     * every plane it occupies although it has many votes). */
    out->vote_window = w;
    for (int d = 0; histogram && d < ndepths; d++)
        histogram[d] = (double)count[d];
    slfm_depth_votes_range(count, ndepths, opt.min_pixels, w, opt.margin, out);
    free(count);
    return 0;
}

void slfm_depth_votes_range(const long long *votes, int ndepths, long long min_pixels, int window, int margin,
                            slfm_depth_extent *out)
{
    const int w = window > 0 ? window : 0;
    out->signal_first = out->signal_last = -1;
    out->first = out->count = 0;
    for (int d = 0; d < ndepths; d++) {
        long long near = 0;
        for (int j = d - w > 0 ? d - w : 0; j <= d + w && j < ndepths; j++)
            near += votes[j];
        if (votes[d] > 0 && near >= min_pixels) {
            if (out->signal_first < 0)
                out->signal_first = d;
            out->signal_last = d;
        }
    }
    if (out->signal_first >= 0) {
        const int m = margin > 0 ? margin : 0;
        out->first = out->signal_first - m > 0 ? out->signal_first - m : 0;
        const int last = out->signal_last + m < ndepths - 1 ? out->signal_last + m : ndepths - 1;
        out->count = last - out->first + 1;
    }
}

int slfm_serenet_reconstruct_depths(const slfm_serenet *net, const float *views, int vh, int vw, const float *shift,
                                    int ndepths, int first, int count, const slfm_serenet_options *opt_in,
                                    const slfm_progress *progress, float **out, int *oh_out, int *ow_out,
                                    int *net_first, int *net_count)
{
    *out = NULL;
    if (first < 0 || count < 0 || first + count > ndepths)
        return slfm_fail("serenet: depth range %d + %d outside the %d depths", first, count, ndepths);
    slfm_serenet_options opt;
    if (opt_in)
        opt = *opt_in;
    else
        slfm_serenet_options_default(&opt);
    const int R = slfm_serenet_depth_radius();
    const int lo = count ? (first - R > 0 ? first - R : 0) : 0;
    const int hi = count ? (first + count + R < ndepths ? first + count + R : ndepths) : 0;
    const int oh = (int)nearbyint((double)vh * net->nnum / net->scan), ow = (int)nearbyint((double)vw * net->nnum / net->scan);
    if (net_first)
        *net_first = lo;
    if (net_count)
        *net_count = hi - lo;
    const int V = net->nviews;
    if (count == 0) {
        /* An empty scene: nothing to model. */
        if (vh < 1 || vw < 1 || oh < 1 || ow < 1)
            return slfm_fail("serenet: views %d x %d: sizes must be positive", vh, vw);
        const long long bad = slfm_find_nonfinite(views, (size_t)V * vh * vw);
        if (bad >= 0)
            return slfm_fail("serenet: input view %lld has a non-finite value", bad / ((long long)vh * vw));
        float *vol = calloc((size_t)ndepths * oh * ow, sizeof(float));
        if (!vol)
            return slfm_fail("serenet: out of memory for a %d x %d x %d volume", ndepths, oh, ow);
        if (opt.work) {
            memset(opt.work, 0, sizeof *opt.work);
            opt.work->macs_full = slfm_serenet_macs(net, ndepths, vh, vw);
        }
        *out = vol;
        *oh_out = oh;
        *ow_out = ow;
        return 0;
    }
    /* The depth margin (recon/serenet.h) where the run reaches an end of the table: the table extended by m
     * planes there; at an inner end the real planes beyond give the context instead. */
    if (opt.depth_margin < 0 || opt.depth_margin > 1000)
        return slfm_fail("serenet: depth margin %d must be in [0, 1000]", opt.depth_margin);
    const int m_lo = lo == 0 ? opt.depth_margin : 0, m_hi = hi == ndepths ? opt.depth_margin : 0;
    const int nd = hi - lo, ne = nd + m_lo + m_hi, m = opt.depth_margin;
    float *sub_shift = malloc(sizeof(float) * 2 * (size_t)V * ne);
    float *ext = m ? malloc(sizeof(float) * 2 * (size_t)V * (ndepths + 2 * m)) : NULL;
    if (!sub_shift || (m && !ext)) {
        free(sub_shift);
        free(ext);
        return slfm_fail("serenet: out of memory");
    }
    if (m)
        slfm_serenet_extend_shifts(shift, V, ndepths, m, ext);
    const float *table = m ? ext : shift;
    const int table_depths = ndepths + 2 * m, table_first = lo + m - m_lo;
    for (int a = 0; a < V; a++)
        memcpy(sub_shift + (size_t)a * ne * 2, table + ((size_t)a * table_depths + table_first) * 2,
               sizeof(float) * 2 * (size_t)ne);
    free(ext);
    float *sub = NULL;
    int sh, sw;
    /* Only [first, first + count) is wanted: the planes beyond are context, each layer computing them only as
     * far as the kept outputs need. */
    const int keep = first - lo + m_lo;
    const int rc = slfm_serenet_reconstruct_kept(net, views, vh, vw, sub_shift, ne, keep, count, &opt, progress, &sub,
                                                 &sh, &sw);
    free(sub_shift);
    if (rc != 0)
        return -1;
    if (opt.work) /* the work of every depth, with the margin at both ends; MACs scale alike with h and w */
        opt.work->macs_full *= slfm_serenet_macs_kept(net, ndepths + 2 * m, m, ndepths, 8, 8) /
                               slfm_serenet_macs_kept(net, ne, keep, count, 8, 8);
    if (m_lo) { /* drop the margin planes before the table's first: sub then starts at depth lo */
        const size_t plane = (size_t)sh * sw;
        memmove(sub, sub + (size_t)m_lo * plane, sizeof(float) * plane * (size_t)nd);
    }
    if (nd == ndepths && first == 0 && count == ndepths) {
        *out = sub;
    } else {
        const size_t plane = (size_t)sh * sw;
        float *vol = calloc((size_t)ndepths * plane, sizeof(float));
        if (!vol) {
            free(sub);
            return slfm_fail("serenet: out of memory for a %d x %d x %d volume", ndepths, sh, sw);
        }
        memcpy(vol + (size_t)first * plane, sub + (size_t)(first - lo) * plane, sizeof(float) * plane * (size_t)count);
        free(sub);
        *out = vol;
    }
    *oh_out = sh;
    *ow_out = sw;
    return 0;
}

json_t *slfm_depth_extent_json(const slfm_depth_extent *e, bool enabled, const double *z_um, int margin)
{
    json_t *d = json_object();
    json_object_set_new(d, "enabled", json_boolean(enabled));
    json_object_set_new(d, "examined", json_integer(e->ndepths));
    if (enabled && e->signal_first >= 0)
        json_object_set_new(d, "signal_um", json_pack("[ff]", z_um[e->signal_first], z_um[e->signal_last]));
    else
        json_object_set_new(d, "signal_um", enabled ? json_null() : json_pack("[ff]", z_um[0], z_um[e->ndepths - 1]));
    if (e->count > 0)
        json_object_set_new(d, "modelled_um", json_pack("[ff]", z_um[e->first], z_um[e->first + e->count - 1]));
    else
        json_object_set_new(d, "modelled_um", json_null());
    json_object_set_new(d, "modelled_planes", json_integer(e->count));
    json_object_set_new(d, "margin_planes", json_integer(enabled ? margin : 0));
    json_object_set_new(d, "noise_sigma", json_real(e->noise_sigma));
    return d;
}
