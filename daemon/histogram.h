/* A fixed-bucket latency histogram that any thread can record into without a lock, for the per-stage
 * latencies in status and /metrics (core, mock, and the HTTP layer's own request latencies).
 * Bucket upper bounds are in seconds, fixed (0.25 ms ... 60 s, roughly 1-2.5-5 per decade), so every
 * slfmd histogram shares one set of Prometheus `le` labels. */
#ifndef SLFM_DAEMON_HISTOGRAM_H
#define SLFM_DAEMON_HISTOGRAM_H

#include "daemon/api.h"

#include <stdatomic.h>
#include <stdint.h>

#define SLFMD_HIST_BUCKETS 19

extern const double slfmd_hist_bounds_s[SLFMD_HIST_BUCKETS];

typedef struct {
    atomic_uint_fast64_t counts[SLFMD_HIST_BUCKETS + 1];   /* last: above the largest bound */
    atomic_uint_fast64_t count;
    atomic_uint_fast64_t sum_ns;
} slfmd_histogram;

void slfmd_hist_init(slfmd_histogram *h);
void slfmd_hist_record(slfmd_histogram *h, double seconds);   /* negative/NaN values count as 0 */

/* The q-quantile (0..1) in seconds, interpolated linearly inside its bucket; 0 if empty. */
double slfmd_hist_quantile(const slfmd_histogram *h, double q);
uint64_t slfmd_hist_count(const slfmd_histogram *h);
double slfmd_hist_mean(const slfmd_histogram *h);

/* {"p50": ms, "p99": ms, "mean": ms, "count": n} (new reference). */
json_t *slfmd_hist_summary_json(const slfmd_histogram *h);

/* Writes it as a Prometheus histogram family sample (seconds). */
void slfmd_hist_export(const slfmd_histogram *h, slfmd_metrics_sink *sink, const char *name,
                       const char *help, const char *labels);

#endif
