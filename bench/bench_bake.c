/*
 * bench_bake.c - radbake-bench's bake part: the radiosity solve on the
 * Cornell box (default settings, as `radbake bake` runs it) and on
 * generated levels sized by their patch count.
 *
 * Per scene, on one thread and on all threads: solve time, rays, rays/s,
 * iterations, the time at which the residual first fell below 1e-2 and
 * 1e-3 (from the progress callback), and the final residual; then memory
 * (bytes per patch: solver state + patch storage, the PVS and its ranges
 * reported beside them; the scene's peak RSS) and the shooting loop's
 * ray rate against the raw rate of the same tracer on the same scene,
 * tracing the solver's ray pattern without the solver (below). After the
 * levels: the log-log slope of the time to 1e-2 against the patch count.
 * On the Cornell box, after its memory rows: the luxel phase at the bake's
 * default luxel and its rays against the raw trace (bench_luxel.c).
 *
 * Levels: genlevel with the default 8-unit rooms and a fixed patch size of
 * 2 (a quarter room), grown until the patch count lands near the size
 * asked for; so the slope says how the solve scales with the level, at a
 * fixed patch density (the PVS should keep it near 1).
 *
 * The big levels cannot be solved to 1e-3 within a bench run: above
 * --bake-full patches a level is solved to 1e-2 only (every level still
 * reaches the slope's residual), and above --bake-cap-patches the
 * one-thread solve stops after --bake-cap iterations; the rows say so in
 * their notes. A solve is repeated --runs times (the median is reported)
 * while its runs add up to less than --bake-budget seconds.
 *
 * The raw reference: shooters are random patches; each gets vis_rays
 * stratified points (ff_sample_polygon, as the solver places them) and as
 * receivers the centres of the patches of the leaves in its leaf's PVS
 * that face it, traced RAD__BATCH (256) receivers per trace_occluded_many
 * call from each point: the rays the solver traces, minus the form
 * factors, the fixed-point adds and the bookkeeping. Shooters are drawn
 * until --bake-rays rays are queued.
 *
 * Peak memory: the kernel's high-water mark is reset (/proc/self/clear_refs)
 * before each scene and again after its setup, so a scene's peak is its
 * own, and what the setup (PVS build above all) and the solves add over
 * the RSS before them are reported apart. Without the reset (not Linux, or
 * /proc read-only) only the process peak so far is reported.
 */
#include "bench.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#ifdef __GLIBC__
#include <malloc.h>
#endif

#include "bsp.h"
#include "formfactor.h"
#include "luxel.h"
#include "genlevel.h"
#include "obj.h"
#include "patch.h"
#include "portal.h"
#include "pvs.h"
#include "rad.h"
#include "bake.h"
#include "rb.h"
#include "rng.h"
#include "scene.h"
#include "threads.h"
#include "trace.h"

#define BAKE_LEVEL_PATCH 2.0        /* patch size on generated levels: a quarter of an 8-unit room */
#define BAKE_PATCHES_PER_POLY 6.6   /* first guess at that patch size (measured 6.4-6.7) */
#define BAKE_SIZING_TRIES 4
#define BAKE_SIZING_TOL 0.08        /* patch count within 8% of the size asked for */
#define BAKE_BATCH 256              /* receivers per trace_occluded_many call, as rad.c */
#define BAKE_R1 1e-2                /* the residuals timed; the slope is at BAKE_R1 */
#define BAKE_R2 1e-3

/* The targets (docs: the product's goals). */
#define TARGET_CORNELL_S 2.0        /* Cornell box, default settings, to 1e-3, 2 cores */
#define TARGET_BYTES_PER_PATCH 256  /* solver + patch storage, besides the PVS */
#define TARGET_SHOOT_VS_RAW 0.8     /* shooting loop rays/s over raw trace rays/s */

/* ---- one prepared scene ---------------------------------------------------- */

typedef struct bbake_scene {
    const char *name;
    int is_level;
    int want;           /* patch count asked for (levels) */
    bake_t *bk;         /* owns what the shorthands below point to */
    scene_t *s;
    bsp_t *b;
    portal_set_t *portals;
    pvs_t *pvs;
    patch_set_t *ps;
    tracer_t *t;
    rad_scene_t *rs;
    double patch_size;
    double setup_s, pvs_s;
} bbake_scene_t;

static void bbake_scene_free(bbake_scene_t *sc)
{
    bake_free(sc->bk);
    memset(sc, 0, sizeof *sc);
}

/* The bake of scene (taken) at sc->patch_size, prepared up to `until`;
 * the shorthands follow. Returns 0, or -1 with err set. */
static int bbake_prepare(bench_t *B, bbake_scene_t *sc, scene_t *scene, bake_phase_t until, rb_err_t *err)
{
    if (!sc->bk) {
        bake_opts_t o = {.patch_size = sc->patch_size, .trace = trace_default_backend(), .threads = B->o.threads};
        sc->bk = bake_new(scene, &o);
    }
    int rc = bake_prepare(sc->bk, until, err);
    sc->s = sc->bk->scene;
    sc->b = sc->bk->bsp;
    sc->portals = sc->bk->portals;
    sc->pvs = sc->bk->pvs;
    sc->ps = sc->bk->patches;
    sc->t = sc->bk->tracer;
    sc->rs = sc->bk->rs;
    sc->pvs_s = sc->bk->t.pvs;
    return rc < 0 ? -1 : 0;
}

/* The Cornell box as `radbake bake` loads it, default patch size. */
static int bbake_cornell(bench_t *B, bbake_scene_t *sc, const char *path, rb_err_t *err)
{
    double t0 = rb_now();
    scene_t *s = scene_new();
    /* Finished here: the default patch size follows from its bounds. */
    if (obj_load(s, path, err) < 0 || scene_finish(s, err) < 0) {
        scene_free(s);
        return -1;
    }
    /* The default size, a quarter of the patches in quick mode: see bench_bake. */
    sc->patch_size = patch_default_size(s) * (B->o.quick ? 2 : 1);
    int rc = bbake_prepare(B, sc, s, BAKE_READY, err);
    sc->setup_s = rb_now() - t0;
    return rc;
}

/* A generated level with about `want` patches of BAKE_LEVEL_PATCH: grown
 * from a first guess, re-sized by the ratio missed (the count is not
 * linear in the polygons for tiny levels). */
static int bbake_level(bench_t *B, bbake_scene_t *sc, int want, rb_err_t *err)
{
    double t0 = rb_now();
    double polys = fmax(40, want / BAKE_PATCHES_PER_POLY);
    sc->patch_size = BAKE_LEVEL_PATCH;
    sc->want = want;
    for (int tries = 0; tries < BAKE_SIZING_TRIES; tries++) {
        bake_free(sc->bk);
        sc->bk = NULL;
        scene_t *s = scene_new();
        genlevel_opts_t go = {.target_polys = (int)fmin(polys, 2e7), .seed = B->o.seed};
        if (genlevel_build(s, &go, err) < 0) {
            scene_free(s);
            return -1;
        }
        if (bbake_prepare(B, sc, s, BAKE_PATCHES, err) < 0)
            return -1;
        double miss = (double)sc->ps->n / want;
        if (fabs(miss - 1) <= BAKE_SIZING_TOL || sc->ps->n == 0)
            break;
        polys = fmax(40, polys / miss);
    }
    int rc = bbake_prepare(B, sc, NULL, BAKE_READY, err);
    sc->setup_s = rb_now() - t0;
    return rc;
}

/* ---- solving ------------------------------------------------------------------ */

typedef struct bbake_prog {
    double to[2];   /* elapsed when the residual first fell below BAKE_R1, BAKE_R2; NAN before */
} bbake_prog_t;

static int bbake_progress(void *ud, int iteration, double residual, uint64_t rays, double elapsed)
{
    bbake_prog_t *p = ud;
    if (residual < BAKE_R1 && isnan(p->to[0]))
        p->to[0] = elapsed;
    if (residual < BAKE_R2 && isnan(p->to[1]))
        p->to[1] = elapsed;
    return 0;
}

/* The medians of one thread count's runs. */
typedef struct bbake_result {
    int threads;
    int runs;
    double solve_s, to[2];  /* to[k] NAN: not reached */
    double rays, iterations, residual;
    int why;
    int varied;             /* rays or iterations differed between runs */
    double threshold;
    int cap;                /* max_iterations used (0: none) */
} bbake_result_t;

static void bbake_solve(const bench_t *B, const bbake_scene_t *sc, int threads, double threshold, int cap,
                        bbake_result_t *r)
{
    double ts[BENCH_MAX_RUNS], t1[BENCH_MAX_RUNS], t2[BENCH_MAX_RUNS];
    rad_opts_t o = rad_opts_default();
    o.threads = threads;
    o.threshold = threshold;
    o.max_iterations = cap;
    memset(r, 0, sizeof *r);
    r->threads = threads;
    r->threshold = threshold;
    r->cap = cap;
    int n = 0, reach[2] = {1, 1};
    while (bench_more_budget(B, ts, n, B->o.bake_budget)) {
        rad_state_t *st = rad_state_new(sc->rs);
        bbake_prog_t p = {{NAN, NAN}};
        double r0 = rad_residual(st);
        if (r0 < BAKE_R1)
            p.to[0] = 0;
        if (r0 < BAKE_R2)
            p.to[1] = 0;
        double t0 = rb_now();
        int why = rad_solve(sc->rs, st, &o, bbake_progress, &p);
        ts[n] = rb_now() - t0;
        t1[n] = p.to[0];
        t2[n] = p.to[1];
        reach[0] &= !isnan(p.to[0]);
        reach[1] &= !isnan(p.to[1]);
        if (n > 0 && ((double)st->rays != r->rays || st->iteration != r->iterations))
            r->varied = 1;
        r->rays = (double)st->rays;
        r->iterations = st->iteration;
        r->residual = rad_residual(st);
        r->why = why;
        rad_state_free(st);
        n++;
    }
    r->runs = n;
    r->solve_s = bench_median(ts, n);
    r->to[0] = reach[0] ? bench_median(t1, n) : NAN;
    r->to[1] = reach[1] ? bench_median(t2, n) : NAN;
}

/* ---- the raw trace reference --------------------------------------------------- */

typedef struct bbake_rays {
    int K;              /* sample points per shooter (vis_rays) */
    int nshooters, cap_shooters;
    int *first;         /* CSR over shooters: receivers recv[first[k] .. first[k + 1]) */
    int *recv;
    int nrecv, cap_recv;
    vec3_t *samples;    /* K per shooter */
    int cap_samples;
    uint64_t nrays;
} bbake_rays_t;

static void bbake_rays_free(bbake_rays_t *g)
{
    free(g->first);
    free(g->recv);
    free(g->samples);
}

/* The solver's ray pattern (see the file comment), about `want` rays. */
static void bbake_make_rays(const bbake_scene_t *sc, int want, unsigned seed, bbake_rays_t *g)
{
    const patch_set_t *ps = sc->ps;
    const bsp_t *b = sc->b;
    memset(g, 0, sizeof *g);
    g->K = rad_opts_default().vis_rays;
    int cap_first = 0;
    rb_grow(&g->first, &cap_first, 1, sizeof *g->first);
    g->first[0] = 0;
    if (ps->n == 0)
        return;
    uint8_t *row = rb_malloc((size_t)sc->pvs->row_bytes);
    uint64_t key = rng_hash(seed, 0xBA4E, (uint64_t)ps->n, 0, 0);
    double eps = b->eps;
    /* Give up after many shooters that see nothing (a degenerate scene). */
    for (uint64_t draw = 0; g->nrays < (uint64_t)want && draw < 100000 + 10 * (uint64_t)ps->n; draw++) {
        int s = (int)(rng_at(key, draw) % (uint64_t)ps->n);
        const patch_t *P = &ps->p[s];
        const vec3_t *pts = &ps->pts[P->first];
        double ds = v3_dot(P->n, P->c);
        int before = g->nrecv;
        pvs_row(sc->pvs, P->leaf, row);
        for (int v = 0; v < b->nleaves; v++) {
            if (v != P->leaf && !(row[v >> 3] >> (v & 7) & 1))
                continue;
            for (int i = ps->leaf_first[v]; i < ps->leaf_first[v + 1]; i++) {
                const patch_t *R = &ps->p[i];
                if (i == s || v3_dot(P->n, R->c) - ds <= eps)
                    continue;
                /* Some of the shooter above the receiver's horizon: where
                 * its form factor is not 0. */
                int faces = 0;
                for (int k = 0; k < P->npts && !faces; k++)
                    faces = v3_dot(R->n, v3_sub(pts[k], R->c)) > eps;
                if (!faces)
                    continue;
                rb_grow(&g->recv, &g->cap_recv, g->nrecv + 1, sizeof *g->recv);
                g->recv[g->nrecv++] = i;
            }
        }
        if (g->nrecv == before)
            continue;
        rb_grow(&g->first, &cap_first, g->nshooters + 2, sizeof *g->first);
        rb_grow(&g->samples, &g->cap_samples, (g->nshooters + 1) * g->K, sizeof *g->samples);
        ff_sample_polygon(pts, P->npts, g->K, rng_hash(seed, draw, (uint64_t)s, 1, 1),
                          &g->samples[(size_t)g->nshooters * (size_t)g->K]);
        g->nshooters++;
        g->first[g->nshooters] = g->nrecv;
        g->nrays += (uint64_t)(g->nrecv - before) * (uint64_t)g->K;
    }
    free(row);
}

typedef struct bbake_trace_job {
    const bbake_scene_t *sc;
    const bbake_rays_t *g;
    uint8_t (*out)[BAKE_BATCH];   /* per thread */
    vec3_t (*tgt)[BAKE_BATCH];    /* per thread */
    uint64_t *blocked;            /* per shooter */
} bbake_trace_job_t;

static void bbake_trace_shooter(void *ud, int index, int thread)
{
    bbake_trace_job_t *j = ud;
    const bbake_rays_t *g = j->g;
    const patch_t *p = j->sc->ps->p;
    uint8_t *out = j->out[thread];
    vec3_t *tgt = j->tgt[thread];
    uint64_t blocked = 0;
    for (int a = g->first[index]; a < g->first[index + 1]; a += BAKE_BATCH) {
        int m = RB_MIN(BAKE_BATCH, g->first[index + 1] - a);
        for (int i = 0; i < m; i++)
            tgt[i] = p[g->recv[a + i]].c;
        for (int k = 0; k < g->K; k++) {
            trace_occluded_many(j->sc->t, g->samples[(size_t)index * (size_t)g->K + (size_t)k], tgt, m, out);
            for (int i = 0; i < m; i++)
                blocked += out[i] != 0;
        }
    }
    j->blocked[index] = blocked;
}

/* Median raw rays/s on `threads` threads; *blocked_frac the blocked share. */
static double bbake_raw_rate(const bench_t *B, const bbake_scene_t *sc, const bbake_rays_t *g, int threads,
                             int *runs, double *blocked_frac)
{
    int nt = threads_count(threads);
    bbake_trace_job_t j = {sc, g, rb_malloc((size_t)nt * sizeof *j.out), rb_malloc((size_t)nt * sizeof *j.tgt),
                           rb_calloc((size_t)RB_MAX(g->nshooters, 1), sizeof *j.blocked)};
    double tm[BENCH_MAX_RUNS];
    int n = 0;
    while (bench_more_budget(B, tm, n, B->o.bake_budget)) {
        double t0 = rb_now();
        threads_run(g->nshooters, nt, bbake_trace_shooter, &j);
        tm[n++] = rb_now() - t0;
    }
    uint64_t blocked = 0;
    for (int i = 0; i < g->nshooters; i++)
        blocked += j.blocked[i];
    *blocked_frac = g->nrays ? (double)blocked / (double)g->nrays : 0;
    *runs = n;
    free(j.out);
    free(j.tgt);
    free(j.blocked);
    double t = bench_median(tm, n);
    return t > 0 && g->nrays > 0 ? (double)g->nrays / t : NAN;
}

/* ---- memory ------------------------------------------------------------------- */

/* A "Field:  N kB" line of /proc/self/status in bytes, or 0. */
static size_t bbake_status_bytes(const char *field)
{
    FILE *f = fopen("/proc/self/status", "r");
    if (!f)
        return 0;
    char line[256];
    size_t len = strlen(field), v = 0;
    while (fgets(line, sizeof line, f))
        if (!strncmp(line, field, len) && line[len] == ':') {
            v = (size_t)strtoull(line + len + 1, NULL, 10) * 1024u;
            break;
        }
    fclose(f);
    return v;
}

/* Reset the high-water mark (Linux >= 4.0). Returns 0 or -1. */
static int bbake_reset_peak(void)
{
#ifdef __GLIBC__
    malloc_trim(0); /* return what earlier scenes freed, so the baseline is ours */
#endif
    FILE *f = fopen("/proc/self/clear_refs", "w");
    if (!f)
        return -1;
    int ok = fputs("5", f) >= 0;
    ok &= fclose(f) == 0;
    return ok && bbake_status_bytes("VmHWM") > 0 ? 0 : -1;
}

/* ---- rows ------------------------------------------------------------------------ */

/* The rows of one thread count's solve; raw is the raw rate (NAN: none). */
static void bbake_rows(bench_t *B, const bbake_scene_t *sc, const bbake_result_t *r, const char *suffix,
                       double raw, int raw_runs)
{
    char m[64], note[512], base[128], target[32];
    int is_all = strcmp(suffix, "1t") != 0;
    if (r->runs < B->o.runs)
        snprintf(base, sizeof base, "%d of %d runs (--bake-budget %g s)", r->runs, B->o.runs, B->o.bake_budget);
    else
        base[0] = 0;
    char how[128];
    if (r->cap)
        snprintf(how, sizeof how, "capped at %d iterations (> %d patches)", r->cap, B->o.bake_cap_patches);
    else if (r->threshold != BAKE_R2)
        snprintf(how, sizeof how, "solved to %g only (> %d patches)", r->threshold, B->o.bake_full_patches);
    else
        how[0] = 0;

    snprintf(m, sizeof m, "bake_solve_s_%s", suffix);
    snprintf(note, sizeof note, "%d thread%s%s%s%s%s%s", r->threads, r->threads == 1 ? "" : "s",
             how[0] ? "; " : "", how, base[0] ? "; " : "", base,
             r->varied ? "; rays or iterations varied between runs" : "");
    bench_row(B, m, r->solve_s, "s", r->runs, note);
    snprintf(m, sizeof m, "bake_iterations_%s", suffix);
    snprintf(note, sizeof note, "%s, residual %.3g",
             r->why == RAD_CONVERGED ? "converged" : r->why == RAD_MAX_ITERATIONS ? "iteration cap" : "stopped",
             r->residual);
    bench_row(B, m, r->iterations, "", r->runs, note);
    snprintf(m, sizeof m, "bake_rays_%s", suffix);
    bench_row(B, m, r->rays, "rays", r->runs, "visibility rays traced");
    snprintf(m, sizeof m, "bake_rays_per_s_%s", suffix);
    bench_row(B, m, r->solve_s > 0 ? r->rays / r->solve_s : NAN, "rays/s", r->runs, "rays / median solve time");
    static const double res[2] = {BAKE_R1, BAKE_R2};
    static const char *res_name[2] = {"1e-2", "1e-3"};
    for (int k = 0; k < 2; k++) {
        snprintf(m, sizeof m, "bake_to_%s_s_%s", res_name[k], suffix);
        if (isnan(r->to[k]))
            snprintf(note, sizeof note, "not reached (%s)", how[0] ? how : "solve ended first");
        else
            snprintf(note, sizeof note, "first iteration with residual < %g", res[k]);
        int cornell_goal = !sc->is_level && k == 1 && is_all;
        if (cornell_goal) {
            int judged = B->nthreads == 2 && !B->o.quick;
            if (!judged && !isnan(r->to[k]))
                snprintf(note, sizeof note, "target is for the default patch size on 2 cores%s",
                         B->o.quick ? " (--quick doubles the patch size)" : "");
            bench_row_target(B, m, r->to[k], "s", r->runs, "< 2 s on 2 cores", TARGET_CORNELL_S, 0, judged, note);
        } else {
            bench_row(B, m, r->to[k], "s", r->runs, note);
        }
    }
    double rate = r->solve_s > 0 ? r->rays / r->solve_s : NAN;
    snprintf(m, sizeof m, "bake_raw_per_s_%s", suffix);
    snprintf(note, sizeof note, "raw %s trace_occluded_many on the solver's ray pattern",
             trace_backend_name(trace_default_backend()));
    bench_row(B, m, raw, "rays/s", raw_runs, note);
    snprintf(m, sizeof m, "bake_shoot_vs_raw_%s", suffix);
    snprintf(target, sizeof target, ">= %.2f", TARGET_SHOOT_VS_RAW);
    bench_row_target(B, m, rate / raw, "ratio", r->runs, target, TARGET_SHOOT_VS_RAW, 1, !isnan(raw),
                     "solver rays/s over raw rays/s");
}

/* ---- one scene ------------------------------------------------------------------ */

/* The luxel phase on a solved copy (bench_luxel.c): the bake's default
 * luxel and gather, then its rays against the raw trace. */
static void bbake_luxels(bench_t *B, const bbake_scene_t *sc)
{
    rad_state_t *st = rad_state_new(sc->rs);
    rad_opts_t ro = rad_opts_default();
    ro.threads = B->o.threads;
    rad_solve(sc->rs, st, &ro, NULL, NULL);
    bench_luxel_in_t in = {.s = sc->s, .b = sc->b, .pvs = sc->pvs, .ps = sc->ps, .t = sc->t,
                           .radiance = st->radiance, .luxel_size = sc->patch_size / LUXEL_DEFAULT_DIV};
    luxel_opts_t lo = {.threads = B->o.threads, .seed = 1, .gather = LUXEL_GATHER, .extra = 1};
    bench_luxel_run_t r;
    if (bench_luxel(B, &in, &lo, "luxel", &r) == 0)
        bench_luxel_rays(B, &in, &lo, &r);
    rad_state_free(st);
}

typedef struct bbake_point {
    double patches, t_all, t_1t;  /* times to BAKE_R1; NAN if not reached */
} bbake_point_t;

static void bbake_scene(bench_t *B, bbake_scene_t *sc, int peak_ok, size_t rss0, bbake_point_t *pt)
{
    /* The setup's peak, then a fresh mark for the solves. */
    size_t setup_peak = peak_ok ? bbake_status_bytes("VmHWM") : 0;
    peak_ok = peak_ok && bbake_reset_peak() == 0; /* trims what the setup freed first */
    size_t rss1 = bbake_status_bytes("VmRSS");
    const patch_set_t *ps = sc->ps;
    char note[320];
    B->scene = sc->name;
    B->polys = sc->s->npolys;
    if (sc->is_level) {
        snprintf(note, sizeof note, "wanted ~%d; patch size %g on 8-unit rooms", sc->want, sc->patch_size);
        bench_row(B, "bake_patches", ps->n, "", 1, note);
    } else {
        snprintf(note, sizeof note, "patch size %.4g (%s)", sc->patch_size,
                 B->o.quick ? "--quick: twice the default" : "the default: 4% of the diagonal");
        bench_row(B, "bake_patches", ps->n, "", 1, note);
    }
    bench_row(B, "bake_leaves", sc->b->nleaves, "", 1, NULL);
    snprintf(note, sizeof note, "scene, BSP, patches, portals, PVS (%.3g s), tracer, rad_prepare", sc->pvs_s);
    bench_row(B, "bake_setup_s", sc->setup_s, "s", 1, note);

    /* Bytes per patch: what grows with the patch count. */
    double n = RB_MAX(ps->n, 1);
    double solver = (double)rad_bytes_per_patch(), storage = (double)patch_memory(ps) / n;
    bench_row(B, "bake_solver_bytes_per_patch", solver, "B/patch", 1, "rad_bytes_per_patch: state + one delta");
    bench_row(B, "bake_patch_bytes_per_patch", storage, "B/patch", 1, "patch_memory / patches");
    snprintf(note, sizeof note, "%.0f solver + %.1f patch storage (%zu patch_t + %.2f points x %zu, the rest "
             "growth slack)", solver, storage, sizeof(patch_t), (double)ps->npts / n, sizeof(vec3_t));
    bench_row_target(B, "bake_bytes_per_patch", solver + storage, "B/patch", 1, "<= 256 w/o PVS",
                     TARGET_BYTES_PER_PATCH, 0, 1, note);
    bench_row(B, "bake_pvs_bytes_per_patch", (double)(pvs_memory(sc->pvs) + rad_scene_memory(sc->rs)) / n,
              "B/patch", 1, "PVS rows + the solver's per-leaf ranges (not counted above)");

    /* The policy for this size (the Cornell box is always solved fully). */
    int full = !sc->is_level || ps->n <= B->o.bake_full_patches;
    int capped = sc->is_level && ps->n > B->o.bake_cap_patches;
    double threshold = full ? BAKE_R2 : BAKE_R1;

    bbake_result_t all, one;
    bbake_solve(B, sc, B->nthreads, threshold, 0, &all);
    if (B->nthreads > 1)
        bbake_solve(B, sc, 1, threshold, capped ? B->o.bake_cap : 0, &one);
    else
        one = all;
    /* The solves' peak, before the raw reference allocates its ray set. */
    size_t solve_peak = peak_ok ? bbake_status_bytes("VmHWM") : 0;

    bbake_rays_t g;
    bbake_make_rays(sc, B->o.bake_rays, B->o.seed, &g);
    int raw_runs[2];
    double blocked;
    double raw1 = bbake_raw_rate(B, sc, &g, 1, &raw_runs[0], &blocked);
    double rawn = B->nthreads > 1 ? bbake_raw_rate(B, sc, &g, B->nthreads, &raw_runs[1], &blocked) : raw1;
    if (B->nthreads == 1)
        raw_runs[1] = raw_runs[0];
    snprintf(note, sizeof note, "from %d random shooters, %d points each, %.3f blocked", g.nshooters, g.K, blocked);
    bench_row(B, "bake_raw_rays", (double)g.nrays, "rays", 1, note);
    bbake_rows(B, sc, &one, "1t", raw1, raw_runs[0]);
    bbake_rows(B, sc, &all, "all_threads", rawn, raw_runs[1]);
    bbake_rays_free(&g);

    /* The solver promises the same rays whatever the thread count. */
    if (!one.cap && (one.rays != all.rays || one.iterations != all.iterations)) {
        snprintf(note, sizeof note, "1 thread: %.0f rays, %.0f iterations; %d threads: %.0f, %.0f", one.rays,
                 one.iterations, all.threads, all.rays, all.iterations);
        bench_row(B, "bake_thread_mismatch", 1, "", 1, note);
        B->failures++;
    }
    if (peak_ok) {
        size_t peak = RB_MAX(setup_peak, RB_MAX(solve_peak, bbake_status_bytes("VmHWM")));
        snprintf(note, sizeof note, "this scene's peak (high-water mark reset before it); %.1f MiB resident before",
                 rss0 / (1024.0 * 1024.0));
        bench_row(B, "bake_peak_rss", (double)peak, "bytes", 1, note);
        bench_row(B, "bake_setup_peak_delta", (double)(setup_peak > rss0 ? setup_peak - rss0 : 0), "bytes", 1,
                  "setup's peak (level, BSP, portals, PVS, patches, tracer) minus the RSS before it");
        snprintf(note, sizeof note, "the solves' peak minus the RSS after setup (%.1f MiB)",
                 rss1 / (1024.0 * 1024.0));
        double solve_delta = (double)(solve_peak > rss1 ? solve_peak - rss1 : 0);
        bench_row(B, "bake_solve_peak_delta", solve_delta, "bytes", 1, note);
        bench_row(B, "bake_solve_peak_per_patch", solve_delta / n, "B/patch", 1,
                  "the same per patch: compare bake_solver_bytes_per_patch (page-granular, coarse when small)");
    } else {
        bench_row(B, "bake_peak_rss", (double)rb_peak_rss(), "bytes", 1,
                  "process peak so far (high-water mark reset unavailable)");
    }
    if (!sc->is_level)
        bbake_luxels(B, sc);
    pt->patches = ps->n;
    pt->t_all = all.to[0];
    pt->t_1t = one.to[0];
}

/* ---- scaling and summary ---------------------------------------------------------- */

/* Least-squares slope of log t against log patches over the points that
 * reached BAKE_R1; NAN with fewer than two distinct sizes. */
static double bbake_slope(const bbake_point_t *pt, int n, int one_thread, int *used, double *lo, double *hi)
{
    double sx = 0, sy = 0, sxx = 0, sxy = 0;
    int m = 0;
    *lo = INFINITY;
    *hi = 0;
    for (int i = 0; i < n; i++) {
        double t = one_thread ? pt[i].t_1t : pt[i].t_all;
        if (isnan(t) || !(t > 0) || !(pt[i].patches > 0))
            continue;
        double x = log(pt[i].patches), y = log(t);
        sx += x;
        sy += y;
        sxx += x * x;
        sxy += x * y;
        m++;
        *lo = fmin(*lo, pt[i].patches);
        *hi = fmax(*hi, pt[i].patches);
    }
    *used = m;
    double var = m * sxx - sx * sx;
    return m >= 2 && var > 1e-12 * m * sxx ? (m * sxy - sx * sy) / var : NAN;
}

static void bbake_slope_rows(bench_t *B, const bbake_point_t *pt, int n)
{
    B->scene = "bake-scaling";
    B->polys = 0;
    for (int one = 1; one >= 0; one--) {
        int used;
        double lo, hi, k = bbake_slope(pt, n, one, &used, &lo, &hi);
        char note[320];
        if (used >= 2)
            snprintf(note, sizeof note, "log-log least squares of the time to 1e-2 over %d levels, %.0f-%.0f patches "
                     "(1 = linear)", used, lo, hi);
        else
            snprintf(note, sizeof note, "needs two levels that reach 1e-2 (%d did)", used);
        bench_row(B, one ? "bake_slope_1t" : "bake_slope_all_threads", k, "", used, note);
    }
}

static void bbake_summary(const bench_t *B, char names[][32], int nscenes)
{
    printf("\nbake summary (s; M rays/s; shoot/raw = solver rays/s over raw trace rays/s)\n");
    printf("%-14s %7s %8s %8s %8s %8s %7s %7s %6s %6s %6s %8s\n", "scene", "patches", "solve", "to 1e-2",
           "to 1e-3", "1t s", "Mr/s 1t", "Mr/s n", "s/r 1t", "s/r n", "B/pat", "peak MiB");
    static const struct {
        const char *measure;
        double scale;
        const char *fmt;
        int width;
    } col[] = {
        {"bake_patches", 1, "%.0f", 7},
        {"bake_solve_s_all_threads", 1, "%.3f", 8},
        {"bake_to_1e-2_s_all_threads", 1, "%.3f", 8},
        {"bake_to_1e-3_s_all_threads", 1, "%.3f", 8},
        {"bake_solve_s_1t", 1, "%.3f", 8},
        {"bake_rays_per_s_1t", 1e-6, "%.2f", 7},
        {"bake_rays_per_s_all_threads", 1e-6, "%.2f", 7},
        {"bake_shoot_vs_raw_1t", 1, "%.2f", 6},
        {"bake_shoot_vs_raw_all_threads", 1, "%.2f", 6},
        {"bake_bytes_per_patch", 1, "%.0f", 6},
        {"bake_peak_rss", 1.0 / (1024 * 1024), "%.1f", 8},
    };
    for (int i = 0; i < nscenes; i++) {
        printf("%-14s", names[i]);
        for (size_t c = 0; c < RB_COUNTOF(col); c++) {
            const bench_row_t *r = bench_find(B, names[i], col[c].measure);
            char buf[64];
            if (r)
                snprintf(buf, sizeof buf, col[c].fmt, r->value * col[c].scale);
            else
                snprintf(buf, sizeof buf, "-");
            printf(" %*s", col[c].width, buf);
        }
        printf("\n");
    }
    const char *sl[2] = {"bake_slope_all_threads", "bake_slope_1t"};
    for (int k = 0; k < 2; k++) {
        const bench_row_t *r = bench_find(B, "bake-scaling", sl[k]);
        if (r)
            printf("%s %.3f (%s)\n", sl[k], r->value, r->note);
    }
}

/* ---- the whole bake part --------------------------------------------------------------- */

void bench_bake(bench_t *B, int with_cornell)
{
    const bench_opts_t *o = &B->o;
    printf("\nbake: %s tracer; levels: patch size %g, solved to 1e-3 up to %d patches, to 1e-2 above; "
           "1-thread solve capped at %d iterations above %d patches; --bake-budget %g s\n",
           trace_backend_name(trace_default_backend()), BAKE_LEVEL_PATCH, o->bake_full_patches, o->bake_cap,
           o->bake_cap_patches, o->bake_budget);
    printf("bake targets: Cornell box (default settings) to 1e-3 < %.0f s on 2 cores; <= %d bytes per patch "
           "besides the PVS; shooting loop >= %.0f%% of raw trace rays/s\n\n",
           TARGET_CORNELL_S, TARGET_BYTES_PER_PATCH, TARGET_SHOOT_VS_RAW * 100);
    bench_print_header();
    char names[BENCH_MAX_SIZES + 1][32];
    int nscenes = 0;
    bbake_point_t pts[BENCH_MAX_SIZES];
    int npts = 0;
    /* Smallest first: the Cornell box, then the levels by size. */
    int total = o->nbake_sizes + (with_cornell ? 1 : 0);
    for (int k = 0; k < total; k++) {
        int is_level = !with_cornell || k > 0;
        int want = is_level ? o->bake_sizes[k - (with_cornell ? 1 : 0)] : 0;
        bbake_scene_t sc;
        memset(&sc, 0, sizeof sc);
        if (is_level)
            snprintf(names[nscenes], sizeof names[nscenes], "bake-%d", want);
        else
            snprintf(names[nscenes], sizeof names[nscenes], "cornell");
        sc.name = names[nscenes];
        sc.is_level = is_level;
        int peak_ok = bbake_reset_peak() == 0;
        size_t rss0 = bbake_status_bytes("VmRSS");
        rb_err_t err = {{0}};
        int rc;
        if (is_level) {
            rc = bbake_level(B, &sc, want, &err);
        } else {
            char path[4096];
            snprintf(path, sizeof path, "%s/scenes/cornell/CornellBox-Original.obj", o->scenes_dir);
            rc = bbake_cornell(B, &sc, path, &err);
        }
        if (rc < 0) {
            char note[320];
            B->scene = sc.name;
            B->polys = sc.s ? sc.s->npolys : 0;
            snprintf(note, sizeof note, "%s: %s", is_level ? "failed" : "skipped", err.msg);
            bench_row(B, "bake_patches", NAN, "", 0, note);
            if (is_level)
                B->failures++;
            bbake_scene_free(&sc);
            continue;
        }
        bbake_point_t pt;
        bbake_scene(B, &sc, peak_ok, rss0, &pt);
        if (is_level)
            pts[npts++] = pt;
        nscenes++;
        bbake_scene_free(&sc);
    }
    bbake_slope_rows(B, pts, npts);
    bbake_summary(B, names, nscenes);
}
