/*
 * pathtrace.h - a brute-force Monte-Carlo path tracer of diffuse surfaces:
 * the independent reference the radiosity solver (common/rad.c) is
 * measured against. It shares no radiosity code (no patches, form
 * factors, PVS or fixed point); it reads the scene and asks a tracer for
 * first hits and occlusion, which is geometry, not light transport.
 *
 * Usage:
 *
 *     int *group = malloc(s->npolys * sizeof *group);
 *     int ng = pt_groups_by_face(s, group);       // or by material, or by hand
 *     pt_result_t *res = calloc(ng, sizeof *res);
 *     pt_opts_t o = pt_opts_default();
 *     o.samples = 1 << 16;
 *     if (pt_estimate(s, tracer, group, ng, &o, res, &err) < 0) ...
 *     // res[g].mean +- res[g].se: the mean outgoing radiance of group g
 *
 *     pt_point_t pt = {v3(0, 0, 0), 3};          // a point on polygon 3
 *     if (pt_points(s, tracer, &pt, 1, &o, res, &err) < 0) ...
 *     // res[0].mean +- res[0].se: the outgoing radiance at that point
 *
 * What is estimated. The mean over the area of a group of polygons (a
 * face, the pieces of a split face, every face of a material) of the
 * outgoing radiance of their front sides,
 *
 *     L(x) = Ke(x) + rho(x) / pi * integral over the hemisphere of L_in cos,
 *
 * per channel, in radbake's units (docs/formats.md: Ke is emitted
 * radiance, a point light's intensity is W/sr, irradiance I cos / d^2).
 * Surfaces are Lambertian and one-sided, as radbake's patches are: the
 * back of a polygon emits and reflects nothing, so a path that reaches one
 * ends there, and so does a path that leaves the scene.
 *
 * The estimator, per sample: a point uniform by area on the group (a
 * triangle of the polygons' fans chosen by area), then a path of
 * cosine-weighted bounces. At every vertex the direct light is taken by
 * next-event estimation: a point uniform by area over all emissive
 * polygons (one shadow ray, the geometry term cos cos' / d^2) and every
 * point light (one shadow ray each). Area emitters are also found by the
 * bounce rays; the two strategies are combined with the power heuristic
 * (PT_MIS, the default). Light sampling alone (PT_NEE, emission counted
 * only by next-event estimation) is correct too, but its variance is
 * infinite wherever an emitter meets a lit surface at an edge (a closed
 * furnace's corners): the geometry term's second moment grows as 1/delta^2
 * at distance delta from the edge. Bounce sampling alone (PT_BSDF) counts
 * emission only where the bounce rays hit it. The three are unbiased
 * estimates of the same quantity and the tests hold them to each other.
 * Paths are ended by Russian roulette after rr_depth bounces (survival
 * q = min(0.95, largest channel of the throughput), the survivors divided
 * by q: unbiased), and at max_depth vertices at the latest (a bias below
 * 0.99^max_depth of the answer, since Kd <= 0.99).
 *
 * Error: samples are independent and identically distributed, so the
 * standard error of a mean is sqrt(sample variance / n), per channel.
 *
 * Points (pt_points): the same path from a given point x instead of a
 * uniform one, estimating L(x) itself; the lightmap check
 * (tools/lmcheck.h) compares a bake with it point by point.
 *
 * Determinism: every random number is a pure function of (seed, group,
 * sample, vertex, dimension) (rng.h), or (seed, point, ...) for points. Samples are handed out to threads in
 * fixed blocks, each block accumulates into its own slot, and the blocks
 * are reduced in index order, so the result has the same bits whatever the
 * thread count or the schedule (only the timings change).
 *
 * Workload: per path vertex one bounce ray (first hit), one shadow ray to
 * an area emitter and one per point light; a path is on average about
 * 1 / (1 - rho) vertices long. Memory: a triangle and its cumulative
 * area (88 bytes) per polygon vertex, twice for emitters, and an
 * accumulator (80 bytes) per block of samples: about 4096 blocks in all,
 * or one per group when there are more groups than that.
 */
#ifndef RB_PATHTRACE_H
#define RB_PATHTRACE_H

#include <stdint.h>

#include "rb.h"
#include "scene.h"
#include "trace.h"
#include "vec.h"

#define PT_MAX_SAMPLES 2000000000 /* per group */
#define PT_MAX_DEPTH 100000

typedef enum pt_strategy {
    PT_MIS = 0,  /* light sampling and bounce hits, power heuristic */
    PT_NEE = 1,  /* light sampling only */
    PT_BSDF = 2  /* bounce hits only (point lights still by light sampling) */
} pt_strategy_t;

typedef struct pt_opts {
    int samples;            /* paths per group, 1..PT_MAX_SAMPLES */
    int threads;            /* 0: all cores */
    uint64_t seed;
    int rr_depth;           /* bounces before Russian roulette, >= 0 */
    int max_depth;          /* most vertices per path, 1..PT_MAX_DEPTH (1: emission + direct light) */
    pt_strategy_t strategy;
} pt_opts_t;

/* The defaults: 65536 samples, all cores, seed 1, Russian roulette after
 * 3 bounces, max_depth PT_MAX_DEPTH, PT_MIS. */
pt_opts_t pt_opts_default(void);

/* 0, or RB_EINVAL with err naming the bad field. */
int pt_opts_check(const pt_opts_t *o, rb_err_t *err);

typedef struct pt_result {
    vec3_t mean;         /* mean outgoing radiance over the group's area */
    vec3_t se;           /* standard error of mean, per channel */
    long long samples;   /* paths traced (0 for an empty group) */
    double area;         /* the group's area */
    double mean_vertices; /* path length: vertices per sample */
    uint64_t rays;       /* bounce and shadow rays traced */
    double time;         /* thread-seconds spent on the group */
} pt_result_t;

/* Estimate every group: group[i] (one per polygon of s, s->npolys entries)
 * is the group polygon i belongs to, in [0, ngroups), or -1 to leave it
 * out. out[0 .. ngroups) is filled; a group without polygons gets samples 0
 * and zeros. s and t are borrowed (t must trace s). Uses o->threads
 * threads. Returns 0, or RB_EINVAL (bad options or a group index out of
 * range; out untouched) with err set. */
int pt_estimate(const scene_t *s, const tracer_t *t, const int *group, int ngroups, const pt_opts_t *o,
                pt_result_t *out, rb_err_t *err);

/* Points. The outgoing radiance L(x) of the front side of polygon poly at
 * x itself (not a mean over an area), by the same paths as a group's
 * samples: each sample is a path starting at x, so Ke(x) is exact and
 * the rest is next-event estimation + the chosen strategy at every
 * vertex. x should lie on the polygon (a point off it is traced as if it
 * were on the polygon's plane there: the caller validates); it is
 * projected onto the plane first. */
typedef struct pt_point {
    vec3_t x;
    int poly; /* index into s->polys */
} pt_point_t;

/* Estimate pts[0 .. n): out[i] gets point i's radiance, its standard
 * error and the work counters (area 0). Random numbers are a pure
 * function of (seed, point index, sample, vertex, dimension), streams
 * apart from pt_estimate's; samples are cut into blocks and reduced in
 * order as for groups, so the bits do not depend on the threads. s, t and
 * pts are borrowed. Returns 0, or RB_EINVAL (bad options, a polygon index
 * out of range, coordinates not finite; out untouched) with err naming
 * the point. */
int pt_points(const scene_t *s, const tracer_t *t, const pt_point_t *pts, int n, const pt_opts_t *o,
              pt_result_t *out, rb_err_t *err);

/* Groups for pt_estimate. By face: the input face (s->poly_face) so that
 * the pieces of a split face are one group; by material: the material
 * index. Fill group[0 .. s->npolys) and return the group count. */
int pt_groups_by_face(const scene_t *s, int *group);
int pt_groups_by_material(const scene_t *s, int *group);

/* Load the OBJ at path into s as radbake does, then the point lights of
 * lights[0..n) ("X,Y,Z,R,G,B", --light), then scene_finish: the scene both
 * tools measure. Returns 0 or a negative RB_E* code with err set. */
int pt_load_obj(scene_t *s, const char *path, const char *const *lights, int n, rb_err_t *err);

#endif
