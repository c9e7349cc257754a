/*
 * bake.h - the whole bake as one object: the pipeline that turns a scene
 * into lightmaps, each phase once, in one place (bake.c).
 *
 *     prepare   load -> BSP -> portals -> PVS -> patches -> tracer -> solver
 *     solve     progressive refinement (rad.h), here or spread over workers
 *     write     lightmap, then every output handed to a sink by name
 *
 * Every caller -- the CLI's embedded coordinator, a worker, the benchmark,
 * the chart tool, the tests -- prepares through bake_prepare, so the patch
 * numbering and every bit of the result are the same wherever a bake runs.
 * The phases can be taken a few at a time (inspect stops after the PVS;
 * the benchmark sizes a level by its patch count before going on), and a
 * phase already done is never redone.
 *
 * Usage:
 *
 *     bake_t *b = bake_open_job(&in, NULL, 0, &err);     // bytes -> ready to solve
 *     rad_state_t *st = rad_state_new(b->rs);
 *     int why = bake_solve(b, st, &ro, NULL, NULL);
 *     bake_write_dir(b, st, why, &oo, "outdir", &err);  // or bake_write(..., sink, ...)
 *     rad_state_free(st);
 *     bake_free(b);
 *
 * The outputs are produced in memory and given to a bake_sink_t (sink.h:
 * a directory staged then renamed, memory for the coordinator's job store
 * and for tests). Nothing here touches sockets, SQL or protobuf.
 */
#ifndef RB_BAKE_H
#define RB_BAKE_H

#include <stdatomic.h>
#include <stddef.h>
#include <stdint.h>

#include "bsp.h"
#include "job.h"
#include "lmpart.h"
#include "portal.h"
#include "preview.h"
#include "pvs.h"
#include "rad.h"
#include "rb.h"
#include "refine.h"
#include "scene.h"
#include "sink.h"
#include "trace.h"
#include "gltf.h"

/* The phases in order; bake_t.done is the last one completed. */
typedef enum bake_phase {
    BAKE_NONE = 0,
    BAKE_SCENE,   /* the scene loaded and finished (bounds, duplicates) */
    BAKE_BSP,     /* polygon-aligned BSP, faces pushed into leaves */
    BAKE_PORTALS, /* leaf boundaries; solid and empty leaves */
    BAKE_PVS,     /* potentially visible leaves per leaf (skipped with no_pvs) */
    BAKE_PATCHES, /* faces cut into patches, sorted by leaf */
    BAKE_TRACER,  /* visibility rays */
    BAKE_READY    /* the solver's per-leaf ranges: ready to solve */
} bake_phase_t;

/* What shapes a bake besides its scene. Zero means the default. */
typedef struct bake_opts {
    double patch_size;   /* > 0: world units; 0: patch_default_size x patch_scale */
    double patch_scale;  /* with patch_size 0: the default size times this; 0: 1 */
    double luxel_size;   /* 0: lightmap_default_luxel */
    int adapt;           /* 0: uniform patches; 1..REFINE_MAX_LEVELS: cells start 2^adapt x the patch size
                          * and split where the light varies (refine.h) */
    int no_pvs;          /* 1: no PVS (every leaf sees every leaf) */
    trace_backend_t trace; /* 0 (TRACE_BSP) is a valid backend: set it */
    int threads;         /* PVS threads; 0: all cores */
    pvs_progress_fn pvs_progress; /* optional, passed to pvs_build */
    const void *pvs_blob; /* a packed PVS of this scene (job_pack_pvs): the PVS phase unpacks it */
    size_t pvs_len;
    const volatile int *cancel; /* not NULL: once *cancel is set, preparation stops (RB_ECANCEL) before
                                 * the next phase, inside the BSP build and inside the PVS flow */
    size_t max_bytes;    /* the preparation's memory budget, counted in what its structures hold
                          * (bake_memory), 0: none. Past it, RB_ELIMIT naming the phase: checked
                          * after every phase, as the BSP grows, and before the PVS and the
                          * patches allocate (their size is known beforehand). */
} bake_opts_t;

typedef struct bake_times {
    double load, bsp, portals, pvs, patches, tracer, solver; /* seconds per phase */
    double prepare;                                           /* all of them */
} bake_times_t;

/* Read-only for callers; the phases fill it in order. */
typedef struct bake {
    scene_t *scene;
    bsp_t *bsp;
    portal_set_t *portals;
    pvs_t *pvs;            /* NULL with no_pvs */
    patch_set_t *patches;
    tracer_t *tracer;
    rad_scene_t *rs;
    double patch_size, luxel_size; /* resolved once the patches exist (luxel_size: lightmap.h's default
                                    * for patch lighting unless o.luxel_size; bake_write halves a default
                                    * one for luxels) */
    refine_stats_t refine; /* o.adapt > 0: what the adaptive patches did (refine.h) */
    int pvs_from_cache;    /* 1: the PVS came from opts.pvs_blob */
    int pvs_none;          /* 1: too many portals for a PVS (pvs_build's RB_EEMPTY): pvs is NULL and
                            * every leaf sees every leaf, with a warning on the scene */
    bake_phase_t done;
    bake_times_t t;
    bake_opts_t o;
    const job_input_t *job; /* the bytes the scene phase loads, or NULL; borrowed until BAKE_SCENE */
    /* A compiled level's bake (JOB_FORMAT_BSP, or bake_new_level): its
     * level (qlight.h) and, for a job, its file, owned; the tree and the
     * PVS are the file's, portals is NULL, and bake_write writes the lit
     * level and its .lit. NULL otherwise. */
    struct bspfile *level_file;
    struct qlight_level *level;
    char name[256];        /* a job's scene name, prefixed to phase errors ("box.obj: ..."); "" for bake_new */
    /* Added for scene.glb: a job's format (0 for bake_new), and copies of
     * the job's files that its materials name as textures (an MTL's
     * map_Kd), owned; kept past BAKE_SCENE, when the job is let go. */
    job_format_t format;
    gltf_file_t *textures;
    int ntextures, cap_textures;
} bake_t;

/* ---- prepare ------------------------------------------------------------------ */

/* The bytes b's prepared structures hold (scene, tree, portals, PVS,
 * patches, tracer, the solver's ranges and its per patch state): what
 * bake_opts_t.max_bytes bounds. */
size_t bake_memory(const bake_t *b);

/* A bake of scene s (taken: freed by bake_free), loaded but not finished
 * (the scene phase runs scene_finish). o may be NULL. Nothing runs yet. */
bake_t *bake_new(scene_t *s, const bake_opts_t *o);

/* A bake of a compiled level (qlight.h): its scene s (not finished) and
 * its level L, both taken (the level's file is the caller's and must
 * outlive the bake). The BSP and PVS phases take the file's tree and
 * visdata, the portal phase has nothing to do. */
struct qlight_level;
bake_t *bake_new_level(struct qlight_level *L, scene_t *s, const bake_opts_t *o);

/* A bake of a job's bytes: the scene phase loads them (job.h). in, and
 * pvs_blob if not NULL, are borrowed until the scene and PVS phases ran.
 * The options come from in (patch and luxel size, PVS, tracer, threads). */
bake_t *bake_new_job(const job_input_t *in, const void *pvs_blob, size_t pvs_len);

/* Run every phase after b->done up to and including `until`. Returns 0, or
 * a negative RB_E* code with err naming the scene file (and line) or the
 * phase that failed; b keeps what was done before the failure. */
int bake_prepare(bake_t *b, bake_phase_t until, rb_err_t *err);

/* bake_new_job + bake_prepare(BAKE_READY); NULL (and nothing left) on
 * failure. */
bake_t *bake_open_job(const job_input_t *in, const void *pvs_blob, size_t pvs_len, rb_err_t *err);

/* Accepts NULL. */
void bake_free(bake_t *b);

/* ---- solve ----------------------------------------------------------------------- */

/* The solve's defaults that depend on the scene's format, for the options
 * a submitter leaves unset (the client applies them; a job carries what
 * was chosen). Overshooting is on for a compiled level and a .map. Its
 * residual counts the light owed back too, so where it is the default it
 * goes to BAKE_OVERSHOOT_THRESHOLD, lower than rad_opts_default's 1e-3:
 * E1M1's .map lands 2.84% from a 1e-4 reference in 30 iterations and
 * 59.5M rays, against 2.99%, 36 and 89.6M for the plain solve to 1e-3
 * (docs/map.md). A compiled level keeps 1e-3 (its luxels read 0.84 bytes
 * RMS from the reference either way: docs/light.md). */
#define BAKE_OVERSHOOT_THRESHOLD 5e-4
int bake_default_overshoot(job_format_t f);
/* The threshold for a job of format f that does (overshoot 1) or does not
 * overshoot. */
double bake_default_threshold(job_format_t f, int overshoot);
/* rad_opts_t.vis_adapt: RAD_VIS_ADAPT_LEVEL for a Quake level (a .bsp or
 * a .map: measured as accurate as every pair traced against an independent
 * reference, docs/map.md), else 0 (off: the accuracy suite's 1% holds for
 * every pair traced, and a furnace's single patches stray past it). */
double bake_default_vis_adapt(job_format_t f);
/* The final gather's strata a side: LUXEL_GATHER_QUAKE for a Quake level
 * (its lightmaps end in 8 bits: luxel.h), else LUXEL_GATHER. */
int bake_default_gather(job_format_t f);

/* Progressive refinement on this machine until rad_stop says stop or cb
 * returns non-zero (rad_solve); b must be ready. Returns RAD_CONVERGED,
 * RAD_MAX_ITERATIONS, RAD_STOPPED or a negative RB_E* code. */
int bake_solve(bake_t *b, rad_state_t *st, const rad_opts_t *o, rad_progress_fn cb, void *ud);

/* ---- write ------------------------------------------------------------------------ */

/* How the lightmap is lit from the solution. */
typedef enum bake_lighting {
    BAKE_LIGHTING_LUXEL = 0, /* direct light per luxel, the bounce from the patches (luxel.h) */
    BAKE_LIGHTING_PATCH = 1, /* every luxel interpolated from the patches (lightmap.h) */
    BAKE_LIGHTING_NONE = 2   /* no lightmap: the solution alone (patches.csv and report.json), for
                              * a job that wants the radiosity answer or only the solve's figures
                              * (the bench's scaling runs); not for a compiled level */
} bake_lighting_t;

/* What the lightmap files hold: the outgoing radiance (Ke + Kd x the
 * light arriving: what a camera sees) or the irradiance (the light
 * arriving, radiance-equivalent E / pi, before Kd: what an engine
 * multiplies its textures by). */
typedef enum bake_lightmap {
    BAKE_LIGHTMAP_RADIANCE = 0,
    BAKE_LIGHTMAP_IRRADIANCE = 1
} bake_lightmap_t;

typedef struct bake_out_opts {
    const char *scene_label; /* what report.json names as the scene */
    bake_lighting_t lighting;
    int extra;               /* luxel supersamples a side (0: 1) */
    int gather;              /* final gather rays a side near surfaces (0: LUXEL_GATHER; < 0: none) */
    atomic_long *luxels_lit; /* optional: the luxel phase's progress, readable from other threads */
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
    double max_process_bytes; /* per iteration, the most one process (coordinator or worker) sent plus
                               * received, averaged over the iterations */
    double serial_s;          /* per iteration, the coordinator's own part between the last result and
                               * the next Iterates (merge, apply, checkpoint, select), averaged */
    double handout_s;         /* the part of serial_s that splits the shooters and sends the Iterates */
    double serial_cpu_s;      /* serial_s in the coordinator's loop thread's CPU time: without the
                               * waits for a core of a machine with fewer cores than processes */
    int checkpoints;
    double checkpoint_s;     /* time spent writing them */
    int redone;              /* worker shares redone after a failure */
    int verified;            /* worker shares computed again and compared (radbake-server --verify) */
    int tree_sums;           /* reduction-tree sums received (radbake-server --reduce tree); 0: none */
    int tree_redone;         /* tree shares whose sum did not arrive, shot again without the tree */
    /* The luxel phase shared out (0 when it was not): its parts, those
     * the workers lit (before a coordinator restart too), of them those
     * read back from the store, and the phase's seconds on the workers. */
    int light_parts, light_parts_workers, light_parts_stored;
    double light_s;
    int light_verified, light_refused; /* parts lit again by the coordinator (--verify), and of them those
                                        * that differed (lit there instead) */
    /* A compiled level's outputs (ignored for other scenes): */
    double minlight;         /* > 0: the darkest a luxel gets (Quake brightness); 0: worldspawn's */
    int bspx;                /* 1: the lit level gets RGBLIGHTING and LIGHTING_E5BGR9 */
    int no_lit;              /* 1: no NAME.lit */
    /* What lightmap.hdr and lightmap.png hold (scene.glb always has both,
     * docs/formats.md): */
    bake_lightmap_t lightmap;
    /* Optional: the luxel phase in parts (lmpart.h): recording, only the
     * wanted polygons are lit (bake_light); replaying, the charts held are
     * copied and the rest lit here. */
    lmpart_t *part;
    int part_luxels;         /* bake_light_plan's luxels per part (0: BAKE_LIGHT_PART_LUXELS) */
} bake_out_opts_t;

/* The names of the outputs in the order bake_write puts them, report.json
 * last; *n their count. */
const char *const *bake_output_names(int *n);

/* Added for fetching from a server that may not be honest: 1 if name is
 * one a job's outputs can have (bake_output_names, or a compiled level's
 * NAME.bsp and NAME.lit with NAME of letters, digits and "._+-", not
 * starting with '.'), else 0. A client writes nothing else. */
int bake_output_name_ok(const char *name);
#define BAKE_OUTPUT_MAX_BYTES (1ULL << 30) /* a bound on any one output: 4x the largest atlas's HDR */

/* Build the lightmap of state st (why: RAD_CONVERGED, RAD_MAX_ITERATIONS
 * or RAD_STOPPED) and hand every output to sink, report.json last (a
 * report always describes outputs that exist). Returns 0, or the first
 * failure's code with err set; the sink may then hold some outputs (a
 * directory sink discards them on abort). */
int bake_write(bake_t *b, const rad_state_t *st, int why, const bake_out_opts_t *o, sink_t *sink,
               rb_err_t *err);

/* bake_write into directory dir (which must exist) through a staging
 * directory inside it, renamed into place once all are complete: a
 * failure leaves dir as it was. */
int bake_write_dir(bake_t *b, const rad_state_t *st, int why, const bake_out_opts_t *o, const char *dir,
                   rb_err_t *err);

/* ---- the luxel phase in parts (lmpart.h) ------------------------------------------ */

#define BAKE_LIGHT_MAX_PARTS 1024
#define BAKE_LIGHT_PART_LUXELS 8192 /* the plan's aim: about this many luxels per part */

/* The luxel length an OBJ or .map bake's luxel phase lights b at: the
 * job's luxel size, else an eighth of its patch (LUXEL_DEFAULT_DIV) fitted
 * to the scene (a compiled level's luxels are Quake's 16 units). */
double bake_luxel_size(const bake_t *b);

/* 1 if the output step of b with o has a luxel phase to share out (luxel
 * lighting; patch lighting has none). */
int bake_light_parted(const bake_t *b, const bake_out_opts_t *o);

/* The ranges of polygons b's luxel phase is split into, the same for any
 * process and any worker count (a function of the scene and o's
 * lighting): part k is polygons first[k] .. first[k + 1] - 1, first
 * malloc'd with n + 1 entries. Returns n, 1..BAKE_LIGHT_MAX_PARTS. */
int bake_light_plan(const bake_t *b, const bake_out_opts_t *o, int **first);

/* The luxel phase alone: every lightmap bake_write lights for st with o,
 * in its order, into o->part (recording: lmpart_want first); nothing is
 * written. Returns 0, or a negative RB_E* code with err set. */
int bake_light(bake_t *b, const rad_state_t *st, const bake_out_opts_t *o, rb_err_t *err);

/* The preview of state st as PNG bytes (malloc'd into *png, *len), for a
 * look at a running bake: lit from the patches (--lighting patch), which
 * takes a fraction of the luxel phase's time; the preview.png bake_write
 * puts is lit as o says. */
int bake_preview_png(bake_t *b, const rad_state_t *st, const bake_out_opts_t *o, void **png, size_t *len,
                     rb_err_t *err);

#endif
