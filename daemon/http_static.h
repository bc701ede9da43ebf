/* Files compiled into the binary (web/ and proto/openapi.json, by tools/embed_files.py at build time).
 * The server looks assets up by the name in its route table, never by a path taken from a URL. */
#ifndef SLFM_DAEMON_HTTP_STATIC_H
#define SLFM_DAEMON_HTTP_STATIC_H

#include <stddef.h>

typedef struct {
    const char *name;           /* "index.html" */
    const char *content_type;
    const unsigned char *data;  /* len bytes (plus a NUL) */
    size_t len;
    const char *etag;           /* strong ETag, quoted */
} http_asset;

extern const http_asset http_assets[];
extern const size_t http_asset_count;

const http_asset *http_asset_find(const char *name);   /* NULL if absent */

#endif
