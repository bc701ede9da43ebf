/* The instruction-set levels the convolution kernels are built for (runtime dispatch: recon/conv2d.h and
 * recon/conv3d.h pick the best the CPU supports, each with its own override). One definition, so both headers
 * can be included together. */
#ifndef SLFM_RECON_ISA_H
#define SLFM_RECON_ISA_H

typedef enum {
    SLFM_ISA_GENERIC = 0,
    SLFM_ISA_AVX2 = 1,
    SLFM_ISA_AVX512 = 2,
} slfm_isa;

#endif
