/*
 * conn.c - one coordinator connection over libuv (see conn.h).
 *
 * Ownership: the conn is malloc'd in conn_accept and freed in the close
 * callback of the last of its two handles (tcp, timer), right after the
 * owner's closed callback; each write owns its frame until its write
 * callback. A bad frame stops the reading at once (nothing after it is
 * looked at), queues the Error and shuts the socket down; the timer closes
 * the handles if the shutdown has not completed within a second (a peer
 * that does not read).
 */
#include "conn.h"

#include "wire_seal.h"

#include <stdarg.h>
#include <stdlib.h>
#include <string.h>

#define CONN_CLOSE_GRACE_MS 1000
#define CONN_WRITE_SLACK (16u << 20)

typedef struct wreq {
    uv_write_t req;
    conn_t *c;
    wire_buf_t b;
} wreq_t;

void conn_log(const conn_t *c, const char *fmt, ...)
{
    if (c->cfg->quiet)
        return;
    FILE *f = c->cfg->log ? c->cfg->log : stderr;
    char msg[1024];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    fprintf(f, "radbake-server: %s (session %llu): %s\n", c->peer, (unsigned long long)c->session, msg);
    fflush(f);
}

static void on_handle_closed(uv_handle_t *h)
{
    conn_t *c = h->data;
    if (++c->nclosed < 2)
        return;
    if (c->cfg->cbs->closed)
        c->cfg->cbs->closed(c->cfg->ud, c);
    wire_reader_free(&c->rd);
    wire_session_wipe(&c->sess);
    wire_kx_wipe(&c->kx);
    free(c);
}

static void close_handles(conn_t *c)
{
    c->closing = 1;
    if (uv_is_closing((uv_handle_t *)&c->tcp))
        return;
    uv_close((uv_handle_t *)&c->tcp, on_handle_closed);
    uv_close((uv_handle_t *)&c->timer, on_handle_closed);
}

static void on_shutdown(uv_shutdown_t *req, int status)
{
    close_handles(req->data);
}

static void on_write(uv_write_t *req, int status)
{
    wreq_t *w = (wreq_t *)req;
    conn_t *c = w->c;
    c->write_pending -= w->b.len;
    wire_buf_free(&w->b);
    free(w);
    if (status < 0 && !c->closing) {
        conn_log(c, "write failed: %s", uv_strerror(status));
        close_handles(c);
        return;
    }
    if (c->write_pending == 0 && c->open && !c->closing && c->cfg->cbs->drain)
        c->cfg->cbs->drain(c->cfg->ud, c);
}

/* Queue an encoded frame; takes b. */
static int queue(conn_t *c, wire_buf_t *b)
{
    wreq_t *w = rb_calloc(1, sizeof *w);
    w->c = c;
    w->b = *b;
    *b = (wire_buf_t){0};
    uv_buf_t ub = uv_buf_init((char *)w->b.data, (unsigned)w->b.len);
    c->write_pending += w->b.len;
    int rc = uv_write(&w->req, (uv_stream_t *)&c->tcp, &ub, 1, on_write);
    if (rc < 0) {
        c->write_pending -= w->b.len;
        wire_buf_free(&w->b);
        free(w);
        return rc;
    }
    return 0;
}

static long send_raw(conn_t *c, const wire_msg_t *m, const wire_dims_t *dims, rb_err_t *err)
{
    wire_buf_t b = {0};
    /* The peer's own limit is not announced: WIRE_DEFAULT_MAX_FRAME is what
     * every radbake peer accepts by default (a sealed frame's tag counts). */
    int rc = wire_frame_encode(m, dims, WIRE_DEFAULT_MAX_FRAME - (c->sealed ? WIRE_SEAL_BYTES : 0), &b, err);
    if (rc == 0 && c->sealed)
        rc = wire_seal_buf(&c->sess.tx, &b, 0, err);
    if (rc < 0) {
        wire_buf_free(&b);
        return rc;
    }
    long n = (long)b.len;
    rc = queue(c, &b);
    if (rc < 0)
        return rb_err_set(err, RB_ECONN, "write: %s", uv_strerror(rc));
    return n;
}

long conn_send(conn_t *c, const wire_msg_t *m, const wire_dims_t *dims)
{
    if (c->closing)
        return RB_ECONN;
    /* A peer that does not read would make the queue grow without bound
     * (heartbeats alone, forever): past a frame plus slack it is dropped. */
    if (c->write_pending > (size_t)WIRE_DEFAULT_MAX_FRAME + CONN_WRITE_SLACK) {
        conn_log(c, "peer does not read: %zu bytes queued; dropped", c->write_pending);
        close_handles(c);
        return RB_ECONN;
    }
    rb_err_t err;
    long n = send_raw(c, m, dims, &err);
    if (n < 0) {
        conn_log(c, "cannot send %s: %s", wire_type_name(m->type), err.msg);
        close_handles(c);
    }
    return n;
}

static void vfail(conn_t *c, wire_code_t code, const char *fmt, va_list ap)
{
    if (c->closing)
        return;
    char text[WIRE_MAX_TEXT + 1];
    vsnprintf(text, sizeof text, fmt, ap);
    /* Texts are at most WIRE_MAX_TEXT bytes of printable characters:
     * replace what wire_check would refuse (a peer's name is printable). */
    for (char *p = text; *p; p++)
        if ((unsigned char)*p < 32 || (unsigned char)*p > 126)
            *p = '?';
    conn_log(c, "%s", text);
    uv_read_stop((uv_stream_t *)&c->tcp);
    if (code != 0) {
        wire_msg_t m = {.type = WIRE_ERROR};
        m.error.code = code;
        snprintf(m.error.text, sizeof m.error.text, "%s", text);
        rb_err_t err;
        send_raw(c, &m, NULL, &err);
    }
    c->closing = 1;
    c->closing_ms = uv_now(c->tcp.loop);
    c->shut.data = c;
    if (uv_shutdown(&c->shut, (uv_stream_t *)&c->tcp, on_shutdown) < 0)
        close_handles(c);
}

void conn_fail(conn_t *c, wire_code_t code, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    vfail(c, code, fmt, ap);
    va_end(ap);
}

void conn_close_now(conn_t *c)
{
    close_handles(c);
}

/* ---- the handshake -------------------------------------------------------- */

static const char *role_name(const conn_t *c)
{
    return c->role == WIRE_ROLE_WORKER ? "worker" : "client";
}

static void handshake(conn_t *c, const wire_msg_t *m)
{
    if (m->type == WIRE_HELLO) {
        c->role = m->hello.role;
        snprintf(c->name, sizeof c->name, "%s", m->hello.name);
        c->threads = m->hello.threads;
        c->peer_port = m->hello.peer_port;
        wire_msg_t r = {.type = WIRE_CHALLENGE};
        if (wire_nonce(r.challenge.nonce) < 0 || (c->cfg->token && wire_kx_new(&c->kx) != 0)) {
            conn_fail(c, WIRE_CODE_INTERNAL, "cannot make a nonce or a key pair (libsodium)");
            return;
        }
        r.challenge.token_required = c->cfg->token != NULL;
        if (c->cfg->token) {
            /* The session's keys follow from the Hello and this Challenge;
             * they are used once the peer's proof is checked. */
            rb_err_t err;
            memcpy(r.challenge.kx, c->kx.pk, WIRE_KX_BYTES);
            int rc = wire_session_derive(&c->sess, WIRE_SIDE_SERVER, c->cfg->token, &c->kx, &m->hello, &r.challenge,
                                         &err);
            wire_kx_wipe(&c->kx);
            if (rc != 0) {
                conn_fail(c, WIRE_CODE_AUTH, "%s \"%s\": %s", role_name(c), c->name, err.msg);
                return;
            }
        }
        conn_send(c, &r, NULL);
        return;
    }
    /* Auth (the order allows nothing else here) */
    if (c->cfg->token) {
        if (!m->auth.has_mac) {
            conn_fail(c, WIRE_CODE_AUTH, "%s \"%s\": no token given, this server requires one", role_name(c), c->name);
            return;
        }
        if (wire_session_verify(&c->sess, &m->auth) < 0) {
            conn_fail(c, WIRE_CODE_AUTH, "%s \"%s\": wrong token", role_name(c), c->name);
            return;
        }
        c->sealed = 1; /* from here on, every frame both ways */
    } else if (!c->loopback) {
        conn_fail(c, WIRE_CODE_AUTH, "this server has no token and accepts loopback peers only");
        return;
    }
    wire_msg_t w = {.type = WIRE_WELCOME};
    w.welcome.session = c->session;
    snprintf(w.welcome.software, sizeof w.welcome.software, "radbake-server 0.1");
    w.welcome.heartbeat_ms = (uint32_t)c->cfg->heartbeat_ms;
    c->rd.max_frame = c->cfg->max_frame; /* authenticated: the server's full limit */
    w.welcome.max_frame = c->rd.max_frame;
    if (conn_send(c, &w, NULL) < 0)
        return;
    c->open = 1;
    if (c->cfg->cbs->open)
        c->cfg->cbs->open(c->cfg->ud, c);
}

/* ---- reading -------------------------------------------------------------- */

static void on_alloc(uv_handle_t *h, size_t suggested, uv_buf_t *buf)
{
    conn_t *c = h->data;
    *buf = uv_buf_init(c->rbuf, sizeof c->rbuf);
}

/* A peer of an older version reads only Errors of its own version: the
 * refusal goes out in its Envelope, then the connection closes. */
static int refuse_version(conn_t *c, const uint8_t *f, size_t len, const rb_err_t *why)
{
    uint32_t v = c->open ? 0 : wire_frame_version(f, len);
    if (v == 0 || v >= WIRE_VERSION)
        return 0;
    wire_msg_t e = {.type = WIRE_ERROR};
    e.error.code = WIRE_CODE_VERSION;
    snprintf(e.error.text, sizeof e.error.text,
             "protocol version %u is not spoken here: this server speaks version %d (upgrade this radbake)", v,
             WIRE_VERSION);
    wire_buf_t b = {0};
    rb_err_t err;
    if (wire_frame_encode_error(v, &e, &b, &err) == 0 && queue(c, &b) == 0)
        conn_fail(c, 0, "%s", why->msg);
    else
        conn_fail(c, WIRE_CODE_VERSION, "%s", why->msg);
    wire_buf_free(&b);
    return 1;
}

static void on_frame(conn_t *c, const uint8_t *f, size_t len)
{
    rb_err_t err;
    wire_msg_t m;
    size_t wire_len = len; /* as it came: sealed frames count their tag */
    if (c->sealed) {
        if (wire_reader_open(&c->rd, &c->sess.rx, &err) < 0) {
            conn_fail(c, WIRE_CODE_PROTOCOL, "%s", err.msg);
            return;
        }
        f = wire_reader_frame(&c->rd, &len);
    }
    if (wire_decode(f, len, c->rd.frames, &c->dims, &m, &err) < 0) {
        if (!refuse_version(c, f, len, &err))
            conn_fail(c, strstr(err.msg, "version") ? WIRE_CODE_VERSION : WIRE_CODE_PROTOCOL, "%s", err.msg);
        return;
    }
    if (wire_order_recv(&c->order, &m, &err) < 0) {
        conn_fail(c, WIRE_CODE_PROTOCOL, "frame %llu: %s", (unsigned long long)c->rd.frames, err.msg);
        wire_msg_clear(&m);
        return;
    }
    if (!c->open) {
        if (m.type == WIRE_ERROR)
            conn_fail(c, 0, "peer sent Error during the handshake: %s", m.error.text);
        else
            handshake(c, &m);
    } else if (m.type != WIRE_HEARTBEAT) {
        c->cfg->cbs->msg(c->cfg->ud, c, &m, wire_len + WIRE_HEADER_BYTES);
    }
    wire_msg_clear(&m);
}

static void on_read(uv_stream_t *s, ssize_t nread, const uv_buf_t *buf)
{
    conn_t *c = s->data;
    if (c->closing)
        return;
    if (nread < 0) {
        rb_err_t err;
        if (nread != UV_EOF)
            conn_log(c, "read: %s", uv_strerror((int)nread));
        else if (wire_reader_eof(&c->rd, &err) < 0)
            conn_log(c, "%s", err.msg);
        else if (c->role == WIRE_ROLE_WORKER)
            conn_log(c, "worker \"%s\" disconnected", c->name);
        close_handles(c);
        return;
    }
    uint64_t now = uv_now(s->loop);
    const uint8_t *p = (const uint8_t *)buf->base;
    size_t n = (size_t)nread;
    while (n > 0 && !c->closing) {
        size_t used;
        rb_err_t err;
        int rc = wire_reader_feed(&c->rd, p, n, &used, &err);
        p += used;
        n -= used;
        if (rc == 1) { /* a whole frame: the peer is alive */
            c->last_recv_ms = now;
            c->frame_ms = 0;
        } else if (rc == 0) {
            /* Part of a frame: it earns 1 / CONN_MIN_RATE s per byte on top
             * of its grace, so its deadline is bounded by its size. */
            if (!c->frame_ms)
                c->frame_ms = now + (uint64_t)(c->cfg->frame_grace_ms > 0 ? c->cfg->frame_grace_ms : CONN_FRAME_MS);
            c->frame_ms += (uint64_t)used * 1000 / CONN_MIN_RATE;
        }
        if (rc < 0) {
            conn_fail(c, WIRE_CODE_PROTOCOL, "%s", err.msg);
            return;
        }
        if (rc == 1) {
            size_t len;
            const uint8_t *f = wire_reader_frame(&c->rd, &len);
            on_frame(c, f, len);
        }
    }
}

static void on_timer(uv_timer_t *t)
{
    conn_t *c = t->data;
    uint64_t now = uv_now(t->loop);
    if (c->closing) {
        if (now - c->closing_ms >= CONN_CLOSE_GRACE_MS)
            close_handles(c);
        return;
    }
    if (!c->open) {
        if (now - c->opened_ms >= (uint64_t)c->cfg->handshake_ms)
            conn_fail(c, WIRE_CODE_PROTOCOL, "handshake not done within %d ms", c->cfg->handshake_ms);
        return;
    }
    int limit = c->role == WIRE_ROLE_WORKER ? c->cfg->worker_timeout_ms : c->cfg->client_idle_ms;
    if (c->frame_ms && now >= c->frame_ms) {
        conn_fail(c, WIRE_CODE_PROTOCOL, "a frame arriving slower than %u bytes/s: dropped", CONN_MIN_RATE);
        return;
    }
    if (!c->frame_ms && now - c->last_recv_ms >= (uint64_t)limit) {
        conn_fail(c, 0, "%s \"%s\" silent for %d ms: dropped", c->role == WIRE_ROLE_WORKER ? "worker" : "client",
                  c->name, limit);
        return;
    }
    wire_msg_t hb = {.type = WIRE_HEARTBEAT, .heartbeat = {.seq = ++c->hb_seq}};
    conn_send(c, &hb, NULL);
}

conn_t *conn_accept(uv_loop_t *loop, uv_stream_t *server, const conn_cfg_t *cfg, uint64_t session)
{
    conn_t *c = rb_calloc(1, sizeof *c);
    c->cfg = cfg;
    c->session = session;
    snprintf(c->peer, sizeof c->peer, "?");
    uv_tcp_init(loop, &c->tcp);
    uv_timer_init(loop, &c->timer);
    c->tcp.data = c;
    c->timer.data = c;
    wire_reader_init(&c->rd, CONN_HANDSHAKE_FRAME < cfg->max_frame ? CONN_HANDSHAKE_FRAME : cfg->max_frame);
    wire_order_init(&c->order, WIRE_SIDE_SERVER, WIRE_ROLE_CLIENT);
    if (uv_accept(server, (uv_stream_t *)&c->tcp) < 0) {
        close_handles(c);
        return NULL;
    }
    struct sockaddr_storage ss;
    int sl = sizeof ss;
    if (uv_tcp_getpeername(&c->tcp, (struct sockaddr *)&ss, &sl) == 0) {
        char host[48] = "?";
        int port = 0;
        if (ss.ss_family == AF_INET6) {
            uv_ip6_name((struct sockaddr_in6 *)&ss, host, sizeof host);
            snprintf(c->addr, sizeof c->addr, "%s", host);
            port = ntohs(((struct sockaddr_in6 *)&ss)->sin6_port);
            snprintf(c->peer, sizeof c->peer, "[%s]:%d", host, port);
        } else {
            uv_ip4_name((struct sockaddr_in *)&ss, host, sizeof host);
            snprintf(c->addr, sizeof c->addr, "%s", host);
            port = ntohs(((struct sockaddr_in *)&ss)->sin_port);
            snprintf(c->peer, sizeof c->peer, "%s:%d", host, port);
        }
        c->loopback = wire_peer_is_loopback((struct sockaddr *)&ss);
    }
    uv_tcp_nodelay(&c->tcp, 1);
    c->opened_ms = c->last_recv_ms = uv_now(loop);
    int period = cfg->heartbeat_ms < 1000 ? cfg->heartbeat_ms : 1000;
    if (period > cfg->heartbeat_ms)
        period = cfg->heartbeat_ms;
    uv_timer_start(&c->timer, on_timer, (uint64_t)period, (uint64_t)period);
    if (uv_read_start((uv_stream_t *)&c->tcp, on_alloc, on_read) < 0) {
        close_handles(c);
        return NULL;
    }
    return c;
}
