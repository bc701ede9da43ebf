/* A disk cache of generated PSFs keyed by a hash of everything that determines them (optics, view
 * radius, threshold, pupil aberration, cache format), so repeated `slfm sim` / `slfm demo` runs (and the
 * daemon on first use) generate a PSF once. Files: <dir>/psf-<16 hex digits>.tif, written atomically.
 * Default directory: $SLFM_CACHE_DIR, else $XDG_CACHE_HOME/slfm, else $HOME/.cache/slfm. */
#ifndef SLFM_DAEMON_PSF_CACHE_H
#define SLFM_DAEMON_PSF_CACHE_H

#include "recon/progress.h"
#include "recon/psf.h"

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

uint64_t psf_cache_key(const slfm_optics *o, const slfm_psf_options *opt);

/* Fills dir (capacity cap) with the default cache directory. */
int psf_cache_default_dir(char *dir, size_t cap);

/* Loads the cached PSF for (o, opt) from dir, or generates it (reporting progress) and stores it there.
 * dir NULL: the default. *was_cached tells which happened; path (capacity cap, may be NULL) receives the
 * file. A cache file that fails to load or does not match is regenerated. Failing to store is a warning. */
int psf_cache_get(const slfm_optics *o, const slfm_psf_options *opt, const char *dir, bool use_cache,
                  const slfm_progress *progress, slfm_psf **out, bool *was_cached, char *path, size_t cap);

#endif
