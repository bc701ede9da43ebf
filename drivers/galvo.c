/* The generic galvo layer: protocol payloads, version negotiation, volts <-> codes, device status
 * messages, state tracking and counters, over a backend's request/reply exchange. */
#include "drivers/galvo_backend.h"

#include "recon/error.h"

#include <math.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

struct slfm_galvo {
    const slfm_galvo_ops *ops;
    void *impl;
    pthread_mutex_t lock; /* serialises exchanges; guards everything below */
    uint16_t seq;
    slfm_galvo_info info;
    slfm_galvo_state state;
    slfm_galvo_counters counters;
};

const char *slfm_galvo_state_name(slfm_galvo_state s)
{
    switch (s) {
    case SLFM_GALVO_READY: return "ready";
    case SLFM_GALVO_NO_TABLE: return "no-table";
    case SLFM_GALVO_FAULT: return "fault";
    case SLFM_GALVO_UNPLUGGED: return "unplugged";
    case SLFM_GALVO_UNKNOWN: return "unknown";
    }
    return "?";
}

int32_t slfm_galvo_volts_to_code(double volts, double full_scale_volts, unsigned dac_bits)
{
    double max = (double)((UINT32_C(1) << (dac_bits - 1)) - 1);
    return (int32_t)lround(volts / full_scale_volts * max);
}

double slfm_galvo_code_to_volts(int32_t code, double full_scale_volts, unsigned dac_bits)
{
    double max = (double)((UINT32_C(1) << (dac_bits - 1)) - 1);
    return code / max * full_scale_volts;
}

static const char *status_explanation(unsigned st)
{
    switch (st) {
    case SLFM_GALVO_ST_BAD_MAGIC: return "the device did not recognise the request";
    case SLFM_GALVO_ST_BAD_VERSION: return "protocol version not supported by the device";
    case SLFM_GALVO_ST_BAD_OPCODE: return "command not supported by the device";
    case SLFM_GALVO_ST_BAD_LENGTH: return "request length rejected by the device";
    case SLFM_GALVO_ST_BAD_ARGUMENT: return "value out of range";
    case SLFM_GALVO_ST_NO_TABLE: return "no scan table loaded";
    case SLFM_GALVO_ST_BUSY: return "mirrors still settling";
    case SLFM_GALVO_ST_FAULT: return "amplifier fault, reset needed";
    case SLFM_GALVO_ST_WRONG_MODE: return "the galvo steps on its trigger input in this mode";
    default: return "unknown status";
    }
}

/* One exchange; lock held. 0 with an OK reply of at least `want` payload bytes (the first `want`
 * copied to reply), -1 with a message otherwise. */
static int exchange(slfm_galvo *g, uint8_t op, const uint8_t *req, uint16_t req_len, uint8_t *reply, uint16_t want)
{
    const char *opname = slfm_galvo_opcode_name(op);
    if (g->state == SLFM_GALVO_UNPLUGGED)
        return slfm_fail("galvo %s: %s: unplugged", g->info.device, opname);
    uint8_t buf[SLFM_GALVO_MAX_PAYLOAD];
    uint16_t len = 0;
    unsigned status = 0;
    bool unplugged = false;
    g->counters.commands++;
    if (g->ops->transact(g->impl, op, req, req_len, buf, &len, &status, &unplugged) < 0) {
        g->counters.transport_errors++;
        if (unplugged) {
            g->state = SLFM_GALVO_UNPLUGGED;
            g->counters.unplugs = 1;
        } else {
            g->state = SLFM_GALVO_UNKNOWN;
        }
        return slfm_error_prefix("galvo %s: %s", g->info.device, opname);
    }
    if (status != SLFM_GALVO_ST_OK) {
        g->counters.device_errors++;
        uint32_t detail = len >= 4 ? slfm_galvo_get_u32(buf) : 0;
        if (status == SLFM_GALVO_ST_FAULT)
            g->state = SLFM_GALVO_FAULT;
        else if (status == SLFM_GALVO_ST_NO_TABLE)
            g->state = SLFM_GALVO_NO_TABLE;
        return slfm_fail("galvo %s: %s: device replied %s (%s; detail %u)", g->info.device, opname,
                         slfm_galvo_status_name(status), status_explanation(status), detail);
    }
    if (len < want) {
        g->state = SLFM_GALVO_UNKNOWN;
        g->counters.transport_errors++;
        return slfm_fail("galvo %s: %s: reply of %u payload bytes, expected %u", g->info.device, opname, len, want);
    }
    memcpy(reply, buf, want); /* later minor versions may append fields: ignore them */
    return 0;
}

static void to_position(const slfm_galvo *g, const slfm_galvo_wire_position *w, slfm_galvo_position *p)
{
    p->index = w->index;
    p->x_code = w->x;
    p->y_code = w->y;
    p->x_volts = slfm_galvo_code_to_volts(w->x, g->info.full_scale_volts, g->info.dac_bits);
    p->y_volts = slfm_galvo_code_to_volts(w->y, g->info.full_scale_volts, g->info.dac_bits);
    p->steps = w->steps;
    p->triggers = w->triggers;
}

static void to_status(slfm_galvo *g, const slfm_galvo_wire_status_block *w, slfm_galvo_status *s)
{
    s->state = w->state == 0 ? SLFM_GALVO_READY : w->state == 1 ? SLFM_GALVO_NO_TABLE : SLFM_GALVO_FAULT;
    s->mode = w->mode ? SLFM_GALVO_STEP_ON_TRIGGER : SLFM_GALVO_STEP_ON_COMMAND;
    s->edge = w->edge ? SLFM_GALVO_EDGE_FALLING : SLFM_GALVO_EDGE_RISING;
    s->fault = w->fault;
    s->table_count = w->table_count;
    s->steps = w->steps;
    s->triggers = w->triggers;
    s->missed_triggers = w->missed_triggers;
    s->uptime_ms = w->uptime_ms;
    g->state = s->state;
}

int slfm_galvo_create(const slfm_galvo_ops *ops, void *impl, const char *device, slfm_galvo **out)
{
    *out = NULL;
    slfm_galvo *g = calloc(1, sizeof *g);
    if (!g) {
        ops->destroy(impl);
        return slfm_fail("galvo %s: out of memory", device);
    }
    g->ops = ops;
    g->impl = impl;
    pthread_mutex_init(&g->lock, NULL);
    snprintf(g->info.device, sizeof g->info.device, "%s", device);
    g->state = SLFM_GALVO_UNKNOWN;
    /* Version negotiation (§6): GET_VERSION carries our version; the layout of its reply is frozen. */
    uint8_t req[SLFM_GALVO_VERSION_REQ_BYTES] = {SLFM_GALVO_PROTO_MAJOR, SLFM_GALVO_PROTO_MINOR, 0, 0};
    uint8_t rep[SLFM_GALVO_VERSION_REPLY_BYTES];
    pthread_mutex_lock(&g->lock);
    int rc = exchange(g, SLFM_GALVO_OP_GET_VERSION, req, sizeof req, rep, sizeof rep);
    pthread_mutex_unlock(&g->lock);
    if (rc < 0) {
        slfm_galvo_close(g);
        return -1;
    }
    slfm_galvo_version_reply v;
    slfm_galvo_decode_version(rep, &v);
    if (v.proto_major != SLFM_GALVO_PROTO_MAJOR) {
        slfm_fail("galvo %s: speaks protocol %u.%u; this driver speaks %d.x", device, v.proto_major, v.proto_minor,
                  SLFM_GALVO_PROTO_MAJOR);
        slfm_galvo_close(g);
        return -1;
    }
    if (v.dac_bits < 12 || v.dac_bits > 24 || v.full_scale_uv == 0 || v.max_entries == 0) {
        slfm_fail("galvo %s: implausible identity (dac_bits %u, full scale %u uV, %u entries)", device, v.dac_bits,
                  v.full_scale_uv, v.max_entries);
        slfm_galvo_close(g);
        return -1;
    }
    g->info.proto_major = v.proto_major;
    g->info.proto_minor = v.proto_minor;
    g->info.fw_major = v.fw_major;
    g->info.fw_minor = v.fw_minor;
    g->info.dac_bits = v.dac_bits;
    g->info.full_scale_volts = v.full_scale_uv * 1e-6;
    g->info.max_entries = v.max_entries < SLFM_GALVO_MAX_TABLE ? v.max_entries : SLFM_GALVO_MAX_TABLE;
    snprintf(g->info.serial, sizeof g->info.serial, "%s", v.serial);
    slfm_galvo_status st;
    if (slfm_galvo_get_status(g, &st) < 0) {
        slfm_galvo_close(g);
        return -1;
    }
    *out = g;
    return 0;
}

void *slfm_galvo_impl_of(const slfm_galvo *g)
{
    return g->impl;
}

const slfm_galvo_ops *slfm_galvo_ops_of(const slfm_galvo *g)
{
    return g->ops;
}

const char *slfm_galvo_name(const slfm_galvo *g)
{
    return g->info.device;
}

void slfm_galvo_info_get(slfm_galvo *g, slfm_galvo_info *out)
{
    pthread_mutex_lock(&g->lock);
    *out = g->info;
    pthread_mutex_unlock(&g->lock);
}

int slfm_galvo_load_table(slfm_galvo *g, const slfm_galvo_point *points, size_t n)
{
    const char *dev = g->info.device;
    if (n == 0 || n > g->info.max_entries)
        return slfm_fail("galvo %s: a table of %zu entries (this galvo holds 1..%u)", dev, n, g->info.max_entries);
    uint8_t req[4 + 8 * SLFM_GALVO_MAX_TABLE];
    slfm_galvo_put_u16(req, (uint16_t)n);
    slfm_galvo_put_u16(req + 2, 0);
    double fs = g->info.full_scale_volts;
    for (size_t i = 0; i < n; i++) {
        double v[2] = {points[i].x_volts, points[i].y_volts};
        for (int a = 0; a < 2; a++) {
            if (!isfinite(v[a]) || fabs(v[a]) > fs)
                return slfm_fail("galvo %s: table entry %zu: %c = %g V is outside +-%g V", dev, i, a ? 'y' : 'x', v[a],
                                 fs);
            slfm_galvo_put_u32(req + 4 + 8 * i + 4 * a, (uint32_t)slfm_galvo_volts_to_code(v[a], fs, g->info.dac_bits));
        }
    }
    uint8_t rep[SLFM_GALVO_LOAD_REPLY_BYTES];
    pthread_mutex_lock(&g->lock);
    int rc = exchange(g, SLFM_GALVO_OP_LOAD_TABLE, req, (uint16_t)(4 + 8 * n), rep, sizeof rep);
    if (rc == 0) {
        uint16_t count = slfm_galvo_get_u16(rep);
        uint32_t crc = slfm_galvo_get_u32(rep + 4), want = slfm_galvo_crc32(req + 4, 8 * n);
        if (count != n || crc != want) {
            g->state = SLFM_GALVO_UNKNOWN;
            rc = slfm_fail("galvo %s: LOAD_TABLE: the device stored %u entries with checksum %08x, sent %zu with "
                           "%08x", dev, count, crc, n, want);
        } else {
            g->state = SLFM_GALVO_READY;
        }
    }
    pthread_mutex_unlock(&g->lock);
    return rc;
}

int slfm_galvo_set_mode(slfm_galvo *g, slfm_galvo_mode mode, slfm_galvo_edge edge)
{
    if ((unsigned)mode > SLFM_GALVO_STEP_ON_TRIGGER || (unsigned)edge > SLFM_GALVO_EDGE_FALLING)
        return slfm_fail("galvo %s: set mode: mode %d / edge %d unknown", g->info.device, (int)mode, (int)edge);
    uint8_t req[SLFM_GALVO_MODE_BYTES] = {(uint8_t)mode, (uint8_t)edge, 0, 0}, rep[SLFM_GALVO_MODE_BYTES];
    pthread_mutex_lock(&g->lock);
    int rc = exchange(g, SLFM_GALVO_OP_SET_MODE, req, sizeof req, rep, sizeof rep);
    if (rc == 0 && (rep[0] != req[0] || rep[1] != req[1]))
        rc = slfm_fail("galvo %s: SET_MODE: the device applied mode %u edge %u, asked %u %u", g->info.device, rep[0],
                       rep[1], req[0], req[1]);
    pthread_mutex_unlock(&g->lock);
    return rc;
}

static int position_exchange(slfm_galvo *g, uint8_t op, const uint8_t *req, uint16_t req_len, slfm_galvo_position *out)
{
    uint8_t rep[SLFM_GALVO_POSITION_BYTES];
    pthread_mutex_lock(&g->lock);
    int rc = exchange(g, op, req, req_len, rep, sizeof rep);
    if (rc == 0) {
        slfm_galvo_wire_position w;
        slfm_galvo_decode_position(rep, &w);
        if (out)
            to_position(g, &w, out);
    }
    pthread_mutex_unlock(&g->lock);
    return rc;
}

int slfm_galvo_step(slfm_galvo *g, int target, slfm_galvo_position *out)
{
    if (target < -1 || target > 32767)
        return slfm_fail("galvo %s: STEP: target %d (use -1 for the next entry)", g->info.device, target);
    uint8_t req[SLFM_GALVO_STEP_REQ_BYTES];
    slfm_galvo_put_u16(req, (uint16_t)(int16_t)target);
    slfm_galvo_put_u16(req + 2, 0);
    return position_exchange(g, SLFM_GALVO_OP_STEP, req, sizeof req, out);
}

int slfm_galvo_get_position(slfm_galvo *g, slfm_galvo_position *out)
{
    return position_exchange(g, SLFM_GALVO_OP_GET_POSITION, NULL, 0, out);
}

static int status_exchange(slfm_galvo *g, uint8_t op, slfm_galvo_status *out)
{
    uint8_t rep[SLFM_GALVO_STATUS_BYTES];
    pthread_mutex_lock(&g->lock);
    int rc = exchange(g, op, NULL, 0, rep, sizeof rep);
    if (rc == 0) {
        slfm_galvo_wire_status_block w;
        slfm_galvo_decode_status(rep, &w);
        slfm_galvo_status s;
        to_status(g, &w, &s);
        if (out)
            *out = s;
    }
    pthread_mutex_unlock(&g->lock);
    return rc;
}

int slfm_galvo_get_status(slfm_galvo *g, slfm_galvo_status *out)
{
    return status_exchange(g, SLFM_GALVO_OP_GET_STATUS, out);
}

int slfm_galvo_reset(slfm_galvo *g, slfm_galvo_status *out)
{
    return status_exchange(g, SLFM_GALVO_OP_RESET, out);
}

slfm_galvo_state slfm_galvo_state_get(slfm_galvo *g)
{
    pthread_mutex_lock(&g->lock);
    slfm_galvo_state s = g->state;
    pthread_mutex_unlock(&g->lock);
    return s;
}

void slfm_galvo_counters_get(slfm_galvo *g, slfm_galvo_counters *out)
{
    pthread_mutex_lock(&g->lock);
    *out = g->counters;
    g->ops->add_counters(g->impl, out);
    pthread_mutex_unlock(&g->lock);
}

void slfm_galvo_close(slfm_galvo *g)
{
    if (!g)
        return;
    g->ops->destroy(g->impl);
    pthread_mutex_destroy(&g->lock);
    free(g);
}

int slfm_galvo_open(const char *address, slfm_galvo **out)
{
    *out = NULL;
    if (!address)
        return slfm_fail("galvo address is empty");
    if (strcmp(address, "sim") == 0 || strncmp(address, "sim:", 4) == 0) {
        slfm_galvo_sim_options o;
        slfm_galvo_sim_options_default(&o);
        if (address[3] == ':' && address[4])
            snprintf(o.name, sizeof o.name, "%s", address + 4);
        return slfm_galvo_open_sim(&o, out);
    }
    if (strncmp(address, "usb:", 4) == 0) {
        char buf[96], *end;
        snprintf(buf, sizeof buf, "%s", address + 4);
        char *pid = strchr(buf, ':');
        if (!pid)
            return slfm_fail("galvo address '%s': expected usb:<vid>:<pid>[:<serial>]", address);
        *pid++ = 0;
        char *serial = strchr(pid, ':');
        if (serial)
            *serial++ = 0;
        unsigned long v = strtoul(buf, &end, 16);
        if (!buf[0] || *end || v > 0xFFFF)
            return slfm_fail("galvo address '%s': vendor id '%s' is not 4 hex digits", address, buf);
        unsigned long p = strtoul(pid, &end, 16);
        if (!pid[0] || *end || p > 0xFFFF)
            return slfm_fail("galvo address '%s': product id '%s' is not 4 hex digits", address, pid);
        return slfm_galvo_open_usb((uint16_t)v, (uint16_t)p, serial && *serial ? serial : NULL, out);
    }
    return slfm_fail("galvo address '%s' is not sim[:name] or usb:<vid>:<pid>[:<serial>]", address);
}
