/* Reading views.tif for slfm recon and slfm predao (see views_input.h). */
#include "daemon/views_input.h"

#include "recon/array_util.h"
#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/tiff_io.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>
#include <tiffio.h>

void views_input_free(views_input *v)
{
    free(v->views);
    free(v->all);
    json_decref(v->meta);
    memset(v, 0, sizeof *v);
}

static double number_at(const json_t *root, const char *const *path, bool *found)
{
    const json_t *j = root;
    for (int i = 0; path[i] && j; i++)
        j = json_object_get(j, path[i]);
    *found = j && json_is_number(j);
    return *found ? json_number_value(j) : 0;
}

int views_input_read(const char *path, const slfm_psf *psf, views_input *out)
{
    memset(out, 0, sizeof *out);
    slfm_tiff_info info;
    float *data = NULL;
    if (slfm_tiff_read_f32(path, 0, &data, &info) != 0)
        return slfm_error_prefix("%s", path);
    const int nnum = psf->optics.nnum;
    out->pages = info.pages;
    out->height = info.height;
    out->width = info.width;
    out->integer_pixels = info.sample_format != SAMPLEFORMAT_IEEEFP && info.bits_per_sample <= 16;
    if (info.description && info.description[0] == '{')
        out->meta = json_loads(info.description, 0, NULL);
    slfm_tiff_info_free(&info);
    if (out->pages == nnum * nnum)
        out->all_views = true;
    else if (out->pages != psf->nviews) {
        free(data);
        json_decref(out->meta);
        out->meta = NULL;
        return slfm_fail("%s: %d pages: expected all %d views (nnum %d) or the psf's %d selected views", path,
                         out->pages, nnum * nnum, nnum, psf->nviews);
    }
    const size_t plane = (size_t)out->height * out->width;
    out->all = data;
    out->views = malloc(sizeof(float) * plane * (size_t)psf->nviews);
    if (!out->views) {
        views_input_free(out);
        return slfm_fail("%s: out of memory", path);
    }
    for (int a = 0; a < psf->nviews; a++) {
        const int page = out->all_views ? psf->views[a].index : a;
        memcpy(out->views + (size_t)a * plane, data + (size_t)page * plane, sizeof(float) * plane);
    }
    /* Camera levels. */
    bool f1 = false, f2 = false, f3 = false;
    static const char *const offset_path[] = {"simulation", "measurement", "noise", "read_offset_adu", NULL};
    static const char *const gain_path[] = {"simulation", "measurement", "noise", "gain_adu_per_e", NULL};
    static const char *const bg_path[] = {"simulation", "measurement", "background_photons", NULL};
    const double offset = number_at(out->meta, offset_path, &f1);
    const double gain = number_at(out->meta, gain_path, &f2);
    const double bg = number_at(out->meta, bg_path, &f3);
    if (f1) {
        out->background = offset + (f3 ? bg * (f2 ? gain : 1) : 0);
        out->background_source = "metadata";
    } else {
        /* the 1 % quantile of the finite samples of the selected views */
        const size_t n = plane * (size_t)psf->nviews;
        float *tmp = malloc(sizeof(float) * n);
        size_t m = 0;
        if (tmp)
            for (size_t i = 0; i < n; i++)
                if (isfinite(out->views[i]))
                    tmp[m++] = out->views[i];
        float q = 0;
        if (tmp && m > 0 && slfm_quantile(tmp, m, 0.01, &q) != 0)
            q = 0;
        free(tmp);
        out->background = q > 0 ? q : 0;
        out->background_source = "1% quantile";
    }
    const json_t *model = json_object_get(json_object_get(json_object_get(json_object_get(out->meta, "simulation"),
                                                                          "measurement"), "noise"), "model");
    const bool camera16 = json_is_string(model) && strstr(json_string_value(model), "65535");
    out->saturation = out->integer_pixels || camera16 ? 65535 : 0;
    return 0;
}

int views_input_level(const char *text, const char *option, double auto_value, double *value)
{
    if (!text || strcmp(text, "auto") == 0) {
        *value = auto_value;
        return 0;
    }
    if (strcmp(text, "none") == 0) {
        *value = 0;
        return 0;
    }
    char *end;
    const double v = strtod(text, &end);
    if (end == text || *end || !isfinite(v) || v < 0)
        return slfm_fail("--%s '%s': expected auto, none or a non-negative number", option, text);
    *value = v;
    return 0;
}
