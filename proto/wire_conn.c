/*
 * wire_conn.c - the blocking client side of the wire (wire_conn.h): resolve
 * and connect with a timeout, the handshake, then whole-frame sends under a
 * mutex and validated receives with a timeout.
 *
 * The socket stays non-blocking for its whole life: every wait is a poll()
 * with a deadline, so neither a server that never answers nor one that
 * stops reading can hang the caller. A send waits at most timeout_ms
 * without progress (a large result on a slow link is fine as long as bytes
 * keep moving). Bytes read past the end of a frame are kept in the
 * connection's input buffer for the next receive.
 *
 * A send that fails half-way, or a frame that does not decode, leaves the
 * stream unusable: the connection remembers it and every later call fails
 * with the first reason.
 */
#include "wire_conn.h"

#include "wire_seal.h"

#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <pthread.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#define WIRE_CONN_INBUF (64 * 1024)
#define WIRE_CONN_SOFTWARE "radbake/1"

struct wire_conn {
    int fd;
    char addr[300];             /* "HOST:PORT" as given, for messages */
    int timeout_ms;             /* for sends without progress */
    pthread_mutex_t send_mu;    /* serialises whole frames; guards hb_seq, send_broken */
    uint64_t hb_seq;
    int send_broken;            /* a frame was cut short: the stream is unusable */
    uint32_t peer_max_frame;    /* what the server accepts (Welcome) */
    wire_welcome_t welcome;
    /* A token session: every frame after Auth sealed (wire_seal.h). tx is
     * guarded by send_mu, rx belongs to the receiving thread. */
    int sealed;
    wire_session_t sess;
    int hs_welcome;             /* the next frame is the handshake's first sealed one */
    /* receiving (one thread only) */
    wire_reader_t rd;
    wire_order_t order;
    int recv_broken;
    double last_recv;           /* rb_now() of the last complete frame */
    rb_err_t recv_err;          /* why, once recv_broken */
    uint8_t *in;                /* bytes read but not fed yet: in[inpos..inlen) */
    size_t inpos, inlen;
};

/* ---- addresses -------------------------------------------------------------- */

const char *wire_server_addr(const char *opt)
{
    if (opt && *opt)
        return opt;
    const char *env = getenv("RADBAKE_SERVER");
    return env && *env ? env : WIRE_DEFAULT_SERVER;
}

static int parse_port(const char *p, const char *s, int *port, rb_err_t *err)
{
    if (!*p)
        return rb_err_set(err, RB_EINVAL, "bad address \"%s\": empty port", s);
    long v = 0;
    for (const char *q = p; *q; q++) {
        if (*q < '0' || *q > '9')
            return rb_err_set(err, RB_EINVAL, "bad address \"%s\": port \"%s\" is not a number", s, p);
        v = v * 10 + (*q - '0');
        if (v > 65535)
            break;
    }
    if (v < 1 || v > 65535)
        return rb_err_set(err, RB_EINVAL, "bad address \"%s\": port %s out of range (1..65535)", s, p);
    *port = (int)v;
    return 0;
}

int wire_parse_hostport(const char *s, char *host, size_t hostcap, int *port, rb_err_t *err)
{
    if (!s || !*s)
        return rb_err_set(err, RB_EINVAL, "empty server address (want HOST:PORT)");
    const char *h, *rest;
    size_t hlen;
    if (s[0] == '[') { /* [V6] or [V6]:PORT */
        const char *close = strchr(s, ']');
        if (!close)
            return rb_err_set(err, RB_EINVAL, "bad address \"%s\": missing ']'", s);
        h = s + 1;
        hlen = (size_t)(close - h);
        rest = close + 1;
        if (*rest && *rest != ':')
            return rb_err_set(err, RB_EINVAL, "bad address \"%s\": want [ADDRESS]:PORT", s);
        if (hlen == 0 || memchr(h, ':', hlen) == NULL)
            return rb_err_set(err, RB_EINVAL, "bad address \"%s\": brackets hold an IPv6 address", s);
    } else {
        const char *colon = strchr(s, ':');
        if (colon && strchr(colon + 1, ':'))
            return rb_err_set(err, RB_EINVAL, "bad address \"%s\": write an IPv6 address as [ADDRESS]:PORT", s);
        h = s;
        hlen = colon ? (size_t)(colon - s) : strlen(s);
        rest = colon ? colon : "";
    }
    if (hlen == 0)
        return rb_err_set(err, RB_EINVAL, "bad address \"%s\": empty host", s);
    if (hlen + 1 > hostcap)
        return rb_err_set(err, RB_ELIMIT, "bad address \"%s\": host longer than %zu bytes", s, hostcap - 1);
    for (size_t i = 0; i < hlen; i++)
        if ((unsigned char)h[i] <= ' ' || (unsigned char)h[i] > 0x7e || h[i] == '[' || h[i] == ']' || h[i] == '/')
            return rb_err_set(err, RB_EINVAL, "bad address \"%s\": bad character in host", s);
    int p = WIRE_DEFAULT_PORT;
    if (*rest) {
        int rc = parse_port(rest + 1, s, &p, err);
        if (rc)
            return rc;
    }
    memcpy(host, h, hlen);
    host[hlen] = 0;
    *port = p;
    return 0;
}

/* ---- options ------------------------------------------------------------------ */

wire_conn_opts_t wire_conn_opts_default(wire_role_t role)
{
    wire_conn_opts_t o = {0};
    o.server = WIRE_DEFAULT_SERVER;
    o.role = role;
    o.threads = role == WIRE_ROLE_WORKER ? 1 : 0;
    o.timeout_ms = 10000;
    return o;
}

/* The host name, cut to a valid Hello.name (printable, no edge spaces). */
static void default_name(char *out, size_t cap)
{
    char h[256];
    if (gethostname(h, sizeof h) != 0)
        h[0] = 0;
    h[sizeof h - 1] = 0;
    size_t n = 0;
    for (size_t i = 0; h[i] && n + 1 < cap && n < WIRE_MAX_NAME; i++)
        if ((unsigned char)h[i] > ' ' && (unsigned char)h[i] <= 0x7e)
            out[n++] = h[i];
    if (n == 0)
        n = (size_t)snprintf(out, cap, "radbake");
    out[n] = 0;
}

/* ---- the socket (shared with wire_peer.c: wire_conn.h, internal) ------------------- */

int wire_conn__ms_left(double deadline)
{
    if (deadline < 0)
        return -1;
    double left = (deadline - rb_now()) * 1000.0;
    return left <= 0 ? 0 : left > 2e9 ? 2000000000 : (int)left + 1;
}

double wire_conn__deadline(int timeout_ms)
{
    return timeout_ms < 0 ? -1.0 : rb_now() + timeout_ms / 1000.0;
}

/* One address: a non-blocking connect waited for up to timeout_ms. Returns
 * the socket, or -1 with *why set to an errno value (ETIMEDOUT on timeout). */
static int connect_one(const struct addrinfo *ai, int timeout_ms, int *why)
{
    int fd = socket(ai->ai_family, ai->ai_socktype | SOCK_CLOEXEC | SOCK_NONBLOCK, ai->ai_protocol);
    if (fd < 0) {
        *why = errno;
        return -1;
    }
    if (connect(fd, ai->ai_addr, ai->ai_addrlen) != 0) {
        if (errno != EINPROGRESS && errno != EINTR) {
            *why = errno;
            close(fd);
            return -1;
        }
        double dl = wire_conn__deadline(timeout_ms);
        for (;;) {
            struct pollfd p = {.fd = fd, .events = POLLOUT};
            int r = poll(&p, 1, wire_conn__ms_left(dl));
            if (r < 0 && errno == EINTR)
                continue;
            if (r < 0) {
                *why = errno;
                close(fd);
                return -1;
            }
            if (r == 0) {
                *why = ETIMEDOUT;
                close(fd);
                return -1;
            }
            break;
        }
        int soerr = 0;
        socklen_t sl = sizeof soerr;
        if (getsockopt(fd, SOL_SOCKET, SO_ERROR, &soerr, &sl) != 0)
            soerr = errno;
        if (soerr) {
            *why = soerr;
            close(fd);
            return -1;
        }
    }
    /* Small frames (heartbeats, Ready) must not wait for Nagle. */
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    return fd;
}

int wire_conn__connect(const char *server, int timeout_ms, const char *hint, rb_err_t *err)
{
    char host[256];
    int port;
    int rc = wire_parse_hostport(server, host, sizeof host, &port, err);
    if (rc)
        return rc;
    char ports[16];
    snprintf(ports, sizeof ports, "%d", port);
    struct addrinfo hints = {0}, *res = NULL;
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    int g = getaddrinfo(host, ports, &hints, &res);
    if (g != 0)
        return rb_err_set(err, RB_ECONN, "cannot connect to %s: cannot resolve %s: %s", server, host,
                          g == EAI_SYSTEM ? strerror(errno) : gai_strerror(g));
    int why = ECONNREFUSED, fd = -1;
    for (struct addrinfo *ai = res; ai && fd < 0; ai = ai->ai_next)
        fd = connect_one(ai, timeout_ms, &why);
    freeaddrinfo(res);
    if (fd >= 0)
        return fd;
    char tail[160] = "";
    if (hint && (why == ETIMEDOUT || why == ECONNREFUSED))
        snprintf(tail, sizeof tail, " (%s)", hint);
    if (why == ETIMEDOUT)
        return rb_err_set(err, RB_ETIMEOUT, "cannot connect to %s: no answer within %d ms%s", server, timeout_ms, tail);
    return rb_err_set(err, RB_ECONN, "cannot connect to %s: %s%s", server, strerror(why), tail);
}

/* The coordinator, with the hint a user needs; one that does not answer
 * is RB_ECONN like one that refuses (the callers retry both alike). */
static int conn_connect(const char *server, int timeout_ms, rb_err_t *err)
{
    int fd = wire_conn__connect(server, timeout_ms, "is radbake-server running? set --server or RADBAKE_SERVER", err);
    if (fd == RB_ETIMEOUT) {
        if (err)
            err->code = RB_ECONN;
        return RB_ECONN;
    }
    return fd;
}

int wire_conn__send_all(int fd, const uint8_t *buf, size_t len, int idle_ms, double deadline, size_t *sent, int *why)
{
    size_t off = 0;
    int rc = 0;
    *why = 0;
    while (off < len) {
        /* MSG_DONTWAIT: a blocking socket too waits in poll, never in send. */
        ssize_t w = send(fd, buf + off, len - off, MSG_NOSIGNAL | MSG_DONTWAIT);
        if (w > 0) {
            off += (size_t)w;
            continue;
        }
        if (w < 0 && errno == EINTR)
            continue;
        if (w < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
            int wait = wire_conn__ms_left(deadline);
            if (wait < 0 || (idle_ms >= 0 && idle_ms < wait))
                wait = idle_ms;
            struct pollfd p = {.fd = fd, .events = POLLOUT};
            int r = poll(&p, 1, wait);
            if (r < 0 && errno == EINTR)
                continue;
            if (r == 0) {
                rc = RB_ETIMEOUT;
                break;
            }
            if (r < 0) {
                *why = errno;
                rc = RB_ECONN;
                break;
            }
            continue;
        }
        *why = w < 0 ? errno : EPIPE;
        rc = RB_ECONN;
        break;
    }
    *sent = off;
    return rc;
}

/* Write all of buf, waiting up to timeout_ms each time no byte can go. A
 * frame cut short leaves the stream unusable. */
static int write_all(wire_conn_t *c, const uint8_t *buf, size_t len, rb_err_t *err)
{
    size_t sent;
    int why;
    int rc = wire_conn__send_all(c->fd, buf, len, c->timeout_ms, -1, &sent, &why);
    if (rc == 0)
        return 0;
    if (rc != RB_ETIMEOUT || sent > 0)
        c->send_broken = 1;
    if (rc == RB_ETIMEOUT)
        return rb_err_set(err, RB_ETIMEOUT, "%s: send stalled for %d ms (the server is not reading)", c->addr,
                          c->timeout_ms);
    return rb_err_set(err, RB_ECONN, "%s: connection lost while sending: %s", c->addr, strerror(why));
}

/* ---- the connection --------------------------------------------------------------- */

static wire_conn_t *conn_new(int fd, const char *server, const wire_conn_opts_t *o)
{
    wire_conn_t *c = rb_calloc(1, sizeof *c);
    c->fd = fd;
    snprintf(c->addr, sizeof c->addr, "%s", server);
    c->timeout_ms = o->timeout_ms > 0 ? o->timeout_ms : 10000;
    pthread_mutex_init(&c->send_mu, NULL);
    c->peer_max_frame = WIRE_DEFAULT_MAX_FRAME;
    wire_reader_init(&c->rd, o->max_frame);
    wire_order_init(&c->order, WIRE_SIDE_PEER, o->role);
    c->in = rb_malloc(WIRE_CONN_INBUF);
    return c;
}

void wire_conn_close(wire_conn_t *c)
{
    if (!c)
        return;
    if (c->fd >= 0)
        close(c->fd);
    pthread_mutex_destroy(&c->send_mu);
    wire_session_wipe(&c->sess);
    wire_reader_free(&c->rd);
    free(c->in);
    free(c);
}

const wire_welcome_t *wire_conn_welcome(const wire_conn_t *c)
{
    return &c->welcome;
}

double wire_conn_last_recv(const wire_conn_t *c)
{
    return c->last_recv;
}

int wire_conn_fd(const wire_conn_t *c)
{
    return c->fd;
}

/* The largest Envelope a frame to the server may carry. */
static uint32_t send_limit(const wire_conn_t *c)
{
    return c->sealed ? c->peer_max_frame - WIRE_SEAL_BYTES : c->peer_max_frame;
}

int wire_conn_send(wire_conn_t *c, const wire_msg_t *m, const wire_dims_t *dims, rb_err_t *err)
{
    wire_buf_t b = {0};
    int rc = wire_frame_encode(m, dims, send_limit(c), &b, err);
    if (rc) {
        wire_buf_free(&b);
        return rc;
    }
    pthread_mutex_lock(&c->send_mu);
    if (c->send_broken)
        rc = rb_err_set(err, RB_ECONN, "%s: connection unusable after a failed send", c->addr);
    else if (!c->sealed || (rc = wire_seal_buf(&c->sess.tx, &b, 0, err)) == 0) /* the counter's order is the stream's */
        rc = write_all(c, b.data, b.len, err);
    pthread_mutex_unlock(&c->send_mu);
    wire_buf_free(&b);
    return rc;
}

int wire_conn_heartbeat(wire_conn_t *c, rb_err_t *err)
{
    wire_msg_t m = {.type = WIRE_HEARTBEAT};
    uint8_t buf[64 + WIRE_SEAL_BYTES];
    size_t len;
    pthread_mutex_lock(&c->send_mu);
    m.heartbeat.seq = ++c->hb_seq;
    int rc = wire_frame_encode_to(&m, NULL, send_limit(c), buf, sizeof buf, &len, err);
    if (rc == 0 && c->sealed)
        rc = wire_seal_to(&c->sess.tx, buf, sizeof buf, &len, err);
    if (rc == 0)
        rc = c->send_broken ? rb_err_set(err, RB_ECONN, "%s: connection unusable after a failed send", c->addr)
                            : write_all(c, buf, len, err);
    pthread_mutex_unlock(&c->send_mu);
    return rc;
}

static int recv_fail(wire_conn_t *c, int rc, rb_err_t *err)
{
    c->recv_broken = rc;
    if (err)
        c->recv_err = *err;
    return rc;
}

/* Open the frame just read. The handshake's first sealed frame is the
 * Welcome; a server that refuses the proof cannot seal its Error (it has
 * no key that matches ours), so a frame there that does not open may be a
 * clear Error: it is decoded from a copy and returned in *m (it can only
 * make us give up, which any party on the path can do anyway). */
static int open_frame(wire_conn_t *c, wire_msg_t *m, rb_err_t *err)
{
    size_t len;
    const uint8_t *f = wire_reader_frame(&c->rd, &len);
    uint8_t copy[4096];
    int first = c->hs_welcome, have_copy = first && len <= sizeof copy;
    c->hs_welcome = 0;
    if (have_copy)
        memcpy(copy, f, len);
    rb_err_t oe;
    int rc = wire_reader_open(&c->rd, &c->sess.rx, &oe);
    if (rc == 0)
        return 0;
    if (have_copy && wire_decode(copy, len, c->rd.frames, NULL, m, err) == 0) {
        if (m->type == WIRE_ERROR)
            return 0;
        wire_msg_clear(m);
    }
    if (first)
        return rb_err_set(err, RB_EINVAL,
                          "%s: the server's Welcome does not open with our token: it does not hold this token (a "
                          "server that is not ours, or different token files on the two sides)",
                          c->addr);
    return rb_err_set(err, rc, "%s: %s", c->addr, oe.msg);
}

/* The next message of any type (Heartbeats included) within deadline. */
static int recv_any(wire_conn_t *c, const wire_dims_t *dims, double deadline, wire_msg_t *m, rb_err_t *err)
{
    m->type = WIRE_NONE;
    if (c->recv_broken) {
        if (err)
            *err = c->recv_err;
        return c->recv_broken;
    }
    for (;;) {
        while (c->inpos < c->inlen) {
            size_t used = 0;
            int rc = wire_reader_feed(&c->rd, c->in + c->inpos, c->inlen - c->inpos, &used, err);
            c->inpos += used;
            if (rc < 0) {
                char why[sizeof err->msg];
                snprintf(why, sizeof why, "%s", err ? err->msg : "");
                rb_err_set(err, rc, "%s: %s", c->addr, why);
                return recv_fail(c, rc, err);
            }
            if (rc == 1) {
                c->last_recv = rb_now();
                if (c->sealed && (rc = open_frame(c, m, err)) != 0)
                    return recv_fail(c, rc, err);
                if (m->type == WIRE_ERROR) /* the server's refusal, in clear */
                    return 0;
                size_t len;
                const uint8_t *f = wire_reader_frame(&c->rd, &len);
                rc = wire_decode(f, len, c->rd.frames, dims, m, err);
                if (rc == 0 && (rc = wire_order_recv(&c->order, m, err)) != 0)
                    wire_msg_clear(m);
                if (rc) {
                    char why[sizeof err->msg];
                    snprintf(why, sizeof why, "%s", err ? err->msg : "");
                    rb_err_set(err, rc, "%s: %s", c->addr, why);
                    return recv_fail(c, rc, err);
                }
                return 0;
            }
        }
        c->inpos = c->inlen = 0;
        struct pollfd p = {.fd = c->fd, .events = POLLIN};
        int r = poll(&p, 1, wire_conn__ms_left(deadline));
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0)
            return recv_fail(c, rb_err_set(err, RB_ECONN, "%s: poll: %s", c->addr, strerror(errno)), err);
        if (r == 0)
            return rb_err_set(err, RB_ETIMEOUT, "%s: no message from the server in time", c->addr);
        ssize_t n = recv(c->fd, c->in, WIRE_CONN_INBUF, 0);
        if (n < 0 && (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK))
            continue;
        if (n < 0)
            return recv_fail(c, rb_err_set(err, RB_ECONN, "%s: connection lost: %s", c->addr, strerror(errno)), err);
        if (n == 0) {
            rb_err_t e;
            if (wire_reader_eof(&c->rd, &e) < 0)
                return recv_fail(c, rb_err_set(err, RB_EPARSE, "%s: the server closed the connection: %s", c->addr, e.msg),
                                 err);
            return recv_fail(c, rb_err_set(err, RB_ECONN, "%s: the server closed the connection", c->addr), err);
        }
        c->inlen = (size_t)n;
    }
}

int wire_conn_recv(wire_conn_t *c, const wire_dims_t *dims, int timeout_ms, wire_msg_t *m, rb_err_t *err)
{
    double dl = wire_conn__deadline(timeout_ms);
    for (;;) {
        int rc = recv_any(c, dims, dl, m, err);
        if (rc)
            return rc;
        if (m->type != WIRE_HEARTBEAT)
            return 0;
        wire_msg_clear(m);
    }
}

/* A handshake step's message: want, or the server's Error as RB_EINVAL. */
static int hs_recv(wire_conn_t *c, wire_type_t want, int timeout_ms, wire_msg_t *m, rb_err_t *err)
{
    int rc = recv_any(c, NULL, wire_conn__deadline(timeout_ms), m, err);
    if (rc == RB_ETIMEOUT)
        return rb_err_set(err, RB_ETIMEOUT, "%s: no %s from the server within %d ms (is it a radbake-server?)", c->addr,
                          wire_type_name(want), timeout_ms);
    if (rc)
        return rc;
    if (m->type == WIRE_ERROR) {
        rc = rb_err_set(err, RB_EINVAL, "%s refused the connection: %s", c->addr, m->error.text);
        wire_msg_clear(m);
        return rc;
    }
    if (m->type != want) { /* the order check makes this unreachable; keep it cheap */
        rc = rb_err_set(err, RB_EPARSE, "%s: %s during the handshake, want %s", c->addr, wire_type_name(m->type),
                        wire_type_name(want));
        wire_msg_clear(m);
        return rc;
    }
    return 0;
}

wire_conn_t *wire_conn_open(const wire_conn_opts_t *o, rb_err_t *err)
{
    const char *server = o->server && *o->server ? o->server : WIRE_DEFAULT_SERVER;
    int timeout_ms = o->timeout_ms > 0 ? o->timeout_ms : 10000;

    /* Load the token first: a bad token file is the user's to fix before
     * any connection is made. */
    const char *tpath = wire_token_path(o->token_file);
    wire_token_t tok = {0};
    int have_tok = 0;
    if (tpath) {
        if (o->warn)
            o->warn->msg[0] = 0;
        if (wire_token_load(tpath, &tok, o->warn, err) != 0)
            return NULL;
        have_tok = 1;
    }

    wire_msg_t m = {.type = WIRE_HELLO};
    m.hello.role = o->role;
    if (o->name && *o->name)
        snprintf(m.hello.name, sizeof m.hello.name, "%s", o->name);
    else
        default_name(m.hello.name, sizeof m.hello.name);
    snprintf(m.hello.software, sizeof m.hello.software, "%s", WIRE_CONN_SOFTWARE);
    m.hello.threads = o->role == WIRE_ROLE_WORKER ? RB_MIN(RB_MAX(o->threads, 1), WIRE_MAX_THREADS) : 0;
    m.hello.peer_port = o->role == WIRE_ROLE_WORKER ? o->peer_port : 0;
    if (wire_check(&m, NULL, err) != 0) { /* a bad --name: say so before connecting */
        wire_token_wipe(&tok);
        return NULL;
    }
    char name[WIRE_MAX_NAME + 1];
    memcpy(name, m.hello.name, sizeof name);

    int fd = conn_connect(server, timeout_ms, err);
    if (fd < 0) {
        wire_token_wipe(&tok);
        return NULL;
    }
    wire_conn_t *c = conn_new(fd, server, o);
    c->timeout_ms = timeout_ms;

    /* A fresh key pair per connection: its public half goes into the
     * Hello even without a token (the Hello is the same either way). */
    wire_kx_t kx;
    if (wire_kx_new(&kx) != 0) {
        wire_token_wipe(&tok);
        wire_conn_close(c);
        rb_err_set(err, RB_EIO, "%s: libsodium cannot initialise", server);
        return NULL;
    }
    memcpy(m.hello.kx, kx.pk, WIRE_KX_BYTES);
    wire_msg_t r;
    if (wire_conn_send(c, &m, NULL, err) != 0 || hs_recv(c, WIRE_CHALLENGE, timeout_ms, &r, err) != 0)
        goto fail;
    wire_msg_t a = {.type = WIRE_AUTH};
    if (r.challenge.token_required) {
        if (!have_tok) {
            wire_msg_clear(&r);
            rb_err_set(err, RB_EINVAL, "%s requires a token: give --token-file or set RADBAKE_TOKEN_FILE", server);
            goto fail;
        }
        if (wire_session_derive(&c->sess, WIRE_SIDE_PEER, &tok, &kx, &m.hello, &r.challenge, err) != 0) {
            char why[sizeof err->msg];
            snprintf(why, sizeof why, "%s", err->msg);
            rb_err_set(err, RB_EINVAL, "%s: %s", server, why);
            wire_msg_clear(&r);
            goto fail;
        }
        a.auth.has_mac = 1;
        memcpy(a.auth.mac, c->sess.proof, WIRE_MAC_BYTES);
    } else if (have_tok) {
        /* A server that asks for no token proves nothing: with a token in
         * hand, talking to it would hand our job or our work to anyone
         * who answers on that address. */
        wire_msg_clear(&r);
        rb_err_set(err, RB_EINVAL,
                   "%s asks for no token, but this side has one (%s): refusing a server that cannot prove it "
                   "holds the token",
                   server, tpath);
        goto fail;
    }
    wire_msg_clear(&r);
    if (wire_conn_send(c, &a, NULL, err) != 0)
        goto fail;
    if (a.auth.has_mac) /* everything after our Auth is sealed, both ways */
        c->sealed = c->hs_welcome = 1;
    if (hs_recv(c, WIRE_WELCOME, timeout_ms, &r, err) != 0)
        goto fail;
    c->welcome = r.welcome;
    c->peer_max_frame = r.welcome.max_frame;
    wire_msg_clear(&r);
    wire_token_wipe(&tok);
    wire_kx_wipe(&kx);
    return c;
fail:
    wire_token_wipe(&tok);
    wire_kx_wipe(&kx);
    wire_conn_close(c);
    return NULL;
}
