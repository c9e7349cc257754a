/*
 * luxel.c - the luxel phase (luxel.h): the bounce field per patch, then
 * every texel lit through the lightmap's shade hook.
 *
 * Workload: per patch LUXEL_PATCH_SAMPLES direct estimates, per luxel
 * extra^2 of them (each a shadow ray per light in the PVS plus the emitter
 * samples). Memory: one vec3 per patch and one direct scratch per thread.
 */
#include "luxel.h"

#include "direct.h"
#include "lmpart.h"
#include "rng.h"
#include "threads.h"

#include <math.h>
#include <sched.h>
#include <stdlib.h>
#include <string.h>

#define LUXEL__PURPOSE_PATCH 0x6c757870u /* "luxp": a patch's direct estimate */
#define LUXEL__PURPOSE_TEXEL 0x6c757874u /* "luxt": a texel's */
#define LUXEL__PURPOSE_GATHER 0x6c757867u /* "luxg": a texel's final gather */
#define LUXEL__PURPOSE_DIRT 0x6c757864u   /* "luxd": a texel's dirt rays */
#define LUXEL__PURPOSE_NODE 0x6c75786eu   /* "luxn": a gather node's probes and rays */
/* A luxel interpolates its nodes' gathers only where they agree: their
 * weighted gathers (grey) spread by at most this fraction of their mean. */
#define LUXEL__NODE_SPREAD 0.25
#define LUXEL__GATHER_BATCH 256 /* gather rays traced per trace_first_hit_many */
#define LUXEL__MAX_NODES (1L << 28) /* 18 GB of nodes: beyond any atlas's luxels */

/* A patch by the grid cell of its centroid on its polygon's plane
 * (patch.h: cells of ps->size in patch_basis), for the gather's hits. */
typedef struct luxel__cell {
    int poly;
    long i, j;
    int patch;
} luxel__cell_t;

/* One node of the gather (luxel.h): where it sits (lifted off its
 * polygon), its leaf, and what it found. */
typedef struct luxel__node {
    vec3_t o;
    vec3_t g;     /* the gather, where w > 0 */
    float w;      /* the gather's weight: min(1, 4 x closure) */
    int leaf;     /* -1 without a tree */
    int ok;       /* 0: in solid space, never used */
    uint32_t rays; /* its probes and gather */
} luxel__node_t;

/* What one chart's luxels cost and did (per chart, not per thread, so that
 * a chart lit elsewhere brings its own: lmpart.h). */
typedef struct luxel__pc {
    uint64_t rays;
    long samples, gathered, gathered_self;
} luxel__pc_t;

typedef struct luxel__ctx {
    const scene_t *s;
    const patch_set_t *ps;
    const vec3_t *radiance;
    const direct_t *d;
    direct_scratch_t **sc; /* per thread */
    uint64_t *rays;        /* per thread: the patches' direct estimates */
    int nthreads;
    luxel__pc_t *pc;       /* per chart (lightmap_luxel_t.chart) */
    vec3_t *bounce;        /* per patch: q_bounce */
    uint64_t seed;
    const tracer_t *t;
    luxel__cell_t *cells;  /* every patch, sorted by (poly, i, j) */
    int *poly_first;       /* per polygon + 1: its range of cells */
    vec3_t *reflected;     /* per patch: L - Ke, what a gather ray brings back */
    int *hot;              /* the patches the gather samples directly (luxel.h), by polygon */
    int nhot;
    int *hot_first;        /* per polygon + 1: its range of hot */
    uint8_t *is_hot;       /* per patch: 1 if in hot */
    double far, lift, near;
    int gather_side;       /* strata a side; 0: no gather (the bounce interpolated) */
    int incident;          /* luxel_opts_t.incident */
    atomic_long *progress;
    vec3_t (*normal_at)(void *ud, int poly, vec3_t p); /* luxel_opts_t's */
    void *normal_ud;
    const dirt_opts_t *dirt;   /* NULL: no luxel computes its occlusion */
    const uint8_t *dirt_off;
    const bsp_t *b;
    vec3_t (*basis)[2];    /* per polygon: patch_basis of its normal (u, v), asked per gather ray */
    /* The gather's nodes (luxel.h), when gather_side > 0 and step > 0:
     * polygon f's are node_first[f] .. node_first[f + 1], na x nb of them
     * (a fastest) from grid cell (a0, b0), spacing step world units. */
    double step;
    int *node_first;
    long *node_a0, *node_b0;
    int *node_na;
    luxel__node_t *nodes;
    int *node_poly;        /* per node: its polygon (for the parallel pass) */
    long nnodes;
    /* Per polygon, its nodes: 0 not computed, 1 being computed, 2 ready.
     * The parallel pass computes those of the charts lit here; a chart's
     * edge texels may read a neighbour's, computed then (same bits). */
    atomic_int *node_state;
    int *node_list;        /* the parallel pass's nodes */
    struct lmpart *part;
    int pass;
} luxel__ctx_t;

static int luxel__cell_cmp(const void *x, const void *y)
{
    const luxel__cell_t *a = x, *b = y;
    if (a->poly != b->poly)
        return a->poly < b->poly ? -1 : 1;
    if (a->i != b->i)
        return a->i < b->i ? -1 : 1;
    if (a->j != b->j)
        return a->j < b->j ? -1 : 1;
    return a->patch < b->patch ? -1 : a->patch > b->patch;
}

static void luxel__cell_of(const luxel__ctx_t *c, int poly, vec3_t p, long *i, long *j)
{
    vec3_t u = c->basis[poly][0], v = c->basis[poly][1];
    *i = (long)floor(v3_dot(p, u) / c->ps->size);
    *j = (long)floor(v3_dot(p, v) / c->ps->size);
}

/* The patch of polygon poly holding point p: the nearest centroid among
 * the patches of p's grid cell, else among all of the polygon's; -1 if
 * the polygon has none. */
static int luxel__patch_at(const luxel__ctx_t *c, int poly, vec3_t p)
{
    int lo = c->poly_first[poly], hi = c->poly_first[poly + 1];
    if (lo == hi)
        return -1;
    long i, j;
    luxel__cell_of(c, poly, p, &i, &j);
    int a = lo, b = hi;
    while (a < b) { /* the first cell not below (poly, i, j) */
        int m = a + (b - a) / 2;
        const luxel__cell_t *e = &c->cells[m];
        if (e->i < i || (e->i == i && e->j < j))
            a = m + 1;
        else
            b = m;
    }
    const luxel__cell_t *e = &c->cells[a];
    if (a < hi && e->i == i && e->j == j && (a + 1 == hi || e[1].i != i || e[1].j != j))
        return e->patch; /* the cell's one patch (uniform patches: every cell), chosen without its distance */
    int best = -1;
    double bd = INFINITY;
    for (int k = a; k < hi && c->cells[k].i == i && c->cells[k].j == j; k++) {
        double d = v3_dist(c->ps->p[c->cells[k].patch].c, p);
        if (d < bd)
            bd = d, best = c->cells[k].patch;
    }
    if (best < 0) /* no patch in that cell (an edge's rounding): the nearest of the polygon's */
        for (int m = lo; m < hi; m++) {
            double d = v3_dist(c->ps->p[c->cells[m].patch].c, p);
            if (d < bd)
                bd = d, best = c->cells[m].patch;
        }
    return best;
}

/* Where a luxel's rays leave from: its polygon's normal n and tangents
 * (patch_basis), and its point lifted off the face. */
typedef struct luxel__frame {
    vec3_t n, u, v, o;
} luxel__frame_t;

static luxel__frame_t luxel__frame(const luxel__ctx_t *c, int poly, vec3_t x)
{
    luxel__frame_t f;
    f.n = c->s->polys[poly].plane.n;
    f.u = c->basis[poly][0], f.v = c->basis[poly][1];
    f.o = v3_add(x, v3_scale(f.n, c->lift));
    return f;
}

/* cos and sin of `turns` full turns. libm's sincos was 5% of a .map
 * bake's profile, most of it its general range reduction: a turn reduces
 * exactly to an eighth of one (dyadic steps), and there Taylor series to
 * x^17 and x^18 are exact to below the last bit, so the result is
 * within about one ulp of libm's (E1M1's lightmaps keep their bytes:
 * the rays are handed to Embree in floats). */
static void luxel__cossin(double turns, double *co, double *si)
{
    double y = turns - nearbyint(turns);      /* [-1/2, 1/2] */
    double k = nearbyint(4 * y);              /* quarter turns: -2..2 */
    double x = 2 * M_PI * (y - 0.25 * k);     /* [-pi/4, pi/4] */
    double x2 = x * x;
    double s = x * (1 + x2 * (-1.0 / 6 + x2 * (1.0 / 120 + x2 * (-1.0 / 5040 + x2 * (1.0 / 362880 +
               x2 * (-1.0 / 39916800 + x2 * (1.0 / 6227020800 + x2 * (-1.0 / 1307674368000 +
               x2 * (1.0 / 355687428096000)))))))));
    double c = 1 + x2 * (-0.5 + x2 * (1.0 / 24 + x2 * (-1.0 / 720 + x2 * (1.0 / 40320 +
               x2 * (-1.0 / 3628800 + x2 * (1.0 / 479001600 + x2 * (-1.0 / 87178291200 +
               x2 * (1.0 / 20922789888000 + x2 * (-1.0 / 6402373705728000)))))))));
    switch (((int)k + 4) & 3) {
    case 0: *co = c, *si = s; break;
    case 1: *co = -s, *si = c; break;
    case 2: *co = -c, *si = -s; break;
    default: *co = s, *si = -c; break;
    }
}

/* The cosine-distributed direction of stratum (a, b) of side^2, jittered
 * by key: the unit square's cell mapped onto the hemisphere around n. */
static vec3_t luxel__dir(const luxel__frame_t *f, uint64_t key, int side, int a, int b)
{
    uint64_t k = (uint64_t)(a * side + b);
    double r1 = (a + rng_unit_at(key, 2 * k)) / side, r2 = (b + rng_unit_at(key, 2 * k + 1)) / side;
    double r = sqrt(r1), cp, sp;
    luxel__cossin(r2, &cp, &sp);
    return v3_add(v3_add(v3_scale(f->u, r * cp), v3_scale(f->v, r * sp)), v3_scale(f->n, sqrt(1 - r1)));
}

/* How much of the luxel's hemisphere is closed within c->near (a few
 * patch sizes): the fraction of LUXEL_PROBES^2 stratified cosine rays of
 * that length that are blocked. Where it is 0 nothing stands close enough
 * to shade the bounce below what the patches' kernel gives. */
static double luxel__closed(luxel__ctx_t *c, const luxel__frame_t *f, uint64_t key, uint64_t *rays)
{
    int hits = 0, side = LUXEL_PROBES;
    vec3_t b[LUXEL_PROBES * LUXEL_PROBES];
    uint8_t blocked[LUXEL_PROBES * LUXEL_PROBES];
    for (int k = 0; k < side * side; k++)
        b[k] = v3_add(f->o, v3_scale(luxel__dir(f, key, side, k / side, k % side), c->near));
    trace_occluded_many(c->t, f->o, b, side * side, blocked);
    for (int k = 0; k < side * side; k++)
        hits += blocked[k];
    *rays += (uint64_t)side * side;
    return (double)hits / (side * side);
}

/* Does p (on patch i's plane) lie within its outline (convex,
 * counter-clockwise about its normal)? */
static int luxel__inside(const luxel__ctx_t *c, int i, vec3_t p)
{
    const patch_t *P = &c->ps->p[i];
    const vec3_t *v = &c->ps->pts[P->first];
    for (int e = 0; e < P->npts; e++)
        if (v3_dot(v3_cross(v3_sub(v[(e + 1) % P->npts], v[e]), v3_sub(p, v[e])), P->n) < 0)
            return 0;
    return 1;
}

/* Does point p of polygon poly lie in one of its hot patches? By their
 * outlines, not by luxel__patch_at's nearest centroid: the direct
 * sampling of the hot patches covers their outlines, so the rays must
 * leave out exactly those, or the light near their edges would be
 * counted twice or not at all. */
static int luxel__in_hot(const luxel__ctx_t *c, int poly, vec3_t p)
{
    for (int k = c->hot_first[poly]; k < c->hot_first[poly + 1]; k++)
        if (luxel__inside(c, c->hot[k], p))
            return 1;
    return 0;
}

/* The patch of polygon poly holding p, which lies in none of its hot
 * patches: luxel__patch_at's, unless that is a hot one (its nearest
 * centroid is not its outline); then the one whose outline holds p, else
 * the nearest centroid of a patch not hot. */
static int luxel__patch_cool(const luxel__ctx_t *c, int poly, vec3_t p)
{
    int pi = luxel__patch_at(c, poly, p);
    if (pi < 0 || !c->is_hot[pi])
        return pi;
    int best = -1;
    double bd = INFINITY;
    for (int m = c->poly_first[poly]; m < c->poly_first[poly + 1]; m++) {
        int q = c->cells[m].patch;
        if (c->is_hot[q])
            continue;
        if (luxel__inside(c, q, p))
            return q;
        double d = v3_dist(c->ps->p[q].c, p);
        if (d < bd)
            bd = d, best = q;
    }
    return best;
}

/* The final gather at the luxel: the reflected radiance of the patches
 * first hit along side^2 cosine-distributed, stratified directions,
 * averaged (E / pi of the light reflected once by the scene, with the
 * visibility of the luxel itself). Backs of polygons send nothing. The
 * hot patches (luxel.h) are not left to the rays: they are sampled on
 * their own area, as emitters, from x (the gather's point on polygon
 * poly, below f->o; leaf its leaf or -1), with scratch sc. */
static vec3_t luxel__gather(luxel__ctx_t *c, direct_scratch_t *sc, const luxel__frame_t *f, vec3_t x, int poly,
                            int leaf, uint64_t key, uint64_t *rays)
{
    int side = c->gather_side, n = side * side;
    vec3_t sum = v3(0, 0, 0);
    vec3_t d[LUXEL__GATHER_BATCH], b[LUXEL__GATHER_BATCH];
    trace_hit_t h[LUXEL__GATHER_BATCH];
    for (int k0 = 0; k0 < n; k0 += LUXEL__GATHER_BATCH) {
        int m = RB_MIN(LUXEL__GATHER_BATCH, n - k0);
        for (int k = 0; k < m; k++) {
            d[k] = luxel__dir(f, key, side, (k0 + k) / side, (k0 + k) % side);
            b[k] = v3_add(f->o, v3_scale(d[k], c->far));
        }
        trace_first_hit_many(c->t, f->o, b, m, h);
        for (int k = 0; k < m; k++) {
            if (h[k].poly < 0 || v3_dot(c->s->polys[h[k].poly].plane.n, d[k]) >= 0)
                continue; /* nothing, or its back */
            int pi;
            if (c->hot_first[h[k].poly] == c->hot_first[h[k].poly + 1]) /* no hot patch on it */
                pi = luxel__patch_at(c, h[k].poly, h[k].point);
            else if (luxel__in_hot(c, h[k].poly, h[k].point))
                continue; /* sampled on its own below */
            else
                pi = luxel__patch_cool(c, h[k].poly, h[k].point);
            if (pi >= 0)
                sum = v3_add(sum, c->reflected[pi]);
        }
    }
    *rays += (uint64_t)n;
    vec3_t q = v3_scale(sum, 1.0 / (side * side));
    if (c->nhot) {
        direct_point_t pt = {.x = x, .n = f->n, .poly = poly, .leaf = leaf};
        q = v3_add(q, direct_patches_at(c->d, sc, &pt, c->hot, c->nhot, c->reflected, key, rays));
    }
    return q;
}

static const scene_material_t *luxel__mat(const scene_t *s, int poly)
{
    return &s->mats[s->polys[poly].material];
}

/* x (on poly's plane) moved onto the polygon if it lies off it, then in
 * from the edges by c->lift towards the centroid where it is closer than
 * that, as the lightmap moves its texels' points (lightmap.h). */
static vec3_t luxel__onto(const luxel__ctx_t *c, int poly, vec3_t x)
{
    const scene_poly_t *sp = &c->s->polys[poly];
    const vec3_t *pv = c->s->verts + sp->first;
    vec3_t n = sp->plane.n, cen = v3(0, 0, 0);
    double dmin = INFINITY;
    for (int i = 0; i < sp->n; i++) {
        vec3_t a = pv[i], e = v3_sub(pv[(i + 1) % sp->n], a);
        vec3_t in = v3_cross(n, e); /* inward for a counter-clockwise polygon about n */
        double l = v3_len(in);
        dmin = fmin(dmin, l > 0 ? v3_dot(in, v3_sub(x, a)) / l : 0);
        cen = v3_add(cen, a);
    }
    cen = v3_scale(cen, 1.0 / sp->n);
    if (dmin < 0) { /* off the polygon: its nearest point */
        double best = INFINITY;
        vec3_t bq = x;
        for (int i = 0; i < sp->n; i++) {
            vec3_t a = pv[i], e = v3_sub(pv[(i + 1) % sp->n], a);
            double ee = v3_dot(e, e), t = ee > 0 ? v3_dot(v3_sub(x, a), e) / ee : 0;
            vec3_t q = v3_add(a, v3_scale(e, t < 0 ? 0 : t > 1 ? 1 : t));
            double d2 = v3_dot(v3_sub(x, q), v3_sub(x, q));
            if (d2 < best)
                best = d2, bq = q;
        }
        x = bq;
        dmin = 0;
    }
    if (dmin < c->lift) {
        vec3_t w = v3_sub(cen, x);
        double l = v3_len(w);
        if (l > 0)
            x = v3_add(x, v3_scale(w, fmin(0.5, c->lift / l)));
    }
    return v3_sub(x, v3_scale(n, plane_dist(sp->plane, x)));
}

/* Node k of the gather (luxel.h): its probes, and its gather if any of
 * them is blocked; keyed by its polygon and grid cell. */
static void luxel__node_at(luxel__ctx_t *c, int k, direct_scratch_t *sc)
{
    int f = c->node_poly[k], i = k - c->node_first[f];
    long a = c->node_a0[f] + i % c->node_na[f], bb = c->node_b0[f] + i / c->node_na[f];
    luxel__node_t *nd = &c->nodes[k];
    const scene_poly_t *sp = &c->s->polys[f];
    vec3_t u = c->basis[f][0], v = c->basis[f][1];
    vec3_t x = v3_add(v3_add(v3_scale(u, (double)a * c->step), v3_scale(v, (double)bb * c->step)),
                      v3_scale(sp->plane.n, sp->plane.d));
    vec3_t on = luxel__onto(c, f, x);
    luxel__frame_t fr = luxel__frame(c, f, on);
    nd->o = fr.o;
    nd->leaf = c->b ? bsp_point_leaf(c->b, fr.o) : -1;
    nd->ok = !(nd->leaf >= 0 && c->b->leaves[nd->leaf].solid);
    nd->w = 0;
    nd->g = v3(0, 0, 0);
    nd->rays = 0;
    if (!nd->ok)
        return;
    uint64_t gk = rng_hash(c->seed, LUXEL__PURPOSE_NODE, (uint64_t)f, (uint64_t)a, (uint64_t)bb);
    uint64_t rays = 0;
    double w = fmin(1, 4 * luxel__closed(c, &fr, rng_at(gk, 1), &rays));
    nd->w = (float)w;
    if (w > 0)
        nd->g = luxel__gather(c, sc, &fr, on, f, nd->leaf, gk, &rays);
    nd->rays = (uint32_t)rays;
}

static void luxel__node(void *ud, int i, int thread)
{
    luxel__ctx_t *c = ud;
    luxel__node_at(c, c->node_list[i], c->sc[thread]);
}

/* Polygon f's nodes, computed now by this thread unless ready; a thread
 * that finds another computing them waits for it. */
static void luxel__nodes_of(luxel__ctx_t *c, int f, direct_scratch_t *sc)
{
    int st = atomic_load_explicit(&c->node_state[f], memory_order_acquire);
    if (st == 2)
        return;
    int zero = 0;
    if (atomic_compare_exchange_strong_explicit(&c->node_state[f], &zero, 1, memory_order_acq_rel,
                                                memory_order_acquire)) {
        for (int k = c->node_first[f]; k < c->node_first[f + 1]; k++)
            luxel__node_at(c, k, sc);
        atomic_store_explicit(&c->node_state[f], 2, memory_order_release);
        return;
    }
    while (atomic_load_explicit(&c->node_state[f], memory_order_acquire) != 2)
        sched_yield();
}

/* The nodes of every polygon that has luxels and reflects (or, lighting
 * incident light, any), and their gathers, in parallel. None (every luxel
 * gathers itself) if they would be more than LUXEL__MAX_NODES. */
static void luxel__nodes(luxel__ctx_t *c, const luxel_opts_t *lo, double luxel, int step)
{
    const scene_t *s = c->s;
    c->step = step * luxel;
    c->node_first = rb_calloc((size_t)s->npolys + 1, sizeof *c->node_first);
    c->node_a0 = rb_calloc((size_t)RB_MAX(s->npolys, 1), sizeof *c->node_a0);
    c->node_b0 = rb_calloc((size_t)RB_MAX(s->npolys, 1), sizeof *c->node_b0);
    c->node_na = rb_calloc((size_t)RB_MAX(s->npolys, 1), sizeof *c->node_na);
    long total = 0;
    for (int f = 0; f < s->npolys; f++) {
        c->node_first[f] = (int)RB_MIN(total, LUXEL__MAX_NODES);
        const scene_material_t *m = luxel__mat(s, f);
        int lit = c->incident || lo->incident_atlas || m->kd.x > 0 || m->kd.y > 0 || m->kd.z > 0;
        if (!lit || (lo->grid && (lo->grid[f].w <= 0 || lo->grid[f].h <= 0)))
            continue;
        const scene_poly_t *sp = &s->polys[f];
        vec3_t u, v;
        patch_basis(sp->plane.n, &u, &v);
        double u0 = INFINITY, u1 = -INFINITY, v0 = INFINITY, v1 = -INFINITY;
        for (int i = 0; i < sp->n; i++) {
            vec3_t p = s->verts[sp->first + i];
            u0 = fmin(u0, v3_dot(p, u)), u1 = fmax(u1, v3_dot(p, u));
            v0 = fmin(v0, v3_dot(p, v)), v1 = fmax(v1, v3_dot(p, v));
        }
        long a0 = (long)floor(u0 / c->step), a1 = (long)ceil(u1 / c->step);
        long b0 = (long)floor(v0 / c->step), b1 = (long)ceil(v1 / c->step);
        c->node_a0[f] = a0, c->node_b0[f] = b0;
        c->node_na[f] = (int)(a1 - a0 + 1);
        total += (a1 - a0 + 1) * (b1 - b0 + 1);
    }
    if (total > LUXEL__MAX_NODES) {
        free(c->node_first), free(c->node_a0), free(c->node_b0), free(c->node_na);
        c->node_first = NULL, c->node_a0 = c->node_b0 = NULL, c->node_na = NULL;
        return;
    }
    c->node_first[s->npolys] = (int)total;
    c->nnodes = total;
    c->nodes = rb_malloc((size_t)RB_MAX(total, 1) * sizeof *c->nodes);
    c->node_poly = rb_malloc((size_t)RB_MAX(total, 1) * sizeof *c->node_poly);
    c->node_state = rb_calloc((size_t)RB_MAX(s->npolys, 1), sizeof *c->node_state);
    for (int f = 0; f < s->npolys; f++)
        for (int k = c->node_first[f]; k < c->node_first[f + 1]; k++)
            c->node_poly[k] = f;
    /* The parallel pass: the nodes of the charts this process lights, in
     * one list (others' wait until an edge texel asks: luxel__nodes_of). */
    c->node_list = rb_malloc((size_t)RB_MAX(total, 1) * sizeof *c->node_list);
    long m = 0;
    for (int f = 0; f < s->npolys; f++) {
        if (!lmpart_lights(c->part, c->pass, f))
            continue;
        for (int k = c->node_first[f]; k < c->node_first[f + 1]; k++)
            c->node_list[m++] = k;
    }
    threads_run((int)m, lo->threads, luxel__node, c);
    for (int f = 0; f < s->npolys; f++)
        if (lmpart_lights(c->part, c->pass, f))
            atomic_store_explicit(&c->node_state[f], 2, memory_order_relaxed);
    free(c->node_list);
    c->node_list = NULL;
}

/* The gather at luxel x from its polygon's nodes: the bilinear weights of
 * the four around its first point, less the nodes in solid space or
 * hidden from it; into *w and *g the interpolated weight and weighted
 * gather. Returns 0 if no node is left (the luxel gathers itself). */
static int luxel__from_nodes(luxel__ctx_t *c, const lightmap_luxel_t *x, double *w, vec3_t *wg)
{
    int f = x->poly, na = c->node_na[f];
    int nn = c->node_first[f + 1] - c->node_first[f];
    if (nn <= 0 || na <= 0)
        return 0;
    int nb = nn / na;
    luxel__nodes_of(c, f, c->sc[x->thread]);
    vec3_t u = c->basis[f][0], v = c->basis[f][1];
    vec3_t p = x->pts[0];
    double su = v3_dot(p, u) / c->step - (double)c->node_a0[f], sv = v3_dot(p, v) / c->step - (double)c->node_b0[f];
    int a = (int)floor(su), b = (int)floor(sv);
    a = a < 0 ? 0 : a > na - 2 ? RB_MAX(na - 2, 0) : a;
    b = b < 0 ? 0 : b > nb - 2 ? RB_MAX(nb - 2, 0) : b;
    double fu = fmin(1, fmax(0, su - a)), fv = fmin(1, fmax(0, sv - b));
    vec3_t o = v3_add(p, v3_scale(c->s->polys[f].plane.n, c->lift));
    double sw = 0, ww = 0, lo = INFINITY, hi = -INFINITY;
    vec3_t sg = v3(0, 0, 0);
    for (int k = 0; k < 4; k++) {
        int da = k & 1, db = k >> 1;
        if (a + da >= na || b + db >= nb)
            continue;
        double bw = (da ? fu : 1 - fu) * (db ? fv : 1 - fv);
        const luxel__node_t *nd = &c->nodes[c->node_first[f] + (b + db) * na + a + da];
        if (!(bw > 0))
            continue;
        if (!nd->ok)
            return 0;
        if (!(nd->leaf >= 0 && nd->leaf == x->leaf)) {
            c->pc[x->chart].rays++;
            if (trace_occluded(c->t, o, nd->o))
                return 0;
        }
        double gw = nd->w * v3_grey(nd->g);
        lo = fmin(lo, gw), hi = fmax(hi, gw);
        sw += bw;
        ww += bw * nd->w;
        sg = v3_add(sg, v3_scale(nd->g, bw * nd->w));
    }
    if (!(sw > 0) || hi - lo > LUXEL__NODE_SPREAD * 0.5 * (hi + lo))
        return 0;
    *w = ww / sw;
    *wg = v3_scale(sg, 1 / sw);
    return 1;
}

/* (L - Ke) / rho - q_direct per channel, 0 where rho is 0. */
static double luxel__bounce(double L, double ke, double rho, double qd)
{
    return rho > 0 ? (L - ke) / rho - qd : 0;
}

static void luxel__patch(void *ud, int i, int thread)
{
    luxel__ctx_t *c = ud;
    const patch_t *P = &c->ps->p[i];
    const scene_material_t *m = luxel__mat(c->s, P->poly);
    vec3_t L = c->radiance[i];
    if (m->kd.x <= 0 && m->kd.y <= 0 && m->kd.z <= 0) {
        c->bounce[i] = v3(0, 0, 0);
        return;
    }
    uint64_t key = rng_hash(c->seed, LUXEL__PURPOSE_PATCH, (uint64_t)i, 0, 0);
    vec3_t qd = direct_patch(c->d, c->sc[thread], i, LUXEL_PATCH_SAMPLES, key, &c->rays[thread]);
    c->bounce[i] = v3(luxel__bounce(L.x, m->ke.x, m->kd.x, qd.x), luxel__bounce(L.y, m->ke.y, m->kd.y, qd.y),
                      luxel__bounce(L.z, m->ke.z, m->kd.z, qd.z));
}

/* The luxel's occlusion (dirt.h) into every one of its points: its rays
 * spread over the points lifted off the face, the cone around the first
 * point's shading normal, keyed by the texel. */
static void luxel__dirt(luxel__ctx_t *c, const lightmap_luxel_t *x, direct_point_t *pts)
{
    vec3_t o[LIGHTMAP_MAX_EXTRA * LIGHTMAP_MAX_EXTRA];
    vec3_t fn = c->s->polys[x->poly].plane.n;
    for (int k = 0; k < x->n; k++)
        o[k] = v3_add(x->pts[k], v3_scale(fn, c->lift));
    uint64_t key = rng_hash(c->seed, LUXEL__PURPOSE_DIRT, (uint64_t)x->poly, (uint64_t)x->texel, 0);
    double occ = dirt_occlusion(c->t, c->dirt, o, x->n, pts[0].n, fn, key, &c->pc[x->chart].rays);
    for (int k = 0; k < x->n; k++)
        pts[k].occlusion = occ;
}

static int luxel__shade(void *ud, const lightmap_luxel_t *x, vec3_t *out)
{
    luxel__ctx_t *c = ud;
    const scene_material_t *m = luxel__mat(c->s, x->poly);
    if (!c->incident && !x->incident && m->kd.x <= 0 && m->kd.y <= 0 && m->kd.z <= 0) {
        *out = m->ke;
        return 1;
    }
    direct_point_t pts[LIGHTMAP_MAX_EXTRA * LIGHTMAP_MAX_EXTRA];
    for (int k = 0; k < x->n; k++)
        pts[k] = (direct_point_t){.x = x->pts[k], .n = x->normal, .poly = x->poly, .leaf = k ? -1 : x->leaf};
    if (c->normal_at)
        for (int k = 0; k < x->n; k++)
            pts[k].n = c->normal_at(c->normal_ud, x->poly, x->pts[k]);
    uint64_t key = rng_hash(c->seed, LUXEL__PURPOSE_TEXEL, (uint64_t)x->poly, (uint64_t)x->texel, 0);
    luxel__pc_t *pc = &c->pc[x->chart];
    /* The bounce interpolated from the patches, unless the gather below
     * replaces it whole (its kernel traces a ray per patch in reach). */
    vec3_t bounce = v3(0, 0, 0);
    double w = 0;
    vec3_t wg = v3(0, 0, 0);
    if (c->gather_side > 0) {
        /* Near other surfaces (contact, corners) the bounce varies faster
         * than the patches resolve: gather it there, blending in over the
         * first quarter of closure so that no seam marks the change. */
        if (!c->nodes || !luxel__from_nodes(c, x, &w, &wg)) {
            uint64_t gk = rng_hash(c->seed, LUXEL__PURPOSE_GATHER, (uint64_t)x->poly, (uint64_t)x->texel, 0);
            luxel__frame_t f = luxel__frame(c, x->poly, x->pts[0]);
            w = fmin(1, 4 * luxel__closed(c, &f, rng_at(gk, 1), &pc->rays));
            wg = w > 0 ? v3_scale(luxel__gather(c, c->sc[x->thread], &f, x->pts[0], x->poly, x->leaf, gk, &pc->rays), w)
                       : v3(0, 0, 0);
            pc->gathered_self += w > 0 && c->nodes;
        }
    }
    /* A texel no patch sees (in a crevice, behind a wall standing on its
     * face) is dilated from its neighbours, as the lightmap does. */
    if (w >= 1 ? !lightmap_luxel_sees_patch(x) : !lightmap_luxel_interpolated(x, &bounce))
        return 0;
    if (c->dirt && !(c->dirt_off && c->dirt_off[x->poly]))
        luxel__dirt(c, x, pts); /* for the direct light, so not for a texel that is dilated */
    if (w > 0) {
        bounce = v3_add(v3_scale(bounce, 1 - w), wg);
        pc->gathered++;
    }
    vec3_t qd = direct_at(c->d, c->sc[x->thread], pts, x->n, key, &pc->rays);
    pc->samples += x->n;
    if (c->progress)
        atomic_fetch_add_explicit(c->progress, 1, memory_order_relaxed);
    /* The interpolated bounce may dip below zero where the patch's direct
     * estimate exceeded what the solver delivered; light does not. */
    vec3_t q = v3_max(v3_add(qd, bounce), v3(0, 0, 0));
    if (x->incident) /* the irradiance atlas (luxel_opts_t.incident_atlas) */
        *x->incident = q;
    *out = c->incident ? q : v3_add(m->ke, v3_mul(m->kd, q));
    return 1;
}


/* Face means of the INSIDE luxels against the patches' (luxel.h). */
static void luxel__faces(const scene_t *s, const bsp_t *b, const patch_set_t *ps, const vec3_t *radiance,
                         const lightmap_t *lm, luxel_stats_t *st)
{
    int n = s->npolys;
    double *lsum = rb_calloc((size_t)n, sizeof *lsum), *psum = rb_calloc((size_t)n, sizeof *psum);
    double *parea = rb_calloc((size_t)n, sizeof *parea);
    long *lcount = rb_calloc((size_t)n, sizeof *lcount);
    for (long t = 0; t < (long)lm->w * lm->h; t++) {
        if (lm->kind[t] != LIGHTMAP_INSIDE)
            continue;
        const float *px = lm->atlas->px + (size_t)t * 3;
        lsum[lm->owner[t]] += (px[0] + px[1] + px[2]) / 3.0;
        lcount[lm->owner[t]]++;
    }
    for (int i = 0; i < ps->n; i++) {
        if (b->leaves[ps->p[i].leaf].solid)
            continue; /* under a box: its luxels are filled, not lit */
        psum[ps->p[i].poly] += ps->p[i].area * v3_grey(radiance[i]);
        parea[ps->p[i].poly] += ps->p[i].area;
    }
    /* Relative to the face's patch mean, but never to less than a
     * hundredth of the scene's mean: a face the patches leave black (a
     * Quake falloff that ends between its patch centres and its luxels)
     * must not swamp the figure. */
    double tot = 0, tarea = 0;
    for (int f = 0; f < n; f++)
        if (lcount[f] && parea[f] > 0)
            tot += psum[f], tarea += parea[f];
    double floor_ = tarea > 0 ? 1e-2 * tot / tarea : 0;
    double wsum = 0, esum = 0;
    st->faces = 0;
    st->face_max = 0;
    st->face_worst = -1;
    for (int f = 0; f < n; f++) {
        if (!lcount[f] || !(parea[f] > 0))
            continue;
        double pm = psum[f] / parea[f], lmn = lsum[f] / (double)lcount[f];
        double den = fmax(pm, floor_);
        if (!(den > 0))
            continue;
        double e = fabs(lmn - pm) / den;
        st->faces++;
        wsum += parea[f];
        esum += parea[f] * e * e;
        if (e > st->face_max) {
            st->face_max = e;
            st->face_worst = f;
        }
    }
    st->face_rms = wsum > 0 ? sqrt(esum / wsum) : 0;
    free(lsum);
    free(psum);
    free(parea);
    free(lcount);
}

/* The phase's counts into stats (if not NULL): per chart, its own (its
 * luxels' and its nodes') or, for a chart copied from c->part, the ones it
 * came with; recording, each kept chart's go with it (lmpart.h). */
static void luxel__counts(luxel__ctx_t *c, const lightmap_t *lm, luxel_stats_t *stats)
{
    luxel_stats_t z;
    if (!stats)
        stats = &z;
    memset(stats, 0, sizeof *stats);
    stats->rays = (uint64_t)lm->stats.traces; /* the bounce kernel's visibility tests */
    for (int k = 0; k < c->nthreads; k++)
        stats->rays += c->rays[k]; /* the patches' direct estimates, done by every process */
    for (int f = 0; f < c->s->npolys; f++) {
        const lightmap_chart_t *ch = &lm->charts[f];
        const int64_t *n = lmpart_counters(c->part, c->pass, f, ch->w, ch->h, lm->incident != NULL);
        if (n) {
            stats->rays += (uint64_t)n[LMPART_LUXEL_AT];
            stats->samples += (long)n[LMPART_LUXEL_AT + 1];
            stats->gathered += (long)n[LMPART_LUXEL_AT + 2];
            stats->gathered_self += (long)n[LMPART_LUXEL_AT + 3];
            continue;
        }
        if (lmpart_recording(c->part) && !lmpart_lights(c->part, c->pass, f))
            continue; /* another process's */
        luxel__pc_t pc = c->pc[f];
        if (c->nodes && atomic_load_explicit(&c->node_state[f], memory_order_acquire) == 2)
            for (int k = c->node_first[f]; k < c->node_first[f + 1]; k++)
                pc.rays += c->nodes[k].rays;
        if (lmpart_recording(c->part)) {
            int64_t v[LMPART_COUNTERS - LMPART_LUXEL_AT] = {(int64_t)pc.rays, pc.samples, pc.gathered,
                                                            pc.gathered_self};
            lmpart_keep_luxel(c->part, c->pass, f, v);
        }
        stats->rays += pc.rays;
        stats->samples += pc.samples;
        stats->gathered += pc.gathered;
        stats->gathered_self += pc.gathered_self;
    }
}

typedef struct luxel__rank {
    double v;
    int i;
} luxel__rank_t;

/* Brightest first, then the lower index. */
static int luxel__rank_cmp(const void *x, const void *y)
{
    const luxel__rank_t *a = x, *b = y;
    if (a->v != b->v)
        return a->v > b->v ? -1 : 1;
    return (a->i > b->i) - (a->i < b->i);
}

static double luxel__sum3(vec3_t v)
{
    return v.x + v.y + v.z;
}

/* The gather's hot patches (luxel.h): reflected radiance, summed over the
 * channels, above LUXEL_HOT times its area-weighted mean over every
 * patch. A pure function of the solution, so the same set on every
 * worker. */
static void luxel__hot(luxel__ctx_t *c)
{
    const patch_set_t *ps = c->ps;
    int np = c->s->npolys;
    c->hot_first = rb_calloc((size_t)np + 1, sizeof *c->hot_first);
    c->is_hot = rb_calloc((size_t)RB_MAX(ps->n, 1), 1);
    c->hot = NULL;
    c->nhot = 0;
    if (c->gather_side <= 0)
        return;
    double sum = 0, area = 0;
    for (int i = 0; i < ps->n; i++) {
        sum += luxel__sum3(c->reflected[i]) * ps->p[i].area;
        area += ps->p[i].area;
    }
    double cut = area > 0 ? LUXEL_HOT * sum / area : 0;
    if (!(cut > 0))
        return;
    /* At most LUXEL_MAX_HOT of them, the brightest (ties to the lower
     * index: the same set on any machine): each gather visits every hot
     * patch its leaf sees. */
    int nc = 0;
    luxel__rank_t *r = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *r);
    for (int i = 0; i < ps->n; i++) {
        double v = luxel__sum3(c->reflected[i]);
        if (v > cut)
            r[nc++] = (luxel__rank_t){v, i};
    }
    if (nc > LUXEL_MAX_HOT)
        qsort(r, (size_t)nc, sizeof *r, luxel__rank_cmp);
    nc = RB_MIN(nc, LUXEL_MAX_HOT);
    for (int k = 0; k < nc; k++)
        c->is_hot[r[k].i] = 1;
    free(r);
    for (int i = 0; i < ps->n; i++)
        c->hot_first[ps->p[i].poly + 1] += c->is_hot[i];
    for (int f = 0; f < np; f++)
        c->hot_first[f + 1] += c->hot_first[f];
    c->nhot = c->hot_first[np];
    c->hot = rb_malloc((size_t)RB_MAX(c->nhot, 1) * sizeof *c->hot);
    int *at = rb_malloc((size_t)RB_MAX(np, 1) * sizeof *at);
    memcpy(at, c->hot_first, (size_t)np * sizeof *at);
    for (int i = 0; i < ps->n; i++)
        if (c->is_hot[i])
            c->hot[at[ps->p[i].poly]++] = i;
    free(at);
}

lightmap_t *luxel_lightmap(const scene_t *s, const bsp_t *b, const pvs_t *pvs, const patch_set_t *ps,
                           const tracer_t *t, const vec3_t *radiance, double luxel_size, const luxel_opts_t *o,
                           luxel_stats_t *stats, rb_err_t *err)
{
    luxel_opts_t lo = {0};
    if (o)
        lo = *o;
    direct_opts_t dopt = {.seed = lo.seed, .no_pvs = lo.no_pvs, .no_emitters = lo.no_emitters,
                          .lights = lo.lights, .nlights = lo.nlights, .dirt = lo.dirt ? lo.light_dirt : NULL};
    direct_t *d = direct_new(s, b, pvs, ps, t, &dopt, err);
    if (!d)
        return NULL;
    int nt = threads_count(lo.threads);
    luxel__ctx_t c = {.s = s, .ps = ps, .radiance = radiance, .d = d, .seed = lo.seed, .b = b};
    c.sc = rb_calloc((size_t)nt, sizeof *c.sc);
    c.nthreads = nt;
    c.rays = rb_calloc((size_t)nt, sizeof *c.rays);
    c.pc = rb_calloc((size_t)RB_MAX(s->npolys, 1), sizeof *c.pc);
    c.part = lo.part;
    c.pass = lmpart_pass(lo.part);
    for (int k = 0; k < nt; k++)
        c.sc[k] = direct_scratch_new(d);
    c.bounce = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *c.bounce);
    c.t = t;
    c.gather_side = lo.no_bounce ? 0 : lo.gather;
    c.incident = lo.incident;
    c.progress = lo.progress;
    c.normal_at = lo.normal_at;
    c.normal_ud = lo.normal_ud;
    c.dirt = lo.light_dirt ? lo.dirt : NULL; /* occlusion only for lights that read it */
    c.dirt_off = lo.dirt_off;
    c.far = 4 * v3_dist(s->mins, s->maxs) + 1;
    c.lift = DIRECT_LIFT * (b ? b->eps : scene_epsilon(s));
    c.near = LUXEL_NEAR * patch_finest(ps); /* the finest patches: uniform ones, or adaptive ones where they split */
    c.cells = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *c.cells);
    c.reflected = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *c.reflected);
    c.poly_first = rb_calloc((size_t)s->npolys + 1, sizeof *c.poly_first);
    c.basis = rb_malloc((size_t)RB_MAX(s->npolys, 1) * sizeof *c.basis);
    for (int f = 0; f < s->npolys; f++)
        patch_basis(s->polys[f].plane.n, &c.basis[f][0], &c.basis[f][1]);
    for (int i = 0; i < ps->n; i++) {
        const patch_t *P = &ps->p[i];
        c.cells[i].poly = P->poly;
        c.cells[i].patch = i;
        luxel__cell_of(&c, P->poly, P->c, &c.cells[i].i, &c.cells[i].j);
        c.reflected[i] = v3_max(v3_sub(radiance[i], luxel__mat(s, P->poly)->ke), v3(0, 0, 0));
        c.poly_first[P->poly + 1]++;
    }
    for (int f = 0; f < s->npolys; f++)
        c.poly_first[f + 1] += c.poly_first[f];
    qsort(c.cells, (size_t)ps->n, sizeof *c.cells, luxel__cell_cmp);
    luxel__hot(&c);

    /* the bounce field: each patch's solution less its direct part */
    double t0 = rb_now();
    uint64_t cached_rays = 0;
    const vec3_t *cached = lmpart_bounce(lo.part, c.pass, ps->n, &cached_rays);
    if (lo.no_bounce) {
        memset(c.bounce, 0, (size_t)RB_MAX(ps->n, 1) * sizeof *c.bounce);
    } else if (cached) { /* a worker's earlier batch of the same solution */
        memcpy(c.bounce, cached, (size_t)ps->n * sizeof *c.bounce);
        c.rays[0] += cached_rays;
    } else {
        threads_run(ps->n, lo.threads, luxel__patch, &c);
        if (lo.part) {
            uint64_t r = 0;
            for (int k = 0; k < nt; k++)
                r += c.rays[k];
            lmpart_keep_bounce(lo.part, c.pass, c.bounce, ps->n, r);
        }
    }
    double t1 = rb_now();
    if (c.gather_side > 0 && lo.gather_step >= 0)
        luxel__nodes(&c, &lo, luxel_size, lo.gather_step ? lo.gather_step : LUXEL_GATHER_STEP);
    /* every texel lit at its own footprint, the bounce interpolated */
    lightmap_opts_t lmo = {
        .threads = lo.threads, .shade = luxel__shade, .shade_ud = &c, .extra = lo.extra, .grid = lo.grid,
        .incident = lo.incident_atlas, .part = lo.part, .part_pass = c.pass};
    lightmap_t *lm = lightmap_build_opts(s, b, ps, c.bounce, t, luxel_size, &lmo, err);
    double t2 = rb_now();

    if (lm)
        luxel__counts(&c, lm, stats);
    if (lm && stats) {
        stats->luxels = lm->stats.inside + lm->stats.edge;
        stats->gather_nodes = c.nnodes;
        stats->hot_patches = c.nhot;
        stats->bounce_s = t1 - t0;
        stats->luxel_s = t2 - t1;
        luxel__faces(s, b, ps, radiance, lm, stats);
    }
    for (int k = 0; k < nt; k++)
        direct_scratch_free(c.sc[k]);
    free(c.sc);
    free(c.rays);
    free(c.pc);
    free(c.node_state);
    free(c.bounce);
    free(c.cells);
    free(c.reflected);
    free(c.hot);
    free(c.hot_first);
    free(c.is_hot);
    free(c.poly_first);
    free(c.basis);
    free(c.node_first);
    free(c.node_a0);
    free(c.node_b0);
    free(c.node_na);
    free(c.nodes);
    free(c.node_poly);
    direct_free(d);
    return lm;
}
