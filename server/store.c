/*
 * store.c - the job store on SQLite. The only file that includes sqlite3.h:
 * it owns every prepared statement and all SQL text, and every function
 * that changes something commits before it returns, so the coordinator
 * acknowledges only what is on disk. The checkpoint format (no SQL) is in
 * store_pack.c; this file streams it into and out of blobs.
 *
 * Workload: a handful of small writes per iteration (progress, events), one
 * checkpoint of 48 bytes per patch per iteration or per interval (a million
 * patches: 48 MB), packed jobs, results and cached PVSs of up to hundreds of
 * MB written once and read a few times. Large values live in tables of
 * their own (an UPDATE rewrites the whole row, so a blob never shares a row
 * with a column that changes) and move by incremental blob I/O: a row is
 * inserted with zeroblob(n), then filled with sqlite3_blob_write from the
 * caller's buffer (or, for a checkpoint, from a 64 KiB packing buffer), and
 * read with sqlite3_blob_read straight into the result. The store holds no
 * second copy of a blob.
 *
 * Connection: WAL (readers never block the writer), synchronous=FULL (a
 * commit is fsync'ed to the WAL before it returns: durable against power
 * loss, not only against kill -9, which NORMAL would already survive; the
 * price is one fsync per commit, small next to a checkpoint's bytes),
 * foreign_keys=ON, busy_timeout (default 5 s). Every write transaction is
 * BEGIN IMMEDIATE, so a busy database fails at BEGIN, never half way.
 *
 * ---- schema (user_version 11) -----------------------------------------------
 *
 *   jobs        id INTEGER PRIMARY KEY AUTOINCREMENT  submission order, never reused
 *               state TEXT CHECK(one of the seven)
 *               scene_name, job_hash (NULL) [v3, was scene_hash],
 *               job_size [v3, was scene_size], params TEXT (the solve-side
 *               and output fields only [v3]), error TEXT (NULL)
 *               npatches, nlights (NULL until the first checkpoint)
 *               iteration, residual, rays, elapsed    the latest progress
 *               submitted, started, finished, updated unix seconds (REAL)
 *               queue_seq INTEGER  [v2] queue order: submission, or back of
 *                                  the queue when resumed
 *               resumes INTEGER    [v2] requeues by resume or recovery
 *               stalls, stall_ckpt [v7] recoveries in a row at the checkpoint
 *                                  of iteration stall_ckpt (-1: none; -2: never)
 *               index jobs_state(state), [v2] jobs_queue(state, queue_seq)
 *   job_inputs  job PRIMARY KEY -> jobs, data BLOB      the packed job (job_input_pack's
 *               bytes: scene, extra files, lights, prepare-side parameters)
 *               [v3, was job_scenes]
 *   events      seq INTEGER PRIMARY KEY AUTOINCREMENT, job -> jobs, t, kind, msg
 *               index events_job(job, seq)
 *   checkpoints job PRIMARY KEY -> jobs, iteration, residual, rays, elapsed,
 *               size, created, data BLOB                one per job: the latest
 *   results     id PRIMARY KEY, job -> jobs, name, size, created, data BLOB,
 *               UNIQUE(job, name)
 *   pvs_cache   id PRIMARY KEY, job_hash, params_hash, size, created,   [v3, was prepared]
 *               last_used [v2] (a counter: LRU order), UNIQUE(job_hash, params_hash)
 *               [v3] index pvs_cache_lru(last_used) (was prepared_lru)
 *   pvs_cache_data  id PRIMARY KEY -> pvs_cache, data BLOB  [v3, was prepared_data]
 *   light_parts id PRIMARY KEY, job -> jobs, part, key, size, data BLOB,  [v10]
 *               UNIQUE(job, part): the luxel phase's parts back from the
 *               workers (lmpart.h bytes), key naming the solution they
 *               were lit from; cleared once the job's outputs are stored
 *
 * Every -> is a foreign key ON DELETE CASCADE. application_id 0x52424b53
 * ("RBKS") marks the file. v1 was the first schema; v2 added the queue
 * order, the resume count and the cache's LRU order; v3 renamed what held
 * the packed job and the PVS cache, and moved the prepare-side parameters
 * out of the params text (the packed job holds them); v4 added the
 * lighting keys to the params text, v5 a compiled level's output keys
 * (minlight, bspx, no_lit), v6 the lightmap key (--lightmap), v7 the
 * recoveries in a row at one checkpoint, v8 the job's preparation budget
 * (prepare_timeout, prepare_memory), v9 the vis_adapt key, v10 the
 * luxel phase's parts (light_parts), v11 the overshoot key. Migrations run in
 * one transaction on open; a newer user_version is refused untouched.
 *
 * ---- the state machine ----------------------------------------------------------
 *
 *   submit -> queued -> preparing -> running -> done
 *                |          |           |----> stopped | failed | cancelled
 *                |          |---------------> running | failed | stopped | cancelled
 *                |--> cancelled
 *   resume:  done | stopped | failed | cancelled -> queued (back of the queue)
 *   recover: preparing | running -> queued (same place), on coordinator start
 *
 * Resume rules: a requeued job keeps its checkpoint; its progress row is
 * reset to the checkpoint's (or to zero without one), because that is
 * where the coordinator will continue. A done job resumed is refined
 * further from its last state (typically with new params).
 */
#include "store.h"
#include "store_int.h"

#include <assert.h>
#include <limits.h>
#include <math.h>
#include <sqlite3.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <time.h>

#define APP_ID 0x52424b53 /* "RBKS" */
#define CHUNK (1 << 20)   /* bytes per sqlite3_blob_read/write call */

/* ---- SQL ------------------------------------------------------------------------- */

#define STATES "('queued','preparing','running','done','stopped','failed','cancelled')"

/* migrations[v] takes a database from user_version v to v + 1. */
static const char *const migrations[STORE_SCHEMA_VERSION] = {
    /* 0 -> 1: the first schema */
    "PRAGMA application_id = 1380076371;" /* APP_ID */
    "CREATE TABLE jobs ("
    "  id INTEGER PRIMARY KEY AUTOINCREMENT,"
    "  state TEXT NOT NULL CHECK (state IN " STATES "),"
    "  scene_name TEXT NOT NULL,"
    "  scene_hash TEXT,"
    "  scene_size INTEGER NOT NULL,"
    "  params TEXT NOT NULL,"
    "  error TEXT,"
    "  npatches INTEGER,"
    "  nlights INTEGER,"
    "  iteration INTEGER NOT NULL DEFAULT 0,"
    "  residual REAL NOT NULL DEFAULT 0,"
    "  rays INTEGER NOT NULL DEFAULT 0,"
    "  elapsed REAL NOT NULL DEFAULT 0,"
    "  submitted REAL NOT NULL,"
    "  started REAL,"
    "  finished REAL,"
    "  updated REAL NOT NULL);"
    "CREATE INDEX jobs_state ON jobs(state);"
    "CREATE TABLE job_scenes ("
    "  job INTEGER PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,"
    "  data BLOB NOT NULL);"
    "CREATE TABLE events ("
    "  seq INTEGER PRIMARY KEY AUTOINCREMENT,"
    "  job INTEGER NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,"
    "  t REAL NOT NULL,"
    "  kind TEXT NOT NULL,"
    "  msg TEXT NOT NULL);"
    "CREATE INDEX events_job ON events(job, seq);"
    "CREATE TABLE checkpoints ("
    "  job INTEGER PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,"
    "  iteration INTEGER NOT NULL,"
    "  residual REAL NOT NULL,"
    "  rays INTEGER NOT NULL,"
    "  elapsed REAL NOT NULL,"
    "  size INTEGER NOT NULL,"
    "  created REAL NOT NULL,"
    "  data BLOB NOT NULL);"
    "CREATE TABLE results ("
    "  id INTEGER PRIMARY KEY,"
    "  job INTEGER NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,"
    "  name TEXT NOT NULL,"
    "  size INTEGER NOT NULL,"
    "  created REAL NOT NULL,"
    "  data BLOB NOT NULL,"
    "  UNIQUE (job, name));"
    "CREATE TABLE prepared ("
    "  id INTEGER PRIMARY KEY,"
    "  scene_hash TEXT NOT NULL,"
    "  params_hash TEXT NOT NULL,"
    "  size INTEGER NOT NULL,"
    "  created REAL NOT NULL,"
    "  UNIQUE (scene_hash, params_hash));"
    "CREATE TABLE prepared_data ("
    "  id INTEGER PRIMARY KEY REFERENCES prepared(id) ON DELETE CASCADE,"
    "  data BLOB NOT NULL);",

    /* 1 -> 2: queue order (resume sends a job to the back), resume count,
     * LRU order of the cache (then "prepared", the PVS cache since v3) */
    "ALTER TABLE jobs ADD COLUMN queue_seq INTEGER NOT NULL DEFAULT 0;"
    "UPDATE jobs SET queue_seq = id;"
    "ALTER TABLE jobs ADD COLUMN resumes INTEGER NOT NULL DEFAULT 0;"
    "CREATE INDEX jobs_queue ON jobs(state, queue_seq);"
    "ALTER TABLE prepared ADD COLUMN last_used INTEGER NOT NULL DEFAULT 0;"
    "UPDATE prepared SET last_used = id;"
    "CREATE INDEX prepared_lru ON prepared(last_used);",

    /* 2 -> 3: names that say what things hold. The job's blob is the
     * packed job (job_input_pack's bytes), not the scene file: job_scenes
     * -> job_inputs, scene_hash -> job_hash, scene_size -> job_size. The
     * cache holds only PVSs: prepared -> pvs_cache (its scene_hash ->
     * job_hash). The params text loses the prepare-side keys, which the
     * packed job already holds (migrate_v3_params, after this SQL). */
    "ALTER TABLE job_scenes RENAME TO job_inputs;"
    "ALTER TABLE jobs RENAME COLUMN scene_hash TO job_hash;"
    "ALTER TABLE jobs RENAME COLUMN scene_size TO job_size;"
    "DROP INDEX prepared_lru;"
    "ALTER TABLE prepared RENAME TO pvs_cache;"
    "ALTER TABLE prepared_data RENAME TO pvs_cache_data;"
    "ALTER TABLE pvs_cache RENAME COLUMN scene_hash TO job_hash;"
    "CREATE INDEX pvs_cache_lru ON pvs_cache(last_used);",

    /* 3 -> 4: the lightmap is lit per luxel (output keys lighting, extra,
     * gather, no_gather in the params text). A job submitted before keeps
     * the lighting it was baked with (lighting=1: from the patches), so a
     * resume or a refetch gives what it gave. */
    "UPDATE jobs SET params = params || 'lighting=1\nextra=0\ngather=0\nno_gather=0\n';",

    /* 4 -> 5: a compiled level's output keys minlight, bspx, no_lit in the
     * params text, at their defaults (what every job of before was lit
     * with); its prepare-side options are in the packed job, whose
     * version 1 bytes mean none. */
    "UPDATE jobs SET params = params || 'minlight=0x0p+0\nbspx=0\nno_lit=0\n';",

    /* 5 -> 6: the output key lightmap (what lightmap.hdr/.png hold) in the
     * params text, at its default (radiance: what every job of before
     * wrote). */
    "UPDATE jobs SET params = params || 'lightmap=0\n';",

    /* 6 -> 7: the recoveries in a row at one checkpoint (store_recover):
     * a job that takes its coordinator down again and again is failed
     * instead of requeued for ever. */
    "ALTER TABLE jobs ADD COLUMN stalls INTEGER NOT NULL DEFAULT 0;"
    "ALTER TABLE jobs ADD COLUMN stall_ckpt INTEGER NOT NULL DEFAULT -2;",

    /* 7 -> 8: the job's own preparation budget in the params text, at
     * 0 (the coordinator's limits: what every job of before had). */
    "UPDATE jobs SET params = params || 'prepare_timeout=0x0p+0\nprepare_memory=0\n';",

    /* 8 -> 9: vis_adapt in the params text, at 0 (every pair all its
     * rays: what every job of before was solved with, so it resumes to
     * the same bits). */
    "UPDATE jobs SET params = params || 'vis_adapt=0x0p+0\n';",

    /* 9 -> 10: the luxel phase's parts the workers lit, kept until the
     * job's outputs are stored, so a coordinator restarted in that phase
     * hands out only the parts still missing (store_light_part_put). */
    "CREATE TABLE light_parts ("
    "  id INTEGER PRIMARY KEY,"
    "  job INTEGER NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,"
    "  part INTEGER NOT NULL,"
    "  key TEXT NOT NULL,"
    "  size INTEGER NOT NULL,"
    "  data BLOB NOT NULL,"
    "  UNIQUE(job, part));",

    /* 10 -> 11: overshoot in the params text, at 0 (what every job of
     * before was solved with, so it resumes to the same bits). */
    "UPDATE jobs SET params = params || 'overshoot=0\n';",
};

enum {
    S_BEGIN_READ,
    S_BEGIN_WRITE,
    S_COMMIT,
    S_ROLLBACK,
    S_JOB_INSERT,
    S_INPUT_INSERT,
    S_INPUT_ROWID,
    S_EVENT_INSERT,
    S_JOB_GET,
    S_JOB_LIST,
    S_JOB_NEXT,
    S_JOB_STATE,
    S_JOB_SET_STATE,
    S_JOB_RESUME,
    S_JOB_RESET_PROGRESS,
    S_JOB_PROGRESS,
    S_JOB_CHECKPOINTED,
    S_JOB_ACTIVE,
    S_JOB_RECOVER,
    S_EVENT_LIST,
    S_RESULT_DELETE,
    S_RESULT_INSERT,
    S_RESULT_ROWID,
    S_RESULT_NAMES,
    S_CKPT_REPLACE,
    S_CKPT_GET,
    S_PREP_DELETE,
    S_PREP_INSERT,
    S_PREP_DATA_INSERT,
    S_PREP_GET,
    S_PREP_TOUCH,
    S_PREP_STATS,
    S_PREP_OLDEST,
    S_PREP_DELETE_ID,
    S_LIGHT_DELETE,
    S_LIGHT_INSERT,
    S_LIGHT_LIST,
    S_LIGHT_CLEAR,
    S_JOB_DELETE,
    S_JOBS_EXPIRE,
    NSTMT
};

static const char *const sql_text[NSTMT] = {
    [S_BEGIN_READ] = "BEGIN",
    [S_BEGIN_WRITE] = "BEGIN IMMEDIATE",
    [S_COMMIT] = "COMMIT",
    [S_ROLLBACK] = "ROLLBACK",
    [S_JOB_INSERT] =
        "INSERT INTO jobs (state, scene_name, job_hash, job_size, params, submitted, updated, queue_seq)"
        " VALUES ('queued', ?1, ?2, ?3, ?4, ?5, ?5, (SELECT coalesce(max(queue_seq), 0) + 1 FROM jobs))",
    [S_INPUT_INSERT] = "INSERT INTO job_inputs (job, data) VALUES (?1, zeroblob(?2))",
    [S_INPUT_ROWID] = "SELECT job FROM job_inputs WHERE job = ?1",
    [S_EVENT_INSERT] = "INSERT INTO events (job, t, kind, msg) VALUES (?1, ?2, ?3, ?4)",
    [S_JOB_GET] = "SELECT id, state, scene_name, job_hash, params, error, job_size,"
                  " coalesce(npatches, -1), coalesce(nlights, -1), iteration, residual, rays, elapsed,"
                  " resumes, submitted, coalesce(started, 0), coalesce(finished, 0), updated"
                  " FROM jobs WHERE id = ?1",
    [S_JOB_LIST] = "SELECT id FROM jobs ORDER BY id",
    [S_JOB_NEXT] = "SELECT id FROM jobs WHERE state = 'queued' ORDER BY queue_seq, id LIMIT 1",
    [S_JOB_STATE] = "SELECT state, iteration, coalesce(npatches, -1), coalesce(nlights, -1),"
                    " (SELECT iteration FROM checkpoints WHERE job = ?1), stalls, stall_ckpt FROM jobs WHERE id = ?1",
    [S_JOB_SET_STATE] = "UPDATE jobs SET state = ?2, error = ?3,"
                        " started = CASE WHEN ?4 THEN coalesce(started, ?5) ELSE started END,"
                        " finished = CASE WHEN ?6 THEN ?5 ELSE NULL END, updated = ?5 WHERE id = ?1",
    [S_JOB_RESUME] = "UPDATE jobs SET state = 'queued', error = NULL, finished = NULL, updated = ?2,"
                     " params = coalesce(?3, params), resumes = resumes + 1, stalls = 0, stall_ckpt = -2,"
                     " queue_seq = (SELECT max(queue_seq) + 1 FROM jobs) WHERE id = ?1",
    [S_JOB_RESET_PROGRESS] =
        "UPDATE jobs SET"
        " iteration = coalesce((SELECT iteration FROM checkpoints WHERE job = ?1), 0),"
        " residual = coalesce((SELECT residual FROM checkpoints WHERE job = ?1), 0),"
        " rays = coalesce((SELECT rays FROM checkpoints WHERE job = ?1), 0),"
        " elapsed = coalesce((SELECT elapsed FROM checkpoints WHERE job = ?1), 0)"
        " WHERE id = ?1",
    [S_JOB_PROGRESS] = "UPDATE jobs SET iteration = ?2, residual = ?3, rays = ?4, elapsed = ?5, updated = ?6"
                       " WHERE id = ?1 AND state = 'running'",
    [S_JOB_CHECKPOINTED] = "UPDATE jobs SET iteration = ?2, residual = ?3, rays = ?4, elapsed = ?5, updated = ?6,"
                           " npatches = coalesce(?7, npatches), nlights = coalesce(?8, nlights)"
                           " WHERE id = ?1",
    [S_JOB_ACTIVE] = "SELECT id FROM jobs WHERE state IN ('preparing', 'running') ORDER BY queue_seq, id",
    [S_JOB_RECOVER] = "UPDATE jobs SET state = 'queued', resumes = resumes + 1, updated = ?2, stalls = ?3,"
                      " stall_ckpt = ?4 WHERE id = ?1",
    [S_EVENT_LIST] = "SELECT seq, t, kind, msg FROM events WHERE job = ?1 AND seq > ?2 ORDER BY seq LIMIT ?3",
    [S_RESULT_DELETE] = "DELETE FROM results WHERE job = ?1 AND name = ?2",
    [S_RESULT_INSERT] = "INSERT INTO results (job, name, size, created, data) VALUES (?1, ?2, ?3, ?4, zeroblob(?3))",
    [S_RESULT_ROWID] = "SELECT id FROM results WHERE job = ?1 AND name = ?2",
    [S_RESULT_NAMES] = "SELECT name FROM results WHERE job = ?1 ORDER BY name",
    [S_CKPT_REPLACE] = "INSERT OR REPLACE INTO checkpoints (job, iteration, residual, rays, elapsed, size, created, data)"
                       " VALUES (?1, ?2, ?3, ?4, ?5, ?6, ?7, zeroblob(?6))",
    [S_CKPT_GET] = "SELECT iteration, residual, rays, elapsed FROM checkpoints WHERE job = ?1",
    [S_PREP_DELETE] = "DELETE FROM pvs_cache WHERE job_hash = ?1 AND params_hash = ?2",
    [S_PREP_INSERT] = "INSERT INTO pvs_cache (job_hash, params_hash, size, created, last_used)"
                      " VALUES (?1, ?2, ?3, ?4, (SELECT coalesce(max(last_used), 0) + 1 FROM pvs_cache))",
    [S_PREP_DATA_INSERT] = "INSERT INTO pvs_cache_data (id, data) VALUES (?1, zeroblob(?2))",
    [S_PREP_GET] = "SELECT id FROM pvs_cache WHERE job_hash = ?1 AND params_hash = ?2",
    [S_PREP_TOUCH] = "UPDATE pvs_cache SET last_used = (SELECT max(last_used) + 1 FROM pvs_cache) WHERE id = ?1",
    [S_PREP_STATS] = "SELECT count(*), coalesce(sum(size), 0) FROM pvs_cache",
    [S_PREP_OLDEST] = "SELECT id FROM pvs_cache WHERE id != ?1 ORDER BY last_used LIMIT 1",
    [S_PREP_DELETE_ID] = "DELETE FROM pvs_cache WHERE id = ?1",
    [S_LIGHT_DELETE] = "DELETE FROM light_parts WHERE job = ?1 AND part = ?2",
    [S_LIGHT_INSERT] = "INSERT INTO light_parts (job, part, key, size, data) VALUES (?1, ?2, ?3, ?4, zeroblob(?4))",
    [S_LIGHT_LIST] = "SELECT id, part FROM light_parts WHERE job = ?1 AND (?2 IS NULL OR key = ?2) ORDER BY part",
    [S_LIGHT_CLEAR] = "DELETE FROM light_parts WHERE job = ?1",
    /* the foreign keys cascade to what the job holds */
    [S_JOB_DELETE] = "DELETE FROM jobs WHERE id = ?1",
    [S_JOBS_EXPIRE] = "DELETE FROM jobs WHERE state IN ('done', 'stopped', 'failed', 'cancelled')"
                      " AND finished IS NOT NULL AND finished < ?1",
};

struct store {
    sqlite3 *db;
    sqlite3_stmt *stmt[NSTMT];
    store_opts_t opts;
    char path[128]; /* for messages (truncated) */
};

/* ---- errors, statements, transactions --------------------------------------------------- */

/* Map a SQLite failure to RB_EIO (RB_ELIMIT for "too big") with a message
 * that says what was being done and why it failed. */
static int db_fail(store_t *st, rb_err_t *err, int rc, const char *what)
{
    const char *msg = st->db ? sqlite3_errmsg(st->db) : sqlite3_errstr(rc);
    switch (rc & 0xff) {
    case SQLITE_BUSY:
    case SQLITE_LOCKED:
        return rb_err_set(err, RB_EIO,
                          "%s: %s: database is busy (locked by another connection for more than %d ms)",
                          st->path, what, st->opts.busy_timeout_ms);
    case SQLITE_READONLY:
        if (rc == SQLITE_READONLY_CANTINIT || rc == SQLITE_READONLY_RECOVERY || rc == SQLITE_READONLY_DIRECTORY)
            return rb_err_set(err, RB_EIO,
                              "%s: %s: database is read-only and its WAL files (-wal, -shm) cannot be "
                              "created: the directory must be writable (%s)",
                              st->path, what, msg);
        return rb_err_set(err, RB_EIO, "%s: %s: database is read-only (%s)", st->path, what, msg);
    case SQLITE_FULL:
        return rb_err_set(err, RB_EIO, "%s: %s: disk full (%s)", st->path, what, msg);
    case SQLITE_TOOBIG:
        return rb_err_set(err, RB_ELIMIT, "%s: %s: value too big (%s)", st->path, what, msg);
    case SQLITE_CORRUPT:
    case SQLITE_NOTADB:
        return rb_err_set(err, RB_EIO, "%s: %s: database is corrupt or not a database (%s)", st->path, what,
                          msg);
    default:
        return rb_err_set(err, RB_EIO, "%s: %s: %s", st->path, what, msg);
    }
}

/* The prepared statement id, reset and unbound, prepared on first use. */
static sqlite3_stmt *stm(store_t *st, int id)
{
    assert(id >= 0 && id < NSTMT);
    sqlite3_stmt *s = st->stmt[id];
    if (!s) {
        int rc = sqlite3_prepare_v3(st->db, sql_text[id], -1, SQLITE_PREPARE_PERSISTENT, &s, NULL);
        /* The SQL is ours and the schema is current: failing to prepare is
         * a bug, except when the database went away under us. */
        if (rc != SQLITE_OK)
            return NULL;
        st->stmt[id] = s;
    } else {
        sqlite3_reset(s);
        sqlite3_clear_bindings(s);
    }
    return s;
}

/* Run a statement that returns no rows. */
static int exec1(store_t *st, sqlite3_stmt *s, rb_err_t *err, const char *what)
{
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), what);
    int rc = sqlite3_step(s);
    sqlite3_reset(s);
    if (rc != SQLITE_DONE && rc != SQLITE_ROW)
        return db_fail(st, err, rc, what);
    return 0;
}

static int tx_begin(store_t *st, int write, rb_err_t *err, const char *what)
{
    return exec1(st, stm(st, write ? S_BEGIN_WRITE : S_BEGIN_READ), err, what);
}

static int tx_commit(store_t *st, rb_err_t *err, const char *what)
{
    return exec1(st, stm(st, S_COMMIT), err, what);
}

/* Roll back if a transaction is open; returns rc, for `return tx_abort(st, rc)`. */
static int tx_abort(store_t *st, int rc)
{
    if (!sqlite3_get_autocommit(st->db)) {
        sqlite3_stmt *s = stm(st, S_ROLLBACK);
        if (s) {
            sqlite3_step(s);
            sqlite3_reset(s);
        }
    }
    return rc;
}

static double now_unix(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_REALTIME, &ts);
    return (double)ts.tv_sec + ts.tv_nsec * 1e-9;
}

static char *col_dup(sqlite3_stmt *s, int i)
{
    const unsigned char *t = sqlite3_column_text(s, i);
    return t ? rb_strdup((const char *)t) : NULL;
}

/* ---- incremental blobs ---------------------------------------------------------------------- */

/* Write data into the zeroblob of table.data at rowid, in chunks. */
static int blob_fill(store_t *st, const char *table, int64_t rowid, const void *data, size_t len,
                     rb_err_t *err, const char *what)
{
    if (len == 0)
        return 0;
    sqlite3_blob *b = NULL;
    int rc = sqlite3_blob_open(st->db, "main", table, "data", rowid, 1, &b);
    for (size_t off = 0; rc == SQLITE_OK && off < len; off += CHUNK) {
        size_t n = RB_MIN((size_t)CHUNK, len - off);
        rc = sqlite3_blob_write(b, (const char *)data + off, (int)n, (int)off);
    }
    int rc2 = sqlite3_blob_close(b);
    if (rc == SQLITE_OK)
        rc = rc2;
    return rc == SQLITE_OK ? 0 : db_fail(st, err, rc, what);
}

/* The whole of table.data at rowid into a malloc'd buffer. */
static int blob_slurp(store_t *st, const char *table, int64_t rowid, void **data, size_t *len, rb_err_t *err,
                      const char *what)
{
    sqlite3_blob *b = NULL;
    int rc = sqlite3_blob_open(st->db, "main", table, "data", rowid, 0, &b);
    if (rc != SQLITE_OK) {
        sqlite3_blob_close(b);
        return db_fail(st, err, rc, what);
    }
    size_t n = (size_t)sqlite3_blob_bytes(b);
    char *buf = rb_malloc(n ? n : 1);
    for (size_t off = 0; rc == SQLITE_OK && off < n; off += CHUNK)
        rc = sqlite3_blob_read(b, buf + off, (int)RB_MIN((size_t)CHUNK, n - off), (int)off);
    sqlite3_blob_close(b);
    if (rc != SQLITE_OK) {
        free(buf);
        return db_fail(st, err, rc, what);
    }
    *data = buf;
    *len = n;
    return 0;
}

/* The rowid a one-column query (statement id, bound by the caller) returns;
 * RB_EEMPTY if none. */
static int query_rowid(store_t *st, sqlite3_stmt *s, int64_t *rowid, rb_err_t *err, const char *what)
{
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), what);
    int rc = sqlite3_step(s);
    if (rc == SQLITE_ROW) {
        *rowid = sqlite3_column_int64(s, 0);
        sqlite3_reset(s);
        return 0;
    }
    sqlite3_reset(s);
    return rc == SQLITE_DONE ? RB_EEMPTY : db_fail(st, err, rc, what);
}

/* ---- opening ------------------------------------------------------------------------------------- */

store_opts_t store_opts_default(void)
{
    store_opts_t o = {.busy_timeout_ms = 5000, .cache_max_bytes = (int64_t)2 << 30};
    return o;
}

/* A single-integer PRAGMA or query. */
static int query_int(store_t *st, const char *sql, int64_t *v, rb_err_t *err, const char *what)
{
    sqlite3_stmt *s = NULL;
    int rc = sqlite3_prepare_v2(st->db, sql, -1, &s, NULL);
    if (rc == SQLITE_OK) {
        rc = sqlite3_step(s);
        if (rc == SQLITE_ROW) {
            *v = sqlite3_column_int64(s, 0);
            rc = SQLITE_OK;
        }
    }
    sqlite3_finalize(s);
    return rc == SQLITE_OK ? 0 : db_fail(st, err, rc, what);
}

static int exec_sql(store_t *st, const char *sql, rb_err_t *err, const char *what)
{
    int rc = sqlite3_exec(st->db, sql, NULL, NULL, NULL);
    return rc == SQLITE_OK ? 0 : db_fail(st, err, rc, what);
}

/* Is this a store we can open? *ver is its user_version. Only reads, so
 * that a refused file is left exactly as it was. */
static int schema_check(store_t *st, int64_t *ver, rb_err_t *err)
{
    int64_t app = 0, ntables = 0;
    int rc;
    if ((rc = query_int(st, "PRAGMA user_version", ver, err, "open")) < 0 ||
        (rc = query_int(st, "PRAGMA application_id", &app, err, "open")) < 0 ||
        (rc = query_int(st, "SELECT count(*) FROM sqlite_schema WHERE type = 'table'", &ntables, err, "open")) < 0)
        return rc;
    if (app != 0 && app != APP_ID)
        return rb_err_set(err, RB_EINVAL, "%s: not a radbake job store (application_id %#llx)", st->path,
                          (unsigned long long)app);
    if (*ver == 0 && ntables > 0)
        return rb_err_set(err, RB_EINVAL, "%s: not a radbake job store (user_version 0 but %lld tables)",
                          st->path, (long long)ntables);
    if (*ver > STORE_SCHEMA_VERSION)
        return rb_err_set(err, RB_EINVAL,
                          "%s: schema version %lld is newer than this radbake's (%d): refusing to open it; "
                          "use a newer radbake-server",
                          st->path, (long long)*ver, STORE_SCHEMA_VERSION);
    if (*ver < 0)
        return rb_err_set(err, RB_EINVAL, "%s: bad schema version %lld", st->path, (long long)*ver);
    if (st->opts.readonly && *ver != STORE_SCHEMA_VERSION)
        return rb_err_set(err, RB_EINVAL,
                          "%s: schema version %lld, this radbake needs %d: open it read-write once to migrate",
                          st->path, (long long)*ver, STORE_SCHEMA_VERSION);
    return 0;
}

/* 2 -> 3, the part SQL cannot say: drop the lines of every job's params
 * text whose key moved to the packed job alone (docs/store.md: each field
 * is stored once). Lossless: v2 wrote both from the same values at
 * submission. The text is "key=value" lines (server/params.c); the store
 * knows only which keys left it. */
static int migrate_v3_params(store_t *st, rb_err_t *err)
{
    static const char *const moved[] = {"no_pvs", "patch_size", "luxel_size", "materials",
                                        "entities", "allow_leak", "trace"};
    const char *what = "migrate schema 2 -> 3: params";
    sqlite3_stmt *sel = NULL, *upd = NULL;
    int rc = sqlite3_prepare_v2(st->db, "SELECT id, params FROM jobs", -1, &sel, NULL);
    if (rc == SQLITE_OK)
        rc = sqlite3_prepare_v2(st->db, "UPDATE jobs SET params = ?2 WHERE id = ?1", -1, &upd, NULL);
    while (rc == SQLITE_OK && (rc = sqlite3_step(sel)) == SQLITE_ROW) {
        const char *text = (const char *)sqlite3_column_text(sel, 1);
        size_t n = text ? strlen(text) : 0, len = 0;
        char *out = rb_malloc(n + 1);
        for (const char *s = text ? text : ""; *s;) {
            const char *nl = strchr(s, '\n');
            size_t ln = nl ? (size_t)(nl - s) + 1 : strlen(s);
            int drop = 0;
            for (size_t k = 0; k < RB_COUNTOF(moved) && !drop; k++) {
                size_t kl = strlen(moved[k]);
                drop = ln > kl && !strncmp(s, moved[k], kl) && s[kl] == '=';
            }
            if (!drop) {
                memcpy(out + len, s, ln);
                len += ln;
            }
            s += ln;
        }
        out[len] = 0;
        sqlite3_bind_int64(upd, 1, sqlite3_column_int64(sel, 0));
        sqlite3_bind_text(upd, 2, out, (int)len, SQLITE_TRANSIENT);
        rc = sqlite3_step(upd);
        free(out);
        sqlite3_reset(upd);
        rc = rc == SQLITE_DONE ? SQLITE_OK : rc;
    }
    sqlite3_finalize(sel);
    sqlite3_finalize(upd);
    return rc == SQLITE_DONE || rc == SQLITE_OK ? 0 : db_fail(st, err, rc, what);
}

/* Create or migrate the schema to STORE_SCHEMA_VERSION, in one write
 * transaction (checked again inside it: another process may have
 * migrated meanwhile). */
static int schema_migrate(store_t *st, rb_err_t *err)
{
    int64_t ver = 0;
    int rc;
    if ((rc = tx_begin(st, 1, err, "open")) < 0)
        return rc;
    if ((rc = schema_check(st, &ver, err)) < 0)
        return tx_abort(st, rc);
    for (int64_t v = ver; v < STORE_SCHEMA_VERSION; v++) {
        char what[64];
        snprintf(what, sizeof what, "migrate schema %lld -> %lld", (long long)v, (long long)v + 1);
        if ((rc = exec_sql(st, migrations[v], err, what)) < 0 || (v == 2 && (rc = migrate_v3_params(st, err)) < 0))
            return tx_abort(st, rc);
    }
    if (ver != STORE_SCHEMA_VERSION) {
        char sql[64];
        snprintf(sql, sizeof sql, "PRAGMA user_version = %d", STORE_SCHEMA_VERSION);
        if ((rc = exec_sql(st, sql, err, "set schema version")) < 0)
            return tx_abort(st, rc);
    }
    if ((rc = tx_commit(st, err, "open")) < 0)
        return tx_abort(st, rc);
    return 0;
}

store_t *store_open_opts(const char *path, const store_opts_t *o, rb_err_t *err)
{
    store_t *st = rb_calloc(1, sizeof *st);
    st->opts = o ? *o : store_opts_default();
    if (st->opts.busy_timeout_ms < 0)
        st->opts.busy_timeout_ms = 0;
    snprintf(st->path, sizeof st->path, "%s", path);
    int flags = st->opts.readonly ? SQLITE_OPEN_READONLY : SQLITE_OPEN_READWRITE | SQLITE_OPEN_CREATE;
    int rc = sqlite3_open_v2(path, &st->db, flags, NULL);
    if (rc != SQLITE_OK) {
        rb_err_set(err, RB_EIO, "%s: cannot open: %s", st->path,
                   st->db ? sqlite3_errmsg(st->db) : sqlite3_errstr(rc));
        store_close(st);
        return NULL;
    }
    sqlite3_extended_result_codes(st->db, 1);
    sqlite3_busy_timeout(st->db, st->opts.busy_timeout_ms);
    /* SQLite opens a file it may not write read-only without saying so; a
     * coordinator must learn that now, not at its first commit. */
    if (!st->opts.readonly && sqlite3_db_readonly(st->db, "main") == 1) {
        rb_err_set(err, RB_EIO, "%s: database is read-only (no write permission); "
                   "store_open_readonly can inspect it", st->path);
        goto fail;
    }
    int64_t ver = 0;
    if (schema_check(st, &ver, err) < 0)
        goto fail;
    if (!st->opts.readonly) {
        /* WAL: a reader never blocks the writer and a commit is one
         * append. (A read-only connection keeps the file's mode.) */
        sqlite3_stmt *s = NULL;
        rc = sqlite3_prepare_v2(st->db, "PRAGMA journal_mode = WAL", -1, &s, NULL);
        if (rc == SQLITE_OK && (rc = sqlite3_step(s)) == SQLITE_ROW) {
            const char *mode = (const char *)sqlite3_column_text(s, 0);
            rc = mode && !strcmp(mode, "wal") ? SQLITE_OK : -1;
        }
        sqlite3_finalize(s);
        if (rc == -1) {
            rb_err_set(err, RB_EIO, "%s: cannot switch to WAL journal mode", st->path);
            goto fail;
        }
        if (rc != SQLITE_OK) {
            db_fail(st, err, rc, "open (journal_mode=WAL)");
            goto fail;
        }
    }
    /* FULL: durable once acknowledged, even across a power cut. The WAL is
     * truncated back to 64 MB after a checkpoint of a large blob. */
    if (exec_sql(st, "PRAGMA synchronous = FULL; PRAGMA foreign_keys = ON; PRAGMA journal_size_limit = 67108864",
                 err, "open") < 0)
        goto fail;
    if (!st->opts.readonly && schema_migrate(st, err) < 0)
        goto fail;
    return st;
fail:
    store_close(st);
    return NULL;
}

store_t *store_open(const char *path, rb_err_t *err)
{
    return store_open_opts(path, NULL, err);
}

store_t *store_open_readonly(const char *path, rb_err_t *err)
{
    store_opts_t o = store_opts_default();
    o.readonly = 1;
    return store_open_opts(path, &o, err);
}

void store_close(store_t *st)
{
    if (!st)
        return;
    for (int i = 0; i < NSTMT; i++)
        sqlite3_finalize(st->stmt[i]);
    if (st->db)
        sqlite3_close(st->db);
    free(st);
}

int store_schema_version(store_t *st)
{
    int64_t v = -1;
    query_int(st, "PRAGMA user_version", &v, NULL, "schema version");
    return (int)v;
}

int store_integrity_check(store_t *st, rb_err_t *err)
{
    sqlite3_stmt *s = NULL;
    int rc = sqlite3_prepare_v2(st->db, "PRAGMA integrity_check", -1, &s, NULL);
    if (rc != SQLITE_OK)
        return db_fail(st, err, rc, "integrity check");
    rc = sqlite3_step(s);
    int ret = 0;
    if (rc != SQLITE_ROW) {
        ret = db_fail(st, err, rc, "integrity check");
    } else {
        const char *r = (const char *)sqlite3_column_text(s, 0);
        if (!r || strcmp(r, "ok"))
            ret = rb_err_set(err, RB_EIO, "%s: integrity check: %s", st->path, r ? r : "(null)");
    }
    sqlite3_finalize(s);
    return ret;
}

/* ---- the state machine ------------------------------------------------------------------------ */

static const char *const state_names[STORE_NSTATES] = {"queued", "preparing", "running", "done",
                                                       "stopped", "failed", "cancelled"};

const char *store_state_name(store_state_t s)
{
    return (unsigned)s < STORE_NSTATES ? state_names[s] : "?";
}

static int state_parse(const char *name)
{
    for (int i = 0; name && i < STORE_NSTATES; i++)
        if (!strcmp(name, state_names[i]))
            return i;
    return -1;
}

static int is_final(store_state_t s)
{
    return s == STORE_DONE || s == STORE_STOPPED || s == STORE_FAILED || s == STORE_CANCELLED;
}

int store_transition_ok(store_state_t from, store_state_t to)
{
    switch (from) {
    case STORE_QUEUED:
        return to == STORE_PREPARING || to == STORE_CANCELLED;
    case STORE_PREPARING:
        return to == STORE_RUNNING || to == STORE_FAILED || to == STORE_STOPPED || to == STORE_CANCELLED;
    case STORE_RUNNING:
        return to == STORE_DONE || to == STORE_FAILED || to == STORE_STOPPED || to == STORE_CANCELLED;
    default:
        return 0;
    }
}

/* ---- jobs ------------------------------------------------------------------------------------------ */

void store_job_clear(store_job_t *j)
{
    if (!j)
        return;
    free(j->scene_name);
    free(j->job_hash);
    free(j->params);
    free(j->error);
    memset(j, 0, sizeof *j);
}

static int event_insert(store_t *st, int64_t id, double t, const char *kind, const char *msg, rb_err_t *err)
{
    sqlite3_stmt *s = stm(st, S_EVENT_INSERT);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_double(s, 2, t);
        sqlite3_bind_text(s, 3, kind, -1, SQLITE_STATIC);
        sqlite3_bind_text(s, 4, msg, -1, SQLITE_STATIC);
    }
    return exec1(st, s, err, "log event");
}

int store_used_bytes(store_t *st, int64_t *bytes, rb_err_t *err)
{
    int64_t pages = 0, free_pages = 0, size = 0;
    int rc;
    if ((rc = query_int(st, "PRAGMA page_count", &pages, err, "used bytes")) < 0 ||
        (rc = query_int(st, "PRAGMA freelist_count", &free_pages, err, "used bytes")) < 0 ||
        (rc = query_int(st, "PRAGMA page_size", &size, err, "used bytes")) < 0)
        return rc;
    *bytes = (pages - free_pages) * size;
    return 0;
}

/* The budget's check before a write of about more bytes: a refusal that
 * says what to do, before anything is written. */
static int budget_check(store_t *st, size_t more, rb_err_t *err, const char *what)
{
    if (st->opts.budget_bytes <= 0)
        return 0;
    int64_t used = 0;
    int rc = store_used_bytes(st, &used, err);
    if (rc < 0)
        return rc;
    if (used + (int64_t)more > st->opts.budget_bytes)
        return rb_err_set(err, RB_ELIMIT,
                          "%s: %s: the store's budget of %lld bytes would be exceeded (%lld used, %zu more): "
                          "delete finished jobs (radbake delete JOB) or raise --store-budget",
                          st->path, what, (long long)st->opts.budget_bytes, (long long)used, more);
    return 0;
}

int store_job_submit(store_t *st, const store_submit_t *sub, int64_t *id, rb_err_t *err)
{
    if (!sub || !sub->job || sub->job_len == 0)
        return rb_err_set(err, RB_EINVAL, "submit: empty job");
    if (sub->job_len > STORE_MAX_BLOB)
        return rb_err_set(err, RB_ELIMIT, "submit: packed job of %zu bytes exceeds the limit of %d", sub->job_len,
                          STORE_MAX_BLOB);
    if (!sub->scene_name || !*sub->scene_name)
        return rb_err_set(err, RB_EINVAL, "submit: no scene name");
    int rc = budget_check(st, sub->job_len, err, "submit");
    if (rc < 0)
        return rc;
    rc = tx_begin(st, 1, err, "submit");
    if (rc < 0)
        return rc;
    double t = now_unix();
    sqlite3_stmt *s = stm(st, S_JOB_INSERT);
    if (s) {
        sqlite3_bind_text(s, 1, sub->scene_name, -1, SQLITE_STATIC);
        if (sub->job_hash)
            sqlite3_bind_text(s, 2, sub->job_hash, -1, SQLITE_STATIC);
        sqlite3_bind_int64(s, 3, (sqlite3_int64)sub->job_len);
        sqlite3_bind_text(s, 4, sub->params ? sub->params : "", -1, SQLITE_STATIC);
        sqlite3_bind_double(s, 5, t);
    }
    if ((rc = exec1(st, s, err, "submit")) < 0)
        return tx_abort(st, rc);
    int64_t jid = sqlite3_last_insert_rowid(st->db);
    s = stm(st, S_INPUT_INSERT);
    if (s) {
        sqlite3_bind_int64(s, 1, jid);
        sqlite3_bind_int64(s, 2, (sqlite3_int64)sub->job_len);
    }
    char msg[200];
    snprintf(msg, sizeof msg, "scene %.120s (%zu bytes)", sub->scene_name, sub->job_len);
    if ((rc = exec1(st, s, err, "submit")) < 0 ||
        (rc = blob_fill(st, "job_inputs", jid, sub->job, sub->job_len, err, "submit: write job")) < 0 ||
        (rc = event_insert(st, jid, t, "submitted", msg, err)) < 0 || (rc = tx_commit(st, err, "submit")) < 0)
        return tx_abort(st, rc);
    *id = jid;
    return 0;
}

int store_job_get(store_t *st, int64_t id, store_job_t *j, rb_err_t *err)
{
    memset(j, 0, sizeof *j);
    sqlite3_stmt *s = stm(st, S_JOB_GET);
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), "get job");
    sqlite3_bind_int64(s, 1, id);
    int rc = sqlite3_step(s);
    if (rc != SQLITE_ROW) {
        sqlite3_reset(s);
        if (rc == SQLITE_DONE)
            return rb_err_set(err, RB_EINVAL, "no job %lld", (long long)id);
        return db_fail(st, err, rc, "get job");
    }
    j->id = sqlite3_column_int64(s, 0);
    j->state = (store_state_t)state_parse((const char *)sqlite3_column_text(s, 1));
    j->scene_name = col_dup(s, 2);
    j->job_hash = col_dup(s, 3);
    j->params = col_dup(s, 4);
    j->error = col_dup(s, 5);
    j->job_size = sqlite3_column_int64(s, 6);
    j->npatches = sqlite3_column_int(s, 7);
    j->nlights = sqlite3_column_int(s, 8);
    j->progress.iteration = sqlite3_column_int(s, 9);
    j->progress.residual = sqlite3_column_double(s, 10);
    j->progress.rays = (uint64_t)sqlite3_column_int64(s, 11);
    j->progress.elapsed_s = sqlite3_column_double(s, 12);
    j->resumes = sqlite3_column_int(s, 13);
    j->submitted = sqlite3_column_double(s, 14);
    j->started = sqlite3_column_double(s, 15);
    j->finished = sqlite3_column_double(s, 16);
    j->updated = sqlite3_column_double(s, 17);
    sqlite3_reset(s);
    assert((int)j->state >= 0); /* the CHECK constraint */
    return 0;
}

int store_job_input(store_t *st, int64_t id, void **data, size_t *len, rb_err_t *err)
{
    int rc = tx_begin(st, 0, err, "read job");
    if (rc < 0)
        return rc;
    int64_t rowid = 0;
    sqlite3_stmt *s = stm(st, S_INPUT_ROWID);
    if (s)
        sqlite3_bind_int64(s, 1, id);
    rc = query_rowid(st, s, &rowid, err, "read job");
    if (rc == RB_EEMPTY)
        rc = rb_err_set(err, RB_EINVAL, "no job %lld", (long long)id);
    if (rc < 0 || (rc = blob_slurp(st, "job_inputs", rowid, data, len, err, "read job")) < 0)
        return tx_abort(st, rc);
    if ((rc = tx_commit(st, err, "read job")) < 0) {
        free(*data);
        *data = NULL;
        return tx_abort(st, rc);
    }
    return 0;
}

/* Every int64 the statement's rows hold in column 0. */
static int collect_ids(store_t *st, sqlite3_stmt *s, int64_t **ids, int *n, rb_err_t *err, const char *what)
{
    *ids = NULL;
    *n = 0;
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), what);
    int cap = 0, rc;
    while ((rc = sqlite3_step(s)) == SQLITE_ROW) {
        rb_grow(ids, &cap, *n + 1, sizeof **ids);
        (*ids)[(*n)++] = sqlite3_column_int64(s, 0);
    }
    sqlite3_reset(s);
    if (rc != SQLITE_DONE) {
        free(*ids);
        *ids = NULL;
        *n = 0;
        return db_fail(st, err, rc, what);
    }
    return 0;
}

int store_job_list(store_t *st, int64_t **ids, int *n, rb_err_t *err)
{
    return collect_ids(st, stm(st, S_JOB_LIST), ids, n, err, "list jobs");
}

int store_job_next(store_t *st, int64_t *id, rb_err_t *err)
{
    return query_rowid(st, stm(st, S_JOB_NEXT), id, err, "next job");
}

/* Inside a transaction: the job's state and what the messages need. */
typedef struct job_row {
    store_state_t state;
    int iteration, npatches, nlights;
    int ckpt_iteration; /* -1: no checkpoint */
    int stalls, stall_ckpt; /* [v7] */
} job_row_t;

static int job_row(store_t *st, int64_t id, job_row_t *r, rb_err_t *err, const char *what)
{
    sqlite3_stmt *s = stm(st, S_JOB_STATE);
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), what);
    sqlite3_bind_int64(s, 1, id);
    int rc = sqlite3_step(s);
    if (rc != SQLITE_ROW) {
        sqlite3_reset(s);
        if (rc == SQLITE_DONE)
            return rb_err_set(err, RB_EINVAL, "%s: no job %lld", what, (long long)id);
        return db_fail(st, err, rc, what);
    }
    r->state = (store_state_t)state_parse((const char *)sqlite3_column_text(s, 0));
    r->iteration = sqlite3_column_int(s, 1);
    r->npatches = sqlite3_column_int(s, 2);
    r->nlights = sqlite3_column_int(s, 3);
    r->ckpt_iteration = sqlite3_column_type(s, 4) == SQLITE_NULL ? -1 : sqlite3_column_int(s, 4);
    r->stalls = sqlite3_column_int(s, 5);
    r->stall_ckpt = sqlite3_column_int(s, 6);
    sqlite3_reset(s);
    assert((int)r->state >= 0);
    return 0;
}

int store_job_set_state(store_t *st, int64_t id, store_state_t to, const char *error, rb_err_t *err)
{
    if ((unsigned)to >= STORE_NSTATES)
        return rb_err_set(err, RB_EINVAL, "job %lld: no state %d", (long long)id, (int)to);
    int rc = tx_begin(st, 1, err, "set state");
    if (rc < 0)
        return rc;
    job_row_t r;
    if ((rc = job_row(st, id, &r, err, "set state")) < 0)
        return tx_abort(st, rc);
    if (!store_transition_ok(r.state, to)) {
        const char *how = "";
        if (is_final(r.state) && (to == STORE_QUEUED || to == STORE_PREPARING || to == STORE_RUNNING))
            how = " (only resume requeues a finished job)";
        else if (to == STORE_QUEUED)
            how = " (only recovery on start requeues an active job)";
        return tx_abort(st, rb_err_set(err, RB_EINVAL, "job %lld: illegal transition %s -> %s%s", (long long)id,
                                       store_state_name(r.state), store_state_name(to), how));
    }
    double t = now_unix();
    const char *e = to == STORE_FAILED ? (error && *error ? error : "failed") : NULL;
    sqlite3_stmt *s = stm(st, S_JOB_SET_STATE);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_text(s, 2, store_state_name(to), -1, SQLITE_STATIC);
        if (e)
            sqlite3_bind_text(s, 3, e, -1, SQLITE_STATIC);
        sqlite3_bind_int(s, 4, r.state == STORE_QUEUED);
        sqlite3_bind_double(s, 5, t);
        sqlite3_bind_int(s, 6, is_final(to));
    }
    char msg[256];
    snprintf(msg, sizeof msg, "%s -> %s%s%.200s", store_state_name(r.state), store_state_name(to), e ? ": " : "",
             e ? e : "");
    if ((rc = exec1(st, s, err, "set state")) < 0 || (rc = event_insert(st, id, t, "state", msg, err)) < 0 ||
        (rc = tx_commit(st, err, "set state")) < 0)
        return tx_abort(st, rc);
    return 0;
}

static int reset_progress(store_t *st, int64_t id, rb_err_t *err, const char *what)
{
    sqlite3_stmt *s = stm(st, S_JOB_RESET_PROGRESS);
    if (s)
        sqlite3_bind_int64(s, 1, id);
    return exec1(st, s, err, what);
}

int store_job_delete(store_t *st, int64_t id, rb_err_t *err)
{
    int rc = tx_begin(st, 1, err, "delete");
    if (rc < 0)
        return rc;
    job_row_t r;
    if ((rc = job_row(st, id, &r, err, "delete")) < 0)
        return tx_abort(st, rc);
    if (!is_final(r.state))
        return tx_abort(st, rb_err_set(err, RB_EINVAL, "job %lld is %s: only a finished job can be deleted%s",
                                       (long long)id, store_state_name(r.state),
                                       r.state == STORE_QUEUED ? " (cancel it first)" : " (cancel or stop it first)"));
    sqlite3_stmt *s = stm(st, S_JOB_DELETE);
    if (s)
        sqlite3_bind_int64(s, 1, id);
    if ((rc = exec1(st, s, err, "delete")) < 0 || (rc = tx_commit(st, err, "delete")) < 0)
        return tx_abort(st, rc);
    return 0;
}

int store_jobs_expire(store_t *st, double age_s, int *n, rb_err_t *err)
{
    *n = 0;
    int rc = tx_begin(st, 1, err, "expire");
    if (rc < 0)
        return rc;
    sqlite3_stmt *s = stm(st, S_JOBS_EXPIRE);
    if (s)
        sqlite3_bind_double(s, 1, now_unix() - age_s);
    if ((rc = exec1(st, s, err, "expire")) < 0)
        return tx_abort(st, rc);
    *n = sqlite3_changes(st->db);
    if ((rc = tx_commit(st, err, "expire")) < 0)
        return tx_abort(st, rc);
    return 0;
}

int store_job_resume(store_t *st, int64_t id, const char *params, rb_err_t *err)
{
    int rc = tx_begin(st, 1, err, "resume");
    if (rc < 0)
        return rc;
    job_row_t r;
    if ((rc = job_row(st, id, &r, err, "resume")) < 0)
        return tx_abort(st, rc);
    if (!is_final(r.state))
        return tx_abort(st, rb_err_set(err, RB_EINVAL,
                                       "job %lld: cannot resume a %s job (only done, stopped, failed or cancelled)",
                                       (long long)id, store_state_name(r.state)));
    double t = now_unix();
    sqlite3_stmt *s = stm(st, S_JOB_RESUME);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_double(s, 2, t);
        if (params)
            sqlite3_bind_text(s, 3, params, -1, SQLITE_STATIC);
    }
    char msg[200];
    if (r.ckpt_iteration >= 0)
        snprintf(msg, sizeof msg, "%s -> queued: resumes from the checkpoint at iteration %d%s",
                 store_state_name(r.state), r.ckpt_iteration, params ? " with new parameters" : "");
    else
        snprintf(msg, sizeof msg, "%s -> queued: no checkpoint, starts over%s", store_state_name(r.state),
                 params ? " with new parameters" : "");
    if ((rc = exec1(st, s, err, "resume")) < 0 || (rc = reset_progress(st, id, err, "resume")) < 0 ||
        (rc = event_insert(st, id, t, "resumed", msg, err)) < 0 || (rc = tx_commit(st, err, "resume")) < 0)
        return tx_abort(st, rc);
    return 0;
}

static int check_progress(const store_progress_t *p, rb_err_t *err, const char *what)
{
    if (!p || p->iteration < 0 || !isfinite(p->residual) || !isfinite(p->elapsed_s) || p->rays > INT64_MAX)
        return rb_err_set(err, RB_EINVAL, "%s: bad progress", what);
    return 0;
}

static void bind_progress(sqlite3_stmt *s, int first, const store_progress_t *p, double t)
{
    sqlite3_bind_int(s, first, p->iteration);
    sqlite3_bind_double(s, first + 1, p->residual);
    sqlite3_bind_int64(s, first + 2, (sqlite3_int64)p->rays);
    sqlite3_bind_double(s, first + 3, p->elapsed_s);
    sqlite3_bind_double(s, first + 4, t);
}

int store_job_progress(store_t *st, int64_t id, const store_progress_t *p, rb_err_t *err)
{
    int rc = check_progress(p, err, "progress");
    if (rc < 0)
        return rc;
    sqlite3_stmt *s = stm(st, S_JOB_PROGRESS);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        bind_progress(s, 2, p, now_unix());
    }
    /* One statement, so its own (autocommit) transaction. */
    if ((rc = exec1(st, s, err, "progress")) < 0)
        return rc;
    if (sqlite3_changes(st->db) == 1)
        return 0;
    job_row_t r;
    if ((rc = job_row(st, id, &r, err, "progress")) < 0)
        return rc;
    return rb_err_set(err, RB_EINVAL, "job %lld: progress while %s (only while running)", (long long)id,
                      store_state_name(r.state));
}

int store_recover(store_t *st, int64_t **ids, int *n, rb_err_t *err)
{
    *ids = NULL;
    *n = 0;
    int rc = tx_begin(st, 1, err, "recover");
    if (rc < 0)
        return rc;
    int64_t *v = NULL;
    int nv = 0;
    if ((rc = collect_ids(st, stm(st, S_JOB_ACTIVE), &v, &nv, err, "recover")) < 0)
        return tx_abort(st, rc);
    double t = now_unix();
    int kept = 0;
    for (int i = 0; i < nv; i++) {
        job_row_t r;
        if ((rc = job_row(st, v[i], &r, err, "recover")) < 0)
            break;
        char msg[300];
        /* Recovered again at the same checkpoint: the job got no further
         * between two deaths of its coordinator (it may be what kills it:
         * a size too large to write, a bug). The STORE_MAX_STALLS-th time
         * it is failed, so that a restart is a restart and not a loop. */
        int stalls = r.stall_ckpt == r.ckpt_iteration ? r.stalls + 1 : 1;
        if (stalls >= STORE_MAX_STALLS) {
            snprintf(msg, sizeof msg,
                     "the coordinator stopped %d times in a row while this job was %s at %s%d: failed, so that it "
                     "does not stop it again (radbake resume retries it)",
                     stalls, store_state_name(r.state),
                     r.ckpt_iteration >= 0 ? "its checkpoint of iteration " : "iteration ",
                     r.ckpt_iteration >= 0 ? r.ckpt_iteration : r.iteration);
            sqlite3_stmt *f = stm(st, S_JOB_SET_STATE);
            if (f) {
                sqlite3_bind_int64(f, 1, v[i]);
                sqlite3_bind_text(f, 2, store_state_name(STORE_FAILED), -1, SQLITE_STATIC);
                sqlite3_bind_text(f, 3, msg, -1, SQLITE_STATIC);
                sqlite3_bind_int(f, 4, 0);
                sqlite3_bind_double(f, 5, t);
                sqlite3_bind_int(f, 6, 1);
            }
            if ((rc = exec1(st, f, err, "recover")) < 0 || (rc = reset_progress(st, v[i], err, "recover")) < 0 ||
                (rc = event_insert(st, v[i], t, "state", msg, err)) < 0)
                break;
            continue;
        }
        if (r.ckpt_iteration >= 0)
            snprintf(msg, sizeof msg,
                     "coordinator restarted while %s (iteration %d): requeued, resumes from the checkpoint at "
                     "iteration %d",
                     store_state_name(r.state), r.iteration, r.ckpt_iteration);
        else
            snprintf(msg, sizeof msg, "coordinator restarted while %s (iteration %d): requeued, no checkpoint",
                     store_state_name(r.state), r.iteration);
        sqlite3_stmt *s = stm(st, S_JOB_RECOVER);
        if (s) {
            sqlite3_bind_int64(s, 1, v[i]);
            sqlite3_bind_double(s, 2, t);
            sqlite3_bind_int(s, 3, stalls);
            sqlite3_bind_int(s, 4, r.ckpt_iteration);
        }
        if ((rc = exec1(st, s, err, "recover")) < 0 || (rc = reset_progress(st, v[i], err, "recover")) < 0 ||
            (rc = event_insert(st, v[i], t, "recovered", msg, err)) < 0)
            break;
        v[kept++] = v[i];
    }
    if (rc < 0 || (rc = tx_commit(st, err, "recover")) < 0) {
        free(v);
        return tx_abort(st, rc);
    }
    *ids = v;
    *n = kept;
    return 0;
}

/* ---- events ------------------------------------------------------------------------------------------ */

int store_event_add(store_t *st, int64_t id, const char *kind, const char *msg, rb_err_t *err)
{
    if (!kind || !*kind || !msg)
        return rb_err_set(err, RB_EINVAL, "event: no kind or message");
    /* A foreign key failure (no such job) comes back as a constraint error;
     * say it plainly instead. */
    int rc = tx_begin(st, 1, err, "log event");
    if (rc < 0)
        return rc;
    job_row_t r;
    if ((rc = job_row(st, id, &r, err, "log event")) < 0 ||
        (rc = event_insert(st, id, now_unix(), kind, msg, err)) < 0 || (rc = tx_commit(st, err, "log event")) < 0)
        return tx_abort(st, rc);
    return 0;
}

int store_event_list(store_t *st, int64_t id, int64_t after, int max, store_event_t **ev, int *n, rb_err_t *err)
{
    *ev = NULL;
    *n = 0;
    sqlite3_stmt *s = stm(st, S_EVENT_LIST);
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), "list events");
    sqlite3_bind_int64(s, 1, id);
    sqlite3_bind_int64(s, 2, after);
    sqlite3_bind_int64(s, 3, max > 0 ? max : -1);
    int cap = 0, rc;
    while ((rc = sqlite3_step(s)) == SQLITE_ROW) {
        rb_grow(ev, &cap, *n + 1, sizeof **ev);
        store_event_t *e = &(*ev)[(*n)++];
        e->seq = sqlite3_column_int64(s, 0);
        e->t = sqlite3_column_double(s, 1);
        e->kind = col_dup(s, 2);
        e->msg = col_dup(s, 3);
    }
    sqlite3_reset(s);
    if (rc != SQLITE_DONE) {
        store_events_free(*ev, *n);
        *ev = NULL;
        *n = 0;
        return db_fail(st, err, rc, "list events");
    }
    return 0;
}

void store_events_free(store_event_t *ev, int n)
{
    for (int i = 0; ev && i < n; i++) {
        free(ev[i].kind);
        free(ev[i].msg);
    }
    free(ev);
}

/* ---- results --------------------------------------------------------------------------------------------- */

static int check_name(const char *name, rb_err_t *err)
{
    size_t n = name ? strlen(name) : 0;
    if (n == 0 || n > 255)
        return rb_err_set(err, RB_EINVAL, "result name must be 1..255 characters");
    for (size_t i = 0; i < n; i++) {
        char c = name[i];
        if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' ||
              c == '_' || c == '-'))
            return rb_err_set(err, RB_EINVAL, "result name '%.64s': only [A-Za-z0-9._-]", name);
    }
    return 0;
}

int store_result_put(store_t *st, int64_t id, const char *name, const void *data, size_t len, rb_err_t *err)
{
    int rc = check_name(name, err);
    if (rc < 0)
        return rc;
    if (len > STORE_MAX_BLOB)
        return rb_err_set(err, RB_ELIMIT, "result %s: %zu bytes exceeds the limit of %d", name, len,
                          STORE_MAX_BLOB);
    if (len && !data)
        return rb_err_set(err, RB_EINVAL, "result %s: no data", name);
    if ((rc = budget_check(st, len, err, "put result")) < 0)
        return rc;
    if ((rc = tx_begin(st, 1, err, "put result")) < 0)
        return rc;
    job_row_t r;
    if ((rc = job_row(st, id, &r, err, "put result")) < 0)
        return tx_abort(st, rc);
    sqlite3_stmt *s = stm(st, S_RESULT_DELETE);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_text(s, 2, name, -1, SQLITE_STATIC);
    }
    if ((rc = exec1(st, s, err, "put result")) < 0)
        return tx_abort(st, rc);
    s = stm(st, S_RESULT_INSERT);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_text(s, 2, name, -1, SQLITE_STATIC);
        sqlite3_bind_int64(s, 3, (sqlite3_int64)len);
        sqlite3_bind_double(s, 4, now_unix());
    }
    if ((rc = exec1(st, s, err, "put result")) < 0)
        return tx_abort(st, rc);
    int64_t rowid = sqlite3_last_insert_rowid(st->db);
    if ((rc = blob_fill(st, "results", rowid, data, len, err, "put result")) < 0 ||
        (rc = tx_commit(st, err, "put result")) < 0)
        return tx_abort(st, rc);
    return 0;
}

int store_result_get(store_t *st, int64_t id, const char *name, void **data, size_t *len, rb_err_t *err)
{
    int rc = tx_begin(st, 0, err, "get result");
    if (rc < 0)
        return rc;
    int64_t rowid = 0;
    sqlite3_stmt *s = stm(st, S_RESULT_ROWID);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_text(s, 2, name ? name : "", -1, SQLITE_STATIC);
    }
    rc = query_rowid(st, s, &rowid, err, "get result");
    if (rc == RB_EEMPTY)
        rb_err_set(err, rc, "job %lld has no result %.64s", (long long)id, name ? name : "");
    if (rc < 0 || (rc = blob_slurp(st, "results", rowid, data, len, err, "get result")) < 0)
        return tx_abort(st, rc);
    if ((rc = tx_commit(st, err, "get result")) < 0) {
        free(*data);
        *data = NULL;
        return tx_abort(st, rc);
    }
    return 0;
}

int store_result_names(store_t *st, int64_t id, char ***names, int *n, rb_err_t *err)
{
    *names = NULL;
    *n = 0;
    sqlite3_stmt *s = stm(st, S_RESULT_NAMES);
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), "list results");
    sqlite3_bind_int64(s, 1, id);
    int cap = 0, rc;
    while ((rc = sqlite3_step(s)) == SQLITE_ROW) {
        rb_grow(names, &cap, *n + 1, sizeof **names);
        (*names)[(*n)++] = col_dup(s, 0);
    }
    sqlite3_reset(s);
    if (rc != SQLITE_DONE) {
        for (int i = 0; i < *n; i++)
            free((*names)[i]);
        free(*names);
        *names = NULL;
        *n = 0;
        return db_fail(st, err, rc, "list results");
    }
    return 0;
}

/* ---- checkpoints --------------------------------------------------------------------------------------------- */

/* In an open write transaction: check the job, replace its checkpoint row
 * with a zeroblob of len bytes and its progress. npatches/nlights >= 0 are
 * recorded (and must match what was recorded). */
static int ckpt_begin(store_t *st, int64_t id, const store_progress_t *p, size_t len, int npatches, int nlights,
                      rb_err_t *err)
{
    const char *what = "checkpoint";
    job_row_t r;
    int rc = job_row(st, id, &r, err, what);
    if (rc < 0)
        return rc;
    if (r.state != STORE_RUNNING)
        return rb_err_set(err, RB_EINVAL, "job %lld: checkpoint while %s (only while running)", (long long)id,
                          store_state_name(r.state));
    if (npatches >= 0 && r.npatches >= 0 && (npatches != r.npatches || nlights != r.nlights))
        return rb_err_set(err, RB_EINVAL, "job %lld: checkpoint of %d patches and %d lights, the job has %d and %d",
                          (long long)id, npatches, nlights, r.npatches, r.nlights);
    double t = now_unix();
    sqlite3_stmt *s = stm(st, S_CKPT_REPLACE);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_int(s, 2, p->iteration);
        sqlite3_bind_double(s, 3, p->residual);
        sqlite3_bind_int64(s, 4, (sqlite3_int64)p->rays);
        sqlite3_bind_double(s, 5, p->elapsed_s);
        sqlite3_bind_int64(s, 6, (sqlite3_int64)len);
        sqlite3_bind_double(s, 7, t);
    }
    if ((rc = exec1(st, s, err, what)) < 0)
        return rc;
    s = stm(st, S_JOB_CHECKPOINTED);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        bind_progress(s, 2, p, t);
        if (npatches >= 0) {
            sqlite3_bind_int(s, 7, npatches);
            sqlite3_bind_int(s, 8, nlights);
        }
    }
    return exec1(st, s, err, what);
}

int store_checkpoint_put(store_t *st, int64_t id, const store_progress_t *p, const void *blob, size_t len,
                         rb_err_t *err)
{
    int rc = check_progress(p, err, "checkpoint");
    if (rc < 0)
        return rc;
    if (!blob || len == 0)
        return rb_err_set(err, RB_EINVAL, "checkpoint: empty blob");
    if (len > STORE_MAX_BLOB)
        return rb_err_set(err, RB_ELIMIT, "checkpoint: %zu bytes exceeds the limit of %d", len, STORE_MAX_BLOB);
    if ((rc = tx_begin(st, 1, err, "checkpoint")) < 0)
        return rc;
    if ((rc = ckpt_begin(st, id, p, len, -1, -1, err)) < 0 ||
        (rc = blob_fill(st, "checkpoints", id, blob, len, err, "checkpoint")) < 0 ||
        (rc = tx_commit(st, err, "checkpoint")) < 0)
        return tx_abort(st, rc);
    return 0;
}

static int flush_blob(store__sink_t *k, const uint8_t *p, size_t n, size_t off)
{
    return sqlite3_blob_write(k->ud, p, (int)n, (int)off);
}

int store_checkpoint_put_state(store_t *st, int64_t id, const rad_state_t *s, double elapsed_s, rb_err_t *err)
{
    store_progress_t p = {s->iteration, rad_residual(s), s->rays, elapsed_s};
    int rc = check_progress(&p, err, "checkpoint");
    if (rc < 0)
        return rc;
    size_t len = store_pack_state_size(s);
    if (len > STORE_MAX_BLOB)
        return rb_err_set(err, RB_ELIMIT, "checkpoint: %d patches make %zu bytes, past the limit of %d",
                          s->npatches, len, STORE_MAX_BLOB);
    if ((rc = tx_begin(st, 1, err, "checkpoint")) < 0)
        return rc;
    if ((rc = ckpt_begin(st, id, &p, len, s->npatches, s->nlights, err)) < 0)
        return tx_abort(st, rc);
    sqlite3_blob *b = NULL;
    int src = sqlite3_blob_open(st->db, "main", "checkpoints", "data", id, 1, &b);
    if (src == SQLITE_OK) {
        store__sink_t *k = rb_calloc(1, sizeof *k);
        k->ud = b;
        k->flush = flush_blob;
        src = store__pack(k, s);
        free(k);
    }
    int src2 = sqlite3_blob_close(b);
    if (src == SQLITE_OK)
        src = src2;
    if (src != SQLITE_OK)
        return tx_abort(st, db_fail(st, err, src, "checkpoint: write"));
    if (st->opts.test_checkpoint_delay_ms > 0) {
        /* tests: a slow commit, the write lock held meanwhile */
        struct timespec ts = {st->opts.test_checkpoint_delay_ms / 1000,
                              (long)(st->opts.test_checkpoint_delay_ms % 1000) * 1000000L};
        nanosleep(&ts, NULL);
    }
    if ((rc = tx_commit(st, err, "checkpoint")) < 0)
        return tx_abort(st, rc);
    return 0;
}

/* In a read transaction: the checkpoint's progress; RB_EEMPTY if none. */
static int ckpt_row(store_t *st, int64_t id, store_progress_t *p, rb_err_t *err)
{
    sqlite3_stmt *s = stm(st, S_CKPT_GET);
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), "get checkpoint");
    sqlite3_bind_int64(s, 1, id);
    int rc = sqlite3_step(s);
    if (rc != SQLITE_ROW) {
        sqlite3_reset(s);
        if (rc == SQLITE_DONE)
            return rb_err_set(err, RB_EEMPTY, "job %lld has no checkpoint", (long long)id);
        return db_fail(st, err, rc, "get checkpoint");
    }
    if (p) {
        p->iteration = sqlite3_column_int(s, 0);
        p->residual = sqlite3_column_double(s, 1);
        p->rays = (uint64_t)sqlite3_column_int64(s, 2);
        p->elapsed_s = sqlite3_column_double(s, 3);
    }
    sqlite3_reset(s);
    return 0;
}

int store_checkpoint_get(store_t *st, int64_t id, store_progress_t *p, void **blob, size_t *len, rb_err_t *err)
{
    int rc = tx_begin(st, 0, err, "get checkpoint");
    if (rc < 0)
        return rc;
    if ((rc = ckpt_row(st, id, p, err)) < 0 ||
        (rc = blob_slurp(st, "checkpoints", id, blob, len, err, "get checkpoint")) < 0)
        return tx_abort(st, rc);
    if ((rc = tx_commit(st, err, "get checkpoint")) < 0) {
        free(*blob);
        *blob = NULL;
        return tx_abort(st, rc);
    }
    return 0;
}

static int fill_blob(store__source_t *r, void *dst, size_t n, size_t off)
{
    return sqlite3_blob_read(r->ud, dst, (int)n, (int)off);
}

int store_checkpoint_load_state(store_t *st, int64_t id, rad_state_t *s, rb_err_t *err)
{
    int rc = tx_begin(st, 0, err, "load checkpoint");
    if (rc < 0)
        return rc;
    if ((rc = ckpt_row(st, id, NULL, err)) < 0)
        return tx_abort(st, rc);
    sqlite3_blob *b = NULL;
    int src = sqlite3_blob_open(st->db, "main", "checkpoints", "data", id, 0, &b);
    if (src != SQLITE_OK) {
        sqlite3_blob_close(b);
        return tx_abort(st, db_fail(st, err, src, "load checkpoint"));
    }
    store__source_t *r = rb_calloc(1, sizeof *r);
    r->ud = b;
    r->total = (size_t)sqlite3_blob_bytes(b);
    r->fill = fill_blob;
    rc = store__unpack(r, s, err);
    if (rc == RB_EIO)
        rc = db_fail(st, err, r->rc, "load checkpoint: read");
    free(r);
    sqlite3_blob_close(b);
    if (rc < 0 || (rc = tx_commit(st, err, "load checkpoint")) < 0)
        return tx_abort(st, rc);
    return 0;
}

/* ---- the PVS cache ---------------------------------------------------------------------------------------------- */

static int prep_stats(store_t *st, int *count, int64_t *bytes, rb_err_t *err)
{
    sqlite3_stmt *s = stm(st, S_PREP_STATS);
    if (!s)
        return db_fail(st, err, sqlite3_errcode(st->db), "cache stats");
    int rc = sqlite3_step(s);
    if (rc == SQLITE_ROW) {
        if (count)
            *count = sqlite3_column_int(s, 0);
        if (bytes)
            *bytes = sqlite3_column_int64(s, 1);
        rc = SQLITE_OK;
    }
    sqlite3_reset(s);
    return rc == SQLITE_OK ? 0 : db_fail(st, err, rc, "cache stats");
}

static int check_key(const char *job_hash, const char *params_hash, rb_err_t *err)
{
    if (!job_hash || !*job_hash || !params_hash || !*params_hash)
        return rb_err_set(err, RB_EINVAL, "PVS cache: empty key");
    return 0;
}

int store_pvs_put(store_t *st, const char *job_hash, const char *params_hash, const void *data, size_t len,
                  rb_err_t *err)
{
    int rc = check_key(job_hash, params_hash, err);
    if (rc < 0)
        return rc;
    if (!data || len == 0)
        return rb_err_set(err, RB_EINVAL, "PVS cache: empty entry");
    if ((int64_t)len > st->opts.cache_max_bytes || len > STORE_MAX_BLOB)
        return rb_err_set(err, RB_ELIMIT, "PVS cache: %zu bytes exceeds the cache bound of %lld", len,
                          (long long)RB_MIN(st->opts.cache_max_bytes, (int64_t)STORE_MAX_BLOB));
    if ((rc = budget_check(st, len, err, "cache put")) < 0)
        return rc;
    if ((rc = tx_begin(st, 1, err, "cache put")) < 0)
        return rc;
    sqlite3_stmt *s = stm(st, S_PREP_DELETE);
    if (s) {
        sqlite3_bind_text(s, 1, job_hash, -1, SQLITE_STATIC);
        sqlite3_bind_text(s, 2, params_hash, -1, SQLITE_STATIC);
    }
    if ((rc = exec1(st, s, err, "cache put")) < 0)
        return tx_abort(st, rc);
    s = stm(st, S_PREP_INSERT);
    if (s) {
        sqlite3_bind_text(s, 1, job_hash, -1, SQLITE_STATIC);
        sqlite3_bind_text(s, 2, params_hash, -1, SQLITE_STATIC);
        sqlite3_bind_int64(s, 3, (sqlite3_int64)len);
        sqlite3_bind_double(s, 4, now_unix());
    }
    if ((rc = exec1(st, s, err, "cache put")) < 0)
        return tx_abort(st, rc);
    int64_t pid = sqlite3_last_insert_rowid(st->db);
    s = stm(st, S_PREP_DATA_INSERT);
    if (s) {
        sqlite3_bind_int64(s, 1, pid);
        sqlite3_bind_int64(s, 2, (sqlite3_int64)len);
    }
    if ((rc = exec1(st, s, err, "cache put")) < 0 ||
        (rc = blob_fill(st, "pvs_cache_data", pid, data, len, err, "cache put")) < 0)
        return tx_abort(st, rc);
    /* Evict the least recently used until within the bound; the new entry
     * alone fits (checked above). */
    for (;;) {
        int64_t bytes = 0, victim = 0;
        if ((rc = prep_stats(st, NULL, &bytes, err)) < 0)
            return tx_abort(st, rc);
        if (bytes <= st->opts.cache_max_bytes)
            break;
        s = stm(st, S_PREP_OLDEST);
        if (s)
            sqlite3_bind_int64(s, 1, pid);
        if ((rc = query_rowid(st, s, &victim, err, "cache evict")) < 0)
            return tx_abort(st, rc == RB_EEMPTY ? RB_EIO : rc);
        s = stm(st, S_PREP_DELETE_ID);
        if (s)
            sqlite3_bind_int64(s, 1, victim);
        if ((rc = exec1(st, s, err, "cache evict")) < 0)
            return tx_abort(st, rc);
    }
    if ((rc = tx_commit(st, err, "cache put")) < 0)
        return tx_abort(st, rc);
    return 0;
}

int store_pvs_get(store_t *st, const char *job_hash, const char *params_hash, void **data, size_t *len,
                  rb_err_t *err)
{
    int rc = check_key(job_hash, params_hash, err);
    if (rc < 0)
        return rc;
    /* A read-write store marks the hit (a write); a read-only one cannot. */
    if ((rc = tx_begin(st, !st->opts.readonly, err, "cache get")) < 0)
        return rc;
    int64_t pid = 0;
    sqlite3_stmt *s = stm(st, S_PREP_GET);
    if (s) {
        sqlite3_bind_text(s, 1, job_hash, -1, SQLITE_STATIC);
        sqlite3_bind_text(s, 2, params_hash, -1, SQLITE_STATIC);
    }
    rc = query_rowid(st, s, &pid, err, "cache get");
    if (rc == RB_EEMPTY)
        rb_err_set(err, rc, "PVS cache: no entry for %.64s / %.64s", job_hash, params_hash);
    if (rc < 0)
        return tx_abort(st, rc);
    if (!st->opts.readonly) {
        s = stm(st, S_PREP_TOUCH);
        if (s)
            sqlite3_bind_int64(s, 1, pid);
        if ((rc = exec1(st, s, err, "cache get")) < 0)
            return tx_abort(st, rc);
    }
    if ((rc = blob_slurp(st, "pvs_cache_data", pid, data, len, err, "cache get")) < 0)
        return tx_abort(st, rc);
    if ((rc = tx_commit(st, err, "cache get")) < 0) {
        free(*data);
        *data = NULL;
        return tx_abort(st, rc);
    }
    return 0;
}

int store_pvs_stats(store_t *st, int *count, int64_t *bytes, rb_err_t *err)
{
    return prep_stats(st, count, bytes, err);
}

/* ---- the luxel phase's parts ---------------------------------------------------------------------------------- */

int store_light_part_put(store_t *st, int64_t id, int part, const char *key, const void *data, size_t len,
                         rb_err_t *err)
{
    const char *what = "put luxel part";
    if (len > STORE_MAX_BLOB)
        return rb_err_set(err, RB_ELIMIT, "luxel part %d: %zu bytes exceeds the limit of %d", part, len,
                          STORE_MAX_BLOB);
    if (!key || !*key || (len && !data))
        return rb_err_set(err, RB_EINVAL, "luxel part %d: no key or no data", part);
    int rc = budget_check(st, len, err, what);
    if (rc < 0 || (rc = tx_begin(st, 1, err, what)) < 0)
        return rc;
    job_row_t r;
    if ((rc = job_row(st, id, &r, err, what)) < 0)
        return tx_abort(st, rc);
    sqlite3_stmt *s = stm(st, S_LIGHT_DELETE);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_int(s, 2, part);
    }
    if ((rc = exec1(st, s, err, what)) < 0)
        return tx_abort(st, rc);
    s = stm(st, S_LIGHT_INSERT);
    if (s) {
        sqlite3_bind_int64(s, 1, id);
        sqlite3_bind_int(s, 2, part);
        sqlite3_bind_text(s, 3, key, -1, SQLITE_STATIC);
        sqlite3_bind_int64(s, 4, (sqlite3_int64)len);
    }
    if ((rc = exec1(st, s, err, what)) < 0)
        return tx_abort(st, rc);
    int64_t rowid = sqlite3_last_insert_rowid(st->db);
    if ((rc = blob_fill(st, "light_parts", rowid, data, len, err, what)) < 0 || (rc = tx_commit(st, err, what)) < 0)
        return tx_abort(st, rc);
    return 0;
}

void store_light_parts_free(store_light_part_t *p, int n)
{
    for (int i = 0; i < n; i++)
        free(p[i].data);
    free(p);
}

int store_light_parts_get(store_t *st, int64_t id, const char *key, store_light_part_t **parts, int *n,
                          rb_err_t *err)
{
    const char *what = "get luxel parts";
    *parts = NULL;
    *n = 0;
    int rc = tx_begin(st, 0, err, what);
    if (rc < 0)
        return rc;
    sqlite3_stmt *s = stm(st, S_LIGHT_LIST);
    if (!s)
        return tx_abort(st, db_fail(st, err, sqlite3_errcode(st->db), what));
    sqlite3_bind_int64(s, 1, id);
    if (key)
        sqlite3_bind_text(s, 2, key, -1, SQLITE_STATIC);
    else
        sqlite3_bind_null(s, 2);
    int64_t *rows = NULL;
    int *idx = NULL, cap = 0, capi = 0, m = 0, step;
    while ((step = sqlite3_step(s)) == SQLITE_ROW) {
        rb_grow(&rows, &cap, m + 1, sizeof *rows);
        rb_grow(&idx, &capi, m + 1, sizeof *idx);
        rows[m] = sqlite3_column_int64(s, 0);
        idx[m] = sqlite3_column_int(s, 1);
        m++;
    }
    sqlite3_reset(s);
    if (step != SQLITE_DONE) {
        free(rows);
        free(idx);
        return tx_abort(st, db_fail(st, err, step, what));
    }
    store_light_part_t *p = rb_calloc((size_t)RB_MAX(m, 1), sizeof *p);
    for (int i = 0; i < m; i++) {
        p[i].part = idx[i];
        if ((rc = blob_slurp(st, "light_parts", rows[i], &p[i].data, &p[i].len, err, what)) < 0) {
            store_light_parts_free(p, i);
            free(rows);
            free(idx);
            return tx_abort(st, rc);
        }
    }
    free(rows);
    free(idx);
    if ((rc = tx_commit(st, err, what)) < 0) {
        store_light_parts_free(p, m);
        return tx_abort(st, rc);
    }
    *parts = p;
    *n = m;
    return 0;
}

int store_light_parts_clear(store_t *st, int64_t id, rb_err_t *err)
{
    const char *what = "clear luxel parts";
    int rc = tx_begin(st, 1, err, what);
    if (rc < 0)
        return rc;
    sqlite3_stmt *s = stm(st, S_LIGHT_CLEAR);
    if (s)
        sqlite3_bind_int64(s, 1, id);
    if ((rc = exec1(st, s, err, what)) < 0 || (rc = tx_commit(st, err, what)) < 0)
        return tx_abort(st, rc);
    return 0;
}
