#include "recon/otf_cache.h"

#include "recon/error.h"
#include "recon/huge_alloc.h"

#include <stdlib.h>
#include <string.h>

int slfm_otf_cache_init(slfm_otf_cache *c, int nkeys, size_t entry_len, size_t budget, int ring_want)
{
    memset(c, 0, sizeof *c);
    c->entry_len = entry_len;
    c->nkeys = nkeys;
    const size_t entry_bytes = entry_len * sizeof(fftwf_complex);
    size_t cap = budget / entry_bytes;
    if (cap >= (size_t)nkeys) {
        c->pinned_cap = nkeys;
    } else {
        size_t ring = (size_t)(ring_want > 0 ? ring_want : 0);
        if (ring > cap / 2)
            ring = cap / 2;
        c->ring_cap = (int)ring;
        c->pinned_cap = (int)(cap - ring);
    }
    c->pinned_slot = malloc(sizeof(int) * (size_t)nkeys);
    c->ring_slot = malloc(sizeof(int) * (size_t)nkeys);
    if (!c->pinned_slot || !c->ring_slot)
        goto oom;
    for (int k = 0; k < nkeys; k++)
        c->pinned_slot[k] = c->ring_slot[k] = -1;
    if (c->pinned_cap > 0 && !(c->pinned = slfm_huge_alloc(entry_bytes * (size_t)c->pinned_cap)))
        goto oom;
    if (c->ring_cap > 0) {
        c->ring = malloc(sizeof *c->ring * (size_t)c->ring_cap);
        c->ring_key = malloc(sizeof(int) * (size_t)c->ring_cap);
        c->ring_arena = slfm_huge_alloc(entry_bytes * (size_t)c->ring_cap);
        if (!c->ring || !c->ring_key || !c->ring_arena)
            goto oom;
        for (int i = 0; i < c->ring_cap; i++) {
            c->ring[i] = c->ring_arena + (size_t)i * entry_len;
            c->ring_key[i] = -1;
        }
    }
    return 0;
oom:
    slfm_otf_cache_free(c);
    return slfm_fail("otf cache: out of memory for %zu bytes", budget);
}

void slfm_otf_cache_free(slfm_otf_cache *c)
{
    free(c->pinned_slot);
    free(c->ring_slot);
    free(c->pinned);
    free(c->ring);
    free(c->ring_key);
    free(c->ring_arena);
    memset(c, 0, sizeof *c);
}

fftwf_complex *slfm_otf_cache_lookup(slfm_otf_cache *c, int key)
{
    int s = c->pinned_slot[key];
    if (s >= 0) {
        c->hits++;
        return c->pinned + (size_t)s * c->entry_len;
    }
    s = c->ring_slot[key];
    if (s >= 0) {
        c->hits++;
        return c->ring[s];
    }
    c->misses++;
    return NULL;
}

fftwf_complex *slfm_otf_cache_pin(slfm_otf_cache *c, int key)
{
    if (c->pinned_used >= c->pinned_cap)
        return NULL;
    int s = c->pinned_used++;
    c->pinned_slot[key] = s;
    return c->pinned + (size_t)s * c->entry_len;
}

void slfm_otf_cache_ring_insert(slfm_otf_cache *c, int key, fftwf_complex **buf)
{
    if (c->ring_cap == 0)
        return;
    const int s = c->ring_next;
    c->ring_next = (s + 1) % c->ring_cap;
    if (c->ring_key[s] >= 0)
        c->ring_slot[c->ring_key[s]] = -1;
    c->ring_key[s] = key;
    c->ring_slot[key] = s;
    fftwf_complex *old = c->ring[s];
    c->ring[s] = *buf;
    *buf = old;
}

size_t slfm_otf_cache_bytes_used(const slfm_otf_cache *c)
{
    int ring_used = 0;
    for (int i = 0; i < c->ring_cap; i++)
        ring_used += c->ring_key[i] >= 0;
    return (size_t)(c->pinned_used + ring_used) * c->entry_len * sizeof(fftwf_complex);
}

size_t slfm_otf_cache_bytes_limit(const slfm_otf_cache *c)
{
    return (size_t)(c->pinned_cap + c->ring_cap) * c->entry_len * sizeof(fftwf_complex);
}
