#include "recon/error.h"

#include <errno.h>
#include <stdarg.h>
#include <stdio.h>
#include <string.h>

enum { ERROR_CAPACITY = 1024 };

static _Thread_local char error_message[ERROR_CAPACITY];

/* error_message = a + sep + b, truncated to capacity (long messages lose their tail, not their head). */
static void join(const char *a, const char *sep, const char *b)
{
    char out[ERROR_CAPACITY];
    size_t n = 0;
    for (const char *parts[3] = {a, sep, b}, **p = parts; p < parts + 3; p++)
        for (const char *c = *p; *c && n + 1 < sizeof out; c++)
            out[n++] = *c;
    out[n] = '\0';
    memcpy(error_message, out, n + 1);
}

int slfm_fail(const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(error_message, sizeof error_message, fmt, ap);
    va_end(ap);
    return -1;
}

int slfm_fail_errno(const char *fmt, ...)
{
    int saved = errno;
    char head[ERROR_CAPACITY];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(head, sizeof head, fmt, ap);
    va_end(ap);
    join(head, ": ", strerror(saved));
    return -1;
}

int slfm_error_prefix(const char *fmt, ...)
{
    char head[ERROR_CAPACITY];
    char tail[ERROR_CAPACITY];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(head, sizeof head, fmt, ap);
    va_end(ap);
    memcpy(tail, error_message, sizeof tail);
    join(head, ": ", tail);
    return -1;
}

const char *slfm_error(void) { return error_message; }

void slfm_error_clear(void) { error_message[0] = '\0'; }

static void default_warning(void *ctx, const char *message)
{
    (void)ctx;
    fprintf(stderr, "warning: %s\n", message);
}

static slfm_warn_fn warning_handler = default_warning;
static void *warning_ctx;

void slfm_set_warning_handler(slfm_warn_fn fn, void *ctx)
{
    warning_handler = fn ? fn : default_warning;
    warning_ctx = ctx;
}

void slfm_warn(const char *fmt, ...)
{
    char message[ERROR_CAPACITY];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(message, sizeof message, fmt, ap);
    va_end(ap);
    warning_handler(warning_ctx, message);
}
