/* Scalar Debye field of an aplanatic objective, radially symmetric (see debye.h). */
#include "recon/debye.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>

struct slfm_debye {
    int nr, nodes;
    double dr_um, k, z_abs_max_um;
    double *cos_t;   /* [nodes] */
    double *table;   /* [nr][nodes]: w_q sin t_q sqrt(cos t_q) J0(k r_m sin t_q) / N */
};

void slfm_gauss_legendre(int n, double a, double b, double *x, double *w)
{
    const double mid = 0.5 * (a + b), half = 0.5 * (b - a);
    for (int i = 0; i < (n + 1) / 2; i++) {
        /* Tricomi's initial guess, then Newton on P_n. */
        double t = cos(M_PI * (i + 0.75) / (n + 0.5)), dp = 1;
        for (int it = 0; it < 100; it++) {
            double p0 = 1, p1 = t;
            for (int k = 2; k <= n; k++) {
                double p2 = ((2 * k - 1) * t * p1 - (k - 1) * p0) / k;
                p0 = p1;
                p1 = p2;
            }
            dp = n * (t * p1 - p0) / (t * t - 1);
            double step = p1 / dp;
            t -= step;
            if (fabs(step) < 1e-15)
                break;
        }
        /* Recompute the derivative at the converged node for the weight. */
        double p0 = 1, p1 = t;
        for (int k = 2; k <= n; k++) {
            double p2 = ((2 * k - 1) * t * p1 - (k - 1) * p0) / k;
            p0 = p1;
            p1 = p2;
        }
        dp = n * (t * p1 - p0) / (t * t - 1);
        double wt = 2 / ((1 - t * t) * dp * dp);
        x[i] = mid - half * t;
        x[n - 1 - i] = mid + half * t;
        w[i] = w[n - 1 - i] = half * wt;
    }
}

static double half_angle(const slfm_optics *o) { return asin(o->na / o->n); }

/* N = integral_0^alpha sqrt(cos t) sin t dt = (2/3)(1 - cos^1.5 alpha). */
static double norm_constant(double alpha) { return 2.0 / 3.0 * (1 - pow(cos(alpha), 1.5)); }

static int nodes_for(const slfm_optics *o, double r_um, double z_abs_um)
{
    const double alpha = half_angle(o), k = 2 * M_PI * o->n / o->wavelength_um;
    double phase = k * r_um * sin(alpha) + k * z_abs_um * (1 - cos(alpha));
    return (int)ceil(phase) + 48;
}

int slfm_debye_create(const slfm_optics *o, double r_max_um, double dr_um, double z_abs_max_um,
                      slfm_debye **out)
{
    *out = NULL;
    if (!(dr_um > 0) || !(r_max_um >= 0) || !(z_abs_max_um >= 0) || !isfinite(r_max_um) ||
        !isfinite(z_abs_max_um))
        return slfm_fail("debye: bad radial range (r_max %g um, dr %g um, |z| <= %g um)", r_max_um, dr_um,
                         z_abs_max_um);
    if (r_max_um / dr_um > 1e6)
        return slfm_fail("debye: %g radial samples is too many", r_max_um / dr_um);
    slfm_debye *d = calloc(1, sizeof *d);
    if (!d)
        return slfm_fail("debye: out of memory");
    const double alpha = half_angle(o);
    d->k = 2 * M_PI * o->n / o->wavelength_um;
    d->dr_um = dr_um;
    d->z_abs_max_um = z_abs_max_um;
    d->nr = (int)floor(r_max_um / dr_um) + 2;
    d->nodes = nodes_for(o, d->nr * dr_um, z_abs_max_um);
    double *t = malloc(sizeof *t * (size_t)d->nodes), *w = malloc(sizeof *w * (size_t)d->nodes);
    d->cos_t = malloc(sizeof *d->cos_t * (size_t)d->nodes);
    d->table = malloc(sizeof *d->table * (size_t)d->nr * d->nodes);
    if (!t || !w || !d->cos_t || !d->table) {
        free(t);
        free(w);
        slfm_debye_free(d);
        return slfm_fail("debye: out of memory for %d x %d quadrature table", d->nr, d->nodes);
    }
    slfm_gauss_legendre(d->nodes, 0, alpha, t, w);
    const double norm = norm_constant(alpha);
    for (int q = 0; q < d->nodes; q++) {
        d->cos_t[q] = cos(t[q]);
        w[q] *= sin(t[q]) * sqrt(d->cos_t[q]) / norm;
        t[q] = d->k * sin(t[q]); /* reuse: radial wavenumber */
    }
    const int nr = d->nr, nodes = d->nodes;
#pragma omp parallel for schedule(static)
    for (int m = 0; m < nr; m++) {
        double *row = d->table + (size_t)m * nodes;
        const double r = m * dr_um;
        for (int q = 0; q < nodes; q++)
            row[q] = w[q] * j0(t[q] * r);
    }
    free(t);
    free(w);
    *out = d;
    return 0;
}

void slfm_debye_free(slfm_debye *d)
{
    if (!d)
        return;
    free(d->cos_t);
    free(d->table);
    free(d);
}

int slfm_debye_count(const slfm_debye *d) { return d->nr; }
double slfm_debye_step_um(const slfm_debye *d) { return d->dr_um; }
int slfm_debye_nodes(const slfm_debye *d) { return d->nodes; }

int slfm_debye_radial(const slfm_debye *d, double z_um, int count, double complex *out)
{
    const int nodes = d->nodes;
    if (count > d->nr)
        return slfm_fail("debye: %d radii requested, the table has %d", count, d->nr);
    const double za = fabs(z_um);
    if (za > d->z_abs_max_um * (1 + 1e-12))
        return slfm_fail("debye: depth %g um beyond the table's %g um", z_um, d->z_abs_max_um);
    double *c = malloc(sizeof *c * 2 * (size_t)nodes);
    if (!c)
        return slfm_fail("debye: out of memory");
    /* Phase factors for |z|; U(-z) = conj(U(z)) because the rest of the integrand is real. */
    double *s = c + nodes;
    for (int q = 0; q < nodes; q++) {
        c[q] = cos(d->k * za * d->cos_t[q]);
        s[q] = sin(d->k * za * d->cos_t[q]);
    }
    for (int m = 0; m < count; m++) {
        const double *row = d->table + (size_t)m * nodes;
        double re = 0, im = 0;
#pragma omp simd reduction(+ : re, im)
        for (int q = 0; q < nodes; q++) {
            re += row[q] * c[q];
            im += row[q] * s[q];
        }
        out[m] = z_um < 0 ? re - I * im : re + I * im;
    }
    free(c);
    return 0;
}

double complex slfm_debye_point(const slfm_optics *o, double r_um, double z_um, int nodes)
{
    const double alpha = half_angle(o), k = 2 * M_PI * o->n / o->wavelength_um;
    if (nodes <= 0)
        nodes = nodes_for(o, fabs(r_um), fabs(z_um));
    double *t = malloc(sizeof *t * 2 * (size_t)nodes);
    if (!t)
        return NAN;
    double *w = t + nodes;
    slfm_gauss_legendre(nodes, 0, alpha, t, w);
    double re = 0, im = 0;
    for (int q = 0; q < nodes; q++) {
        double ct = cos(t[q]), st = sin(t[q]);
        double a = w[q] * sqrt(ct) * st * j0(k * r_um * st);
        re += a * cos(k * z_um * ct);
        im += a * sin(k * z_um * ct);
    }
    free(t);
    const double norm = norm_constant(alpha);
    return (re + I * im) / norm;
}

int slfm_debye_profile_direct(const slfm_optics *o, double z_um, double dr_um, int count, double complex *out)
{
    const double alpha = half_angle(o), k = 2 * M_PI * o->n / o->wavelength_um;
    const int nodes = nodes_for(o, count * dr_um, fabs(z_um));
    double *t = malloc(sizeof *t * 2 * (size_t)nodes);
    if (!t)
        return slfm_fail("debye: out of memory");
    double *w = t + nodes;
    slfm_gauss_legendre(nodes, 0, alpha, t, w);
    const double norm = norm_constant(alpha);
#pragma omp parallel for schedule(dynamic, 16)
    for (int m = 0; m < count; m++) {
        double re = 0, im = 0;
        for (int q = 0; q < nodes; q++) {
            double ct = cos(t[q]), st = sin(t[q]);
            double a = w[q] * sqrt(ct) * st * j0(k * m * dr_um * st);
            re += a * cos(k * z_um * ct);
            im += a * sin(k * z_um * ct);
        }
        out[m] = (re + I * im) / norm;
    }
    free(t);
    return 0;
}
