/* The frame ring: slot accounting, oldest-first reclaiming, the recorder's lossless queue, pins, and
 * a three-thread stress in which the producer rewrites every slot it takes (as a camera would) while
 * a recorder verifies every frame it is given and a live reader verifies every frame it pins: no
 * reader may ever see a slot being rewritten, and the recorder sees every recorded frame, in order. */
#include "daemon/ring.h"
#include "tests/check.h"

#include <pthread.h>
#include <stdatomic.h>
#include <string.h>
#include <unistd.h>

#define WORDS 512 /* 4 KiB slots */

static void stamp(ring *r, size_t slot, uint64_t value)
{
    uint64_t *w = ring_slot_data(r, slot);
    for (int i = 0; i < WORDS; i++)
        w[i] = value;
}

static bool stamped(ring *r, size_t slot, uint64_t value)
{
    const volatile uint64_t *w = ring_slot_data(r, slot);
    for (int i = 0; i < WORDS; i++)
        if (w[i] != value)
            return false;
    return true;
}

static void test_basics(void)
{
    ring *r;
    CHECK(ring_create(3 * 4096, 4096, &r) < 0); /* too few slots */
    CHECK(ring_create(16 * 4096 + 100, 4000, &r) == 0);
    CHECK_INT(ring_slots(r), 16);
    CHECK_INT(ring_slot_bytes(r), 4096);
    CHECK((uintptr_t)ring_slot_data(r, 1) % 4096 == 0);

    /* Fill the ring with recorded frames: the 17th take fails (overflow), nothing is reclaimed. */
    long slots[16];
    for (int i = 0; i < 16; i++) {
        slots[i] = ring_take(r);
        CHECK(slots[i] >= 0);
        ring_frame_meta m = {.frame_id = 100 + (uint64_t)i};
        CHECK_INT(ring_publish(r, (size_t)slots[i], &m, true), i);
    }
    CHECK_INT(ring_take(r), -1);
    ring_counters c;
    ring_counters_get(r, &c);
    CHECK_INT(c.recorder_backlog, 16);
    CHECK_INT(c.max_fill, 16);
    /* The recorder releases frames 0..2 in order; the producer then gets the oldest first. */
    for (int i = 0; i < 3; i++) {
        size_t s;
        CHECK_INT(ring_rec_pop(r, &s), 1);
        CHECK_INT(ring_meta(r, s)->seq, i);
        CHECK_INT(ring_meta(r, s)->frame_id, 100 + i);
        ring_rec_release(r, s);
    }
    /* Frame 0 pinned by a live reader: the producer skips it and takes frame 1's slot. */
    size_t pinned;
    CHECK_INT(ring_pin(r, 0, &pinned), 0);
    CHECK_INT((long)pinned, slots[0]);
    CHECK_INT(ring_take(r), slots[1]);
    CHECK_INT(ring_take(r), slots[2]);
    CHECK_INT(ring_take(r), -1);
    ring_unpin(r, pinned);
    CHECK_INT(ring_take(r), slots[0]);
    CHECK(ring_pin(r, 0, &pinned) < 0); /* gone */
    CHECK(ring_pin(r, 5, &pinned) == 0);
    ring_unpin(r, pinned);
    /* Unrecorded frames are reclaimable at once; a slot given back unfilled becomes free. */
    ring_give_back(r, (size_t)slots[1]);
    long again = ring_take(r);
    CHECK_INT(again, slots[1]);
    ring_frame_meta m = {0};
    CHECK_INT(ring_publish(r, (size_t)again, &m, false), 16);
    CHECK_INT(ring_take(r), again);
    ring_counters_get(r, &c);
    CHECK_INT(c.published, 17);
    CHECK_INT(c.recorder_backlog, 13);
    CHECK_INT(c.in_camera, 3);
    ring_free(r);
}

/* ---- stress ---- */

#define FRAMES 200000

typedef struct {
    ring *r;
    bool drop_mode;        /* record only while the backlog is small (whole "cycles" of 9) */
    atomic_bool done;
    atomic_uint_fast64_t recorder_errors, live_errors, live_reads, recorded, producer_overflows;
    atomic_uint_fast64_t recorded_flags[FRAMES / 64 + 1];
    atomic_uint_fast64_t newest;
} stress;

static void *producer(void *arg)
{
    stress *st = arg;
    ring *r = st->r;
    bool record_cycle = true;
    for (uint64_t f = 0; f < FRAMES;) {
        long s = ring_take(r);
        if (s < 0) {
            /* Full: the caller's policy decides; here the producer waits for the recorder, which a
             * real camera cannot do (it would underrun). */
            ring_count_overflow(r);
            atomic_fetch_add(&st->producer_overflows, 1);
            usleep(50);
            continue;
        }
        /* The "camera" writes the slot: first a poison value, then the frame. */
        stamp(r, (size_t)s, UINT64_MAX);
        stamp(r, (size_t)s, f);
        if (f % 9 == 0)
            record_cycle = !st->drop_mode || ring_rec_backlog(r) < ring_slots(r) / 2;
        ring_frame_meta m = {.frame_id = f};
        uint64_t seq = ring_publish(r, (size_t)s, &m, record_cycle);
        if (seq != f)
            atomic_fetch_add(&st->recorder_errors, 1);
        if (record_cycle)
            atomic_fetch_or(&st->recorded_flags[f / 64], 1ull << (f % 64));
        atomic_store(&st->newest, f);
        f++;
    }
    atomic_store(&st->done, true);
    return NULL;
}

static void *recorder(void *arg)
{
    stress *st = arg;
    uint64_t last = UINT64_MAX;
    unsigned n = 0;
    for (;;) {
        size_t s;
        if (!ring_rec_pop(st->r, &s)) {
            if (atomic_load(&st->done) && !ring_rec_pop(st->r, &s))
                break;
            usleep(20);
            continue;
        }
        const ring_frame_meta *m = ring_meta(st->r, s);
        uint64_t seq = m->seq;
        if (!stamped(st->r, s, seq) || m->frame_id != seq || (last != UINT64_MAX && seq <= last))
            atomic_fetch_add(&st->recorder_errors, 1);
        last = seq;
        atomic_fetch_add(&st->recorded, 1);
        if (st->drop_mode && ++n % 64 == 0)
            usleep(200); /* a slow disk */
        ring_rec_release(st->r, s);
    }
    return NULL;
}

static void *live(void *arg)
{
    stress *st = arg;
    while (!atomic_load(&st->done)) {
        uint64_t want = atomic_load(&st->newest);
        size_t s;
        if (ring_pin(st->r, want, &s) == 0) {
            if (!stamped(st->r, s, want) || ring_meta(st->r, s)->seq != want)
                atomic_fetch_add(&st->live_errors, 1);
            /* Hold it a little, as the assembler does while converting a frame. */
            for (volatile int i = 0; i < 2000; i++) {
            }
            if (!stamped(st->r, s, want))
                atomic_fetch_add(&st->live_errors, 1);
            ring_unpin(st->r, s);
            atomic_fetch_add(&st->live_reads, 1);
        }
        /* Also try an old frame, which is likely being reclaimed. */
        if (want > 40 && ring_pin(st->r, want - 40, &s) == 0) {
            if (!stamped(st->r, s, want - 40))
                atomic_fetch_add(&st->live_errors, 1);
            ring_unpin(st->r, s);
        }
    }
    return NULL;
}

static void run_stress(bool drop_mode)
{
    stress *st = calloc(1, sizeof *st);
    CHECK(ring_create(48 * 4096, WORDS * 8, &st->r) == 0);
    st->drop_mode = drop_mode;
    pthread_t tp, tr, tl;
    pthread_create(&tr, NULL, recorder, st);
    pthread_create(&tl, NULL, live, st);
    pthread_create(&tp, NULL, producer, st);
    pthread_join(tp, NULL);
    pthread_join(tr, NULL);
    pthread_join(tl, NULL);
    uint64_t want_recorded = 0;
    for (uint64_t f = 0; f < FRAMES; f++)
        want_recorded += (atomic_load(&st->recorded_flags[f / 64]) >> (f % 64)) & 1;
    CHECK_INT(atomic_load(&st->recorder_errors), 0);
    CHECK_INT(atomic_load(&st->live_errors), 0);
    CHECK_INT(atomic_load(&st->recorded), want_recorded);
    if (!drop_mode)
        CHECK_INT(want_recorded, FRAMES);
    /* Drop mode skips whole cycles of 9 frames only. */
    for (uint64_t c0 = 0; c0 + 9 <= FRAMES; c0 += 9) {
        int n = 0;
        for (uint64_t f = c0; f < c0 + 9; f++)
            n += (int)((atomic_load(&st->recorded_flags[f / 64]) >> (f % 64)) & 1);
        CHECK(n == 0 || n == 9);
    }
    CHECK(atomic_load(&st->live_reads) > 0);
    ring_counters c;
    ring_counters_get(st->r, &c);
    CHECK_INT(c.published, FRAMES);
    CHECK_INT(c.overflow_events, atomic_load(&st->producer_overflows));
    CHECK_INT(c.recorder_backlog, 0);
    CHECK_INT(c.pinned, 0);
    CHECK(c.max_fill <= ring_slots(st->r));
    fprintf(stderr, "stress (%s): %llu recorded, %llu live reads, %llu pin failures, %llu overflows, max fill %llu/%zu\n",
            drop_mode ? "drop" : "lossless", (unsigned long long)atomic_load(&st->recorded),
            (unsigned long long)atomic_load(&st->live_reads), (unsigned long long)c.pin_failures,
            (unsigned long long)c.overflow_events, (unsigned long long)c.max_fill, ring_slots(st->r));
    ring_free(st->r);
    free(st);
}

int main(void)
{
    test_basics();
    run_stress(false);
    run_stress(true);
    return check_exit();
}
