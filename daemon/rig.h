/* The rig: camera, galvo and trigger/sync lines opened from the configuration, and, for the
 * simulated rig, wired together the way the real cables are (docs/drivers.md, "Wiring the simulated
 * rig"):
 *   camera master   camera exposure-active output -> GPIO exposure input (slfmd sees the edges)
 *                                                 -> galvo trigger input (steps on the falling edge)
 *   external master GPIO trigger output -> camera line trigger (rising edge) and galvo trigger input
 *                   (steps on the falling edge, after the exposure: slfmd holds the pulse until the
 *                   exposure-active output fell, plus a margin); the exposure output reaches the GPIO
 *                   input.
 * The simulated camera's frame source is the drivers' test pattern with the scan index set to the
 * galvo table entry the simulated galvo actually held when the exposure started, so every simulated
 * frame carries its true scan position in its pixels (tests compare it with slfmd's label). The
 * light-field simulator (sim/) replaces the pattern once it is available ("sim.source": "lightfield").
 *
 * Threads: open/close/prepare/home from the control or acquisition thread; the getters from any.
 */
#ifndef SLFM_DAEMON_RIG_H
#define SLFM_DAEMON_RIG_H

#include "daemon/config.h"
#include "drivers/camera.h"
#include "drivers/galvo.h"
#include "drivers/gpio.h"

#include <jansson.h>
#include <stdbool.h>

typedef struct rig rig;

/* Opens every device named by the configuration (errors name the device). beat (may be NULL) is
 * called now and then during long preparation (the simulated light field: PSF, measurements). */
int rig_open(const slfmd_config *c, void (*beat)(void *ctx), void *beat_ctx, rig **out);
void rig_close(rig *r); /* NULL is fine */

slfm_camera *rig_camera(rig *r);
slfm_galvo *rig_galvo(rig *r);
slfm_gpio *rig_gpio(rig *r);       /* NULL when no lines are configured ("gpio.chip": "none") */
bool rig_simulated(const rig *r);  /* camera, galvo and lines all simulated */

/* Configures the camera for an acquisition (trigger mode from the sync master), loads the galvo's
 * scan table and puts it in trigger mode at entry 0. *info gets what the camera applied. */
int rig_prepare(rig *r, const slfmd_config *c, slfm_camera_info *info);
/* Re-homes the galvo: command mode, entry 0, back to stepping on the trigger's falling edge. */
int rig_home_galvo(rig *r);

/* {"camera": {...}, "galvo": {...}, "gpio": {...}} with state, backend, identity and counters. */
json_t *rig_status_json(rig *r);

/* Waits until every device can deliver: the simulated camera's light-field source prepares its sample
 * on its own thread (daemon/sim_source.h); real devices are ready once open. 0, or -1 (slfm_error) when
 * the preparation failed or cancelled(ctx) became true. */
int rig_wait_ready(rig *r, void (*beat)(void *ctx), bool (*cancelled)(void *ctx), void *ctx,
                   void (*progress)(void *ctx, const char *what));

/* ---- simulated rig only (tests and `slfmd --sim`) ---- */
/* The galvo table entry held at the start of the most recent simulated exposure (-1 none). */
int rig_sim_last_exposure_entry(rig *r);

#endif
