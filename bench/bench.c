/*
 * bench.c - radbake-bench: speed and memory of the geometry stages on
 * generated levels of growing size and on the sample scenes.
 *
 *   radbake-bench [--sizes N,N,...] [--quick] [--runs N] [--csv FILE]
 *                 [--pvs-limit N] [--segments N] [--threads N] [--seed S]
 *                 [--seg-dist U] [--budget S] [--no-samples] [--scenes-dir DIR]
 *                 [--no-geometry] [--no-bake] [--bake-sizes N,N,...|none]
 *                 [--bake-full N] [--bake-cap-patches N] [--bake-cap N]
 *                 [--bake-budget S] [--bake-rays N]
 *
 * Per scene: BSP build (nodes, leaves, splits, depth), portals, PVS (time,
 * density; skipped above --pvs-limit polygons), then occlusion throughput of
 * every compiled-in trace backend on one thread, on all threads (each
 * thread its own slice) and through trace_occluded_many, and memory.
 *
 * The segment set is generated once per scene from the seed: origins are
 * random points on random polygons, each with SEG_GROUP targets on random
 * polygons no farther than --seg-dist (three room sizes by default, capped
 * at the scene's diagonal) and facing it (each point in front of the
 * other's polygon: the pairs radiosity asks about). Every backend traces the same set, so their
 * answers are compared segment by segment (brute force is the reference on
 * small scenes, on a prefix of the set).
 *
 * Then the radiosity bake (bench_bake.c): the Cornell box and generated
 * levels sized by patch count, solved on one thread and on all threads.
 *
 * Every timing is the median of --runs runs; a measure whose runs add up to
 * more than --budget seconds stops early, and its row says how many runs it
 * had. Rows go to stdout as an aligned table (one per scene x measure) and,
 * with --csv, to a CSV file with the same columns.
 *
 * Exit status: 0 done (missed targets are reported, not failures), 1 a
 * stage failed, 2 bad usage.
 */
#include <errno.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "bench.h"
#include "bsp.h"
#include "genlevel.h"
#include "obj.h"
#include "portal.h"
#include "pvs.h"
#include "rb.h"
#include "scene.h"
#include "threads.h"
#include "trace.h"

#define SEG_GROUP 16 /* targets per origin: one shooter, many receivers */
#define BRUTE_MAX_POLYS 5000
#define BRUTE_MAX_SEGS 20000

/* The targets the figures are judged against (docs: the product's goals). */
#define TARGET_BSP_PER_CORE 1.5e6
#define TARGET_EMBREE_PER_CORE 5e6
#define TARGET_PVS_S 10.0
#define TARGET_PVS_LEAVES_LO 1000 /* "a ~2,000-leaf level" */
#define TARGET_PVS_LEAVES_HI 4000
#define LEVEL_SIZED_POLYS 1000    /* below this a scene is not "level-sized" */

/* Human form of a value for the table; the CSV keeps the raw number. */
static void bench_fmt_value(const bench_row_t *r, char *buf, size_t n)
{
    if (!r->has_value) {
        snprintf(buf, n, "-");
    } else if (!strcmp(r->unit, "seg/s") || !strcmp(r->unit, "rays/s")) {
        snprintf(buf, n, "%.3f M", r->value / 1e6);
    } else if (!strcmp(r->unit, "bytes")) {
        snprintf(buf, n, "%.2f MiB", r->value / (1024.0 * 1024.0));
    } else if (!strcmp(r->unit, "s")) {
        snprintf(buf, n, "%.4g", r->value);
    } else if (!strcmp(r->unit, "fraction") || !strcmp(r->unit, "ratio")) {
        snprintf(buf, n, "%.4f", r->value);
    } else if (r->value == floor(r->value) && fabs(r->value) < 1e15) {
        snprintf(buf, n, "%.0f", r->value);
    } else {
        snprintf(buf, n, "%.4g", r->value);
    }
}

void bench_print_header(void)
{
    printf("%-14s %8s  %-30s %14s %-9s %4s  %-16s %-5s %s\n", "scene", "polys", "measure", "value", "unit",
           "runs", "target", "", "note");
}

static void bench_print_row(const bench_row_t *r)
{
    char v[32];
    bench_fmt_value(r, v, sizeof v);
    const char *unit = !strcmp(r->unit, "seg/s") ? "seg/s" : !strcmp(r->unit, "bytes") ? "" : r->unit;
    printf("%-14s %8d  %-30s %14s %-9s %4d  %-16s %-5s %s\n", r->scene, r->polys, r->measure, v, unit, r->runs,
           r->target, r->status, r->note);
    fflush(stdout);
}

/* Add (and print) a row. value NAN means "no value" (a skipped measure). */
bench_row_t *bench_row(bench_t *B, const char *measure, double value, const char *unit, int runs,
                              const char *note)
{
    rb_grow(&B->rows, &B->cap_rows, B->nrows + 1, sizeof *B->rows);
    bench_row_t *r = &B->rows[B->nrows++];
    memset(r, 0, sizeof *r);
    snprintf(r->scene, sizeof r->scene, "%s", B->scene);
    r->polys = B->polys;
    snprintf(r->measure, sizeof r->measure, "%s", measure);
    r->has_value = !isnan(value);
    r->value = r->has_value ? value : 0;
    snprintf(r->unit, sizeof r->unit, "%s", unit);
    r->runs = runs;
    snprintf(r->note, sizeof r->note, "%s", note ? note : "");
    if (!B->defer_print)
        bench_print_row(r);
    return r;
}

/* The same with a target: met when value >= goal (higher_better) or
 * value <= goal; applies = 0 shows the target without judging. */
void bench_row_target(bench_t *B, const char *measure, double value, const char *unit, int runs,
                             const char *target, double goal, int higher_better, int applies, const char *note)
{
    B->defer_print = 1;
    bench_row_t *r = bench_row(B, measure, value, unit, runs, note);
    B->defer_print = 0;
    snprintf(r->target, sizeof r->target, "%s", target);
    if (applies && r->has_value)
        snprintf(r->status, sizeof r->status, "%s",
                 (higher_better ? value >= goal : value <= goal) ? "ok" : "MISS");
    else if (!applies && target[0] && !r->note[0])
        snprintf(r->note, sizeof r->note, "(target not applicable to this scene)");
    bench_print_row(r);
}

static void bench_csv_field(FILE *f, const char *s)
{
    if (!strpbrk(s, ",\"\n")) {
        fputs(s, f);
        return;
    }
    fputc('"', f);
    for (; *s; s++) {
        if (*s == '"')
            fputc('"', f);
        fputc(*s, f);
    }
    fputc('"', f);
}

static int bench_write_csv(const bench_t *B, const char *path)
{
    FILE *f = fopen(path, "w");
    if (!f) {
        fprintf(stderr, "radbake-bench: %s: %s\n", path, strerror(errno));
        return -1;
    }
    fprintf(f, "scene,polygons,measure,value,unit,runs,target,status,note\n");
    for (int i = 0; i < B->nrows; i++) {
        const bench_row_t *r = &B->rows[i];
        bench_csv_field(f, r->scene);
        fprintf(f, ",%d,", r->polys);
        bench_csv_field(f, r->measure);
        fputc(',', f);
        if (r->has_value)
            fprintf(f, "%.9g", r->value);
        fputc(',', f);
        bench_csv_field(f, r->unit);
        fprintf(f, ",%d,", r->runs);
        bench_csv_field(f, r->target);
        fputc(',', f);
        bench_csv_field(f, r->status);
        fputc(',', f);
        bench_csv_field(f, r->note);
        fputc('\n', f);
    }
    if (ferror(f) | fclose(f)) {
        fprintf(stderr, "radbake-bench: %s: write failed\n", path);
        return -1;
    }
    return 0;
}

/* ---- timing helpers ------------------------------------------------------ */

static int bench_cmp_double(const void *a, const void *b)
{
    double x = *(const double *)a, y = *(const double *)b;
    return (x > y) - (x < y);
}

double bench_median(double *v, int n)
{
    qsort(v, (size_t)n, sizeof *v, bench_cmp_double);
    return n % 2 ? v[n / 2] : 0.5 * (v[n / 2 - 1] + v[n / 2]);
}

/* Should another run of a measure happen, given the times so far? */
int bench_more_budget(const bench_t *B, const double *t, int n, double budget)
{
    if (n >= B->o.runs)
        return 0;
    double sum = 0;
    for (int i = 0; i < n; i++)
        sum += t[i];
    return n == 0 || sum < budget;
}

static int bench_more(const bench_t *B, const double *t, int n)
{
    return bench_more_budget(B, t, n, B->o.budget);
}

static void bench_runs_note(const bench_t *B, int runs, char *buf, size_t n)
{
    if (runs < B->o.runs)
        snprintf(buf, n, "stopped after %d of %d runs (--budget %g s)", runs, B->o.runs, B->o.budget);
    else
        buf[0] = 0;
}

/* ---- segments ------------------------------------------------------------ */

/* xorshift64*: the segment set depends only on the seed and the scene. */
typedef struct bench_rng {
    uint64_t s;
} bench_rng_t;

static uint64_t bench_next(bench_rng_t *r)
{
    r->s ^= r->s >> 12;
    r->s ^= r->s << 25;
    r->s ^= r->s >> 27;
    return r->s * 0x2545F4914F6CDD1Dull;
}

static double bench_unit(bench_rng_t *r)
{
    return (double)(bench_next(r) >> 11) * 0x1p-53;
}

static int bench_below(bench_rng_t *r, int n)
{
    return (int)(bench_next(r) % (uint64_t)n);
}

/* A uniform point on convex polygon i: a fan triangle by area, then
 * barycentric. */
static double bench_tri_area(const vec3_t *p, int k)
{
    return 0.5 * v3_len(v3_cross(v3_sub(p[k], p[0]), v3_sub(p[k + 1], p[0])));
}

static vec3_t bench_point_on(const scene_t *s, int i, bench_rng_t *r)
{
    const vec3_t *p = &s->verts[s->polys[i].first];
    int n = s->polys[i].n;
    double total = 0;
    for (int k = 1; k + 1 < n; k++)
        total += bench_tri_area(p, k);
    double pick = bench_unit(r) * total;
    int k = 1;
    for (double a; k + 2 < n && pick > (a = bench_tri_area(p, k)); k++)
        pick -= a;
    double u = bench_unit(r), v = bench_unit(r);
    if (u + v > 1) {
        u = 1 - u;
        v = 1 - v;
    }
    return v3_add(p[0], v3_add(v3_scale(v3_sub(p[k], p[0]), u), v3_scale(v3_sub(p[k + 1], p[0]), v)));
}

typedef struct bench_segs {
    int n;            /* segments; n = ngroups * SEG_GROUP */
    int ngroups;
    vec3_t *origin;   /* per group */
    vec3_t *a, *b;    /* per segment; a[i] = origin[i / SEG_GROUP] */
} bench_segs_t;

static void bench_segs_free(bench_segs_t *g)
{
    free(g->origin);
    free(g->a);
    free(g->b);
}

/* Polygons binned by centroid on a grid of cells dist wide, so a target
 * within dist of an origin is found in the 27 cells around it. */
typedef struct bench_grid {
    int dim[3];
    double cell;
    vec3_t lo;
    int *first;   /* CSR over cells */
    int *polys;
} bench_grid_t;

static int bench_grid_cell(const bench_grid_t *g, vec3_t p, int *c)
{
    double x[3] = {p.x - g->lo.x, p.y - g->lo.y, p.z - g->lo.z};
    for (int k = 0; k < 3; k++) {
        c[k] = (int)floor(x[k] / g->cell);
        c[k] = c[k] < 0 ? 0 : c[k] >= g->dim[k] ? g->dim[k] - 1 : c[k];
    }
    return c[0] + g->dim[0] * (c[1] + g->dim[1] * c[2]);
}

static void bench_grid_build(bench_grid_t *g, const scene_t *s, double dist)
{
    vec3_t ext = v3_sub(s->maxs, s->mins);
    g->cell = dist;
    /* Keep the grid bounded (4M cells) for huge scenes. */
    for (;;) {
        double cells = 1;
        for (int k = 0; k < 3; k++) {
            g->dim[k] = (int)fmax(1, ceil(v3_comp(ext, k) / g->cell));
            cells *= g->dim[k];
        }
        if (cells <= 4e6)
            break;
        g->cell *= 1.5;
    }
    g->lo = s->mins;
    int ncell = g->dim[0] * g->dim[1] * g->dim[2];
    g->first = rb_calloc((size_t)ncell + 1, sizeof *g->first);
    g->polys = rb_malloc((size_t)s->npolys * sizeof *g->polys);
    int *cellof = rb_malloc((size_t)s->npolys * sizeof *cellof);
    for (int i = 0; i < s->npolys; i++) {
        const vec3_t *p = &s->verts[s->polys[i].first];
        vec3_t c = v3(0, 0, 0);
        for (int k = 0; k < s->polys[i].n; k++)
            c = v3_add(c, p[k]);
        int cc[3];
        cellof[i] = bench_grid_cell(g, v3_scale(c, 1.0 / s->polys[i].n), cc);
        g->first[cellof[i] + 1]++;
    }
    for (int c = 0; c < ncell; c++)
        g->first[c + 1] += g->first[c];
    int *fill = rb_malloc((size_t)ncell * sizeof *fill);
    memcpy(fill, g->first, (size_t)ncell * sizeof *fill);
    for (int i = 0; i < s->npolys; i++)
        g->polys[fill[cellof[i]]++] = i;
    free(fill);
    free(cellof);
}

static void bench_grid_free(bench_grid_t *g)
{
    free(g->first);
    free(g->polys);
}

/* Fill g with `want` segments (rounded up to whole groups). Returns how
 * far the rules had to be relaxed for scenes where they cannot be met
 * (0: facing pairs within dist; 1: any pairs within dist; 2: any pairs),
 * which only degenerate scenes need. */
static int bench_make_segs(bench_segs_t *g, const scene_t *s, int want, double dist, unsigned seed)
{
    bench_rng_t r = {0x9E3779B97F4A7C15ull ^ ((uint64_t)seed * 0x100000001B3ull) ^ (uint64_t)s->npolys};
    if (r.s == 0)
        r.s = 1;
    bench_grid_t grid;
    bench_grid_build(&grid, s, dist);
    g->ngroups = (want + SEG_GROUP - 1) / SEG_GROUP;
    g->n = g->ngroups * SEG_GROUP;
    g->origin = rb_malloc((size_t)g->ngroups * sizeof *g->origin);
    g->a = rb_malloc((size_t)g->n * sizeof *g->a);
    g->b = rb_malloc((size_t)g->n * sizeof *g->b);
    double min_d = dist * 1e-4;
    int relax = 0, failed_origins = 0;
    for (int gi = 0; gi < g->ngroups;) {
        int op = bench_below(&r, s->npolys);
        vec3_t on = s->polys[op].plane.n;
        vec3_t o = bench_point_on(s, op, &r);
        int c[3], got = 0;
        bench_grid_cell(&grid, o, c);
        for (int tries = 0; tries < 64 * SEG_GROUP && got < SEG_GROUP; tries++) {
            int cell, poly;
            if (relax < 2) {
                /* A neighbouring cell (within the grid), a polygon in it. */
                int n[3];
                for (int k = 0; k < 3; k++) {
                    int lo = c[k] > 0 ? c[k] - 1 : 0, hi = c[k] + 1 < grid.dim[k] ? c[k] + 1 : c[k];
                    n[k] = lo + bench_below(&r, hi - lo + 1);
                }
                cell = n[0] + grid.dim[0] * (n[1] + grid.dim[1] * n[2]);
                int cnt = grid.first[cell + 1] - grid.first[cell];
                if (!cnt)
                    continue;
                poly = grid.polys[grid.first[cell] + bench_below(&r, cnt)];
            } else {
                poly = bench_below(&r, s->npolys);
            }
            vec3_t p = bench_point_on(s, poly, &r);
            double d = v3_dist(o, p);
            if (d < min_d || (relax < 2 && d > dist))
                continue;
            /* Only pairs facing each other: the ones a form factor needs a
             * visibility test for. */
            vec3_t dir = v3_sub(p, o);
            if (relax < 1 && !(v3_dot(on, dir) > 0 && v3_dot(s->polys[poly].plane.n, dir) < 0))
                continue;
            g->a[gi * SEG_GROUP + got] = o;
            g->b[gi * SEG_GROUP + got] = p;
            got++;
        }
        if (got < SEG_GROUP) {
            /* Origins that cannot find targets are dropped; if that keeps
             * happening, the scene cannot meet the rules: relax them. */
            if (++failed_origins > 1000 + gi) {
                relax++;
                failed_origins = 0;
            }
            if (relax > 2)
                relax = 2;
            continue;
        }
        g->origin[gi++] = o;
    }
    bench_grid_free(&grid);
    return relax;
}

/* ---- tracing ------------------------------------------------------------- */

typedef struct bench_trace_job {
    const tracer_t *t;
    const bench_segs_t *g;
    int n;          /* segments traced: a prefix of g */
    int slices;
    uint8_t *out;
} bench_trace_job_t;

static void bench_trace_slice(void *ud, int index, int thread)
{
    bench_trace_job_t *j = ud;
    int lo = (int)((long long)j->n * index / j->slices), hi = (int)((long long)j->n * (index + 1) / j->slices);
    for (int i = lo; i < hi; i++)
        j->out[i] = (uint8_t)trace_occluded(j->t, j->g->a[i], j->g->b[i]);
}

/* One timed pass: mode 0 one thread, 1 all threads (a slice each), 2
 * trace_occluded_many per origin on one thread. */
static double bench_trace_pass(const bench_t *B, bench_trace_job_t *j, int mode)
{
    double t0 = rb_now();
    if (mode == 0) {
        j->slices = 1;
        bench_trace_slice(j, 0, 0);
    } else if (mode == 1) {
        j->slices = B->nthreads;
        threads_run(B->nthreads, B->nthreads, bench_trace_slice, j);
    } else {
        for (int gi = 0; gi * SEG_GROUP < j->n; gi++)
            trace_occluded_many(j->t, j->g->origin[gi], &j->g->b[gi * SEG_GROUP], SEG_GROUP,
                                &j->out[gi * SEG_GROUP]);
    }
    return rb_now() - t0;
}

/* Trace the segment set with backend be; ref (may be NULL) holds reference
 * answers for the first ref_n segments. Fills out (answers of the 1-thread
 * pass). */
static void bench_backend(bench_t *B, const scene_t *s, const bsp_t *b, trace_backend_t be,
                          const bench_segs_t *g, int n, const uint8_t *ref, int ref_n, const char *ref_name,
                          uint8_t *out)
{
    const char *name = trace_backend_name(be);
    char m[64], note[320];
    if (!trace_available(be)) {
        snprintf(m, sizeof m, "trace_%s", name);
        bench_row(B, m, NAN, "", 0, "skipped: backend not compiled in");
        return;
    }
    rb_err_t err = {{0}};
    double t0 = rb_now();
    tracer_t *t = trace_new(s, b, be, &err);
    double setup = rb_now() - t0;
    if (!t) {
        snprintf(m, sizeof m, "trace_%s", name);
        snprintf(note, sizeof note, "failed: %s", err.msg);
        bench_row(B, m, NAN, "", 0, note);
        B->failures++;
        return;
    }
    snprintf(m, sizeof m, "trace_%s_setup_s", name);
    bench_row(B, m, setup, "s", 1, NULL);

    int level = s->npolys >= LEVEL_SIZED_POLYS;
    double goal = be == TRACE_BSP ? TARGET_BSP_PER_CORE : be == TRACE_EMBREE ? TARGET_EMBREE_PER_CORE : 0;
    char target[32];
    snprintf(target, sizeof target, ">= %.1f M/core", goal / 1e6);

    uint8_t *tmp = rb_malloc((size_t)n);
    bench_trace_job_t j = {.t = t, .g = g, .n = n, .out = out};
    double rate[3] = {0};
    int runs[3] = {0}, inconsistent = 0;
    for (int mode = 0; mode < 3; mode++) {
        double tm[BENCH_MAX_RUNS];
        int k = 0;
        j.out = mode == 0 ? out : tmp;
        while (bench_more(B, tm, k))
            tm[k++] = bench_trace_pass(B, &j, mode);
        runs[mode] = k;
        rate[mode] = n / bench_median(tm, k);
        if (mode > 0 && memcmp(out, tmp, (size_t)n) != 0)
            inconsistent++;
    }
    char rn[96];
    bench_runs_note(B, runs[0], rn, sizeof rn);
    snprintf(m, sizeof m, "trace_%s_1t", name);
    bench_row_target(B, m, rate[0], "seg/s", runs[0], goal > 0 ? target : "", goal, 1, goal > 0 && level, rn);
    /* A stable name whatever the machine; the count is in the note. */
    snprintf(m, sizeof m, "trace_%s_all_threads", name);
    bench_runs_note(B, runs[1], rn, sizeof rn);
    snprintf(note, sizeof note, "%d threads, a slice each%s%s", B->nthreads, rn[0] ? "; " : "", rn);
    bench_row(B, m, rate[1], "seg/s", runs[1], note);
    snprintf(m, sizeof m, "trace_%s_per_core", name);
    snprintf(note, sizeof note, "%d-thread rate / %d", B->nthreads, B->nthreads);
    bench_row_target(B, m, rate[1] / B->nthreads, "seg/s", runs[1], goal > 0 ? target : "", goal, 1,
                     goal > 0 && level, note);
    snprintf(m, sizeof m, "trace_%s_many_1t", name);
    snprintf(note, sizeof note, "trace_occluded_many, %d targets per origin", SEG_GROUP);
    bench_row(B, m, rate[2], "seg/s", runs[2], note);

    long blocked = 0;
    for (int i = 0; i < n; i++)
        blocked += out[i] != 0;
    snprintf(m, sizeof m, "trace_%s_blocked", name);
    snprintf(note, sizeof note, "of %d segments", n);
    bench_row(B, m, (double)blocked / n, "fraction", 1, note);
    if (inconsistent) {
        snprintf(m, sizeof m, "trace_%s_self_mismatch", name);
        bench_row(B, m, inconsistent, "passes", 1, "threaded or batched answers differ from the 1-thread pass");
        B->failures++;
    }
    if (ref) {
        int cmp = RB_MIN(n, ref_n);
        long diff = 0;
        for (int i = 0; i < cmp; i++)
            diff += (out[i] != 0) != (ref[i] != 0);
        snprintf(m, sizeof m, "trace_%s_mismatch", name);
        snprintf(note, sizeof note, "segments answered unlike %s, of %d", ref_name, cmp);
        bench_row(B, m, (double)diff, "segments", 1, note);
    }
    snprintf(m, sizeof m, "trace_%s_memory", name);
    bench_row(B, m, (double)trace_memory(t), "bytes", 1, NULL);
    free(tmp);
    trace_free(t);
}

/* ---- one scene ----------------------------------------------------------- */

static void bench_scene(bench_t *B, const char *name, scene_t *s, double gen_s)
{
    B->scene = name;
    B->polys = s->npolys;
    char note[320], rn[96];
    if (gen_s >= 0)
        bench_row(B, "genlevel_s", gen_s, "s", 1, NULL);

    /* BSP, portals, PVS: built together per run (portal_build marks the
     * tree it is given, so each run starts from a fresh tree). The last
     * tree is kept for the tracers. */
    int do_pvs = s->npolys <= B->o.pvs_limit;
    double tb[BENCH_MAX_RUNS], tp[BENCH_MAX_RUNS], tv[BENCH_MAX_RUNS];
    int nb = 0, np = 0, nv = 0;
    bsp_t *b = NULL;
    portal_set_t *ps = NULL;
    double density = 0, vis_pairs = 0;
    size_t pvs_mem = 0;
    int pvs_leaves = 0, pvs_failed = 0, portal_failed = 0;
    rb_err_t err = {{0}};
    while (bench_more(B, tb, nb)) {
        portal_free(ps);
        ps = NULL;
        bsp_free(b);
        double t0 = rb_now();
        b = bsp_build(s, NULL, &err);
        if (!b) {
            snprintf(note, sizeof note, "failed: %s", err.msg);
            bench_row(B, "bsp_build_s", NAN, "s", nb, note);
            B->failures++;
            return;
        }
        tb[nb++] = rb_now() - t0;
        if (portal_failed)
            continue;
        t0 = rb_now();
        ps = portal_build(b, &err);
        if (!ps) {
            snprintf(note, sizeof note, "failed: %s", err.msg);
            bench_row(B, "portal_build_s", NAN, "s", np, note);
            B->failures++;
            portal_failed = 1;
            continue;
        }
        tp[np++] = rb_now() - t0;
        if (!do_pvs || pvs_failed || !bench_more(B, tv, nv))
            continue;
        pvs_opts_t po = {.threads = B->o.threads};
        t0 = rb_now();
        pvs_t *v = pvs_build(b, ps, &po, &err);
        if (!v) {
            snprintf(note, sizeof note, "failed: %s", err.msg);
            bench_row(B, "pvs_build_s", NAN, "s", nv, note);
            B->failures++;
            pvs_failed = 1;
            continue;
        }
        tv[nv++] = rb_now() - t0;
        density = pvs_density(v, b);
        vis_pairs = (double)v->visible_pairs;
        pvs_mem = pvs_memory(v);
        pvs_leaves = v->nleaves;
        pvs_free(v);
    }
    bench_runs_note(B, nb, rn, sizeof rn);
    bench_row(B, "bsp_build_s", bench_median(tb, nb), "s", nb, rn);
    bench_row(B, "bsp_nodes", b->nnodes, "", 1, NULL);
    bench_row(B, "bsp_leaves", b->nleaves, "", 1, NULL);
    bench_row(B, "bsp_splits", b->stats.splits, "", 1, "polygons cut while building");
    bench_row(B, "bsp_depth", b->stats.depth, "", 1, NULL);
    bench_row(B, "bsp_memory", (double)bsp_memory(b), "bytes", 1, NULL);
    if (ps) {
        bench_runs_note(B, np, rn, sizeof rn);
        bench_row(B, "portal_build_s", bench_median(tp, np), "s", np, rn);
        bench_row(B, "portals", ps->n, "", 1, NULL);
        bench_row(B, "leaves_empty", ps->empty_leaves, "", 1, NULL);
        bench_row(B, "leaves_solid", ps->solid_leaves, "", 1, NULL);
        bench_row(B, "portal_memory", (double)portal_memory(ps), "bytes", 1, NULL);
    }
    int pvs_judged = b->nleaves >= TARGET_PVS_LEAVES_LO && b->nleaves <= TARGET_PVS_LEAVES_HI;
    if (!do_pvs) {
        snprintf(note, sizeof note, "skipped: %d polygons > --pvs-limit %d (PVS time grows much faster than "
                 "the polygon count)", s->npolys, B->o.pvs_limit);
        bench_row(B, "pvs_build_s", NAN, "s", 0, note);
    } else if (nv > 0) {
        bench_runs_note(B, nv, rn, sizeof rn);
        snprintf(note, sizeof note, "%s%s%d leaves, %d threads", rn, rn[0] ? "; " : "", pvs_leaves,
                 B->nthreads);
        bench_row_target(B, "pvs_build_s", bench_median(tv, nv), "s", nv, "< 10 s (~2k leaves)", TARGET_PVS_S, 0,
                         pvs_judged, note);
        int empty = ps ? ps->empty_leaves : 0;
        bench_row(B, "pvs_density", density, "leaves", 1, "mean leaves visible from an empty leaf");
        if (empty > 0)
            bench_row(B, "pvs_density_fraction", density / empty, "fraction", 1, "of the empty leaves");
        bench_row(B, "pvs_visible_pairs", vis_pairs, "", 1, NULL);
        bench_row(B, "pvs_memory", (double)pvs_mem, "bytes", 1, "compressed rows");
    }

    /* Tracing: one segment set for every backend. */
    double diag = v3_dist(s->mins, s->maxs);
    double dist = fmin(B->o.seg_dist, diag);
    bench_segs_t g;
    double t0 = rb_now();
    int relax = bench_make_segs(&g, s, B->o.segments, dist, B->o.seed);
    snprintf(note, sizeof note, "origins on random polygons, %d %s each%s%.3g", SEG_GROUP,
             relax ? "targets" : "facing targets", relax > 1 ? " (too few pairs within " : " within ", dist);
    if (relax > 1)
        strcat(note, ": anywhere)");
    bench_row(B, "segments", g.n, "", 1, note);
    bench_row(B, "segments_gen_s", rb_now() - t0, "s", 1, NULL);

    uint8_t *ref = NULL, *out = rb_malloc((size_t)g.n);
    int ref_n = 0;
    const char *ref_name = NULL;
    if (s->npolys <= BRUTE_MAX_POLYS) {
        ref_n = RB_MIN(g.n, BRUTE_MAX_SEGS);
        ref = rb_malloc((size_t)ref_n);
        bench_backend(B, s, b, TRACE_BRUTE, &g, ref_n, NULL, 0, NULL, ref);
        ref_name = "brute";
    } else {
        snprintf(note, sizeof note, "skipped: %d polygons > %d (reference for small scenes only)", s->npolys,
                 BRUTE_MAX_POLYS);
        bench_row(B, "trace_brute", NAN, "", 0, note);
    }
    bench_backend(B, s, b, TRACE_BSP, &g, g.n, ref, ref_n, ref_name, out);
    if (!ref) {
        /* No brute reference: Embree is compared against the BSP walk. */
        ref = out;
        out = rb_malloc((size_t)g.n);
        ref_n = g.n;
        ref_name = "bsp";
    }
    bench_backend(B, s, b, TRACE_EMBREE, &g, g.n, ref, ref_n, ref_name, out);
    free(ref);
    free(out);
    bench_segs_free(&g);

    portal_free(ps);
    bsp_free(b);
    bench_row(B, "peak_rss", (double)rb_peak_rss(), "bytes", 1, "process peak so far");
}

/* ---- summary ------------------------------------------------------------- */

const bench_row_t *bench_find(const bench_t *B, const char *scene, const char *measure)
{
    for (int i = 0; i < B->nrows; i++)
        if (!strcmp(B->rows[i].scene, scene) && !strcmp(B->rows[i].measure, measure) && B->rows[i].has_value)
            return &B->rows[i];
    return NULL;
}

static void bench_cell(const bench_t *B, const char *scene, const char *measure, double scale, const char *fmt,
                       int width)
{
    const bench_row_t *r = bench_find(B, scene, measure);
    char buf[32];
    if (r)
        snprintf(buf, sizeof buf, fmt, r->value * scale);
    else
        snprintf(buf, sizeof buf, "-");
    printf(" %*s", width, buf);
}

/* One line per scene with the headline figures (M seg/s, seconds). */
static void bench_summary(const bench_t *B)
{
    printf("\nsummary (M seg/s; per core = %d-thread rate / %d)\n", B->nthreads, B->nthreads);
    printf("%-14s %8s %9s %8s %9s %9s %9s %9s %9s %9s\n", "scene", "polys", "bsp s", "leaves", "pvs s",
           "pvs dens", "bsp 1t", "bsp/core", "emb 1t", "emb/core");
    for (int i = 0; i < B->nrows; i++) {
        const char *sc = B->rows[i].scene;
        int first = 1;
        for (int k = 0; k < i && first; k++)
            first = strcmp(B->rows[k].scene, sc) != 0;
        if (!first)
            continue;
        printf("%-14s %8d", sc, B->rows[i].polys);
        bench_cell(B, sc, "bsp_build_s", 1, "%.3f", 9);
        bench_cell(B, sc, "bsp_leaves", 1, "%.0f", 8);
        bench_cell(B, sc, "pvs_build_s", 1, "%.3f", 9);
        bench_cell(B, sc, "pvs_density_fraction", 1, "%.4f", 9);
        bench_cell(B, sc, "trace_bsp_1t", 1e-6, "%.3f", 9);
        bench_cell(B, sc, "trace_bsp_per_core", 1e-6, "%.3f", 9);
        bench_cell(B, sc, "trace_embree_1t", 1e-6, "%.3f", 9);
        bench_cell(B, sc, "trace_embree_per_core", 1e-6, "%.3f", 9);
        printf("\n");
    }
}

/* The geometry part: the generated levels of --sizes, then the samples. */
static void bench_geometry(bench_t *B)
{
    char names[BENCH_MAX_SIZES][32];
    for (int k = 0; k < B->o.nsizes; k++) {
        scene_t *s = scene_new();
        rb_err_t err = {{0}};
        genlevel_opts_t go = {.target_polys = B->o.sizes[k], .seed = B->o.seed};
        snprintf(names[k], sizeof names[k], "gen-%d", B->o.sizes[k]);
        double t0 = rb_now();
        int rc = genlevel_build(s, &go, &err);
        double gen_s = rb_now() - t0;
        if (rc < 0) {
            B->scene = names[k];
            B->polys = 0;
            bench_row(B, "genlevel_s", NAN, "s", 0, err.msg);
            B->failures++;
        } else {
            bench_scene(B, names[k], s, gen_s);
        }
        scene_free(s);
    }
    if (B->o.samples) {
        static const char *samples[][2] = {{"cornell", "scenes/cornell/CornellBox-Original.obj"},
                                           {"rooms", "scenes/rooms/rooms.obj"}};
        for (size_t k = 0; k < RB_COUNTOF(samples); k++) {
            char path[4096];
            snprintf(path, sizeof path, "%s/%s", B->o.scenes_dir, samples[k][1]);
            scene_t *s = scene_new();
            rb_err_t err = {{0}};
            /* obj_load leaves scene_finish (bounds, duplicates) to the caller. */
            if (obj_load(s, path, &err) < 0 || scene_finish(s, &err) < 0) {
                B->scene = samples[k][0];
                B->polys = 0;
                char note[300];
                snprintf(note, sizeof note, "skipped: %s", err.msg);
                bench_row(B, "load", NAN, "", 0, note);
            } else {
                bench_scene(B, samples[k][0], s, -1);
            }
            scene_free(s);
        }
    }

}

/* ---- main ---------------------------------------------------------------- */

static void usage(FILE *f)
{
    fprintf(f,
            "usage: radbake-bench [options]\n"
            "  --sizes N,N,...   generated level sizes in polygons (default 1000,5000,20000,50000,200000)\n"
            "  --quick           sizes 1000,20000, 1 run, 50000 segments\n"
            "  --runs N          runs per timing, the median is reported (default 3)\n"
            "  --csv FILE        also write the rows as CSV\n"
            "  --pvs-limit N     skip the PVS above N polygons (default 50000)\n"
            "  --segments N      occlusion segments per scene (default 200000)\n"
            "  --threads N       threads for the parallel figures (default: all cores)\n"
            "  --seed S          level and segment seed (default 1)\n"
            "  --seg-dist U      longest segment (default 24: three room sizes)\n"
            "  --budget S        stop repeating a measure after S seconds (default 60)\n"
            "  --no-samples      skip the sample scenes\n"
            "  --scenes-dir DIR  where scenes/ is (default .)\n"
            "  --no-geometry     skip the geometry part (BSP, portals, PVS, tracing)\n"
            "  --no-bake         skip the bake part (radiosity solves)\n"
            "  --no-service      skip the service part (coordinator + workers on loopback)\n"
            "  --no-light        skip the light step (E1M1's .bsp lit as radbake light does)\n"
            "  --no-map          skip the .map part (E1M1 from the .map to lightmaps; --quick and\n"
            "                    --no-samples skip it too)\n"
            "  --map-patch S     patch size of the E1M1 bake (default: the bake's default)\n"
            "  --bake-sizes N,.. generated levels for the bake, in patches (default 1000,5000,20000,50000,200000;\n"
            "                    'none': the Cornell box only)\n"
            "  --bake-full N     levels above N patches are solved to 1e-2 only (default 10000)\n"
            "  --bake-cap-patches N  above N patches the 1-thread solve is capped (default 30000)\n"
            "  --bake-cap N      that cap, in iterations (default 10)\n"
            "  --bake-budget S   stop repeating a solve after S seconds (default 20)\n"
            "  --bake-rays N     rays of the raw trace reference (default 2000000)\n"
            "  --quick           also: bake sizes 300,1000, Cornell at twice the default patch size,\n"
            "                    200000 raw rays\n");
}

/* Whole-string numbers in [lo, hi] (rb_parse_int, rb_parse_double; the
 * callers print their own message); return 0 or -1. */
static int parse_long(const char *s, long lo, long hi, long *out)
{
    long long v;
    if (rb_parse_int("value", s, lo, hi, &v, NULL) != 0)
        return -1;
    *out = (long)v;
    return 0;
}

static int parse_double(const char *s, double lo, double hi, double *out)
{
    return rb_parse_double("value", s, lo, hi, out, NULL) != 0 ? -1 : 0;
}

static int parse_list(const char *s, int *out, int *count)
{
    *count = 0;
    char buf[512];
    if (strlen(s) >= sizeof buf)
        return -1;
    strcpy(buf, s);
    for (char *tok = strtok(buf, ","); tok; tok = strtok(NULL, ",")) {
        long v;
        if (*count >= BENCH_MAX_SIZES || parse_long(tok, 1, 20000000, &v))
            return -1;
        out[(*count)++] = (int)v;
    }
    return *count > 0 ? 0 : -1;
}

static int parse_sizes(const char *s, bench_opts_t *o)
{
    return parse_list(s, o->sizes, &o->nsizes);
}

static int parse_bake_sizes(const char *s, bench_opts_t *o)
{
    if (!strcmp(s, "none")) {
        o->nbake_sizes = 0;
        return 0;
    }
    return parse_list(s, o->bake_sizes, &o->nbake_sizes);
}

static int bad_value(const char *opt, const char *val, const char *want)
{
    fprintf(stderr, "radbake-bench: %s '%s': %s\n", opt, val, want);
    return 2;
}

int main(int argc, char **argv)
{
    bench_t B;
    memset(&B, 0, sizeof B);
    bench_opts_t *o = &B.o;
    parse_sizes("1000,5000,20000,50000,200000", o);
    o->runs = 3;
    o->pvs_limit = 50000;
    o->segments = 200000;
    o->seed = 1;
    o->seg_dist = 24;
    o->budget = 60;
    o->samples = 1;
    o->scenes_dir = ".";
    o->service = 1;
    o->geometry = 1;
    o->bake = 1;
    o->map = 1;
    o->light = 1;
    parse_bake_sizes("1000,5000,20000,50000,200000", o);
    o->bake_full_patches = 10000;
    o->bake_cap_patches = 30000;
    o->bake_cap = 10;
    o->bake_budget = 20;
    o->bake_rays = 2000000;
    int quick = 0, sizes_given = 0, runs_given = 0, segs_given = 0, bake_sizes_given = 0, bake_rays_given = 0;
    for (int i = 1; i < argc; i++) {
        const char *a = argv[i];
        if (!strcmp(a, "-h") || !strcmp(a, "--help")) {
            usage(stdout);
            return 0;
        }
        if (!strcmp(a, "--quick")) {
            quick = 1;
            continue;
        }
        if (!strcmp(a, "--no-light")) {
            o->light = 0;
            continue;
        }
        if (!strcmp(a, "--no-map")) {
            o->map = 0;
            continue;
        }
        if (!strcmp(a, "--map-patch") && i + 1 < argc) {
            if (parse_double(argv[++i], 0, DBL_MAX, &o->map_patch) != 0) {
                fprintf(stderr, "radbake-bench: --map-patch '%s': want a size >= 0\n", argv[i]);
                return 2;
            }
            continue;
        }
        if (!strcmp(a, "--no-samples")) {
            o->samples = 0;
            continue;
        }
        if (!strcmp(a, "--no-geometry") || !strcmp(a, "--no-bake")) {
            *(a[5] == 'g' ? &o->geometry : &o->bake) = 0;
            continue;
        }
        if (!strcmp(a, "--no-service")) {
            o->service = 0;
            continue;
        }
        static const char *valued[] = {"--sizes", "--runs", "--csv", "--pvs-limit", "--segments", "--threads",
                                       "--seed", "--seg-dist", "--budget", "--scenes-dir", "--bake-sizes",
                                       "--bake-full", "--bake-cap-patches", "--bake-cap", "--bake-budget",
                                       "--bake-rays"};
        int known = 0;
        for (size_t k = 0; k < RB_COUNTOF(valued); k++)
            known |= !strcmp(a, valued[k]);
        if (!known) {
            fprintf(stderr, "radbake-bench: unknown option '%s'\n", a);
            usage(stderr);
            return 2;
        }
        if (i + 1 >= argc) {
            fprintf(stderr, "radbake-bench: %s needs a value\n", a);
            return 2;
        }
        const char *v = argv[++i];
        long n;
        if (!strcmp(a, "--sizes")) {
            if (parse_sizes(v, o))
                return bad_value(a, v, "want a comma-separated list of polygon counts in 1..20000000");
            sizes_given = 1;
        } else if (!strcmp(a, "--runs")) {
            if (parse_long(v, 1, BENCH_MAX_RUNS, &n))
                return bad_value(a, v, "want a run count in 1..101");
            o->runs = (int)n;
            runs_given = 1;
        } else if (!strcmp(a, "--csv")) {
            o->csv = v;
        } else if (!strcmp(a, "--pvs-limit")) {
            if (parse_long(v, 0, INT_MAX, &n))
                return bad_value(a, v, "want a polygon count");
            o->pvs_limit = (int)n;
        } else if (!strcmp(a, "--segments")) {
            if (parse_long(v, SEG_GROUP, 100000000, &n))
                return bad_value(a, v, "want a segment count in 16..100000000");
            o->segments = (int)n;
            segs_given = 1;
        } else if (!strcmp(a, "--threads")) {
            if (parse_long(v, 0, 1024, &n))
                return bad_value(a, v, "want a thread count in 0..1024 (0: all cores)");
            o->threads = (int)n;
        } else if (!strcmp(a, "--seed")) {
            if (parse_long(v, 0, (long)UINT_MAX, &n))
                return bad_value(a, v, "want an unsigned integer");
            o->seed = (unsigned)n;
        } else if (!strcmp(a, "--seg-dist")) {
            if (parse_double(v, 1e-9, 1e12, &o->seg_dist))
                return bad_value(a, v, "want a positive distance");
        } else if (!strcmp(a, "--budget")) {
            if (parse_double(v, 0, 1e9, &o->budget))
                return bad_value(a, v, "want seconds >= 0");
        } else if (!strcmp(a, "--bake-sizes")) {
            if (parse_bake_sizes(v, o))
                return bad_value(a, v, "want 'none' or a comma-separated list of patch counts in 1..20000000");
            bake_sizes_given = 1;
        } else if (!strcmp(a, "--bake-full") || !strcmp(a, "--bake-cap-patches")) {
            if (parse_long(v, 0, INT_MAX, &n))
                return bad_value(a, v, "want a patch count");
            *(!strcmp(a, "--bake-full") ? &o->bake_full_patches : &o->bake_cap_patches) = (int)n;
        } else if (!strcmp(a, "--bake-cap")) {
            if (parse_long(v, 1, 100000000, &n))
                return bad_value(a, v, "want an iteration count >= 1");
            o->bake_cap = (int)n;
        } else if (!strcmp(a, "--bake-budget")) {
            if (parse_double(v, 0, 1e9, &o->bake_budget))
                return bad_value(a, v, "want seconds >= 0");
        } else if (!strcmp(a, "--bake-rays")) {
            if (parse_long(v, 1, 1000000000, &n))
                return bad_value(a, v, "want a ray count in 1..1000000000");
            o->bake_rays = (int)n;
            bake_rays_given = 1;
        } else {
            o->scenes_dir = v;
        }
    }
    if (quick) {
        if (!sizes_given)
            parse_sizes("1000,20000", o);
        if (!runs_given)
            o->runs = 1;
        if (!segs_given)
            o->segments = 50000;
        if (!bake_sizes_given)
            parse_bake_sizes("300,1000", o);
        if (!bake_rays_given)
            o->bake_rays = 200000;
        o->quick = 1;
    }
    B.nthreads = threads_count(o->threads);

    printf("radbake-bench: %d runs (median), %d threads, %d segments per scene, seed %u, PVS up to %d polygons\n",
           o->runs, B.nthreads, o->segments, o->seed, o->pvs_limit);
    printf("targets: BSP walk >= %.1f M seg/s per core on a level-sized scene; Embree >= %.1f M seg/s per core; "
           "PVS of a ~2,000-leaf level < %.0f s\n\n",
           TARGET_BSP_PER_CORE / 1e6, TARGET_EMBREE_PER_CORE / 1e6, TARGET_PVS_S);

    if (o->geometry) {
        bench_print_header();
        bench_geometry(&B);
        bench_summary(&B);
    }
    if (o->bake)
        bench_bake(&B, o->samples);
    if (o->service)
        bench_service(&B);
    /* E1M1 is a full bake of ~20 s: not in the quick runs the tests make. */
    if (o->map && o->samples && !o->quick)
        bench_map(&B, o->map_patch);
    if (o->light && o->samples && !o->quick)
        bench_light(&B);
    int rc = B.failures ? 1 : 0;
    if (o->csv && bench_write_csv(&B, o->csv) < 0)
        rc = 1;
    else if (o->csv)
        printf("\nCSV: %s (%d rows)\n", o->csv, B.nrows);
    free(B.rows);
    return rc;
}
