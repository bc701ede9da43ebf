/* The simulator's projector-backed forward model (sim/forward.c) against an independent direct model:
 * a PSF of all 169 views whose kernels are weighted shifted deltas (parallax u * (d - 1), v * (d - 1)),
 * so each view is a sum of shifted planes; the direct model shifts and sums in the spatial domain and
 * resizes with recon's bilinear plan. Checks the page order (u + c) * nnum + (v + c), the measurement
 * grid, a whole measurement through both, and the PSF view-count check. */
#include "recon/error.h"
#include "recon/psf.h"
#include "recon/resample.h"
#include "sim/forward.h"
#include "sim/sample.h"
#include "tests/check.h"

#include <string.h>

enum { NNUM = 13, DEPTH = 3, ROWS = 4, COLS = 5, R = 6 };

static float view_weight(int u, int v) { return (float)exp(-(u * u + v * v) / 8.0); }

static slfm_psf *shift_psf(const slfm_optics *o)
{
    const int all = NNUM * NNUM;
    slfm_view views[NNUM * NNUM];
    CHECK_INT(slfm_views_select(NNUM, NNUM, views, all), all);
    double z[DEPTH];
    int radius[DEPTH];
    for (int d = 0; d < DEPTH; d++) {
        z[d] = o->z_min_um + d * o->z_step_um;
        radius[d] = R;
    }
    slfm_psf *psf;
    if (slfm_psf_alloc(o, all, views, DEPTH, z, radius, &psf) != 0)
        return NULL;
    for (int a = 0; a < all; a++)
        for (int d = 0; d < DEPTH; d++) {
            float *k = (float *)slfm_psf_kernel(psf, a, d);
            const int u = psf->views[a].u, v = psf->views[a].v, sy = u * (d - 1), sx = v * (d - 1);
            k[(R + sy) * (2 * R + 1) + R + sx] = view_weight(u, v);
        }
    slfm_psf_update_centroids(psf);
    return psf;
}

static void direct_forward(const float *vol, int h, int w, int mh, int mw, float *views)
{
    slfm_resize_plan plan;
    CHECK(slfm_resize_plan_init(&plan, h, w, mh, mw) == 0);
    float *full = malloc(sizeof(float) * h * w);
    for (int U = 0; U < NNUM; U++)
        for (int V = 0; V < NNUM; V++) {
            const int u = U - NNUM / 2, v = V - NNUM / 2;
            memset(full, 0, sizeof(float) * h * w);
            for (int d = 0; d < DEPTH; d++)
                for (int y = 0; y < h; y++)
                    for (int x = 0; x < w; x++) {
                        int yy = y - u * (d - 1), xx = x - v * (d - 1);
                        if (yy >= 0 && yy < h && xx >= 0 && xx < w)
                            full[y * w + x] += view_weight(u, v) * vol[((size_t)d * h + yy) * w + xx];
                    }
            slfm_resize_forward(&plan, full, 1, views + (size_t)(U * NNUM + V) * mh * mw);
        }
    free(full);
    slfm_resize_plan_free(&plan);
}

int main(void)
{
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    slfm_psf *psf = shift_psf(&o);
    CHECK(psf != NULL);
    if (!psf)
        return check_exit();
    const int h = ROWS * NNUM, w = COLS * NNUM, mh = ROWS * 3, mw = COLS * 3;
    slfm_sim_forward f;
    CHECK_MSG(slfm_sim_forward_from_psf(psf, h, w, 0, &f) == 0, "%s", slfm_error());
    CHECK_INT(f.mheight, mh);
    CHECK_INT(f.mwidth, mw);
    CHECK_INT(f.depth, DEPTH);
    /* A bubtub-like sample on this grid. */
    slfm_volume_geometry g = {.depth = DEPTH, .height = h, .width = w, .pixel_um = slfm_optics_volume_pixel_um(&o),
                              .z_step_um = o.z_step_um};
    float *vol = malloc(sizeof(float) * DEPTH * h * w);
    slfm_sample_options so;
    slfm_sample_options_default(&so);
    so.kind = SLFM_SAMPLE_BUBTUB;
    so.density_scale = 300;
    CHECK(slfm_sample_generate(&so, &g, vol, NULL) == 0);
    const size_t vlen = (size_t)NNUM * NNUM * mh * mw;
    float *a = malloc(sizeof(float) * vlen), *b = malloc(sizeof(float) * vlen);
    CHECK(f.forward(f.ctx, vol, a) == 0);
    direct_forward(vol, h, w, mh, mw, b);
    double worst = 0, scale = 0;
    for (size_t i = 0; i < vlen; i++) {
        worst = fmax(worst, fabs(a[i] - b[i]));
        scale = fmax(scale, fabs(b[i]));
    }
    CHECK(scale > 0);
    CHECK_MSG(worst <= 1e-4 * scale, "projector forward vs direct: max error %g of %g", worst, scale);

    /* A whole noiseless measurement through the projector: the centre frame's realigned centre view is
     * the direct model's centre view at the centre phase, in photons. */
    slfm_measure_options mo;
    slfm_measure_options_default(&mo);
    mo.noiseless = true;
    slfm_measurement m;
    CHECK_MSG(slfm_measure(&o, &f, vol, &mo, &m) == 0, "%s", slfm_error());
    const int c = NNUM / 2, centre = c * NNUM + c;
    worst = 0;
    /* Frame t = 8 is phase 4 (centre); pixel (c, c) behind lenslet (p, q) is view (0,0)[3p+1][3q+1]. */
    for (int p = 0; p < ROWS; p++)
        for (int q = 0; q < COLS; q++) {
            double e = m.expected[(size_t)8 * h * w + (size_t)(p * NNUM + c) * w + q * NNUM + c];
            double want = b[(size_t)centre * mh * mw + (size_t)(3 * p + 1) * mw + 3 * q + 1] * m.photon_scale;
            worst = fmax(worst, fabs(e - want) / (1 + want));
        }
    CHECK_MSG(worst < 1e-3, "measurement vs direct centre view: %g", worst);
    slfm_measurement_free(&m);
    slfm_sim_forward_free(&f);

    /* A PSF of the 49 selected views cannot make raw frames. */
    slfm_view v49[49];
    CHECK_INT(slfm_views_select(NNUM, 4, v49, 49), 49);
    double z[DEPTH] = {-0.5, 0, 0.5};
    int radius[DEPTH] = {1, 1, 1};
    slfm_psf *small;
    CHECK(slfm_psf_alloc(&o, 49, v49, DEPTH, z, radius, &small) == 0);
    CHECK(slfm_sim_forward_from_psf(small, h, w, 0, &f) != 0);
    CHECK(strstr(slfm_error(), "169") != NULL);
    slfm_psf_free(small);
    CHECK(slfm_sim_forward_from_psf(psf, h + 1, w, 0, &f) != 0);
    slfm_psf_free(psf);
    free(vol);
    free(a);
    free(b);
    return check_exit();
}
