/*
 * worker.c - the worker side of the service (worker.h,
 * /work/briefs/service-protocol.md): connect, load the assigned job, shoot
 * what each Iterate names, send the delta back; light the parts of the
 * lightmaps each LightWork names and send their charts back; reconnect
 * with backoff.
 *
 * Workload: one job at a time, held whole (scene, BSP, PVS, patches,
 * tracer, a rad_state_t of which only the shooters' unshot radiance and the
 * iteration are ever read). An Iterate is stateless: it carries the
 * iteration, the fixed-point exponent and the shooters' unshot radiance,
 * so the delta is a pure function of the message and the job and is the
 * same bits on every worker (rad.h). A LightWork is stateless too but for
 * the solution, which comes once per job (the first LightWork) and is kept
 * in the slot: the charts are a function of it, the job and the Assign's
 * output parameters (lmpart.h), so any worker lights a part to the bit.
 *
 * Threads: the thread in worker_run receives and computes; a heartbeat
 * thread per connection sends Heartbeat every heartbeat_ms / 2 (sends are
 * serialised inside wire_conn), so the coordinator sees us alive while a
 * job loads or a shot runs. Nothing global: all state is in worker_t.
 *
 * Validation: every message is decoded and checked by wire_conn against
 * the protocol's bounds; an Iterate is then checked here against the
 * loaded job (its id, and wire_check with the job's dims). The dims are
 * checked here rather than inside wire_conn_recv on purpose: a message
 * that fails them is answered with Error{INVALID, job_id, text} and the
 * connection is kept, where a decode failure would leave it unusable.
 */
#include "worker.h"

#include <errno.h>
#include <pthread.h>
#include <stdarg.h>
#include <stdatomic.h>
#include <stdlib.h>
#include <string.h>
#include <sys/socket.h>
#include <time.h>
#include <unistd.h>

#include "bake.h"
#include "rad.h"
#include "rb.h"
#include "threads.h"
#include "reduce.h"
#include "wire.h"
#include "wire_conn.h"
#include "wire_peer.h"

#define WORKER_POLL_MS 200          /* recv slice: how often stop is checked */
/* Connect, each handshake step, and a send that makes no progress (the
 * server not reading): the coordinator's own --worker-timeout default. */
#define WORKER_CONNECT_MS 5000
#define WORKER_BACKOFF_MIN 0.2
#define WORKER_BACKOFF_MAX 5.0
#define WORKER_SILENT_MIN_S 5.0     /* a server silent this long (or 10 heartbeats) is dead */

/* The loaded job. */
typedef struct worker_job {
    uint64_t id;
    bake_t *job;
    rad_state_t *st;
    rad_opts_t ro;
    wire_dims_t dims;
    wire_params_t params;           /* the Assign's: the luxel phase's output options */
    vec3_t *radiance;               /* the final solution, per patch (a LightWork's), or NULL */
    lmpart_t *light;                /* its luxel parts' recorder, kept across LightWorks: what
                                     * every batch computes alike is computed once (lmpart.h) */
    int iterations;                 /* Iterates answered */
    int parts_lit;                  /* luxel parts sent back */
    uint64_t rays;
    double t_start;
} worker_job_t;

struct worker {
    char *server, *name, *token_file;
    int warned_token; /* the token file's mode was reported */
    int threads, reconnect, quiet;
    FILE *log;
    atomic_int stop;
    rb_err_t last;                  /* the last error logged */
    worker_job_t *slot;             /* NULL: idle */
    int peer_fd;                    /* the reduction tree's listener, -1: none */
    int peer_port;                  /* its port (Hello.peer_port), 0: none */
};

/* ---- options and logging ------------------------------------------------------- */

worker_opts_t worker_opts_default(void)
{
    worker_opts_t o = {0};
    o.reconnect = 1;
    return o;
}

static void wlog(worker_t *w, int is_error, const char *fmt, ...) __attribute__((format(printf, 3, 4)));

static void wlog(worker_t *w, int is_error, const char *fmt, ...)
{
    char line[sizeof w->last.msg + 64];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(line, sizeof line, fmt, ap);
    va_end(ap);
    if (is_error) { /* kept whole up to the buffer's size */
        size_t n = strnlen(line, sizeof w->last.msg - 1);
        memcpy(w->last.msg, line, n);
        w->last.msg[n] = 0;
    }
    if (is_error || !w->quiet) {
        /* one fprintf per line: stdio locks the stream, so lines of
         * workers sharing a log do not interleave */
        fprintf(w->log, "radbake-worker: %s\n", line);
        fflush(w->log);
    }
}

/* hostname-pid, cut to a valid Hello.name. */
static char *default_name(void)
{
    char h[256], out[WIRE_MAX_NAME + 1];
    if (gethostname(h, sizeof h) != 0)
        h[0] = 0;
    h[sizeof h - 1] = 0;
    char pid[24];
    int np = snprintf(pid, sizeof pid, "-%ld", (long)getpid());
    size_t n = 0;
    for (size_t i = 0; h[i] && n + (size_t)np < WIRE_MAX_NAME; i++)
        if ((unsigned char)h[i] > ' ' && (unsigned char)h[i] <= 0x7e)
            out[n++] = h[i];
    if (n == 0)
        n = (size_t)snprintf(out, sizeof out, "worker");
    snprintf(out + n, sizeof out - n, "%s", pid);
    return rb_strdup(out);
}

/* The reduction tree's listener on hostport (NULL: every address, any
 * port). */
static int peer_open(worker_t *w, const char *hostport)
{
    char host[WIRE_MAX_PEER_ADDR + 1] = "";
    int port = 0;
    rb_err_t err = {{0}};
    size_t n = hostport ? strlen(hostport) : 0;
    if (n >= 2 && !strcmp(hostport + n - 2, ":0") && n - 2 < sizeof host) {
        /* port 0, any free one, which wire_parse_hostport does not take */
        memcpy(host, hostport + (hostport[0] == '['), n - 2 - 2 * (hostport[0] == '['));
        host[n - 2 - 2 * (hostport[0] == '[')] = 0;
    } else if (hostport && wire_parse_hostport(hostport, host, sizeof host, &port, &err) < 0) {
        fprintf(w->log, "radbake-worker: --peer-listen: %s\n", err.msg);
        return -1;
    }
    w->peer_fd = wire_peer_listen(host, port, &w->peer_port, &err);
    if (w->peer_fd < 0) {
        fprintf(w->log, "radbake-worker: %s\n", err.msg);
        w->peer_fd = -1;
        return -1;
    }
    return 0;
}

worker_t *worker_new(const worker_opts_t *o)
{
    FILE *log = o->log ? o->log : stderr;
    if (o->threads < 0 || o->threads > WIRE_MAX_THREADS) {
        fprintf(log, "radbake-worker: threads %d: want 0 (all cores) or 1..%d\n", o->threads, WIRE_MAX_THREADS);
        return NULL;
    }
    worker_t *w = rb_calloc(1, sizeof *w);
    w->server = rb_strdup(wire_server_addr(o->server));
    w->name = o->name && *o->name ? rb_strdup(o->name) : default_name();
    w->token_file = o->token_file ? rb_strdup(o->token_file) : NULL;
    w->threads = RB_MIN(threads_count(o->threads), WIRE_MAX_THREADS);
    w->reconnect = o->reconnect;
    w->quiet = o->quiet;
    w->log = log;
    atomic_init(&w->stop, 0);
    w->peer_fd = -1;
    if (!o->no_peer && peer_open(w, o->peer_listen) < 0) {
        worker_free(w);
        return NULL;
    }
    return w;
}

void worker_stop(worker_t *w)
{
    atomic_store(&w->stop, 1);
}

const char *worker_last_error(const worker_t *w)
{
    return w->last.msg;
}

static void slot_free(worker_job_t *j)
{
    if (!j)
        return;
    rad_state_free(j->st);
    bake_free(j->job);
    free(j->radiance);
    lmpart_free(j->light);
    free(j);
}

void worker_free(worker_t *w)
{
    if (!w)
        return;
    slot_free(w->slot);
    if (w->peer_fd >= 0)
        close(w->peer_fd);
    free(w->server);
    free(w->name);
    free(w->token_file);
    free(w);
}

/* ---- the heartbeat thread -------------------------------------------------------- */

typedef struct hb {
    wire_conn_t *c;
    int period_ms;
    pthread_mutex_t mu;
    pthread_cond_t cv;              /* CLOCK_MONOTONIC */
    int quit;
    atomic_int failed;              /* a heartbeat could not be sent */
    rb_err_t err;
    pthread_t th;
} hb_t;

static void *hb_main(void *ud)
{
    hb_t *h = ud;
    pthread_mutex_lock(&h->mu);
    while (!h->quit) {
        struct timespec ts;
        clock_gettime(CLOCK_MONOTONIC, &ts);
        long ns = ts.tv_nsec + (long)(h->period_ms % 1000) * 1000000L;
        ts.tv_sec += h->period_ms / 1000 + ns / 1000000000L;
        ts.tv_nsec = ns % 1000000000L;
        while (!h->quit && pthread_cond_timedwait(&h->cv, &h->mu, &ts) != ETIMEDOUT)
            ;
        if (h->quit)
            break;
        pthread_mutex_unlock(&h->mu);
        rb_err_t e;
        int rc = wire_conn_heartbeat(h->c, &e);
        pthread_mutex_lock(&h->mu);
        if (rc != 0) {
            h->err = e;
            atomic_store(&h->failed, 1);
            /* wake the receiving thread at once */
            shutdown(wire_conn_fd(h->c), SHUT_RDWR);
            break;
        }
    }
    pthread_mutex_unlock(&h->mu);
    return NULL;
}

static int hb_start(hb_t *h, wire_conn_t *c)
{
    memset(h, 0, sizeof *h);
    h->c = c;
    uint32_t hb = wire_conn_welcome(c)->heartbeat_ms;
    h->period_ms = (int)RB_MAX(hb / 2, 10u);
    pthread_mutex_init(&h->mu, NULL);
    pthread_condattr_t ca;
    pthread_condattr_init(&ca);
    pthread_condattr_setclock(&ca, CLOCK_MONOTONIC);
    pthread_cond_init(&h->cv, &ca);
    pthread_condattr_destroy(&ca);
    atomic_init(&h->failed, 0);
    if (pthread_create(&h->th, NULL, hb_main, h) != 0) {
        pthread_cond_destroy(&h->cv);
        pthread_mutex_destroy(&h->mu);
        return -1;
    }
    return 0;
}

static void hb_stop(hb_t *h)
{
    pthread_mutex_lock(&h->mu);
    h->quit = 1;
    pthread_cond_signal(&h->cv);
    pthread_mutex_unlock(&h->mu);
    pthread_join(h->th, NULL);
    pthread_cond_destroy(&h->cv);
    pthread_mutex_destroy(&h->mu);
}

/* ---- messages ---------------------------------------------------------------------- */

/* Send Error{code, job_id, text}. The send's own failure surfaces on the
 * next receive; only the return code is passed up. */
static int send_error(worker_t *w, wire_conn_t *c, wire_code_t code, uint64_t job_id, const char *text)
{
    wire_msg_t e = {.type = WIRE_ERROR};
    e.error.code = code;
    e.error.job_id = job_id;
    /* the text must be valid on the wire: printable ASCII here */
    size_t n = 0;
    for (size_t i = 0; text[i] && n < WIRE_MAX_TEXT; i++)
        e.error.text[n++] = (unsigned char)text[i] >= 0x20 && (unsigned char)text[i] < 0x7f ? text[i] : '?';
    e.error.text[n] = 0;
    rb_err_t err;
    int rc = wire_conn_send(c, &e, NULL, &err);
    if (rc)
        wlog(w, 1, "cannot send Error to %s: %s", w->server, err.msg);
    return rc;
}

/* Assign: load the job (replacing any), check it against the dims, Ready.
 * On failure the worker is idle and the coordinator gets Error{INVALID}. */
static int on_assign(worker_t *w, wire_conn_t *c, const wire_assign_t *a)
{
    slot_free(w->slot);
    w->slot = NULL;
    double t0 = rb_now();
    wlog(w, 0, "job %llu: loading (%d patches, %d leaves, %d lights; %zu + %zu bytes)", (unsigned long long)a->job_id,
         a->dims.npatches, a->dims.nleaves, a->dims.nlights, a->geometry_len, a->pvs_len);
    rb_err_t err = {{0}};
    job_input_t in;
    job_file_t *extra = NULL;
    scene_light_t *lights = NULL;
    bake_t *job = NULL;
    char why[sizeof err.msg + 64] = "";
    if (job_input_unpack(a->geometry, a->geometry_len, &in, &extra, &lights, &err) != 0) {
        snprintf(why, sizeof why, "Assign.geometry (the packed job): %s", err.msg);
    } else if (wire_params_match_job_input(&a->params, &in, &err) != 0) {
        /* every prepare-side parameter the Assign carries must be the
         * packed job's: a mismatch is a coordinator bug or a mixed-up job */
        snprintf(why, sizeof why, "Assign: %s", err.msg);
    } else {
        in.threads = w->threads;
        job = bake_open_job(&in, a->pvs_len ? a->pvs : NULL, a->pvs_len, &err);
        if (!job) {
            snprintf(why, sizeof why, "preparing the job: %s", err.msg);
        } else if (!in.no_pvs && a->pvs_len == 0 && !job->pvs_none) {
            /* No PVS comes only with a scene too cut up for one, which
             * this side finds as fast (pvs_build counts the portals first) */
            snprintf(why, sizeof why, "Assign: no PVS for a job with one");
            bake_free(job);
            job = NULL;
        }
    }
    free(extra);
    free(lights);
    if (job && (job->patches->n != a->dims.npatches || job->bsp->nleaves != a->dims.nleaves ||
                job->scene->nlights != a->dims.nlights)) {
        snprintf(why, sizeof why,
                 "Assign.dims {patches %d, leaves %d, lights %d} differ from the prepared job's {%d, %d, %d}",
                 a->dims.npatches, a->dims.nleaves, a->dims.nlights, job->patches->n, job->bsp->nleaves,
                 job->scene->nlights);
        bake_free(job);
        job = NULL;
    }
    if (!job) {
        wlog(w, 1, "job %llu: %s", (unsigned long long)a->job_id, why);
        return send_error(w, c, WIRE_CODE_INVALID, a->job_id, why);
    }
    worker_job_t *s = rb_calloc(1, sizeof *s);
    s->id = a->job_id;
    s->job = job;
    s->st = rad_state_new(job->rs);
    wire_params_to_rad_opts(&a->params, &s->ro);
    s->ro.threads = w->threads;
    s->dims = a->dims;
    s->params = a->params;
    s->t_start = rb_now();
    w->slot = s;
    wlog(w, 0, "job %llu: ready in %.2f s", (unsigned long long)a->job_id, rb_now() - t0);
    wire_msg_t r = {.type = WIRE_READY, .job_id = a->job_id};
    if (wire_conn_send(c, &r, NULL, &err) != 0) {
        wlog(w, 1, "job %llu: cannot send Ready: %s", (unsigned long long)a->job_id, err.msg);
        return RB_ECONN;
    }
    return 0;
}

static void peer_log(void *ud, const char *line)
{
    wlog(ud, 1, "%s", line);
}

/* A reduction-tree node's part, after its own shot into d (r: its
 * result): the children's sums added, then the sum to the parent, or left
 * in r for the coordinator. Returns 1 when the parent took it. t0: when
 * the Iterate came (the tree's waits count from there). */
static int tree_node(worker_t *w, wire_conn_t *c, const worker_job_t *s, const wire_iterate_t *it, double t0,
                     rad_delta_t *d, wire_msg_t *r)
{
    uint32_t max_frame = wire_conn_welcome(c)->max_frame; /* the peers share the coordinator's limit */
    reduce_node_t nd;
    reduce_node_init(&nd, it);
    rb_err_t err = {{0}};
    if (it->nchildren > 0) {
        reduce_collect(w->peer_fd, it, &s->dims, max_frame, t0, d, &nd, peer_log, w);
        wire_msg_t sum = {.type = WIRE_NONE};
        if (nd.children_in == 0) {
            /* r is already our own result */
        } else if (wire_result_from_delta(d, it->job_id, &sum, &err) == 0) {
            wire_msg_clear(r);
            *r = sum;
        } else {
            /* r still holds our own shot alone: the coordinator redoes
             * the children's shares it lacks */
            wlog(w, 1, "job %llu iteration %d: the children's sums do not add to ours (%s): sending ours alone",
                 (unsigned long long)it->job_id, it->iteration, err.msg);
            reduce_node_free(&nd);
            reduce_node_init(&nd, it);
        }
    }
    r->result.shares = nd.shares;
    r->result.nshares = nd.nshares;
    nd.shares = NULL;
    /* What this process moves this iteration: the Iterate, the peer links
     * so far, and the sum about to go (its frame, sealing aside); the
     * report takes the subtree's most. */
    uint64_t mine = wire_conn_last_frame_bytes(c) + nd.own;
    size_t len;
    if (wire_frame_size(r, &s->dims, max_frame, &len, &err) == 0)
        mine += len;
    r->result.peer_bytes = RB_MAX(nd.bytes, mine);
    int up = 0;
    if (it->parent[0]) {
        up = reduce_send_up(it, &r->result, &s->dims, max_frame, t0, &nd, &err) == 0;
        if (!up)
            wlog(w, 1, "job %llu iteration %d: parent %s did not take our sum (%s): sending it to the coordinator",
                 (unsigned long long)it->job_id, it->iteration, it->parent, err.msg);
    }
    reduce_node_free(&nd);
    return up;
}

/* Iterate: shoot into a fresh delta, send it (in a reduction tree: with
 * the children's sums, to the parent). A message that does not fit the
 * loaded job gets Error{INVALID} (the connection stays). */
static int on_iterate(worker_t *w, wire_conn_t *c, const wire_msg_t *m)
{
    double t0 = rb_now();
    const wire_iterate_t *it = &m->iterate;
    worker_job_t *s = w->slot;
    rb_err_t err = {{0}};
    char why[sizeof err.msg + 64];
    if (!s || s->id != it->job_id) {
        if (s)
            snprintf(why, sizeof why, "Iterate for job %llu, but job %llu is loaded", (unsigned long long)it->job_id,
                     (unsigned long long)s->id);
        else
            snprintf(why, sizeof why, "Iterate for job %llu, but no job is loaded", (unsigned long long)it->job_id);
        wlog(w, 1, "%s", why);
        return send_error(w, c, WIRE_CODE_INVALID, it->job_id, why);
    }
    if (wire_check(m, &s->dims, &err) != 0) {
        snprintf(why, sizeof why, "job %llu: %s", (unsigned long long)it->job_id, err.msg);
        wlog(w, 1, "%s", why);
        return send_error(w, c, WIRE_CODE_INVALID, it->job_id, why);
    }
    /* An overshooting job's Iterates, and only those, carry the ambient
     * (and may carry negative unshot radiance). */
    if ((it->has_ambient != 0) != (s->ro.overshoot != 0)) {
        snprintf(why, sizeof why, "job %llu: Iterate %s an ambient, but the job %s", (unsigned long long)it->job_id,
                 it->has_ambient ? "carries" : "lacks", s->ro.overshoot ? "overshoots" : "does not overshoot");
        wlog(w, 1, "%s", why);
        return send_error(w, c, WIRE_CODE_INVALID, it->job_id, why);
    }
    /* Every patch shooter's unshot radiance must come with the message
     * (changed is a superset of shooters, both increasing): the stale
     * value of an earlier iteration would give a wrong delta silently. */
    for (int i = 0, k = 0; i < it->nshooters; i++) {
        while (k < it->nchanged && it->changed[k] < it->shooters[i])
            k++;
        if (k == it->nchanged || it->changed[k] != it->shooters[i]) {
            snprintf(why, sizeof why, "job %llu: Iterate.shooters[%d]=%d has no unshot radiance in changed",
                     (unsigned long long)it->job_id, i, it->shooters[i]);
            wlog(w, 1, "%s", why);
            return send_error(w, c, WIRE_CODE_INVALID, it->job_id, why);
        }
    }
    /* The coordinator's state, as far as these shooters read it. */
    s->st->iteration = it->iteration;
    for (int i = 0; i < it->nchanged; i++)
        s->st->unshot[it->changed[i]] = it->unshot[i];
    int n = it->nshooters + it->nlight_shooters;
    int *ids = rb_malloc(sizeof *ids * (size_t)RB_MAX(n, 1));
    memcpy(ids, it->shooters, sizeof *ids * (size_t)it->nshooters);
    for (int i = 0; i < it->nlight_shooters; i++)
        ids[it->nshooters + i] = RAD_LIGHT_ID(it->light_shooters[i]);
    rad_delta_t *d = rad_delta_alloc(s->dims.npatches, it->iteration, it->exp);
    int rc = rad_shoot_ambient(s->job->rs, s->st, &s->ro, ids, n, it->ambient, d);
    free(ids);
    wire_msg_t r = {.type = WIRE_NONE};
    if (rc == 0)
        rc = wire_result_from_delta(d, it->job_id, &r, &err);
    else
        rb_err_set(&err, rc, "rad_shoot refused the shooters");
    uint64_t rays = d->rays;
    int taken = rc == 0 && it->tree && tree_node(w, c, s, it, t0, d, &r);
    rad_delta_free(d);
    if (taken) {
        wire_msg_clear(&r);
        s->iterations++;
        s->rays += rays;
        return 0;
    }
    if (rc != 0) {
        snprintf(why, sizeof why, "job %llu iteration %d: %s", (unsigned long long)it->job_id, it->iteration,
                 err.msg);
        wlog(w, 1, "%s", why);
        return send_error(w, c, WIRE_CODE_INVALID, it->job_id, why);
    }
    rc = wire_conn_send(c, &r, &s->dims, &err);
    wire_msg_clear(&r);
    if (rc != 0) {
        wlog(w, 1, "job %llu iteration %d: cannot send the result: %s", (unsigned long long)it->job_id,
             it->iteration, err.msg);
        /* a result too large for the server's frame limit is the job's
         * problem, not the connection's */
        if (rc == RB_ELIMIT || rc == RB_EINVAL)
            return send_error(w, c, WIRE_CODE_INTERNAL, it->job_id, err.msg);
        return rc;
    }
    s->iterations++;
    s->rays += rays;
    return 0;
}

/* Refuse a LightWork (Error{code}, the connection kept). */
static int light_refuse(worker_t *w, wire_conn_t *c, wire_code_t code, uint64_t job_id, const char *fmt, ...)
    __attribute__((format(printf, 5, 6)));

static int light_refuse(worker_t *w, wire_conn_t *c, wire_code_t code, uint64_t job_id, const char *fmt, ...)
{
    char why[WIRE_MAX_TEXT + 1];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(why, sizeof why, fmt, ap);
    va_end(ap);
    wlog(w, 1, "%s", why);
    return send_error(w, c, code, job_id, why);
}

/* LightWork: light the named parts of the job's bake_light_plan into a
 * recording lmpart from the solution (this message's, or the one kept
 * from the job's first LightWork), then send one LightResult per part in
 * order. What does not fit the loaded job gets Error{INVALID}, a failure
 * to light or to carry a part Error{INTERNAL}; the connection stays. */
static int on_light_work(worker_t *w, wire_conn_t *c, const wire_msg_t *m)
{
    double t0 = rb_now();
    const wire_light_work_t *lw = &m->light_work;
    unsigned long long id = (unsigned long long)lw->job_id;
    worker_job_t *s = w->slot;
    rb_err_t err = {{0}};
    if (!s)
        return light_refuse(w, c, WIRE_CODE_INVALID, lw->job_id, "LightWork for job %llu, but no job is loaded", id);
    if (s->id != lw->job_id)
        return light_refuse(w, c, WIRE_CODE_INVALID, lw->job_id, "LightWork for job %llu, but job %llu is loaded", id,
                            (unsigned long long)s->id);
    if (wire_check(m, &s->dims, &err) != 0)
        return light_refuse(w, c, WIRE_CODE_INVALID, lw->job_id, "job %llu: %s", id, err.msg);
    if (lw->radiance_len) {
        vec3_t *rad = rb_malloc(sizeof *rad * (size_t)s->dims.npatches);
        if (wire_radiance_unpack(lw->radiance, lw->radiance_len, s->dims.npatches, rad, &err) != 0) {
            free(rad);
            return light_refuse(w, c, WIRE_CODE_INVALID, lw->job_id, "job %llu: %s", id, err.msg);
        }
        free(s->radiance); /* a later solution replaces the earlier, and what was computed from it */
        s->radiance = rad;
        lmpart_free(s->light);
        s->light = NULL;
    } else if (!s->radiance) {
        return light_refuse(w, c, WIRE_CODE_INVALID, lw->job_id, "LightWork for job %llu without the solution", id);
    }

    bake_t *b = s->job;
    bake_out_opts_t o = wire_params_to_out_opts(&s->params);
    o.threads = w->threads;
    o.rad = &s->ro; /* the solve's options, the seed among them: the coordinator lights with the same */
    int *first = NULL;
    int n = bake_light_plan(b, &o, &first);
    if ((uint32_t)n != lw->nparts) {
        free(first);
        return light_refuse(w, c, WIRE_CODE_INVALID, lw->job_id,
                            "job %llu splits into %d parts here, the coordinator says %u", id, n, lw->nparts);
    }
    if (!s->light)
        s->light = lmpart_new(b->scene->npolys);
    lmpart_t *p = s->light;
    lmpart_rewind(p);
    for (int i = 0; i < lw->nsent; i++)
        lmpart_want(p, first[lw->parts[i]], first[lw->parts[i] + 1]);
    o.part = p;
    rad_state_t *st = rad_state_new(b->rs);
    memcpy(st->radiance, s->radiance, sizeof *st->radiance * (size_t)s->dims.npatches);
    int rc = bake_light(b, st, &o, &err);
    rad_state_free(st);
    double secs = rb_now() - t0;
    if (rc != 0) {
        lmpart_rewind(p); /* nothing half recorded stays */
        free(first);
        return light_refuse(w, c, WIRE_CODE_INTERNAL, lw->job_id, "job %llu: lighting parts: %s", id, err.msg);
    }
    rc = 0;
    for (int i = 0; i < lw->nsent && rc == 0; i++) {
        uint32_t k = lw->parts[i];
        void *bytes = NULL;
        size_t len = 0;
        if (lmpart_take(p, first[k], first[k + 1], &bytes, &len, &err) != 0) {
            rc = light_refuse(w, c, WIRE_CODE_INTERNAL, lw->job_id, "job %llu part %u: %s", id, k, err.msg);
            break;
        }
        wire_msg_t r = {.type = WIRE_LIGHT_RESULT};
        r.light_result = (wire_light_result_t){.job_id = lw->job_id, .part = k, .charts = bytes, .charts_len = len,
                                               .seconds = secs};
        int sr = wire_conn_send(c, &r, &s->dims, &err);
        free(bytes);
        if (sr != 0) {
            wlog(w, 1, "job %llu part %u: cannot send the charts: %s", id, k, err.msg);
            /* a part too large for the server's frame limit is the job's
             * problem, not the connection's */
            rc = sr == RB_ELIMIT || sr == RB_EINVAL ? send_error(w, c, WIRE_CODE_INTERNAL, lw->job_id, err.msg) : sr;
            break;
        }
        s->parts_lit++;
    }
    if (rc == 0)
        wlog(w, 0, "job %llu: lit parts %u..%u (%d parts) in %.2f s", id, lw->parts[0], lw->parts[lw->nsent - 1],
             lw->nsent, secs);
    lmpart_rewind(p); /* the charts went out: only the caches stay */
    free(first);
    return rc;
}

static void release(worker_t *w, uint64_t job_id, const char *how)
{
    worker_job_t *s = w->slot;
    if (!s || s->id != job_id)
        return; /* not ours (an old job, or one we failed to load) */
    wlog(w, 0, "job %llu: %s after %d iterations, %llu rays, %d luxel parts, %.1f s", (unsigned long long)s->id, how,
         s->iterations, (unsigned long long)s->rays, s->parts_lit, rb_now() - s->t_start);
    slot_free(s);
    w->slot = NULL;
}

/* ---- one connection ------------------------------------------------------------------ */

/* Serve one connection until stop (0), the server's clean close (1), or
 * another end (negative). */
static int serve(worker_t *w, wire_conn_t *c)
{
    hb_t hb;
    if (hb_start(&hb, c) != 0) {
        wlog(w, 1, "cannot start the heartbeat thread");
        return RB_ECONN;
    }
    uint32_t hb_ms = wire_conn_welcome(c)->heartbeat_ms;
    double silent_s = RB_MAX(WORKER_SILENT_MIN_S, 10.0 * hb_ms / 1000.0);
    int rc = 0;
    while (!atomic_load(&w->stop)) {
        if (atomic_load(&hb.failed)) {
            wlog(w, 1, "lost %s: %s", w->server, hb.err.msg);
            rc = RB_ECONN;
            break;
        }
        wire_msg_t m;
        rb_err_t err = {{0}};
        rc = wire_conn_recv(c, NULL, WORKER_POLL_MS, &m, &err);
        if (rc == RB_ETIMEOUT) {
            rc = 0;
            if (rb_now() - wire_conn_last_recv(c) > silent_s) {
                wlog(w, 1, "%s silent for %.0f s: dropping the connection", w->server, silent_s);
                rc = RB_ECONN;
                break;
            }
            continue;
        }
        if (rc) {
            if (atomic_load(&hb.failed)) {
                wlog(w, 1, "lost %s: %s", w->server, hb.err.msg);
            } else if (rc == RB_ECONN && strstr(err.msg, "the server closed the connection")) {
                /* EOF at a frame boundary: the server let us go */
                wlog(w, 0, "%s closed the connection", w->server);
                rc = 1;
            } else {
                wlog(w, 1, "%s", err.msg);
            }
            break;
        }
        switch (m.type) {
        case WIRE_ASSIGN:
            rc = on_assign(w, c, &m.assign);
            break;
        case WIRE_ITERATE:
            rc = on_iterate(w, c, &m);
            break;
        case WIRE_LIGHT_WORK:
            rc = on_light_work(w, c, &m);
            break;
        case WIRE_RELEASE:
            release(w, m.job_id, "released");
            break;
        case WIRE_ERROR:
            if (m.error.code == WIRE_CODE_CANCELLED && w->slot && w->slot->id == m.error.job_id) {
                release(w, m.error.job_id, "cancelled");
            } else {
                wlog(w, 1, "%s says (code %d, job %llu): %s", w->server, (int)m.error.code,
                     (unsigned long long)m.error.job_id, m.error.text);
            }
            break;
        default: /* wire_conn's order check lets nothing else through */
            break;
        }
        wire_msg_clear(&m);
        if (rc)
            break;
    }
    hb_stop(&hb);
    return rc;
}

/* Sleep up to s seconds, waking early on stop. */
static void nap(worker_t *w, double s)
{
    double end = rb_now() + s;
    while (!atomic_load(&w->stop) && rb_now() < end) {
        double left = end - rb_now();
        usleep((useconds_t)(RB_MIN(left, 0.05) * 1e6) + 1);
    }
}

int worker_run(worker_t *w)
{
    w->last.msg[0] = 0;
    double backoff = WORKER_BACKOFF_MIN;
    char prev[sizeof w->last.msg] = "";
    while (!atomic_load(&w->stop)) {
        wire_conn_opts_t o = wire_conn_opts_default(WIRE_ROLE_WORKER);
        o.server = w->server;
        o.name = w->name;
        o.threads = w->threads;
        o.token_file = w->token_file;
        o.timeout_ms = WORKER_CONNECT_MS;
        o.peer_port = w->peer_port;
        rb_err_t err = {{0}}, warn = {{0}};
        o.warn = &warn;
        int rc;
        wire_conn_t *c = wire_conn_open(&o, &err);
        if (warn.msg[0] && !w->warned_token) { /* once, not per reconnect */
            wlog(w, 1, "warning: %s", warn.msg);
            w->warned_token = 1;
        }
        if (!c) {
            /* err.code says which failure: RB_ECONN (unreachable),
             * RB_ETIMEOUT, RB_EINVAL (refused, bad token), ... */
            rc = err.code < 0 ? err.code : RB_EINVAL;
            if (strcmp(err.msg, prev) != 0 || !w->reconnect)
                wlog(w, 1, "%s%s", err.msg, w->reconnect ? " (retrying)" : "");
            else
                snprintf(w->last.msg, sizeof w->last.msg, "%s", err.msg);
            snprintf(prev, sizeof prev, "%s", err.msg);
        } else {
            prev[0] = 0;
            backoff = WORKER_BACKOFF_MIN;
            wlog(w, 0, "connected to %s as %s (%d threads, session %llu)", w->server, w->name, w->threads,
                 (unsigned long long)wire_conn_welcome(c)->session);
            rc = serve(w, c);
            wire_conn_close(c);
            if (w->slot) {
                wlog(w, 0, "job %llu: dropped with the connection", (unsigned long long)w->slot->id);
                slot_free(w->slot);
                w->slot = NULL;
            }
            if (rc == 1)
                rc = 0; /* a clean close: worker_run's 0 without reconnect */
            else if (rc == 0 && !atomic_load(&w->stop))
                rc = RB_ECONN;
        }
        if (atomic_load(&w->stop))
            break;
        if (!w->reconnect)
            return rc;
        nap(w, backoff);
        backoff = RB_MIN(backoff * 2, WORKER_BACKOFF_MAX);
    }
    slot_free(w->slot);
    w->slot = NULL;
    return 0;
}
