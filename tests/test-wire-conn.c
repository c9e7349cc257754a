/*
 * test-wire-conn.c - the blocking client connection (proto/wire_conn.c)
 * against a tiny server in a thread (tests/wirepeer.h): the handshake with
 * and without a token, a wrong token refused with the server's text, a
 * silent server timing out, a refused connection's message, heartbeats
 * skipped, frames split across writes, and the address parser.
 */
#include "test.h"
#include "wire_conn.h"
#include "wirepeer.h"

#include <pthread.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>
#include <fcntl.h>

enum { SRV_ECHO, SRV_SILENT_ACCEPT, SRV_SILENT_AFTER_WELCOME, SRV_SPLIT };

typedef struct srv {
    int lfd, port, mode;
    const wire_token_t *tok;
    int handshake_ok;   /* result of tp_handshake */
    char name[WIRE_MAX_NAME + 1];
    int threads, peer_port;
    int got_status;     /* job_id of the Status received */
    pthread_t th;
} srv_t;

/* Write buf in 1-byte pieces with a small pause, so the client sees a
 * frame (and its header) arrive across many reads. */
static void write_slowly(int fd, const uint8_t *b, size_t n)
{
    for (size_t i = 0; i < n; i++) {
        ASSERT(tp_write(fd, b + i, 1) == 0);
        if (i % 7 == 0)
            usleep(200);
    }
}

static void *srv_main(void *ud)
{
    srv_t *s = ud;
    tp_peer_t p;
    if (tp_accept(s->lfd, 5000, &p) != 0)
        return NULL;
    if (s->mode == SRV_SILENT_ACCEPT) {
        wire_msg_t m;
        rb_err_t err;
        /* read the Hello and say nothing until the client gives up */
        while (tp_recv(&p, 3000, &m, &err) == 0)
            wire_msg_clear(&m);
        tp_close(&p);
        return NULL;
    }
    if (s->mode == SRV_SPLIT) {
        /* The handshake by hand, every frame sent a byte at a time and the
         * last two in one write. */
        wire_msg_t m;
        rb_err_t err;
        ASSERT(tp_recv(&p, 5000, &m, &err) == 0 && m.type == WIRE_HELLO);
        wire_msg_clear(&m);
        wire_msg_t c = {.type = WIRE_CHALLENGE};
        wire_buf_t b = {0};
        ASSERT(wire_frame_encode(&c, NULL, 0, &b, &err) == 0);
        write_slowly(p.fd, b.data, b.len);
        b.len = 0;
        ASSERT(tp_recv(&p, 5000, &m, &err) == 0 && m.type == WIRE_AUTH);
        wire_msg_clear(&m);
        wire_msg_t w = {.type = WIRE_WELCOME};
        w.welcome.session = 9;
        w.welcome.heartbeat_ms = 700;
        w.welcome.max_frame = WIRE_MIN_FRAME * 4;
        ASSERT(wire_frame_encode(&w, NULL, 0, &b, &err) == 0);
        write_slowly(p.fd, b.data, b.len);
        b.len = 0;
        wire_msg_t h = {.type = WIRE_HEARTBEAT, .heartbeat = {.seq = 1}};
        wire_msg_t j = {.type = WIRE_JOB_INFO};
        j.job_info.job_id = 5;
        j.job_info.state = WIRE_JOB_RUNNING;
        snprintf(j.job_info.scene_name, sizeof j.job_info.scene_name, "box.obj");
        snprintf(j.job_info.text, sizeof j.job_info.text, "first");
        ASSERT(wire_frame_encode(&h, NULL, 0, &b, &err) == 0);
        ASSERT(wire_frame_encode(&j, NULL, 0, &b, &err) == 0);
        j.job_info.job_id = 6;
        snprintf(j.job_info.text, sizeof j.job_info.text, "second");
        ASSERT(wire_frame_encode(&j, NULL, 0, &b, &err) == 0);
        /* half of it slowly, the rest (two frames and a bit) in one write */
        size_t half = b.len / 2;
        write_slowly(p.fd, b.data, half);
        ASSERT(tp_write(p.fd, b.data + half, b.len - half) == 0);
        wire_buf_free(&b);
        s->handshake_ok = 1;
        while (tp_recv(&p, 3000, &m, &err) == 0)
            wire_msg_clear(&m);
        tp_close(&p);
        return NULL;
    }
    s->handshake_ok = tp_handshake(&p, s->tok, 1000) == 0;
    snprintf(s->name, sizeof s->name, "%s", p.name);
    s->threads = p.threads;
    s->peer_port = p.peer_port;
    if (s->handshake_ok && s->mode == SRV_ECHO) {
        wire_msg_t m;
        rb_err_t err;
        if (tp_recv(&p, 5000, &m, &err) == 0 && m.type == WIRE_STATUS) {
            s->got_status = (int)m.job_id;
            /* a heartbeat first: the client must skip it */
            wire_msg_t h = {.type = WIRE_HEARTBEAT, .heartbeat = {.seq = 3}};
            ASSERT(tp_send(&p, &h) == 0);
            wire_msg_t j = {.type = WIRE_JOB_INFO};
            j.job_info.job_id = m.job_id;
            j.job_info.state = WIRE_JOB_DONE;
            snprintf(j.job_info.scene_name, sizeof j.job_info.scene_name, "box.obj");
            ASSERT(tp_send(&p, &j) == 0);
        }
        wire_msg_clear(&m);
    }
    if (s->handshake_ok && s->mode == SRV_SILENT_AFTER_WELCOME) {
        wire_msg_t m;
        rb_err_t err;
        while (tp_recv(&p, 3000, &m, &err) == 0)
            wire_msg_clear(&m);
    }
    tp_close(&p);
    return NULL;
}

static void srv_start(srv_t *s, int mode, const wire_token_t *tok)
{
    memset(s, 0, sizeof *s);
    s->mode = mode;
    s->tok = tok;
    s->lfd = tp_listen(&s->port);
    ASSERT(s->lfd >= 0);
    ASSERT(pthread_create(&s->th, NULL, srv_main, s) == 0);
}

static void srv_join(srv_t *s)
{
    pthread_join(s->th, NULL);
    close(s->lfd);
}

static wire_conn_opts_t opts_for(const srv_t *s, char *addr, size_t cap)
{
    snprintf(addr, cap, "127.0.0.1:%d", s->port);
    wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
    o.server = addr;
    o.timeout_ms = 3000;
    return o;
}

static void write_token(const char *path, const char *text)
{
    int fd = open(path, O_WRONLY | O_CREAT | O_TRUNC, 0600);
    ASSERT(fd >= 0);
    ASSERT(write(fd, text, strlen(text)) == (ssize_t)strlen(text));
    close(fd);
}

TEST(wire_conn_handshake_and_request)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    srv_t s;
    srv_start(&s, SRV_ECHO, NULL);
    char addr[64];
    wire_conn_opts_t o = opts_for(&s, addr, sizeof addr);
    o.role = WIRE_ROLE_WORKER;
    o.name = "w-test";
    o.threads = 3;
    o.peer_port = 7744;
    rb_err_t err = {{0}};
    wire_conn_t *c = wire_conn_open(&o, &err);
    if (!c)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(c);
    ASSERT_EQ(wire_conn_welcome(c)->session, 42);
    ASSERT_EQ(wire_conn_welcome(c)->heartbeat_ms, 1000);
    ASSERT(wire_conn_fd(c) >= 0);
    /* a worker's connection may send a heartbeat at any time */
    ASSERT_EQ(wire_conn_heartbeat(c, &err), 0);
    wire_conn_close(c);
    srv_join(&s);
    ASSERT(s.handshake_ok);
    ASSERT(!strcmp(s.name, "w-test"));
    ASSERT_EQ(s.threads, 3);
    ASSERT_EQ(s.peer_port, 7744); /* the worker's reduction-tree listener, in its Hello */

    /* a client: Status -> (Heartbeat skipped) JobInfo */
    srv_start(&s, SRV_ECHO, NULL);
    o = opts_for(&s, addr, sizeof addr);
    o.peer_port = 9; /* not a client's: its Hello says 0 */
    c = wire_conn_open(&o, &err);
    ASSERT(c);
    wire_msg_t m = {.type = WIRE_STATUS, .job_id = 7}, r;
    ASSERT_EQ(wire_conn_send(c, &m, NULL, &err), 0);
    ASSERT_EQ(wire_conn_recv(c, NULL, 5000, &r, &err), 0);
    ASSERT_EQ(r.type, WIRE_JOB_INFO);
    ASSERT_EQ(r.job_info.job_id, 7);
    wire_msg_clear(&r);
    /* then the server closes: RB_ECONN, and it stays so */
    ASSERT_EQ(wire_conn_recv(c, NULL, 5000, &r, &err), RB_ECONN);
    ASSERT(strstr(err.msg, "closed"));
    ASSERT_EQ(wire_conn_recv(c, NULL, 5000, &r, &err), RB_ECONN);
    srv_join(&s);
    ASSERT_EQ(s.got_status, 7);
    /* no hostname given: Hello.name is the host's */
    ASSERT(s.name[0]);
    ASSERT_EQ(s.peer_port, 0);
    wire_conn_close(c);

    /* a listener port no Hello can carry: refused before connecting */
    o.role = WIRE_ROLE_WORKER;
    o.peer_port = 65536;
    ASSERT(wire_conn_open(&o, &err) == NULL);
    ASSERT(err.code == RB_EINVAL && strstr(err.msg, "Hello.peer_port=65536 out of range"));
}

TEST(wire_conn_token)
{
    char good[512], bad[512];
    snprintf(good, sizeof good, "%s/token", test_tmpdir());
    snprintf(bad, sizeof bad, "%s/other", test_tmpdir());
    write_token(good, "0123456789abcdef0123456789abcdef\n");
    write_token(bad, "fedcba9876543210fedcba9876543210\n");
    wire_token_t tok;
    rb_err_t err = {{0}};
    ASSERT_EQ(wire_token_load(good, &tok, NULL, &err), 0);
    unsetenv("RADBAKE_TOKEN_FILE");
    char addr[64];

    /* the right token, through the option */
    srv_t s;
    srv_start(&s, SRV_ECHO, &tok);
    wire_conn_opts_t o = opts_for(&s, addr, sizeof addr);
    o.token_file = good;
    wire_conn_t *c = wire_conn_open(&o, &err);
    if (!c)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(c);
    wire_conn_close(c);
    srv_join(&s);
    ASSERT(s.handshake_ok);

    /* a worker with a reduction-tree listener: its port is in the
     * transcript on both sides, so the sealed session opens */
    srv_start(&s, SRV_ECHO, &tok);
    o = opts_for(&s, addr, sizeof addr);
    o.token_file = good;
    o.role = WIRE_ROLE_WORKER;
    o.peer_port = 40000;
    c = wire_conn_open(&o, &err);
    if (!c)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(c);
    ASSERT_EQ(wire_conn_heartbeat(c, &err), 0);
    wire_conn_close(c);
    srv_join(&s);
    ASSERT(s.handshake_ok && s.peer_port == 40000);

    /* the right token, through $RADBAKE_TOKEN_FILE */
    setenv("RADBAKE_TOKEN_FILE", good, 1);
    srv_start(&s, SRV_ECHO, &tok);
    o = opts_for(&s, addr, sizeof addr);
    c = wire_conn_open(&o, &err);
    ASSERT(c);
    wire_conn_close(c);
    srv_join(&s);
    ASSERT(s.handshake_ok);
    unsetenv("RADBAKE_TOKEN_FILE");

    /* a wrong token: refused, with the server's own text */
    srv_start(&s, SRV_ECHO, &tok);
    o = opts_for(&s, addr, sizeof addr);
    o.token_file = bad;
    o.name = "cli-x";
    c = wire_conn_open(&o, &err);
    ASSERT(!c);
    ASSERT(strstr(err.msg, "bad token for cli-x"));
    srv_join(&s);
    ASSERT(!s.handshake_ok);

    /* no token at all, server requires one */
    srv_start(&s, SRV_ECHO, &tok);
    o = opts_for(&s, addr, sizeof addr);
    c = wire_conn_open(&o, &err);
    ASSERT(!c);
    ASSERT(strstr(err.msg, "requires a token"));
    srv_join(&s);

    /* a missing token file: an error naming it, before connecting */
    o.token_file = "/nonexistent/radbake-token";
    c = wire_conn_open(&o, &err);
    ASSERT(!c);
    ASSERT(strstr(err.msg, "/nonexistent/radbake-token"));
    wire_token_wipe(&tok);
}

TEST(wire_conn_timeouts)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    char addr[64];
    rb_err_t err = {{0}};
    /* a server that accepts and never answers the Hello */
    srv_t s;
    srv_start(&s, SRV_SILENT_ACCEPT, NULL);
    wire_conn_opts_t o = opts_for(&s, addr, sizeof addr);
    o.timeout_ms = 200;
    double t0 = rb_now();
    wire_conn_t *c = wire_conn_open(&o, &err);
    ASSERT(!c);
    ASSERT(rb_now() - t0 < 5.0);
    ASSERT(strstr(err.msg, "no Challenge"));
    srv_join(&s);

    /* a server that says nothing after Welcome: recv times out, and the
     * connection stays usable */
    srv_start(&s, SRV_SILENT_AFTER_WELCOME, NULL);
    o = opts_for(&s, addr, sizeof addr);
    c = wire_conn_open(&o, &err);
    ASSERT(c);
    wire_msg_t r;
    t0 = rb_now();
    ASSERT_EQ(wire_conn_recv(c, NULL, 100, &r, &err), RB_ETIMEOUT);
    ASSERT_EQ(wire_conn_recv(c, NULL, 0, &r, &err), RB_ETIMEOUT);
    ASSERT(rb_now() - t0 < 5.0);
    wire_msg_t m = {.type = WIRE_LIST};
    ASSERT_EQ(wire_conn_send(c, &m, NULL, &err), 0);
    wire_conn_close(c);
    srv_join(&s);
}

TEST(wire_conn_refused)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    int port, lfd = tp_listen(&port);
    ASSERT(lfd >= 0);
    close(lfd); /* nobody listens there now */
    char addr[64];
    snprintf(addr, sizeof addr, "127.0.0.1:%d", port);
    wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_CLIENT);
    o.server = addr;
    rb_err_t err = {{0}};
    ASSERT(!wire_conn_open(&o, &err));
    char want[256];
    snprintf(want, sizeof want,
             "cannot connect to %s: Connection refused (is radbake-server running? set --server or RADBAKE_SERVER)",
             addr);
    ASSERT(!strcmp(err.msg, want));

    o.server = "no-such-host.invalid:7733";
    ASSERT(!wire_conn_open(&o, &err));
    ASSERT(strstr(err.msg, "cannot connect to no-such-host.invalid:7733"));
    o.server = "127.0.0.1:99999";
    ASSERT(!wire_conn_open(&o, &err));
    ASSERT(strstr(err.msg, "99999"));
    /* a name the Hello cannot carry is refused before connecting */
    o.server = addr;
    o.name = "bad\nname";
    ASSERT(!wire_conn_open(&o, &err));
    ASSERT(strstr(err.msg, "Hello.name"));
}

TEST(wire_conn_split_frames)
{
    unsetenv("RADBAKE_TOKEN_FILE");
    srv_t s;
    srv_start(&s, SRV_SPLIT, NULL);
    char addr[64];
    wire_conn_opts_t o = opts_for(&s, addr, sizeof addr);
    rb_err_t err = {{0}};
    wire_conn_t *c = wire_conn_open(&o, &err);
    if (!c)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(c);
    ASSERT_EQ(wire_conn_welcome(c)->session, 9);
    ASSERT_EQ(wire_conn_welcome(c)->max_frame, WIRE_MIN_FRAME * 4);
    wire_msg_t r;
    ASSERT_EQ(wire_conn_recv(c, NULL, 5000, &r, &err), 0);
    ASSERT_EQ(r.type, WIRE_JOB_INFO);
    ASSERT_EQ(r.job_info.job_id, 5);
    ASSERT(!strcmp(r.job_info.text, "first"));
    wire_msg_clear(&r);
    ASSERT_EQ(wire_conn_recv(c, NULL, 5000, &r, &err), 0);
    ASSERT_EQ(r.job_info.job_id, 6);
    ASSERT(!strcmp(r.job_info.text, "second"));
    wire_msg_clear(&r);
    /* the server's max_frame bounds what we send */
    wire_msg_t big = {.type = WIRE_SUBMIT};
    uint8_t *scene = calloc(1, WIRE_MIN_FRAME * 8);
    big.submit.scene = scene;
    big.submit.scene_len = WIRE_MIN_FRAME * 8;
    big.submit.format = WIRE_FORMAT_OBJ;
    snprintf(big.submit.scene_name, sizeof big.submit.scene_name, "a.obj");
    big.submit.params.vis_rays = 4;
    big.submit.params.shooters_per_leaf = RAD_SHOOTERS_AUTO;
    big.submit.params.threshold = 1e-3;
    int rc = wire_conn_send(c, &big, NULL, &err);
    if (rc != RB_ELIMIT)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, RB_ELIMIT);
    free(scene);
    wire_conn_close(c);
    srv_join(&s);
}

TEST(wire_conn_hostport)
{
    static const struct {
        const char *s, *host;
        int port, rc;
    } t[] = {
        {"127.0.0.1:7733", "127.0.0.1", 7733, 0},
        {"10.0.0.5", "10.0.0.5", WIRE_DEFAULT_PORT, 0},
        {"build-01.lan:1", "build-01.lan", 1, 0},
        {"localhost:65535", "localhost", 65535, 0},
        {"[::1]:7000", "::1", 7000, 0},
        {"[fe80::1%eth0]:80", "fe80::1%eth0", 80, 0},
        {"[::1]", "::1", WIRE_DEFAULT_PORT, 0},
        {"", NULL, 0, RB_EINVAL},
        {":7733", NULL, 0, RB_EINVAL},
        {"host:", NULL, 0, RB_EINVAL},
        {"host:0", NULL, 0, RB_EINVAL},
        {"host:65536", NULL, 0, RB_EINVAL},
        {"host:12a", NULL, 0, RB_EINVAL},
        {"host:-1", NULL, 0, RB_EINVAL},
        {"host:99999999999999999999", NULL, 0, RB_EINVAL},
        {"::1", NULL, 0, RB_EINVAL},
        {"::1:7733", NULL, 0, RB_EINVAL},
        {"[::1", NULL, 0, RB_EINVAL},
        {"[::1]x", NULL, 0, RB_EINVAL},
        {"[]:7733", NULL, 0, RB_EINVAL},
        {"[1.2.3.4]:5", NULL, 0, RB_EINVAL},
        {"a b:7733", NULL, 0, RB_EINVAL},
    };
    for (size_t i = 0; i < RB_COUNTOF(t); i++) {
        char host[64] = "unchanged";
        int port = -5;
        rb_err_t err = {{0}};
        int rc = wire_parse_hostport(t[i].s, host, sizeof host, &port, &err);
        if (rc != t[i].rc)
            fprintf(stderr, "%s: rc %d (%s)\n", t[i].s, rc, err.msg);
        ASSERT_EQ(rc, t[i].rc);
        if (rc == 0) {
            ASSERT(!strcmp(host, t[i].host));
            ASSERT_EQ(port, t[i].port);
        } else {
            ASSERT(err.msg[0]);
            ASSERT(!strcmp(host, "unchanged"));
        }
    }
    /* a host longer than the buffer */
    char small[4];
    int port;
    rb_err_t err;
    ASSERT_EQ(wire_parse_hostport("abcdef:1", small, sizeof small, &port, &err), RB_ELIMIT);

    unsetenv("RADBAKE_SERVER");
    ASSERT(!strcmp(wire_server_addr(NULL), WIRE_DEFAULT_SERVER));
    setenv("RADBAKE_SERVER", "10.1.1.1:9", 1);
    ASSERT(!strcmp(wire_server_addr(NULL), "10.1.1.1:9"));
    ASSERT(!strcmp(wire_server_addr("x:1"), "x:1"));
    unsetenv("RADBAKE_SERVER");
}
