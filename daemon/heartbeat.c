#include "daemon/heartbeat.h"

#include "drivers/clock.h"

#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

struct slfmd_heartbeat {
    slfmd_heartbeats *owner;
    char name[32];
    uint32_t allowance_ms;
    atomic_bool used;
    atomic_uint_fast64_t last_ns;
};

struct slfmd_heartbeats {
    pthread_mutex_t lock;
    slfmd_heartbeat slot[SLFMD_HEARTBEAT_MAX];
};

slfmd_heartbeats *slfmd_heartbeats_new(void)
{
    slfmd_heartbeats *hb = calloc(1, sizeof *hb);
    if (!hb)
        return NULL;
    pthread_mutex_init(&hb->lock, NULL);
    for (int i = 0; i < SLFMD_HEARTBEAT_MAX; i++) {
        hb->slot[i].owner = hb;
        atomic_init(&hb->slot[i].used, false);
        atomic_init(&hb->slot[i].last_ns, 0);
    }
    return hb;
}

void slfmd_heartbeats_free(slfmd_heartbeats *hb)
{
    if (!hb)
        return;
    pthread_mutex_destroy(&hb->lock);
    free(hb);
}

slfmd_heartbeat *slfmd_heartbeat_register(slfmd_heartbeats *hb, const char *name, uint32_t allowance_ms)
{
    if (!hb)
        return NULL;
    pthread_mutex_lock(&hb->lock);
    slfmd_heartbeat *h = NULL;
    for (int i = 0; i < SLFMD_HEARTBEAT_MAX && !h; i++)
        if (!atomic_load(&hb->slot[i].used))
            h = &hb->slot[i];
    if (h) {
        snprintf(h->name, sizeof h->name, "%s", name);
        h->allowance_ms = allowance_ms;
        atomic_store(&h->last_ns, slfm_monotonic_ns());
        atomic_store(&h->used, true);
    }
    pthread_mutex_unlock(&hb->lock);
    return h;
}

void slfmd_heartbeat_unregister(slfmd_heartbeat *h)
{
    if (!h)
        return;
    pthread_mutex_lock(&h->owner->lock);
    atomic_store(&h->used, false);
    pthread_mutex_unlock(&h->owner->lock);
}

void slfmd_heartbeat_beat(slfmd_heartbeat *h)
{
    if (h)
        atomic_store_explicit(&h->last_ns, slfm_monotonic_ns(), memory_order_relaxed);
}

bool slfmd_heartbeats_healthy(slfmd_heartbeats *hb, const char **stale)
{
    uint64_t now = slfm_monotonic_ns();
    bool ok = true;
    pthread_mutex_lock(&hb->lock);
    for (int i = 0; i < SLFMD_HEARTBEAT_MAX && ok; i++) {
        slfmd_heartbeat *h = &hb->slot[i];
        if (!atomic_load(&h->used))
            continue;
        uint64_t last = atomic_load_explicit(&h->last_ns, memory_order_relaxed);
        if (now > last && now - last > (uint64_t)h->allowance_ms * 1000000u) {
            ok = false;
            if (stale)
                *stale = h->name;
        }
    }
    pthread_mutex_unlock(&hb->lock);
    return ok;
}

json_t *slfmd_heartbeats_json(slfmd_heartbeats *hb)
{
    json_t *o = json_object();
    uint64_t now = slfm_monotonic_ns();
    pthread_mutex_lock(&hb->lock);
    for (int i = 0; i < SLFMD_HEARTBEAT_MAX; i++) {
        slfmd_heartbeat *h = &hb->slot[i];
        if (!atomic_load(&h->used))
            continue;
        uint64_t last = atomic_load_explicit(&h->last_ns, memory_order_relaxed);
        double ago_ms = now > last ? (double)(now - last) / 1e6 : 0.0;
        json_object_set_new(o, h->name,
                            json_pack("{s:f, s:i, s:b}", "last_beat_ms_ago", ago_ms, "allowance_ms",
                                      (int)h->allowance_ms, "healthy", ago_ms <= h->allowance_ms));
    }
    pthread_mutex_unlock(&hb->lock);
    return o;
}
