/* Thread heartbeats, which gate slfmd's WATCHDOG=1: healthy while every registered thread beat within
 * its allowance, stale (naming the thread) as soon as one did not, healthy again once it beats or
 * unregisters. */
#include "daemon/heartbeat.h"
#include "tests/check.h"

#include <string.h>
#include <time.h>

static void sleep_ms(int ms)
{
    struct timespec ts = {ms / 1000, (long)(ms % 1000) * 1000000L};
    nanosleep(&ts, NULL);
}

int main(void)
{
    slfmd_heartbeats *hb = slfmd_heartbeats_new();
    const char *stale = NULL;
    CHECK(slfmd_heartbeats_healthy(hb, &stale)); /* nobody registered */
    slfmd_heartbeat *a = slfmd_heartbeat_register(hb, "fast", 1000);
    slfmd_heartbeat *b = slfmd_heartbeat_register(hb, "slow", 60);
    CHECK(a && b);
    CHECK(slfmd_heartbeats_healthy(hb, &stale));
    sleep_ms(150); /* "slow" misses its 60 ms allowance */
    slfmd_heartbeat_beat(a);
    CHECK(!slfmd_heartbeats_healthy(hb, &stale));
    CHECK(stale && strcmp(stale, "slow") == 0);
    json_t *j = slfmd_heartbeats_json(hb);
    CHECK(json_is_false(json_object_get(json_object_get(j, "slow"), "healthy")));
    CHECK(json_is_true(json_object_get(json_object_get(j, "fast"), "healthy")));
    CHECK(json_real_value(json_object_get(json_object_get(j, "slow"), "last_beat_ms_ago")) >= 150);
    json_decref(j);
    slfmd_heartbeat_beat(b);
    CHECK(slfmd_heartbeats_healthy(hb, &stale));
    sleep_ms(150);
    slfmd_heartbeat_beat(a);
    CHECK(!slfmd_heartbeats_healthy(hb, NULL));
    slfmd_heartbeat_unregister(b); /* a thread that ended is not waited for */
    CHECK(slfmd_heartbeats_healthy(hb, NULL));
    /* The table is bounded: registering beyond it returns NULL (that thread runs unwatched). */
    slfmd_heartbeat *all[SLFMD_HEARTBEAT_MAX];
    int n = 0;
    while (n < SLFMD_HEARTBEAT_MAX && (all[n] = slfmd_heartbeat_register(hb, "x", 1000)))
        n++;
    CHECK_INT(n, SLFMD_HEARTBEAT_MAX - 1);
    for (int i = 0; i < n; i++)
        slfmd_heartbeat_unregister(all[i]);
    slfmd_heartbeat_beat(NULL);
    slfmd_heartbeats_free(hb);
    return check_exit();
}
