#include "daemon/notify.h"

#include <stdio.h>
#include <systemd/sd-daemon.h>

uint64_t slfmd_notify_watchdog_usec(void)
{
    uint64_t usec = 0;
    return sd_watchdog_enabled(0, &usec) > 0 ? usec : 0;
}

static void send_with_status(const char *head, const char *status)
{
    if (status)
        sd_notifyf(0, "%s%sSTATUS=%s", head, *head ? "\n" : "", status);
    else if (*head)
        sd_notify(0, head);
}

void slfmd_notify_ready(const char *status) { send_with_status("READY=1", status); }
void slfmd_notify_status(const char *status) { send_with_status("", status); }
void slfmd_notify_watchdog(void) { sd_notify(0, "WATCHDOG=1"); }
void slfmd_notify_stopping(const char *status) { send_with_status("STOPPING=1", status); }
void slfmd_notify_reloading(void) { sd_notify(0, "RELOADING=1"); }
