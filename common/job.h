/*
 * job.h - one bake job as the library sees it: a scene file's bytes (plus
 * the files it refers to), point lights and parameters in; the prepared
 * scene (BSP, portals, PVS, patches, tracer, rad_scene_t) and, once a
 * state is solved, the outputs of `radbake bake` out. The coordinator, the
 * workers and the tests all prepare a job through here, so the patch
 * numbering and every bit of the result are the same wherever it runs.
 *
 * Usage:
 *
 *     job_input_t in = {.scene = bytes, .scene_len = n, .scene_name = "box.obj", ...};
 *     job_t *j = job_prepare(&in, NULL, &err);          // or a packed PVS to skip vis
 *     rad_state_t *st = rad_state_new(j->rs);
 *     rad_solve(j->rs, st, &ro, NULL, NULL);
 *     job_write_outputs(j, st, RAD_CONVERGED, &out_opts, "outdir", &err);
 *     rad_state_free(st);
 *     job_free(j);
 *
 * Nothing here touches sockets, SQL or protobuf; the scene bytes are
 * loaded through a private temporary directory (removed before
 * job_prepare returns), so an OBJ's mtllib finds its MTL among the extra
 * files and never anything else on the host.
 */
#ifndef RB_JOB_H
#define RB_JOB_H

#include <stddef.h>
#include <stdint.h>

#include "bsp.h"
#include "lightmap.h"
#include "patch.h"
#include "portal.h"
#include "preview.h"
#include "pvs.h"
#include "rad.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"

typedef enum job_format { JOB_FORMAT_OBJ = 1, JOB_FORMAT_MAP = 2 } job_format_t;

typedef struct job_file {
    const char *name;      /* a plain file name (no '/'), e.g. "box.mtl" */
    const void *data;
    size_t len;
} job_file_t;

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
    int no_pvs;             /* 1: no PVS (every leaf sees every leaf) */
    const char *materials;  /* .map: the name of the extra file holding the materials table, or NULL */
    int entities, allow_leak; /* .map loading flags */
    trace_backend_t trace;  /* the tracer; every peer of a job must use the same one */
    int threads;            /* for the PVS; 0: all cores */
} job_input_t;

typedef struct job_times {
    double load, bsp, portals, pvs, patches, prepare;
} job_times_t;

typedef struct job {
    scene_t *scene;
    bsp_t *bsp;
    portal_set_t *portals;
    pvs_t *pvs;            /* NULL with no_pvs */
    patch_set_t *patches;
    tracer_t *tracer;
    rad_scene_t *rs;
    double patch_size, luxel_size;
    trace_backend_t trace;
    int pvs_from_cache;    /* 1: the PVS came from job_prepare's pvs_blob */
    job_times_t t;
} job_t;

/* Load, BSP, portals, PVS (computed, or unpacked from pvs_blob when it is
 * not NULL: a packed PVS of the same scene from job_pack_pvs), patches,
 * tracer, rad_prepare. Returns NULL with err naming the scene file and
 * line or the phase that failed. */
job_t *job_prepare(const job_input_t *in, const void *pvs_blob, size_t pvs_len, rb_err_t *err);
void job_free(job_t *j);

/* The PVS as bytes ("RBPV", leaf count, compressed rows, CRC-32), for the
 * PVS cache and for workers: malloc'd, *len its size. NULL if
 * j has no PVS. */
void *job_pack_pvs(const job_t *j, size_t *len);

/* A content hash of everything in `in` that decides the prepared scene
 * (scene and extra bytes, lights, patch size, flags), as 64 hex digits
 * into hex[65]. Two inputs with one hash prepare identically. */
void job_hash(const job_input_t *in, char hex[65]);

/* The input as bytes (every field, the scene and extra files inline):
 * what a worker gets in Assign.geometry to prepare exactly the same job.
 * malloc'd, *len its size. */
void *job_input_pack(const job_input_t *in, size_t *len);

/* Parse job_input_pack's bytes into *in, whose pointers then point into
 * blob (keep it alive) except *extra and *lights, malloc'd into
 * *owned_extra / *owned_lights (free both). RB_EPARSE naming the field if
 * the bytes are short, long, or hold an out-of-range value. */
int job_input_unpack(const void *blob, size_t len, job_input_t *in, job_file_t **owned_extra,
                     scene_light_t **owned_lights, rb_err_t *err);

/* ---- outputs -------------------------------------------------------------- */

typedef struct job_out_opts {
    const char *scene_label; /* what report.json names as the scene */
    double exposure;
    int width, height;       /* preview; 0: default */
    preview_camera_t camera;
    int has_camera;
    int threads;             /* lightmap and preview threads; 0: all cores */
    const rad_opts_t *rad;   /* the solve's parameters, for report.json */
    double solve_s;          /* solve seconds, for report.json */
    /* The service's figures for report.json's "service" object (left out
     * when workers is 0). */
    int workers;             /* workers that took part */
    uint64_t bytes_sent, bytes_received; /* coordinator <-> workers, all iterations */
    uint64_t receivers;      /* receiving patches summed over the iterations' results */
    int checkpoints;
    double checkpoint_s;     /* time spent writing them */
    int redone;              /* worker shares redone after a failure */
} job_out_opts_t;

/* The names of the outputs, report.json last; *n their count. */
const char *const *job_output_names(int *n);

/* Write every output of state st (why: RAD_CONVERGED, RAD_MAX_ITERATIONS
 * or RAD_STOPPED) into dir, which must exist: staged in a temporary
 * directory inside it and renamed into place once all are complete,
 * report.json last, so a failure leaves dir as it was. */
int job_write_outputs(job_t *j, const rad_state_t *st, int why, const job_out_opts_t *o, const char *dir,
                      rb_err_t *err);

/* Render the preview of state st into a PNG file at path (temp-then-rename). */
int job_write_preview(job_t *j, const rad_state_t *st, const job_out_opts_t *o, const char *path,
                      rb_err_t *err);

#endif
