/* Information content of a volume from its measured resolution, per axial block (definition in
 * recon/metrics.h and docs/metrics.md). */
#include "recon/metrics.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

double slfm_information_block(double dx_um, double dy_um, double dz_um, double r_xy_um, double r_z_um)
{
    if (!(r_xy_um > 0) || !(r_z_um > 0))
        return 0;
    return 16.0 * dx_um * dy_um * dz_um / (r_xy_um * r_xy_um * r_z_um);
}

static int by_value(const void *a, const void *b)
{
    double p = *(const double *)a, q = *(const double *)b;
    return (p > q) - (p < q);
}

static double median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, by_value);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

int slfm_information_content(const float *volume, int depth, int height, int width, const slfm_bead_options *opt,
                             int blocks, slfm_information_result *out)
{
    memset(out, 0, sizeof *out);
    if (blocks < 1 || blocks > SLFM_INFO_MAX_BLOCKS || blocks > depth)
        return slfm_fail("information content: %d axial blocks for %d planes (need 1..%d, at most the depth)",
                         blocks, depth, SLFM_INFO_MAX_BLOCKS);
    if (depth < 7)
        return slfm_fail("information content: %d planes are too few for axial bead fits (need >= 7)", depth);
    slfm_bead_result beads;
    if (slfm_bead_fwhm(volume, depth, height, width, opt, &beads) != 0)
        return -1;
    double *lat = malloc(sizeof(double) * (size_t)(2 * beads.nbeads + 1));
    double *ax = malloc(sizeof(double) * (size_t)(beads.nbeads + 1));
    if (!lat || !ax) {
        free(lat);
        free(ax);
        slfm_bead_result_free(&beads);
        return slfm_fail("information content: out of memory");
    }
    const double dx = width * opt->voxel_um[0], dy = height * opt->voxel_um[1];
    out->blocks = blocks;
    for (int b = 0; b < blocks; b++) {
        int z0 = (int)((long long)b * depth / blocks), z1 = (int)((long long)(b + 1) * depth / blocks);
        out->z_first[b] = z0;
        out->z_count[b] = z1 - z0;
        int nl = 0, na = 0;
        for (int k = 0; k < beads.nbeads; k++) {
            const slfm_bead *bd = &beads.beads[k];
            /* The fitted centre decides the block; a centre rounding to the last plane stays inside. */
            int zc = (int)floor(bd->center[2] + 0.5);
            if (!bd->used || zc < z0 || zc >= z1)
                continue;
            lat[nl++] = bd->fwhm_um[0];
            lat[nl++] = bd->fwhm_um[1];
            ax[na++] = bd->fwhm_um[2];
        }
        out->beads[b] = na;
        if (na == 0) {
            out->blocks_unmeasured++;
            continue;
        }
        out->r_xy_um[b] = median(lat, nl);
        out->r_z_um[b] = median(ax, na);
        out->content += slfm_information_block(dx, dy, out->z_count[b] * opt->voxel_um[2], out->r_xy_um[b],
                                               out->r_z_um[b]);
    }
    free(lat);
    free(ax);
    slfm_bead_result_free(&beads);
    return 0;
}

int slfm_information_throughput(const slfm_information_result *info, double seconds, double *per_second)
{
    if (!(seconds > 0) || !isfinite(seconds))
        return slfm_fail("information throughput: time %g s must be positive", seconds);
    *per_second = info->content / seconds;
    return 0;
}
