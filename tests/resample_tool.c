/* Test helper: resize every page of a TIFF stack to OH x OW with recon/resample (for the PyTorch check). */
#include "recon/error.h"
#include "recon/resample.h"
#include "recon/tiff_io.h"

#include <stdio.h>
#include <stdlib.h>

int main(int argc, char **argv)
{
    if (argc != 5) {
        fprintf(stderr, "usage: %s in.tif OH OW out.tif\n", argv[0]);
        return 2;
    }
    float *in;
    slfm_tiff_info info;
    if (slfm_tiff_read_f32(argv[1], 0, &in, &info) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    int oh = atoi(argv[2]), ow = atoi(argv[3]);
    slfm_resize_plan p;
    if (slfm_resize_plan_init(&p, info.height, info.width, oh, ow) != 0) {
        fprintf(stderr, "%s\n", slfm_error());
        return 1;
    }
    float *out = malloc(sizeof(float) * (size_t)info.pages * oh * ow);
    slfm_resize_forward(&p, in, info.pages, out);
    slfm_tiff_write_options opt = {.type = SLFM_PIXEL_F32};
    int rc = slfm_tiff_write(argv[4], out, info.pages, oh, ow, &opt);
    if (rc)
        fprintf(stderr, "%s\n", slfm_error());
    free(in);
    free(out);
    slfm_tiff_info_free(&info);
    slfm_resize_plan_free(&p);
    return rc ? 1 : 0;
}
