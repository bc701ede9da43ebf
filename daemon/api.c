/* The api.h objects: errors, refcounted volumes and frames, uploaded stacks, names of enums. */
#include "daemon/api.h"

#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

int slfmd_api_fail(slfmd_api_error *err, slfmd_err_kind kind, const char *code, const char *field,
                   const char *fmt, ...)
{
    if (!err)
        return -1;
    err->kind = kind;
    snprintf(err->code, sizeof err->code, "%s", code ? code : "error");
    snprintf(err->field, sizeof err->field, "%s", field ? field : "");
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(err->message, sizeof err->message, fmt, ap);
    va_end(ap);
    return -1;
}

slfmd_volume *slfmd_volume_new(uint64_t id, int nz, int ny, int nx, const double voxel_um[3],
                               const char *mode, json_t *metadata)
{
    if (nz <= 0 || ny <= 0 || nx <= 0 || (size_t)nz * (size_t)ny > SIZE_MAX / (size_t)nx / sizeof(float)) {
        json_decref(metadata);
        return NULL;
    }
    slfmd_volume *v = calloc(1, sizeof *v);
    size_t n = (size_t)nz * (size_t)ny * (size_t)nx;
    float *data = v ? calloc(n, sizeof(float)) : NULL;
    if (!data) {
        free(v);
        json_decref(metadata);
        return NULL;
    }
    v->id = id;
    v->nz = nz;
    v->ny = ny;
    v->nx = nx;
    for (int i = 0; i < 3; i++)
        v->voxel_um[i] = voxel_um ? voxel_um[i] : 1.0;
    snprintf(v->mode, sizeof v->mode, "%s", mode ? mode : "");
    v->data = data;
    v->metadata = metadata ? metadata : json_object();
    atomic_init(&v->refs, 1);
    return v;
}

slfmd_volume *slfmd_volume_ref(slfmd_volume *v)
{
    if (v)
        atomic_fetch_add_explicit(&v->refs, 1, memory_order_relaxed);
    return v;
}

void slfmd_volume_unref(slfmd_volume *v)
{
    if (!v || atomic_fetch_sub_explicit(&v->refs, 1, memory_order_acq_rel) != 1)
        return;
    json_decref(v->metadata);
    free(v->data);
    free(v);
}

slfmd_frame *slfmd_frame_new(uint64_t id, int height, int width)
{
    if (height <= 0 || width <= 0 || (size_t)height > SIZE_MAX / (size_t)width / sizeof(uint16_t))
        return NULL;
    slfmd_frame *f = calloc(1, sizeof *f);
    uint16_t *px = f ? calloc((size_t)height * (size_t)width, sizeof(uint16_t)) : NULL;
    if (!px) {
        free(f);
        return NULL;
    }
    f->id = id;
    f->scan_index = -1;
    f->height = height;
    f->width = width;
    f->pixels = px;
    atomic_init(&f->refs, 1);
    return f;
}

slfmd_frame *slfmd_frame_ref(slfmd_frame *f)
{
    if (f)
        atomic_fetch_add_explicit(&f->refs, 1, memory_order_relaxed);
    return f;
}

void slfmd_frame_unref(slfmd_frame *f)
{
    if (!f || atomic_fetch_sub_explicit(&f->refs, 1, memory_order_acq_rel) != 1)
        return;
    free(f->pixels);
    free(f);
}

void slfmd_stack_free(slfmd_stack *s)
{
    if (!s)
        return;
    free(s->data);
    json_decref(s->metadata);
    s->data = NULL;
    s->metadata = NULL;
}

static const char *const mode_names[] = {"serenet", "rl", "both", "auto"};

const char *slfmd_mode_name(slfmd_mode m)
{
    return (unsigned)m < sizeof mode_names / sizeof *mode_names ? mode_names[m] : "unknown";
}

int slfmd_mode_parse(const char *name, slfmd_mode *out)
{
    for (unsigned i = 0; name && i < sizeof mode_names / sizeof *mode_names; i++)
        if (strcmp(name, mode_names[i]) == 0) {
            *out = (slfmd_mode)i;
            return 0;
        }
    return -1;
}

const char *slfmd_job_state_name(slfmd_job_state s)
{
    static const char *const names[] = {"queued", "running", "done", "failed"};
    return (unsigned)s < 4 ? names[s] : "unknown";
}

const char *slfmd_event_name(slfmd_event_type t)
{
    static const char *const names[] = {"volume-ready", "state-change", "error"};
    return (unsigned)t < SLFMD_EVENT_TYPE_COUNT ? names[t] : "unknown";
}
