/* Zernike polynomials, Noll ordering (see zernike.h). */
#include "recon/zernike.h"

#include <math.h>
#include <string.h>

void slfm_zernike_noll(int j, int *n_out, int *m_out)
{
    /* Walk the rows of the Zernike pyramid: row n holds n + 1 indices. */
    int n = 0, rest = j - 1;
    while (rest > n) {
        n++;
        rest -= n;
    }
    /* Within a row |m| grows in steps of 2 from n mod 2; even j carry cos (m > 0), odd j sin (m < 0). */
    int am = (n % 2) + 2 * ((rest + ((n + 1) % 2)) / 2);
    *n_out = n;
    *m_out = (j % 2 == 0) ? am : -am;
}

static double factorial(int k)
{
    double f = 1;
    for (int i = 2; i <= k; i++)
        f *= i;
    return f;
}

static double radial(int n, int am, double rho)
{
    double r = 0;
    for (int s = 0; s <= (n - am) / 2; s++) {
        double c = factorial(n - s) / (factorial(s) * factorial((n + am) / 2 - s) * factorial((n - am) / 2 - s));
        r += ((s % 2) ? -c : c) * pow(rho, n - 2 * s);
    }
    return r;
}

double slfm_zernike(int j, double rho, double phi)
{
    int n, m;
    slfm_zernike_noll(j, &n, &m);
    double r = sqrt(n + 1.0) * radial(n, m < 0 ? -m : m, rho);
    if (m == 0)
        return r;
    return M_SQRT2 * r * (m > 0 ? cos(m * phi) : sin(-m * phi));
}

double slfm_zernike_wavefront(const double *coef, int jmax, double rho, double phi)
{
    double w = 0;
    for (int j = 1; j <= jmax; j++)
        if (coef[j] != 0)
            w += coef[j] * slfm_zernike(j, rho, phi);
    return w;
}

bool slfm_zernike_any(const double *coef, int jmax)
{
    for (int j = 2; j <= jmax; j++)
        if (coef[j] != 0)
            return true;
    return false;
}

void slfm_wavefront_init(slfm_wavefront *w, const double *coef, int jmax)
{
    memset(w, 0, sizeof *w);
    for (int j = 1; j <= jmax; j++) {
        if (coef[j] == 0)
            continue;
        int n, m;
        slfm_zernike_noll(j, &n, &m);
        if (n > SLFM_ZERNIKE_NMAX)
            continue;
        const int am = m < 0 ? -m : m;
        const double norm = sqrt(n + 1.0) * (m == 0 ? 1 : M_SQRT2);
        for (int s = 0; s <= (n - am) / 2; s++) {
            double c = factorial(n - s) / (factorial(s) * factorial((n + am) / 2 - s) * factorial((n - am) / 2 - s));
            c *= (s % 2 ? -1 : 1) * norm * coef[j];
            if (m >= 0)
                w->a[am][n - 2 * s] += c;
            else
                w->b[am][n - 2 * s] += c;
        }
        if (n > w->nmax)
            w->nmax = n;
    }
}

double slfm_wavefront_eval(const slfm_wavefront *w, double px, double py)
{
    const double rho = sqrt(px * px + py * py);
    const double cphi = rho > 0 ? px / rho : 1, sphi = rho > 0 ? py / rho : 0;
    double rp[SLFM_ZERNIKE_NMAX + 1];
    rp[0] = 1;
    for (int p = 1; p <= w->nmax; p++)
        rp[p] = rp[p - 1] * rho;
    double total = 0, cm = 1, sm = 0; /* cos(m phi), sin(m phi) by the angle-addition recurrence */
    for (int m = 0; m <= w->nmax; m++) {
        double ra = 0, rb = 0;
        for (int p = m; p <= w->nmax; p += 2) {
            ra += w->a[m][p] * rp[p];
            rb += w->b[m][p] * rp[p];
        }
        total += ra * cm + rb * sm;
        const double c2 = cm * cphi - sm * sphi;
        sm = sm * cphi + cm * sphi;
        cm = c2;
    }
    return total;
}
