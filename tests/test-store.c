/*
 * test-store.c - the job store (server/store.h) against truths of its own:
 * a transition table written out here, a reference LRU model of the cache,
 * CRC-32's published check value, the checkpoint layout read back by hand,
 * and the database read with a second, raw SQLite connection (so what the
 * store says it wrote is checked independently of the store). Fault
 * injection: every single-byte corruption of a packed state, kill -9 of a
 * process committing checkpoints, a read-only database, a busy one.
 *
 * This file uses sqlite3.h directly for those raw connections and for the
 * hand-written old schema; the product code (coordinator, worker) never
 * does: store.c alone owns SQL there.
 */
#include "fixtures.h"
#include "params.h"
#include "store.h"
#include "test.h"

#include <errno.h>
#include <fcntl.h>
#include <pthread.h>
#include <signal.h>
#include <sqlite3.h>
#include <stdint.h>
#include <string.h>
#include <sys/stat.h>
#include <sys/types.h>
#include <sys/wait.h>
#include <time.h>
#include <unistd.h>

/* ---- helpers ---------------------------------------------------------------------- */

static fx_rng_t rnd_state = {0x9e3779b97f4a7c15ull};

static uint64_t rnd(void)
{
    return fx_splitmix(&rnd_state);
}

static double rnd_unit(void)
{
    return fx_splitmix_unit(&rnd_state);
}

static store_t *open_ok(const char *path)
{
    rb_err_t err = {{0}};
    store_t *st = store_open(path, &err);
    if (!st)
        fprintf(stderr, "store_open: %s\n", err.msg);
    ASSERT(st);
    return st;
}

static int64_t submit(store_t *st, const char *name, const char *params)
{
    char scene[64];
    int n = snprintf(scene, sizeof scene, "# scene %s\nv 0 0 0\n", name);
    store_submit_t sub = {scene, (size_t)n, name, NULL, params};
    int64_t id = 0;
    rb_err_t err = {{0}};
    int rc = store_job_submit(st, &sub, &id, &err);
    if (rc)
        fprintf(stderr, "submit: %s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT(id > 0);
    return id;
}

static store_state_t state_of(store_t *st, int64_t id)
{
    store_job_t j;
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    store_state_t s = j.state;
    store_job_clear(&j);
    return s;
}

static void set_state(store_t *st, int64_t id, store_state_t to)
{
    rb_err_t err = {{0}};
    int rc = store_job_set_state(st, id, to, to == STORE_FAILED ? "boom" : NULL, &err);
    if (rc)
        fprintf(stderr, "set_state: %s\n", err.msg);
    ASSERT_EQ(rc, 0);
}

/* A raw connection, for what the store must not be trusted to report. */
static sqlite3 *raw_open(const char *path)
{
    sqlite3 *db = NULL;
    ASSERT(sqlite3_open(path, &db) == SQLITE_OK);
    sqlite3_busy_timeout(db, 2000);
    return db;
}

static void raw_exec(sqlite3 *db, const char *sql)
{
    char *msg = NULL;
    if (sqlite3_exec(db, sql, NULL, NULL, &msg) != SQLITE_OK) {
        fprintf(stderr, "raw sql failed: %s\n  %s\n", msg ? msg : "?", sql);
        abort();
    }
}

static int64_t raw_int(sqlite3 *db, const char *sql)
{
    sqlite3_stmt *s = NULL;
    ASSERT(sqlite3_prepare_v2(db, sql, -1, &s, NULL) == SQLITE_OK);
    ASSERT(sqlite3_step(s) == SQLITE_ROW);
    int64_t v = sqlite3_column_int64(s, 0);
    sqlite3_finalize(s);
    return v;
}

static int raw_text_is(sqlite3 *db, const char *sql, const char *want)
{
    sqlite3_stmt *s = NULL;
    ASSERT(sqlite3_prepare_v2(db, sql, -1, &s, NULL) == SQLITE_OK);
    ASSERT(sqlite3_step(s) == SQLITE_ROW);
    const char *t = (const char *)sqlite3_column_text(s, 0);
    int ok = t && !strcmp(t, want);
    if (!ok)
        fprintf(stderr, "%s: '%s', wanted '%s'\n", sql, t ? t : "(null)", want);
    sqlite3_finalize(s);
    return ok;
}

/* A state with every field set, npatches x 2 + 5 vectors of finite values.
 * wild: any finite bit pattern (subnormals, -0, huge); else [0, 10). */
static rad_state_t *gen_state(int np, int nl, uint64_t seed, int wild)
{
    fx_rng_t save = rnd_state;
    rnd_state.s = seed * 0x2545f4914f6cdd1dull + 1;
    rad_state_t *s = calloc(1, sizeof *s);
    s->npatches = np;
    s->nlights = nl;
    s->radiance = calloc((size_t)(np ? np : 1), sizeof *s->radiance);
    s->unshot = calloc((size_t)(np ? np : 1), sizeof *s->unshot);
    s->light_shot = calloc((size_t)(nl ? nl : 1), 1);
    double *d[] = {&s->emitted.x, &s->absorbed.x, &s->unshot_power.x, &s->shot.x, &s->escaped.x};
    for (int v = 0; v < 5 + 2 * np; v++) {
        double *p = v < 5 ? d[v] : v < 5 + np ? &s->radiance[v - 5].x : &s->unshot[v - 5 - np].x;
        for (int c = 0; c < 3; c++) {
            double x;
            if (wild) {
                do {
                    uint64_t b = rnd();
                    memcpy(&x, &b, 8);
                } while (!isfinite(x));
            } else {
                x = 10 * rnd_unit();
            }
            p[c] = x;
        }
    }
    if (!wild)
        s->emitted = v3(20, 20, 20); /* residual finite */
    for (int l = 0; l < nl; l++)
        s->light_shot[l] = (uint8_t)(rnd() & 1);
    s->iteration = (int)(rnd() % 100000);
    s->rays = rnd();
    if (!wild)
        s->rays >>= 2;
    rnd_state = save;
    return s;
}

/* An all-zero state of the given counts (what a coordinator allocates). */
static rad_state_t *blank_state(int np, int nl)
{
    rad_state_t *s = calloc(1, sizeof *s);
    s->npatches = np;
    s->nlights = nl;
    s->radiance = calloc((size_t)(np ? np : 1), sizeof *s->radiance);
    s->unshot = calloc((size_t)(np ? np : 1), sizeof *s->unshot);
    s->light_shot = calloc((size_t)(nl ? nl : 1), 1);
    return s;
}

static double now_s(void)
{
    struct timespec ts;
    clock_gettime(CLOCK_MONOTONIC, &ts);
    return ts.tv_sec + ts.tv_nsec * 1e-9;
}

/* ---- the state machine -------------------------------------------------------------- */

enum { Q = STORE_QUEUED, P = STORE_PREPARING, R = STORE_RUNNING, D = STORE_DONE,
       S = STORE_STOPPED, F = STORE_FAILED, C = STORE_CANCELLED, NS = STORE_NSTATES };

/* The spec's machine: legal[from][to] for store_job_set_state. */
static const int legal[NS][NS] = {
    /*          Q  P  R  D  S  F  C */
    [Q] = {0, 1, 0, 0, 0, 0, 1},
    [P] = {0, 0, 1, 0, 1, 1, 1},
    [R] = {0, 0, 0, 1, 1, 1, 1},
    [D] = {0},
    [S] = {0},
    [F] = {0},
    [C] = {0},
};

/* How to reach each state from queued through legal steps. */
static const int route[NS][4] = {
    [Q] = {-1}, [P] = {P, -1}, [R] = {P, R, -1}, [D] = {P, R, D, -1},
    [S] = {P, R, S, -1}, [F] = {P, F, -1}, [C] = {C, -1},
};

static int64_t job_in(store_t *st, int state)
{
    int64_t id = submit(st, "sm.obj", "{}");
    for (int k = 0; route[state][k] >= 0; k++)
        set_state(st, id, (store_state_t)route[state][k]);
    ASSERT_EQ(state_of(st, id), state);
    return id;
}

TEST(store_state_machine)
{
    static const char *names[NS] = {"queued", "preparing", "running", "done", "stopped", "failed", "cancelled"};
    for (int a = 0; a < NS; a++) {
        ASSERT(!strcmp(store_state_name((store_state_t)a), names[a]));
        for (int b = 0; b < NS; b++)
            ASSERT_EQ(store_transition_ok((store_state_t)a, (store_state_t)b), legal[a][b]);
    }
    store_t *st = open_ok(fx_tmp_path("sm.db"));
    /* Every pair, against a real database: legal ones take effect and are
     * logged, illegal ones are refused naming both states and change
     * nothing. */
    for (int a = 0; a < NS; a++)
        for (int b = 0; b < NS; b++) {
            int64_t id = job_in(st, a);
            store_event_t *ev = NULL;
            int nev0 = 0, nev1 = 0;
            ASSERT_EQ(store_event_list(st, id, 0, 0, &ev, &nev0, NULL), 0);
            store_events_free(ev, nev0);
            rb_err_t err = {{0}};
            int rc = store_job_set_state(st, id, (store_state_t)b, "why", &err);
            ASSERT_EQ(store_event_list(st, id, 0, 0, &ev, &nev1, NULL), 0);
            if (legal[a][b]) {
                ASSERT_EQ(rc, 0);
                ASSERT_EQ(state_of(st, id), b);
                ASSERT_EQ(nev1, nev0 + 1);
                char want[64];
                snprintf(want, sizeof want, "%s -> %s", names[a], names[b]);
                ASSERT(!strcmp(ev[nev1 - 1].kind, "state"));
                ASSERT(strstr(ev[nev1 - 1].msg, want));
            } else {
                ASSERT_EQ(rc, RB_EINVAL);
                char want[64];
                snprintf(want, sizeof want, "%s -> %s", names[a], names[b]);
                ASSERT(strstr(err.msg, want));
                ASSERT_EQ(state_of(st, id), a);
                ASSERT_EQ(nev1, nev0);
            }
            store_events_free(ev, nev1);
        }
    /* done -> running only through resume (which requeues). */
    int64_t id = job_in(st, D);
    rb_err_t err = {{0}};
    ASSERT_EQ(store_job_set_state(st, id, STORE_RUNNING, NULL, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "done -> running") && strstr(err.msg, "resume"));
    /* Resume: from every finished state, never from an active one. */
    for (int a = 0; a < NS; a++) {
        id = job_in(st, a);
        int fin = a == D || a == S || a == F || a == C;
        int rc = store_job_resume(st, id, NULL, &err);
        ASSERT_EQ(rc, fin ? 0 : RB_EINVAL);
        ASSERT_EQ(state_of(st, id), fin ? Q : a);
        if (!fin)
            ASSERT(strstr(err.msg, names[a]));
    }
    /* Unknown job, bad state. */
    ASSERT_EQ(store_job_set_state(st, 99999, STORE_PREPARING, NULL, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "no job 99999"));
    ASSERT_EQ(store_job_set_state(st, id, (store_state_t)42, NULL, &err), RB_EINVAL);
    store_close(st);
}

TEST(store_job_fields_and_timestamps)
{
    store_t *st = open_ok(fx_tmp_path("f.db"));
    double t0 = (double)time(NULL) - 1;
    int64_t id = submit(st, "room.obj", "{\"iterations\": 5}");
    store_job_t j;
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    ASSERT_EQ(j.id, id);
    ASSERT_EQ(j.state, STORE_QUEUED);
    ASSERT(!strcmp(j.scene_name, "room.obj") && !strcmp(j.params, "{\"iterations\": 5}"));
    ASSERT(j.job_hash == NULL && j.error == NULL);
    ASSERT_EQ(j.npatches, -1);
    ASSERT(j.submitted >= t0 && j.submitted <= t0 + 60);
    ASSERT(j.started == 0 && j.finished == 0);
    store_job_clear(&j);
    set_state(st, id, STORE_PREPARING);
    set_state(st, id, STORE_FAILED);
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    ASSERT(j.started >= t0 && j.finished >= j.started);
    ASSERT(j.error && !strcmp(j.error, "boom"));
    store_job_clear(&j);
    /* Resuming clears the error and the finish time, keeps the start. */
    ASSERT_EQ(store_job_resume(st, id, "{\"iterations\": 9}", NULL), 0);
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    ASSERT(j.error == NULL && j.finished == 0 && j.started >= t0);
    ASSERT(!strcmp(j.params, "{\"iterations\": 9}"));
    ASSERT_EQ(j.resumes, 1);
    store_job_clear(&j);
    /* Bad submissions. */
    rb_err_t err;
    store_submit_t sub = {"x", 0, "a.obj", NULL, NULL};
    int64_t nid;
    ASSERT_EQ(store_job_submit(st, &sub, &nid, &err), RB_EINVAL);
    sub.job_len = 1;
    sub.scene_name = "";
    ASSERT_EQ(store_job_submit(st, &sub, &nid, &err), RB_EINVAL);
    ASSERT_EQ(store_job_get(st, 12345, &j, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "no job 12345"));
    store_close(st);
}

/* ---- persistence and order -------------------------------------------------------------- */

TEST(store_persistence_across_reopen)
{
    const char *path = fx_tmp_path("p.db");
    store_t *st = open_ok(path);
    enum { N = 3, BIG = 3 << 20 };
    int64_t ids[N];
    unsigned char *scene[N];
    size_t len[N];
    for (int i = 0; i < N; i++) {
        len[i] = i == 1 ? BIG : 100 + (size_t)i;
        scene[i] = malloc(len[i]);
        for (size_t k = 0; k < len[i]; k++)
            scene[i][k] = (unsigned char)rnd();
        char name[32], hash[32], params[32];
        snprintf(name, sizeof name, "scene%d.obj", i);
        snprintf(hash, sizeof hash, "%016llx", (unsigned long long)rnd());
        snprintf(params, sizeof params, "{\"n\": %d}", i);
        store_submit_t sub = {scene[i], len[i], name, hash, params};
        ASSERT_EQ(store_job_submit(st, &sub, &ids[i], NULL), 0);
    }
    set_state(st, ids[0], STORE_PREPARING);
    set_state(st, ids[0], STORE_RUNNING);
    store_progress_t p = {7, 0.25, 123456789012ull, 3.5};
    ASSERT_EQ(store_job_progress(st, ids[0], &p, NULL), 0);
    ASSERT_EQ(store_event_add(st, ids[0], "note", "hello", NULL), 0);
    ASSERT_EQ(store_result_put(st, ids[0], "patches.csv", "a,b\n1,2\n", 8, NULL), 0);
    store_close(st);

    /* Independently: the scene bytes are in the file. */
    sqlite3 *db = raw_open(path);
    sqlite3_stmt *s = NULL;
    ASSERT(sqlite3_prepare_v2(db, "SELECT data FROM job_inputs WHERE job = ?", -1, &s, NULL) == SQLITE_OK);
    sqlite3_bind_int64(s, 1, ids[1]);
    ASSERT(sqlite3_step(s) == SQLITE_ROW);
    ASSERT_EQ(sqlite3_column_bytes(s, 0), (long long)len[1]);
    ASSERT(!memcmp(sqlite3_column_blob(s, 0), scene[1], len[1]));
    sqlite3_finalize(s);
    ASSERT(raw_text_is(db, "PRAGMA journal_mode", "wal"));
    sqlite3_close(db);

    st = open_ok(path);
    int64_t *list = NULL;
    int n = 0;
    ASSERT_EQ(store_job_list(st, &list, &n, NULL), 0);
    ASSERT_EQ(n, N);
    for (int i = 0; i < N; i++) {
        ASSERT_EQ(list[i], ids[i]);
        void *data = NULL;
        size_t dl = 0;
        ASSERT_EQ(store_job_input(st, ids[i], &data, &dl, NULL), 0);
        ASSERT_EQ(dl, len[i]);
        ASSERT(!memcmp(data, scene[i], dl));
        free(data);
        store_job_t j;
        ASSERT_EQ(store_job_get(st, ids[i], &j, NULL), 0);
        ASSERT_EQ(j.job_size, (long long)len[i]);
        ASSERT(j.job_hash && strlen(j.job_hash) == 16);
        char params[32];
        snprintf(params, sizeof params, "{\"n\": %d}", i);
        ASSERT(!strcmp(j.params, params));
        if (i == 0) {
            ASSERT_EQ(j.state, STORE_RUNNING);
            ASSERT_EQ(j.progress.iteration, 7);
            ASSERT(j.progress.residual == 0.25 && j.progress.elapsed_s == 3.5);
            ASSERT(j.progress.rays == 123456789012ull);
        } else {
            ASSERT_EQ(j.state, STORE_QUEUED);
        }
        store_job_clear(&j);
        free(scene[i]);
    }
    free(list);
    store_event_t *ev;
    ASSERT_EQ(store_event_list(st, ids[0], 0, 0, &ev, &n, NULL), 0);
    /* submitted, queued -> preparing, preparing -> running, note */
    ASSERT_EQ(n, 4);
    ASSERT(!strcmp(ev[0].kind, "submitted") && !strcmp(ev[3].kind, "note") && !strcmp(ev[3].msg, "hello"));
    for (int i = 1; i < n; i++)
        ASSERT(ev[i].seq > ev[i - 1].seq && ev[i].t >= ev[i - 1].t);
    int64_t after = ev[1].seq;
    store_events_free(ev, n);
    ASSERT_EQ(store_event_list(st, ids[0], after, 1, &ev, &n, NULL), 0);
    ASSERT_EQ(n, 1);
    ASSERT(strstr(ev[0].msg, "preparing -> running"));
    store_events_free(ev, n);
    void *data;
    size_t dl;
    ASSERT_EQ(store_result_get(st, ids[0], "patches.csv", &data, &dl, NULL), 0);
    ASSERT(dl == 8 && !memcmp(data, "a,b\n1,2\n", 8));
    free(data);
    ASSERT_EQ(store_integrity_check(st, NULL), 0);
    store_close(st);
}

TEST(store_submission_order)
{
    store_t *st = open_ok(fx_tmp_path("o.db"));
    int64_t id[5];
    for (int i = 0; i < 5; i++)
        id[i] = submit(st, "o.obj", NULL);
    for (int i = 1; i < 5; i++)
        ASSERT(id[i] > id[i - 1]);
    int64_t next = 0;
    /* Jobs run one after another in submission order. */
    for (int i = 0; i < 3; i++) {
        ASSERT_EQ(store_job_next(st, &next, NULL), 0);
        ASSERT_EQ(next, id[i]);
        set_state(st, next, STORE_PREPARING);
        set_state(st, next, STORE_RUNNING);
        set_state(st, next, STORE_DONE);
    }
    /* A resumed job goes to the back of the queue. */
    ASSERT_EQ(store_job_resume(st, id[0], NULL, NULL), 0);
    int want[] = {3, 4, 0};
    for (int k = 0; k < 3; k++) {
        ASSERT_EQ(store_job_next(st, &next, NULL), 0);
        ASSERT_EQ(next, id[want[k]]);
        set_state(st, next, STORE_CANCELLED);
    }
    rb_err_t err;
    ASSERT_EQ(store_job_next(st, &next, &err), RB_EEMPTY);
    /* The list stays in submission order whatever the states. */
    int64_t *list;
    int n;
    ASSERT_EQ(store_job_list(st, &list, &n, NULL), 0);
    ASSERT_EQ(n, 5);
    for (int i = 0; i < 5; i++)
        ASSERT_EQ(list[i], id[i]);
    free(list);
    store_close(st);
}

/* ---- checkpoints ----------------------------------------------------------------------------- */

static int64_t running_job(store_t *st)
{
    int64_t id = submit(st, "ck.obj", NULL);
    set_state(st, id, STORE_PREPARING);
    set_state(st, id, STORE_RUNNING);
    return id;
}

TEST(store_checkpoint_latest_wins)
{
    const char *path = fx_tmp_path("c.db");
    store_t *st = open_ok(path);
    int64_t id = running_job(st), other = running_job(st);
    rb_err_t err;
    rad_state_t *got = blank_state(500, 3);
    ASSERT_EQ(store_checkpoint_load_state(st, id, got, &err), RB_EEMPTY);
    rad_state_t *s[3];
    for (int k = 0; k < 3; k++) {
        s[k] = gen_state(500, 3, 100 + (uint64_t)k, 0);
        s[k]->iteration = 10 * (k + 1);
        ASSERT_EQ(store_checkpoint_put_state(st, id, s[k], 1.5 * k, &err), 0);
    }
    rad_state_t *o = gen_state(500, 3, 7, 0);
    ASSERT_EQ(store_checkpoint_put_state(st, other, o, 0, NULL), 0);
    ASSERT_EQ(store_checkpoint_load_state(st, id, got, NULL), 0);
    ASSERT(fx_same_state(got, s[2]));
    ASSERT_EQ(store_checkpoint_load_state(st, other, got, NULL), 0);
    ASSERT(fx_same_state(got, o));
    /* The raw blob is the packed state, and the progress came with it. */
    void *blob;
    size_t len, plen;
    store_progress_t p;
    ASSERT_EQ(store_checkpoint_get(st, id, &p, &blob, &len, NULL), 0);
    void *packed = store_pack_state(s[2], &plen);
    ASSERT(len == plen && !memcmp(blob, packed, len));
    free(blob);
    free(packed);
    ASSERT_EQ(p.iteration, 30);
    ASSERT(p.residual == rad_residual(s[2]) && p.rays == s[2]->rays && p.elapsed_s == 3.0);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    ASSERT(j.progress.iteration == 30 && j.progress.rays == p.rays && j.progress.residual == p.residual &&
           j.progress.elapsed_s == p.elapsed_s);
    ASSERT_EQ(j.npatches, 500);
    ASSERT_EQ(j.nlights, 3);
    store_job_clear(&j);

    /* One row per job, whatever the number of puts. */
    sqlite3 *db = raw_open(path);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM checkpoints"), 2);
    /* A reader that started before a put sees the old checkpoint and the
     * old progress together; after, both new (never a mix). */
    raw_exec(db, "BEGIN");
    int64_t it_before = raw_int(db, "SELECT iteration FROM checkpoints WHERE job = 1");
    rad_state_t *s4 = gen_state(500, 3, 104, 0);
    s4->iteration = 40;
    ASSERT_EQ(store_checkpoint_put_state(st, id, s4, 9, NULL), 0);
    ASSERT_EQ(raw_int(db, "SELECT iteration FROM checkpoints WHERE job = 1"), it_before);
    ASSERT_EQ(raw_int(db, "SELECT iteration FROM jobs WHERE id = 1"), it_before);
    raw_exec(db, "COMMIT");
    ASSERT_EQ(raw_int(db, "SELECT iteration FROM checkpoints WHERE job = 1"), 40);
    ASSERT_EQ(raw_int(db, "SELECT iteration FROM jobs WHERE id = 1"), 40);

    /* Failed puts leave the last one: other counts, a job not running, a
     * raw blob with a mismatched progress that is bad. */
    rad_state_t *wrong = gen_state(499, 3, 5, 0);
    ASSERT_EQ(store_checkpoint_put_state(st, id, wrong, 0, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "499"));
    set_state(st, other, STORE_STOPPED);
    ASSERT_EQ(store_checkpoint_put_state(st, other, s4, 0, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "stopped"));
    store_progress_t bad = {-1, 0, 0, 0};
    ASSERT_EQ(store_checkpoint_put(st, id, &bad, "x", 1, &err), RB_EINVAL);
    ASSERT_EQ(store_checkpoint_load_state(st, id, got, NULL), 0);
    ASSERT(fx_same_state(got, s4));
    ASSERT_EQ(store_checkpoint_load_state(st, other, got, NULL), 0);
    ASSERT(fx_same_state(got, o));
    /* Loading into a state of other counts is refused, state untouched. */
    rad_state_t *small = blank_state(10, 3);
    ASSERT_EQ(store_checkpoint_load_state(st, id, small, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "500") && small->iteration == 0);
    /* A raw checkpoint blob (any bytes) with its progress. */
    store_progress_t rp = {41, 0.5, 77, 10};
    ASSERT_EQ(store_checkpoint_put(st, id, &rp, "opaque", 6, NULL), 0);
    ASSERT_EQ(store_checkpoint_get(st, id, &p, &blob, &len, NULL), 0);
    ASSERT(len == 6 && !memcmp(blob, "opaque", 6) && p.iteration == 41 && p.rays == 77);
    free(blob);
    ASSERT_EQ(store_checkpoint_load_state(st, id, got, &err), RB_EPARSE);
    ASSERT(fx_same_state(got, o)); /* unchanged */
    sqlite3_close(db);
    for (int k = 0; k < 3; k++)
        rad_state_free(s[k]);
    rad_state_free(s4);
    rad_state_free(o);
    rad_state_free(wrong);
    rad_state_free(small);
    rad_state_free(got);
    store_close(st);
}

/* The coordinator's checkpoint writer: a second store_t on the same
 * database, used from another thread while the first goes on. */
typedef struct ck_writer {
    store_t *st;
    int64_t id;
    const rad_state_t *s;
    volatile int started;
    int rc;
} ck_writer_t;

static void *ck_writer_main(void *p)
{
    ck_writer_t *w = p;
    __atomic_store_n(&w->started, 1, __ATOMIC_SEQ_CST);
    w->rc = store_checkpoint_put_state(w->st, w->id, w->s, 2.5, NULL);
    return NULL;
}

/* While the writer's connection holds a slow checkpoint transaction
 * (store_opts_t.test_checkpoint_delay_ms), the other connection reads
 * without waiting and sees the last commit (no checkpoint yet, the old
 * progress), and its write waits for the writer's commit and then goes
 * through (no interleaving, nothing busy within the timeout); afterwards
 * both see the checkpoint and its progress, bit for bit. */
TEST(store_checkpoint_from_a_second_connection)
{
    const int delay_ms = 500;
    const char *path = fx_tmp_path("w.db");
    store_t *st = open_ok(path);
    int64_t id = running_job(st);
    store_opts_t o = store_opts_default();
    o.test_checkpoint_delay_ms = delay_ms;
    rb_err_t err = {{0}};
    store_t *wr = store_open_opts(path, &o, &err);
    ASSERT(wr);
    rad_state_t *s = gen_state(2000, 2, 11, 0);
    s->iteration = 12;
    ck_writer_t w = {.st = wr, .id = id, .s = s};
    double t0 = now_s();
    pthread_t th;
    ASSERT(pthread_create(&th, NULL, ck_writer_main, &w) == 0);
    while (!__atomic_load_n(&w.started, __ATOMIC_SEQ_CST))
        usleep(1000);
    usleep(100000); /* into its transaction's delay */
    store_job_t j;
    double t1 = now_s();
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    ASSERT(now_s() - t1 < 0.25 * delay_ms / 1000.0);
    ASSERT_EQ(j.progress.iteration, 0);
    store_job_clear(&j);
    rad_state_t *got = blank_state(2000, 2);
    ASSERT_EQ(store_checkpoint_load_state(st, id, got, NULL), RB_EEMPTY);
    ASSERT_EQ(store_event_add(st, id, "note", "written while a checkpoint commits", &err), 0);
    double waited = now_s() - t0;
    ASSERT(pthread_join(th, NULL) == 0);
    ASSERT_EQ(w.rc, 0);
    ASSERT(waited >= 0.8 * delay_ms / 1000.0); /* it waited for the writer's commit */
    ASSERT_EQ(store_checkpoint_load_state(st, id, got, NULL), 0);
    ASSERT(fx_same_state(got, s));
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    ASSERT(j.progress.iteration == 12 && j.progress.elapsed_s == 2.5 && j.progress.residual == rad_residual(s));
    store_job_clear(&j);
    store_event_t *ev;
    int nev;
    ASSERT_EQ(store_event_list(st, id, 0, 0, &ev, &nev, NULL), 0);
    ASSERT(nev >= 1 && !strcmp(ev[nev - 1].kind, "note"));
    store_events_free(ev, nev);
    ASSERT_EQ(store_integrity_check(st, NULL), 0);
    rad_state_free(s);
    rad_state_free(got);
    store_close(wr);
    store_close(st);
}

/* ---- the checkpoint format ---------------------------------------------------------------------- */

static uint32_t le32(const unsigned char *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}

static uint64_t le64(const unsigned char *p)
{
    return (uint64_t)le32(p) | (uint64_t)le32(p + 4) << 32;
}

TEST(store_pack_roundtrip)
{
    static const int sizes[][2] = {{0, 0}, {1, 0}, {0, 1}, {3, 2}, {17, 5}, {1000, 40}, {20000, 1}};
    for (int t = 0; t < (int)RB_COUNTOF(sizes); t++)
        for (int rep = 0; rep < 3; rep++) {
            int np = sizes[t][0], nl = sizes[t][1];
            rad_state_t *a = gen_state(np, nl, (uint64_t)(t * 10 + rep), 1);
            size_t len = 0;
            unsigned char *b = store_pack_state(a, &len);
            ASSERT_EQ(len, 160 + 48 * (size_t)np + (size_t)nl + 4);
            ASSERT_EQ(len, store_pack_size(np, nl));
            /* The layout, read by hand. */
            ASSERT(!memcmp(b, "RBCK", 4));
            ASSERT_EQ(le32(b + 4), STORE_PACK_VERSION);
            ASSERT_EQ(le32(b + 8), np);
            ASSERT_EQ(le32(b + 12), nl);
            ASSERT_EQ(le32(b + 16), a->iteration);
            ASSERT(le64(b + 24) == a->rays);
            ASSERT(le64(b + 32) == len);
            uint64_t bits;
            memcpy(&bits, &a->escaped.z, 8);
            ASSERT(le64(b + 152) == bits);
            if (np) {
                memcpy(&bits, &a->radiance[0].x, 8);
                ASSERT(le64(b + 160) == bits);
                memcpy(&bits, &a->unshot[np - 1].z, 8);
                ASSERT(le64(b + 160 + 48 * (size_t)np - 8) == bits);
            }
            if (nl)
                ASSERT_EQ(b[160 + 48 * (size_t)np + (size_t)nl - 1], a->light_shot[nl - 1]);
            ASSERT_EQ(le32(b + len - 4), rb_crc32(0, b, len - 4));
            rad_state_t *c = blank_state(np, nl);
            rb_err_t err;
            int rc = store_unpack_state(b, len, c, &err);
            if (rc)
                fprintf(stderr, "unpack: %s\n", err.msg);
            ASSERT_EQ(rc, 0);
            ASSERT(fx_same_state(a, c));
            free(b);
            rad_state_free(a);
            rad_state_free(c);
        }
}

/* Rewrite the trailing CRC so that only the content check can object. */
static void fix_crc(unsigned char *b, size_t len)
{
    uint32_t c = rb_crc32(0, b, len - 4);
    for (int i = 0; i < 4; i++)
        b[len - 4 + (size_t)i] = (unsigned char)(c >> (8 * i));
}

/* A state that overshot (negative unshot, rad.h) packs as version 2: version
 * 1's header, then the flag, a zero word and unshot_abs (what rad_residual
 * reads), so that it resumes with the residual it had; a state that never
 * overshot keeps version 1's bytes. */
TEST(store_pack_overshot_version_2)
{
    rad_state_t *a = gen_state(5, 2, 77, 0);
    a->unshot[1].y = -0.25;
    a->overshot = 1;
    a->unshot_abs = 3.0625;
    size_t len = 0;
    unsigned char *b = store_pack_state(a, &len);
    ASSERT_EQ(len, 176 + 48 * 5 + 2 + 4);
    ASSERT_EQ(len, store_pack_state_size(a));
    ASSERT_EQ(le32(b + 4), STORE_PACK_VERSION_OVERSHOT);
    ASSERT_EQ(le32(b + 20), 176);
    ASSERT(le64(b + 32) == len);
    ASSERT_EQ(le32(b + 160), 1);
    ASSERT_EQ(le32(b + 164), 0);
    uint64_t bits;
    memcpy(&bits, &a->unshot_abs, 8);
    ASSERT(le64(b + 168) == bits);
    memcpy(&bits, &a->radiance[0].x, 8);
    ASSERT(le64(b + 176) == bits);
    rad_state_t *c = blank_state(5, 2);
    rb_err_t err;
    ASSERT_EQ(store_unpack_state(b, len, c, &err), 0);
    ASSERT(fx_same_state(a, c));
    ASSERT(c->overshot == 1 && c->unshot[1].y == -0.25);
    /* the flag must say so, the word be zero, unshot_abs finite and >= 0 */
    static const size_t at[] = {160, 164, 168};
    for (int k = 0; k < 3; k++) {
        unsigned char *bad = malloc(len);
        memcpy(bad, b, len);
        if (k < 2)
            bad[at[k]] = 2;
        else {
            double neg = -1;
            memcpy(bad + at[k], &neg, 8);
        }
        fix_crc(bad, len);
        rad_state_t *d = blank_state(5, 2);
        ASSERT_EQ(store_unpack_state(bad, len, d, &err), RB_EPARSE);
        ASSERT(strstr(err.msg, "overshot"));
        ASSERT(d->overshot == 0 && d->iteration == 0); /* unchanged */
        rad_state_free(d);
        free(bad);
    }
    /* one byte short of version 2's size, header intact: refused */
    ASSERT_EQ(store_unpack_state(b, len - 1, c, &err), RB_EPARSE);
    free(b);
    /* the same state before it overshot: version 1, 16 bytes less */
    a->overshot = 0;
    a->unshot_abs = 0;
    b = store_pack_state(a, &len);
    ASSERT_EQ(len, store_pack_size(5, 2));
    ASSERT_EQ(le32(b + 4), STORE_PACK_VERSION);
    ASSERT_EQ(store_unpack_state(b, len, c, &err), 0);
    ASSERT(fx_same_state(a, c));
    free(b);
    rad_state_free(a);
    rad_state_free(c);
}

TEST(store_pack_rejects_corruption)
{
    rad_state_t *a = gen_state(3, 2, 42, 0);
    size_t len;
    unsigned char *good = store_pack_state(a, &len);
    unsigned char *b = malloc(len + 1);
    rad_state_t *c = gen_state(3, 2, 43, 0), *ref = gen_state(3, 2, 43, 0);
    rb_err_t err;
    /* Every single-byte corruption (three patterns per byte) is detected,
     * and the target state is left as it was. */
    static const unsigned char flips[] = {0x01, 0x80, 0xff};
    int detected = 0;
    for (size_t i = 0; i < len; i++)
        for (int f = 0; f < 3; f++) {
            memcpy(b, good, len);
            b[i] ^= flips[f];
            ASSERT_EQ(store_unpack_state(b, len, c, &err), RB_EPARSE);
            ASSERT(fx_same_state(c, ref));
            detected++;
        }
    ASSERT_EQ(detected, 3 * (int)len);
    /* Every truncation, and one byte too many. */
    for (size_t n = 0; n < len; n++)
        ASSERT_EQ(store_unpack_state(good, n, c, &err), RB_EPARSE);
    memcpy(b, good, len);
    b[len] = 0;
    ASSERT_EQ(store_unpack_state(b, len + 1, c, &err), RB_EPARSE);
    ASSERT_EQ(store_unpack_state(NULL, 0, c, &err), RB_EPARSE);
    ASSERT(fx_same_state(c, ref));
    /* Well-formed but wrong: counts of another job, a NaN, an infinity, a
     * light flag of 2, a future version (3), a negative iteration (all with a
     * valid checksum). */
    rad_state_t *other = blank_state(4, 2);
    ASSERT_EQ(store_unpack_state(good, len, other, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "3 patches"));
    rad_state_free(other);
    other = blank_state(3, 1);
    ASSERT_EQ(store_unpack_state(good, len, other, &err), RB_EPARSE);
    rad_state_free(other);
    struct {
        size_t off;
        uint64_t bits;
        int width;
        const char *what;
    } bad[] = {
        {160 + 8, 0x7ff8000000000000ull, 8, "non-finite"},   /* radiance[0].y = NaN */
        {40, 0x7ff0000000000000ull, 8, "non-finite"},        /* emitted.x = inf */
        {160 + 48 * 3 - 8, 0xfff0000000000000ull, 8, "non-finite"}, /* unshot[2].z = -inf */
        {160 + 48 * 3 + 1, 2, 1, "light flag"},
        {4, 3, 4, "version"},
        {16, 0x80000000u, 4, "iteration"},
        {20, 161, 4, "header"},
    };
    for (int k = 0; k < (int)RB_COUNTOF(bad); k++) {
        memcpy(b, good, len);
        for (int i = 0; i < bad[k].width; i++)
            b[bad[k].off + (size_t)i] = (unsigned char)(bad[k].bits >> (8 * i));
        fix_crc(b, len);
        ASSERT_EQ(store_unpack_state(b, len, c, &err), RB_EPARSE);
        if (!strstr(err.msg, bad[k].what))
            fprintf(stderr, "case %d: %s\n", k, err.msg);
        ASSERT(strstr(err.msg, bad[k].what));
        ASSERT(fx_same_state(c, ref));
    }
    /* The untouched blob still unpacks. */
    ASSERT_EQ(store_unpack_state(good, len, c, NULL), 0);
    ASSERT(fx_same_state(c, a));
    free(good);
    free(b);
    rad_state_free(a);
    rad_state_free(c);
    rad_state_free(ref);
}

/* ---- migrations ----------------------------------------------------------------------------------- */

/* The first schema (user_version 1) as it was written, kept here verbatim
 * so that the migration is tested against the real old layout. */
static const char *const schema_v1 =
    "PRAGMA application_id = 1380076371;"
    "CREATE TABLE jobs (id INTEGER PRIMARY KEY AUTOINCREMENT,"
    "  state TEXT NOT NULL CHECK (state IN ('queued','preparing','running','done','stopped','failed','cancelled')),"
    "  scene_name TEXT NOT NULL, scene_hash TEXT, scene_size INTEGER NOT NULL, params TEXT NOT NULL, error TEXT,"
    "  npatches INTEGER, nlights INTEGER, iteration INTEGER NOT NULL DEFAULT 0,"
    "  residual REAL NOT NULL DEFAULT 0, rays INTEGER NOT NULL DEFAULT 0, elapsed REAL NOT NULL DEFAULT 0,"
    "  submitted REAL NOT NULL, started REAL, finished REAL, updated REAL NOT NULL);"
    "CREATE INDEX jobs_state ON jobs(state);"
    "CREATE TABLE job_scenes (job INTEGER PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE, data BLOB NOT NULL);"
    "CREATE TABLE events (seq INTEGER PRIMARY KEY AUTOINCREMENT,"
    "  job INTEGER NOT NULL REFERENCES jobs(id) ON DELETE CASCADE, t REAL NOT NULL, kind TEXT NOT NULL,"
    "  msg TEXT NOT NULL);"
    "CREATE INDEX events_job ON events(job, seq);"
    "CREATE TABLE checkpoints (job INTEGER PRIMARY KEY REFERENCES jobs(id) ON DELETE CASCADE,"
    "  iteration INTEGER NOT NULL, residual REAL NOT NULL, rays INTEGER NOT NULL, elapsed REAL NOT NULL,"
    "  size INTEGER NOT NULL, created REAL NOT NULL, data BLOB NOT NULL);"
    "CREATE TABLE results (id INTEGER PRIMARY KEY, job INTEGER NOT NULL REFERENCES jobs(id) ON DELETE CASCADE,"
    "  name TEXT NOT NULL, size INTEGER NOT NULL, created REAL NOT NULL, data BLOB NOT NULL, UNIQUE (job, name));"
    "CREATE TABLE prepared (id INTEGER PRIMARY KEY, scene_hash TEXT NOT NULL, params_hash TEXT NOT NULL,"
    "  size INTEGER NOT NULL, created REAL NOT NULL, UNIQUE (scene_hash, params_hash));"
    "CREATE TABLE prepared_data (id INTEGER PRIMARY KEY REFERENCES prepared(id) ON DELETE CASCADE,"
    "  data BLOB NOT NULL);"
    "PRAGMA user_version = 1;";

TEST(store_migrate_from_empty)
{
    /* No file, and a zero-byte file: both become a current store. */
    const char *a = fx_tmp_path("new.db"), *b = fx_tmp_path("zero.db");
    int fd = open(b, O_CREAT | O_WRONLY | O_TRUNC, 0644);
    ASSERT(fd >= 0);
    close(fd);
    const char *paths[] = {a, b};
    for (int i = 0; i < 2; i++) {
        store_t *st = open_ok(paths[i]);
        ASSERT_EQ(store_schema_version(st), STORE_SCHEMA_VERSION);
        submit(st, "x.obj", NULL);
        store_close(st);
        sqlite3 *db = raw_open(paths[i]);
        ASSERT_EQ(raw_int(db, "PRAGMA user_version"), STORE_SCHEMA_VERSION);
        ASSERT_EQ(raw_int(db, "PRAGMA application_id"), 0x52424b53);
        ASSERT_EQ(raw_int(db, "SELECT count(*) FROM pragma_table_info('jobs') WHERE name = 'queue_seq'"), 1);
        ASSERT_EQ(raw_int(db, "SELECT count(*) FROM sqlite_schema WHERE name = 'pvs_cache_lru'"), 1);
        sqlite3_close(db);
        /* Opening again changes nothing. */
        st = open_ok(paths[i]);
        ASSERT_EQ(store_schema_version(st), STORE_SCHEMA_VERSION);
        store_close(st);
    }
}

TEST(store_migrate_from_v1)
{
    const char *path = fx_tmp_path("v1.db");
    sqlite3 *db = raw_open(path);
    raw_exec(db, schema_v1);
    /* Three jobs as v1 stored them: one queued, one running with a
     * checkpoint, one queued; and two cache entries. */
    raw_exec(db, "INSERT INTO jobs (state, scene_name, scene_size, params, submitted, updated)"
                 " VALUES ('queued', 'a.obj', 3, '{}', 1, 1), ('running', 'b.obj', 3, '{}', 2, 2),"
                 "        ('queued', 'c.obj', 3, '{}', 3, 3);"
                 "INSERT INTO job_scenes VALUES (1, x'616263'), (2, x'646566'), (3, x'676869');"
                 "UPDATE jobs SET iteration = 12 WHERE id = 2;"
                 "INSERT INTO checkpoints VALUES (2, 10, 0.5, 99, 1.0, 2, 2, x'0102');"
                 "INSERT INTO prepared (scene_hash, params_hash, size, created) VALUES ('s1', 'p', 2, 1), ('s2', 'p', 2, 1);"
                 "INSERT INTO prepared_data VALUES (1, x'1111'), (2, x'2222');");
    sqlite3_close(db);

    store_t *st = open_ok(path);
    ASSERT_EQ(store_schema_version(st), STORE_SCHEMA_VERSION);
    /* The old rows are all there, in order, with the new columns filled. */
    int64_t *ids;
    int n;
    ASSERT_EQ(store_job_list(st, &ids, &n, NULL), 0);
    ASSERT_EQ(n, 3);
    free(ids);
    void *data;
    size_t len;
    ASSERT_EQ(store_job_input(st, 2, &data, &len, NULL), 0);
    ASSERT(len == 3 && !memcmp(data, "def", 3));
    free(data);
    int64_t next;
    ASSERT_EQ(store_job_next(st, &next, NULL), 0);
    ASSERT_EQ(next, 1);
    /* The running job is recovered to its checkpoint and keeps its place
     * ahead of the later-submitted job 3. */
    ASSERT_EQ(store_recover(st, &ids, &n, NULL), 0);
    ASSERT(n == 1 && ids[0] == 2);
    free(ids);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, 2, &j, NULL), 0);
    ASSERT(j.state == STORE_QUEUED && j.progress.iteration == 10 && j.progress.rays == 99);
    store_job_clear(&j);
    set_state(st, 1, STORE_CANCELLED);
    ASSERT_EQ(store_job_next(st, &next, NULL), 0);
    ASSERT_EQ(next, 2);
    /* The cache entries migrated with an LRU order. */
    ASSERT_EQ(store_pvs_get(st, "s2", "p", &data, &len, NULL), 0);
    ASSERT(len == 2 && !memcmp(data, "\x22\x22", 2));
    free(data);
    int cnt;
    int64_t bytes;
    ASSERT_EQ(store_pvs_stats(st, &cnt, &bytes, NULL), 0);
    ASSERT(cnt == 2 && bytes == 4);
    ASSERT_EQ(store_integrity_check(st, NULL), 0);
    store_close(st);
    db = raw_open(path);
    ASSERT_EQ(raw_int(db, "SELECT group_concat(queue_seq) = '1,2,3' FROM (SELECT queue_seq FROM jobs ORDER BY id)"), 1);
    ASSERT_EQ(raw_int(db, "SELECT last_used FROM pvs_cache WHERE job_hash = 's2'"), 3);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM pragma_foreign_key_check"), 0);
    sqlite3_close(db);
}

/* The second schema: v1 plus what v2 added, verbatim as v2 wrote it. */
static const char *const schema_v2_steps =
    "ALTER TABLE jobs ADD COLUMN queue_seq INTEGER NOT NULL DEFAULT 0;"
    "ALTER TABLE jobs ADD COLUMN resumes INTEGER NOT NULL DEFAULT 0;"
    "CREATE INDEX jobs_queue ON jobs(state, queue_seq);"
    "ALTER TABLE prepared ADD COLUMN last_used INTEGER NOT NULL DEFAULT 0;"
    "CREATE INDEX prepared_lru ON prepared(last_used);"
    "PRAGMA user_version = 2;";

TEST(store_migrate_from_v2)
{
    const char *path = fx_tmp_path("v2.db");
    sqlite3 *db = raw_open(path);
    raw_exec(db, schema_v1);
    raw_exec(db, schema_v2_steps);
    /* A job as v2 stored it: params text with the prepare-side keys (which
     * the packed job also held), the packed job in job_scenes, a cache entry. */
    raw_exec(db, "INSERT INTO jobs (state, scene_name, scene_hash, scene_size, params, submitted, updated, queue_seq)"
                 " VALUES ('done', 'a.obj', 'h1', 3,"
                 "  'ff=0\nvis_rays=4\nshooters_per_leaf=-1\nmax_iterations=0\nthreshold=0x1.0624dd2f1a9fcp-10\n"
                 "clamp=0\nno_pvs=1\nseed=1\npatch_size=0x1p-1\nluxel_size=0x0p+0\nmaterials=\nentities=0\n"
                 "allow_leak=1\ntrace=1\nexposure=0x0p+0\ncamera=\nwidth=0\nheight=0\n', 1, 1, 1);"
                 "INSERT INTO job_scenes VALUES (1, x'616263');"
                 "INSERT INTO prepared (scene_hash, params_hash, size, created, last_used)"
                 " VALUES ('h1', 'pvs-v1', 2, 1, 1);"
                 "INSERT INTO prepared_data VALUES (1, x'1111');");
    sqlite3_close(db);

    store_t *st = open_ok(path);
    ASSERT_EQ(store_schema_version(st), STORE_SCHEMA_VERSION);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, 1, &j, NULL), 0);
    ASSERT(j.job_hash && !strcmp(j.job_hash, "h1"));
    ASSERT_EQ(j.job_size, 3);
    /* 2 -> 3: the prepare-side keys are gone from the text, the rest is
     * intact, in order, byte for byte; 3 -> 4: the lighting keys follow,
     * pinning a job of before to the patch lighting it was baked with;
     * 4 -> 5: a compiled level's output keys, at their defaults; 5 -> 6:
     * the lightmap key, radiance (what it wrote); 7 -> 8: the preparation
     * budget, the coordinator's; 8 -> 9: vis_adapt off, as it was solved. */
    ASSERT(!strcmp(j.params, "ff=0\nvis_rays=4\nshooters_per_leaf=-1\nmax_iterations=0\n"
                             "threshold=0x1.0624dd2f1a9fcp-10\nclamp=0\nseed=1\nexposure=0x0p+0\ncamera=\n"
                             "width=0\nheight=0\nlighting=1\nextra=0\ngather=0\nno_gather=0\n"
                             "minlight=0x0p+0\nbspx=0\nno_lit=0\nlightmap=0\n"
                             "prepare_timeout=0x0p+0\nprepare_memory=0\nvis_adapt=0x0p+0\novershoot=0\n"));
    wire_params_t wp;
    ASSERT_EQ(params_parse(j.params, &wp, NULL), 0);
    ASSERT_EQ(wp.lighting, 1);
    ASSERT_EQ(wp.lightmap, 0);
    ASSERT(wp.minlight == 0 && wp.bspx == 0 && wp.no_lit == 0);
    store_job_clear(&j);
    void *data;
    size_t len;
    ASSERT_EQ(store_job_input(st, 1, &data, &len, NULL), 0);
    ASSERT(len == 3 && !memcmp(data, "abc", 3));
    free(data);
    ASSERT_EQ(store_pvs_get(st, "h1", "pvs-v1", &data, &len, NULL), 0);
    ASSERT(len == 2 && !memcmp(data, "\x11\x11", 2));
    free(data);
    ASSERT_EQ(store_integrity_check(st, NULL), 0);
    store_close(st);
    db = raw_open(path);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM sqlite_schema WHERE name IN ('job_scenes', 'prepared',"
                          " 'prepared_data', 'prepared_lru')"), 0);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM sqlite_schema WHERE name IN ('job_inputs', 'pvs_cache',"
                          " 'pvs_cache_data', 'pvs_cache_lru')"), 4);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM pragma_foreign_key_check"), 0);
    /* the foreign keys follow the renamed tables */
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM pragma_foreign_key_list('pvs_cache_data') WHERE \"table\" = 'pvs_cache'"), 1);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM pragma_foreign_key_list('job_inputs') WHERE \"table\" = 'jobs'"), 1);
    sqlite3_close(db);
}

/* A job as schema v4 stored it (a v4 store is v5 less the params keys
 * minlight, bspx, no_lit: made here from a current one, those keys
 * removed and user_version set back): migrated, its text gains the keys
 * at their defaults, loads with the packed job (version 1: no level
 * options), and becomes what it was lit with before they existed. */
TEST(store_migrate_from_v4)
{
    const char *path = fx_tmp_path("v4.db");
    store_t *st = open_ok(path);
    static const char v4_text[] = "ff=0\nvis_rays=4\nshooters_per_leaf=-1\nmax_iterations=0\n"
                                  "threshold=0x1.0624dd2f1a9fcp-10\nclamp=0\nseed=1\nexposure=0x0p+0\ncamera=\n"
                                  "width=0\nheight=0\nlighting=0\nextra=0\ngather=0\nno_gather=0\n";
    /* the packed job of a compiled level with no level options */
    job_input_t in = {.scene = "IBSP", .scene_len = 4, .scene_name = "e1m1.bsp", .format = JOB_FORMAT_BSP,
                      .trace = TRACE_BSP};
    size_t blen;
    void *blob = job_input_pack(&in, &blen);
    store_submit_t sub = {blob, blen, "e1m1.bsp", "h", v4_text};
    int64_t id = 0;
    ASSERT_EQ(store_job_submit(st, &sub, &id, NULL), 0);
    store_close(st);
    sqlite3 *db = raw_open(path);
    /* v4's layout: without v7's columns */
    raw_exec(db, "ALTER TABLE jobs DROP COLUMN stalls; ALTER TABLE jobs DROP COLUMN stall_ckpt;"
                 "DROP TABLE light_parts; PRAGMA user_version = 4;");
    sqlite3_close(db);

    st = open_ok(path);
    ASSERT_EQ(store_schema_version(st), STORE_SCHEMA_VERSION);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    char want[1024];
    snprintf(want, sizeof want,
             "%sminlight=0x0p+0\nbspx=0\nno_lit=0\nlightmap=0\nprepare_timeout=0x0p+0\nprepare_memory=0\nvis_adapt=0x0p+0\novershoot=0\n",
             v4_text);
    ASSERT(!strcmp(j.params, want));
    wire_params_t p;
    rb_err_t err = {{0}};
    ASSERT_EQ(params_load(j.params, blob, blen, &p, &err), 0);
    ASSERT(p.minlight == 0 && p.bspx == 0 && p.no_lit == 0 && p.level.physical == 0 && p.level.dirt == 0);
    bake_out_opts_t o = params_out_opts(&p);
    ASSERT(o.minlight == 0 && o.bspx == 0 && o.no_lit == 0);
    store_job_clear(&j);
    store_close(st);
    /* unmigrated v4 text is a corrupt row to the parser: named, not guessed */
    ASSERT_EQ(params_parse(v4_text, &p, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "minlight missing"));
    free(blob);
}

/* A job as schema v5 stored it (v6 less the params key lightmap): its
 * text gains lightmap=0, so its lightmap files stay the radiance they
 * were; unmigrated, the text is refused naming the key. */
TEST(store_migrate_from_v5)
{
    const char *path = fx_tmp_path("v5.db");
    store_t *st = open_ok(path);
    static const char v5_text[] = "ff=0\nvis_rays=4\nshooters_per_leaf=-1\nmax_iterations=0\n"
                                  "threshold=0x1.0624dd2f1a9fcp-10\nclamp=0\nseed=1\nexposure=0x0p+0\ncamera=\n"
                                  "width=0\nheight=0\nlighting=0\nextra=0\ngather=0\nno_gather=0\n"
                                  "minlight=0x0p+0\nbspx=0\nno_lit=0\n";
    job_input_t in = {.scene = "v 0 0 0", .scene_len = 7, .scene_name = "a.obj", .format = JOB_FORMAT_OBJ,
                      .trace = TRACE_BSP};
    size_t blen;
    void *blob = job_input_pack(&in, &blen);
    store_submit_t sub = {blob, blen, "a.obj", "h", v5_text};
    int64_t id = 0;
    ASSERT_EQ(store_job_submit(st, &sub, &id, NULL), 0);
    store_close(st);
    sqlite3 *db = raw_open(path);
    raw_exec(db, "ALTER TABLE jobs DROP COLUMN stalls; ALTER TABLE jobs DROP COLUMN stall_ckpt;"
                 "DROP TABLE light_parts; PRAGMA user_version = 5;");
    sqlite3_close(db);

    st = open_ok(path);
    ASSERT_EQ(store_schema_version(st), STORE_SCHEMA_VERSION);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    char want[1024];
    snprintf(want, sizeof want, "%slightmap=0\nprepare_timeout=0x0p+0\nprepare_memory=0\nvis_adapt=0x0p+0\novershoot=0\n", v5_text);
    ASSERT(!strcmp(j.params, want));
    wire_params_t p;
    rb_err_t err = {{0}};
    ASSERT_EQ(params_load(j.params, blob, blen, &p, &err), 0);
    ASSERT_EQ(p.lightmap, 0);
    ASSERT(params_out_opts(&p).lightmap == BAKE_LIGHTMAP_RADIANCE);
    store_job_clear(&j);
    store_close(st);
    ASSERT_EQ(params_parse(v5_text, &p, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "lightmap missing"));
    free(blob);
}

TEST(store_refuses_newer_and_foreign)
{
    const char *path = fx_tmp_path("future.db");
    sqlite3 *db = raw_open(path);
    raw_exec(db, "CREATE TABLE future (x); PRAGMA user_version = 12;");
    sqlite3_close(db);
    rb_err_t err = {{0}};
    ASSERT(store_open(path, &err) == NULL);
    ASSERT(strstr(err.msg, "schema version 12") && strstr(err.msg, "newer"));
    ASSERT(store_open_readonly(path, &err) == NULL);
    ASSERT(strstr(err.msg, "newer"));
    /* Untouched: still version 12, no tables of ours. */
    db = raw_open(path);
    ASSERT_EQ(raw_int(db, "PRAGMA user_version"), 12);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM sqlite_schema"), 1);
    ASSERT(raw_text_is(db, "PRAGMA journal_mode", "delete"));
    sqlite3_close(db);
    /* A database of something else. */
    path = fx_tmp_path("other.db");
    db = raw_open(path);
    raw_exec(db, "CREATE TABLE stuff (x);");
    sqlite3_close(db);
    ASSERT(store_open(path, &err) == NULL);
    ASSERT(strstr(err.msg, "not a radbake job store"));
    path = fx_tmp_path("app.db");
    db = raw_open(path);
    raw_exec(db, "PRAGMA application_id = 7; PRAGMA user_version = 1;");
    sqlite3_close(db);
    ASSERT(store_open(path, &err) == NULL);
    ASSERT(strstr(err.msg, "not a radbake job store"));
    /* A file that is not a database at all. */
    path = fx_tmp_path("text.db");
    FILE *f = fopen(path, "w");
    ASSERT(f);
    for (int i = 0; i < 200; i++)
        fputs("this is not a database\n", f);
    fclose(f);
    ASSERT(store_open(path, &err) == NULL);
    ASSERT(strstr(err.msg, "not a database"));
}

/* ---- crash safety ---------------------------------------------------------------------------------- */

enum { CRASH_NP = 3000, CRASH_NL = 4 };

/* The state after iteration k of the fake solve (a pure function of k). */
static rad_state_t *crash_state(int k)
{
    rad_state_t *s = gen_state(CRASH_NP, CRASH_NL, 1000 + (uint64_t)k, 0);
    s->iteration = k;
    s->rays = 1000ull * (uint64_t)k;
    return s;
}

/* The child: a coordinator resuming job 1 from its checkpoint, then
 * committing as fast as it can: every third iteration progress only, the
 * others a checkpoint, an event now and then. After each checkpoint
 * commit it reports the iteration on fd (its "acknowledgement"). */
static void crash_child(const char *path, int fd)
{
    store_t *st = store_open(path, NULL);
    if (!st)
        _exit(3);
    int64_t id = 1, *ids;
    int n;
    if (store_recover(st, &ids, &n, NULL))
        _exit(4);
    free(ids);
    if (store_job_set_state(st, id, STORE_PREPARING, NULL, NULL) ||
        store_job_set_state(st, id, STORE_RUNNING, NULL, NULL))
        _exit(5);
    rad_state_t *s = blank_state(CRASH_NP, CRASH_NL);
    int k = 0;
    if (store_checkpoint_load_state(st, id, s, NULL) == 0)
        k = s->iteration;
    rad_state_free(s);
    for (;;) {
        k++;
        if (k % 3 == 0) {
            store_progress_t p = {k, 0.5, 1000ull * (uint64_t)k, k * 0.1};
            if (store_job_progress(st, id, &p, NULL))
                _exit(6);
        } else {
            s = crash_state(k);
            if (store_checkpoint_put_state(st, id, s, k * 0.1, NULL))
                _exit(7);
            rad_state_free(s);
            if (write(fd, &k, sizeof k) != sizeof k)
                _exit(8);
        }
        if (k % 5 == 0 && store_event_add(st, id, "iteration", "tick", NULL))
            _exit(9);
    }
}

TEST(store_crash_kill9)
{
    const char *path = fx_tmp_path("crash.db");
    store_t *st = open_ok(path);
    int64_t id = submit(st, "crash.obj", NULL);
    ASSERT_EQ(id, 1);
    store_close(st);
    int last_ckpt = 0, total_ckpts = 0;
    rnd_state.s = 12345;
    for (int round = 0; round < 8; round++) {
        int fds[2];
        ASSERT(pipe(fds) == 0);
        pid_t pid = fork();
        ASSERT(pid >= 0);
        if (pid == 0) {
            close(fds[0]);
            crash_child(path, fds[1]);
            _exit(0);
        }
        close(fds[1]);
        /* Wait for its first acknowledged checkpoint (however slow the
         * disk), let it commit for a random while more, then kill it
         * mid-whatever. */
        int acked = -1, v;
        fcntl(fds[0], F_SETFL, O_NONBLOCK);
        double deadline = now_s() + 10, until = 0;
        while (now_s() < (until ? until : deadline)) {
            while (read(fds[0], &v, sizeof v) == sizeof v)
                acked = v;
            if (!until && acked > last_ckpt)
                until = now_s() + 0.2 * rnd_unit();
            usleep(500);
        }
        kill(pid, SIGKILL);
        int wst;
        ASSERT(waitpid(pid, &wst, 0) == pid);
        ASSERT(WIFSIGNALED(wst) && WTERMSIG(wst) == SIGKILL);
        while (read(fds[0], &v, sizeof v) == sizeof v)
            acked = v;
        close(fds[0]);
        ASSERT(acked > last_ckpt); /* it made progress this round */

        /* The database is sound, the checkpoint complete and consistent
         * with the progress row, and nothing acknowledged was lost. */
        st = open_ok(path);
        rb_err_t err = {{0}};
        int rc = store_integrity_check(st, &err);
        if (rc)
            fprintf(stderr, "%s\n", err.msg);
        ASSERT_EQ(rc, 0);
        rad_state_t *s = blank_state(CRASH_NP, CRASH_NL);
        ASSERT_EQ(store_checkpoint_load_state(st, id, s, &err), 0);
        int k = s->iteration;
        ASSERT(k >= acked && k <= acked + 2); /* +1: committed, not yet acked */
        rad_state_t *want = crash_state(k);
        ASSERT(fx_same_state(s, want));
        store_progress_t cp;
        void *blob;
        size_t len;
        ASSERT_EQ(store_checkpoint_get(st, id, &cp, &blob, &len, NULL), 0);
        free(blob);
        ASSERT(cp.iteration == k && cp.rays == want->rays && cp.residual == rad_residual(want));
        store_job_t j;
        ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
        ASSERT_EQ(j.state, STORE_RUNNING);
        ASSERT(j.progress.iteration == k || (j.progress.iteration == k + 1 && (k + 1) % 3 == 0));
        store_job_clear(&j);
        /* Recovery puts the job back in the queue at its checkpoint. */
        int64_t *ids;
        int n;
        ASSERT_EQ(store_recover(st, &ids, &n, NULL), 0);
        ASSERT(n == 1 && ids[0] == id);
        free(ids);
        ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
        ASSERT(j.state == STORE_QUEUED && j.progress.iteration == k && j.progress.rays == want->rays);
        ASSERT_EQ(j.resumes, round + 1);
        store_job_clear(&j);
        ASSERT_EQ(store_integrity_check(st, NULL), 0);
        store_close(st);
        total_ckpts += k - last_ckpt;
        last_ckpt = k;
        rad_state_free(s);
        rad_state_free(want);
    }
    fprintf(stderr, "%d checkpoints committed over 8 kills\n", total_ckpts);
    ASSERT(total_ckpts >= 8);
    sqlite3 *db = raw_open(path);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM checkpoints"), 1);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM events WHERE kind = 'recovered'"), 8);
    sqlite3_close(db);
}

/* ---- faults: read-only, busy --------------------------------------------------------------------------- */

/* A store with one running job (checkpointed), one queued; closed. */
static void make_db(const char *path)
{
    store_t *st = open_ok(path);
    int64_t id = running_job(st);
    rad_state_t *s = gen_state(10, 1, 3, 0);
    ASSERT_EQ(store_checkpoint_put_state(st, id, s, 1, NULL), 0);
    rad_state_free(s);
    submit(st, "q.obj", NULL);
    store_close(st);
}

/* What a failed write must not have changed. */
static void check_unchanged(const char *path)
{
    store_t *st = open_ok(path);
    int64_t *ids;
    int n;
    ASSERT_EQ(store_job_list(st, &ids, &n, NULL), 0);
    ASSERT_EQ(n, 2);
    free(ids);
    ASSERT_EQ(state_of(st, 1), STORE_RUNNING);
    ASSERT_EQ(state_of(st, 2), STORE_QUEUED);
    rad_state_t *s = blank_state(10, 1), *want = gen_state(10, 1, 3, 0);
    ASSERT_EQ(store_checkpoint_load_state(st, 1, s, NULL), 0);
    ASSERT(fx_same_state(s, want));
    rad_state_free(s);
    rad_state_free(want);
    ASSERT_EQ(store_integrity_check(st, NULL), 0);
    store_close(st);
}

static void expect_eio(int rc, const rb_err_t *err, const char *word)
{
    if (rc != RB_EIO || !strstr(err->msg, word))
        fprintf(stderr, "rc %d: %s (wanted RB_EIO and '%s')\n", rc, err->msg, word);
    ASSERT_EQ(rc, RB_EIO);
    ASSERT(strstr(err->msg, word));
}

/* Every kind of write, each expected to fail with RB_EIO naming `word`. */
static void try_writes(store_t *st, const char *word)
{
    rb_err_t err = {{0}};
    store_submit_t sub = {"abc", 3, "w.obj", NULL, NULL};
    int64_t id;
    expect_eio(store_job_submit(st, &sub, &id, &err), &err, word);
    expect_eio(store_job_set_state(st, 2, STORE_PREPARING, NULL, &err), &err, word);
    expect_eio(store_job_set_state(st, 1, STORE_DONE, NULL, &err), &err, word);
    store_progress_t p = {5, 0.1, 5, 1};
    expect_eio(store_job_progress(st, 1, &p, &err), &err, word);
    rad_state_t *s = gen_state(10, 1, 9, 0);
    expect_eio(store_checkpoint_put_state(st, 1, s, 2, &err), &err, word);
    rad_state_free(s);
    expect_eio(store_event_add(st, 1, "note", "x", &err), &err, word);
    expect_eio(store_result_put(st, 1, "a.csv", "x", 1, &err), &err, word);
    expect_eio(store_pvs_put(st, "s", "p", "x", 1, &err), &err, word);
    int64_t *ids;
    int n;
    expect_eio(store_recover(st, &ids, &n, &err), &err, word);
}

TEST(store_readonly_open)
{
    const char *path = fx_tmp_path("ro.db");
    make_db(path);
    rb_err_t err = {{0}};
    store_t *st = store_open_readonly(path, &err);
    ASSERT(st);
    /* Reads work. */
    ASSERT_EQ(state_of(st, 1), STORE_RUNNING);
    rad_state_t *s = blank_state(10, 1);
    ASSERT_EQ(store_checkpoint_load_state(st, 1, s, NULL), 0);
    rad_state_free(s);
    int64_t next;
    ASSERT_EQ(store_job_next(st, &next, NULL), 0);
    ASSERT_EQ(next, 2);
    ASSERT_EQ(store_integrity_check(st, NULL), 0);
    /* Writes fail clearly. */
    try_writes(st, "read-only");
    store_close(st);
    check_unchanged(path);
    /* A read-only open does not migrate an old database. */
    const char *old = fx_tmp_path("ro-v1.db");
    sqlite3 *db = raw_open(old);
    raw_exec(db, schema_v1);
    sqlite3_close(db);
    ASSERT(store_open_readonly(old, &err) == NULL);
    ASSERT(strstr(err.msg, "migrate"));
    db = raw_open(old);
    ASSERT_EQ(raw_int(db, "PRAGMA user_version"), 1);
    sqlite3_close(db);
}

/* The file itself read-only (0444), in a read-only directory (0555) and
 * in a writable one. Root ignores permissions, so as root the checks run
 * in a child that drops to nobody first. */
static void readonly_file_case(int dir_writable)
{
    char dir[512], path[600];
    snprintf(dir, sizeof dir, "%s/rodir%d", test_tmpdir(), dir_writable);
    ASSERT(mkdir(dir, 0755) == 0);
    snprintf(path, sizeof path, "%s/ro.db", dir);
    make_db(path);
    ASSERT(chmod(path, 0444) == 0);
    ASSERT(chmod(dir, dir_writable ? 0777 : 0555) == 0);
    ASSERT(chmod(test_tmpdir(), 0755) == 0);
    pid_t pid = fork();
    ASSERT(pid >= 0);
    if (pid == 0) {
        if (geteuid() == 0 && (setgid(65534) != 0 || setuid(65534) != 0))
            _exit(2);
        ASSERT(access(path, W_OK) != 0 && errno == EACCES);
        /* A read-write open must write (the schema transaction): it
         * fails, saying why. */
        rb_err_t err = {{0}};
        ASSERT(store_open(path, &err) == NULL);
        expect_eio(RB_EIO, &err, "read-only");
        ASSERT(strstr(err.msg, path));
        store_t *st = store_open_readonly(path, &err);
        if (dir_writable) {
            /* Read-only: reads work, every write fails. */
            ASSERT(st);
            ASSERT_EQ(state_of(st, 1), STORE_RUNNING);
            rad_state_t *s = blank_state(10, 1);
            ASSERT_EQ(store_checkpoint_load_state(st, 1, s, NULL), 0);
            rad_state_free(s);
            try_writes(st, "read-only");
            store_close(st);
        } else {
            /* A WAL database cannot even be read without its -shm. */
            ASSERT(st == NULL);
            ASSERT(strstr(err.msg, "read-only") && strstr(err.msg, "directory must be writable"));
        }
        _exit(0);
    }
    int wst;
    ASSERT(waitpid(pid, &wst, 0) == pid);
    ASSERT(WIFEXITED(wst) && WEXITSTATUS(wst) == 0);
    ASSERT(chmod(dir, 0755) == 0);
    ASSERT(chmod(path, 0644) == 0);
    check_unchanged(path);
}

TEST(store_readonly_file)
{
    readonly_file_case(0);
    readonly_file_case(1);
}

TEST(store_busy_database)
{
    const char *path = fx_tmp_path("busy.db");
    make_db(path);
    store_opts_t o = store_opts_default();
    o.busy_timeout_ms = 300;
    rb_err_t err = {{0}};
    store_t *st = store_open_opts(path, &o, &err);
    ASSERT(st);
    /* Another connection holds the write lock. */
    sqlite3 *db = raw_open(path);
    raw_exec(db, "BEGIN EXCLUSIVE; UPDATE jobs SET params = 'other' WHERE id = 2;");
    /* Reads still work (WAL: readers do not wait for the writer). */
    ASSERT_EQ(state_of(st, 1), STORE_RUNNING);
    /* A write waits the busy timeout, then fails saying so. */
    store_submit_t sub = {"abc", 3, "w.obj", NULL, NULL};
    int64_t id;
    double t0 = now_s();
    int rc = store_job_submit(st, &sub, &id, &err);
    double dt = now_s() - t0;
    expect_eio(rc, &err, "busy");
    ASSERT(strstr(err.msg, "300 ms"));
    ASSERT(dt >= 0.25 && dt < 5);
    try_writes(st, "busy");
    /* The other connection gives up its change: nothing happened. */
    raw_exec(db, "ROLLBACK");
    sqlite3_close(db);
    check_unchanged(path);
    /* And the same store writes again once the lock is gone. */
    ASSERT_EQ(store_job_submit(st, &sub, &id, &err), 0);
    ASSERT_EQ(id, 3);
    ASSERT_EQ(store_integrity_check(st, NULL), 0);
    store_close(st);
}

/* ---- results, events, recovery, resume ------------------------------------------------------------------ */

TEST(store_results)
{
    store_t *st = open_ok(fx_tmp_path("r.db"));
    int64_t id = running_job(st), other = running_job(st);
    enum { BIG = 5 << 20 };
    unsigned char *big = malloc(BIG);
    for (int i = 0; i < BIG; i++)
        big[i] = (unsigned char)(i * 31 + (i >> 13));
    rb_err_t err;
    ASSERT_EQ(store_result_put(st, id, "lightmap.hdr", big, BIG, NULL), 0);
    ASSERT_EQ(store_result_put(st, id, "patches.csv", "old", 3, NULL), 0);
    ASSERT_EQ(store_result_put(st, id, "patches.csv", "new,csv", 7, NULL), 0); /* replaces */
    ASSERT_EQ(store_result_put(st, id, "empty.txt", NULL, 0, NULL), 0);
    ASSERT_EQ(store_result_put(st, other, "patches.csv", "other", 5, NULL), 0);
    void *d;
    size_t n;
    ASSERT_EQ(store_result_get(st, id, "lightmap.hdr", &d, &n, NULL), 0);
    ASSERT(n == BIG && !memcmp(d, big, BIG));
    free(d);
    ASSERT_EQ(store_result_get(st, id, "patches.csv", &d, &n, NULL), 0);
    ASSERT(n == 7 && !memcmp(d, "new,csv", 7));
    free(d);
    ASSERT_EQ(store_result_get(st, id, "empty.txt", &d, &n, NULL), 0);
    ASSERT_EQ(n, 0);
    free(d);
    ASSERT_EQ(store_result_get(st, other, "patches.csv", &d, &n, NULL), 0);
    ASSERT(n == 5 && !memcmp(d, "other", 5));
    free(d);
    ASSERT_EQ(store_result_get(st, id, "nope.png", &d, &n, &err), RB_EEMPTY);
    char **names;
    int nn;
    ASSERT_EQ(store_result_names(st, id, &names, &nn, NULL), 0);
    ASSERT_EQ(nn, 3);
    ASSERT(!strcmp(names[0], "empty.txt") && !strcmp(names[1], "lightmap.hdr") && !strcmp(names[2], "patches.csv"));
    for (int i = 0; i < nn; i++)
        free(names[i]);
    free(names);
    ASSERT_EQ(store_result_put(st, id, "../etc/passwd", "x", 1, &err), RB_EINVAL);
    ASSERT_EQ(store_result_put(st, id, "", "x", 1, &err), RB_EINVAL);
    ASSERT_EQ(store_result_put(st, 999, "a.csv", "x", 1, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "no job 999"));
    free(big);
    store_close(st);
}

/* The luxel phase's parts: kept per (job, part), read back by the
 * solution's key (or any), replaced, counted against the budget, gone
 * with store_light_parts_clear and with the job; a v9 store gets the
 * table on open. */
TEST(store_light_parts)
{
    const char *path = fx_tmp_path("lp.db");
    store_t *st = open_ok(path);
    int64_t id = running_job(st), other = running_job(st);
    rb_err_t err;
    ASSERT_EQ(store_light_part_put(st, id, 3, "k1", "three", 5, NULL), 0);
    ASSERT_EQ(store_light_part_put(st, id, 0, "k1", "zero", 4, NULL), 0);
    ASSERT_EQ(store_light_part_put(st, id, 1, "k0", "old", 3, NULL), 0);
    ASSERT_EQ(store_light_part_put(st, other, 0, "k1", "other", 5, NULL), 0);
    store_light_part_t *p;
    int n;
    ASSERT_EQ(store_light_parts_get(st, id, "k1", &p, &n, NULL), 0);
    ASSERT(n == 2 && p[0].part == 0 && p[1].part == 3);
    ASSERT(p[0].len == 4 && !memcmp(p[0].data, "zero", 4) && p[1].len == 5 && !memcmp(p[1].data, "three", 5));
    store_light_parts_free(p, n);
    ASSERT_EQ(store_light_parts_get(st, id, NULL, &p, &n, NULL), 0);
    ASSERT_EQ(n, 3);
    store_light_parts_free(p, n);
    /* the same part again, lit from another solution, replaces it */
    ASSERT_EQ(store_light_part_put(st, id, 3, "k2", "new3", 4, NULL), 0);
    ASSERT_EQ(store_light_parts_get(st, id, "k1", &p, &n, NULL), 0);
    ASSERT(n == 1 && p[0].part == 0);
    store_light_parts_free(p, n);
    ASSERT_EQ(store_light_part_put(st, 999, 0, "k1", "x", 1, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "no job 999"));
    ASSERT_EQ(store_light_part_put(st, id, 0, "", "x", 1, &err), RB_EINVAL);
    ASSERT_EQ(store_light_parts_clear(st, id, NULL), 0);
    ASSERT_EQ(store_light_parts_get(st, id, NULL, &p, &n, NULL), 0);
    ASSERT_EQ(n, 0);
    store_light_parts_free(p, n);
    ASSERT_EQ(store_light_parts_get(st, other, NULL, &p, &n, NULL), 0);
    ASSERT_EQ(n, 1);
    store_light_parts_free(p, n);
    /* deleting the job takes its parts */
    ASSERT_EQ(store_job_set_state(st, other, STORE_DONE, NULL, NULL), 0);
    ASSERT_EQ(store_job_delete(st, other, NULL), 0);
    store_close(st);
    sqlite3 *db = raw_open(path);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM light_parts"), 0);
    /* v9's layout: no light_parts */
    raw_exec(db, "DROP TABLE light_parts; PRAGMA user_version = 9;");
    sqlite3_close(db);
    st = open_ok(path);
    ASSERT_EQ(store_schema_version(st), STORE_SCHEMA_VERSION);
    ASSERT_EQ(store_light_part_put(st, id, 2, "k", "two", 3, NULL), 0);
    store_close(st);
}

TEST(store_events)
{
    store_t *st = open_ok(fx_tmp_path("e.db"));
    int64_t a = submit(st, "a.obj", NULL), b = submit(st, "b.obj", NULL);
    for (int i = 0; i < 10; i++) {
        char m[16];
        snprintf(m, sizeof m, "m%d", i);
        ASSERT_EQ(store_event_add(st, i % 2 ? b : a, "note", m, NULL), 0);
    }
    store_event_t *ev;
    int n;
    ASSERT_EQ(store_event_list(st, a, 0, 0, &ev, &n, NULL), 0);
    ASSERT_EQ(n, 6); /* submitted + 5 */
    for (int i = 1; i < 6; i++) {
        char m[16];
        snprintf(m, sizeof m, "m%d", 2 * (i - 1));
        ASSERT(!strcmp(ev[i].msg, m) && !strcmp(ev[i].kind, "note"));
    }
    int64_t after = ev[3].seq;
    store_events_free(ev, n);
    ASSERT_EQ(store_event_list(st, a, after, 0, &ev, &n, NULL), 0);
    ASSERT_EQ(n, 2);
    ASSERT(!strcmp(ev[0].msg, "m6") && !strcmp(ev[1].msg, "m8"));
    store_events_free(ev, n);
    ASSERT_EQ(store_event_list(st, b, 0, 2, &ev, &n, NULL), 0);
    ASSERT_EQ(n, 2);
    ASSERT(!strcmp(ev[0].kind, "submitted") && !strcmp(ev[1].msg, "m1"));
    store_events_free(ev, n);
    rb_err_t err;
    ASSERT_EQ(store_event_add(st, 77, "note", "x", &err), RB_EINVAL);
    ASSERT_EQ(store_event_add(st, a, "", "x", &err), RB_EINVAL);
    store_close(st);
}

TEST(store_recover_on_start)
{
    const char *path = fx_tmp_path("rec.db");
    store_t *st = open_ok(path);
    int64_t q1 = submit(st, "q1.obj", NULL);         /* stays queued */
    int64_t run = running_job(st);                  /* running, checkpointed, then progressed */
    int64_t prep = submit(st, "p.obj", NULL);        /* preparing */
    int64_t done = running_job(st);                 /* done */
    int64_t q2 = submit(st, "q2.obj", NULL);         /* queued, submitted last */
    set_state(st, prep, STORE_PREPARING);
    set_state(st, done, STORE_DONE);
    rad_state_t *s = gen_state(50, 2, 11, 0);
    s->iteration = 6;
    ASSERT_EQ(store_checkpoint_put_state(st, run, s, 2.0, NULL), 0);
    store_progress_t p = {8, 0.01, 5, 3};
    ASSERT_EQ(store_job_progress(st, run, &p, NULL), 0);
    store_close(st); /* as if the coordinator died here */

    st = open_ok(path);
    int64_t *ids;
    int n;
    ASSERT_EQ(store_recover(st, &ids, &n, NULL), 0);
    ASSERT_EQ(n, 2);
    ASSERT(ids[0] == run && ids[1] == prep); /* queue order */
    free(ids);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, run, &j, NULL), 0);
    ASSERT(j.state == STORE_QUEUED && j.progress.iteration == 6 && j.progress.rays == s->rays);
    ASSERT(j.progress.elapsed_s == 2.0 && j.progress.residual == rad_residual(s));
    store_job_clear(&j);
    ASSERT_EQ(store_job_get(st, prep, &j, NULL), 0);
    ASSERT(j.state == STORE_QUEUED && j.progress.iteration == 0);
    store_job_clear(&j);
    ASSERT_EQ(state_of(st, done), STORE_DONE);
    store_event_t *ev;
    ASSERT_EQ(store_event_list(st, run, 0, 0, &ev, &n, NULL), 0);
    ASSERT(!strcmp(ev[n - 1].kind, "recovered") && strstr(ev[n - 1].msg, "iteration 8") &&
           strstr(ev[n - 1].msg, "checkpoint at iteration 6"));
    store_events_free(ev, n);
    /* The queue: q1, then the recovered jobs at their old places, then q2. */
    int64_t order[] = {q1, run, prep, q2}, next;
    for (int k = 0; k < 4; k++) {
        ASSERT_EQ(store_job_next(st, &next, NULL), 0);
        ASSERT_EQ(next, order[k]);
        set_state(st, next, STORE_CANCELLED);
    }
    /* Nothing left to recover; the checkpoint survived both. */
    ASSERT_EQ(store_recover(st, &ids, &n, NULL), 0);
    ASSERT_EQ(n, 0);
    rad_state_t *got = blank_state(50, 2);
    ASSERT_EQ(store_checkpoint_load_state(st, run, got, NULL), 0);
    ASSERT(fx_same_state(got, s));
    rad_state_free(got);
    rad_state_free(s);
    store_close(st);
}

/* A job whose coordinator dies again and again at the same checkpoint
 * (something about the job takes it down: it would be recovered for ever)
 * is requeued twice, then failed with an error saying why; a resume clears
 * the count, and a checkpoint further on starts a new one. */
TEST(store_recover_fails_a_job_that_stalls)
{
    const char *path = fx_tmp_path("stall.db");
    store_t *st = open_ok(path);
    int64_t run = running_job(st);
    rad_state_t *s = gen_state(50, 2, 11, 0);
    s->iteration = 6;
    ASSERT_EQ(store_checkpoint_put_state(st, run, s, 2.0, NULL), 0);
    int64_t *ids;
    int n;
    for (int death = 1; death <= STORE_MAX_STALLS; death++) {
        store_close(st); /* the coordinator dies while running it */
        st = open_ok(path);
        ASSERT_EQ(store_recover(st, &ids, &n, NULL), 0);
        free(ids);
        if (death < STORE_MAX_STALLS) {
            ASSERT_EQ(n, 1);
            ASSERT_EQ(state_of(st, run), STORE_QUEUED);
            set_state(st, run, STORE_PREPARING); /* taken up again */
            set_state(st, run, STORE_RUNNING);
        } else {
            ASSERT_EQ(n, 0);
        }
    }
    store_job_t j;
    ASSERT_EQ(store_job_get(st, run, &j, NULL), 0);
    ASSERT(j.state == STORE_FAILED && j.error && strstr(j.error, "stopped 3 times in a row") &&
           strstr(j.error, "checkpoint of iteration 6") && strstr(j.error, "radbake resume"));
    store_job_clear(&j);
    /* resume: the count starts again */
    ASSERT_EQ(store_job_resume(st, run, NULL, NULL), 0);
    set_state(st, run, STORE_PREPARING);
    set_state(st, run, STORE_RUNNING);
    store_close(st);
    st = open_ok(path);
    ASSERT_EQ(store_recover(st, &ids, &n, NULL), 0);
    free(ids);
    ASSERT_EQ(n, 1);
    /* getting further (a new checkpoint) starts a new count too */
    set_state(st, run, STORE_PREPARING);
    set_state(st, run, STORE_RUNNING);
    for (int it = 7; it < 7 + 2 * STORE_MAX_STALLS; it++) {
        s->iteration = it;
        ASSERT_EQ(store_checkpoint_put_state(st, run, s, 2.0, NULL), 0);
        store_close(st);
        st = open_ok(path);
        ASSERT_EQ(store_recover(st, &ids, &n, NULL), 0);
        free(ids);
        ASSERT_EQ(n, 1);
        set_state(st, run, STORE_PREPARING);
        set_state(st, run, STORE_RUNNING);
    }
    rad_state_free(s);
    store_close(st);
}

TEST(store_resume_refines_done_job)
{
    store_t *st = open_ok(fx_tmp_path("res.db"));
    int64_t id = running_job(st);
    rad_state_t *s = gen_state(20, 1, 21, 0);
    s->iteration = 15;
    ASSERT_EQ(store_checkpoint_put_state(st, id, s, 4.0, NULL), 0);
    ASSERT_EQ(store_result_put(st, id, "patches.csv", "x", 1, NULL), 0);
    set_state(st, id, STORE_DONE);
    int64_t later = submit(st, "later.obj", NULL);
    ASSERT_EQ(store_job_resume(st, id, "{\"max_iterations\": 30}", NULL), 0);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, id, &j, NULL), 0);
    ASSERT(j.state == STORE_QUEUED && j.progress.iteration == 15 && j.resumes == 1);
    ASSERT(!strcmp(j.params, "{\"max_iterations\": 30}"));
    store_job_clear(&j);
    int64_t next;
    ASSERT_EQ(store_job_next(st, &next, NULL), 0);
    ASSERT_EQ(next, later); /* back of the queue */
    set_state(st, later, STORE_CANCELLED);
    ASSERT_EQ(store_job_next(st, &next, NULL), 0);
    ASSERT_EQ(next, id);
    set_state(st, id, STORE_PREPARING);
    set_state(st, id, STORE_RUNNING);
    rad_state_t *got = blank_state(20, 1);
    ASSERT_EQ(store_checkpoint_load_state(st, id, got, NULL), 0);
    ASSERT(fx_same_state(got, s));
    /* Results stay until replaced. */
    void *d;
    size_t n;
    ASSERT_EQ(store_result_get(st, id, "patches.csv", &d, &n, NULL), 0);
    free(d);
    store_event_t *ev;
    int ne;
    ASSERT_EQ(store_event_list(st, id, 0, 0, &ev, &ne, NULL), 0);
    int found = 0;
    for (int i = 0; i < ne; i++)
        found += !strcmp(ev[i].kind, "resumed") && strstr(ev[i].msg, "done -> queued") &&
                 strstr(ev[i].msg, "iteration 15");
    ASSERT_EQ(found, 1);
    store_events_free(ev, ne);
    /* A failed job without a checkpoint starts over. */
    int64_t f = submit(st, "f.obj", NULL);
    set_state(st, f, STORE_PREPARING);
    set_state(st, f, STORE_FAILED);
    ASSERT_EQ(store_job_resume(st, f, NULL, NULL), 0);
    ASSERT_EQ(store_checkpoint_load_state(st, f, got, NULL), RB_EEMPTY);
    rad_state_free(got);
    rad_state_free(s);
    store_close(st);
}

/* ---- the PVS cache ------------------------------------------------------------------------- */

/* The reference: entries with a use stamp; evict the least recently used
 * (never the newest) until within the bound. */
typedef struct ref_entry {
    int present;
    int size;
    long stamp;
} ref_entry_t;

TEST(store_pvs_cache_lru)
{
    const char *path = fx_tmp_path("cache.db");
    store_opts_t o = store_opts_default();
    o.cache_max_bytes = 1000;
    store_t *st = store_open_opts(path, &o, NULL);
    ASSERT(st);
    enum { K = 6, OPS = 300 };
    ref_entry_t ref[K] = {{0}};
    long clock = 0;
    unsigned char buf[400];
    rnd_state.s = 777;
    for (int op = 0; op < OPS; op++) {
        int k = (int)(rnd() % K);
        char key[8];
        snprintf(key, sizeof key, "s%d", k);
        if (rnd() % 2) {
            int size = 1 + (int)(rnd() % 400);
            memset(buf, k + 1, (size_t)size);
            buf[0] = (unsigned char)size;
            ASSERT_EQ(store_pvs_put(st, key, "p", buf, (size_t)size, NULL), 0);
            ref[k].present = 1;
            ref[k].size = size;
            ref[k].stamp = ++clock;
            for (;;) {
                int total = 0, victim = -1;
                for (int i = 0; i < K; i++)
                    if (ref[i].present) {
                        total += ref[i].size;
                        if (i != k && (victim < 0 || ref[i].stamp < ref[victim].stamp))
                            victim = i;
                    }
                if (total <= 1000)
                    break;
                ASSERT(victim >= 0);
                ref[victim].present = 0;
            }
        } else {
            void *d = NULL;
            size_t n = 0;
            int rc = store_pvs_get(st, key, "p", &d, &n, NULL);
            ASSERT_EQ(rc, ref[k].present ? 0 : RB_EEMPTY);
            if (ref[k].present) {
                ASSERT_EQ(n, ref[k].size);
                ASSERT(((unsigned char *)d)[0] == (unsigned char)ref[k].size);
                ASSERT(n < 2 || ((unsigned char *)d)[n - 1] == k + 1);
                ref[k].stamp = ++clock;
            }
            free(d);
        }
        int cnt, want_cnt = 0;
        int64_t bytes, want_bytes = 0;
        for (int i = 0; i < K; i++)
            if (ref[i].present) {
                want_cnt++;
                want_bytes += ref[i].size;
            }
        ASSERT_EQ(store_pvs_stats(st, &cnt, &bytes, NULL), 0);
        ASSERT_EQ(cnt, want_cnt);
        ASSERT_EQ(bytes, want_bytes);
    }
    /* The key is (scene hash, params hash): other params miss. */
    void *d;
    size_t n;
    rb_err_t err;
    ASSERT_EQ(store_pvs_put(st, "s0", "q", "abc", 3, NULL), 0);
    ASSERT_EQ(store_pvs_get(st, "s0", "q", &d, &n, NULL), 0);
    ASSERT(n == 3 && !memcmp(d, "abc", 3));
    free(d);
    ASSERT_EQ(store_pvs_get(st, "s0", "zz", &d, &n, &err), RB_EEMPTY);
    /* Bigger than the bound: refused, nothing evicted. */
    int cnt0, cnt1;
    ASSERT_EQ(store_pvs_stats(st, &cnt0, NULL, NULL), 0);
    unsigned char huge[1001] = {0};
    ASSERT_EQ(store_pvs_put(st, "h", "p", huge, sizeof huge, &err), RB_ELIMIT);
    ASSERT_EQ(store_pvs_stats(st, &cnt1, NULL, NULL), 0);
    ASSERT_EQ(cnt0, cnt1);
    store_close(st);
    /* Blobs leave with their entries. */
    sqlite3 *db = raw_open(path);
    ASSERT_EQ(raw_int(db, "SELECT count(*) FROM pvs_cache_data"), raw_int(db, "SELECT count(*) FROM pvs_cache"));
    sqlite3_close(db);
}

/* A scene of tens of MB goes in and comes out without the store holding a
 * second copy: peak memory grows by about one copy per direction. */
TEST(store_large_blob_memory)
{
    store_t *st = open_ok(fx_tmp_path("big.db"));
    enum { BIG = 48 << 20 };
    unsigned char *scene = malloc(BIG);
    for (size_t i = 0; i < BIG; i += 4096)
        memset(scene + i, (int)(i >> 12), 4096);
    size_t base = rb_peak_rss();
    store_submit_t sub = {scene, BIG, "big.obj", NULL, NULL};
    int64_t id;
    ASSERT_EQ(store_job_submit(st, &sub, &id, NULL), 0);
    size_t after_put = rb_peak_rss();
    void *d;
    size_t n;
    ASSERT_EQ(store_job_input(st, id, &d, &n, NULL), 0);
    size_t after_get = rb_peak_rss();
    ASSERT(n == BIG && !memcmp(d, scene, BIG));
    fprintf(stderr, "peak rss: base %zu MB, +%zu MB after submit, +%zu MB after read\n", base >> 20,
            (after_put - base) >> 20, (after_get - base) >> 20);
    if (base) {
        ASSERT(after_put - base < (size_t)BIG / 3);              /* no record copy */
        ASSERT(after_get - base < (size_t)BIG + (size_t)BIG / 3); /* the result only */
    }
    free(d);
    free(scene);
    store_close(st);
}

/* Expiry (radbake-server --retention-days): only finished jobs older than
 * the age go, with what they hold; running and queued ones stay, whatever
 * their age; the count is what went. */
TEST(store_jobs_expire_finished_only)
{
    store_t *st = open_ok(fx_tmp_path("exp.db"));
    int64_t q = job_in(st, Q), r = job_in(st, R), d = job_in(st, D), f = job_in(st, F), c = job_in(st, C);
    ASSERT_EQ(store_result_put(st, d, "a.csv", "x", 1, NULL), 0);
    int n = -1;
    ASSERT_EQ(store_jobs_expire(st, 3600, &n, NULL), 0); /* all finished just now: none is an hour old */
    ASSERT_EQ(n, 0);
    ASSERT_EQ(store_jobs_expire(st, -10, &n, NULL), 0); /* every finished one is "older" than 10 s from now */
    ASSERT_EQ(n, 3);
    store_job_t j;
    ASSERT_EQ(store_job_get(st, q, &j, NULL), 0);
    store_job_clear(&j);
    ASSERT_EQ(store_job_get(st, r, &j, NULL), 0);
    store_job_clear(&j);
    rb_err_t err = {{0}};
    ASSERT(store_job_get(st, d, &j, &err) < 0);
    ASSERT(store_job_get(st, f, &j, &err) < 0 && store_job_get(st, c, &j, &err) < 0);
    char **names;
    int nn = -1;
    ASSERT(store_result_names(st, d, &names, &nn, &err) < 0 || nn == 0);
    if (nn == 0)
        free(names);
    ASSERT_EQ(store_jobs_expire(st, -10, &n, NULL), 0);
    ASSERT_EQ(n, 0);
    store_close(st);
}
