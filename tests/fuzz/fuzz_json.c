/* libFuzzer target: the bounded JSON body parser, the action decoders, the reconstruct parameters and
 * the mock rig's configuration validator (PUT /config). A rejected patch must leave the configuration
 * exactly as it was. */
#include "daemon/api_mock.h"
#include "daemon/http_json.h"

#include <stdlib.h>
#include <string.h>

static slfmd_mock *mock;

int LLVMFuzzerTestOneInput(const unsigned char *data, size_t size)
{
    if (!mock) {
        slfmd_mock_options o = {.seed = 1, .version = "fuzz", .retain = 4};
        mock = slfmd_mock_new(&o);
    }
    const slfmd_api *api = slfmd_mock_api(mock);
    json_t *obj;
    slfmd_api_error err;
    if (http_json_parse_body((const char *)data, size, 64 * 1024, true, &obj, &err) == 0) {
        slfmd_acquisition_request a;
        if (http_parse_acquisition(obj, &a, &err) == 0 && a.frames && a.duration_s > 0)
            abort();
        http_parse_stop(obj, &err);
        json_t *before = api->config_get(api->ctx);
        json_t *applied = NULL;
        if (api->config_put(api->ctx, obj, &applied, &err) < 0) {
            json_t *after = api->config_get(api->ctx);
            if (!json_equal(before, after) || !err.message[0])
                abort();   /* a rejected patch changed something, or gave no reason */
            json_decref(after);
        } else {
            json_decref(applied);
            /* Restore the defaults so every input starts from the same state. */
            json_t *back = json_deep_copy(before);
            if (api->config_put(api->ctx, back, NULL, &err) < 0)
                abort();
            json_decref(back);
        }
        json_decref(before);
        json_decref(obj);
    } else if (!err.code[0] || !err.message[0]) {
        abort();
    }
    /* The same bytes as query parameters. */
    char *s = malloc(size + 1);
    memcpy(s, data, size);
    s[size] = '\0';
    size_t third = strlen(s) / 3;
    char *a = strndup(s, third), *b = strndup(s + third, third), *c = strdup(s + 2 * third);
    slfmd_reconstruct_request rr;
    slfmd_stack_kind kind;
    http_parse_reconstruct_params(a, b, c, &rr, &kind, &err);
    free(a);
    free(b);
    free(c);
    free(s);
    return 0;
}
