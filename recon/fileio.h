/* Whole-file reads and atomic writes.
 *
 * Every file slfm writes goes through a temporary name in the same directory, is fsync'ed, then renamed
 * over the destination, so a reader (or a crash) sees the old file or the new one, never a torn one.
 */
#ifndef SLFM_RECON_FILEIO_H
#define SLFM_RECON_FILEIO_H

#include <stddef.h>

/* Fills `tmp` (capacity `cap`) with a unique temporary path next to `path`. Returns 0 or -1. */
int slfm_atomic_temp_path(const char *path, char *tmp, size_t cap);

/* fsyncs `tmp`, renames it to `path`, fsyncs the directory. On failure removes `tmp`. */
int slfm_atomic_commit(const char *tmp, const char *path);

/* Removes a temporary file after a failed write (ignores errors). */
void slfm_atomic_abort(const char *tmp);

/* Writes `len` bytes atomically. */
int slfm_write_file_atomic(const char *path, const void *data, size_t len);

/* Reads a whole file into a malloc'd buffer (NUL-terminated for convenience; *len excludes the NUL).
 * Fails if the file is larger than max_bytes. The caller frees *data. */
int slfm_read_file(const char *path, size_t max_bytes, char **data, size_t *len);

/* Creates a directory and its parents (mode 0755); existing directories are fine. */
int slfm_mkdir_p(const char *path);

#endif
