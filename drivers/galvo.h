/* The scan galvo: a table of mirror positions (the sLFM's 3x3 = 9 scan positions) that the
 * controller steps through on each hardware trigger edge (camera-master or external-master
 * synchronisation) or on command, reporting where it is. Two backends with the same semantics:
 *   - USB (drivers/galvo_usb.c, libusb-1.0), speaking proto/galvo-usb.md;
 *   - simulated (drivers/galvo_sim.c), the same controller model without the wire.
 *
 * Units: the interface takes and reports volts at the amplifier input (x: fast mirror, y: slow
 * mirror), |v| <= full_scale_volts. The controller works in signed DAC codes,
 * code = round(v / full_scale * (2^(dac_bits-1) - 1)); positions report both.
 *
 * Threads: every function may be called from any thread; calls are serialised inside.
 * Errors: -1 with a one-line message naming the galvo ("galvo usb:1209:0001:GALVO-0001: STEP:
 * device replied NO_TABLE (no scan table loaded)"). A galvo that disappears from the bus turns
 * SLFM_GALVO_UNPLUGGED; every later call fails at once with "...: unplugged". Counters never reset.
 */
#ifndef SLFM_DRIVERS_GALVO_H
#define SLFM_DRIVERS_GALVO_H

#include <stdbool.h>
#include <stddef.h>
#include <stdint.h>

#define SLFM_GALVO_SCAN_POSITIONS 9
#define SLFM_GALVO_MAX_TABLE 60 /* entries that fit one protocol message */

typedef struct {
    double x_volts, y_volts;
} slfm_galvo_point;

typedef enum { SLFM_GALVO_STEP_ON_COMMAND, SLFM_GALVO_STEP_ON_TRIGGER } slfm_galvo_mode;
typedef enum { SLFM_GALVO_EDGE_RISING, SLFM_GALVO_EDGE_FALLING } slfm_galvo_edge;

typedef enum {
    SLFM_GALVO_READY,     /* table loaded, no fault */
    SLFM_GALVO_NO_TABLE,  /* nothing loaded yet */
    SLFM_GALVO_FAULT,     /* the amplifier reported a fault: moves refused until reset */
    SLFM_GALVO_UNPLUGGED, /* the device left the bus */
    SLFM_GALVO_UNKNOWN,   /* the last exchange failed (timeout, protocol error) */
} slfm_galvo_state;

const char *slfm_galvo_state_name(slfm_galvo_state s); /* "ready", "no-table", ... */

typedef struct {
    char device[96];         /* "usb:1209:0001:GALVO-0001" or "sim:<name>" */
    char serial[32];
    unsigned proto_major, proto_minor, fw_major, fw_minor;
    unsigned dac_bits;
    double full_scale_volts;
    unsigned max_entries;
} slfm_galvo_info;

typedef struct {
    unsigned index;          /* current table entry */
    int32_t x_code, y_code;
    double x_volts, y_volts;
    uint32_t steps;          /* moves since the controller powered on */
    uint32_t triggers;       /* trigger edges it has seen */
} slfm_galvo_position;

typedef struct {
    slfm_galvo_state state;
    slfm_galvo_mode mode;
    slfm_galvo_edge edge;
    unsigned fault;          /* 0 none, 1 amplifier, 2 over-temperature, 3 position error, 4 supply */
    unsigned table_count;
    uint32_t steps, triggers, missed_triggers, uptime_ms;
} slfm_galvo_status;

typedef struct {
    uint64_t commands;        /* requests sent */
    uint64_t device_errors;   /* replies with a status other than OK */
    uint64_t transport_errors;/* USB failures (including timeouts) */
    uint64_t timeouts;        /* no reply in time */
    uint64_t stale_replies;   /* replies to an earlier, timed-out request, discarded */
    uint64_t unplugs;         /* 1 once the device left */
} slfm_galvo_counters;

typedef struct slfm_galvo slfm_galvo;

/* "usb:<vid>:<pid>[:<serial>]" (hex ids) or "sim[:<name>]". */
int slfm_galvo_open(const char *address, slfm_galvo **out);
/* Opens the galvo with this VID:PID (and serial, if not NULL); fails if none or, without a serial,
 * more than one matches. Negotiates the protocol version (major 1). */
int slfm_galvo_open_usb(uint16_t vid, uint16_t pid, const char *serial, slfm_galvo **out);

typedef struct {
    char name[32];
    unsigned dac_bits;        /* default 16 */
    double full_scale_volts;  /* default 10 */
    unsigned max_entries;     /* default 60 */
    double settle_us;         /* default 200 */
} slfm_galvo_sim_options;
void slfm_galvo_sim_options_default(slfm_galvo_sim_options *opt);
int slfm_galvo_open_sim(const slfm_galvo_sim_options *opt, slfm_galvo **out);

const char *slfm_galvo_name(const slfm_galvo *g);
void slfm_galvo_info_get(slfm_galvo *g, slfm_galvo_info *out);

/* Loads n (1..max_entries) positions, in volts; the galvo moves to entry 0. The device's checksum
 * of what it stored is verified. */
int slfm_galvo_load_table(slfm_galvo *g, const slfm_galvo_point *points, size_t n);
int slfm_galvo_set_mode(slfm_galvo *g, slfm_galvo_mode mode, slfm_galvo_edge edge);
/* Command mode only: target = -1 for the next entry (wrapping), else the entry index. */
int slfm_galvo_step(slfm_galvo *g, int target, slfm_galvo_position *out);
int slfm_galvo_get_position(slfm_galvo *g, slfm_galvo_position *out);
int slfm_galvo_get_status(slfm_galvo *g, slfm_galvo_status *out);
/* Clears a fault (if its cause is gone) and returns to entry 0. */
int slfm_galvo_reset(slfm_galvo *g, slfm_galvo_status *out);
/* The last known state, without talking to the device. */
slfm_galvo_state slfm_galvo_state_get(slfm_galvo *g);
void slfm_galvo_counters_get(slfm_galvo *g, slfm_galvo_counters *out);
void slfm_galvo_close(slfm_galvo *g); /* NULL is fine */

/* Converts volts to the controller's code (the same rounding the driver uses). */
int32_t slfm_galvo_volts_to_code(double volts, double full_scale_volts, unsigned dac_bits);
double slfm_galvo_code_to_volts(int32_t code, double full_scale_volts, unsigned dac_bits);

/* ---- simulated galvo only ---- */
bool slfm_galvo_is_sim(const slfm_galvo *g);
/* An edge on the controller's trigger input (level true = rising edge) at monotonic_ns (0: now). */
int slfm_galvo_sim_trigger(slfm_galvo *g, bool rising, uint64_t monotonic_ns);
/* Adapter with the camera simulator's exposure-hook / GPIO trigger-hook signature: the level is the
 * trigger input's level. ctx is the simulated slfm_galvo. */
void slfm_galvo_sim_trigger_hook(void *ctx, bool level, uint64_t monotonic_ns);
int slfm_galvo_sim_set_fault(slfm_galvo *g, unsigned fault);
/* The simulated device leaves the bus: the galvo reports UNPLUGGED from the next call on. */
int slfm_galvo_sim_unplug(slfm_galvo *g);

#endif
