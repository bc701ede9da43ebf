/* slfmd's log: one line per message on stderr, prefixed with its syslog priority ("<3>" error,
 * "<4>" warning, "<6>" info, "<7>" debug) so that journald files each line at the right level (and a
 * terminal still reads well). Lines from different threads never interleave (one write(2) each).
 * Library warnings (slfm_warn) are routed here by slfmd_log_install(). */
#ifndef SLFM_DAEMON_LOG_H
#define SLFM_DAEMON_LOG_H

#include "recon/error.h"

#include <stdbool.h>

typedef enum {
    SLFMD_LOG_ERR = 3,
    SLFMD_LOG_WARNING = 4,
    SLFMD_LOG_INFO = 6,
    SLFMD_LOG_DEBUG = 7,
} slfmd_log_level;

/* Messages above `max` (numerically) are dropped; default INFO. Thread-safe. */
void slfmd_log_set_level(slfmd_log_level max);
slfmd_log_level slfmd_log_get_level(void);
/* "error", "warning", "info", "debug" -> level; -1 if unknown. */
int slfmd_log_level_parse(const char *name, slfmd_log_level *out);
const char *slfmd_log_level_name(slfmd_log_level l);

/* Sends library warnings (recon/error.h's slfm_warn) to the log at WARNING. */
void slfmd_log_install(void);

/* For tests: a hook that sees every line (without the prefix) in addition to stderr, or NULL. */
typedef void (*slfmd_log_hook)(void *ctx, slfmd_log_level level, const char *line);
void slfmd_log_set_hook(slfmd_log_hook hook, void *ctx);
/* Silences stderr (tests that produce expected errors); the hook still sees every line. */
void slfmd_log_set_quiet(bool quiet);

void slfmd_log(slfmd_log_level level, const char *fmt, ...) SLFM_PRINTF(2, 3);

#define log_err(...) slfmd_log(SLFMD_LOG_ERR, __VA_ARGS__)
#define log_warn(...) slfmd_log(SLFMD_LOG_WARNING, __VA_ARGS__)
#define log_info(...) slfmd_log(SLFMD_LOG_INFO, __VA_ARGS__)
#define log_debug(...) slfmd_log(SLFMD_LOG_DEBUG, __VA_ARGS__)

#endif
