/*
 * coord_ckpt.c - the running job's checkpoints (and progress rows), written off
 * the loop.
 *
 * The solve is bulk-synchronous: whatever the loop thread does between
 * the last result of an iteration and the next Iterates, every worker
 * waits for. A checkpoint is a SQLite write transaction of the whole
 * state and its commit, an fsync (E1M1, 12k patches: 12 ms of a 20 ms
 * serial part when the loop wrote it). So the loop only copies the state
 * (48 bytes a patch plus one a light, into the last checkpoint's buffer:
 * 0.05 ms for E1M1) and a uv work thread packs the copy into the store
 * and commits it while the next iterations run.
 *
 * The writer has a database connection of its own (c->ck_store, opened
 * by coord.c on the same file). A store_t is one sqlite3 handle with its
 * prepared statements cached on it (store.c's stm()) and a transaction
 * open on it from BEGIN IMMEDIATE to COMMIT: two threads sharing one
 * would run statements inside each other's transactions, which a
 * serialized handle (SQLITE_OPEN_FULLMUTEX) does not prevent: it locks
 * per call, not per transaction. Two connections in WAL mode need no
 * locking of ours: the loop's reads see the last commit and never wait;
 * a write from the loop waits (busy_timeout) for the writer's commit, so
 * the loop writes nothing routine itself: the progress row between
 * checkpoints (a commit, an fsync, too) goes through the writer the same
 * way, and is skipped while a write is in flight.
 *
 * Order: at most one write is in flight, so checkpoints land in the order
 * of their states and the one in the store is the newest landed. A write
 * that must happen (a job's end, a graceful stop) waits behind the one in
 * flight (ck_next); one that is merely due is skipped while one is in
 * flight. A job's end (its outputs, its final state) starts only once the
 * last write has landed (coord__ckpt_then), so a crash never leaves an
 * older checkpoint beside a newer end, and a resume starts from the last
 * state the run wrote. A graceful stop marks the run dead and uv_run
 * returns only once its works are done, so the stop's checkpoint lands
 * before coord_run returns; the last work frees the run (run->works).
 */
#include "coord_int.h"

#include <assert.h>
#include <stdlib.h>
#include <string.h>

typedef struct ckpt_work {
    uv_work_t req;
    run_t *r;
    /* what the work thread reads: its own, never the run's (the loop goes
     * on changing the run meanwhile) */
    store_t *store;
    int64_t id;
    rad_state_t *st; /* the copy written (owned); NULL: the progress row p alone */
    double elapsed_s;
    store_progress_t p;
    int announce;
    /* what it returns */
    double took_s;
    int rc;
    rb_err_t err;
} ckpt_work_t;

/* Copy s into d, a state of the same scene. */
static void state_assign(rad_state_t *d, const rad_state_t *s)
{
    assert(d->npatches == s->npatches && d->nlights == s->nlights);
    memcpy(d->radiance, s->radiance, (size_t)s->npatches * sizeof *d->radiance);
    memcpy(d->unshot, s->unshot, (size_t)s->npatches * sizeof *d->unshot);
    if (s->nlights)
        memcpy(d->light_shot, s->light_shot, (size_t)s->nlights);
    d->iteration = s->iteration;
    d->rays = s->rays;
    d->emitted = s->emitted;
    d->absorbed = s->absorbed;
    d->unshot_power = s->unshot_power;
    d->shot = s->shot;
    d->escaped = s->escaped;
    /* rad_residual reads these: the checkpoint's progress row records it */
    d->overshot = s->overshot;
    d->unshot_abs = s->unshot_abs;
}

rad_state_t *coord__state_copy(const rad_scene_t *rs, const rad_state_t *s)
{
    rad_state_t *d = rad_state_new(rs);
    state_assign(d, s);
    return d;
}

static void ckpt_free(ckpt_work_t *w)
{
    if (!w)
        return;
    rad_state_free(w->st);
    free(w);
}

static void ckpt_work(uv_work_t *req)
{
    ckpt_work_t *w = req->data;
    double t0 = rb_now();
    if (w->st)
        w->rc = store_checkpoint_put_state(w->store, w->id, w->st, w->elapsed_s, &w->err);
    else
        w->rc = store_job_progress(w->store, w->id, &w->p, &w->err);
    w->took_s = rb_now() - t0;
}

static void ckpt_done(uv_work_t *req, int status);

/* Start w's write (none is in flight). */
static void ckpt_start(run_t *r, ckpt_work_t *w)
{
    assert(!r->ck);
    r->ck = w;
    r->works++;
    if (uv_queue_work(&r->c->loop, &w->req, ckpt_work, ckpt_done) < 0) {
        r->works--;
        r->ck = NULL;
        coord__log(r->c, "job %lld: %s: cannot queue its write", (long long)r->id,
                   w->st ? "checkpoint failed" : "progress not recorded");
        ckpt_free(w);
    }
}

static void ckpt_done(uv_work_t *req, int status)
{
    ckpt_work_t *w = req->data;
    run_t *r = w->r;
    r->works--;
    r->ck = NULL;
    if (status < 0)
        w->rc = rb_err_set(&w->err, RB_EIO, "its write did not run (%s)", uv_strerror(status));
    if (!w->st) {
        if (w->rc < 0 && !r->cancel_req)
            coord__log(r->c, "job %lld: %s", (long long)r->id, w->err.msg);
    } else if (w->rc == 0) {
        /* the writer's time: what the 3% rule (after_apply) counts */
        r->ck_total += w->took_s;
        r->checkpoints++;
        r->last_ck = rb_now();
        if (w->announce)
            coord__log(r->c, "job %lld checkpointed at iteration %d; it resumes on the next start", (long long)r->id,
                       w->st->iteration);
    } else if (!r->cancel_req) {
        /* (a cancelled job refuses it, as it should: nothing to say) */
        coord__log(r->c, "job %lld: checkpoint failed: %s", (long long)r->id, w->err.msg);
    }
    if (w->st && !r->ck_spare) {
        r->ck_spare = w->st; /* the next checkpoint's copy goes there */
        w->st = NULL;
    }
    ckpt_free(w);
    if (r->ck_next) {
        ckpt_work_t *next = r->ck_next;
        r->ck_next = NULL;
        ckpt_start(r, next);
        if (r->ck)
            return; /* this function runs again when it lands */
    }
    if (r->dead) {
        if (r->works == 0)
            coord__run_free(r);
        return;
    }
    if (r->ck_then) {
        void (*then)(run_t *) = r->ck_then;
        r->ck_then = NULL;
        then(r);
    }
}

/* A write of r's job through the writer's connection (its state, if
 * any, for the caller to set). */
static ckpt_work_t *ckpt_new(run_t *r)
{
    ckpt_work_t *w = rb_calloc(1, sizeof *w);
    w->req.data = w;
    w->r = r;
    w->store = r->c->ck_store;
    w->id = r->id;
    return w;
}

void coord__ckpt_write(run_t *r, double elapsed_s, int announce)
{
    ckpt_work_t *w = ckpt_new(r);
    /* Into the last write's buffer when there is one: a fresh state is an
     * allocation, a pass over the patches and a page fault per 4 KiB
     * (E1M1, 12k patches: about 1 ms, against 0.05 ms for the copy alone). */
    w->st = r->ck_spare ? r->ck_spare : rad_state_new(r->job->rs);
    r->ck_spare = NULL;
    state_assign(w->st, r->st);
    w->elapsed_s = elapsed_s;
    w->announce = announce;
    if (r->ck) {
        if (r->ck_next)
            w->announce |= r->ck_next->announce;
        ckpt_free(r->ck_next);
        r->ck_next = w;
        return;
    }
    ckpt_start(r, w);
}

void coord__ckpt_progress(run_t *r, const store_progress_t *p)
{
    assert(!coord__ckpt_busy(r));
    ckpt_work_t *w = ckpt_new(r);
    w->p = *p;
    ckpt_start(r, w);
}

int coord__ckpt_busy(const run_t *r)
{
    return r->ck || r->ck_next;
}

void coord__ckpt_then(run_t *r, void (*then)(run_t *r))
{
    if (!coord__ckpt_busy(r)) {
        then(r);
        return;
    }
    r->ck_then = then;
}

void coord__ckpt_drop(run_t *r)
{
    ckpt_free(r->ck_next);
    r->ck_next = NULL;
    r->ck_then = NULL;
}

void coord__ckpt_free(run_t *r)
{
    assert(!r->ck); /* the write in flight holds a work: the run is freed after it */
    coord__ckpt_drop(r);
    rad_state_free(r->ck_spare);
    r->ck_spare = NULL;
}
