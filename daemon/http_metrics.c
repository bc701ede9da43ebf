#include "daemon/http_metrics.h"

#include "daemon/http_buf.h"

#include <ctype.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

#define MAX_FAMILIES 256

typedef struct {
    char name[128];
    const char *type;
    http_buf help;
    http_buf samples;
} family;

struct slfmd_metrics_sink {
    family *fam;
    int nfam;
    unsigned rejected;
};

slfmd_metrics_sink *http_metrics_new(void)
{
    slfmd_metrics_sink *s = calloc(1, sizeof *s);
    if (s && !(s->fam = calloc(MAX_FAMILIES, sizeof(family)))) {
        free(s);
        return NULL;
    }
    return s;
}

void http_metrics_free(slfmd_metrics_sink *s)
{
    if (!s)
        return;
    for (int i = 0; i < s->nfam; i++) {
        http_buf_free(&s->fam[i].help);
        http_buf_free(&s->fam[i].samples);
    }
    free(s->fam);
    free(s);
}

bool http_metric_name_valid(const char *n)
{
    if (!n || !(isalpha((unsigned char)n[0]) || n[0] == '_' || n[0] == ':') || strlen(n) > 100)
        return false;
    for (const char *p = n; *p; p++)
        if (!(isalnum((unsigned char)*p) || *p == '_' || *p == ':'))
            return false;
    return true;
}

bool http_metric_labels_valid(const char *l)
{
    if (!l || !*l)
        return true;
    const char *p = l;
    for (;;) {
        const char *start = p;
        if (!(isalpha((unsigned char)*p) || *p == '_'))
            return false;
        while (isalnum((unsigned char)*p) || *p == '_')
            p++;
        if (p - start >= 2 && start[0] == '_' && start[1] == '_')
            return false;   /* reserved */
        if (*p++ != '=' || *p++ != '"')
            return false;
        while (*p && *p != '"') {
            if (*p == '\n')
                return false;
            if (*p == '\\') {
                p++;
                if (*p != '\\' && *p != '"' && *p != 'n')
                    return false;
            }
            p++;
        }
        if (*p++ != '"')
            return false;
        if (*p == '\0')
            return true;
        if (*p++ != ',')
            return false;
    }
}

static family *get_family(slfmd_metrics_sink *s, const char *name, const char *help, const char *type,
                          const char *labels)
{
    if (!http_metric_name_valid(name) || !http_metric_labels_valid(labels)) {
        s->rejected++;
        return NULL;
    }
    for (int i = 0; i < s->nfam; i++)
        if (strcmp(s->fam[i].name, name) == 0) {
            if (strcmp(s->fam[i].type, type) != 0) {
                s->rejected++;
                return NULL;
            }
            return &s->fam[i];
        }
    if (s->nfam == MAX_FAMILIES) {
        s->rejected++;
        return NULL;
    }
    family *f = &s->fam[s->nfam++];
    snprintf(f->name, sizeof f->name, "%s", name);
    f->type = type;
    for (const char *p = help ? help : ""; *p; p++) {
        if (*p == '\\')
            http_buf_puts(&f->help, "\\\\");
        else if (*p == '\n')
            http_buf_puts(&f->help, "\\n");
        else
            http_buf_append(&f->help, p, 1);
    }
    return f;
}

static void put_value(http_buf *b, double v)
{
    if (isnan(v))
        http_buf_puts(b, "NaN");
    else if (isinf(v))
        http_buf_puts(b, v > 0 ? "+Inf" : "-Inf");
    else if (v == floor(v) && fabs(v) < 1e15)
        http_buf_printf(b, "%.0f", v);
    else
        http_buf_printf(b, "%.9g", v);
}

static void sample(http_buf *b, const char *name, const char *suffix, const char *labels, const char *extra,
                   double v)
{
    http_buf_puts(b, name);
    http_buf_puts(b, suffix);
    bool has = labels && *labels;
    if (has || extra) {
        http_buf_puts(b, "{");
        if (has)
            http_buf_puts(b, labels);
        if (extra) {
            if (has)
                http_buf_puts(b, ",");
            http_buf_puts(b, extra);
        }
        http_buf_puts(b, "}");
    }
    http_buf_puts(b, " ");
    put_value(b, v);
    http_buf_puts(b, "\n");
}

void slfmd_metric_counter(slfmd_metrics_sink *s, const char *name, const char *help, const char *labels,
                          double value)
{
    family *f = get_family(s, name, help, "counter", labels);
    if (f)
        sample(&f->samples, name, "", labels, NULL, value);
}

void slfmd_metric_gauge(slfmd_metrics_sink *s, const char *name, const char *help, const char *labels,
                        double value)
{
    family *f = get_family(s, name, help, "gauge", labels);
    if (f)
        sample(&f->samples, name, "", labels, NULL, value);
}

void slfmd_metric_histogram(slfmd_metrics_sink *s, const char *name, const char *help, const char *labels,
                            const double *upper_bounds, const uint64_t *counts, int nbuckets, double sum)
{
    family *f = get_family(s, name, help, "histogram", labels);
    if (!f || nbuckets < 0)
        return;
    uint64_t cum = 0;
    char le[64];
    for (int i = 0; i < nbuckets; i++) {
        cum += counts[i];
        snprintf(le, sizeof le, "le=\"%.9g\"", upper_bounds[i]);
        sample(&f->samples, name, "_bucket", labels, le, (double)cum);
    }
    cum += counts[nbuckets];
    sample(&f->samples, name, "_bucket", labels, "le=\"+Inf\"", (double)cum);
    sample(&f->samples, name, "_sum", labels, NULL, sum);
    sample(&f->samples, name, "_count", labels, NULL, (double)cum);
}

char *http_metrics_finish(slfmd_metrics_sink *s, size_t *len)
{
    if (s->rejected) {
        family *f = get_family(s, "slfm_http_metrics_rejected_total",
                               "Metric samples dropped for an invalid name, label set or type clash", "counter",
                               NULL);
        if (f)
            sample(&f->samples, f->name, "", NULL, NULL, s->rejected);
    }
    http_buf out = {0};
    for (int i = 0; i < s->nfam; i++) {
        family *f = &s->fam[i];
        http_buf_printf(&out, "# HELP %s %s\n# TYPE %s %s\n", f->name, f->help.data ? f->help.data : "", f->name,
                        f->type);
        if (f->samples.data)
            http_buf_append(&out, f->samples.data, f->samples.len);
        if (f->samples.failed)
            out.failed = true;
    }
    http_metrics_free(s);
    return http_buf_take(&out, len);
}
