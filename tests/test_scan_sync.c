/* Scan synchronisation against a model rig whose truth is known: exposures on a period grid, the
 * galvo stepping once per exposure (camera master) or once per trigger (external master), 16-bit camera
 * ids through the drivers' unwrapper (so wraps, gaps and duplicates arrive as the daemon sees them),
 * and faults: dropped frames, duplicated ids, stalls, bad status, late delivery, ignored triggers,
 * counter restarts. Every labelled frame must carry its true scan index; exactly the cycles whose nine
 * frames all arrived intact and on time are completed; the rest are dropped with the right reason. */
#include "daemon/ring.h"
#include "daemon/scan_sync.h"
#include "drivers/frame_id.h"
#include "tests/check.h"

#include <stdint.h>
#include <string.h>

#define T_NS 10000000ull /* 10 ms period */
#define EXPOSURE_NS 8000000ull

typedef struct {
    scan_sync *s;
    slfm_frame_id_unwrapper u;
    uint64_t raw;            /* next raw id the camera issues */
    uint64_t last_raw;
    uint64_t t;              /* time of the next grid slot */
    int64_t galvo;           /* galvo steps so far = true ordinal of the next exposure */
    uint64_t seq;
    /* Outcomes. */
    int mislabelled, labelled, unknown;
    uint64_t completed[4096];
    int ncompleted;
    uint64_t dropped[CYCLE_DROP_REASONS];
    bool desync_seen;
} rig;

static void rig_init(rig *r, scan_master master, uint64_t first_raw)
{
    memset(r, 0, sizeof *r);
    scan_sync_config c = {.master = master, .phases = 9, .period_ns = T_NS, .exposure_ns = EXPOSURE_NS,
                          .max_latency_ns = 50000000ull};
    static const int order[9] = {6, 7, 8, 5, 2, 1, 0, 3, 4};
    memcpy(c.order, order, sizeof order);
    if (scan_sync_create(&c, &r->s) < 0)
        abort();
    slfm_frame_id_init(&r->u, 16, true);
    r->raw = first_raw;
    r->t = 5000000000ull;
}

static void account(rig *r, const scan_result *res, int64_t truth)
{
    if (res->label.scan_index >= 0) {
        r->labelled++;
        if (truth < 0 || res->label.scan_index != (int)(truth % 9) || res->label.ordinal != truth) {
            r->mislabelled++;
            fprintf(stderr, "mislabelled: truth ordinal %lld, label ordinal %lld index %d\n", (long long)truth,
                    (long long)res->label.ordinal, res->label.scan_index);
        }
    } else {
        r->unknown++;
    }
    for (int i = 0; i < res->ndropped; i++)
        r->dropped[res->dropped[i].reason] += res->dropped[i].count;
    if (res->completed) {
        if (r->ncompleted < 4096)
            r->completed[r->ncompleted] = res->completed_cycle;
        r->ncompleted++;
        /* The tokens are the frames of entries 0..8 in order. */
        for (int t = 1; t < 9; t++)
            CHECK(res->tokens[t].seq == res->tokens[t - 1].seq + 1);
    }
    r->desync_seen |= res->desync;
}

typedef struct {
    bool drop;          /* exposed and numbered, not delivered */
    bool dup;           /* repeats the previous raw id */
    bool bad;           /* delivered with a failed status */
    uint64_t delay_ns;  /* extra delivery delay */
} frame_fault;

/* One exposure in camera master: the galvo steps at its end. */
static void expose(rig *r, frame_fault f)
{
    int64_t truth = r->galvo;
    uint64_t ts = r->t;
    scan_sync_edge(r->s, ts); /* exposure-active rising edge */
    uint64_t raw = f.dup ? r->last_raw : r->raw;
    if (!f.dup)
        r->raw = slfm_frame_id_raw_successor(16, true, r->raw);
    r->last_raw = raw;
    r->galvo++;
    r->t += T_NS;
    if (f.drop)
        return;
    slfm_id_event ev;
    uint64_t skipped;
    uint64_t id = slfm_frame_id_next(&r->u, raw, &ev, &skipped);
    scan_frame_in in = {.status = f.bad ? SLFM_FRAME_MISSING_PACKETS : SLFM_FRAME_OK,
                        .id = id,
                        .duplicate = ev == SLFM_ID_DUPLICATE,
                        .discontinuity = ev == SLFM_ID_DISCONTINUITY,
                        .camera_timestamp_ns = ts + 1000000000000ull, /* camera clock: another epoch */
                        .host_monotonic_ns = ts + EXPOSURE_NS + 2000000ull + f.delay_ns};
    scan_result res;
    scan_token tok = {r->seq, r->seq};
    r->seq++;
    scan_sync_frame(r->s, &in, tok, &res);
    account(r, &res, f.dup ? -1 : truth);
}

static void stall(rig *r, int periods) { r->t += (uint64_t)periods * T_NS; } /* no exposures, no steps */

static bool completed_has(const rig *r, uint64_t c)
{
    for (int i = 0; i < r->ncompleted; i++)
        if (r->completed[i] == c)
            return true;
    return false;
}

static void test_clean_run_with_wraps(void)
{
    rig r;
    rig_init(&r, SCAN_MASTER_CAMERA, 65500); /* wraps twice in 140000 frames? once every 65535 */
    for (int i = 0; i < 9 * 1000; i++)
        expose(&r, (frame_fault){0});
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.labelled, 9000);
    CHECK_INT(r.ncompleted, 1000);
    for (int c = 0; c < 1000; c++)
        CHECK(completed_has(&r, (uint64_t)c));
    for (int k = 0; k < CYCLE_DROP_REASONS; k++)
        CHECK_INT(r.dropped[k], 0);
    scan_sync_counters sc;
    scan_sync_counters_get(r.s, &sc);
    CHECK_INT(sc.edges_matched, 9000);
    CHECK_INT(sc.edge_mismatches, 0);
    scan_sync_free(r.s);

    /* Many wraps of the 16-bit id. */
    rig_init(&r, SCAN_MASTER_CAMERA, 1);
    for (int i = 0; i < 9 * 16000; i++)
        expose(&r, (frame_fault){0});
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.ncompleted, 16000);
    scan_sync_free(r.s);
}

static void test_faults_camera_master(void)
{
    rig r;
    rig_init(&r, SCAN_MASTER_CAMERA, 65530);
    for (int i = 0; i < 9 * 2; i++) /* cycles 0, 1 whole */
        expose(&r, (frame_fault){0});
    for (int i = 0; i < 9; i++) /* cycle 2: frame 4 dropped */
        expose(&r, (frame_fault){.drop = i == 4});
    for (int i = 0; i < 9; i++) /* cycle 3: frame 7 has a duplicated id */
        expose(&r, (frame_fault){.dup = i == 7});
    for (int i = 0; i < 9; i++) /* cycle 4: frame 0 damaged */
        expose(&r, (frame_fault){.bad = i == 0});
    for (int i = 0; i < 9; i++) { /* cycle 5: the camera stalls 30 periods before frame 5 */
        if (i == 5)
            stall(&r, 30);
        expose(&r, (frame_fault){0});
    }
    for (int i = 0; i < 9; i++) /* cycle 6: frame 8 delivered 200 ms late */
        expose(&r, (frame_fault){.delay_ns = i == 8 ? 200000000ull : 0});
    for (int i = 0; i < 9 * 3; i++) /* cycles 7, 8, 9 never delivered (underrun) */
        expose(&r, (frame_fault){.drop = true});
    for (int i = 0; i < 9; i++) /* cycle 10: fine again (re-synchronised by ids) */
        expose(&r, (frame_fault){0});
    for (int i = 0; i < 9; i++) /* cycle 11: last frame lost, then cycle 12 fine */
        expose(&r, (frame_fault){.drop = i == 8});
    for (int i = 0; i < 9; i++)
        expose(&r, (frame_fault){0});

    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.unknown, 1); /* the duplicate */
    uint64_t want_done[] = {0, 1, 10, 12};
    CHECK_INT(r.ncompleted, 4);
    for (size_t i = 0; i < 4; i++)
        CHECK(completed_has(&r, want_done[i]));
    CHECK_INT(r.dropped[CYCLE_DROP_MISSING], 1 + 3 + 1);
    CHECK_INT(r.dropped[CYCLE_DROP_DUPLICATE], 1);
    CHECK_INT(r.dropped[CYCLE_DROP_BAD_STATUS], 1);
    CHECK_INT(r.dropped[CYCLE_DROP_LATE], 2);
    CHECK(!r.desync_seen);
    scan_sync_counters sc;
    scan_sync_counters_get(r.s, &sc);
    CHECK_INT(sc.cycles_completed, 4);
    CHECK_INT(sc.duplicates, 1);
    CHECK(sc.late >= 2);
    scan_sync_free(r.s);
}

/* A duplicated id followed by a camera stall before the next exposure (a starved host: the camera fell
 * behind its grid right after repeating an id). Time then shows more periods than ids, but the
 * duplicate hides one exposure only: the rest is the stall, which moved no galvo. Labels must stay
 * right (this once shifted every later label by the stall's length). Also two duplicates in a row. */
static void test_duplicate_then_stall(void)
{
    rig r;
    rig_init(&r, SCAN_MASTER_CAMERA, 65500);
    for (int i = 0; i < 9 * 2; i++)
        expose(&r, (frame_fault){0});
    expose(&r, (frame_fault){.dup = true});
    stall(&r, 3);
    for (int i = 0; i < 9 * 4; i++)
        expose(&r, (frame_fault){0});
    expose(&r, (frame_fault){.dup = true});
    expose(&r, (frame_fault){.dup = true});
    stall(&r, 5);
    for (int i = 0; i < 9 * 4; i++)
        expose(&r, (frame_fault){0});
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.unknown, 3); /* the duplicates */
    CHECK(r.ncompleted >= 5);
    scan_sync_counters sc;
    scan_sync_counters_get(r.s, &sc);
    CHECK_INT(sc.duplicates, 3);
    CHECK(sc.late >= 2); /* the frames after the stalls */
    scan_sync_free(r.s);
}

/* The double fault of a starved host: the camera repeats an id and that very exposure is lost (no
 * free slot), so the ids stay consecutive and the time looks like a stall, but the galvo stepped. The
 * exposure edges count it: the broken cycle is never completed, the sync is lost (not a single frame
 * labelled one entry ahead), and after re-anchoring the next cycles are labelled right. */
static void test_lost_duplicate(void)
{
    rig r;
    rig_init(&r, SCAN_MASTER_CAMERA, 65530); /* across the 16-bit wrap */
    for (int i = 0; i < 9 * 2 + 4; i++)
        expose(&r, (frame_fault){0});
    expose(&r, (frame_fault){.dup = true, .drop = true}); /* cycle 2, entry 4 */
    for (int i = 0; i < 9 * 2; i++)
        expose(&r, (frame_fault){0});
    CHECK_INT(r.mislabelled, 0);
    CHECK(r.desync_seen);
    CHECK_INT(r.labelled, 9 * 2 + 4);
    CHECK_INT(r.ncompleted, 2);
    CHECK(!completed_has(&r, 2));
    scan_sync_counters sc;
    scan_sync_counters_get(r.s, &sc);
    CHECK_INT(sc.hidden_exposures, 1);
    /* The daemon re-homes the galvo and re-anchors: the next cycle is labelled right. */
    scan_result res;
    scan_sync_reanchor(r.s, &res);
    CHECK_INT(res.ndropped, 1);
    CHECK_INT(res.dropped[0].reason, CYCLE_DROP_DESYNC);
    CHECK_INT(res.dropped[0].first_cycle, 2);
    r.galvo = 3 * 9; /* truth: the anchor is the first ordinal of the next cycle after the last seen */
    for (int i = 0; i < 9 * 2; i++)
        expose(&r, (frame_fault){0});
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.ncompleted, 4);
    CHECK(completed_has(&r, 3) && completed_has(&r, 4));
    scan_sync_free(r.s);
}

static void test_interrupt_and_reanchor(void)
{
    rig r;
    rig_init(&r, SCAN_MASTER_CAMERA, 100);
    for (int i = 0; i < 9 + 4; i++)
        expose(&r, (frame_fault){0});
    scan_result res;
    scan_sync_close_cycle(r.s, &res); /* acquisition stopped mid-cycle 1 */
    CHECK_INT(res.ndropped, 1);
    CHECK_INT(res.dropped[0].reason, CYCLE_DROP_INTERRUPTED);
    CHECK_INT(res.dropped[0].first_cycle, 1);
    CHECK_INT(r.ncompleted, 1);
    scan_sync_free(r.s);

    /* A counter restart mid-cycle: desync, nothing labelled until re-anchored. */
    rig_init(&r, SCAN_MASTER_CAMERA, 100);
    for (int i = 0; i < 9 + 3; i++)
        expose(&r, (frame_fault){0});
    r.raw = 7; /* the camera restarted its counter */
    for (int i = 0; i < 5; i++)
        expose(&r, (frame_fault){0});
    CHECK(r.desync_seen);
    CHECK_INT(r.labelled, 12);
    CHECK_INT(r.unknown, 5);
    CHECK_INT(r.mislabelled, 0);
    /* The daemon re-homes the galvo (the next exposure is at entry 0) and re-anchors. */
    scan_sync_reanchor(r.s, &res);
    CHECK_INT(res.ndropped, 1);
    CHECK_INT(res.dropped[0].reason, CYCLE_DROP_DESYNC);
    r.galvo = 2 * 9; /* truth: the anchor is the first ordinal of the next cycle */
    for (int i = 0; i < 9 * 2; i++)
        expose(&r, (frame_fault){0});
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.ncompleted, 3);
    CHECK(completed_has(&r, 2) && completed_has(&r, 3));
    scan_sync_free(r.s);
}

/* External master: triggers every period; the camera may ignore one (no exposure, no id) but the
 * galvo steps on every trigger. */
static void trigger(rig *r, bool ignored, uint64_t latency_ns, bool *delivered)
{
    int64_t truth = r->galvo;
    uint64_t t = r->t;
    scan_sync_edge(r->s, t);
    r->galvo++;
    r->t += T_NS;
    *delivered = false;
    if (ignored)
        return;
    uint64_t raw = r->raw;
    r->raw = slfm_frame_id_raw_successor(16, true, r->raw);
    slfm_id_event ev;
    uint64_t skipped;
    uint64_t id = slfm_frame_id_next(&r->u, raw, &ev, &skipped);
    scan_frame_in in = {.status = SLFM_FRAME_OK,
                        .id = id,
                        .duplicate = ev == SLFM_ID_DUPLICATE,
                        .discontinuity = ev == SLFM_ID_DISCONTINUITY,
                        .camera_timestamp_ns = t + latency_ns + 77777777777ull,
                        .host_monotonic_ns = t + latency_ns + EXPOSURE_NS + 1000000ull};
    scan_result res;
    scan_token tok = {r->seq, r->seq};
    r->seq++;
    scan_sync_frame(r->s, &in, tok, &res);
    account(r, &res, truth);
    *delivered = true;
}

static void test_external_master(void)
{
    rig r;
    rig_init(&r, SCAN_MASTER_EXTERNAL, 65000);
    bool d;
    uint64_t lat[] = {20000, 50000, 300000, 10000, 900000};
    for (int i = 0; i < 9 * 3; i++)
        trigger(&r, false, lat[i % 5], &d);
    for (int i = 0; i < 9; i++) /* cycle 3: trigger 2 ignored by the camera */
        trigger(&r, i == 2, 30000, &d);
    for (int i = 0; i < 9 * 2; i++)
        trigger(&r, false, 40000, &d);
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.ncompleted, 5);
    CHECK(!completed_has(&r, 3));
    CHECK_INT(r.dropped[CYCLE_DROP_MISSING], 1);
    CHECK(!r.desync_seen);

    /* Exposure starts that fit no whole number of periods: the position is unknown. */
    int64_t before = r.labelled;
    trigger(&r, false, 4000000, &d); /* 4 ms late: 0.4 of a period */
    CHECK(r.desync_seen);
    CHECK_INT(r.labelled, before);
    trigger(&r, false, 40000, &d);
    CHECK_INT(r.labelled, before); /* still unknown until re-anchored */
    CHECK_INT(r.mislabelled, 0);
    scan_result res;
    scan_sync_reanchor(r.s, &res);
    r.galvo = (int64_t)((r.completed[r.ncompleted - 1] + 1) * 9); /* the cycle after the last seen */
    for (int i = 0; i < 9; i++)
        trigger(&r, false, 40000, &d);
    CHECK_INT(r.mislabelled, 0);
    CHECK_INT(r.ncompleted, 6);
    scan_sync_free(r.s);
}

static void test_edges_mismatch(void)
{
    /* Exposure edges that disagree with the camera timing (an edge lost in the GPIO FIFO shifts
     * them): the labels stand (they come from the ids) but the trigger timestamp is not used. */
    rig r;
    rig_init(&r, SCAN_MASTER_CAMERA, 10);
    for (int i = 0; i < 9; i++)
        expose(&r, (frame_fault){0});
    /* A spurious extra edge (a glitch on the line) shifts every later edge by one ordinal. */
    for (int i = 0; i < 9; i++) {
        int64_t truth = r.galvo;
        uint64_t ts = r.t;
        if (i == 0)
            scan_sync_edge(r.s, ts - 5000000);
        scan_sync_edge(r.s, ts);
        uint64_t raw = r.raw;
        r.raw = slfm_frame_id_raw_successor(16, true, r.raw);
        r.galvo++;
        r.t += T_NS;
        slfm_id_event ev;
        uint64_t skipped;
        uint64_t id = slfm_frame_id_next(&r.u, raw, &ev, &skipped);
        scan_frame_in in = {.status = SLFM_FRAME_OK, .id = id, .camera_timestamp_ns = ts + 3,
                            .host_monotonic_ns = ts + EXPOSURE_NS + 1000000};
        scan_result res;
        scan_sync_frame(r.s, &in, (scan_token){r.seq, r.seq}, &res);
        r.seq++;
        account(&r, &res, truth);
        CHECK(res.label.trigger_ns == 0); /* never the wrong edge */
        CHECK(res.label.flags & RING_FRAME_EDGE_MISMATCH);
    }
    scan_sync_counters sc;
    scan_sync_counters_get(r.s, &sc);
    CHECK_INT(r.mislabelled, 0);
    CHECK(sc.edge_mismatches > 0);
    scan_sync_free(r.s);
}

static void test_config_errors(void)
{
    scan_sync *s;
    scan_sync_config c = {.phases = 9, .period_ns = T_NS, .order = {0, 1, 2, 3, 4, 5, 6, 7, 7}};
    CHECK(scan_sync_create(&c, &s) < 0);
    c.order[8] = 8;
    c.period_ns = 0;
    CHECK(scan_sync_create(&c, &s) < 0);
    c.period_ns = T_NS;
    CHECK(scan_sync_create(&c, &s) == 0);
    scan_sync_free(s);
}

int main(void)
{
    test_clean_run_with_wraps();
    test_faults_camera_master();
    test_duplicate_then_stall();
    test_lost_duplicate();
    test_interrupt_and_reanchor();
    test_external_master();
    test_edges_mismatch();
    test_config_errors();
    return check_exit();
}
