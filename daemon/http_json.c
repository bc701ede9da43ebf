#include "daemon/http_json.h"

#include <errno.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* One pass over the text: nesting depth and the number of values, ignoring brackets inside strings. */
static int prescan(const char *s, size_t len, slfmd_api_error *err)
{
    int depth = 0;
    size_t values = 0, line = 1, col = 0;
    bool in_string = false, escaped = false;
    for (size_t i = 0; i < len; i++) {
        char c = s[i];
        col++;
        if (c == '\n') {
            line++;
            col = 0;
        }
        if (in_string) {
            if (escaped)
                escaped = false;
            else if (c == '\\')
                escaped = true;
            else if (c == '"')
                in_string = false;
            continue;
        }
        switch (c) {
        case '"':
            in_string = true;
            values++;
            break;
        case '{':
        case '[':
            if (++depth > HTTP_JSON_MAX_DEPTH)
                return slfmd_api_fail(err, SLFMD_ERR_INVALID, "json_too_deep", "",
                                      "JSON nested deeper than %d levels at line %zu, column %zu",
                                      HTTP_JSON_MAX_DEPTH, line, col);
            values++;
            break;
        case '}':
        case ']':
            depth--;
            break;
        case ',':
            values++;
            break;
        default:
            break;
        }
        if (values > HTTP_JSON_MAX_VALUES)
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "json_too_large", "",
                                  "JSON holds more than %d values", HTTP_JSON_MAX_VALUES);
    }
    return 0;
}

int http_json_parse_body(const char *body, size_t len, size_t max_bytes, bool empty_ok, json_t **out,
                         slfmd_api_error *err)
{
    *out = NULL;
    if (len > max_bytes)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "json_too_large", "",
                              "JSON body of %zu bytes exceeds the limit of %zu", len, max_bytes);
    size_t i = 0;
    while (i < len && (body[i] == ' ' || body[i] == '\t' || body[i] == '\r' || body[i] == '\n'))
        i++;
    if (i == len) {
        if (!empty_ok)
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "malformed_json", "", "the body is empty");
        *out = json_object();
        return *out ? 0 : slfmd_api_fail(err, SLFMD_ERR_INTERNAL, "out_of_memory", "", "out of memory");
    }
    if (prescan(body, len, err) < 0)
        return -1;
    json_error_t jerr;
    json_t *root = json_loadb(body, len, JSON_REJECT_DUPLICATES, &jerr);
    if (!root)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "malformed_json", "",
                              "malformed JSON at line %d, column %d: %s", jerr.line, jerr.column, jerr.text);
    if (!json_is_object(root)) {
        json_decref(root);
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "expected_object", "", "the body must be a JSON object");
    }
    *out = root;
    return 0;
}

static int check_known(const json_t *obj, const char *const *known, slfmd_api_error *err)
{
    const char *key;
    json_t *value;
    json_object_foreach((json_t *)obj, key, value) {
        bool ok = false;
        for (const char *const *k = known; *k; k++)
            if (strcmp(*k, key) == 0)
                ok = true;
        if (!ok)
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "unknown_field", key, "unknown field '%.100s'", key);
    }
    return 0;
}

int http_parse_acquisition(const json_t *obj, slfmd_acquisition_request *out, slfmd_api_error *err)
{
    static const char *const known[] = {"mode", "rl_iterations", "frames", "duration_s", "record", NULL};
    memset(out, 0, sizeof *out);
    out->mode = SLFMD_MODE_SERENET;
    if (check_known(obj, known, err) < 0)
        return -1;
    json_t *v;
    if ((v = json_object_get(obj, "mode"))) {
        if (!json_is_string(v) || slfmd_mode_parse(json_string_value(v), &out->mode) < 0)
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "mode",
                                  "field 'mode' must be one of serenet, rl, both, auto");
    }
    if ((v = json_object_get(obj, "rl_iterations"))) {
        if (!json_is_integer(v) || json_integer_value(v) < 1 || json_integer_value(v) > 1000)
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "rl_iterations",
                                  "field 'rl_iterations' must be an integer from 1 to 1000");
        out->rl_iterations = (int)json_integer_value(v);
    }
    if ((v = json_object_get(obj, "frames"))) {
        if (!json_is_integer(v) || json_integer_value(v) < 1)
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "frames",
                                  "field 'frames' must be a positive integer");
        out->frames = (uint64_t)json_integer_value(v);
    }
    if ((v = json_object_get(obj, "duration_s"))) {
        double d = json_is_number(v) ? json_number_value(v) : NAN;
        if (!(d > 0 && d <= 1e7))
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "duration_s",
                                  "field 'duration_s' must be a number in (0, 1e7] seconds");
        out->duration_s = d;
    }
    if (out->frames && out->duration_s > 0)
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "duration_s",
                              "give 'frames' or 'duration_s', not both");
    if ((v = json_object_get(obj, "record"))) {
        if (!json_is_boolean(v))
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_field", "record",
                                  "field 'record' must be true or false");
        out->record = json_is_true(v);
    }
    return 0;
}

int http_parse_stop(const json_t *obj, slfmd_api_error *err)
{
    static const char *const known[] = {NULL};
    return check_known(obj, known, err);
}

bool http_parse_u64(const char *s, uint64_t *out)
{
    if (!s || !*s || s[0] == '-' || s[0] == '+' || s[0] == ' ')
        return false;
    for (const char *p = s; *p; p++)
        if (*p < '0' || *p > '9')
            return false;
    errno = 0;
    char *end;
    unsigned long long v = strtoull(s, &end, 10);
    if (errno || *end)
        return false;
    *out = v;
    return true;
}

bool http_parse_int(const char *s, long lo, long hi, long *out)
{
    if (!s || !*s || s[0] == ' ')
        return false;
    errno = 0;
    char *end;
    long v = strtol(s, &end, 10);
    if (errno || *end || v < lo || v > hi)
        return false;
    *out = v;
    return true;
}

bool http_parse_double(const char *s, double lo, double hi, double *out)
{
    if (!s || !*s || s[0] == ' ')
        return false;
    errno = 0;
    char *end;
    double v = strtod(s, &end);
    if (errno || *end || !isfinite(v) || v < lo || v > hi)
        return false;
    *out = v;
    return true;
}

int http_parse_reconstruct_params(const char *mode, const char *rl_iterations, const char *kind,
                                  slfmd_reconstruct_request *out, slfmd_stack_kind *kind_out,
                                  slfmd_api_error *err)
{
    memset(out, 0, sizeof *out);
    out->mode = SLFMD_MODE_SERENET;
    *kind_out = SLFMD_STACK_AUTO;
    if (mode && (slfmd_mode_parse(mode, &out->mode) < 0 || out->mode == SLFMD_MODE_AUTO))
        return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_parameter", "mode",
                              "parameter 'mode' must be serenet, rl or both");
    long it;
    if (rl_iterations) {
        if (!http_parse_int(rl_iterations, 1, 1000, &it))
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_parameter", "rl_iterations",
                                  "parameter 'rl_iterations' must be an integer from 1 to 1000");
        out->rl_iterations = (int)it;
    }
    if (kind) {
        if (strcmp(kind, "auto") == 0)
            *kind_out = SLFMD_STACK_AUTO;
        else if (strcmp(kind, "views") == 0)
            *kind_out = SLFMD_STACK_VIEWS;
        else if (strcmp(kind, "frames") == 0)
            *kind_out = SLFMD_STACK_FRAMES;
        else
            return slfmd_api_fail(err, SLFMD_ERR_INVALID, "invalid_parameter", "kind",
                                  "parameter 'kind' must be auto, views or frames");
    }
    return 0;
}
