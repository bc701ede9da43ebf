#include "daemon/event_bus.h"

#include <pthread.h>
#include <stdlib.h>

#define BUS_MAX_SUBSCRIBERS 16

struct slfmd_event_bus {
    /* Readers (publishers) share the lock; (un)subscribe takes it exclusively, which is what makes
     * unsubscribe wait for calls in progress. */
    pthread_rwlock_t lock;
    struct {
        slfmd_event_fn fn;
        void *user;
    } subs[BUS_MAX_SUBSCRIBERS];
};

slfmd_event_bus *slfmd_event_bus_new(void)
{
    slfmd_event_bus *bus = calloc(1, sizeof *bus);
    if (bus && pthread_rwlock_init(&bus->lock, NULL) != 0) {
        free(bus);
        return NULL;
    }
    return bus;
}

void slfmd_event_bus_free(slfmd_event_bus *bus)
{
    if (!bus)
        return;
    pthread_rwlock_destroy(&bus->lock);
    free(bus);
}

int slfmd_event_bus_subscribe(slfmd_event_bus *bus, slfmd_event_fn fn, void *user)
{
    int id = -1;
    pthread_rwlock_wrlock(&bus->lock);
    for (int i = 0; i < BUS_MAX_SUBSCRIBERS; i++)
        if (!bus->subs[i].fn) {
            bus->subs[i].fn = fn;
            bus->subs[i].user = user;
            id = i;
            break;
        }
    pthread_rwlock_unlock(&bus->lock);
    return id;
}

void slfmd_event_bus_unsubscribe(slfmd_event_bus *bus, int id)
{
    if (id < 0 || id >= BUS_MAX_SUBSCRIBERS)
        return;
    pthread_rwlock_wrlock(&bus->lock);
    bus->subs[id].fn = NULL;
    bus->subs[id].user = NULL;
    pthread_rwlock_unlock(&bus->lock);
}

void slfmd_event_bus_publish(slfmd_event_bus *bus, slfmd_event_type type, const json_t *data)
{
    pthread_rwlock_rdlock(&bus->lock);
    for (int i = 0; i < BUS_MAX_SUBSCRIBERS; i++)
        if (bus->subs[i].fn)
            bus->subs[i].fn(bus->subs[i].user, type, data);
    pthread_rwlock_unlock(&bus->lock);
}
