/* The microlens array at the native image plane, sampled on the PSF's fine grid.
 *
 *   T(x) = sum_mn A(x - c_mn) exp(-i k0 |x - c_mn|^2 / (2 f_ml)),   k0 = 2 pi / lambda,
 *
 * lenslet centres c_mn = pitch (m, n) with one lenslet centred on the optical axis; A is the lenslet
 * aperture: the whole square cell (fill factor 1) or the inscribed disc of diameter pitch. The fine
 * grid has `period` = nnum * oversampling samples per lenslet (odd), so every sample belongs to exactly
 * one lenslet and the lenslet centre falls on a sample. T(y, x) = phase[cy] phase[cx] open[cy][cx] with
 * (cy, cx) the sample's position within its cell (slfm_mla_cell). Point-sampled (no edge averaging).
 */
#ifndef SLFM_RECON_MLA_H
#define SLFM_RECON_MLA_H

#include "recon/optics.h"

#include <complex.h>
#include <stdbool.h>

typedef struct {
    int period;            /* fine samples per lenslet, odd */
    double dx_um;          /* fine sample at the MLA plane (image side), micrometres */
    bool circular;
    float complex *phase;  /* [period]: exp(-i k0 x^2 / (2 f_ml)), x = (j - period/2) dx */
    unsigned char *open;   /* [period][period]: 1 where the cell transmits */
} slfm_mla;

int slfm_mla_init(slfm_mla *m, const slfm_optics *o);
void slfm_mla_free(slfm_mla *m);

/* Index within its lenslet cell (0 .. period-1, centre period/2) of the sample at `offset` fine samples
 * from the optical axis. */
static inline int slfm_mla_cell(const slfm_mla *m, int offset)
{
    int p = m->period, j = (offset + p / 2) % p;
    return j < 0 ? j + p : j;
}

#endif
