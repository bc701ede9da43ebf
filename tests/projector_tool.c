/* Test helper for tests/py/test_projector_torch.py: runs the projector on kernels and data given as TIFF
 * stacks, so that PyTorch can check the forward model and autograd the adjoint.
 *
 * usage: projector_tool KERNELS.tif NVIEWS R0,R1,.. VOLUME.tif MEAS.tif MH MW V0,V1,.. FWD.tif BWD.tif
 *   KERNELS.tif: NVIEWS * ndepths pages (page a * ndepths + d), each (2 rmax + 1)^2, kernel (2 r_d + 1)^2
 *   centred in the page; VOLUME.tif: [ndepths][H][W]; MEAS.tif: [nviews of the list][MH][MW].
 *   FWD.tif gets A VOLUME, BWD.tif gets A^T MEAS. */
#include "recon/error.h"
#include "recon/projector.h"
#include "recon/psf.h"
#include "recon/tiff_io.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

static int parse_list(const char *s, int *out, int max)
{
    int n = 0;
    for (char *end; *s && n < max; s = *end ? end + 1 : end) {
        out[n++] = (int)strtol(s, &end, 10);
        if (end == s)
            return -1;
    }
    return n;
}

static int fail(const char *what)
{
    fprintf(stderr, "projector_tool: %s: %s\n", what, slfm_error());
    return 1;
}

int main(int argc, char **argv)
{
    if (argc != 11) {
        fprintf(stderr, "usage: %s KERNELS.tif NVIEWS R0,R1,.. VOLUME.tif MEAS.tif MH MW V0,V1,.. FWD.tif BWD.tif\n",
                argv[0]);
        return 2;
    }
    int radius[256], views[1024];
    const int nv = atoi(argv[2]), nd = parse_list(argv[3], radius, 256), nsel = parse_list(argv[8], views, 1024);
    const int mh = atoi(argv[6]), mw = atoi(argv[7]);
    if (nv < 1 || nd < 1 || nsel < 1)
        return 2;
    float *kern, *vol, *meas;
    slfm_tiff_info ki, vi, mi;
    if (slfm_tiff_read_f32(argv[1], 0, &kern, &ki) != 0 || slfm_tiff_read_f32(argv[4], 0, &vol, &vi) != 0 ||
        slfm_tiff_read_f32(argv[5], 0, &meas, &mi) != 0)
        return fail("read");
    slfm_optics o;
    slfm_optics_preset("test", &o);
    slfm_view *vlist = calloc((size_t)nv, sizeof *vlist);
    double *z = calloc((size_t)nd, sizeof *z);
    slfm_psf *psf;
    if (slfm_psf_alloc(&o, nv, vlist, nd, z, radius, &psf) != 0)
        return fail("psf");
    const int side = ki.width, rmax = side / 2;
    for (int a = 0; a < nv; a++)
        for (int d = 0; d < nd; d++) {
            const int r = radius[d], s = 2 * r + 1;
            const float *page = kern + ((size_t)a * nd + d) * side * side;
            float *k = psf->data + psf->offset[(size_t)a * nd + d];
            for (int y = 0; y < s; y++)
                memcpy(k + y * s, page + (size_t)(y + rmax - r) * side + rmax - r, sizeof(float) * (size_t)s);
        }
    slfm_projector_options opt = {.height = vi.height, .width = vi.width, .mheight = mh, .mwidth = mw};
    slfm_projector *p;
    if (slfm_projector_create(psf, &opt, &p) != 0)
        return fail("create");
    float *fwd = malloc(sizeof(float) * (size_t)nsel * mh * mw);
    float *bwd = malloc(sizeof(float) * (size_t)nd * vi.height * vi.width);
    if (slfm_projector_forward(p, vol, views, nsel, fwd) != 0 || slfm_projector_backward(p, meas, views, nsel, bwd) != 0)
        return fail("project");
    slfm_tiff_write_options wo = {.type = SLFM_PIXEL_F32};
    if (slfm_tiff_write(argv[9], fwd, nsel, mh, mw, &wo) != 0 ||
        slfm_tiff_write(argv[10], bwd, nd, vi.height, vi.width, &wo) != 0)
        return fail("write");
    slfm_projector_free(p);
    slfm_psf_free(psf);
    free(vlist);
    free(z);
    free(kern);
    free(vol);
    free(meas);
    free(fwd);
    free(bwd);
    slfm_tiff_info_free(&ki);
    slfm_tiff_info_free(&vi);
    slfm_tiff_info_free(&mi);
    return 0;
}
