/* Shared PSFs (see psf_shared.h). */
#include "daemon/psf_shared.h"

#include "daemon/psf_cache.h"
#include "recon/error.h"

#include <pthread.h>
#include <stdio.h>
#include <string.h>
#include <time.h>

#define ENTRIES 4

typedef struct {
    bool used, busy;     /* busy: being loaded or generated */
    uint64_t key;
    char dir[1024];
    slfm_psf *psf;
    int refs;
    uint64_t released;   /* release order, for keeping the most recent */
    char path[1200];
} entry;

static pthread_mutex_t lock = PTHREAD_MUTEX_INITIALIZER;
static pthread_cond_t cond = PTHREAD_COND_INITIALIZER;
static entry table[ENTRIES];
static uint64_t release_clock;

static entry *find(uint64_t key, const char *dir)
{
    for (int i = 0; i < ENTRIES; i++)
        if (table[i].used && table[i].key == key && strcmp(table[i].dir, dir) == 0)
            return &table[i];
    return NULL;
}

#define KEEP_BYTES (512u << 20)

/* Frees unreferenced PSFs except the most recently released one (if small); lock held. */
static void trim(bool keep_one)
{
    int keep = -1;
    for (int i = 0; i < ENTRIES && keep_one; i++)
        if (table[i].used && !table[i].busy && table[i].refs == 0 && table[i].psf->data_len * sizeof(float) < KEEP_BYTES &&
            (keep < 0 || table[i].released > table[keep].released))
            keep = i;
    for (int i = 0; i < ENTRIES; i++)
        if (table[i].used && !table[i].busy && table[i].refs == 0 && i != keep) {
            slfm_psf_free(table[i].psf);
            memset(&table[i], 0, sizeof table[i]);
        }
}

int slfmd_psf_acquire(const slfm_optics *o, const slfm_psf_options *opt, const char *dir,
                      const slfm_progress *progress, const slfm_psf **out, bool *was_cached, char *path, size_t cap)
{
    *out = NULL;
    *was_cached = false;
    uint64_t key = psf_cache_key(o, opt);
    pthread_mutex_lock(&lock);
    entry *e;
    while ((e = find(key, dir)) && e->busy) {
        /* Another stage is making it: wait, keeping our caller's watchdog fed. */
        struct timespec ts;
        clock_gettime(CLOCK_REALTIME, &ts);
        ts.tv_nsec += 200000000;
        if (ts.tv_nsec >= 1000000000) {
            ts.tv_sec++;
            ts.tv_nsec -= 1000000000;
        }
        pthread_cond_timedwait(&cond, &lock, &ts);
        pthread_mutex_unlock(&lock);
        /* Our caller may be cancelled meanwhile (a shutdown): it must not wait for the other stage's
         * PSF, nor make its own once that one was cancelled too. */
        if (slfm_progress_report(progress, 0, 1, "waiting for the PSF another stage is making"))
            return slfm_fail("psf: cancelled while waiting for the PSF another stage is making");
        pthread_mutex_lock(&lock);
    }
    if (e) {
        e->refs++;
        *out = e->psf;
        *was_cached = true;
        if (path)
            snprintf(path, cap, "%s", e->path);
        pthread_mutex_unlock(&lock);
        return 0;
    }
    trim(true);
    for (int i = 0; i < ENTRIES && !e; i++)
        if (!table[i].used)
            e = &table[i];
    if (!e) {
        pthread_mutex_unlock(&lock);
        return slfm_fail("psf: %d PSFs are in use at once", ENTRIES);
    }
    e->used = e->busy = true;
    e->key = key;
    snprintf(e->dir, sizeof e->dir, "%s", dir);
    pthread_mutex_unlock(&lock);
    slfm_psf *psf = NULL;
    bool cached = false;
    char file[1200];
    int rc = psf_cache_get(o, opt, dir, true, progress, &psf, &cached, file, sizeof file);
    pthread_mutex_lock(&lock);
    if (rc < 0) {
        memset(e, 0, sizeof *e);
    } else {
        /* The centroid table stays the generated one (the light's, recon/psf.h): the file stores it and
         * a load returns it as is, so a daemon that generated the PSF and one that loaded it agree. */
        e->busy = false;
        e->psf = psf;
        e->refs = 1;
        snprintf(e->path, sizeof e->path, "%s", file);
        *out = psf;
        *was_cached = cached;
        if (path)
            snprintf(path, cap, "%s", file);
    }
    pthread_cond_broadcast(&cond);
    pthread_mutex_unlock(&lock);
    return rc;
}

void slfmd_psf_release(const slfm_psf *psf)
{
    if (!psf)
        return;
    pthread_mutex_lock(&lock);
    for (int i = 0; i < ENTRIES; i++)
        if (table[i].used && table[i].psf == psf) {
            table[i].refs--;
            table[i].released = ++release_clock;
        }
    trim(true);
    pthread_mutex_unlock(&lock);
}

void slfmd_psf_shared_clear(void)
{
    pthread_mutex_lock(&lock);
    trim(false);
    pthread_mutex_unlock(&lock);
}
