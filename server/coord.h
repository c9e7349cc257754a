/*
 * coord.h - the radbake coordinator, embeddable: a libuv loop that accepts
 * clients and workers (conn.c), keeps every job in the SQLite store
 * (store.c), runs the queued jobs one at a time in queue order, splits each
 * iteration's shooters over the ready workers (schedule.c) and merges their
 * deltas into the state it owns (docs/protocol.md). `radbake-server`
 * (server/main.c) is argv around it; `radbake bake` runs it in a thread.
 *
 * Usage:
 *
 *     coord_opts_t o = coord_opts_default();
 *     o.listen = "127.0.0.1:0";
 *     coord_t *c = coord_new(&o, &err);   // opens + recovers the store, binds
 *     int port = coord_port(c);
 *     ... thread: coord_run(c);           // returns 0 after coord_stop
 *     coord_stop(c);                      // any thread, e.g. a signal handler's
 *     coord_free(c);                      // after coord_run returned
 *
 * Graceful stop: the running job's state is checkpointed (it stays
 * 'running' in the store, so the next start resumes it), nothing more is
 * sent, every connection is closed and coord_run returns.
 */
#ifndef RB_COORD_H
#define RB_COORD_H

#include <stdint.h>
#include <stdio.h>

#include "rb.h"

typedef struct coord_opts {
    const char *listen;           /* "HOST:PORT", default "127.0.0.1:7733"; port 0 = ephemeral */
    const char *db;               /* default "radbake.db" */
    const char *token_file;       /* NULL: $RADBAKE_TOKEN_FILE or none (then loopback only, and a
                                   * non-loopback listen is refused) */
    uint32_t max_frame;           /* 0: WIRE_DEFAULT_MAX_FRAME */
    int heartbeat_ms;             /* default 1000 */
    int worker_timeout_ms;        /* default 5000 */
    double iteration_timeout_s;   /* default 600 */
    double checkpoint_interval_s; /* 0 (default): every iteration while checkpoints take < 3% of the
                                   * solve time, else spaced so they do; > 0: at most every S seconds;
                                   * always at the end and on a graceful stop. Written on a work
                                   * thread while the next iterations run, one at a time (a
                                   * checkpoint due while one is written is skipped) */
    int quiet;
    FILE *log;                    /* NULL: stderr */
    /* beyond the brief's fields (0: the default) */
    int client_idle_ms;           /* a client without a frame (heartbeats count) for this long is
                                   * dropped; default 600000 (10 minutes) */
    int max_conns;                /* default 1024; further connections get Error{BUSY} (connections
                                   * still in their handshake make room first, oldest first) */
    int frame_grace_ms;           /* a frame in progress: its grace before CONN_MIN_RATE counts
                                   * (default CONN_FRAME_MS, 30 s) */
    double share_min_s;           /* the least a share is allowed against its peers' median
                                   * (default COORD_SHARE_MIN_S, 5 s) */
    int64_t store_budget;         /* bytes the store may hold; 0: no bound but the disk's (submits and
                                   * outputs past it are refused, saying so) */
    int64_t job_bytes_max;        /* a job's outputs together; 0: COORD_JOB_BYTES_MAX (4 GiB) */
    double retention_days;        /* finished jobs older than this are deleted (at start, then
                                   * hourly); 0: kept until deleted */
    int store_busy_ms;            /* how long a store write waits for a lock; 0: 5000 */
    double prepare_timeout_s;     /* a job's preparation (scene, BSP, PVS...) longer than this fails
                                   * it; 0: COORD_PREPARE_TIMEOUT_S (1 hour). A job may ask for less
                                   * (its params.prepare_timeout), not more. */
    int64_t prepare_memory;       /* the bytes a job's preparation may hold (bake_opts_t.max_bytes);
                                   * 0: half the machine's memory. A job may ask for less, not more. */
    double verify;                /* 0..1: the fraction of shares the coordinator computes again and
                                   * compares bit for bit with the worker's (a worker that differs is
                                   * named and dropped); 0: none */
    int reduce;                   /* COORD_REDUCE_STAR (default): every result to the coordinator;
                                   * COORD_REDUCE_TREE: workers with a peer listener add their results
                                   * up in a binary tree and the root sends one sum (docs/protocol.md
                                   * "The reduction tree") */
    int test_checkpoint_delay_ms; /* tests only (0 in production): every checkpoint's commit takes this
                                   * much longer (store_opts_t.test_checkpoint_delay_ms), to show
                                   * that the iterations go on meanwhile */
} coord_opts_t;

#define COORD_REDUCE_STAR 0
#define COORD_REDUCE_TREE 1

coord_opts_t coord_opts_default(void);

typedef struct coord coord_t;

/* Load the token (if any), open and recover the store, bind and listen.
 * NULL with err naming what failed (the address, the db, the token file). */
coord_t *coord_new(const coord_opts_t *o, rb_err_t *err);

/* The bound port (useful with port 0). */
int coord_port(const coord_t *c);

/* Run the loop in the calling thread until coord_stop; returns 0 (or a
 * negative RB_E* if the loop itself failed). */
int coord_run(coord_t *c);

/* Ask for a graceful stop. Thread safe (uv_async_send) and async-signal
 * safe; may be called before coord_run. */
void coord_stop(coord_t *c);

/* Free everything (after coord_run returned, or if it never ran). Accepts NULL. */
void coord_free(coord_t *c);

#endif
