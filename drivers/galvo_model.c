#include "drivers/galvo_model.h"

#include "drivers/galvo_proto.h"

#include <string.h>

void slfm_galvo_model_init(slfm_galvo_model *m, uint64_t settle_ns, uint64_t now_ns)
{
    memset(m, 0, sizeof *m);
    m->dac_bits = 16;
    m->full_scale_uv = 10000000;
    m->max_entries = 60; /* a LOAD_TABLE message holds at most 61 entries */
    m->settle_ns = settle_ns;
    m->boot_ns = now_ns;
}

int32_t slfm_galvo_model_max_code(const slfm_galvo_model *m)
{
    return (int32_t)((UINT32_C(1) << (m->dac_bits - 1)) - 1);
}

uint8_t slfm_galvo_model_state(const slfm_galvo_model *m)
{
    if (m->fault)
        return SLFM_GALVO_STATE_FAULT;
    return m->count ? SLFM_GALVO_STATE_READY : SLFM_GALVO_STATE_NO_TABLE;
}

static void set_detail(uint32_t *detail, uint32_t v)
{
    if (detail)
        *detail = v;
}

static void move_to(slfm_galvo_model *m, uint16_t index, uint64_t now_ns)
{
    m->index = index;
    m->moved_at_ns = now_ns;
    m->moved = true;
}

static bool settling(const slfm_galvo_model *m, uint64_t now_ns, uint32_t *left_us)
{
    if (!m->moved || now_ns >= m->moved_at_ns + m->settle_ns)
        return false;
    if (left_us)
        *left_us = (uint32_t)((m->moved_at_ns + m->settle_ns - now_ns + 999) / 1000);
    return true;
}

unsigned slfm_galvo_model_load(slfm_galvo_model *m, uint16_t count, const int32_t *x, const int32_t *y,
                               uint64_t now_ns, uint32_t *detail)
{
    set_detail(detail, 0);
    if (count == 0 || count > m->max_entries) {
        set_detail(detail, count);
        return SLFM_GALVO_ST_BAD_ARGUMENT;
    }
    int32_t lim = slfm_galvo_model_max_code(m);
    for (uint16_t i = 0; i < count; i++)
        if (x[i] < -lim || x[i] > lim || y[i] < -lim || y[i] > lim) {
            set_detail(detail, i);
            return SLFM_GALVO_ST_BAD_ARGUMENT;
        }
    if (m->fault) {
        set_detail(detail, m->fault);
        return SLFM_GALVO_ST_FAULT;
    }
    memcpy(m->x, x, count * sizeof *x);
    memcpy(m->y, y, count * sizeof *y);
    m->count = count;
    move_to(m, 0, now_ns);
    return SLFM_GALVO_ST_OK;
}

unsigned slfm_galvo_model_step(slfm_galvo_model *m, int target, uint64_t now_ns, uint32_t *detail)
{
    set_detail(detail, 0);
    if (m->fault) {
        set_detail(detail, m->fault);
        return SLFM_GALVO_ST_FAULT;
    }
    if (!m->count)
        return SLFM_GALVO_ST_NO_TABLE;
    if (m->mode == SLFM_GALVO_MODE_TRIGGER) {
        set_detail(detail, m->mode);
        return SLFM_GALVO_ST_WRONG_MODE;
    }
    if (target < -1 || target >= (int)m->count) {
        set_detail(detail, (uint32_t)target);
        return SLFM_GALVO_ST_BAD_ARGUMENT;
    }
    uint32_t left;
    if (settling(m, now_ns, &left)) {
        set_detail(detail, left);
        return SLFM_GALVO_ST_BUSY;
    }
    move_to(m, target < 0 ? (uint16_t)((m->index + 1) % m->count) : (uint16_t)target, now_ns);
    m->steps++;
    return SLFM_GALVO_ST_OK;
}

unsigned slfm_galvo_model_set_mode(slfm_galvo_model *m, uint8_t mode, uint8_t edge, uint32_t *detail)
{
    set_detail(detail, 0);
    if (mode > SLFM_GALVO_MODE_TRIGGER || edge > SLFM_GALVO_EDGE_FALLING_WIRE) {
        set_detail(detail, mode > SLFM_GALVO_MODE_TRIGGER ? mode : edge);
        return SLFM_GALVO_ST_BAD_ARGUMENT;
    }
    if (mode == SLFM_GALVO_MODE_TRIGGER && !m->count)
        return SLFM_GALVO_ST_NO_TABLE;
    m->mode = mode;
    m->edge = edge;
    return SLFM_GALVO_ST_OK;
}

unsigned slfm_galvo_model_reset(slfm_galvo_model *m, uint64_t now_ns)
{
    m->fault = 0;
    if (m->count)
        move_to(m, 0, now_ns);
    return SLFM_GALVO_ST_OK;
}

void slfm_galvo_model_trigger_edge(slfm_galvo_model *m, bool rising, uint64_t now_ns)
{
    if (rising != (m->edge == SLFM_GALVO_EDGE_RISING_WIRE))
        return; /* the other edge */
    m->triggers++;
    if (m->mode != SLFM_GALVO_MODE_TRIGGER)
        return;
    if (m->fault || !m->count || settling(m, now_ns, NULL)) {
        m->missed_triggers++;
        return;
    }
    move_to(m, (uint16_t)((m->index + 1) % m->count), now_ns);
    m->steps++;
}

void slfm_galvo_model_set_fault(slfm_galvo_model *m, uint16_t fault)
{
    if (fault)
        m->fault = fault;
}
