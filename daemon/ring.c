/* The frame ring (see ring.h for the ownership protocol). */
#include "daemon/ring.h"

#include "recon/error.h"

#include <errno.h>
#include <stdlib.h>
#include <string.h>
#include <sys/mman.h>
#include <unistd.h>

enum { SLOT_FREE, SLOT_CAMERA, SLOT_PUBLISHED };

typedef struct {
    /* Shared with consumers. */
    _Alignas(64) atomic_uint_fast64_t seq; /* the frame it holds; RING_SEQ_NONE when not published */
    atomic_uint pins;
    atomic_bool rec_pending;
    /* Producer only. */
    int state;
    uint64_t pseq;
    ring_frame_meta meta; /* written by the producer before `seq` is published, then immutable */
} ring_slot;

struct ring {
    size_t nslots, slot_bytes;
    unsigned char *data;
    size_t map_bytes;
    ring_slot *slot;
    /* Latest slot for each seq % nslots (a hint for ring_find). */
    atomic_long *where;

    /* Recorder queue: single producer, single consumer, capacity a power of two >= nslots. */
    size_t rq_mask;
    size_t *rq;
    _Alignas(64) atomic_size_t rq_head; /* next to pop (recorder) */
    _Alignas(64) atomic_size_t rq_tail; /* next to push (producer) */

    _Alignas(64) atomic_uint_fast64_t published;
    atomic_uint_fast64_t overflow_events, pin_failures, max_fill;
    atomic_size_t rec_backlog, pinned, in_camera;
    size_t free_count; /* producer only */
};

int ring_create(size_t budget_bytes, size_t slot_bytes, ring **out)
{
    *out = NULL;
    long page = sysconf(_SC_PAGESIZE);
    if (page <= 0)
        page = 4096;
    if (slot_bytes == 0)
        return slfm_fail("ring: slot size 0");
    size_t rounded = (slot_bytes + (size_t)page - 1) / (size_t)page * (size_t)page;
    size_t n = budget_bytes / rounded;
    if (n < RING_MIN_SLOTS)
        return slfm_fail("ring: %zu bytes hold only %zu slots of %zu bytes (at least %d are needed)", budget_bytes, n,
                         rounded, RING_MIN_SLOTS);
    ring *r = calloc(1, sizeof *r);
    if (!r)
        return slfm_fail("ring: out of memory");
    r->nslots = n;
    r->slot_bytes = rounded;
    r->map_bytes = n * rounded;
    /* Populated up front so the first pass over the ring does not take a page fault per 4 KiB at the
     * camera's data rate. */
    void *mem = mmap(NULL, r->map_bytes, PROT_READ | PROT_WRITE, MAP_PRIVATE | MAP_ANONYMOUS | MAP_POPULATE, -1, 0);
    if (mem == MAP_FAILED) {
        int e = errno;
        free(r);
        errno = e;
        return slfm_fail_errno("ring: cannot allocate %zu slots of %zu bytes", n, rounded);
    }
    r->data = mem;
    r->slot = aligned_alloc(64, ((n * sizeof *r->slot) + 63) / 64 * 64);
    r->where = calloc(n, sizeof *r->where);
    size_t cap = 1;
    while (cap < n)
        cap <<= 1;
    r->rq_mask = cap - 1;
    r->rq = calloc(cap, sizeof *r->rq);
    if (!r->slot || !r->where || !r->rq) {
        ring_free(r);
        return slfm_fail("ring: out of memory");
    }
    for (size_t i = 0; i < n; i++) {
        ring_slot *s = &r->slot[i];
        memset(&s->meta, 0, sizeof s->meta);
        atomic_init(&s->seq, RING_SEQ_NONE);
        atomic_init(&s->pins, 0);
        atomic_init(&s->rec_pending, false);
        s->state = SLOT_FREE;
        s->pseq = RING_SEQ_NONE;
        atomic_init(&r->where[i], -1);
    }
    r->free_count = n;
    atomic_init(&r->rq_head, 0);
    atomic_init(&r->rq_tail, 0);
    atomic_init(&r->published, 0);
    atomic_init(&r->overflow_events, 0);
    atomic_init(&r->pin_failures, 0);
    atomic_init(&r->max_fill, 0);
    atomic_init(&r->rec_backlog, 0);
    atomic_init(&r->pinned, 0);
    atomic_init(&r->in_camera, 0);
    *out = r;
    return 0;
}

void ring_free(ring *r)
{
    if (!r)
        return;
    if (r->data)
        munmap(r->data, r->map_bytes);
    free(r->slot);
    free(r->where);
    free(r->rq);
    free(r);
}

size_t ring_slots(const ring *r) { return r->nslots; }
size_t ring_slot_bytes(const ring *r) { return r->slot_bytes; }
size_t ring_capacity_bytes(const ring *r) { return r->map_bytes; }
void *ring_slot_data(ring *r, size_t slot) { return r->data + slot * r->slot_bytes; }
const ring_frame_meta *ring_meta(const ring *r, size_t slot) { return &r->slot[slot].meta; }
uint64_t ring_published(const ring *r) { return atomic_load_explicit(&r->published, memory_order_acquire); }

static void take_slot(ring *r, ring_slot *s)
{
    if (s->state == SLOT_FREE)
        r->free_count--;
    s->state = SLOT_CAMERA;
    s->pseq = RING_SEQ_NONE;
    atomic_fetch_add_explicit(&r->in_camera, 1, memory_order_relaxed);
}

long ring_take(ring *r)
{
    if (r->free_count) {
        for (size_t i = 0; i < r->nslots; i++)
            if (r->slot[i].state == SLOT_FREE) {
                take_slot(r, &r->slot[i]);
                return (long)i;
            }
    }
    /* The reclaimable slot with the oldest frame; a pinned candidate is skipped and the search
     * repeated without it (pins are few and short). */
    for (int attempt = 0; attempt < 64; attempt++) {
        long best = -1;
        uint64_t best_seq = UINT64_MAX;
        for (size_t i = 0; i < r->nslots; i++) {
            ring_slot *s = &r->slot[i];
            if (s->state != SLOT_PUBLISHED || s->pseq >= best_seq)
                continue;
            if (atomic_load_explicit(&s->rec_pending, memory_order_acquire))
                continue;
            if (atomic_load_explicit(&s->pins, memory_order_relaxed) != 0)
                continue;
            best = (long)i;
            best_seq = s->pseq;
        }
        if (best < 0)
            return -1;
        ring_slot *s = &r->slot[best];
        /* Dekker handshake with ring_pin (both sides sequentially consistent). */
        atomic_store(&s->seq, RING_SEQ_NONE);
        if (atomic_load(&s->pins) != 0) {
            atomic_store(&s->seq, s->pseq); /* a reader got in first: leave it its frame */
            continue;
        }
        take_slot(r, s);
        return best;
    }
    return -1;
}

void ring_give_back(ring *r, size_t slot)
{
    ring_slot *s = &r->slot[slot];
    if (s->state == SLOT_CAMERA)
        atomic_fetch_sub_explicit(&r->in_camera, 1, memory_order_relaxed);
    if (s->state != SLOT_FREE)
        r->free_count++;
    s->state = SLOT_FREE;
    s->pseq = RING_SEQ_NONE;
}

/* Slots holding a frame some consumer still needs (queued for the recorder or pinned), counted
 * exactly: a frame both queued and pinned is one slot. */
static uint64_t held_slots(const ring *r)
{
    uint64_t n = 0;
    for (size_t i = 0; i < r->nslots; i++) {
        ring_slot *s = &r->slot[i];
        if (atomic_load_explicit(&s->seq, memory_order_relaxed) == RING_SEQ_NONE)
            continue;
        n += atomic_load_explicit(&s->rec_pending, memory_order_relaxed) ||
             atomic_load_explicit(&s->pins, memory_order_relaxed) != 0;
    }
    return n;
}

static void note_fill(ring *r)
{
    uint64_t fill = held_slots(r);
    uint64_t m = atomic_load_explicit(&r->max_fill, memory_order_relaxed);
    if (fill > m)
        atomic_store_explicit(&r->max_fill, fill, memory_order_relaxed);
}

uint64_t ring_publish(ring *r, size_t slot, ring_frame_meta *meta, bool record)
{
    ring_slot *s = &r->slot[slot];
    uint64_t seq = atomic_load_explicit(&r->published, memory_order_relaxed);
    meta->seq = seq;
    s->meta = *meta;
    if (s->state == SLOT_CAMERA)
        atomic_fetch_sub_explicit(&r->in_camera, 1, memory_order_relaxed);
    else if (s->state == SLOT_FREE)
        r->free_count--;
    s->state = SLOT_PUBLISHED;
    s->pseq = seq;
    atomic_store_explicit(&s->rec_pending, record, memory_order_relaxed);
    atomic_store(&s->seq, seq);
    atomic_store_explicit(&r->where[seq % r->nslots], (long)slot, memory_order_release);
    if (record) {
        atomic_fetch_add_explicit(&r->rec_backlog, 1, memory_order_relaxed);
        size_t tail = atomic_load_explicit(&r->rq_tail, memory_order_relaxed);
        r->rq[tail & r->rq_mask] = slot;
        atomic_store_explicit(&r->rq_tail, tail + 1, memory_order_release);
    }
    atomic_store_explicit(&r->published, seq + 1, memory_order_release);
    note_fill(r);
    return seq;
}

void ring_count_overflow(ring *r) { atomic_fetch_add_explicit(&r->overflow_events, 1, memory_order_relaxed); }

size_t ring_rec_backlog(const ring *r) { return atomic_load_explicit(&r->rec_backlog, memory_order_relaxed); }

int ring_rec_pop(ring *r, size_t *slot)
{
    size_t head = atomic_load_explicit(&r->rq_head, memory_order_relaxed);
    size_t tail = atomic_load_explicit(&r->rq_tail, memory_order_acquire);
    if (head == tail)
        return 0;
    *slot = r->rq[head & r->rq_mask];
    atomic_store_explicit(&r->rq_head, head + 1, memory_order_release);
    return 1;
}

void ring_rec_release(ring *r, size_t slot)
{
    atomic_store_explicit(&r->slot[slot].rec_pending, false, memory_order_release);
    atomic_fetch_sub_explicit(&r->rec_backlog, 1, memory_order_relaxed);
}

long ring_find(const ring *r, uint64_t seq)
{
    if (seq == RING_SEQ_NONE)
        return -1;
    long slot = atomic_load_explicit(&r->where[seq % r->nslots], memory_order_acquire);
    if (slot < 0 || atomic_load(&r->slot[slot].seq) != seq)
        return -1;
    return slot;
}

int ring_pin(ring *r, uint64_t seq, size_t *slot)
{
    long k = ring_find(r, seq);
    if (k < 0) {
        atomic_fetch_add_explicit(&r->pin_failures, 1, memory_order_relaxed);
        return -1;
    }
    ring_slot *s = &r->slot[k];
    if (atomic_fetch_add(&s->pins, 1) == 0)
        atomic_fetch_add_explicit(&r->pinned, 1, memory_order_relaxed);
    if (atomic_load(&s->seq) != seq) {
        ring_unpin(r, (size_t)k);
        atomic_fetch_add_explicit(&r->pin_failures, 1, memory_order_relaxed);
        return -1;
    }
    *slot = (size_t)k;
    return 0;
}

void ring_unpin(ring *r, size_t slot)
{
    if (atomic_fetch_sub(&r->slot[slot].pins, 1) == 1)
        atomic_fetch_sub_explicit(&r->pinned, 1, memory_order_relaxed);
}

void ring_counters_get(const ring *r, ring_counters *out)
{
    out->published = atomic_load_explicit(&r->published, memory_order_relaxed);
    out->overflow_events = atomic_load_explicit(&r->overflow_events, memory_order_relaxed);
    out->pin_failures = atomic_load_explicit(&r->pin_failures, memory_order_relaxed);
    out->recorder_backlog = atomic_load_explicit(&r->rec_backlog, memory_order_relaxed);
    out->pinned = atomic_load_explicit(&r->pinned, memory_order_relaxed);
    out->fill = held_slots(r);
    out->max_fill = atomic_load_explicit(&r->max_fill, memory_order_relaxed);
    out->in_camera = atomic_load_explicit(&r->in_camera, memory_order_relaxed);
}
