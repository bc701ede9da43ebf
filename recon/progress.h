/* Progress reporting from long library calls (PSF generation, reconstruction, training).
 * The library calls the hook from one thread at a time with done <= total; the hook returns nonzero to
 * ask the operation to stop early (it then fails with "cancelled"). */
#ifndef SLFM_RECON_PROGRESS_H
#define SLFM_RECON_PROGRESS_H

typedef int (*slfm_progress_fn)(void *ctx, double done, double total, const char *stage);

typedef struct {
    slfm_progress_fn fn;  /* NULL: no reporting */
    void *ctx;
} slfm_progress;

static inline int slfm_progress_report(const slfm_progress *p, double done, double total, const char *stage)
{
    return (p && p->fn) ? p->fn(p->ctx, done, total, stage) : 0;
}

#endif
