/*
 * worker.h - a radbake worker as a library: it connects to a coordinator
 * (radbake-server), loads the job it is assigned (the whole prepared scene,
 * through common/job.h, so its patch numbering is the coordinator's), and
 * every iteration shoots the shooters it is sent and returns the sparse
 * delta. `radbake-worker` (worker/main.c) is a thin wrapper; `radbake bake`
 * runs workers as threads of its own process.
 *
 * Usage:
 *
 *     worker_opts_t o = worker_opts_default();
 *     o.server = wire_server_addr(opt_server);
 *     worker_t *w = worker_new(&o);
 *     // another thread or a signal handler: worker_stop(w);
 *     int rc = worker_run(w);      // 0 after worker_stop
 *     worker_free(w);
 *
 * Protocol (docs/protocol.md, "Worker"): Assign -> job_input_unpack +
 * bake_open_job + dims check -> Ready (or Error{INVALID}, staying idle);
 * Iterate -> rad_shoot -> IterationResult (or Error{INVALID} when it does
 * not fit the loaded job; the connection is kept); LightWork -> its parts
 * of bake_light_plan lit (bake_light, recording into an lmpart) from the
 * solution it carries or the one kept from the job's first LightWork ->
 * one LightResult per part, in order (or Error{INVALID} when it does not
 * fit: no solution yet, another job, another part count); Release or
 * Error{CANCELLED} -> the job is freed. Heartbeats go out from a thread of
 * their own every Welcome.heartbeat_ms / 2, also while a job loads or a
 * shot runs. A server silent (not even a heartbeat) for 10 heartbeat
 * periods (at least 5 s) is taken for dead and the connection dropped.
 *
 * Logging: one line per connection, job start and end, and error, each
 * prefixed "radbake-worker: " (quiet: errors only).
 *
 * Thread safety: one thread runs worker_run; worker_stop may be called
 * from any thread or a signal handler.
 */
#ifndef RB_WORKER_H
#define RB_WORKER_H

#include <stdio.h>

typedef struct worker_opts {
    const char *server;      /* HOST:PORT (wire_server_addr); NULL: wire_server_addr(NULL) */
    const char *name;        /* NULL: hostname-pid */
    int threads;             /* 0: all cores (threads_count(0)) */
    const char *token_file;  /* NULL: $RADBAKE_TOKEN_FILE or none */
    int reconnect;           /* 1: reconnect with backoff (0.2 s doubling to 5 s) forever;
                              * 0: return when the connection ends */
    int quiet;               /* 1: log only errors */
    FILE *log;               /* NULL: stderr */
    /* The reduction tree (radbake-server --reduce tree): a listener for
     * the partial sums of the worker's children in the tree. Its port goes
     * to the coordinator in Hello; the parent's children connect to the
     * address the coordinator sees for it, at that port. */
    const char *peer_listen; /* "HOST:PORT" to bind; NULL: every address, any free port */
    int no_peer;             /* 1: no listener (the coordinator then sends this worker's results
                              * nowhere but to itself) */
} worker_opts_t;

/* server NULL, name NULL, threads 0, token_file NULL, reconnect 1,
 * quiet 0, log NULL, peer_listen NULL, no_peer 0. */
worker_opts_t worker_opts_default(void);

typedef struct worker worker_t;

/* Copies o (and its strings) and opens the peer listener. NULL if o is
 * unusable (threads < 0 or above WIRE_MAX_THREADS, a peer_listen that
 * cannot be bound), with the reason logged. */
worker_t *worker_new(const worker_opts_t *o);

/* Connect and serve until worker_stop (returns 0) or, without reconnect,
 * until the connection ends: 0 when the server closed it cleanly (EOF at
 * a frame boundary after the handshake), RB_ECONN when the server could
 * not be reached, the connection broke or the server went silent, or
 * another negative
 * RB_E* for a refused handshake (RB_EINVAL: bad token, ...) or a bad
 * frame from the server (RB_EPARSE, RB_ELIMIT). worker_last_error says
 * why. With reconnect, only worker_stop ends it. */
int worker_run(worker_t *w);

/* Ask worker_run to return. Thread and async-signal safe (sets an atomic
 * flag). worker_run returns within ~250 ms, or once the current job load
 * or rad_shoot completes, or a connection attempt in progress gives up
 * (at most 5 s, against a host that does not answer). */
void worker_stop(worker_t *w);

/* The last error worker_run logged ("" if none). Valid until the next
 * worker_run or worker_free. */
const char *worker_last_error(const worker_t *w);

/* Free. Accepts NULL; w must not be running. */
void worker_free(worker_t *w);

#endif
