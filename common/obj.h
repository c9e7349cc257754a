/*
 * obj.h - Wavefront OBJ + MTL loader.
 *
 * Reads v, vn and f (every index form: v, v/vt, v//vn, v/vt/vn, negative
 * indices), usemtl, mtllib, accepts o/g/s/vt and comments, LF or CRLF.
 * A face's vn become its vertices' shading normals (scene_t.vnormals,
 * scene_add_face_vn): a normal index out of range or a non-finite vn is
 * an error, a zero-length vn a warning (the face's normal is used there).
 * MTL: newmtl, Kd, Ke (other keys ignored). A missing MTL file or an
 * undefined material falls back to the default material with a warning.
 * Malformed input fails with "file:line: what is wrong".
 *
 * The loader itself never opens a file a scene names: an mtllib name goes
 * to the caller's obj_files_t, and only once it has been checked to be a
 * plain file name (no '/' or '\', not starting with '.'); anything else
 * is an RB_EPARSE error naming the OBJ's line. A job's files are plain
 * names in memory (job.c), and obj_load's lookup reads plain names beside
 * the OBJ, so the CLI accepts exactly the scenes the service does.
 */
#ifndef RB_OBJ_H
#define RB_OBJ_H

#include <stddef.h>

#include "rb.h"
#include "scene.h"

/* Files (and buffers) larger than this are refused with RB_ELIMIT: the
 * loader holds the whole file in memory. */
#define OBJ_MAX_FILE_BYTES ((size_t)1 << 30)

/* Where the files an OBJ refers to come from. open looks name up (already
 * checked to be a plain file name) and returns 0 with *data and *len set
 * (the bytes stay the lookup's and must stay valid until the load that
 * asked returns), RB_EIO with err set if there is no such file (the loader
 * warns and goes on: a missing MTL is survivable), or another negative
 * code with err set, which fails the load. where completes the message for
 * a refused name, e.g. "among the job's files". */
typedef struct obj_files {
    int (*open)(void *ud, const char *name, const void **data, size_t *len, rb_err_t *err);
    void *ud;
    const char *where;
} obj_files_t;

/* Load path into s (which may already hold lights); mtllib names are
 * plain file names read from the OBJ's own directory. On failure err says
 * file:line and s must be freed by the caller. */
int obj_load(scene_t *s, const char *path, rb_err_t *err);

/* Load from memory: name is used in messages, files is where mtllib names
 * are looked up (NULL: there are none, mtllib is ignored with a warning,
 * though a name that is not plain is still an error). For jobs, tests and
 * the fuzzer; reads nothing from the filesystem itself. */
int obj_load_mem(scene_t *s, const char *buf, size_t len, const char *name,
                 const obj_files_t *files, rb_err_t *err);

#endif
