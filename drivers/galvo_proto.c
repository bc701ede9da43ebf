#include "drivers/galvo_proto.h"

#include "recon/error.h"

#include <stdio.h>
#include <string.h>

static const uint8_t magic[4] = {0x53, 0x4C, 0x47, 0x56}; /* "SLGV" */

const char *slfm_galvo_status_name(unsigned status)
{
    static const char *names[] = {"OK", "BAD_MAGIC", "BAD_VERSION", "BAD_OPCODE", "BAD_LENGTH",
                                  "BAD_ARGUMENT", "NO_TABLE", "BUSY", "FAULT", "WRONG_MODE"};
    static _Thread_local char other[24];
    if (status < sizeof names / sizeof names[0])
        return names[status];
    snprintf(other, sizeof other, "status %u", status);
    return other;
}

const char *slfm_galvo_opcode_name(unsigned opcode)
{
    static const char *names[] = {"?", "GET_VERSION", "LOAD_TABLE", "STEP", "GET_POSITION", "GET_STATUS",
                                  "SET_MODE", "RESET"};
    opcode &= 0x7F;
    return opcode < sizeof names / sizeof names[0] ? names[opcode] : "?";
}

void slfm_galvo_put_u16(uint8_t *p, uint16_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

void slfm_galvo_put_u32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++)
        p[i] = (uint8_t)(v >> (8 * i));
}

uint16_t slfm_galvo_get_u16(const uint8_t *p)
{
    return (uint16_t)(p[0] | (p[1] << 8));
}

uint32_t slfm_galvo_get_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

size_t slfm_galvo_encode(uint8_t *buf, const slfm_galvo_header *h, const void *payload)
{
    memcpy(buf, magic, 4);
    buf[4] = h->major;
    buf[5] = h->minor;
    buf[6] = h->opcode;
    buf[7] = h->flags;
    slfm_galvo_put_u16(buf + 8, h->seq);
    slfm_galvo_put_u16(buf + 10, h->length);
    slfm_galvo_put_u16(buf + 12, h->status);
    slfm_galvo_put_u16(buf + 14, 0);
    if (h->length)
        memcpy(buf + SLFM_GALVO_HEADER_BYTES, payload, h->length);
    return SLFM_GALVO_HEADER_BYTES + h->length;
}

int slfm_galvo_decode_header(const uint8_t *buf, size_t n, slfm_galvo_header *h)
{
    if (n < SLFM_GALVO_HEADER_BYTES)
        return slfm_fail("message of %zu bytes is shorter than the %d-byte header", n, SLFM_GALVO_HEADER_BYTES);
    if (memcmp(buf, magic, 4) != 0)
        return slfm_fail("bad magic %02x %02x %02x %02x (expected SLGV)", buf[0], buf[1], buf[2], buf[3]);
    h->major = buf[4];
    h->minor = buf[5];
    h->opcode = buf[6];
    h->flags = buf[7];
    h->seq = slfm_galvo_get_u16(buf + 8);
    h->length = slfm_galvo_get_u16(buf + 10);
    h->status = slfm_galvo_get_u16(buf + 12);
    return 0;
}

void slfm_galvo_decode_version(const uint8_t *p, slfm_galvo_version_reply *v)
{
    v->proto_major = p[0];
    v->proto_minor = p[1];
    v->fw_major = p[2];
    v->fw_minor = p[3];
    v->max_entries = slfm_galvo_get_u16(p + 4);
    v->dac_bits = p[6];
    v->flags = p[7];
    v->full_scale_uv = slfm_galvo_get_u32(p + 8);
    memcpy(v->serial, p + 12, 16);
    v->serial[16] = 0;
}

void slfm_galvo_decode_position(const uint8_t *p, slfm_galvo_wire_position *pos)
{
    pos->index = slfm_galvo_get_u16(p);
    pos->x = (int32_t)slfm_galvo_get_u32(p + 4);
    pos->y = (int32_t)slfm_galvo_get_u32(p + 8);
    pos->steps = slfm_galvo_get_u32(p + 12);
    pos->triggers = slfm_galvo_get_u32(p + 16);
}

void slfm_galvo_encode_position(uint8_t *p, const slfm_galvo_wire_position *pos)
{
    slfm_galvo_put_u16(p, pos->index);
    slfm_galvo_put_u16(p + 2, 0);
    slfm_galvo_put_u32(p + 4, (uint32_t)pos->x);
    slfm_galvo_put_u32(p + 8, (uint32_t)pos->y);
    slfm_galvo_put_u32(p + 12, pos->steps);
    slfm_galvo_put_u32(p + 16, pos->triggers);
}

void slfm_galvo_decode_status(const uint8_t *p, slfm_galvo_wire_status_block *st)
{
    st->state = p[0];
    st->mode = p[1];
    st->edge = p[2];
    st->fault = slfm_galvo_get_u16(p + 4);
    st->table_count = slfm_galvo_get_u16(p + 6);
    st->steps = slfm_galvo_get_u32(p + 8);
    st->triggers = slfm_galvo_get_u32(p + 12);
    st->missed_triggers = slfm_galvo_get_u32(p + 16);
    st->uptime_ms = slfm_galvo_get_u32(p + 20);
}

void slfm_galvo_encode_status(uint8_t *p, const slfm_galvo_wire_status_block *st)
{
    memset(p, 0, SLFM_GALVO_STATUS_BYTES);
    p[0] = st->state;
    p[1] = st->mode;
    p[2] = st->edge;
    slfm_galvo_put_u16(p + 4, st->fault);
    slfm_galvo_put_u16(p + 6, st->table_count);
    slfm_galvo_put_u32(p + 8, st->steps);
    slfm_galvo_put_u32(p + 12, st->triggers);
    slfm_galvo_put_u32(p + 16, st->missed_triggers);
    slfm_galvo_put_u32(p + 20, st->uptime_ms);
}

uint32_t slfm_galvo_crc32(const void *data, size_t n)
{
    const uint8_t *p = data;
    uint32_t crc = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++) {
        crc ^= p[i];
        for (int k = 0; k < 8; k++)
            crc = (crc >> 1) ^ (0xEDB88320u & (0u - (crc & 1u)));
    }
    return crc ^ 0xFFFFFFFFu;
}
