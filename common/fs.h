/*
 * fs.h - the few file-system chores several modules share: reading a whole
 * file into memory, writing one atomically and removing a directory of files.
 *
 * Errors are RB_E* codes with a message in the caller's rb_err_t; nothing
 * here exits or keeps state.
 */
#ifndef RB_FS_H
#define RB_FS_H

#include <stddef.h>

#include "rb.h"

/* Read the regular file at path, of at most max bytes, into a malloc'd
 * buffer with a NUL after the last byte (*len excludes it); the caller
 * frees *out. A file that grows while it is read is read on up to max.
 * Returns 0; RB_EIO ("path: cannot open: why", "path: not a regular
 * file", "path: read error: why"), or RB_ELIMIT when the file is or grows
 * larger than max. *out and *len are untouched on failure. */
int fs_read_file(const char *path, size_t max, char **out, size_t *len, rb_err_t *err);

/* Remove dir, the files in it and, depth first, its subdirectories.
 * Best effort: what cannot be removed is left (symbolic links are removed,
 * never followed). Returns 0 if dir is gone afterwards (or was never
 * there), else RB_EIO. */
int fs_rmtree(const char *dir);

/* Write len bytes to path atomically: a temporary file beside it (mode
 * copied from path if it exists, else 0644), fsync'd, renamed over path,
 * then the directory fsync'd. On any failure the temporary is removed,
 * path is as it was, and RB_EIO names path and the step that failed. */
int fs_write_atomic(const char *path, const void *bytes, size_t len, rb_err_t *err);

#endif
