/*
 * test-coord.c - the coordinator (server/coord.h) end to end on loopback:
 * a coordinator in a thread on a temporary database and an ephemeral port,
 * clients and workers that are plain sockets speaking wire.h frames (the
 * fake worker here follows docs/protocol.md: Assign -> bake_open_job from the
 * geometry bytes -> Ready; Iterate -> rad_shoot -> IterationResult).
 *
 * Checked: the handshake (loopback without a token, a token required and
 * verified), bad frames (garbage, oversized, wrong version, a worker
 * message from a client, truncated) close that connection with an Error
 * while the server keeps serving others; NOT_FOUND / INVALID keep the
 * connection; a bake with 1 and 2 workers, with a worker dying mid-job,
 * and across a coordinator restart gives patches.csv byte-identical to
 * the in-process reference (bake_open_job + rad_solve + bake_write_dir);
 * cancel; stop with complete outputs; the store's integrity afterwards;
 * checkpoints written off the loop (their commits made slow: the
 * iterations go on meanwhile, and a Stop, a graceful stop or a cancel
 * with one in flight ends with the newest state written).
 */
#include "coord.h"
#include "bake.h"
#include "fixtures.h"
#include "params.h"
#include "store.h"
#include "test.h"
#include "wire.h"
#include "wire_peer.h"
#include "wire_seal.h"
#include "worker.h"

#include <arpa/inet.h>
#include <sqlite3.h>
#include <errno.h>
#include <netinet/in.h>
#include <poll.h>
#include <pthread.h>
#include <signal.h>
#include <stdint.h>
#include <string.h>
#include <sys/socket.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

#define DEADLINE_S 15.0
#define TEST_PATCH_SIZE 0.12
#define TEST_MAX_IT 6

/* ---- files ------------------------------------------------------------------- */

/* ---- a coordinator in a thread --------------------------------------------------- */

typedef struct srv {
    coord_t *c;
    pthread_t th;
    int port;
} srv_t;

static void *srv_main(void *p)
{
    srv_t *s = p;
    ASSERT(coord_run(s->c) == 0);
    return NULL;
}

static void srv_start_opts(srv_t *s, coord_opts_t *o)
{
    rb_err_t err = {{0}};
    o->listen = "127.0.0.1:0";
    if (!o->db || strcmp(o->db, coord_opts_default().db) == 0)
        o->db = fx_tmp_path("coord.db");
    o->quiet = getenv("RB_TEST_VERBOSE") || o->log ? 0 : 1; /* a test that reads the log gets it */
    s->c = coord_new(o, &err);
    if (!s->c)
        fprintf(stderr, "coord_new: %s\n", err.msg);
    ASSERT(s->c);
    s->port = coord_port(s->c);
    ASSERT(s->port > 0);
    ASSERT(pthread_create(&s->th, NULL, srv_main, s) == 0);
}

static void srv_start(srv_t *s)
{
    coord_opts_t o = coord_opts_default();
    srv_start_opts(s, &o);
}

static void srv_stop(srv_t *s)
{
    coord_stop(s->c);
    ASSERT(pthread_join(s->th, NULL) == 0);
    coord_free(s->c);
    s->c = NULL;
}

/* ---- a blocking peer ------------------------------------------------------------- */

typedef struct peer {
    int fd;
    wire_reader_t rd;
    wire_order_t order;
    wire_dims_t dims;
    uint64_t session;
    uint8_t in[65536];   /* received, not yet fed */
    size_t inlen, inoff;
    int sealed, hs_first; /* a token session; the next frame is the Welcome (or a clear refusal) */
    wire_session_t sess;
} peer_t;

static int tcp_connect(int port)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    ASSERT(fd >= 0);
    struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT(connect(fd, (struct sockaddr *)&a, sizeof a) == 0);
    return fd;
}

static int write_all(int fd, const void *p, size_t n)
{
    const uint8_t *b = p;
    while (n > 0) {
        ssize_t k = send(fd, b, n, MSG_NOSIGNAL);
        if (k < 0 && errno == EINTR)
            continue;
        if (k <= 0)
            return -1;
        b += k;
        n -= (size_t)k;
    }
    return 0;
}

static int peer_send(peer_t *p, const wire_msg_t *m)
{
    wire_buf_t b = {0};
    rb_err_t err;
    int rc = wire_frame_encode(m, &p->dims, WIRE_DEFAULT_MAX_FRAME - WIRE_SEAL_BYTES, &b, &err);
    if (rc < 0)
        fprintf(stderr, "encode %s: %s\n", wire_type_name(m->type), err.msg);
    ASSERT(rc == 0);
    if (p->sealed)
        ASSERT(wire_seal_buf(&p->sess.tx, &b, 0, &err) == 0);
    rc = write_all(p->fd, b.data, b.len);
    wire_buf_free(&b);
    return rc;
}

/* The next message other than a Heartbeat within timeout_ms: 0, -1 on a
 * timeout, -2 at EOF (m WIRE_NONE). Decoding and order failures fail the test:
 * the server must send only valid frames, in order. */
static int peer_recv(peer_t *p, wire_msg_t *m, int timeout_ms)
{
    double end = rb_now() + timeout_ms / 1000.0;
    m->type = WIRE_NONE;
    for (;;) {
        while (p->inoff < p->inlen) {
            size_t used;
            rb_err_t err;
            int rc = wire_reader_feed(&p->rd, p->in + p->inoff, p->inlen - p->inoff, &used, &err);
            ASSERT(rc >= 0);
            p->inoff += used;
            if (rc == 1) {
                size_t len;
                const uint8_t *f = wire_reader_frame(&p->rd, &len);
                uint8_t copy[4096];
                int first = p->hs_first && len <= sizeof copy;
                p->hs_first = 0;
                if (first)
                    memcpy(copy, f, len);
                if (p->sealed && wire_reader_open(&p->rd, &p->sess.rx, &err) < 0) {
                    /* the server refuses a proof in clear: it has no key that matches ours */
                    if (first && wire_decode(copy, len, p->rd.frames, NULL, m, &err) == 0 && m->type == WIRE_ERROR)
                        return 0;
                    fprintf(stderr, "open: %s\n", err.msg);
                    ASSERT(0);
                }
                f = wire_reader_frame(&p->rd, &len);
                if (wire_decode(f, len, p->rd.frames, &p->dims, m, &err) < 0) {
                    fprintf(stderr, "decode: %s\n", err.msg);
                    ASSERT(0);
                }
                if (wire_order_recv(&p->order, m, &err) < 0) {
                    fprintf(stderr, "order: %s\n", err.msg);
                    ASSERT(0);
                }
                if (m->type != WIRE_HEARTBEAT)
                    return 0;
                wire_msg_clear(m);
            }
        }
        double left = end - rb_now();
        if (left <= 0)
            return -1;
        struct pollfd pf = {.fd = p->fd, .events = POLLIN};
        if (poll(&pf, 1, (int)(left * 1000) + 1) <= 0)
            continue;
        ssize_t n = recv(p->fd, p->in, sizeof p->in, 0);
        if (n <= 0)
            return -2;
        p->inlen = (size_t)n;
        p->inoff = 0;
    }
}

/* 1 if the peer closed the connection within timeout_ms (messages before
 * the close are skipped; an Error's code goes to *code if not NULL). */
static int peer_closed(peer_t *p, int timeout_ms, int *code)
{
    wire_msg_t m;
    double end = rb_now() + timeout_ms / 1000.0;
    while (rb_now() < end) {
        int rc = peer_recv(p, &m, (int)((end - rb_now()) * 1000) + 1);
        if (rc == -2)
            return 1;
        if (rc < 0)
            return 0;
        if (m.type == WIRE_ERROR && code)
            *code = m.error.code;
        wire_msg_clear(&m);
    }
    return 0;
}

static void peer_free(peer_t *p)
{
    if (p->fd >= 0)
        close(p->fd);
    wire_reader_free(&p->rd);
    p->fd = -1;
}

/* Connect and handshake. tok NULL: no MAC. Returns 0 with the Welcome
 * received, or the Error code the server refused with (> 0), or -1. */
static int peer_open_as(peer_t *p, int port, wire_role_t role, const char *name, const wire_token_t *tok,
                        int peer_port);
static int peer_open(peer_t *p, int port, wire_role_t role, const char *name, const wire_token_t *tok)
{
    return peer_open_as(p, port, role, name, tok, 0);
}

/* The same announcing a reduction-tree listener (Hello.peer_port). */
static int peer_open_as(peer_t *p, int port, wire_role_t role, const char *name, const wire_token_t *tok,
                        int peer_port)
{
    memset(p, 0, sizeof *p);
    p->fd = tcp_connect(port);
    wire_reader_init(&p->rd, 0);
    wire_order_init(&p->order, WIRE_SIDE_PEER, role);
    wire_msg_t m = {.type = WIRE_HELLO};
    m.hello.role = role;
    snprintf(m.hello.name, sizeof m.hello.name, "%s", name);
    snprintf(m.hello.software, sizeof m.hello.software, "test-coord");
    m.hello.threads = role == WIRE_ROLE_WORKER ? 1 : 0;
    m.hello.peer_port = peer_port;
    wire_kx_t kx;
    ASSERT(wire_kx_new(&kx) == 0);
    memcpy(m.hello.kx, kx.pk, WIRE_KX_BYTES);
    ASSERT(peer_send(p, &m) == 0);
    wire_msg_t r;
    if (peer_recv(p, &r, 5000) < 0)
        return -1;
    if (r.type == WIRE_ERROR)
        return (int)r.error.code;
    ASSERT(r.type == WIRE_CHALLENGE);
    ASSERT(r.challenge.token_required == (tok != NULL));
    wire_msg_t a = {.type = WIRE_AUTH};
    if (tok) {
        rb_err_t err;
        ASSERT(wire_session_derive(&p->sess, WIRE_SIDE_PEER, tok, &kx, &m.hello, &r.challenge, &err) == 0);
        a.auth.has_mac = 1;
        memcpy(a.auth.mac, p->sess.proof, WIRE_MAC_BYTES);
    }
    ASSERT(peer_send(p, &a) == 0);
    p->sealed = p->hs_first = tok != NULL; /* the Welcome is sealed */
    if (peer_recv(p, &r, 5000) < 0)
        return -1;
    if (r.type == WIRE_ERROR)
        return (int)r.error.code;
    ASSERT(r.type == WIRE_WELCOME);
    p->session = r.welcome.session;
    return 0;
}

static void client_open(peer_t *p, int port)
{
    ASSERT(peer_open(p, port, WIRE_ROLE_CLIENT, "tester", NULL) == 0);
}

/* Send a request, expect one reply of type want (or an Error, returned). */
static void request(peer_t *p, const wire_msg_t *m, wire_msg_t *r)
{
    ASSERT(peer_send(p, m) == 0);
    ASSERT(peer_recv(p, r, 10000) == 0);
}

static wire_job_info_t status(peer_t *p, uint64_t id)
{
    wire_msg_t m = {.type = WIRE_STATUS, .job_id = id}, r;
    request(p, &m, &r);
    ASSERT(r.type == WIRE_JOB_INFO);
    return r.job_info;
}

static int is_final(wire_job_state_t s)
{
    return s == WIRE_JOB_DONE || s == WIRE_JOB_STOPPED || s == WIRE_JOB_CANCELLED || s == WIRE_JOB_FAILED;
}

static wire_job_info_t wait_state(peer_t *p, uint64_t id, int (*pred)(const wire_job_info_t *))
{
    double end = rb_now() + DEADLINE_S;
    for (;;) {
        wire_job_info_t ji = status(p, id);
        if (pred(ji.state == 0 ? NULL : &ji))
            return ji;
        if (rb_now() > end) {
            fprintf(stderr, "job %llu: state %d iteration %d text '%s'\n", (unsigned long long)id, ji.state,
                    ji.iteration, ji.text);
            ASSERT(!"deadline passed");
        }
        usleep(20000);
    }
}

static int pred_final(const wire_job_info_t *ji)
{
    return is_final(ji->state);
}

static int pred_waiting(const wire_job_info_t *ji)
{
    return ji->state == WIRE_JOB_RUNNING && strstr(ji->text, "waiting for workers") != NULL;
}

static int pred_iter2(const wire_job_info_t *ji)
{
    return ji->state == WIRE_JOB_RUNNING && ji->iteration >= 2;
}

/* Fetch one file (or all: name ""); returns the named file's bytes. */
static uint8_t *fetch(peer_t *p, uint64_t id, const char *name, size_t *len, int *nfiles)
{
    wire_msg_t m = {.type = WIRE_FETCH};
    m.fetch.job_id = id;
    snprintf(m.fetch.file, sizeof m.fetch.file, "%s", name);
    ASSERT(peer_send(p, &m) == 0);
    uint8_t *out = NULL;
    *len = 0;
    int files = 0;
    for (;;) {
        wire_msg_t r;
        ASSERT(peer_recv(p, &r, 10000) == 0);
        if (r.type == WIRE_ERROR) {
            fprintf(stderr, "fetch: %s\n", r.error.text);
            ASSERT(0);
        }
        ASSERT(r.type == WIRE_FETCH_CHUNK);
        const wire_fetch_chunk_t *fc = &r.fetch_chunk;
        ASSERT(fc->job_id == id);
        ASSERT(fc->len <= (1u << 20));
        int want = !*name || strcmp(fc->file, name) == 0 || (strcmp(name, "") == 0);
        if (want && (!*name ? strcmp(fc->file, "patches.csv") == 0 : 1)) {
            if (fc->offset == 0) {
                free(out);
                out = malloc(fc->total_size + 1);
            }
            memcpy(out + fc->offset, fc->data, fc->len);
            *len = fc->offset + fc->len;
        }
        if (fc->eof)
            files++;
        int done = fc->done;
        wire_msg_clear(&r);
        if (done)
            break;
    }
    if (nfiles)
        *nfiles = files;
    return out;
}

/* ---- the job ------------------------------------------------------------------- */

typedef struct scene_files {
    void *obj, *mtl;
    size_t obj_len, mtl_len;
} scene_files_t;

static void cornell(scene_files_t *f)
{
    f->obj = fx_slurp(test_path("scenes/cornell/CornellBox-Original.obj"), &f->obj_len);
    f->mtl = fx_slurp(test_path("scenes/cornell/CornellBox-Original.mtl"), &f->mtl_len);
}

static wire_params_t test_params(int max_it)
{
    wire_params_t p;
    memset(&p, 0, sizeof p);
    rad_opts_t d = rad_opts_default();
    p.ff = d.ff;
    p.vis_rays = d.vis_rays;
    /* two per leaf (not auto): every leaf holding unshot light shoots, so
     * every worker's range has shooters from the second iteration on */
    p.shooters_per_leaf = 2;
    p.max_iterations = max_it;
    p.threshold = d.threshold;
    p.clamp = d.clamp;
    p.seed = d.seed;
    p.patch_size = TEST_PATCH_SIZE;
    p.trace = 1 + TRACE_BSP;
    p.width = 64;
    p.height = 48;
    /* The coordinator's behaviour is what these tests are about: the
     * outputs lit from the patches, a fraction of the luxel phase's time
     * (test-service compares luxel-lit outputs through the service). */
    p.lighting = BAKE_LIGHTING_PATCH;
    return p;
}

/* Submit f (as the Cornell box's files) with params; the reply into *r. */
static void submit_reply(peer_t *p, const scene_files_t *f, const wire_params_t *params, wire_msg_t *r)
{
    wire_msg_t m = {.type = WIRE_SUBMIT};
    wire_submit_t *s = &m.submit;
    snprintf(s->scene_name, sizeof s->scene_name, "CornellBox-Original.obj");
    s->format = WIRE_FORMAT_OBJ;
    s->scene = f->obj;
    s->scene_len = f->obj_len;
    wire_file_t extra = {.data = f->mtl, .len = f->mtl_len};
    snprintf(extra.name, sizeof extra.name, "CornellBox-Original.mtl");
    s->extra = &extra;
    s->nextra = 1;
    s->params = *params;
    request(p, &m, r);
}

static uint64_t submit(peer_t *p, const scene_files_t *f, const wire_params_t *params)
{
    wire_msg_t r;
    submit_reply(p, f, params, &r);
    if (r.type == WIRE_ERROR)
        fprintf(stderr, "submit: %s\n", r.error.text);
    ASSERT(r.type == WIRE_JOB_INFO);
    ASSERT(r.job_info.state == WIRE_JOB_QUEUED);
    return r.job_info.job_id;
}

/* The in-process reference: patches.csv of the same job solved to
 * max_it iterations (or of the initial state when max_it < 0). */
static uint8_t *reference(const scene_files_t *f, const wire_params_t *p, int max_it, size_t *len)
{
    job_file_t extra = {.name = "CornellBox-Original.mtl", .data = f->mtl, .len = f->mtl_len};
    job_input_t in = {.scene = f->obj, .scene_len = f->obj_len, .scene_name = "CornellBox-Original.obj",
                      .format = JOB_FORMAT_OBJ, .extra = &extra, .nextra = 1, .patch_size = p->patch_size,
                      .trace = (trace_backend_t)(p->trace - 1)};
    rb_err_t err;
    bake_t *j = bake_open_job(&in, NULL, 0, &err);
    ASSERT(j);
    rad_state_t *st = rad_state_new(j->rs);
    rad_opts_t o = rad_opts_default();
    o.shooters_per_leaf = p->shooters_per_leaf;
    o.threshold = p->threshold;
    o.max_iterations = max_it;
    o.threads = 2;
    if (max_it >= 0)
        ASSERT(rad_solve(j->rs, st, &o, NULL, NULL) >= 0);
    char dir[600];
    snprintf(dir, sizeof dir, "%s/ref-%d", test_tmpdir(), max_it);
    mkdir(dir, 0700);
    bake_out_opts_t oo = {.scene_label = "CornellBox-Original.obj", .width = 64, .height = 48, .rad = &o,
                          .lighting = BAKE_LIGHTING_PATCH};
    ASSERT(bake_write_dir(j, st, RAD_MAX_ITERATIONS, &oo, dir, &err) == 0);
    char path[700];
    snprintf(path, sizeof path, "%s/patches.csv", dir);
    uint8_t *b = (uint8_t *)fx_slurp(path, len);
    rad_state_free(st);
    bake_free(j);
    return b;
}

/* ---- a fake worker ----------------------------------------------------------------- */

typedef struct fake {
    pthread_t th;
    int port;
    char name[32];
    int die_at_iterate;   /* close without answering the Nth Iterate (0: never) */
    int forge;            /* lie in every result: 1 every value 2^62-1, 2 rays 2^64-1, 3 every value x 8;
                           * 4: never answer an Iterate (heartbeats go on) */
    volatile int quit;
    int iterates, results;
    int *gate, gate_n;    /* Ready only once gate_n workers have the job loaded (gate shared) */
    int black_hole;       /* announce a peer listener that takes connections and never reads them,
                           * and send every tree share's own result straight to the coordinator */
} fake_t;

static void *fake_main(void *arg)
{
    fake_t *fw = arg;
    peer_t p;
    int hole = -1, hole_port = 0;
    if (fw->black_hole) {
        rb_err_t err;
        hole = wire_peer_listen("127.0.0.1", 0, &hole_port, &err);
        ASSERT(hole >= 0);
    }
    if (peer_open_as(&p, fw->port, WIRE_ROLE_WORKER, fw->name, NULL, hole_port) != 0) {
        peer_free(&p);
        if (hole >= 0)
            close(hole);
        return NULL;
    }
    bake_t *job = NULL;
    rad_state_t *st = NULL;
    rad_opts_t ro = rad_opts_default();
    uint64_t job_id = 0;
    void *geom = NULL;
    job_file_t *ox = NULL;
    scene_light_t *ol = NULL;
    double last_hb = rb_now();
    while (!fw->quit) {
        if (rb_now() - last_hb > 0.2) {
            wire_msg_t hb = {.type = WIRE_HEARTBEAT};
            if (peer_send(&p, &hb) < 0)
                break;
            last_hb = rb_now();
        }
        wire_msg_t m;
        int rc = peer_recv(&p, &m, 100);
        if (rc == -2)
            break; /* the server closed */
        if (rc < 0)
            continue;
        if (m.type == WIRE_ASSIGN) {
            wire_assign_t *a = &m.assign;
            rad_state_free(st);
            bake_free(job);
            free(geom);
            free(ox);
            free(ol);
            st = NULL;
            job = NULL;
            geom = malloc(a->geometry_len);
            memcpy(geom, a->geometry, a->geometry_len);
            job_input_t in;
            rb_err_t err;
            ASSERT(job_input_unpack(geom, a->geometry_len, &in, &ox, &ol, &err) == 0);
            job = bake_open_job(&in, a->pvs_len ? a->pvs : NULL, a->pvs_len, &err);
            ASSERT(job);
            ASSERT(job->patches->n == a->dims.npatches && job->bsp->nleaves == a->dims.nleaves);
            st = rad_state_new(job->rs);
            ro = rad_opts_default();
            ro.ff = a->params.ff;
            ro.vis_rays = a->params.vis_rays;
            ro.shooters_per_leaf = a->params.shooters_per_leaf;
            ro.clamp = a->params.clamp;
            ro.no_pvs = a->params.no_pvs;
            ro.seed = a->params.seed;
            ro.threads = 1;
            job_id = a->job_id;
            p.dims = a->dims;
            if (fw->gate) {
                /* so that every worker takes part from the first iterations */
                __atomic_add_fetch(fw->gate, 1, __ATOMIC_SEQ_CST);
                double end = rb_now() + DEADLINE_S;
                while (__atomic_load_n(fw->gate, __ATOMIC_SEQ_CST) < fw->gate_n && rb_now() < end)
                    usleep(1000);
            }
            wire_msg_t r = {.type = WIRE_READY, .job_id = job_id};
            peer_send(&p, &r);
        } else if (m.type == WIRE_ITERATE) {
            wire_iterate_t *it = &m.iterate;
            ASSERT(job && it->job_id == job_id);
            if (++fw->iterates == fw->die_at_iterate) {
                wire_msg_clear(&m);
                break;
            }
            if (fw->forge == 4) {
                wire_msg_clear(&m);
                continue;
            }
            st->iteration = it->iteration;
            for (int i = 0; i < it->nchanged; i++)
                st->unshot[it->changed[i]] = it->unshot[i];
            int n = it->nshooters + it->nlight_shooters;
            int *ids = malloc((size_t)(n + 1) * sizeof *ids);
            memcpy(ids, it->shooters, (size_t)it->nshooters * sizeof *ids);
            for (int i = 0; i < it->nlight_shooters; i++)
                ids[it->nshooters + i] = RAD_LIGHT_ID(it->light_shooters[i]);
            rad_delta_t *d = rad_delta_alloc(st->npatches, it->iteration, it->exp);
            ASSERT(rad_shoot(job->rs, st, &ro, ids, n, d) == 0);
            wire_msg_t r;
            rb_err_t err;
            ASSERT(wire_result_from_delta(d, job_id, &r, &err) == 0);
            for (int i = 0; fw->forge && i < 3 * r.result.nreceivers; i++) {
                if (fw->forge == 1)
                    r.result.acc[i] = WIRE_ACC_LIMIT - 1;
                else if (fw->forge == 3 && r.result.acc[i] < (WIRE_ACC_LIMIT - 1) / 8)
                    r.result.acc[i] *= 8;
            }
            if (fw->forge == 2)
                r.result.rays = UINT64_MAX;
            if (it->tree) {
                /* its own sum alone, as a root or a node whose parent did not take it */
                r.result.shares = malloc(sizeof *r.result.shares);
                r.result.shares[0] = it->share;
                r.result.nshares = 1;
            }
            if (fw->forge == 5 && r.result.nreceivers > 0 && r.result.acc[0] > 1)
                r.result.acc[0] -= 1; /* a lie no bound can see: only a recomputation does */
            peer_send(&p, &r);
            wire_msg_clear(&r);
            rad_delta_free(d);
            free(ids);
            fw->results++;
        } else if (m.type == WIRE_RELEASE) {
            rad_state_free(st);
            bake_free(job);
            st = NULL;
            job = NULL;
            p.dims = (wire_dims_t){0};
        }
        wire_msg_clear(&m);
    }
    rad_state_free(st);
    bake_free(job);
    free(geom);
    free(ox);
    free(ol);
    peer_free(&p);
    if (hole >= 0)
        close(hole);
    return NULL;
}

static void fake_start_gated(fake_t *f, int port, const char *name, int die_at, int *gate, int gate_n, int forge)
{
    memset(f, 0, sizeof *f);
    f->forge = forge;
    f->port = port;
    snprintf(f->name, sizeof f->name, "%s", name);
    f->die_at_iterate = die_at;
    f->gate = gate;
    f->gate_n = gate_n;
    ASSERT(pthread_create(&f->th, NULL, fake_main, f) == 0);
}

static void fake_start(fake_t *f, int port, const char *name, int die_at)
{
    fake_start_gated(f, port, name, die_at, NULL, 0, 0);
}

static void fake_stop(fake_t *f)
{
    f->quit = 1;
    ASSERT(pthread_join(f->th, NULL) == 0);
}

static void integrity(const char *db)
{
    rb_err_t err;
    store_t *st = store_open(db, &err);
    ASSERT(st);
    ASSERT(store_integrity_check(st, &err) == 0);
    store_close(st);
}

/* ---- tests ---------------------------------------------------------------------- */

TEST(coord_handshake_and_requests)
{
    srv_t s;
    srv_start(&s);
    peer_t c;
    client_open(&c, s.port); /* loopback without a token: allowed */
    ASSERT(c.session != 0);
    wire_msg_t m = {.type = WIRE_LIST}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_JOB_LIST && r.job_list.n == 0);
    wire_msg_clear(&r);
    /* unknown ids: NOT_FOUND, and the connection stays open */
    wire_msg_t st = {.type = WIRE_STATUS, .job_id = 99};
    request(&c, &st, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_NOT_FOUND);
    wire_msg_t types[] = {{.type = WIRE_STOP, .job_id = 5}, {.type = WIRE_CANCEL, .job_id = 5},
                          {.type = WIRE_RESUME, .job_id = 5}, {.type = WIRE_FETCH, .fetch = {.job_id = 5}}};
    for (size_t i = 0; i < RB_COUNTOF(types); i++) {
        request(&c, &types[i], &r);
        ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_NOT_FOUND);
    }
    wire_msg_t wk = {.type = WIRE_WORKERS};
    request(&c, &wk, &r);
    ASSERT(r.type == WIRE_WORKER_LIST && r.worker_list.n == 0);
    wire_msg_clear(&r);
    /* a worker appears in the list */
    peer_t w;
    ASSERT(peer_open(&w, s.port, WIRE_ROLE_WORKER, "w1", NULL) == 0);
    double end = rb_now() + DEADLINE_S;
    for (;;) {
        request(&c, &wk, &r);
        ASSERT(r.type == WIRE_WORKER_LIST);
        int n = r.worker_list.n;
        if (n == 1) {
            ASSERT(strcmp(r.worker_list.workers[0].name, "w1") == 0);
            ASSERT(r.worker_list.workers[0].state == WIRE_WORKER_IDLE);
            ASSERT(r.worker_list.workers[0].session == w.session);
        }
        wire_msg_clear(&r);
        if (n == 1)
            break;
        ASSERT(rb_now() < end);
        usleep(10000);
    }
    peer_free(&w);
    peer_free(&c);
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
}

TEST(coord_token)
{
    const char *tf = fx_tmp_path("token");
    FILE *f = fopen(tf, "w");
    ASSERT(f);
    fputs("0123456789abcdef0123456789abcdef\n", f);
    fclose(f);
    chmod(tf, 0600);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.token_file = tf;
    srv_start_opts(&s, &o);
    rb_err_t err;
    wire_token_t good, bad;
    ASSERT(wire_token_load(tf, &good, NULL, &err) == 0);
    memcpy(&bad, &good, sizeof bad);
    bad.key[0] ^= 1;
    peer_t p;
    /* no MAC while a token is required: refused, even from loopback */
    wire_token_t *none = NULL;
    memset(&p, 0, sizeof p);
    p.fd = tcp_connect(s.port);
    wire_reader_init(&p.rd, 0);
    wire_order_init(&p.order, WIRE_SIDE_PEER, WIRE_ROLE_CLIENT);
    wire_msg_t h = {.type = WIRE_HELLO, .hello = {.role = WIRE_ROLE_CLIENT, .name = "x"}}, r;
    wire_kx_t kx;
    ASSERT(wire_kx_new(&kx) == 0);
    memcpy(h.hello.kx, kx.pk, WIRE_KX_BYTES);
    ASSERT(peer_send(&p, &h) == 0);
    ASSERT(peer_recv(&p, &r, 5000) == 0 && r.type == WIRE_CHALLENGE && r.challenge.token_required);
    wire_msg_t a = {.type = WIRE_AUTH};
    (void)none;
    ASSERT(peer_send(&p, &a) == 0);
    ASSERT(peer_recv(&p, &r, 5000) == 0 && r.type == WIRE_ERROR && r.error.code == WIRE_CODE_AUTH);
    ASSERT(peer_closed(&p, 5000, NULL));
    peer_free(&p);
    /* a wrong token */
    ASSERT(peer_open(&p, s.port, WIRE_ROLE_WORKER, "w", &bad) == WIRE_CODE_AUTH);
    ASSERT(peer_closed(&p, 5000, NULL));
    peer_free(&p);
    /* the right one */
    ASSERT(peer_open(&p, s.port, WIRE_ROLE_CLIENT, "c", &good) == 0);
    wire_msg_t m = {.type = WIRE_LIST};
    request(&p, &m, &r);
    ASSERT(r.type == WIRE_JOB_LIST);
    wire_msg_clear(&r);
    peer_free(&p);
    srv_stop(&s);
    /* no token: a non-loopback listen address is refused */
    coord_opts_t o2 = coord_opts_default();
    o2.listen = "0.0.0.0:0";
    o2.db = fx_tmp_path("other.db");
    o2.quiet = 1;
    unsetenv("RADBAKE_TOKEN_FILE");
    ASSERT(coord_new(&o2, &err) == NULL);
    ASSERT(strstr(err.msg, "loopback"));
}

/* A peer of protocol version 1 (before sealed sessions) is told so in an
 * Envelope of its own version, the one it can read; the newer server does
 * not go on with the handshake. */
TEST(coord_older_protocol_version_told)
{
    srv_t s;
    srv_start(&s);
    /* a version-1 Hello: this version's frame with the version varint (one
     * byte, right after the field key 0x08) set to 1 */
    wire_msg_t h = {.type = WIRE_HELLO, .hello = {.role = WIRE_ROLE_WORKER, .name = "old", .threads = 1}};
    wire_buf_t b = {0};
    rb_err_t err;
    ASSERT(wire_frame_encode(&h, NULL, 0, &b, &err) == 0);
    ASSERT(b.data[4] == 0x08 && b.data[5] == WIRE_VERSION);
    b.data[5] = 1;
    int fd = tcp_connect(s.port);
    ASSERT(write_all(fd, b.data, b.len) == 0);
    wire_buf_free(&b);
    /* the answer: one frame, then the close */
    uint8_t in[4096];
    size_t got = 0;
    for (;;) {
        struct pollfd pf = {.fd = fd, .events = POLLIN};
        ASSERT(poll(&pf, 1, 5000) == 1);
        ssize_t n = recv(fd, in + got, sizeof in - got, 0);
        if (n <= 0)
            break;
        got += (size_t)n;
        ASSERT(got < sizeof in);
    }
    close(fd);
    ASSERT(got > 6);
    uint32_t len = (uint32_t)in[0] << 24 | (uint32_t)in[1] << 16 | (uint32_t)in[2] << 8 | in[3];
    ASSERT_EQ((size_t)len + 4, got);
    ASSERT_EQ(wire_frame_version(in + 4, len), 1u);
    /* read it as this version would (the Error's layout is the same in
     * both): a version-1 peer shows this text */
    ASSERT(in[4] == 0x08 && in[5] == 1);
    in[5] = WIRE_VERSION;
    wire_msg_t m;
    ASSERT(wire_decode(in + 4, len, 1, NULL, &m, &err) == 0);
    ASSERT(m.type == WIRE_ERROR && m.error.code == WIRE_CODE_VERSION);
    ASSERT(strstr(m.error.text, "protocol version 1") && strstr(m.error.text, "version 2"));
    wire_msg_clear(&m);
    srv_stop(&s);
}

static void raw_then_expect_close(int port, const void *bytes, size_t n, int want_code)
{
    peer_t p;
    client_open(&p, port);
    ASSERT(write_all(p.fd, bytes, n) == 0);
    int code = 0;
    ASSERT(peer_closed(&p, 5000, &code));
    ASSERT_EQ(code, want_code);
    peer_free(&p);
}

TEST(coord_bad_frames)
{
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.max_frame = 4096;
    srv_start_opts(&s, &o);
    peer_t keep; /* a client that stays served throughout */
    client_open(&keep, s.port);
    /* garbage: a frame whose payload is not an Envelope */
    uint8_t garbage[] = {0, 0, 0, 6, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff};
    raw_then_expect_close(s.port, garbage, sizeof garbage, WIRE_CODE_PROTOCOL);
    /* oversized: announces 1 MiB against a 4 KiB limit */
    uint8_t big[] = {0, 0x10, 0, 0};
    raw_then_expect_close(s.port, big, sizeof big, WIRE_CODE_PROTOCOL);
    /* a newer version: Envelope{version = WIRE_VERSION + 1, list {}} */
    uint8_t ver[] = {0, 0, 0, 5, 0x08, WIRE_VERSION + 1, 0xb2, 0x01, 0x00};
    raw_then_expect_close(s.port, ver, sizeof ver, WIRE_CODE_VERSION);
    /* a worker's message from a client */
    {
        peer_t p;
        client_open(&p, s.port);
        wire_msg_t m = {.type = WIRE_READY, .job_id = 1};
        ASSERT(peer_send(&p, &m) == 0);
        int code = 0;
        ASSERT(peer_closed(&p, 5000, &code));
        ASSERT_EQ(code, WIRE_CODE_PROTOCOL);
        peer_free(&p);
    }
    /* before the handshake: a request instead of Hello */
    {
        peer_t p;
        memset(&p, 0, sizeof p);
        p.fd = tcp_connect(s.port);
        wire_reader_init(&p.rd, 0);
        wire_order_init(&p.order, WIRE_SIDE_PEER, WIRE_ROLE_CLIENT);
        wire_msg_t m = {.type = WIRE_LIST};
        ASSERT(peer_send(&p, &m) == 0);
        int code = 0;
        ASSERT(peer_closed(&p, 5000, &code));
        ASSERT_EQ(code, WIRE_CODE_PROTOCOL);
        peer_free(&p);
    }
    /* truncated: half a frame, then the peer closes */
    {
        peer_t p;
        client_open(&p, s.port);
        uint8_t half[] = {0, 0, 0, 100, 1, 2, 3};
        ASSERT(write_all(p.fd, half, sizeof half) == 0);
        peer_free(&p);
    }
    /* the first client is still served */
    wire_msg_t m = {.type = WIRE_STATUS, .job_id = 3}, r;
    request(&keep, &m, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_NOT_FOUND);
    wire_msg_t l = {.type = WIRE_LIST};
    request(&keep, &l, &r);
    ASSERT(r.type == WIRE_JOB_LIST);
    wire_msg_clear(&r);
    peer_free(&keep);
    srv_stop(&s);
}

/* The integer value of "key" after p in a JSON text (-1 if absent). */
static long long json_int_after(const char *p, const char *key)
{
    char k[64];
    snprintf(k, sizeof k, "\"%s\"", key);
    const char *q = strstr(p, k);
    if (!q)
        return -1;
    q = strchr(q + strlen(k), ':');
    return q ? atoll(q + 1) : -1;
}

static void bake_with_workers_forging(int nworkers, int die_at, int forge);

static void bake_with_workers(int nworkers, int die_at)
{
    bake_with_workers_forging(nworkers, die_at, 0);
}

/* forge: worker 1 lies in every result (fake_t.forge); it is dropped at
 * its first, its shares redone by the others, and the bake is the same
 * bits as the in-process solve. */
static double test_verify; /* coord_opts_t.verify for the next bake_with_workers_forging */

static void bake_with_workers_forging(int nworkers, int die_at, int forge)
{
    scene_files_t f;
    cornell(&f);
    wire_params_t p = test_params(TEST_MAX_IT);
    size_t ref_len;
    uint8_t *ref = reference(&f, &p, TEST_MAX_IT, &ref_len);
    srv_t s;
    coord_opts_t so = coord_opts_default();
    so.share_min_s = 0.2; /* a mute worker is timed by its peer's shares, not the 600 s iteration timeout */
    so.verify = test_verify;
    srv_start_opts(&s, &so);
    fake_t w[3];
    static int gate;
    gate = 0;
    for (int i = 0; i < nworkers; i++) {
        char name[16];
        snprintf(name, sizeof name, "w%d", i);
        fake_start_gated(&w[i], s.port, name, i == 0 ? die_at : 0, &gate, nworkers, i == 1 ? forge : 0);
    }
    peer_t c;
    client_open(&c, s.port);
    uint64_t id = submit(&c, &f, &p);
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    if (ji.state != WIRE_JOB_DONE)
        fprintf(stderr, "state %d: %s\n", ji.state, ji.text);
    ASSERT(ji.state == WIRE_JOB_DONE);
    ASSERT_EQ(ji.iteration, TEST_MAX_IT);
    size_t len;
    int nfiles = 0;
    uint8_t *got = fetch(&c, id, "", &len, &nfiles);
    int nout;
    bake_output_names(&nout);
    ASSERT_EQ(nfiles, nout);
    ASSERT(got && len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    got = fetch(&c, id, "patches.csv", &len, &nfiles);
    ASSERT(nfiles == 1 && len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    /* report.json's "service" figures: every worker took part, shares
     * were redone exactly when a worker died */
    char *rep = (char *)fetch(&c, id, "report.json", &len, NULL);
    rep = realloc(rep, len + 1);
    rep[len] = 0;
    const char *svc = strstr(rep, "\"service\"");
    ASSERT(svc);
    ASSERT_EQ(json_int_after(svc, "workers"), forge ? nworkers - 1 : nworkers);
    ASSERT(json_int_after(svc, "bytes_sent") > 0 && json_int_after(svc, "bytes_received") > 0);
    /* in a star every iteration's frames pass through the coordinator, the
     * process that carries most: at most its bytes per iteration (which
     * also count the one-time Assigns), and more than half of them */
    double per_iter = (double)(json_int_after(svc, "bytes_sent") + json_int_after(svc, "bytes_received")) /
                      TEST_MAX_IT;
    long long most = json_int_after(svc, "max_process_bytes_per_iteration");
    ASSERT(most > per_iter / 2 && most <= per_iter);
    ASSERT(json_int_after(svc, "checkpoints") >= 1);
    if (die_at || forge)
        ASSERT(json_int_after(svc, "redone_shares") >= 1);
    else
        ASSERT_EQ(json_int_after(svc, "redone_shares"), 0);
    free(rep);
    /* a file that is not there */
    wire_msg_t m = {.type = WIRE_FETCH, .fetch = {.job_id = id, .file = "nope.txt"}}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_NOT_FOUND);
    /* a done job cannot be stopped */
    wire_msg_t stop = {.type = WIRE_STOP, .job_id = id};
    request(&c, &stop, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    peer_free(&c);
    for (int i = 0; i < nworkers; i++)
        fake_stop(&w[i]);
    if (die_at)
        ASSERT_EQ(w[0].results, die_at - 1);
    else if (forge)
        ASSERT(w[0].results > 0 && w[1].results == (forge == 4 ? 0 : 1)); /* dropped at its first lie */
    else
        for (int i = 0; i < nworkers; i++)
            ASSERT(w[i].results > 0);
    srv_stop(&s);
    /* the stats event, and the redo when a worker died */
    rb_err_t err;
    store_t *st = store_open(fx_tmp_path("coord.db"), &err);
    ASSERT(st);
    ASSERT(store_integrity_check(st, &err) == 0);
    store_event_t *ev;
    int nev;
    ASSERT(store_event_list(st, (int64_t)id, 0, 0, &ev, &nev, &err) == 0);
    int found = 0;
    for (int i = 0; i < nev; i++)
        if (strcmp(ev[i].kind, "stats") == 0) {
            found = 1;
            int redone = -1;
            const char *q = strstr(ev[i].msg, "redone=");
            ASSERT(q);
            redone = atoi(q + 7);
            ASSERT(die_at || forge ? redone >= 1 : redone == 0);
        }
    ASSERT(found);
    store_events_free(ev, nev);
    store_close(st);
    free(ref);
    free(f.obj);
    free(f.mtl);
}

TEST(coord_bake_one_worker)
{
    bake_with_workers(1, 0);
}

TEST(coord_bake_two_workers)
{
    bake_with_workers(2, 0);
}

TEST(coord_bake_worker_dies)
{
    bake_with_workers(2, 3);
}

TEST(coord_forging_worker_dropped)
{
    for (int forge = 1; forge <= 3; forge++)
        bake_with_workers_forging(2, 0, forge);
}

/* A worker whose lie is within every bound (one receiver's value one
 * unit low): only recomputing catches it. With --verify 1 every share is
 * computed again by the coordinator; the liar is named and dropped at its
 * first result, its share replaced by the coordinator's, and the bake is
 * the same bits as the in-process solve. An honest pair under --verify 0.5
 * bakes the same bits too. */
TEST(coord_verify_catches_a_plausible_lie)
{
    test_verify = 1;
    bake_with_workers_forging(2, 0, 5);
    test_verify = 0.5;
    bake_with_workers_forging(2, 0, 0);
    test_verify = 0;
}

/* A worker that heartbeats but never answers: dropped once its share is
 * 10 x its peer's median late (at least share_min_s), not after the 600 s
 * iteration timeout; its share redone, the bake the same bits. */
TEST(coord_mute_worker_timed_by_peers)
{
    double t0 = rb_now();
    bake_with_workers_forging(2, 0, 4);
    ASSERT(rb_now() - t0 < 60);
}

TEST(coord_cancel_and_stop)
{
    scene_files_t f;
    cornell(&f);
    wire_params_t p = test_params(TEST_MAX_IT);
    srv_t s;
    srv_start(&s);
    peer_t c;
    client_open(&c, s.port);
    /* no workers: the job waits; cancel it */
    uint64_t a = submit(&c, &f, &p);
    wait_state(&c, a, pred_waiting);
    wire_msg_t m = {.type = WIRE_CANCEL, .job_id = a}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_CANCELLED);
    wire_msg_t fe = {.type = WIRE_FETCH, .fetch = {.job_id = a}};
    request(&c, &fe, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    request(&c, &m, &r); /* twice: wrong state */
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    /* a second job waits for workers; Stop gives the outputs of the state
     * reached (iteration 0), complete */
    uint64_t b = submit(&c, &f, &p);
    wait_state(&c, b, pred_waiting);
    wire_msg_t st = {.type = WIRE_STOP, .job_id = b};
    request(&c, &st, &r);
    ASSERT(r.type == WIRE_JOB_INFO);
    ASSERT(r.job_info.state == WIRE_JOB_STOPPING || r.job_info.state == WIRE_JOB_STOPPED);
    wire_job_info_t ji = wait_state(&c, b, pred_final);
    ASSERT(ji.state == WIRE_JOB_STOPPED);
    size_t len, ref_len;
    int nfiles, nout;
    bake_output_names(&nout);
    uint8_t *got = fetch(&c, b, "", &len, &nfiles);
    ASSERT_EQ(nfiles, nout);
    uint8_t *ref = reference(&f, &p, -1, &ref_len);
    ASSERT(len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);
    /* a third one with a worker, stopped mid-run: its outputs are those of
     * the iteration it stopped at */
    wire_params_t p2 = test_params(0);
    p2.threshold = 1e-9;
    uint64_t d = submit(&c, &f, &p2);
    fake_t w;
    fake_start(&w, s.port, "w", 0);
    wait_state(&c, d, pred_iter2);
    st.job_id = d;
    request(&c, &st, &r);
    ASSERT(r.type == WIRE_JOB_INFO);
    ji = wait_state(&c, d, pred_final);
    ASSERT(ji.state == WIRE_JOB_STOPPED);
    ASSERT(ji.iteration >= 2);
    got = fetch(&c, d, "patches.csv", &len, &nfiles);
    p2.max_iterations = ji.iteration;
    ref = reference(&f, &p2, ji.iteration, &ref_len);
    ASSERT(len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);
    /* the list, newest first */
    wire_msg_t l = {.type = WIRE_LIST};
    request(&c, &l, &r);
    ASSERT(r.type == WIRE_JOB_LIST && r.job_list.n == 3);
    ASSERT(r.job_list.jobs[0].job_id == d && r.job_list.jobs[2].job_id == a);
    wire_msg_clear(&r);
    peer_free(&c);
    fake_stop(&w);
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
    free(f.obj);
    free(f.mtl);
}

TEST(coord_restart_resumes)
{
    scene_files_t f;
    cornell(&f);
    wire_params_t p = test_params(TEST_MAX_IT + 2);
    size_t ref_len;
    uint8_t *ref = reference(&f, &p, TEST_MAX_IT + 2, &ref_len);
    srv_t s;
    srv_start(&s);
    fake_t w;
    fake_start(&w, s.port, "w", 0);
    peer_t c;
    client_open(&c, s.port);
    uint64_t id = submit(&c, &f, &p);
    wait_state(&c, id, pred_iter2);
    peer_free(&c);
    srv_stop(&s); /* graceful: checkpoint, close */
    fake_stop(&w);
    integrity(fx_tmp_path("coord.db"));
    /* the store still says running; a new coordinator recovers it */
    rb_err_t err;
    store_t *st = store_open(fx_tmp_path("coord.db"), &err);
    store_job_t j;
    ASSERT(store_job_get(st, (int64_t)id, &j, &err) == 0);
    ASSERT(j.state == STORE_RUNNING);
    ASSERT(j.progress.iteration >= 2);
    int ck_it = j.progress.iteration;
    store_job_clear(&j);
    store_close(st);
    srv_start(&s);
    client_open(&c, s.port);
    wire_job_info_t ji = status(&c, id);
    ASSERT(ji.iteration >= ck_it || ji.state == WIRE_JOB_QUEUED || ji.state == WIRE_JOB_PREPARING);
    fake_start(&w, s.port, "w2", 0);
    ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_DONE);
    size_t len;
    uint8_t *got = fetch(&c, id, "patches.csv", &len, NULL);
    ASSERT(len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    /* the second worker shot only the iterations after the checkpoint */
    peer_free(&c);
    fake_stop(&w);
    ASSERT(w.iterates <= TEST_MAX_IT + 2 - ck_it);
    /* Resume a done job to a lower threshold: refined further */
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
    free(ref);
    free(f.obj);
    free(f.mtl);
}

/* ---- real workers (worker/worker.h) ------------------------------------------------- */

typedef struct realw {
    worker_t *w;
    pthread_t th;
} realw_t;

static void *realw_main(void *p)
{
    realw_t *r = p;
    worker_run(r->w);
    return NULL;
}

static void realw_start(realw_t *r, int port, const char *name)
{
    char addr[64];
    snprintf(addr, sizeof addr, "127.0.0.1:%d", port);
    worker_opts_t o = worker_opts_default();
    o.server = addr;
    o.name = name;
    o.threads = 1;
    o.reconnect = 0;
    o.quiet = getenv("RB_TEST_VERBOSE") ? 0 : 1;
    r->w = worker_new(&o);
    ASSERT(r->w);
    ASSERT(pthread_create(&r->th, NULL, realw_main, r) == 0);
}

static void realw_stop(realw_t *r)
{
    worker_stop(r->w);
    ASSERT(pthread_join(r->th, NULL) == 0);
    worker_free(r->w);
}

/* Job id ends done, its patches.csv the single-process bake's of max_it
 * iterations to the byte. */
static void done_as_reference(peer_t *c, const scene_files_t *f, const wire_params_t *p, uint64_t id, int max_it)
{
    wire_job_info_t ji = wait_state(c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_DONE);
    size_t len, ref_len;
    uint8_t *got = fetch(c, id, "patches.csv", &len, NULL);
    uint8_t *ref = reference(f, p, max_it, &ref_len);
    ASSERT(len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);
}

/* A tree node whose listener takes connections (the coordinator's probe
 * passes) but never reads them: its children wait for its answer, send
 * their sums straight to the coordinator, and after COORD_TREE_STRIKES
 * iterations of that it is a tree node no more; the bake is the
 * single-process bits throughout. */
TEST(coord_tree_black_hole_parent_demoted)
{
    scene_files_t f;
    cornell(&f);
    int max_it = 8;
    wire_params_t p = test_params(max_it);
    FILE *log = tmpfile();
    ASSERT(log);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.log = log;
    o.reduce = COORD_REDUCE_TREE;
    srv_start_opts(&s, &o);
    /* the black hole first: it joins first, so it is the first share's
     * worker and the tree's root, the parent of the first two real ones.
     * Shares follow the order of the connections, so the real workers
     * connect only once the server lists the hole (a race that once made
     * the hole a leaf, which is never demoted). */
    fake_t hole;
    memset(&hole, 0, sizeof hole);
    hole.port = s.port;
    hole.black_hole = 1;
    snprintf(hole.name, sizeof hole.name, "hole");
    ASSERT(pthread_create(&hole.th, NULL, fake_main, &hole) == 0);
    peer_t c;
    client_open(&c, s.port);
    double end = rb_now() + DEADLINE_S;
    for (int listed = 0; !listed;) {
        wire_msg_t wk = {.type = WIRE_WORKERS}, r;
        request(&c, &wk, &r);
        ASSERT(r.type == WIRE_WORKER_LIST);
        listed = r.worker_list.n == 1;
        wire_msg_clear(&r);
        ASSERT(rb_now() < end);
        if (!listed)
            usleep(10000);
    }
    realw_t w[3];
    for (int i = 0; i < 3; i++) {
        char name[16];
        snprintf(name, sizeof name, "real%d", i);
        realw_start(&w[i], s.port, name);
    }
    uint64_t id = submit(&c, &f, &p);
    done_as_reference(&c, &f, &p, id, max_it);
    peer_free(&c);
    for (int i = 0; i < 3; i++)
        realw_stop(&w[i]);
    fake_stop(&hole);
    srv_stop(&s);
    free(f.obj);
    free(f.mtl);
    char text[1 << 16];
    rewind(log);
    size_t n = fread(text, 1, sizeof text - 1, log);
    text[n] = 0;
    fclose(log);
    const char *want = "\"hole\": 3 sums of its children in a row came here instead";
    if (!strstr(text, want))
        fprintf(stderr, "%s\n", text);
    ASSERT(strstr(text, want));
}

static int pred_iter1(const wire_job_info_t *ji)
{
    return ji->state == WIRE_JOB_RUNNING && ji->iteration >= 1;
}

TEST(coord_real_workers_resume_preview)
{
    scene_files_t f;
    cornell(&f);
    wire_params_t p = test_params(TEST_MAX_IT);
    srv_t s;
    srv_start(&s);
    realw_t w[2];
    realw_start(&w[0], s.port, "real0");
    realw_start(&w[1], s.port, "real1");
    peer_t c;
    client_open(&c, s.port);
    uint64_t id = submit(&c, &f, &p);
    done_as_reference(&c, &f, &p, id, TEST_MAX_IT);
    wire_job_info_t ji;
    size_t len, ref_len;
    uint8_t *got, *ref;
    /* Resume the done job with a higher iteration limit: it continues from
     * its checkpoint and ends where a longer in-process solve ends */
    wire_msg_t m = {.type = WIRE_RESUME, .job_id = id, .ref_max_iterations = TEST_MAX_IT + 2}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_QUEUED);
    request(&c, &m, &r); /* not while queued or running */
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_DONE);
    ASSERT_EQ(ji.iteration, TEST_MAX_IT + 2);
    got = fetch(&c, id, "patches.csv", &len, NULL);
    ref = reference(&f, &p, TEST_MAX_IT + 2, &ref_len);
    ASSERT(len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);
    /* a long job: a preview of the current state while it runs, then cancel */
    wire_params_t lp = test_params(0);
    lp.threshold = 1e-12;
    uint64_t id2 = submit(&c, &f, &lp);
    wait_state(&c, id2, pred_iter1);
    got = fetch(&c, id2, "preview.png", &len, NULL);
    ASSERT(got && len > 8 && memcmp(got, "\x89PNG\r\n\x1a\n", 8) == 0);
    free(got);
    wire_msg_t wk = {.type = WIRE_WORKERS};
    request(&c, &wk, &r);
    ASSERT(r.type == WIRE_WORKER_LIST && r.worker_list.n == 2);
    for (int i = 0; i < 2; i++)
        ASSERT(r.worker_list.workers[i].job_id == id2);
    wire_msg_clear(&r);
    wire_msg_t cancel = {.type = WIRE_CANCEL, .job_id = id2};
    request(&c, &cancel, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_CANCELLED);
    peer_free(&c);
    realw_stop(&w[0]);
    realw_stop(&w[1]);
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
    free(f.obj);
    free(f.mtl);
}

TEST(coord_silent_worker_dropped)
{
    scene_files_t f;
    cornell(&f);
    wire_params_t p = test_params(TEST_MAX_IT);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.heartbeat_ms = 100;
    o.worker_timeout_ms = 700;
    srv_start_opts(&s, &o);
    peer_t c;
    client_open(&c, s.port);
    /* a worker that says Ready and then never answers nor beats */
    peer_t mute;
    ASSERT(peer_open(&mute, s.port, WIRE_ROLE_WORKER, "mute", NULL) == 0);
    uint64_t id = submit(&c, &f, &p);
    wire_msg_t m;
    ASSERT(peer_recv(&mute, &m, 10000) == 0 && m.type == WIRE_ASSIGN);
    mute.dims = m.assign.dims;
    wire_msg_clear(&m);
    wire_msg_t ready = {.type = WIRE_READY, .job_id = id};
    ASSERT(peer_send(&mute, &ready) == 0);
    ASSERT(peer_recv(&mute, &m, 10000) == 0 && m.type == WIRE_ITERATE);
    wire_msg_clear(&m);
    /* a good worker joins; the mute one is dropped and its share redone */
    fake_t w;
    fake_start(&w, s.port, "good", 0);
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_DONE);
    ASSERT(peer_closed(&mute, 5000, NULL));
    size_t len, ref_len;
    uint8_t *got = fetch(&c, id, "patches.csv", &len, NULL);
    uint8_t *ref = reference(&f, &p, TEST_MAX_IT, &ref_len);
    ASSERT(len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);
    peer_free(&mute);
    peer_free(&c);
    fake_stop(&w);
    srv_stop(&s);
    free(f.obj);
    free(f.mtl);
}

TEST(coord_bad_scene_fails_naming_it)
{
    srv_t s;
    srv_start(&s);
    peer_t c;
    client_open(&c, s.port);
    static char bad[] = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nf 1 2 zz\n";
    scene_files_t f = {.obj = bad, .obj_len = sizeof bad - 1, .mtl = (void *)"", .mtl_len = 0};
    wire_params_t p = test_params(TEST_MAX_IT);
    uint64_t id = submit(&c, &f, &p);
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_FAILED);
    ASSERT(strstr(ji.text, "CornellBox-Original.obj"));
    ASSERT(strstr(ji.text, ":5") || strstr(ji.text, "line 5"));
    wire_msg_t fe = {.type = WIRE_FETCH, .fetch = {.job_id = id}}, r;
    request(&c, &fe, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    peer_free(&c);
    srv_stop(&s);
}

/* radbake-server itself: usage exit codes, SIGTERM -> graceful exit 0 */
TEST(coord_server_binary)
{
    char cmd[1024];
    snprintf(cmd, sizeof cmd, "%s --help >/dev/null", test_bin("radbake-server"));
    ASSERT_EQ(test_run(cmd, NULL), 0);
    snprintf(cmd, sizeof cmd, "%s --bogus 2>/dev/null", test_bin("radbake-server"));
    ASSERT_EQ(test_run(cmd, NULL), 2);
    snprintf(cmd, sizeof cmd, "%s --listen 127.0.0.1:0 --db %s/x/y/z.db --quiet 2>/dev/null",
             test_bin("radbake-server"), test_tmpdir());
    ASSERT_EQ(test_run(cmd, NULL), 1);
    pid_t pid = fork();
    ASSERT(pid >= 0);
    if (pid == 0) {
        execl(test_bin("radbake-server"), "radbake-server", "--listen", "127.0.0.1:0", "--db", fx_tmp_path("bin.db"),
              "--quiet", (char *)NULL);
        _exit(127);
    }
    /* wait until it has created its database, then stop it */
    double end = rb_now() + DEADLINE_S;
    struct stat sb;
    while (stat(fx_tmp_path("bin.db"), &sb) != 0) {
        ASSERT(rb_now() < end);
        usleep(10000);
    }
    usleep(100000);
    kill(pid, SIGTERM);
    int st = 0;
    while (waitpid(pid, &st, WNOHANG) == 0) {
        ASSERT(rb_now() < end);
        usleep(10000);
    }
    if (!WIFEXITED(st) || WEXITSTATUS(st) != 0)
        fprintf(stderr, "radbake-server: status %#x\n", st);
    ASSERT(WIFEXITED(st) && WEXITSTATUS(st) == 0);
    integrity(fx_tmp_path("bin.db"));
}

TEST(coord_limits)
{
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.max_conns = 2;
    o.heartbeat_ms = 100;
    o.client_idle_ms = 500;
    srv_start_opts(&s, &o);
    peer_t a, b, x;
    client_open(&a, s.port);
    client_open(&b, s.port);
    /* a third connection is refused with BUSY */
    ASSERT_EQ(peer_open(&x, s.port, WIRE_ROLE_CLIENT, "third", NULL), WIRE_CODE_BUSY);
    peer_free(&x);
    /* a silent client is dropped after client_idle_ms; one that sends
     * heartbeats is kept */
    double end = rb_now() + 1.5;
    while (rb_now() < end) {
        wire_msg_t hb = {.type = WIRE_HEARTBEAT, .heartbeat = {.seq = 1}};
        ASSERT(peer_send(&b, &hb) == 0);
        wire_msg_t m;
        int rc = peer_recv(&b, &m, 100);
        ASSERT(rc != -2);
    }
    ASSERT(peer_closed(&a, 5000, NULL));
    wire_msg_t l = {.type = WIRE_LIST}, r;
    request(&b, &l, &r);
    ASSERT(r.type == WIRE_JOB_LIST);
    wire_msg_clear(&r);
    /* the freed slot takes a new connection */
    peer_t d;
    client_open(&d, s.port);
    peer_free(&d);
    peer_free(&a);
    peer_free(&b);
    srv_stop(&s);
}

/* Before its handshake a peer may announce 64 KiB at most (it used to be
 * the full 64 MiB limit: 24 silent connections took a server to 1.5 GB);
 * after Welcome the server's own limit applies. */
TEST(coord_unauthenticated_frame_limit)
{
    srv_t s;
    coord_opts_t o = coord_opts_default();
    srv_start_opts(&s, &o);
    peer_t x;
    memset(&x, 0, sizeof x);
    x.fd = tcp_connect(s.port);
    wire_reader_init(&x.rd, 0);
    wire_order_init(&x.order, WIRE_SIDE_PEER, WIRE_ROLE_CLIENT);
    uint8_t head[4] = {0, 1, 0, 1}; /* 65,537 payload bytes */
    ASSERT(write_all(x.fd, head, sizeof head) == 0);
    int code = 0;
    ASSERT(peer_closed(&x, 5000, &code));
    ASSERT_EQ(code, WIRE_CODE_PROTOCOL);
    peer_free(&x);
    /* authenticated, the same announcement is only a large frame on its way */
    peer_t a;
    client_open(&a, s.port);
    ASSERT(write_all(a.fd, head, sizeof head) == 0);
    ASSERT(!peer_closed(&a, 300, NULL));
    peer_free(&a);
    srv_stop(&s);
}

/* A frame trickled in (20 bytes a second) is dropped once its grace is
 * over: bytes alone no longer keep a connection (1 B/s used to hold one
 * for ever). A frame that keeps up is not. */
TEST(coord_slow_frame_dropped)
{
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.frame_grace_ms = 300;
    o.heartbeat_ms = 100;
    srv_start_opts(&s, &o);
    peer_t a;
    client_open(&a, s.port);
    wire_msg_t l = {.type = WIRE_LIST};
    wire_buf_t b = {0};
    rb_err_t err;
    ASSERT(wire_frame_encode(&l, NULL, 0, &b, &err) == 0);
    /* a frame announcing more than it will ever send, one byte per 50 ms */
    uint8_t head[4] = {0, 0, 4, 0};
    ASSERT(write_all(a.fd, head, sizeof head) == 0);
    double t0 = rb_now();
    int closed = 0;
    for (int k = 0; k < 60 && !closed; k++) {
        uint8_t z = 0;
        if (write_all(a.fd, &z, 1) != 0)
            break;
        closed = peer_closed(&a, 50, NULL);
    }
    ASSERT(closed || peer_closed(&a, 2000, NULL));
    double dt = rb_now() - t0;
    ASSERT(dt > 0.25); /* not before its grace */
    peer_free(&a);
    /* the same request sent whole is answered */
    peer_t c;
    client_open(&c, s.port);
    wire_msg_t r;
    request(&c, &l, &r);
    ASSERT(r.type == WIRE_JOB_LIST);
    wire_msg_clear(&r);
    peer_free(&c);
    wire_buf_free(&b);
    srv_stop(&s);
}

/* Sockets opened and left silent: past 3/4 of the slots (or 32 from one
 * address) the oldest of them makes room, so a client that completes its
 * handshake still gets in while they keep coming. */
TEST(coord_idle_handshakes_make_room)
{
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.max_conns = 8;
    srv_start_opts(&s, &o);
    int fds[40];
    for (int i = 0; i < 40; i++) {
        fds[i] = tcp_connect(s.port);
        usleep(2000); /* in order: the oldest is the first */
    }
    /* a real client in the middle of the flood */
    peer_t c;
    ASSERT_EQ(peer_open(&c, s.port, WIRE_ROLE_CLIENT, "late", NULL), 0);
    wire_msg_t l = {.type = WIRE_LIST}, r;
    request(&c, &l, &r);
    ASSERT(r.type == WIRE_JOB_LIST);
    wire_msg_clear(&r);
    /* the first silent ones were closed for it: reading them ends */
    struct pollfd pf = {.fd = fds[0], .events = POLLIN};
    ASSERT(poll(&pf, 1, 2000) == 1);
    char buf[64];
    ASSERT(recv(fds[0], buf, sizeof buf, 0) <= 0);
    for (int i = 0; i < 40; i++)
        close(fds[i]);
    peer_free(&c);
    srv_stop(&s);
}

/* A free loopback port (bound and released: another process could take it
 * meanwhile, which would fail the test loudly, not silently). */
static int free_port(void)
{
    int fd = socket(AF_INET, SOCK_STREAM, 0);
    struct sockaddr_in a = {.sin_family = AF_INET};
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT(bind(fd, (struct sockaddr *)&a, sizeof a) == 0);
    socklen_t l = sizeof a;
    ASSERT(getsockname(fd, (struct sockaddr *)&a, &l) == 0);
    close(fd);
    return ntohs(a.sin_port);
}

static pid_t server_spawn(int port, const char *db)
{
    char listen[64];
    snprintf(listen, sizeof listen, "127.0.0.1:%d", port);
    pid_t pid = fork();
    ASSERT(pid >= 0);
    if (pid == 0) {
        execl(test_bin("radbake-server"), "radbake-server", "--listen", listen, "--db", db, "--quiet", (char *)NULL);
        _exit(127);
    }
    return pid;
}

static void client_open_retry(peer_t *c, int port)
{
    double end = rb_now() + DEADLINE_S;
    for (;;) {
        int fd = socket(AF_INET, SOCK_STREAM, 0);
        struct sockaddr_in a = {.sin_family = AF_INET, .sin_port = htons((uint16_t)port)};
        a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
        int ok = connect(fd, (struct sockaddr *)&a, sizeof a) == 0;
        close(fd);
        if (ok)
            break;
        ASSERT(rb_now() < end);
        usleep(20000);
    }
    client_open(c, port);
}

/* kill -9 of radbake-server mid-job: the restarted server recovers the job
 * from its last checkpoint and ends bit-identical to the in-process solve. */
TEST(coord_killed_server_recovers)
{
    scene_files_t f;
    cornell(&f);
    const int its = TEST_MAX_IT + 4;
    wire_params_t p = test_params(its);
    size_t ref_len;
    uint8_t *ref = reference(&f, &p, its, &ref_len);
    const char *db = fx_tmp_path("killed.db");
    int port = free_port();
    pid_t pid = server_spawn(port, db);
    peer_t c;
    client_open_retry(&c, port);
    fake_t w;
    fake_start(&w, port, "w", 0);
    uint64_t id = submit(&c, &f, &p);
    wait_state(&c, id, pred_iter2);
    ASSERT(kill(pid, SIGKILL) == 0);
    int st;
    ASSERT(waitpid(pid, &st, 0) == pid && WIFSIGNALED(st));
    peer_free(&c);
    fake_stop(&w);
    pid = server_spawn(port, db);
    client_open_retry(&c, port);
    fake_start(&w, port, "w2", 0);
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_DONE);
    ASSERT_EQ(ji.iteration, its);
    size_t len;
    uint8_t *got = fetch(&c, id, "patches.csv", &len, NULL);
    ASSERT(len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    /* Stop of a finished job and of an unknown one */
    wire_msg_t m = {.type = WIRE_STOP, .job_id = id}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    peer_free(&c);
    fake_stop(&w);
    ASSERT(w.iterates < its); /* it continued from a checkpoint, not from the start */
    kill(pid, SIGTERM);
    ASSERT(waitpid(pid, &st, 0) == pid && WIFEXITED(st) && WEXITSTATUS(st) == 0);
    integrity(db);
    free(ref);
    free(f.obj);
    free(f.mtl);
}

/* The lighting parameters are output parameters: they travel in the
 * params text only, round trip bit for bit, and become the outputs'
 * options (no_gather as a negative gather). */
TEST(coord_params_lighting_roundtrip)
{
    wire_params_t p;
    memset(&p, 0, sizeof p);
    p.threshold = 1e-3;
    p.vis_rays = 4;
    p.lighting = BAKE_LIGHTING_PATCH;
    p.extra = 3;
    p.gather = 7;
    p.no_gather = 1;
    p.lightmap = BAKE_LIGHTMAP_IRRADIANCE;
    char buf[4096];
    ASSERT(params_format(&p, buf, sizeof buf) > 0);
    ASSERT(strstr(buf, "lighting") && strstr(buf, "extra") && strstr(buf, "gather") && strstr(buf, "\nlightmap=1\n"));
    wire_params_t q;
    rb_err_t err = {{0}};
    ASSERT_EQ(params_parse(buf, &q, &err), 0);
    ASSERT_EQ(q.lighting, BAKE_LIGHTING_PATCH);
    ASSERT_EQ(q.extra, 3);
    ASSERT_EQ(q.gather, 7);
    ASSERT_EQ(q.no_gather, 1);
    ASSERT_EQ(q.lightmap, 1);
    bake_out_opts_t o = params_out_opts(&q);
    ASSERT_EQ(o.lighting, BAKE_LIGHTING_PATCH);
    ASSERT_EQ(o.lightmap, BAKE_LIGHTMAP_IRRADIANCE);
    ASSERT_EQ(o.extra, 3);
    ASSERT(o.gather < 0);
    q.no_gather = 0;
    ASSERT_EQ(params_out_opts(&q).gather, 7);
}

/* A compiled level's output options travel in the params text (minlight
 * bit for bit as %a), become the outputs' options, and a value out of
 * range in a stored row is a parse error naming it. */
TEST(coord_params_level_outputs_roundtrip)
{
    wire_params_t p;
    memset(&p, 0, sizeof p);
    p.threshold = 1e-3;
    p.vis_rays = 4;
    p.minlight = 16.1;
    p.bspx = 1;
    p.no_lit = 1;
    p.level.physical = 1; /* the prepare side: not in the text */
    char buf[4096];
    ASSERT(params_format(&p, buf, sizeof buf) > 0);
    ASSERT(strstr(buf, "\nminlight=0x1.019999999999ap+4\n") && strstr(buf, "\nbspx=1\n") && strstr(buf, "\nno_lit=1\n"));
    ASSERT(!strstr(buf, "physical"));
    wire_params_t q;
    rb_err_t err = {{0}};
    ASSERT_EQ(params_parse(buf, &q, &err), 0);
    ASSERT(!memcmp(&q.minlight, &p.minlight, sizeof p.minlight) && q.bspx == 1 && q.no_lit == 1);
    ASSERT_EQ(q.level.physical, 0);
    bake_out_opts_t o = params_out_opts(&q);
    ASSERT(o.minlight == 16.1 && o.bspx == 1 && o.no_lit == 1);
    p.minlight = 300;
    ASSERT(params_format(&p, buf, sizeof buf) > 0);
    ASSERT_EQ(params_parse(buf, &q, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "minlight=300"));
    p.minlight = 0;
    p.bspx = 2;
    ASSERT(params_format(&p, buf, sizeof buf) > 0);
    ASSERT_EQ(params_parse(buf, &q, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "bspx=2"));
    p.bspx = 0;
    p.lighting = BAKE_LIGHTING_NONE; /* the solution alone: kept */
    ASSERT(params_format(&p, buf, sizeof buf) > 0);
    ASSERT_EQ(params_parse(buf, &q, &err), 0);
    ASSERT_EQ(q.lighting, BAKE_LIGHTING_NONE);
    p.lighting = 3;
    ASSERT(params_format(&p, buf, sizeof buf) > 0);
    ASSERT_EQ(params_parse(buf, &q, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "lighting=3"));
}

/* The light step's options on a scene that is not a compiled level:
 * refused by the coordinator (CODE_INVALID, naming the scene), each of
 * them, and nothing is queued. */
TEST(coord_level_options_refused_for_obj)
{
    srv_t s;
    srv_start(&s);
    peer_t c;
    client_open(&c, s.port);
    scene_files_t f;
    cornell(&f);
    for (int k = 0; k < 6; k++) {
        wire_params_t p = test_params(TEST_MAX_IT);
        switch (k) {
        case 0: p.level.physical = 1; break;
        case 1: p.level.bounce_scale = 2; break;
        case 2: p.level.dirt_angle = 45; break;
        case 3: p.minlight = 16; break;
        case 4: p.bspx = 1; break;
        case 5: p.no_lit = 1; break;
        }
        wire_msg_t m = {.type = WIRE_SUBMIT};
        wire_submit_t *sb = &m.submit;
        snprintf(sb->scene_name, sizeof sb->scene_name, "CornellBox-Original.obj");
        sb->format = WIRE_FORMAT_OBJ;
        sb->scene = f.obj;
        sb->scene_len = f.obj_len;
        wire_file_t extra = {.data = f.mtl, .len = f.mtl_len};
        snprintf(extra.name, sizeof extra.name, "CornellBox-Original.mtl");
        sb->extra = &extra;
        sb->nextra = 1;
        sb->params = p;
        wire_msg_t r;
        request(&c, &m, &r);
        ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
        ASSERT(strstr(r.error.text, "CornellBox-Original.obj") && strstr(r.error.text, "compiled level"));
    }
    /* and the other way round: a compiled level's output is its
     * lightmaps, so it cannot ask for none (refused before it is read) */
    {
        wire_msg_t m = {.type = WIRE_SUBMIT}, r;
        snprintf(m.submit.scene_name, sizeof m.submit.scene_name, "level.bsp");
        m.submit.format = WIRE_FORMAT_BSP;
        m.submit.scene = f.obj;
        m.submit.scene_len = f.obj_len;
        m.submit.params = test_params(TEST_MAX_IT);
        m.submit.params.lighting = BAKE_LIGHTING_NONE;
        request(&c, &m, &r);
        ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
        ASSERT(strstr(r.error.text, "level.bsp") && strstr(r.error.text, "lighting none"));
    }
    wire_msg_t l = {.type = WIRE_LIST}, r;
    request(&c, &l, &r);
    ASSERT(r.type == WIRE_JOB_LIST && r.job_list.n == 0);
    wire_msg_clear(&r);
    free(f.obj);
    free(f.mtl);
    peer_free(&c);
    srv_stop(&s);
}

/* The store's own state of job id, read over a connection of our own
 * (WAL: a read is never blocked by a writer's lock). */
static void store_state_of(sqlite3 *db, uint64_t id, char *out, size_t cap)
{
    sqlite3_stmt *s = NULL;
    ASSERT(sqlite3_prepare_v2(db, "SELECT state FROM jobs WHERE id = ?1", -1, &s, NULL) == SQLITE_OK);
    sqlite3_bind_int64(s, 1, (sqlite3_int64)id);
    ASSERT(sqlite3_step(s) == SQLITE_ROW);
    snprintf(out, cap, "%s", (const char *)sqlite3_column_text(s, 0));
    sqlite3_finalize(s);
}

/* Another process holds the store's write lock when a job ends: its
 * outputs cannot be stored and its end cannot be recorded. The job is
 * reported as it is (failed, saying why, and that the store has not
 * recorded it yet), stop and resume say so instead of contradicting the
 * state, and once the lock goes the end is recorded by itself: the store
 * never keeps a job "running" with nothing running it. */
TEST(coord_store_write_failure_at_the_end_not_wedged)
{
    scene_files_t f;
    cornell(&f);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.store_busy_ms = 100;
    srv_start_opts(&s, &o);
    realw_t w;
    realw_start(&w, s.port, "w");
    peer_t c;
    client_open(&c, s.port);
    wire_params_t lp = test_params(0);
    lp.threshold = 1e-12;
    uint64_t id = submit(&c, &f, &lp);
    wait_state(&c, id, pred_iter1);
    sqlite3 *db = NULL;
    ASSERT(sqlite3_open(fx_tmp_path("coord.db"), &db) == SQLITE_OK);
    /* A checkpoint may be being written while the iterations go on: the
     * other process waits for its commit, as any writer would. */
    sqlite3_busy_timeout(db, (int)(DEADLINE_S * 1000));
    ASSERT(sqlite3_exec(db, "BEGIN IMMEDIATE", NULL, NULL, NULL) == SQLITE_OK);
    wire_msg_t m = {.type = WIRE_STOP, .job_id = id}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_JOB_INFO);
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_FAILED);
    ASSERT(strstr(ji.text, "busy") && strstr(ji.text, "not yet recorded in the store"));
    char st[32];
    store_state_of(db, id, st, sizeof st);
    ASSERT(!strcmp(st, "running")); /* what the coordinator makes up for */
    request(&c, &m, &r);            /* stop again */
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    ASSERT(strstr(r.error.text, "is failed, not yet recorded in the store"));
    wire_msg_t rs = {.type = WIRE_RESUME, .job_id = id};
    request(&c, &rs, &r);
    ASSERT(r.type == WIRE_ERROR && strstr(r.error.text, "resume it once the store takes writes again"));
    /* the lock goes: the end is recorded within a retry or two */
    ASSERT(sqlite3_exec(db, "ROLLBACK", NULL, NULL, NULL) == SQLITE_OK);
    double end = rb_now() + DEADLINE_S;
    do {
        usleep(50000);
        store_state_of(db, id, st, sizeof st);
    } while (strcmp(st, "failed") != 0 && rb_now() < end);
    ASSERT(!strcmp(st, "failed"));
    ji = status(&c, id);
    ASSERT(ji.state == WIRE_JOB_FAILED && strstr(ji.text, "busy") && !strstr(ji.text, "not yet recorded"));
    /* and it can be resumed like any failed job */
    request(&c, &rs, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_QUEUED);
    wire_msg_t cancel = {.type = WIRE_CANCEL, .job_id = id};
    request(&c, &cancel, &r);
    ASSERT(r.type == WIRE_JOB_INFO);
    sqlite3_close(db);
    peer_free(&c);
    realw_stop(&w);
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
    free(f.obj);
    free(f.mtl);
}

static int delete_job(peer_t *c, uint64_t id, wire_msg_t *r)
{
    wire_msg_t m = {.type = WIRE_DELETE, .job_id = id};
    request(c, &m, r);
    return r->type == WIRE_JOB_INFO ? 0 : (int)r->error.code;
}

/* A store budget refuses the submit that would pass it (saying what to
 * do), `delete` frees what a finished job held so a submit fits again,
 * and only a finished job can be deleted; a retention deletes the
 * finished jobs past it when the coordinator starts. */
TEST(coord_store_budget_delete_and_retention)
{
    scene_files_t f;
    cornell(&f);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.store_budget = 256 << 10;
    srv_start_opts(&s, &o);
    peer_t c;
    client_open(&c, s.port);
    wire_params_t p = test_params(TEST_MAX_IT);
    /* no worker: the jobs stay queued, and each holds its packed input */
    uint64_t ids[400];
    int n = 0;
    wire_msg_t r;
    for (;;) {
        ASSERT(n < (int)RB_COUNTOF(ids));
        submit_reply(&c, &f, &p, &r);
        if (r.type == WIRE_ERROR)
            break;
        ASSERT(r.type == WIRE_JOB_INFO);
        ids[n++] = r.job_info.job_id;
    }
    ASSERT(n >= 5);
    ASSERT(r.error.code == WIRE_CODE_BUSY && strstr(r.error.text, "budget of 262144 bytes") &&
           strstr(r.error.text, "radbake delete"));
    /* a queued job is not deleted (the first may be preparing already: the
     * last is queued), nor the one being worked on; a cancelled one is,
     * with all it holds */
    ASSERT_EQ(delete_job(&c, ids[n - 1], &r), WIRE_CODE_INVALID);
    ASSERT(strstr(r.error.text, "is queued: only a finished job can be deleted (cancel it first)"));
    ASSERT_EQ(delete_job(&c, ids[0], &r), WIRE_CODE_INVALID);
    ASSERT(strstr(r.error.text, "only a finished job can be deleted"));
    wire_msg_t cancel = {.type = WIRE_CANCEL, .job_id = ids[0]};
    request(&c, &cancel, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_CANCELLED);
    ASSERT_EQ(delete_job(&c, ids[0], &r), 0);
    ASSERT(r.job_info.state == WIRE_JOB_CANCELLED && !strcmp(r.job_info.text, "deleted"));
    wire_msg_t st = {.type = WIRE_STATUS, .job_id = ids[0]};
    request(&c, &st, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_NOT_FOUND);
    ASSERT_EQ(delete_job(&c, ids[0], &r), WIRE_CODE_NOT_FOUND); /* gone */
    /* one more deleted (rows share pages, so one job's delete may free a
     * little less than a job takes): the room they freed takes a job */
    request(&c, &(wire_msg_t){.type = WIRE_CANCEL, .job_id = ids[n - 2]}, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_CANCELLED);
    ASSERT_EQ(delete_job(&c, ids[n - 2], &r), 0);
    uint64_t again = submit(&c, &f, &p);
    ASSERT(again > ids[n - 1]);
    /* cancel two more: finished, so a retention deletes them */
    for (int i = 1; i <= 2; i++) {
        wire_msg_t cm = {.type = WIRE_CANCEL, .job_id = ids[i]};
        request(&c, &cm, &r);
        ASSERT(r.type == WIRE_JOB_INFO);
    }
    peer_free(&c);
    srv_stop(&s);
    usleep(200000);
    coord_opts_t o2 = coord_opts_default();
    o2.retention_days = 1e-6; /* 86 ms */
    srv_start_opts(&s, &o2);
    client_open(&c, s.port);
    double end = rb_now() + DEADLINE_S;
    int gone;
    do {
        usleep(20000);
        wire_msg_t sm = {.type = WIRE_STATUS, .job_id = ids[1]};
        request(&c, &sm, &r);
        gone = r.type == WIRE_ERROR && r.error.code == WIRE_CODE_NOT_FOUND;
        wire_msg_clear(&r);
    } while (!gone && rb_now() < end);
    ASSERT(gone);
    request(&c, &(wire_msg_t){.type = WIRE_STATUS, .job_id = ids[2]}, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_NOT_FOUND);
    ASSERT(!is_final(status(&c, ids[3]).state)); /* not finished: kept */
    peer_free(&c);
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
    free(f.obj);
    free(f.mtl);
}

/* A job's outputs together past the per-job bound fail that job, with
 * the bound in the message; nothing of them is stored. */
TEST(coord_job_outputs_bounded)
{
    scene_files_t f;
    cornell(&f);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.job_bytes_max = 4096;
    srv_start_opts(&s, &o);
    realw_t w;
    realw_start(&w, s.port, "w");
    peer_t c;
    client_open(&c, s.port);
    wire_params_t p = test_params(2);
    uint64_t id = submit(&c, &f, &p);
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_FAILED && strstr(ji.text, "over the per-job bound of 4096"));
    wire_msg_t m = {.type = WIRE_FETCH};
    m.fetch.job_id = id;
    snprintf(m.fetch.file, sizeof m.fetch.file, "patches.csv");
    wire_msg_t r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_ERROR);
    wire_msg_clear(&r);
    peer_free(&c);
    realw_stop(&w);
    srv_stop(&s);
    free(f.obj);
    free(f.mtl);
}

/* A soup of n random triangles (a fixed generator) with Cornell's light
 * above: its portal flow takes seconds (300: ~9 s on 2 cores), a
 * preparation that is still running when a test acts on it. The MTL is
 * Cornell's, under the name submit() gives it. */
static void soup(scene_files_t *f, int n)
{
    size_t cap = 64 + (size_t)n * 128, len = 0;
    char *o = malloc(cap);
    len += (size_t)snprintf(o + len, cap - len,
                            "mtllib CornellBox-Original.mtl\nusemtl light\nv -1 9.9 -1\nv 1 9.9 -1\nv 1 9.9 1\n"
                            "v -1 9.9 1\nf 1 2 3 4\nusemtl floor\n");
    uint64_t x = 12345;
    for (int i = 0; i < n; i++) {
        double c[3];
        for (int a = 0; a < 3; a++) {
            x = x * 6364136223846793005ull + 1442695040888963407ull;
            c[a] = -8 + 16 * (double)(x >> 11) / 9007199254740992.0;
        }
        for (int v = 0; v < 3; v++) {
            double p[3];
            for (int a = 0; a < 3; a++) {
                x = x * 6364136223846793005ull + 1442695040888963407ull;
                p[a] = c[a] - 5 + 10 * (double)(x >> 11) / 9007199254740992.0;
            }
            len += (size_t)snprintf(o + len, cap - len, "v %.6f %.6f %.6f\n", p[0], p[1], p[2]);
        }
        len += (size_t)snprintf(o + len, cap - len, "f %d %d %d\n", 5 + 3 * i, 6 + 3 * i, 7 + 3 * i);
    }
    f->obj = o;
    f->obj_len = len;
    f->mtl = fx_slurp(test_path("scenes/cornell/CornellBox-Original.mtl"), &f->mtl_len);
}

static int pred_preparing(const wire_job_info_t *ji)
{
    return ji->state == WIRE_JOB_PREPARING;
}

/* A submit the coordinator refuses as invalid, saying want. */
static void submit_refused(peer_t *p, const scene_files_t *f, const wire_params_t *params, const char *want)
{
    wire_msg_t r;
    submit_reply(p, f, params, &r);
    ASSERT(r.type == WIRE_ERROR && r.error.code == WIRE_CODE_INVALID);
    if (!strstr(r.error.text, want))
        fprintf(stderr, "refused: %s\nwant: %s\n", r.error.text, want);
    ASSERT(strstr(r.error.text, want) != NULL);
}

/* A job budgets its own preparation within the server's limits: asking
 * for more is refused at submit with both figures; its own timeout and
 * memory budget fail it, naming whose budget it was, and the server goes
 * on with the next job. */
TEST(coord_preparation_budget_set_by_the_job)
{
    scene_files_t f, small;
    soup(&f, 300);
    cornell(&small);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.prepare_timeout_s = 60;
    o.prepare_memory = 64 << 20;
    srv_start_opts(&s, &o);
    peer_t c;
    client_open(&c, s.port);
    wire_params_t p = test_params(2);
    p.patch_size = 0;
    p.prepare_timeout = 61;
    submit_refused(&c, &small, &p, "prepare_timeout 61 s is past this server's limit of 60 s");
    p.prepare_timeout = 0;
    p.prepare_memory = (64 << 20) + 1;
    submit_refused(&c, &small, &p, "prepare_memory 67108865 bytes is past this server's limit of 67108864");
    /* its own deadline, well under the ~9 s the soup's PVS takes */
    p.prepare_memory = 0;
    p.prepare_timeout = 0.5;
    uint64_t id = submit(&c, &f, &p);
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_FAILED);
    ASSERT(strstr(ji.text, "preparation took more than 0.5 s (the job's --prepare-timeout)") != NULL);
    /* its own memory budget: the soup's tree alone passes 1 MiB */
    p.prepare_timeout = 0;
    p.prepare_memory = 1 << 20;
    id = submit(&c, &f, &p);
    ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_FAILED);
    printf("  %s\n", ji.text);
    ASSERT(strstr(ji.text, "memory budget") && strstr(ji.text, "(the job's --prepare-memory 1 MiB)"));
    /* the same budget holds the Cornell box, which then runs */
    realw_t w;
    realw_start(&w, s.port, "w");
    id = submit(&c, &small, &p);
    ASSERT(wait_state(&c, id, pred_final).state == WIRE_JOB_DONE);
    peer_free(&c);
    realw_stop(&w);
    srv_stop(&s);
    free(f.obj);
    free(f.mtl);
    free(small.obj);
    free(small.mtl);
}

/* A preparation stops when its job is cancelled (the PVS flow looks at
 * the flag), instead of holding a thread to its end; one past the
 * server's --prepare-timeout fails its job, saying so. */
TEST(coord_preparation_cancelled_and_timed_out)
{
    scene_files_t f, small;
    soup(&f, 300);
    cornell(&small);
    FILE *log = tmpfile();
    ASSERT(log);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.log = log;
    srv_start_opts(&s, &o);
    peer_t c;
    client_open(&c, s.port);
    wire_params_t p = test_params(2);
    p.patch_size = 0;
    uint64_t id = submit(&c, &f, &p);
    wait_state(&c, id, pred_preparing);
    usleep(300000); /* into the PVS */
    double t0 = rb_now();
    wire_msg_t m = {.type = WIRE_CANCEL, .job_id = id}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_CANCELLED);
    /* the log says the preparation stopped, well before the ~9 s it needs */
    int stopped = 0;
    while (!stopped && rb_now() - t0 < DEADLINE_S) {
        usleep(20000);
        fflush(log);
        long at = ftell(log);
        rewind(log);
        char line[2048];
        while (fgets(line, sizeof line, log))
            stopped |= strstr(line, "its preparation stopped") != NULL;
        fseek(log, at, SEEK_SET);
    }
    double took = rb_now() - t0;
    printf("  cancelled preparation stopped %.2f s after the cancel\n", took);
    ASSERT(stopped && took < 3.0);
    peer_free(&c);
    srv_stop(&s);
    /* the same soup against a 1 s budget: failed, naming the option */
    coord_opts_t o2 = coord_opts_default();
    o2.prepare_timeout_s = 1.0;
    srv_start_opts(&s, &o2);
    client_open(&c, s.port);
    id = submit(&c, &f, &p);
    t0 = rb_now();
    wire_job_info_t ji = wait_state(&c, id, pred_final);
    ASSERT(ji.state == WIRE_JOB_FAILED && strstr(ji.text, "preparation took more than 1 s (radbake-server --prepare-timeout)"));
    ASSERT(rb_now() - t0 < 5.0);
    /* and the server goes on: a small job prepares and runs */
    realw_t w;
    realw_start(&w, s.port, "w");
    wire_params_t sp = test_params(2);
    uint64_t id2 = submit(&c, &small, &sp);
    ASSERT(wait_state(&c, id2, pred_final).state == WIRE_JOB_DONE);
    peer_free(&c);
    realw_stop(&w);
    srv_stop(&s);
    fclose(log);
    free(f.obj);
    free(f.mtl);
    free(small.obj);
    free(small.mtl);
}

/* ---- checkpoints off the loop ---------------------------------------------------- */

#define SLOW_CKPT_MS 400 /* coord_opts_t.test_checkpoint_delay_ms: every checkpoint's commit this much slower */

/* The number after the last "key" in the log (-1 if absent). */
static int log_int_after(FILE *log, const char *key)
{
    fflush(log);
    long at = ftell(log);
    rewind(log);
    char line[2048];
    int v = -1;
    while (fgets(line, sizeof line, log)) {
        const char *q = strstr(line, key);
        if (q)
            v = atoi(q + strlen(key));
    }
    fseek(log, at, SEEK_SET);
    return v;
}

/* The value of "key" after p in a JSON text (NaN if absent). */
static double json_num_after(const char *p, const char *key)
{
    char k[64];
    snprintf(k, sizeof k, "\"%s\"", key);
    const char *q = strstr(p, k);
    if (!q || !(q = strchr(q + strlen(k), ':')))
        return NAN;
    return strtod(q + 1, NULL);
}

/* Job id's checkpoint in the store, over a connection of our own (WAL: it
 * never waits for the writer): its iteration (-1: none) and whether it was
 * created no later than the job's end was recorded (1; 0 if not, or if
 * the job has not ended). */
static int store_ckpt_of(sqlite3 *db, uint64_t id, int *before_end)
{
    sqlite3_stmt *s = NULL;
    ASSERT(sqlite3_prepare_v2(db,
                              "SELECT c.iteration, j.finished IS NOT NULL AND c.created <= j.finished"
                              " FROM checkpoints c JOIN jobs j ON j.id = c.job WHERE c.job = ?1",
                              -1, &s, NULL) == SQLITE_OK);
    sqlite3_bind_int64(s, 1, (sqlite3_int64)id);
    int it = -1, rc = sqlite3_step(s);
    ASSERT(rc == SQLITE_ROW || rc == SQLITE_DONE);
    if (rc == SQLITE_ROW) {
        it = sqlite3_column_int(s, 0);
        if (before_end)
            *before_end = sqlite3_column_int(s, 1);
    }
    sqlite3_finalize(s);
    return it;
}

static sqlite3 *store_reader(void)
{
    sqlite3 *db = NULL;
    ASSERT(sqlite3_open_v2(fx_tmp_path("coord.db"), &db, SQLITE_OPEN_READONLY, NULL) == SQLITE_OK);
    sqlite3_busy_timeout(db, (int)(DEADLINE_S * 1000));
    return db;
}

/* Wait until a checkpoint of job id is being written: until one lands
 * (the store's changes), then two iterations more. A checkpoint is due
 * every iteration, so the first after_apply after the landing started the
 * next write, which takes SLOW_CKPT_MS. Returns the live iteration. */
static int wait_ckpt_in_flight(peer_t *c, sqlite3 *db, uint64_t id)
{
    double end = rb_now() + DEADLINE_S;
    int ck0 = store_ckpt_of(db, id, NULL), landed = -1;
    for (;;) {
        wire_job_info_t ji = status(c, id);
        if (is_final(ji.state))
            fprintf(stderr, "job %llu: ended (state %d, iteration %d, '%s') before a checkpoint was seen in flight\n",
                    (unsigned long long)id, ji.state, ji.iteration, ji.text);
        ASSERT(!is_final(ji.state));
        if (landed < 0 && store_ckpt_of(db, id, NULL) != ck0)
            landed = ji.iteration;
        if (landed >= 0 && ji.iteration >= landed + 2)
            return ji.iteration;
        ASSERT(rb_now() < end);
        usleep(5000);
    }
}

/* A checkpoint's write no longer holds the loop: with every commit made
 * SLOW_CKPT_MS slower and a checkpoint due every iteration, iterations go
 * on while one is written (the checkpoints the store holds, one after
 * another, lie several iterations apart; with a blocking write they would
 * be consecutive), the writer's time is what the 3% rule counts
 * (checkpoint_s), the serial part leaves it out (coordinator_s_per_iteration),
 * and the bake is the same bits as the in-process solve. */
TEST(coord_checkpoint_written_while_iterating)
{
    const int its = 24;
    scene_files_t f;
    cornell(&f);
    wire_params_t p = test_params(its);
    size_t ref_len;
    uint8_t *ref = reference(&f, &p, its, &ref_len);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.test_checkpoint_delay_ms = SLOW_CKPT_MS;
    o.checkpoint_interval_s = 1e-6; /* due after every iteration */
    srv_start_opts(&s, &o);
    fake_t w;
    fake_start(&w, s.port, "w", 0);
    peer_t c;
    client_open(&c, s.port);
    sqlite3 *db = store_reader();
    uint64_t id = submit(&c, &f, &p);
    /* the checkpoints as they land (each stays SLOW_CKPT_MS at least) */
    int seen[64], nseen = 0, gap = 0;
    wire_job_info_t ji;
    double end = rb_now() + DEADLINE_S;
    do {
        int ck = store_ckpt_of(db, id, NULL);
        if (ck >= 0 && (nseen == 0 || ck != seen[nseen - 1]) && nseen < 64) {
            if (nseen > 0)
                gap = RB_MAX(gap, ck - seen[nseen - 1]);
            seen[nseen++] = ck;
        }
        ji = status(&c, id);
        ASSERT(rb_now() < end);
        usleep(10000);
    } while (!is_final(ji.state));
    ASSERT(ji.state == WIRE_JOB_DONE && ji.iteration == its);
    printf("  %d iterations; checkpoints landed at", its);
    for (int i = 0; i < nseen; i++)
        printf(" %d", seen[i]);
    printf("\n");
    /* more than one iteration went by during one write */
    ASSERT(gap >= 3);
    int before_end = 0;
    ASSERT_EQ(store_ckpt_of(db, id, &before_end), its);
    ASSERT(before_end); /* the final state landed before the job's end was recorded */
    size_t len;
    uint8_t *got = fetch(&c, id, "patches.csv", &len, NULL);
    ASSERT(got && len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    char *rep = (char *)fetch(&c, id, "report.json", &len, NULL);
    rep = realloc(rep, len + 1);
    rep[len] = 0;
    const char *svc = strstr(rep, "\"service\"");
    ASSERT(svc);
    long long k = json_int_after(svc, "checkpoints");
    double ck_s = json_num_after(svc, "checkpoint_s"), serial = json_num_after(svc, "coordinator_s_per_iteration");
    printf("  %lld checkpoints, %.3f s writing them; serial part %.2f ms per iteration\n", k, ck_s, serial * 1e3);
    ASSERT(k >= 2 && k <= its / 2);
    ASSERT(ck_s >= 0.9 * (double)k * SLOW_CKPT_MS / 1000.0);
    ASSERT(serial * its < SLOW_CKPT_MS / 1000.0); /* the whole run's serial part is less than one write */
    free(rep);
    sqlite3_close(db);
    peer_free(&c);
    fake_stop(&w);
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
    free(ref);
    free(f.obj);
    free(f.mtl);
}

/* A run that ends with a checkpoint in flight ends with its newest state
 * written, and a resume continues from exactly there to the same bits:
 *  - Stop: the job's final checkpoint is its stopping iteration, created
 *    before its end was recorded; its outputs are that iteration's, and
 *    resumed to two more iterations it ends where the in-process solve does;
 *  - a graceful stop of the coordinator: it waits for the write in flight
 *    and then writes the state reached; the next start resumes from that
 *    iteration (not an older one) and ends bit-identical;
 *  - Cancel: the job is cancelled, the store consistent. */
TEST(coord_checkpoint_in_flight_at_the_end)
{
    scene_files_t f;
    cornell(&f);
    FILE *log = tmpfile();
    ASSERT(log);
    srv_t s;
    coord_opts_t o = coord_opts_default();
    o.test_checkpoint_delay_ms = SLOW_CKPT_MS;
    o.checkpoint_interval_s = 1e-6;
    o.log = log;
    srv_start_opts(&s, &o);
    fake_t w;
    fake_start(&w, s.port, "w", 0);
    peer_t c;
    client_open(&c, s.port);
    sqlite3 *db = store_reader();

    /* Stop */
    wire_params_t lp = test_params(0);
    lp.threshold = 1e-9;
    uint64_t a = submit(&c, &f, &lp);
    wait_ckpt_in_flight(&c, db, a);
    wire_msg_t m = {.type = WIRE_STOP, .job_id = a}, r;
    request(&c, &m, &r);
    ASSERT(r.type == WIRE_JOB_INFO);
    wire_job_info_t ji = wait_state(&c, a, pred_final);
    ASSERT(ji.state == WIRE_JOB_STOPPED);
    int stopped_at = ji.iteration, before_end = 0;
    ASSERT_EQ(store_ckpt_of(db, a, &before_end), stopped_at);
    ASSERT(before_end);
    size_t len, ref_len;
    uint8_t *got = fetch(&c, a, "patches.csv", &len, NULL);
    lp.max_iterations = stopped_at;
    uint8_t *ref = reference(&f, &lp, stopped_at, &ref_len);
    ASSERT(got && len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);
    wire_msg_t rs = {.type = WIRE_RESUME, .job_id = a, .ref_max_iterations = stopped_at + 2};
    request(&c, &rs, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_QUEUED);
    ji = wait_state(&c, a, pred_final);
    ASSERT(ji.state == WIRE_JOB_DONE && ji.iteration == stopped_at + 2);
    ASSERT_EQ(log_int_after(log, "resumes from its checkpoint at iteration "), stopped_at);
    got = fetch(&c, a, "patches.csv", &len, NULL);
    lp.max_iterations = stopped_at + 2;
    ref = reference(&f, &lp, stopped_at + 2, &ref_len);
    ASSERT(got && len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);

    /* a graceful stop of the coordinator */
    const int its = 60; /* past the first checkpoint's landing (SLOW_CKPT_MS) and two more */
    wire_params_t p = test_params(its);
    uint64_t b = submit(&c, &f, &p);
    int live = wait_ckpt_in_flight(&c, db, b);
    peer_free(&c);
    double t0 = rb_now();
    srv_stop(&s);
    double took = rb_now() - t0;
    fake_stop(&w);
    int at = log_int_after(log, "checkpointed at iteration ");
    printf("  Stop at iteration %d; graceful stop at iteration %d (at least %d), %.2f s to stop\n", stopped_at, at,
           live, took);
    ASSERT(at >= live);
    ASSERT(took >= 1.5 * SLOW_CKPT_MS / 1000.0); /* the rest of the write in flight, then its own */
    ASSERT_EQ(store_ckpt_of(db, b, NULL), at);   /* the newest state, not the one that was in flight */
    char st[32];
    store_state_of(db, b, st, sizeof st);
    ASSERT(!strcmp(st, "running"));
    integrity(fx_tmp_path("coord.db"));
    srv_start_opts(&s, &o);
    fake_start(&w, s.port, "w2", 0);
    client_open(&c, s.port);
    ji = wait_state(&c, b, pred_final);
    ASSERT(ji.state == WIRE_JOB_DONE && ji.iteration == its);
    ASSERT_EQ(log_int_after(log, "resumes from its checkpoint at iteration "), at);
    got = fetch(&c, b, "patches.csv", &len, NULL);
    ref = reference(&f, &p, its, &ref_len);
    ASSERT(got && len == ref_len && memcmp(got, ref, len) == 0);
    free(got);
    free(ref);

    /* Cancel */
    lp.max_iterations = 0;
    uint64_t d = submit(&c, &f, &lp);
    wait_ckpt_in_flight(&c, db, d);
    wire_msg_t cancel = {.type = WIRE_CANCEL, .job_id = d};
    request(&c, &cancel, &r);
    ASSERT(r.type == WIRE_JOB_INFO && r.job_info.state == WIRE_JOB_CANCELLED);
    store_state_of(db, d, st, sizeof st);
    ASSERT(!strcmp(st, "cancelled"));

    sqlite3_close(db);
    peer_free(&c);
    fake_stop(&w);
    srv_stop(&s);
    integrity(fx_tmp_path("coord.db"));
    fclose(log);
    free(f.obj);
    free(f.mtl);
}
