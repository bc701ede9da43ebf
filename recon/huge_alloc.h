/* Large buffers (OTF caches, stacks of spectra) that the kernel may back with transparent huge pages:
 * 2 MiB-aligned and advised MADV_HUGEPAGE, which cuts page faults on first touch (~1.5x cheaper on
 * the build VM) and TLB misses when the projector streams gigabytes of OTFs. Contents are
 * uninitialised; release with free(). NULL when out of memory. */
#ifndef SLFM_RECON_HUGE_ALLOC_H
#define SLFM_RECON_HUGE_ALLOC_H

#include <stddef.h>

void *slfm_huge_alloc(size_t bytes);

#endif
