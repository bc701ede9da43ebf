#include "sim/motion.h"

#include "recon/error.h"
#include "recon/rng.h"

#include <math.h>
#include <string.h>

void slfm_motion_options_default(slfm_motion_options *o)
{
    memset(o, 0, sizeof *o);
    o->rigid_angle_deg = NAN;
    o->seed = 1;
}

static double field_raw(const slfm_motion *m, int c, double y, double x)
{
    double s = 0;
    for (int k = 0; k < SLFM_MOTION_MODES; k++)
        s += m->amp[c][k] * sin(2 * M_PI * (m->ky[c][k] * y + m->kx[c][k] * x) + m->phase[c][k]);
    return s;
}

int slfm_motion_init(const slfm_motion_options *opt, int frames, int height, int width, slfm_motion *m)
{
    memset(m, 0, sizeof *m);
    if (frames < 1 || height < 1 || width < 1)
        return slfm_fail("motion: invalid frames %d or field %dx%d", frames, height, width);
    if (!isfinite(opt->rigid_px) || opt->rigid_px < 0 || !isfinite(opt->nonrigid_px) || opt->nonrigid_px < 0 ||
        opt->rigid_px > 10000 || opt->nonrigid_px > 10000)
        return slfm_fail("motion: displacements (rigid %g, non-rigid %g px) must be in [0, 10000]", opt->rigid_px,
                         opt->nonrigid_px);
    m->frames = frames;
    m->height = height;
    m->width = width;
    m->rigid_px = opt->rigid_px;
    m->nonrigid_px = opt->nonrigid_px;
    slfm_rng root, r;
    slfm_rng_seed(&root, opt->seed);
    r = slfm_rng_fork(&root, 0x6d6f74696f6eull); /* "motion" */
    const double angle = slfm_rng_range(&r, 0, 2 * M_PI);
    m->rigid_angle_rad = isfinite(opt->rigid_angle_deg) ? opt->rigid_angle_deg * M_PI / 180 : angle;
    const double fov = fmax(height, width);
    for (int c = 0; c < 2; c++)
        for (int k = 0; k < SLFM_MOTION_MODES; k++) {
            const double wavelength = fov * slfm_rng_range(&r, 0.5, 2.0), dir = slfm_rng_range(&r, 0, 2 * M_PI);
            m->ky[c][k] = sin(dir) / wavelength;
            m->kx[c][k] = cos(dir) / wavelength;
            m->amp[c][k] = slfm_rng_range(&r, 0.5, 1.0);
            m->phase[c][k] = slfm_rng_range(&r, 0, 2 * M_PI);
        }
    /* Normalise max |phi| over the field (64 x 64 samples) to 1. */
    double peak = 0;
    for (int i = 0; i <= 64; i++)
        for (int j = 0; j <= 64; j++) {
            double y = (height - 1) * i / 64.0, x = (width - 1) * j / 64.0;
            peak = fmax(peak, hypot(field_raw(m, 0, y, x), field_raw(m, 1, y, x)));
        }
    m->norm = peak > 0 ? 1 / peak : 0;
    return 0;
}

bool slfm_motion_is_static(const slfm_motion *m)
{
    return m->frames < 2 || (m->rigid_px == 0 && m->nonrigid_px == 0);
}

static double time_profile(const slfm_motion *m, int t)
{
    const double tc = (m->frames - 1) / 2.0;
    return tc > 0 ? (t - tc) / tc : 0;
}

void slfm_motion_displacement(const slfm_motion *m, int t, double y, double x, double *dy, double *dx)
{
    const double s = time_profile(m, t);
    *dy = s * (m->rigid_px * sin(m->rigid_angle_rad) + m->nonrigid_px * m->norm * field_raw(m, 0, y, x));
    *dx = s * (m->rigid_px * cos(m->rigid_angle_rad) + m->nonrigid_px * m->norm * field_raw(m, 1, y, x));
}

int slfm_motion_warp(const slfm_motion *m, int t, const float *volume, int depth, float *out)
{
    const int H = m->height, W = m->width;
    const size_t plane = (size_t)H * W;
    if (t < 0 || t >= m->frames)
        return slfm_fail("motion: frame %d outside the cycle of %d", t, m->frames);
    const bool rigid = m->nonrigid_px == 0;
    double rdy = 0, rdx = 0;
    slfm_motion_displacement(m, t, 0, 0, &rdy, &rdx);
#pragma omp parallel for schedule(static)
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            double dy = rdy, dx = rdx;
            if (!rigid)
                slfm_motion_displacement(m, t, y, x, &dy, &dx);
            const double sy = y - dy, sx = x - dx;
            const int iy = (int)floor(sy), ix = (int)floor(sx);
            const double fy = sy - iy, fx = sx - ix;
            const double wts[4] = {(1 - fy) * (1 - fx), (1 - fy) * fx, fy * (1 - fx), fy * fx};
            const int ys[4] = {iy, iy, iy + 1, iy + 1}, xs[4] = {ix, ix + 1, ix, ix + 1};
            for (int z = 0; z < depth; z++) {
                const float *src = volume + (size_t)z * plane;
                double acc = 0;
                for (int k = 0; k < 4; k++)
                    if (wts[k] != 0 && ys[k] >= 0 && ys[k] < H && xs[k] >= 0 && xs[k] < W)
                        acc += wts[k] * src[(size_t)ys[k] * W + xs[k]];
                out[(size_t)z * plane + (size_t)y * W + x] = (float)acc;
            }
        }
    return 0;
}

json_t *slfm_motion_to_json(const slfm_motion *m, const int *order)
{
    json_t *j = json_object(), *frames = json_array(), *modes = json_array();
    json_object_set_new(j, "model", json_string("d(y,x,t) = (t-tc)/tc * (rigid_px*(sin a, cos a) + "
                                                "nonrigid_px*phi(y,x)), volume pixels (dy, dx), lateral"));
    json_object_set_new(j, "rigid_px", json_real(m->rigid_px));
    json_object_set_new(j, "rigid_angle_deg", json_real(m->rigid_angle_rad * 180 / M_PI));
    json_object_set_new(j, "nonrigid_px", json_real(m->nonrigid_px));
    json_object_set_new(j, "field_norm", json_real(m->norm));
    for (int c = 0; c < 2; c++)
        for (int k = 0; k < SLFM_MOTION_MODES; k++)
            json_array_append_new(modes, json_pack("{s:s, s:f, s:f, s:f, s:f}", "component", c ? "dx" : "dy", "amp",
                                                   m->amp[c][k], "ky", m->ky[c][k], "kx", m->kx[c][k], "phase",
                                                   m->phase[c][k]));
    json_object_set_new(j, "field_modes", modes);
    for (int t = 0; t < m->frames; t++) {
        double dy, dx, peak = 0;
        slfm_motion_displacement(m, t, 0, 0, &dy, &dx);
        const double rdy = time_profile(m, t) * m->rigid_px * sin(m->rigid_angle_rad);
        const double rdx = time_profile(m, t) * m->rigid_px * cos(m->rigid_angle_rad);
        for (int i = 0; i <= 16; i++)
            for (int k = 0; k <= 16; k++) {
                slfm_motion_displacement(m, t, (m->height - 1) * i / 16.0, (m->width - 1) * k / 16.0, &dy, &dx);
                peak = fmax(peak, hypot(dy, dx));
            }
        json_array_append_new(frames, json_pack("{s:i, s:i, s:[f, f], s:f}", "t", t, "phase", order ? order[t] : -1,
                                                "rigid_px", rdy, rdx, "peak_px", peak));
    }
    json_object_set_new(j, "frames", frames);
    return j;
}
