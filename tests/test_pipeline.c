/* The live pipeline end to end on the simulated rig (optics preset "test", 5 x 4 lenslets): complete
 * cycles are realigned and reconstructed by SeReNet (a random, untrained model: the arithmetic is the
 * real one, and the volumes say they are not reconstructions), published with volume-ready events, and
 * recorded. Independent check: the 9 raw frames of a published volume's cycle, read back from the
 * recorder's files, realigned and reconstructed offline through the library, give exactly the
 * published volume. An upload of the same frames gives it too. The PSF is generated once into the
 * state directory's cache and loaded from there by the next daemon. Unavailable stages say why. */
#include "daemon/event_bus.h"
#include "daemon/pipeline.h"
#include "recon/centroids.h"
#include "recon/psf.h"
#include "recon/realign.h"
#include "recon/serenet.h"
#include "recon/views.h"
#include "tests/core_test_util.h"
#ifdef SLFMD_HAVE_RL
#include "recon/rl.h"
#endif
#ifdef SLFMD_HAVE_MOTION
#include "recon/motion.h"
#include "recon/twnet.h"
#endif
#ifdef SLFMD_HAVE_PREDAO
#include "recon/predao.h"
#endif

#include <dirent.h>
#include <pthread.h>
#include <stdatomic.h>

#define LW 5
#define LH 4

static atomic_int volume_events;
static atomic_int psf_loaded, psf_generated;

static void on_log(void *ctx, slfmd_log_level level, const char *line)
{
    (void)ctx;
    (void)level;
    /* Either stage may be the one that makes the PSF (they share it: daemon/psf_shared.h). */
    if (strstr(line, ": PSF loaded from"))
        atomic_fetch_add(&psf_loaded, 1);
    if (strstr(line, ": PSF generated and cached as"))
        atomic_fetch_add(&psf_generated, 1);
}

static void on_event(void *user, slfmd_event_type type, const json_t *data)
{
    (void)user;
    (void)data;
    if (type == SLFMD_EVENT_VOLUME_READY)
        atomic_fetch_add(&volume_events, 1);
}

static void make_model(const char *path)
{
    slfm_serenet net;
    slfm_view views[64];
    int n = slfm_views_select(13, 4, views, 64);
    CHECK(n == 49);
    CHECK(slfm_serenet_init(&net, n) == 0);
    slfm_serenet_init_random(&net, 7);
    net.nnum = 13;
    net.scan = 3;
    snprintf(net.preset, sizeof net.preset, "test");
    for (int k = 0; k < n; k++)
        net.view_index[k] = views[k].index;
    CHECK(slfm_serenet_save(&net, path) == 0);
    slfm_serenet_free(&net);
}

static void config(slfmd_config *c, const char *state, const char *model)
{
    test_config(c, state);
    slfm_optics_preset("test", &c->optics);
    c->sim.sensor_width = 13 * LW;
    c->sim.sensor_height = 13 * LH;
    c->camera.frame_rate_hz = 60;
    c->camera.exposure_us = 3000;
    snprintf(c->pipeline.serenet_model, sizeof c->pipeline.serenet_model, "%s", model);
    c->pipeline.serenet_allow_untrained = true;
    /* Corrections off here (they have their own check below); RL with few iterations. */
    snprintf(c->pipeline.motion, sizeof c->pipeline.motion, "off");
    c->pipeline.predao = false;
    c->acquisition.rl_iterations = 3;
}

/* Reads the 9 recorded frames of (acquisition, cycle) in table-entry order into frames. */
static bool recorded_cycle(const char *adir, long long cycle, float *frames)
{
    static char names[256][1400];
    int nf = test_scan_dir(adir, names, 256), found = 0;
    for (int f = 0; f < nf; f++) {
        TIFF *t = TIFFOpen(names[f], "r");
        if (!t)
            continue;
        do {
            char *name = NULL;
            TIFFGetField(t, TIFFTAG_PAGENAME, &name);
            json_t *m = name ? json_loads(name, 0, NULL) : NULL;
            if (m && json_integer_value(json_object_get(m, "cycle")) == cycle) {
                int e = (int)json_integer_value(json_object_get(m, "scan_index"));
                tsize_t n = TIFFStripSize(t);
                uint16_t *px = malloc((size_t)n);
                TIFFReadEncodedStrip(t, 0, px, n);
                for (size_t i = 0; i < (size_t)n / 2; i++)
                    frames[(size_t)e * (size_t)(n / 2) + i] = px[i];
                free(px);
                found++;
            }
            json_decref(m);
        } while (TIFFReadDirectory(t));
        TIFFClose(t);
    }
    return found == 9;
}

/* The views offline: realign, then (if asked) motion correction and preDAO on the selected views. */
static float *offline_views(const slfmd_config *c, const float *frames, bool corrections, int *vh, int *vw)
{
    slfm_realign_config rc;
    CHECK(slfm_realign_config_default(&c->optics, 13 * LH, 13 * LW, &rc) == 0);
    float *views = malloc(sizeof(float) * slfm_realign_views_len(&rc));
    CHECK(slfm_realign_frames(&rc, frames, 13 * LH, 13 * LW, views) == 0);
    *vh = slfm_realign_view_height(&rc);
    *vw = slfm_realign_view_width(&rc);
#if defined(SLFMD_HAVE_MOTION) && defined(SLFMD_HAVE_PREDAO)
    if (corrections) {
        slfm_view sel[64];
        int n = slfm_views_select(13, c->optics.view_radius, sel, 64);
        size_t plane = (size_t)*vh * *vw;
        float *buf = malloc(sizeof(float) * plane * (size_t)n);
        for (int k = 0; k < n; k++)
            memcpy(buf + plane * (size_t)k, views + plane * (size_t)sel[k].index, sizeof(float) * plane);
        /* What the configuration asks for (daemon/stage_motion.c's reading of it, written out again). */
        const bool twnet = strcmp(c->pipeline.motion, "twnet") == 0;
        slfm_motion_config mc;
        slfm_motion_config_default(&mc, twnet ? c->pipeline.twnet_model : NULL);
        mc.twnet_flow = twnet && c->pipeline.twnet_flow;
        slfm_motion_corrector *m;
        CHECK(slfm_motion_corrector_create(&mc, &m) == 0);
        CHECK(slfm_motion_correct(m, buf, n, *vh, *vw, buf, NULL) == 0);
        slfm_motion_corrector_free(m);
        if (c->pipeline.predao) {
            slfm_predao_options po;
            slfm_predao_options_default(&po);
            slfm_predao *p;
            CHECK(slfm_predao_create(sel, n, *vh, *vw, &po, &p) == 0);
            CHECK(slfm_predao_run(p, buf, buf) == 0);
            slfm_predao_free(p);
        }
        for (int k = 0; k < n; k++)
            memcpy(views + plane * (size_t)sel[k].index, buf + plane * (size_t)k, sizeof(float) * plane);
        free(buf);
    }
#else
    (void)corrections;
#endif
    return views;
}

/* The same reconstruction offline: the views as above + SeReNet with the cached PSF's centroids. */
static float *offline(const slfmd_config *c, const char *model, const char *psf_file, const float *frames, int *oh, int *ow,
                      int *nd, bool corrections)
{
    int vh, vw;
    float *views = offline_views(c, frames, corrections, &vh, &vw);
    slfm_serenet net;
    CHECK(slfm_serenet_load(model, &net) == 0);
    if (c->pipeline.serenet_bf16)
        CHECK(slfm_serenet_set_bf16(&net, true) == 0);
    slfm_psf *psf;
    CHECK(slfm_psf_load(psf_file, &psf) == 0);
    slfm_centroids *cent;
    CHECK(slfm_centroids_from_psf(psf, &cent) == 0);
    size_t plane = (size_t)vh * vw;
    float *sel = malloc(sizeof(float) * plane * (size_t)net.nviews);
    float *shift = malloc(sizeof(float) * 2 * (size_t)net.nviews * (size_t)cent->ndepths);
    for (int k = 0; k < net.nviews; k++) {
        memcpy(sel + plane * (size_t)k, views + plane * (size_t)net.view_index[k], sizeof(float) * plane);
        int a = -1;
        for (int j = 0; j < cent->nviews; j++)
            if (cent->views[j].index == net.view_index[k])
                a = j;
        CHECK(a >= 0);
        for (int d = 0; d < cent->ndepths; d++)
            for (int i = 0; i < 2; i++)
                shift[((size_t)k * cent->ndepths + d) * 2 + i] =
                    cent->shift[((size_t)a * cent->ndepths + d) * 2 + i] * ((float)3 / (float)13);
    }
    slfm_serenet_options opt;
    slfm_serenet_options_default(&opt);
    opt.depth_margin = c->pipeline.serenet_depth_margin;
    float *vol = NULL;
    CHECK(slfm_serenet_reconstruct(&net, sel, vh, vw, shift, cent->ndepths, &opt, NULL, &vol, oh, ow) == 0);
    *nd = cent->ndepths;
    free(sel);
    free(shift);
    free(views);
    slfm_centroids_free(cent);
    slfm_psf_free(psf);
    slfm_serenet_free(&net);
    return vol;
}

static void find_psf(const char *state, char *out, size_t cap)
{
    char dir[600];
    snprintf(dir, sizeof dir, "%s/psf", state);
    DIR *d = opendir(dir);
    out[0] = '\0';
    struct dirent *e;
    while (d && (e = readdir(d)))
        if (strncmp(e->d_name, "psf-", 4) == 0 && strstr(e->d_name, ".tif") && !strstr(e->d_name, ".tmp-"))
            snprintf(out, cap, "%s/%s", dir, e->d_name);
    if (d)
        closedir(d);
}

/* Uploads 9 frames with `mode`; returns the first volume made (new reference) or NULL. */
__attribute__((unused)) static slfmd_volume *upload(slfmd_core *core, const float *frames, slfmd_mode mode, int rl_iterations)
{
    const slfmd_api *api = slfmd_core_api(core);
    size_t flen = (size_t)9 * 13 * LH * 13 * LW;
    float *copy = malloc(sizeof(float) * flen);
    memcpy(copy, frames, sizeof(float) * flen);
    slfmd_stack stack = {.kind = SLFMD_STACK_FRAMES, .pages = 9, .height = 13 * LH, .width = 13 * LW, .data = copy};
    slfmd_reconstruct_request req = {.mode = mode, .rl_iterations = rl_iterations};
    uint64_t job;
    slfmd_api_error err;
    if (api->reconstruct_submit(api->ctx, &stack, &req, &job, &err) < 0) {
        free(copy);
        CHECK_MSG(0, "upload: %s", err.message);
        return NULL;
    }
    slfmd_job_info ji = {0};
    double t0 = test_now();
    while (test_now() - t0 < 120 && api->job_get(api->ctx, job, &ji, &err) == 0 &&
           (ji.state == SLFMD_JOB_QUEUED || ji.state == SLFMD_JOB_RUNNING))
        test_sleep_ms(20);
    CHECK_MSG(ji.state == SLFMD_JOB_DONE, "job: %s", ji.message);
    return ji.state == SLFMD_JOB_DONE ? api->volume_get(api->ctx, ji.volume_ids[0]) : NULL;
}

__attribute__((unused)) static size_t count_diff(const float *a, const float *b, size_t n)
{
    size_t d = 0;
    for (size_t i = 0; i < n; i++)
        d += a[i] != b[i];
    return d;
}

#ifdef SLFMD_HAVE_RL
/* The accurate mode: an upload through realign and RL (4 iterations, another count than the
 * configured 3) equals RL run offline on the same views with the cached PSF. */
static void check_rl(const slfmd_config *c, slfmd_core *core, const char *psf_file, const float *frames)
{
    slfmd_volume *v = upload(core, frames, SLFMD_MODE_RL, 4);
    CHECK(v != NULL);
    if (!v)
        return;
    CHECK(strcmp(v->mode, "rl") == 0);
    CHECK_INT(json_integer_value(json_object_get(v->metadata, "rl_iterations")), 4);
    int vh, vw;
    float *views = offline_views(c, frames, false, &vh, &vw);
    slfm_psf *psf;
    CHECK(slfm_psf_load(psf_file, &psf) == 0);
    slfm_rl_options o;
    slfm_rl_options_default(&o);
    o.iterations = 4;
    o.mheight = vh;
    o.mwidth = vw;
    slfm_rl *rl;
    CHECK(slfm_rl_create(psf, &o, &rl) == 0);
    size_t plane = (size_t)vh * vw;
    float *m = malloc(sizeof(float) * plane * (size_t)psf->nviews);
    for (int a = 0; a < psf->nviews; a++)
        memcpy(m + plane * (size_t)a, views + plane * (size_t)psf->views[a].index, sizeof(float) * plane);
    int D, H, W;
    slfm_rl_geometry(rl, &D, &H, &W);
    CHECK(v->nz == D && v->ny == H && v->nx == W);
    float *ref = malloc(sizeof(float) * (size_t)D * H * W);
    CHECK(slfm_rl_run(rl, m, NULL, ref, false, NULL, NULL) == 0);
    if (v->nz == D && v->ny == H && v->nx == W)
        CHECK_INT(count_diff(v->data, ref, (size_t)D * H * W), 0);
    double sum = 0;
    for (size_t i = 0; i < (size_t)D * H * W; i++)
        sum += ref[i];
    CHECK(sum > 0);
    fprintf(stderr, "rl upload: %dx%dx%d volume equals the offline RL (sum %g)\n", D, H, W, sum);
    free(ref);
    free(m);
    free(views);
    slfm_rl_free(rl);
    slfm_psf_free(psf);
    slfmd_volume_unref(v);
}
#endif

#if defined(SLFMD_HAVE_MOTION) && defined(SLFMD_HAVE_PREDAO)
/* Uploads frames to a core configured by c: the volume must equal the offline chain for c voxel for voxel,
 * and its metadata name `motion` (and preDAO when c has it). Returns how many voxels of that offline volume
 * differ from the offline chain for `other` (corrections as other_corrections), 0 without a volume; *voxels
 * receives the volume's size. */
static size_t upload_matches_offline(const slfmd_config *c, const slfmd_config *other, bool other_corrections,
                                     const char *model, const char *psf_file, const float *frames, const char *motion,
                                     size_t *voxels)
{
    slfmd_core *core = test_core(c);
    CHECK(test_wait_stages_prepared(core, 120));
    slfmd_volume *v = upload(core, frames, SLFMD_MODE_SERENET, 0);
    CHECK(v != NULL);
    size_t changed = 0;
    *voxels = 0;
    if (v) {
        json_t *st = json_object_get(v->metadata, "stages");
        CHECK(json_is_string(json_object_get(st, "motion")) &&
              strcmp(json_str(json_object_get(st, "motion")), motion) == 0);
        CHECK(json_is_object(json_object_get(st, "predao")) == c->pipeline.predao);
        int oh, ow, nd;
        float *ref = offline(c, model, psf_file, frames, &oh, &ow, &nd, true);
        float *alt = offline(other, model, psf_file, frames, &oh, &ow, &nd, other_corrections);
        size_t n = (size_t)nd * oh * ow;
        CHECK(v->nz == nd && v->ny == oh && v->nx == ow);
        if (v->nz == nd && v->ny == oh && v->nx == ow)
            CHECK_INT(count_diff(v->data, ref, n), 0);
        changed = count_diff(ref, alt, n);
        *voxels = n;
        free(ref);
        free(alt);
    }
    slfmd_volume_unref(v);
    slfmd_core_free(core);
    return changed;
}

/* With motion correction (classic TW) and preDAO on: an upload equals realign -> TW -> preDAO ->
 * SeReNet offline, and the volume's metadata says what was applied. */
static void check_corrections(const slfmd_config *base, const char *model, const char *psf_file, const float *frames)
{
    slfmd_config c = *base;
    snprintf(c.pipeline.motion, sizeof c.pipeline.motion, "tw");
    c.pipeline.predao = true;
    /* the corrections changed something */
    size_t n;
    CHECK(upload_matches_offline(&c, &c, false, model, psf_file, frames, "tw", &n) > 0);
}

/* TW-Net fusing the flow-compensated view, slfmd's default with a TW-Net model (pipeline.twnet_flow): an upload
 * of a light field whose content moves during the scan equals realign -> TW-Net on the flow view -> SeReNet
 * offline, and differs from TW-Net on the raw view (the flow found the motion). The model is random. */
static void check_twnet_flow(const slfmd_config *base, const char *dir, const char *model, const char *psf_file)
{
    slfmd_config shipped;
    slfmd_config_default(&shipped);
    CHECK(shipped.pipeline.twnet_flow);
    char twnet_path[700];
    snprintf(twnet_path, sizeof twnet_path, "%s/twnet.safetensors", dir);
    slfm_twnet net;
    CHECK(slfm_twnet_init(&net) == 0);
    slfm_twnet_init_random(&net, 11, 0.0f); /* r near 0.5: the raw term weighs in every pixel */
    CHECK(slfm_twnet_save(&net, twnet_path, NULL) == 0);
    slfm_twnet_free(&net);
    /* Views of blobs drifting by (0.3, -0.4) view pixels per exposure, every view alike, back to raw frames. */
    slfm_realign_config rc;
    CHECK(slfm_realign_config_default(&base->optics, 13 * LH, 13 * LW, &rc) == 0);
    const int vh = slfm_realign_view_height(&rc), vw = slfm_realign_view_width(&rc), nn = rc.nnum * rc.nnum;
    float *views = malloc(sizeof(float) * slfm_realign_views_len(&rc));
    static const double blobs[][2] = {{3.0, 4.0}, {8.5, 11.0}, {6.0, 7.5}, {10.0, 2.5}};
    for (int t = 0; t < 9; t++) {
        const int k = rc.order[t], i = k / 3, j = k % 3;
        for (int p = 0; p < vh / 3; p++)
            for (int q = 0; q < vw / 3; q++) {
                const double y = 3 * p + i - 0.3 * (t - 4), x = 3 * q + j + 0.4 * (t - 4);
                double g = 100;
                for (int b = 0; b < 4; b++)
                    g += 900 * exp(-((y - blobs[b][0]) * (y - blobs[b][0]) + (x - blobs[b][1]) * (x - blobs[b][1])) /
                                   8.0);
                for (int u = 0; u < nn; u++)
                    views[((size_t)u * vh + 3 * p + i) * vw + 3 * q + j] = (float)(g * (1 + 0.01 * u));
            }
    }
    const size_t flen = (size_t)9 * 13 * LH * 13 * LW;
    float *frames = malloc(sizeof(float) * flen);
    CHECK(slfm_unrealign_frames(&rc, views, frames, 13 * LH, 13 * LW) == 0);
    free(views);

    slfmd_config c = *base;
    snprintf(c.pipeline.motion, sizeof c.pipeline.motion, "twnet");
    snprintf(c.pipeline.twnet_model, sizeof c.pipeline.twnet_model, "%s", twnet_path);
    c.pipeline.twnet_flow = shipped.pipeline.twnet_flow;
    c.pipeline.predao = false;
    slfmd_config raw = c;
    raw.pipeline.twnet_flow = false;
    size_t n;
    size_t changed = upload_matches_offline(&c, &raw, true, model, psf_file, frames, "twnet", &n);
    CHECK(n > 0 && changed > n / 10);
    fprintf(stderr, "twnet + flow upload: equals the offline TW-Net on the flow view; %zu of %zu voxels differ "
                    "from TW-Net on the raw view\n", changed, n);
    free(frames);
}
#endif

/* pipeline.serenet_bf16: the live volume is the offline bfloat16 reconstruction, voxel for voxel, says so,
 * and differs from the float32 one; refused with the reason on CPUs without AVX-512 BF16. */
static void check_bf16(const slfmd_config *base, const char *model, const char *psf_file, const float *frames)
{
    slfmd_config c = *base;
    c.pipeline.serenet_bf16 = true;
    slfmd_core *core = test_core(&c);
    test_wait_stages_prepared(core, 120);
    json_t *st = test_status(core);
    json_t *s = json_object_get(json_object_get(json_object_get(st, "pipeline"), "stages"), "reconstruct_serenet");
    char state[32], reason[512];
    snprintf(state, sizeof state, "%s", json_str(json_object_get(s, "state")));
    const char *r = json_string_value(json_object_get(s, "reason"));
    snprintf(reason, sizeof reason, "%s", r ? r : "");
    json_decref(st);
    if (!slfm_conv_bf16_available()) {
        CHECK(strcmp(state, "unavailable") == 0);
        CHECK_MSG(strstr(reason, "pipeline.serenet_bf16") && strstr(reason, "AVX-512 BF16"), "%s", reason);
        slfmd_core_free(core);
        return;
    }
    CHECK_MSG(strcmp(state, "ok") == 0, "serenet bf16: %s (%s)", state, reason);
    slfmd_volume *v = upload(core, frames, SLFMD_MODE_SERENET, 0);
    CHECK(v != NULL);
    if (v) {
        CHECK_MSG(strcmp(json_str(json_object_get(v->metadata, "convolutions")),
                         "bfloat16 (convs 1-8), float32 (conv 9)") == 0, "%s",
                  json_str(json_object_get(v->metadata, "convolutions")));
        int oh, ow, nd;
        float *ref = offline(&c, model, psf_file, frames, &oh, &ow, &nd, false);
        float *f32 = offline(base, model, psf_file, frames, &oh, &ow, &nd, false);
        size_t n = (size_t)nd * oh * ow;
        CHECK(v->nz == nd && v->ny == oh && v->nx == ow);
        if (v->nz == nd && v->ny == oh && v->nx == ow)
            CHECK_INT(count_diff(v->data, ref, n), 0);
        CHECK(count_diff(ref, f32, n) > 0); /* bf16 really ran */
        free(ref);
        free(f32);
    }
    slfmd_volume_unref(v);
    slfmd_core_free(core);
}

/* pipeline.serenet_depth_margin: the live volume is the offline reconstruction with that margin, voxel for
 * voxel, says so, and differs from the default margin's. */
static void check_depth_margin(const slfmd_config *base, const char *model, const char *psf_file, const float *frames)
{
    slfmd_config c = *base;
    c.pipeline.serenet_depth_margin = 0;
    CHECK(base->pipeline.serenet_depth_margin == SLFM_SERENET_DEPTH_MARGIN_DEFAULT);
    slfmd_core *core = test_core(&c);
    test_wait_stages_prepared(core, 120);
    slfmd_volume *v = upload(core, frames, SLFMD_MODE_SERENET, 0);
    CHECK(v != NULL);
    if (v) {
        CHECK(json_integer_value(json_object_get(v->metadata, "depth_margin_planes")) == 0);
        int oh, ow, nd;
        float *ref = offline(&c, model, psf_file, frames, &oh, &ow, &nd, false);
        float *dflt = offline(base, model, psf_file, frames, &oh, &ow, &nd, false);
        size_t n = (size_t)nd * oh * ow;
        CHECK(v->nz == nd && v->ny == oh && v->nx == ow);
        if (v->nz == nd && v->ny == oh && v->nx == ow)
            CHECK_INT(count_diff(v->data, ref, n), 0);
        CHECK(count_diff(ref, dflt, n) > 0); /* the margin changes the end planes */
        free(ref);
        free(dflt);
    }
    slfmd_volume_unref(v);
    slfmd_core_free(core);
}

int main(void)
{
    slfmd_log_set_quiet(getenv("SLFM_TEST_VERBOSE") == NULL);
    slfmd_log_set_hook(on_log, NULL);
    char *dir = test_tmpdir("pipeline");
    char model[600], state[600];
    snprintf(model, sizeof model, "%s/model.safetensors", dir);
    snprintf(state, sizeof state, "%s/state", dir);
    make_model(model);
    slfmd_config c;
    config(&c, state, model);
    slfmd_core *core = test_core(&c);
    const slfmd_api *api = slfmd_core_api(core);
    int sub = api->subscribe(api->ctx, on_event, NULL);
    /* The stages prepare on their own threads; the first to ask generates the PSF into the cache. */
    test_wait_stages_prepared(core, 300);
    double t0;
    json_t *st = test_status(core);
    json_t *stages = json_object_get(json_object_get(st, "pipeline"), "stages");
    CHECK(strcmp(json_str(json_object_get(json_object_get(stages, "realign"), "state")), "ok") == 0);
    CHECK_MSG(strcmp(json_str(json_object_get(json_object_get(stages, "reconstruct_serenet"), "state")), "ok") == 0,
              "serenet: %s", json_str(json_object_get(json_object_get(stages, "reconstruct_serenet"), "reason")));
#ifndef SLFMD_HAVE_RL
    CHECK(strcmp(json_str(json_object_get(json_object_get(stages, "reconstruct_rl"), "state")), "unavailable") == 0);
    CHECK(json_string_value(json_object_get(json_object_get(stages, "reconstruct_rl"), "reason")) != NULL);
#else
    CHECK(strcmp(json_str(json_object_get(json_object_get(stages, "reconstruct_rl"), "state")), "ok") == 0);
#endif
    /* Corrections switched off in this configuration say so. */
    CHECK(strcmp(json_str(json_object_get(json_object_get(stages, "motion"), "state")), "unavailable") == 0);
    json_decref(st);
    char psf_file[1300];
    find_psf(state, psf_file, sizeof psf_file);
    CHECK_MSG(psf_file[0], "no PSF in the cache");
    CHECK_INT(atomic_load(&psf_generated), 1); /* once, whichever stage asked first */

    CHECK(test_start(core, 9 * 6, true) == 0);
    CHECK(test_wait_state(core, "acquiring", 10));
    CHECK(test_wait_state(core, "idle", 120));
    long long vols = test_counter(core, "volumes_serenet");
    CHECK(vols >= 1);
    CHECK_INT(atomic_load(&volume_events), vols);
    CHECK(test_counter(core, "cycles_live") >= vols);
    /* Every cycle complete, unless the loaded machine delayed the simulated camera past the jitter
     * (a stall: the cycle is dropped 'late', never mislabelled). */
    CHECK_INT(test_counter(core, "cycles_assembled") + test_counter(core, "cycles_dropped.late"), 6);
    CHECK(test_counter(core, "cycles_assembled") >= 4);

    /* The newest volume against the offline reconstruction of its recorded frames. */
    slfmd_volume *v = api->volume_latest(api->ctx);
    CHECK(v != NULL);
    if (v) {
        CHECK(strcmp(v->mode, "serenet") == 0);
        CHECK(json_is_false(json_object_get(v->metadata, "model_trained")));
        CHECK(json_object_get(v->metadata, "warning") != NULL);
        CHECK(json_is_string(json_object_get(json_object_get(v->metadata, "stages"), "motion")));
        CHECK(v->latency_ms > 0);
        long long cycle = json_integer_value(json_object_get(v->metadata, "cycle"));
        char adir[1024];
        CHECK(test_acq_dir(state, 1, adir, sizeof adir));
        float *frames = malloc(sizeof(float) * 9 * 13 * LH * 13 * LW);
        CHECK(recorded_cycle(adir, cycle, frames));
        int oh, ow, nd;
        float *ref = offline(&c, model, psf_file, frames, &oh, &ow, &nd, false);
        CHECK_INT(v->nz, nd);
        CHECK_INT(v->ny, oh);
        CHECK_INT(v->nx, ow);
        size_t n = (size_t)nd * oh * ow, diff = 0;
        double energy = 0;
        double maxd = 0;
        for (size_t i = 0; ref && i < n && v->nz == nd; i++) {
            diff += v->data[i] != ref[i];
            energy += ref[i];
            double dd = fabs((double)v->data[i] - ref[i]);
            if (dd > maxd)
                maxd = dd;
        }
        fprintf(stderr, "live vs offline: %zu of %zu voxels differ, max |diff| %g, sum %g\n", diff, n, maxd, energy);
        CHECK_MSG(diff == 0, "%zu of %zu voxels differ from the offline reconstruction", diff, n);
        CHECK(energy > 0);
        /* The recorder wrote the volume too. */
        char vdir[1100];
        snprintf(vdir, sizeof vdir, "%s/volumes", adir);
        DIR *d = opendir(vdir);
        int nvol = 0;
        struct dirent *e;
        while (d && (e = readdir(d)))
            nvol += strstr(e->d_name, "-serenet.ome.tif") != NULL;
        if (d)
            closedir(d);
        CHECK_INT(nvol, vols);

        /* An upload of the same frames through the same stages. */
        size_t flen = (size_t)9 * 13 * LH * 13 * LW;
        float *upload = malloc(sizeof(float) * flen);
        memcpy(upload, frames, sizeof(float) * flen);
        slfmd_stack stack = {.kind = SLFMD_STACK_FRAMES, .pages = 9, .height = 13 * LH, .width = 13 * LW,
                             .data = upload}; /* the core owns it once accepted */
        slfmd_reconstruct_request req = {.mode = SLFMD_MODE_SERENET};
        uint64_t job;
        slfmd_api_error err;
        CHECK_MSG(api->reconstruct_submit(api->ctx, &stack, &req, &job, &err) == 0, "%s", err.message);
        slfmd_job_info ji = {0};
        t0 = test_now();
        while (test_now() - t0 < 60 && api->job_get(api->ctx, job, &ji, &err) == 0 &&
               (ji.state == SLFMD_JOB_QUEUED || ji.state == SLFMD_JOB_RUNNING))
            test_sleep_ms(20);
        CHECK_INT(ji.state, SLFMD_JOB_DONE);
        slfmd_volume *u = api->volume_get(api->ctx, ji.volume_ids[0]);
        CHECK(u != NULL);
        if (u && ref) {
            size_t d2 = 0;
            for (size_t i = 0; i < n; i++)
                d2 += u->data[i] != ref[i];
            CHECK_INT(d2, 0);
        }
        slfmd_volume_unref(u);
        /* Uploads that do not fit are refused with the reason. */
        float dummy[4] = {0};
        slfmd_stack bad = {.kind = SLFMD_STACK_FRAMES, .pages = 4, .height = 1, .width = 1, .data = dummy};
        CHECK(api->reconstruct_submit(api->ctx, &bad, &req, &job, &err) < 0 && err.kind == SLFMD_ERR_INVALID);
        slfmd_reconstruct_request rl = {.mode = SLFMD_MODE_RL};
        float *copy = malloc(sizeof(float) * 9 * 13 * LH * 13 * LW);
        memcpy(copy, frames, sizeof(float) * 9 * 13 * LH * 13 * LW);
        slfmd_stack st2 = {.kind = SLFMD_STACK_FRAMES, .pages = 9, .height = 13 * LH, .width = 13 * LW, .data = copy};
#ifndef SLFMD_HAVE_RL
        CHECK(api->reconstruct_submit(api->ctx, &st2, &rl, &job, &err) < 0 && err.kind == SLFMD_ERR_UNAVAILABLE);
        CHECK(strstr(err.message, "Richardson-Lucy") != NULL);
#endif
        (void)rl;
        (void)st2;
        free(copy);
#ifdef SLFMD_HAVE_RL
        check_rl(&c, core, psf_file, frames);
#endif
#if defined(SLFMD_HAVE_MOTION) && defined(SLFMD_HAVE_PREDAO)
        check_corrections(&c, model, psf_file, frames);
        check_twnet_flow(&c, dir, model, psf_file);
#endif
        check_bf16(&c, model, psf_file, frames);
        check_depth_margin(&c, model, psf_file, frames);
        free(ref);
        free(frames);
    }
    slfmd_volume_unref(v);
    api->unsubscribe(api->ctx, sub);
    slfmd_core_free(core);

    /* A second daemon loads the PSF from the cache instead of generating it. */
    int loaded_before = atomic_load(&psf_loaded);
    core = test_core(&c);
    t0 = test_now();
    while (test_now() - t0 < 120) {
        json_t *s2 = test_status(core);
        json_t *stages = json_object_get(json_object_get(s2, "pipeline"), "stages");
        bool done = true;
        const char *k;
        json_t *v;
        json_object_foreach(stages, k, v) done &= strcmp(json_str(json_object_get(v, "state")), "preparing") != 0;
        json_decref(s2);
        if (done)
            break;
        test_sleep_ms(20);
    }
    char psf2[1300];
    find_psf(state, psf2, sizeof psf2);
    CHECK(strcmp(psf2, psf_file) == 0);
    CHECK_INT(atomic_load(&psf_generated), 1);
    CHECK(atomic_load(&psf_loaded) > loaded_before);
    slfmd_core_free(core);
    test_rm_rf(dir);
    free(dir);
    return check_exit();
}
