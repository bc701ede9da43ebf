#include "sim/aberration.h"

#include "recon/error.h"
#include "recon/rng.h"

#include <math.h>
#include <stdio.h>
#include <string.h>

int slfm_zernike_noll_order(int j)
{
    return (int)floor((sqrt(8.0 * j - 7.0) - 1.0) / 2.0 + 1e-9);
}

int slfm_aberration_random(double rms_waves, uint64_t seed, double zernike[SLFM_ZERNIKE_MAX + 1])
{
    memset(zernike, 0, sizeof(double) * (SLFM_ZERNIKE_MAX + 1));
    if (!isfinite(rms_waves) || rms_waves < 0 || rms_waves > 10)
        return slfm_fail("aberration: RMS %g waves must be in [0, 10]", rms_waves);
    if (rms_waves == 0)
        return 0;
    slfm_rng root, r;
    slfm_rng_seed(&root, seed);
    r = slfm_rng_fork(&root, 0x7a65726e696b65ull); /* "zernike" */
    double ss = 0;
    for (int j = SLFM_ABERRATION_FIRST_NOLL; j <= SLFM_ABERRATION_LAST_NOLL; j++) {
        zernike[j] = slfm_rng_normal(&r) / slfm_zernike_noll_order(j);
        ss += zernike[j] * zernike[j];
    }
    const double k = ss > 0 ? rms_waves / sqrt(ss) : 0;
    for (int j = SLFM_ABERRATION_FIRST_NOLL; j <= SLFM_ABERRATION_LAST_NOLL; j++)
        zernike[j] *= k;
    return 0;
}

double slfm_aberration_rms(const double zernike[SLFM_ZERNIKE_MAX + 1])
{
    double ss = 0;
    for (int j = 2; j <= SLFM_ZERNIKE_MAX; j++)
        ss += zernike[j] * zernike[j];
    return sqrt(ss);
}

json_t *slfm_aberration_to_json(const double zernike[SLFM_ZERNIKE_MAX + 1])
{
    json_t *noll = json_object();
    for (int j = 1; j <= SLFM_ZERNIKE_MAX; j++)
        if (zernike[j] != 0) {
            char key[16];
            snprintf(key, sizeof key, "%d", j);
            json_object_set_new(noll, key, json_real(zernike[j]));
        }
    return json_pack("{s:f, s:o}", "rms_waves", slfm_aberration_rms(zernike), "noll", noll);
}
