/*
 * wire_peer.c - peer links (wire_peer.h): the listener, accept and connect
 * with timeouts, one frame sent or received by a deadline, and the seal of
 * a partial sum (libsodium's crypto_aead_chacha20poly1305_ietf).
 *
 * Workload: one short connection per tree edge and iteration, a frame each
 * way. The listener accepts anyone who can reach it (there is no
 * handshake), so what arrives is treated like any frame from the network:
 * its length is checked on the header before anything is buffered, the
 * buffer grows with what arrives (a peer that announces 60 MiB and stalls
 * costs what it sent), every field is validated, and a Partial's sum is
 * used only once its seal opens with the iteration's key.
 *
 * Why the seal binds job_id, iteration, share and parent_share as
 * additional data: they travel in clear beside the sealed bytes, and a
 * sum replayed from another iteration, moved to another share's place or
 * sent to another parent must not open there. Why the nonce may be the
 * share: the key is drawn per iteration, so (key, share) is unique as long
 * as each share seals once.
 *
 * Connect and the wait-for-room loop of a send are wire_conn.c's
 * (wire_conn__connect, wire_conn__send_all), shared with the coordinator
 * connection.
 */
#include "wire_peer.h"

#include "wire_conn.h"
#include "wire_seal.h"

#include <arpa/inet.h>
#include <assert.h>
#include <errno.h>
#include <fcntl.h>
#include <netdb.h>
#include <netinet/in.h>
#include <poll.h>
#include <sodium.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

/* The tag the frame seal (wire_seal.h) and the Partial seal both add. */
_Static_assert(WIRE_SEAL_BYTES == crypto_aead_chacha20poly1305_IETF_ABYTES, "one AEAD, one tag size");
_Static_assert(WIRE_PARTIAL_MIN_SEALED == crypto_aead_chacha20poly1305_IETF_ABYTES + 1, "a tag and a byte");
_Static_assert(WIRE_TREE_KEY_BYTES == crypto_aead_chacha20poly1305_IETF_KEYBYTES, "the tree key is an AEAD key");

#define WIRE_PEER__BACKLOG 64 /* a node has at most 8 children; room for their retries */
#define WIRE_PEER__AD_BYTES 20

/* ---- addresses ------------------------------------------------------------------- */

/* sa as "HOST:PORT" or "[V6]:PORT" into buf. */
static void wire_peer__addr_text(const struct sockaddr *sa, char *buf, size_t cap)
{
    char host[INET6_ADDRSTRLEN] = "?";
    int port = 0;
    if (sa->sa_family == AF_INET) {
        const struct sockaddr_in *in = (const struct sockaddr_in *)sa;
        inet_ntop(AF_INET, &in->sin_addr, host, sizeof host);
        port = ntohs(in->sin_port);
        snprintf(buf, cap, "%s:%d", host, port);
    } else if (sa->sa_family == AF_INET6) {
        const struct sockaddr_in6 *in6 = (const struct sockaddr_in6 *)sa;
        inet_ntop(AF_INET6, &in6->sin6_addr, host, sizeof host);
        port = ntohs(in6->sin6_port);
        snprintf(buf, cap, "[%s]:%d", host, port);
    } else {
        snprintf(buf, cap, "(address family %d)", (int)sa->sa_family);
    }
}

/* The other end of fd, for messages. */
static void wire_peer__name(int fd, char *buf, size_t cap)
{
    struct sockaddr_storage ss;
    socklen_t sl = sizeof ss;
    if (getpeername(fd, (struct sockaddr *)&ss, &sl) != 0) {
        snprintf(buf, cap, "peer link (fd %d)", fd);
        return;
    }
    wire_peer__addr_text((struct sockaddr *)&ss, buf, cap);
}

/* ---- sockets ---------------------------------------------------------------------- */

/* One candidate address: socket, bind, listen. The fd, or -1 with *why. */
static int wire_peer__listen_one(const struct addrinfo *ai, int *why)
{
    int fd = socket(ai->ai_family, ai->ai_socktype | SOCK_CLOEXEC | SOCK_NONBLOCK, ai->ai_protocol);
    if (fd < 0) {
        *why = errno;
        return -1;
    }
    /* A worker restarted on its fixed --peer-port must not wait out the
     * old listener's TIME_WAIT connections. */
    int one = 1;
    setsockopt(fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (bind(fd, ai->ai_addr, ai->ai_addrlen) != 0 || listen(fd, WIRE_PEER__BACKLOG) != 0) {
        *why = errno;
        close(fd);
        return -1;
    }
    return fd;
}

int wire_peer_listen(const char *host, int port, int *bound, rb_err_t *err)
{
    if (port < 0 || port > 65535)
        return rb_err_set(err, RB_EINVAL, "cannot listen for partial sums on port %d: out of range (0..65535)", port);
    const char *h = host && *host ? host : NULL;
    char ports[16];
    snprintf(ports, sizeof ports, "%d", port);
    struct addrinfo hints = {0}, *res = NULL;
    hints.ai_family = AF_UNSPEC;
    hints.ai_socktype = SOCK_STREAM;
    hints.ai_flags = AI_PASSIVE;
    int g = getaddrinfo(h, ports, &hints, &res);
    if (g != 0)
        return rb_err_set(err, RB_EINVAL, "cannot listen on %s:%d: cannot resolve %s: %s", h ? h : "*", port,
                          h ? h : "the passive address", g == EAI_SYSTEM ? strerror(errno) : gai_strerror(g));
    int fd = -1, why = EADDRNOTAVAIL;
    char where[INET6_ADDRSTRLEN + 16] = "?";
    for (const struct addrinfo *ai = res; ai && fd < 0; ai = ai->ai_next) {
        wire_peer__addr_text(ai->ai_addr, where, sizeof where);
        fd = wire_peer__listen_one(ai, &why);
    }
    freeaddrinfo(res);
    if (fd < 0)
        return rb_err_set(err, RB_ECONN, "cannot listen on %s: %s", where, strerror(why));
    if (bound) {
        struct sockaddr_storage ss;
        socklen_t sl = sizeof ss;
        if (getsockname(fd, (struct sockaddr *)&ss, &sl) != 0) {
            int e = errno;
            close(fd);
            return rb_err_set(err, RB_ECONN, "cannot listen on %s: getsockname: %s", where, strerror(e));
        }
        *bound = ntohs(ss.ss_family == AF_INET6 ? ((struct sockaddr_in6 *)&ss)->sin6_port
                                                : ((struct sockaddr_in *)&ss)->sin_port);
    }
    return fd;
}

/* fd as the peer functions hand it out: blocking, closed on exec. */
static int wire_peer__blocking(int fd, int *why)
{
    int fl = fcntl(fd, F_GETFL);
    if (fl < 0 || fcntl(fd, F_SETFL, fl & ~O_NONBLOCK) != 0 || fcntl(fd, F_SETFD, FD_CLOEXEC) != 0) {
        *why = errno;
        return -1;
    }
    return 0;
}

int wire_peer_accept(int lfd, int timeout_ms, rb_err_t *err)
{
    double dl = wire_conn__deadline(timeout_ms);
    for (;;) {
        struct pollfd p = {.fd = lfd, .events = POLLIN};
        int r = poll(&p, 1, wire_conn__ms_left(dl));
        if (r < 0 && errno == EINTR)
            continue;
        if (r < 0)
            return rb_err_set(err, RB_ECONN, "waiting for a partial sum: poll: %s", strerror(errno));
        if (r == 0)
            return rb_err_set(err, RB_ETIMEOUT, "no partial sum connected within %d ms", timeout_ms);
        /* accept4 would set CLOEXEC at once, but the build keeps to POSIX
         * (no _GNU_SOURCE); the flag follows on the next line. */
        int fd = accept(lfd, NULL, NULL);
        if (fd < 0) {
            /* Gone before we took it (reset, aborted), or taken by another
             * thread on the same listener: keep waiting. */
            if (errno == EINTR || errno == EAGAIN || errno == EWOULDBLOCK || errno == ECONNABORTED ||
                errno == EPROTO)
                continue;
            return rb_err_set(err, RB_ECONN, "accepting a partial sum: %s", strerror(errno));
        }
        int why;
        if (wire_peer__blocking(fd, &why) != 0) {
            close(fd);
            return rb_err_set(err, RB_ECONN, "accepting a partial sum: fcntl: %s", strerror(why));
        }
        return fd;
    }
}

int wire_peer_connect(const char *hostport, int timeout_ms, rb_err_t *err)
{
    int fd = wire_conn__connect(hostport, timeout_ms, NULL, err);
    if (fd < 0)
        return fd;
    int why;
    if (wire_peer__blocking(fd, &why) != 0) {
        close(fd);
        return rb_err_set(err, RB_ECONN, "cannot connect to %s: fcntl: %s", hostport, strerror(why));
    }
    return fd;
}

long wire_peer_send(int fd, const wire_msg_t *m, const wire_dims_t *dims, uint32_t max_frame, int timeout_ms,
                    rb_err_t *err)
{
    double dl = wire_conn__deadline(timeout_ms); /* encoding a large frame counts too */
    wire_buf_t b = {0};
    int rc = wire_frame_encode(m, dims, max_frame, &b, err);
    if (rc != 0) {
        wire_buf_free(&b);
        return rc;
    }
    size_t sent;
    int why;
    rc = wire_conn__send_all(fd, b.data, b.len, -1, dl, &sent, &why);
    if (rc != 0) {
        char who[INET6_ADDRSTRLEN + 16];
        wire_peer__name(fd, who, sizeof who);
        if (rc == RB_ETIMEOUT)
            rc = rb_err_set(err, RB_ETIMEOUT, "%s: %s not sent within %d ms (%zu of %zu bytes went)", who,
                            wire_type_name(m->type), timeout_ms, sent, b.len);
        else
            rc = rb_err_set(err, RB_ECONN, "%s: link lost while sending %s: %s", who, wire_type_name(m->type),
                            strerror(why));
        wire_buf_free(&b);
        return rc;
    }
    long n = (long)b.len;
    wire_buf_free(&b);
    return n;
}

/* Some bytes into p[0..n) by deadline: > 0 how many, 0 when the peer
 * closed, RB_ETIMEOUT, or RB_ECONN with *why the errno. */
static long wire_peer__read_some(int fd, uint8_t *p, size_t n, double deadline, int *why)
{
    for (;;) {
        ssize_t r = recv(fd, p, n, MSG_DONTWAIT);
        if (r >= 0)
            return (long)r;
        if (errno == EINTR)
            continue;
        if (errno != EAGAIN && errno != EWOULDBLOCK) {
            *why = errno;
            return RB_ECONN;
        }
        struct pollfd pf = {.fd = fd, .events = POLLIN};
        int k = poll(&pf, 1, wire_conn__ms_left(deadline));
        if (k < 0 && errno == EINTR)
            continue;
        if (k < 0) {
            *why = errno;
            return RB_ECONN;
        }
        if (k == 0)
            return RB_ETIMEOUT;
    }
}

/* A failed read as err: what arrived of what, from whom. */
static int wire_peer__read_fail(int fd, long r, int why, size_t got, size_t want, int timeout_ms, rb_err_t *err)
{
    char who[INET6_ADDRSTRLEN + 16];
    wire_peer__name(fd, who, sizeof who);
    if (r == RB_ETIMEOUT)
        return got == 0 ? rb_err_set(err, RB_ETIMEOUT, "%s: no frame within %d ms", who, timeout_ms)
                        : rb_err_set(err, RB_ETIMEOUT, "%s: %zu of %zu frame bytes within %d ms", who, got, want,
                                     timeout_ms);
    if (r == 0)
        return got == 0 ? rb_err_set(err, RB_ECONN, "%s closed the link before a frame", who)
                        : rb_err_set(err, RB_ECONN, "%s closed the link %zu bytes into a %zu-byte frame", who, got,
                                     want);
    return rb_err_set(err, RB_ECONN, "%s: link lost: %s", who, strerror(why));
}

/* The payload of len bytes into a buffer that grows with what arrives (so
 * an announced length costs nothing until its bytes come). *got counts the
 * header too. 0 with *out malloc'd, or an RB_E* with err set. */
static int wire_peer__payload(int fd, uint32_t len, double dl, int timeout_ms, uint8_t **out, size_t *got,
                              rb_err_t *err)
{
    uint8_t *buf = NULL;
    size_t cap = 0, have = 0;
    while (have < len) {
        if (have == cap) {
            cap = RB_MIN(RB_MAX(2 * cap, (size_t)4096), (size_t)len);
            buf = rb_realloc(buf, cap);
        }
        int why = 0;
        long r = wire_peer__read_some(fd, buf + have, cap - have, dl, &why);
        if (r <= 0) {
            free(buf);
            *got = WIRE_HEADER_BYTES + have;
            return wire_peer__read_fail(fd, r, why, WIRE_HEADER_BYTES + have, WIRE_HEADER_BYTES + (size_t)len,
                                        timeout_ms, err);
        }
        have += (size_t)r;
    }
    *got = WIRE_HEADER_BYTES + have;
    *out = buf;
    return 0;
}

int wire_peer_recv(int fd, const wire_dims_t *dims, uint32_t max_frame, int timeout_ms, wire_msg_t *m, size_t *bytes,
                   rb_err_t *err)
{
    memset(m, 0, sizeof *m);
    size_t got_store, *got = bytes ? bytes : &got_store;
    *got = 0;
    if (max_frame == 0)
        max_frame = WIRE_DEFAULT_MAX_FRAME;
    max_frame = RB_MIN(max_frame, WIRE_MAX_FRAME_LIMIT);
    double dl = wire_conn__deadline(timeout_ms);
    /* The header alone first: the limit is checked before any payload is
     * read, and nothing past this frame is ever taken from the socket. */
    uint8_t head[WIRE_HEADER_BYTES];
    while (*got < WIRE_HEADER_BYTES) {
        int why = 0;
        long r = wire_peer__read_some(fd, head + *got, WIRE_HEADER_BYTES - *got, dl, &why);
        if (r <= 0)
            return wire_peer__read_fail(fd, r, why, *got, WIRE_HEADER_BYTES, timeout_ms, err);
        *got += (size_t)r;
    }
    uint32_t len = (uint32_t)head[0] << 24 | (uint32_t)head[1] << 16 | (uint32_t)head[2] << 8 | head[3];
    if (len > max_frame) {
        char who[INET6_ADDRSTRLEN + 16];
        wire_peer__name(fd, who, sizeof who);
        return rb_err_set(err, RB_ELIMIT, "%s: frame announces %u bytes, over the %u-byte limit", who, len, max_frame);
    }
    uint8_t *payload = NULL;
    int rc = wire_peer__payload(fd, len, dl, timeout_ms, &payload, got, err);
    if (rc != 0)
        return rc;
    rb_err_t e;
    rc = wire_decode(payload ? payload : head, len, 1, dims, m, &e);
    free(payload);
    if (rc != 0) {
        char who[INET6_ADDRSTRLEN + 16];
        wire_peer__name(fd, who, sizeof who);
        return rb_err_set(err, rc, "%s: %s", who, e.msg);
    }
    return 0;
}

/* ---- the seal of a partial sum ------------------------------------------------------ */

static void wire_peer__be32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)(v >> 24);
    p[1] = (uint8_t)(v >> 16);
    p[2] = (uint8_t)(v >> 8);
    p[3] = (uint8_t)v;
}

/* The nonce and the additional data of p's seal (wire_peer.h). */
static void wire_peer__seal_inputs(const wire_partial_t *p, uint8_t nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES],
                                   uint8_t ad[WIRE_PEER__AD_BYTES])
{
    memset(nonce, 0, crypto_aead_chacha20poly1305_IETF_NPUBBYTES);
    wire_peer__be32(nonce, (uint32_t)p->share);
    wire_peer__be32(ad, (uint32_t)(p->job_id >> 32));
    wire_peer__be32(ad + 4, (uint32_t)p->job_id);
    wire_peer__be32(ad + 8, (uint32_t)p->iteration);
    wire_peer__be32(ad + 12, (uint32_t)p->share);
    wire_peer__be32(ad + 16, (uint32_t)p->parent_share);
}

/* An all-zero key was never drawn: what it seals anyone could open. */
static int wire_peer__key_ok(const uint8_t key[WIRE_TREE_KEY_BYTES], rb_err_t *err)
{
    if (sodium_init() < 0)
        return rb_err_set(err, RB_EIO, "libsodium cannot initialise");
    if (sodium_is_zero(key, WIRE_TREE_KEY_BYTES))
        return rb_err_set(err, RB_EINVAL, "the tree key is all zero (a key never drawn)");
    return 0;
}

int wire_partial_seal(const uint8_t key[WIRE_TREE_KEY_BYTES], const wire_result_t *res, int share, int parent_share,
                      const wire_dims_t *dims, uint32_t max_frame, wire_msg_t *out, rb_err_t *err)
{
    memset(out, 0, sizeof *out);
    int rc = wire_peer__key_ok(key, err);
    if (rc != 0)
        return rc;
    wire_msg_t inner = {.type = WIRE_RESULT, .result = *res}; /* borrows res's arrays */
    wire_buf_t b = {0};
    if ((rc = wire_frame_encode(&inner, dims, max_frame, &b, err)) != 0) {
        wire_buf_free(&b);
        return rc;
    }
    /* The Partial's own fields, checked before anything is sealed. */
    wire_msg_t m = {.type = WIRE_PARTIAL};
    m.partial = (wire_partial_t){.job_id = res->job_id, .iteration = res->iteration, .share = share,
                                 .parent_share = parent_share, .sealed = b.data,
                                 .nsealed = b.len + crypto_aead_chacha20poly1305_IETF_ABYTES};
    if ((rc = wire_check(&m, NULL, err)) != 0) {
        wire_buf_free(&b);
        return rc;
    }
    uint8_t nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES], ad[WIRE_PEER__AD_BYTES];
    wire_peer__seal_inputs(&m.partial, nonce, ad);
    m.partial.sealed = rb_malloc(m.partial.nsealed);
    unsigned long long clen = 0;
    crypto_aead_chacha20poly1305_ietf_encrypt(m.partial.sealed, &clen, b.data, b.len, ad, sizeof ad, NULL, nonce, key);
    assert(clen == m.partial.nsealed); /* the frame, then exactly one tag */
    (void)clen;
    wire_buf_free(&b);
    *out = m;
    return 0;
}

int wire_partial_open(const uint8_t key[WIRE_TREE_KEY_BYTES], const wire_partial_t *p, const wire_dims_t *dims,
                      uint32_t max_frame, wire_msg_t *out, rb_err_t *err)
{
    memset(out, 0, sizeof *out);
    wire_msg_t pm = {.type = WIRE_PARTIAL, .partial = *p};
    rb_err_t e;
    int rc = wire_check(&pm, NULL, &e);
    if (rc != 0)
        return rb_err_set(err, rc, "%s", e.msg);
    if ((rc = wire_peer__key_ok(key, &e)) != 0)
        return rb_err_set(err, rc, "Partial from share %d: %s", p->share, e.msg);
    if (max_frame == 0)
        max_frame = WIRE_DEFAULT_MAX_FRAME;
    size_t plen = p->nsealed - crypto_aead_chacha20poly1305_IETF_ABYTES;
    if (plen < WIRE_HEADER_BYTES || plen - WIRE_HEADER_BYTES > max_frame)
        return rb_err_set(err, plen < WIRE_HEADER_BYTES ? RB_EPARSE : RB_ELIMIT,
                          "Partial from share %d: a sum of %zu frame bytes, want %d..%u", p->share, plen,
                          WIRE_HEADER_BYTES, max_frame + WIRE_HEADER_BYTES);
    uint8_t nonce[crypto_aead_chacha20poly1305_IETF_NPUBBYTES], ad[WIRE_PEER__AD_BYTES];
    wire_peer__seal_inputs(p, nonce, ad);
    uint8_t *plain = rb_malloc(plen);
    unsigned long long mlen = 0;
    if (crypto_aead_chacha20poly1305_ietf_decrypt(plain, &mlen, NULL, p->sealed, p->nsealed, ad, sizeof ad, nonce,
                                                  key) != 0) {
        free(plain);
        return rb_err_set(err, RB_EINVAL, "Partial from share %d: the seal does not open (wrong key or altered)",
                          p->share);
    }
    uint32_t len = (uint32_t)plain[0] << 24 | (uint32_t)plain[1] << 16 | (uint32_t)plain[2] << 8 | plain[3];
    if (mlen != plen || len != plen - WIRE_HEADER_BYTES) {
        free(plain);
        return rb_err_set(err, RB_EPARSE, "Partial from share %d: the sealed bytes are not one frame (header %u, %zu bytes)",
                          p->share, len, plen - WIRE_HEADER_BYTES);
    }
    rc = wire_decode(plain + WIRE_HEADER_BYTES, len, 1, dims, out, &e);
    free(plain);
    if (rc != 0)
        return rb_err_set(err, rc, "Partial from share %d: %s", p->share, e.msg);
    /* Sealed by a holder of the key, yet not the sum this Partial claims
     * to carry: a sender's mistake or its lie, refused either way. */
    if (out->type != WIRE_RESULT) {
        rc = rb_err_set(err, RB_EINVAL, "Partial from share %d: holds a %s, not an IterationResult", p->share,
                        wire_type_name(out->type));
        wire_msg_clear(out);
        return rc;
    }
    if (out->result.job_id != p->job_id || out->result.iteration != p->iteration) {
        rc = rb_err_set(err, RB_EINVAL,
                        "Partial from share %d: holds the sum of job %llu iteration %d, the Partial says job %llu "
                        "iteration %d",
                        p->share, (unsigned long long)out->result.job_id, out->result.iteration,
                        (unsigned long long)p->job_id, p->iteration);
        wire_msg_clear(out);
        return rc;
    }
    return 0;
}
