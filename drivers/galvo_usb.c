/* The USB galvo backend: libusb-1.0, the vendor interface and bulk endpoint pair of
 * proto/galvo-usb.md, one request/reply exchange at a time, and unplug detection (a
 * LIBUSB_ERROR_NO_DEVICE from any transfer, or libusb's "device left" hotplug event). */
#include "drivers/galvo_backend.h"

#include "recon/error.h"

#include <libusb.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define REPLY_TIMEOUT_MS 200u
#define MAX_STALE_REPLIES 8

typedef struct {
    char device[96];
    libusb_context *ctx;
    libusb_device_handle *h;
    libusb_device *dev;
    int iface;
    uint8_t ep_out, ep_in;
    bool claimed, have_hotplug;
    libusb_hotplug_callback_handle hotplug;
    atomic_bool left;
    uint16_t seq;
    uint64_t timeouts, stale;
} usb_galvo;

static int hotplug_left(libusb_context *ctx, libusb_device *dev, libusb_hotplug_event event, void *user)
{
    (void)ctx;
    usb_galvo *u = user;
    if (event == LIBUSB_HOTPLUG_EVENT_DEVICE_LEFT && dev == u->dev)
        atomic_store(&u->left, true);
    return 0; /* stay registered */
}

/* Maps a libusb failure to a message; NO_DEVICE means the galvo is gone. */
static int usb_fail(usb_galvo *u, int r, const char *what, bool *unplugged)
{
    if (r == LIBUSB_ERROR_NO_DEVICE) {
        atomic_store(&u->left, true);
        *unplugged = true;
        return slfm_fail("unplugged (LIBUSB_ERROR_NO_DEVICE while %s)", what);
    }
    if (r == LIBUSB_ERROR_TIMEOUT) {
        u->timeouts++;
        return slfm_fail("no reply within %u ms (%s)", REPLY_TIMEOUT_MS, what);
    }
    return slfm_fail("USB error %s while %s", libusb_error_name(r), what);
}

static int usb_transact(void *impl, uint8_t op, const uint8_t *req, uint16_t req_len, uint8_t *reply,
                        uint16_t *reply_len, unsigned *status, bool *unplugged)
{
    usb_galvo *u = impl;
    *unplugged = false;
    /* Deliver pending hotplug events (they run in libusb's event handling). */
    struct timeval zero = {0, 0};
    libusb_handle_events_timeout_completed(u->ctx, &zero, NULL);
    if (atomic_load(&u->left)) {
        *unplugged = true;
        return slfm_fail("unplugged (USB device left)");
    }
    if (req_len > SLFM_GALVO_MAX_PAYLOAD)
        return slfm_fail("request of %u bytes exceeds the protocol's %d", req_len, SLFM_GALVO_MAX_PAYLOAD);
    uint8_t msg[SLFM_GALVO_MAX_MESSAGE];
    uint16_t seq = ++u->seq;
    slfm_galvo_header h = {.major = SLFM_GALVO_PROTO_MAJOR, .minor = SLFM_GALVO_PROTO_MINOR, .opcode = op,
                           .seq = seq, .length = req_len};
    size_t n = slfm_galvo_encode(msg, &h, req);
    int done = 0;
    int r = libusb_bulk_transfer(u->h, u->ep_out, msg, (int)n, &done, REPLY_TIMEOUT_MS);
    if (r != 0)
        return usb_fail(u, r, "sending the request", unplugged);
    if ((size_t)done != n)
        return slfm_fail("sent %d of %zu request bytes", done, n);
    for (int tries = 0; tries <= MAX_STALE_REPLIES; tries++) {
        uint8_t in[SLFM_GALVO_MAX_MESSAGE] = {0};
        int got = 0;
        r = libusb_bulk_transfer(u->h, u->ep_in, in, sizeof in, &got, REPLY_TIMEOUT_MS);
        if (r != 0)
            return usb_fail(u, r, "waiting for the reply", unplugged);
        slfm_galvo_header rh;
        if (slfm_galvo_decode_header(in, (size_t)got, &rh) < 0)
            return slfm_error_prefix("reply");
        if (rh.seq != seq) { /* the answer to an earlier request we stopped waiting for */
            u->stale++;
            continue;
        }
        if (rh.opcode != (op | SLFM_GALVO_REPLY_BIT))
            return slfm_fail("reply has opcode 0x%02x, expected 0x%02x", rh.opcode, op | SLFM_GALVO_REPLY_BIT);
        if (SLFM_GALVO_HEADER_BYTES + (size_t)rh.length != (size_t)got)
            return slfm_fail("reply announces %u payload bytes but carries %d", rh.length,
                             got - SLFM_GALVO_HEADER_BYTES);
        if (op != SLFM_GALVO_OP_GET_VERSION && rh.major != SLFM_GALVO_PROTO_MAJOR)
            return slfm_fail("reply in protocol %u.%u", rh.major, rh.minor);
        memcpy(reply, in + SLFM_GALVO_HEADER_BYTES, rh.length);
        *reply_len = rh.length;
        *status = rh.status;
        return 0;
    }
    return slfm_fail("%d replies to earlier requests and none to this one", MAX_STALE_REPLIES + 1);
}

static void usb_add_counters(void *impl, slfm_galvo_counters *c)
{
    usb_galvo *u = impl;
    c->timeouts += u->timeouts;
    c->stale_replies += u->stale;
}

static void usb_destroy(void *impl)
{
    usb_galvo *u = impl;
    if (u->have_hotplug)
        libusb_hotplug_deregister_callback(u->ctx, u->hotplug);
    if (u->claimed && !atomic_load(&u->left))
        libusb_release_interface(u->h, u->iface);
    if (u->h)
        libusb_close(u->h);
    if (u->dev)
        libusb_unref_device(u->dev);
    if (u->ctx)
        libusb_exit(u->ctx);
    free(u);
}

static const slfm_galvo_ops usb_ops = {
    .name = "usb",
    .transact = usb_transact,
    .add_counters = usb_add_counters,
    .destroy = usb_destroy,
};

/* Finds the vendor interface and its bulk endpoints in the active configuration. */
static int find_interface(usb_galvo *u)
{
    struct libusb_config_descriptor *cfg = NULL;
    int r = libusb_get_active_config_descriptor(u->dev, &cfg);
    if (r != 0)
        return slfm_fail("galvo %s: read the configuration descriptor: %s", u->device, libusb_error_name(r));
    int found = -1;
    for (int i = 0; i < cfg->bNumInterfaces && found < 0; i++) {
        if (cfg->interface[i].num_altsetting < 1)
            continue;
        const struct libusb_interface_descriptor *d = &cfg->interface[i].altsetting[0];
        if (d->bInterfaceClass != SLFM_GALVO_USB_CLASS || d->bInterfaceSubClass != SLFM_GALVO_USB_SUBCLASS ||
            d->bInterfaceProtocol != SLFM_GALVO_USB_PROTOCOL)
            continue;
        u->ep_in = u->ep_out = 0;
        for (int e = 0; e < d->bNumEndpoints; e++) {
            const struct libusb_endpoint_descriptor *ep = &d->endpoint[e];
            if ((ep->bmAttributes & 3) != LIBUSB_TRANSFER_TYPE_BULK)
                continue;
            if (ep->bEndpointAddress & LIBUSB_ENDPOINT_IN)
                u->ep_in = ep->bEndpointAddress;
            else
                u->ep_out = ep->bEndpointAddress;
        }
        if (u->ep_in && u->ep_out)
            found = d->bInterfaceNumber;
    }
    libusb_free_config_descriptor(cfg);
    if (found < 0)
        return slfm_fail("galvo %s: no interface of class ff/53/01 with a bulk IN and a bulk OUT endpoint", u->device);
    u->iface = found;
    return 0;
}

int slfm_galvo_open_usb(uint16_t vid, uint16_t pid, const char *serial, slfm_galvo **out)
{
    *out = NULL;
    usb_galvo *u = calloc(1, sizeof *u);
    if (!u)
        return slfm_fail("galvo usb:%04x:%04x: out of memory", vid, pid);
    snprintf(u->device, sizeof u->device, "usb:%04x:%04x%s%s", vid, pid, serial ? ":" : "", serial ? serial : "");
    int r = libusb_init(&u->ctx);
    if (r != 0) {
        slfm_fail("galvo %s: libusb_init: %s", u->device, libusb_error_name(r));
        u->ctx = NULL;
        usb_destroy(u);
        return -1;
    }
    libusb_device **list = NULL;
    ssize_t nd = libusb_get_device_list(u->ctx, &list);
    if (nd < 0) {
        slfm_fail("galvo %s: list USB devices: %s", u->device, libusb_error_name((int)nd));
        usb_destroy(u);
        return -1;
    }
    int matches = 0, last_error = 0;
    char seen[160] = "";
    for (ssize_t i = 0; i < nd; i++) {
        struct libusb_device_descriptor d;
        if (libusb_get_device_descriptor(list[i], &d) != 0 || d.idVendor != vid || d.idProduct != pid)
            continue;
        libusb_device_handle *h = NULL;
        r = libusb_open(list[i], &h);
        if (r != 0) {
            last_error = r;
            continue;
        }
        unsigned char sn[64] = "";
        if (d.iSerialNumber && libusb_get_string_descriptor_ascii(h, d.iSerialNumber, sn, sizeof sn) < 0)
            sn[0] = 0;
        snprintf(seen + strlen(seen), sizeof seen - strlen(seen), "%s%s", seen[0] ? ", " : "",
                 sn[0] ? (char *)sn : "(no serial)");
        if (serial && strcmp((char *)sn, serial) != 0) {
            libusb_close(h);
            continue;
        }
        matches++;
        if (u->h) { /* a second match without a serial to choose */
            libusb_close(h);
            continue;
        }
        u->h = h;
        u->dev = libusb_ref_device(list[i]);
        if (!serial && sn[0])
            snprintf(u->device, sizeof u->device, "usb:%04x:%04x:%s", vid, pid, (char *)sn);
    }
    libusb_free_device_list(list, 1);
    if (!u->h) {
        if (last_error)
            slfm_fail("galvo %s: cannot open the device: %s%s", u->device, libusb_error_name(last_error),
                      last_error == LIBUSB_ERROR_ACCESS ? " (check the udev rule and group)" : "");
        else if (seen[0])
            slfm_fail("galvo %s: no galvo with serial %s (found: %s)", u->device, serial ? serial : "?", seen);
        else
            slfm_fail("galvo %s: not found on USB", u->device);
        usb_destroy(u);
        return -1;
    }
    if (matches > 1) {
        slfm_fail("galvo %s: %d galvos match (serials %s); give the serial", u->device, matches, seen);
        usb_destroy(u);
        return -1;
    }
    if (find_interface(u) < 0) {
        usb_destroy(u);
        return -1;
    }
    libusb_set_auto_detach_kernel_driver(u->h, 1); /* not supported everywhere: harmless */
    r = libusb_claim_interface(u->h, u->iface);
    if (r != 0) {
        slfm_fail("galvo %s: claim interface %d: %s", u->device, u->iface, libusb_error_name(r));
        usb_destroy(u);
        return -1;
    }
    u->claimed = true;
    if (libusb_has_capability(LIBUSB_CAP_HAS_HOTPLUG) &&
        libusb_hotplug_register_callback(u->ctx, LIBUSB_HOTPLUG_EVENT_DEVICE_LEFT, 0, vid, pid,
                                         LIBUSB_HOTPLUG_MATCH_ANY, hotplug_left, u, &u->hotplug) == 0)
        u->have_hotplug = true;
    char device[96];
    snprintf(device, sizeof device, "%s", u->device);
    return slfm_galvo_create(&usb_ops, u, device, out);
}
