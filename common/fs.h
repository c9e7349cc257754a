/*
 * fs.h - the few file-system chores several modules share: reading a whole
 * file into memory and removing a directory of files.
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

#endif
