/* libFuzzer target: slfmd's configuration parser (daemon/config.c), the one behind slfmd.json, SIGHUP
 * reloads and PUT /api/v1/config. Any input either fails naming a field and a message, leaving the
 * output untouched, or parses to a configuration whose JSON parses back to the same JSON (a round trip);
 * a patch on the --sim defaults behaves the same. */
#include "daemon/config.h"

#include <jansson.h>
#include <stdlib.h>
#include <string.h>

static void check_roundtrip(const slfmd_config *c)
{
    json_t *j = slfmd_config_to_json(c);
    if (!j)
        abort();
    slfmd_config back;
    slfmd_config_error err;
    if (slfmd_config_from_json(j, c, "roundtrip", &back, &err) != 0)
        abort(); /* a configuration's own JSON must parse */
    json_t *j2 = slfmd_config_to_json(&back);
    if (!j2 || !json_equal(j, j2))
        abort();
    json_decref(j);
    json_decref(j2);
}

int LLVMFuzzerTestOneInput(const unsigned char *data, size_t size)
{
    json_error_t je;
    json_t *obj = json_loadb((const char *)data, size, JSON_REJECT_DUPLICATES, &je);
    if (!obj)
        return 0;
    slfmd_config base, out, sentinel;
    slfmd_config_default_sim(&base);
    memset(&out, 0x5a, sizeof out);
    sentinel = out;
    slfmd_config_error err = {{0}, {0}};
    if (slfmd_config_from_json(obj, &base, "fuzz.json", &out, &err) == 0)
        check_roundtrip(&out);
    else if (!err.message[0] || memcmp(&out, &sentinel, sizeof out) != 0)
        abort(); /* a rejection names what was wrong and writes nothing */
    memset(&err, 0, sizeof err);
    out = sentinel;
    if (slfmd_config_patch(&base, obj, "PUT /config", &out, &err) == 0)
        check_roundtrip(&out);
    else if (!err.message[0] || memcmp(&out, &sentinel, sizeof out) != 0)
        abort();
    json_decref(obj);
    return 0;
}
