#include "recon/mla.h"

#include "recon/error.h"

#include <math.h>
#include <stdlib.h>

int slfm_mla_init(slfm_mla *m, const slfm_optics *o)
{
    m->period = o->nnum * o->oversampling;
    m->dx_um = o->mla_pitch_um / m->period;
    m->circular = o->lenslet == SLFM_LENSLET_CIRCULAR;
    const int p = m->period;
    m->phase = malloc(sizeof *m->phase * (size_t)p);
    m->open = malloc((size_t)p * p);
    if (!m->phase || !m->open) {
        slfm_mla_free(m);
        return slfm_fail("mla: out of memory");
    }
    const double k0 = 2 * M_PI / o->wavelength_um, radius = o->mla_pitch_um / 2;
    for (int j = 0; j < p; j++) {
        double x = (j - p / 2) * m->dx_um;
        m->phase[j] = (float complex)cexp(-I * k0 * x * x / (2 * o->mla_focal_um));
    }
    for (int y = 0; y < p; y++)
        for (int x = 0; x < p; x++) {
            double dy = (y - p / 2) * m->dx_um, dx = (x - p / 2) * m->dx_um;
            m->open[y * p + x] = !m->circular || dy * dy + dx * dx <= radius * radius;
        }
    return 0;
}

void slfm_mla_free(slfm_mla *m)
{
    free(m->phase);
    free(m->open);
    m->phase = NULL;
    m->open = NULL;
}
