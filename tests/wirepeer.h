/*
 * wirepeer.h - the server side of the wire in a few blocking helpers, for
 * tests that need a tiny coordinator (test-wire-conn.c, test-worker.c):
 * a listening socket on 127.0.0.1:0, accept with a timeout, whole-frame
 * sends, validated receives with a timeout, and the server's half of the
 * handshake (Challenge, MAC check, Welcome or Error). Plain sockets and the
 * wire_* functions only; nothing here is shared with the real coordinator.
 */
#ifndef RB_TESTS_WIREPEER_H
#define RB_TESTS_WIREPEER_H

#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <stdio.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#include "wire.h"
#include "wire_seal.h"

typedef struct tp_peer {
    int fd;
    wire_reader_t rd;
    wire_order_t order;
    uint8_t in[16384];
    size_t pos, len;
    char name[WIRE_MAX_NAME + 1]; /* Hello.name */
    int threads;                  /* Hello.threads */
    int peer_port;                /* Hello.peer_port */
    int sealed;                   /* a token session: frames after Auth sealed */
    wire_session_t sess;
} tp_peer_t;

/* A listening socket on 127.0.0.1 with an ephemeral port; *port set. */
static inline int tp_listen(int *port)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    if (fd < 0)
        return -1;
    int one = 1;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    socklen_t al = sizeof a;
    if (bind(fd, (struct sockaddr *)&a, sizeof a) || listen(fd, 16) ||
        getsockname(fd, (struct sockaddr *)&a, &al)) {
        close(fd);
        return -1;
    }
    *port = ntohs(a.sin_port);
    return fd;
}

/* Accept one connection within timeout_ms into p. 0 or -1. */
static inline int tp_accept(int lfd, int timeout_ms, tp_peer_t *p)
{
    memset(p, 0, sizeof *p);
    p->fd = -1;
    struct pollfd q = {.fd = lfd, .events = POLLIN};
    if (poll(&q, 1, timeout_ms) != 1)
        return -1;
    p->fd = accept(lfd, NULL, NULL);
    if (p->fd < 0)
        return -1;
    wire_reader_init(&p->rd, 0);
    wire_order_init(&p->order, WIRE_SIDE_SERVER, 0);
    return 0;
}

static inline void tp_close(tp_peer_t *p)
{
    if (p->fd >= 0)
        close(p->fd);
    p->fd = -1;
    wire_reader_free(&p->rd);
}

static inline int tp_write(int fd, const void *data, size_t len)
{
    const uint8_t *b = data;
    while (len > 0) {
        ssize_t w = send(fd, b, len, MSG_NOSIGNAL);
        if (w < 0 && errno == EINTR)
            continue;
        if (w <= 0)
            return -1;
        b += w, len -= (size_t)w;
    }
    return 0;
}

/* Encode and write m whole. 0 or -1. */
static inline int tp_send(tp_peer_t *p, const wire_msg_t *m)
{
    wire_buf_t b = {0};
    rb_err_t err;
    int rc = wire_frame_encode(m, NULL, WIRE_DEFAULT_MAX_FRAME - WIRE_SEAL_BYTES, &b, &err);
    if (rc == 0 && p->sealed)
        rc = wire_seal_buf(&p->sess.tx, &b, 0, &err);
    if (rc == 0)
        rc = tp_write(p->fd, b.data, b.len);
    else
        fprintf(stderr, "tp_send: %s\n", err.msg);
    wire_buf_free(&b);
    return rc;
}

/* The next message (Heartbeats skipped unless keep_hb) within timeout_ms:
 * 0, RB_ETIMEOUT, RB_ECONN at EOF, or the decoder's error. */
static inline int tp_recv2(tp_peer_t *p, int timeout_ms, int keep_hb, wire_msg_t *m, rb_err_t *err)
{
    for (;;) {
        while (p->pos < p->len) {
            size_t used;
            int rc = wire_reader_feed(&p->rd, p->in + p->pos, p->len - p->pos, &used, err);
            p->pos += used;
            if (rc < 0)
                return rc;
            if (rc == 1) {
                if (p->sealed && (rc = wire_reader_open(&p->rd, &p->sess.rx, err)) != 0)
                    return rc;
                size_t flen;
                const uint8_t *f = wire_reader_frame(&p->rd, &flen);
                if ((rc = wire_decode(f, flen, p->rd.frames, NULL, m, err)) != 0)
                    return rc;
                if ((rc = wire_order_recv(&p->order, m, err)) != 0) {
                    wire_msg_clear(m);
                    return rc;
                }
                if (m->type == WIRE_HEARTBEAT && !keep_hb) {
                    wire_msg_clear(m);
                    continue;
                }
                return 0;
            }
        }
        p->pos = p->len = 0;
        struct pollfd q = {.fd = p->fd, .events = POLLIN};
        int r = poll(&q, 1, timeout_ms);
        if (r < 0 && errno == EINTR)
            continue;
        if (r == 0)
            return rb_err_set(err, RB_ETIMEOUT, "tp_recv: timeout");
        ssize_t n = recv(p->fd, p->in, sizeof p->in, 0);
        if (n < 0 && errno == EINTR)
            continue;
        if (n <= 0)
            return rb_err_set(err, RB_ECONN, "tp_recv: closed");
        p->len = (size_t)n;
    }
}

static inline int tp_recv(tp_peer_t *p, int timeout_ms, wire_msg_t *m, rb_err_t *err)
{
    return tp_recv2(p, timeout_ms, 0, m, err);
}

/* The server's half of the handshake. tok NULL: no token required. A
 * wrong proof gets Error{AUTH, "bad token for NAME"} and returns -1; with
 * a token the session is sealed from the Welcome on. */
static inline int tp_handshake(tp_peer_t *p, const wire_token_t *tok, uint32_t heartbeat_ms)
{
    wire_msg_t m;
    rb_err_t err;
    if (tp_recv(p, 5000, &m, &err) != 0 || m.type != WIRE_HELLO)
        return -1;
    snprintf(p->name, sizeof p->name, "%s", m.hello.name);
    p->threads = m.hello.threads;
    p->peer_port = m.hello.peer_port;
    wire_hello_t hello = m.hello;
    wire_msg_clear(&m);
    wire_msg_t c = {.type = WIRE_CHALLENGE};
    wire_nonce(c.challenge.nonce);
    c.challenge.token_required = tok != NULL;
    if (tok) {
        wire_kx_t kx;
        if (wire_kx_new(&kx) != 0)
            return -1;
        memcpy(c.challenge.kx, kx.pk, WIRE_KX_BYTES);
        int rc = wire_session_derive(&p->sess, WIRE_SIDE_SERVER, tok, &kx, &hello, &c.challenge, &err);
        wire_kx_wipe(&kx);
        if (rc != 0)
            return -1;
    }
    if (tp_send(p, &c) != 0 || tp_recv(p, 5000, &m, &err) != 0 || m.type != WIRE_AUTH)
        return -1;
    int ok = !tok || wire_session_verify(&p->sess, &m.auth) == 0;
    wire_msg_clear(&m);
    if (!ok) {
        wire_msg_t e = {.type = WIRE_ERROR};
        e.error.code = WIRE_CODE_AUTH;
        snprintf(e.error.text, sizeof e.error.text, "bad token for %s", p->name);
        tp_send(p, &e);
        return -1;
    }
    p->sealed = tok != NULL;
    wire_msg_t w = {.type = WIRE_WELCOME};
    w.welcome.session = 42;
    snprintf(w.welcome.software, sizeof w.welcome.software, "tp/1");
    w.welcome.heartbeat_ms = heartbeat_ms;
    w.welcome.max_frame = WIRE_DEFAULT_MAX_FRAME;
    return tp_send(p, &w);
}

#endif
