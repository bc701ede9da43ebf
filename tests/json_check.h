/* JSON helpers for test assertions: a field a test compares may be missing when the code under test
 * fails, and the test must then report the failure, not crash on a NULL string. */
#ifndef SLFM_TESTS_JSON_CHECK_H
#define SLFM_TESTS_JSON_CHECK_H

#include <jansson.h>

/* The string value of v, or "(not a string)" when v is NULL or not a string. */
static inline const char *json_str(const json_t *v)
{
    const char *s = json_string_value(v);
    return s ? s : "(not a string)";
}

#endif
