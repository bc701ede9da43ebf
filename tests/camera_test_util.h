/* Helpers for the camera tests: a pool of slots that tracks ownership, so a test can assert that
 * every slot queued comes back exactly once. */
#ifndef SLFM_TESTS_CAMERA_TEST_UTIL_H
#define SLFM_TESTS_CAMERA_TEST_UTIL_H

#include "drivers/camera.h"
#include "recon/error.h"
#include "tests/check.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>

#define POOL_MAX 64

typedef struct {
    size_t slot_bytes;
    int n;
    uint8_t *mem[POOL_MAX];
    int queued[POOL_MAX];   /* 1 while the camera holds it */
    int returned[POOL_MAX]; /* times it came back */
} slot_pool;

static inline void pool_init(slot_pool *p, int n, size_t slot_bytes)
{
    memset(p, 0, sizeof *p);
    p->n = n;
    p->slot_bytes = slot_bytes;
    for (int i = 0; i < n; i++) {
        p->mem[i] = aligned_alloc(64, (slot_bytes + 63) / 64 * 64);
        memset(p->mem[i], 0xA5, slot_bytes);
    }
}

static inline void pool_free(slot_pool *p)
{
    for (int i = 0; i < p->n; i++)
        free(p->mem[i]);
}

static inline int pool_queue(slot_pool *p, slfm_camera *cam, int i)
{
    memset(p->mem[i], 0xA5, p->slot_bytes); /* stale content must never pass a content check */
    if (slfm_camera_queue_slot(cam, p->mem[i], p->slot_bytes, (void *)(intptr_t)i) < 0) {
        fprintf(stderr, "queue slot %d: %s\n", i, slfm_error());
        return -1;
    }
    p->queued[i] = 1;
    return 0;
}

static inline void pool_queue_all(slot_pool *p, slfm_camera *cam)
{
    for (int i = 0; i < p->n; i++)
        if (!p->queued[i])
            CHECK(pool_queue(p, cam, i) == 0);
}

/* Records a slot coming back; checks that it is one of ours, held by the camera, untouched fields. */
static inline int pool_returned(slot_pool *p, const slfm_frame *f)
{
    int i = (int)(intptr_t)f->user;
    if (i < 0 || i >= p->n || f->data != p->mem[i] || f->capacity != p->slot_bytes) {
        CHECK_MSG(0, "frame returned a slot that is not ours (user %d)", i);
        return -1;
    }
    CHECK_MSG(p->queued[i], "slot %d returned while not held by the camera", i);
    p->queued[i] = 0;
    p->returned[i]++;
    return i;
}

static inline int pool_held(const slot_pool *p)
{
    int n = 0;
    for (int i = 0; i < p->n; i++)
        n += p->queued[i];
    return n;
}

/* After stop: drains every frame and UNUSED slot; returns how many came back. */
static inline int pool_drain(slot_pool *p, slfm_camera *cam)
{
    int got = 0;
    slfm_frame f;
    int rc;
    while ((rc = slfm_camera_next_frame(cam, &f, 200)) == 1) {
        pool_returned(p, &f);
        got++;
    }
    CHECK_INT(rc, 0);
    return got;
}

static inline void counters_monotonic(const slfm_camera_counters *a, const slfm_camera_counters *b)
{
    const uint64_t *x = (const uint64_t *)a, *y = (const uint64_t *)b;
    for (size_t i = 0; i < sizeof *a / sizeof(uint64_t); i++)
        CHECK_MSG(y[i] >= x[i], "counter %zu went backwards: %llu -> %llu", i, (unsigned long long)x[i],
                  (unsigned long long)y[i]);
}

#endif
