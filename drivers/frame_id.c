#include "drivers/frame_id.h"

static uint64_t id_mask(unsigned bits)
{
    return bits >= 64 ? UINT64_MAX : (UINT64_C(1) << bits) - 1;
}

void slfm_frame_id_init(slfm_frame_id_unwrapper *u, unsigned bits, bool zero_invalid)
{
    u->bits = bits == 0 || bits > 64 ? 64 : bits;
    u->zero_invalid = zero_invalid;
    u->have_last = false;
    u->last_raw = 0;
    u->last_id = 0;
}

uint64_t slfm_frame_id_raw_successor(unsigned bits, bool zero_invalid, uint64_t raw)
{
    uint64_t next = (raw + 1) & id_mask(bits);
    if (zero_invalid && next == 0)
        next = 1;
    return next;
}

/* Forward distance from a to b in issued ids: the modular difference, less one if the step
 * crossed the skipped zero. */
static uint64_t forward_distance(const slfm_frame_id_unwrapper *u, uint64_t a, uint64_t b)
{
    uint64_t d = (b - a) & id_mask(u->bits);
    if (u->zero_invalid && b < a && d > 0)
        d--; /* a..max, (0 skipped), 1..b */
    return d;
}

uint64_t slfm_frame_id_next(slfm_frame_id_unwrapper *u, uint64_t raw, slfm_id_event *event, uint64_t *skipped)
{
    slfm_id_event ev;
    uint64_t skip = 0;
    raw &= id_mask(u->bits);
    if (!u->have_last) {
        u->have_last = true;
        u->last_raw = raw;
        u->last_id = raw;
        ev = SLFM_ID_FIRST;
    } else if (raw == u->last_raw) {
        ev = SLFM_ID_DUPLICATE;
    } else {
        uint64_t d = forward_distance(u, u->last_raw, raw);
        uint64_t half = id_mask(u->bits) / 2;
        if (d <= half) {
            ev = d == 1 ? SLFM_ID_NEXT : SLFM_ID_GAP;
            skip = d - 1;
            u->last_id += d;
        } else {
            ev = SLFM_ID_DISCONTINUITY;
            u->last_id += 1;
        }
        u->last_raw = raw;
    }
    if (event)
        *event = ev;
    if (skipped)
        *skipped = skip;
    return u->last_id;
}
