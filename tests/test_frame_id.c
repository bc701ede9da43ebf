/* Frame-id unwrapping against an independent reference: a 64-bit truth counter from which the raw
 * 16-bit GigE-style ids (0 skipped) are derived, with random gaps, duplicates and wraps. */
#include "drivers/frame_id.h"
#include "recon/rng.h"
#include "tests/check.h"

/* The raw GigE Vision id of the n-th issued id (n >= 1 counts 1, 2, ..., 65535, 1, ...). */
static uint64_t gige_raw(uint64_t n)
{
    return (n - 1) % 65535 + 1;
}

int main(void)
{
    slfm_frame_id_unwrapper u;
    slfm_id_event ev;
    uint64_t skipped;

    /* Exact wrap behaviour. */
    slfm_frame_id_init(&u, 16, true);
    CHECK_INT(slfm_frame_id_next(&u, 65534, &ev, &skipped), 65534);
    CHECK_INT(ev, SLFM_ID_FIRST);
    CHECK_INT(slfm_frame_id_next(&u, 65535, &ev, &skipped), 65535);
    CHECK_INT(ev, SLFM_ID_NEXT);
    CHECK_INT(slfm_frame_id_next(&u, 1, &ev, &skipped), 65536); /* 0 is never issued */
    CHECK_INT(ev, SLFM_ID_NEXT);
    CHECK_INT(skipped, 0);
    CHECK_INT(slfm_frame_id_next(&u, 3, &ev, &skipped), 65538);
    CHECK_INT(ev, SLFM_ID_GAP);
    CHECK_INT(skipped, 1);
    CHECK_INT(slfm_frame_id_next(&u, 3, &ev, &skipped), 65538);
    CHECK_INT(ev, SLFM_ID_DUPLICATE);
    CHECK_INT(slfm_frame_id_next(&u, 2, &ev, &skipped), 65539); /* backwards: never decreases */
    CHECK_INT(ev, SLFM_ID_DISCONTINUITY);
    CHECK_INT(slfm_frame_id_next(&u, 3, &ev, &skipped), 65540); /* resynchronised on 2 */
    CHECK_INT(ev, SLFM_ID_NEXT);
    /* Gap across the wrap: 65533 -> 2 skips 65534, 65535, 1. */
    slfm_frame_id_init(&u, 16, true);
    slfm_frame_id_next(&u, 65533, NULL, NULL);
    CHECK_INT(slfm_frame_id_next(&u, 2, &ev, &skipped), 65537);
    CHECK_INT(skipped, 3);
    /* Plain 16-bit counters (0 valid) and 64-bit pass-through. */
    slfm_frame_id_init(&u, 16, false);
    slfm_frame_id_next(&u, 65535, NULL, NULL);
    CHECK_INT(slfm_frame_id_next(&u, 0, &ev, NULL), 65536);
    CHECK_INT(ev, SLFM_ID_NEXT);
    slfm_frame_id_init(&u, 64, false);
    CHECK_INT(slfm_frame_id_next(&u, UINT64_C(1) << 40, NULL, NULL), UINT64_C(1) << 40);
    CHECK_INT(slfm_frame_id_next(&u, (UINT64_C(1) << 40) + 5, &ev, &skipped), (UINT64_C(1) << 40) + 5);
    CHECK_INT(skipped, 4);
    /* Successor. */
    CHECK_INT(slfm_frame_id_raw_successor(16, true, 65535), 1);
    CHECK_INT(slfm_frame_id_raw_successor(16, false, 65535), 0);
    CHECK_INT(slfm_frame_id_raw_successor(64, false, 7), 8);

    /* Random streams: 200k frames, ~1% gaps (1..1000 ids), ~0.5% duplicates, through many wraps. */
    slfm_rng rng;
    slfm_rng_seed(&rng, 20250601);
    for (int trial = 0; trial < 4; trial++) {
        uint64_t truth = 1 + slfm_rng_below(&rng, 65535);
        slfm_frame_id_init(&u, 16, true);
        uint64_t first = slfm_frame_id_next(&u, gige_raw(truth), &ev, NULL);
        CHECK_INT(first, gige_raw(truth));
        uint64_t offset = truth - first, missing = 0, truth_missing = 0, dups = 0, truth_dups = 0;
        int bad = 0;
        for (int i = 0; i < 200000; i++) {
            double r = slfm_rng_uniform(&rng);
            if (r < 0.005) {
                truth_dups++;
            } else {
                uint64_t step = r < 0.015 ? 2 + slfm_rng_below(&rng, 1000) : 1;
                truth += step;
                truth_missing += step - 1;
            }
            uint64_t id = slfm_frame_id_next(&u, gige_raw(truth), &ev, &skipped);
            missing += skipped;
            dups += ev == SLFM_ID_DUPLICATE;
            if (id + offset != truth && bad++ < 5)
                CHECK_MSG(0, "trial %d frame %d: unwrapped %llu, truth %llu", trial, i, (unsigned long long)(id + offset),
                          (unsigned long long)truth);
        }
        CHECK_INT(missing, truth_missing);
        CHECK_INT(dups, truth_dups);
        CHECK(truth > 65535 * 3); /* several wraps happened */
    }
    return check_exit();
}
