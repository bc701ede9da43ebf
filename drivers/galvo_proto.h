/* The galvo controller's USB wire protocol, version 1.0 (proto/galvo-usb.md is the specification):
 * constants, and encoding/decoding of the 16-byte header and the fixed payloads. */
#ifndef SLFM_DRIVERS_GALVO_PROTO_H
#define SLFM_DRIVERS_GALVO_PROTO_H

#include <stddef.h>
#include <stdint.h>

#define SLFM_GALVO_PROTO_MAJOR 1
#define SLFM_GALVO_PROTO_MINOR 0
#define SLFM_GALVO_HEADER_BYTES 16
#define SLFM_GALVO_MAX_MESSAGE 512
#define SLFM_GALVO_MAX_PAYLOAD (SLFM_GALVO_MAX_MESSAGE - SLFM_GALVO_HEADER_BYTES)
#define SLFM_GALVO_REPLY_BIT 0x80

/* USB interface identity (§1). */
#define SLFM_GALVO_USB_CLASS 0xFF
#define SLFM_GALVO_USB_SUBCLASS 0x53
#define SLFM_GALVO_USB_PROTOCOL 0x01

enum {
    SLFM_GALVO_OP_GET_VERSION = 0x01,
    SLFM_GALVO_OP_LOAD_TABLE = 0x02,
    SLFM_GALVO_OP_STEP = 0x03,
    SLFM_GALVO_OP_GET_POSITION = 0x04,
    SLFM_GALVO_OP_GET_STATUS = 0x05,
    SLFM_GALVO_OP_SET_MODE = 0x06,
    SLFM_GALVO_OP_RESET = 0x07,
};

/* Reply status codes (§4). */
typedef enum {
    SLFM_GALVO_ST_OK = 0,
    SLFM_GALVO_ST_BAD_MAGIC = 1,
    SLFM_GALVO_ST_BAD_VERSION = 2,
    SLFM_GALVO_ST_BAD_OPCODE = 3,
    SLFM_GALVO_ST_BAD_LENGTH = 4,
    SLFM_GALVO_ST_BAD_ARGUMENT = 5,
    SLFM_GALVO_ST_NO_TABLE = 6,
    SLFM_GALVO_ST_BUSY = 7,
    SLFM_GALVO_ST_FAULT = 8,
    SLFM_GALVO_ST_WRONG_MODE = 9,
} slfm_galvo_wire_status;

const char *slfm_galvo_status_name(unsigned status); /* "NO_TABLE", ... or "status 42" */
const char *slfm_galvo_opcode_name(unsigned opcode); /* "STEP", ... */

/* Payload sizes (§5). */
#define SLFM_GALVO_VERSION_REQ_BYTES 4
#define SLFM_GALVO_VERSION_REPLY_BYTES 28
#define SLFM_GALVO_LOAD_REPLY_BYTES 8
#define SLFM_GALVO_STEP_REQ_BYTES 4
#define SLFM_GALVO_POSITION_BYTES 20
#define SLFM_GALVO_STATUS_BYTES 24
#define SLFM_GALVO_MODE_BYTES 4
#define SLFM_GALVO_ERROR_BYTES 4

typedef struct {
    uint8_t major, minor, opcode, flags;
    uint16_t seq, length, status;
} slfm_galvo_header;

typedef struct {
    uint8_t proto_major, proto_minor, fw_major, fw_minor;
    uint16_t max_entries;
    uint8_t dac_bits, flags;
    uint32_t full_scale_uv;
    char serial[17]; /* NUL-terminated */
} slfm_galvo_version_reply;

typedef struct {
    uint16_t index;
    int32_t x, y;
    uint32_t steps, triggers;
} slfm_galvo_wire_position;

typedef struct {
    uint8_t state, mode, edge;
    uint16_t fault, table_count;
    uint32_t steps, triggers, missed_triggers, uptime_ms;
} slfm_galvo_wire_status_block;

/* Writes header + payload into buf (>= 16 + length bytes); returns the message size. */
size_t slfm_galvo_encode(uint8_t *buf, const slfm_galvo_header *h, const void *payload);
/* Parses a header; -1 (with a message) if fewer than 16 bytes or the magic is wrong. */
int slfm_galvo_decode_header(const uint8_t *buf, size_t n, slfm_galvo_header *h);

void slfm_galvo_put_u16(uint8_t *p, uint16_t v);
void slfm_galvo_put_u32(uint8_t *p, uint32_t v);
uint16_t slfm_galvo_get_u16(const uint8_t *p);
uint32_t slfm_galvo_get_u32(const uint8_t *p);

void slfm_galvo_decode_version(const uint8_t *p, slfm_galvo_version_reply *v);
void slfm_galvo_decode_position(const uint8_t *p, slfm_galvo_wire_position *pos);
void slfm_galvo_decode_status(const uint8_t *p, slfm_galvo_wire_status_block *st);
void slfm_galvo_encode_position(uint8_t *p, const slfm_galvo_wire_position *pos);
void slfm_galvo_encode_status(uint8_t *p, const slfm_galvo_wire_status_block *st);

/* CRC-32 (IEEE 802.3 / zlib) of n bytes. */
uint32_t slfm_galvo_crc32(const void *data, size_t n);

#endif
