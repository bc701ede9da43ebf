/* The simulated rig with the light-field simulator as its camera's frame source ("sim.source":
 * "lightfield"): every recorded frame must be exactly the simulator's frame for the galvo entry it is
 * labelled with, measured cycle after measured cycle. The expected frames come from sim/ directly
 * (sample, forward model, measurement with the same options), not through the daemon. The PSF of all
 * 169 views is shared through $SLFM_TEST_PSF_CACHE (generated once per build tree). */
#include "daemon/psf_cache.h"
#include "recon/fileio.h"
#include "sim/forward.h"
#include "sim/measure.h"
#include "sim/sample.h"
#include "tests/core_test_util.h"

#include <errno.h>

#define L 4
#define K 2

int main(void)
{
    slfmd_log_set_quiet(getenv("SLFM_TEST_VERBOSE") == NULL);
    char *dir = test_tmpdir("lightfield");
    char state[600], psfdir[700];
    snprintf(state, sizeof state, "%s/state", dir);
    snprintf(psfdir, sizeof psfdir, "%s/psf", state);
    const char *shared = getenv("SLFM_TEST_PSF_CACHE");
    CHECK(slfm_mkdir_p(state) == 0);
    if (shared && *shared) {
        CHECK(slfm_mkdir_p(shared) == 0);
        CHECK(symlink(shared, psfdir) == 0);
    }
    slfmd_config c;
    test_config(&c, state);
    slfm_optics_preset("test", &c.optics);
    snprintf(c.sim.source, sizeof c.sim.source, "lightfield");
    c.sim.lenslets = L;
    c.sim.cycles = K;
    c.sim.motion_px = 0.5;
    c.sim.photons = 800;
    c.camera.frame_rate_hz = 50;
    c.camera.exposure_us = 4000;
    slfmd_core *core = test_core(&c);
    /* The sample is prepared on its own thread; the start waits for it. */
    CHECK(test_start(core, 9 * 5, true) == 0);
    CHECK(test_wait_state(core, "acquiring", 60));
    CHECK(test_wait_state(core, "idle", 60));
    /* Whole cycles, unless the loaded machine stalled the simulated camera (dropped 'late', not assembled). */
    CHECK_INT(test_counter(core, "cycles_assembled") + test_counter(core, "cycles_dropped.late"), 5);
    CHECK(test_counter(core, "cycles_assembled") >= 3);
    json_t *st = test_status(core);
    json_t *src = json_object_get(json_object_get(json_object_get(st, "devices"), "camera"), "frame_source");
    CHECK(json_is_object(src));
    CHECK(strcmp(json_str(json_object_get(src, "state")), "ready") == 0);
    CHECK_INT(json_integer_value(json_object_get(src, "frame_size")), 13 * L);
    json_decref(st);
    slfmd_core_free(core);

    /* The simulator, directly. */
    const int H = 13 * L;
    slfm_psf_options po;
    slfm_psf_options_default(&po);
    po.view_radius = 13;
    slfm_psf *psf;
    bool cached;
    char path[1200];
    CHECK(psf_cache_get(&c.optics, &po, psfdir, true, NULL, &psf, &cached, path, sizeof path) == 0);
    CHECK(cached);
    slfm_volume_geometry g = {.depth = psf->ndepths, .height = H, .width = H,
                              .pixel_um = slfm_optics_volume_pixel_um(&c.optics), .z_step_um = c.optics.z_step_um};
    float *vol = malloc(sizeof(float) * (size_t)g.depth * H * H);
    slfm_sample_options so;
    slfm_sample_options_default(&so);
    so.seed = c.sim.seed;
    CHECK(slfm_sample_generate(&so, &g, vol, NULL) == 0);
    slfm_sim_forward fwd;
    CHECK(slfm_sim_forward_from_psf(psf, H, H, 0, &fwd) == 0);
    uint16_t *want = malloc(sizeof(uint16_t) * K * 9 * H * H);
    for (int k = 0; k < K; k++) {
        slfm_measure_options mo;
        slfm_measure_options_default(&mo);
        mo.photons = c.sim.photons;
        mo.seed = c.sim.seed * 1000003u + (uint64_t)k;
        mo.motion.rigid_px = c.sim.motion_px;
        mo.motion.seed = c.sim.seed + (uint64_t)k;
        mo.order = c.sync.order;
        slfm_measurement m;
        CHECK(slfm_measure(&c.optics, &fwd, vol, &mo, &m) == 0);
        memcpy(want + (size_t)k * 9 * H * H, m.raw, sizeof(uint16_t) * 9 * H * H);
        slfm_measurement_free(&m);
    }
    /* Frames of different cycles differ (motion and noise), so a wrong cycle would show. */
    size_t differ = 0;
    for (size_t i = 0; i < (size_t)9 * H * H; i++)
        differ += want[i] != want[(size_t)9 * H * H + i];
    CHECK(differ > 1000);

    char adir[1024];
    CHECK(test_acq_dir(state, 1, adir, sizeof adir));
    static char names[64][1400];
    int nf = test_scan_dir(adir, names, 64), pages = 0, wrong = 0;
    for (int f = 0; f < nf; f++) {
        TIFF *t = TIFFOpen(names[f], "r");
        CHECK(t != NULL);
        do {
            char *name = NULL;
            TIFFGetField(t, TIFFTAG_PAGENAME, &name);
            json_t *m = json_loads(name, 0, NULL);
            int e = (int)json_integer_value(json_object_get(m, "scan_index"));
            long long cycle = json_integer_value(json_object_get(m, "cycle"));
            json_decref(m);
            uint16_t *px = malloc(sizeof(uint16_t) * H * H);
            CHECK(TIFFReadEncodedStrip(t, 0, px, (tsize_t)(sizeof(uint16_t) * H * H)) == (tsize_t)(sizeof(uint16_t) * H * H));
            CHECK(e >= 0 && cycle >= 0);
            const uint16_t *ref = want + ((size_t)(cycle % K) * 9 + (size_t)(e < 0 ? 0 : e)) * H * H;
            if (memcmp(px, ref, sizeof(uint16_t) * H * H) != 0)
                wrong++;
            free(px);
            pages++;
        } while (TIFFReadDirectory(t));
        TIFFClose(t);
    }
    CHECK_INT(pages, 45);
    CHECK_INT(wrong, 0);
    fprintf(stderr, "%d recorded frames, %d not the simulator's frame for their label\n", pages, wrong);
    slfm_sim_forward_free(&fwd);
    slfm_psf_free(psf);
    free(vol);
    free(want);
    test_rm_rf(dir);
    free(dir);
    return check_exit();
}
