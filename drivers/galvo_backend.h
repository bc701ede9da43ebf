/* Internal: the galvo backends' vtable. Both backends exchange protocol payloads (§5 of
 * proto/galvo-usb.md); the generic layer (drivers/galvo.c) encodes requests and decodes replies, so
 * the USB and the simulated galvo behave identically above the transport. */
#ifndef SLFM_DRIVERS_GALVO_BACKEND_H
#define SLFM_DRIVERS_GALVO_BACKEND_H

#include "drivers/galvo.h"
#include "drivers/galvo_proto.h"

typedef struct {
    const char *name;
    /* One request/reply exchange. Returns 0 when a reply arrived: *status is its status code, the
     * payload (*reply_len bytes, at most SLFM_GALVO_MAX_PAYLOAD) is in reply. Returns -1 on a
     * transport failure with the message set; *unplugged tells whether the device is gone. */
    int (*transact)(void *impl, uint8_t opcode, const uint8_t *req, uint16_t req_len, uint8_t *reply,
                    uint16_t *reply_len, unsigned *status, bool *unplugged);
    /* Adds backend counters (timeouts, stale replies). */
    void (*add_counters)(void *impl, slfm_galvo_counters *c);
    void (*destroy)(void *impl);
} slfm_galvo_ops;

/* Creates the galvo and negotiates the protocol (GET_VERSION); destroys impl on failure. */
int slfm_galvo_create(const slfm_galvo_ops *ops, void *impl, const char *device, slfm_galvo **out);
void *slfm_galvo_impl_of(const slfm_galvo *g);
const slfm_galvo_ops *slfm_galvo_ops_of(const slfm_galvo *g);

#endif
