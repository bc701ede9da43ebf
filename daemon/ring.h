/* The frame ring: preallocated camera slots shared by one producer and two consumers.
 *
 * Memory. One allocation of `nslots` slots, each `slot_bytes` rounded up to the page size (so every
 * slot is page- and therefore cache-line-aligned, as Aravis and DMA engines like), sized from the
 * configured byte budget. The camera fills slots in place (drivers/camera.h's slot contract); nothing
 * is copied on the way in.
 *
 * Ownership. Every slot is in exactly one place:
 *   FREE       owned by the producer (the acquisition thread), ready to be queued to the camera;
 *   CAMERA     queued to the camera, which may write it at any moment: nobody else touches it;
 *   PUBLISHED  holds frame number `seq` (0, 1, 2, ... in publication order) and its metadata,
 *              immutable until the slot is reclaimed.
 * Only the producer moves slots between these states, so the producer never waits for a consumer.
 * A published slot is reclaimable once the recorder no longer needs it (it was not queued for
 * recording, or the recorder released it) and no live reader has it pinned. When the producer needs
 * a slot for the camera it takes a FREE one, else the reclaimable slot holding the oldest frame;
 * if there is none the ring is full: ring_take() fails, the caller counts an overflow event and
 * applies the recorder's policy. Nothing is ever overwritten silently.
 *
 * Consumers.
 *   Recorder (lossless, in order): the producer queues each frame it wants recorded on a
 *   single-producer single-consumer queue of slot indices (capacity >= nslots, so a push never
 *   fails); the recorder pops, writes, and calls ring_rec_release(). A slot the recorder holds is
 *   never reclaimed, so the recorder never sees a frame change under it.
 *   Live pipeline (newest wins, never blocks the producer): ring_pin(seq) takes a reference to the
 *   slot holding frame `seq` if it still does. Pinning and reclaiming use a Dekker-style handshake on
 *   two sequentially consistent atomics: the pinner increments `pins` and then re-reads `seq`; the
 *   producer marks the slot busy (seq = RING_SEQ_NONE) and then reads `pins`, backing off (restoring
 *   the slot) if it is pinned. At least one side sees the other's write, so a reader that passed the
 *   check holds a slot the producer will not reuse until ring_unpin(); a reader that lost the race
 *   fails cleanly (the frame is gone) and never reads a slot being overwritten.
 *
 * Counters: published, overflow events, max fill (slots held by consumers: recorder backlog plus
 * pinned), all monotonic for the life of the ring.
 */
#ifndef SLFM_DAEMON_RING_H
#define SLFM_DAEMON_RING_H

#include "drivers/camera.h"

#include <stdatomic.h>
#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define RING_SEQ_NONE UINT64_MAX
#define RING_MIN_SLOTS 4

/* Flags of a frame (ring_frame_meta.flags), set by the scan synchronisation. */
enum {
    RING_FRAME_LATE = 1u << 0,       /* exposed or delivered later than its slot in the scan allows */
    RING_FRAME_DUPLICATE = 1u << 1,  /* repeated camera id */
    RING_FRAME_GAP_BEFORE = 1u << 2, /* camera ids were missing before this frame */
    RING_FRAME_DESYNC = 1u << 3,     /* scan position unknown (synchronisation lost): scan_index -1 */
    RING_FRAME_UNVERIFIED = 1u << 4, /* the galvo could not be verified for this frame (set by consumers) */
    RING_FRAME_EDGE_MISMATCH = 1u << 5, /* the exposure edge disagreed with the frame's timing */
    RING_FRAME_STALE_CYCLE = 1u << 6,/* belongs to a cycle already closed (arrived out of order) */
};

/* Everything known about one frame. */
typedef struct {
    uint64_t seq;                  /* ring publication number (0, 1, ...; continues across acquisitions) */
    uint64_t acquisition;          /* acquisition number (1, 2, ...) */
    uint32_t galvo_epoch;          /* galvo homing epoch (daemon/galvo_monitor.h) */
    uint64_t frame_id;             /* camera id, unwrapped to 64 bits (SLFM_FRAME_ID_UNKNOWN if none) */
    uint64_t raw_id;               /* as sent by the camera */
    uint64_t ids_skipped;          /* camera ids missing just before this frame */
    int32_t scan_index;            /* galvo table entry during the exposure, 0..phases-1; -1 unknown */
    int32_t phase;                 /* scan phase of that entry (recon/realign.h numbering); -1 unknown */
    int64_t ordinal;               /* exposure number within the acquisition (0 = first); -1 unknown */
    uint64_t cycle;                /* scan cycle (ordinal / phases); UINT64_MAX unknown */
    uint64_t camera_timestamp_ns;  /* camera clock (exposure start for the simulator) */
    uint64_t host_monotonic_ns;    /* transfer completed, CLOCK_MONOTONIC */
    uint64_t host_realtime_ns;     /* same moment, CLOCK_REALTIME */
    uint64_t trigger_ns;           /* the exposure's trigger/exposure-active edge, CLOCK_MONOTONIC; 0 none */
    double exposure_us;
    slfm_frame_status status;
    uint32_t flags;                /* RING_FRAME_* */
    uint32_t width, height;
    slfm_pixel_format format;
    size_t size;                   /* image bytes */
} ring_frame_meta;

typedef struct ring ring;

/* Creates a ring of as many slots of slot_bytes as fit in budget_bytes (at least RING_MIN_SLOTS).
 * Fails with a message naming the sizes. */
int ring_create(size_t budget_bytes, size_t slot_bytes, ring **out);
void ring_free(ring *r);

size_t ring_slots(const ring *r);
size_t ring_slot_bytes(const ring *r);      /* the rounded slot size */
size_t ring_capacity_bytes(const ring *r);  /* slots * slot size */
void *ring_slot_data(ring *r, size_t slot);

/* ---- producer (one thread) ---- */

/* Takes a slot for the camera (FREE first, else the oldest reclaimable frame). Returns the slot
 * index, or -1 if every slot is held (by the camera, the recorder or pinned readers). */
long ring_take(ring *r);
/* The camera gave a slot back unfilled (SLFM_FRAME_UNUSED): it becomes FREE. */
void ring_give_back(ring *r, size_t slot);
/* Publishes a filled slot: assigns meta->seq (returned) and, if `record`, queues it for the recorder. */
uint64_t ring_publish(ring *r, size_t slot, ring_frame_meta *meta, bool record);
/* Counts an overflow event (the producer found no slot). */
void ring_count_overflow(ring *r);
/* Slots the recorder has been given and not yet released (its backlog). */
size_t ring_rec_backlog(const ring *r);

/* ---- recorder (one thread) ---- */

/* Pops the next frame to record: 1 with *slot, 0 if none is queued. The slot's data and meta stay
 * valid until ring_rec_release(). */
int ring_rec_pop(ring *r, size_t *slot);
void ring_rec_release(ring *r, size_t slot);

/* ---- any consumer ---- */

const ring_frame_meta *ring_meta(const ring *r, size_t slot);
/* The slot holding frame `seq` (as last published there) or -1 if it is not in the ring. */
long ring_find(const ring *r, uint64_t seq);
/* Pins the slot holding frame `seq`: 0 on success (*slot set; read it freely, then ring_unpin), -1
 * if that frame is no longer in the ring. */
int ring_pin(ring *r, uint64_t seq, size_t *slot);
void ring_unpin(ring *r, size_t slot);
/* The number of frames published so far (the next seq). */
uint64_t ring_published(const ring *r);

typedef struct {
    uint64_t published;        /* frames published */
    uint64_t overflow_events;  /* times the producer found every slot held */
    uint64_t pin_failures;     /* ring_pin calls that found the frame gone */
    uint64_t fill;             /* slots held now by the recorder's backlog or pins */
    uint64_t max_fill;         /* the largest fill seen */
    uint64_t in_camera;        /* slots the camera holds now */
    uint64_t recorder_backlog; /* frames queued for the recorder, not yet released */
    uint64_t pinned;           /* slots pinned now */
} ring_counters;

void ring_counters_get(const ring *r, ring_counters *out);

#endif
