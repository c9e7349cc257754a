/*
 * coord.c - the coordinator's frame: options, the listening socket, the
 * connections (conn.c) and what clients ask (Submit, Status, List,
 * Workers, Stop, Cancel, Resume, Fetch). The job being run lives in
 * coord_job.c.
 *
 * Everything runs on the loop's thread; only store-free work (preparing a
 * scene, writing outputs, rendering a preview) goes to uv work threads,
 * and the running job's checkpoints, which a work thread writes through a
 * connection of its own (c->ck_store, coord_ckpt.c). Replies to requests
 * that change a job are sent after the store commit.
 */
#include "coord_int.h"

#include "wire_peer.h"

#include <errno.h>
#include <netdb.h>
#include <stdarg.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "params.h"

#define FETCH_CHUNK (1u << 20)       /* bytes of file data per FetchChunk */
#define FETCH_QUEUE (2u << 20)       /* keep at most this much queued per client */
#define COORD_PENDING_PER_ADDR 32    /* connections in their handshake from one address */

coord_opts_t coord_opts_default(void)
{
    coord_opts_t o;
    memset(&o, 0, sizeof o);
    o.listen = "127.0.0.1:7733";
    o.db = "radbake.db";
    o.heartbeat_ms = 1000;
    o.worker_timeout_ms = 5000;
    o.iteration_timeout_s = 600;
    o.client_idle_ms = 600000;
    o.max_conns = 1024;
    return o;
}

void coord__log(struct coord *c, const char *fmt, ...)
{
    if (c->o.quiet)
        return;
    FILE *f = c->o.log ? c->o.log : stderr;
    char msg[1200];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(msg, sizeof msg, fmt, ap);
    va_end(ap);
    fprintf(f, "radbake-server: %s\n", msg);
    fflush(f);
}

conn_t *coord__find(struct coord *c, uint64_t session)
{
    for (int i = 0; i < c->nconns; i++)
        if (c->conns[i]->session == session)
            return c->conns[i];
    return NULL;
}

static void send_error(conn_t *conn, wire_code_t code, uint64_t job_id, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
static void send_error(conn_t *conn, wire_code_t code, uint64_t job_id, const char *fmt, ...)
{
    wire_msg_t m = {.type = WIRE_ERROR};
    m.error.code = code;
    m.error.job_id = job_id;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(m.error.text, sizeof m.error.text, fmt, ap);
    va_end(ap);
    conn_send(conn, &m, NULL);
}

/* ---- fetch ------------------------------------------------------------------ */

static void fetch_reset(coord_client_t *cl)
{
    for (int i = 0; i < cl->nnames; i++)
        free(cl->names[i]);
    free(cl->names);
    free(cl->data);
    cl->names = NULL;
    cl->data = NULL;
    cl->nnames = cl->next = 0;
    cl->len = cl->off = 0;
    cl->fetching = cl->started = 0;
}

void coord__fetch_pump(struct coord *c, coord_client_t *cl)
{
    conn_t *conn = cl->conn;
    while (cl->fetching && !conn->closing && conn->write_pending < FETCH_QUEUE) {
        if (!cl->data) {
            void *d = NULL;
            size_t len = 0;
            rb_err_t err;
            if (store_result_get(c->store, (int64_t)cl->job_id, cl->names[cl->next], &d, &len, &err) < 0) {
                send_error(conn, WIRE_CODE_INTERNAL, cl->job_id, "%s", err.msg);
                fetch_reset(cl);
                return;
            }
            cl->data = d ? d : rb_malloc(1);
            cl->len = len;
            cl->off = 0;
            cl->started = 0;
        }
        size_t n = cl->len - cl->off < FETCH_CHUNK ? cl->len - cl->off : FETCH_CHUNK;
        wire_msg_t m = {.type = WIRE_FETCH_CHUNK};
        wire_fetch_chunk_t *fc = &m.fetch_chunk;
        fc->job_id = cl->job_id;
        snprintf(fc->file, sizeof fc->file, "%s", cl->names[cl->next]);
        fc->offset = cl->off;
        fc->total_size = cl->len;
        fc->data = cl->data + cl->off;
        fc->len = n;
        fc->eof = cl->off + n == cl->len;
        fc->done = fc->eof && cl->next + 1 == cl->nnames;
        if (conn_send(conn, &m, NULL) < 0)
            return;
        cl->off += n;
        if (fc->eof) {
            free(cl->data);
            cl->data = NULL;
            if (++cl->next == cl->nnames)
                fetch_reset(cl);
        }
    }
}

void coord__send_file(struct coord *c, conn_t *conn, uint64_t job_id, const char *name, void *data, size_t len)
{
    coord_client_t *cl = conn->user;
    if (!cl || cl->fetching) {
        free(data);
        return;
    }
    cl->fetching = 1;
    cl->job_id = job_id;
    cl->names = rb_malloc(sizeof *cl->names);
    cl->names[0] = rb_strdup(name);
    cl->nnames = 1;
    cl->next = 0;
    cl->data = data ? data : rb_malloc(1);
    cl->len = len;
    cl->off = 0;
    coord__fetch_pump(c, cl);
}

static void do_fetch(struct coord *c, coord_client_t *cl, const wire_fetch_t *f)
{
    conn_t *conn = cl->conn;
    rb_err_t err;
    store_job_t j = {0};
    if (cl->fetching) {
        send_error(conn, WIRE_CODE_INVALID, f->job_id, "a Fetch is already in progress on this connection");
        return;
    }
    if (store_job_get(c->store, (int64_t)f->job_id, &j, &err) < 0) {
        send_error(conn, WIRE_CODE_NOT_FOUND, f->job_id, "no job %llu", (unsigned long long)f->job_id);
        return;
    }
    if (strcmp(f->file, "preview.png") == 0 && coord__run_preview(c, conn, (int64_t)f->job_id)) {
        store_job_clear(&j);
        return;
    }
    char **names = NULL;
    int n = 0;
    if (store_result_names(c->store, (int64_t)f->job_id, &names, &n, &err) < 0) {
        send_error(conn, WIRE_CODE_INTERNAL, f->job_id, "%s", err.msg);
        store_job_clear(&j);
        return;
    }
    if (n == 0) {
        send_error(conn, WIRE_CODE_INVALID, f->job_id, "job %llu has no results (it is %s)",
                   (unsigned long long)f->job_id, store_state_name(j.state));
        free(names);
        store_job_clear(&j);
        return;
    }
    store_job_clear(&j);
    if (f->file[0]) {
        int k = 0;
        while (k < n && strcmp(names[k], f->file) != 0)
            k++;
        if (k == n) {
            send_error(conn, WIRE_CODE_NOT_FOUND, f->job_id, "job %llu has no file %s", (unsigned long long)f->job_id,
                       f->file);
            for (int i = 0; i < n; i++)
                free(names[i]);
            free(names);
            return;
        }
        for (int i = 0; i < n; i++)
            if (i != k)
                free(names[i]);
        names[0] = names[k];
        n = 1;
    }
    cl->fetching = 1;
    cl->job_id = f->job_id;
    cl->names = names;
    cl->nnames = n;
    cl->next = 0;
    coord__fetch_pump(c, cl);
}

/* ---- requests ---------------------------------------------------------------- */

static void reply_info(struct coord *c, conn_t *conn, int64_t id)
{
    wire_msg_t m = {.type = WIRE_JOB_INFO};
    rb_err_t err;
    if (coord__job_info(c, id, &m.job_info, &err) < 0) {
        send_error(conn, WIRE_CODE_NOT_FOUND, (uint64_t)id, "no job %lld", (long long)id);
        return;
    }
    conn_send(conn, &m, NULL);
}

static void do_submit(struct coord *c, conn_t *conn, const wire_submit_t *s)
{
    /* The light step's options mean nothing to a scene that is not a
     * compiled level: refused, not ignored, so a job is never baked
     * differently from what was asked. */
    if (s->format != WIRE_FORMAT_BSP && wire_params_level_any(&s->params)) {
        send_error(conn, WIRE_CODE_INVALID, 0,
                   "%s: physical, bounce_scale, dirt*, minlight, bspx and no_lit are for a compiled level "
                   "(.bsp) only",
                   s->scene_name);
        return;
    }
    if (s->format == WIRE_FORMAT_BSP && s->params.lighting == BAKE_LIGHTING_NONE) {
        send_error(conn, WIRE_CODE_INVALID, 0, "%s: lighting none: a compiled level's output is its lightmaps",
                   s->scene_name);
        return;
    }
    /* A job may budget its preparation more tightly than this server,
     * never more loosely: refused with both figures, not cut silently. */
    if (s->params.prepare_timeout > c->o.prepare_timeout_s) {
        send_error(conn, WIRE_CODE_INVALID, 0,
                   "%s: prepare_timeout %g s is past this server's limit of %g s (radbake-server --prepare-timeout)",
                   s->scene_name, s->params.prepare_timeout, c->o.prepare_timeout_s);
        return;
    }
    if (s->params.prepare_memory > (uint64_t)c->o.prepare_memory) {
        send_error(conn, WIRE_CODE_INVALID, 0,
                   "%s: prepare_memory %llu bytes is past this server's limit of %lld (radbake-server "
                   "--prepare-memory)",
                   s->scene_name, (unsigned long long)s->params.prepare_memory, (long long)c->o.prepare_memory);
        return;
    }
    wire_params_t p = s->params;
    job_file_t *extra = rb_calloc((size_t)RB_MAX(s->nextra, 1), sizeof *extra);
    for (int i = 0; i < s->nextra; i++)
        extra[i] = (job_file_t){.name = s->extra[i].name, .data = s->extra[i].data, .len = s->extra[i].len};
    /* The tracer is fixed at submission, so a restart on another build (or
     * a worker) can only use the same one or refuse. */
    p.trace = wire_trace_code(wire_trace_backend(s->params.trace));
    job_input_t in = {
        .scene = s->scene, .scene_len = s->scene_len, .scene_name = s->scene_name,
        .format = s->format == WIRE_FORMAT_MAP ? JOB_FORMAT_MAP : s->format == WIRE_FORMAT_BSP ? JOB_FORMAT_BSP : JOB_FORMAT_OBJ,
        .extra = extra, .nextra = s->nextra, .lights = s->lights, .nlights = s->nlights,
        .threads = 0,
    };
    /* The prepare-side parameters live in the packed job only; the params
     * text keeps the rest (docs/store.md). */
    wire_params_to_job_input(&p, &in);
    size_t blen = 0;
    void *blob = job_input_pack(&in, &blen);
    char hash[65];
    job_hash(&in, hash);
    free(extra);
    char text[PARAMS_TEXT_MAX];
    rb_err_t err;
    int64_t id = 0;
    int rc = params_format(&p, text, sizeof text);
    if (rc >= 0) {
        store_submit_t sub = {.job = blob, .job_len = blen, .scene_name = s->scene_name, .job_hash = hash,
                              .params = text};
        rc = store_job_submit(c->store, &sub, &id, &err);
    } else {
        rb_err_set(&err, rc, "parameters too long");
    }
    free(blob);
    if (rc < 0) {
        send_error(conn, rc == RB_ELIMIT ? WIRE_CODE_BUSY : WIRE_CODE_INTERNAL, 0, "cannot store the job: %s", err.msg);
        return;
    }
    coord__log(c, "job %lld submitted: %s (%zu bytes) by %s", (long long)id, s->scene_name, s->scene_len, conn->peer);
    reply_info(c, conn, id);
    coord__kick(c);
}

static int is_final(store_state_t s)
{
    return s == STORE_DONE || s == STORE_STOPPED || s == STORE_FAILED || s == STORE_CANCELLED;
}

static void do_jobref(struct coord *c, conn_t *conn, const wire_msg_t *m)
{
    int64_t id = (int64_t)m->job_id;
    store_job_t j = {0};
    rb_err_t err;
    if (store_job_get(c->store, id, &j, &err) < 0) {
        send_error(conn, WIRE_CODE_NOT_FOUND, m->job_id, "no job %llu", (unsigned long long)m->job_id);
        return;
    }
    store_state_t st = j.state;
    const pending_state_t *pend = coord__pending(c, id);
    if (pend) {
        /* It has ended; only the store does not know yet. */
        send_error(conn, WIRE_CODE_INVALID, m->job_id,
                   "job %lld is %s, not yet recorded in the store (retrying every second: %s); %s", (long long)id,
                   store_state_name(pend->to), pend->why,
                   m->type == WIRE_RESUME ? "resume it once the store takes writes again" : "nothing to do");
        store_job_clear(&j);
        return;
    }
    if (m->type == WIRE_DELETE) {
        wire_job_info_t ji;
        if (c->run && c->run->id == id) {
            send_error(conn, WIRE_CODE_INVALID, m->job_id, "job %lld is %s: only a finished job can be deleted (cancel or stop it first)",
                       (long long)id, store_state_name(st));
        } else if (coord__job_info(c, id, &ji, &err) < 0 || store_job_delete(c->store, id, &err) < 0) {
            send_error(conn, WIRE_CODE_INVALID, m->job_id, "%s", err.msg);
        } else {
            coord__log(c, "job %lld deleted (it was %s) by %s", (long long)id, store_state_name(st), conn->peer);
            snprintf(ji.text, sizeof ji.text, "deleted");
            wire_msg_t r = {.type = WIRE_JOB_INFO, .job_info = ji};
            conn_send(conn, &r, NULL);
        }
        store_job_clear(&j);
        return;
    }
    if (m->type == WIRE_STOP) {
        if (!coord__run_stop(c, id)) {
            send_error(conn, WIRE_CODE_INVALID, m->job_id, "job %lld is %s: only a preparing or running job can be stopped%s",
                       (long long)id, store_state_name(st), st == STORE_QUEUED ? " (Cancel removes a queued one)" : "");
            store_job_clear(&j);
            return;
        }
    } else if (m->type == WIRE_CANCEL) {
        if (!coord__run_cancel(c, id)) {
            if (st != STORE_QUEUED) {
                send_error(conn, WIRE_CODE_INVALID, m->job_id, "job %lld is %s: nothing to cancel", (long long)id,
                           store_state_name(st));
                store_job_clear(&j);
                return;
            }
            if (store_job_set_state(c->store, id, STORE_CANCELLED, NULL, &err) < 0) {
                send_error(conn, WIRE_CODE_INTERNAL, m->job_id, "%s", err.msg);
                store_job_clear(&j);
                return;
            }
            coord__log(c, "job %lld cancelled while queued", (long long)id);
        }
    } else if (m->type == WIRE_RESUME) {
        if (!is_final(st) || (c->run && c->run->id == id)) {
            send_error(conn, WIRE_CODE_INVALID, m->job_id, "job %lld is %s: only a done, stopped, failed or cancelled job can be resumed",
                       (long long)id, store_state_name(st));
            store_job_clear(&j);
            return;
        }
        wire_params_t p;
        char text[PARAMS_TEXT_MAX];
        int rc = params_parse(j.params, &p, &err);
        if (rc == 0) {
            if (m->ref_threshold > 0)
                p.threshold = m->ref_threshold;
            if (m->ref_max_iterations > 0)
                p.max_iterations = m->ref_max_iterations;
            rc = params_format(&p, text, sizeof text);
            if (rc < 0)
                rb_err_set(&err, rc, "parameters too long");
        }
        if (rc >= 0)
            rc = store_job_resume(c->store, id, text, &err);
        if (rc < 0) {
            send_error(conn, WIRE_CODE_INTERNAL, m->job_id, "cannot resume job %lld: %s", (long long)id, err.msg);
            store_job_clear(&j);
            return;
        }
        coord__log(c, "job %lld resumed (threshold %g, max iterations %d)", (long long)id, p.threshold, p.max_iterations);
        coord__kick(c);
    }
    store_job_clear(&j);
    reply_info(c, conn, id);
}

static void do_list(struct coord *c, conn_t *conn)
{
    int64_t *ids = NULL;
    int n = 0;
    rb_err_t err;
    if (store_job_list(c->store, &ids, &n, &err) < 0) {
        send_error(conn, WIRE_CODE_INTERNAL, 0, "%s", err.msg);
        return;
    }
    wire_msg_t m = {.type = WIRE_JOB_LIST};
    int cap = n < WIRE_MAX_LIST ? n : WIRE_MAX_LIST;
    m.job_list.jobs = rb_calloc((size_t)RB_MAX(cap, 1), sizeof *m.job_list.jobs);
    for (int i = n - 1; i >= 0 && m.job_list.n < cap; i--)
        if (coord__job_info(c, ids[i], &m.job_list.jobs[m.job_list.n], &err) == 0)
            m.job_list.n++;
    free(ids);
    long rc = conn_send(conn, &m, NULL);
    (void)rc;
    wire_msg_clear(&m);
}

static void do_workers(struct coord *c, conn_t *conn)
{
    wire_msg_t m = {.type = WIRE_WORKER_LIST};
    m.worker_list.workers = rb_calloc((size_t)RB_MAX(c->nconns, 1), sizeof *m.worker_list.workers);
    for (int i = 0; i < c->nconns && m.worker_list.n < WIRE_MAX_LIST; i++) {
        conn_t *k = c->conns[i];
        coord_worker_t *w = k->user;
        if (!k->open || k->closing || k->role != WIRE_ROLE_WORKER || !w)
            continue;
        wire_worker_info_t *wi = &m.worker_list.workers[m.worker_list.n++];
        snprintf(wi->name, sizeof wi->name, "%s", k->name);
        wi->state = !w->job_id ? WIRE_WORKER_IDLE : w->ready ? WIRE_WORKER_RUNNING : WIRE_WORKER_LOADING;
        wi->job_id = w->failed ? 0 : w->job_id;
        if (w->failed)
            wi->state = WIRE_WORKER_IDLE;
        wi->threads = k->threads;
        wi->session = k->session;
    }
    conn_send(conn, &m, NULL);
    wire_msg_clear(&m);
}

static void client_msg(struct coord *c, conn_t *conn, wire_msg_t *m)
{
    coord_client_t *cl = conn->user;
    switch (m->type) {
    case WIRE_SUBMIT: do_submit(c, conn, &m->submit); break;
    case WIRE_STATUS: reply_info(c, conn, (int64_t)m->job_id); break;
    case WIRE_STOP:
    case WIRE_CANCEL:
    case WIRE_DELETE:
    case WIRE_RESUME: do_jobref(c, conn, m); break;
    case WIRE_LIST: do_list(c, conn); break;
    case WIRE_WORKERS: do_workers(c, conn); break;
    case WIRE_FETCH: do_fetch(c, cl, &m->fetch); break;
    case WIRE_ERROR: conn_fail(conn, 0, "client sent Error: %s", m->error.text); break;
    default: conn_fail(conn, WIRE_CODE_PROTOCOL, "unexpected %s from a client", wire_type_name(m->type)); break;
    }
}

/* ---- the reduction tree: can a worker's listener be reached? -------------------- */

void coord__peer_addr(const conn_t *conn, int port, char *out, size_t cap)
{
    /* an IPv6 address is bracketed (wire_parse_hostport) */
    snprintf(out, cap, strchr(conn->addr, ':') ? "[%s]:%d" : "%s:%d", conn->addr, port);
}

typedef struct probe {
    uv_work_t req;
    struct coord *c;
    uint64_t session;
    char addr[WIRE_MAX_PEER_ADDR + 1];
    int ok;
    rb_err_t err;
} probe_t;

static void probe_work(uv_work_t *req)
{
    probe_t *p = req->data;
    int fd = wire_peer_connect(p->addr, COORD_PROBE_MS, &p->err);
    p->ok = fd >= 0;
    if (fd >= 0)
        close(fd);
}

static void probe_done(uv_work_t *req, int status)
{
    probe_t *p = req->data;
    conn_t *conn = coord__find(p->c, p->session);
    coord_worker_t *w = conn && conn->open && !conn->closing && conn->role == WIRE_ROLE_WORKER ? conn->user : NULL;
    if (w && p->ok && status == 0)
        w->peer_port = conn->peer_port;
    else if (w)
        coord__log(p->c, "%s (session %llu): worker \"%s\": its peer listener %s cannot be reached from here (%s): "
                   "its results come straight here", conn->peer, (unsigned long long)conn->session, conn->name,
                   p->addr, status == 0 ? p->err.msg : "cancelled");
    free(p);
}

/* A worker becomes a tree node only once its listener answered a connect
 * from here at the address its children will use: a listener bound
 * elsewhere, or a firewall between, would cost every iteration its
 * children's waits. (A firewall between two workers alone shows in the
 * tree itself: coord_job.c demotes a parent its children cannot reach.) */
static void probe_start(struct coord *c, conn_t *conn)
{
    probe_t *p = rb_calloc(1, sizeof *p);
    p->req.data = p;
    p->c = c;
    p->session = conn->session;
    coord__peer_addr(conn, conn->peer_port, p->addr, sizeof p->addr);
    if (uv_queue_work(&c->loop, &p->req, probe_work, probe_done) < 0)
        free(p);
}

/* ---- connections ------------------------------------------------------------- */

static void on_open(void *ud, conn_t *conn)
{
    struct coord *c = ud;
    if (conn->role == WIRE_ROLE_WORKER) {
        coord_worker_t *w = rb_calloc(1, sizeof *w);
        w->conn = conn;
        conn->user = w;
        if (c->o.reduce == COORD_REDUCE_TREE && conn->peer_port > 0)
            probe_start(c, conn); /* w->peer_port once it answers */
        coord__log(c, "%s (session %llu): worker \"%s\" joined, %d threads", conn->peer,
                   (unsigned long long)conn->session, conn->name, conn->threads);
        coord__worker_open(c, conn);
    } else {
        coord_client_t *cl = rb_calloc(1, sizeof *cl);
        cl->conn = conn;
        conn->user = cl;
    }
}

static void on_msg(void *ud, conn_t *conn, wire_msg_t *m, size_t bytes)
{
    struct coord *c = ud;
    if (c->stopping)
        return;
    if (conn->role == WIRE_ROLE_WORKER)
        coord__worker_msg(c, conn, m, bytes);
    else
        client_msg(c, conn, m);
}

static void on_drain(void *ud, conn_t *conn)
{
    struct coord *c = ud;
    if (conn->role == WIRE_ROLE_CLIENT && conn->user)
        coord__fetch_pump(c, conn->user);
}

static void on_closed(void *ud, conn_t *conn)
{
    struct coord *c = ud;
    for (int i = 0; i < c->nconns; i++)
        if (c->conns[i] == conn) {
            c->conns[i] = c->conns[--c->nconns];
            break;
        }
    if (!conn->user)
        return;
    if (conn->open && conn->role == WIRE_ROLE_WORKER) {
        coord_worker_t *w = conn->user;
        if (!c->stopping)
            coord__worker_gone(c, conn);
        free(w->fifo);
        free(w);
    } else {
        coord_client_t *cl = conn->user;
        fetch_reset(cl);
        free(cl);
    }
    conn->user = NULL;
}

static void on_connection(uv_stream_t *server, int status)
{
    struct coord *c = server->data;
    if (status < 0 || c->stopping)
        return;
    conn_t *conn = conn_accept(&c->loop, server, &c->ccfg, ++c->next_session);
    if (!conn)
        return;
    /* Connections still in their handshake may hold at most 3/4 of the
     * slots, and COORD_PENDING_PER_ADDR from one address; past that, or
     * when every slot is taken, the oldest of them makes room. A real peer
     * finishes its handshake in milliseconds, so what is dropped is what
     * sat idle longest: sockets opened and left silent cannot lock out
     * the workers and clients that authenticate. */
    int pending = 0, from_addr = 0;
    conn_t *oldest = NULL, *oldest_here = NULL;
    for (int i = 0; i < c->nconns; i++) {
        conn_t *o = c->conns[i];
        if (o->open || o->closing)
            continue;
        pending++;
        if (!oldest || o->opened_ms < oldest->opened_ms)
            oldest = o;
        if (!strcmp(o->addr, conn->addr)) {
            from_addr++;
            if (!oldest_here || o->opened_ms < oldest_here->opened_ms)
                oldest_here = o;
        }
    }
    /* Closed at once (not after a grace for an Error): a flood of
     * connections must not pile up closing ones. */
    conn_t *evict = from_addr >= COORD_PENDING_PER_ADDR ? oldest_here
                    : oldest && (pending >= c->o.max_conns - c->o.max_conns / 4 || c->nconns >= c->o.max_conns)
                        ? oldest
                        : NULL;
    if (evict) {
        conn_log(evict, "handshake not done, and more connections %s: dropped",
                 evict == oldest_here && from_addr >= COORD_PENDING_PER_ADDR ? "from its address" : "waiting");
        conn_close_now(evict);
    } else if (c->nconns >= c->o.max_conns) {
        conn_fail(conn, WIRE_CODE_BUSY, "too many connections (%d)", c->o.max_conns);
        return;
    }
    if (c->nconns == c->cap_conns)
        rb_grow(&c->conns, &c->cap_conns, c->nconns + 1, sizeof *c->conns);
    c->conns[c->nconns++] = conn;
}

/* ---- life -------------------------------------------------------------------- */

/* Finished jobs past the retention go, with all they hold. */
static void on_retention(uv_timer_t *t)
{
    struct coord *c = t->data;
    int n = 0;
    rb_err_t err;
    if (store_jobs_expire(c->store, c->o.retention_days * 86400.0, &n, &err) < 0)
        coord__log(c, "retention: %s", err.msg);
    else if (n > 0)
        coord__log(c, "retention: %d finished job%s older than %g days deleted", n, n == 1 ? "" : "s",
                   c->o.retention_days);
}

static void on_async(uv_async_t *a)
{
    struct coord *c = a->data;
    if (c->stopping)
        return;
    c->stopping = 1;
    coord__log(c, "stopping");
    coord__run_shutdown(c);
    for (int i = 0; i < c->nconns; i++)
        conn_close_now(c->conns[i]);
    uv_close((uv_handle_t *)&c->tcp, NULL);
    uv_close((uv_handle_t *)&c->async, NULL);
    uv_close((uv_handle_t *)&c->iter_timer, NULL);
    uv_close((uv_handle_t *)&c->pend_timer, NULL);
    uv_close((uv_handle_t *)&c->retention_timer, NULL);
    uv_close((uv_handle_t *)&c->kick, NULL);
    for (int i = 0; i < c->npend; i++) /* the store keeps them running: the next start recovers them */
        coord__log(c, "job %lld: its end (%s) was never recorded; the next start recovers it", (long long)c->pend[i].id,
                   store_state_name(c->pend[i].to));
}

static int parse_listen(const char *s, char *host, size_t cap, int *port, rb_err_t *err)
{
    const char *colon = strrchr(s, ':');
    if (!colon)
        return rb_err_set(err, RB_EINVAL, "--listen %s: expected HOST:PORT", s);
    const char *h = s, *he = colon;
    if (*h == '[' && he > h && he[-1] == ']')
        h++, he--;
    if ((size_t)(he - h) >= cap || he == h)
        return rb_err_set(err, RB_EINVAL, "--listen %s: bad host", s);
    memcpy(host, h, (size_t)(he - h));
    host[he - h] = 0;
    char *end;
    errno = 0;
    long p = strtol(colon + 1, &end, 10);
    if (end == colon + 1 || *end || errno || p < 0 || p > 65535)
        return rb_err_set(err, RB_EINVAL, "--listen %s: bad port", s);
    *port = (int)p;
    return 0;
}

coord_t *coord_new(const coord_opts_t *o, rb_err_t *err)
{
    coord_t *c = rb_calloc(1, sizeof *c);
    coord_opts_t d = coord_opts_default();
    c->o = *o;
    if (!c->o.listen)
        c->o.listen = d.listen;
    if (!c->o.db)
        c->o.db = d.db;
    if (c->o.heartbeat_ms <= 0)
        c->o.heartbeat_ms = d.heartbeat_ms;
    if (c->o.heartbeat_ms < 100)
        c->o.heartbeat_ms = 100;
    if (c->o.worker_timeout_ms <= 0)
        c->o.worker_timeout_ms = d.worker_timeout_ms;
    if (c->o.iteration_timeout_s <= 0)
        c->o.iteration_timeout_s = d.iteration_timeout_s;
    if (c->o.client_idle_ms <= 0)
        c->o.client_idle_ms = d.client_idle_ms;
    if (c->o.max_conns <= 0)
        c->o.max_conns = d.max_conns;
    if (c->o.prepare_timeout_s <= 0)
        c->o.prepare_timeout_s = COORD_PREPARE_TIMEOUT_S;
    if (c->o.prepare_memory <= 0) {
        /* half the machine's memory: room for the solve and the outputs after */
        long pages = sysconf(_SC_PHYS_PAGES), page = sysconf(_SC_PAGESIZE);
        int64_t half = pages > 0 && page > 0 ? (int64_t)pages * page / 2 : 0;
        c->o.prepare_memory = RB_MAX(half, COORD_PREPARE_MEMORY_MIN);
    }
    if (c->o.max_frame == 0)
        c->o.max_frame = WIRE_DEFAULT_MAX_FRAME;
    if (c->o.max_frame < WIRE_MIN_FRAME || c->o.max_frame > WIRE_MAX_FRAME_LIMIT) {
        rb_err_set(err, RB_EINVAL, "--max-frame %u: must be %u..%u", c->o.max_frame, WIRE_MIN_FRAME,
                   WIRE_MAX_FRAME_LIMIT);
        free(c);
        return NULL;
    }
    const char *tf = wire_token_path(c->o.token_file);
    if (tf) {
        rb_err_t warn;
        if (wire_token_load(tf, &c->token, &warn, err) < 0) {
            free(c);
            return NULL;
        }
        if (warn.msg[0])
            coord__log(c, "%s", warn.msg);
        c->has_token = 1;
    }
    char host[256];
    int port = 0;
    if (parse_listen(c->o.listen, host, sizeof host, &port, err) < 0)
        goto fail_token;
    struct sockaddr_storage ss;
    memset(&ss, 0, sizeof ss);
    if (uv_ip4_addr(host, port, (struct sockaddr_in *)&ss) != 0 && uv_ip6_addr(host, port, (struct sockaddr_in6 *)&ss) != 0) {
        struct addrinfo hints = {.ai_socktype = SOCK_STREAM}, *ai = NULL;
        if (getaddrinfo(host, NULL, &hints, &ai) != 0 || !ai) {
            rb_err_set(err, RB_EINVAL, "--listen %s: cannot resolve %s", c->o.listen, host);
            goto fail_token;
        }
        memcpy(&ss, ai->ai_addr, ai->ai_addrlen);
        ((struct sockaddr_in *)&ss)->sin_port = htons((uint16_t)port); /* same offset for v6 */
        freeaddrinfo(ai);
    }
    if (!c->has_token && !wire_peer_is_loopback((struct sockaddr *)&ss)) {
        rb_err_set(err, RB_EINVAL,
                   "--listen %s is not a loopback address: give a token (--token-file or RADBAKE_TOKEN_FILE)",
                   c->o.listen);
        goto fail_token;
    }
    store_opts_t so = store_opts_default();
    so.budget_bytes = c->o.store_budget > 0 ? c->o.store_budget : 0;
    if (c->o.store_busy_ms > 0)
        so.busy_timeout_ms = c->o.store_busy_ms;
    c->store = store_open_opts(c->o.db, &so, err);
    if (!c->store)
        goto fail_token;
    int64_t *rec = NULL;
    int nrec = 0;
    if (store_recover(c->store, &rec, &nrec, err) < 0)
        goto fail_store;
    for (int i = 0; i < nrec; i++)
        coord__log(c, "job %lld recovered: it resumes from its last checkpoint", (long long)rec[i]);
    free(rec);
    /* The checkpoint writer's own connection (coord_ckpt.c says why not
     * the loop's), opened once the schema is current. */
    so.test_checkpoint_delay_ms = c->o.test_checkpoint_delay_ms;
    c->ck_store = store_open_opts(c->o.db, &so, err);
    if (!c->ck_store)
        goto fail_store;
    if (uv_loop_init(&c->loop) < 0) {
        rb_err_set(err, RB_EIO, "uv_loop_init failed");
        goto fail_store;
    }
    uv_tcp_init(&c->loop, &c->tcp);
    c->tcp.data = c;
    int rc = uv_tcp_bind(&c->tcp, (struct sockaddr *)&ss, 0);
    if (rc == 0)
        rc = uv_listen((uv_stream_t *)&c->tcp, 128, on_connection);
    if (rc < 0) {
        rb_err_set(err, RB_EIO, "cannot listen on %s: %s", c->o.listen, uv_strerror(rc));
        uv_close((uv_handle_t *)&c->tcp, NULL);
        uv_run(&c->loop, UV_RUN_DEFAULT);
        uv_loop_close(&c->loop);
        goto fail_store;
    }
    struct sockaddr_storage bound;
    int bl = sizeof bound;
    uv_tcp_getsockname(&c->tcp, (struct sockaddr *)&bound, &bl);
    c->port = ntohs(((struct sockaddr_in *)&bound)->sin_port);
    uv_async_init(&c->loop, &c->async, on_async);
    c->async.data = c;
    uv_timer_init(&c->loop, &c->iter_timer);
    c->iter_timer.data = c;
    uv_timer_init(&c->loop, &c->pend_timer);
    c->pend_timer.data = c;
    uv_timer_init(&c->loop, &c->retention_timer);
    c->retention_timer.data = c;
    if (c->o.retention_days > 0)
        uv_timer_start(&c->retention_timer, on_retention, 0, COORD_RETENTION_PERIOD_MS);
    uv_idle_init(&c->loop, &c->kick);
    c->kick.data = c;
    c->cbs = (conn_cbs_t){.open = on_open, .msg = on_msg, .drain = on_drain, .closed = on_closed};
    c->ccfg = (conn_cfg_t){
        .token = c->has_token ? &c->token : NULL, .max_frame = c->o.max_frame, .heartbeat_ms = c->o.heartbeat_ms,
        .worker_timeout_ms = c->o.worker_timeout_ms, .client_idle_ms = c->o.client_idle_ms, .handshake_ms = 10000,
        .frame_grace_ms = c->o.frame_grace_ms,
        .quiet = c->o.quiet, .log = c->o.log, .cbs = &c->cbs, .ud = c,
    };
    coord__log(c, "listening on %s port %d, db %s%s", host, c->port, c->o.db, c->has_token ? ", token required" : ", loopback only");
    coord__kick(c);
    return c;
fail_store:
    store_close(c->ck_store);
    store_close(c->store);
fail_token:
    wire_token_wipe(&c->token);
    free(c);
    return NULL;
}

int coord_port(const coord_t *c)
{
    return c->port;
}

int coord_run(coord_t *c)
{
    int rc = uv_run(&c->loop, UV_RUN_DEFAULT);
    return rc < 0 ? RB_EIO : 0;
}

void coord_stop(coord_t *c)
{
    uv_async_send(&c->async);
}

void coord_free(coord_t *c)
{
    if (!c)
        return;
    if (!c->stopping) {
        /* never ran (or coord_stop was not called): close the handles here */
        on_async(&c->async);
        uv_run(&c->loop, UV_RUN_DEFAULT);
    }
    uv_loop_close(&c->loop);
    if (c->run)
        coord__run_free(c->run);
    store_close(c->ck_store); /* no checkpoint is in flight: uv_run waited for every work */
    store_close(c->store);
    wire_token_wipe(&c->token);
    free(c->conns);
    free(c);
}
