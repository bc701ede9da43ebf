/* SIMD kernels of recon/conv2d.c, instantiated once per instruction set. The includer defines:
 *   SFX          function-name suffix
 *   VW           floats per vector
 *   VF           the vector type
 *   VLOAD(p), VLOAD_PART(p, n), VSTORE(p, v), VSTORE_PART(p, v, n), VSET1(x), VZERO(), VFMA(a, b, c)
 *                (a * b + c), VRELU(v), VHSUM(v)
 *   CO_WIDE, NX_WIDE   register block (output channels x row vectors) for layers with cout >= CO_WIDE
 *   NX_NARROW          row vectors for the one-output-channel kernel (cout < CO_WIDE)
 *   DW_CO              output channels per weight-gradient block
 * and wraps the include in the matching target pragma. */

#define CAT2(a, b) a##b
#define CAT(a, b) CAT2(a, b)
#define FN(name) CAT(name, SFX)

/* One register block: co_b output channels (compile-time after inlining) x nx vectors of one output
 * row starting at column x0, over every input channel and tap. */
static inline __attribute__((always_inline)) void FN(conv_block_)(
    const float *stage, int stage_rows, int sw, int r, int x0, int w, int cin, int k, const float *wp,
    const float *bias, float *out, size_t out_cstride, int cout_left, int relu, const int co_b, const int nx)
{
    VF acc[CO_WIDE > 1 ? CO_WIDE : 1][NX_NARROW > NX_WIDE ? NX_NARROW : NX_WIDE];
    const int kk = k * k;
#pragma GCC unroll 16
    for (int co = 0; co < co_b; co++) {
        const VF b = VSET1(bias[co]);
#pragma GCC unroll 16
        for (int xv = 0; xv < nx; xv++)
            acc[co][xv] = b;
    }
    for (int ci = 0; ci < cin; ci++) {
        const float *s = stage + ((size_t)ci * stage_rows + r) * sw + x0;
        const float *wc = wp + (size_t)ci * kk * co_b;
        for (int ky = 0; ky < k; ky++) {
            const float *row = s + (size_t)ky * sw;
            for (int kx = 0; kx < k; kx++) {
                VF v[NX_NARROW > NX_WIDE ? NX_NARROW : NX_WIDE];
#pragma GCC unroll 16
                for (int xv = 0; xv < nx; xv++)
                    v[xv] = VLOAD(row + kx + xv * VW);
                const float *wt = wc + (ky * k + kx) * co_b;
#pragma GCC unroll 16
                for (int co = 0; co < co_b; co++) {
                    const VF b = VSET1(wt[co]);
#pragma GCC unroll 16
                    for (int xv = 0; xv < nx; xv++)
                        acc[co][xv] = VFMA(b, v[xv], acc[co][xv]);
                }
            }
        }
    }
    const int co_n = cout_left < co_b ? cout_left : co_b;
#pragma GCC unroll 16
    for (int co = 0; co < co_b; co++) {
        if (co >= co_n)
            break;
        float *o = out + (size_t)co * out_cstride + x0;
#pragma GCC unroll 16
        for (int xv = 0; xv < nx; xv++) {
            VF a = relu ? VRELU(acc[co][xv]) : acc[co][xv];
            const int valid = w - (x0 + xv * VW);
            if (valid >= VW)
                VSTORE(o + xv * VW, a);
            else
                VSTORE_PART(o + xv * VW, a, valid);
        }
    }
}

/* The vectors of one output row of one channel block, in chunks of the widest block that fits. */
static void FN(conv_row_)(const float *stage, int stage_rows, int sw, int r, int w, int cin, int k,
                          const float *wp, const float *bias, float *out, size_t out_cstride, int cout_left,
                          int relu, int co_b)
{
    const int nvec = (w + VW - 1) / VW;
    int v0 = 0;
    if (co_b == CO_WIDE) {
        while (v0 < nvec) {
            const int left = nvec - v0, x0 = v0 * VW;
            /* Split the remainder evenly rather than ending on a lone vector. */
            int nx = left >= NX_WIDE ? NX_WIDE : left;
            if (left > NX_WIDE && left < 2 * NX_WIDE)
                nx = (left + 1) / 2;
            switch (nx) {
#define CASE(n)                                                                                         \
    case n:                                                                                             \
        FN(conv_block_)(stage, stage_rows, sw, r, x0, w, cin, k, wp, bias, out, out_cstride, cout_left, \
                        relu, CO_WIDE, n);                                                              \
        break;
                CASE(1)
#if NX_WIDE >= 2
                CASE(2)
#endif
#if NX_WIDE >= 3
                CASE(3)
#endif
#if NX_WIDE >= 4
                CASE(4)
#endif
#undef CASE
            default: break;
            }
            v0 += nx;
        }
    } else {
        while (v0 < nvec) {
            const int left = nvec - v0, x0 = v0 * VW;
            int nx = left >= NX_NARROW ? NX_NARROW : left;
            switch (nx) {
#define CASE(n)                                                                                         \
    case n:                                                                                             \
        FN(conv_block_)(stage, stage_rows, sw, r, x0, w, cin, k, wp, bias, out, out_cstride, cout_left, \
                        relu, 1, n);                                                                    \
        break;
                CASE(1)
                CASE(2)
                CASE(3)
                CASE(4)
#if NX_NARROW >= 6
                CASE(5)
                CASE(6)
#endif
#if NX_NARROW >= 8
                CASE(7)
                CASE(8)
#endif
#undef CASE
            default: break;
            }
            v0 += nx;
        }
    }
}

/* Output row y (y0 <= y < y1) of channel co goes to out + (y - y0) * out_rstride + co * out_cstride. */
static void FN(conv_run_)(const slfm_conv2d_plan *p, const float *in_a, int ca, const float *in_b, int h,
                          int w, float *out, size_t out_cstride, size_t out_rstride, int flags, float *scratch,
                          int y0, int y1)
{
    const int k = p->k, pad = k / 2, cin = p->cin, co_b = p->co_block;
    const int sw = conv_stage_width(w, VW);
    const int stage_rows = CONV_BAND_ROWS + 2 * pad;
    const int nblocks = (p->cout + co_b - 1) / co_b;
    const int relu = (flags & SLFM_CONV_RELU) != 0;
    for (int yb = y0; yb < y1; yb += CONV_BAND_ROWS) {
        const int nr = y1 - yb < CONV_BAND_ROWS ? y1 - yb : CONV_BAND_ROWS;
        conv_stage_rows(in_a, ca, in_b, cin, h, w, pad, yb, nr + 2 * pad, stage_rows, sw, scratch);
        for (int r = 0; r < nr; r++) {
            const int y = yb + r;
            for (int b = 0; b < nblocks; b++) {
                const float *wp = p->packed + (size_t)b * cin * k * k * co_b;
                FN(conv_row_)(scratch, stage_rows, sw, r, w, cin, k, wp, p->bias + (size_t)b * co_b,
                              out + (size_t)b * co_b * out_cstride + (size_t)(y - y0) * out_rstride, out_cstride,
                              p->cout - b * co_b, relu, co_b);
            }
        }
    }
}

/* The same on an input that is already laid out as a stage: [cin][h + 2][sw], sample (y, x) at row y + 1,
 * column x + 1, zeros around (no copy). */
static void FN(conv_run_padded_)(const slfm_conv2d_plan *p, const float *in, int h, int w, int sw, float *out,
                                 size_t out_cstride, size_t out_rstride, int flags, int y0, int y1)
{
    const int k = p->k, cin = p->cin, co_b = p->co_block;
    const int nblocks = (p->cout + co_b - 1) / co_b;
    const int relu = (flags & SLFM_CONV_RELU) != 0;
    /* For k = 3 output row y reads rows y .. y + 2 of the padded planes; for k = 1 row y + 1, column
     * offset 1: start one row and one column in. */
    const float *base = k == 3 ? in : in + sw + 1;
    for (int y = y0; y < y1; y++)
        for (int b = 0; b < nblocks; b++) {
            const float *wp = p->packed + (size_t)b * cin * k * k * co_b;
            FN(conv_row_)(base, h + 2, sw, y, w, cin, k, wp, p->bias + (size_t)b * co_b,
                          out + (size_t)b * co_b * out_cstride + (size_t)(y - y0) * out_rstride, out_cstride,
                          p->cout - b * co_b, relu, co_b);
        }
}

/* dw[co][ci][ky][kx] += sum_{y,x} dy[co][y][x] in[ci][y + ky - pad][x + kx - pad] for a block of
 * output channels, over the whole staged input [cin][h + 2 pad][sw]. */
static inline __attribute__((always_inline)) void FN(dw_block_)(const float *stage, int sw, int h, int w,
                                                                 int ci, int k, const float *dy, size_t plane,
                                                                 float *dw, size_t dw_co_stride, const int co_b)
{
    VF acc[DW_CO][9];
    const int kk = k * k;
#pragma GCC unroll 9
    for (int c = 0; c < co_b; c++)
#pragma GCC unroll 9
        for (int t = 0; t < 9; t++)
            acc[c][t] = VZERO();
    const float *s = stage + (size_t)ci * (h + k - 1) * sw;
    for (int y = 0; y < h; y++) {
        for (int x0 = 0; x0 < w; x0 += VW) {
            const int valid = w - x0;
            VF d[DW_CO];
#pragma GCC unroll 9
            for (int c = 0; c < co_b; c++) {
                const float *src = dy + (size_t)c * plane + (size_t)y * w + x0;
                d[c] = valid >= VW ? VLOAD(src) : VLOAD_PART(src, valid);
            }
            if (k == 3) {
#pragma GCC unroll 3
                for (int ky = 0; ky < 3; ky++)
#pragma GCC unroll 3
                    for (int kx = 0; kx < 3; kx++) {
                        const VF v = VLOAD(s + (size_t)(y + ky) * sw + x0 + kx);
#pragma GCC unroll 9
                        for (int c = 0; c < co_b; c++)
                            acc[c][ky * 3 + kx] = VFMA(d[c], v, acc[c][ky * 3 + kx]);
                    }
            } else {
                const VF v = VLOAD(s + (size_t)y * sw + x0);
#pragma GCC unroll 9
                for (int c = 0; c < co_b; c++)
                    acc[c][0] = VFMA(d[c], v, acc[c][0]);
            }
        }
    }
#pragma GCC unroll 9
    for (int c = 0; c < co_b; c++)
        for (int t = 0; t < kk; t++)
            dw[(size_t)c * dw_co_stride + t] += VHSUM(acc[c][t]);
}

static void FN(conv_dw_)(int cin, int cout, int k, const float *in_a, int ca, const float *in_b, int h, int w,
                         const float *dy, float *dw, float *db, float *scratch)
{
    const int pad = k / 2, sw = conv_stage_width(w, VW);
    const size_t plane = (size_t)h * w;
    conv_stage_rows(in_a, ca, in_b, cin, h, w, pad, 0, h + 2 * pad, h + 2 * pad, sw, scratch);
    const size_t co_stride = (size_t)cin * k * k;
    int co = 0;
    for (; co + DW_CO <= cout; co += DW_CO)
        for (int ci = 0; ci < cin; ci++)
            FN(dw_block_)(scratch, sw, h, w, ci, k, dy + (size_t)co * plane, plane,
                          dw + co * co_stride + (size_t)ci * k * k, co_stride, DW_CO);
    for (; co < cout; co++)
        for (int ci = 0; ci < cin; ci++)
            FN(dw_block_)(scratch, sw, h, w, ci, k, dy + (size_t)co * plane, plane,
                          dw + co * co_stride + (size_t)ci * k * k, co_stride, 1);
    if (db)
        for (int c = 0; c < cout; c++) {
            double sum = 0;
            const float *d = dy + (size_t)c * plane;
            for (size_t i = 0; i < plane; i++)
                sum += d[i];
            db[c] += (float)sum;
        }
}


/* TW-Net's tail on the sub-resolution grid: PixelShuffle(3) of E [9c][..] followed by a 3x3
 * convolution to one channel, for one sub-row Y. e_rows[0..2] are rows Y-1, Y, Y+1 of E (channel stride
 * cstride, sample x at column x + 1, zeros at column 0 and from column w + 1). For sub-pixel (a, b) of
 * the output, tap (dy, dx) of channel ch reads shuffled row 3Y + a + dy - 1 and column 3X + b + dx - 1,
 * i.e. E channel 9 ch + 3 a' + b' at sub-row Y + oy, column X + ox with a + dy - 1 = 3 oy + a' and
 * b + dx - 1 = 3 ox + b'. Each of the 25 distinct (oy a', ox b') loads feeds every output it reaches
 * with the nine weights of the channel kept in registers. out[9][w] (no bias). */
static inline __attribute__((always_inline)) void FN(shuffle3_block_)(int c, const float *const *e_rows,
                                                                       size_t cstride, int x0, int w,
                                                                       const float *weight, float *out,
                                                                       const int nx)
{
    VF acc[9][2];
#pragma GCC unroll 9
    for (int o = 0; o < 9; o++)
#pragma GCC unroll 2
        for (int xv = 0; xv < nx; xv++)
            acc[o][xv] = VZERO();
    for (int ch = 0; ch < c; ch++) {
        VF wv[9];
#pragma GCC unroll 9
        for (int t = 0; t < 9; t++)
            wv[t] = VSET1(weight[ch * 9 + t]);
#pragma GCC unroll 5
        for (int A = -1; A <= 3; A++) {
            const int oy = A < 0 ? -1 : A / 3, ap = A - 3 * oy;
#pragma GCC unroll 5
            for (int B = -1; B <= 3; B++) {
                const int ox = B < 0 ? -1 : B / 3, bp = B - 3 * ox;
                const float *src = e_rows[oy + 1] + (size_t)(ch * 9 + ap * 3 + bp) * cstride + 1 + ox + x0;
                VF v[2];
#pragma GCC unroll 2
                for (int xv = 0; xv < nx; xv++)
                    v[xv] = VLOAD(src + xv * VW);
#pragma GCC unroll 3
                for (int a = 0; a < 3; a++) {
                    const int dy = A - a + 1;
                    if (dy < 0 || dy > 2)
                        continue;
#pragma GCC unroll 3
                    for (int b = 0; b < 3; b++) {
                        const int dx = B - b + 1;
                        if (dx < 0 || dx > 2)
                            continue;
#pragma GCC unroll 2
                        for (int xv = 0; xv < nx; xv++)
                            acc[a * 3 + b][xv] = VFMA(wv[dy * 3 + dx], v[xv], acc[a * 3 + b][xv]);
                    }
                }
            }
        }
    }
#pragma GCC unroll 9
    for (int o = 0; o < 9; o++)
#pragma GCC unroll 2
        for (int xv = 0; xv < nx; xv++) {
            const int valid = w - (x0 + xv * VW);
            if (valid >= VW)
                VSTORE(out + (size_t)o * w + x0 + xv * VW, acc[o][xv]);
            else
                VSTORE_PART(out + (size_t)o * w + x0 + xv * VW, acc[o][xv], valid);
        }
}

static void FN(shuffle3_row_)(int c, const float *const *e_rows, size_t cstride, int w, const float *weight,
                              float *out)
{
    const int nvec = (w + VW - 1) / VW;
    int v0 = 0;
    for (; v0 + 2 <= nvec; v0 += 2)
        FN(shuffle3_block_)(c, e_rows, cstride, v0 * VW, w, weight, out, 2);
    if (v0 < nvec)
        FN(shuffle3_block_)(c, e_rows, cstride, v0 * VW, w, weight, out, 1);
}

#undef FN
#undef CAT
#undef CAT2
