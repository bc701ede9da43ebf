/* The event stream (GET /api/v1/events, Server-Sent Events).
 *
 * The hub subscribes to the core's events; each event is serialised once ("id: N\nevent: TYPE\ndata:
 * JSON\n\n") and appended to every client's queue. A client's MHD connection is suspended while its
 * queue is empty and resumed when something is queued, so an idle stream costs no CPU and no thread.
 * A heartbeat comment every heartbeat_ms keeps proxies from closing idle streams and finds dead
 * clients (MHD cannot see a disconnect while a connection is suspended). A client whose queue grows
 * beyond 1 MiB (it stopped reading) is dropped. Recent events are kept so a reconnecting EventSource
 * (Last-Event-ID) misses nothing still in the history. http_sse_hub_close() resumes every suspended
 * connection and ends every stream: call it before MHD_stop_daemon. */
#ifndef SLFM_DAEMON_HTTP_SSE_H
#define SLFM_DAEMON_HTTP_SSE_H

#include "daemon/api.h"

#include <microhttpd.h>
#include <stdint.h>

typedef struct http_sse_hub http_sse_hub;

http_sse_hub *http_sse_hub_new(unsigned max_clients, unsigned heartbeat_ms);
/* An slfmd_event_fn: queues the event for every client. Never blocks beyond the hub's short mutex. */
void http_sse_publish(void *hub, slfmd_event_type type, const json_t *data);

typedef enum { HTTP_SSE_OK = 0, HTTP_SSE_FULL, HTTP_SSE_CLOSING, HTTP_SSE_NOMEM } http_sse_open_result;
/* Creates the streaming response for a new client on conn (the caller queues it with status 200).
 * last_event_id: replay history after this id (0 = none). */
http_sse_open_result http_sse_open(http_sse_hub *hub, struct MHD_Connection *conn, uint64_t last_event_id,
                                   struct MHD_Response **out);

unsigned http_sse_client_count(http_sse_hub *hub);
uint64_t http_sse_events_published(http_sse_hub *hub);
uint64_t http_sse_clients_dropped(http_sse_hub *hub);

/* Ends all streams and stops the heartbeat thread; new opens get HTTP_SSE_CLOSING. */
void http_sse_hub_close(http_sse_hub *hub);
/* After MHD_stop_daemon (which frees the responses and so the clients). */
void http_sse_hub_free(http_sse_hub *hub);

#endif
