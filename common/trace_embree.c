/*
 * trace_embree.c - the Embree 3 backend of trace.h. The only file that
 * includes Embree's headers; compiled always, with its body only when the
 * build found them (RB_HAVE_EMBREE).
 *
 * One device and one committed scene per tracer, holding each convex
 * polygon fan-triangulated; primID maps back to the polygon. Embree works
 * in floats, so vertices and rays are taken relative to the centre of the
 * scene's bounds (halving the largest coordinate) and a reported hit is
 * refined in double against the polygon's own plane. The scene is
 * read-only once committed and every call builds its own context and rays
 * on the stack, so calls are safe from any number of threads.
 *
 * The open segment a-b is the ray a + t (b - a) with t in
 * (eps/len, 1 - eps/len). Embree is asked for a slightly wider range and
 * a filter function decides each candidate hit in double with the rule
 * every backend uses (trace__cross against the polygon's own plane), so
 * the end-point cut-off and the in-plane rule are exact here too; only the
 * inside test is Embree's (float, no eps margin).
 */
#include "trace_impl.h"

#include <string.h>

#ifdef RB_HAVE_EMBREE

#include <embree3/rtcore.h>
#include <stdatomic.h>
#include <stdio.h>
#include <stdlib.h>

struct trace__embree {
    RTCDevice dev;
    RTCScene scene;
    int *tri_poly;      /* triangle -> scene polygon */
    plane_t *tri_plane; /* triangle -> its polygon's plane (for the filter) */
    int ntris;
    vec3_t centre;      /* subtracted from every point handed to Embree */
    atomic_llong bytes; /* Embree's own allocations (memory monitor) */
    char error[160];    /* first error Embree reported */
};

/* What the filter needs to redo a hit in double: the context Embree hands
 * it is this struct's first member. Ray ids index b[] and tmin[]. */
typedef struct trace__ectx {
    struct RTCIntersectContext ctx;
    const tracer_t *t;
    vec3_t a;
    const vec3_t *b;
    const double *tmin; /* eps / len of each segment */
} trace__ectx_t;

static void trace__embree_filter(const struct RTCFilterFunctionNArguments *args)
{
    const trace__ectx_t *c = (const trace__ectx_t *)args->context;
    const tracer_t *t = c->t;
    const struct trace__embree *e = t->emb;
    unsigned n = args->N;
    const unsigned *ray = (const unsigned *)args->ray;
    const unsigned *hit = (const unsigned *)args->hit;
    for (unsigned i = 0; i < n; i++) {
        if (!args->valid[i])
            continue;
        unsigned id = ray[10 * n + i], prim = hit[5 * n + i];
        plane_t pl = e->tri_plane[prim];
        double tmin = c->tmin[id];
        if (trace__cross(plane_dist(pl, c->a), plane_dist(pl, c->b[id]), t->eps, tmin, 1 - tmin) < 0)
            args->valid[i] = 0;
    }
}

static void trace__embree_error(void *ud, enum RTCError code, const char *str)
{
    struct trace__embree *e = ud;
    if (!e->error[0])
        snprintf(e->error, sizeof e->error, "embree error %d: %s", (int)code, str ? str : "?");
}

static bool trace__embree_monitor(void *ud, ssize_t bytes, bool post)
{
    /* Called once per allocation (bytes > 0) and per release (< 0),
     * including the undo of an allocation that failed. */
    struct trace__embree *e = ud;
    atomic_fetch_add(&e->bytes, (long long)bytes);
    return true;
}

int trace__embree_available(void)
{
    return 1;
}

int trace__embree_new(tracer_t *t, rb_err_t *err)
{
    const scene_t *s = t->s;
    struct trace__embree *e = rb_calloc(1, sizeof *e);
    atomic_init(&e->bytes, 0);
    t->emb = e;
    e->centre = v3_scale(v3_add(s->mins, s->maxs), 0.5);
    if (!v3_finite(e->centre))
        e->centre = v3(0, 0, 0);
    e->dev = rtcNewDevice(NULL);
    if (!e->dev)
        return rb_err_set(err, RB_EINVAL, "trace: embree device creation failed (error %d)",
                          (int)rtcGetDeviceError(NULL));
    rtcSetDeviceErrorFunction(e->dev, trace__embree_error, e);
    rtcSetDeviceMemoryMonitorFunction(e->dev, trace__embree_monitor, e);

    for (int i = 0; i < s->npolys; i++)
        e->ntris += s->polys[i].n - 2;
    e->tri_poly = rb_malloc((size_t)RB_MAX(e->ntris, 1) * sizeof *e->tri_poly);
    e->tri_plane = rb_malloc((size_t)RB_MAX(e->ntris, 1) * sizeof *e->tri_plane);

    e->scene = rtcNewScene(e->dev);
    rtcSetSceneBuildQuality(e->scene, RTC_BUILD_QUALITY_HIGH);
    /* Robust: no optimisations that cost arithmetic accuracy (about 5%
     * slower on the level measured in occluded_many). The filter is the
     * context's, not the geometry's, so that a call may go without it
     * (trace__embree_first_hit_many). */
    rtcSetSceneFlags(e->scene, RTC_SCENE_FLAG_ROBUST | RTC_SCENE_FLAG_CONTEXT_FILTER_FUNCTION);
    if (e->ntris > 0) { /* else an empty scene: nothing is ever hit */
        RTCGeometry g = rtcNewGeometry(e->dev, RTC_GEOMETRY_TYPE_TRIANGLE);
        rtcSetGeometryBuildQuality(g, RTC_BUILD_QUALITY_HIGH);
        float *vb = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_VERTEX, 0, RTC_FORMAT_FLOAT3, 3 * sizeof(float),
                                            (size_t)RB_MAX(s->nverts, 1));
        unsigned *ib = rtcSetNewGeometryBuffer(g, RTC_BUFFER_TYPE_INDEX, 0, RTC_FORMAT_UINT3, 3 * sizeof(unsigned),
                                               (size_t)RB_MAX(e->ntris, 1));
        if (!vb || !ib) {
            rtcReleaseGeometry(g);
            return rb_err_set(err, RB_EINVAL, "trace: embree buffers: %s", e->error);
        }
        for (int i = 0; i < s->nverts; i++) {
            vec3_t p = v3_sub(s->verts[i], e->centre);
            vb[3 * i + 0] = (float)p.x;
            vb[3 * i + 1] = (float)p.y;
            vb[3 * i + 2] = (float)p.z;
        }
        int k = 0;
        for (int i = 0; i < s->npolys; i++) {
            const scene_poly_t *sp = &s->polys[i];
            for (int j = 1; j + 1 < sp->n; j++) {
                ib[3 * k + 0] = (unsigned)sp->first;
                ib[3 * k + 1] = (unsigned)(sp->first + j);
                ib[3 * k + 2] = (unsigned)(sp->first + j + 1);
                e->tri_poly[k] = i;
                e->tri_plane[k++] = sp->plane;
            }
        }
        rtcCommitGeometry(g);
        rtcAttachGeometry(e->scene, g);
        rtcReleaseGeometry(g);
    }
    rtcCommitScene(e->scene);
    if (e->error[0])
        return rb_err_set(err, RB_EINVAL, "trace: %s", e->error);
    return 0;
}

void trace__embree_free(tracer_t *t)
{
    struct trace__embree *e = t->emb;
    if (!e)
        return;
    if (e->scene)
        rtcReleaseScene(e->scene);
    if (e->dev)
        rtcReleaseDevice(e->dev);
    free(e->tri_poly);
    free(e->tri_plane);
    free(e);
    t->emb = NULL;
}

size_t trace__embree_memory(const tracer_t *t)
{
    const struct trace__embree *e = t->emb;
    long long b = atomic_load(&((struct trace__embree *)e)->bytes);
    return sizeof *e + (size_t)e->ntris * (sizeof *e->tri_poly + sizeof *e->tri_plane) + (size_t)(b > 0 ? b : 0);
}

/* Fill ray with the open segment a-b and *tmin with eps / len; returns 0
 * if it is too short to be blocked at all. */
static inline int trace__embree_ray(const tracer_t *t, vec3_t a, vec3_t b, struct RTCRay *r, double *tmin)
{
    const struct trace__embree *e = t->emb;
    vec3_t ab = v3_sub(b, a);
    double len = v3_len(ab);
    if (!(len > 2 * t->eps))
        return 0;
    *tmin = t->eps / len;
    vec3_t o = v3_sub(a, e->centre);
    r->org_x = (float)o.x;
    r->org_y = (float)o.y;
    r->org_z = (float)o.z;
    r->dir_x = (float)ab.x;
    r->dir_y = (float)ab.y;
    r->dir_z = (float)ab.z;
    /* Half the cut-off on each side: the filter applies the exact one. */
    r->tnear = (float)(0.5 * t->eps / len);
    r->tfar = (float)(1 - 0.5 * t->eps / len);
    r->time = 0;
    r->mask = 0xffffffffu;
    r->id = 0;
    r->flags = 0;
    return 1;
}

static void trace__embree_ctx(trace__ectx_t *c, const tracer_t *t, vec3_t a, const vec3_t *b,
                              const double *tmin, int coherent)
{
    rtcInitIntersectContext(&c->ctx);
    c->ctx.filter = trace__embree_filter;
    if (coherent)
        c->ctx.flags = RTC_INTERSECT_CONTEXT_FLAG_COHERENT;
    c->t = t;
    c->a = a;
    c->b = b;
    c->tmin = tmin;
}

int trace__embree_occluded(const tracer_t *t, vec3_t a, vec3_t b)
{
    struct RTCRay r;
    double tmin;
    if (!trace__embree_ray(t, a, b, &r, &tmin))
        return 0;
    trace__ectx_t c;
    trace__embree_ctx(&c, t, a, &b, &tmin, 0);
    rtcOccluded1(t->emb->scene, &c.ctx, &r);
    return r.tfar < 0;
}

int trace__embree_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit)
{
    struct RTCRayHit rh;
    double tmin;
    if (!trace__embree_ray(t, a, b, &rh.ray, &tmin))
        return 0;
    rh.hit.geomID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.primID = RTC_INVALID_GEOMETRY_ID;
    rh.hit.instID[0] = RTC_INVALID_GEOMETRY_ID;
    trace__ectx_t c;
    trace__embree_ctx(&c, t, a, &b, &tmin, 0);
    rtcIntersect1(t->emb->scene, &c.ctx, &rh);
    if (rh.hit.geomID == RTC_INVALID_GEOMETRY_ID || rh.hit.primID >= (unsigned)t->emb->ntris)
        return 0;
    hit->t = rh.ray.tfar;
    trace__refine_hit(t, a, b, t->emb->tri_poly[rh.hit.primID], hit);
    return 1;
}

/* Targets handled per batch of trace__embree_occluded_many. */
#define TRACE_EMBREE_BATCH 1024
/* Fewer targets than this go one by one: a packet of a few live rays
 * costs about what 16 do (the lightmap kernel's and direct light's short
 * batches; measured on E1M1's luxel phase, the replay of its shadow rays
 * went from 5.8 to 6.9 M rays/s per core). */
#define TRACE_EMBREE_FEW 8

/* The batch of n (<= TRACE_EMBREE_BATCH) targets as indices into b, in
 * order[], sorted by the octant of their direction from a, so that a
 * packet's rays head the same way. */
static void trace__embree_octants(vec3_t a, const vec3_t *b, int n, int *order)
{
    unsigned char oct[TRACE_EMBREE_BATCH];
    int start[9] = {0};
    for (int j = 0; j < n; j++) {
        vec3_t d = v3_sub(b[j], a);
        oct[j] = (unsigned char)((d.x < 0) | (d.y < 0) << 1 | (d.z < 0) << 2);
        start[oct[j] + 1]++;
    }
    for (int k = 0; k < 8; k++)
        start[k + 1] += start[k];
    for (int j = 0; j < n; j++)
        order[start[oct[j]]++] = j;
}

void trace__embree_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out)
{
    /* One origin, many targets, as 16-wide packets (measured on a level of
     * 3.8k polygons, one origin to 64 targets 0.5-6 m away: 16-wide packets
     * ~6 M/s, rtcOccluded1M streams ~5.7, single rays ~5.4, 8-wide ~4.6).
     * Sorting each batch by the octant of the direction first, so that a
     * packet's rays head the same way, brings packets to ~7 M/s. */
    if (n < TRACE_EMBREE_FEW) {
        for (int j = 0; j < n; j++)
            out[j] = (uint8_t)trace__embree_occluded(t, a, b[j]);
        return;
    }
    int order[TRACE_EMBREE_BATCH];
    for (int i0 = 0; i0 < n; i0 += TRACE_EMBREE_BATCH) {
        int m = RB_MIN(TRACE_EMBREE_BATCH, n - i0);
        trace__embree_octants(a, b + i0, m, order);
        for (int j = 0; j < m; j++)
            order[j] += i0;

        for (int q0 = 0; q0 < m; q0 += 16) {
            int np = RB_MIN(16, m - q0);
            struct RTCRay16 p;
            _Alignas(64) int valid[16]; /* Embree loads it as one vector */
            vec3_t tb[16];
            double tmin[16];
            for (int j = 0; j < 16; j++) {
                struct RTCRay r;
                tb[j] = j < np ? b[order[q0 + j]] : a;
                valid[j] = j < np && trace__embree_ray(t, a, tb[j], &r, &tmin[j]) ? -1 : 0;
                if (!valid[j]) {
                    memset(&r, 0, sizeof r);
                    r.tfar = 1; /* untraced: stays "not blocked" */
                }
                p.org_x[j] = r.org_x;
                p.org_y[j] = r.org_y;
                p.org_z[j] = r.org_z;
                p.dir_x[j] = r.dir_x;
                p.dir_y[j] = r.dir_y;
                p.dir_z[j] = r.dir_z;
                p.tnear[j] = r.tnear;
                p.tfar[j] = r.tfar;
                p.time[j] = 0;
                p.mask[j] = 0xffffffffu;
                p.id[j] = (unsigned)j; /* the filter's index into tb */
                p.flags[j] = 0;
            }
            trace__ectx_t c;
            trace__embree_ctx(&c, t, a, tb, tmin, 1);
            rtcOccluded16(valid, t->emb->scene, &c.ctx, &p);
            for (int j = 0; j < np; j++)
                out[order[q0 + j]] = p.tfar[j] < 0;
        }
    }
}

void trace__embree_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit)
{
    /* The final gather's pattern: one origin, rays over a hemisphere. As
     * 16-wide packets of one octant each, like trace__embree_occluded_many.
     * Without the filter: Embree's nearest candidate is the filter's answer
     * whenever the filter would accept it (the traversal is the same), so
     * only a ray whose nearest candidate the filter rejects (a hit within
     * eps of the origin or the end, or in the polygon's plane) is traced
     * again, with it. The same hits, and the gather's luxels 12% faster
     * (E1M1's .map: 2.67 to 2.36 s on 2 cores). */
    const struct trace__embree *e = t->emb;
    int order[TRACE_EMBREE_BATCH];
    for (int i0 = 0; i0 < n; i0 += TRACE_EMBREE_BATCH) {
        int m = RB_MIN(TRACE_EMBREE_BATCH, n - i0);
        trace__embree_octants(a, b + i0, m, order);
        for (int q0 = 0; q0 < m; q0 += 16) {
            int np = RB_MIN(16, m - q0);
            struct RTCRayHit16 p;
            _Alignas(64) int valid[16];
            vec3_t tb[16];
            double tmin[16];
            for (int j = 0; j < 16; j++) {
                struct RTCRay r;
                tb[j] = j < np ? b[i0 + order[q0 + j]] : a;
                valid[j] = j < np && trace__embree_ray(t, a, tb[j], &r, &tmin[j]) ? -1 : 0;
                if (!valid[j]) {
                    memset(&r, 0, sizeof r);
                    r.tfar = 1;
                }
                p.ray.org_x[j] = r.org_x;
                p.ray.org_y[j] = r.org_y;
                p.ray.org_z[j] = r.org_z;
                p.ray.dir_x[j] = r.dir_x;
                p.ray.dir_y[j] = r.dir_y;
                p.ray.dir_z[j] = r.dir_z;
                p.ray.tnear[j] = r.tnear;
                p.ray.tfar[j] = r.tfar;
                p.ray.time[j] = 0;
                p.ray.mask[j] = 0xffffffffu;
                p.ray.id[j] = (unsigned)j;
                p.ray.flags[j] = 0;
                p.hit.geomID[j] = RTC_INVALID_GEOMETRY_ID;
                p.hit.primID[j] = RTC_INVALID_GEOMETRY_ID;
                p.hit.instID[0][j] = RTC_INVALID_GEOMETRY_ID;
            }
            trace__ectx_t c;
            trace__embree_ctx(&c, t, a, tb, tmin, 1);
            c.ctx.filter = NULL;
            rtcIntersect16(valid, e->scene, &c.ctx, &p);
            for (int j = 0; j < np; j++) {
                trace_hit_t *h = &hit[i0 + order[q0 + j]];
                if (!valid[j] || p.hit.geomID[j] == RTC_INVALID_GEOMETRY_ID || p.hit.primID[j] >= (unsigned)e->ntris) {
                    h->poly = -1;
                    continue;
                }
                plane_t pl = e->tri_plane[p.hit.primID[j]];
                if (trace__cross(plane_dist(pl, a), plane_dist(pl, tb[j]), t->eps, tmin[j], 1 - tmin[j]) < 0) {
                    if (!trace__embree_first_hit(t, a, tb[j], h))
                        h->poly = -1; /* the filter's verdict: nothing past the rejected candidate */
                    continue;
                }
                h->t = p.ray.tfar[j];
                trace__refine_hit(t, a, tb[j], e->tri_poly[p.hit.primID[j]], h);
            }
        }
    }
}

#else /* !RB_HAVE_EMBREE */

int trace__embree_available(void)
{
    return 0;
}

int trace__embree_new(tracer_t *t, rb_err_t *err)
{
    return rb_err_set(err, RB_EINVAL,
                      "trace: the embree backend is not compiled in (install libembree-dev 3 and rebuild)");
}

void trace__embree_free(tracer_t *t)
{
}

int trace__embree_occluded(const tracer_t *t, vec3_t a, vec3_t b)
{
    return 0;
}

int trace__embree_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit)
{
    return 0;
}

void trace__embree_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out)
{
    memset(out, 0, (size_t)(n > 0 ? n : 0));
}

void trace__embree_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit)
{
    for (int i = 0; i < n; i++)
        hit[i].poly = -1;
}

size_t trace__embree_memory(const tracer_t *t)
{
    return 0;
}

#endif
