#include "recon/propagate.h"

#include <math.h>
#include <stddef.h>

void slfm_angular_spectrum(int n, double dx_um, double wavelength_um, double distance_um, float complex *out)
{
    const double k0d = 2 * M_PI / wavelength_um * distance_um, df = 1 / (n * dx_um);
    const double l2 = wavelength_um * wavelength_um;
#pragma omp parallel for schedule(static)
    for (int qy = 0; qy < n; qy++) {
        double fy = (qy < (n + 1) / 2 ? qy : qy - n) * df;
        for (int qx = 0; qx < n; qx++) {
            double fx = (qx < (n + 1) / 2 ? qx : qx - n) * df;
            double s = 1 - l2 * (fx * fx + fy * fy);
            /* sqrt(s) - 1 = -(1 - s) / (1 + sqrt(s)) keeps precision for the small angles. */
            out[(size_t)qy * n + qx] = s > 0 ? (float complex)cexp(-I * k0d * (1 - s) / (1 + sqrt(s))) : 0;
        }
    }
}
