/* DAO against exactly rendered, spatially varying view displacements: 49 views of a Gaussian-spot
 * texture, the model displaced by a pure defocus kappa (u, v), the measurement by the same plus an
 * aberration field that varies linearly across the field (with no defocus or centre-view part, so it is
 * what DAO must recover). Checks: the tile maps at the window centres recover the field within 0.12
 * samples (smoothing off), the warped measurement matches the model far better than before, a constant
 * field survives smoothing, 1 and 2 threads agree bit for bit, flat input gives zero maps, and the JSON
 * report has every view and tile. */
#include "recon/dao.h"
#include "recon/error.h"
#include "recon/shift_field.h"
#include "recon/views.h"
#include "tests/check.h"
#include "tests/shift_test_util.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

enum { H = 96, W = 90, NV = 49 };

typedef struct {
    float a[NV * 2], b[NV * 2], c[NV * 2]; /* field = a + b (y - H/2) / H + c (x - W/2) / W */
} field;

static void field_at(const field *f, int v, double y, double x, double s[2])
{
    const double ty = (y - H / 2.0) / H, tx = (x - W / 2.0) / W;
    for (int k = 0; k < 2; k++)
        s[k] = f->a[2 * v + k] + f->b[2 * v + k] * ty + f->c[2 * v + k] * tx;
}

static void render_field(const spot_texture *t, const slfm_view *view, double kappa, const field *f, int v,
                         float *img)
{
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            double s[2] = {0, 0};
            if (f)
                field_at(f, v, y, x, s);
            const double dy = kappa * view->u + s[0], dx = kappa * view->v + s[1];
            double val = 0.05;
            for (int i = 0; i < t->n; i++) {
                const double ey = y - t->y[i] - dy, ex = x - t->x[i] - dx;
                const double d2 = (ey * ey + ex * ex) / (2 * t->s[i] * t->s[i]);
                if (d2 < 30)
                    val += t->amp[i] * exp(-d2);
            }
            img[(size_t)y * W + x] = (float)val;
        }
}

static double rms_diff(const float *a, const float *b, int margin)
{
    double s = 0;
    int n = 0;
    for (int y = margin; y < H - margin; y++)
        for (int x = margin; x < W - margin; x++) {
            const double d = a[y * W + x] - b[y * W + x];
            s += d * d;
            n++;
        }
    return sqrt(s / n);
}

int main(void)
{
    slfm_view views[NV];
    CHECK_INT(slfm_views_select(13, 4, views, NV), NV);
    field f;
    slfm_rng r;
    slfm_rng_seed(&r, 21);
    for (int i = 0; i < NV * 2; i++) {
        f.a[i] = (float)slfm_rng_range(&r, -1, 1);
        f.b[i] = (float)slfm_rng_range(&r, -0.8, 0.8);
        f.c[i] = (float)slfm_rng_range(&r, -0.8, 0.8);
    }
    /* make the field pure aberration: no centre-view shift, no defocus part, anywhere */
    slfm_shift_remove_defocus(views, NV, 0, NULL, true, f.a, 2);
    slfm_shift_remove_defocus(views, NV, 0, NULL, true, f.b, 2);
    slfm_shift_remove_defocus(views, NV, 0, NULL, true, f.c, 2);

    spot_texture tex;
    texture_init(&tex, 300, H, W, 4);
    const size_t plane = (size_t)H * W;
    float *model = malloc(sizeof(float) * plane * NV), *meas = malloc(sizeof(float) * plane * NV);
    float *warped = malloc(sizeof(float) * plane);
    const double kappa = 0.25;
    for (int v = 0; v < NV; v++) {
        render_field(&tex, &views[v], kappa, NULL, v, model + v * plane);
        render_field(&tex, &views[v], kappa, &f, v, meas + v * plane);
    }

    slfm_dao_options o;
    slfm_dao_options_default(&o);
    o.tiles = 3;
    o.smooth_passes = 0;
    o.threads = 2;
    slfm_dao *d;
    CHECK(slfm_dao_create(views, NV, H, W, &o, &d) == 0);
    CHECK(slfm_dao_estimate(d, model, meas) == 0);
    const double *ny = slfm_dao_nodes_y(d), *nx = slfm_dao_nodes_x(d);
    double worst = 0, field_rms = 0;
    for (int v = 0; v < NV; v++) {
        const float *m = slfm_dao_map(d, v);
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++) {
                double s[2];
                field_at(&f, v, ny[i], nx[j], s);
                for (int k = 0; k < 2; k++) {
                    worst = fmax(worst, fabs(m[(i * 3 + j) * 2 + k] - s[k]));
                    field_rms += s[k] * s[k];
                }
            }
    }
    field_rms = sqrt(field_rms / (NV * 9));
    fprintf(stderr, "dao: worst map error %.4f samples (field rms %.3f), applied rms %.3f\n", worst, field_rms,
            slfm_dao_rms(d));
    CHECK_MSG(worst < 0.12, "dao map error %g", worst);
    double before = 0, after = 0;
    for (int v = 1; v < NV; v++) {
        slfm_dao_warp(d, v, meas + v * plane, warped);
        before += rms_diff(meas + v * plane, model + v * plane, 6);
        after += rms_diff(warped, model + v * plane, 6);
    }
    fprintf(stderr, "dao: rms (measured - model) %.4f before warping, %.4f after\n", before / (NV - 1),
            after / (NV - 1));
    CHECK(after < 0.15 * before);
    json_t *j = slfm_dao_maps_json(d);
    CHECK(j && json_array_size(json_object_get(j, "views")) == NV);
    CHECK(json_array_size(json_object_get(json_array_get(json_object_get(j, "views"), 5), "applied")) == 9);
    json_decref(j);

    /* thread independence */
    float *maps2 = malloc(sizeof(float) * NV * 18);
    for (int v = 0; v < NV; v++)
        memcpy(maps2 + v * 18, slfm_dao_map(d, v), sizeof(float) * 18);
    slfm_dao *d1;
    o.threads = 1;
    CHECK(slfm_dao_create(views, NV, H, W, &o, &d1) == 0);
    CHECK(slfm_dao_estimate(d1, model, meas) == 0);
    for (int v = 0; v < NV; v++)
        CHECK(memcmp(maps2 + v * 18, slfm_dao_map(d1, v), sizeof(float) * 18) == 0);
    slfm_dao_free(d1);

    /* a constant (per view) field survives smoothing */
    field g;
    memcpy(g.a, f.a, sizeof g.a);
    memset(g.b, 0, sizeof g.b);
    memset(g.c, 0, sizeof g.c);
    for (int v = 0; v < NV; v++)
        render_field(&tex, &views[v], kappa, &g, v, meas + v * plane);
    o.smooth_passes = 2;
    CHECK(slfm_dao_create(views, NV, H, W, &o, &d1) == 0);
    CHECK(slfm_dao_estimate(d1, model, meas) == 0);
    worst = 0;
    for (int v = 0; v < NV; v++)
        for (int t = 0; t < 9; t++)
            for (int k = 0; k < 2; k++)
                worst = fmax(worst, fabs(slfm_dao_map(d1, v)[t * 2 + k] - g.a[2 * v + k]));
    fprintf(stderr, "dao: constant field through smoothing: worst error %.4f samples\n", worst);
    CHECK_MSG(worst < 0.05, "smoothed constant field error %g", worst);

    /* flat measurement: no confidence, no correction, warp is a copy */
    for (size_t i = 0; i < plane * NV; i++)
        meas[i] = 3;
    CHECK(slfm_dao_estimate(d1, model, meas) == 0);
    for (int v = 0; v < NV; v++)
        for (int t = 0; t < 9; t++)
            CHECK(slfm_dao_map(d1, v)[2 * t] == 0 && slfm_dao_map(d1, v)[2 * t + 1] == 0 &&
                  slfm_dao_confidence(d1, v)[t] == 0);
    slfm_dao_warp(d1, 3, meas + 3 * plane, warped);
    CHECK(memcmp(warped, meas + 3 * plane, sizeof(float) * plane) == 0);
    slfm_dao_free(d1);

    /* options */
    o.max_shift = 40;
    CHECK(slfm_dao_create(views, NV, H, W, &o, &d1) != 0 && strstr(slfm_error(), "max_shift"));
    slfm_dao_free(d);
    free(maps2);
    free(model);
    free(meas);
    free(warped);
    return check_exit();
}
