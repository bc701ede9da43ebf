/* Clock helpers shared by the drivers (internal). All times are nanoseconds. */
#ifndef SLFM_DRIVERS_CLOCK_H
#define SLFM_DRIVERS_CLOCK_H

#include <errno.h>
#include <stdint.h>
#include <time.h>

static inline uint64_t slfm_clock_ns(clockid_t clock)
{
    struct timespec ts;
    clock_gettime(clock, &ts);
    return (uint64_t)ts.tv_sec * 1000000000u + (uint64_t)ts.tv_nsec;
}

static inline uint64_t slfm_monotonic_ns(void)
{
    return slfm_clock_ns(CLOCK_MONOTONIC);
}

static inline uint64_t slfm_realtime_ns(void)
{
    return slfm_clock_ns(CLOCK_REALTIME);
}

static inline struct timespec slfm_ns_to_timespec(uint64_t ns)
{
    struct timespec ts = {(time_t)(ns / 1000000000u), (long)(ns % 1000000000u)};
    return ts;
}

/* Sleeps until CLOCK_MONOTONIC reaches t_ns (restarting after signals). */
static inline void slfm_sleep_until_ns(uint64_t t_ns)
{
    struct timespec ts = slfm_ns_to_timespec(t_ns);
    while (clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, &ts, NULL) == EINTR) {
    }
}

#endif
