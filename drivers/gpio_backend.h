/* Internal: the GPIO backends' vtable and the shared object (drivers/gpio.c). */
#ifndef SLFM_DRIVERS_GPIO_BACKEND_H
#define SLFM_DRIVERS_GPIO_BACKEND_H

#include "drivers/gpio.h"

#include <pthread.h>

typedef struct {
    uint64_t timestamp_ns;
    bool rising; /* physical edge; polarity is applied by gpio.c */
} slfm_gpio_raw_event;

typedef struct {
    const char *name; /* "gpiod", "fake" */
    /* Writes the level; *t_ns = CLOCK_MONOTONIC of the write (after it took effect). */
    int (*write_trigger)(void *impl, bool physical_level, uint64_t *t_ns);
    int (*event_fd)(void *impl);
    /* Reads up to max already-pending events without blocking: n >= 0 or -1. */
    int (*read_pending)(void *impl, slfm_gpio_raw_event *ev, size_t max);
    void (*destroy)(void *impl);
} slfm_gpio_ops;

struct slfm_gpio {
    const slfm_gpio_ops *ops;
    void *impl;
    slfm_gpio_config cfg;
    char name[96];
    pthread_mutex_t write_lock; /* serialises trigger writes */
    pthread_mutex_t read_lock;  /* serialises event reads */
    pthread_mutex_t lock;       /* counters */
    slfm_gpio_counters counters;
    uint64_t seq;
    bool trigger_level;         /* logical level last written */
};

/* Validates cfg (lines, consumer) for messages naming the chip. */
int slfm_gpio_check_config(const slfm_gpio_config *cfg);
slfm_gpio *slfm_gpio_create(const slfm_gpio_ops *ops, void *impl, const slfm_gpio_config *cfg, const char *name);

#endif
