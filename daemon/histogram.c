#include "daemon/histogram.h"

#include <math.h>

const double slfmd_hist_bounds_s[SLFMD_HIST_BUCKETS] = {
    0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25,
    0.5,     1.0,    2.5,   5.0,    10.0,  15.0, 20.0,  30.0, 60.0,
};

void slfmd_hist_init(slfmd_histogram *h)
{
    for (int i = 0; i <= SLFMD_HIST_BUCKETS; i++)
        atomic_init(&h->counts[i], 0);
    atomic_init(&h->count, 0);
    atomic_init(&h->sum_ns, 0);
}

void slfmd_hist_record(slfmd_histogram *h, double seconds)
{
    if (!(seconds > 0))
        seconds = 0;
    int b = 0;
    while (b < SLFMD_HIST_BUCKETS && seconds > slfmd_hist_bounds_s[b])
        b++;
    atomic_fetch_add_explicit(&h->counts[b], 1, memory_order_relaxed);
    atomic_fetch_add_explicit(&h->count, 1, memory_order_relaxed);
    double ns = seconds * 1e9;
    atomic_fetch_add_explicit(&h->sum_ns, ns < 1.8e19 ? (uint64_t)ns : (uint64_t)1.8e19,
                              memory_order_relaxed);
}

uint64_t slfmd_hist_count(const slfmd_histogram *h)
{
    return atomic_load_explicit(&h->count, memory_order_relaxed);
}

double slfmd_hist_mean(const slfmd_histogram *h)
{
    uint64_t n = slfmd_hist_count(h);
    return n ? (double)atomic_load_explicit(&h->sum_ns, memory_order_relaxed) * 1e-9 / (double)n : 0.0;
}

double slfmd_hist_quantile(const slfmd_histogram *h, double q)
{
    uint64_t counts[SLFMD_HIST_BUCKETS + 1], total = 0;
    for (int i = 0; i <= SLFMD_HIST_BUCKETS; i++) {
        counts[i] = atomic_load_explicit(&h->counts[i], memory_order_relaxed);
        total += counts[i];
    }
    if (total == 0)
        return 0.0;
    double rank = q * (double)total;
    uint64_t below = 0;
    for (int i = 0; i <= SLFMD_HIST_BUCKETS; i++) {
        if (counts[i] && (double)(below + counts[i]) >= rank) {
            double lo = i == 0 ? 0.0 : slfmd_hist_bounds_s[i - 1];
            if (i == SLFMD_HIST_BUCKETS)
                return lo;   /* overflow bucket: the largest bound is all we know */
            double hi = slfmd_hist_bounds_s[i];
            double frac = (rank - (double)below) / (double)counts[i];
            return lo + (hi - lo) * fmin(fmax(frac, 0.0), 1.0);
        }
        below += counts[i];
    }
    return slfmd_hist_bounds_s[SLFMD_HIST_BUCKETS - 1];
}

json_t *slfmd_hist_summary_json(const slfmd_histogram *h)
{
    return json_pack("{s:f, s:f, s:f, s:I}", "p50", slfmd_hist_quantile(h, 0.5) * 1e3, "p99",
                     slfmd_hist_quantile(h, 0.99) * 1e3, "mean", slfmd_hist_mean(h) * 1e3, "count",
                     (json_int_t)slfmd_hist_count(h));
}

void slfmd_hist_export(const slfmd_histogram *h, slfmd_metrics_sink *sink, const char *name,
                       const char *help, const char *labels)
{
    uint64_t counts[SLFMD_HIST_BUCKETS + 1];
    for (int i = 0; i <= SLFMD_HIST_BUCKETS; i++)
        counts[i] = atomic_load_explicit(&h->counts[i], memory_order_relaxed);
    double sum = (double)atomic_load_explicit(&h->sum_ns, memory_order_relaxed) * 1e-9;
    slfmd_metric_histogram(sink, name, help, labels, slfmd_hist_bounds_s, counts, SLFMD_HIST_BUCKETS, sum);
}
