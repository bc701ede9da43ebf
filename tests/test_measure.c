/* Simulated measurements through an exact reference forward model (shift kernels per view and depth, then
 * recon's PyTorch-exact bilinear resize to the measurement grid; defined here, independent of the
 * projector): noise statistics at several photon levels, read-noise sigma, saturation at 65535,
 * determinism across thread counts, zero motion == static, a known rigid drift shifting the phase
 * sub-images by the known amount, the centre frame unaffected by motion, and calibration of frames
 * rendered on a non-integer, rotated lenslet grid. */
#include "recon/error.h"
#include "recon/lenslet_calibration.h"
#include "recon/realign.h"
#include "recon/resample.h"
#include "sim/measure.h"
#include "tests/check.h"

#include <omp.h>
#include <string.h>

typedef struct {
    int nnum, depth, h, w, mh, mw;
    slfm_resize_plan plan;
    float *full;
    const float *levels; /* non-NULL: ignore the volume, return quadrant levels (noise tests) */
} ref_model;

/* View (u, v) at depth d: the volume plane shifted by (u, v) * (d - D/2) pixels (parallax), weighted
 * exp(-(u^2 + v^2) / 8) (outer views get less light). */
static int ref_forward(void *ctx, const float *vol, float *views)
{
    ref_model *m = ctx;
    const int c = m->nnum / 2;
    for (int U = 0; U < m->nnum; U++)
        for (int V = 0; V < m->nnum; V++) {
            float *out = views + (size_t)(U * m->nnum + V) * m->mh * m->mw;
            if (m->levels) {
                for (int y = 0; y < m->mh; y++)
                    for (int x = 0; x < m->mw; x++)
                        out[y * m->mw + x] = m->levels[(y * 2 / m->mh) * 2 + x * 2 / m->mw];
                continue;
            }
            const int u = U - c, v = V - c;
            const float wgt = (float)exp(-(u * u + v * v) / 8.0);
            memset(m->full, 0, sizeof(float) * m->h * m->w);
            for (int d = 0; d < m->depth; d++) {
                const int sy = u * (d - m->depth / 2), sx = v * (d - m->depth / 2);
                for (int y = 0; y < m->h; y++)
                    for (int x = 0; x < m->w; x++) {
                        int yy = y - sy, xx = x - sx;
                        if (yy >= 0 && yy < m->h && xx >= 0 && xx < m->w)
                            m->full[y * m->w + x] += wgt * vol[((size_t)d * m->h + yy) * m->w + xx];
                    }
            }
            slfm_resize_forward(&m->plan, m->full, 1, out);
        }
    return 0;
}

static void model_init(ref_model *m, const slfm_optics *o, int depth, int rows, int cols, slfm_sim_forward *f)
{
    memset(m, 0, sizeof *m);
    m->nnum = o->nnum;
    m->depth = depth;
    m->h = rows * o->nnum;
    m->w = cols * o->nnum;
    m->mh = rows * o->scan;
    m->mw = cols * o->scan;
    CHECK(slfm_resize_plan_init(&m->plan, m->h, m->w, m->mh, m->mw) == 0);
    m->full = malloc(sizeof(float) * m->h * m->w);
    *f = (slfm_sim_forward){.ctx = m, .depth = depth, .height = m->h, .width = m->w, .mheight = m->mh,
                            .mwidth = m->mw, .forward = ref_forward};
}

static void model_free(ref_model *m)
{
    slfm_resize_plan_free(&m->plan);
    free(m->full);
}

static void test_noise(const slfm_optics *o)
{
    ref_model m;
    slfm_sim_forward f;
    model_init(&m, o, 1, 8, 8, &f);
    const float levels[4] = {1.0f, 0.1f, 0.01f, 0.0f};
    m.levels = levels;
    slfm_measure_options opt;
    slfm_measure_options_default(&opt);
    opt.photons = 1000;
    opt.read_offset_adu = 100;
    opt.read_sigma_adu = 3;
    opt.seed = 9;
    float dummy = 0;
    slfm_measurement a, b;
    const int threads = omp_get_max_threads();
    omp_set_num_threads(1);
    CHECK_MSG(slfm_measure(o, &f, &dummy, &opt, &a) == 0, "%s", slfm_error());
    omp_set_num_threads(threads > 1 ? threads : 2);
    CHECK(slfm_measure(o, &f, &dummy, &opt, &b) == 0);
    omp_set_num_threads(threads);
    const size_t n = (size_t)a.frames * a.frame_height * a.frame_width;
    CHECK(memcmp(a.raw, b.raw, n * sizeof(uint16_t)) == 0);
    CHECK_CLOSE(a.photon_scale, 1000, 1e-6);
    /* Per level: mean and variance of (adu - offset) against lambda and lambda + sigma^2 + 1/12 (rounding). */
    for (int k = 0; k < 4; k++) {
        const double lambda = 1000 * levels[k];
        double s = 0, ss = 0;
        long cnt = 0;
        for (size_t i = 0; i < n; i++)
            if (fabs(a.expected[i] - lambda) < 1e-3 * (lambda + 1)) {
                double x = a.raw[i] - 100.0;
                s += x;
                ss += x * x;
                cnt++;
            }
        CHECK(cnt > 1000);
        const double mean = s / cnt, var = ss / cnt - mean * mean, var_expect = lambda + 9 + 1.0 / 12;
        CHECK_MSG(fabs(mean - lambda) < 4 * sqrt(var_expect / cnt), "level %g: mean %g", lambda, mean);
        CHECK_MSG(fabs(var / var_expect - 1) < 6 * sqrt(2.0 / cnt), "level %g: variance %g vs %g", lambda, var,
                  var_expect);
    }
    slfm_measurement_free(&b);
    /* Same seed, noiseless: the expected counts rounded. Saturation: 1e5 photons clip to 65535. */
    opt.photons = 1e5;
    CHECK(slfm_measure(o, &f, &dummy, &opt, &b) == 0);
    long long clipped = 0;
    for (size_t i = 0; i < n; i++) {
        if (b.expected[i] > 9e4)
            CHECK(b.raw[i] == 65535);
        clipped += b.raw[i] == 65535;
    }
    CHECK_INT(b.saturated, clipped);
    CHECK(clipped > 0);
    CHECK_INT(json_integer_value(json_object_get(b.meta, "saturated_pixels")), clipped);
    slfm_measurement_free(&b);
    opt.photons = -1;
    CHECK(slfm_measure(o, &f, &dummy, &opt, &b) != 0);
    CHECK(strstr(slfm_error(), "photons") != NULL);
    slfm_measurement_free(&a);
    model_free(&m);
}

/* Phase sub-image of view a for phase k: [rows][cols]. */
static float sub(const float *views, int a, int k, int p, int q, int scan, int rows, int cols)
{
    const int vh = scan * rows, vw = scan * cols;
    return views[(size_t)a * vh * vw + (size_t)(scan * p + k / scan) * vw + scan * q + k % scan];
}

static void test_motion(const slfm_optics *o)
{
    const int rows = 3, cols = 14, depth = 3;
    ref_model m;
    slfm_sim_forward f;
    model_init(&m, o, depth, rows, cols, &f);
    /* A few bright voxels in the middle columns, so that shifts of +-4 lenslets stay inside. */
    float *vol = calloc((size_t)depth * m.h * m.w, sizeof(float));
    for (int i = 0; i < 12; i++)
        vol[((size_t)(i % depth) * m.h + 8 + 2 * i) * m.w + 75 + 3 * i] = 1.0f + i;
    slfm_measure_options opt;
    slfm_measure_options_default(&opt);
    opt.noiseless = true;
    opt.read_offset_adu = 0;
    slfm_measurement st, mv;
    CHECK(slfm_measure(o, &f, vol, &opt, &st) == 0);
    CHECK(json_is_null(json_object_get(st.meta, "motion")));
    /* Rigid drift along +x of 4 lenslets at the cycle's ends: 13 (t - 4) pixels in frame t. */
    opt.motion.rigid_px = 4 * o->nnum;
    opt.motion.rigid_angle_deg = 0;
    CHECK(slfm_measure(o, &f, vol, &opt, &mv) == 0);
    slfm_realign_config cfg;
    CHECK(slfm_realign_config_default(o, st.frame_height, st.frame_width, &cfg) == 0);
    size_t len = slfm_realign_views_len(&cfg);
    float *vs = malloc(sizeof(float) * len), *vm = malloc(sizeof(float) * len);
    CHECK(slfm_realign_frames(&cfg, st.expected, st.frame_height, st.frame_width, vs) == 0);
    CHECK(slfm_realign_frames(&cfg, mv.expected, mv.frame_height, mv.frame_width, vm) == 0);
    int bad = 0, checked = 0;
    double energy = 0;
    for (int t = 0; t < 9; t++) {
        const int k = cfg.order[t], s = t - 4;
        for (int a = 0; a < o->nnum * o->nnum; a += 7)
            for (int p = 0; p < rows; p++)
                for (int q = 0; q < cols; q++) {
                    if (q - s < 0 || q - s >= cols)
                        continue;
                    /* Compare forward-model units (each measurement has its own photon scale). */
                    double want = sub(vs, a, k, p, q - s, o->scan, rows, cols) / st.photon_scale,
                           got = sub(vm, a, k, p, q, o->scan, rows, cols) / mv.photon_scale;
                    if (fabs(want - got) > 1e-5 * (1 + fabs(want))) {
                        if (bad < 5)
                            fprintf(stderr, "t %d view %d (%d, %d): %g vs %g\n", t, a, p, q, got, want);
                        bad++;
                    }
                    energy += want;
                    checked++;
                }
    }
    CHECK_MSG(bad == 0, "%d of %d phase sub-image samples not shifted by the drift", bad, checked);
    CHECK(energy > 0);
    /* The true drift is recorded per frame. */
    json_t *fr = json_object_get(json_object_get(mv.meta, "motion"), "frames");
    CHECK_INT(json_array_size(fr), 9);
    json_t *r0 = json_object_get(json_array_get(fr, 0), "rigid_px");
    CHECK_CLOSE(json_real_value(json_array_get(r0, 1)), -4.0 * o->nnum, 1e-9);
    CHECK_INT(json_integer_value(json_object_get(json_array_get(fr, 0), "phase")), 6);
    slfm_measurement_free(&mv);

    /* Zero motion is the static measurement, byte for byte; the non-rigid field leaves the centre frame
     * (t = 4, phase order[4] = 2) untouched and changes the others. */
    slfm_motion_options_default(&opt.motion);
    CHECK(slfm_measure(o, &f, vol, &opt, &mv) == 0);
    CHECK(memcmp(mv.raw, st.raw, sizeof(uint16_t) * 9 * st.frame_height * st.frame_width) == 0);
    slfm_measurement_free(&mv);
    opt.motion.nonrigid_px = 6;
    CHECK(slfm_measure(o, &f, vol, &opt, &mv) == 0);
    size_t fl = (size_t)st.frame_height * st.frame_width;
    double worst = 0;
    for (size_t i = 0; i < fl; i++)
        worst = fmax(worst, fabs(mv.expected[4 * fl + i] / mv.photon_scale - st.expected[4 * fl + i] / st.photon_scale));
    CHECK_MSG(worst < 1e-6, "centre frame changed by %g", worst);
    CHECK(memcmp(mv.expected, st.expected, sizeof(float) * fl) != 0);
    slfm_measurement_free(&mv);

    slfm_measurement_free(&st);
    free(vs);
    free(vm);
    free(vol);
    model_free(&m);
}

/* Frames rendered on a rotated, non-integer grid: calibration recovers the grid from their sum. */
static void test_rendered_grid(const slfm_optics *o)
{
    const int rows = 10, cols = 11, fh = 150, fw = 160;
    ref_model m;
    slfm_sim_forward f;
    model_init(&m, o, 1, rows, cols, &f);
    float *vol = malloc(sizeof(float) * m.h * m.w);
    for (int i = 0; i < m.h * m.w; i++)
        vol[i] = 1; /* a bright uniform slab: every lenslet shows its (Gaussian) pupil image */
    slfm_lenslet_grid g = {.offset_y = 8.4, .offset_x = 7.9, .pitch = 13.3, .rotation = 0.5 * M_PI / 180,
                           .rows = rows, .cols = cols};
    CHECK(slfm_lenslet_grid_validate(&g, o->nnum, fh, fw) == 0);
    slfm_measure_options opt;
    slfm_measure_options_default(&opt);
    opt.grid = &g;
    opt.frame_height = fh;
    opt.frame_width = fw;
    slfm_measurement mv;
    CHECK_MSG(slfm_measure(o, &f, vol, &opt, &mv) == 0, "%s", slfm_error());
    const size_t fl = (size_t)fh * fw;
    float *sum = calloc(fl, sizeof(float));
    for (int t = 0; t < 9; t++)
        for (size_t i = 0; i < fl; i++)
            sum[i] += mv.raw[t * fl + i];
    slfm_lenslet_grid est;
    CHECK_MSG(slfm_lenslet_calibrate(sum, fh, fw, o->nnum, NULL, &est, NULL) == 0, "%s", slfm_error());
    CHECK_MSG(fabs(est.pitch - g.pitch) < 0.005 && fabs(est.rotation - g.rotation) < 0.05 * M_PI / 180,
              "calibrated pitch %g rotation %g deg", est.pitch, est.rotation * 180 / M_PI);
    double y, x, a, b;
    slfm_lenslet_grid_to_sensor(&est, 0, 0, &y, &x);
    slfm_lenslet_grid_to_lattice(&g, y, x, &a, &b);
    CHECK_MSG(hypot(a - nearbyint(a), b - nearbyint(b)) * g.pitch < 0.1, "calibrated origin off the lattice (%g, %g)",
              a, b);
    free(sum);
    free(vol);
    slfm_measurement_free(&mv);
    model_free(&m);
}

int main(void)
{
    slfm_optics o;
    CHECK(slfm_optics_preset("test", &o) == 0);
    test_noise(&o);
    test_motion(&o);
    test_rendered_grid(&o);
    return check_exit();
}
