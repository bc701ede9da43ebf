/* The simulated galvo: the controller model (drivers/galvo_model.h) answering protocol payloads
 * directly, without USB. */
#include "drivers/galvo_backend.h"
#include "drivers/galvo_model.h"

#include "drivers/clock.h"
#include "recon/error.h"

#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

typedef struct {
    char name[48];
    pthread_mutex_t lock;
    slfm_galvo_model model;
    bool unplugged;
} sim_galvo;

static const slfm_galvo_ops sim_ops;

void slfm_galvo_sim_options_default(slfm_galvo_sim_options *opt)
{
    memset(opt, 0, sizeof *opt);
    snprintf(opt->name, sizeof opt->name, "galvo0");
    opt->dac_bits = 16;
    opt->full_scale_volts = 10;
    opt->max_entries = 60;
    opt->settle_us = 200;
}

static void put_error(uint8_t *reply, uint16_t *len, uint32_t detail)
{
    slfm_galvo_put_u32(reply, detail);
    *len = SLFM_GALVO_ERROR_BYTES;
}

static void put_position(const slfm_galvo_model *m, uint8_t *reply, uint16_t *len)
{
    slfm_galvo_wire_position p = {.index = m->index, .steps = m->steps, .triggers = m->triggers};
    if (m->count) {
        p.x = m->x[m->index];
        p.y = m->y[m->index];
    }
    slfm_galvo_encode_position(reply, &p);
    *len = SLFM_GALVO_POSITION_BYTES;
}

static void put_status(const slfm_galvo_model *m, uint64_t now, uint8_t *reply, uint16_t *len)
{
    slfm_galvo_wire_status_block s = {
        .state = slfm_galvo_model_state(m), .mode = m->mode, .edge = m->edge, .fault = m->fault,
        .table_count = m->count, .steps = m->steps, .triggers = m->triggers,
        .missed_triggers = m->missed_triggers, .uptime_ms = (uint32_t)((now - m->boot_ns) / 1000000u),
    };
    slfm_galvo_encode_status(reply, &s);
    *len = SLFM_GALVO_STATUS_BYTES;
}

static int sim_transact(void *impl, uint8_t op, const uint8_t *req, uint16_t req_len, uint8_t *reply,
                        uint16_t *reply_len, unsigned *status, bool *unplugged)
{
    sim_galvo *s = impl;
    pthread_mutex_lock(&s->lock);
    if (s->unplugged) {
        pthread_mutex_unlock(&s->lock);
        *unplugged = true;
        return slfm_fail("unplugged (the simulated galvo left the bus)");
    }
    slfm_galvo_model *m = &s->model;
    uint64_t now = slfm_monotonic_ns();
    uint32_t detail = 0;
    unsigned st = SLFM_GALVO_ST_OK;
    *reply_len = 0;
    switch (op) {
    case SLFM_GALVO_OP_GET_VERSION:
        memset(reply, 0, SLFM_GALVO_VERSION_REPLY_BYTES);
        reply[0] = SLFM_GALVO_PROTO_MAJOR;
        reply[1] = SLFM_GALVO_PROTO_MINOR;
        reply[2] = 1;
        reply[3] = 0;
        slfm_galvo_put_u16(reply + 4, m->max_entries);
        reply[6] = (uint8_t)m->dac_bits;
        slfm_galvo_put_u32(reply + 8, m->full_scale_uv);
        snprintf((char *)reply + 12, 16, "SIM-%.11s", s->name);
        *reply_len = SLFM_GALVO_VERSION_REPLY_BYTES;
        break;
    case SLFM_GALVO_OP_LOAD_TABLE: {
        uint16_t n = req_len >= 4 ? slfm_galvo_get_u16(req) : 0;
        if (req_len < 4 || req_len != 4 + 8 * (size_t)n) {
            st = SLFM_GALVO_ST_BAD_LENGTH;
            detail = 4 + 8u * n;
            break;
        }
        int32_t x[SLFM_GALVO_MODEL_MAX_ENTRIES], y[SLFM_GALVO_MODEL_MAX_ENTRIES];
        if (n > SLFM_GALVO_MODEL_MAX_ENTRIES) {
            st = SLFM_GALVO_ST_BAD_ARGUMENT;
            detail = n;
            break;
        }
        for (uint16_t i = 0; i < n; i++) {
            x[i] = (int32_t)slfm_galvo_get_u32(req + 4 + 8 * i);
            y[i] = (int32_t)slfm_galvo_get_u32(req + 8 + 8 * i);
        }
        st = slfm_galvo_model_load(m, n, x, y, now, &detail);
        if (st == SLFM_GALVO_ST_OK) {
            slfm_galvo_put_u16(reply, n);
            slfm_galvo_put_u16(reply + 2, 0);
            slfm_galvo_put_u32(reply + 4, slfm_galvo_crc32(req + 4, 8u * n));
            *reply_len = SLFM_GALVO_LOAD_REPLY_BYTES;
        }
        break;
    }
    case SLFM_GALVO_OP_STEP:
        if (req_len != SLFM_GALVO_STEP_REQ_BYTES) {
            st = SLFM_GALVO_ST_BAD_LENGTH;
            detail = SLFM_GALVO_STEP_REQ_BYTES;
            break;
        }
        st = slfm_galvo_model_step(m, (int16_t)slfm_galvo_get_u16(req), now, &detail);
        if (st == SLFM_GALVO_ST_OK)
            put_position(m, reply, reply_len);
        break;
    case SLFM_GALVO_OP_GET_POSITION:
        put_position(m, reply, reply_len);
        break;
    case SLFM_GALVO_OP_GET_STATUS:
        put_status(m, now, reply, reply_len);
        break;
    case SLFM_GALVO_OP_SET_MODE:
        if (req_len != SLFM_GALVO_MODE_BYTES) {
            st = SLFM_GALVO_ST_BAD_LENGTH;
            detail = SLFM_GALVO_MODE_BYTES;
            break;
        }
        st = slfm_galvo_model_set_mode(m, req[0], req[1], &detail);
        if (st == SLFM_GALVO_ST_OK) {
            memset(reply, 0, SLFM_GALVO_MODE_BYTES);
            reply[0] = m->mode;
            reply[1] = m->edge;
            *reply_len = SLFM_GALVO_MODE_BYTES;
        }
        break;
    case SLFM_GALVO_OP_RESET:
        slfm_galvo_model_reset(m, now);
        put_status(m, now, reply, reply_len);
        break;
    default:
        st = SLFM_GALVO_ST_BAD_OPCODE;
        detail = op;
    }
    if (st != SLFM_GALVO_ST_OK)
        put_error(reply, reply_len, detail);
    *status = st;
    pthread_mutex_unlock(&s->lock);
    return 0;
}

static void sim_add_counters(void *impl, slfm_galvo_counters *c)
{
    (void)impl;
    (void)c;
}

static void sim_destroy(void *impl)
{
    sim_galvo *s = impl;
    pthread_mutex_destroy(&s->lock);
    free(s);
}

static const slfm_galvo_ops sim_ops = {
    .name = "sim",
    .transact = sim_transact,
    .add_counters = sim_add_counters,
    .destroy = sim_destroy,
};

int slfm_galvo_open_sim(const slfm_galvo_sim_options *opt, slfm_galvo **out)
{
    *out = NULL;
    slfm_galvo_sim_options o;
    if (opt)
        o = *opt;
    else
        slfm_galvo_sim_options_default(&o);
    if (!memchr(o.name, 0, sizeof o.name))
        return slfm_fail("sim galvo: name is not terminated");
    if (o.dac_bits < 12 || o.dac_bits > 24)
        return slfm_fail("sim galvo %s: dac_bits %u is outside 12..24", o.name, o.dac_bits);
    if (!(o.full_scale_volts > 0) || o.full_scale_volts > 4000)
        return slfm_fail("sim galvo %s: full_scale_volts %g must be in (0, 4000]", o.name, o.full_scale_volts);
    if (o.max_entries < 1 || o.max_entries > SLFM_GALVO_MAX_TABLE)
        return slfm_fail("sim galvo %s: max_entries %u is outside 1..%d", o.name, o.max_entries, SLFM_GALVO_MAX_TABLE);
    if (!(o.settle_us >= 0) || o.settle_us > 1e6)
        return slfm_fail("sim galvo %s: settle_us %g is outside 0..1e6", o.name, o.settle_us);
    sim_galvo *s = calloc(1, sizeof *s);
    if (!s)
        return slfm_fail("sim galvo %s: out of memory", o.name);
    snprintf(s->name, sizeof s->name, "%s", o.name);
    pthread_mutex_init(&s->lock, NULL);
    slfm_galvo_model_init(&s->model, (uint64_t)llround(o.settle_us * 1e3), slfm_monotonic_ns());
    s->model.dac_bits = o.dac_bits;
    s->model.full_scale_uv = (uint32_t)llround(o.full_scale_volts * 1e6);
    s->model.max_entries = (uint16_t)o.max_entries;
    char device[64];
    snprintf(device, sizeof device, "sim:%s", o.name);
    return slfm_galvo_create(&sim_ops, s, device, out);
}

bool slfm_galvo_is_sim(const slfm_galvo *g)
{
    return g && slfm_galvo_ops_of(g) == &sim_ops;
}

static sim_galvo *sim_of(slfm_galvo *g, const char *what)
{
    if (!slfm_galvo_is_sim(g)) {
        slfm_fail("galvo %s: %s: not a simulated galvo", g ? slfm_galvo_name(g) : "(null)", what);
        return NULL;
    }
    return slfm_galvo_impl_of(g);
}

int slfm_galvo_sim_trigger(slfm_galvo *g, bool rising, uint64_t monotonic_ns)
{
    sim_galvo *s = sim_of(g, "trigger");
    if (!s)
        return -1;
    pthread_mutex_lock(&s->lock);
    if (!s->unplugged)
        slfm_galvo_model_trigger_edge(&s->model, rising, monotonic_ns ? monotonic_ns : slfm_monotonic_ns());
    pthread_mutex_unlock(&s->lock);
    return 0;
}

void slfm_galvo_sim_trigger_hook(void *ctx, bool level, uint64_t monotonic_ns)
{
    slfm_galvo_sim_trigger(ctx, level, monotonic_ns);
}

int slfm_galvo_sim_set_fault(slfm_galvo *g, unsigned fault)
{
    sim_galvo *s = sim_of(g, "set fault");
    if (!s)
        return -1;
    if (fault == 0 || fault > 0xFFFF)
        return slfm_fail("galvo %s: fault code %u must be 1..65535", slfm_galvo_name(g), fault);
    pthread_mutex_lock(&s->lock);
    slfm_galvo_model_set_fault(&s->model, (uint16_t)fault);
    pthread_mutex_unlock(&s->lock);
    return 0;
}

int slfm_galvo_sim_unplug(slfm_galvo *g)
{
    sim_galvo *s = sim_of(g, "unplug");
    if (!s)
        return -1;
    pthread_mutex_lock(&s->lock);
    s->unplugged = true;
    pthread_mutex_unlock(&s->lock);
    return 0;
}
