/*
 * bench.h - what the parts of radbake-bench share: the options, the result
 * rows (one per scene x measure, printed as they are added and written to
 * the CSV at the end) and the run-repetition rules.
 *
 * bench.c measures the geometry stages (BSP, portals, PVS, tracing) and
 * owns main(); bench_bake.c measures the radiosity bake; bench_map.c
 * E1M1 from the .map; bench_luxel.c the luxel phase after a solve;
 * bench_light.c the light step of E1M1's compiled .bsp.
 */
#ifndef RB_BENCH_H
#define RB_BENCH_H

#include <stddef.h>
#include <stdint.h>

#include "bsp.h"
#include "luxel.h"
#include "patch.h"
#include "pvs.h"
#include "scene.h"
#include "trace.h"

#define BENCH_MAX_SIZES 32
#define BENCH_MAX_RUNS 101

/* ---- options ------------------------------------------------------------- */

typedef struct bench_opts {
    int sizes[BENCH_MAX_SIZES];
    int nsizes;
    int runs;
    const char *csv;
    int pvs_limit;
    int segments;
    int threads;
    unsigned seed;
    double seg_dist;
    double budget;
    int samples;
    const char *scenes_dir;
    /* the bake (bench_bake.c) */
    int geometry;           /* 0: --no-geometry */
    int bake;               /* 0: --no-bake */
    int service;            /* 0: --no-service */
    int bake_sizes[BENCH_MAX_SIZES]; /* patch counts of the generated levels */
    int nbake_sizes;
    int bake_cap;           /* iteration cap of the capped solves */
    int bake_cap_patches;   /* levels above this many patches are capped */
    int bake_full_patches;  /* levels above this many patches solve to the slope residual only */
    double bake_budget;     /* stop repeating a solve after this many seconds */
    int bake_rays;          /* rays of the raw trace reference */
    int quick;
    int map;                /* 0: --no-map */
    int light;              /* 0: --no-light */
    double map_patch;       /* --map-patch S, 0: the bake's default */
} bench_opts_t;

/* ---- result rows --------------------------------------------------------- */

typedef struct bench_row {
    char scene[48];
    int polys;
    char measure[40];
    double value;
    int has_value;
    char unit[12];
    int runs;
    char target[24];
    char status[8];   /* "ok", "MISS" or "" when no target applies */
    char note[320];
} bench_row_t;

typedef struct bench {
    bench_opts_t o;
    int nthreads;
    bench_row_t *rows;
    int nrows, cap_rows;
    const char *scene;   /* current scene's name and size, for new rows */
    int polys;
    int failures;
    int defer_print;     /* set while a row is being completed */
} bench_t;

/* The table's column heads (stdout). */
void bench_print_header(void);

/* Add (and print) a row for the current scene. value NAN means "no value"
 * (a skipped measure). Returns the row (valid until the next row). */
bench_row_t *bench_row(bench_t *B, const char *measure, double value, const char *unit, int runs,
                       const char *note);

/* The same with a target: met when value >= goal (higher_better) or
 * value <= goal; applies = 0 shows the target without judging. */
void bench_row_target(bench_t *B, const char *measure, double value, const char *unit, int runs,
                      const char *target, double goal, int higher_better, int applies, const char *note);

/* The row of (scene, measure) that has a value, or NULL. */
const bench_row_t *bench_find(const bench_t *B, const char *scene, const char *measure);

/* Median of v[0..n) (sorts v); n >= 1. */
double bench_median(double *v, int n);

/* Should another run of a measure happen, given the times t[0..n) so far
 * and a budget in seconds? (n < runs, and the runs so far add up to less
 * than the budget.) */
int bench_more_budget(const bench_t *B, const double *t, int n, double budget);

/* ---- the bake (bench_bake.c) ------------------------------------------------ */

/* Every bake measure on the Cornell box (when with_cornell) and on the
 * generated levels of o.bake_sizes, then the scaling rows and a summary. */
void bench_bake(bench_t *B, int with_cornell);

/* ---- the service (bench_service.c) ------------------------------------------- */

/* The bake through an embedded coordinator and worker threads: scaling
 * over workers, bytes per receiving patch, iterations per second,
 * checkpoint time. */
void bench_service(bench_t *B);

/* The .map part (bench_map.c): E1M1 from the .map to converged lightmaps,
 * every phase timed. patch_size 0: the bake's default. */
void bench_map(bench_t *B, double patch_size);

/* The light step (bench_light.c): E1M1's compiled .bsp lit as `radbake
 * light` does, at extra 1 and 4, each in a child process (peak memory). */
void bench_light(bench_t *B);

/* ---- the luxel phase (bench_luxel.c) --------------------------------------------- */

/* A solved bake to light per luxel; everything borrowed (pvs may be NULL). */
typedef struct bench_luxel_in {
    const scene_t *s;
    const bsp_t *b;
    const pvs_t *pvs;
    const patch_set_t *ps;
    const tracer_t *t;
    const vec3_t *radiance; /* per patch: the solution */
    double luxel_size;
} bench_luxel_in_t;

/* One run of luxel_lightmap: its stats, wall and CPU seconds. */
typedef struct bench_luxel_run {
    luxel_stats_t st;
    uint64_t kernel_rays;   /* the lightmap kernel's visibility rays (not in st.rays) */
    double wall_s, cpu_s;
    int ok;
} bench_luxel_run_t;

/* Process CPU seconds, all threads. */
double bench_cpu(void);

/* Light the luxels once with lo and add the rows <prefix>_luxels,
 * _samples, _gathered, _rays, _kernel_rays, _bounce_s, _s, _wall_s, _cpu_s,
 * _rays_per_s and _peak_rss. Returns 0, or -1 after a failure row. */
int bench_luxel(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo, const char *prefix,
                bench_luxel_run_t *r);

/* The phase's rays against the tracer's raw throughput on the same rays:
 * a run with lo but the gather off (luxel_shadow_* rows) recorded and
 * replayed, row luxel_rays_vs_raw (target >= 0.80); with with_gather
 * (a bench_luxel run with lo, lo->gather > 0) also that run's rays,
 * luxel_all_rays_vs_raw (no target). Several extra runs of the phase. */
void bench_luxel_rays(bench_t *B, const bench_luxel_in_t *in, const luxel_opts_t *lo,
                      const bench_luxel_run_t *with_gather);

#endif
