/*
 * bake.h - the state of one `radbake bake` run, shared by the pipeline
 * (bake.c) and the output writers (bake_out.c).
 */
#ifndef RB_BAKE_H
#define RB_BAKE_H

#include "bsp.h"
#include "export.h"
#include "lightmap.h"
#include "patch.h"
#include "portal.h"
#include "preview.h"
#include "pvs.h"
#include "rad.h"
#include "scene.h"
#include "trace.h"

typedef struct bake_opts {
    const char *scene_path;
    const char *outdir;
    const char **lights;  /* --light specs, validated */
    int nlights;
    double patch_size;    /* 0: default */
    double luxel_size;    /* 0: default */
    double exposure;
    int width, height;    /* preview; 0: default */
    preview_camera_t camera;
    int has_camera;
    int quiet;
    trace_backend_t trace;
    rad_opts_t rad;
    const char *materials; /* --materials FILE (.map), or NULL */
    int entities;          /* --entities */
    int allow_leak;        /* --allow-leak */
} bake_opts_t;

typedef struct bake_times {
    double load, bsp, portals, pvs, patches, solve, lightmap, outputs, total;
} bake_times_t;

typedef struct bake {
    bake_opts_t opts;
    scene_t *scene;
    bsp_t *bsp;
    portal_set_t *portals;
    pvs_t *pvs;           /* NULL with --no-pvs */
    patch_set_t *patches;
    double patch_size;
    tracer_t *tracer;
    rad_scene_t *rs;
    rad_state_t *state;
    int why;              /* RAD_CONVERGED, ... */
    lightmap_t *lm;
    bake_times_t t;
} bake_t;

int cmd_bake(int argc, char **argv);

/* Write every output into OUTDIR: staged in a temporary directory inside
 * it and moved into place only when all are complete, report.json last.
 * Returns 0 or CLI_EXIT_FAIL (message printed; OUTDIR's previous contents
 * untouched). t0 is when the bake started, for the report's total. */
int bake_write_outputs(bake_t *bk, double t0);

#endif
