/*
 * relay.h - a man in the middle for tests: a TCP relay on 127.0.0.1 that
 * forwards every connection to an upstream port byte for byte, follows the
 * frames (4-byte length headers) in both directions, and on request flips
 * one bit inside one frame's payload or injects bytes after a frame, as an
 * attacker on the path could. One thread, poll(), up to RELAY_MAX_PAIRS
 * connections at once (a worker that reconnects while its old connection
 * drains).
 *
 * Usage:
 *
 *     relay_t r = {0};
 *     r.fault[0] = (relay_fault_t){.conn = 1, .dir = RELAY_UP, .frame = 20, .flip = 1};
 *     relay_start(&r, server_port);
 *     ... connect peers to 127.0.0.1:r.port ...
 *     relay_stop(&r);                // r.fault[i].done says whether it happened
 */
#ifndef RB_TESTS_RELAY_H
#define RB_TESTS_RELAY_H

#include <arpa/inet.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <unistd.h>

#define RELAY_MAX_PAIRS 8
#define RELAY_MAX_FAULTS 4
#define RELAY_RECORD (64u << 10) /* a frame's bytes kept for a replay */

enum { RELAY_UP = 0, RELAY_DOWN = 1 }; /* UP: peer -> upstream server */

typedef struct relay_fault {
    int conn;              /* the connection it applies to, 1-based in accept order */
    int dir;               /* RELAY_UP or RELAY_DOWN */
    int frame;             /* the frame, 1-based in that direction */
    int flip;              /* 1: flip bit 3 of the frame's 6th payload byte (or its last) */
    int replay;            /* 1: after the frame, send a copy of it again */
    const uint8_t *inject; /* not NULL: after the frame, send these bytes */
    size_t inject_len;
    volatile int done;
} relay_fault_t;

typedef struct relay_dir {
    uint8_t head[4];
    int nhead;
    uint32_t need, got; /* the current frame's payload length and bytes seen */
    int frames;         /* frames completed */
    uint8_t *rec;       /* the current frame's bytes, up to RELAY_RECORD */
    size_t nrec;
} relay_dir_t;

typedef struct relay_pair {
    int fd[2]; /* [RELAY_UP]: the peer's side (read, forwarded up); [RELAY_DOWN]: the server's */
    int conn;
    relay_dir_t d[2];
} relay_pair_t;

typedef struct relay {
    int lfd, port, upstream;
    pthread_t th;
    volatile int stop;
    int conns;
    relay_fault_t fault[RELAY_MAX_FAULTS];
    relay_pair_t pair[RELAY_MAX_PAIRS];
    int npairs;
} relay_t;

static inline int relay__write(int fd, const uint8_t *b, size_t n)
{
    while (n > 0) {
        ssize_t w = send(fd, b, n, MSG_NOSIGNAL);
        if (w < 0 && errno == EINTR)
            continue;
        if (w < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) {
            struct pollfd p = {.fd = fd, .events = POLLOUT};
            poll(&p, 1, 1000);
            continue;
        }
        if (w <= 0)
            return -1;
        b += w, n -= (size_t)w;
    }
    return 0;
}

static inline int relay__connect(int port)
{
    int fd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    if (fd >= 0 && connect(fd, (struct sockaddr *)&a, sizeof a) != 0) {
        close(fd);
        fd = -1;
    }
    return fd;
}

/* Forward buf[0..n) read from side dir of pair p, applying the faults at
 * their byte. Returns -1 when the other side is gone. */
static inline int relay__forward(relay_t *r, relay_pair_t *p, int dir, uint8_t *buf, size_t n)
{
    relay_dir_t *d = &p->d[dir];
    int out = p->fd[1 - dir];
    size_t start = 0;
    for (size_t i = 0; i < n; i++) {
        if (d->nrec < RELAY_RECORD)
            d->rec[d->nrec++] = buf[i];
        if (d->nhead < 4) {
            d->head[d->nhead++] = buf[i];
            if (d->nhead == 4) {
                d->need = (uint32_t)d->head[0] << 24 | (uint32_t)d->head[1] << 16 | (uint32_t)d->head[2] << 8 |
                          d->head[3];
                d->got = 0;
            }
        } else {
            uint32_t at = d->got++;
            for (int f = 0; f < RELAY_MAX_FAULTS; f++) {
                relay_fault_t *x = &r->fault[f];
                if (x->flip && !x->done && x->conn == p->conn && x->dir == dir && x->frame == d->frames + 1 &&
                    at == (d->need > 5 ? 5u : d->need - 1)) {
                    buf[i] ^= 0x08;
                    x->done = 1;
                }
            }
        }
        if (d->nhead == 4 && d->got == d->need) { /* a frame ends at byte i */
            d->frames++;
            d->nhead = 0;
            for (int f = 0; f < RELAY_MAX_FAULTS; f++) {
                relay_fault_t *x = &r->fault[f];
                if ((x->replay || x->inject) && !x->done && x->conn == p->conn && x->dir == dir &&
                    x->frame == d->frames) {
                    if (relay__write(out, buf + start, i + 1 - start) != 0)
                        return -1;
                    start = i + 1;
                    if (x->replay && relay__write(out, d->rec, d->nrec) != 0)
                        return -1;
                    if (x->inject && relay__write(out, x->inject, x->inject_len) != 0)
                        return -1;
                    x->done = 1;
                }
            }
            d->nrec = 0;
        }
    }
    return relay__write(out, buf + start, n - start);
}

static inline void relay__drop(relay_t *r, int k)
{
    relay_pair_t *p = &r->pair[k];
    close(p->fd[0]);
    close(p->fd[1]);
    free(p->d[0].rec);
    free(p->d[1].rec);
    r->pair[k] = r->pair[--r->npairs];
}

static inline void *relay__main(void *ud)
{
    relay_t *r = ud;
    uint8_t *buf = malloc(65536);
    while (!r->stop) {
        struct pollfd pf[1 + 2 * RELAY_MAX_PAIRS];
        int n = 0;
        pf[n++] = (struct pollfd){.fd = r->lfd, .events = POLLIN};
        for (int k = 0; k < r->npairs; k++) {
            pf[n++] = (struct pollfd){.fd = r->pair[k].fd[0], .events = POLLIN};
            pf[n++] = (struct pollfd){.fd = r->pair[k].fd[1], .events = POLLIN};
        }
        if (poll(pf, (nfds_t)n, 50) <= 0)
            continue;
        /* the pairs first (their slots are pf[1..]); a dropped pair ends
         * this round, as it moves another pair into its slot */
        int dropped = 0;
        for (int k = 0; k < r->npairs && !dropped; k++)
            for (int dir = 0; dir < 2 && !dropped; dir++) {
                if (!(pf[1 + 2 * k + dir].revents & (POLLIN | POLLHUP | POLLERR)))
                    continue;
                ssize_t got = recv(r->pair[k].fd[dir], buf, 65536, 0);
                if (got < 0 && (errno == EINTR || errno == EAGAIN))
                    continue;
                if (got <= 0 || relay__forward(r, &r->pair[k], dir, buf, (size_t)got) != 0) {
                    relay__drop(r, k);
                    dropped = 1;
                }
            }
        if (!dropped && (pf[0].revents & POLLIN)) {
            int c = accept(r->lfd, NULL, NULL);
            if (c < 0)
                continue;
            int u = relay__connect(r->upstream);
            if (u < 0 || r->npairs == RELAY_MAX_PAIRS) {
                close(c);
                if (u >= 0)
                    close(u);
                continue;
            }
            relay_pair_t *p = &r->pair[r->npairs++];
            memset(p, 0, sizeof *p);
            p->fd[RELAY_UP] = c;
            p->fd[RELAY_DOWN] = u;
            p->conn = ++r->conns;
            p->d[0].rec = malloc(RELAY_RECORD);
            p->d[1].rec = malloc(RELAY_RECORD);
        }
    }
    while (r->npairs > 0)
        relay__drop(r, 0);
    free(buf);
    return NULL;
}

/* Listen on an ephemeral loopback port (r->port) and relay to upstream,
 * with the faults already in r->fault (the rest of *r is reset). 0 or -1. */
static inline int relay_start(relay_t *r, int upstream)
{
    relay_fault_t keep[RELAY_MAX_FAULTS];
    memcpy(keep, r->fault, sizeof keep);
    memset(r, 0, sizeof *r);
    memcpy(r->fault, keep, sizeof keep);
    r->upstream = upstream;
    r->lfd = socket(AF_INET, SOCK_STREAM | SOCK_CLOEXEC, 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_addr.s_addr = htonl(INADDR_LOOPBACK)};
    socklen_t al = sizeof a;
    if (r->lfd < 0 || bind(r->lfd, (struct sockaddr *)&a, sizeof a) || listen(r->lfd, 16) ||
        getsockname(r->lfd, (struct sockaddr *)&a, &al))
        return -1;
    r->port = ntohs(a.sin_port);
    return pthread_create(&r->th, NULL, relay__main, r) == 0 ? 0 : -1;
}

static inline void relay_stop(relay_t *r)
{
    r->stop = 1;
    pthread_join(r->th, NULL);
    close(r->lfd);
}

#endif
