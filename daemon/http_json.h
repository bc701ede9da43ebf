/* Request bodies: a bounded JSON parser (size and nesting checked by a linear pre-scan before jansson
 * sees the text, so no input can make the parser recurse deeply or allocate without bound) and the
 * decoders of the action bodies. Pure functions, fuzzed (tests/fuzz/fuzz_json.c). */
#ifndef SLFM_DAEMON_HTTP_JSON_H
#define SLFM_DAEMON_HTTP_JSON_H

#include "daemon/api.h"

#include <jansson.h>
#include <stddef.h>

#define HTTP_JSON_MAX_DEPTH 16
#define HTTP_JSON_MAX_VALUES 20000

/* Parses a request body into a JSON object. An empty (or all-whitespace) body gives {} when
 * empty_ok. Fails (kind INVALID, code "malformed_json" / "json_too_deep" / "json_too_large" /
 * "expected_object") with line and column in the message. *out is a new reference. */
int http_json_parse_body(const char *body, size_t len, size_t max_bytes, bool empty_ok, json_t **out,
                         slfmd_api_error *err);

/* {"mode": "serenet"|"rl"|"both"|"auto", "rl_iterations": 1..1000, "frames": >= 1,
 *  "duration_s": (0, 1e7], "record": bool}; all optional (mode defaults to serenet); frames and
 * duration_s are exclusive. Unknown fields are errors naming the field. */
int http_parse_acquisition(const json_t *obj, slfmd_acquisition_request *out, slfmd_api_error *err);

/* The stop body: {} (no fields are defined yet; unknown ones are rejected). */
int http_parse_stop(const json_t *obj, slfmd_api_error *err);

/* Query parameters of POST /reconstruct: mode (serenet|rl|both, default serenet), rl_iterations,
 * kind (auto|views|frames). Any may be NULL (absent). */
int http_parse_reconstruct_params(const char *mode, const char *rl_iterations, const char *kind,
                                  slfmd_reconstruct_request *out, slfmd_stack_kind *kind_out,
                                  slfmd_api_error *err);

/* Strict number parsers for query values: the whole string must be the number. */
bool http_parse_u64(const char *s, uint64_t *out);
bool http_parse_int(const char *s, long lo, long hi, long *out);
bool http_parse_double(const char *s, double lo, double hi, double *out);

#endif
