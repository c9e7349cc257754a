/*
 * conn.h - one TCP connection of the coordinator (libuv): the streaming
 * frame reader, decoding and the message order, the handshake (Hello,
 * Challenge with a fresh nonce and, with a token, the server's key
 * exchange value; Auth checked against the peer's proof or by the loopback
 * rule; Welcome, sealed with a token), sealing and opening every later
 * frame of a token session (wire_seal.h), a write queue whose buffers are freed in the write
 * callback, one timer for heartbeats and idle/handshake timeouts, and
 * closing with a logged reason.
 *
 * Any bad frame closes the connection after an Error {PROTOCOL, VERSION or
 * AUTH} (written before the shutdown) and a log line
 * "radbake-server: 127.0.0.1:53422 (session 7): frame 3: ...".
 * The owner (coord.c) hears of a connection through conn_cbs_t: open once
 * the handshake is done, msg for each request after it, drain when the
 * write queue empties, closed exactly once just before the conn is freed
 * (in the handle's close callback).
 *
 * Limits: the reader holds at most max_frame bytes of one frame, and
 * before the handshake is done at most CONN_HANDSHAKE_FRAME (its frames are
 * small: a peer that has not authenticated cannot make the server hold
 * megabytes); reads go through a fixed 64 KiB buffer per connection.
 * Liveness is counted in whole frames: a frame that has begun must keep
 * arriving at CONN_MIN_RATE bytes/s on average, after CONN_FRAME_MS of
 * grace, or the peer is dropped (a peer trickling one byte a second no
 * longer holds a connection for ever).
 */
#ifndef RB_CONN_H
#define RB_CONN_H

#include <stdint.h>
#include <stdio.h>
#include <uv.h>

#include "wire.h"
#include "wire_seal.h"

#define CONN_HANDSHAKE_FRAME (64u << 10) /* payload bytes of a frame before Welcome */
#define CONN_FRAME_MS 30000             /* a frame's grace before its rate counts */
#define CONN_MIN_RATE (64u << 10)       /* bytes/s a frame in progress must keep up */

typedef struct conn conn_t;

typedef struct conn_cbs {
    void (*open)(void *ud, conn_t *c);
    /* m is cleared by conn.c after the call; frame_bytes counts the header. */
    void (*msg)(void *ud, conn_t *c, wire_msg_t *m, size_t frame_bytes);
    void (*drain)(void *ud, conn_t *c);
    void (*closed)(void *ud, conn_t *c);
} conn_cbs_t;

typedef struct conn_cfg {
    const wire_token_t *token;  /* NULL: no token, loopback peers only */
    uint32_t max_frame;         /* what we accept (Welcome.max_frame) */
    int heartbeat_ms;
    int worker_timeout_ms;      /* a worker silent this long is dropped */
    int client_idle_ms;         /* a client silent this long is dropped */
    int handshake_ms;           /* the handshake must be done by then */
    int frame_grace_ms;         /* 0: CONN_FRAME_MS */
    int quiet;
    FILE *log;
    const conn_cbs_t *cbs;
    void *ud;
} conn_cfg_t;

struct conn {
    /* read-only for the owner */
    uv_tcp_t tcp;
    uint64_t session;
    char peer[80];              /* "127.0.0.1:53422", "[::1]:53422" */
    char addr[64];              /* peer without the port ("::1"): per-address limits, peer links */
    wire_role_t role;           /* valid once open */
    char name[WIRE_MAX_NAME + 1];
    int threads;
    int peer_port;              /* Hello.peer_port (workers) */
    int open, closing;
    size_t write_pending;       /* bytes queued, not yet written */
    wire_dims_t dims;           /* what incoming frames are checked against (owner sets) */
    void *user;                 /* the owner's */
    /* private */
    const conn_cfg_t *cfg;
    uv_timer_t timer;
    int nclosed;
    wire_reader_t rd;
    wire_order_t order;
    int loopback;
    int sealed;                 /* a token session: every frame after Auth, both ways */
    wire_kx_t kx;               /* the handshake's ephemeral key pair, wiped once used */
    wire_session_t sess;
    uint64_t hb_seq;
    uint64_t last_recv_ms, opened_ms, closing_ms;
    uint64_t frame_ms;          /* a frame is in progress: when its credit runs out (0: none) */
    char rbuf[65536];
    uv_shutdown_t shut;
};

/* Accept the pending connection of server into a new conn (the
 * handshake starts when the peer's Hello arrives). NULL if accept fails
 * (the pending connection is then dropped). cfg must outlive the conn. */
conn_t *conn_accept(uv_loop_t *loop, uv_stream_t *server, const conn_cfg_t *cfg, uint64_t session);

/* Encode and queue m (checked against dims, may be NULL). Returns the
 * frame's size in bytes, or a negative RB_E* (then the conn is closing
 * with the reason logged). Nothing is sent once closing. */
long conn_send(conn_t *c, const wire_msg_t *m, const wire_dims_t *dims);

/* Log "reason", send Error{code, text = reason} if code != 0, and close
 * (after the queued writes, within a second). Idempotent. */
void conn_fail(conn_t *c, wire_code_t code, const char *fmt, ...) __attribute__((format(printf, 3, 4)));

/* Close at once without sending anything more (graceful stop). */
void conn_close_now(conn_t *c);

/* log(fmt) with the "radbake-server: peer (session N): " prefix. */
void conn_log(const conn_t *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));

#endif
