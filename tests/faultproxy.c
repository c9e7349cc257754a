/*
 * faultproxy.c - radbake-faultproxy: a TCP proxy for the multi-host tests
 * (tests/test-netns.c) that puts a bad network between a worker and its
 * coordinator, since the test machines' kernel has no netem qdisc. It
 * listens on one address and forwards every accepted connection to a
 * target, and on the way it can
 *
 *   --delay-ms N      hold each chunk read N ms before it is written on
 *                     (each direction; every chunk carries its own due time,
 *                     so the delay adds latency without serializing
 *                     throughput),
 *   --rate B          write at most B bytes/s per direction per connection
 *                     (a token bucket with a 20 ms burst),
 *   --reset-prob P    reset connections at random, P times per second per
 *                     connection on average (a lifetime drawn at accept from
 *                     an exponential distribution, the generator seeded by
 *                     --seed, so a run's lifetimes are the same each time),
 *   --hold-after S --hold-for D   partition: S seconds after start, stop
 *                     reading, writing and accepting for D seconds with
 *                     every socket kept open, then release what was
 *                     buffered. SIGUSR1 holds too (for D seconds if
 *                     --hold-for is given, else until SIGUSR2), SIGUSR2
 *                     releases.
 *
 * It only moves bytes: with a token every frame is sealed, so a proxy that
 * edited one would only test the seal (tests/relay.h does that). One
 * thread, poll(); what it buffers is bounded per direction (FP_DIR_CAP) and
 * a direction whose buffer is full is not read, so a slow side pushes back
 * on the fast one through TCP as a slow link would. SIGTERM or SIGINT end
 * it cleanly with a summary line.
 */
#include <arpa/inet.h>
#include <errno.h>
#include <fcntl.h>
#include <math.h>
#include <netdb.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <signal.h>
#include <stdarg.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#define FP_CHUNK 16384          /* one read */
#define FP_DIR_CAP (1u << 20)   /* bytes queued per direction, at most */
#define FP_QCHUNKS 512          /* chunks queued per direction, at most */
#define FP_MAX_CONNS 64
#define FP_BURST_S 0.02         /* the token bucket's depth, in seconds of --rate */

typedef struct fp_opts {
    const char *listen, *target;
    int delay_ms;
    double rate;       /* bytes/s per direction, 0: no cap */
    double reset_prob; /* resets per second per connection, 0: none */
    uint64_t seed;
    double hold_after, hold_for; /* seconds; hold_after < 0: no timed hold */
    int quiet;
} fp_opts_t;

typedef struct fp_chunk {
    int64_t due_us;
    uint32_t len, off;
    uint8_t data[];
} fp_chunk_t;

/* One direction of a connection: read from fd[from], written to fd[to]. */
typedef struct fp_dir {
    fp_chunk_t *q[FP_QCHUNKS];
    int head, n;
    size_t queued;
    double tokens;
    int64_t tok_us;
    int eof;  /* the reading side sent FIN: pass it on once the queue drains */
    int shut; /* passed on */
    uint64_t bytes;
} fp_dir_t;

typedef struct fp_conn {
    int fd[2]; /* [0] the accepted peer, [1] the target */
    int id;
    int connecting; /* the target's connect() is under way */
    int64_t born_us, reset_us; /* reset_us 0: never */
    fp_dir_t d[2];             /* [0] peer -> target, [1] target -> peer */
} fp_conn_t;

typedef struct fp {
    fp_opts_t o;
    struct sockaddr_storage target;
    socklen_t target_len;
    int lfd;
    fp_conn_t *conns[FP_MAX_CONNS];
    int nconns, next_id;
    uint64_t rng;
    int held;           /* traffic held now */
    int64_t hold_end_us; /* 0: until SIGUSR2 */
    int64_t start_us, held_since_us;
    int timed_hold_done;
    /* totals for the summary */
    int accepted, resets, holds;
    uint64_t up, down;
} fp_t;

static volatile sig_atomic_t fp_sig_stop, fp_sig_hold, fp_sig_release;

static void fp_on_signal(int sig)
{
    if (sig == SIGUSR1)
        fp_sig_hold = 1;
    else if (sig == SIGUSR2)
        fp_sig_release = 1;
    else
        fp_sig_stop = 1;
}

static int64_t fp_now_us(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return (int64_t)ts.tv_sec * 1000000 + ts.tv_nsec / 1000;
}

static void fp_log(const fp_t *p, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void fp_log(const fp_t *p, const char *fmt, ...)
{
    if (p->o.quiet)
        return;
    char line[512];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    fprintf(stderr, "radbake-faultproxy: %.3f s: %s\n", (double)(fp_now_us() - p->start_us) * 1e-6, line);
}

/* splitmix64: a small seeded generator, so a run's reset times repeat. */
static double fp_uniform(fp_t *p)
{
    uint64_t z = (p->rng += 0x9e3779b97f4a7c15ull);
    z = (z ^ (z >> 30)) * 0xbf58476d1ce4e5b9ull;
    z = (z ^ (z >> 27)) * 0x94d049bb133111ebull;
    z ^= z >> 31;
    return (double)(z >> 11) * (1.0 / 9007199254740992.0);
}

/* HOST:PORT into a socket address. 0 or -1. */
static int fp_resolve(const char *hp, struct sockaddr_storage *ss, socklen_t *len)
{
    char host[256];
    const char *colon = strrchr(hp, ':');
    if (!colon || colon == hp || (size_t)(colon - hp) >= sizeof host)
        return -1;
    memcpy(host, hp, (size_t)(colon - hp));
    host[colon - hp] = 0;
    struct addrinfo hints = {.ai_family = AF_UNSPEC, .ai_socktype = SOCK_STREAM}, *ai = NULL;
    if (getaddrinfo(host, colon + 1, &hints, &ai) != 0 || !ai)
        return -1;
    memcpy(ss, ai->ai_addr, ai->ai_addrlen);
    *len = ai->ai_addrlen;
    freeaddrinfo(ai);
    return 0;
}

static void fp_dir_free(fp_dir_t *d)
{
    while (d->n > 0) {
        free(d->q[d->head]);
        d->head = (d->head + 1) % FP_QCHUNKS;
        d->n--;
    }
}

/* Close c; abort: with an RST on both sides (SO_LINGER 0), as a path that
 * breaks does, instead of an orderly FIN. */
static void fp_close(fp_t *p, int k, int abort_it)
{
    fp_conn_t *c = p->conns[k];
    for (int s = 0; s < 2; s++) {
        if (c->fd[s] < 0)
            continue;
        if (abort_it) {
            struct linger l = {1, 0};
            setsockopt(c->fd[s], SOL_SOCKET, SO_LINGER, &l, sizeof l);
        }
        close(c->fd[s]);
    }
    fp_dir_free(&c->d[0]);
    fp_dir_free(&c->d[1]);
    p->up += c->d[0].bytes;
    p->down += c->d[1].bytes;
    free(c);
    p->conns[k] = p->conns[--p->nconns];
}

static void fp_accept(fp_t *p)
{
    int fd = accept(p->lfd, NULL, NULL);
    if (fd < 0)
        return;
    fcntl(fd, F_SETFL, fcntl(fd, F_GETFL) | O_NONBLOCK);
    fcntl(fd, F_SETFD, FD_CLOEXEC);
    if (p->nconns == FP_MAX_CONNS) {
        fp_log(p, "%d connections open: one more refused", FP_MAX_CONNS);
        close(fd);
        return;
    }
    int up = socket(p->target.ss_family, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    if (up < 0) {
        close(fd);
        return;
    }
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    setsockopt(up, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    int rc = connect(up, (struct sockaddr *)&p->target, p->target_len);
    if (rc != 0 && errno != EINPROGRESS) {
        fp_log(p, "cannot connect to %s: %s", p->o.target, strerror(errno));
        close(up);
        close(fd);
        return;
    }
    fp_conn_t *c = calloc(1, sizeof *c);
    if (!c) {
        close(up);
        close(fd);
        return;
    }
    c->fd[0] = fd;
    c->fd[1] = up;
    c->id = ++p->next_id;
    c->connecting = rc != 0;
    c->born_us = fp_now_us();
    for (int s = 0; s < 2; s++) {
        c->d[s].tokens = p->o.rate * FP_BURST_S;
        c->d[s].tok_us = c->born_us;
    }
    if (p->o.reset_prob > 0) {
        double life = -log(1.0 - fp_uniform(p)) / p->o.reset_prob;
        c->reset_us = c->born_us + (int64_t)(life * 1e6) + 1;
    }
    p->conns[p->nconns++] = c;
    p->accepted++;
    if (c->reset_us)
        fp_log(p, "conn %d: accepted, to be reset after %.3f s", c->id, (double)(c->reset_us - c->born_us) * 1e-6);
    else
        fp_log(p, "conn %d: accepted", c->id);
}

static int fp_dir_room(const fp_dir_t *d)
{
    return d->n < FP_QCHUNKS && d->queued + FP_CHUNK <= FP_DIR_CAP;
}

/* Read once from the side of direction s. -1: the connection failed. */
static int fp_read(fp_t *p, fp_conn_t *c, int s)
{
    fp_dir_t *d = &c->d[s];
    fp_chunk_t *ch = malloc(sizeof *ch + FP_CHUNK);
    if (!ch)
        return -1;
    ssize_t got = recv(c->fd[s], ch->data, FP_CHUNK, 0);
    if (got < 0 && (errno == EAGAIN || errno == EINTR)) {
        free(ch);
        return 0;
    }
    if (got <= 0) {
        free(ch);
        if (got < 0)
            return -1;
        d->eof = 1;
        return 0;
    }
    ch->len = (uint32_t)got;
    ch->off = 0;
    ch->due_us = fp_now_us() + (int64_t)p->o.delay_ms * 1000;
    if ((size_t)got < FP_CHUNK / 2) { /* small chunks (heartbeats) should not hold 16 KiB each */
        fp_chunk_t *shrunk = realloc(ch, sizeof *ch + (size_t)got);
        if (shrunk)
            ch = shrunk;
    }
    d->q[(d->head + d->n) % FP_QCHUNKS] = ch;
    d->n++;
    d->queued += (size_t)got;
    return 0;
}

static void fp_refill(const fp_t *p, fp_dir_t *d, int64_t now)
{
    if (p->o.rate <= 0)
        return;
    double cap = fmax(p->o.rate * FP_BURST_S, 1.0);
    d->tokens = fmin(cap, d->tokens + p->o.rate * (double)(now - d->tok_us) * 1e-6);
    d->tok_us = now;
}

/* Write what is due of direction s. -1: the connection failed. */
static int fp_write(fp_t *p, fp_conn_t *c, int s, int64_t now)
{
    fp_dir_t *d = &c->d[s];
    int to = c->fd[1 - s];
    fp_refill(p, d, now);
    while (d->n > 0) {
        fp_chunk_t *ch = d->q[d->head];
        if (ch->due_us > now)
            break;
        size_t want = ch->len - ch->off;
        if (p->o.rate > 0) {
            if (d->tokens < 1.0)
                break;
            if ((double)want > d->tokens)
                want = (size_t)d->tokens;
        }
        ssize_t w = send(to, ch->data + ch->off, want, MSG_NOSIGNAL);
        if (w < 0 && (errno == EAGAIN || errno == EINTR))
            break;
        if (w < 0)
            return -1;
        ch->off += (uint32_t)w;
        d->queued -= (size_t)w;
        d->bytes += (uint64_t)w;
        if (p->o.rate > 0)
            d->tokens -= (double)w;
        if (ch->off == ch->len) {
            free(ch);
            d->head = (d->head + 1) % FP_QCHUNKS;
            d->n--;
        }
    }
    if (d->eof && d->n == 0 && !d->shut) {
        shutdown(to, SHUT_WR);
        d->shut = 1;
    }
    return 0;
}

/* Microseconds until direction d has something to write (INT64_MAX: never). */
static int64_t fp_dir_wait(const fp_t *p, const fp_dir_t *d, int64_t now)
{
    if (d->n == 0)
        return INT64_MAX;
    const fp_chunk_t *ch = d->q[d->head];
    int64_t wait = ch->due_us > now ? ch->due_us - now : 0;
    if (p->o.rate > 0 && d->tokens < 1.0) {
        int64_t tw = (int64_t)((1.0 - d->tokens) / p->o.rate * 1e6) + 1;
        if (tw > wait)
            wait = tw;
    }
    return wait;
}

static void fp_hold(fp_t *p, int64_t now, double seconds)
{
    if (!p->held) {
        p->held = 1;
        p->holds++;
        p->held_since_us = now;
        size_t q = 0;
        for (int k = 0; k < p->nconns; k++)
            q += p->conns[k]->d[0].queued + p->conns[k]->d[1].queued;
        fp_log(p, "hold: traffic held on %d connections (%zu bytes queued)", p->nconns, q);
    }
    p->hold_end_us = seconds > 0 ? now + (int64_t)(seconds * 1e6) : 0;
}

static void fp_release(fp_t *p, int64_t now)
{
    if (!p->held)
        return;
    p->held = 0;
    size_t q = 0;
    for (int k = 0; k < p->nconns; k++) {
        fp_conn_t *c = p->conns[k];
        q += c->d[0].queued + c->d[1].queued;
        /* the bucket did not fill while nothing moved: a release is not a burst */
        c->d[0].tok_us = c->d[1].tok_us = now;
        /* nor does a held connection age towards its reset */
        if (c->reset_us)
            c->reset_us += now - p->held_since_us;
    }
    fp_log(p, "hold: released after %.3f s (%zu bytes buffered, %d connections)",
           (double)(now - p->held_since_us) * 1e-6, q, p->nconns);
}

/* One pass over the signals and the clock: holds, releases, resets. */
static void fp_tick(fp_t *p, int64_t now)
{
    if (fp_sig_hold) {
        fp_sig_hold = 0;
        fp_hold(p, now, p->o.hold_for);
    }
    if (fp_sig_release) {
        fp_sig_release = 0;
        fp_release(p, now);
    }
    if (!p->timed_hold_done && p->o.hold_after >= 0 && now >= p->start_us + (int64_t)(p->o.hold_after * 1e6)) {
        p->timed_hold_done = 1;
        fp_hold(p, now, p->o.hold_for);
    }
    if (p->held && p->hold_end_us && now >= p->hold_end_us)
        fp_release(p, now);
    if (p->held)
        return;
    for (int k = 0; k < p->nconns;) {
        fp_conn_t *c = p->conns[k];
        if (c->reset_us && now >= c->reset_us) {
            fp_log(p, "conn %d: reset after %.3f s (up %llu bytes, down %llu bytes)", c->id,
                   (double)(now - c->born_us) * 1e-6, (unsigned long long)c->d[0].bytes,
                   (unsigned long long)c->d[1].bytes);
            p->resets++;
            fp_close(p, k, 1);
            continue;
        }
        k++;
    }
}

static int fp_serve(fp_t *p)
{
    struct pollfd pf[1 + 2 * FP_MAX_CONNS];
    while (!fp_sig_stop) {
        int64_t now = fp_now_us();
        fp_tick(p, now);
        /* write first: what is due goes out before the next poll */
        if (!p->held)
            for (int k = 0; k < p->nconns;) {
                fp_conn_t *c = p->conns[k];
                if (!c->connecting && (fp_write(p, c, 0, now) != 0 || fp_write(p, c, 1, now) != 0)) {
                    fp_log(p, "conn %d: write failed: %s", c->id, strerror(errno));
                    fp_close(p, k, 1);
                    continue;
                }
                if (c->d[0].shut && c->d[1].shut) {
                    fp_log(p, "conn %d: closed (up %llu bytes, down %llu bytes)", c->id,
                           (unsigned long long)c->d[0].bytes, (unsigned long long)c->d[1].bytes);
                    fp_close(p, k, 0);
                    continue;
                }
                k++;
            }
        int64_t wait = 100000; /* wake at least every 0.1 s for the clock's events */
        int n = 0;
        pf[n++] = (struct pollfd){.fd = p->held ? -1 : p->lfd, .events = POLLIN};
        for (int k = 0; k < p->nconns; k++) {
            fp_conn_t *c = p->conns[k];
            for (int s = 0; s < 2; s++) {
                /* a held connection is left out of poll altogether: an RST
                 * arriving meanwhile would otherwise wake it in a loop */
                short ev = 0;
                if (!p->held && !c->connecting) {
                    if (!c->d[s].eof && fp_dir_room(&c->d[s]))
                        ev |= POLLIN;
                    int64_t w = fp_dir_wait(p, &c->d[1 - s], now);
                    if (w == 0)
                        ev |= POLLOUT; /* due but the socket was full */
                    else if (w < wait)
                        wait = w;
                } else if (!p->held && s == 1) {
                    ev = POLLOUT;
                }
                /* while connecting, only the target's side: the peer's
                 * hangup is seen once the connection is made */
                int fd = p->held || (c->connecting && s == 0) ? -1 : c->fd[s];
                pf[n++] = (struct pollfd){.fd = fd, .events = ev};
            }
            if (!p->held && c->reset_us && c->reset_us - now < wait)
                wait = c->reset_us > now ? c->reset_us - now : 0;
        }
        if (p->held && p->hold_end_us && p->hold_end_us - now < wait)
            wait = p->hold_end_us > now ? p->hold_end_us - now : 0;
        if (!p->timed_hold_done && p->o.hold_after >= 0) {
            int64_t at = p->start_us + (int64_t)(p->o.hold_after * 1e6) - now;
            if (at < wait)
                wait = at > 0 ? at : 0;
        }
        int ms = (int)((wait + 999) / 1000);
        int rc = poll(pf, (nfds_t)n, ms);
        if (rc < 0 && errno != EINTR) {
            perror("radbake-faultproxy: poll");
            return 1;
        }
        if (rc <= 0 || p->held)
            continue;
        /* pf[1 + 2k + s] belongs to conns[k] as they were at poll time:
         * walk them backwards, so a close (which moves the last one into
         * its slot) never moves an unvisited connection */
        for (int k = p->nconns - 1; k >= 0; k--) {
            fp_conn_t *c = p->conns[k];
            short r0 = pf[1 + 2 * k].revents, r1 = pf[2 + 2 * k].revents;
            if (c->connecting) {
                if (!(r1 & (POLLOUT | POLLERR | POLLHUP)))
                    continue;
                int err = 0;
                socklen_t el = sizeof err;
                getsockopt(c->fd[1], SOL_SOCKET, SO_ERROR, &err, &el);
                if (err) {
                    fp_log(p, "conn %d: cannot connect to %s: %s", c->id, p->o.target, strerror(err));
                    fp_close(p, k, 1);
                    continue;
                }
                c->connecting = 0;
                continue;
            }
            int failed = -1;
            short rv[2] = {r0, r1};
            for (int s = 0; s < 2 && failed < 0; s++) {
                errno = 0;
                if ((rv[s] & POLLIN) && fp_read(p, c, s) != 0)
                    failed = s;
                else if (!(rv[s] & POLLIN) && (rv[s] & (POLLERR | POLLHUP)))
                    failed = s; /* reset, or gone both ways while we were not reading */
            }
            if (failed >= 0) {
                /* the other side gets an RST too: the path broke for both */
                fp_log(p, "conn %d: the %s side failed (%s; up %llu bytes, down %llu bytes)", c->id,
                       failed == 0 ? "peer's" : "target's", errno ? strerror(errno) : "hung up",
                       (unsigned long long)c->d[0].bytes, (unsigned long long)c->d[1].bytes);
                fp_close(p, k, 1);
            }
        }
        if (pf[0].revents & POLLIN)
            fp_accept(p);
    }
    return 0;
}

static void fp_usage(FILE *f)
{
    fprintf(f, "usage: radbake-faultproxy --listen HOST:PORT --target HOST:PORT [--delay-ms N] [--rate BYTES_PER_S]\n"
               "                          [--reset-prob P] [--seed N] [--hold-after S] [--hold-for S] [--quiet]\n"
               "\n"
               "  a TCP proxy for tests that forwards every connection to the target, and\n"
               "  --delay-ms N      delays each chunk N ms, each direction (default 0)\n"
               "  --rate B          caps each direction of each connection at B bytes/s (default: no cap)\n"
               "  --reset-prob P    resets connections at random, P per second per connection (default 0)\n"
               "  --seed N          seeds those resets' times (default 1)\n"
               "  --hold-after S    S seconds after start, holds all traffic (no reads, writes or accepts;\n"
               "                    sockets kept open) ...\n"
               "  --hold-for S      ... for S seconds, then releases what was buffered\n"
               "  --quiet           no log lines but errors\n"
               "  SIGUSR1 holds (for --hold-for S if given, else until SIGUSR2), SIGUSR2 releases;\n"
               "  SIGTERM and SIGINT stop it with a summary line.\n");
}

static int fp_num(const char *s, double lo, double hi, double *out)
{
    char *end;
    errno = 0;
    double v = strtod(s, &end);
    if (errno || end == s || *end || !(v >= lo && v <= hi))
        return -1;
    *out = v;
    return 0;
}

int main(int argc, char **argv)
{
    fp_t p;
    memset(&p, 0, sizeof p);
    p.o.seed = 1;
    p.o.hold_after = -1;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        double v;
        if (!strcmp(a, "--help")) {
            fp_usage(stdout);
            return 0;
        }
        if (!strcmp(a, "--quiet")) {
            p.o.quiet = 1;
            continue;
        }
        if (i + 1 >= argc) {
            fp_usage(stderr);
            return 2;
        }
        const char *val = argv[++i];
        int bad = 0;
        if (!strcmp(a, "--listen"))
            p.o.listen = val;
        else if (!strcmp(a, "--target"))
            p.o.target = val;
        else if (!strcmp(a, "--delay-ms"))
            bad = fp_num(val, 0, 600000, &v), p.o.delay_ms = (int)v;
        else if (!strcmp(a, "--rate"))
            bad = fp_num(val, 1, 1e12, &v), p.o.rate = v;
        else if (!strcmp(a, "--reset-prob"))
            bad = fp_num(val, 0, 1000, &v), p.o.reset_prob = v;
        else if (!strcmp(a, "--seed"))
            bad = fp_num(val, 0, 1e15, &v), p.o.seed = (uint64_t)v;
        else if (!strcmp(a, "--hold-after"))
            bad = fp_num(val, 0, 1e6, &v), p.o.hold_after = v;
        else if (!strcmp(a, "--hold-for"))
            bad = fp_num(val, 0.001, 1e6, &v), p.o.hold_for = v;
        else
            bad = 1;
        if (bad) {
            fprintf(stderr, "radbake-faultproxy: bad option %s %s\n", a, val);
            fp_usage(stderr);
            return 2;
        }
    }
    if (!p.o.listen || !p.o.target) {
        fp_usage(stderr);
        return 2;
    }
    if (p.o.hold_after >= 0 && p.o.hold_for <= 0) {
        fprintf(stderr, "radbake-faultproxy: --hold-after needs --hold-for\n");
        return 2;
    }
    p.rng = p.o.seed;
    p.start_us = fp_now_us();
    struct sockaddr_storage la;
    socklen_t ll;
    if (fp_resolve(p.o.listen, &la, &ll) != 0 || fp_resolve(p.o.target, &p.target, &p.target_len) != 0) {
        fprintf(stderr, "radbake-faultproxy: cannot resolve %s or %s (HOST:PORT)\n", p.o.listen, p.o.target);
        return 2;
    }
    p.lfd = socket(la.ss_family, SOCK_STREAM | SOCK_NONBLOCK | SOCK_CLOEXEC, 0);
    int one = 1;
    setsockopt(p.lfd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    if (p.lfd < 0 || bind(p.lfd, (struct sockaddr *)&la, ll) != 0 || listen(p.lfd, 16) != 0) {
        fprintf(stderr, "radbake-faultproxy: cannot listen on %s: %s\n", p.o.listen, strerror(errno));
        return 1;
    }
    struct sigaction sa;
    memset(&sa, 0, sizeof sa);
    sa.sa_handler = fp_on_signal;
    sigemptyset(&sa.sa_mask);
    sigaction(SIGTERM, &sa, NULL);
    sigaction(SIGINT, &sa, NULL);
    sigaction(SIGUSR1, &sa, NULL);
    sigaction(SIGUSR2, &sa, NULL);
    signal(SIGPIPE, SIG_IGN);
    fp_log(&p, "listening on %s, to %s (delay %d ms, rate %g B/s, resets %g/s seed %llu, hold %g s after %g s)",
           p.o.listen, p.o.target, p.o.delay_ms, p.o.rate, p.o.reset_prob, (unsigned long long)p.o.seed, p.o.hold_for,
           p.o.hold_after);
    int rc = fp_serve(&p);
    while (p.nconns > 0)
        fp_close(&p, 0, 0);
    close(p.lfd);
    /* always printed, --quiet or not: the tests read it */
    fprintf(stderr,
            "radbake-faultproxy: summary: %d connections, %d resets, %d holds, up %llu bytes, down %llu bytes\n",
            p.accepted, p.resets, p.holds, (unsigned long long)p.up, (unsigned long long)p.down);
    return rc;
}
