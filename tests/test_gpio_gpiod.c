/* The libgpiod backend against a fake gpiochip emulated with umockdev (run under umockdev-wrapper).
 *
 * umockdev 0.17 has no built-in GPIO character-device emulation, so this test builds one with its
 * ioctl-handler API (UMockdevIoctlBase): /dev/gpiochip0 is an emulated node whose v1 uAPI ioctls
 * (GPIO_GET_CHIPINFO, GET_LINEINFO, GET_LINEHANDLE, GET_LINEEVENT) this file answers. A line handle
 * must be a descriptor whose ioctls (GPIOHANDLE_SET_LINE_VALUES) are emulated too, so the handler
 * opens a second emulated node and returns that descriptor (the testbed lives in this process); a
 * line-event descriptor is the read end of a pipe into which the test writes struct gpioevent_data
 * records with chosen timestamps, exactly what the kernel queues. libgpiod itself is unmodified:
 * it checks that /dev/gpiochip0 is a character device matching /sys/bus/gpio/devices/gpiochip0/dev,
 * and talks ioctl/read/poll as it would to the kernel.
 *
 * Skips (77) when not run under umockdev-wrapper. */
#include "drivers/gpio.h"
#include "recon/error.h"
#include "tests/check.h"

#include <errno.h>
#include <fcntl.h>
#include <linux/gpio.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <sys/ioctl.h>
#include <time.h>
#include <umockdev.h>
#include <unistd.h>

#define NLINES 8
#define BUSY_LINE 6
#define NHANDLES 4

typedef struct {
    int offset;
    uint32_t flags;
    int default_value;
    char consumer[32];
} handle_req;

typedef struct {
    GMutex lock;
    int next_handle;
    handle_req handles[NHANDLES];       /* indexed by handle node number */
    int nvalues;
    int values[32];                     /* every value written through a line handle */
    uint64_t value_t[32];
    int event_offset;
    uint32_t event_flags;
    char event_consumer[32];
    int event_wr;                        /* write end of the event pipe */
} fake_chip;

static fake_chip chip = {.event_offset = -1, .event_wr = -1};

static uint64_t now_ns(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static UMockdevIoctlData *resolve(UMockdevIoctlClient *c, size_t len)
{
    GError *err = NULL;
    UMockdevIoctlData *d = umockdev_ioctl_data_resolve(umockdev_ioctl_client_get_arg(c), 0, len, &err);
    if (!d) {
        fprintf(stderr, "fake gpiochip: resolve: %s\n", err ? err->message : "?");
        g_clear_error(&err);
    }
    return d;
}

/* Completes the ioctl (which writes resolved memory back to the client), then drops our reference
 * to the resolved argument. */
static gboolean done_with(UMockdevIoctlClient *c, UMockdevIoctlData *d, long result, int err)
{
    umockdev_ioctl_client_complete(c, result, err);
    if (d)
        g_object_unref(d);
    return TRUE;
}
#define done(c, result, err) done_with((c), d, (result), (err))

static gboolean on_ioctl(UMockdevIoctlBase *base, UMockdevIoctlClient *c, gpointer user)
{
    (void)base;
    (void)user;
    unsigned long req = umockdev_ioctl_client_get_request(c);
    const char *node = umockdev_ioctl_client_get_devnode(c);
    UMockdevIoctlData *d = NULL;
    if (strncmp(node, "/dev/slfm-gpio-handle", 21) == 0) {
        int h = atoi(node + 21);
        if (req != GPIOHANDLE_SET_LINE_VALUES_IOCTL && req != GPIOHANDLE_GET_LINE_VALUES_IOCTL)
            return done(c, -1, ENOTTY);
        if (!(d = resolve(c, sizeof(struct gpiohandle_data))))
            return done(c, -1, EFAULT);
        struct gpiohandle_data *hd = (struct gpiohandle_data *)d->data;
        g_mutex_lock(&chip.lock);
        if (req == GPIOHANDLE_SET_LINE_VALUES_IOCTL) {
            if (chip.nvalues < 32) {
                chip.values[chip.nvalues] = hd->values[0];
                chip.value_t[chip.nvalues] = now_ns();
                chip.nvalues++;
            }
        } else {
            hd->values[0] = (uint8_t)(chip.nvalues ? chip.values[chip.nvalues - 1] : chip.handles[h].default_value);
        }
        g_mutex_unlock(&chip.lock);
        return done(c, 0, 0);
    }
    switch (req) {
    case GPIO_GET_CHIPINFO_IOCTL: {
        if (!(d = resolve(c, sizeof(struct gpiochip_info))))
            return done(c, -1, EFAULT);
        struct gpiochip_info *ci = (struct gpiochip_info *)d->data;
        memset(ci, 0, sizeof *ci);
        snprintf(ci->name, sizeof ci->name, "gpiochip0");
        snprintf(ci->label, sizeof ci->label, "slfm-fake-gpio");
        ci->lines = NLINES;
        return done(c, 0, 0);
    }
    case GPIO_GET_LINEINFO_IOCTL: {
        if (!(d = resolve(c, sizeof(struct gpioline_info))))
            return done(c, -1, EFAULT);
        struct gpioline_info *li = (struct gpioline_info *)d->data;
        if (li->line_offset >= NLINES)
            return done(c, -1, EINVAL);
        unsigned off = li->line_offset;
        memset(li, 0, sizeof *li);
        li->line_offset = off;
        snprintf(li->name, sizeof li->name, "LINE%u", off);
        if (off == BUSY_LINE) {
            li->flags = GPIOLINE_FLAG_KERNEL;
            snprintf(li->consumer, sizeof li->consumer, "someone-else");
        }
        return done(c, 0, 0);
    }
    case GPIO_GET_LINEHANDLE_IOCTL: {
        if (!(d = resolve(c, sizeof(struct gpiohandle_request))))
            return done(c, -1, EFAULT);
        struct gpiohandle_request *hr = (struct gpiohandle_request *)d->data;
        if (hr->lines != 1 || hr->lineoffsets[0] >= NLINES)
            return done(c, -1, EINVAL);
        if (hr->lineoffsets[0] == BUSY_LINE)
            return done(c, -1, EBUSY);
        g_mutex_lock(&chip.lock);
        int h = chip.next_handle++;
        g_mutex_unlock(&chip.lock);
        if (h >= NHANDLES)
            return done(c, -1, ENOMEM);
        chip.handles[h] = (handle_req){.offset = (int)hr->lineoffsets[0], .flags = hr->flags,
                                       .default_value = hr->default_values[0]};
        snprintf(chip.handles[h].consumer, sizeof chip.handles[h].consumer, "%s", hr->consumer_label);
        char path[64];
        snprintf(path, sizeof path, "/dev/slfm-gpio-handle%d", h);
        int fd = open(path, O_RDWR | O_CLOEXEC); /* an emulated node: its ioctls come back here */
        if (fd < 0)
            return done(c, -1, errno);
        hr->fd = fd;
        return done(c, 0, 0);
    }
    case GPIO_GET_LINEEVENT_IOCTL: {
        if (!(d = resolve(c, sizeof(struct gpioevent_request))))
            return done(c, -1, EFAULT);
        struct gpioevent_request *er = (struct gpioevent_request *)d->data;
        if (er->lineoffset >= NLINES)
            return done(c, -1, EINVAL);
        if (er->lineoffset == BUSY_LINE)
            return done(c, -1, EBUSY);
        int p[2];
        if (pipe2(p, O_CLOEXEC) < 0)
            return done(c, -1, errno);
        g_mutex_lock(&chip.lock);
        if (chip.event_wr >= 0)
            close(chip.event_wr);
        chip.event_wr = p[1];
        chip.event_offset = (int)er->lineoffset;
        chip.event_flags = er->eventflags;
        snprintf(chip.event_consumer, sizeof chip.event_consumer, "%s", er->consumer_label);
        g_mutex_unlock(&chip.lock);
        er->fd = p[0];
        return done(c, 0, 0);
    }
    default:
        return done(c, -1, ENOTTY);
    }
}

/* What the kernel would queue on the line-event descriptor. */
static void kernel_event(uint64_t t, bool rising)
{
    struct gpioevent_data ev;
    memset(&ev, 0, sizeof ev);
    ev.timestamp = t;
    ev.id = rising ? GPIOEVENT_EVENT_RISING_EDGE : GPIOEVENT_EVENT_FALLING_EDGE;
    CHECK(write(chip.event_wr, &ev, sizeof ev) == (ssize_t)sizeof ev);
}

static UMockdevTestbed *make_testbed(UMockdevIoctlBase **handler)
{
    UMockdevTestbed *tb = umockdev_testbed_new();
    GString *desc = g_string_new("P: /devices/platform/gpio-sim.0/gpiochip0\n"
                                 "N: gpiochip0\n"
                                 "E: SUBSYSTEM=gpio\n"
                                 "E: DEVNAME=/dev/gpiochip0\n"
                                 "A: dev=254:0\\n\n\n");
    for (int h = 0; h < NHANDLES; h++)
        g_string_append_printf(desc, "P: /devices/virtual/slfm-test/handle%d\nN: slfm-gpio-handle%d\n"
                                     "E: SUBSYSTEM=slfm-test\n\n", h, h);
    GError *err = NULL;
    if (!umockdev_testbed_add_from_string(tb, desc->str, &err)) {
        fprintf(stderr, "testbed: %s\n", err->message);
        exit(1);
    }
    g_string_free(desc, TRUE);
    /* libgpiod checks /sys/bus/gpio/devices/<chip>/dev; umockdev adds bus links for some
     * subsystems only, so make sure it exists. */
    char *root = umockdev_testbed_get_root_dir(tb);
    char *bus = g_build_filename(root, "sys/bus/gpio/devices", NULL);
    char *link = g_build_filename(bus, "gpiochip0", NULL);
    g_mkdir_with_parents(bus, 0755);
    if (symlink("../../../devices/platform/gpio-sim.0/gpiochip0", link) < 0 && errno != EEXIST) {
        perror("symlink");
        exit(1);
    }
    g_free(link);
    g_free(bus);
    g_free(root);
    *handler = umockdev_ioctl_base_new();
    g_signal_connect(*handler, "handle-ioctl", G_CALLBACK(on_ioctl), NULL);
    if (!umockdev_testbed_attach_ioctl(tb, "/dev/gpiochip0", *handler, &err)) {
        fprintf(stderr, "attach: %s\n", err->message);
        exit(1);
    }
    for (int h = 0; h < NHANDLES; h++) {
        char path[64];
        snprintf(path, sizeof path, "/dev/slfm-gpio-handle%d", h);
        if (!umockdev_testbed_attach_ioctl(tb, path, *handler, &err)) {
            fprintf(stderr, "attach %s: %s\n", path, err->message);
            exit(1);
        }
    }
    return tb;
}

/* umockdev_in_mock_environment() answers only once a testbed exists in a parent; what matters here
 * is whether the preload library is in this process. */
static bool preloaded(void)
{
    const char *p = getenv("LD_PRELOAD");
    return p && strstr(p, "libumockdev-preload");
}

int main(void)
{
    if (!preloaded())
        SKIP_TEST("run this test under umockdev-wrapper (it emulates /dev/gpiochip0 with umockdev)");
    g_mutex_init(&chip.lock);
    UMockdevIoctlBase *handler;
    UMockdevTestbed *tb = make_testbed(&handler);

    /* Open by name; polarity active-high. */
    slfm_gpio_config cfg;
    slfm_gpio_config_default(&cfg);
    cfg.trigger_line = 3;
    cfg.exposure_line = 5;
    snprintf(cfg.consumer, sizeof cfg.consumer, "slfm-test");
    slfm_gpio *g = NULL;
    if (slfm_gpio_open(&cfg, &g) < 0) {
        fprintf(stderr, "open: %s\n", slfm_error());
        return 1;
    }
    CHECK(!slfm_gpio_is_fake(g));
    CHECK_INT(chip.next_handle, 1);
    CHECK_INT(chip.handles[0].offset, 3);
    CHECK(chip.handles[0].flags & GPIOHANDLE_REQUEST_OUTPUT);
    CHECK_INT(chip.handles[0].default_value, 0);
    CHECK(strcmp(chip.handles[0].consumer, "slfm-test") == 0);
    CHECK_INT(chip.event_offset, 5);
    CHECK_INT(chip.event_flags, GPIOEVENT_REQUEST_BOTH_EDGES);
    CHECK(strcmp(chip.event_consumer, "slfm-test") == 0);

    uint64_t t_rise = 0;
    CHECK(slfm_gpio_pulse_trigger(g, 500, &t_rise) == 0);
    CHECK(slfm_gpio_set_trigger(g, true, NULL) == 0);
    CHECK(slfm_gpio_set_trigger(g, false, NULL) == 0);
    CHECK_INT(chip.nvalues, 4);
    CHECK(chip.values[0] == 1 && chip.values[1] == 0 && chip.values[2] == 1 && chip.values[3] == 0);
    CHECK(chip.value_t[0] <= t_rise);
    CHECK(chip.value_t[1] - chip.value_t[0] >= 500000);

    int fd = slfm_gpio_event_fd(g);
    CHECK(fd >= 0);
    struct pollfd p = {.fd = fd, .events = POLLIN};
    CHECK_INT(poll(&p, 1, 0), 0);
    kernel_event(111, true);
    kernel_event(222, false);
    kernel_event(333, true);
    CHECK_INT(poll(&p, 1, 100), 1);
    slfm_gpio_event ev[8];
    int n = slfm_gpio_read_events(g, ev, 8, 100);
    CHECK_INT(n, 3);
    if (n == 3) {
        CHECK(ev[0].active && ev[0].timestamp_ns == 111 && ev[0].seq == 1);
        CHECK(!ev[1].active && ev[1].timestamp_ns == 222 && ev[1].seq == 2);
        CHECK(ev[2].active && ev[2].timestamp_ns == 333 && ev[2].seq == 3);
    }
    CHECK_INT(slfm_gpio_read_events(g, ev, 8, 30), 0);
    slfm_gpio_counters k;
    slfm_gpio_counters_get(g, &k);
    CHECK_INT(k.trigger_pulses, 1);
    CHECK_INT(k.trigger_writes, 4);
    CHECK_INT(k.exposure_events, 3);
    CHECK_INT(k.exposure_active, 2);
    slfm_gpio_close(g);

    /* Open by path, both lines active-low: idle trigger level is high, pulses go low; a falling
     * edge on the input means exposure active. */
    snprintf(cfg.chip, sizeof cfg.chip, "/dev/gpiochip0");
    cfg.trigger_active_low = cfg.exposure_active_low = true;
    chip.nvalues = 0;
    CHECK(slfm_gpio_open(&cfg, &g) == 0);
    if (g) {
        CHECK_INT(chip.handles[1].default_value, 1);
        CHECK(slfm_gpio_pulse_trigger(g, 100, NULL) == 0);
        CHECK(chip.nvalues == 2 && chip.values[0] == 0 && chip.values[1] == 1);
        kernel_event(1000, false);
        kernel_event(2000, true);
        n = slfm_gpio_read_events(g, ev, 8, 100);
        CHECK(n == 2 && ev[0].active && !ev[1].active && ev[0].timestamp_ns == 1000);
        slfm_gpio_close(g);
    }

    /* Errors name the chip, the line and what failed. */
    snprintf(cfg.chip, sizeof cfg.chip, "gpiochip0");
    cfg.trigger_line = 12;
    CHECK(slfm_gpio_open(&cfg, &g) < 0);
    CHECK(strstr(slfm_error(), "gpiochip0: trigger line 12 does not exist (the chip has 8 lines)") != NULL);
    cfg.trigger_line = BUSY_LINE;
    CHECK(slfm_gpio_open(&cfg, &g) < 0);
    CHECK(strstr(slfm_error(), "line 6") && strstr(slfm_error(), "busy"));
    cfg.trigger_line = 3;
    cfg.exposure_line = BUSY_LINE;
    CHECK(slfm_gpio_open(&cfg, &g) < 0);
    CHECK(strstr(slfm_error(), "exposure line 6") != NULL);
    snprintf(cfg.chip, sizeof cfg.chip, "gpiochip9");
    CHECK(slfm_gpio_open(&cfg, &g) < 0);
    CHECK(strstr(slfm_error(), "gpiochip9: open the chip") != NULL);

    if (chip.event_wr >= 0)
        close(chip.event_wr);
    g_object_unref(handler);
    g_object_unref(tb);
    return check_exit();
}
