/* slfm bench: benchmarks that print figures and ratios against baselines measured in the same run.
 *   slfm bench serenet   seconds per 49 x D x H x W patch, GFLOP/s, the measured FMA peak, per-layer split
 *   slfm bench rl        time against MS-SSIM over RL iterations, with and without DAO/preDAO (cmd_bench_rl.c) */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "recon/conv3d.h"
#include "recon/conv3d_dnnl.h"
#include "recon/error.h"
#include "recon/fma_peak.h"
#include "recon/rng.h"
#include "recon/serenet.h"

#include <math.h>
#include <omp.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>

static int cmp_double(const void *a, const void *b)
{
    const double x = *(const double *)a, y = *(const double *)b;
    return x < y ? -1 : x > y;
}

static double peak_rss_mb(void)
{
    struct rusage ru;
    getrusage(RUSAGE_SELF, &ru);
    return ru.ru_maxrss / 1024.0;
}

static int bench_serenet(int argc, char **argv)
{
    int depth = 101, size = 99, repeats = 3, threads = 0, margin = 0;
    bool no_peak = false, bf16 = false;
    const char *masks_text = NULL, *model = NULL;
    cli_option options[] = {
        {"model", 0, CLI_STRING, &model, "time this model's weights (safetensors, 49 views) instead of random ones", false},
        {"bf16", 0, CLI_FLAG, &bf16, "also time the bfloat16 kernels (same process) and compare", false},
        {"bf16-layers", 0, CLI_STRING, &masks_text,
         "with --bf16: comma-separated layer masks to time, bit i = conv i in bfloat16 (default: the shipped 0x3f; "
         "0x1ff: all nine)", false},
        {"depth", 0, CLI_INT, &depth, "depth planes (101)", false},
        {"size", 0, CLI_INT, &size, "patch side in measurement pixels (99)", false},
        {"repeats", 0, CLI_INT, &repeats, "timed runs, the median is reported (3)", false},
        {"depth-margin", 0, CLI_INT, &margin, "planes also run beyond each end, cropped (recon/serenet.h; default 0)",
         false},
        {"threads", 0, CLI_INT, &threads, "threads (0: all cores)", false},
        {"no-peak", 0, CLI_FLAG, &no_peak, "skip the FMA peak measurement", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "bench serenet", .usage = "[--model M] [--depth D] [--size N] [--repeats R] [--threads T] [--bf16 [--bf16-layers M,M...]]",
                     .options = options};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (bf16 && !slfm_conv_bf16_available()) {
        fprintf(stderr, "slfm bench serenet: --bf16: this CPU has no AVX-512 BF16\n");
        return 2;
    }
    enum { MAX_MASKS = 8 };
    unsigned masks[MAX_MASKS] = {SLFM_SERENET_BF16_LAYERS};
    int nmasks = bf16 ? 1 : 0;
    if (masks_text) {
        if (!bf16) {
            fprintf(stderr, "slfm bench serenet: --bf16-layers needs --bf16\n");
            return 2;
        }
        nmasks = 0;
        for (const char *p = masks_text; *p;) {
            char *end;
            const unsigned long m = strtoul(p, &end, 0);
            if (end == p || (*end && *end != ',') || m == 0 || m >> SLFM_SERENET_CONVS || nmasks == MAX_MASKS) {
                fprintf(stderr, "slfm bench serenet: --bf16-layers '%s': expected up to %d masks of 1..0x%x, comma-separated\n",
                        masks_text, MAX_MASKS, (1u << SLFM_SERENET_CONVS) - 1);
                return 2;
            }
            masks[nmasks++] = (unsigned)m;
            p = *end ? end + 1 : end;
        }
    }
    if (depth < 1 || size < 3 || repeats < 1 || threads < 0 || depth > 1000 || size > 4096 || margin < 0 || margin > 1000) {
        fprintf(stderr, "slfm bench serenet: --depth 1..1000, --size 3..4096, --repeats >= 1, --depth-margin 0..1000\n");
        return 2;
    }
    if (threads > 0)
        omp_set_num_threads(threads);
    threads = omp_get_max_threads();
    const slfm_conv_isa isa = slfm_conv_isa_detect();
    slfm_serenet net;
    if (model) {
        if (slfm_serenet_load(model, &net) != 0)
            return cli_fail("bench serenet", model);
        if (net.nviews != 49) {
            fprintf(stderr, "slfm bench serenet: %s: %d views (the bench feeds 49)\n", model, net.nviews);
            slfm_serenet_free(&net);
            return 2;
        }
    } else {
        if (slfm_serenet_init(&net, 49) != 0)
            return cli_fail("bench serenet", NULL);
        slfm_serenet_init_random(&net, 1);
    }
    if (slfm_serenet_prepare(&net) != 0)
        return cli_fail("bench serenet", NULL);
    /* Synthetic input: Poisson-like counts and centroid shifts that grow linearly with depth, as real
     * ones do (the values do not change the work). */
    const int V = 49;
    float *views = malloc(sizeof(float) * (size_t)V * size * size);
    float *shift = malloc(sizeof(float) * (size_t)V * depth * 2);
    slfm_rng r;
    slfm_rng_seed(&r, 7);
    for (size_t i = 0; i < (size_t)V * size * size; i++)
        views[i] = (float)(100 + 20 * slfm_rng_normal(&r));
    for (int a = 0; a < V; a++)
        for (int d = 0; d < depth; d++) {
            const double z = (d - depth / 2) / (double)(depth / 2 > 0 ? depth / 2 : 1);
            shift[((size_t)a * depth + d) * 2] = (float)(3 * z * ((a % 7) - 3) / 3.0);
            shift[((size_t)a * depth + d) * 2 + 1] = (float)(3 * z * ((a / 7) - 3) / 3.0);
        }
    printf("slfm bench serenet: 49 x %d x %d x %d patch, depth margin %d, %d threads, kernels %s, load average %.2f at "
           "start\n", depth, size, size, margin, threads, slfm_conv_isa_name(isa), cli_load_average());
    slfm_serenet_options opt;
    slfm_serenet_options_default(&opt);
    opt.patch = size; /* one patch */
    opt.depth_margin = margin; /* the FLOP count below is the work with it: the kept planes and their context */
    opt.raw_output = true; /* the network's own output (random weights: the clamp would zero most of it) */
    double *times = calloc((size_t)repeats, sizeof(double));
    double medians[1 + MAX_MASKS] = {0};
    float *first = NULL; /* the float32 volume, for the bf16 comparison */
    for (int prec = 0; prec <= nmasks; prec++) {
        const unsigned mask = prec ? masks[prec - 1] : 0;
        if (slfm_serenet_set_bf16_layers(&net, mask) != 0)
            return cli_fail("bench serenet", NULL);
        if (prec)
            printf("bfloat16 kernels on layer mask 0x%x:\n", mask);
        else
            printf("float32 kernels:\n");
        double stage[SLFM_SERENET_STAGES] = {0};
        int oh = 0, ow = 0;
        for (int k = 0; k <= repeats; k++) {
            double s[SLFM_SERENET_STAGES] = {0};
            opt.seconds = s;
            float *vol;
            const double t0 = omp_get_wtime();
            if (slfm_serenet_reconstruct(&net, views, size, size, shift, depth, &opt, NULL, &vol, &oh, &ow) != 0)
                return cli_fail("bench serenet", NULL);
            const double t = omp_get_wtime() - t0;
            if (k == 0 && prec == 0 && bf16)
                first = vol;
            else if (k == 0 && prec >= 1) {
                double emax = 0, vmax = 0, esum = 0;
                const size_t n = (size_t)depth * oh * ow;
                for (size_t i = 0; i < n; i++) {
                    const double e = fabs((double)vol[i] - first[i]);
                    emax = e > emax ? e : emax;
                    esum += e;
                    vmax = fabs(first[i]) > vmax ? fabs(first[i]) : vmax;
                }
                printf("  bf16 output against float32: max |diff| %.2e, mean %.2e of the float32 peak %.3g\n",
                       emax / (vmax > 0 ? vmax : 1), esum / (double)n / (vmax > 0 ? vmax : 1), vmax);
                free(vol);
            } else
                free(vol);
            if (k == 0)
                continue; /* warm-up: page faults, thread start */
            times[k - 1] = t;
            for (int i = 0; i < SLFM_SERENET_STAGES; i++)
                stage[i] += s[i] / repeats;
            printf("  run %d: %.4f s\n", k, t);
        }
        double *sorted = malloc(sizeof(double) * (size_t)repeats);
        memcpy(sorted, times, sizeof(double) * (size_t)repeats);
        qsort(sorted, (size_t)repeats, sizeof(double), cmp_double);
        const double median = sorted[repeats / 2];
        const double flops = 2.0 * slfm_serenet_macs_kept(&net, depth + 2 * margin, margin, depth, size, size);
        double conv_s = 0;
        for (int i = 0; i < SLFM_SERENET_CONVS; i++)
            conv_s += stage[SLFM_SERENET_STAGE_CONV1 + i];
        const double peak = no_peak ? 0 : slfm_fma_peak_gflops(isa, threads, 2.0);
        printf("output %d x %d x %d; peak RSS %.0f MB\n", depth, oh, ow, peak_rss_mb());
        printf("seconds per patch (median of %d): %.4f\n", repeats, median);
        printf("network GFLOP per patch: %.1f; achieved %.1f GFLOP/s end to end, %.1f GFLOP/s in the conv layers\n",
               flops * 1e-9, flops / median * 1e-9, flops / conv_s * 1e-9);
        if (peak > 0)
            printf("measured FP32 FMA peak (%s, %d threads): %.1f GFLOP/s; ratio end to end %.2f, conv layers %.2f\n",
                   slfm_conv_isa_name(isa), threads, peak, flops / median * 1e-9 / peak, flops / conv_s * 1e-9 / peak);
        printf("per stage (mean seconds per run, GFLOP/s):\n");
        printf("  %-28s %8.4f s\n", "depth decomposition", stage[SLFM_SERENET_STAGE_INPUT]);
        for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
            const int f = i < 4 ? 1 : i < 6 ? 2 : 4;
            const double fl = 2 * slfm_conv3d_macs(net.cin[i], net.cout[i], depth, size * f, size * f);
            char name[64];
            snprintf(name, sizeof name, "%s %d->%d @%dx", slfm_serenet_tensor_name(2 * i), net.cin[i], net.cout[i], f);
            const double t = stage[SLFM_SERENET_STAGE_CONV1 + i];
            printf("  %-28s %8.4f s %7.1f GFLOP/s %s%s\n", name, t, fl / t * 1e-9, mask >> i & 1 ? "bf16" : "fp32",
                   i == 3 || i == 5 ? " (+ x2 upsampling below)" : "");
        }
        printf("  %-28s %8.4f s\n", "x2 upsampling (2)", stage[SLFM_SERENET_STAGE_UP1] + stage[SLFM_SERENET_STAGE_UP2]);
        printf("  %-28s %8.4f s\n", "final resize", stage[SLFM_SERENET_STAGE_OUTPUT]);
        /* The stage clocks hold thread 0's own share; the rest of a run is its waits for the team at the
         * pass's barriers and the work outside the network (scaling, checks, allocation). */
        double mean = 0, staged = 0;
        for (int k = 0; k < repeats; k++)
            mean += times[k] / repeats;
        for (int i = 0; i < SLFM_SERENET_STAGES; i++)
            staged += stage[i];
        printf("  %-28s %8.4f s (mean run minus the stages: barrier waits, scaling, checks)\n", "rest", mean - staged);
        medians[prec] = median;
        free(sorted);
    }
    free(first);
    for (int m = 1; m <= nmasks; m++)
        printf("bfloat16 on layers 0x%x against float32 (same process, same input): %.4f s vs %.4f s, %.2fx\n",
               masks[m - 1], medians[m], medians[0], medians[0] / medians[m]);
    printf("load average %.2f at the end (the machine is shared: figures are noisy)\n", cli_load_average());
    free(times);
    free(views);
    free(shift);
    slfm_serenet_free(&net);
    return 0;
}

/* Each SeReNet layer's shape on a slab of depth planes: slfm's plane kernels against oneDNN's
 * convolution (its own blocked layouts; reorders excluded from its time), and their agreement. */
static int bench_conv3d(int argc, char **argv)
{
    int size = 99, slab = 8, repeats = 3, threads = 0;
    cli_option options[] = {
        {"size", 0, CLI_INT, &size, "measurement-grid side (99): layers run at 1x, 2x, 4x of it", false},
        {"slab", 0, CLI_INT, &slab, "depth planes per run (8)", false},
        {"repeats", 0, CLI_INT, &repeats, "timed runs, the median is reported (3)", false},
        {"threads", 0, CLI_INT, &threads, "threads (0: all cores)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "bench conv3d", .usage = "[--size N] [--slab D] [--repeats R] [--threads T]",
                     .options = options};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (size < 3 || size > 1024 || slab < 1 || slab > 64 || repeats < 1 || threads < 0) {
        fprintf(stderr, "slfm bench conv3d: --size 3..1024, --slab 1..64, --repeats >= 1\n");
        return 2;
    }
    if (threads > 0)
        omp_set_num_threads(threads);
    slfm_serenet net;
    if (slfm_serenet_init(&net, 49) != 0)
        return cli_fail("bench conv3d", NULL);
    slfm_serenet_init_random(&net, 3);
    printf("slfm bench conv3d: SeReNet layers on %d-plane slabs, %d threads, slfm kernels %s, oneDNN %s; load %.2f\n",
           slab, omp_get_max_threads(), slfm_conv_isa_name(slfm_conv_isa_detect()),
           slfm_dnnl_available() ? "yes" : "not built", cli_load_average());
    printf("  %-22s %10s %9s %10s %9s %10s %9s  %-20s %s\n", "layer", "slfm ms/pl", "GFLOP/s", "dnnl slab", "GFLOP/s",
           "dnnl 3->1", "GFLOP/s", "dnnl impl", "max rel diff");
    slfm_rng r;
    slfm_rng_seed(&r, 11);
    for (int i = 0; i < SLFM_SERENET_CONVS; i++) {
        const int f = i < 4 ? 1 : i < 6 ? 2 : 4, H = size * f, W = size * f, cin = net.cin[i], cout = net.cout[i];
        const float *w = net.params + net.offset[2 * i], *b = net.params + net.offset[2 * i + 1];
        const size_t hw = (size_t)H * W;
        float *in = malloc(sizeof(float) * (size_t)cin * slab * hw);
        float *o1 = malloc(sizeof(float) * (size_t)cout * slab * hw), *o2 = malloc(sizeof(float) * (size_t)cout * slab * hw);
        for (size_t k = 0; k < (size_t)cin * slab * hw; k++)
            in[k] = (float)slfm_rng_uniform(&r);
        /* slfm: padded planes of the slab, one output plane at a time as the network streams them. */
        slfm_plane_geom g;
        slfm_conv3d_layer L;
        if (slfm_plane_geom_init(&g, H, W) != 0 || slfm_conv3d_layer_init(&L, w, b, cin, cout, 0.1f, -1) != 0)
            return cli_fail("bench conv3d", NULL);
        float *pin = slfm_plane_alloc(&g, cin * slab), *pout = slfm_plane_alloc(&g, cout);
        if (!pin || !pout)
            return cli_fail("bench conv3d", NULL);
        for (int d = 0; d < slab; d++)
            for (int c = 0; c < cin; c++)
                slfm_plane_pack(&g, in + ((size_t)c * slab + d) * hw, 1, pin + ((size_t)d * cin + c) * g.cstride);
        double ts[16], td[16];
        for (int k = 0; k <= repeats && k < 16; k++) {
            const double t0 = omp_get_wtime();
            for (int d = 0; d < slab; d++) {
                const float *pv = d > 0 ? pin + (size_t)(d - 1) * cin * g.cstride : NULL;
                const float *nx = d + 1 < slab ? pin + (size_t)(d + 1) * cin * g.cstride : NULL;
                slfm_conv3d_plane(&L, &g, pv, pin + (size_t)d * cin * g.cstride, nx, pout);
                if (k == 0)
                    for (int c = 0; c < cout; c++)
                        slfm_plane_unpack(&g, pout + (size_t)c * g.cstride, 1, o1 + ((size_t)c * slab + d) * hw);
            }
            ts[k] = omp_get_wtime() - t0;
        }
        qsort(ts + 1, (size_t)(repeats < 15 ? repeats : 15), sizeof(double), cmp_double);
        const double t_ours = ts[1 + (repeats < 15 ? repeats : 15) / 2] / slab;
        const double fl = 2 * slfm_conv3d_macs(cin, cout, 1, H, W);
        double t_dnnl = -1, diff = -1;
        const char *impl = "-";
        slfm_dnnl_conv *dc = NULL;
        if (slfm_dnnl_available() && slfm_dnnl_conv_create(&dc, w, b, cin, cout, slab, H, W, 0.1f, 1) == 0) {
            impl = slfm_dnnl_conv_impl(dc);
            for (int k = 0; k <= repeats && k < 16; k++)
                if (slfm_dnnl_conv_run(dc, in, o2, &td[k]) != 0)
                    return cli_fail("bench conv3d", NULL);
            qsort(td + 1, (size_t)(repeats < 15 ? repeats : 15), sizeof(double), cmp_double);
            t_dnnl = td[1 + (repeats < 15 ? repeats : 15) / 2] / slab;
            double emax = 0, vmax = 0;
            for (size_t k = 0; k < (size_t)cout * slab * hw; k++) {
                const double e = fabs((double)o1[k] - o2[k]);
                emax = e > emax ? e : emax;
                vmax = fabs(o2[k]) > vmax ? fabs(o2[k]) : vmax;
            }
            diff = emax / (vmax > 0 ? vmax : 1);
        }
        /* oneDNN the way the streaming network would use it: three input planes -> one output plane. */
        double t_plane = -1;
        slfm_dnnl_conv *dp = NULL;
        if (slfm_dnnl_available() && slab >= 3 && slfm_dnnl_conv_create(&dp, w, b, cin, cout, 3, H, W, 0.1f, 0) == 0) {
            float *in3 = malloc(sizeof(float) * (size_t)cin * 3 * hw), *o3 = malloc(sizeof(float) * (size_t)cout * hw);
            for (int c = 0; c < cin; c++)
                memcpy(in3 + (size_t)c * 3 * hw, in + (size_t)c * slab * hw, sizeof(float) * 3 * hw);
            double tp[16];
            for (int k = 0; k <= repeats && k < 16; k++) {
                tp[k] = 0;
                for (int d = 0; d < slab; d++) {
                    double t1;
                    if (slfm_dnnl_conv_run(dp, in3, o3, &t1) != 0)
                        return cli_fail("bench conv3d", NULL);
                    tp[k] += t1;
                }
            }
            qsort(tp + 1, (size_t)(repeats < 15 ? repeats : 15), sizeof(double), cmp_double);
            t_plane = tp[1 + (repeats < 15 ? repeats : 15) / 2] / slab;
            free(in3);
            free(o3);
            slfm_dnnl_conv_free(dp);
        }
        char name[64];
        snprintf(name, sizeof name, "%d->%d @%dx (%dx%d)", cin, cout, f, H, W);
        if (t_dnnl > 0)
            printf("  %-22s %10.3f %9.1f %10.3f %9.1f %10.3f %9.1f  %-20.20s %.1e  %s\n", name, t_ours * 1e3,
                   fl / t_ours * 1e-9, t_dnnl * 1e3, fl / t_dnnl * 1e-9, t_plane * 1e3, fl / t_plane * 1e-9, impl, diff,
                   t_ours <= t_dnnl && t_ours <= t_plane ? "slfm fastest" : "oneDNN faster");
        else
            printf("  %-22s %10.3f %9.1f %10s %9s  %-24s\n", name, t_ours * 1e3, fl / t_ours * 1e-9, "-", "-", impl);
        fflush(stdout);
        slfm_dnnl_conv_free(dc);
        slfm_plane_free(pin);
        slfm_plane_free(pout);
        slfm_conv3d_layer_free(&L);
        slfm_plane_geom_free(&g);
        free(in);
        free(o1);
        free(o2);
    }
    printf("load average %.2f at the end (the machine is shared: figures are noisy)\n", cli_load_average());
    slfm_serenet_free(&net);
    return 0;
}

int cmd_bench(int argc, char **argv)
{
    if (argc < 2 || strcmp(argv[1], "--help") == 0 || strcmp(argv[1], "-h") == 0) {
        fprintf(argc < 2 ? stderr : stdout, "usage: slfm bench serenet|conv3d|trade|trained|rl [options]   (slfm bench serenet --help)\n");
        return argc < 2 ? 2 : 0;
    }
    if (strcmp(argv[1], "serenet") == 0)
        return bench_serenet(argc - 1, argv + 1);
    if (strcmp(argv[1], "conv3d") == 0)
        return bench_conv3d(argc - 1, argv + 1);
    if (strcmp(argv[1], "trade") == 0)
        return cmd_bench_trade(argc - 1, argv + 1);
    if (strcmp(argv[1], "trained") == 0)
        return cmd_bench_trained(argc - 1, argv + 1);
    if (strcmp(argv[1], "rl") == 0)
        return cmd_bench_rl(argc - 1, argv + 1);
    fprintf(stderr, "slfm bench: unknown benchmark '%s' (serenet, conv3d, trade, trained, rl)\n", argv[1]);
    return 2;
}
