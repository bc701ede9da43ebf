/* slfm noise-estimate: the camera offset and read noise (mu, sigma in ADU) for the NLL-MPG loss, from dark
 * frames (--dark) or from the corner views of a realigned light field, written into a training config
 * (`slfm train --config`): {"noise": {"mu", "sigma", "source", "method", "pixels", "kept"}, ...}; other
 * fields of an existing config are kept. */
#include "daemon/cli_util.h"
#include "daemon/commands.h"
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/json_util.h"
#include "recon/noise_estimate.h"
#include "recon/optics.h"
#include "recon/tiff_io.h"

#include <jansson.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

int cmd_noise_estimate(int argc, char **argv)
{
    const char *preset = "63x-1.4", *output = NULL;
    bool dark = false;
    cli_option options[] = {
        {"dark", 0, CLI_FLAG, &dark, "the input holds dark frames (every pixel is used)", false},
        {"preset", 'p', CLI_STRING, &preset, "optics preset giving nnum for the corner views (default 63x-1.4)", false},
        {"output", 'o', CLI_STRING, &output, "training config JSON to write or update (default: print only)", false},
        {NULL, 0, CLI_FLAG, NULL, NULL, false},
    };
    cli_spec spec = {.command = "noise-estimate",
                     .usage = "[--dark] [--preset P] FRAMES.tif|VIEWS.tif [-o train.json]",
                     .options = options, .min_positional = 1, .max_positional = 1};
    int rc = cli_parse(&spec, argc, argv);
    if (rc)
        return rc == 1 ? 0 : rc;
    const char *input = spec.positional[0];
    slfm_optics o;
    if (slfm_optics_preset(preset, &o) != 0)
        return cli_fail("noise-estimate", NULL);
    float *data;
    slfm_tiff_info info;
    if (slfm_tiff_read_f32(input, 0, &data, &info) != 0)
        return cli_fail("noise-estimate", NULL);
    float *pix = data;
    size_t n = (size_t)info.pages * info.height * info.width;
    int nviews = 0;
    char method[96];
    if (dark) {
        snprintf(method, sizeof method, "dark frames (%d)", info.pages);
    } else {
        if (info.pages != o.nnum * o.nnum) {
            slfm_fail("%s: %d pages; the corner views need a light field of all %d views (or give --dark)", input,
                      info.pages, o.nnum * o.nnum);
            free(data);
            slfm_tiff_info_free(&info);
            return cli_fail("noise-estimate", NULL);
        }
        if (slfm_corner_view_pixels(data, o.nnum, info.height, info.width, &pix, &n, &nviews) != 0) {
            free(data);
            slfm_tiff_info_free(&info);
            return cli_fail("noise-estimate", NULL);
        }
        snprintf(method, sizeof method, "corner views (%d with u^2 + v^2 > %d)", nviews, (o.nnum / 2) * (o.nnum / 2));
    }
    slfm_noise_estimate est;
    rc = slfm_estimate_noise(pix, n, &est);
    if (pix != data)
        free(pix);
    free(data);
    slfm_tiff_info_free(&info);
    if (rc != 0) {
        slfm_error_prefix("%s", input);
        return cli_fail("noise-estimate", NULL);
    }
    json_t *root = NULL;
    if (output && access(output, F_OK) == 0) {
        char *text;
        size_t len;
        if (slfm_read_file(output, (size_t)1 << 20, &text, &len) != 0)
            return cli_fail("noise-estimate", NULL);
        rc = slfm_json_parse_object(text, len, output, &root);
        free(text);
        if (rc != 0)
            return cli_fail("noise-estimate", NULL);
    }
    if (!root)
        root = json_object();
    json_t *noise = json_object();
    json_object_set_new(noise, "mu", json_real(est.mu));
    json_object_set_new(noise, "sigma", json_real(est.sigma));
    json_object_set_new(noise, "source", json_string(input));
    json_object_set_new(noise, "method", json_string(method));
    json_object_set_new(noise, "pixels", json_integer((json_int_t)est.pixels));
    json_object_set_new(noise, "kept", json_integer((json_int_t)est.kept));
    json_object_set_new(root, "noise", noise);
    char *s = json_dumps(root, JSON_INDENT(2) | JSON_SORT_KEYS | JSON_REAL_PRECISION(8));
    json_decref(root);
    if (!s) {
        slfm_fail("cannot serialise the config");
        return cli_fail("noise-estimate", NULL);
    }
    printf("%s\n", s);
    if (output) {
        const size_t len = strlen(s);
        s[len] = '\0';
        char *withnl = malloc(len + 2);
        memcpy(withnl, s, len);
        withnl[len] = '\n';
        rc = slfm_write_file_atomic(output, withnl, len + 1);
        free(withnl);
        if (rc != 0) {
            free(s);
            return cli_fail("noise-estimate", NULL);
        }
        fprintf(stderr, "slfm noise-estimate: mu %.4g ADU, sigma %.4g ADU from %s -> %s\n", est.mu, est.sigma, method,
                output);
    }
    free(s);
    return 0;
}
