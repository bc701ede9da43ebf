#include "daemon/psf_cache.h"

#include "recon/error.h"
#include "recon/fileio.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

static uint64_t fnv1a(uint64_t h, const void *data, size_t len)
{
    const unsigned char *p = data;
    for (size_t i = 0; i < len; i++) {
        h ^= p[i];
        h *= 0x100000001b3ull;
    }
    return h;
}

uint64_t psf_cache_key(const slfm_optics *o, const slfm_psf_options *opt)
{
    slfm_optics anon = *o;
    memset(anon.preset, 0, sizeof anon.preset); /* a preset and the same custom optics share a PSF */
    char *json = slfm_optics_to_json(&anon);
    uint64_t h = fnv1a(0xcbf29ce484222325ull, "slfm-psf-cache-1", 16);
    if (json) {
        h = fnv1a(h, json, strlen(json));
        free(json);
    }
    char buf[64];
    snprintf(buf, sizeof buf, "|r%.17g|t%.17g", opt->view_radius, opt->threshold);
    h = fnv1a(h, buf, strlen(buf));
    for (int j = 1; j <= SLFM_ZERNIKE_MAX; j++) {
        snprintf(buf, sizeof buf, "|z%d:%.17g", j, opt->zernike_waves[j]);
        h = fnv1a(h, buf, strlen(buf));
    }
    return h;
}

int psf_cache_default_dir(char *dir, size_t cap)
{
    const char *env = getenv("SLFM_CACHE_DIR"), *xdg = getenv("XDG_CACHE_HOME"), *home = getenv("HOME");
    int n;
    if (env && *env)
        n = snprintf(dir, cap, "%s", env);
    else if (xdg && *xdg)
        n = snprintf(dir, cap, "%s/slfm", xdg);
    else if (home && *home)
        n = snprintf(dir, cap, "%s/.cache/slfm", home);
    else
        n = snprintf(dir, cap, "/tmp/slfm-cache-%ld", (long)getuid());
    if (n < 0 || (size_t)n >= cap)
        return slfm_fail("psf cache: directory name too long");
    return 0;
}

static bool psf_matches(const slfm_psf *psf, const slfm_optics *o, const slfm_psf_options *opt)
{
    if (!slfm_optics_equal(&psf->optics, o))
        return false;
    const double r = opt->view_radius < 0 ? o->view_radius : opt->view_radius;
    if (psf->nviews != slfm_views_select(o->nnum, r, NULL, 0))
        return false;
    for (int j = 1; j <= SLFM_ZERNIKE_MAX; j++)
        if (psf->zernike_waves[j] != opt->zernike_waves[j])
            return false;
    return true;
}

int psf_cache_get(const slfm_optics *o, const slfm_psf_options *opt, const char *dir, bool use_cache,
                  const slfm_progress *progress, slfm_psf **out, bool *was_cached, char *path, size_t cap)
{
    *out = NULL;
    *was_cached = false;
    char dbuf[4096], file[4200];
    if (!dir) {
        if (psf_cache_default_dir(dbuf, sizeof dbuf) != 0)
            return -1;
        dir = dbuf;
    }
    snprintf(file, sizeof file, "%s/psf-%016llx.tif", dir, (unsigned long long)psf_cache_key(o, opt));
    if (path)
        snprintf(path, cap, "%s", use_cache ? file : "(generated, not cached)");
    if (use_cache && access(file, R_OK) == 0) {
        slfm_psf *psf;
        if (slfm_psf_load(file, &psf) == 0) {
            if (psf_matches(psf, o, opt)) {
                *out = psf;
                *was_cached = true;
                return 0;
            }
            slfm_psf_free(psf);
            slfm_warn("psf cache: %s does not match the optics; regenerating", file);
        } else {
            slfm_warn("psf cache: %s: %s; regenerating", file, slfm_error());
        }
    }
    slfm_psf *psf;
    if (slfm_psf_generate(o, opt, progress, &psf) != 0)
        return slfm_error_prefix("psf");
    if (use_cache) {
        if (slfm_mkdir_p(dir) != 0 || slfm_psf_save(psf, file) != 0)
            slfm_warn("psf cache: could not store %s: %s", file, slfm_error());
    }
    *out = psf;
    return 0;
}
