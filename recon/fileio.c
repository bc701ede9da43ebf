#include "recon/fileio.h"

#include "recon/error.h"

#include <errno.h>
#include <fcntl.h>
#include <libgen.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <time.h>
#include <unistd.h>

int slfm_atomic_temp_path(const char *path, char *tmp, size_t cap)
{
    static atomic_uint counter;
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    unsigned serial = atomic_fetch_add(&counter, 1u);
    int n = snprintf(tmp, cap, "%s.tmp-%ld-%u-%lx", path, (long)getpid(), serial,
                     (unsigned long)ts.tv_nsec);
    if (n < 0 || (size_t)n >= cap)
        return slfm_fail("%s: path too long for a temporary name", path);
    return 0;
}

static int fsync_path(const char *path, int flags)
{
    int fd = open(path, flags | O_CLOEXEC);
    if (fd < 0)
        return -1;
    int rc = fsync(fd);
    int saved = errno;
    close(fd);
    errno = saved;
    return rc;
}

int slfm_atomic_commit(const char *tmp, const char *path)
{
    if (!tmp || !path)
        return slfm_fail("atomic commit: missing path");
    if (fsync_path(tmp, O_RDONLY) != 0) {
        slfm_fail_errno("%s: fsync", tmp);
        unlink(tmp);
        return -1;
    }
    if (rename(tmp, path) != 0) {
        slfm_fail_errno("%s: rename from %s", path, tmp);
        unlink(tmp);
        return -1;
    }
    char *copy = strdup(path);
    if (copy) {
        /* Durability of the rename itself; failure here does not undo a completed write. */
        (void)fsync_path(dirname(copy), O_RDONLY | O_DIRECTORY);
        free(copy);
    }
    return 0;
}

void slfm_atomic_abort(const char *tmp) { (void)unlink(tmp); }

int slfm_write_file_atomic(const char *path, const void *data, size_t len)
{
    char tmp[4096];
    if (slfm_atomic_temp_path(path, tmp, sizeof tmp) != 0)
        return -1;
    int fd = open(tmp, O_WRONLY | O_CREAT | O_EXCL | O_CLOEXEC, 0644);
    if (fd < 0)
        return slfm_fail_errno("%s: create", tmp);
    const char *p = data;
    size_t left = len;
    while (left > 0) {
        ssize_t w = write(fd, p, left);
        if (w < 0) {
            if (errno == EINTR)
                continue;
            slfm_fail_errno("%s: write", path);
            close(fd);
            unlink(tmp);
            return -1;
        }
        p += w;
        left -= (size_t)w;
    }
    if (close(fd) != 0) {
        slfm_fail_errno("%s: close", path);
        unlink(tmp);
        return -1;
    }
    return slfm_atomic_commit(tmp, path);
}

int slfm_read_file(const char *path, size_t max_bytes, char **data, size_t *len)
{
    *data = NULL;
    *len = 0;
    FILE *f = fopen(path, "rb");
    if (!f)
        return slfm_fail_errno("%s: open", path);
    size_t cap = 4096, n = 0;
    char *buf = malloc(cap + 1);
    if (!buf) {
        fclose(f);
        return slfm_fail("%s: out of memory", path);
    }
    for (;;) {
        if (n == cap) {
            if (cap >= max_bytes) {
                free(buf);
                fclose(f);
                return slfm_fail("%s: larger than the limit of %zu bytes", path, max_bytes);
            }
            cap = cap * 2 > max_bytes ? max_bytes : cap * 2;
            char *grown = realloc(buf, cap + 1);
            if (!grown) {
                free(buf);
                fclose(f);
                return slfm_fail("%s: out of memory", path);
            }
            buf = grown;
        }
        size_t r = fread(buf + n, 1, cap - n, f);
        n += r;
        if (r == 0) {
            if (ferror(f)) {
                free(buf);
                fclose(f);
                return slfm_fail_errno("%s: read", path);
            }
            break;
        }
    }
    fclose(f);
    buf[n] = '\0';
    *data = buf;
    *len = n;
    return 0;
}

int slfm_mkdir_p(const char *path)
{
    char buf[4096];
    size_t n = strlen(path);
    if (n == 0 || n >= sizeof buf)
        return slfm_fail("mkdir: bad path '%s'", path);
    memcpy(buf, path, n + 1);
    for (char *p = buf + 1; *p; p++) {
        if (*p != '/')
            continue;
        *p = '\0';
        if (mkdir(buf, 0755) != 0 && errno != EEXIST)
            return slfm_fail_errno("mkdir %s", buf);
        *p = '/';
    }
    if (mkdir(buf, 0755) != 0 && errno != EEXIST)
        return slfm_fail_errno("mkdir %s", buf);
    struct stat st;
    if (stat(buf, &st) != 0 || !S_ISDIR(st.st_mode))
        return slfm_fail("mkdir %s: exists and is not a directory", buf);
    return 0;
}
