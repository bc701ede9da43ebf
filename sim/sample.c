#include "sim/sample.h"

#include "recon/error.h"
#include "recon/rng.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

/* The seed's training volume: 1989 x 1989 x 101 voxels of 0.1221 x 0.1221 x 0.2 um. */
static const double ref_pixel_um = 0.1221, ref_z_um = 0.2;
static const double ref_volume_um3 = (1989 * 0.1221) * (1989 * 0.1221) * (101 * 0.2);

int slfm_object_list_push(slfm_object_list *l, const slfm_object *o)
{
    if (l->count == l->cap) {
        int cap = l->cap ? 2 * l->cap : 64;
        slfm_object *items = realloc(l->items, sizeof *items * (size_t)cap);
        if (!items)
            return slfm_fail("sample: out of memory for %d objects", cap);
        l->items = items;
        l->cap = cap;
    }
    l->items[l->count++] = *o;
    return 0;
}

void slfm_object_list_free(slfm_object_list *l)
{
    free(l->items);
    memset(l, 0, sizeof *l);
}

static int clampi(int v, int lo, int hi) { return v < lo ? lo : v > hi ? hi : v; }

/* Sub-sampled inside-fraction of a voxel for spheres and shells. */
enum { SUB = 5 };

static float ball_fraction(const slfm_object *o, double zc, double yc, double xc, const slfm_volume_geometry *g)
{
    const double r2 = o->radius * o->radius, ri2 = o->kind == SLFM_OBJ_SHELL ? o->inner_radius * o->inner_radius : -1;
    int in = 0;
    for (int a = 0; a < SUB; a++) {
        const double dz = zc + ((a + 0.5) / SUB - 0.5) * g->z_step_um - o->centre[0];
        for (int b = 0; b < SUB; b++) {
            const double dy = yc + ((b + 0.5) / SUB - 0.5) * g->pixel_um - o->centre[1];
            for (int c = 0; c < SUB; c++) {
                const double dx = xc + ((c + 0.5) / SUB - 0.5) * g->pixel_um - o->centre[2];
                const double d2 = dz * dz + dy * dy + dx * dx;
                in += d2 <= r2 && d2 >= ri2;
            }
        }
    }
    return (float)in / (SUB * SUB * SUB);
}

static void raster_ball(const slfm_object *o, const slfm_volume_geometry *g, int z, float *plane)
{
    const double zc = z * g->z_step_um, R = o->radius, dzc = zc - o->centre[0];
    const double hd = 0.5 * sqrt(g->z_step_um * g->z_step_um + 2 * g->pixel_um * g->pixel_um);
    if (fabs(dzc) > R + 0.5 * g->z_step_um)
        return;
    const double Ri = o->kind == SLFM_OBJ_SHELL ? o->inner_radius : -1;
    const int y0 = clampi((int)floor((o->centre[1] - R) / g->pixel_um) - 1, 0, g->height - 1);
    const int y1 = clampi((int)ceil((o->centre[1] + R) / g->pixel_um) + 1, 0, g->height - 1);
    const int x0 = clampi((int)floor((o->centre[2] - R) / g->pixel_um) - 1, 0, g->width - 1);
    const int x1 = clampi((int)ceil((o->centre[2] + R) / g->pixel_um) + 1, 0, g->width - 1);
    for (int y = y0; y <= y1; y++) {
        const double yc = y * g->pixel_um, dy = yc - o->centre[1];
        for (int x = x0; x <= x1; x++) {
            const double xc = x * g->pixel_um, dx = xc - o->centre[2];
            const double d = sqrt(dzc * dzc + dy * dy + dx * dx);
            float f;
            if (d - hd >= R || d + hd <= Ri)
                continue;
            if (d + hd <= R && d - hd >= Ri)
                f = 1;
            else
                f = ball_fraction(o, zc, yc, xc, g);
            plane[(size_t)y * g->width + x] += (float)(o->intensity * f);
        }
    }
}

/* Polyline of a tube's Bezier curve. */
typedef struct {
    int n;           /* points */
    double (*p)[3];
} polyline;

static int tube_polyline(const slfm_object *o, const slfm_volume_geometry *g, polyline *pl)
{
    const double(*c)[3] = o->ctrl;
    double len = 0;
    for (int k = 0; k < 2; k++)
        len += sqrt(pow(c[k + 1][0] - c[k][0], 2) + pow(c[k + 1][1] - c[k][1], 2) + pow(c[k + 1][2] - c[k][2], 2));
    int segs = (int)ceil(len / g->pixel_um);
    segs = segs < 8 ? 8 : segs > 4096 ? 4096 : segs;
    pl->n = segs + 1;
    pl->p = malloc(sizeof *pl->p * (size_t)pl->n);
    if (!pl->p)
        return -1;
    for (int i = 0; i < pl->n; i++) {
        const double t = (double)i / segs, a = (1 - t) * (1 - t), b = 2 * (1 - t) * t, d = t * t;
        for (int k = 0; k < 3; k++)
            pl->p[i][k] = a * c[0][k] + b * c[1][k] + d * c[2][k];
    }
    return 0;
}

typedef struct {
    double *dist;  /* [H*W] distance to the curve, +inf where not reached */
    float *width;  /* [H*W] voxel extent along the normal at the closest point */
} tube_scratch;

static void raster_tube(const slfm_object *o, const polyline *pl, const slfm_volume_geometry *g, int z,
                        float *plane, tube_scratch *s)
{
    const double zc = z * g->z_step_um, rho = o->radius, reach = rho + g->z_step_um + g->pixel_um;
    int by0 = g->height, by1 = -1, bx0 = g->width, bx1 = -1;
    for (int i = 0; i + 1 < pl->n; i++) {
        const double *a = pl->p[i], *b = pl->p[i + 1];
        if (zc < fmin(a[0], b[0]) - reach || zc > fmax(a[0], b[0]) + reach)
            continue;
        const int y0 = clampi((int)floor((fmin(a[1], b[1]) - reach) / g->pixel_um), 0, g->height - 1);
        const int y1 = clampi((int)ceil((fmax(a[1], b[1]) + reach) / g->pixel_um), 0, g->height - 1);
        const int x0 = clampi((int)floor((fmin(a[2], b[2]) - reach) / g->pixel_um), 0, g->width - 1);
        const int x1 = clampi((int)ceil((fmax(a[2], b[2]) + reach) / g->pixel_um), 0, g->width - 1);
        if (y0 > y1 || x0 > x1)
            continue;
        if (y0 < by0) by0 = y0;
        if (y1 > by1) by1 = y1;
        if (x0 < bx0) bx0 = x0;
        if (x1 > bx1) bx1 = x1;
        const double e[3] = {b[0] - a[0], b[1] - a[1], b[2] - a[2]};
        const double ee = e[0] * e[0] + e[1] * e[1] + e[2] * e[2];
        for (int y = y0; y <= y1; y++)
            for (int x = x0; x <= x1; x++) {
                const double p[3] = {zc - a[0], y * g->pixel_um - a[1], x * g->pixel_um - a[2]};
                double t = ee > 0 ? (p[0] * e[0] + p[1] * e[1] + p[2] * e[2]) / ee : 0;
                t = t < 0 ? 0 : t > 1 ? 1 : t;
                const double n[3] = {p[0] - t * e[0], p[1] - t * e[1], p[2] - t * e[2]};
                const double d = sqrt(n[0] * n[0] + n[1] * n[1] + n[2] * n[2]);
                const size_t k = (size_t)y * g->width + x;
                if (d < s->dist[k]) {
                    s->dist[k] = d;
                    s->width[k] = d > 0 ? (float)((fabs(n[0]) * g->z_step_um + (fabs(n[1]) + fabs(n[2])) * g->pixel_um) / d)
                                        : (float)fmin(g->z_step_um, g->pixel_um);
                }
            }
    }
    for (int y = by0; y <= by1; y++)
        for (int x = bx0; x <= bx1; x++) {
            const size_t k = (size_t)y * g->width + x;
            if (isinf(s->dist[k]))
                continue;
            /* The ramp integrated over a cylinder's circumference adds w^2/12 to rho^2: take it out. */
            const double w = s->width[k], rho_eff = sqrt(fmax(rho * rho - w * w / 12, 0.25 * rho * rho));
            double cov = 0.5 - (s->dist[k] - rho_eff) / w;
            cov = cov < 0 ? 0 : cov > 1 ? 1 : cov;
            plane[k] += (float)(o->intensity * cov);
            s->dist[k] = INFINITY;
        }
}

int slfm_rasterize(const slfm_object_list *l, const slfm_volume_geometry *g, float *volume)
{
    if (g->depth < 1 || g->height < 1 || g->width < 1 || !(g->pixel_um > 0) || !(g->z_step_um > 0))
        return slfm_fail("sample: invalid volume geometry %dx%dx%d, pixel %g um, step %g um", g->depth, g->height,
                         g->width, g->pixel_um, g->z_step_um);
    polyline *lines = calloc((size_t)(l->count ? l->count : 1), sizeof *lines);
    if (!lines)
        return slfm_fail("sample: out of memory");
    int rc = 0;
    for (int i = 0; i < l->count && rc == 0; i++)
        if (l->items[i].kind == SLFM_OBJ_TUBE && tube_polyline(&l->items[i], g, &lines[i]) != 0)
            rc = slfm_fail("sample: out of memory for tube %d", i);
    const size_t plane_len = (size_t)g->height * g->width;
    int failed = 0;
    if (rc == 0) {
#pragma omp parallel reduction(| : failed)
        {
            tube_scratch s = {malloc(sizeof(double) * plane_len), malloc(sizeof(float) * plane_len)};
            if (!s.dist || !s.width)
                failed = 1;
            else
                for (size_t k = 0; k < plane_len; k++)
                    s.dist[k] = INFINITY;
#pragma omp for schedule(dynamic)
            for (int z = 0; z < g->depth; z++) {
                if (failed)
                    continue;
                float *plane = volume + (size_t)z * plane_len;
                for (int i = 0; i < l->count; i++) {
                    const slfm_object *o = &l->items[i];
                    switch (o->kind) {
                    case SLFM_OBJ_POINT: {
                        long iz = lround(o->centre[0] / g->z_step_um), iy = lround(o->centre[1] / g->pixel_um),
                             ix = lround(o->centre[2] / g->pixel_um);
                        if (iz == z && iy >= 0 && iy < g->height && ix >= 0 && ix < g->width)
                            plane[(size_t)iy * g->width + ix] += (float)o->intensity;
                        break;
                    }
                    case SLFM_OBJ_SPHERE:
                    case SLFM_OBJ_SHELL: raster_ball(o, g, z, plane); break;
                    case SLFM_OBJ_TUBE: raster_tube(o, &lines[i], g, z, plane, &s); break;
                    }
                }
            }
            free(s.dist);
            free(s.width);
        }
        if (failed)
            rc = slfm_fail("sample: out of memory for rasterisation scratch");
    }
    for (int i = 0; i < l->count; i++)
        free(lines[i].p);
    free(lines);
    return rc;
}

/* One axis of the separable blur over `lines` lines of `n` samples spaced `stride` apart, line starts given
 * by index -> offset. */
static int blur_axis(float *v, int depth, int height, int width, int axis, double sigma)
{
    if (!(sigma > 0))
        return 0;
    const int r = (int)ceil(4 * sigma);
    const int n = axis == 0 ? depth : axis == 1 ? height : width;
    double *k = malloc(sizeof(double) * (size_t)(2 * r + 1));
    if (!k)
        return slfm_fail("blur: out of memory");
    double sum = 0;
    for (int i = -r; i <= r; i++)
        sum += k[i + r] = exp(-0.5 * i * i / (sigma * sigma));
    for (int i = 0; i <= 2 * r; i++)
        k[i] /= sum;
    const size_t stride = axis == 0 ? (size_t)height * width : axis == 1 ? (size_t)width : 1;
    const long lines = (long)depth * height * width / n;
    int failed = 0;
#pragma omp parallel reduction(| : failed)
    {
        double *line = malloc(sizeof(double) * (size_t)n);
        if (!line)
            failed = 1;
#pragma omp for schedule(static)
        for (long l = 0; l < lines; l++) {
            if (!line)
                continue;
            size_t start;
            if (axis == 0)
                start = (size_t)l;
            else if (axis == 1)
                start = (size_t)(l / width) * height * width + (size_t)(l % width);
            else
                start = (size_t)l * width;
            for (int i = 0; i < n; i++)
                line[i] = v[start + i * stride];
            for (int i = 0; i < n; i++) {
                double acc = 0;
                for (int j = -r; j <= r; j++) {
                    int m = i + j;
                    /* Mirror with the edge sample repeated (d c b a | a b c d), periodic for long kernels. */
                    const int period = 2 * n;
                    m %= period;
                    if (m < 0)
                        m += period;
                    if (m >= n)
                        m = period - 1 - m;
                    acc += k[j + r] * line[m];
                }
                v[start + i * stride] = (float)acc;
            }
        }
        free(line);
    }
    free(k);
    return failed ? slfm_fail("blur: out of memory") : 0;
}

int slfm_gaussian_blur3d(float *volume, int depth, int height, int width, const double sigma_vox[3])
{
    for (int a = 0; a < 3; a++) {
        if (!isfinite(sigma_vox[a]) || sigma_vox[a] < 0 || sigma_vox[a] > 1000)
            return slfm_fail("blur: sigma %g voxels on axis %d must be in [0, 1000]", sigma_vox[a], a);
        if (blur_axis(volume, depth, height, width, a, sigma_vox[a]) != 0)
            return -1;
    }
    return 0;
}

void slfm_sample_options_default(slfm_sample_options *o)
{
    memset(o, 0, sizeof *o);
    o->kind = SLFM_SAMPLE_BEADS;
    o->seed = 1;
    o->density_scale = 1;
    o->bead_radius_um = -1;
    o->bubtub_blur_lo = 0.5;
    o->bubtub_blur_hi = 3;
}

static const char *const kind_names[] = {"beads", "bubbles", "tubes", "bubtub"};

int slfm_sample_kind_parse(const char *name, slfm_sample_kind *out)
{
    for (int k = 0; k < 4; k++)
        if (strcmp(name, kind_names[k]) == 0) {
            *out = (slfm_sample_kind)k;
            return 0;
        }
    return slfm_fail("unknown sample '%s' (known: beads, bubbles, tubes, bubtub)", name);
}

const char *slfm_sample_kind_name(slfm_sample_kind k)
{
    return (unsigned)k < 4 ? kind_names[k] : "unknown";
}

typedef struct {
    const slfm_volume_geometry *g;
    double extent[3]; /* um: the placement box */
    double origin_z;  /* um: the box's first depth (-overhang) */
    double scale;     /* box volume / ref volume * density */
} sample_ctx;

/* Count of a class: U(lo, hi) per ref volume, scaled, stochastically rounded. */
static int class_count(slfm_rng *r, const sample_ctx *s, double lo, double hi, int at_least)
{
    double expected = slfm_rng_range(r, lo, hi) * s->scale;
    int n = (int)floor(expected);
    if (slfm_rng_uniform(r) < expected - n)
        n++;
    return n < at_least ? at_least : n;
}

static void random_point(slfm_rng *r, const sample_ctx *s, double p[3])
{
    for (int k = 0; k < 3; k++)
        p[k] = slfm_rng_uniform(r) * s->extent[k];
    p[0] += s->origin_z;
}

enum { CLASS_BEADS = 1, CLASS_BUBBLES, CLASS_TUBES, CLASS_BIG_BEADS, CLASS_BLUR };

static int add_balls(slfm_object_list *l, const slfm_rng *root, int cls, const sample_ctx *s, int n, double rlo,
                     double rhi, double ilo, double ihi, int hollow_every)
{
    for (int i = 0; i < n; i++) {
        slfm_rng r = slfm_rng_fork(root, (uint64_t)cls << 32 | (uint64_t)i);
        slfm_object o = {0};
        random_point(&r, s, o.centre);
        o.radius = slfm_rng_range(&r, rlo, rhi);
        o.intensity = ilo + slfm_rng_uniform(&r) * (ihi - ilo);
        o.kind = o.radius > 0 ? SLFM_OBJ_SPHERE : SLFM_OBJ_POINT;
        if (hollow_every && i % hollow_every == hollow_every - 1) {
            o.kind = SLFM_OBJ_SHELL;
            o.inner_radius = o.radius * sqrt(0.9);
            o.radius *= sqrt(1.13);
        }
        if (slfm_object_list_push(l, &o) != 0)
            return -1;
    }
    return 0;
}

static int add_tubes(slfm_object_list *l, const slfm_rng *root, const sample_ctx *s, int n)
{
    for (int i = 0; i < n; i++) {
        slfm_rng r = slfm_rng_fork(root, (uint64_t)CLASS_TUBES << 32 | (uint64_t)i);
        slfm_object o = {.kind = SLFM_OBJ_TUBE};
        for (int k = 0; k < 3; k++)
            random_point(&r, s, o.ctrl[k]);
        o.radius = slfm_rng_range(&r, 1 * ref_pixel_um, 3 * ref_pixel_um);
        o.intensity = 20 + slfm_rng_uniform(&r) * 500;
        if (slfm_object_list_push(l, &o) != 0)
            return -1;
    }
    return 0;
}

int slfm_sample_generate(const slfm_sample_options *opt, const slfm_volume_geometry *g, float *volume,
                         json_t **meta)
{
    if (meta)
        *meta = NULL;
    const double density = opt->density_scale > 0 ? opt->density_scale : 1;
    if (!isfinite(density) || density > 1e4)
        return slfm_fail("sample: density scale %g must be in (0, 1e4]", density);
    const double overhang = opt->depth_overhang_um;
    if (!(overhang >= 0 && overhang <= 1000))
        return slfm_fail("sample: depth overhang %g um must be in [0, 1000]", overhang);
    if (opt->kind == SLFM_SAMPLE_BUBTUB &&
        !(opt->bubtub_blur_lo >= 0 && opt->bubtub_blur_lo <= opt->bubtub_blur_hi && opt->bubtub_blur_hi <= 10))
        return slfm_fail("sample: bubtub blur range %g..%g must satisfy 0 <= lo <= hi <= 10", opt->bubtub_blur_lo,
                         opt->bubtub_blur_hi);
    sample_ctx s = {.g = g,
                    .extent = {g->depth * g->z_step_um + 2 * overhang, g->height * g->pixel_um, g->width * g->pixel_um},
                    .origin_z = -overhang};
    /* Objects are placed over the voxels' extent, centred on voxel centres: shift by half a voxel. */
    s.scale = s.extent[0] * s.extent[1] * s.extent[2] / ref_volume_um3 * density;
    slfm_rng root;
    slfm_rng_seed(&root, opt->seed);
    slfm_rng counts = slfm_rng_fork(&root, 0);
    slfm_object_list l = {0};
    int nbeads = 0, nbubbles = 0, ntubes = 0, nbig = 0, rc = -1;
    double blur_s = 0, bead_r = opt->bead_radius_um < 0 ? 0.25 : opt->bead_radius_um;
    switch (opt->kind) {
    case SLFM_SAMPLE_BEADS:
        nbeads = class_count(&counts, &s, 3000, 3000, 1);
        if (add_balls(&l, &root, CLASS_BEADS, &s, nbeads, bead_r, bead_r, 40, 240, 0) != 0)
            goto out;
        break;
    case SLFM_SAMPLE_BUBBLES:
        nbubbles = class_count(&counts, &s, 150, 150, 1);
        if (add_balls(&l, &root, CLASS_BUBBLES, &s, nbubbles, 10 * ref_pixel_um, 25 * ref_pixel_um, 20, 220, 3) != 0)
            goto out;
        break;
    case SLFM_SAMPLE_TUBES:
        ntubes = class_count(&counts, &s, 90, 90, 1);
        if (add_tubes(&l, &root, &s, ntubes) != 0)
            goto out;
        break;
    case SLFM_SAMPLE_BUBTUB:
        ntubes = class_count(&counts, &s, 80, 100, 1);
        nbubbles = class_count(&counts, &s, 100, 200, 1);
        nbeads = class_count(&counts, &s, 1000, 5000, 1);
        nbig = class_count(&counts, &s, 50, 50, 0);
        if (add_tubes(&l, &root, &s, ntubes) != 0 ||
            add_balls(&l, &root, CLASS_BUBBLES, &s, nbubbles, 10 * ref_pixel_um, 25 * ref_pixel_um, 20, 220, 3) != 0 ||
            add_balls(&l, &root, CLASS_BEADS, &s, nbeads, 1 * ref_pixel_um, 5 * ref_pixel_um, 40, 240, 0) != 0 ||
            add_balls(&l, &root, CLASS_BIG_BEADS, &s, nbig, 8 * ref_pixel_um, 72 * ref_pixel_um, 40, 240, 0) != 0)
            goto out;
        {
            slfm_rng br = slfm_rng_fork(&root, CLASS_BLUR);
            blur_s = slfm_rng_range(&br, opt->bubtub_blur_lo, opt->bubtub_blur_hi);
        }
        break;
    default: slfm_fail("sample: unknown kind %d", (int)opt->kind); goto out;
    }
    /* Centre the placement box on the voxel grid (voxel centres at 0 .. (n-1) * size). */
    for (int i = 0; i < l.count; i++) {
        slfm_object *o = &l.items[i];
        const double shift[3] = {-0.5 * g->z_step_um, -0.5 * g->pixel_um, -0.5 * g->pixel_um};
        for (int k = 0; k < 3; k++) {
            o->centre[k] += shift[k];
            for (int c = 0; c < 3; c++)
                o->ctrl[c][k] += shift[k];
        }
    }
    memset(volume, 0, sizeof(float) * (size_t)g->depth * g->height * g->width);
    if (slfm_rasterize(&l, g, volume) != 0)
        goto out;
    double sigma_um[3] = {opt->blur_sigma_um[0], opt->blur_sigma_um[1], opt->blur_sigma_um[2]};
    if (blur_s > 0) {
        const double sb[3] = {blur_s * ref_z_um / 2, blur_s * ref_pixel_um, blur_s * ref_pixel_um};
        for (int k = 0; k < 3; k++)
            sigma_um[k] = sqrt(sigma_um[k] * sigma_um[k] + sb[k] * sb[k]);
    }
    const double sigma_vox[3] = {sigma_um[0] / g->z_step_um, sigma_um[1] / g->pixel_um, sigma_um[2] / g->pixel_um};
    if (slfm_gaussian_blur3d(volume, g->depth, g->height, g->width, sigma_vox) != 0)
        goto out;
    if (meta) {
        char seed[32];
        snprintf(seed, sizeof seed, "%llu", (unsigned long long)opt->seed);
        *meta = json_pack("{s:s, s:s, s:f, s:{s:i, s:i, s:i, s:i}, s:f, s:[f, f, f], s:f, s:f}", "kind",
                          slfm_sample_kind_name(opt->kind), "seed", seed, "density_scale", density, "counts",
                          "beads", nbeads, "bubbles", nbubbles, "tubes", ntubes, "big_beads", nbig,
                          "bead_radius_um", opt->kind == SLFM_SAMPLE_BEADS ? bead_r : -1, "blur_sigma_um",
                          sigma_um[0], sigma_um[1], sigma_um[2], "volume_um3",
                          g->depth * g->z_step_um * s.extent[1] * s.extent[2], "depth_overhang_um", overhang);
    }
    rc = 0;
out:
    slfm_object_list_free(&l);
    return rc;
}
