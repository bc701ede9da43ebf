#include "daemon/volume_store.h"

#include <pthread.h>
#include <stdlib.h>

struct slfmd_volume_store {
    pthread_mutex_t lock;
    size_t capacity, count, head;   /* head: index of the oldest */
    slfmd_volume **ring;
};

slfmd_volume_store *slfmd_volume_store_new(size_t capacity)
{
    if (capacity == 0)
        return NULL;
    slfmd_volume_store *s = calloc(1, sizeof *s);
    if (!s)
        return NULL;
    s->ring = calloc(capacity, sizeof *s->ring);
    if (!s->ring) {
        free(s);
        return NULL;
    }
    s->capacity = capacity;
    pthread_mutex_init(&s->lock, NULL);
    return s;
}

void slfmd_volume_store_free(slfmd_volume_store *s)
{
    if (!s)
        return;
    for (size_t i = 0; i < s->count; i++)
        slfmd_volume_unref(s->ring[(s->head + i) % s->capacity]);
    pthread_mutex_destroy(&s->lock);
    free(s->ring);
    free(s);
}

static slfmd_volume *at(const slfmd_volume_store *s, size_t i)
{
    return s->ring[(s->head + i) % s->capacity];
}

int slfmd_volume_store_put(slfmd_volume_store *s, slfmd_volume *v)
{
    slfmd_volume *dropped = NULL;
    pthread_mutex_lock(&s->lock);
    if (s->count && at(s, s->count - 1)->id >= v->id) {
        pthread_mutex_unlock(&s->lock);
        return -1;
    }
    if (s->count == s->capacity) {
        dropped = s->ring[s->head];
        s->head = (s->head + 1) % s->capacity;
        s->count--;
    }
    s->ring[(s->head + s->count) % s->capacity] = slfmd_volume_ref(v);
    s->count++;
    pthread_mutex_unlock(&s->lock);
    slfmd_volume_unref(dropped);   /* outside the lock: freeing a large volume takes a while */
    return 0;
}

size_t slfmd_volume_store_since(slfmd_volume_store *s, uint64_t since_id, slfmd_volume **out, size_t max)
{
    size_t n = 0;
    pthread_mutex_lock(&s->lock);
    for (size_t i = 0; i < s->count && n < max; i++) {
        slfmd_volume *v = at(s, i);
        if (v->id > since_id)
            out[n++] = slfmd_volume_ref(v);
    }
    pthread_mutex_unlock(&s->lock);
    return n;
}

slfmd_volume *slfmd_volume_store_get(slfmd_volume_store *s, uint64_t id)
{
    slfmd_volume *found = NULL;
    pthread_mutex_lock(&s->lock);
    for (size_t i = 0; i < s->count; i++)
        if (at(s, i)->id == id) {
            found = slfmd_volume_ref(at(s, i));
            break;
        }
    pthread_mutex_unlock(&s->lock);
    return found;
}

slfmd_volume *slfmd_volume_store_latest(slfmd_volume_store *s)
{
    pthread_mutex_lock(&s->lock);
    slfmd_volume *v = s->count ? slfmd_volume_ref(at(s, s->count - 1)) : NULL;
    pthread_mutex_unlock(&s->lock);
    return v;
}
