/*
 * wire_conn.h - a blocking connection to a radbake-server: connect with a
 * timeout, do the handshake (Hello, Challenge, Auth with the token's HMAC,
 * Welcome), then send and receive validated messages. The CLI and the
 * workers use it; the coordinator's side is non-blocking (server/conn.c).
 *
 * Usage:
 *
 *     wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
 *     o.server = wire_server_addr(opt_server);       // --server, $RADBAKE_SERVER, default
 *     wire_conn_t *c = wire_conn_open(&o, &err);     // NULL: err says why, naming the address
 *     wire_msg_t m = {.type = WIRE_STATUS, .job_id = 7}, r;
 *     if (wire_conn_send(c, &m, NULL, &err) == 0 &&
 *         wire_conn_recv(c, NULL, 10000, &r, &err) == 0) { ... wire_msg_clear(&r); }
 *     wire_conn_close(c);
 *
 * Heartbeats: wire_conn_recv answers nothing by itself and skips Heartbeat
 * frames (they only prove the peer alive); a peer that must send them while
 * it computes (a worker) calls wire_conn_heartbeat from another thread:
 * sends are serialised by a mutex, so any thread may send.
 *
 * Errors: 0 or a negative RB_E* with err filled: RB_ECONN (cannot connect:
 * "cannot connect to 10.0.0.5:7733: Connection refused"; or the server
 * closed the connection), RB_ETIMEOUT (no complete frame in time); a
 * refused handshake is RB_EINVAL with the server's Error text; RB_EPARSE / RB_ELIMIT / RB_EINVAL for a bad frame (the connection
 * is then unusable: close it).
 */
#ifndef RB_WIRE_CONN_H
#define RB_WIRE_CONN_H

#include <stdint.h>

#include "rb.h"
#include "wire.h"

#define WIRE_DEFAULT_PORT 7733
#define WIRE_DEFAULT_SERVER "127.0.0.1:7733"

/* The server address to use: opt if given, else $RADBAKE_SERVER, else
 * WIRE_DEFAULT_SERVER. */
const char *wire_server_addr(const char *opt);

/* Split "HOST:PORT", "[V6]:PORT" or "HOST" (port WIRE_DEFAULT_PORT) into
 * host (NUL-terminated, at most hostcap - 1 bytes) and *port (1..65535).
 * RB_EINVAL naming the text if malformed. */
int wire_parse_hostport(const char *s, char *host, size_t hostcap, int *port, rb_err_t *err);

typedef struct wire_conn wire_conn_t;

typedef struct wire_conn_opts {
    const char *server;      /* "HOST:PORT" */
    wire_role_t role;
    const char *name;        /* Hello.name; NULL: the host name */
    int threads;             /* Hello.threads: workers 1..4096, clients 0 */
    int peer_port;           /* Hello.peer_port: a worker's reduction-tree listener (wire_peer_listen's
                                port), 0: none; ignored for a client */
    const char *token_file;  /* NULL: wire_token_path(NULL) ($RADBAKE_TOKEN_FILE) or none */
    int timeout_ms;          /* connect and each handshake step; default 10000 */
    uint32_t max_frame;      /* the largest frame accepted from the server; 0: default */
    rb_err_t *warn;          /* optional: the token file's warning (wire_token_load), else msg "" */
} wire_conn_opts_t;

wire_conn_opts_t wire_conn_opts_default(wire_role_t role);

/* Connect (trying every address the host resolves to) and do the
 * handshake. NULL with err set on failure. */
wire_conn_t *wire_conn_open(const wire_conn_opts_t *o, rb_err_t *err);

/* Close the socket and free. Accepts NULL. */
void wire_conn_close(wire_conn_t *c);

/* The server's Welcome (session, heartbeat period, frame limit). */
const wire_welcome_t *wire_conn_welcome(const wire_conn_t *c);

/* Encode m (checked against dims, may be NULL) within the server's
 * max_frame and write it whole. Thread safe. */
int wire_conn_send(wire_conn_t *c, const wire_msg_t *m, const wire_dims_t *dims, rb_err_t *err);

/* Send a Heartbeat (thread safe). */
int wire_conn_heartbeat(wire_conn_t *c, rb_err_t *err);

/* Wait up to timeout_ms (< 0: forever) for the next message other than a
 * Heartbeat, decode and check it (dims may be NULL) and the connection's
 * message order into *m (caller wire_msg_clear's it). An Error message is
 * returned as a message (type WIRE_ERROR), not as a failure. Only one
 * thread may receive. */
int wire_conn_recv(wire_conn_t *c, const wire_dims_t *dims, int timeout_ms, wire_msg_t *m, rb_err_t *err);

/* rb_now() when the last complete frame arrived (Heartbeats included;
 * the Welcome's time right after wire_conn_open): a peer that must notice
 * a silent server compares it with the heartbeat period. Read by the
 * receiving thread. */
double wire_conn_last_recv(const wire_conn_t *c);

/* The bytes of the last frame wire_conn_recv returned, as they came
 * (header and sealing included): what the message cost the link. Read by
 * the receiving thread. */
size_t wire_conn_last_frame_bytes(const wire_conn_t *c);

/* The socket, for poll() (readable = a frame may be coming). */
int wire_conn_fd(const wire_conn_t *c);

/* ---- internal: the socket helpers wire_peer.c shares ---------------------------- */

/* rb_now() + timeout_ms, or -1 (no deadline) for timeout_ms < 0. */
double wire_conn__deadline(int timeout_ms);

/* What is left of deadline as a poll() timeout: -1 for no deadline, 0
 * once passed. */
int wire_conn__ms_left(double deadline);

/* Resolve "HOST:PORT" (wire_parse_hostport) and connect to the first of
 * its addresses that answers, each within timeout_ms (< 0: no limit).
 * Returns a non-blocking CLOEXEC socket with TCP_NODELAY, or RB_EINVAL /
 * RB_ELIMIT (a malformed address), RB_ECONN (cannot resolve, refused, ...)
 * or RB_ETIMEOUT (no answer), err naming the address; hint (may be NULL)
 * is added in parentheses to a refusal or a timeout. */
int wire_conn__connect(const char *hostport, int timeout_ms, const char *hint, rb_err_t *err);

/* Write buf[0..len) to fd in any blocking mode (MSG_DONTWAIT, waiting in
 * poll for room), each wait at most idle_ms (< 0: no limit) and all by
 * deadline (< 0: none). *sent is what went. Returns 0, RB_ETIMEOUT, or
 * RB_ECONN with *why the errno; the caller words the message (it knows
 * whom it writes to). */
int wire_conn__send_all(int fd, const uint8_t *buf, size_t len, int idle_ms, double deadline, size_t *sent, int *why);

#endif
