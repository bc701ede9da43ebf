#include "daemon/progress.h"

#include <string.h>
#include <time.h>
#include <unistd.h>

double cli_now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

void cli_progress_init(cli_progress *p, const char *label)
{
    memset(p, 0, sizeof *p);
    p->out = stderr;
    p->tty = isatty(fileno(stderr));
    p->start_s = cli_now_s();
    p->last_draw_s = -1;
    p->last_decile = -1;
    snprintf(p->label, sizeof p->label, "%s", label);
}

static void format_duration(char *buf, size_t cap, double s)
{
    if (s < 0 || s > 1e7)
        snprintf(buf, cap, "--:--");
    else if (s >= 3600)
        snprintf(buf, cap, "%d:%02d:%02d", (int)s / 3600, ((int)s / 60) % 60, (int)s % 60);
    else
        snprintf(buf, cap, "%02d:%02d", (int)s / 60, (int)s % 60);
}

int cli_progress_hook(void *ctx, double done, double total, const char *stage)
{
    cli_progress *p = ctx;
    double now = cli_now_s();
    double frac = total > 0 ? done / total : 0;
    if (frac > 1)
        frac = 1;
    double elapsed = now - p->start_s;
    double eta = frac > 0 ? elapsed * (1 - frac) / frac : -1;
    char el[32], et[32];
    format_duration(el, sizeof el, elapsed);
    format_duration(et, sizeof et, eta);
    if (p->tty) {
        if (now - p->last_draw_s < 0.1 && frac < 1)
            return 0;
        p->last_draw_s = now;
        enum { WIDTH = 30 };
        char bar[WIDTH + 1];
        int filled = (int)(frac * WIDTH + 0.5);
        for (int i = 0; i < WIDTH; i++)
            bar[i] = i < filled ? '#' : '.';
        bar[WIDTH] = '\0';
        fprintf(p->out, "\r%s [%s] %5.1f%% %s elapsed %s ETA %s  ", p->label, bar, 100 * frac,
                stage ? stage : "", el, et);
        fflush(p->out);
    } else {
        int decile = (int)(frac * 10);
        if (decile != p->last_decile) {
            p->last_decile = decile;
            fprintf(p->out, "%s: %3.0f%% %s (elapsed %s, ETA %s)\n", p->label, 100 * frac,
                    stage ? stage : "", el, et);
            fflush(p->out);
        }
    }
    return 0;
}

void cli_progress_finish(cli_progress *p)
{
    char el[32];
    format_duration(el, sizeof el, cli_now_s() - p->start_s);
    fprintf(p->out, "%s%s: done in %s (%.2f s)\n", p->tty ? "\r\033[K" : "", p->label, el,
            cli_now_s() - p->start_s);
}
