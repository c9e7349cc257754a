/*
 * coord_int.h - the coordinator's private state, shared by coord.c (setup,
 * connections, client requests) and coord_job.c (the job being run: its
 * preparation, iterations, checkpoints, outputs).
 */
#ifndef RB_COORD_INT_H
#define RB_COORD_INT_H

/* How long the first iteration of a run waits for workers still loading. */
#define COORD_LOAD_GRACE_MS 5000

/* The share of the solve time checkpoints may take with the default
 * --checkpoint-interval 0, counted in the writer thread's time. The
 * workers no longer wait while one is written (coord_ckpt.c writes a copy
 * of the state while the next iterations run), so this bounds what the
 * disk takes (its fsyncs, the WAL's growth), not the workers' idle time;
 * a resume redoes at most the iterations since, to the same bits. */
#define COORD_CHECKPOINT_SHARE 0.03
/* A share is due COORD_SHARE_SLOWER x what its iteration's shares done so
 * far took per unit of work (receivers over shooters, per thread: the
 * median), times its own work, after it started; at least
 * coord_opts_t.share_min_s (default COORD_SHARE_MIN_S). A worker that
 * heartbeats but never answers is dropped and its share redone, instead
 * of holding the iteration for the whole iteration timeout; the last
 * worker of a job is never dropped for lateness (nothing could redo it). */
#define COORD_SHARE_SLOWER 10.0
#define COORD_SHARE_MIN_S 5.0
/* The reduction tree's waits (docs/protocol.md "The reduction tree"): a
 * node waits for its children a base per level below it, the base being
 * COORD_TREE_SLOWER x what the iteration's largest share would take at
 * the time per unit of work of the shares last timed straight here
 * (run_t.unit_s), within [COORD_TREE_MIN_MS, COORD_TREE_MAX_MS]; a child
 * waits for its parent's answer one level more and COORD_TREE_ACK_MS. */
#define COORD_TREE_SLOWER 4.0
#define COORD_TREE_MIN_MS 500
#define COORD_TREE_MAX_MS 30000
#define COORD_TREE_ACK_MS 1000
/* A worker's listener must answer a connect from the coordinator within
 * this to make it a tree node; a parent its children fell back from
 * COORD_TREE_STRIKES times in a row is one no more. */
#define COORD_PROBE_MS 2000
#define COORD_TREE_STRIKES 3

#include <stdatomic.h>
#include <stdint.h>
#include <uv.h>

#include "conn.h"
#include "coord.h"
#include "bake.h"
#include "schedule.h"
#include "store.h"
#include "wire.h"

/* What coord keeps per worker connection (conn->user). */
/* A job's end (done, stopped, failed, cancelled) the store could not
 * record: kept here and written again every COORD_PENDING_RETRY_MS, and
 * reported to clients meanwhile, so the job never looks running with
 * nothing running it. */
#define COORD_JOB_BYTES_MAX ((int64_t)4 << 30)
#define COORD_PREPARE_TIMEOUT_S 3600.0
#define COORD_PREPARE_MEMORY_MIN (256LL << 20) /* the default's floor (half the machine's memory) */
#define COORD_RETENTION_PERIOD_MS (3600 * 1000)

#define COORD_MAX_PENDING 64
#define COORD_PENDING_RETRY_MS 1000

typedef struct pending_state {
    int64_t id;
    store_state_t to;
    char msg[512];  /* the failure's text for STORE_FAILED, else "" */
    char why[256];  /* why the store refused the last write */
} pending_state_t;

typedef struct worker {
    conn_t *conn;
    uint64_t job_id;  /* the job it was sent Assign for, 0: none */
    int ready;        /* Ready received for job_id */
    int failed;       /* it answered job_id's Assign with an Error */
    int *fifo;        /* indices of its shares still out, in the order sent */
    int nfifo, cap_fifo;
    int took_part;    /* returned a result for the current job */
    double last_result_s; /* when its last result came (rb_now), for its next share's start */
    uint64_t iter_bytes;  /* frames to and from it in the current iteration */
    int peer_port;    /* its reduction-tree listener, reached from here (Hello.peer_port once probed), 0: none */
    int peer_strikes; /* sums its children sent here because it did not take them */
    /* the luxel phase (coord_light.c) */
    uint64_t light_job;   /* the job whose solution it was sent, 0: none */
    int light_out;        /* parts of its batch still out */
    int light_batch;      /* its batch's size */
    double light_sent_s;  /* when the batch went */
    int light_late;       /* a batch of it was late: it gets no more */
} coord_worker_t;

/* What coord keeps per client connection: a Fetch being sent. */
typedef struct client {
    conn_t *conn;
    int fetching;
    uint64_t job_id;
    char **names;     /* the files still to send (owned) */
    int nnames, next;
    uint8_t *data;    /* the current file (owned) */
    size_t len, off;
    int started;      /* the current file's first chunk is out */
} coord_client_t;

typedef enum run_phase { RUN_PREPARING = 1, RUN_RUNNING, RUN_LIGHT, RUN_OUTPUT } run_phase_t;

/* The job being worked on (one at a time). */
typedef struct run {
    struct coord *c;
    int64_t id;
    run_phase_t phase;
    int stop_req, cancel_req;
    volatile int prep_stop;    /* set on the loop thread: the prepare work stops at its next check */
    int prep_timed_out;        /* ... because it passed --prepare-timeout */
    int works;                 /* uv works in flight that use job or run (prepare, previews, outputs,
                                * checkpoints) */
    int dead;                  /* ended while works were in flight: freed by the last */
    char scene_name[WIRE_MAX_NAME + 1];
    wire_params_t params;
    rad_opts_t ro;
    void *blob;                /* job_input_pack bytes (the scene column; Assign.geometry) */
    size_t blob_len;
    char hash[65];
    void *cached_pvs;          /* from the PVS cache, or NULL */
    size_t cached_pvs_len;
    bake_t *job;
    rb_err_t prep_err;
    void *pvs;                 /* packed PVS for Assign (NULL with no_pvs) */
    size_t pvs_len;
    rad_state_t *st;
    wire_dims_t dims;
    double *leaf_cost;
    double last_progress; /* when store_job_progress last ran */
    double *leaf_seen;  /* per leaf: the patches its PVS holds (sched_leaf_costs) */
    int *light_leaf;
    /* the iteration in flight */
    int in_iter, waiting;
    int load_grace_armed, load_grace_over; /* the first iteration's wait for loading workers */
    rad_delta_t *delta;
    sched_iter_t it;
    int *ids;
    int *orphans;              /* shooters of voided shares nobody could take yet */
    int norphans;
    int workers_seen;          /* workers that returned a result for this job */
    /* the checkpoint writer (coord_ckpt.c); loop thread only */
    struct ckpt_work *ck;      /* the write in flight, or NULL */
    struct ckpt_work *ck_next; /* a write that must follow it (the end's, a graceful stop's), or NULL */
    void (*ck_then)(struct run *r); /* called once nothing is in flight (the end: its outputs) */
    rad_state_t *ck_spare;     /* the last write's copy, for the next one's (or NULL): one state more
                                * for the run's life, so that a copy does not allocate */
    /* timing and figures */
    double t_run, base_elapsed, ck_total, last_ck; /* ck_total: the writer's seconds; last_ck: when
                                                    * the last checkpoint landed */
    double iter_start_s;       /* when the current iteration was handed out */
    int checkpoints, redone;
    int verified;              /* shares checked against the coordinator's own shot (--verify) */
    uint64_t bytes_sent, bytes_received, receivers;
    /* per iteration, the most any one process (this one or a worker) sent
     * plus received: summed over the iterations (report.json's
     * max_process_bytes_per_iteration is the mean) */
    uint64_t iter_bytes;       /* this process's, in the current iteration */
    double max_proc_bytes;
    int max_proc_iters;
    /* the reduction tree (coord_opts_t.reduce): the iteration's key for
     * peer links, and how long a node waits per level below it */
    uint8_t tree_key[WIRE_TREE_KEY_BYTES];
    int tree_base_ms;
    double unit_s;             /* seconds per unit of work (sched_share_t.work) of the slowest share sent
                                * straight here in the last iteration that had one; 0: none yet */
    double unit_s_iter;        /* the same for the current iteration so far */
    int tree_iter;             /* the current iteration's first hand-out was a tree */
    uint64_t iter_peer_max;    /* the most a tree's process reported moving this iteration */
    int tree_sums, tree_lost;  /* tree sums merged; tree shares redone (lost or late) */
    /* the coordinator's serial part of each iteration: from its last
     * result to the next Iterates sent (merge, apply, the checkpoint's
     * copy of the state, select; not the checkpoint's write) */
    double serial_s, serial_from;
    double handout_s;          /* the part of serial_s spent handing the shares out */
    double serial_cpu_s, serial_cpu_from; /* the same part in the loop thread's CPU time */
    int why;                   /* RAD_* when outputs are written */
    sink_mem_t out;        /* the outputs, between the work thread and the store */
    atomic_long luxels_lit; /* the output step's progress (its work thread counts) */
    /* the luxel phase shared out (coord_light.c): bake_light_plan's parts */
    int light_n, light_done;
    int *light_first;          /* light_n + 1 */
    uint8_t *light_state;      /* per part: to do, out, done */
    uint64_t *light_owner;     /* per part out: its worker's session */
    double *light_per;         /* seconds per part of the batches back (a ring of light_n) */
    int light_nper;
    lmpart_t *light_part;      /* the parts back, checked; the outputs copy them */
    uint8_t *light_rad;        /* LightWork.radiance */
    size_t light_rad_len;
    double light_t0, light_s;
    char light_key[65];        /* the solution's name for the store's parts: SHA-256 of radiance and plan */
    int light_stored;          /* parts found in the store at the phase's start */
    char (*light_who)[WIRE_MAX_NAME + 1]; /* per part done: the worker that lit it ("" from the store) */
    uint8_t *light_bad;        /* per part: it did not verify (set by the outputs' work thread) */
    int light_verified, light_refused;
    rb_err_t out_err;
    int out_rc;
} run_t;

struct coord {
    coord_opts_t o;
    uv_loop_t loop;
    uv_tcp_t tcp;
    uv_async_t async;
    uv_timer_t iter_timer;
    conn_cfg_t ccfg;
    conn_cbs_t cbs;
    wire_token_t token;
    int has_token;
    store_t *store;
    /* A second connection to the same database, used only by the
     * checkpoint writer's work thread (coord_ckpt.c): its own prepared
     * statements and transactions, so nothing it does interleaves with
     * the loop's use of store. */
    store_t *ck_store;
    int port;
    uint64_t next_session;
    conn_t **conns;
    int nconns, cap_conns;
    run_t *run;
    int stopping;
    int kick_pending;
    uv_idle_t kick;
    pending_state_t pend[COORD_MAX_PENDING];
    int npend;
    uv_timer_t pend_timer;
    uv_timer_t retention_timer;
};

/* ---- coord.c ---- */
void coord__log(struct coord *c, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
/* The conn with this session, or NULL. */
conn_t *coord__find(struct coord *c, uint64_t session);

/* "HOST:PORT" of port on conn's peer address (IPv6 bracketed). */
void coord__peer_addr(const conn_t *conn, int port, char *out, size_t cap);
/* Pump the client's Fetch (called on drain too). */
void coord__fetch_pump(struct coord *c, coord_client_t *cl);
void coord__send_file(struct coord *c, conn_t *conn, uint64_t job_id, const char *name, void *data, size_t len);

/* ---- coord_light.c ---- */
/* The luxel phase, once the final checkpoint landed: shared out over the
 * ready workers, else straight to the outputs. */
void coord__light_start(run_t *r);
void coord__light_msg(run_t *r, conn_t *conn, const wire_msg_t *m, size_t bytes);
void coord__light_gone(run_t *r, conn_t *conn);
void coord__light_free(run_t *r);
/* radbake-server --verify: the fraction of the parts back that the
 * coordinator lights again (in the outputs' work thread, before they are
 * copied), each compared bit for bit; a part that differs is dropped from
 * what the outputs copy (they light it here). o: the outputs' options. */
void coord__light_verify(run_t *r, const bake_out_opts_t *o);
/* On the loop thread after it: the parts that did not verify, named with
 * their workers in the log and the job's events. */
void coord__light_verified(run_t *r);

/* ---- coord_job.c ---- */
/* qsort's order of doubles, ascending. */
int coord__cmp_double(const void *a, const void *b);
/* Release every worker of r's job. */
void coord__release_all(run_t *r);
/* The outputs' work (bake_write in a work thread, then the store). */
void coord__start_outputs(run_t *r);
/* Record job id's end in the store; if the store refuses, keep it pending
 * (retried every second, reported meanwhile). 0 recorded, 1 pending. */
int coord__set_final(struct coord *c, int64_t id, store_state_t to, const char *msg);
/* The pending end of job id, or NULL. */
const pending_state_t *coord__pending(const struct coord *c, int64_t id);
/* Start the next queued job if none is being worked on (deferred to an idle callback). */
void coord__kick(struct coord *c);
/* A worker's handshake is done / it sent msg / it is gone. */
void coord__worker_open(struct coord *c, conn_t *conn);
void coord__worker_msg(struct coord *c, conn_t *conn, wire_msg_t *m, size_t bytes);
void coord__worker_gone(struct coord *c, conn_t *conn);
/* JobInfo of job id: from the run when it is the one being worked on. */
int coord__job_info(struct coord *c, int64_t id, wire_job_info_t *ji, rb_err_t *err);
/* Stop / Cancel requests on the running job: 1 if it handled them, 0 if
 * the job is not the one being worked on. */
int coord__run_stop(struct coord *c, int64_t id);
int coord__run_cancel(struct coord *c, int64_t id);
/* Fetch of preview.png on the running job: 1 if started, 0 if not running. */
int coord__run_preview(struct coord *c, conn_t *conn, int64_t id);
/* Graceful stop: checkpoint the running job and drop it from memory. */
void coord__run_shutdown(struct coord *c);
void coord__run_free(run_t *r);

/* ---- coord_ckpt.c ---- */
/* A copy of s (a state of rs's scene), for a work thread to read while
 * the loop goes on changing s. The caller frees it (rad_state_free). */
rad_state_t *coord__state_copy(const rad_scene_t *rs, const rad_state_t *s);
/* Checkpoint r's current state (a copy, taken now) with elapsed_s solve
 * seconds, written on a work thread through c->ck_store. One write is in
 * flight at a time: while one is, this one waits behind it, replacing a
 * write already waiting (the newer state supersedes it). announce: log
 * "checkpointed ... resumes on the next start" once it has landed (a
 * graceful stop's). A failure is logged, never fatal. */
void coord__ckpt_write(run_t *r, double elapsed_s, int announce);
/* Record p as r's progress row (store_job_progress) the same way, between
 * checkpoints; only while no write is in flight (coord__ckpt_busy). */
void coord__ckpt_progress(run_t *r, const store_progress_t *p);
/* 1 while a write is in flight or waiting. */
int coord__ckpt_busy(const run_t *r);
/* Call then(r) once no checkpoint is in flight or waiting: now if none
 * is, else when the last lands (unless the run ended meanwhile). */
void coord__ckpt_then(run_t *r, void (*then)(run_t *r));
/* Forget a write that waits behind the one in flight (a cancelled job's:
 * nothing more of it is to be written). */
void coord__ckpt_drop(run_t *r);
/* Free what coord__run_free must (a waiting write; none is in flight by then). */
void coord__ckpt_free(run_t *r);

#endif
