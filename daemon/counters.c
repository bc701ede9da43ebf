#include "daemon/counters.h"

#include <stddef.h>
#include <stdio.h>
#include <string.h>

void slfmd_counters_init(slfmd_counters *c)
{
    /* Every member is an slfmd_counter: initialise them as an array. */
    slfmd_counter *v = (slfmd_counter *)c;
    for (size_t i = 0; i < sizeof *c / sizeof *v; i++)
        atomic_init(&v[i], 0);
}

#define G(x) (json_int_t) counter_get(&c->x)

json_t *slfmd_counters_json(const slfmd_counters *c)
{
    json_t *dropped = json_object();
    for (int r = 0; r < CYCLE_DROP_REASONS; r++)
        json_object_set_new(dropped, cycle_drop_reason_name((cycle_drop_reason)r), json_integer(G(cycles_dropped[r])));
    json_t *status = json_object();
    for (int s = 0; s < SLFM_FRAME_STATUS_COUNT; s++)
        if (s != SLFM_FRAME_UNUSED)
            json_object_set_new(status, slfm_frame_status_name((slfm_frame_status)s), json_integer(G(frames_by_status[s])));
    return json_pack("{s:I, s:I, s:o, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:o, s:I, s:I,"
                     " s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I, s:I}",
                     "acquisitions", G(acquisitions), "frames_in", G(frames_in), "frames_by_status", status,
                     "frames_labelled", G(frames_labelled), "frames_unlabelled", G(frames_unlabelled), "frames_late",
                     G(frames_late), "frames_duplicate", G(frames_duplicate), "ids_missing", G(ids_missing),
                     "frames_edge_mismatch", G(frames_edge_mismatch), "frames_recorded", G(frames_recorded),
                     "frames_not_recorded", G(frames_not_recorded), "frames_unverified", G(frames_unverified),
                     "cycles_assembled", G(cycles_assembled), "cycles_live", G(cycles_live), "cycles_superseded",
                     G(cycles_superseded), "cycles_dropped", dropped, "overflow_events", G(overflow_events),
                     "camera_timeouts", G(camera_timeouts), "camera_recoveries", G(camera_recoveries), "resyncs",
                     G(resyncs), "trigger_pulses", G(trigger_pulses), "trigger_edges_dropped",
                     G(trigger_edges_dropped), "volumes_serenet", G(volumes_published[0]), "volumes_rl",
                     G(volumes_published[1]), "volumes_recorded", G(volumes_recorded), "jobs_done", G(jobs_done),
                     "jobs_failed", G(jobs_failed), "errors", G(errors));
}

void slfmd_counters_metrics(const slfmd_counters *c, slfmd_metrics_sink *sink)
{
    static const struct {
        const char *name, *help;
        size_t offset;
    } simple[] = {
#define S(field, name, help) {name, help, offsetof(slfmd_counters, field)}
        S(acquisitions, "slfm_acquisitions_total", "Acquisitions started"),
        S(frames_in, "slfm_frames_in_total", "Frames delivered by the camera"),
        S(frames_labelled, "slfm_frames_labelled_total", "Frames with a known scan position"),
        S(frames_unlabelled, "slfm_frames_unlabelled_total", "Frames whose scan position is unknown"),
        S(frames_late, "slfm_frames_late_total", "Frames exposed or delivered late"),
        S(frames_duplicate, "slfm_frames_duplicate_total", "Frames with a repeated camera id"),
        S(ids_missing, "slfm_frame_ids_missing_total", "Camera frame ids that never arrived"),
        S(frames_recorded, "slfm_frames_recorded_total", "Frames written to raw files"),
        S(frames_not_recorded, "slfm_frames_not_recorded_total", "Frames meant for the recorder but not written"),
        S(frames_unverified, "slfm_frames_unverified_total", "Frames whose scan position the galvo could not confirm"),
        S(cycles_assembled, "slfm_cycles_assembled_total", "Complete scan cycles"),
        S(cycles_live, "slfm_cycles_live_total", "Cycles taken by the live pipeline"),
        S(cycles_superseded, "slfm_cycles_superseded_total", "Complete cycles skipped for a newer one"),
        S(overflow_events, "slfm_ring_overflow_events_total", "Times the camera could not be given a ring slot"),
        S(camera_timeouts, "slfm_camera_timeouts_total", "Camera stopped delivering for longer than the timeout"),
        S(camera_recoveries, "slfm_camera_recoveries_total", "Camera delivered again after a timeout"),
        S(resyncs, "slfm_scan_resyncs_total", "Scan re-synchronisations (galvo re-homed)"),
        S(trigger_pulses, "slfm_trigger_pulses_total", "Trigger pulses sent (external master)"),
        S(volumes_recorded, "slfm_volumes_recorded_total", "Volumes written to files"),
        S(errors, "slfm_errors_total", "Error events"),
#undef S
    };
    for (size_t i = 0; i < sizeof simple / sizeof simple[0]; i++)
        slfmd_metric_counter(sink, simple[i].name, simple[i].help, NULL,
                             (double)counter_get((const slfmd_counter *)((const char *)c + simple[i].offset)));
    for (int r = 0; r < CYCLE_DROP_REASONS; r++) {
        char labels[64];
        snprintf(labels, sizeof labels, "reason=\"%s\"", cycle_drop_reason_name((cycle_drop_reason)r));
        slfmd_metric_counter(sink, "slfm_cycles_dropped_total", "Scan cycles not assembled or not recorded, by reason",
                             labels, (double)counter_get(&c->cycles_dropped[r]));
    }
    for (int s = 0; s < SLFM_FRAME_STATUS_COUNT; s++) {
        if (s == SLFM_FRAME_UNUSED)
            continue;
        char labels[64];
        snprintf(labels, sizeof labels, "status=\"%s\"", slfm_frame_status_name((slfm_frame_status)s));
        slfmd_metric_counter(sink, "slfm_frames_by_status_total", "Frames by transfer status", labels,
                             (double)counter_get(&c->frames_by_status[s]));
    }
    static const char *const modes[2] = {"serenet", "rl"};
    for (int m = 0; m < 2; m++) {
        char labels[32];
        snprintf(labels, sizeof labels, "mode=\"%s\"", modes[m]);
        slfmd_metric_counter(sink, "slfm_volumes_published_total", "Volumes published", labels,
                             (double)counter_get(&c->volumes_published[m]));
    }
}
