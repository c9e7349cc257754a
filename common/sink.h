/*
 * sink.h - where a bake's outputs go: a named byte string at a time.
 *
 * bake_write produces every output in memory and puts it into a sink by
 * name ("lightmap.hdr", ..., "report.json" last). Two sinks are here:
 *
 *   directory  each put writes a file into a private staging directory
 *              inside the target; sink_dir_commit renames them into place
 *              in put order (report.json last) and removes the stage;
 *              sink_dir_abort removes it. A failed bake leaves the target
 *              as it was. The CLI and the tests use it.
 *   memory     each put keeps a copy; the coordinator hands the copies to
 *              its job store, tests read them directly.
 *
 * A caller may supply its own: fill sink_t.put.
 */
#ifndef RB_SINK_H
#define RB_SINK_H

#include <stddef.h>

#include "rb.h"

typedef struct sink sink_t;
struct sink {
    /* Take (copy or write out) name's bytes; 0, or a negative RB_E* code
     * with err set. name is a plain file name. */
    int (*put)(sink_t *k, const char *name, const void *data, size_t len, rb_err_t *err);
};

/* ---- directory ---------------------------------------------------------------- */

#define SINK_MAX_FILES 32

typedef struct sink_dir {
    sink_t base;          /* pass &d.base to bake_write */
    char dir[4096], stage[4200];
    char *names[SINK_MAX_FILES];
    int n;
} sink_dir_t;

/* Make the staging directory inside dir (which must exist). 0, or RB_EIO
 * naming dir. */
int sink_dir_open(sink_dir_t *d, const char *dir, rb_err_t *err);

/* Rename every staged file into dir, in put order; then remove the stage.
 * 0, or RB_EIO naming the file (what was renamed stays). Releases d. */
int sink_dir_commit(sink_dir_t *d, rb_err_t *err);

/* Remove the stage and what it holds. Releases d; accepts a released one. */
void sink_dir_abort(sink_dir_t *d);

/* ---- memory ------------------------------------------------------------------- */

typedef struct sink_file {
    char *name;
    void *data;
    size_t len;
} sink_file_t;

typedef struct sink_mem {
    sink_t base;          /* pass &m.base to bake_write */
    sink_file_t *files;   /* in put order; a second put of a name replaces the first */
    int n, cap;
} sink_mem_t;

/* An empty memory sink (no allocation until the first put). */
void sink_mem_init(sink_mem_t *m);

/* The file called name, or NULL. */
const sink_file_t *sink_mem_find(const sink_mem_t *m, const char *name);

/* Free every copy; m is empty again. */
void sink_mem_clear(sink_mem_t *m);

#endif
