/* The Prometheus text exposition (format 0.0.4) builder behind api.h's slfmd_metrics_sink: samples are
 * grouped per family under one HELP and TYPE line, names and label sets are validated (an invalid one
 * is dropped and counted in slfm_http_metrics_rejected_total), help text is escaped. */
#ifndef SLFM_DAEMON_HTTP_METRICS_H
#define SLFM_DAEMON_HTTP_METRICS_H

#include "daemon/api.h"

#include <stdbool.h>
#include <stddef.h>

slfmd_metrics_sink *http_metrics_new(void);
/* The exposition text (malloc'd, NUL-terminated); frees the sink. NULL on allocation failure. */
char *http_metrics_finish(slfmd_metrics_sink *s, size_t *len);
void http_metrics_free(slfmd_metrics_sink *s);

bool http_metric_name_valid(const char *name);
/* A label list 'a="x",b="y"': names valid, values with \\ \" \n escapes only. */
bool http_metric_labels_valid(const char *labels);

#endif
