#include "daemon/stage_views.h"

#include "recon/error.h"

#include <stdlib.h>
#include <string.h>

int stage_selected_views(const slfmd_config *c, slfm_view **views)
{
    *views = NULL;
    int n = slfm_views_select(c->optics.nnum, c->optics.view_radius, NULL, 0);
    if (n <= 0)
        return slfm_fail("optics: no views selected (nnum %d, view_radius %g)", c->optics.nnum, c->optics.view_radius);
    *views = malloc(sizeof(slfm_view) * (size_t)n);
    if (!*views)
        return slfm_fail("out of memory");
    slfm_views_select(c->optics.nnum, c->optics.view_radius, *views, n);
    return n;
}

int stage_gather(const pipeline_item *it, const slfm_view *views, int n, float **buf, size_t *cap)
{
    const size_t plane = (size_t)it->view_h * it->view_w;
    if (pipeline_item_reserve(buf, cap, plane * (size_t)n) < 0)
        return -1;
    for (int k = 0; k < n; k++) {
        if (views[k].index < 0 || views[k].index >= it->nviews)
            return slfm_fail("view %d is not among the item's %d views", views[k].index, it->nviews);
        memcpy(*buf + plane * (size_t)k, it->views + plane * (size_t)views[k].index, sizeof(float) * plane);
    }
    return 0;
}

void stage_scatter(pipeline_item *it, const slfm_view *views, int n, const float *buf)
{
    const size_t plane = (size_t)it->view_h * it->view_w;
    for (int k = 0; k < n; k++)
        memcpy(it->views + plane * (size_t)views[k].index, buf + plane * (size_t)k, sizeof(float) * plane);
}
