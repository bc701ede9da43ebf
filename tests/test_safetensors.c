/* safetensors parsing and SeReNet model files: a round trip, every error the loader must name, and a
 * deterministic mutation test (thousands of corrupted files: each parses or fails with a message,
 * never crashes; the ASan build checks the memory side). The libFuzzer target is
 * tests/fuzz/fuzz_safetensors.c. */
#include "recon/error.h"
#include "recon/fileio.h"
#include "recon/rng.h"
#include "recon/safetensors.h"
#include "recon/serenet.h"
#include "tests/check.h"

#include <stdint.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static uint8_t *file_bytes(const char *path, size_t *len)
{
    char *b;
    if (slfm_read_file(path, 1 << 30, &b, len) != 0)
        return NULL;
    return (uint8_t *)b;
}

/* A file made of a header text and `data_len` zero bytes. */
static uint8_t *make_file(const char *header, size_t data_len, size_t *len)
{
    const size_t h = strlen(header);
    *len = 8 + h + data_len;
    uint8_t *b = calloc(1, *len);
    for (int i = 0; i < 8; i++)
        b[i] = (uint8_t)((uint64_t)h >> (8 * i));
    memcpy(b + 8, header, h);
    return b;
}

static void expect_parse_error(const char *header, size_t data_len, const char *needle)
{
    size_t len;
    uint8_t *b = make_file(header, data_len, &len);
    slfm_safetensors st;
    int rc = slfm_safetensors_parse(b, len, "t.safetensors", &st);
    CHECK_MSG(rc == -1, "accepted: %s", header);
    CHECK_MSG(strstr(slfm_error(), needle) != NULL, "error '%s' lacks '%s'", slfm_error(), needle);
    CHECK(strstr(slfm_error(), "t.safetensors") != NULL);
    free(b);
}

/* A model file whose one tensor entry is replaced: the serenet loader must reject it. */
static void expect_model_error(const slfm_safetensors *good, const char *drop, const char *extra_name,
                               const char *extra_dtype, const char *extra_shape, size_t extra_bytes,
                               const char *needle)
{
    /* Rebuild the header from the parsed entries, dropping one and/or appending one. */
    char header[8192] = "{";
    size_t n = 1, data = 0;
    for (size_t i = 0; i < good->ntensors; i++) {
        const slfm_st_tensor *t = &good->tensors[i];
        if (drop && strcmp(t->name, drop) == 0)
            continue;
        n += (size_t)snprintf(header + n, sizeof header - n, "%s\"%s\":{\"dtype\":\"%s\",\"shape\":[", n > 1 ? "," : "",
                              t->name, t->dtype);
        for (int k = 0; k < t->ndim; k++)
            n += (size_t)snprintf(header + n, sizeof header - n, "%s%lld", k ? "," : "", (long long)t->shape[k]);
        n += (size_t)snprintf(header + n, sizeof header - n, "],\"data_offsets\":[%zu,%zu]}", data,
                              data + (t->end - t->begin));
        data += t->end - t->begin;
    }
    if (extra_name) {
        n += (size_t)snprintf(header + n, sizeof header - n,
                              ",\"%s\":{\"dtype\":\"%s\",\"shape\":[%s],\"data_offsets\":[%zu,%zu]}", extra_name,
                              extra_dtype, extra_shape, data, data + extra_bytes);
        data += extra_bytes;
    }
    snprintf(header + n, sizeof header - n, "}");
    size_t len;
    uint8_t *b = make_file(header, data, &len);
    slfm_safetensors st;
    CHECK_MSG(slfm_safetensors_parse(b, len, "m.safetensors", &st) == 0, "%s", slfm_error());
    slfm_serenet net;
    CHECK(slfm_serenet_from_safetensors(&st, "m.safetensors", &net) == -1);
    CHECK_MSG(strstr(slfm_error(), needle) != NULL, "error '%s' lacks '%s'", slfm_error(), needle);
    slfm_safetensors_free(&st);
    free(b);
}

int main(void)
{
    char dir[] = "/tmp/slfm-st-XXXXXX";
    CHECK(mkdtemp(dir) != NULL);
    char path[256];
    snprintf(path, sizeof path, "%s/model.safetensors", dir);

    /* Round trip. */
    slfm_serenet net, back;
    CHECK(slfm_serenet_init(&net, 49) == 0);
    CHECK_INT(net.num_params, 194689);
    slfm_serenet_init_random(&net, 5);
    snprintf(net.preset, sizeof net.preset, "63x-1.4");
    for (int i = 0; i < 49; i++)
        net.view_index[i] = i + 60;
    CHECK(slfm_serenet_save(&net, path) == 0);
    CHECK_MSG(slfm_serenet_load(path, &back) == 0, "%s", slfm_error());
    CHECK_INT(back.nviews, 49);
    CHECK(memcmp(back.params, net.params, sizeof(float) * net.num_params) == 0);
    CHECK(!back.trained);
    CHECK(strcmp(back.preset, "63x-1.4") == 0);
    CHECK_INT(back.view_index[48], 108);
    CHECK_INT(back.nnum, 13);
    CHECK_INT(back.scan, 3);
    CHECK(back.slope == 0.1f);
    slfm_serenet_free(&back);

    /* Header-level errors. */
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[2],\"data_offsets\":[0,8]}", 8, "not valid JSON");
    expect_parse_error("[1,2]", 0, "does not start with a JSON object");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[2],\"data_offsets\":[0,8]}}", 4, "beyond the 4-byte buffer");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[3],\"data_offsets\":[0,8]}}", 8, "shape needs 12 bytes");
    expect_parse_error("{\"a\":{\"dtype\":\"Q7\",\"shape\":[2],\"data_offsets\":[0,8]}}", 8, "unknown dtype");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[2],\"data_offsets\":[0,8]},"
                       "\"b\":{\"dtype\":\"F32\",\"shape\":[1],\"data_offsets\":[4,8]}}", 8, "overlaps");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[1],\"data_offsets\":[4,8]}}", 8, "hole");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[1],\"data_offsets\":[0,4]}}", 8, "not indexed");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[-1],\"data_offsets\":[0,4]}}", 4, "shape[0]");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[1099511627776,1099511627776,1099511627776],"
                       "\"data_offsets\":[0,4]}}", 4, "overflows");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[1],\"data_offsets\":[8,4]}}", 8, "end before begin");
    expect_parse_error("{\"a\":{\"dtype\":\"F32\",\"shape\":[1],\"data_offsets\":[0,4],\"x\":1}}", 4, "unknown field");
    expect_parse_error("{\"a\":1,\"a\":2}", 0, "not valid JSON");
    expect_parse_error("{\"__metadata__\":{\"k\":3}}", 0, "must be a string");
    expect_parse_error("{} x", 0, "trailing bytes");
    {
        /* Header length beyond the file, and beyond the limit. */
        size_t len;
        uint8_t *b = make_file("{}", 0, &len);
        slfm_safetensors st;
        b[0] = 200;
        CHECK(slfm_safetensors_parse(b, len, "t", &st) == -1 && strstr(slfm_error(), "truncated"));
        b[0] = 0;
        b[3] = 0x7f;
        CHECK(slfm_safetensors_parse(b, len, "t", &st) == -1 && strstr(slfm_error(), "too large"));
        CHECK(slfm_safetensors_parse(b, 5, "t", &st) == -1 && strstr(slfm_error(), "too short"));
        free(b);
    }

    /* Model-level errors. */
    size_t len;
    uint8_t *good_bytes = file_bytes(path, &len);
    CHECK(good_bytes != NULL);
    slfm_safetensors good;
    CHECK(slfm_safetensors_parse(good_bytes, len, path, &good) == 0);
    CHECK_INT(good.ntensors, 18);
    expect_model_error(&good, "fusion.11.bias", NULL, NULL, NULL, 0, "missing tensor 'fusion.11.bias'");
    expect_model_error(&good, NULL, "fusion.20.weight", "F32", "2", 8, "unexpected tensor 'fusion.20.weight'");
    expect_model_error(&good, "fusion.18.bias", "fusion.18.bias", "F32", "2", 8,
                       "tensor 'fusion.18.bias' has shape [2], expected [1]");
    expect_model_error(&good, "fusion.18.bias", "fusion.18.bias", "I32", "1", 4, "dtype I32");
    expect_model_error(&good, "fusion.0.weight", "fusion.0.weight", "F32", "64,49,3,3", 4 * 64 * 49 * 9,
                       "must be [64, views, 3, 3, 3]");
    /* Truncated file. */
    {
        slfm_safetensors st;
        CHECK(slfm_safetensors_parse(good_bytes, len - 1, path, &st) == -1);
        CHECK(strstr(slfm_error(), "truncated") != NULL);
    }

    /* Deterministic mutations: byte flips and overwrites concentrated in the header, length-field edits,
     * truncations. Every outcome must be a clean success or a clean, non-empty error. */
    slfm_rng r;
    slfm_rng_seed(&r, 2024);
    uint64_t hlen = 0;
    for (int i = 7; i >= 0; i--)
        hlen = (hlen << 8) | good_bytes[i];
    uint8_t *m = malloc(len);
    int accepted = 0, rejected = 0;
    const int rounds = getenv("SLFM_SANITIZED") ? 600 : 3000;
    for (int it = 0; it < rounds; it++) {
        memcpy(m, good_bytes, len);
        size_t mlen = len;
        const int kind = (int)slfm_rng_below(&r, 10);
        const int edits = 1 + (int)slfm_rng_below(&r, 4);
        for (int e = 0; e < edits; e++) {
            if (kind < 6) {
                const size_t at = 8 + slfm_rng_below(&r, (uint32_t)hlen);
                static const char chars[] = "{}[],:\"0123456789-eE. \\azF";
                m[at] = slfm_rng_below(&r, 2) ? (uint8_t)chars[slfm_rng_below(&r, sizeof chars - 1)]
                                               : (uint8_t)(m[at] ^ (1u << slfm_rng_below(&r, 8)));
            } else if (kind < 8) {
                m[slfm_rng_below(&r, 8)] = (uint8_t)slfm_rng_below(&r, 256);
            } else if (kind < 9) {
                mlen = slfm_rng_below(&r, (uint32_t)mlen);
            } else {
                const size_t at = 8 + hlen + slfm_rng_below(&r, (uint32_t)(len - 8 - hlen));
                m[at] = 0xff; /* NaN bytes in the weights */
            }
        }
        slfm_safetensors st;
        slfm_error_clear();
        if (slfm_safetensors_parse(m, mlen, "mutant", &st) != 0) {
            CHECK(slfm_error()[0] != 0);
            rejected++;
            continue;
        }
        slfm_serenet mn;
        if (slfm_serenet_from_safetensors(&st, "mutant", &mn) == 0) {
            accepted++;
            slfm_serenet_free(&mn);
        } else {
            CHECK(slfm_error()[0] != 0);
            rejected++;
        }
        slfm_safetensors_free(&st);
    }
    printf("mutations: %d accepted, %d rejected\n", accepted, rejected);
    CHECK(rejected > rounds / 2);
    free(m);
    slfm_safetensors_free(&good);
    free(good_bytes);
    slfm_serenet_free(&net);
    unlink(path);
    rmdir(dir);
    return check_exit();
}
