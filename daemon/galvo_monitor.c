/* Galvo verification (see galvo_monitor.h). Epoch numbers never restart, so a frame still queued
 * from an earlier acquisition keeps its verdict. */
#include "daemon/galvo_monitor.h"

#include "daemon/log.h"
#include "drivers/clock.h"
#include "recon/error.h"

#include <errno.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define EPOCHS 32
#define NO_REPLY_LIMIT 5

typedef struct {
    uint32_t number;
    bool used, closed;
    uint64_t good_until;
} epoch_rec;

struct galvo_monitor {
    slfm_galvo *galvo;
    uint32_t poll_ms;
    slfmd_heartbeats *hbs;
    galvo_problem_fn fn;
    void *ctx;

    pthread_mutex_t lock;
    pthread_cond_t wake;
    pthread_t thread;
    bool started, quit, active, polling;
    uint32_t epoch;          /* current */
    epoch_rec ep[EPOCHS];
    uint32_t missed_base;    /* missed_triggers at the current epoch's start */
    uint32_t missed_last;
    unsigned failures_in_row;
    uint64_t polls, poll_failures;
    galvo_problem problem;
    char problem_msg[256];
};

static epoch_rec *rec_of(galvo_monitor *m, uint32_t e)
{
    epoch_rec *r = &m->ep[e % EPOCHS];
    return r->used && r->number == e ? r : NULL;
}

static void open_epoch(galvo_monitor *m, uint32_t e)
{
    epoch_rec *r = &m->ep[e % EPOCHS];
    r->number = e;
    r->used = true;
    r->closed = false;
    r->good_until = 0;
    m->epoch = e;
}

/* One poll; lock held on entry and exit (released around the device call). Returns the problem. */
static galvo_problem poll_once(galvo_monitor *m, char *msg, size_t cap)
{
    uint32_t epoch = m->epoch;
    if (!m->galvo)
        return GALVO_PROBLEM_NONE;
    m->polling = true;
    pthread_mutex_unlock(&m->lock);
    uint64_t t = slfm_monotonic_ns();
    slfm_galvo_status st;
    int rc = slfm_galvo_get_status(m->galvo, &st);
    char err[256] = "";
    if (rc < 0)
        snprintf(err, sizeof err, "%s", slfm_error());
    slfm_galvo_state state = slfm_galvo_state_get(m->galvo);
    pthread_mutex_lock(&m->lock);
    m->polling = false;
    pthread_cond_broadcast(&m->wake);
    m->polls++;
    if (epoch != m->epoch)
        return GALVO_PROBLEM_NONE; /* re-homed meanwhile: this poll says nothing about the new epoch */
    epoch_rec *r = rec_of(m, epoch);
    galvo_problem p = GALVO_PROBLEM_NONE;
    if (rc < 0) {
        m->poll_failures++;
        m->failures_in_row++;
        if (state == SLFM_GALVO_UNPLUGGED) {
            p = GALVO_PROBLEM_UNPLUGGED;
            snprintf(msg, cap, "%s", err);
        } else if (m->failures_in_row >= NO_REPLY_LIMIT) {
            p = GALVO_PROBLEM_NO_REPLY;
            snprintf(msg, cap, "%u status polls in a row failed: %s", m->failures_in_row, err);
        }
    } else {
        m->failures_in_row = 0;
        m->missed_last = st.missed_triggers;
        if (st.state == SLFM_GALVO_FAULT || st.fault) {
            p = GALVO_PROBLEM_FAULT;
            snprintf(msg, cap, "galvo %s reports fault %u", slfm_galvo_name(m->galvo), st.fault);
        } else if (st.missed_triggers != m->missed_base) {
            p = GALVO_PROBLEM_MISSED_TRIGGER;
            snprintf(msg, cap, "galvo %s missed %u trigger(s) (it was still settling): scan positions after it are unknown",
                     slfm_galvo_name(m->galvo), st.missed_triggers - m->missed_base);
        } else if (st.state != SLFM_GALVO_READY) {
            p = GALVO_PROBLEM_FAULT;
            snprintf(msg, cap, "galvo %s is %s", slfm_galvo_name(m->galvo), slfm_galvo_state_name(st.state));
        } else if (r && !r->closed && t > r->good_until) {
            r->good_until = t;
        }
    }
    if (p != GALVO_PROBLEM_NONE && r)
        r->closed = true;
    return p;
}

static void *monitor_main(void *arg)
{
    galvo_monitor *m = arg;
    slfmd_heartbeat *hb = slfmd_heartbeat_register(m->hbs, "galvo-monitor", 5000 + 4 * m->poll_ms);
    pthread_mutex_lock(&m->lock);
    while (!m->quit) {
        slfmd_heartbeat_beat(hb);
        struct timespec ts = slfm_ns_to_timespec(slfm_monotonic_ns() + (uint64_t)(m->poll_ms ? m->poll_ms : 500) * 1000000u);
        pthread_cond_timedwait(&m->wake, &m->lock, &ts);
        if (m->quit || !m->active || m->poll_ms == 0)
            continue;
        epoch_rec *r = rec_of(m, m->epoch);
        if (!r || r->closed)
            continue; /* waiting for a re-homing */
        char msg[256] = "";
        galvo_problem p = poll_once(m, msg, sizeof msg);
        if (p != GALVO_PROBLEM_NONE && m->problem == GALVO_PROBLEM_NONE) {
            m->problem = p;
            snprintf(m->problem_msg, sizeof m->problem_msg, "%s", msg);
        }
        if (p != GALVO_PROBLEM_NONE && m->fn) {
            galvo_problem_fn fn = m->fn;
            void *ctx = m->ctx;
            pthread_mutex_unlock(&m->lock);
            fn(ctx, p, msg);
            pthread_mutex_lock(&m->lock);
        }
    }
    pthread_mutex_unlock(&m->lock);
    slfmd_heartbeat_unregister(hb);
    return NULL;
}

int galvo_monitor_create(slfm_galvo *g, uint32_t poll_ms, slfmd_heartbeats *hb, galvo_problem_fn fn, void *ctx,
                         galvo_monitor **out)
{
    *out = NULL;
    galvo_monitor *m = calloc(1, sizeof *m);
    if (!m)
        return slfm_fail("galvo monitor: out of memory");
    m->galvo = g;
    m->poll_ms = poll_ms;
    m->hbs = hb;
    m->fn = fn;
    m->ctx = ctx;
    pthread_mutex_init(&m->lock, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&m->wake, &ca);
    pthread_condattr_destroy(&ca);
    int rc = pthread_create(&m->thread, NULL, monitor_main, m);
    if (rc != 0) {
        pthread_mutex_destroy(&m->lock);
        pthread_cond_destroy(&m->wake);
        free(m);
        errno = rc;
        return slfm_fail_errno("galvo monitor: thread");
    }
    m->started = true;
    *out = m;
    return 0;
}

void galvo_monitor_free(galvo_monitor *m)
{
    if (!m)
        return;
    pthread_mutex_lock(&m->lock);
    m->quit = true;
    pthread_cond_broadcast(&m->wake);
    pthread_mutex_unlock(&m->lock);
    if (m->started)
        pthread_join(m->thread, NULL);
    pthread_mutex_destroy(&m->lock);
    pthread_cond_destroy(&m->wake);
    free(m);
}

void galvo_monitor_set_galvo(galvo_monitor *m, slfm_galvo *g, uint32_t poll_ms)
{
    pthread_mutex_lock(&m->lock);
    while (m->polling)
        pthread_cond_wait(&m->wake, &m->lock);
    m->galvo = g;
    m->poll_ms = poll_ms;
    m->active = false;
    pthread_mutex_unlock(&m->lock);
}

/* Baseline of missed triggers for a new epoch; lock held. */
static int take_baseline(galvo_monitor *m)
{
    if (!m->galvo)
        return slfm_fail("galvo monitor: no galvo");
    m->polling = true;
    pthread_mutex_unlock(&m->lock);
    slfm_galvo_status st;
    int rc = slfm_galvo_get_status(m->galvo, &st);
    pthread_mutex_lock(&m->lock);
    m->polling = false;
    pthread_cond_broadcast(&m->wake);
    if (rc == 0) {
        m->missed_base = st.missed_triggers;
        m->missed_last = st.missed_triggers;
    }
    return rc;
}

int galvo_monitor_begin(galvo_monitor *m)
{
    pthread_mutex_lock(&m->lock);
    epoch_rec *old = rec_of(m, m->epoch);
    if (old)
        old->closed = true;
    open_epoch(m, m->epoch + 1);
    m->problem = GALVO_PROBLEM_NONE;
    m->problem_msg[0] = '\0';
    m->failures_in_row = 0;
    int rc = take_baseline(m);
    m->active = true;
    pthread_cond_broadcast(&m->wake);
    pthread_mutex_unlock(&m->lock);
    return rc;
}

uint32_t galvo_monitor_next_epoch(galvo_monitor *m)
{
    pthread_mutex_lock(&m->lock);
    epoch_rec *old = rec_of(m, m->epoch);
    if (old)
        old->closed = true;
    open_epoch(m, m->epoch + 1);
    if (m->problem == GALVO_PROBLEM_MISSED_TRIGGER) {
        m->problem = GALVO_PROBLEM_NONE;
        m->problem_msg[0] = '\0';
    }
    take_baseline(m);
    uint32_t e = m->epoch;
    pthread_mutex_unlock(&m->lock);
    return e;
}

void galvo_monitor_confirm(galvo_monitor *m)
{
    pthread_mutex_lock(&m->lock);
    epoch_rec *r = rec_of(m, m->epoch);
    if (m->poll_ms && r && !r->closed) {
        char msg[256];
        galvo_problem p = poll_once(m, msg, sizeof msg);
        if (p != GALVO_PROBLEM_NONE && m->problem == GALVO_PROBLEM_NONE) {
            m->problem = p;
            snprintf(m->problem_msg, sizeof m->problem_msg, "%s", msg);
        }
    }
    pthread_mutex_unlock(&m->lock);
}

void galvo_monitor_end(galvo_monitor *m)
{
    pthread_mutex_lock(&m->lock);
    m->active = false;
    epoch_rec *r = rec_of(m, m->epoch);
    if (r)
        r->closed = true;
    pthread_mutex_unlock(&m->lock);
}

uint32_t galvo_monitor_epoch(galvo_monitor *m)
{
    pthread_mutex_lock(&m->lock);
    uint32_t e = m->epoch;
    pthread_mutex_unlock(&m->lock);
    return e;
}

galvo_verdict galvo_monitor_check(galvo_monitor *m, uint32_t epoch, uint64_t arrival_ns)
{
    if (m->poll_ms == 0)
        return GALVO_VERIFIED;
    pthread_mutex_lock(&m->lock);
    epoch_rec *r = rec_of(m, epoch);
    galvo_verdict v;
    if (!r)
        v = GALVO_UNVERIFIED; /* too old to remember */
    else if (r->good_until > arrival_ns)
        v = GALVO_VERIFIED;
    else
        v = r->closed ? GALVO_UNVERIFIED : GALVO_PENDING;
    pthread_mutex_unlock(&m->lock);
    return v;
}

static const char *problem_name(galvo_problem p)
{
    switch (p) {
    case GALVO_PROBLEM_NONE: return "none";
    case GALVO_PROBLEM_MISSED_TRIGGER: return "missed_trigger";
    case GALVO_PROBLEM_FAULT: return "fault";
    case GALVO_PROBLEM_UNPLUGGED: return "unplugged";
    case GALVO_PROBLEM_NO_REPLY: return "no_reply";
    }
    return "?";
}

json_t *galvo_monitor_json(galvo_monitor *m)
{
    pthread_mutex_lock(&m->lock);
    epoch_rec *r = rec_of(m, m->epoch);
    uint64_t now = slfm_monotonic_ns();
    double ago = r && r->good_until ? (double)(now - r->good_until) / 1e6 : -1;
    json_t *o = json_pack("{s:i, s:I, s:I, s:i, s:f, s:i, s:s, s:s}", "poll_ms", (int)m->poll_ms, "polls",
                          (json_int_t)m->polls, "poll_failures", (json_int_t)m->poll_failures, "epoch", (int)m->epoch,
                          "verified_until_ms_ago", ago, "missed_triggers", (int)(m->missed_last - m->missed_base),
                          "problem", problem_name(m->problem), "message", m->problem_msg);
    pthread_mutex_unlock(&m->lock);
    return o;
}
