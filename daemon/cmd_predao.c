/* slfm predao: one-shot digital adaptive optics on a light field (recon/predao.h): per-view global shifts
 * against the centre view, defocus removed, views resampled. Writes the corrected views in the input's
 * layout (views outside the psf's selection pass unchanged) with the input's metadata plus "predao",
 * and optionally the shifts as JSON. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "daemon/views_input.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/predao.h"
#include "recon/psf.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int cmd_predao(int argc, char **argv)
{
    const char *psf_path = NULL, *out = NULL, *shifts_path = NULL, *peak = "fourier", *shift_ref = "centre";
    int max_shift = 0, threads = 0, passes = 0, refocus = 0;
    double max_correction = 0, min_conf = -1, whitening = 0;
    bool keep_defocus = false;
    cli_option options[] = {
        {"psf", 0, CLI_STRING, &psf_path, "psf.tif: gives the views (u, v) and the optics (required)", false},
        {"output", 'o', CLI_STRING, &out, "corrected views (TIFF, the input's layout)", false},
        {"shifts", 0, CLI_STRING, &shifts_path, "write the estimated shifts as JSON", false},
        {"max-shift", 0, CLI_INT, &max_shift, "search range in samples (default: view side / 8)", false},
        {"max-correction", 0, CLI_DOUBLE, &max_correction, "bound on the applied shift, samples", false},
        {"min-confidence", 0, CLI_DOUBLE, &min_conf, "views below this correlation are not corrected (0.1)", false},
        {"peak", 0, CLI_STRING, &peak, "sub-pixel peak: fourier (default), parabolic or integer", false},
        {"passes", 0, CLI_INT, &passes, "correlations per view (default 2)", false},
        {"keep-defocus", 0, CLI_FLAG, &keep_defocus, "do not remove the defocus component", false},
        {"shift-reference", 0, CLI_STRING, &shift_ref, "keep the centre view (centre, default) or the mean in place",
         false},
        {"whitening", 0, CLI_DOUBLE, &whitening, "spectral whitening of the correlation, 0 (default) .. 1", false},
        {"refocus", 0, CLI_INT, &refocus,
         "thick samples: compare each view with the light field refocused over N parallax planes of the PSF's depths "
         "(0: the centre view, default)", false},
        {"threads", 0, CLI_INT, &threads, "threads (default: all)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "predao", .usage = "--psf psf.tif views.tif -o corrected.tif [--shifts s.json]",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    if (!psf_path || !out) {
        fprintf(stderr, "slfm predao: %s\nusage: slfm predao %s\n", !psf_path ? "--psf is required" : "-o is required",
                spec.usage);
        return 2;
    }
    slfm_predao_options po;
    slfm_predao_options_default(&po);
    po.max_shift = max_shift;
    po.max_correction = max_correction;
    po.keep_defocus = keep_defocus;
    po.threads = threads;
    po.passes = passes;
    po.whitening = whitening;
    if (strcmp(shift_ref, "centre") != 0 && strcmp(shift_ref, "center") != 0 && strcmp(shift_ref, "mean") != 0) {
        fprintf(stderr, "slfm predao: --shift-reference '%s': expected centre or mean\n", shift_ref);
        return 2;
    }
    po.mean_reference = strcmp(shift_ref, "mean") == 0;
    if (min_conf >= 0)
        po.min_confidence = min_conf;
    if (strcmp(peak, "fourier") == 0)
        po.peak = SLFM_PEAK_FOURIER;
    else if (strcmp(peak, "parabolic") == 0)
        po.peak = SLFM_PEAK_PARABOLIC;
    else if (strcmp(peak, "integer") == 0)
        po.peak = SLFM_PEAK_INTEGER;
    else {
        fprintf(stderr, "slfm predao: --peak '%s': expected fourier, parabolic or integer\n", peak);
        return 2;
    }
    const char *in_path = spec.positional[0];
    slfm_psf *psf = NULL;
    views_input in = {0};
    slfm_predao *pd = NULL;
    json_t *shifts = NULL;
    char *desc = NULL;
    rc = 1;
    if (slfm_psf_load(psf_path, &psf) != 0 || views_input_read(in_path, psf, &in) != 0)
        goto done;
    po.refocus_planes = refocus;
    if (refocus && slfm_predao_parallax_range(psf, &po.parallax_min, &po.parallax_max) != 0) {
        slfm_error_prefix("%s", psf_path);
        goto done;
    }
    if (slfm_predao_create(psf->views, psf->nviews, in.height, in.width, &po, &pd) != 0 ||
        slfm_predao_run(pd, in.views, in.views) != 0) {
        slfm_error_prefix("%s", in_path);
        goto done;
    }
    const size_t plane = (size_t)in.height * in.width;
    for (int a = 0; a < psf->nviews; a++) {
        const int page = in.all_views ? psf->views[a].index : a;
        memcpy(in.all + (size_t)page * plane, in.views + (size_t)a * plane, sizeof(float) * plane);
    }
    shifts = slfm_predao_shifts_json(pd, (double)psf->optics.nnum / psf->optics.scan);
    if (!shifts) {
        slfm_fail("out of memory");
        goto done;
    }
    json_object_set_new(shifts, "input", json_string(in_path));
    json_object_set_new(shifts, "psf", json_string(psf_path));
    json_t *meta = in.meta ? json_deep_copy(in.meta) : json_object();
    json_object_set_new(meta, "predao", json_incref(shifts));
    desc = slfm_json_dump(meta);
    json_decref(meta);
    const slfm_tiff_write_options wo = {.type = SLFM_PIXEL_F32, .description = desc};
    if (!desc || slfm_tiff_write(out, in.all, in.pages, in.height, in.width, &wo) != 0) {
        slfm_error_prefix("%s", out);
        goto done;
    }
    if (shifts_path) {
        char *text = json_dumps(shifts, JSON_INDENT(1) | JSON_REAL_PRECISION(6));
        const int w = text ? slfm_write_file_atomic(shifts_path, text, strlen(text)) : slfm_fail("out of memory");
        free(text);
        if (w != 0) {
            slfm_error_prefix("%s", shifts_path);
            goto done;
        }
    }
    fprintf(stderr, "slfm predao: %d views corrected, defocus %.4f samples per unit u; %s\n", psf->nviews,
            slfm_predao_defocus(pd), out);
    rc = 0;
done:
    if (rc)
        cli_fail("predao", NULL);
    free(desc);
    json_decref(shifts);
    slfm_predao_free(pd);
    views_input_free(&in);
    slfm_psf_free(psf);
    return rc;
}
