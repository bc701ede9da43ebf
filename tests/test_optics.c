/* Optical configuration: presets, derived grids, JSON round trip, field-level validation errors. */
#include "recon/error.h"
#include "recon/optics.h"
#include "tests/check.h"

#include <string.h>

static void expect_error(const char *json, const char *fragment)
{
    slfm_optics o;
    slfm_optics_preset("63x-1.4", &o);
    slfm_optics before = o;
    int rc = slfm_optics_apply_json(&o, json, strlen(json), "cfg.json");
    CHECK_MSG(rc != 0, "accepted %s", json);
    CHECK_MSG(strstr(slfm_error(), fragment) != NULL, "error '%s' lacks '%s'", slfm_error(), fragment);
    CHECK_MSG(strstr(slfm_error(), "cfg.json") != NULL, "error '%s' lacks the source name", slfm_error());
    CHECK(memcmp(&o, &before, sizeof o) == 0);
}

int main(void)
{
    slfm_optics o;
    for (const char *const *p = slfm_optics_preset_names; *p; p++) {
        CHECK(slfm_optics_preset(*p, &o) == 0);
        CHECK_MSG(slfm_optics_validate(&o) == 0, "%s: %s", *p, slfm_error());
    }
    CHECK(slfm_optics_preset("63x-1.4", &o) == 0);
    CHECK_INT(slfm_optics_num_depths(&o), 101);
    CHECK_CLOSE(slfm_optics_depth_um(&o, 100), 10.0, 1e-9);
    CHECK_CLOSE(slfm_optics_volume_pixel_um(&o), 100.0 / 13 / 63, 1e-12);
    CHECK_CLOSE(slfm_optics_measure_pixel_um(&o), 100.0 / 13 / 63 * 13 / 3, 1e-12);
    CHECK_INT(slfm_optics_volume_size(&o, 99), 429);
    CHECK(slfm_optics_preset("100x", &o) != 0);
    CHECK(strstr(slfm_error(), "63x-1.4") != NULL);

    /* JSON round trip. */
    slfm_optics_preset("25x-1.05", &o);
    char *json = slfm_optics_to_json(&o);
    CHECK(json != NULL);
    slfm_optics back;
    slfm_optics_preset("test", &back);
    CHECK(slfm_optics_apply_json(&back, json, strlen(json), "roundtrip") == 0);
    CHECK(slfm_optics_equal(&o, &back));
    CHECK(strcmp(back.preset, "25x-1.05") == 0);
    free(json);

    /* Overrides: a customised preset loses its name; a preset field resets first. */
    slfm_optics_preset("63x-1.4", &o);
    const char *over = "{\"z_min_um\": -5, \"z_max_um\": 5}";
    CHECK(slfm_optics_apply_json(&o, over, strlen(over), "over") == 0);
    CHECK_INT(slfm_optics_num_depths(&o), 51);
    CHECK(o.preset[0] == '\0');
    const char *pre = "{\"preset\": \"20x-0.5\"}";
    CHECK(slfm_optics_apply_json(&o, pre, strlen(pre), "pre") == 0);
    CHECK(strcmp(o.preset, "20x-0.5") == 0);
    CHECK_CLOSE(o.na, 0.5, 0);

    /* Custom optics round-trip too: their JSON says "preset": "". */
    slfm_optics_preset("63x-1.4", &o);
    o.na = 1.3;
    o.preset[0] = '\0';
    json = slfm_optics_to_json(&o);
    slfm_optics_preset("test", &back);
    CHECK_MSG(slfm_optics_apply_json(&back, json, strlen(json), "custom") == 0, "%s", slfm_error());
    CHECK(slfm_optics_equal(&o, &back));
    CHECK(back.preset[0] == '\0');
    free(json);

    expect_error("{\"na\": 1.6}", "na");
    expect_error("{\"na\": 1.6}", "below");
    expect_error("{\"nnum\": 12}", "nnum");
    expect_error("{\"z_step_um\": 0}", "z_step_um");
    expect_error("{\"z_step_um\": -0.1}", "z_step_um");
    expect_error("{\"z_min_um\": 3, \"z_max_um\": 1}", "z_min_um");
    expect_error("{\"oversampling\": 2}", "oversampling");
    expect_error("{\"lenslet\": \"hexagonal\"}", "lenslet");
    expect_error("{\"na\": \"big\"}", "expected a number");
    expect_error("{\"nnum\": 13.5}", "integer");
    expect_error("{\"colour\": 1}", "unknown field 'colour'");
    expect_error("{\"view_radius\": 40}", "view_radius");
    expect_error("{\"scan\": 0}", "scan");
    expect_error("{\"preset\": \"nope\"}", "preset");
    expect_error("{\"na\": 1.4", "invalid JSON");
    expect_error("[1,2]", "object");
    expect_error("{\"na\": 1.0, \"na\": 1.2}", "invalid JSON");
    return check_exit();
}
