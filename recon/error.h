/* Error reporting for the slfm libraries.
 *
 * Functions that can fail return 0 on success and -1 on failure, after recording a one-line message
 * that names what was wrong (the file, the field, the value). The message is thread-local, so worker
 * threads never overwrite each other's errors. Callers add context with slfm_error_prefix() on the
 * way up ("psf.tif: page 3: ..."), and the command line prints slfm_error() once.
 */
#ifndef SLFM_RECON_ERROR_H
#define SLFM_RECON_ERROR_H

#include <stddef.h>

#if defined(__GNUC__)
#define SLFM_PRINTF(a, b) __attribute__((format(printf, a, b)))
#else
#define SLFM_PRINTF(a, b)
#endif

/* Records a message (printf-style) and returns -1, so that `return slfm_fail(...)` reads naturally. */
int slfm_fail(const char *fmt, ...) SLFM_PRINTF(1, 2);

/* Records "<strerror(errno)>"-suffixed message: "open psf.tif: No such file or directory". */
int slfm_fail_errno(const char *fmt, ...) SLFM_PRINTF(1, 2);

/* Prepends "<context>: " to the current message. Returns -1. */
int slfm_error_prefix(const char *fmt, ...) SLFM_PRINTF(1, 2);

/* The current thread's last message; "" when none. Valid until the next slfm_fail on this thread. */
const char *slfm_error(void);

void slfm_error_clear(void);

/* Warnings (e.g. sanitised input) go through one hook so the daemon can route them to its log.
 * The default prints "warning: <msg>" to stderr. Not thread-safe to change while others warn. */
typedef void (*slfm_warn_fn)(void *ctx, const char *message);
void slfm_set_warning_handler(slfm_warn_fn fn, void *ctx);
void slfm_warn(const char *fmt, ...) SLFM_PRINTF(1, 2);

#endif
