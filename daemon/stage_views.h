/* Helpers shared by the stages that work on the views a reconstruction uses (the optics' selection,
 * u^2 + v^2 <= view_radius^2) inside a pipeline item's full set of nnum^2 views (page order). */
#ifndef SLFM_DAEMON_STAGE_VIEWS_H
#define SLFM_DAEMON_STAGE_VIEWS_H

#include "daemon/pipeline.h"
#include "recon/views.h"

#include <stddef.h>

/* The optics' selected views (spiral order) into *views (malloc'd); returns the count or -1. */
int stage_selected_views(const slfmd_config *c, slfm_view **views);

/* Copies the selected views' pages of the item into buf [n][view_h][view_w] (grown as needed). */
int stage_gather(const pipeline_item *it, const slfm_view *views, int n, float **buf, size_t *cap);
/* And back. */
void stage_scatter(pipeline_item *it, const slfm_view *views, int n, const float *buf);

#endif
