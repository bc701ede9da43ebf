/* Defocus and reference-shift removal, clamping and smoothing of view shifts (see shift_field.h). */
#include "recon/shift_field.h"

#include <math.h>
#include <string.h>

double slfm_shift_remove_defocus(const slfm_view *views, int nviews, int ref, const float *weights,
                                 bool remove_defocus, float *shift, int stride)
{
    /* The common shift t: the reference view's, or (ref < 0) the one fitted jointly with kappa. */
    double ty = 0, tx = 0, u0 = 0, v0 = 0;
    if (ref >= 0) {
        ty = shift[(size_t)ref * stride];
        tx = shift[(size_t)ref * stride + 1];
        u0 = views[ref].u;
        v0 = views[ref].v;
    } else {
        /* least squares s_a ~ t + kappa (u_a, v_a): centre (u, v) and s on their weighted means */
        double sw = 0, su = 0, sv = 0, sy = 0, sx = 0;
        for (int a = 0; a < nviews; a++) {
            const double w = weights ? weights[a] : 1.0;
            if (!(w > 0))
                continue;
            sw += w;
            su += w * views[a].u;
            sv += w * views[a].v;
            sy += w * shift[(size_t)a * stride];
            sx += w * shift[(size_t)a * stride + 1];
        }
        if (sw > 0) {
            u0 = su / sw;
            v0 = sv / sw;
            ty = sy / sw;
            tx = sx / sw;
        }
    }
    for (int a = 0; a < nviews; a++) {
        shift[(size_t)a * stride] = (float)(shift[(size_t)a * stride] - ty);
        shift[(size_t)a * stride + 1] = (float)(shift[(size_t)a * stride + 1] - tx);
    }
    double num = 0, den = 0;
    for (int a = 0; a < nviews; a++) {
        const double w = weights ? weights[a] : 1.0;
        if (!(w > 0))
            continue;
        const double u = views[a].u - u0, v = views[a].v - v0;
        num += w * (u * shift[(size_t)a * stride] + v * shift[(size_t)a * stride + 1]);
        den += w * (u * u + v * v);
    }
    const double kappa = den > 0 ? num / den : 0;
    if (remove_defocus)
        for (int a = 0; a < nviews; a++) {
            const double u = views[a].u - u0, v = views[a].v - v0;
            shift[(size_t)a * stride] = (float)(shift[(size_t)a * stride] - kappa * u);
            shift[(size_t)a * stride + 1] = (float)(shift[(size_t)a * stride + 1] - kappa * v);
        }
    return kappa;
}

int slfm_shift_clamp(float *shift, int count, int stride, double max_shift)
{
    int clamped = 0;
    for (int i = 0; i < count; i++) {
        float *s = shift + (size_t)i * stride;
        const double r = hypot(s[0], s[1]);
        if (r > max_shift) {
            const double f = max_shift / r;
            s[0] = (float)(s[0] * f);
            s[1] = (float)(s[1] * f);
            clamped++;
        }
    }
    return clamped;
}

void slfm_shift_smooth(float *map, const float *weights, int gh, int gw, int passes, float *tmp)
{
    static const double k[3] = {1, 2, 1};
    for (int p = 0; p < passes; p++) {
        for (int i = 0; i < gh; i++)
            for (int j = 0; j < gw; j++) {
                double sy = 0, sx = 0, sw = 0;
                for (int di = -1; di <= 1; di++)
                    for (int dj = -1; dj <= 1; dj++) {
                        const int y = i + di, x = j + dj;
                        if (y < 0 || y >= gh || x < 0 || x >= gw)
                            continue;
                        const double w = k[di + 1] * k[dj + 1] * (weights ? weights[y * gw + x] : 1.0);
                        if (!(w > 0))
                            continue;
                        sy += w * map[(y * gw + x) * 2];
                        sx += w * map[(y * gw + x) * 2 + 1];
                        sw += w;
                    }
                tmp[(i * gw + j) * 2] = sw > 0 ? (float)(sy / sw) : 0.0f;
                tmp[(i * gw + j) * 2 + 1] = sw > 0 ? (float)(sx / sw) : 0.0f;
            }
        memcpy(map, tmp, sizeof(float) * (size_t)gh * gw * 2);
    }
}
