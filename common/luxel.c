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
#include "rng.h"
#include "threads.h"

#include <math.h>
#include <stdlib.h>
#include <string.h>

#define LUXEL__PURPOSE_PATCH 0x6c757870u /* "luxp": a patch's direct estimate */
#define LUXEL__PURPOSE_TEXEL 0x6c757874u /* "luxt": a texel's */
#define LUXEL__PURPOSE_GATHER 0x6c757867u /* "luxg": a texel's final gather */
#define LUXEL__PURPOSE_DIRT 0x6c757864u   /* "luxd": a texel's dirt rays */

/* A patch by the grid cell of its centroid on its polygon's plane
 * (patch.h: cells of ps->size in patch_basis), for the gather's hits. */
typedef struct luxel__cell {
    int poly;
    long i, j;
    int patch;
} luxel__cell_t;

typedef struct luxel__ctx {
    const scene_t *s;
    const patch_set_t *ps;
    const vec3_t *radiance;
    const direct_t *d;
    direct_scratch_t **sc; /* per thread */
    uint64_t *rays;        /* per thread */
    long *samples;         /* per thread */
    long *gathered;        /* per thread: luxels that gathered */
    vec3_t *bounce;        /* per patch: q_bounce */
    uint64_t seed;
    const tracer_t *t;
    luxel__cell_t *cells;  /* every patch, sorted by (poly, i, j) */
    int *poly_first;       /* per polygon + 1: its range of cells */
    vec3_t *reflected;     /* per patch: L - Ke, what a gather ray brings back */
    double far, lift, near;
    int gather_side;       /* strata a side; 0: no gather (the bounce interpolated) */
    int incident;          /* luxel_opts_t.incident */
    atomic_long *progress;
    vec3_t (*normal_at)(void *ud, int poly, vec3_t p); /* luxel_opts_t's */
    void *normal_ud;
    const dirt_opts_t *dirt;   /* NULL: no luxel computes its occlusion */
    const uint8_t *dirt_off;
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
    vec3_t u, v;
    patch_basis(c->s->polys[poly].plane.n, &u, &v);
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
    patch_basis(f.n, &f.u, &f.v);
    f.o = v3_add(x, v3_scale(f.n, c->lift));
    return f;
}

/* The cosine-distributed direction of stratum (a, b) of side^2, jittered
 * by key: the unit square's cell mapped onto the hemisphere around n. */
static vec3_t luxel__dir(const luxel__frame_t *f, uint64_t key, int side, int a, int b)
{
    uint64_t k = (uint64_t)(a * side + b);
    double r1 = (a + rng_unit_at(key, 2 * k)) / side, r2 = (b + rng_unit_at(key, 2 * k + 1)) / side;
    double r = sqrt(r1), phi = 2 * M_PI * r2;
    return v3_add(v3_add(v3_scale(f->u, r * cos(phi)), v3_scale(f->v, r * sin(phi))), v3_scale(f->n, sqrt(1 - r1)));
}

/* How much of the luxel's hemisphere is closed within c->near (a few
 * patch sizes): the fraction of LUXEL_PROBES^2 stratified cosine rays of
 * that length that are blocked. Where it is 0 nothing stands close enough
 * to shade the bounce below what the patches' kernel gives. */
static double luxel__closed(luxel__ctx_t *c, const luxel__frame_t *f, uint64_t key, int thread)
{
    int hits = 0, side = LUXEL_PROBES;
    for (int a = 0; a < side; a++)
        for (int b = 0; b < side; b++)
            hits += trace_occluded(c->t, f->o, v3_add(f->o, v3_scale(luxel__dir(f, key, side, a, b), c->near)));
    c->rays[thread] += (uint64_t)side * side;
    return (double)hits / (side * side);
}

/* The final gather at the luxel: the reflected radiance of the patches
 * first hit along side^2 cosine-distributed, stratified directions,
 * averaged (E / pi of the light reflected once by the scene, with the
 * visibility of the luxel itself). Backs of polygons send nothing. */
static vec3_t luxel__gather(luxel__ctx_t *c, const luxel__frame_t *f, uint64_t key, int thread)
{
    int side = c->gather_side;
    vec3_t sum = v3(0, 0, 0);
    for (int a = 0; a < side; a++)
        for (int b = 0; b < side; b++) {
            vec3_t d = luxel__dir(f, key, side, a, b);
            trace_hit_t h;
            if (!trace_first_hit(c->t, f->o, v3_add(f->o, v3_scale(d, c->far)), &h))
                continue;
            if (v3_dot(c->s->polys[h.poly].plane.n, d) >= 0)
                continue; /* its back */
            int pi = luxel__patch_at(c, h.poly, h.point);
            if (pi >= 0)
                sum = v3_add(sum, c->reflected[pi]);
        }
    c->rays[thread] += (uint64_t)side * (uint64_t)side;
    return v3_scale(sum, 1.0 / (side * side));
}

static const scene_material_t *luxel__mat(const scene_t *s, int poly)
{
    return &s->mats[s->polys[poly].material];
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
    double occ = dirt_occlusion(c->t, c->dirt, o, x->n, pts[0].n, fn, key, &c->rays[x->thread]);
    for (int k = 0; k < x->n; k++)
        pts[k].occlusion = occ;
}

static vec3_t luxel__shade(void *ud, const lightmap_luxel_t *x, vec3_t bounce)
{
    luxel__ctx_t *c = ud;
    const scene_material_t *m = luxel__mat(c->s, x->poly);
    if (!c->incident && !x->incident && m->kd.x <= 0 && m->kd.y <= 0 && m->kd.z <= 0)
        return m->ke;
    direct_point_t pts[LIGHTMAP_MAX_EXTRA * LIGHTMAP_MAX_EXTRA];
    for (int k = 0; k < x->n; k++)
        pts[k] = (direct_point_t){.x = x->pts[k], .n = x->normal, .poly = x->poly, .leaf = k ? -1 : x->leaf};
    if (c->normal_at)
        for (int k = 0; k < x->n; k++)
            pts[k].n = c->normal_at(c->normal_ud, x->poly, x->pts[k]);
    if (c->dirt && !(c->dirt_off && c->dirt_off[x->poly]))
        luxel__dirt(c, x, pts);
    uint64_t key = rng_hash(c->seed, LUXEL__PURPOSE_TEXEL, (uint64_t)x->poly, (uint64_t)x->texel, 0);
    vec3_t qd = direct_at(c->d, c->sc[x->thread], pts, x->n, key, &c->rays[x->thread]);
    if (c->gather_side > 0) {
        /* Near other surfaces (contact, corners) the bounce varies faster
         * than the patches resolve: gather it there, blending in over the
         * first quarter of closure so that no seam marks the change. */
        uint64_t gk = rng_hash(c->seed, LUXEL__PURPOSE_GATHER, (uint64_t)x->poly, (uint64_t)x->texel, 0);
        luxel__frame_t f = luxel__frame(c, x->poly, x->pts[0]);
        double w = fmin(1, 4 * luxel__closed(c, &f, rng_at(gk, 1), x->thread));
        if (w > 0) {
            vec3_t g = luxel__gather(c, &f, gk, x->thread);
            bounce = v3_add(v3_scale(bounce, 1 - w), v3_scale(g, w));
            c->gathered[x->thread]++;
        }
    }
    c->samples[x->thread] += x->n;
    if (c->progress)
        atomic_fetch_add_explicit(c->progress, 1, memory_order_relaxed);
    /* The interpolated bounce may dip below zero where the patch's direct
     * estimate exceeded what the solver delivered; light does not. */
    vec3_t q = v3_max(v3_add(qd, bounce), v3(0, 0, 0));
    if (x->incident) /* the irradiance atlas (luxel_opts_t.incident_atlas) */
        *x->incident = q;
    return c->incident ? q : v3_add(m->ke, v3_mul(m->kd, q));
}

static double luxel__grey(vec3_t v)
{
    return (v.x + v.y + v.z) / 3;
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
        psum[ps->p[i].poly] += ps->p[i].area * luxel__grey(radiance[i]);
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
    luxel__ctx_t c = {.s = s, .ps = ps, .radiance = radiance, .d = d, .seed = lo.seed};
    c.sc = rb_calloc((size_t)nt, sizeof *c.sc);
    c.rays = rb_calloc((size_t)nt, sizeof *c.rays);
    c.samples = rb_calloc((size_t)nt, sizeof *c.samples);
    c.gathered = rb_calloc((size_t)nt, sizeof *c.gathered);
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
    c.near = LUXEL_NEAR * ps->size;
    c.cells = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *c.cells);
    c.reflected = rb_malloc((size_t)RB_MAX(ps->n, 1) * sizeof *c.reflected);
    c.poly_first = rb_calloc((size_t)s->npolys + 1, sizeof *c.poly_first);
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

    /* the bounce field: each patch's solution less its direct part */
    double t0 = rb_now();
    if (lo.no_bounce)
        memset(c.bounce, 0, (size_t)RB_MAX(ps->n, 1) * sizeof *c.bounce);
    else
        threads_run(ps->n, lo.threads, luxel__patch, &c);
    double t1 = rb_now();
    /* every texel lit at its own footprint, the bounce interpolated */
    lightmap_opts_t lmo = {
        .threads = lo.threads, .shade = luxel__shade, .shade_ud = &c, .extra = lo.extra, .grid = lo.grid,
        .incident = lo.incident_atlas};
    lightmap_t *lm = lightmap_build_opts(s, b, ps, c.bounce, t, luxel_size, &lmo, err);
    double t2 = rb_now();

    if (lm && stats) {
        memset(stats, 0, sizeof *stats);
        stats->luxels = lm->stats.inside + lm->stats.edge;
        stats->rays = (uint64_t)lm->stats.traces; /* the bounce kernel's visibility tests */
        for (int k = 0; k < nt; k++) {
            stats->rays += c.rays[k];
            stats->samples += c.samples[k];
            stats->gathered += c.gathered[k];
        }
        stats->bounce_s = t1 - t0;
        stats->luxel_s = t2 - t1;
        luxel__faces(s, b, ps, radiance, lm, stats);
    }
    for (int k = 0; k < nt; k++)
        direct_scratch_free(c.sc[k]);
    free(c.sc);
    free(c.rays);
    free(c.samples);
    free(c.gathered);
    free(c.bounce);
    free(c.cells);
    free(c.reflected);
    free(c.poly_first);
    direct_free(d);
    return lm;
}
