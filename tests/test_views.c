/* The selected views and their spiral order: the rule reproduces the published 49-view contract. */
#include "recon/views.h"
#include "tests/check.h"

static const int contract_13_r4[49] = {
    84, 85, 98, 97, 96, 83, 70, 71, 72, 73, 86, 99, 112, 111, 110, 109, 108, 95, 82, 69, 56, 57, 58, 59, 60,
    61, 74, 87, 100, 113, 125, 124, 123, 122, 121, 107, 94, 81, 68, 55, 43, 44, 45, 46, 47, 88, 136, 80, 32,
};

int main(void)
{
    slfm_view v[169];
    int n = slfm_views_select(13, 4, v, 169);
    CHECK_INT(n, 49);
    for (int i = 0; i < 49 && i < n; i++) {
        CHECK_MSG(v[i].index == contract_13_r4[i], "view %d: got %d, want %d", i, v[i].index, contract_13_r4[i]);
        CHECK_INT(v[i].index, (v[i].u + 6) * 13 + (v[i].v + 6));
        CHECK(v[i].u * v[i].u + v[i].v * v[i].v <= 16);
    }
    /* Counting mode and other sizes: every view inside the circle exactly once. */
    CHECK_INT(slfm_views_select(13, 4, NULL, 0), 49);
    for (int nnum = 1; nnum <= 19; nnum += 2) {
        for (double r = 0; r <= nnum; r += 0.5) {
            int m = slfm_views_select(nnum, r, NULL, 0);
            int c = nnum / 2, expect = 0;
            for (int u = -c; u <= c; u++)
                for (int w = -c; w <= c; w++)
                    expect += u * u + w * w <= r * r;
            CHECK_INT(m, expect);
            slfm_view all[19 * 19];
            slfm_views_select(nnum, r, all, 19 * 19);
            int seen[19 * 19] = {0};
            for (int i = 0; i < m; i++) {
                CHECK(all[i].index >= 0 && all[i].index < nnum * nnum);
                seen[all[i].index]++;
            }
            for (int i = 0; i < nnum * nnum; i++)
                CHECK(seen[i] <= 1);
            CHECK(m == 0 || all[0].index == nnum * nnum / 2);
        }
    }
    /* All views of a 13x13 lenslet with r = corner: every position. */
    CHECK_INT(slfm_views_select(13, 8.49, NULL, 0), 169);
    CHECK(slfm_views_select(12, 4, NULL, 0) < 0);
    CHECK(slfm_views_select(13, -1, NULL, 0) < 0);
    return check_exit();
}
