/* systemd integration: the sd_notify protocol for Type=notify services.
 *
 *   READY=1     once the devices are open and the HTTP listener is up (slfmd.c);
 *   STATUS=...  a one-line summary whenever the state changes and every few seconds;
 *   WATCHDOG=1  every WATCHDOG_USEC/2, but only while every registered thread has reported progress
 *               recently (daemon/heartbeat.h): a stuck thread stops the pings and systemd restarts us;
 *   STOPPING=1  when shutdown begins; RELOADING=1 ... READY=1 around a SIGHUP reload.
 * Without $NOTIFY_SOCKET (not started by systemd) every call is a no-op.
 *
 * Sending never blocks. libsystemd's sd_notify() blocks in sendmsg() while the service manager's
 * datagram queue is full (net.unix.max_dgram_qlen, 10 by default), which stalled slfmd's event loop, and
 * with it SIGTERM handling and the exit, for as long as the manager did not read. Here the socket is
 * non-blocking and connected to $NOTIFY_SOCKET, so the kernel reports when the queue has room again
 * (EPOLLOUT on slfmd_notify_fd()). A message that cannot go now is kept, in order, and sent by
 * slfmd_notify_flush() (READY, RELOADING, STOPPING and STATUS; a STATUS-only message replaces a
 * STATUS-only one still waiting at the end of the queue); a WATCHDOG=1 that cannot go is dropped and
 * counted (the next one says the same, and a ping that arrives late is no ping).
 *
 * Process-wide state for the event loop's thread: not thread-safe. */
#ifndef SLFM_DAEMON_NOTIFY_H
#define SLFM_DAEMON_NOTIFY_H

#include <stdbool.h>
#include <stdint.h>

/* Reads the watchdog period from the environment ($WATCHDOG_USEC, checked against $WATCHDOG_PID).
 * Returns the period in microseconds, 0 if the watchdog is off. */
uint64_t slfmd_notify_watchdog_usec(void);

/* Connects to $NOTIFY_SOCKET (a path, or "@name" in the abstract namespace). Unset: a no-op, 0. An
 * address that cannot be used is logged and notifications are off; returns -1 then. Called again, it
 * reconnects (pending messages are kept). */
int slfmd_notify_open(void);
/* Tries to send what is pending once more, logs what is left undelivered, and closes. */
void slfmd_notify_close(void);
/* The socket (for EPOLLOUT while slfmd_notify_pending()), -1 when notifications are off. */
int slfmd_notify_fd(void);
bool slfmd_notify_pending(void);
/* Sends pending messages while the manager's queue has room; returns true when none is left. */
bool slfmd_notify_flush(void);
/* Counters since slfmd_notify_open(): pings dropped, messages held back at least once. */
uint64_t slfmd_notify_pings_dropped(void);
uint64_t slfmd_notify_messages_held(void);

void slfmd_notify_ready(const char *status);
void slfmd_notify_status(const char *status);
void slfmd_notify_watchdog(void);
void slfmd_notify_stopping(const char *status);
void slfmd_notify_reloading(void);

#endif
