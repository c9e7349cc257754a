/*
 * obj.h - Wavefront OBJ + MTL loader.
 *
 * Reads v and f (every index form: v, v/vt, v//vn, v/vt/vn, negative
 * indices), usemtl, mtllib (relative to the OBJ), accepts o/g/s/vt/vn and
 * comments, LF or CRLF. MTL: newmtl, Kd, Ke (other keys ignored). A missing
 * MTL file or an undefined material falls back to the default material with
 * a warning. Malformed input fails with "file:line: what is wrong".
 */
#ifndef RB_OBJ_H
#define RB_OBJ_H

#include <stddef.h>

#include "rb.h"
#include "scene.h"

/* Files (and buffers) larger than this are refused with RB_ELIMIT: the
 * loader holds the whole file in memory. */
#define OBJ_MAX_FILE_BYTES ((size_t)1 << 30)

/* Load path into s (which may already hold lights). On failure err says
 * file:line and s must be freed by the caller. */
int obj_load(scene_t *s, const char *path, rb_err_t *err);

/* Load from memory: name is used in messages, dir is where mtllib files are
 * looked up (NULL: mtllib is ignored with a warning). For tests and the
 * fuzzer. */
int obj_load_mem(scene_t *s, const char *buf, size_t len, const char *name,
                 const char *dir, rb_err_t *err);

#endif
