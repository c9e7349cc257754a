/*
 * coord_job.c - the job being run: one at a time, in queue order
 * (store_job_next). Its life:
 *
 *   queued -> preparing: the packed job and params from the store,
 *             bake_open_job in a uv work thread (the PVS from the PVS
 *             cache when the job's hash is there, else computed and
 *             cached after);
 *   running:  Assign to every worker; each iteration rad_select, split over
 *             the ready workers (schedule.c), Iterate, merge the results
 *             (wire_result_merge), rad_apply, checkpoint (a copy of the
 *             state, written on a work thread while the next iterations
 *             run: coord_ckpt.c) or progress;
 *   the end:  converged / max_iterations / stop -> Release, a final
 *             checkpoint (after any in flight), once it has landed
 *             bake_write in a work thread into a memory sink, each file
 *             from it into the store, done or stopped;
 *             cancel -> Release, cancelled, nothing written.
 *
 * A worker that fails while it holds shares (gone, dropped for silence,
 * late past the iteration deadline, a bad result, an Error) has them voided
 * and their shooters split again over the ready workers; with none ready
 * they wait ("waiting for workers"). The merged delta is bit-identical
 * whatever the split (rad.h), so the result does not depend on any of it.
 *
 * Ownership: run_t and its job live until the end of the run and of every
 * work using them (run->works); a run ended while works are in flight is
 * marked dead and freed by the last one.
 */
#include "coord_int.h"

#include <dirent.h>
#include <errno.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#include "params.h"

#define PVS_CACHE_KEY "pvs-v1"

static void iter_begin(run_t *r);
static void finish(run_t *r, int why);

/* ---- helpers ------------------------------------------------------------------ */

static double solve_elapsed(const run_t *r)
{
    return r->base_elapsed + (rb_now() - r->t_run);
}

static coord_worker_t *worker_of(conn_t *k)
{
    return (k->open && !k->closing && k->role == WIRE_ROLE_WORKER) ? k->user : NULL;
}

static void fifo_push(coord_worker_t *w, int k)
{
    if (w->nfifo == w->cap_fifo)
        rb_grow(&w->fifo, &w->cap_fifo, w->nfifo + 1, sizeof *w->fifo);
    w->fifo[w->nfifo++] = k;
}

/* Drop share k from w's queue, wherever it is. */
static void fifo_remove(coord_worker_t *w, int k)
{
    for (int i = 0; i < w->nfifo; i++)
        if (w->fifo[i] == k) {
            memmove(w->fifo + i, w->fifo + i + 1, (size_t)(w->nfifo - i - 1) * sizeof *w->fifo);
            w->nfifo--;
            return;
        }
}

/* The position in w's queue of its oldest share outside a reduction tree
 * (what a result without shares answers), -1 if none. */
static int fifo_star(const run_t *r, const coord_worker_t *w)
{
    for (int i = 0; i < w->nfifo; i++)
        if (!r->it.s[w->fifo[i]].tree)
            return i;
    return -1;
}

void coord__run_free(run_t *r)
{
    if (!r)
        return;
    rad_delta_free(r->delta);
    sched_iter_clear(&r->it);
    free(r->ids);
    free(r->orphans);
    rad_state_free(r->st);
    bake_free(r->job);
    sink_mem_clear(&r->out);
    free(r->pvs);
    free(r->cached_pvs);
    free(r->blob);
    free(r->leaf_cost);
    free(r->leaf_seen);
    free(r->light_leaf);
    coord__light_free(r);
    coord__ckpt_free(r);
    free(r);
}

/* The run is over (the store already says how): forget it, start the next. */
static void end_run(run_t *r)
{
    struct coord *c = r->c;
    if (c->run == r)
        c->run = NULL;
    uv_timer_stop(&c->iter_timer);
    if (r->works > 0)
        r->dead = 1;
    else
        coord__run_free(r);
    coord__kick(c);
}

/* ---- ends the store could not record ------------------------------------------------ */

const pending_state_t *coord__pending(const struct coord *c, int64_t id)
{
    for (int i = 0; i < c->npend; i++)
        if (c->pend[i].id == id)
            return &c->pend[i];
    return NULL;
}

static void pend_retry(uv_timer_t *t)
{
    struct coord *c = t->data;
    for (int i = 0; i < c->npend;) {
        pending_state_t *p = &c->pend[i];
        rb_err_t err;
        if (store_job_set_state(c->store, p->id, p->to, p->msg[0] ? p->msg : NULL, &err) == 0) {
            coord__log(c, "job %lld: its end (%s) is now recorded in the store", (long long)p->id,
                       store_state_name(p->to));
            c->pend[i] = c->pend[--c->npend];
            continue;
        }
        snprintf(p->why, sizeof p->why, "%s", err.msg);
        i++;
    }
    if (c->npend == 0)
        uv_timer_stop(&c->pend_timer);
}

int coord__set_final(struct coord *c, int64_t id, store_state_t to, const char *msg)
{
    rb_err_t err;
    if (store_job_set_state(c->store, id, to, msg, &err) == 0)
        return 0;
    coord__log(c, "job %lld: cannot record it as %s (retrying every %d ms): %s", (long long)id,
               store_state_name(to), COORD_PENDING_RETRY_MS, err.msg);
    pending_state_t *p = (pending_state_t *)coord__pending(c, id);
    if (!p) {
        if (c->npend == COORD_MAX_PENDING) {
            /* A store that refuses this many writes: the job stays as the
             * store has it, and a restart recovers it. */
            coord__log(c, "job %lld: %d ends already wait for the store; this one is left to a restart",
                       (long long)id, COORD_MAX_PENDING);
            return 1;
        }
        p = &c->pend[c->npend++];
    }
    p->id = id;
    p->to = to;
    snprintf(p->msg, sizeof p->msg, "%s", msg ? msg : "");
    snprintf(p->why, sizeof p->why, "%s", err.msg);
    if (!uv_is_active((uv_handle_t *)&c->pend_timer))
        uv_timer_start(&c->pend_timer, pend_retry, COORD_PENDING_RETRY_MS, COORD_PENDING_RETRY_MS);
    return 1;
}

static void fail_run(run_t *r, const char *msg)
{
    coord__log(r->c, "job %lld failed: %s", (long long)r->id, msg);
    coord__set_final(r->c, r->id, STORE_FAILED, msg);
    end_run(r);
}

/* Release the job on every worker that holds it. */
void coord__release_all(run_t *r)
{
    struct coord *c = r->c;
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        if (!w || w->job_id != (uint64_t)r->id)
            continue;
        wire_msg_t m = {.type = WIRE_RELEASE, .job_id = (uint64_t)r->id};
        conn_send(w->conn, &m, NULL);
        w->job_id = 0;
        w->ready = w->failed = w->took_part = 0;
        w->nfifo = 0;
        w->conn->dims = (wire_dims_t){0};
    }
}

static int ready_workers(run_t *r, uint64_t *sessions, int *threads)
{
    struct coord *c = r->c;
    int n = 0;
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        if (w && w->job_id == (uint64_t)r->id && w->ready && !w->failed) {
            sessions[n] = c->conns[i]->session;
            threads[n] = c->conns[i]->threads;
            n++;
        }
    }
    return n;
}

/* ---- assign ---------------------------------------------------------------------- */

static void send_assign(run_t *r, coord_worker_t *w)
{
    wire_msg_t m = {.type = WIRE_ASSIGN};
    wire_assign_t *a = &m.assign;
    a->job_id = (uint64_t)r->id;
    a->dims = r->dims;
    a->params = r->params;
    a->geometry = r->blob;
    a->geometry_len = r->blob_len;
    a->pvs = r->pvs;
    a->pvs_len = r->pvs ? r->pvs_len : 0;
    /* The initial share, informational: this worker alone over all leaves
     * and lights; the real shares come with each Iterate. */
    a->leaves = rb_malloc((size_t)r->dims.nleaves * sizeof(int));
    for (int l = 0; l < r->dims.nleaves; l++)
        a->leaves[l] = l;
    a->nleaves = r->dims.nleaves;
    a->lights = rb_malloc((size_t)RB_MAX(r->dims.nlights, 1) * sizeof(int));
    for (int l = 0; l < r->dims.nlights; l++)
        a->lights[l] = l;
    a->nlights = r->dims.nlights;
    w->job_id = (uint64_t)r->id;
    w->ready = w->failed = w->took_part = 0;
    w->nfifo = 0;
    w->light_out = w->light_late = 0;
    w->conn->dims = r->dims;
    long n = conn_send(w->conn, &m, &r->dims);
    if (n > 0)
        r->bytes_sent += (uint64_t)n;
    free(a->leaves);
    free(a->lights);
}

void coord__worker_open(struct coord *c, conn_t *conn)
{
    run_t *r = c->run;
    if (r && (r->phase == RUN_RUNNING || r->phase == RUN_LIGHT))
        send_assign(r, conn->user); /* in the luxel phase too: it takes parts once ready */
}

/* ---- one iteration -------------------------------------------------------------- */

/* Share k's work: the receivers of its shooters (lights: theirs; a sun
 * sees every patch) per thread of its worker. */
static double share_work(const run_t *r, int k, int threads)
{
    const sched_share_t *s = &r->it.s[k];
    double work = 0;
    for (int i = 0; i < s->npatches; i++)
        work += r->leaf_seen[r->job->patches->p[s->patches[i]].leaf];
    for (int i = 0; i < s->nlights; i++) {
        int l = r->light_leaf ? r->light_leaf[s->lights[i]] : -1;
        work += r->job->scene->lights[s->lights[i]].falloff == SCENE_LIGHT_SUN || l < 0 ? r->job->patches->n
                                                                                        : r->leaf_seen[l];
    }
    return work / RB_MAX(1, threads);
}

/* Where share k's worker takes partial sums: "HOST:PORT" into out;
 * 0 if that worker is gone meanwhile. */
static int peer_addr(run_t *r, int k, char *out, size_t cap)
{
    conn_t *conn = coord__find(r->c, r->it.s[k].worker);
    coord_worker_t *w = conn ? conn->user : NULL;
    if (!w)
        return 0;
    coord__peer_addr(conn, w->peer_port, out, cap);
    return 1;
}

/* The Iterate's tree fields for node k: its parent's address, its
 * children, the iteration's key and its waits (coord_int.h). */
static void tree_fields(run_t *r, int k, wire_iterate_t *it)
{
    const sched_share_t *s = &r->it.s[k];
    it->tree = 1;
    memcpy(it->tree_key, r->tree_key, sizeof it->tree_key);
    it->nchildren = s->nchildren;
    it->children = (int *)s->children; /* only read while encoding */
    it->wait_ms = r->tree_base_ms * s->height;
    /* A node whose parent's worker is gone meanwhile is sent as a root:
     * its subtree's sum comes here, where the parent's would have taken
     * it (the parent's own share is redone as any orphan is). */
    if (s->parent >= 0 && peer_addr(r, s->parent, it->parent, sizeof it->parent)) {
        it->parent_share = s->parent;
        it->parent_wait_ms = r->tree_base_ms * r->it.s[s->parent].height + COORD_TREE_ACK_MS;
    }
}

/* Make the shares [first, end) of a first hand-out a reduction tree, of
 * those whose workers take partial sums and that --verify does not pick
 * (a verified share is compared alone), and set each node's due time: the
 * root's waits, one more level and COORD_TREE_ACK_MS after it was sent. */
static int verify_pick(const run_t *r, int k);
static void plan_tree(run_t *r, int first, int end)
{
    int *nodes = rb_malloc((size_t)RB_MAX(end - first, 1) * sizeof *nodes);
    int n = 0;
    double most = 0;
    for (int k = first; k < end; k++) {
        conn_t *conn = coord__find(r->c, r->it.s[k].worker);
        coord_worker_t *w = conn ? conn->user : NULL;
        if (w)
            most = fmax(most, r->it.s[k].work);
        if (w && w->peer_port > 0 && !verify_pick(r, k))
            nodes[n++] = k;
    }
    /* The waits come from the time per unit of work that shares sent
     * straight here took (a tree's sums time its waits too, not just its
     * shots), times this iteration's largest share: the lights' iteration
     * and the patches' after it differ by far more than COORD_TREE_SLOWER.
     * Until one such share is timed (the run's first iteration), no tree. */
    double base = COORD_TREE_SLOWER * r->unit_s * most * 1000;
    r->tree_base_ms = (int)RB_MIN(RB_MAX(base, COORD_TREE_MIN_MS), COORD_TREE_MAX_MS);
    if (n >= 2 && r->unit_s > 0) {
        r->tree_iter = 1;
        wire_nonce(r->tree_key); /* fresh per iteration: the seal's nonce is the share */
        sched_tree(&r->it, nodes, n);
        int root = r->it.s[nodes[0]].height;
        double due = rb_now() + (double)(r->tree_base_ms * (root + 1) + 2 * COORD_TREE_ACK_MS) / 1000.0;
        for (int i = 0; i < n; i++)
            r->it.s[nodes[i]].due_s = due;
    }
    free(nodes);
}

static void send_share(run_t *r, int k)
{
    sched_share_t *s = &r->it.s[k];
    conn_t *conn = coord__find(r->c, s->worker);
    coord_worker_t *w = conn ? conn->user : NULL;
    if (!w) {
        /* cannot happen: shares go to ready workers only */
        sched_void(&r->it, k);
        return;
    }
    fifo_push(w, k);
    s->sent_s = rb_now();
    wire_msg_t m = {.type = WIRE_ITERATE};
    wire_iterate_t *it = &m.iterate;
    it->job_id = (uint64_t)r->id;
    it->iteration = r->st->iteration;
    it->exp = r->delta->exp;
    it->has_ambient = r->ro.overshoot != 0;
    it->ambient = r->delta->ambient;
    it->shooters = s->patches;
    it->nshooters = s->npatches;
    it->light_shooters = s->lights;
    it->nlight_shooters = s->nlights;
    it->changed = s->patches;
    it->nchanged = s->npatches;
    it->share = k;
    if (s->tree)
        tree_fields(r, k, it);
    it->unshot = rb_malloc((size_t)RB_MAX(s->npatches, 1) * sizeof(vec3_t));
    for (int i = 0; i < s->npatches; i++)
        it->unshot[i] = r->st->unshot[s->patches[i]];
    long n = conn_send(conn, &m, &r->dims);
    if (n > 0) {
        r->bytes_sent += (uint64_t)n;
        r->iter_bytes += (uint64_t)n;
        w->iter_bytes += (uint64_t)n;
    }
    /* on failure conn.c is closing it: worker_gone redoes the share */
    free(it->unshot);
}

/* Hand out ids[0..n) over the ready workers; 0 if there are none. tree:
 * the iteration's first hand-out, which may be a reduction tree (redone
 * shares go straight to the coordinator). */
static int hand_out(run_t *r, const int *ids, int n, int tree)
{
    struct coord *c = r->c;
    uint64_t *sessions = rb_malloc((size_t)RB_MAX(c->nconns, 1) * sizeof *sessions);
    int *threads = rb_malloc((size_t)RB_MAX(c->nconns, 1) * sizeof *threads);
    int nw = ready_workers(r, sessions, threads);
    if (nw > 0) {
        int *owner = rb_malloc((size_t)r->dims.nleaves * sizeof *owner);
        sched_partition(r->leaf_cost, r->dims.nleaves, threads, nw, owner);
        int first = sched_split(&r->it, r->job, r->light_leaf, owner, r->leaf_seen, threads, sessions, nw, ids, n);
        int end = r->it.n;
        for (int k = first; k < end; k++) { /* once: the tree's waits and the shares' allowance read it */
            conn_t *conn = coord__find(c, r->it.s[k].worker);
            r->it.s[k].work = conn ? share_work(r, k, conn->threads) : 0;
        }
        if (tree && c->o.reduce == COORD_REDUCE_TREE)
            plan_tree(r, first, end);
        for (int k = first; k < end; k++)
            send_share(r, k);
        free(owner);
    }
    free(sessions);
    free(threads);
    return nw;
}


int coord__cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

/* What its peers allow per unit of work (sched_share_t.work):
 * COORD_SHARE_SLOWER x the median time per unit of the shares of this
 * iteration done so far; 0 while none is done (then only the iteration's
 * own timeout holds). */
static double share_allowance(const run_t *r)
{
    double *t = rb_malloc((size_t)RB_MAX(r->it.n, 1) * sizeof *t);
    int n = 0;
    for (int k = 0; k < r->it.n; k++)
        if (r->it.s[k].state == SHARE_DONE && r->it.s[k].took_s >= 0)
            t[n++] = r->it.s[k].took_s / fmax(r->it.s[k].work, 1);
    double a = 0;
    if (n > 0) {
        qsort(t, (size_t)n, sizeof *t, coord__cmp_double);
        a = COORD_SHARE_SLOWER * (n % 2 ? t[n / 2] : 0.5 * (t[n / 2 - 1] + t[n / 2]));
    }
    free(t);
    return a;
}

/* When worker w's share at the head of its queue is due (its start: its
 * sending or w's last result, whichever is later), given allowance a per
 * unit of work (> 0). */
static double share_due(const run_t *r, const coord_worker_t *w, double a)
{
    int i = fifo_star(r, w);
    if (i < 0)
        return INFINITY; /* tree shares keep their own time (due_s) */
    const sched_share_t *s = &r->it.s[w->fifo[i]];
    double min_s = r->c->o.share_min_s > 0 ? r->c->o.share_min_s : COORD_SHARE_MIN_S;
    return fmax(s->sent_s, w->last_result_s) + fmax(min_s, a * fmax(s->work, 1));
}

/* The workers of r's job that are ready for it. */
static int ready_count(const run_t *r)
{
    int n = 0;
    for (int i = 0; i < r->c->nconns; i++) {
        coord_worker_t *w = worker_of(r->c->conns[i]);
        n += w && w->ready && !w->conn->closing && w->job_id == (uint64_t)r->id;
    }
    return n;
}

/* Arm the iteration timer for the earliest of the iteration's own
 * timeout and every outstanding share's due time. */
static void on_iter_timeout(uv_timer_t *t);
static int redo_share(run_t *r, int k, const char *why);
static void redo_orphans(run_t *r);
static void maybe_iter_end(run_t *r);
static void arm_iter_timer(run_t *r)
{
    struct coord *c = r->c;
    double now = rb_now(), when = r->iter_start_s + c->o.iteration_timeout_s, a = share_allowance(r);
    if (ready_count(r) < 2)
        a = 0; /* nobody to redo a late share: only the iteration's timeout */
    for (int i = 0; a > 0 && i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        if (w && w->nfifo > 0)
            when = fmin(when, share_due(r, w, a));
    }
    for (int k = 0; k < r->it.n; k++)
        if (r->it.s[k].tree && r->it.s[k].state == SHARE_OUT)
            when = fmin(when, r->it.s[k].due_s);
    double ms = fmax(0, (when - now) * 1000) + 1;
    uv_timer_start(&c->iter_timer, on_iter_timeout, (uint64_t)ms, 0);
}

static void on_iter_timeout(uv_timer_t *t)
{
    struct coord *c = t->data;
    run_t *r = c->run;
    if (!r || !r->in_iter)
        return;
    double now = rb_now(), a = share_allowance(r);
    int all = now >= r->iter_start_s + c->o.iteration_timeout_s;
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        if (!w || w->nfifo == 0)
            continue;
        if (all)
            conn_fail(w->conn, 0, "worker \"%s\": no result for iteration %d of job %lld within %g s: dropped",
                      w->conn->name, r->st->iteration, (long long)r->id, c->o.iteration_timeout_s);
        else if (a > 0 && now >= share_due(r, w, a) && ready_count(r) > 1)
            conn_fail(w->conn, 0,
                      "worker \"%s\": no result for iteration %d of job %lld within %.1f s (%g x its peers' median "
                      "time for its share's work, at least %g s): dropped",
                      w->conn->name, r->st->iteration, (long long)r->id,
                      share_due(r, w, a) - fmax(r->it.s[w->fifo[fifo_star(r, w)]].sent_s, w->last_result_s),
                      COORD_SHARE_SLOWER,
                      c->o.share_min_s > 0 ? c->o.share_min_s : COORD_SHARE_MIN_S);
    }
    if (c->run != r || !r->in_iter)
        return;
    /* a tree node whose sum did not come in time (its parent lost it, a
     * link failed, the tree is slow): shot again, without the tree */
    int late = 0;
    for (int k = 0; k < r->it.n; k++)
        if (r->it.s[k].tree && r->it.s[k].state == SHARE_OUT && now >= r->it.s[k].due_s)
            late += redo_share(r, k, "its sum did not reach the coordinator in time");
    if (late)
        redo_orphans(r), maybe_iter_end(r);
    if (c->run == r && r->in_iter)
        arm_iter_timer(r);
}

static void after_apply(run_t *r)
{
    struct coord *c = r->c;
    if (coord__ckpt_busy(r)) {
        /* One write at a time: this state's checkpoint (or progress row)
         * is skipped, a later one takes its place. */
        return;
    }
    double now = rb_now();
    int due;
    if (c->o.checkpoint_interval_s > 0)
        due = now - r->last_ck >= c->o.checkpoint_interval_s;
    else /* every iteration while checkpoints take < COORD_CHECKPOINT_SHARE of the solve time (the
          * writer's time: the workers do not wait for it) */
        due = r->ck_total <= COORD_CHECKPOINT_SHARE * (now - r->t_run);
    if (due) {
        coord__ckpt_write(r, solve_elapsed(r), 0);
    } else if (now - r->last_progress >= 1.0) {
        /* Progress between checkpoints is a commit (an fsync) too, so the
         * writer makes it, off the loop; a crash rolls it back to the
         * checkpoint's anyway, and clients read the live state, so once a
         * second is plenty. */
        r->last_progress = now;
        store_progress_t p = {.iteration = r->st->iteration, .residual = rad_residual(r->st), .rays = r->st->rays,
                              .elapsed_s = solve_elapsed(r)};
        coord__ckpt_progress(r, &p);
    }
}

static void iter_end(run_t *r)
{
    struct coord *c = r->c;
    uv_timer_stop(&c->iter_timer);
    uint64_t most = r->iter_bytes;
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        if (w && w->iter_bytes > most)
            most = w->iter_bytes;
    }
    if (r->iter_peer_max > most)
        most = r->iter_peer_max; /* a tree's busiest worker, as its root reported it */
    /* The time per unit of work, from an iteration without a tree only:
     * a share redone after a tree's failure waited behind its worker's
     * tree wait, and timing the next tree by it would stretch its waits
     * from one failure to the next. */
    if (r->unit_s_iter > 0 && !r->tree_iter)
        r->unit_s = r->unit_s_iter; /* this iteration's slowest share, per unit of work */
    r->unit_s_iter = 0;
    r->tree_iter = 0;
    r->max_proc_bytes += (double)most;
    r->max_proc_iters++;
    r->serial_from = rb_now();
    r->serial_cpu_from = rb_thread_cpu_now();
    int rc = rad_apply(r->job->rs, r->st, r->delta);
    rad_delta_free(r->delta);
    r->delta = NULL;
    r->redone += r->it.redone;
    sched_iter_clear(&r->it);
    r->in_iter = 0;
    if (rc < 0) {
        fail_run(r, "internal: the merged delta does not apply");
        return;
    }
    after_apply(r);
    iter_begin(r);
}

static void maybe_iter_end(run_t *r)
{
    if (r->in_iter && r->it.out == 0 && r->norphans == 0)
        iter_end(r);
}

/* Give the orphaned shooters to the ready workers, if any now. */
static void redo_orphans(run_t *r)
{
    if (r->norphans == 0)
        return;
    int n = r->norphans;
    int *ids = r->orphans;
    r->norphans = 0;
    r->orphans = NULL;
    if (!hand_out(r, ids, n, 0)) {
        r->orphans = ids;
        r->norphans = n;
        return;
    }
    free(ids);
}

/* Workers that hold the job's Assign but have not answered it yet. */
static int loading_workers(run_t *r)
{
    struct coord *c = r->c;
    int n = 0;
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        n += w && w->job_id == (uint64_t)r->id && !w->ready && !w->failed && !c->conns[i]->closing;
    }
    return n;
}

static void iter_begin(run_t *r);

static void on_load_grace(uv_timer_t *t)
{
    struct coord *c = t->data;
    run_t *r = c->run;
    if (!r || r->in_iter || r->load_grace_over)
        return;
    r->load_grace_over = 1;
    if (r->waiting)
        iter_begin(r);
}

static void iter_begin(run_t *r)
{
    struct coord *c = r->c;
    if (r->in_iter || r->phase != RUN_RUNNING)
        return;
    if (r->stop_req) {
        finish(r, RAD_STOPPED);
        return;
    }
    int why = rad_stop(r->st, &r->ro);
    if (why >= 0) {
        finish(r, why);
        return;
    }
    int n = rad_select(r->job->rs, r->st, &r->ro, r->ids);
    if (n == 0) {
        finish(r, RAD_CONVERGED);
        return;
    }
    uint64_t *sessions = rb_malloc((size_t)RB_MAX(c->nconns, 1) * sizeof *sessions);
    int *threads = rb_malloc((size_t)RB_MAX(c->nconns, 1) * sizeof *threads);
    int nw = ready_workers(r, sessions, threads);
    free(sessions);
    free(threads);
    /* The first iteration of a run waits (a few seconds at most) for the
     * workers that got the job with it: else the first Ready one shoots
     * it alone while the others are still loading the same scene. */
    if (!r->load_grace_over && loading_workers(r) > 0) {
        if (!r->load_grace_armed) {
            r->load_grace_armed = 1;
            uv_timer_start(&c->iter_timer, on_load_grace, COORD_LOAD_GRACE_MS, 0);
        }
        r->waiting = 1;
        return;
    }
    if (nw == 0) {
        r->waiting = 1;
        return;
    }
    if (!r->load_grace_over) {
        /* The solve's clock starts with its first iteration: loading the
         * job on the workers is preparation, not solving. */
        r->load_grace_over = 1;
        r->t_run = rb_now();
        r->last_ck = r->t_run;
    }
    r->waiting = 0;
    r->delta = rad_delta_new(r->job->rs, r->st);
    if (r->ro.overshoot) /* every share shoots with this one (the workers hold only their patches) */
        r->delta->ambient = rad_ambient(r->job->rs, r->st);
    r->in_iter = 1;
    r->iter_start_s = rb_now();
    r->iter_bytes = 0;
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        if (w)
            w->iter_bytes = 0;
    }
    r->iter_peer_max = 0;
    double t_hand = rb_now();
    hand_out(r, r->ids, n, 1);
    if (r->serial_from > 0) {
        r->serial_s += rb_now() - r->serial_from;
        /* the split and the Iterates' sends: on a machine with fewer
         * cores than workers, mostly the scheduler running the workers
         * the first sends woke (docs/scaling.md) */
        r->handout_s += rb_now() - t_hand;
        r->serial_cpu_s += rb_thread_cpu_now() - r->serial_cpu_from;
    }
    r->serial_from = 0;
    arm_iter_timer(r);
}

/* Void share k if it is still out, its shooters to the orphans (the caller
 * hands them out: redo_orphans). Returns 1 if it was out. */
static int redo_share(run_t *r, int k, const char *why)
{
    sched_share_t *s = &r->it.s[k];
    if (s->state != SHARE_OUT)
        return 0;
    conn_t *conn = coord__find(r->c, s->worker);
    coord_worker_t *w = conn ? worker_of(conn) : NULL;
    if (w)
        fifo_remove(w, k);
    int n;
    int *ids = sched_share_ids(&r->it, k, &n);
    sched_void(&r->it, k);
    if (s->tree)
        r->tree_lost++;
    coord__log(r->c, "job %lld iteration %d: share %d of %d shooters handed out again: %s", (long long)r->id,
               r->st->iteration, k, n, why);
    r->orphans = rb_realloc(r->orphans, (size_t)(r->norphans + n) * sizeof *r->orphans);
    memcpy(r->orphans + r->norphans, ids, (size_t)n * sizeof *ids);
    r->norphans += n;
    free(ids);
    return 1;
}

/* The tree nodes under share k still out: their sums went, or were going,
 * to a worker that is gone. */
static void redo_subtree(run_t *r, int k)
{
    const sched_share_t *s = &r->it.s[k];
    for (int c = 0; c < s->nchildren; c++) {
        int ch = s->children[c];
        if (redo_share(r, ch, "its parent in the reduction tree is gone"))
            redo_subtree(r, ch);
    }
}

/* Void w's outstanding shares and hand their shooters out again. */
static void redo_worker(run_t *r, coord_worker_t *w)
{
    if (!r->in_iter || w->nfifo == 0) {
        w->nfifo = 0;
        return;
    }
    int nf = w->nfifo;
    int *fifo = rb_malloc((size_t)nf * sizeof *fifo);
    memcpy(fifo, w->fifo, (size_t)nf * sizeof *fifo);
    w->nfifo = 0;
    for (int i = 0; i < nf; i++) {
        int n;
        int *ids = sched_share_ids(&r->it, fifo[i], &n);
        sched_void(&r->it, fifo[i]);
        coord__log(r->c, "job %lld iteration %d: share of %d shooters of \"%s\" handed out again", (long long)r->id,
                   r->st->iteration, n, w->conn->name);
        r->orphans = rb_realloc(r->orphans, (size_t)(r->norphans + n) * sizeof *r->orphans);
        memcpy(r->orphans + r->norphans, ids, (size_t)n * sizeof *ids);
        r->norphans += n;
        free(ids);
        if (r->it.s[fifo[i]].tree) {
            r->tree_lost++;
            redo_subtree(r, fifo[i]);
        }
    }
    free(fifo);
    redo_orphans(r);
    if (r->stop_req && r->norphans > 0) {
        /* stopping and nobody can finish this iteration: stop at the state reached */
        finish(r, RAD_STOPPED);
        return;
    }
    maybe_iter_end(r);
}

/* ---- verification: a fraction of the shares computed again here ------------------ */

/* Whether share k of this iteration is verified: a hash of (job,
 * iteration, share) under the fraction, so the choice is the same on a
 * resumed run and unknown to the worker when it computes. */
static int verify_pick(const run_t *r, int k)
{
    double f = r->c->o.verify;
    if (f <= 0)
        return 0;
    uint64_t x = (uint64_t)r->id * 0x9e3779b97f4a7c15ull ^ (uint64_t)r->st->iteration * 0xbf58476d1ce4e5b9ull ^
                 (uint64_t)k * 0x94d049bb133111ebull;
    x ^= x >> 31;
    x *= 0xd6e8feb86659fd93ull;
    x ^= x >> 32;
    return f >= 1 || (double)(x >> 11) / 9007199254740992.0 < f;
}

typedef struct verify_work {
    uv_work_t req;
    run_t *r;
    int k, iteration;
    uint64_t session;            /* the worker's connection */
    char name[WIRE_MAX_NAME + 1];
    int *ids;
    int n;
    rad_delta_t *theirs, *ours;
    int rc;
} verify_work_t;

static void verify_work(uv_work_t *req)
{
    verify_work_t *v = req->data;
    run_t *r = v->r;
    rad_opts_t ro = r->ro;
    ro.threads = 1; /* beside the loop and the other works, not over them */
    /* The state is the iteration's: nothing applies until this share
     * counts (it stays out). */
    v->rc = rad_shoot(r->job->rs, r->st, &ro, v->ids, v->n, v->ours);
}

static void verify_free(verify_work_t *v)
{
    rad_delta_free(v->theirs);
    rad_delta_free(v->ours);
    free(v->ids);
    free(v);
}

static void verify_done(uv_work_t *req, int status)
{
    (void)status;
    verify_work_t *v = req->data;
    run_t *r = v->r;
    struct coord *c = r->c;
    r->works--;
    if (r->dead || !r->in_iter || r->st->iteration != v->iteration || r->it.s[v->k].state != SHARE_OUT) {
        /* the iteration or the run ended meanwhile */
        verify_free(v);
        if (r->dead && r->works == 0)
            coord__run_free(r);
        return;
    }
    int same = v->rc == 0 && v->theirs->rays == v->ours->rays &&
               !memcmp(v->theirs->acc, v->ours->acc, (size_t)v->ours->npatches * 3 * sizeof *v->ours->acc);
    conn_t *conn = coord__find(c, v->session);
    coord_worker_t *w = conn ? conn->user : NULL;
    if (!same) {
        coord__log(c, "job %lld iteration %d: worker \"%s\" returned a share that differs from the coordinator's "
                   "recomputation (--verify): dropped, its share replaced by the coordinator's",
                   (long long)r->id, v->iteration, v->name);
        r->redone++;
        if (conn)
            conn_fail(conn, WIRE_CODE_PROTOCOL, "worker \"%s\": your result for job %lld iteration %d differs from the "
                      "coordinator's recomputation of the same share", v->name, (long long)r->id, v->iteration);
    } else if (w && !w->took_part) {
        w->took_part = 1;
        r->workers_seen++;
    }
    rb_err_t err;
    if (v->rc != 0 || rad_delta_merge(r->delta, v->ours) < 0) {
        rb_err_set(&err, RB_EINVAL, "job %lld iteration %d: the coordinator cannot recompute a share it verifies",
                   (long long)r->id, v->iteration);
        verify_free(v);
        fail_run(r, err.msg);
        return;
    }
    r->verified++;
    r->it.s[v->k].state = SHARE_DONE;
    r->it.out--;
    verify_free(v);
    maybe_iter_end(r);
}

static int verify_start(run_t *r, coord_worker_t *w, int k, const wire_result_t *res, rb_err_t *err)
{
    verify_work_t *v = rb_calloc(1, sizeof *v);
    v->r = r;
    v->k = k;
    v->iteration = r->st->iteration;
    v->session = w->conn->session;
    snprintf(v->name, sizeof v->name, "%s", w->conn->name);
    v->theirs = rad_delta_alloc(r->delta->npatches, r->delta->iteration, r->delta->exp);
    v->theirs->ambient = r->delta->ambient;
    v->ours = rad_delta_alloc(r->delta->npatches, r->delta->iteration, r->delta->exp);
    v->ours->ambient = r->delta->ambient;
    if (wire_result_merge(res, v->theirs, r->ro.overshoot, err) < 0) {
        verify_free(v);
        return RB_EINVAL;
    }
    v->n = res->nshooters + res->nlight_shooters;
    v->ids = rb_malloc((size_t)RB_MAX(v->n, 1) * sizeof *v->ids);
    memcpy(v->ids, res->shooters, (size_t)res->nshooters * sizeof *v->ids);
    for (int i = 0; i < res->nlight_shooters; i++)
        v->ids[res->nshooters + i] = RAD_LIGHT_ID(res->light_shooters[i]);
    v->req.data = v;
    r->works++;
    if (uv_queue_work(&r->c->loop, &v->req, verify_work, verify_done) < 0) {
        r->works--;
        verify_free(v);
        return rb_err_set(err, RB_EIO, "cannot queue the verification");
    }
    return 0;
}

/* ---- a reduction tree's sums ------------------------------------------------------ */

/* A sum from a node with a parent came here: its parent did not take it
 * (unreachable, or too slow). A parent that strikes out is a tree node no
 * more: its waits for children that never come would hold every
 * iteration. */
static void demote_parent(run_t *r, coord_worker_t *w, const wire_result_t *res)
{
    if (res->nshares > 1)
        w->peer_strikes = 0; /* it took a child's sum: the strikes count in a row */
    for (int i = 0; i < res->nshares; i++) {
        const sched_share_t *s = &r->it.s[res->shares[i]];
        if (s->worker != w->conn->session || s->parent < 0)
            continue;
        conn_t *pc = coord__find(r->c, r->it.s[s->parent].worker);
        coord_worker_t *pw = pc ? worker_of(pc) : NULL;
        if (pw && pw->peer_port > 0 && ++pw->peer_strikes >= COORD_TREE_STRIKES) {
            pw->peer_port = 0;
            coord__log(r->c, "%s (session %llu): worker \"%s\": %d sums of its children in a row came here "
                       "instead: no longer a node of the reduction tree", pc->peer, (unsigned long long)pc->session, pc->name,
                       pw->peer_strikes);
        }
        return;
    }
}

/* A sum over tree nodes (IterationResult.shares): from the root, or from a
 * node whose parent did not take it. It counts when every share it names
 * is still out and one is the sender's; its shooters must be exactly
 * theirs and pass rad_share_check like any result. A sum naming a share
 * already done or redone is a race (a late fallback, a parent that gave up
 * on a child), not a lie: it is dropped and the shares it named that are
 * still out are redone, never counted twice. */
static void on_tree_result(run_t *r, coord_worker_t *w, const wire_result_t *res, size_t bytes)
{
    conn_t *conn = w->conn;
    r->bytes_received += bytes;
    r->iter_bytes += bytes;
    w->iter_bytes += bytes;
    if (!r->in_iter || res->iteration < r->st->iteration) {
        coord__log(r->c, "job %lld: a reduction-tree sum for iteration %d from \"%s\" came after it ended: dropped",
                   (long long)r->id, res->iteration, conn->name);
        return;
    }
    int mine = 0, stale = 0;
    for (int i = 0; i < res->nshares; i++) {
        int k = res->shares[i];
        if (k >= r->it.n || !r->it.s[k].tree) {
            conn_fail(conn, WIRE_CODE_PROTOCOL, "IterationResult for job %lld iteration %d names share %d, not a node "
                      "of its reduction tree", (long long)r->id, res->iteration, k);
            return;
        }
        mine |= r->it.s[k].worker == conn->session;
        stale |= r->it.s[k].state != SHARE_OUT;
    }
    if (res->iteration != r->st->iteration || res->exp != r->delta->exp || !mine) {
        conn_fail(conn, WIRE_CODE_PROTOCOL, "IterationResult (iteration %d, exp %d, %d shares) is not a sum of this "
                  "worker's reduction tree (iteration %d, exp %d)", res->iteration, res->exp, res->nshares,
                  r->st->iteration, r->delta->exp);
        return;
    }
    if (stale) {
        int n = 0;
        for (int i = 0; i < res->nshares; i++)
            n += redo_share(r, res->shares[i], "a sum that held it also held a share done or redone");
        coord__log(r->c, "job %lld iteration %d: a sum of %d shares from \"%s\" overlaps shares done or redone: "
                   "dropped (%d redone)", (long long)r->id, res->iteration, res->nshares, conn->name, n);
        redo_orphans(r);
        maybe_iter_end(r);
        return;
    }
    int nids, np, nl, *patches, *lights;
    int *ids = sched_tree_ids(&r->it, res->shares, res->nshares, &nids, &patches, &np, &lights, &nl);
    rb_err_t err = {{0}};
    int ok = np == res->nshooters && nl == res->nlight_shooters &&
             !memcmp(patches, res->shooters, (size_t)np * sizeof *patches) &&
             !memcmp(lights, res->light_shooters, (size_t)nl * sizeof *lights);
    if (!ok)
        rb_err_set(&err, RB_EINVAL, "its %d+%d shooters are not those of the %d shares it names (%d+%d)",
                   res->nshooters, res->nlight_shooters, res->nshares, np, nl);
    else
        ok = rad_share_check(r->job->rs, r->st, &r->ro, r->delta->ambient, ids, nids, res->exp, res->receivers,
                             res->acc, res->nreceivers, res->rays, &err) == 0 &&
             wire_result_merge(res, r->delta, r->ro.overshoot, &err) == 0;
    free(ids);
    free(patches);
    free(lights);
    if (!ok) {
        /* the sum holds other workers' shares: redo them all, and drop
         * the one that sent it (its own go with it) */
        for (int i = 0; i < res->nshares; i++)
            if (r->it.s[res->shares[i]].worker != conn->session)
                redo_share(r, res->shares[i], "a sum that held it was refused");
        conn_fail(conn, WIRE_CODE_PROTOCOL, "worker \"%s\": IterationResult for job %lld iteration %d refused: %s",
                  conn->name, (long long)r->id, res->iteration, err.msg);
        redo_orphans(r); /* the sender is closing: not among the takers */
        maybe_iter_end(r);
        return;
    }
    double now = rb_now();
    int root = 0;
    for (int i = 0; i < res->nshares; i++) {
        sched_share_t *s = &r->it.s[res->shares[i]];
        conn_t *oc = coord__find(r->c, s->worker);
        coord_worker_t *ow = oc ? worker_of(oc) : NULL;
        if (ow) {
            fifo_remove(ow, res->shares[i]);
            if (!ow->took_part)
                r->workers_seen++;
            ow->took_part = 1;
        }
        s->state = SHARE_DONE;
        s->took_s = now - s->sent_s;
        r->it.out--;
        root |= s->parent < 0;
    }
    w->last_result_s = now;
    r->tree_sums++;
    demote_parent(r, w, res);
    r->receivers += (uint64_t)res->nreceivers;
    if (res->peer_bytes > r->iter_peer_max)
        r->iter_peer_max = res->peer_bytes;
    if (root) {
        /* the root is in: a node still out now comes only by its own
         * fallback, within its wait for its parent's answer */
        for (int k = 0; k < r->it.n; k++) {
            sched_share_t *s = &r->it.s[k];
            if (s->tree && s->state == SHARE_OUT && s->parent >= 0) {
                /* its wait for the parent's answer, and as long again to send */
                double by = s->sent_s +
                            (double)(r->tree_base_ms * r->it.s[s->parent].height + 2 * COORD_TREE_ACK_MS) / 1000.0;
                s->due_s = fmin(s->due_s, fmax(now + COORD_TREE_ACK_MS / 1000.0, by));
            }
        }
    }
    maybe_iter_end(r);
    if (r->c->run == r && r->in_iter)
        arm_iter_timer(r);
}

void coord__worker_gone(struct coord *c, conn_t *conn)
{
    coord_worker_t *w = conn->user;
    run_t *r = c->run;
    if (r && r->phase == RUN_LIGHT && w->job_id == (uint64_t)r->id) {
        coord__light_gone(r, conn);
        return;
    }
    if (!r || r->phase != RUN_RUNNING || w->job_id != (uint64_t)r->id) {
        w->nfifo = 0;
        return;
    }
    /* worker_of() no longer sees it (closing), so redo skips it */
    conn->closing = 1;
    redo_worker(r, w);
}

void coord__worker_msg(struct coord *c, conn_t *conn, wire_msg_t *m, size_t bytes)
{
    coord_worker_t *w = conn->user;
    run_t *r = c->run;
    int ours = r && r->phase == RUN_RUNNING && w->job_id == (uint64_t)r->id;
    if (r && r->phase == RUN_LIGHT && w->job_id == (uint64_t)r->id) {
        coord__light_msg(r, conn, m, bytes);
        return;
    }
    switch (m->type) {
    case WIRE_READY:
        if (!ours || m->job_id != (uint64_t)r->id)
            return; /* a Ready for a job released meanwhile */
        w->ready = 1;
        coord__log(c, "%s (session %llu): worker \"%s\" ready for job %lld", conn->peer,
                   (unsigned long long)conn->session, conn->name, (long long)r->id);
        if (r->waiting)
            iter_begin(r);
        else if (r->in_iter)
            redo_orphans(r), maybe_iter_end(r);
        return;
    case WIRE_ERROR:
        if (ours && (m->error.job_id == (uint64_t)r->id || m->error.job_id == 0)) {
            if (!w->ready) {
                w->failed = 1;
                conn_log(conn, "worker \"%s\" cannot load job %lld: %s", conn->name, (long long)r->id, m->error.text);
            } else {
                conn_fail(conn, 0, "worker \"%s\" failed on job %lld: %s", conn->name, (long long)r->id, m->error.text);
            }
        } else {
            conn_log(conn, "worker \"%s\" says: %s", conn->name, m->error.text);
        }
        return;
    case WIRE_RESULT: {
        const wire_result_t *res = &m->result;
        if (!ours || res->job_id != (uint64_t)r->id)
            return; /* a late result of a job released meanwhile */
        if (res->nshares > 0) {
            on_tree_result(r, w, res, bytes);
            return;
        }
        int at = r->in_iter ? fifo_star(r, w) : -1;
        if (at < 0) {
            conn_fail(conn, WIRE_CODE_PROTOCOL, "IterationResult for job %lld without an Iterate", (long long)r->id);
            return;
        }
        int k = w->fifo[at];
        if (res->iteration != r->st->iteration || res->exp != r->delta->exp ||
            !sched_matches(&r->it, k, res->shooters, res->nshooters, res->light_shooters, res->nlight_shooters)) {
            conn_fail(conn, WIRE_CODE_PROTOCOL,
                      "IterationResult (iteration %d, exp %d, %d+%d shooters) does not answer its Iterate (iteration %d, exp %d, %d+%d shooters)",
                      res->iteration, res->exp, res->nshooters, res->nlight_shooters, r->st->iteration, r->delta->exp,
                      r->it.s[k].npatches, r->it.s[k].nlights);
            return;
        }
        rb_err_t err;
        /* A worker is a peer like any other: its result must be one the
         * solver could have produced for its share (rad_share_check's
         * bounds), else it is dropped and the share redone elsewhere. */
        int ns = res->nshooters + res->nlight_shooters;
        int *ids = rb_malloc((size_t)RB_MAX(ns, 1) * sizeof *ids);
        for (int i = 0; i < res->nlight_shooters; i++)
            ids[i] = RAD_LIGHT_ID(res->light_shooters[i]);
        memcpy(ids + res->nlight_shooters, res->shooters, (size_t)res->nshooters * sizeof *ids);
        int ok = rad_share_check(r->job->rs, r->st, &r->ro, r->delta->ambient, ids, ns, res->exp, res->receivers,
                                 res->acc, res->nreceivers, res->rays, &err);
        free(ids);
        if (ok < 0) {
            conn_fail(conn, WIRE_CODE_PROTOCOL, "worker \"%s\": IterationResult for job %lld iteration %d refused: %s",
                      conn->name, (long long)r->id, res->iteration, err.msg);
            return;
        }
        if (verify_pick(r, k)) {
            /* checked bit for bit against the coordinator's own shot
             * before it counts (verify_done) */
            if (verify_start(r, w, k, res, &err) < 0) {
                conn_fail(conn, WIRE_CODE_PROTOCOL, "IterationResult: %s", err.msg);
                return;
            }
            fifo_remove(w, k);
            w->last_result_s = rb_now();
            r->bytes_received += bytes;
            r->iter_bytes += bytes;
            w->iter_bytes += bytes;
            r->receivers += (uint64_t)res->nreceivers;
            return;
        }
        if (wire_result_merge(res, r->delta, r->ro.overshoot, &err) < 0) {
            conn_fail(conn, WIRE_CODE_PROTOCOL, "IterationResult: %s", err.msg);
            return;
        }
        fifo_remove(w, k);
        double now = rb_now();
        r->it.s[k].took_s = now - fmax(r->it.s[k].sent_s, w->last_result_s);
        r->unit_s_iter = fmax(r->unit_s_iter, r->it.s[k].took_s / fmax(r->it.s[k].work, 1));
        w->last_result_s = now;
        r->it.s[k].state = SHARE_DONE;
        r->it.out--;
        r->bytes_received += bytes;
        r->iter_bytes += bytes;
        w->iter_bytes += bytes;
        r->receivers += (uint64_t)res->nreceivers;
        if (!w->took_part)
            r->workers_seen++;
        w->took_part = 1;
        maybe_iter_end(r);
        if (c->run == r && r->in_iter)
            arm_iter_timer(r); /* the shares still out are now timed by their peers */
        return;
    }
    case WIRE_LIGHT_RESULT:
        return; /* a part of a luxel phase over (or handed on): nothing to count */
    default:
        conn_fail(conn, WIRE_CODE_PROTOCOL, "unexpected %s from a worker", wire_type_name(m->type));
        return;
    }
}

/* ---- outputs --------------------------------------------------------------------- */

typedef struct out_work {
    uv_work_t req;
    run_t *r;
} out_work_t;

static bake_out_opts_t out_opts(run_t *r)
{
    bake_out_opts_t o = params_out_opts(&r->params);
    o.scene_label = r->scene_name;
    o.rad = &r->ro;
    o.solve_s = solve_elapsed(r);
    o.bytes_sent = r->bytes_sent;
    o.bytes_received = r->bytes_received;
    o.receivers = r->receivers;
    o.max_process_bytes = r->max_proc_iters ? r->max_proc_bytes / r->max_proc_iters : 0;
    o.tree_sums = r->tree_sums;
    o.tree_redone = r->tree_lost;
    o.serial_s = r->max_proc_iters ? r->serial_s / r->max_proc_iters : 0;
    o.handout_s = r->max_proc_iters ? r->handout_s / r->max_proc_iters : 0;
    o.serial_cpu_s = r->max_proc_iters ? r->serial_cpu_s / r->max_proc_iters : 0;
    o.checkpoints = r->checkpoints;
    o.checkpoint_s = r->ck_total;
    o.redone = r->redone;
    o.verified = r->verified;
    o.luxels_lit = &r->luxels_lit;
    o.part = r->light_part; /* the charts the workers lit */
    o.light_parts = r->light_n;
    o.light_parts_workers = r->light_done;
    o.light_parts_stored = r->light_stored;
    o.light_s = r->light_s;
    return o;
}

static void out_work(uv_work_t *req)
{
    out_work_t *ow = req->data;
    run_t *r = ow->r;
    bake_out_opts_t o = out_opts(r);
    o.workers = r->workers_seen;
    coord__light_verify(r, &o); /* --verify: some of the workers' parts lit again and compared */
    o.light_verified = r->light_verified;
    o.light_refused = r->light_refused;
    /* In memory: the loop thread hands the files to the store, which
     * alone may touch SQLite. */
    r->out_rc = bake_write(r->job, r->st, r->why, &o, &r->out.base, &r->out_err);
}

static void out_done(uv_work_t *req, int status)
{
    out_work_t *ow = req->data;
    run_t *r = ow->r;
    struct coord *c = r->c;
    free(ow);
    r->works--;
    if (r->dead) {
        sink_mem_clear(&r->out);
        if (r->works == 0)
            coord__run_free(r);
        return;
    }
    rb_err_t err;
    int rc = r->out_rc;
    if (rc < 0)
        err = r->out_err;
    coord__light_verified(r);
    /* A job's outputs together are bounded before any is stored: a
     * client-chosen size cannot fill the store through one job. */
    int64_t total = 0, bound = c->o.job_bytes_max > 0 ? c->o.job_bytes_max : COORD_JOB_BYTES_MAX;
    for (int i = 0; i < r->out.n; i++)
        total += (int64_t)r->out.files[i].len;
    if (rc == 0 && total > bound)
        rc = rb_err_set(&err, RB_ELIMIT, "the job's outputs come to %lld bytes, over the per-job bound of %lld "
                        "(radbake-server --max-job-bytes)", (long long)total, (long long)bound);
    for (int i = 0; rc == 0 && i < r->out.n; i++) {
        const sink_file_t *f = &r->out.files[i];
        rc = store_result_put(c->store, r->id, f->name, f->data, f->len, &err);
    }
    sink_mem_clear(&r->out);
    if (rc < 0) {
        fail_run(r, err.msg);
        return;
    }
    char stats[512];
    snprintf(stats, sizeof stats,
             "workers=%d bytes_sent=%llu bytes_received=%llu receivers=%llu checkpoints=%d checkpoint_s=%.3f redone=%d",
             r->workers_seen, (unsigned long long)r->bytes_sent, (unsigned long long)r->bytes_received,
             (unsigned long long)r->receivers, r->checkpoints, r->ck_total, r->redone);
    store_event_add(c->store, r->id, "stats", stats, &err);
    store_state_t to = r->why == RAD_STOPPED ? STORE_STOPPED : STORE_DONE;
    if (r->light_n > 0 && store_light_parts_clear(c->store, r->id, &err) < 0)
        coord__log(c, "job %lld: its luxel parts stay in the store: %s", (long long)r->id, err.msg);
    coord__set_final(c, r->id, to, NULL);
    coord__log(c, "job %lld %s after %d iterations (residual %.3g)", (long long)r->id, store_state_name(to),
               r->st->iteration, rad_residual(r->st));
    end_run(r);
}

/* The outputs' work, once the final checkpoint has landed. */
void coord__start_outputs(run_t *r)
{
    out_work_t *ow = rb_calloc(1, sizeof *ow);
    ow->r = r;
    ow->req.data = ow;
    r->works++;
    if (uv_queue_work(&r->c->loop, &ow->req, out_work, out_done) < 0) {
        r->works--;
        free(ow);
        fail_run(r, "cannot queue the output work");
    }
}

static void finish(run_t *r, int why)
{
    struct coord *c = r->c;
    uv_timer_stop(&c->iter_timer);
    if (r->in_iter) {
        rad_delta_free(r->delta);
        r->delta = NULL;
        r->redone += r->it.redone;
        sched_iter_clear(&r->it);
        r->in_iter = 0;
    }
    free(r->orphans);
    r->orphans = NULL;
    r->norphans = 0;
    r->waiting = 0;
    r->why = why;
    r->phase = RUN_OUTPUT;
    /* The final state's checkpoint lands (after any in flight) before the
     * outputs and the job's end are written: the store never holds an end
     * newer than its checkpoint, and report.json counts every checkpoint. */
    coord__ckpt_write(r, solve_elapsed(r), 0);
    coord__ckpt_then(r, coord__light_start);
}

/* ---- prepare ---------------------------------------------------------------------- */

/* A job's preparation budget: its own where it set one (at most the
 * server's: do_submit), else the server's. A job stored before the
 * server's limits were lowered keeps to the lower. */
static double prepare_timeout(const run_t *r)
{
    double t = r->c->o.prepare_timeout_s;
    return r->params.prepare_timeout > 0 && r->params.prepare_timeout < t ? r->params.prepare_timeout : t;
}

static size_t prepare_memory(const run_t *r)
{
    uint64_t m = (uint64_t)r->c->o.prepare_memory;
    if (r->params.prepare_memory > 0 && r->params.prepare_memory < m)
        m = r->params.prepare_memory;
    return m > SIZE_MAX ? SIZE_MAX : (size_t)m;
}

/* Whose budget it was, for the failure's message: the job's where it set
 * one no looser than the server's (the one that applies), else the server's. */
static const char *prepare_whose(const run_t *r, int memory)
{
    if (memory)
        return r->params.prepare_memory > 0 && r->params.prepare_memory <= (uint64_t)r->c->o.prepare_memory
                   ? "the job's --prepare-memory" : "radbake-server --prepare-memory";
    return r->params.prepare_timeout > 0 && r->params.prepare_timeout <= r->c->o.prepare_timeout_s
               ? "the job's --prepare-timeout" : "radbake-server --prepare-timeout";
}

/* The preparation ran past its deadline: the work stops at its next check
 * (between phases, inside the PVS flow) and prep_done fails the job. */
static void on_prepare_timeout(uv_timer_t *t)
{
    struct coord *c = t->data;
    run_t *r = c->run;
    if (!r || r->phase != RUN_PREPARING)
        return;
    coord__log(c, "job %lld: preparation past %g s: stopping it", (long long)r->id, prepare_timeout(r));
    r->prep_timed_out = 1;
    r->prep_stop = 1;
}

typedef struct prep_work {
    uv_work_t req;
    run_t *r;
} prep_work_t;

static void prep_work(uv_work_t *req)
{
    run_t *r = ((prep_work_t *)req->data)->r;
    job_input_t in;
    job_file_t *extra = NULL;
    scene_light_t *lights = NULL;
    if (job_input_unpack(r->blob, r->blob_len, &in, &extra, &lights, &r->prep_err) < 0)
        return;
    in.threads = 0;
    in.cancel = &r->prep_stop;
    in.max_bytes = prepare_memory(r);
    r->job = bake_open_job(&in, r->cached_pvs, r->cached_pvs_len, &r->prep_err);
    free(extra);
    free(lights);
    if (!r->job)
        return;
    if (r->cached_pvs) {
        r->pvs = r->cached_pvs;
        r->pvs_len = r->cached_pvs_len;
        r->cached_pvs = NULL;
    } else {
        r->pvs = job_pack_pvs(r->job->pvs, &r->pvs_len);
        r->cached_pvs_len = 0; /* marks: put it into the cache */
    }
    r->leaf_cost = sched_leaf_costs(r->job, &r->leaf_seen);
    r->light_leaf = sched_light_leaves(r->job);
}

static void prep_done(uv_work_t *req, int status)
{
    prep_work_t *pw = req->data;
    run_t *r = pw->r;
    struct coord *c = r->c;
    free(pw);
    r->works--;
    if (r->dead) {
        coord__log(c, "job %lld: its preparation %s", (long long)r->id,
                   r->job ? "ended after the job did" : "stopped");
        if (r->works == 0)
            coord__run_free(r);
        return;
    }
    rb_err_t err;
    uv_timer_stop(&c->iter_timer); /* the preparation's deadline */
    if (!r->job) {
        char msg[sizeof r->prep_err.msg + 96];
        if (r->prep_timed_out)
            snprintf(msg, sizeof msg, "preparation took more than %g s (%s)", prepare_timeout(r),
                     prepare_whose(r, 0));
        else if (r->prep_err.code == RB_ELIMIT && strstr(r->prep_err.msg, "memory budget"))
            snprintf(msg, sizeof msg, "%s (%s %.3g MiB)", r->prep_err.msg, prepare_whose(r, 1),
                     (double)prepare_memory(r) / 1048576.0);
        else
            snprintf(msg, sizeof msg, "%s", r->prep_err.msg);
        fail_run(r, msg);
        return;
    }
    /* what the preparation warns of (a coarse or no PVS, a loader's
     * notes) goes to the log and the job's events */
    for (int i = 0; i < r->job->scene->nwarnings; i++) {
        coord__log(c, "job %lld: warning: %s", (long long)r->id, r->job->scene->warnings[i]);
        store_event_add(c->store, r->id, "warning", r->job->scene->warnings[i], NULL);
    }
    if (r->pvs && !r->job->pvs_from_cache &&
        store_pvs_put(c->store, r->hash, PVS_CACHE_KEY, r->pvs, r->pvs_len, &err) < 0)
        coord__log(c, "job %lld: not cached: %s", (long long)r->id, err.msg);
    if (store_job_set_state(c->store, r->id, STORE_RUNNING, NULL, &err) < 0) {
        char msg[sizeof err.msg + 64];
        snprintf(msg, sizeof msg, "cannot record the job as running: %s", err.msg);
        fail_run(r, msg); /* not left preparing with nothing preparing it */
        return;
    }
    r->st = rad_state_new(r->job->rs);
    int rc = store_checkpoint_load_state(c->store, r->id, r->st, &err);
    if (rc < 0 && rc != RB_EEMPTY) {
        fail_run(r, err.msg);
        return;
    }
    if (rc == 0)
        coord__log(c, "job %lld resumes from its checkpoint at iteration %d", (long long)r->id, r->st->iteration);
    r->dims = (wire_dims_t){.npatches = r->job->patches->n, .nleaves = r->job->bsp->nleaves,
                            .nlights = r->job->scene->nlights};
    r->ids = rb_malloc((size_t)RB_MAX(rad_select_max(r->job->rs, &r->ro), 1) * sizeof *r->ids);
    r->phase = RUN_RUNNING;
    r->t_run = rb_now();
    r->last_ck = r->t_run;
    coord__log(c, "job %lld running: %d patches, %d leaves, %d lights%s", (long long)r->id, r->dims.npatches,
               r->dims.nleaves, r->dims.nlights, r->job->pvs_from_cache ? " (PVS from the cache)" : "");
    for (int i = 0; i < c->nconns; i++) {
        coord_worker_t *w = worker_of(c->conns[i]);
        if (w)
            send_assign(r, w);
    }
    iter_begin(r);
}

static void start_next(struct coord *c)
{
    int64_t id;
    rb_err_t err;
    if (c->run || c->stopping)
        return;
    if (store_job_next(c->store, &id, &err) < 0)
        return;
    store_job_t j = {0};
    if (store_job_get(c->store, id, &j, &err) < 0) {
        coord__log(c, "job %lld: %s", (long long)id, err.msg);
        return;
    }
    run_t *r = rb_calloc(1, sizeof *r);
    sink_mem_init(&r->out);
    r->c = c;
    r->id = id;
    r->phase = RUN_PREPARING;
    snprintf(r->scene_name, sizeof r->scene_name, "%s", j.scene_name);
    snprintf(r->hash, sizeof r->hash, "%s", j.job_hash ? j.job_hash : "");
    r->base_elapsed = j.progress.elapsed_s;
    c->run = r;
    int rc = store_job_input(c->store, id, &r->blob, &r->blob_len, &err);
    if (rc == 0)
        rc = params_load(j.params, r->blob, r->blob_len, &r->params, &err);
    store_job_clear(&j);
    if (rc == 0)
        rc = store_job_set_state(c->store, id, STORE_PREPARING, NULL, &err);
    if (rc < 0) {
        store_job_set_state(c->store, id, STORE_PREPARING, NULL, NULL); /* queued -> preparing -> failed */
        fail_run(r, err.msg);
        return;
    }
    wire_params_to_rad_opts(&r->params, &r->ro);
    if (r->hash[0] && !r->params.no_pvs &&
        store_pvs_get(c->store, r->hash, PVS_CACHE_KEY, &r->cached_pvs, &r->cached_pvs_len, &err) < 0)
        r->cached_pvs = NULL;
    coord__log(c, "job %lld preparing: %s", (long long)id, r->scene_name);
    prep_work_t *pw = rb_calloc(1, sizeof *pw);
    pw->r = r;
    pw->req.data = pw;
    r->works++;
    if (uv_queue_work(&c->loop, &pw->req, prep_work, prep_done) < 0) {
        r->works--;
        free(pw);
        fail_run(r, "cannot queue the prepare work");
        return;
    }
    uv_timer_start(&c->iter_timer, on_prepare_timeout, (uint64_t)(prepare_timeout(r) * 1000.0), 0);
}

static void on_kick(uv_idle_t *h)
{
    struct coord *c = h->data;
    uv_idle_stop(h);
    start_next(c);
}

void coord__kick(struct coord *c)
{
    if (!c->stopping && !c->run)
        uv_idle_start(&c->kick, on_kick);
}

/* ---- requests on the running job ----------------------------------------------------- */

int coord__job_info(struct coord *c, int64_t id, wire_job_info_t *ji, rb_err_t *err)
{
    store_job_t j = {0};
    if (store_job_get(c->store, id, &j, err) < 0)
        return RB_EINVAL;
    static const wire_job_state_t map[STORE_NSTATES] = {
        [STORE_QUEUED] = WIRE_JOB_QUEUED, [STORE_PREPARING] = WIRE_JOB_PREPARING, [STORE_RUNNING] = WIRE_JOB_RUNNING,
        [STORE_DONE] = WIRE_JOB_DONE, [STORE_STOPPED] = WIRE_JOB_STOPPED, [STORE_FAILED] = WIRE_JOB_FAILED,
        [STORE_CANCELLED] = WIRE_JOB_CANCELLED,
    };
    memset(ji, 0, sizeof *ji);
    ji->job_id = (uint64_t)id;
    ji->state = map[j.state];
    const pending_state_t *pend = coord__pending(c, id);
    if (pend) {
        /* what happened, not what the store still says */
        ji->state = map[pend->to];
        snprintf(ji->text, sizeof ji->text, "%s%snot yet recorded in the store (retrying): %s", pend->msg,
                 pend->msg[0] ? "; " : "", pend->why);
    }
    snprintf(ji->scene_name, sizeof ji->scene_name, "%s", j.scene_name);
    ji->iteration = j.progress.iteration;
    ji->residual = j.progress.residual;
    ji->rays = j.progress.rays;
    ji->patches = j.npatches > 0 ? j.npatches : 0;
    ji->submitted_unix = j.submitted > 0 ? (int64_t)j.submitted : 0;
    if (!pend && j.state == STORE_FAILED && j.error)
        snprintf(ji->text, sizeof ji->text, "%s", j.error);
    wire_params_t p;
    if (params_parse(j.params, &p, NULL) == 0)
        ji->threshold = p.threshold;
    store_job_clear(&j);
    run_t *r = c->run;
    if (r && r->id == id) {
        if (r->st) {
            ji->iteration = r->st->iteration;
            ji->residual = rad_residual(r->st);
            ji->rays = r->st->rays;
            ji->patches = r->dims.npatches;
        }
        uint64_t *s = rb_malloc((size_t)RB_MAX(c->nconns, 1) * sizeof *s);
        int *t = rb_malloc((size_t)RB_MAX(c->nconns, 1) * sizeof *t);
        ji->workers = r->phase == RUN_RUNNING || r->phase == RUN_LIGHT ? ready_workers(r, s, t) : 0;
        free(s);
        free(t);
        if (r->stop_req)
            ji->state = WIRE_JOB_STOPPING;
        if (r->waiting || (r->in_iter && r->norphans > 0))
            snprintf(ji->text, sizeof ji->text, "waiting for workers");
        if (r->phase == RUN_LIGHT)
            snprintf(ji->text, sizeof ji->text, "lighting luxels: %d of %d parts lit by the workers", r->light_done,
                     r->light_n);
        if (r->phase == RUN_OUTPUT)
            snprintf(ji->text, sizeof ji->text, "lighting luxels: %ld lit",
                     atomic_load_explicit(&r->luxels_lit, memory_order_relaxed));
    }
    return 0;
}

int coord__run_stop(struct coord *c, int64_t id)
{
    run_t *r = c->run;
    if (!r || r->id != id)
        return 0;
    if (!r->stop_req)
        coord__log(c, "job %lld: stop requested", (long long)id);
    r->stop_req = 1;
    if (r->phase == RUN_RUNNING && (r->waiting || (r->in_iter && r->norphans > 0)))
        finish(r, RAD_STOPPED);
    return 1;
}

int coord__run_cancel(struct coord *c, int64_t id)
{
    run_t *r = c->run;
    if (!r || r->id != id)
        return 0;
    coord__release_all(r);
    free(r->orphans);
    r->orphans = NULL;
    r->norphans = 0;
    r->cancel_req = 1;
    r->prep_stop = 1; /* a preparation in flight stops at its next check instead of running to its end */
    coord__ckpt_drop(r); /* a checkpoint still waiting to be written: nothing more of the job is */
    coord__set_final(c, id, STORE_CANCELLED, NULL);
    coord__log(c, "job %lld cancelled", (long long)id);
    end_run(r);
    return 1;
}

/* ---- preview --------------------------------------------------------------------------- */

typedef struct prev_work {
    uv_work_t req;
    run_t *r;
    rad_state_t *st;
    uint64_t session;
    void *png;
    size_t len;
    int rc;
    rb_err_t err;
} prev_work_t;

static void prev_work(uv_work_t *req)
{
    prev_work_t *pw = req->data;
    bake_out_opts_t o = params_out_opts(&pw->r->params);
    pw->rc = bake_preview_png(pw->r->job, pw->st, &o, &pw->png, &pw->len, &pw->err);
}

static void prev_done(uv_work_t *req, int status)
{
    prev_work_t *pw = req->data;
    run_t *r = pw->r;
    struct coord *c = r->c;
    r->works--;
    conn_t *conn = c->stopping ? NULL : coord__find(c, pw->session);
    if (conn && !conn->closing) {
        if (pw->rc == 0) {
            coord__send_file(c, conn, (uint64_t)r->id, "preview.png", pw->png, pw->len);
            pw->png = NULL; /* coord__send_file took it */
        } else {
            wire_msg_t m = {.type = WIRE_ERROR};
            m.error.code = WIRE_CODE_INTERNAL;
            m.error.job_id = (uint64_t)r->id;
            snprintf(m.error.text, sizeof m.error.text, "preview: %s", pw->err.msg);
            conn_send(conn, &m, NULL);
        }
    }
    free(pw->png);
    rad_state_free(pw->st);
    free(pw);
    if (r->dead && r->works == 0)
        coord__run_free(r);
}

int coord__run_preview(struct coord *c, conn_t *conn, int64_t id)
{
    run_t *r = c->run;
    if (!r || r->id != id || r->phase != RUN_RUNNING || !r->st)
        return 0;
    prev_work_t *pw = rb_calloc(1, sizeof *pw);
    pw->r = r;
    pw->st = coord__state_copy(r->job->rs, r->st);
    pw->session = conn->session;
    pw->req.data = pw;
    r->works++;
    if (uv_queue_work(&c->loop, &pw->req, prev_work, prev_done) < 0) {
        r->works--;
        rad_state_free(pw->st);
        free(pw);
        return 0;
    }
    return 1;
}

/* ---- graceful stop ------------------------------------------------------------------------ */

void coord__run_shutdown(struct coord *c)
{
    run_t *r = c->run;
    if (!r)
        return;
    if (r->phase == RUN_RUNNING && r->st) {
        /* written after any in flight; the loop runs until it has landed
         * (the run is dead by then, freed by its last work) */
        coord__ckpt_write(r, solve_elapsed(r), 1);
    }
    free(r->orphans);
    r->orphans = NULL;
    r->norphans = 0;
    c->run = NULL;
    if (r->works > 0)
        r->dead = 1;
    else
        coord__run_free(r);
}
