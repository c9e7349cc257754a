/*
 * remote.h - the CLI's side of the service: connecting to a coordinator,
 * one request and its reply, watching a job, fetching its files. Used by
 * the remote commands (remote.c) and by `radbake bake`, which talks to
 * its embedded coordinator through exactly the same calls.
 */
#ifndef RB_REMOTE_H
#define RB_REMOTE_H

#include <stdint.h>

#include "wire.h"
#include "wire_conn.h"

/* Connect as a client to server (NULL: $RADBAKE_SERVER or the default).
 * Prints why and returns NULL on failure. */
wire_conn_t *remote_connect(const char *server, const char *token_file);

/* Send req and wait for its reply (JobInfo, JobList, WorkerList; an
 * Error reply is printed and gives CLI_EXIT_FAIL). Returns 0 with *reply
 * filled (caller clears it) or a CLI exit code. */
int remote_request(wire_conn_t *c, const wire_msg_t *req, wire_msg_t *reply);

/* Poll the job until it ends, showing iteration, residual, rays/s and ETA
 * on stderr (a live line on a terminal, a line every few seconds
 * otherwise, nothing if quiet). *stop_flag non-NULL and set: send Stop
 * once. Returns 0 if the job ended done or stopped, CLI_EXIT_FAIL if it
 * failed or was cancelled (its reason printed) or the connection broke. */
int remote_watch(wire_conn_t *c, uint64_t job, int quiet, volatile int *stop_flag, wire_job_info_t *last);

/* Fetch the job's file (NULL or "": all of them) into dir (a directory;
 * or with to_file, file is written at the path dir instead). Each file is
 * written temp-then-rename. Returns 0 or a CLI exit code. */
int remote_fetch(wire_conn_t *c, uint64_t job, const char *file, const char *dir, int to_file, int quiet);

/* "queued", "running", ... */
const char *remote_state_name(wire_job_state_t s);

int cmd_status(int argc, char **argv);
int cmd_list(int argc, char **argv);
int cmd_workers(int argc, char **argv);
int cmd_watch(int argc, char **argv);
int cmd_fetch(int argc, char **argv);
int cmd_preview(int argc, char **argv);
int cmd_stop(int argc, char **argv);
int cmd_cancel(int argc, char **argv);
int cmd_delete(int argc, char **argv);
int cmd_resume(int argc, char **argv);

#endif
