#include "recon/optics.h"

#include "recon/error.h"
#include "recon/json_util.h"
#include "recon/fileio.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

const char *const slfm_optics_preset_names[] = {"63x-1.4", "20x-0.5", "25x-1.05", "test", NULL};

static const slfm_optics presets[] = {
    /* The seed's rig: 63x/1.4 oil, 13x13 angles, 3x3 scan, 101 planes over 20 µm, 49 views. */
    {.preset = "63x-1.4", .na = 1.4, .n = 1.515, .wavelength_um = 0.525, .magnification = 63,
     .mla_pitch_um = 100, .mla_focal_um = 2100, .nnum = 13, .scan = 3,
     .z_min_um = -10, .z_max_um = 10, .z_step_um = 0.2, .view_radius = 4, .oversampling = 3,
     .lenslet = SLFM_LENSLET_SQUARE},
    /* 20x/0.5 air: image-side NA 0.025 matches the MLA's 97.5/(2*1950). */
    {.preset = "20x-0.5", .na = 0.5, .n = 1.0, .wavelength_um = 0.525, .magnification = 20,
     .mla_pitch_um = 97.5, .mla_focal_um = 1950, .nnum = 13, .scan = 3,
     .z_min_um = -25, .z_max_um = 25, .z_step_um = 1.0, .view_radius = 4, .oversampling = 3,
     .lenslet = SLFM_LENSLET_SQUARE},
    /* 25x/1.05 water. */
    {.preset = "25x-1.05", .na = 1.05, .n = 1.333, .wavelength_um = 0.525, .magnification = 25,
     .mla_pitch_um = 136.5, .mla_focal_um = 2800, .nnum = 13, .scan = 3,
     .z_min_um = -15, .z_max_um = 15, .z_step_um = 0.5, .view_radius = 4, .oversampling = 3,
     .lenslet = SLFM_LENSLET_SQUARE},
    /* Small and fast for unit tests: the 63x-1.4 optics over a thin slab (9 planes, 49 views). */
    {.preset = "test", .na = 1.4, .n = 1.515, .wavelength_um = 0.525, .magnification = 63,
     .mla_pitch_um = 100, .mla_focal_um = 2100, .nnum = 13, .scan = 3,
     .z_min_um = -2, .z_max_um = 2, .z_step_um = 0.5, .view_radius = 4, .oversampling = 3,
     .lenslet = SLFM_LENSLET_SQUARE},
};

int slfm_optics_preset(const char *name, slfm_optics *out)
{
    for (size_t i = 0; i < sizeof presets / sizeof presets[0]; i++)
        if (strcmp(presets[i].preset, name) == 0) {
            *out = presets[i];
            return 0;
        }
    char known[256] = "";
    for (const char *const *p = slfm_optics_preset_names; *p; p++) {
        strncat(known, *p, sizeof known - strlen(known) - 1);
        if (p[1])
            strncat(known, ", ", sizeof known - strlen(known) - 1);
    }
    return slfm_fail("unknown optics preset '%s' (known: %s)", name, known);
}

int slfm_optics_num_depths(const slfm_optics *o)
{
    /* Tolerate rounding: -10..10 step 0.2 is 101 planes, not 100. */
    double span = (o->z_max_um - o->z_min_um) / o->z_step_um;
    return (int)floor(span + 1e-6) + 1;
}

double slfm_optics_depth_um(const slfm_optics *o, int d) { return o->z_min_um + d * o->z_step_um; }

double slfm_optics_volume_pixel_um(const slfm_optics *o)
{
    return o->mla_pitch_um / (o->nnum * o->magnification);
}

double slfm_optics_measure_pixel_um(const slfm_optics *o)
{
    return slfm_optics_volume_pixel_um(o) * o->nnum / o->scan;
}

int slfm_optics_volume_size(const slfm_optics *o, int measure_size)
{
    return (int)lround((double)measure_size * o->nnum / o->scan);
}

int slfm_optics_validate(const slfm_optics *o)
{
#define REQUIRE(cond, ...)                                                                              \
    do {                                                                                                \
        if (!(cond))                                                                                    \
            return slfm_fail(__VA_ARGS__);                                                              \
    } while (0)
    REQUIRE(isfinite(o->n) && o->n >= 1.0 && o->n <= 4.0, "optics: n %g must be in [1, 4]", o->n);
    REQUIRE(isfinite(o->na) && o->na > 0, "optics: na %g must be positive", o->na);
    REQUIRE(o->na < o->n, "optics: na %g must be below the immersion index n %g", o->na, o->n);
    REQUIRE(isfinite(o->wavelength_um) && o->wavelength_um >= 0.2 && o->wavelength_um <= 2.0,
            "optics: wavelength_um %g must be in [0.2, 2] (micrometres)", o->wavelength_um);
    REQUIRE(isfinite(o->magnification) && o->magnification >= 1 && o->magnification <= 1000,
            "optics: magnification %g must be in [1, 1000]", o->magnification);
    REQUIRE(isfinite(o->mla_pitch_um) && o->mla_pitch_um > 0 && o->mla_pitch_um <= 10000,
            "optics: mla_pitch_um %g must be in (0, 10000]", o->mla_pitch_um);
    REQUIRE(isfinite(o->mla_focal_um) && o->mla_focal_um > 0 && o->mla_focal_um <= 1e6,
            "optics: mla_focal_um %g must be in (0, 1e6]", o->mla_focal_um);
    REQUIRE(o->nnum >= 1 && o->nnum <= 63 && o->nnum % 2 == 1,
            "optics: nnum %d must be odd and in [1, 63]", o->nnum);
    REQUIRE(o->scan >= 1 && o->scan <= o->nnum && o->scan <= 15,
            "optics: scan %d must be in [1, min(nnum, 15)]", o->scan);
    REQUIRE(isfinite(o->z_step_um) && o->z_step_um > 0, "optics: z_step_um %g must be positive",
            o->z_step_um);
    REQUIRE(isfinite(o->z_min_um) && isfinite(o->z_max_um) && o->z_min_um <= o->z_max_um,
            "optics: z_min_um %g must not exceed z_max_um %g", o->z_min_um, o->z_max_um);
    REQUIRE(fabs(o->z_min_um) <= 1000 && fabs(o->z_max_um) <= 1000,
            "optics: z range [%g, %g] must lie within +-1000 um", o->z_min_um, o->z_max_um);
    REQUIRE((o->z_max_um - o->z_min_um) / o->z_step_um <= 4096,
            "optics: z range [%g, %g] with step %g gives more than 4097 planes", o->z_min_um,
            o->z_max_um, o->z_step_um);
    REQUIRE(isfinite(o->view_radius) && o->view_radius >= 0,
            "optics: view_radius %g must be >= 0", o->view_radius);
    REQUIRE(o->view_radius <= (o->nnum / 2) * M_SQRT2 + 1e-9,
            "optics: view_radius %g exceeds the corner of a %dx%d lenslet (%.3f)", o->view_radius,
            o->nnum, o->nnum, (o->nnum / 2) * M_SQRT2);
    REQUIRE(o->oversampling >= 1 && o->oversampling <= 15 && o->oversampling % 2 == 1,
            "optics: oversampling %d must be odd and in [1, 15]", o->oversampling);
    REQUIRE(o->lenslet == SLFM_LENSLET_SQUARE || o->lenslet == SLFM_LENSLET_CIRCULAR,
            "optics: lenslet shape %d must be square or circular", (int)o->lenslet);
#undef REQUIRE
    return 0;
}

static const char *const optics_fields[] = {
    "preset", "na", "n", "wavelength_um", "magnification", "mla_pitch_um", "mla_focal_um", "nnum",
    "scan", "z_min_um", "z_max_um", "z_step_um", "view_radius", "oversampling", "lenslet", NULL,
};

int slfm_optics_apply_json(slfm_optics *o, const char *json_text, size_t len, const char *source)
{
    json_t *root;
    if (slfm_json_parse_object(json_text, len, source, &root) != 0)
        return -1;
    slfm_optics t = *o;
    int rc = -1;
    const char *s = NULL;
    long long iv;
    bool customised = false;
    if (slfm_json_reject_unknown(root, optics_fields, source) != 0)
        goto out;
    switch (slfm_json_string(root, "preset", false, source, &s)) {
    case -1: goto out;
    case 1:
        /* "" marks custom optics (what slfm_optics_to_json writes for them): nothing to reset. */
        if (s[0] == '\0') {
            t.preset[0] = '\0';
            break;
        }
        if (slfm_optics_preset(s, &t) != 0) {
            slfm_error_prefix("%s: field 'preset'", source);
            goto out;
        }
        break;
    default: break;
    }
#define NUMBER(key, field)                                                                              \
    do {                                                                                                \
        int r_ = slfm_json_number(root, key, false, source, &t.field);                                  \
        if (r_ < 0)                                                                                     \
            goto out;                                                                                   \
        customised |= r_ == 1;                                                                          \
    } while (0)
#define INTEGER(key, field)                                                                             \
    do {                                                                                                \
        int r_ = slfm_json_int(root, key, false, source, &iv);                                          \
        if (r_ < 0)                                                                                     \
            goto out;                                                                                   \
        if (r_ == 1) {                                                                                  \
            if (iv < -1000000 || iv > 1000000) {                                                        \
                slfm_fail("%s: field '%s': %lld out of range", source, key, iv);                        \
                goto out;                                                                               \
            }                                                                                           \
            t.field = (int)iv;                                                                          \
            customised = true;                                                                          \
        }                                                                                               \
    } while (0)
    NUMBER("na", na);
    NUMBER("n", n);
    NUMBER("wavelength_um", wavelength_um);
    NUMBER("magnification", magnification);
    NUMBER("mla_pitch_um", mla_pitch_um);
    NUMBER("mla_focal_um", mla_focal_um);
    INTEGER("nnum", nnum);
    INTEGER("scan", scan);
    NUMBER("z_min_um", z_min_um);
    NUMBER("z_max_um", z_max_um);
    NUMBER("z_step_um", z_step_um);
    NUMBER("view_radius", view_radius);
    INTEGER("oversampling", oversampling);
#undef NUMBER
#undef INTEGER
    switch (slfm_json_string(root, "lenslet", false, source, &s)) {
    case -1: goto out;
    case 1:
        if (strcmp(s, "square") == 0)
            t.lenslet = SLFM_LENSLET_SQUARE;
        else if (strcmp(s, "circular") == 0)
            t.lenslet = SLFM_LENSLET_CIRCULAR;
        else {
            slfm_fail("%s: field 'lenslet': '%s' is neither \"square\" nor \"circular\"", source, s);
            goto out;
        }
        customised = true;
        break;
    default: break;
    }
    if (slfm_optics_validate(&t) != 0) {
        slfm_error_prefix("%s", source);
        goto out;
    }
    /* A preset with changed fields is no longer that preset; keep its name only if it is intact. */
    if (customised) {
        slfm_optics p;
        if (t.preset[0] == '\0' || slfm_optics_preset(t.preset, &p) != 0 || !slfm_optics_equal(&p, &t))
            t.preset[0] = '\0';
        slfm_error_clear();
    }
    *o = t;
    rc = 0;
out:
    json_decref(root);
    return rc;
}

int slfm_optics_load(const char *path, slfm_optics *o)
{
    char *text;
    size_t len;
    if (slfm_read_file(path, 1 << 20, &text, &len) != 0)
        return -1;
    int rc = slfm_optics_apply_json(o, text, len, path);
    free(text);
    return rc;
}

char *slfm_optics_to_json(const slfm_optics *o)
{
    json_t *j = json_pack("{s:s, s:f, s:f, s:f, s:f, s:f, s:f, s:i, s:i, s:f, s:f, s:f, s:f, s:i, s:s}",
                          "preset", o->preset, "na", o->na, "n", o->n, "wavelength_um", o->wavelength_um,
                          "magnification", o->magnification, "mla_pitch_um", o->mla_pitch_um,
                          "mla_focal_um", o->mla_focal_um, "nnum", o->nnum, "scan", o->scan,
                          "z_min_um", o->z_min_um, "z_max_um", o->z_max_um, "z_step_um", o->z_step_um,
                          "view_radius", o->view_radius, "oversampling", o->oversampling, "lenslet",
                          o->lenslet == SLFM_LENSLET_CIRCULAR ? "circular" : "square");
    if (!j) {
        slfm_fail("optics: JSON serialisation failed");
        return NULL;
    }
    char *s = slfm_json_dump(j);
    json_decref(j);
    return s;
}

bool slfm_optics_equal(const slfm_optics *a, const slfm_optics *b)
{
    return a->na == b->na && a->n == b->n && a->wavelength_um == b->wavelength_um &&
           a->magnification == b->magnification && a->mla_pitch_um == b->mla_pitch_um &&
           a->mla_focal_um == b->mla_focal_um && a->nnum == b->nnum && a->scan == b->scan &&
           a->z_min_um == b->z_min_um && a->z_max_um == b->z_max_um && a->z_step_um == b->z_step_um &&
           a->view_radius == b->view_radius && a->oversampling == b->oversampling &&
           a->lenslet == b->lenslet;
}
