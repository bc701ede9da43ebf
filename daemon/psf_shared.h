/* The PSFs the daemon's stages and simulator use, shared: each PSF (keyed like daemon/psf_cache.h: a
 * hash of the optics, view radius, threshold and pupil) is loaded from the state directory's cache or
 * generated once, even when several stages ask at the same moment (the later ones wait, beating their
 * progress callback, and get the same object; a waiter whose callback asks to cancel returns -1 at once), and stays in memory while anyone holds it (plus the most
 * recently released one if it is under 512 MB, for the next configuration). Read-only once returned. */
#ifndef SLFM_DAEMON_PSF_SHARED_H
#define SLFM_DAEMON_PSF_SHARED_H

#include "recon/progress.h"
#include "recon/psf.h"

#include <stdbool.h>
#include <stddef.h>

/* dir: the cache directory (<state_dir>/psf). *was_cached: loaded (from memory or the file) rather than
 * generated now. path (may be NULL) receives the cache file. Release with slfmd_psf_release. */
int slfmd_psf_acquire(const slfm_optics *o, const slfm_psf_options *opt, const char *dir,
                      const slfm_progress *progress, const slfm_psf **out, bool *was_cached, char *path, size_t cap);
void slfmd_psf_release(const slfm_psf *psf); /* NULL is fine */
/* Frees every PSF nobody holds (the daemon's core calls it when it ends). */
void slfmd_psf_shared_clear(void);

#endif
