/*
 * pathtrace.c - the brute-force diffuse path tracer (pathtrace.h).
 *
 * Sampling sets. A set is a run of triangles (the fans of its polygons)
 * with their cumulative areas; a uniform point by area is a triangle found
 * by binary search on the cumulative area, then a uniform point in it.
 * There is one set per group and one for all the emissive polygons (any
 * channel of Ke above zero).
 *
 * The path estimate of one sample, throughput T (starting at 1):
 *
 *   x0 uniform on the group, L = Ke(x0)
 *   at vertex x (normal n, reflectance rho):
 *     light sample: y uniform on the emitters (pdf 1 / A_E by area),
 *       L += T rho Ke(y) cos_x cos_y A_E / (pi d^2) * w_light    if unblocked
 *     every point light: L += T rho I cos_x / (pi d^2)           if unblocked
 *     Russian roulette (after rr_depth bounces), T *= rho / q
 *     bounce: w ~ cos / pi about n; first hit y; stop on a miss or a back
 *       face; if y emits: L += T Ke(y) w_bounce; continue from y
 *
 * with, for the power heuristic, p_light = d^2 / (A_E cos_y) (the area
 * pdf as a solid-angle density) and p_bounce = cos_x / pi:
 * w_light = p_light^2 / (p_light^2 + p_bounce^2), w_bounce = 1 - w_light
 * evaluated for the hit. PT_NEE uses w_light = 1, w_bounce = 0; PT_BSDF the
 * reverse. Both weights are computed from the same two densities, so they
 * sum to one for every point either strategy can produce.
 *
 * Random numbers: one key per (seed, group, sample, vertex), dimensions
 * within the vertex fixed below (PT__D_*).
 */
#include "pathtrace.h"

#include "obj.h"

#include "rng.h"
#include "threads.h"

#include <assert.h>
#include <limits.h>
#include <math.h>
#include <stdlib.h>
#include <string.h>

/* Work is cut into blocks of samples of one group, the unit of work and
 * of reduction: at least PT__BLOCK_MIN samples each, and no more blocks
 * than it takes to give about PT__TASKS tasks in all (a scene of many
 * faces gets one block per face, so memory stays one accumulator per
 * face). The cut depends on the sample and group counts only, never on
 * the threads. */
#define PT__BLOCK_MIN 1024
#define PT__TASKS 4096
#define PT__RR_MAX 0.95  /* Russian roulette survival at most this */
#define PT__PURPOSE 0x7074 /* "pt": the last key word (groups) */
#define PT__PURPOSE_POINTS 0x707470 /* "ptp": the last key word (points): other streams than groups' */

/* Dimensions of one vertex's stream. */
enum {
    PT__D_START = 0,  /* 3: the starting point (vertex 0 only) */
    PT__D_LIGHT = 3,  /* 3: the emitter point */
    PT__D_RR = 6,     /* 1: Russian roulette */
    PT__D_DIR = 7     /* 2: the bounce direction */
};

typedef struct pt__tri {
    vec3_t a, e1, e2; /* a + s e1 + t e2, s, t >= 0, s + t <= 1 */
    int poly;
} pt__tri_t;

typedef struct pt__set {
    int first, n;     /* triangles tri[first .. first + n), cdf alongside */
    double area;
} pt__set_t;

/* One block's statistics: Welford's running mean and sum of squared
 * deviations, per channel. */
typedef struct pt__acc {
    long long n;
    vec3_t mean, m2;
    long long vertices;
    uint64_t rays;
    double time;
} pt__acc_t;

typedef struct pt__ctx {
    const scene_t *s;
    const tracer_t *t;
    const pt_opts_t *o;
    pt__tri_t *tri;
    double *cdf;       /* per triangle: area of its set's triangles up to and including it */
    pt__set_t *groups; /* ngroups */
    pt__set_t emit;
    uint8_t *emissive; /* per polygon */
    double far;        /* bounce ray length: longer than any path inside the bounds */
    const pt_point_t *pts; /* pt_points: the points (projected onto their planes), else NULL */
    uint64_t purpose;  /* the last key word: PT__PURPOSE or PT__PURPOSE_POINTS */
    int *task_group;   /* per task: the group, or the point */
    int *task_block;
    pt__acc_t *acc;    /* per task */
    long long block;   /* samples per block (the last one of a group may have fewer) */
} pt__ctx_t;

pt_opts_t pt_opts_default(void)
{
    pt_opts_t o = {
        .samples = 65536,
        .threads = 0,
        .seed = 1,
        .rr_depth = 3,
        .max_depth = PT_MAX_DEPTH,
        .strategy = PT_MIS,
    };
    return o;
}

int pt_opts_check(const pt_opts_t *o, rb_err_t *err)
{
    if (o->samples < 1 || o->samples > PT_MAX_SAMPLES)
        return rb_err_set(err, RB_EINVAL, "pathtrace: samples must be in 1..%d (got %d)", PT_MAX_SAMPLES,
                          o->samples);
    if (o->rr_depth < 0)
        return rb_err_set(err, RB_EINVAL, "pathtrace: rr_depth must be >= 0 (got %d)", o->rr_depth);
    if (o->max_depth < 1 || o->max_depth > PT_MAX_DEPTH)
        return rb_err_set(err, RB_EINVAL, "pathtrace: max_depth must be in 1..%d (got %d)", PT_MAX_DEPTH,
                          o->max_depth);
    if (o->strategy != PT_MIS && o->strategy != PT_NEE && o->strategy != PT_BSDF)
        return rb_err_set(err, RB_EINVAL, "pathtrace: unknown strategy %d", (int)o->strategy);
    if (o->threads < 0)
        return rb_err_set(err, RB_EINVAL, "pathtrace: threads must be >= 0 (got %d)", o->threads);
    return 0;
}

/* ---- groups ------------------------------------------------------------------ */

int pt_groups_by_face(const scene_t *s, int *group)
{
    int n = 0;
    for (int i = 0; i < s->npolys; i++) {
        group[i] = s->poly_face ? s->poly_face[i] : i;
        n = RB_MAX(n, group[i] + 1);
    }
    return n;
}

int pt_groups_by_material(const scene_t *s, int *group)
{
    for (int i = 0; i < s->npolys; i++)
        group[i] = s->polys[i].material;
    return s->nmats;
}

/* ---- sampling sets --------------------------------------------------------------- */

/* Append polygon p's fan to the triangles; returns its area. */
static double pt__add_fan(pt__ctx_t *c, int *ntri, int p)
{
    const scene_poly_t *sp = &c->s->polys[p];
    const vec3_t *v = &c->s->verts[sp->first];
    double area = 0;
    for (int k = 1; k + 1 < sp->n; k++) {
        pt__tri_t *tr = &c->tri[*ntri];
        tr->a = v[0];
        tr->e1 = v3_sub(v[k], v[0]);
        tr->e2 = v3_sub(v[k + 1], v[0]);
        tr->poly = p;
        double a = 0.5 * v3_len(v3_cross(tr->e1, tr->e2));
        area += a;
        c->cdf[*ntri] = a; /* made cumulative by pt__finish_set */
        (*ntri)++;
    }
    return area;
}

static void pt__finish_set(pt__ctx_t *c, pt__set_t *set)
{
    double sum = 0;
    for (int i = set->first; i < set->first + set->n; i++) {
        sum += c->cdf[i];
        c->cdf[i] = sum;
    }
    set->area = sum;
}

/* A uniform point of set (non-empty) from u in [0,1)^3; *poly gets its
 * polygon. */
static vec3_t pt__sample(const pt__ctx_t *c, const pt__set_t *set, double u0, double u1, double u2, int *poly)
{
    const double *cdf = c->cdf + set->first;
    double target = u0 * set->area;
    int lo = 0, hi = set->n - 1;
    while (lo < hi) { /* first triangle whose cumulative area exceeds target */
        int mid = lo + (hi - lo) / 2;
        if (cdf[mid] > target)
            hi = mid;
        else
            lo = mid + 1;
    }
    const pt__tri_t *tr = &c->tri[set->first + lo];
    *poly = tr->poly;
    double su = sqrt(u1);
    return v3_add(tr->a, v3_add(v3_scale(tr->e1, su * (1 - u2)), v3_scale(tr->e2, su * u2)));
}

/* ---- the path ------------------------------------------------------------------------ */

static double pt__maxc(vec3_t v)
{
    return fmax(v.x, fmax(v.y, v.z));
}

/* A direction about unit n with density cos / pi (Duff et al.'s
 * branchless orthonormal basis). */
static vec3_t pt__cosine_dir(vec3_t n, double u1, double u2)
{
    double sg = copysign(1.0, n.z), a = -1.0 / (sg + n.z), b = n.x * n.y * a;
    vec3_t t = v3(1 + sg * n.x * n.x * a, sg * b, -sg * n.x);
    vec3_t bt = v3(b, sg + n.y * n.y * a, -n.y);
    double r = sqrt(u1), phi = 2 * M_PI * u2;
    double lx = r * cos(phi), ly = r * sin(phi), lz = sqrt(fmax(0.0, 1 - u1));
    return v3_add(v3_add(v3_scale(t, lx), v3_scale(bt, ly)), v3_scale(n, lz));
}

/* Power heuristic weight of density a against b. */
static double pt__power(double a, double b)
{
    double a2 = a * a, b2 = b * b;
    return a2 + b2 > 0 ? a2 / (a2 + b2) : 0;
}

/* One sample of item g (a group, or a point when c->pts is set): the
 * radiance estimate; *vertices and *rays count the work. A group's sample
 * starts at a uniform point of it; a point's at the point itself (and
 * leaves PT__D_START unused). */
static vec3_t pt__path(const pt__ctx_t *c, int g, uint64_t sample, long long *vertices, uint64_t *rays)
{
    const scene_t *s = c->s;
    const pt_opts_t *o = c->o;
    const double aE = c->emit.area;
    const int use_light = o->strategy != PT_BSDF && c->emit.n > 0;
    const int use_hits = o->strategy != PT_NEE;
    uint64_t key = rng_hash(o->seed, (uint64_t)g, sample, 0, c->purpose);
    int poly;
    vec3_t x;
    if (c->pts) {
        x = c->pts[g].x;
        poly = c->pts[g].poly;
    } else {
        x = pt__sample(c, &c->groups[g], rng_unit_at(key, PT__D_START), rng_unit_at(key, PT__D_START + 1),
                       rng_unit_at(key, PT__D_START + 2), &poly);
    }
    const scene_material_t *m = &s->mats[s->polys[poly].material];
    vec3_t L = m->ke, T = v3(1, 1, 1);
    for (int k = 0;; k++) {
        if (k > 0)
            key = rng_hash(o->seed, (uint64_t)g, sample, (uint64_t)k, c->purpose);
        (*vertices)++;
        vec3_t n = s->polys[poly].plane.n, rho = m->kd;
        vec3_t Trho = v3_mul(T, rho);
        if (!(pt__maxc(Trho) > 0))
            break;
        /* Direct light from the area emitters: one point by area. */
        if (use_light) {
            int ep;
            vec3_t y = pt__sample(c, &c->emit, rng_unit_at(key, PT__D_LIGHT), rng_unit_at(key, PT__D_LIGHT + 1),
                                  rng_unit_at(key, PT__D_LIGHT + 2), &ep);
            vec3_t d = v3_sub(y, x);
            double d2 = v3_dot(d, d), dl = sqrt(d2);
            if (ep != poly && d2 > 0) {
                double cx = v3_dot(n, d) / dl, cy = -v3_dot(s->polys[ep].plane.n, d) / dl;
                if (cx > 0 && cy > 0) {
                    (*rays)++;
                    if (!trace_occluded(c->t, x, y)) {
                        double w = o->strategy == PT_MIS ? pt__power(d2 / (aE * cy), cx / M_PI) : 1.0;
                        double gk = cx * cy * aE / (M_PI * d2) * w;
                        L = v3_add(L, v3_scale(v3_mul(Trho, s->mats[s->polys[ep].material].ke), gk));
                    }
                }
            }
        }
        /* Point lights: irradiance I cos / d^2, all of them. */
        for (int l = 0; l < s->nlights; l++) {
            vec3_t d = v3_sub(s->lights[l].pos, x);
            double d2 = v3_dot(d, d);
            double cx = d2 > 0 ? v3_dot(n, d) / sqrt(d2) : 0;
            if (cx > 0) {
                (*rays)++;
                if (!trace_occluded(c->t, x, s->lights[l].pos))
                    L = v3_add(L, v3_scale(v3_mul(Trho, s->lights[l].intensity), cx / (M_PI * d2)));
            }
        }
        if (k + 1 >= o->max_depth)
            break;
        /* Russian roulette: continue with probability q, the survivors
         * weighted by 1 / q. */
        T = Trho;
        if (k >= o->rr_depth) {
            double q = fmin(PT__RR_MAX, pt__maxc(T));
            if (rng_unit_at(key, PT__D_RR) >= q)
                break;
            T = v3_scale(T, 1.0 / q);
        }
        /* Bounce: cosine-weighted, so rho / pi * cos / pdf = rho (in T). */
        vec3_t w = pt__cosine_dir(n, rng_unit_at(key, PT__D_DIR), rng_unit_at(key, PT__D_DIR + 1));
        trace_hit_t hit;
        (*rays)++;
        if (!trace_first_hit(c->t, x, v3_add(x, v3_scale(w, c->far)), &hit))
            break; /* into the void: black */
        const scene_poly_t *hp = &s->polys[hit.poly];
        double cy = -v3_dot(hp->plane.n, w);
        if (!(cy > 0))
            break; /* the back of a polygon: black */
        const scene_material_t *hm = &s->mats[hp->material];
        if (use_hits && c->emissive[hit.poly]) {
            double wgt = 1.0;
            if (o->strategy == PT_MIS && use_light) {
                vec3_t d = v3_sub(hit.point, x);
                double cx = v3_dot(n, w);
                wgt = pt__power(cx / M_PI, v3_dot(d, d) / (aE * cy));
            }
            L = v3_add(L, v3_scale(v3_mul(T, hm->ke), wgt));
        }
        x = hit.point;
        poly = hit.poly;
        m = hm;
    }
    return L;
}

/* ---- tasks ------------------------------------------------------------------------------ */

static void pt__acc_add(pt__acc_t *a, vec3_t v)
{
    a->n++;
    vec3_t d = v3_sub(v, a->mean);
    a->mean = v3_add(a->mean, v3_scale(d, 1.0 / (double)a->n));
    a->m2 = v3_add(a->m2, v3_mul(d, v3_sub(v, a->mean)));
}

/* a += b (Chan et al.'s pairwise combination). */
static void pt__acc_merge(pt__acc_t *a, const pt__acc_t *b)
{
    if (b->n == 0)
        return;
    long long n = a->n + b->n;
    vec3_t d = v3_sub(b->mean, a->mean);
    double fb = (double)b->n / (double)n, fab = (double)a->n * (double)b->n / (double)n;
    a->mean = v3_add(a->mean, v3_scale(d, fb));
    a->m2 = v3_add(v3_add(a->m2, b->m2), v3_scale(v3_mul(d, d), fab));
    a->n = n;
    a->vertices += b->vertices;
    a->rays += b->rays;
    a->time += b->time;
}

static void pt__task(void *ud, int index, int thread)
{
    (void)thread;
    pt__ctx_t *c = ud;
    double t0 = rb_now();
    int g = c->task_group[index];
    long long first = (long long)c->task_block[index] * c->block;
    long long end = RB_MIN(first + c->block, (long long)c->o->samples);
    pt__acc_t *a = &c->acc[index];
    memset(a, 0, sizeof *a);
    for (long long i = first; i < end; i++)
        pt__acc_add(a, pt__path(c, g, (uint64_t)i, &a->vertices, &a->rays));
    a->time = rb_now() - t0;
}

/* The emitters' set, after the ntri triangles already in c->tri, and the
 * bounce ray length. */
static void pt__setup_emitters(pt__ctx_t *c, int ntri)
{
    const scene_t *s = c->s;
    c->emit.first = ntri;
    for (int i = 0; i < s->npolys; i++) {
        vec3_t ke = s->mats[s->polys[i].material].ke;
        if (pt__maxc(ke) > 0) {
            c->emissive[i] = 1;
            pt__add_fan(c, &ntri, i);
        }
    }
    c->emit.n = ntri - c->emit.first;
    pt__finish_set(c, &c->emit);
    vec3_t ext = v3_sub(s->maxs, s->mins);
    c->far = 2 * v3_len(ext) + 1e-300;
}

/* Trace items [0, nitems) (groups or points), those with live[i] set,
 * o->samples each, and fill out[0 .. nitems) (a dead item gets zeros;
 * area is left to the caller). */
static void pt__run(pt__ctx_t *c, const uint8_t *live_item, int nitems, pt_result_t *out)
{
    const pt_opts_t *o = c->o;
    /* Tasks: (item, block) for the live items; at most
     * live x ceil(PT__TASKS / live) < live + PT__TASKS of them. */
    int live = 0;
    for (int g = 0; g < nitems; g++)
        live += live_item[g] != 0;
    long long blocks = (o->samples + PT__BLOCK_MIN - 1) / PT__BLOCK_MIN;
    blocks = RB_MAX(1, RB_MIN(blocks, (PT__TASKS + RB_MAX(live, 1) - 1) / RB_MAX(live, 1)));
    c->block = (o->samples + blocks - 1) / blocks;
    blocks = (o->samples + c->block - 1) / c->block;
    long long ntasks = (long long)live * blocks;
    assert(ntasks < (long long)live + PT__TASKS && ntasks <= INT_MAX);
    c->task_group = rb_malloc((size_t)RB_MAX(ntasks, 1) * sizeof *c->task_group);
    c->task_block = rb_malloc((size_t)RB_MAX(ntasks, 1) * sizeof *c->task_block);
    c->acc = rb_calloc((size_t)RB_MAX(ntasks, 1), sizeof *c->acc);
    int k = 0;
    for (int g = 0; g < nitems; g++)
        if (live_item[g])
            for (int b = 0; b < blocks; b++) {
                c->task_group[k] = g;
                c->task_block[k] = b;
                k++;
            }
    threads_run((int)ntasks, o->threads, pt__task, c);

    /* Reduce in task order: the same bits whatever ran where. */
    k = 0;
    for (int g = 0; g < nitems; g++) {
        pt_result_t *r = &out[g];
        memset(r, 0, sizeof *r);
        if (!live_item[g])
            continue;
        pt__acc_t a;
        memset(&a, 0, sizeof a);
        for (int b = 0; b < blocks; b++, k++)
            pt__acc_merge(&a, &c->acc[k]);
        r->samples = a.n;
        r->mean = a.mean;
        if (a.n > 1) {
            double f = 1.0 / ((double)(a.n - 1) * (double)a.n);
            r->se = v3(sqrt(a.m2.x * f), sqrt(a.m2.y * f), sqrt(a.m2.z * f));
        }
        r->mean_vertices = (double)a.vertices / (double)a.n;
        r->rays = a.rays;
        r->time = a.time;
    }
    free(c->task_group);
    free(c->task_block);
    free(c->acc);
}

int pt_estimate(const scene_t *s, const tracer_t *t, const int *group, int ngroups, const pt_opts_t *o,
                pt_result_t *out, rb_err_t *err)
{
    int rc = pt_opts_check(o, err);
    if (rc < 0)
        return rc;
    if (!s || !t || (!group && s->npolys > 0) || ngroups < 0 || (!out && ngroups > 0))
        return rb_err_set(err, RB_EINVAL, "pathtrace: scene, tracer, groups and results are required");
    int ntri_max = 0;
    for (int i = 0; i < s->npolys; i++) {
        if (group[i] < -1 || group[i] >= ngroups)
            return rb_err_set(err, RB_EINVAL, "pathtrace: polygon %d: group %d out of range (%d groups)", i,
                              group[i], ngroups);
        ntri_max += 2 * (s->polys[i].n - 2); /* its group's set and perhaps the emitters' */
    }

    pt__ctx_t c;
    memset(&c, 0, sizeof c);
    c.s = s;
    c.t = t;
    c.o = o;
    c.purpose = PT__PURPOSE;
    c.tri = rb_malloc((size_t)RB_MAX(ntri_max, 1) * sizeof *c.tri);
    c.cdf = rb_malloc((size_t)RB_MAX(ntri_max, 1) * sizeof *c.cdf);
    c.groups = rb_calloc((size_t)RB_MAX(ngroups, 1), sizeof *c.groups);
    c.emissive = rb_calloc((size_t)RB_MAX(s->npolys, 1), 1);

    /* Group sets: polygons bucketed by group in index order (a counting
     * sort), so each set's triangles are contiguous. */
    int *count = rb_calloc((size_t)ngroups + 1, sizeof *count);
    for (int i = 0; i < s->npolys; i++)
        if (group[i] >= 0)
            count[group[i] + 1] += s->polys[i].n - 2;
    for (int g = 0; g < ngroups; g++) {
        c.groups[g].first = count[g];
        count[g + 1] += count[g];
    }
    int *fill = rb_malloc((size_t)RB_MAX(ngroups, 1) * sizeof *fill);
    for (int g = 0; g < ngroups; g++)
        fill[g] = c.groups[g].first;
    for (int i = 0; i < s->npolys; i++) {
        int g = group[i];
        if (g < 0)
            continue;
        int before = fill[g];
        pt__add_fan(&c, &fill[g], i);
        c.groups[g].n += fill[g] - before;
    }
    int ntri = ngroups > 0 ? count[ngroups] : 0;
    for (int g = 0; g < ngroups; g++)
        pt__finish_set(&c, &c.groups[g]);
    free(fill);
    free(count);
    pt__setup_emitters(&c, ntri);
    assert(c.emit.first + c.emit.n <= ntri_max);

    uint8_t *live = rb_calloc((size_t)RB_MAX(ngroups, 1), 1);
    for (int g = 0; g < ngroups; g++)
        live[g] = c.groups[g].n > 0 && c.groups[g].area > 0;
    pt__run(&c, live, ngroups, out);
    for (int g = 0; g < ngroups; g++)
        out[g].area = c.groups[g].area;
    free(live);
    free(c.tri);
    free(c.cdf);
    free(c.groups);
    free(c.emissive);
    return 0;
}

int pt_points(const scene_t *s, const tracer_t *t, const pt_point_t *pts, int n, const pt_opts_t *o,
              pt_result_t *out, rb_err_t *err)
{
    int rc = pt_opts_check(o, err);
    if (rc < 0)
        return rc;
    if (!s || !t || n < 0 || (n > 0 && (!pts || !out)))
        return rb_err_set(err, RB_EINVAL, "pathtrace: scene, tracer, points and results are required");
    for (int i = 0; i < n; i++) {
        vec3_t x = pts[i].x;
        if (pts[i].poly < 0 || pts[i].poly >= s->npolys)
            return rb_err_set(err, RB_EINVAL, "pathtrace: point %d: polygon %d out of range (%d polygons)", i,
                              pts[i].poly, s->npolys);
        if (!isfinite(x.x) || !isfinite(x.y) || !isfinite(x.z))
            return rb_err_set(err, RB_EINVAL, "pathtrace: point %d: coordinates not finite", i);
    }
    int ntri_max = 0;
    for (int i = 0; i < s->npolys; i++)
        ntri_max += s->polys[i].n - 2;

    pt__ctx_t c;
    memset(&c, 0, sizeof c);
    c.s = s;
    c.t = t;
    c.o = o;
    c.purpose = PT__PURPOSE_POINTS;
    c.tri = rb_malloc((size_t)RB_MAX(ntri_max, 1) * sizeof *c.tri);
    c.cdf = rb_malloc((size_t)RB_MAX(ntri_max, 1) * sizeof *c.cdf);
    c.emissive = rb_calloc((size_t)RB_MAX(s->npolys, 1), 1);
    pt__setup_emitters(&c, 0);
    assert(c.emit.n <= ntri_max);

    /* The points onto their planes, exactly as sampled points lie: the
     * shadow and bounce rays then leave the surface as a group's do. */
    pt_point_t *p = rb_malloc((size_t)RB_MAX(n, 1) * sizeof *p);
    uint8_t *live = rb_malloc((size_t)RB_MAX(n, 1));
    for (int i = 0; i < n; i++) {
        const plane_t *pl = &s->polys[pts[i].poly].plane;
        p[i].poly = pts[i].poly;
        p[i].x = v3_sub(pts[i].x, v3_scale(pl->n, v3_dot(pl->n, pts[i].x) - pl->d));
        live[i] = 1;
    }
    c.pts = p;
    pt__run(&c, live, n, out);
    free(live);
    free(p);
    free(c.tri);
    free(c.cdf);
    free(c.emissive);
    return 0;
}

int pt_load_obj(scene_t *s, const char *path, const char *const *lights, int n, rb_err_t *err)
{
    int rc = obj_load(s, path, err);
    for (int i = 0; rc == 0 && i < n; i++) {
        scene_light_t l;
        rc = scene_parse_light(lights[i], &l, err);
        if (rc == 0 && scene_add_light(s, l.pos, l.intensity) != 0)
            rc = rb_err_set(err, RB_ELIMIT, "--light: too many lights");
    }
    return rc == 0 ? scene_finish(s, err) : rc;
}
