/*
 * outfile.h - output files that appear whole or not at all.
 *
 * Every file radbake hands a user (lightmap.hdr, lightmap.png, scene.obj,
 * scene.mtl, preview.png) is written to a temporary file in the same
 * directory ("<path>.tmp.XXXXXX") and renamed over the final name only
 * after every byte was written and the stream closed without error. A
 * crash, a full disk or a failed write therefore never leaves a truncated
 * file under a name that looks valid; on failure the temporary is removed.
 *
 * Usage:
 *     outfile_t of;
 *     if (outfile_open(&of, path, err) < 0) return RB_EIO;
 *     fprintf(of.f, ...);
 *     return outfile_commit(&of, err);   // or outfile_abort(&of) on error
 */
#ifndef RB_OUTFILE_H
#define RB_OUTFILE_H

#include <stdio.h>

#include "rb.h"

typedef struct outfile {
    FILE *f;        /* write here */
    char *path;     /* final name (owned) */
    char *tmp;      /* temporary name (owned) */
} outfile_t;

/* Create the temporary beside path. Returns 0, or RB_EIO with err naming
 * path and the reason (missing directory, permission, ...). */
int outfile_open(outfile_t *of, const char *path, rb_err_t *err);

/* Flush, close and rename over path. Returns 0, or RB_EIO with err naming
 * path; on failure the temporary is removed. Either way `of` is released. */
int outfile_commit(outfile_t *of, rb_err_t *err);

/* Close and remove the temporary; of is released. Accepts a released or
 * zeroed outfile. */
void outfile_abort(outfile_t *of);

#endif
