/* Retention of the most recent published volumes, implementing api.h's volumes_since / volume_get /
 * volume_latest for the daemon core (and the mock). A fixed-capacity ring of references: putting a
 * volume into a full store drops the oldest reference (a client streaming it keeps its own).
 * Thread-safe; every operation is O(capacity) at worst and never waits on anything but a short mutex. */
#ifndef SLFM_DAEMON_VOLUME_STORE_H
#define SLFM_DAEMON_VOLUME_STORE_H

#include "daemon/api.h"

typedef struct slfmd_volume_store slfmd_volume_store;

slfmd_volume_store *slfmd_volume_store_new(size_t capacity);   /* capacity >= 1 */
void slfmd_volume_store_free(slfmd_volume_store *s);            /* drops its references */

/* Takes a new reference to v. Ids must increase; a volume whose id is not above the newest is rejected
 * (returns -1). */
int slfmd_volume_store_put(slfmd_volume_store *s, slfmd_volume *v);
size_t slfmd_volume_store_since(slfmd_volume_store *s, uint64_t since_id, slfmd_volume **out, size_t max);
slfmd_volume *slfmd_volume_store_get(slfmd_volume_store *s, uint64_t id);
slfmd_volume *slfmd_volume_store_latest(slfmd_volume_store *s);

#endif
