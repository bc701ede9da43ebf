/* libFuzzer target: the POST /reconstruct TIFF reader on arbitrary bytes. A decoded stack must be
 * consistent with the cap (pages may share strips, so the cap, not the input size, bounds the output;
 * the server sets the cap to the body size), and every value finite. */
#include "daemon/http_upload.h"

#include <math.h>
#include <stdlib.h>

int LLVMFuzzerTestOneInput(const unsigned char *data, size_t size)
{
    slfmd_stack s;
    slfmd_api_error err;
    size_t cap = 1 << 22;
    if (http_tiff_decode(data, size, cap, &s, &err) == 0) {
        size_t n = (size_t)s.pages * (size_t)s.height * (size_t)s.width;
        if (s.pages < 1 || s.height < 1 || s.width < 1 || n > cap)
            abort();
        for (size_t i = 0; i < n; i++)
            if (!isfinite(s.data[i]))
                abort();
        slfmd_stack_free(&s);
    } else if (!err.message[0]) {
        abort();
    }
    return 0;
}
