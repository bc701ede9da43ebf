#include "daemon/http_static.h"

#include <string.h>

const http_asset *http_asset_find(const char *name)
{
    for (size_t i = 0; name && i < http_asset_count; i++)
        if (strcmp(http_assets[i].name, name) == 0)
            return &http_assets[i];
    return NULL;
}
