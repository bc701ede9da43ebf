/* systemd integration: the sd_notify protocol (libsystemd) for Type=notify services.
 *
 *   READY=1     once the devices are open and the HTTP listener is up (slfmd.c);
 *   STATUS=...  a one-line summary whenever the state changes and every few seconds;
 *   WATCHDOG=1  every WATCHDOG_USEC/2, but only while every registered thread has reported progress
 *               recently (daemon/heartbeat.h): a stuck thread stops the pings and systemd restarts us;
 *   STOPPING=1  when shutdown begins; RELOADING=1 ... READY=1 around a SIGHUP reload.
 * Without $NOTIFY_SOCKET (not started by systemd) every call is a no-op. */
#ifndef SLFM_DAEMON_NOTIFY_H
#define SLFM_DAEMON_NOTIFY_H

#include <stdbool.h>
#include <stdint.h>

/* Reads the watchdog period from the environment ($WATCHDOG_USEC, checked against $WATCHDOG_PID).
 * Returns the period in microseconds, 0 if the watchdog is off. */
uint64_t slfmd_notify_watchdog_usec(void);

void slfmd_notify_ready(const char *status);
void slfmd_notify_status(const char *status);
void slfmd_notify_watchdog(void);
void slfmd_notify_stopping(const char *status);
void slfmd_notify_reloading(void);

#endif
