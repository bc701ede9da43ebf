/* A small publish/subscribe bus implementing api.h's subscribe/unsubscribe for the daemon core (and
 * the mock). publish() calls every subscriber synchronously on the publishing thread; subscribers
 * (the HTTP layer's SSE hub) only copy and queue, so publishing never waits on a client.
 * Thread-safe: any thread may publish; subscribe/unsubscribe may run concurrently with publish, and
 * unsubscribe waits until no publish is calling the removed subscriber. */
#ifndef SLFM_DAEMON_EVENT_BUS_H
#define SLFM_DAEMON_EVENT_BUS_H

#include "daemon/api.h"

typedef struct slfmd_event_bus slfmd_event_bus;

slfmd_event_bus *slfmd_event_bus_new(void);
void slfmd_event_bus_free(slfmd_event_bus *bus);   /* no subscriber may remain in use */

int slfmd_event_bus_subscribe(slfmd_event_bus *bus, slfmd_event_fn fn, void *user); /* id or -1 */
void slfmd_event_bus_unsubscribe(slfmd_event_bus *bus, int id);
/* data is borrowed. */
void slfmd_event_bus_publish(slfmd_event_bus *bus, slfmd_event_type type, const json_t *data);

#endif
