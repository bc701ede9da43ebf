/* Bounded store of OTFs (the padded FFTs of PSF kernels) for the projector; internal to recon/.
 *
 * Entries are keyed by an integer in [0, nkeys) (the projector uses class * ndepths + depth) and are
 * spectra of entry_len complex floats. The byte budget is split into
 *   - a pinned part, filled first-come and never evicted: the best any policy can do for the cyclic
 *     and random access patterns of RL (every view in turn) and training (random view subsets), where
 *     LRU would evict exactly what is needed next;
 *   - a small FIFO ring (one class's worth of depths, when everything does not fit) that keeps the
 *     most recently computed OTFs, so that a back projection right after a forward projection of the
 *     same views (each RL update, each training step) finds them.
 * Ring buffers change owner by pointer swap with the caller's scratch buffers, never by copying.
 * Not thread-safe: the projector calls it from one thread and computes the OTFs in parallel.
 */
#ifndef SLFM_RECON_OTF_CACHE_H
#define SLFM_RECON_OTF_CACHE_H

#include <fftw3.h>
#include <stddef.h>

typedef struct {
    size_t entry_len;        /* complex floats per entry (a multiple of 8: 64-byte aligned entries) */
    int nkeys;
    int pinned_cap, pinned_used;
    fftwf_complex *pinned;   /* [pinned_cap][entry_len], pages touched only when filled */
    int *pinned_slot;        /* [nkeys], -1 when absent */
    int ring_cap, ring_next;
    fftwf_complex **ring;    /* [ring_cap] buffers */
    fftwf_complex *ring_arena;
    int *ring_key;           /* [ring_cap], -1 when empty */
    int *ring_slot;          /* [nkeys], -1 when absent */
    long long hits, misses;
} slfm_otf_cache;

/* Sizes the cache for nkeys entries within budget bytes (pinned + ring; see above for the split),
 * ring_want the ring size wanted when not everything fits. */
int slfm_otf_cache_init(slfm_otf_cache *c, int nkeys, size_t entry_len, size_t budget, int ring_want);
void slfm_otf_cache_free(slfm_otf_cache *c);

/* The cached entry, or NULL. Counts a hit or a miss. */
fftwf_complex *slfm_otf_cache_lookup(slfm_otf_cache *c, int key);

/* A pinned slot for key (to be filled by the caller before the next lookup of key), or NULL when the
 * pinned part is full. */
fftwf_complex *slfm_otf_cache_pin(slfm_otf_cache *c, int key);

/* Puts *buf (filled with key's OTF) into the ring, evicting the oldest entry, whose buffer is returned
 * in *buf. No-op when the ring is empty (ring_cap 0). */
void slfm_otf_cache_ring_insert(slfm_otf_cache *c, int key, fftwf_complex **buf);

size_t slfm_otf_cache_bytes_used(const slfm_otf_cache *c);
size_t slfm_otf_cache_bytes_limit(const slfm_otf_cache *c);

#endif
