#include "daemon/log.h"

#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdio.h>
#include <string.h>
#include <unistd.h>

static atomic_int max_level = SLFMD_LOG_INFO;
static atomic_bool quiet;
static pthread_mutex_t hook_lock = PTHREAD_MUTEX_INITIALIZER;
static slfmd_log_hook hook_fn;
static void *hook_ctx;

void slfmd_log_set_level(slfmd_log_level max) { atomic_store(&max_level, (int)max); }
slfmd_log_level slfmd_log_get_level(void) { return (slfmd_log_level)atomic_load(&max_level); }
void slfmd_log_set_quiet(bool q) { atomic_store(&quiet, q); }

static const struct {
    const char *name;
    slfmd_log_level level;
} level_names[] = {
    {"error", SLFMD_LOG_ERR}, {"warning", SLFMD_LOG_WARNING}, {"info", SLFMD_LOG_INFO}, {"debug", SLFMD_LOG_DEBUG}};

int slfmd_log_level_parse(const char *name, slfmd_log_level *out)
{
    for (size_t i = 0; i < sizeof level_names / sizeof level_names[0]; i++)
        if (strcmp(name, level_names[i].name) == 0) {
            *out = level_names[i].level;
            return 0;
        }
    return -1;
}

const char *slfmd_log_level_name(slfmd_log_level l)
{
    for (size_t i = 0; i < sizeof level_names / sizeof level_names[0]; i++)
        if (level_names[i].level == l)
            return level_names[i].name;
    return "?";
}

void slfmd_log_set_hook(slfmd_log_hook hook, void *ctx)
{
    pthread_mutex_lock(&hook_lock);
    hook_fn = hook;
    hook_ctx = ctx;
    pthread_mutex_unlock(&hook_lock);
}

static void vlog(slfmd_log_level level, const char *fmt, va_list ap)
{
    if ((int)level > atomic_load(&max_level))
        return;
    char line[2048];
    int p = snprintf(line, sizeof line, "<%d>", (int)level);
    int n = vsnprintf(line + p, sizeof line - (size_t)p - 1, fmt, ap);
    size_t len = (size_t)p + (n < 0 ? 0 : (size_t)n < sizeof line - (size_t)p - 1 ? (size_t)n : sizeof line - (size_t)p - 2);
    /* One message is one line: newlines inside become spaces. */
    for (size_t i = (size_t)p; i < len; i++)
        if (line[i] == '\n' || line[i] == '\r')
            line[i] = ' ';
    line[len] = '\n';
    if (!atomic_load(&quiet)) {
        ssize_t w = write(STDERR_FILENO, line, len + 1);
        (void)w;
    }
    line[len] = '\0';
    pthread_mutex_lock(&hook_lock);
    if (hook_fn)
        hook_fn(hook_ctx, level, line + p);
    pthread_mutex_unlock(&hook_lock);
}

void slfmd_log(slfmd_log_level level, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vlog(level, fmt, ap);
    va_end(ap);
}

static void warn_to_log(void *ctx, const char *message)
{
    (void)ctx;
    slfmd_log(SLFMD_LOG_WARNING, "%s", message);
}

void slfmd_log_install(void) { slfm_set_warning_handler(warn_to_log, NULL); }
