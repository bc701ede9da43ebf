/* Scan synchronisation (see scan_sync.h for the model). */
#include "daemon/scan_sync.h"

#include "daemon/ring.h"
#include "recon/error.h"

#include <stdlib.h>
#include <string.h>

/* Blocks of frames over which the camera-to-host clock offset minimum is tracked (two blocks are
 * kept, so a drifting camera clock is followed within 2 blocks). */
#define OFFSET_BLOCK 256

struct scan_sync {
    scan_sync_config cfg;
    uint64_t jitter;
    uint64_t full_mask;

    bool anchored;
    int64_t anchor_ordinal;     /* ordinal the next anchoring frame gets */
    bool have_prev;
    uint64_t prev_id, prev_ts;
    int64_t prev_k;
    bool dup_pending;           /* duplicated ids were skipped since the previous placed frame */
    uint64_t dups_pending;      /* how many: each accounts for at most one exposure */

    /* Cycles. */
    bool have_open;
    uint64_t open_cycle;
    uint64_t present;
    int broken;                 /* cycle_drop_reason or -1 */
    scan_token tokens[SCAN_MAX_PHASES];
    uint64_t next_cycle;        /* the first cycle not yet opened or reported */
    bool have_next_cycle;

    /* Edges since the anchor. */
    uint64_t edges[SCAN_EDGE_BUFFER];
    uint64_t edge_count;
    int64_t edge_base;
    bool have_matched_edge;
    uint64_t matched_edge_t, matched_edge_ts;

    /* Camera-to-host offset (host - camera) minimum over the current and previous block. */
    bool have_offset;
    int64_t off_min_cur, off_min_prev;
    unsigned off_n;

    scan_sync_counters c;
};

static const char *const drop_names[CYCLE_DROP_REASONS] = {
    "missing", "bad_status", "late", "duplicate", "desync", "interrupted", "recorder_overflow",
    "live_overwritten", "unverified",
};

const char *cycle_drop_reason_name(cycle_drop_reason r)
{
    return (unsigned)r < CYCLE_DROP_REASONS ? drop_names[r] : "?";
}

const char *scan_master_name(scan_master m) { return m == SCAN_MASTER_EXTERNAL ? "external" : "camera"; }

int scan_master_parse(const char *name, scan_master *out)
{
    if (strcmp(name, "camera") == 0)
        *out = SCAN_MASTER_CAMERA;
    else if (strcmp(name, "external") == 0)
        *out = SCAN_MASTER_EXTERNAL;
    else
        return slfm_fail("scan master '%s': expected camera or external", name);
    return 0;
}

int scan_sync_create(const scan_sync_config *cfg, scan_sync **out)
{
    *out = NULL;
    if (cfg->phases < 1 || cfg->phases > SCAN_MAX_PHASES)
        return slfm_fail("scan sync: %d phases (1..%d)", cfg->phases, SCAN_MAX_PHASES);
    if (cfg->period_ns == 0)
        return slfm_fail("scan sync: period 0");
    uint64_t seen = 0;
    for (int t = 0; t < cfg->phases; t++) {
        int p = cfg->order[t];
        if (p < 0 || p >= cfg->phases || (seen >> p & 1))
            return slfm_fail("scan sync: order is not a permutation of 0..%d", cfg->phases - 1);
        seen |= 1ull << p;
    }
    scan_sync *s = calloc(1, sizeof *s);
    if (!s)
        return slfm_fail("scan sync: out of memory");
    s->cfg = *cfg;
    s->jitter = cfg->jitter_ns ? cfg->jitter_ns : cfg->period_ns / 4;
    s->full_mask = cfg->phases == 64 ? ~0ull : (1ull << cfg->phases) - 1;
    s->broken = -1;
    *out = s;
    return 0;
}

void scan_sync_free(scan_sync *s) { free(s); }

bool scan_sync_waiting_anchor(const scan_sync *s) { return !s->anchored; }

void scan_sync_counters_get(const scan_sync *s, scan_sync_counters *out) { *out = s->c; }

void scan_sync_edge(scan_sync *s, uint64_t t_ns)
{
    s->edges[s->edge_count % SCAN_EDGE_BUFFER] = t_ns;
    s->edge_count++;
    s->c.edges++;
}

static void add_drop(scan_sync *s, scan_result *out, uint64_t first, uint64_t count, cycle_drop_reason reason)
{
    if (count == 0)
        return;
    s->c.cycles_dropped[reason] += count;
    /* Adjacent ranges of the same reason merge; there is room for the at most three a frame causes. */
    if (out->ndropped > 0) {
        __typeof__(out->dropped[0]) *last = &out->dropped[out->ndropped - 1];
        if (last->reason == reason && last->first_cycle + last->count == first) {
            last->count += count;
            return;
        }
    }
    if (out->ndropped < 3) {
        out->dropped[out->ndropped].first_cycle = first;
        out->dropped[out->ndropped].count = count;
        out->dropped[out->ndropped].reason = reason;
        out->ndropped++;
    }
}

static void break_open(scan_sync *s, cycle_drop_reason reason)
{
    if (s->have_open && s->broken < 0)
        s->broken = (int)reason;
}

/* Reports the open cycle: complete (all present, not broken) or dropped. */
static void finish_open(scan_sync *s, scan_result *out)
{
    if (!s->have_open)
        return;
    if (s->present == s->full_mask && s->broken < 0) {
        out->completed = true;
        out->completed_cycle = s->open_cycle;
        memcpy(out->tokens, s->tokens, sizeof(scan_token) * (size_t)s->cfg.phases);
        s->c.cycles_completed++;
    } else {
        add_drop(s, out, s->open_cycle, 1, s->broken >= 0 ? (cycle_drop_reason)s->broken : CYCLE_DROP_MISSING);
    }
    s->have_open = false;
    s->next_cycle = s->open_cycle + 1;
    s->have_next_cycle = true;
}

static void lose_sync(scan_sync *s, scan_result *out)
{
    out->desync = true;
    s->c.desyncs++;
    break_open(s, CYCLE_DROP_DESYNC);
    s->anchored = false;
    s->have_prev = false;
    s->dup_pending = false;
    s->dups_pending = 0;
    /* Until re-anchored the frames have no ordinal; the open cycle stays open (broken) so that
     * reanchor() reports it once. */
}

/* The edge for ordinal k, if it has been seen and is still buffered. */
static bool edge_for(const scan_sync *s, int64_t k, uint64_t *t)
{
    if (k < s->edge_base)
        return false;
    uint64_t i = (uint64_t)(k - s->edge_base);
    if (i >= s->edge_count || s->edge_count - i > SCAN_EDGE_BUFFER)
        return false;
    *t = s->edges[i % SCAN_EDGE_BUFFER];
    return true;
}

static uint64_t absdiff(uint64_t a, uint64_t b) { return a > b ? a - b : b - a; }

/* Camera master: the frame placed at ordinal k by its id exposed at camera time ts. True if the edge
 * of ordinal k does not fit that time (relative to the last matched edge) but a later edge does: the
 * edges counted more exposures than the ids. (Edges lost from the line's FIFO make the edges lag
 * instead, which only marks EDGE_MISMATCH.) */
static bool hidden_exposure(const scan_sync *s, int64_t k, uint64_t ts)
{
    uint64_t e;
    if (!s->have_matched_edge || !ts || !s->matched_edge_ts || ts <= s->matched_edge_ts || !edge_for(s, k, &e))
        return false;
    uint64_t dc = ts - s->matched_edge_ts;
    if (absdiff(e > s->matched_edge_t ? e - s->matched_edge_t : 0, dc) <= s->jitter)
        return false;
    for (int64_t j = k + 1; j <= k + SCAN_EDGE_BUFFER / 2 && edge_for(s, j, &e); j++)
        if (absdiff(e > s->matched_edge_t ? e - s->matched_edge_t : 0, dc) <= s->jitter)
            return true;
    return false;
}

void scan_sync_frame(scan_sync *s, const scan_frame_in *in, scan_token token, scan_result *out)
{
    memset(out, 0, sizeof *out);
    scan_label *L = &out->label;
    L->scan_index = -1;
    L->phase = -1;
    L->ordinal = -1;
    L->cycle = UINT64_MAX;
    s->c.frames++;

    if (in->id == SLFM_FRAME_ID_UNKNOWN) {
        /* No id: the frame cannot be placed; the next frame's gap accounts for its ordinal. */
        L->flags |= RING_FRAME_DESYNC;
        return;
    }
    if (in->duplicate) {
        L->flags |= RING_FRAME_DUPLICATE;
        s->c.duplicates++;
        s->dup_pending = true;
        s->dups_pending++;
        break_open(s, CYCLE_DROP_DUPLICATE);
        return;
    }
    if (in->discontinuity && s->anchored) {
        L->flags |= RING_FRAME_DESYNC;
        lose_sync(s, out);
        return;
    }
    if (!s->anchored && s->anchor_ordinal < 0) {
        /* Synchronisation was lost: nothing is labelled until scan_sync_reanchor(). */
        L->flags |= RING_FRAME_DESYNC;
        return;
    }

    int64_t k;
    uint64_t dk = 1;
    bool late = false;
    if (!s->anchored) {
        k = s->anchor_ordinal;
        s->anchored = true;
        s->anchor_ordinal = -1;
        s->c.anchors++;
        s->have_matched_edge = false;
    } else {
        uint64_t did = in->id > s->prev_id ? in->id - s->prev_id : 0;
        if (did == 0) { /* not newer than the previous frame: cannot be placed */
            L->flags |= RING_FRAME_DESYNC;
            lose_sync(s, out);
            return;
        }
        /* Cameras that send no timestamp (0) get no timing checks and are placed by their ids. */
        bool timed = in->camera_timestamp_ns != 0 && s->prev_ts != 0;
        uint64_t dts = in->camera_timestamp_ns > s->prev_ts ? in->camera_timestamp_ns - s->prev_ts : 0;
        if (!timed) {
            dk = did;
        } else if (s->cfg.master == SCAN_MASTER_EXTERNAL) {
            /* The trigger whose time after the previous frame's trigger matches the time between
             * the two exposure starts; without the previous trigger, whole trigger periods. */
            uint64_t prev_e;
            int64_t found = -1;
            if (edge_for(s, s->prev_k, &prev_e)) {
                for (int64_t j = s->prev_k + 1; j <= s->prev_k + SCAN_EDGE_BUFFER / 2; j++) {
                    uint64_t ej;
                    if (!edge_for(s, j, &ej))
                        break;
                    if (absdiff(ej > prev_e ? ej - prev_e : 0, dts) <= s->jitter) {
                        found = j - s->prev_k;
                        break;
                    }
                }
            } else {
                uint64_t m = (dts + s->cfg.period_ns / 2) / s->cfg.period_ns;
                if (m > 0 && absdiff(dts, m * s->cfg.period_ns) <= s->jitter)
                    found = (int64_t)m;
            }
            if (found < 1 || (uint64_t)found < did) {
                L->flags |= RING_FRAME_DESYNC;
                lose_sync(s, out);
                return;
            }
            dk = (uint64_t)found;
        } else {
            /* Camera master: ids count exposures. Time may show more grid periods than ids: either
             * the camera stalled (no exposure, the galvo did not step: the ids are right, the frame
             * is late) or, right after a duplicated id, the duplicate was a real exposure whose id
             * the camera failed to advance (the galvo stepped: time is right). */
            uint64_t m = (dts + s->cfg.period_ns / 2) / s->cfg.period_ns;
            bool whole = absdiff(dts, m * s->cfg.period_ns) <= s->jitter;
            dk = did;
            if (whole && m > did && s->dup_pending) {
                /* Each duplicated id hides at most one exposure; periods beyond those are a stall
                 * (no exposure, no galvo step), e.g. a camera that also fell behind its grid. */
                uint64_t extra = m - did < s->dups_pending ? m - did : s->dups_pending;
                dk = did + extra;
                late = dk != m;
            } else if (!whole || m != did) {
                late = true;
            }
        }
        k = s->prev_k + (int64_t)dk;
        if (s->cfg.master == SCAN_MASTER_CAMERA && hidden_exposure(s, k, in->camera_timestamp_ns)) {
            /* The exposure edges (one per exposure, the edge the galvo steps on) are ahead of the ids:
             * an exposure whose id the camera did not advance (a repeated id) was lost before it
             * arrived. Neither ids nor time show it; its cycle is broken and the position of this
             * frame is unknown: re-synchronise. */
            L->flags |= RING_FRAME_DESYNC;
            s->c.hidden_exposures++;
            lose_sync(s, out);
            return;
        }
    }
    if (dk > 1) {
        L->flags |= RING_FRAME_GAP_BEFORE;
        s->c.gaps++;
        s->c.ids_missing += dk - 1;
    }

    /* Exposure edge. */
    uint64_t edge_t;
    if (edge_for(s, k, &edge_t)) {
        bool consistent = true;
        if (s->have_matched_edge && in->camera_timestamp_ns && s->matched_edge_ts) {
            uint64_t de = edge_t > s->matched_edge_t ? edge_t - s->matched_edge_t : 0;
            uint64_t dc = in->camera_timestamp_ns > s->matched_edge_ts ? in->camera_timestamp_ns - s->matched_edge_ts : 0;
            consistent = absdiff(de, dc) <= s->jitter;
        }
        if (consistent) {
            L->trigger_ns = edge_t;
            s->have_matched_edge = true;
            s->matched_edge_t = edge_t;
            s->matched_edge_ts = in->camera_timestamp_ns;
            s->c.edges_matched++;
        } else {
            L->flags |= RING_FRAME_EDGE_MISMATCH;
            s->c.edge_mismatches++;
        }
    }

    /* Delivery latency. */
    if (s->cfg.max_latency_ns) {
        uint64_t latency;
        if (L->trigger_ns) {
            uint64_t end = L->trigger_ns + s->cfg.exposure_ns;
            latency = in->host_monotonic_ns > end ? in->host_monotonic_ns - end : 0;
        } else if (!in->camera_timestamp_ns) {
            latency = 0;
        } else {
            int64_t off = (int64_t)(in->host_monotonic_ns - in->camera_timestamp_ns);
            if (!s->have_offset) {
                s->off_min_cur = s->off_min_prev = off;
                s->have_offset = true;
            }
            if (off < s->off_min_cur)
                s->off_min_cur = off;
            if (++s->off_n == OFFSET_BLOCK) {
                s->off_min_prev = s->off_min_cur;
                s->off_min_cur = off;
                s->off_n = 0;
            }
            int64_t base = s->off_min_cur < s->off_min_prev ? s->off_min_cur : s->off_min_prev;
            latency = off > base ? (uint64_t)(off - base) : 0;
        }
        if (latency > s->cfg.max_latency_ns)
            late = true;
    }
    if (late) {
        L->flags |= RING_FRAME_LATE;
        s->c.late++;
    }

    s->dup_pending = false;
    s->dups_pending = 0;
    s->have_prev = true;
    s->prev_id = in->id;
    s->prev_ts = in->camera_timestamp_ns;
    s->prev_k = k;

    const uint64_t phases = (uint64_t)s->cfg.phases;
    uint64_t cyc = (uint64_t)k / phases;
    int t = (int)((uint64_t)k % phases);
    L->ordinal = k;
    L->cycle = cyc;
    L->scan_index = t;
    L->phase = s->cfg.order[t];
    s->c.labelled++;

    if (s->have_open && cyc != s->open_cycle)
        finish_open(s, out); /* its remaining frames never came */
    if (!s->have_open) {
        uint64_t first = s->have_next_cycle ? s->next_cycle : cyc;
        if (cyc > first)
            add_drop(s, out, first, cyc - first, CYCLE_DROP_MISSING);
        s->have_open = true;
        s->open_cycle = cyc;
        s->present = 0;
        s->broken = t == 0 ? -1 : (int)CYCLE_DROP_MISSING;
        s->c.cycles_started++;
    }
    s->present |= 1ull << t;
    s->tokens[t] = token;
    if (in->status != SLFM_FRAME_OK)
        break_open(s, CYCLE_DROP_BAD_STATUS);
    if (late)
        break_open(s, CYCLE_DROP_LATE);
    if (t == s->cfg.phases - 1)
        finish_open(s, out);
}

void scan_sync_close_cycle(scan_sync *s, scan_result *out)
{
    memset(out, 0, sizeof *out);
    if (s->have_open) {
        break_open(s, CYCLE_DROP_INTERRUPTED);
        finish_open(s, out);
    }
}

void scan_sync_reanchor(scan_sync *s, scan_result *out)
{
    scan_sync_close_cycle(s, out);
    uint64_t next = s->have_next_cycle ? s->next_cycle : 0;
    s->anchored = false;
    s->have_prev = false;
    s->anchor_ordinal = (int64_t)(next * (uint64_t)s->cfg.phases);
    s->edge_count = 0;
    s->edge_base = s->anchor_ordinal;
    s->have_matched_edge = false;
    s->have_offset = false;
    s->off_n = 0;
}
