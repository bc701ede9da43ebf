/* A PNG picture of a training loss curve (`slfm train`): every step's loss in grey, a moving average
 * in blue, axes with tick labels (a built-in 5x7 pixel font), the y axis logarithmic when the losses are
 * positive and span more than a decade. Written atomically (daemon/png_image.h). */
#ifndef SLFM_DAEMON_LOSS_PLOT_H
#define SLFM_DAEMON_LOSS_PLOT_H

#include <stddef.h>

/* steps[n], loss[n] (non-finite values skipped); floor[n] (may be NULL) is drawn as a second moving
 * average in red (the loss of the true expected counts, for simulated data); title in capitals, digits
 * and ".-:()/=" only. */
int loss_plot_write(const char *path, const long long *steps, const double *loss, const double *floor, size_t n,
                    const char *title);

#endif
