#include "recon/fft_size.h"

#include <math.h>

/* Relative cost of a 7-smooth even size, or -1 if m is not of that form. The weights are a fit to
 * FFTW 3.3.10 float r2c/c2r timings on AVX2/AVX-512 (448..648, 2D square transforms): powers of two are
 * fastest per point, each factor 3 adds ~5 %, 5 ~8 %, 7 ~15 %. */
static double size_cost(int m)
{
    int a = 0, b = 0, c = 0, d = 0, k = m;
    while (k % 2 == 0) { k /= 2; a++; }
    while (k % 3 == 0) { k /= 3; b++; }
    while (k % 5 == 0) { k /= 5; c++; }
    while (k % 7 == 0) { k /= 7; d++; }
    if (k != 1 || a == 0)
        return -1;
    return m * log2((double)m + 1) * (1 + 0.05 * b + 0.08 * c + 0.15 * d);
}

int slfm_fft_size(int n)
{
    if (n < 1 || n > (1 << 28))
        return -1;
    int best = -1;
    double best_cost = 0;
    for (int m = n; m <= 2 * n + 2; m++) {
        double c = size_cost(m);
        if (c >= 0 && (best < 0 || c < best_cost)) {
            best = m;
            best_cost = c;
        }
    }
    return best;
}
