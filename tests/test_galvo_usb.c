/* The USB galvo backend (libusb-1.0) against a galvo controller emulated with umockdev (run under
 * umockdev-wrapper).
 *
 * The testbed holds a USB device 1209:0001 (sysfs attributes, descriptors, /dev/bus/usb/001/002).
 * Its usbdevfs ioctls come to this file through umockdev's ioctl-handler API (UMockdevIoctlBase):
 * SUBMITURB/REAPURB(NDELAY)/DISCARDURB for the string-descriptor control transfers and the bulk
 * endpoint pair, CLAIM/RELEASEINTERFACE, GET_CAPABILITIES. Behind the bulk endpoints sits a
 * programmable controller: its own parser of proto/galvo-usb.md (written here from the
 * specification, independently of drivers/galvo_proto.c) in front of the controller model
 * (drivers/galvo_model.c). libusb is unmodified: it enumerates through the emulated sysfs/udev,
 * opens the emulated node, and polls/reaps as with the kernel.
 *
 * Covers: open by VID:PID and serial, version negotiation (a protocol-2 device is refused), the
 * 3x3 table and its checksum, command and trigger stepping, every device error, a late reply
 * (timeout, then the stale reply discarded by sequence number), a corrupt reply, and unplug
 * (the device starts failing with ENODEV and umockdev removes it) -> "unplugged" and no further I/O.
 * Skips (77) when not run under umockdev-wrapper. */
#include "drivers/galvo.h"
#include "drivers/galvo_model.h"
#include "drivers/galvo_proto.h"
#include "recon/error.h"
#include "tests/check.h"

#include <errno.h>
#include <linux/usbdevice_fs.h>
#include <math.h>
#include <stddef.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <time.h>
#include <umockdev.h>

#define SERIAL "GALVO-0001"
#define SYSPATH "/sys/devices/pci0000:00/0000:00:14.0/usb1/1-1"
#define DEVNODE "/dev/bus/usb/001/002"

/* ---- the emulated controller ---- */

typedef struct {
    GMutex lock;
    slfm_galvo_model model;
    uint8_t major;        /* protocol major it speaks */
    bool hold_reply;      /* withhold the next reply (until released) */
    GByteArray *held;
    bool corrupt_reply;   /* send the next reply with a bad magic */
    bool unplugged;       /* every ioctl fails with ENODEV */
    int requests;         /* requests parsed */
    GQueue in_urbs;       /* UMockdevIoctlData * of pending bulk IN URBs */
    GQueue replies;       /* GByteArray * waiting for an IN URB */
    GQueue reapable;      /* UMockdevIoctlData * of completed URBs */
} fake_galvo;

static fake_galvo fk;

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static void le16(uint8_t *p, unsigned v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static void le32(uint8_t *p, uint32_t v)
{
    for (int i = 0; i < 4; i++)
        p[i] = (uint8_t)(v >> (8 * i));
}

static uint32_t rd32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

/* CRC-32 (IEEE), table-driven: a second implementation, independent of the driver's. */
static uint32_t crc32_ieee(const uint8_t *p, size_t n)
{
    static uint32_t table[256];
    if (!table[1])
        for (uint32_t i = 0; i < 256; i++) {
            uint32_t c = i;
            for (int k = 0; k < 8; k++)
                c = c & 1 ? 0xEDB88320u ^ (c >> 1) : c >> 1;
            table[i] = c;
        }
    uint32_t c = 0xFFFFFFFFu;
    for (size_t i = 0; i < n; i++)
        c = table[(c ^ p[i]) & 0xFF] ^ (c >> 8);
    return c ^ 0xFFFFFFFFu;
}

/* Builds a reply: header per §3 then payload. */
static GByteArray *reply(uint8_t opcode, uint16_t seq, uint16_t status, const uint8_t *payload, uint16_t len)
{
    uint8_t h[16] = {'S', 'L', 'G', 'V', fk.major, 0, opcode, 0};
    le16(h + 8, seq);
    le16(h + 10, len);
    le16(h + 12, status);
    GByteArray *r = g_byte_array_new();
    g_byte_array_append(r, h, 16);
    if (len)
        g_byte_array_append(r, payload, len);
    return r;
}

static GByteArray *error_reply(uint8_t opcode, uint16_t seq, unsigned status, uint32_t detail)
{
    uint8_t d[4];
    le32(d, detail);
    return reply(opcode | 0x80, seq, (uint16_t)status, d, 4);
}

static void position_payload(uint8_t p[20])
{
    const slfm_galvo_model *m = &fk.model;
    memset(p, 0, 20);
    le16(p, m->index);
    le32(p + 4, (uint32_t)(m->count ? m->x[m->index] : 0));
    le32(p + 8, (uint32_t)(m->count ? m->y[m->index] : 0));
    le32(p + 12, m->steps);
    le32(p + 16, m->triggers);
}

static void status_payload(uint8_t p[24])
{
    const slfm_galvo_model *m = &fk.model;
    memset(p, 0, 24);
    p[0] = slfm_galvo_model_state(m);
    p[1] = m->mode;
    p[2] = m->edge;
    le16(p + 4, m->fault);
    le16(p + 6, m->count);
    le32(p + 8, m->steps);
    le32(p + 12, m->triggers);
    le32(p + 16, m->missed_triggers);
    le32(p + 20, (uint32_t)((now_ns() - m->boot_ns) / 1000000));
}

/* The controller firmware: one request in, one reply out (fk.lock held). */
static GByteArray *handle_request(const uint8_t *q, size_t n)
{
    if (n < 16 || memcmp(q, "SLGV", 4) != 0)
        return error_reply(0x7F, 0, SLFM_GALVO_ST_BAD_MAGIC, 0);
    fk.requests++;
    uint8_t major = q[4], op = q[6];
    uint16_t seq = (uint16_t)(q[8] | q[9] << 8), len = (uint16_t)(q[10] | q[11] << 8);
    const uint8_t *pl = q + 16;
    if (16 + (size_t)len != n)
        return error_reply(op, seq, SLFM_GALVO_ST_BAD_LENGTH, 16u + len);
    if (op != SLFM_GALVO_OP_GET_VERSION && major != fk.major)
        return error_reply(op, seq, SLFM_GALVO_ST_BAD_VERSION, (uint32_t)fk.major << 8);
    slfm_galvo_model *m = &fk.model;
    uint32_t detail = 0;
    unsigned st;
    uint8_t out[32];
    switch (op) {
    case SLFM_GALVO_OP_GET_VERSION:
        if (len != 4)
            return error_reply(op, seq, SLFM_GALVO_ST_BAD_LENGTH, 4);
        memset(out, 0, 28);
        out[0] = fk.major;
        out[1] = 0;
        out[2] = 1;
        out[3] = 2;
        le16(out + 4, m->max_entries);
        out[6] = (uint8_t)m->dac_bits;
        le32(out + 8, m->full_scale_uv);
        memcpy(out + 12, SERIAL, strlen(SERIAL));
        return reply(op | 0x80, seq, 0, out, 28);
    case SLFM_GALVO_OP_LOAD_TABLE: {
        uint16_t count = len >= 4 ? (uint16_t)(pl[0] | pl[1] << 8) : 0;
        if (len < 4 || len != 4 + 8 * (size_t)count)
            return error_reply(op, seq, SLFM_GALVO_ST_BAD_LENGTH, 4u + 8u * count);
        int32_t x[SLFM_GALVO_MODEL_MAX_ENTRIES], y[SLFM_GALVO_MODEL_MAX_ENTRIES];
        if (count > SLFM_GALVO_MODEL_MAX_ENTRIES)
            return error_reply(op, seq, SLFM_GALVO_ST_BAD_ARGUMENT, count);
        for (int i = 0; i < count; i++) {
            x[i] = (int32_t)rd32(pl + 4 + 8 * i);
            y[i] = (int32_t)rd32(pl + 8 + 8 * i);
        }
        st = slfm_galvo_model_load(m, count, x, y, now_ns(), &detail);
        if (st)
            return error_reply(op, seq, st, detail);
        memset(out, 0, 8);
        le16(out, count);
        le32(out + 4, crc32_ieee(pl + 4, 8u * count));
        return reply(op | 0x80, seq, 0, out, 8);
    }
    case SLFM_GALVO_OP_STEP:
        if (len != 4)
            return error_reply(op, seq, SLFM_GALVO_ST_BAD_LENGTH, 4);
        st = slfm_galvo_model_step(m, (int16_t)(pl[0] | pl[1] << 8), now_ns(), &detail);
        if (st)
            return error_reply(op, seq, st, detail);
        position_payload(out);
        return reply(op | 0x80, seq, 0, out, 20);
    case SLFM_GALVO_OP_GET_POSITION:
        position_payload(out);
        return reply(op | 0x80, seq, 0, out, 20);
    case SLFM_GALVO_OP_GET_STATUS:
        status_payload(out);
        return reply(op | 0x80, seq, 0, out, 24);
    case SLFM_GALVO_OP_SET_MODE:
        if (len != 4)
            return error_reply(op, seq, SLFM_GALVO_ST_BAD_LENGTH, 4);
        st = slfm_galvo_model_set_mode(m, pl[0], pl[1], &detail);
        if (st)
            return error_reply(op, seq, st, detail);
        memset(out, 0, 4);
        out[0] = m->mode;
        out[1] = m->edge;
        return reply(op | 0x80, seq, 0, out, 4);
    case SLFM_GALVO_OP_RESET:
        slfm_galvo_model_reset(m, now_ns());
        status_payload(out);
        return reply(op | 0x80, seq, 0, out, 24);
    default:
        return error_reply(op, seq, SLFM_GALVO_ST_BAD_OPCODE, op);
    }
}

/* ---- usbdevfs ---- */

/* The URB's data buffer (a new reference: unref when done; the URB keeps it for write-back). */
static UMockdevIoctlData *urb_buffer(UMockdevIoctlData *urb_data)
{
    struct usbdevfs_urb *urb = (struct usbdevfs_urb *)urb_data->data;
    GError *err = NULL;
    UMockdevIoctlData *b = umockdev_ioctl_data_resolve(urb_data, offsetof(struct usbdevfs_urb, buffer),
                                                       (gsize)urb->buffer_length, &err);
    g_clear_error(&err);
    return b;
}

static void complete_urb(UMockdevIoctlData *urb_data, int status, int actual)
{
    struct usbdevfs_urb *urb = (struct usbdevfs_urb *)urb_data->data;
    urb->status = status;
    urb->actual_length = actual;
    g_queue_push_tail(&fk.reapable, urb_data);
}

/* Pairs pending IN URBs with queued replies. */
static void deliver(void)
{
    while (!g_queue_is_empty(&fk.in_urbs) && !g_queue_is_empty(&fk.replies)) {
        UMockdevIoctlData *u = g_queue_pop_head(&fk.in_urbs);
        GByteArray *r = g_queue_pop_head(&fk.replies);
        struct usbdevfs_urb *urb = (struct usbdevfs_urb *)u->data;
        UMockdevIoctlData *b = urb_buffer(u);
        int n = (int)r->len < urb->buffer_length ? (int)r->len : urb->buffer_length;
        memcpy(b->data, r->data, (size_t)n);
        g_object_unref(b);
        g_byte_array_unref(r);
        complete_urb(u, 0, n);
    }
}

/* A string descriptor (USB 2.0 §9.6.7): index 0 lists English (0x0409); others are UTF-16LE. */
static int string_descriptor(unsigned index, uint8_t *out, int max)
{
    static const char *strings[] = {NULL, "slfm", "galvo controller", SERIAL};
    uint8_t d[64];
    int n;
    if (index == 0) {
        d[0] = 4, d[1] = 3, d[2] = 0x09, d[3] = 0x04;
        n = 4;
    } else if (index < 4) {
        size_t len = strlen(strings[index]);
        d[0] = (uint8_t)(2 + 2 * len);
        d[1] = 3;
        for (size_t i = 0; i < len; i++)
            d[2 + 2 * i] = (uint8_t)strings[index][i], d[3 + 2 * i] = 0;
        n = d[0];
    } else {
        return -1;
    }
    n = n < max ? n : max;
    memcpy(out, d, (size_t)n);
    return n;
}

static gboolean finish(UMockdevIoctlClient *c, long result, int err)
{
    umockdev_ioctl_client_complete(c, result, err);
    return TRUE;
}

static gboolean on_ioctl(UMockdevIoctlBase *base, UMockdevIoctlClient *c, gpointer user)
{
    (void)base;
    (void)user;
    unsigned long req = umockdev_ioctl_client_get_request(c);
    UMockdevIoctlData *arg = umockdev_ioctl_client_get_arg(c);
    GError *err = NULL;
    g_mutex_lock(&fk.lock);
    gboolean r = TRUE;
    if (fk.unplugged && !((req == USBDEVFS_REAPURBNDELAY || req == USBDEVFS_REAPURB) &&
                          !g_queue_is_empty(&fk.reapable))) {
        r = finish(c, -1, ENODEV);
        goto out;
    }
    switch (req) {
    case USBDEVFS_GET_CAPABILITIES: {
        UMockdevIoctlData *d = umockdev_ioctl_data_resolve(arg, 0, sizeof(uint32_t), &err);
        *(uint32_t *)d->data = USBDEVFS_CAP_BULK_CONTINUATION | USBDEVFS_CAP_NO_PACKET_SIZE_LIM |
                               USBDEVFS_CAP_REAP_AFTER_DISCONNECT | USBDEVFS_CAP_ZERO_PACKET;
        r = finish(c, 0, 0);
        g_object_unref(d);
        break;
    }
    case USBDEVFS_CLAIMINTERFACE:
    case USBDEVFS_RELEASEINTERFACE:
    case USBDEVFS_CLEAR_HALT:
    case USBDEVFS_RESETEP:
        r = finish(c, 0, 0);
        break;
    case USBDEVFS_GETDRIVER:
    case USBDEVFS_IOCTL: /* no kernel driver bound to detach */
        r = finish(c, -1, ENODATA);
        break;
    case USBDEVFS_SUBMITURB: {
        UMockdevIoctlData *u = umockdev_ioctl_data_resolve(arg, 0, sizeof(struct usbdevfs_urb), &err);
        if (!u) {
            r = finish(c, -1, EFAULT);
            break;
        }
        /* Our reference to u lasts until the URB is reaped. */
        struct usbdevfs_urb *urb = (struct usbdevfs_urb *)u->data;
        if (urb->type == USBDEVFS_URB_TYPE_CONTROL) {
            UMockdevIoctlData *b = urb_buffer(u);
            const uint8_t *s = b->data;
            unsigned wvalue = s[2] | s[3] << 8, wlength = s[6] | s[7] << 8;
            int n = -1;
            if (s[0] == 0x80 && s[1] == 6 && (wvalue >> 8) == 3)
                n = string_descriptor(wvalue & 0xFF, b->data + 8, (int)wlength);
            g_object_unref(b);
            if (n < 0)
                complete_urb(u, -EPIPE, 0); /* stall */
            else
                complete_urb(u, 0, n);
        } else if (urb->type == USBDEVFS_URB_TYPE_BULK && urb->endpoint == 0x01) {
            UMockdevIoctlData *b = urb_buffer(u);
            GByteArray *rep = handle_request(b->data, (size_t)urb->buffer_length);
            g_object_unref(b);
            if (fk.corrupt_reply) {
                rep->data[0] = 'X';
                fk.corrupt_reply = false;
            }
            if (fk.hold_reply) {
                fk.held = rep;
                fk.hold_reply = false;
            } else {
                g_queue_push_tail(&fk.replies, rep);
            }
            complete_urb(u, 0, urb->buffer_length);
        } else if (urb->type == USBDEVFS_URB_TYPE_BULK && urb->endpoint == 0x81) {
            g_queue_push_tail(&fk.in_urbs, u);
        } else {
            complete_urb(u, -EPIPE, 0);
        }
        deliver();
        r = finish(c, 0, 0);
        break;
    }
    case USBDEVFS_REAPURB:
    case USBDEVFS_REAPURBNDELAY: {
        UMockdevIoctlData *u = g_queue_pop_head(&fk.reapable);
        if (!u) {
            r = finish(c, -1, EAGAIN);
            break;
        }
        UMockdevIoctlData *d = umockdev_ioctl_data_resolve(arg, 0, sizeof(void *), &err);
        umockdev_ioctl_data_set_ptr(d, 0, u);
        r = finish(c, 0, 0);
        g_object_unref(d);
        g_object_unref(u);
        break;
    }
    case USBDEVFS_DISCARDURB: {
        unsigned long addr = *(unsigned long *)arg->data;
        r = FALSE;
        for (GList *l = fk.in_urbs.head; l; l = l->next) {
            UMockdevIoctlData *u = l->data;
            if (u->client_addr == addr) {
                g_queue_delete_link(&fk.in_urbs, l);
                complete_urb(u, -ENOENT, 0);
                r = finish(c, 0, 0);
                break;
            }
        }
        if (!r)
            r = finish(c, -1, EINVAL);
        break;
    }
    default:
        r = finish(c, -1, ENOTTY);
    }
out:
    g_clear_error(&err);
    g_mutex_unlock(&fk.lock);
    return r;
}

/* USB 2.0 descriptors: device (iManufacturer 1, iProduct 2, iSerialNumber 3), one configuration
 * with the vendor interface ff/53/01 and bulk endpoints 0x01 OUT / 0x81 IN, 64-byte packets. */
static const uint8_t descriptors[] = {
    18, 1, 0x00, 0x02, 0x00, 0x00, 0x00, 64, 0x09, 0x12, 0x01, 0x00, 0x00, 0x01, 1, 2, 3, 1,
    9, 2, 32, 0, 1, 1, 0, 0x80, 50,
    9, 4, 0, 0, 2, 0xFF, 0x53, 0x01, 0,
    7, 5, 0x01, 2, 64, 0, 0,
    7, 5, 0x81, 2, 64, 0, 0,
};

static UMockdevTestbed *make_testbed(UMockdevIoctlBase **handler)
{
    UMockdevTestbed *tb = umockdev_testbed_new();
    GString *s = g_string_new("P: /devices/pci0000:00/0000:00:14.0/usb1/1-1\n"
                              "N: bus/usb/001/002\n"
                              "E: SUBSYSTEM=usb\nE: DEVTYPE=usb_device\nE: DEVNAME=" DEVNODE "\n"
                              "E: BUSNUM=001\nE: DEVNUM=002\nE: PRODUCT=1209/1/100\n"
                              "A: idVendor=1209\\n\nA: idProduct=0001\\n\nA: busnum=1\\n\nA: devnum=2\\n\n"
                              "A: speed=12\\n\nA: bConfigurationValue=1\\n\nA: bNumConfigurations=1\\n\n"
                              "A: serial=" SERIAL "\\n\nA: dev=189:1\\n\nH: descriptors=");
    for (size_t i = 0; i < sizeof descriptors; i++)
        g_string_append_printf(s, "%02X", descriptors[i]);
    g_string_append(s, "\n");
    GError *err = NULL;
    if (!umockdev_testbed_add_from_string(tb, s->str, &err)) {
        fprintf(stderr, "testbed: %s\n", err->message);
        exit(1);
    }
    g_string_free(s, TRUE);
    *handler = umockdev_ioctl_base_new();
    g_signal_connect(*handler, "handle-ioctl", G_CALLBACK(on_ioctl), NULL);
    if (!umockdev_testbed_attach_ioctl(tb, DEVNODE, *handler, &err)) {
        fprintf(stderr, "attach: %s\n", err->message);
        exit(1);
    }
    return tb;
}

static void scan_table(slfm_galvo_point p[9])
{
    for (int k = 0; k < 9; k++) {
        p[k].x_volts = 0.42 * (k % 3 - 1);
        p[k].y_volts = -0.42 * (k / 3 - 1) + 1.0;
    }
}

static bool preloaded(void)
{
    const char *p = getenv("LD_PRELOAD");
    return p && strstr(p, "libumockdev-preload");
}

int main(void)
{
    if (!preloaded())
        SKIP_TEST("run this test under umockdev-wrapper (it emulates the galvo's USB device with umockdev)");
    g_mutex_init(&fk.lock);
    slfm_galvo_model_init(&fk.model, 0, now_ns());
    fk.major = 1;
    UMockdevIoctlBase *handler;
    UMockdevTestbed *tb = make_testbed(&handler);

    slfm_galvo *g = NULL;
    /* A wrong serial names what was found. */
    CHECK(slfm_galvo_open("usb:1209:0001:NOPE", &g) < 0);
    CHECK(strstr(slfm_error(), "no galvo with serial NOPE (found: " SERIAL ")") != NULL);
    CHECK(slfm_galvo_open("usb:1209:0002", &g) < 0);
    CHECK(strstr(slfm_error(), "usb:1209:0002: not found") != NULL);
    /* Version negotiation: a protocol-2 device is refused with both versions named. */
    fk.major = 2;
    CHECK(slfm_galvo_open("usb:1209:0001", &g) < 0);
    CHECK(strstr(slfm_error(), "speaks protocol 2.0; this driver speaks 1.x") != NULL);
    fk.major = 1;

    if (slfm_galvo_open("usb:1209:0001:" SERIAL, &g) < 0) {
        fprintf(stderr, "open: %s\n", slfm_error());
        return 1;
    }
    slfm_galvo_info info;
    slfm_galvo_info_get(g, &info);
    CHECK(strcmp(info.device, "usb:1209:0001:" SERIAL) == 0);
    CHECK(strcmp(info.serial, SERIAL) == 0);
    CHECK(info.proto_major == 1 && info.fw_major == 1 && info.fw_minor == 2);
    CHECK(info.dac_bits == 16 && fabs(info.full_scale_volts - 10) < 1e-12 && info.max_entries == 60);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_NO_TABLE);

    /* Device errors come back with the status and its meaning. */
    slfm_galvo_position pos;
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "STEP: device replied NO_TABLE (no scan table loaded") != NULL);
    CHECK(slfm_galvo_set_mode(g, SLFM_GALVO_STEP_ON_TRIGGER, SLFM_GALVO_EDGE_RISING) < 0);

    /* The 3x3 table: what the device stored is exactly the rounded codes. */
    slfm_galvo_point p[9];
    scan_table(p);
    CHECK(slfm_galvo_load_table(g, p, 9) == 0);
    g_mutex_lock(&fk.lock);
    CHECK_INT(fk.model.count, 9);
    for (int k = 0; k < 9; k++) {
        CHECK_INT(fk.model.x[k], lround(p[k].x_volts / 10 * 32767));
        CHECK_INT(fk.model.y[k], lround(p[k].y_volts / 10 * 32767));
    }
    g_mutex_unlock(&fk.lock);
    for (int k = 1; k <= 10; k++) {
        CHECK(slfm_galvo_step(g, -1, &pos) == 0);
        CHECK_INT(pos.index, k % 9);
        CHECK(fabs(pos.y_volts - p[k % 9].y_volts) <= 10.0 / 32767);
    }
    CHECK(slfm_galvo_step(g, 7, &pos) == 0 && pos.index == 7);
    CHECK(slfm_galvo_step(g, 12, &pos) < 0);
    CHECK(strstr(slfm_error(), "BAD_ARGUMENT") != NULL);

    /* Trigger mode: hardware edges (on the emulated controller) move it; STEP is refused. */
    CHECK(slfm_galvo_set_mode(g, SLFM_GALVO_STEP_ON_TRIGGER, SLFM_GALVO_EDGE_RISING) == 0);
    g_mutex_lock(&fk.lock);
    for (int k = 0; k < 4; k++) {
        slfm_galvo_model_trigger_edge(&fk.model, true, now_ns());
        slfm_galvo_model_trigger_edge(&fk.model, false, now_ns());
    }
    g_mutex_unlock(&fk.lock);
    CHECK(slfm_galvo_get_position(g, &pos) == 0);
    CHECK_INT(pos.index, (7 + 4) % 9);
    CHECK_INT(pos.triggers, 4);
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "WRONG_MODE") != NULL);
    slfm_galvo_status st;
    CHECK(slfm_galvo_get_status(g, &st) == 0);
    CHECK(st.state == SLFM_GALVO_READY && st.mode == SLFM_GALVO_STEP_ON_TRIGGER && st.table_count == 9);
    CHECK_INT(st.steps, 11 + 4);

    /* Fault and reset. */
    CHECK(slfm_galvo_set_mode(g, SLFM_GALVO_STEP_ON_COMMAND, SLFM_GALVO_EDGE_RISING) == 0);
    g_mutex_lock(&fk.lock);
    slfm_galvo_model_set_fault(&fk.model, 1);
    g_mutex_unlock(&fk.lock);
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "FAULT (amplifier fault, reset needed; detail 1)") != NULL);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_FAULT);
    CHECK(slfm_galvo_reset(g, &st) == 0);
    CHECK(st.state == SLFM_GALVO_READY && st.fault == 0);

    /* A late reply: the host times out, then discards the stale reply by its sequence number. */
    slfm_galvo_counters k0, k1;
    slfm_galvo_counters_get(g, &k0);
    g_mutex_lock(&fk.lock);
    fk.hold_reply = true;
    g_mutex_unlock(&fk.lock);
    CHECK(slfm_galvo_get_position(g, &pos) < 0);
    if (getenv("SLFM_TEST_VERBOSE"))
        fprintf(stderr, "held reply: %s\n", slfm_error());
    CHECK(strstr(slfm_error(), "GET_POSITION: no reply within 200 ms") != NULL);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_UNKNOWN);
    g_mutex_lock(&fk.lock);
    g_queue_push_tail(&fk.replies, fk.held); /* the late reply arrives now */
    fk.held = NULL;
    g_mutex_unlock(&fk.lock);
    CHECK(slfm_galvo_get_status(g, &st) == 0);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_READY);
    slfm_galvo_counters_get(g, &k1);
    CHECK_INT(k1.timeouts - k0.timeouts, 1);
    CHECK_INT(k1.stale_replies - k0.stale_replies, 1);

    /* A corrupt reply is an error; the next exchange works. */
    g_mutex_lock(&fk.lock);
    fk.corrupt_reply = true;
    g_mutex_unlock(&fk.lock);
    CHECK(slfm_galvo_get_position(g, &pos) < 0);
    CHECK(strstr(slfm_error(), "reply: bad magic") != NULL);
    CHECK(slfm_galvo_get_position(g, &pos) == 0);

    /* Unplug seen by a transfer: the device fails with ENODEV (as the kernel does once the device
     * is gone, before its uevent has been processed). */
    g_mutex_lock(&fk.lock);
    fk.unplugged = true;
    int requests = fk.requests;
    g_mutex_unlock(&fk.lock);
    CHECK(slfm_galvo_get_status(g, &st) < 0);
    if (getenv("SLFM_TEST_VERBOSE"))
        fprintf(stderr, "after ENODEV: %s\n", slfm_error());
    CHECK(strstr(slfm_error(), "galvo usb:1209:0001:" SERIAL ": GET_STATUS: unplugged (LIBUSB_ERROR_NO_DEVICE") != NULL);
    CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_UNPLUGGED);
    CHECK(slfm_galvo_step(g, -1, &pos) < 0);
    CHECK(strstr(slfm_error(), "STEP: unplugged") != NULL);
    g_mutex_lock(&fk.lock);
    CHECK_INT(fk.requests, requests); /* nothing reached the device after the unplug */
    g_mutex_unlock(&fk.lock);
    slfm_galvo_counters_get(g, &k1);
    CHECK_INT(k1.unplugs, 1);
    slfm_galvo_close(g);

    /* Plugged back in, then unplug seen by libusb's hotplug monitor: umockdev sends the "remove"
     * uevent and removes the device while it still answers; the galvo reports unplugged once the
     * event is delivered (asynchronously: poll for up to 2 s). */
    g_mutex_lock(&fk.lock);
    fk.unplugged = false;
    g_mutex_unlock(&fk.lock);
    CHECK(slfm_galvo_open("usb:1209:0001", &g) == 0);
    if (g) {
        CHECK(slfm_galvo_get_status(g, &st) == 0);
        umockdev_testbed_uevent(tb, SYSPATH, "remove");
        umockdev_testbed_remove_device(tb, SYSPATH);
        int rc = 0;
        for (int i = 0; i < 200 && rc == 0; i++) {
            rc = slfm_galvo_get_status(g, &st);
            if (rc == 0)
                g_usleep(10000);
        }
        CHECK(rc < 0);
        if (getenv("SLFM_TEST_VERBOSE"))
            fprintf(stderr, "after remove: %s\n", slfm_error());
        CHECK(strstr(slfm_error(), "GET_STATUS: unplugged (USB device left)") != NULL);
        CHECK_INT(slfm_galvo_state_get(g), SLFM_GALVO_UNPLUGGED);
        slfm_galvo_close(g);
    }
    CHECK(slfm_galvo_open("usb:1209:0001", &g) < 0); /* gone */
    CHECK(strstr(slfm_error(), "not found") != NULL);

    g_object_unref(handler);
    g_object_unref(tb);
    return check_exit();
}
