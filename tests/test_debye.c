/* The objective's field: Gauss-Legendre quadrature, the low-NA Airy limit (intensity FWHM 0.5145 lambda/NA),
 * the radial table against independent point evaluation, U(-z) = conj U(z), the 2-D pupil integral against the
 * radial Debye integral, Zernike polynomials (Noll order, orthonormality), and a Zernike defocus against a
 * physical defocus at low NA (which fixes the pupil's sign convention). */
#include "recon/debye.h"
#include "recon/error.h"
#include "recon/psf_model.h"
#include "recon/pupil_field.h"
#include "recon/zernike.h"
#include "tests/check.h"

#include <complex.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

static void test_gauss_legendre(void)
{
    double x[40], w[40];
    slfm_gauss_legendre(40, 0, 2, x, w);
    double s = 0, p = 0;
    for (int i = 0; i < 40; i++) {
        s += w[i] * cos(30 * x[i]);
        p += w[i] * pow(x[i], 21);
    }
    CHECK_CLOSE(s, sin(60.0) / 30, 1e-12);
    CHECK_CLOSE(p, pow(2, 22) / 22, 1e-12);
}

/* Intensity FWHM of |U(r, 0)|^2 by bisection on the half-maximum crossing. */
static double fwhm_um(const slfm_optics *o)
{
    double lo = 0, hi = o->wavelength_um / o->na; /* the first zero is at 0.61 lambda/NA */
    for (int it = 0; it < 60; it++) {
        double mid = 0.5 * (lo + hi);
        double complex u = slfm_debye_point(o, mid, 0, 0);
        if (creal(u * conj(u)) > 0.5)
            lo = mid;
        else
            hi = mid;
    }
    return lo + hi; /* 2 x the half width */
}

static slfm_optics objective(double na, double n)
{
    slfm_optics o;
    slfm_optics_preset("63x-1.4", &o);
    o.na = na;
    o.n = n;
    return o;
}

static void test_low_na_airy(void)
{
    slfm_optics o = objective(0.05, 1.0);
    double f = fwhm_um(&o);
    /* Airy: [2 J1(v)/v]^2 = 1/2 at v = 1.6163, FWHM = 2 * 1.6163 / (2 pi) lambda/NA = 0.51451 lambda/NA. */
    CHECK_CLOSE(f / (o.wavelength_um / o.na), 0.514497, 2e-3);
    /* And the whole profile is the Airy amplitude 2 J1(v)/v, v = k0 NA r, to NA^2-order corrections. */
    double worst = 0;
    for (int i = 1; i < 200; i++) {
        double r = i * 0.02 * o.wavelength_um / o.na, v = 2 * M_PI / o.wavelength_um * o.na * r;
        double airy = 2 * j1(v) / v;
        double complex u = slfm_debye_point(&o, r, 0, 0);
        if (fabs(creal(u) - airy) > worst)
            worst = fabs(creal(u) - airy);
        CHECK(fabs(cimag(u)) < 1e-12);
    }
    CHECK_MSG(worst < 2e-3, "low-NA field differs from the Airy amplitude by %g", worst);
    /* Normalisation: U(0, 0) = 1. */
    CHECK_CLOSE(creal(slfm_debye_point(&o, 0, 0, 0)), 1.0, 1e-12);
}

static void test_radial_table(void)
{
    slfm_optics o = objective(1.4, 1.515);
    const double dr = 0.01, rmax = 8, zmax = 4;
    slfm_debye *d;
    CHECK_MSG(slfm_debye_create(&o, rmax, dr, zmax, &d) == 0, "%s", slfm_error());
    if (!d)
        return;
    const int count = slfm_debye_count(d);
    CHECK(count >= (int)(rmax / dr));
    double complex *u = malloc(sizeof *u * count), *um = malloc(sizeof *u * count);
    const double zs[] = {0, 0.7, -0.7, 2.3, -4};
    for (size_t k = 0; k < sizeof zs / sizeof zs[0]; k++) {
        CHECK(slfm_debye_radial(d, zs[k], count, u) == 0);
        double worst = 0;
        for (int m = 0; m < count; m += 37) {
            /* The point evaluation integrates e^{i k z cos t} directly (no conjugation), with its own nodes. */
            double complex p = slfm_debye_point(&o, m * dr, zs[k], 0);
            if (cabs(p - u[m]) > worst)
                worst = cabs(p - u[m]);
        }
        CHECK_MSG(worst < 1e-9, "radial table vs point at z %g: %g", zs[k], worst);
        /* More nodes change nothing: the quadrature is converged. */
        double complex fine = slfm_debye_point(&o, 5.0, zs[k], 4 * slfm_debye_nodes(d));
        CHECK_MSG(cabs(fine - slfm_debye_point(&o, 5.0, zs[k], 0)) < 1e-10, "quadrature not converged at z %g",
                  zs[k]);
    }
    /* U(-z) = conj(U(z)), checked on the independent point evaluation. */
    for (int m = 0; m < 50; m++) {
        double r = m * 0.11;
        double complex a = slfm_debye_point(&o, r, 1.9, 0), b = slfm_debye_point(&o, r, -1.9, 0);
        CHECK(cabs(a - conj(b)) < 1e-12);
    }
    /* Defocus spreads the light: less on the axis, and the geometric edge at z tan(alpha). */
    CHECK(slfm_debye_radial(d, 2, count, u) == 0);
    double edge = 2 * tan(asin(1.4 / 1.515));
    int inside = (int)(0.8 * edge / dr), outside = (int)(1.25 * edge / dr);
    CHECK(outside < count);
    CHECK(cabs(u[0]) < 0.2);
    CHECK_MSG(pow(cabs(u[inside]), 2) > 10 * pow(cabs(u[outside]), 2), "|U| inside %g, outside %g", cabs(u[inside]),
              cabs(u[outside]));
    CHECK(slfm_debye_radial(d, 5, count, um) != 0); /* beyond the table's depth */
    free(u);
    free(um);
    slfm_debye_free(d);
}

/* The generator's field window: radial Debye (interpolated) vs the 2-D pupil quadrature (NUFFT), perfect pupil. */
static void test_pupil_matches_debye(void)
{
    slfm_optics o;
    slfm_optics_preset("63x-1.4", &o);
    slfm_psf_options opt;
    slfm_psf_options_default(&opt);
    slfm_psf_tuning radial, pupil;
    slfm_psf_tuning_default(&radial);
    slfm_psf_tuning_default(&pupil);
    pupil.pupil_quadrature = true;
    enum { HALF = 60, SIDE = 2 * HALF + 1 };
    float *a = malloc(sizeof *a * SIDE * SIDE), *b = malloc(sizeof *b * SIDE * SIDE);
    const double zs[] = {0, 1.5, -3};
    for (size_t k = 0; k < 3; k++) {
        CHECK(slfm_psf_objective_intensity(&o, &opt, &radial, zs[k], HALF, a) == 0);
        CHECK(slfm_psf_objective_intensity(&o, &opt, &pupil, zs[k], HALF, b) == 0);
        float peak = 0, worst = 0;
        for (int i = 0; i < SIDE * SIDE; i++) {
            if (a[i] > peak)
                peak = a[i];
            if (fabsf(a[i] - b[i]) > worst)
                worst = fabsf(a[i] - b[i]);
        }
        CHECK_MSG(worst < 1e-4 * peak, "z %g: pupil quadrature vs Debye differ by %g of the peak", zs[k],
                  worst / peak);
        printf("objective intensity at z %g: pupil quadrature vs radial Debye, max difference %.2e of the peak\n",
               zs[k], worst / peak);
        if (zs[k] == 0)
            CHECK_CLOSE(a[HALF * SIDE + HALF], 1.0, 1e-6);
    }
    free(a);
    free(b);
}

static void test_zernike(void)
{
    /* Noll's table: j -> (n, m). */
    const int expect[12][2] = {{0, 0}, {0, 0}, {1, 1}, {1, -1}, {2, 0}, {2, -2}, {2, 2}, {3, -1}, {3, 1}, {3, -3}, {3, 3}, {4, 0}};
    for (int j = 1; j <= 11; j++) {
        int n, m;
        slfm_zernike_noll(j, &n, &m);
        CHECK_MSG(n == expect[j][0] && m == expect[j][1], "Noll %d -> (%d, %d)", j, n, m);
    }
    CHECK_CLOSE(slfm_zernike(4, 0.5, 0.3), sqrt(3) * (2 * 0.25 - 1), 1e-12);
    CHECK_CLOSE(slfm_zernike(11, 0.7, 1.0), sqrt(5) * (6 * pow(0.7, 4) - 6 * 0.49 + 1), 1e-12);
    CHECK_CLOSE(slfm_zernike(8, 0.6, 0.4), sqrt(8) * (3 * 0.216 - 2 * 0.6) * cos(0.4), 1e-12);
    /* Orthonormal over the unit disc: mean of Z_i Z_j = delta_ij (polar Gauss-Legendre x uniform phi). */
    enum { NR = 40, NP = 80, J = 22 };
    double x[NR], w[NR];
    slfm_gauss_legendre(NR, 0, 1, x, w);
    double worst = 0;
    for (int i = 1; i <= J; i++)
        for (int j = i; j <= J; j++) {
            double s = 0;
            for (int a = 0; a < NR; a++)
                for (int p = 0; p < NP; p++) {
                    double phi = 2 * M_PI * p / NP;
                    s += w[a] * x[a] * slfm_zernike(i, x[a], phi) * slfm_zernike(j, x[a], phi);
                }
            s *= 2 * M_PI / NP / M_PI; /* divide by the disc's area */
            double e = fabs(s - (i == j));
            if (e > worst)
                worst = e;
        }
    CHECK_MSG(worst < 1e-10, "Zernike orthonormality off by %g", worst);
}

/* At low NA a physical defocus z is the Zernike defocus c4 = -k z sin^2(alpha) / (8 pi sqrt 3) waves (phase
 * k z cos t ~ const - k z sin^2(alpha) rho^2 / 2 = const + 2 pi c4 sqrt(3) 2 rho^2): the fields agree up to a
 * constant phase, and with the opposite sign they do not. */
static void test_zernike_defocus_sign(void)
{
    slfm_optics o = objective(0.1, 1.0);
    const double z = 200, k = 2 * M_PI * o.n / o.wavelength_um, s2 = pow(o.na / o.n, 2);
    double coef[SLFM_ZERNIKE_MAX + 1] = {0};
    coef[4] = -k * z * s2 / (8 * M_PI * sqrt(3));
    CHECK(fabs(coef[4]) > 0.3); /* several waves of defocus: a real test of the sign */
    enum { HALF = 60, SIDE = 2 * HALF + 1 };
    const double dx = 0.1 * o.wavelength_um / o.na;
    float complex *phys = malloc(sizeof *phys * SIDE * SIDE), *zern = malloc(sizeof *zern * SIDE * SIDE);
    slfm_pupil_field *pp = NULL, *pz = NULL;
    CHECK(slfm_pupil_field_create(&o, NULL, 0, dx, HALF, &pp) == 0);
    CHECK(slfm_pupil_field_create(&o, coef, SLFM_ZERNIKE_MAX, dx, HALF, &pz) == 0);
    CHECK(slfm_pupil_field_eval(pp, z, HALF, phys) == 0);
    CHECK(slfm_pupil_field_eval(pz, 0, HALF, zern) == 0);
    double complex dot = 0;
    double na = 0, nb = 0;
    for (int i = 0; i < SIDE * SIDE; i++) {
        dot += conj(phys[i]) * zern[i];
        na += crealf(phys[i] * conjf(phys[i]));
        nb += crealf(zern[i] * conjf(zern[i]));
    }
    double match = cabs(dot) / sqrt(na * nb);
    CHECK_MSG(match > 0.995, "Zernike defocus vs physical defocus: overlap %g", match);
    coef[4] = -coef[4];
    slfm_pupil_field_free(pz);
    CHECK(slfm_pupil_field_create(&o, coef, SLFM_ZERNIKE_MAX, dx, HALF, &pz) == 0);
    CHECK(slfm_pupil_field_eval(pz, 0, HALF, zern) == 0);
    dot = 0;
    nb = 0;
    for (int i = 0; i < SIDE * SIDE; i++) {
        dot += conj(phys[i]) * zern[i];
        nb += crealf(zern[i] * conjf(zern[i]));
    }
    CHECK_MSG(cabs(dot) / sqrt(na * nb) < 0.9, "the opposite defocus sign matches too: %g", cabs(dot) / sqrt(na * nb));
    slfm_pupil_field_free(pp);
    slfm_pupil_field_free(pz);
    free(phys);
    free(zern);
}

/* "profile NA n lambda z_um r_max_um count": prints "r Re(U) Im(U)" for the Python cross-check. */
static int print_profile(char **argv)
{
    slfm_optics o = objective(atof(argv[2]), atof(argv[3]));
    o.wavelength_um = atof(argv[4]);
    const double z = atof(argv[5]), rmax = atof(argv[6]);
    const int count = atoi(argv[7]);
    slfm_debye *d;
    const double dr = rmax / (count - 1);
    if (slfm_debye_create(&o, rmax, dr, fabs(z), &d) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    double complex *u = malloc(sizeof *u * slfm_debye_count(d));
    if (slfm_debye_radial(d, z, count, u) != 0)
        return 1;
    for (int m = 0; m < count; m++)
        printf("%.12g %.15g %.15g\n", m * dr, creal(u[m]), cimag(u[m]));
    free(u);
    slfm_debye_free(d);
    return 0;
}

int main(int argc, char **argv)
{
    if (argc == 8 && strcmp(argv[1], "profile") == 0)
        return print_profile(argv);
    test_gauss_legendre();
    test_low_na_airy();
    test_radial_table();
    test_pupil_matches_debye();
    test_zernike();
    test_zernike_defocus_sign();
    return check_exit();
}
