#include "recon/json_util.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

static const char *type_name(const json_t *v)
{
    switch (json_typeof(v)) {
    case JSON_OBJECT: return "object";
    case JSON_ARRAY: return "array";
    case JSON_STRING: return "string";
    case JSON_INTEGER: return "integer";
    case JSON_REAL: return "number";
    case JSON_TRUE:
    case JSON_FALSE: return "boolean";
    case JSON_NULL: return "null";
    }
    return "unknown";
}

static int depth_of(const json_t *v, int limit)
{
    if (limit < 0)
        return 1 << 20;
    int deepest = 0;
    if (json_is_object(v)) {
        const char *k;
        json_t *child;
        json_object_foreach((json_t *)v, k, child) {
            int d = depth_of(child, limit - 1);
            if (d > deepest)
                deepest = d;
        }
        return deepest + 1;
    }
    if (json_is_array(v)) {
        size_t i;
        json_t *child;
        json_array_foreach(v, i, child) {
            int d = depth_of(child, limit - 1);
            if (d > deepest)
                deepest = d;
        }
        return deepest + 1;
    }
    return 0;
}

int slfm_json_parse_object(const char *text, size_t len, const char *source, json_t **out)
{
    json_error_t err;
    *out = NULL;
    json_t *root = json_loadb(text, len, JSON_REJECT_DUPLICATES, &err);
    if (!root)
        return slfm_fail("%s: invalid JSON at line %d, column %d: %s", source, err.line, err.column,
                         err.text);
    if (!json_is_object(root)) {
        slfm_fail("%s: expected a JSON object at the top level, got %s", source, type_name(root));
        json_decref(root);
        return -1;
    }
    if (depth_of(root, 64) > 64) {
        json_decref(root);
        return slfm_fail("%s: JSON nested deeper than 64 levels", source);
    }
    *out = root;
    return 0;
}

static int fetch(const json_t *obj, const char *key, bool required, const char *source, json_t **v)
{
    *v = json_object_get(obj, key);
    if (!*v) {
        if (required)
            return slfm_fail("%s: missing required field '%s'", source, key);
        return 0;
    }
    return 1;
}

int slfm_json_number(const json_t *obj, const char *key, bool required, const char *source, double *out)
{
    json_t *v;
    int rc = fetch(obj, key, required, source, &v);
    if (rc <= 0)
        return rc;
    if (!json_is_number(v))
        return slfm_fail("%s: field '%s': expected a number, got %s", source, key, type_name(v));
    double x = json_number_value(v);
    if (!isfinite(x))
        return slfm_fail("%s: field '%s': not a finite number", source, key);
    *out = x;
    return 1;
}

int slfm_json_int(const json_t *obj, const char *key, bool required, const char *source, long long *out)
{
    json_t *v;
    int rc = fetch(obj, key, required, source, &v);
    if (rc <= 0)
        return rc;
    if (json_is_real(v)) {
        double x = json_real_value(v);
        if (x != floor(x) || fabs(x) > 9e15)
            return slfm_fail("%s: field '%s': expected an integer, got %g", source, key, x);
        *out = (long long)x;
        return 1;
    }
    if (!json_is_integer(v))
        return slfm_fail("%s: field '%s': expected an integer, got %s", source, key, type_name(v));
    *out = json_integer_value(v);
    return 1;
}

int slfm_json_bool(const json_t *obj, const char *key, bool required, const char *source, bool *out)
{
    json_t *v;
    int rc = fetch(obj, key, required, source, &v);
    if (rc <= 0)
        return rc;
    if (!json_is_boolean(v))
        return slfm_fail("%s: field '%s': expected true or false, got %s", source, key, type_name(v));
    *out = json_is_true(v);
    return 1;
}

int slfm_json_string(const json_t *obj, const char *key, bool required, const char *source,
                     const char **out)
{
    json_t *v;
    int rc = fetch(obj, key, required, source, &v);
    if (rc <= 0)
        return rc;
    if (!json_is_string(v))
        return slfm_fail("%s: field '%s': expected a string, got %s", source, key, type_name(v));
    *out = json_string_value(v);
    return 1;
}

int slfm_json_reject_unknown(const json_t *obj, const char *const *known, const char *source)
{
    const char *key;
    json_t *value;
    json_object_foreach((json_t *)obj, key, value) {
        (void)value;
        bool found = false;
        for (const char *const *k = known; *k; k++)
            if (strcmp(*k, key) == 0) {
                found = true;
                break;
            }
        if (!found)
            return slfm_fail("%s: unknown field '%s'", source, key);
    }
    return 0;
}

char *slfm_json_dump(const json_t *value)
{
    char *s = json_dumps(value, JSON_COMPACT | JSON_SORT_KEYS | JSON_REAL_PRECISION(17));
    if (!s)
        slfm_fail("JSON serialisation failed (out of memory?)");
    return s;
}
