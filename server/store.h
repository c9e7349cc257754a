/*
 * store.h - the coordinator's job store: every job, its packed input,
 * progress, event log, latest checkpoint and results, and the PVS cache,
 * kept in one SQLite database (WAL) so that a coordinator killed at any
 * moment resumes where the last commit left it.
 *
 * Usage (the coordinator's life in a few calls):
 *
 *     store_t *st = store_open("radbake.db", &err);      // creates/migrates
 *     store_recover(st, &ids, &n, &err);                  // running -> queued
 *     int64_t id;
 *     store_job_submit(st, &sub, &id, &err);              // then acknowledge
 *     while (store_job_next(st, &id, &err) == 0) {
 *         store_job_set_state(st, id, STORE_PREPARING, NULL, &err);
 *         ...                                             // prepare or cache
 *         store_job_set_state(st, id, STORE_RUNNING, NULL, &err);
 *         store_checkpoint_load_state(st, id, state, &err);  // if resuming
 *         ... each iteration:
 *         store_checkpoint_put_state(st, id, state, elapsed, &err);
 *         store_result_put(st, id, "patches.csv", buf, len, &err);
 *         store_job_set_state(st, id, STORE_DONE, NULL, &err);
 *     }
 *     store_close(st);
 *
 * Durability: every function that changes the database commits (in WAL,
 * synchronous=FULL, so the commit is on disk) before it returns 0; the
 * coordinator acknowledges a request only after that. A function that
 * fails has changed nothing (its transaction is rolled back).
 *
 * Errors: 0, or a negative RB_E* code with err (may be NULL) filled:
 * RB_EINVAL for a bad argument, an unknown job or an illegal transition;
 * RB_EEMPTY for "nothing there" (no queued job, no checkpoint, a cache
 * miss); RB_ELIMIT for a blob past the size limit; RB_EIO for anything
 * the database refused (busy past the timeout, read-only, disk full,
 * corrupt), the message saying which.
 *
 * Limits: one blob (packed job, checkpoint, result, cached PVS) is at most
 * STORE_MAX_BLOB bytes (SQLite's SQLITE_MAX_LENGTH); blobs are written and
 * read in place with incremental blob I/O, so the store never holds a
 * second copy of one. A store_t is one SQLite connection with its own
 * prepared statements: it is used by one thread at a time (it may move
 * between threads, as the coordinator's checkpoint writer does), and
 * several store_t, threads or processes may open one database (SQLite
 * locking: WAL readers never wait; a writer waits up to busy_timeout_ms
 * for another's write transaction).
 *
 * The schema, the state machine and the resume rules are described at the
 * top of store.c and in docs/store.md.
 */
#ifndef RB_STORE_H
#define RB_STORE_H

#include <stddef.h>
#include <stdint.h>

#include "rad.h"
#include "rb.h"

/* ---- opening -------------------------------------------------------------- */

typedef struct store store_t;

#define STORE_SCHEMA_VERSION 11
#define STORE_MAX_STALLS 3 /* recoveries in a row at one checkpoint, then the job fails */
#define STORE_MAX_BLOB 1000000000 /* bytes; SQLite's default SQLITE_MAX_LENGTH */

typedef struct store_opts {
    int readonly;            /* 1: SQLITE_OPEN_READONLY; no schema changes */
    int busy_timeout_ms;     /* how long a write waits for a lock; default 5000 */
    int64_t cache_max_bytes; /* PVS cache bound; default 2 GiB */
    int64_t budget_bytes;    /* 0: none; else submits, results and cached PVSs that would take the
                              * database's used pages past it are refused (RB_ELIMIT) */
    int test_checkpoint_delay_ms; /* tests only (0 in production): store_checkpoint_put_state sleeps
                                   * this long before its commit, holding the write lock, as a slow
                                   * disk's fsync would */
} store_opts_t;

store_opts_t store_opts_default(void);

/* Open (creating if needed) the database at path: WAL, synchronous=FULL,
 * foreign keys on, busy timeout, then the schema is created or migrated
 * to STORE_SCHEMA_VERSION in one transaction. Returns NULL with err set
 * (RB_EIO or RB_EINVAL) if the file cannot be opened or written (a 0444
 * file is refused here, not at the first commit), is not a database or
 * not ours (application_id), comes from a newer radbake (user_version >
 * STORE_SCHEMA_VERSION: refused, left untouched), or a migration fails
 * (rolled back). o NULL: store_opts_default(). */
store_t *store_open(const char *path, rb_err_t *err);
store_t *store_open_opts(const char *path, const store_opts_t *o, rb_err_t *err);

/* Open read-only (for inspection): nothing is created or migrated; a
 * database of another schema version is refused. Every write then fails
 * with RB_EIO ("read-only"). A WAL database needs its -wal/-shm files, so
 * one in a read-only directory is refused (RB_EIO, saying so). */
store_t *store_open_readonly(const char *path, rb_err_t *err);

/* Finalize every statement and close. Accepts NULL. */
void store_close(store_t *st);

/* The schema version of the open database (user_version). */
int store_schema_version(store_t *st);

/* PRAGMA integrity_check: 0 if it says "ok", else RB_EIO with its first
 * complaint in err. */
int store_integrity_check(store_t *st, rb_err_t *err);

/* ---- the state machine ------------------------------------------------------ */

typedef enum store_state {
    STORE_QUEUED = 0,
    STORE_PREPARING,
    STORE_RUNNING,
    STORE_DONE,
    STORE_STOPPED,
    STORE_FAILED,
    STORE_CANCELLED,
    STORE_NSTATES
} store_state_t;

/* "queued", "preparing", ... ("?" for an out-of-range value). */
const char *store_state_name(store_state_t s);

/* 1 if store_job_set_state accepts from -> to:
 *
 *     queued    -> preparing | cancelled
 *     preparing -> running | failed | stopped | cancelled
 *     running   -> done | failed | stopped | cancelled
 *
 * Nothing else: a finished job (done, stopped, failed, cancelled) goes
 * back to queued only through store_job_resume, and a preparing or running
 * job back to queued only through store_recover. */
int store_transition_ok(store_state_t from, store_state_t to);

/* ---- jobs ------------------------------------------------------------------------ */

typedef struct store_progress {
    int iteration;    /* applied iterations */
    double residual;  /* unshot / emitted */
    uint64_t rays;    /* visibility rays so far */
    double elapsed_s; /* solve seconds so far (across resumes) */
} store_progress_t;

typedef struct store_submit {
    const void *job;        /* the packed job (the coordinator's job_input_pack bytes; borrowed) */
    size_t job_len;         /* 1..STORE_MAX_BLOB */
    const char *scene_name; /* e.g. "cornell.obj"; not empty */
    const char *job_hash;   /* the caller's content hash of the job (hex, the PVS cache key), or NULL */
    const char *params;     /* the job's other parameters as text; NULL = "" */
} store_submit_t;

typedef struct store_job {
    int64_t id;             /* > 0, in submission order */
    store_state_t state;
    char *scene_name;       /* owned (store_job_clear frees) */
    char *job_hash;         /* owned, NULL if none was given */
    char *params;           /* owned */
    char *error;            /* owned; the failure message while failed, else NULL */
    int64_t job_size;       /* bytes of the packed job */
    int npatches, nlights;  /* -1 until the first checkpoint */
    store_progress_t progress;
    int resumes;            /* times store_job_resume or store_recover requeued it */
    double submitted;       /* unix seconds */
    double started;         /* first left the queue; 0 if never */
    double finished;        /* entered done/stopped/failed/cancelled; 0 if not */
    double updated;         /* last change */
} store_job_t;

/* Free the strings of j (not j) and zero it. Accepts NULL. */
void store_job_clear(store_job_t *j);

/* Add a queued job (the packed job written in place, not copied) and its
 * "submitted" event; *id is its id. */
int store_job_submit(store_t *st, const store_submit_t *sub, int64_t *id, rb_err_t *err);

/* Fill *j (caller clears it). RB_EINVAL if there is no such job. */
int store_job_get(store_t *st, int64_t id, store_job_t *j, rb_err_t *err);

/* The packed job: *data malloc'd (caller frees), *len its size. */
int store_job_input(store_t *st, int64_t id, void **data, size_t *len, rb_err_t *err);

/* Every job id in submission order: *ids malloc'd (NULL if none), *n. */
int store_job_list(store_t *st, int64_t **ids, int *n, rb_err_t *err);

/* The job to run next: the queued job first in queue order (submission
 * order; a resumed job goes to the back, a recovered one keeps its place).
 * RB_EEMPTY if none is queued. */
int store_job_next(store_t *st, int64_t *id, rb_err_t *err);

/* Move a job along the state machine (store_transition_ok) and log it.
 * error: the message kept while failed (to == STORE_FAILED), else
 * ignored. RB_EINVAL naming both states if the transition is illegal. */
int store_job_set_state(store_t *st, int64_t id, store_state_t to, const char *error, rb_err_t *err);

/* Requeue a done, stopped, failed or cancelled job at the back of the
 * queue, keeping its checkpoint: the coordinator resumes it from there
 * (refines a done job further). params non-NULL replaces the parameters
 * (e.g. a new iteration limit). RB_EINVAL naming the state if the job is
 * queued, preparing or running. */
int store_job_resume(store_t *st, int64_t id, const char *params, rb_err_t *err);

/* Record progress of a running job between checkpoints (RB_EINVAL if it
 * is not running). After a crash, store_recover rolls it back to the
 * checkpoint's. */
int store_job_progress(store_t *st, int64_t id, const store_progress_t *p, rb_err_t *err);

/* On coordinator start: every job left preparing or running goes back to
 * queued at its old place, its progress reset to its checkpoint's (or to
 * zero without one), with a "recovered" event; all in one transaction.
 * A job recovered STORE_MAX_STALLS times in a row at the same checkpoint
 * (its coordinator died each time before it got further) is failed
 * instead, with an error saying so; a resume clears the count.
 * *ids (malloc'd, NULL if none) and *n: the jobs requeued, in queue order. */
int store_recover(store_t *st, int64_t **ids, int *n, rb_err_t *err);

/* ---- the event log ------------------------------------------------------------------ */

typedef struct store_event {
    int64_t seq;  /* increasing across the database */
    double t;     /* unix seconds */
    char *kind;   /* "submitted", "state", "resumed", "recovered", or the caller's */
    char *msg;
} store_event_t;

/* Append an event (kind and msg not empty / not NULL). */
int store_event_add(store_t *st, int64_t id, const char *kind, const char *msg, rb_err_t *err);

/* The job's events with seq > after (0: all), oldest first, at most max
 * (0: all). *ev malloc'd; free with store_events_free. */
int store_event_list(store_t *st, int64_t id, int64_t after, int max, store_event_t **ev, int *n,
                     rb_err_t *err);
void store_events_free(store_event_t *ev, int n);

/* ---- results -------------------------------------------------------------------------- */

/* Store (replace) the named result of a job ("patches.csv", "lightmap.hdr").
 * name: 1..255 characters of [A-Za-z0-9._-]. */
int store_result_put(store_t *st, int64_t id, const char *name, const void *data, size_t len,
                     rb_err_t *err);

/* Delete a finished job (done, stopped, failed or cancelled) and all it
 * holds: input, events, checkpoint, results; its pages are reused. RB_EINVAL
 * naming the state if it is not finished, or if there is no such job. */
int store_job_delete(store_t *st, int64_t id, rb_err_t *err);

/* Delete every finished job that finished more than age_s seconds ago;
 * *n how many. */
int store_jobs_expire(store_t *st, double age_s, int *n, rb_err_t *err);

/* Bytes the database's live pages take (its pages less the free ones). */
int store_used_bytes(store_t *st, int64_t *bytes, rb_err_t *err);

/* *data malloc'd (caller frees). RB_EEMPTY if the job has no such result. */
int store_result_get(store_t *st, int64_t id, const char *name, void **data, size_t *len, rb_err_t *err);

/* The job's result names, sorted: *names malloc'd array of malloc'd
 * strings (free each, then the array). */
int store_result_names(store_t *st, int64_t id, char ***names, int *n, rb_err_t *err);

/* ---- checkpoints ------------------------------------------------------------------------ */

/* One transaction: replace the job's checkpoint with blob (taken to be the
 * state after iteration p->iteration) and set its progress to *p. The job
 * must be running. A crash leaves either the old checkpoint and progress
 * or the new ones, never a mix. */
int store_checkpoint_put(store_t *st, int64_t id, const store_progress_t *p, const void *blob,
                         size_t len, rb_err_t *err);

/* The same for a solver state, packed (store_pack_state) straight into the
 * database in chunks; the progress is the state's (iteration, residual,
 * rays) with elapsed_s. The first checkpoint fixes the job's patch and
 * light counts; a later one with other counts is RB_EINVAL. */
int store_checkpoint_put_state(store_t *st, int64_t id, const rad_state_t *s, double elapsed_s,
                               rb_err_t *err);

/* The latest checkpoint: *blob malloc'd (caller frees), its iteration and
 * the progress committed with it (either may be NULL). RB_EEMPTY if none. */
int store_checkpoint_get(store_t *st, int64_t id, store_progress_t *p, void **blob, size_t *len,
                         rb_err_t *err);

/* Read the latest checkpoint into s (allocated by the caller for the
 * job's scene: its counts must match), validated as store_unpack_state
 * does, in chunks (no copy of the blob). s is unchanged on failure;
 * RB_EEMPTY if there is no checkpoint, RB_EPARSE if it is corrupt. */
int store_checkpoint_load_state(store_t *st, int64_t id, rad_state_t *s, rb_err_t *err);

/* ---- the checkpoint format ----------------------------------------------------------------- */

/* A rad_state_t as bytes (little-endian, doubles as IEEE-754 bits, so a
 * round trip is bit-identical), layout in docs/store.md: a 160-byte header
 * ("RBCK", version, counts, iteration, rays, total size, the five power
 * vectors), radiance and unshot per patch, light_shot per light, CRC-32. */
#define STORE_PACK_VERSION 1
/* A state that overshot (rad_state_t.overshot): version 1's header, then
 * the flag (1), a zero word and unshot_abs, which rad_residual reads: 176
 * bytes. Written only then, so other states keep version 1's bytes. */
#define STORE_PACK_VERSION_OVERSHOT 2

/* Bytes of a packed version-1 state with these counts. */
size_t store_pack_size(int npatches, int nlights);

/* Bytes of s packed (version 1, or 2 once it overshot). */
size_t store_pack_state_size(const rad_state_t *s);

/* The packed state: malloc'd, *len = store_pack_state_size(s). */
void *store_pack_state(const rad_state_t *s, size_t *len);

/* Unpack into s, whose npatches and nlights say what is expected.
 * RB_EPARSE (s unchanged) if the blob is short or long, has the wrong
 * magic, version or checksum, other counts, a negative iteration, a
 * non-finite value or a light_shot flag other than 0/1. */
int store_unpack_state(const void *blob, size_t len, rad_state_t *s, rb_err_t *err);


/* ---- the PVS cache ----------------------------------------------------------------------------- */

/* Cache a PVS (the caller's serialization: job_pack_pvs) under (job hash,
 * format key), replacing an entry with that key,
 * then evict least recently used entries until the total is within
 * cache_max_bytes. RB_ELIMIT (nothing stored) if the blob alone exceeds
 * the bound. */
int store_pvs_put(store_t *st, const char *job_hash, const char *params_hash, const void *data, size_t len,
                  rb_err_t *err);

/* A cached PVS: *data malloc'd; marks it most recently used. RB_EEMPTY on
 * a miss. */
int store_pvs_get(store_t *st, const char *job_hash, const char *params_hash, void **data, size_t *len,
                  rb_err_t *err);

/* Entries and total bytes in the cache. */
int store_pvs_stats(store_t *st, int *count, int64_t *bytes, rb_err_t *err);

/* ---- the luxel phase's parts (docs/protocol.md "The luxel phase") ---- */

/* Keep part `part` of job id's luxel phase (lmpart.h bytes, already
 * checked by the caller), lit from the solution named key (replacing any
 * earlier one of that part). Counts against the store's budget. */
int store_light_part_put(store_t *st, int64_t id, int part, const char *key, const void *data, size_t len,
                         rb_err_t *err);

typedef struct store_light_part {
    int part;
    void *data;
    size_t len;
} store_light_part_t;

/* Job id's parts lit from solution key (NULL: any), by part (malloc'd;
 * free with store_light_parts_free). Parts of another key are left out. */
int store_light_parts_get(store_t *st, int64_t id, const char *key, store_light_part_t **parts, int *n,
                          rb_err_t *err);
void store_light_parts_free(store_light_part_t *p, int n);

/* Forget job id's parts (its outputs are stored, or its solution moved on). */
int store_light_parts_clear(store_t *st, int64_t id, rb_err_t *err);

#endif
