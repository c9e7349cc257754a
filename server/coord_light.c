/*
 * coord_light.c - the luxel phase shared out over the workers
 * (docs/protocol.md "The luxel phase"). Once the solve's final checkpoint
 * has landed, the workers that hold the job stay assigned: the scene's
 * polygons are cut into bake_light_plan's parts (a function of the job
 * alone), each ready worker gets a LightWork with a batch of them (the
 * solution with its first), and every LightResult is checked (lmpart_put)
 * and kept. A worker that goes, or whose batch is late, has its parts
 * handed to the others; with nobody left, the outputs' work lights what is
 * missing itself. The outputs copy every chart held, so they are the bits
 * of the phase lit in one piece, whatever the split (lmpart.h).
 */
#include "coord_int.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "params.h"
#include "sha256.h"

/* A worker gets about 1 / (COORD_LIGHT_ROUNDS x workers) of the parts at
 * a time, so that a slow one holds back little and the fast take more. */
#define COORD_LIGHT_ROUNDS 2
/* A batch is late after COORD_LIGHT_SLOWER x what its parts took the
 * workers so far (per part, the median), or the iteration timeout before
 * any came back; at least share_min_s. */
#define COORD_LIGHT_SLOWER 10.0
/* With no worker ready (a restarted coordinator's reconnect and load
 * again), the phase waits this long for one before lighting alone. */
#define COORD_LIGHT_GRACE_S 5.0

enum { PART_TODO = 0, PART_OUT = 1, PART_DONE = 2 };

static coord_worker_t *light_worker(const run_t *r, conn_t *k)
{
    if (!k->open || k->closing || k->role != WIRE_ROLE_WORKER)
        return NULL;
    coord_worker_t *w = k->user;
    return w && w->job_id == (uint64_t)r->id && w->ready && !w->failed ? w : NULL;
}

static int light_ready(const run_t *r)
{
    int n = 0;
    for (int i = 0; i < r->c->nconns; i++)
        n += light_worker(r, r->c->conns[i]) != NULL;
    return n;
}

/* The solution's name: the parts the store holds were lit from it only if
 * theirs is the same (a job resumed to a new threshold has a new one). */
static void light_key(run_t *r)
{
    size_t n = r->light_rad_len + 4 * ((size_t)r->light_n + 1);
    uint8_t *b = rb_malloc(n), h[32];
    memcpy(b, r->light_rad, r->light_rad_len);
    for (int k = 0; k <= r->light_n; k++)
        for (int i = 0; i < 4; i++)
            b[r->light_rad_len + 4 * (size_t)k + (size_t)i] = (uint8_t)((uint32_t)r->light_first[k] >> (8 * i));
    sha256(b, n, h);
    free(b);
    for (int i = 0; i < 32; i++)
        snprintf(r->light_key + 2 * i, 3, "%02x", h[i]);
}

/* The parts a coordinator before this one stored for this solution. */
static void light_restore(run_t *r)
{
    store_light_part_t *p;
    int n;
    rb_err_t err;
    if (store_light_parts_get(r->c->store, r->id, r->light_key, &p, &n, &err) < 0) {
        coord__log(r->c, "job %lld: the stored luxel parts cannot be read (%s): lighting them again", (long long)r->id,
                   err.msg);
        return;
    }
    for (int i = 0; i < n; i++) {
        int k = p[i].part;
        if (k < 0 || k >= r->light_n || r->light_state[k] == PART_DONE)
            continue;
        if (lmpart_put(r->light_part, r->light_first[k], r->light_first[k + 1], p[i].data, p[i].len, &err) < 0) {
            coord__log(r->c, "job %lld: stored luxel part %d refused (%s): lighting it again", (long long)r->id, k,
                       err.msg);
            continue;
        }
        r->light_state[k] = PART_DONE;
        r->light_done++;
        r->light_stored++;
    }
    store_light_parts_free(p, n);
}

static void light_end(run_t *r);
static void light_arm(run_t *r);

/* Give w a batch of the parts still to do; 0 if none is left. */
static int light_hand(run_t *r, coord_worker_t *w)
{
    int todo = 0;
    for (int k = 0; k < r->light_n; k++)
        todo += r->light_state[k] == PART_TODO;
    if (todo == 0)
        return 0;
    int ready = RB_MAX(light_ready(r), 1);
    int batch = (int)RB_MAX(1, ceil((double)todo / (COORD_LIGHT_ROUNDS * ready)));
    uint32_t *ids = rb_malloc((size_t)batch * sizeof *ids);
    int n = 0;
    for (int k = 0; k < r->light_n && n < batch; k++)
        if (r->light_state[k] == PART_TODO)
            ids[n++] = (uint32_t)k;
    wire_msg_t m = {.type = WIRE_LIGHT_WORK};
    wire_light_work_t *lw = &m.light_work;
    lw->job_id = (uint64_t)r->id;
    lw->nparts = (uint32_t)r->light_n;
    lw->parts = ids;
    lw->nsent = n;
    int first = w->light_job != (uint64_t)r->id;
    lw->radiance = first ? r->light_rad : NULL;
    lw->radiance_len = first ? r->light_rad_len : 0;
    long sent = conn_send(w->conn, &m, &r->dims);
    if (sent <= 0) {
        free(ids);
        return 0; /* conn.c is closing it: coord__light_gone gives the parts back */
    }
    r->bytes_sent += (uint64_t)sent;
    w->light_job = (uint64_t)r->id;
    double now = rb_now();
    for (int i = 0; i < n; i++) {
        r->light_state[ids[i]] = PART_OUT;
        r->light_owner[ids[i]] = w->conn->session;
    }
    free(ids);
    w->light_out = n;
    w->light_batch = n;
    w->light_sent_s = now;
    return 1;
}

/* Every idle ready worker a batch; the end once every part is done, or
 * none is out and nobody is left to take one. */
static void light_pump(run_t *r)
{
    for (int i = 0; i < r->c->nconns; i++) {
        coord_worker_t *w = light_worker(r, r->c->conns[i]);
        if (w && w->light_out == 0 && !w->light_late)
            light_hand(r, w);
    }
    int out = 0;
    for (int k = 0; k < r->light_n; k++)
        out += r->light_state[k] == PART_OUT;
    if (r->light_done == r->light_n) {
        light_end(r);
        return;
    }
    if (out == 0 && (light_ready(r) > 0 || rb_now() >= r->light_t0 + COORD_LIGHT_GRACE_S)) {
        light_end(r); /* every worker late, or none came: the rest is lit here */
        return;
    }
    light_arm(r);
}

static void light_give_back(run_t *r, uint64_t session)
{
    for (int k = 0; k < r->light_n; k++)
        if (r->light_state[k] == PART_OUT && r->light_owner[k] == session)
            r->light_state[k] = PART_TODO;
}

/* When w's batch is late (rb_now seconds). */
static double light_due(const run_t *r, const coord_worker_t *w)
{
    double allow = r->c->o.iteration_timeout_s;
    if (r->light_nper > 0) {
        double *s = rb_malloc((size_t)r->light_nper * sizeof *s);
        memcpy(s, r->light_per, (size_t)r->light_nper * sizeof *s);
        qsort(s, (size_t)r->light_nper, sizeof *s, coord__cmp_double);
        double med = s[r->light_nper / 2];
        free(s);
        allow = fmin(allow, fmax(r->c->o.share_min_s > 0 ? r->c->o.share_min_s : COORD_SHARE_MIN_S,
                                 COORD_LIGHT_SLOWER * med * w->light_batch));
    }
    return w->light_sent_s + allow;
}

static void on_light_timer(uv_timer_t *t)
{
    struct coord *c = t->data;
    run_t *r = c->run;
    if (!r || r->phase != RUN_LIGHT)
        return;
    double now = rb_now();
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = light_worker(r, c->conns[i]);
        if (!w || w->light_out == 0 || now < light_due(r, w))
            continue;
        coord__log(c, "job %lld: worker \"%s\" late with %d luxel parts: handed to others", (long long)r->id,
                   c->conns[i]->name, w->light_out);
        light_give_back(r, c->conns[i]->session);
        w->light_out = 0;
        w->light_late = 1; /* it gets no more */
    }
    light_pump(r);
}

static void light_arm(run_t *r)
{
    struct coord *c = r->c;
    double now = rb_now(), when = now + c->o.iteration_timeout_s;
    if (light_ready(r) == 0)
        when = fmin(when, r->light_t0 + COORD_LIGHT_GRACE_S);
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = light_worker(r, c->conns[i]);
        if (w && w->light_out > 0)
            when = fmin(when, light_due(r, w));
    }
    c->iter_timer.data = c;
    uv_timer_start(&c->iter_timer, on_light_timer, (uint64_t)(fmax(0, when - now) * 1000) + 1, 0);
}

static void light_end(run_t *r)
{
    uv_timer_stop(&r->c->iter_timer);
    int missing = r->light_n - r->light_done;
    coord__log(r->c, "job %lld: luxel phase: %d of %d parts lit by the workers (%d of them before a restart) in %.2f s%s",
               (long long)r->id, r->light_done, r->light_n, r->light_stored, rb_now() - r->light_t0,
               missing ? ", the rest lit here" : "");
    r->light_s = rb_now() - r->light_t0;
    r->phase = RUN_OUTPUT;
    coord__release_all(r);
    coord__start_outputs(r);
}

void coord__light_start(run_t *r)
{
    bake_out_opts_t o = params_out_opts(&r->params);
    if (!bake_light_parted(r->job, &o)) {
        coord__release_all(r);
        coord__start_outputs(r);
        return;
    }
    r->light_n = bake_light_plan(r->job, &o, &r->light_first);
    r->light_state = rb_calloc((size_t)r->light_n, 1);
    r->light_owner = rb_calloc((size_t)r->light_n, sizeof *r->light_owner);
    r->light_per = rb_calloc((size_t)r->light_n, sizeof *r->light_per);
    r->light_part = lmpart_new(r->job->scene->npolys);
    r->light_who = rb_calloc((size_t)r->light_n, sizeof *r->light_who);
    r->light_bad = rb_calloc((size_t)r->light_n, 1);
    r->light_rad = wire_radiance_pack(r->st->radiance, r->dims.npatches, &r->light_rad_len);
    light_key(r);
    light_restore(r);
    r->light_t0 = rb_now();
    r->phase = RUN_LIGHT;
    for (int i = 0; i < r->c->nconns; i++) {
        coord_worker_t *w = light_worker(r, r->c->conns[i]);
        if (w)
            w->light_out = 0, w->light_late = 0;
    }
    coord__log(r->c, "job %lld: luxel phase in %d parts over %d workers (%d parts from the store)", (long long)r->id,
               r->light_n, light_ready(r), r->light_stored);
    light_pump(r);
}

void coord__light_msg(run_t *r, conn_t *conn, const wire_msg_t *m, size_t bytes)
{
    coord_worker_t *w = conn->user;
    if (m->type == WIRE_READY) { /* one assigned during the phase (coord__worker_open) */
        if (m->job_id != (uint64_t)r->id || w->ready)
            return;
        w->ready = 1;
        coord__log(r->c, "%s (session %llu): worker \"%s\" ready for job %lld's luxel phase", conn->peer,
                   (unsigned long long)conn->session, conn->name, (long long)r->id);
        light_pump(r);
        return;
    }
    if (m->type == WIRE_ERROR && !w->ready) {
        w->failed = 1;
        conn_log(conn, "worker \"%s\" cannot load job %lld: %s", conn->name, (long long)r->id, m->error.text);
        return;
    }
    if (m->type == WIRE_ERROR) {
        conn_fail(conn, 0, "worker \"%s\" failed in job %lld's luxel phase: %s", conn->name, (long long)r->id,
                  m->error.text);
        return;
    }
    if (m->type != WIRE_LIGHT_RESULT)
        return; /* a Ready or a late IterationResult: nothing to do now */
    const wire_light_result_t *lr = &m->light_result;
    if (lr->job_id != (uint64_t)r->id)
        return; /* a job released meanwhile */
    r->bytes_received += bytes;
    int k = (int)lr->part;
    if (k < 0 || k >= r->light_n) {
        conn_fail(conn, WIRE_CODE_PROTOCOL, "LightResult for part %u of %d", lr->part, r->light_n);
        return;
    }
    if (r->light_state[k] != PART_OUT || r->light_owner[k] != conn->session)
        return; /* handed to another meanwhile (this one was late), or done: nothing to count */
    rb_err_t err;
    if (lmpart_put(r->light_part, r->light_first[k], r->light_first[k + 1], lr->charts, lr->charts_len, &err) < 0) {
        conn_fail(conn, WIRE_CODE_PROTOCOL, "worker \"%s\": LightResult for job %lld part %d refused: %s", conn->name,
                  (long long)r->id, k, err.msg);
        return; /* coord__light_gone gives its parts back */
    }
    r->light_state[k] = PART_DONE;
    r->light_done++;
    snprintf(r->light_who[k], sizeof r->light_who[k], "%s", conn->name);
    /* Kept, so that a coordinator restarted before the outputs are
     * stored does not light it again; a store that refuses costs only that. */
    if (store_light_part_put(r->c->store, r->id, k, r->light_key, lr->charts, lr->charts_len, &err) < 0)
        coord__log(r->c, "job %lld: luxel part %d not stored: %s", (long long)r->id, k, err.msg);
    if (w->light_out > 0)
        w->light_out--;
    if (w->light_batch > 0 && lr->seconds >= 0 && isfinite(lr->seconds))
        r->light_per[r->light_nper++ % r->light_n] = lr->seconds / w->light_batch;
    r->light_nper = RB_MIN(r->light_nper, r->light_n);
    if (w->light_out == 0)
        light_pump(r);
}

void coord__light_gone(run_t *r, conn_t *conn)
{
    coord_worker_t *w = conn->user;
    conn->closing = 1;
    light_give_back(r, conn->session);
    w->light_out = 0;
    light_pump(r);
}

/* Whether part k is checked under --verify: a hash of the job and the
 * part against the fraction, so a resumed job checks the same parts. */
static int light_pick(const run_t *r, int k)
{
    double f = r->c->o.verify;
    if (f <= 0)
        return 0;
    uint64_t x = (uint64_t)r->id * 0x9e3779b97f4a7c15ull ^ (uint64_t)k * 0x94d049bb133111ebull ^ 0x6c69676874ull;
    x ^= x >> 31;
    x *= 0xd6e8feb86659fd93ull;
    x ^= x >> 32;
    return f >= 1 || (double)(x >> 11) / 9007199254740992.0 < f;
}

void coord__light_verify(run_t *r, const bake_out_opts_t *o)
{
    if (r->light_n <= 0 || r->c->o.verify <= 0)
        return;
    lmpart_t *rec = lmpart_new(r->job->scene->npolys);
    int any = 0;
    for (int k = 0; k < r->light_n; k++)
        if (r->light_state[k] == PART_DONE && light_pick(r, k)) {
            lmpart_want(rec, r->light_first[k], r->light_first[k + 1]);
            any = 1;
        }
    bake_out_opts_t vo = *o;
    vo.part = rec;
    vo.luxels_lit = NULL;
    rb_err_t err;
    /* one recording for every part checked: the passes' set-up once */
    if (any && bake_light(r->job, r->st, &vo, &err) == 0)
        for (int k = 0; k < r->light_n; k++) {
            if (r->light_state[k] != PART_DONE || !light_pick(r, k))
                continue;
            r->light_verified++;
            if (!lmpart_same(rec, r->light_part, r->light_first[k], r->light_first[k + 1])) {
                lmpart_drop(r->light_part, r->light_first[k], r->light_first[k + 1]);
                r->light_bad[k] = 1;
                r->light_refused++;
            }
        }
    lmpart_free(rec);
}

void coord__light_verified(run_t *r)
{
    for (int k = 0; k < r->light_n; k++) {
        if (!r->light_bad[k])
            continue;
        char msg[256];
        snprintf(msg, sizeof msg, "luxel part %d from worker \"%s\" differs from the coordinator's own: lit here",
                 k, r->light_who[k][0] ? r->light_who[k] : "(the store)");
        coord__log(r->c, "job %lld: %s", (long long)r->id, msg);
        rb_err_t err;
        store_event_add(r->c->store, r->id, "verify", msg, &err);
    }
}

void coord__light_free(run_t *r)
{
    free(r->light_who);
    free(r->light_bad);
    free(r->light_first);
    free(r->light_state);
    free(r->light_owner);
    free(r->light_per);
    free(r->light_rad);
    lmpart_free(r->light_part);
}
