/* Unwrapping of camera frame ids into a monotonic 64-bit sequence.
 *
 * GigE Vision 1.x block ids are 16 bits wide and skip 0 on wrap-around (65535 is followed by 1);
 * USB3 Vision and GigE Vision 2 extended ids are 64 bits. The unwrapper turns the raw ids of
 * successive frames into a 64-bit id that advances by the number of ids the camera issued, so a
 * consumer sees lost frames as gaps and repeated ids as duplicates, across any number of wraps.
 *
 * Not thread-safe: one unwrapper per frame stream, fed in arrival order.
 */
#ifndef SLFM_DRIVERS_FRAME_ID_H
#define SLFM_DRIVERS_FRAME_ID_H

#include <stdbool.h>
#include <stdint.h>

/* What one raw id meant relative to the previous one. */
typedef enum {
    SLFM_ID_FIRST,         /* the first id seen */
    SLFM_ID_NEXT,          /* exactly the next id */
    SLFM_ID_GAP,           /* ids were skipped: `skipped` frames never arrived */
    SLFM_ID_DUPLICATE,     /* the same raw id as the previous frame */
    SLFM_ID_DISCONTINUITY, /* the id went backwards (camera restarted its counter, or reordering) */
} slfm_id_event;

typedef struct {
    unsigned bits;         /* 16 or 64 */
    bool zero_invalid;     /* raw id 0 is never issued (GigE Vision): a wrap goes max -> 1 */
    bool have_last;
    uint64_t last_raw;
    uint64_t last_id;
} slfm_frame_id_unwrapper;

/* bits: 1..64. zero_invalid: true for GigE Vision block ids. The first unwrapped id equals the first
 * raw id (so a 64-bit camera's ids pass through unchanged). */
void slfm_frame_id_init(slfm_frame_id_unwrapper *u, unsigned bits, bool zero_invalid);

/* Feeds the next raw id; returns its 64-bit id and classifies it. `skipped` (may be NULL) receives
 * the number of ids missing before this one (SLFM_ID_GAP only, else 0). A duplicate returns the
 * previous id again. A backward step larger than half the id range cannot be told apart from a
 * long gap for 16-bit ids; it is classified by the shorter distance: a jump back of less than half
 * the range is a DISCONTINUITY, after which the unwrapper resynchronises on the new raw id and the
 * 64-bit id continues at previous + 1 (it never goes backwards). */
uint64_t slfm_frame_id_next(slfm_frame_id_unwrapper *u, uint64_t raw, slfm_id_event *event, uint64_t *skipped);

/* The raw id that follows `raw` on a camera with this id width (used by simulators). */
uint64_t slfm_frame_id_raw_successor(unsigned bits, bool zero_invalid, uint64_t raw);

#endif
