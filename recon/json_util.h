/* Small helpers over jansson (the project's one JSON library) that turn type and range problems into
 * field-level error messages: "<source>: field 'na': expected a number, got string". */
#ifndef SLFM_RECON_JSON_UTIL_H
#define SLFM_RECON_JSON_UTIL_H

#include <jansson.h>
#include <stdbool.h>

/* Parses text (len bytes) into a JSON object. Errors name the source, line and column. The caller
 * json_decref()s the result. Rejects anything nested deeper than 64 levels. */
int slfm_json_parse_object(const char *text, size_t len, const char *source, json_t **out);

/* Each getter: returns 0 if the field is absent (leaving *out untouched, unless `required`, which fails),
 * 1 if present and valid, -1 with a message if present but of the wrong type. */
int slfm_json_number(const json_t *obj, const char *key, bool required, const char *source, double *out);
int slfm_json_int(const json_t *obj, const char *key, bool required, const char *source, long long *out);
int slfm_json_bool(const json_t *obj, const char *key, bool required, const char *source, bool *out);
/* *out points into obj; valid while obj lives. */
int slfm_json_string(const json_t *obj, const char *key, bool required, const char *source,
                     const char **out);

/* Fails naming the first key of obj not in the NULL-terminated list `known`. */
int slfm_json_reject_unknown(const json_t *obj, const char *const *known, const char *source);

/* Serialises compactly with sorted keys; the caller frees. NULL on failure (message set). */
char *slfm_json_dump(const json_t *value);

#endif
