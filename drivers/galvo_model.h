/* The galvo controller's behaviour as proto/galvo-usb.md specifies it: the scan table, the index,
 * command and trigger modes, settling, faults and the counters. The simulated galvo runs this model
 * directly; the tests' emulated USB device runs it behind the wire protocol, so both backends have
 * the same semantics by construction.
 *
 * Times are CLOCK_MONOTONIC ns supplied by the caller. Not thread-safe: the owner locks. */
#ifndef SLFM_DRIVERS_GALVO_MODEL_H
#define SLFM_DRIVERS_GALVO_MODEL_H

#include <stdbool.h>
#include <stdint.h>

#define SLFM_GALVO_MODEL_MAX_ENTRIES 64

enum { SLFM_GALVO_MODE_COMMAND = 0, SLFM_GALVO_MODE_TRIGGER = 1 };
enum { SLFM_GALVO_EDGE_RISING_WIRE = 0, SLFM_GALVO_EDGE_FALLING_WIRE = 1 };
enum { SLFM_GALVO_STATE_READY = 0, SLFM_GALVO_STATE_NO_TABLE = 1, SLFM_GALVO_STATE_FAULT = 2 };

typedef struct {
    /* Identity and limits. */
    unsigned dac_bits;          /* 12..24 */
    uint32_t full_scale_uv;
    uint16_t max_entries;       /* <= SLFM_GALVO_MODEL_MAX_ENTRIES */
    uint64_t settle_ns;         /* mirrors settle this long after a move */
    /* State. */
    uint16_t count, index;
    int32_t x[SLFM_GALVO_MODEL_MAX_ENTRIES], y[SLFM_GALVO_MODEL_MAX_ENTRIES];
    uint8_t mode, edge;
    uint16_t fault;
    uint64_t moved_at_ns;       /* time of the last move */
    bool moved;
    uint64_t boot_ns;
    uint32_t steps, triggers, missed_triggers;
} slfm_galvo_model;

/* A 16-bit, +-10 V, 64-entry controller that settles in settle_ns. */
void slfm_galvo_model_init(slfm_galvo_model *m, uint64_t settle_ns, uint64_t now_ns);

int32_t slfm_galvo_model_max_code(const slfm_galvo_model *m); /* 2^(bits-1) - 1 */

/* Each returns a wire status (SLFM_GALVO_ST_*) and sets *detail for errors (may be NULL). */
unsigned slfm_galvo_model_load(slfm_galvo_model *m, uint16_t count, const int32_t *x, const int32_t *y,
                               uint64_t now_ns, uint32_t *detail);
unsigned slfm_galvo_model_step(slfm_galvo_model *m, int target, uint64_t now_ns, uint32_t *detail);
unsigned slfm_galvo_model_set_mode(slfm_galvo_model *m, uint8_t mode, uint8_t edge, uint32_t *detail);
unsigned slfm_galvo_model_reset(slfm_galvo_model *m, uint64_t now_ns);
/* A trigger-input edge (rising = true). In trigger mode the matching edge steps to the next entry,
 * unless settling, faulted or without a table (then it is a missed trigger). */
void slfm_galvo_model_trigger_edge(slfm_galvo_model *m, bool rising, uint64_t now_ns);
/* An amplifier fault (0 clears nothing: use reset). */
void slfm_galvo_model_set_fault(slfm_galvo_model *m, uint16_t fault);
uint8_t slfm_galvo_model_state(const slfm_galvo_model *m);

#endif
