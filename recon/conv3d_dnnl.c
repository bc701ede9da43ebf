#include "recon/conv3d_dnnl.h"

#include "recon/error.h"

#include <stdlib.h>
#include <string.h>

#ifdef SLFM_HAVE_DNNL
#include <oneapi/dnnl/dnnl.h>
#include <omp.h>

struct slfm_dnnl_conv {
    dnnl_engine_t eng;
    dnnl_stream_t stream;
    dnnl_primitive_desc_t pd;
    dnnl_primitive_t conv, reorder_in, reorder_out;
    dnnl_memory_t src_user, src, wei, bias, dst, dst_user;
    const char *impl;
};

#define TRY(call)                                                                                       \
    do {                                                                                                \
        dnnl_status_t st_ = (call);                                                                     \
        if (st_ != dnnl_success) {                                                                      \
            slfm_fail("oneDNN: %s failed (status %d)", #call, (int)st_);                               \
            goto fail;                                                                                  \
        }                                                                                               \
    } while (0)

bool slfm_dnnl_available(void) { return true; }

static int reorder_prim(dnnl_engine_t eng, dnnl_memory_t from, dnnl_memory_t to, dnnl_primitive_t *out)
{
    const dnnl_memory_desc_t *a, *b;
    dnnl_primitive_desc_t rpd = NULL;
    *out = NULL;
    TRY(dnnl_memory_get_memory_desc(from, &a));
    TRY(dnnl_memory_get_memory_desc(to, &b));
    TRY(dnnl_reorder_primitive_desc_create(&rpd, a, eng, b, eng, NULL));
    TRY(dnnl_primitive_create(out, rpd));
    dnnl_primitive_desc_destroy(rpd);
    return 0;
fail:
    if (rpd)
        dnnl_primitive_desc_destroy(rpd);
    return -1;
}

static int run_reorder(dnnl_stream_t s, dnnl_primitive_t p, dnnl_memory_t from, dnnl_memory_t to)
{
    dnnl_exec_arg_t args[2] = {{DNNL_ARG_FROM, from}, {DNNL_ARG_TO, to}};
    TRY(dnnl_primitive_execute(p, s, 2, args));
    TRY(dnnl_stream_wait(s));
    return 0;
fail:
    return -1;
}

int slfm_dnnl_conv_create(slfm_dnnl_conv **out, const float *weight, const float *bias, int cin, int cout, int D,
                          int H, int W, float slope, int depth_pad)
{
    *out = NULL;
    if (D - 2 * (1 - depth_pad) < 1)
        return slfm_fail("oneDNN: %d planes are too few", D);
    slfm_dnnl_conv *c = calloc(1, sizeof *c);
    dnnl_primitive_attr_t attr = NULL;
    dnnl_post_ops_t po = NULL;
    dnnl_memory_t wei_user = NULL;
    dnnl_primitive_t wreorder = NULL;
    if (!c)
        return slfm_fail("oneDNN: out of memory");
    TRY(dnnl_engine_create(&c->eng, dnnl_cpu, 0));
    TRY(dnnl_stream_create(&c->stream, c->eng, dnnl_stream_default_flags));
    dnnl_dims_t sd = {1, cin, D, H, W}, wd = {cout, cin, 3, 3, 3}, bd = {cout},
                dd = {1, cout, D - 2 * (1 - depth_pad), H, W};
    dnnl_dims_t strides = {1, 1, 1}, pad = {depth_pad, 1, 1};
    dnnl_memory_desc_t s_any, w_any, b_md, d_any, s_user, w_user, d_user;
    TRY(dnnl_memory_desc_init_by_tag(&s_any, 5, sd, dnnl_f32, dnnl_format_tag_any));
    TRY(dnnl_memory_desc_init_by_tag(&w_any, 5, wd, dnnl_f32, dnnl_format_tag_any));
    TRY(dnnl_memory_desc_init_by_tag(&b_md, 1, bd, dnnl_f32, dnnl_x));
    TRY(dnnl_memory_desc_init_by_tag(&d_any, 5, dd, dnnl_f32, dnnl_format_tag_any));
    TRY(dnnl_memory_desc_init_by_tag(&s_user, 5, sd, dnnl_f32, dnnl_ncdhw));
    TRY(dnnl_memory_desc_init_by_tag(&w_user, 5, wd, dnnl_f32, dnnl_oidhw));
    TRY(dnnl_memory_desc_init_by_tag(&d_user, 5, dd, dnnl_f32, dnnl_ncdhw));
    dnnl_convolution_desc_t cd;
    TRY(dnnl_convolution_forward_desc_init(&cd, dnnl_forward_inference, dnnl_convolution_direct, &s_any, &w_any,
                                           &b_md, &d_any, strides, pad, pad));
    TRY(dnnl_post_ops_create(&po));
    TRY(dnnl_post_ops_append_eltwise(po, 1.0f, dnnl_eltwise_relu, slope, 0.0f));
    TRY(dnnl_primitive_attr_create(&attr));
    TRY(dnnl_primitive_attr_set_post_ops(attr, po));
    TRY(dnnl_primitive_desc_create(&c->pd, &cd, attr, c->eng, NULL));
    dnnl_primitive_desc_query(c->pd, dnnl_query_impl_info_str, 0, &c->impl);
    const dnnl_memory_desc_t *s_md = dnnl_primitive_desc_query_md(c->pd, dnnl_query_src_md, 0);
    const dnnl_memory_desc_t *w_md = dnnl_primitive_desc_query_md(c->pd, dnnl_query_weights_md, 0);
    const dnnl_memory_desc_t *d_md = dnnl_primitive_desc_query_md(c->pd, dnnl_query_dst_md, 0);
    TRY(dnnl_memory_create(&c->src_user, &s_user, c->eng, DNNL_MEMORY_NONE));
    TRY(dnnl_memory_create(&c->dst_user, &d_user, c->eng, DNNL_MEMORY_NONE));
    TRY(dnnl_memory_create(&c->src, s_md, c->eng, DNNL_MEMORY_ALLOCATE));
    TRY(dnnl_memory_create(&c->dst, d_md, c->eng, DNNL_MEMORY_ALLOCATE));
    TRY(dnnl_memory_create(&c->wei, w_md, c->eng, DNNL_MEMORY_ALLOCATE));
    TRY(dnnl_memory_create(&c->bias, &b_md, c->eng, DNNL_MEMORY_ALLOCATE));
    TRY(dnnl_memory_create(&wei_user, &w_user, c->eng, (void *)weight));
    void *bp;
    TRY(dnnl_memory_get_data_handle(c->bias, &bp));
    memcpy(bp, bias, sizeof(float) * (size_t)cout);
    if (reorder_prim(c->eng, wei_user, c->wei, &wreorder) != 0 || run_reorder(c->stream, wreorder, wei_user, c->wei) != 0)
        goto fail;
    if (reorder_prim(c->eng, c->src_user, c->src, &c->reorder_in) != 0 ||
        reorder_prim(c->eng, c->dst, c->dst_user, &c->reorder_out) != 0)
        goto fail;
    TRY(dnnl_primitive_create(&c->conv, c->pd));
    dnnl_primitive_destroy(wreorder);
    dnnl_memory_destroy(wei_user);
    dnnl_post_ops_destroy(po);
    dnnl_primitive_attr_destroy(attr);
    *out = c;
    return 0;
fail:
    if (wreorder)
        dnnl_primitive_destroy(wreorder);
    if (wei_user)
        dnnl_memory_destroy(wei_user);
    if (po)
        dnnl_post_ops_destroy(po);
    if (attr)
        dnnl_primitive_attr_destroy(attr);
    slfm_dnnl_conv_free(c);
    return -1;
}

int slfm_dnnl_conv_run(slfm_dnnl_conv *c, const float *in, float *out, double *conv_seconds)
{
    TRY(dnnl_memory_set_data_handle(c->src_user, (void *)in));
    TRY(dnnl_memory_set_data_handle(c->dst_user, out));
    if (run_reorder(c->stream, c->reorder_in, c->src_user, c->src) != 0)
        return -1;
    dnnl_exec_arg_t args[5] = {{DNNL_ARG_SRC, c->src}, {DNNL_ARG_WEIGHTS, c->wei}, {DNNL_ARG_BIAS, c->bias},
                               {DNNL_ARG_DST, c->dst}};
    const double t0 = omp_get_wtime();
    TRY(dnnl_primitive_execute(c->conv, c->stream, 4, args));
    TRY(dnnl_stream_wait(c->stream));
    if (conv_seconds)
        *conv_seconds = omp_get_wtime() - t0;
    return run_reorder(c->stream, c->reorder_out, c->dst, c->dst_user);
fail:
    return -1;
}

const char *slfm_dnnl_conv_impl(const slfm_dnnl_conv *c) { return c->impl ? c->impl : "?"; }

void slfm_dnnl_conv_free(slfm_dnnl_conv *c)
{
    if (!c)
        return;
    if (c->conv)
        dnnl_primitive_destroy(c->conv);
    if (c->reorder_in)
        dnnl_primitive_destroy(c->reorder_in);
    if (c->reorder_out)
        dnnl_primitive_destroy(c->reorder_out);
    dnnl_memory_t mems[] = {c->src_user, c->src, c->wei, c->bias, c->dst, c->dst_user};
    for (size_t i = 0; i < sizeof mems / sizeof mems[0]; i++)
        if (mems[i])
            dnnl_memory_destroy(mems[i]);
    if (c->pd)
        dnnl_primitive_desc_destroy(c->pd);
    if (c->stream)
        dnnl_stream_destroy(c->stream);
    if (c->eng)
        dnnl_engine_destroy(c->eng);
    free(c);
}

#else

bool slfm_dnnl_available(void) { return false; }

int slfm_dnnl_conv_create(slfm_dnnl_conv **out, const float *weight, const float *bias, int cin, int cout, int D,
                          int H, int W, float slope, int depth_pad)
{
    (void)weight, (void)bias, (void)cin, (void)cout, (void)D, (void)H, (void)W, (void)slope, (void)depth_pad;
    *out = NULL;
    return slfm_fail("oneDNN: slfm was built without libdnnl");
}

int slfm_dnnl_conv_run(slfm_dnnl_conv *c, const float *in, float *out, double *conv_seconds)
{
    (void)c, (void)in, (void)out, (void)conv_seconds;
    return slfm_fail("oneDNN: slfm was built without libdnnl");
}

const char *slfm_dnnl_conv_impl(const slfm_dnnl_conv *c)
{
    (void)c;
    return "none";
}

void slfm_dnnl_conv_free(slfm_dnnl_conv *c) { (void)c; }

#endif
