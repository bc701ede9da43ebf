#include "recon/views.h"

#include "recon/error.h"

int slfm_views_select(int nnum, double radius, slfm_view *out, int max)
{
    if (nnum < 1 || nnum % 2 == 0)
        return slfm_fail("views: nnum %d must be odd and positive", nnum);
    if (!(radius >= 0))
        return slfm_fail("views: radius %g must be >= 0", radius);
    const int c = nnum / 2;
    const double r2 = radius * radius;
    /* Directions in clockwise order with u growing downwards: right, down, left, up. */
    static const int du[4] = {0, 1, 0, -1};
    static const int dv[4] = {1, 0, -1, 0};
    int u = 0, v = 0, count = 0, visited = 0, dir = 0;
    const int total = nnum * nnum;
    for (int leg = 1; visited < total; leg++) {
        /* Two legs per length, except the very first position which is visited before moving. */
        for (int repeat = 0; repeat < 2 && visited < total; repeat++) {
            for (int s = 0; s < leg && visited < total; s++) {
                if (leg == 1 && repeat == 0 && s == 0) {
                    /* (0,0) itself. */
                    visited++;
                    if (0 <= r2) {
                        if (count < max)
                            out[count] = (slfm_view){0, 0, slfm_view_index(nnum, 0, 0)};
                        count++;
                    }
                }
                u += du[dir];
                v += dv[dir];
                if (u < -c || u > c || v < -c || v > c)
                    continue;
                visited++;
                if ((double)(u * u + v * v) <= r2) {
                    if (count < max)
                        out[count] = (slfm_view){u, v, slfm_view_index(nnum, u, v)};
                    count++;
                }
            }
            dir = (dir + 1) % 4;
        }
    }
    return count;
}
