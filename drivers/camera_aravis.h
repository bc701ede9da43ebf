/* The Aravis 0.8 camera backend: GigE Vision and USB3 Vision cameras, and Aravis's in-process Fake
 * camera, opened by address or id only (never by broadcast discovery).
 *
 * Buffers are the caller's slots wrapped with arv_buffer_new_full(); Aravis's stream thread fills
 * them in place. The stream callback only stamps the host clocks on a finished buffer (Aravis then
 * moves it to its output queue); all conversion and accounting happens in next_frame() on the
 * consumer's thread. GigE streams always run with the packet socket disabled (plain UDP sockets):
 * slfmd's systemd unit forbids AF_PACKET, and tests run without CAP_NET_RAW.
 */
#ifndef SLFM_DRIVERS_CAMERA_ARAVIS_H
#define SLFM_DRIVERS_CAMERA_ARAVIS_H

#include "drivers/camera.h"

typedef struct {
    unsigned gige_packet_size;      /* bytes per GVSP packet; 0: the camera's current value */
    unsigned gige_packet_timeout_us;/* wait before requesting a resend; 0: Aravis default (20 ms) */
    unsigned gige_frame_retention_us;/* give up on an incomplete frame after; 0: Aravis default (100 ms) */
} slfm_camera_aravis_options;

/* Addresses (see slfm_camera_open): "fake:<serial>", "Fake_<serial>", "gige:<ipv4>[/<local-ipv4>]",
 * a bare IPv4 address, "usb3:<guid>", "usb3:<vendor>:<model>:<serial>". opt may be NULL. */
int slfm_camera_aravis_open(const char *address, const slfm_camera_aravis_options *opt, slfm_camera **out);

bool slfm_camera_is_aravis(slfm_camera *cam);

/* The underlying ArvCamera (borrowed; valid until close), for tests and diagnostics. Returns NULL
 * for other backends. Declared as void * so users need not include <arv.h>. */
void *slfm_camera_aravis_handle(slfm_camera *cam);

/* Releases Aravis's process-wide state (arv_shutdown); call once at exit after closing every
 * Aravis camera. */
void slfm_camera_aravis_shutdown(void);

#endif
