/*
 * job.h - one bake job as bytes: a scene file's bytes (plus the files it
 * refers to), point lights and parameters; its packed form (what a worker
 * gets in Assign and the store keeps), its content key, the packed PVS
 * (the PVS cache's entries), and the scene loaded from the bytes. The
 * pipeline that prepares, solves and writes a job is bake.h's:
 * bake_open_job(&in, ...) takes a job_input_t.
 *
 * Nothing here touches sockets, SQL or protobuf, nor the filesystem on
 * the way in: the scene is loaded from its bytes, and the files it refers
 * to (an OBJ's mtllib, a map's materials table) are looked up by plain
 * name among the extra files in memory. An mtllib naming a path ('/',
 * "..") fails the job with file:line; one not among the extra files is
 * skipped with a warning, as a missing MTL is on the command line.
 */
#ifndef RB_JOB_H
#define RB_JOB_H

#include <stddef.h>
#include <stdint.h>

#include "pvs.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"

/* JOB_FORMAT_BSP: a compiled Quake level (after qbsp and vis), lit by
 * qlight.h's light step; its outputs are the lit level and its .lit. */
typedef enum job_format { JOB_FORMAT_OBJ = 1, JOB_FORMAT_MAP = 2, JOB_FORMAT_BSP = 3 } job_format_t;

typedef struct job_file {
    const char *name;      /* a plain file name (no '/'), e.g. "box.mtl" */
    const void *data;
    size_t len;
} job_file_t;

/* A compiled level's light-step options that decide the scene and so the
 * result (qlight_opts_t's of the same names; docs/light.md). All 0: the
 * defaults (a job without them packs as version 1, bytes and job_hash
 * as before they existed). Only a JOB_FORMAT_BSP job may set them. */
typedef struct job_level_opts {
    int physical;           /* 0 or 1: inverse-square, Lambertian lights */
    double bounce_scale;    /* 0 (1), or (0, 100]: every reflectance scaled for the bounce */
    int dirt;               /* 0 or 1: dirtmapping on every light (worldspawn's _dirt 1) */
    double dirt_depth;      /* 0 (worldspawn's, else 128), or 1e-3..1e6 */
    double dirt_scale;      /* 0 (worldspawn's, else 1), or 1e-3..100 */
    double dirt_gain;       /* 0 (worldspawn's, else 1), or 1e-3..100 */
    double dirt_angle;      /* 0 (worldspawn's, else 88), or 1..90 degrees */
} job_level_opts_t;

/* 1 if any field of o is set (the input then packs as version 2). */
int job_level_opts_any(const job_level_opts_t *o);

/* 0 if every field of o is within the bounds above and finite, else
 * RB_EINVAL with err naming the field ("level.dirt_angle=120: want 0 or
 * 1..90"). */
int job_level_opts_check(const job_level_opts_t *o, rb_err_t *err);

/* What decides a job's result. Everything is borrowed. */
typedef struct job_input {
    const void *scene;
    size_t scene_len;
    const char *scene_name; /* a plain file name; its extension is ignored: format says */
    job_format_t format;
    const job_file_t *extra;
    int nextra;
    const scene_light_t *lights;
    int nlights;
    double patch_size;      /* 0: patch_default_size */
    double luxel_size;      /* 0: lightmap_default_luxel */
    int patch_adapt;        /* 0: uniform patches; 1..REFINE_MAX_LEVELS: adaptive (bake_opts_t.adapt) */
    int no_pvs;             /* 1: no PVS (every leaf sees every leaf) */
    const char *materials;  /* .map: the name of the extra file holding the materials table, or NULL */
    int entities, allow_leak; /* .map loading flags */
    trace_backend_t trace;  /* the tracer; every peer of a job must use the same one */
    int threads;            /* for the PVS; 0: all cores */
    const volatile int *cancel; /* not packed: bake_opts_t.cancel for bake_open_job */
    size_t max_bytes;       /* not packed: bake_opts_t.max_bytes for bake_open_job (0: none) */
    job_level_opts_t level; /* JOB_FORMAT_BSP only: the light step's prepare side; zeroed: defaults */
} job_input_t;

/* The scene of in's bytes, loaded (OBJ or .map, with in's extra files)
 * with in's lights added and finished (scene_finish). NULL with err
 * naming the scene file and line on failure. */
scene_t *job_load_scene(const job_input_t *in, rb_err_t *err);

/* A compiled level's job (JOB_FORMAT_BSP): the file parsed into *file,
 * its level (qlight.h, Quake's conventions unless in->level.physical; a
 * materials table among the extra files as for a .map; in->level's
 * options) into *level, and its scene, finished, into
 * *scene. Free in the reverse order: scene, level, file. Returns 0, or a
 * negative RB_E* code with err naming the file (and lump) and nothing
 * left. */
struct bspfile;
struct qlight_level;
int job_load_level(const job_input_t *in, struct bspfile **file, struct qlight_level **level, scene_t **scene,
                   rb_err_t *err);

/* The PVS as bytes ("RBPV", leaf count, compressed rows, CRC-32), for the
 * PVS cache and for workers: malloc'd, *len its size. NULL if v is NULL. */
void *job_pack_pvs(const pvs_t *v, size_t *len);

/* job_pack_pvs's bytes back into a PVS of a tree of nleaves leaves; NULL
 * with err (RB_EPARSE) if they are corrupt or belong to another tree. */
pvs_t *job_unpack_pvs(const void *blob, size_t len, int nleaves, rb_err_t *err);

/* A content hash of everything in `in` that decides the prepared scene
 * (scene and extra bytes, lights, patch size, flags), as 64 hex digits
 * into hex[65]. Two inputs with one hash prepare identically. */
void job_hash(const job_input_t *in, char hex[65]);

/* The input as bytes (every field, the scene and extra files inline):
 * what a worker gets in Assign.geometry to prepare exactly the same job.
 * Version 1 when in->level is all zero (the bytes of every job packed
 * before level options existed), else version 2: the level options
 * follow the tracer. malloc'd, *len its size. */
void *job_input_pack(const job_input_t *in, size_t *len);

/* Parse job_input_pack's bytes (version 1 or 2) into *in, whose pointers
 * then point into blob (keep it alive) except *extra and *lights,
 * malloc'd into *owned_extra / *owned_lights (free both). RB_EPARSE
 * naming the field if the bytes are short, long, or hold an out-of-range
 * value (a version 2 input's level options are checked as
 * job_level_opts_check does; they must not be all zero, and only a
 * compiled level may have them). */
int job_input_unpack(const void *blob, size_t len, job_input_t *in, job_file_t **owned_extra,
                     scene_light_t **owned_lights, rb_err_t *err);

#endif
