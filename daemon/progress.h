/* Terminal progress bar for the command line: a redrawn bar with rate and ETA on a TTY, and a plain
 * line every 10 % otherwise (logs, CI). Plugs into the library's slfm_progress hook. */
#ifndef SLFM_DAEMON_PROGRESS_H
#define SLFM_DAEMON_PROGRESS_H

#include "recon/progress.h"

#include <stdbool.h>
#include <stdio.h>

typedef struct {
    FILE *out;
    bool tty;
    double start_s;
    double last_draw_s;
    int last_decile;
    char label[64];
} cli_progress;

void cli_progress_init(cli_progress *p, const char *label);
/* The hook: pass {cli_progress_hook, &p} as the library's slfm_progress. */
int cli_progress_hook(void *ctx, double done, double total, const char *stage);
void cli_progress_finish(cli_progress *p);

double cli_now_s(void);

#endif
