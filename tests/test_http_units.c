/* Unit tests of the HTTP layer's pure parts: router, URL decoding, Host/Origin/token checks, the token
 * file, the bounded JSON parser and action decoders, the TIFF upload reader on hand-built files (both
 * byte orders, BigTIFF, strips, hostile structures), the Prometheus builder, the latency histogram,
 * the volume store and the event bus. */
#include "daemon/event_bus.h"
#include "daemon/histogram.h"
#include "daemon/http_json.h"
#include "daemon/http_metrics.h"
#include "daemon/http_routes.h"
#include "daemon/http_security.h"
#include "daemon/http_upload.h"
#include "daemon/http_volume.h"
#include "daemon/volume_store.h"
#include "tests/check.h"

#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <unistd.h>

static void test_router(void)
{
    http_match m;
    CHECK_INT(http_route_match("GET", "/api/v1/status", &m), HTTP_MATCH_OK);
    CHECK(m.route->id == ROUTE_STATUS);
    CHECK_INT(http_route_match("HEAD", "/api/v1/status", &m), HTTP_MATCH_OK);
    CHECK_INT(http_route_match("PUT", "/api/v1/config", &m), HTTP_MATCH_OK);
    CHECK(m.route->id == ROUTE_CONFIG_PUT && (m.route->flags & ROUTE_F_ACTION));
    CHECK_INT(http_route_match("GET", "/api/v1/volumes/42/mip.png", &m), HTTP_MATCH_OK);
    CHECK(m.route->id == ROUTE_VOLUME_MIP && m.id == 42);
    CHECK_INT(http_route_match("GET", "/api/v1/volumes/18446744073709551615", &m), HTTP_MATCH_OK);
    CHECK(m.id == UINT64_MAX);
    CHECK_INT(http_route_match("GET", "/api/v1/volumes/18446744073709551616", &m), HTTP_MATCH_BAD_ID);
    CHECK_INT(http_route_match("GET", "/api/v1/volumes/007", &m), HTTP_MATCH_BAD_ID);
    CHECK_INT(http_route_match("GET", "/api/v1/volumes/", &m), HTTP_MATCH_BAD_ID);
    CHECK_INT(http_route_match("POST", "/api/v1/status", &m), HTTP_MATCH_BAD_METHOD);
    CHECK(strcmp(m.allow, "GET, HEAD") == 0);
    CHECK_INT(http_route_match("DELETE", "/api/v1/config", &m), HTTP_MATCH_BAD_METHOD);
    CHECK(strcmp(m.allow, "GET, HEAD, PUT") == 0);
    CHECK_INT(http_route_match("GET", "/api/v1/acquisition/start", &m), HTTP_MATCH_BAD_METHOD);
    CHECK(strcmp(m.allow, "POST") == 0);
    const char *missing[] = {"", "/api", "/api/v1/status/", "//api/v1/status", "/api/v1/status/x", "/x/../api/v1/status",
                             "/index.html", "/app.js/", "/API/V1/STATUS"};
    for (size_t i = 0; i < sizeof missing / sizeof *missing; i++)
        CHECK_MSG(http_route_match("GET", missing[i], &m) == HTTP_MATCH_NOT_FOUND, "%s", missing[i]);
    CHECK_INT(http_route_match("GET", "/", &m), HTTP_MATCH_OK);
    CHECK(m.route->id == ROUTE_STATIC && strcmp(m.route->asset, "index.html") == 0 && (m.route->flags & ROUTE_F_PUBLIC));
    /* Every action is POST or PUT, and nothing else changes state. */
    for (size_t i = 0; i < http_route_count; i++) {
        bool post_put = strcmp(http_routes[i].method, "POST") == 0 || strcmp(http_routes[i].method, "PUT") == 0;
        CHECK_MSG(post_put == ((http_routes[i].flags & ROUTE_F_ACTION) != 0), "%s", http_routes[i].pattern);
    }
}

static void test_unescape(void)
{
    char a[] = "/a%2Fb%2e%2E/%41";
    CHECK_INT(http_unescape(a), 8);
    CHECK(strcmp(a, "/a/b../A") == 0);
    char b[] = "/style.css%00.html";
    http_unescape(b);
    CHECK(strcmp(b, "/style.css%00.html") == 0);   /* never a NUL inside */
    char c[] = "%zz%4%";
    http_unescape(c);
    CHECK(strcmp(c, "%zz%4%") == 0);
}

static void test_security(void)
{
    http_security sec;
    const char *hosts[] = {"rig1.lab.example", "fe80::1", NULL};
    const char *origins[] = {"https://viewer.lab.example:8443", NULL};
    CHECK_INT(http_security_init(&sec, "0123456789abcdef0123456789abcdef", "127.0.0.1", true, hosts, origins), 0);
    const char *ok[] = {"localhost", "LOCALHOST:8080", "127.0.0.1:1", "[::1]", "[::1]:8080", "rig1.lab.example:80",
                        "[fe80::1]:9"};
    for (size_t i = 0; i < sizeof ok / sizeof *ok; i++)
        CHECK_MSG(http_check_host(&sec, ok[i]).status == 0, "%s", ok[i]);
    const char *bad[] = {"evil.example", "localhost.evil.example", "127.0.0.2", "::1", "[::1", "localhost:", "localhost:99999x",
                         "rig1.lab.example.evil", "a b", "", "localhost:8080:1"};
    for (size_t i = 0; i < sizeof bad / sizeof *bad; i++)
        CHECK_MSG(http_check_host(&sec, bad[i]).status >= 400, "%s", bad[i]);
    CHECK_INT(http_check_host(&sec, NULL).status, 400);
    CHECK_INT(http_check_origin(&sec, NULL, "localhost:8080").status, 0);
    CHECK_INT(http_check_origin(&sec, "http://localhost:8080", "localhost:8080").status, 0);
    CHECK_INT(http_check_origin(&sec, "HTTP://LocalHost:8080", "localhost:8080").status, 0);
    CHECK_INT(http_check_origin(&sec, "https://viewer.lab.example:8443", "localhost:8080").status, 0);
    CHECK_INT(http_check_origin(&sec, "http://localhost:8081", "localhost:8080").status, 403);
    CHECK_INT(http_check_origin(&sec, "http://evil.example", "localhost:8080").status, 403);
    CHECK_INT(http_check_origin(&sec, "null", "localhost:8080").status, 403);
    CHECK_INT(http_check_token(&sec, NULL).status, 401);
    CHECK_INT(http_check_token(&sec, "Basic abc").status, 401);
    CHECK_INT(http_check_token(&sec, "Bearer 0123456789abcdef0123456789abcdef").status, 0);
    CHECK_INT(http_check_token(&sec, "bearer 0123456789abcdef0123456789abcdef").status, 0);
    CHECK_INT(http_check_token(&sec, "Bearer 0123456789abcdef0123456789abcdee").status, 403);
    CHECK_INT(http_check_token(&sec, "Bearer 0123456789abcdef0123456789abcdef0").status, 403);
    CHECK_INT(http_check_token(&sec, "Bearer ").status, 403);
    CHECK(!http_secret_equal("", "abc") && !http_secret_equal("ab", "abc") && http_secret_equal("abc", "abc"));
    const char *bad_hosts[] = {"rig:8080", NULL};
    CHECK_INT(http_security_init(&sec, "0123456789abcdef", NULL, true, bad_hosts, NULL), -1);
    const char *bad_origins[] = {"ftp://x", NULL};
    CHECK_INT(http_security_init(&sec, "0123456789abcdef", NULL, true, NULL, bad_origins), -1);
    CHECK_INT(http_security_init(&sec, "short", NULL, true, NULL, NULL), -1);
}

static void test_token_file(void)
{
    char dir[] = "/tmp/slfm-token-XXXXXX";
    CHECK(mkdtemp(dir) != NULL);
    char sub[64], path[96], t1[HTTP_TOKEN_HEX + 1], t2[HTTP_TOKEN_HEX + 1];
    snprintf(sub, sizeof sub, "%s/state", dir);
    snprintf(path, sizeof path, "%s/token", sub);
    CHECK_INT(slfmd_token_load_or_create(sub, t1), 0);
    CHECK_INT((int)strlen(t1), HTTP_TOKEN_HEX);
    struct stat st;
    CHECK_INT(stat(path, &st), 0);
    CHECK_INT(st.st_mode & 0777, 0600);
    CHECK_INT(slfmd_token_load_or_create(sub, t2), 0);
    CHECK(strcmp(t1, t2) == 0);
    chmod(path, 0640);
    CHECK_INT(slfmd_token_load_or_create(sub, t2), -1);
    chmod(path, 0600);
    FILE *f = fopen(path, "w");
    fputs("not-hex-at-all-here\n", f);
    fclose(f);
    CHECK_INT(slfmd_token_load_or_create(sub, t2), -1);
    unlink(path);
    rmdir(sub);
    rmdir(dir);
}

static void test_json(void)
{
    json_t *o;
    slfmd_api_error err;
    CHECK_INT(http_json_parse_body("", 0, 100, true, &o, &err), 0);
    CHECK(json_is_object(o) && json_object_size(o) == 0);
    json_decref(o);
    CHECK_INT(http_json_parse_body(" ", 1, 100, false, &o, &err), -1);
    const char *deep = "{\"a\":[[[[[[[[[[[[[[[[[[1]]]]]]]]]]]]]]]]]]}";
    CHECK_INT(http_json_parse_body(deep, strlen(deep), 1000, false, &o, &err), -1);
    CHECK(strcmp(err.code, "json_too_deep") == 0);
    const char *str_brackets = "{\"a\":\"[[[[[[[[[[[[[[[[[[[[[[[[[[[[\\\"[[[[\"}";
    CHECK_INT(http_json_parse_body(str_brackets, strlen(str_brackets), 1000, false, &o, &err), 0);
    json_decref(o);
    CHECK_INT(http_json_parse_body("{\"a\":1}", 7, 6, false, &o, &err), -1);
    CHECK(strcmp(err.code, "json_too_large") == 0);
    CHECK_INT(http_json_parse_body("[]", 2, 10, false, &o, &err), -1);
    CHECK(strcmp(err.code, "expected_object") == 0);
    CHECK_INT(http_json_parse_body("{\"a\":1,\"a\":2}", 13, 100, false, &o, &err), -1);
    CHECK(strcmp(err.code, "malformed_json") == 0 && strstr(err.message, "line 1") != NULL);

    slfmd_acquisition_request a;
    const char *good = "{\"mode\":\"rl\",\"rl_iterations\":7,\"duration_s\":2.5,\"record\":true}";
    CHECK_INT(http_json_parse_body(good, strlen(good), 1000, false, &o, &err), 0);
    CHECK_INT(http_parse_acquisition(o, &a, &err), 0);
    CHECK(a.mode == SLFMD_MODE_RL && a.rl_iterations == 7 && a.duration_s == 2.5 && a.record && a.frames == 0);
    json_decref(o);
    struct { const char *body, *field; } bad[] = {
        {"{\"mode\":\"slow\"}", "mode"}, {"{\"mode\":3}", "mode"}, {"{\"rl_iterations\":0}", "rl_iterations"},
        {"{\"rl_iterations\":2.5}", "rl_iterations"}, {"{\"frames\":-1}", "frames"}, {"{\"duration_s\":0}", "duration_s"},
        {"{\"frames\":9,\"duration_s\":1}", "duration_s"}, {"{\"record\":1}", "record"}, {"{\"extra\":1}", "extra"},
    };
    for (size_t i = 0; i < sizeof bad / sizeof *bad; i++) {
        CHECK_INT(http_json_parse_body(bad[i].body, strlen(bad[i].body), 1000, false, &o, &err), 0);
        CHECK_MSG(http_parse_acquisition(o, &a, &err) == -1 && strcmp(err.field, bad[i].field) == 0, "%s -> %s",
                  bad[i].body, err.field);
        json_decref(o);
    }
    uint64_t u;
    long l;
    double d;
    CHECK(http_parse_u64("0", &u) && u == 0 && !http_parse_u64("-1", &u) && !http_parse_u64("1 ", &u) &&
          !http_parse_u64("", &u) && !http_parse_u64("99999999999999999999", &u));
    CHECK(http_parse_int("12", 1, 100, &l) && l == 12 && !http_parse_int("0x10", 0, 100, &l) &&
          !http_parse_int("101", 1, 100, &l));
    CHECK(http_parse_double("99.9", 0, 100, &d) && !http_parse_double("nan", 0, 100, &d) &&
          !http_parse_double("inf", 0, 1e300, &d) && !http_parse_double("1e", 0, 100, &d));
}

/* A minimal TIFF writer for the reader's tests: one strip per `rows_per_strip` rows. */
typedef struct {
    unsigned char b[8192];
    size_t n;
    bool be, big;
} tw;

static void put(tw *t, uint64_t v, int size)
{
    for (int i = 0; i < size; i++)
        t->b[t->n++] = (unsigned char)(t->be ? v >> (8 * (size - 1 - i)) : v >> (8 * i));
}

static void put_at(tw *t, size_t at, uint64_t v, int size)
{
    size_t keep = t->n;
    t->n = at;
    put(t, v, size);
    t->n = keep;
}

/* pages of h x w uint16 values v = page*1000 + y*w + x, rows_per_strip rows per strip. */
static size_t make_tiff(tw *t, bool be, bool big, int pages, int h, int w, int rps)
{
    memset(t, 0, sizeof *t);
    t->be = be;
    t->big = big;
    put(t, be ? 0x4D4D : 0x4949, 2);
    put(t, big ? 43 : 42, 2);
    if (big) {
        put(t, 8, 2);
        put(t, 0, 2);
    }
    size_t first_at = t->n;
    put(t, 0, big ? 8 : 4);
    size_t *link = &first_at;
    size_t link_store = 0;
    int nstrips = (h + rps - 1) / rps;
    for (int p = 0; p < pages; p++) {
        /* pixel data first */
        size_t strip_at[16];
        for (int s = 0; s < nstrips; s++) {
            strip_at[s] = t->n;
            for (int y = s * rps; y < h && y < (s + 1) * rps; y++)
                for (int x = 0; x < w; x++)
                    put(t, (uint64_t)(p * 1000 + y * w + x), 2);
        }
        size_t offs_at = t->n;
        for (int s = 0; s < nstrips; s++)
            put(t, strip_at[s], 4);
        size_t cnts_at = t->n;
        for (int s = 0; s < nstrips; s++)
            put(t, (uint64_t)((s + 1) * rps <= h ? rps : h - s * rps) * w * 2, 4);
        if (t->n & 1)
            put(t, 0, 1);
        size_t ifd = t->n;
        put_at(t, *link, ifd, big ? 8 : 4);
        struct { unsigned tag, type; uint64_t count, value; } e[] = {
            {256, 3, 1, (uint64_t)w}, {257, 3, 1, (uint64_t)h}, {258, 3, 1, 16}, {259, 3, 1, 1},
            {273, 4, (uint64_t)nstrips, nstrips == 1 ? strip_at[0] : offs_at}, {277, 3, 1, 1},
            {278, 3, 1, (uint64_t)rps}, {279, 4, (uint64_t)nstrips, nstrips == 1 ? (uint64_t)h * w * 2 : cnts_at},
        };
        int ne = sizeof e / sizeof *e;
        put(t, (uint64_t)ne, big ? 8 : 2);
        for (int i = 0; i < ne; i++) {
            put(t, e[i].tag, 2);
            put(t, e[i].type, 2);
            put(t, e[i].count, big ? 8 : 4);
            if (e[i].type == 3 && e[i].count == 1) {
                put(t, e[i].value, 2);
                put(t, 0, big ? 6 : 2);
            } else {
                put(t, e[i].value, big ? 8 : 4);
            }
        }
        link_store = t->n;
        link = &link_store;
        put(t, 0, big ? 8 : 4);
    }
    return t->n;
}

static void test_tiff_reader(void)
{
    tw t;
    slfmd_stack s;
    slfmd_api_error err;
    for (int variant = 0; variant < 4; variant++) {
        bool be = variant & 1, big = variant & 2;
        size_t n = make_tiff(&t, be, big, 3, 5, 7, 2);
        CHECK_MSG(http_tiff_decode(t.b, n, 1 << 20, &s, &err) == 0, "variant %d: %s", variant, err.message);
        CHECK(s.pages == 3 && s.height == 5 && s.width == 7);
        bool exact = true;
        for (int p = 0; p < 3; p++)
            for (int i = 0; i < 35; i++)
                exact &= s.data[p * 35 + i] == (float)(p * 1000 + i);
        CHECK_MSG(exact, "variant %d: pixel values", variant);
        slfmd_stack_free(&s);
    }
    size_t n = make_tiff(&t, false, false, 2, 4, 4, 4);
    CHECK_INT(http_tiff_decode(t.b, n, 31, &s, &err), -1);   /* 32 values over a 31-value cap */
    CHECK(strcmp(err.code, "unsupported_tiff") == 0);
    for (size_t cut = 0; cut < n; cut += 3)
        CHECK_MSG(http_tiff_decode(t.b, cut, 1 << 20, &s, &err) == -1, "truncated at %zu", cut);
    /* An IFD chain that loops back on itself. */
    n = make_tiff(&t, false, false, 1, 4, 4, 4);
    uint32_t first = (uint32_t)(t.b[4] | t.b[5] << 8 | t.b[6] << 16 | (uint32_t)t.b[7] << 24);
    put_at(&t, n - 4, first, 4);
    CHECK_INT(http_tiff_decode(t.b, n, 1 << 20, &s, &err), -1);
    CHECK(strstr(err.message, "loops") != NULL);
    /* Compression 5 (LZW) is refused by name. */
    n = make_tiff(&t, false, false, 1, 4, 4, 4);
    for (size_t i = 8; i + 12 <= n; i++)
        if (t.b[i] == 0x03 && t.b[i + 1] == 0x01 && t.b[i + 2] == 3 && t.b[i + 3] == 0) {   /* tag 259 */
            t.b[i + 8] = 5;
            break;
        }
    CHECK_INT(http_tiff_decode(t.b, n, 1 << 20, &s, &err), -1);
    CHECK(strcmp(err.code, "unsupported_tiff") == 0 && strstr(err.message, "compression 5"));
    CHECK_INT(http_tiff_decode((const uint8_t *)"MM\0+\0\x08\0\0", 8, 100, &s, &err), -1);
}

static void test_metrics(void)
{
    slfmd_metrics_sink *s = http_metrics_new();
    slfmd_metric_counter(s, "a_total", "A\nthing \\ here", "x=\"1\"", 3);
    slfmd_metric_gauge(s, "b", "B", NULL, 0.5);
    slfmd_metric_counter(s, "a_total", "A", "x=\"2\"", 4);
    slfmd_metric_gauge(s, "a_total", "clash", NULL, 1);          /* type clash: dropped */
    slfmd_metric_gauge(s, "bad name", "x", NULL, 1);             /* dropped */
    slfmd_metric_gauge(s, "c", "x", "x=\"unterminated", 1);      /* dropped */
    double bounds[2] = {0.1, 1};
    uint64_t counts[3] = {1, 2, 3};
    slfmd_metric_histogram(s, "h_seconds", "H", "stage=\"s\"", bounds, counts, 2, 4.5);
    size_t len;
    char *text = http_metrics_finish(s, &len);
    CHECK(text != NULL);
    const char *want =
        "# HELP a_total A\\nthing \\\\ here\n# TYPE a_total counter\na_total{x=\"1\"} 3\na_total{x=\"2\"} 4\n"
        "# HELP b B\n# TYPE b gauge\nb 0.5\n"
        "# HELP h_seconds H\n# TYPE h_seconds histogram\nh_seconds_bucket{stage=\"s\",le=\"0.1\"} 1\n"
        "h_seconds_bucket{stage=\"s\",le=\"1\"} 3\nh_seconds_bucket{stage=\"s\",le=\"+Inf\"} 6\n"
        "h_seconds_sum{stage=\"s\"} 4.5\nh_seconds_count{stage=\"s\"} 6\n"
        "# HELP slfm_http_metrics_rejected_total Metric samples dropped for an invalid name, label set or type clash\n"
        "# TYPE slfm_http_metrics_rejected_total counter\nslfm_http_metrics_rejected_total 3\n";
    CHECK_MSG(strcmp(text, want) == 0, "got:\n%s", text);
    free(text);
    CHECK(http_metric_labels_valid("a=\"x\\\"y\",b=\"\""));
    CHECK(!http_metric_labels_valid("__a=\"x\"") && !http_metric_labels_valid("a=x") && !http_metric_labels_valid("a=\"x\","));
}

static void test_histogram(void)
{
    slfmd_histogram h;
    slfmd_hist_init(&h);
    CHECK_CLOSE(slfmd_hist_quantile(&h, 0.5), 0.0, 0);
    /* 100 values spread evenly over the (0.01, 0.025] bucket: the median interpolates to its middle. */
    for (int i = 0; i < 100; i++)
        slfmd_hist_record(&h, 0.0101 + 0.0149 * i / 99.0);
    CHECK_CLOSE(slfmd_hist_quantile(&h, 0.5), 0.0175, 1e-9);
    CHECK_CLOSE(slfmd_hist_mean(&h), 0.0101 + 0.0149 / 2, 1e-6);
    slfmd_hist_record(&h, 1e6);     /* overflow */
    slfmd_hist_record(&h, -1);      /* counts as 0 */
    CHECK_INT(slfmd_hist_count(&h), 102);
    CHECK_CLOSE(slfmd_hist_quantile(&h, 1.0), 60.0, 0);
}

static int events_seen;
static void count_event(void *user, slfmd_event_type type, const json_t *data)
{
    (void)type;
    (void)data;
    (*(int *)user)++;
}

static void test_store_and_bus(void)
{
    slfmd_volume_store *st = slfmd_volume_store_new(3);
    double vox[3] = {1, 1, 1};
    for (uint64_t id = 1; id <= 5; id++) {
        slfmd_volume *v = slfmd_volume_new(id, 1, 2, 2, vox, "serenet", NULL);
        CHECK_INT(slfmd_volume_store_put(st, v), 0);
        slfmd_volume_unref(v);
    }
    slfmd_volume *old = slfmd_volume_new(4, 1, 1, 1, vox, "rl", NULL);
    CHECK_INT(slfmd_volume_store_put(st, old), -1);   /* ids must increase */
    slfmd_volume_unref(old);
    CHECK(slfmd_volume_store_get(st, 2) == NULL);
    slfmd_volume *out[8];
    size_t n = slfmd_volume_store_since(st, 3, out, 8);
    CHECK_INT(n, 2);
    CHECK(out[0]->id == 4 && out[1]->id == 5);
    slfmd_volume *keep = out[0];
    slfmd_volume_unref(out[1]);
    slfmd_volume *latest = slfmd_volume_store_latest(st);
    CHECK(latest && latest->id == 5);
    slfmd_volume_unref(latest);
    slfmd_volume_store_free(st);
    CHECK(keep->data[0] == 0.0f && atomic_load(&keep->refs) == 1);   /* a client's reference outlives the store */
    slfmd_volume_unref(keep);

    slfmd_event_bus *bus = slfmd_event_bus_new();
    int a = 0, b = 0;
    int ia = slfmd_event_bus_subscribe(bus, count_event, &a), ib = slfmd_event_bus_subscribe(bus, count_event, &b);
    json_t *d = json_object();
    slfmd_event_bus_publish(bus, SLFMD_EVENT_ERROR, d);
    slfmd_event_bus_unsubscribe(bus, ia);
    slfmd_event_bus_publish(bus, SLFMD_EVENT_ERROR, d);
    CHECK(a == 1 && b == 2);
    slfmd_event_bus_unsubscribe(bus, ib);
    json_decref(d);
    slfmd_event_bus_free(bus);
    (void)events_seen;
}

static void test_volume_headers(void)
{
    double vox[3] = {0.2, 0.1221, 0.1221};
    slfmd_volume *v = slfmd_volume_new(7, 3, 4, 5, vox, "rl", json_pack("{s:s}", "k", "<&\">"));
    for (int i = 0; i < 60; i++)
        v->data[i] = (float)i;
    slfmd_api_error err;
    for (int f = 0; f < 3; f++) {
        http_volume_stream *s = http_volume_stream_new(v, (http_volume_format)f, "t", &err);
        CHECK(s != NULL);
        uint64_t size = http_volume_stream_size(s);
        char *all = malloc(size);
        uint64_t pos = 0;
        while (pos < size) {   /* read in odd-sized pieces, as MHD may */
            ssize_t k = http_volume_stream_read(s, pos, all + pos, (size_t)(size - pos < 37 ? size - pos : 37));
            CHECK(k > 0);
            pos += (uint64_t)k;
        }
        CHECK_INT(http_volume_stream_read(s, pos, all, 10), -1);
        CHECK(memcmp(all + size - 240, v->data, 240) == 0);   /* the data end the file, unchanged */
        CHECK_INT((size - 240) % 4, 0);
        free(all);
        http_volume_stream_free(s);
    }
    char *xml = http_volume_ome_xml(v, "t");
    CHECK(strstr(xml, "SizeZ=\"3\"") && strstr(xml, "PhysicalSizeZ=\"0.2\"") && strstr(xml, "&lt;&amp;\\&quot;&gt;"));
    free(xml);
    slfmd_volume_unref(v);
}

int main(void)
{
    test_router();
    test_unescape();
    test_security();
    test_token_file();
    test_json();
    test_tiff_reader();
    test_metrics();
    test_histogram();
    test_store_and_bus();
    test_volume_headers();
    return check_exit();
}
