#include "recon/box_filter.h"

#include <stddef.h>

static inline int reflect(int i, int n) { return i < 0 ? -i : i >= n ? 2 * (n - 1) - i : i; }

void slfm_box_filter(const float *in, int H, int W, int window, float *tmp, float *out)
{
    const int r = window / 2;
    const double inv = 1.0 / window;
    for (int y = 0; y < H; y++) {
        const float *row = in + (size_t)y * W;
        float *dst = tmp + (size_t)y * W;
        double s = 0;
        for (int dx = -r; dx <= r; dx++)
            s += row[reflect(dx, W)];
        for (int x = 0; x < W; x++) {
            dst[x] = (float)(s * inv);
            s += row[reflect(x + r + 1, W)] - row[reflect(x - r, W)];
        }
    }
    for (int x = 0; x < W; x++) {
        double s = 0;
        for (int dy = -r; dy <= r; dy++)
            s += tmp[(size_t)reflect(dy, H) * W + x];
        for (int y = 0; y < H; y++) {
            out[(size_t)y * W + x] = (float)(s * inv);
            s += tmp[(size_t)reflect(y + r + 1, H) * W + x] - tmp[(size_t)reflect(y - r, H) * W + x];
        }
    }
}
