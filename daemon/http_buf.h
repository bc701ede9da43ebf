/* A growable byte buffer for building response bodies (JSON, PNG, Prometheus text) in memory.
 * On allocation failure the buffer is marked failed and further appends are ignored, so builders
 * check once at the end. Never exceeds `limit` bytes if a limit is set (then also marked failed). */
#ifndef SLFM_DAEMON_HTTP_BUF_H
#define SLFM_DAEMON_HTTP_BUF_H

#include <stdbool.h>
#include <stddef.h>

typedef struct {
    char *data;
    size_t len, cap;
    size_t limit;   /* 0 = none */
    bool failed;
} http_buf;

void http_buf_append(http_buf *b, const void *data, size_t len);
void http_buf_puts(http_buf *b, const char *s);
void http_buf_printf(http_buf *b, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
/* Takes the data (the caller frees); the buffer is reset. NULL if failed. */
char *http_buf_take(http_buf *b, size_t *len);
void http_buf_free(http_buf *b);

#endif
