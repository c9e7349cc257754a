/*
 * trace_impl.h - private to trace.c and trace_embree.c: the tracer struct
 * and the Embree backend's entry points. trace.c never sees Embree's
 * headers; trace_embree.c is the only file that does.
 *
 * Everything here is written once by trace_new and read-only afterwards,
 * which is what makes every trace call safe from any number of threads.
 */
#ifndef RB_TRACE_IMPL_H
#define RB_TRACE_IMPL_H

#include "trace.h"

#include <math.h>

/* A BSP node as the walk reads it: 48 bytes, the plane first. */
typedef struct trace__node {
    double n[3], d;   /* plane n.x = d, unit n, front positive */
    int child[2];     /* [0] front, [1] back; < 0 is a leaf (no polygons) */
    int first_face;   /* into tracer->faces */
    int nfaces;
} trace__node_t;

/* A face on a node's plane, tested against its polygon's own plane (the
 * node's may be a coplanar neighbour's, a few eps away), so that the
 * crossing point and t are exactly the brute-force reference's. The edge
 * equations edges[first_edge .. + nedges] are in the two coordinates
 * (u, v) left when the plane normal's dominant axis is dropped:
 * u = (axis + 1) % 3, v = (axis + 2) % 3. 48 bytes. */
typedef struct trace__face {
    double n[3], d;
    int poly;         /* scene polygon */
    int first_edge;
    unsigned nedges : 30;
    unsigned axis : 2;
} trace__face_t;

/* A 2D edge function in the face's (u, v) projection, normalised so that
 * a*u + b*v + c is the signed in-plane distance in world units from the
 * edge's line of a point on the plane, positive inside. */
typedef struct trace__edge {
    double a, b, c;
} trace__edge_t;

/* The brute-force reference: a scene polygon with its plane and 3D edge
 * planes (in . p - off is the in-plane distance, positive inside). */
typedef struct trace__bedge {
    vec3_t in;
    double off;
} trace__bedge_t;

typedef struct trace__bpoly {
    plane_t pl;
    int first_edge;
    int nedges;
} trace__bpoly_t;

struct trace__embree; /* trace_embree.c */

struct tracer {
    trace_backend_t be;
    const scene_t *s;
    const bsp_t *b;
    double eps;       /* open-segment rule and plane tolerance (world units) */
    double slab;      /* half-width of the band around a node plane whose
                         points the walk hands to both children */
    /* bsp */
    trace__node_t *nodes;
    int nnodes;
    int root;         /* child code: node index, or < 0 for a single leaf */
    trace__face_t *faces;
    int nfaces;
    trace__edge_t *edges;
    int nedges;
    /* brute */
    trace__bpoly_t *bpolys;
    int nbpolys;
    trace__bedge_t *bedges;
    int nbedges;
    /* embree */
    struct trace__embree *emb;
};

/* Embree backend (trace_embree.c). Without RB_HAVE_EMBREE, trace__embree_new
 * fails with a message saying so and the others are never called. */
int trace__embree_available(void);
int trace__embree_new(tracer_t *t, rb_err_t *err);
void trace__embree_free(tracer_t *t);
int trace__embree_occluded(const tracer_t *t, vec3_t a, vec3_t b);
int trace__embree_first_hit(const tracer_t *t, vec3_t a, vec3_t b, trace_hit_t *hit);
void trace__embree_occluded_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, uint8_t *out);
void trace__embree_first_hit_many(const tracer_t *t, vec3_t a, const vec3_t *b, int n, trace_hit_t *hit);
size_t trace__embree_memory(const tracer_t *t);

/* The rule every backend applies to a polygon's own plane, da and db being
 * the segment ends' signed distances from it: the t of the crossing if the
 * open segment crosses the plane strictly inside (tmin, tmax), else -1. A
 * segment lying in the plane (both ends within eps) does not cross it. */
static inline double trace__cross(double da, double db, double eps, double tmin, double tmax)
{
    if (!((da > 0 && db < 0) || (da < 0 && db > 0)))
        return -1;
    if (fabs(da) <= eps && fabs(db) <= eps)
        return -1;
    double t = da / (da - db);
    return t > tmin && t < tmax ? t : -1;
}

/* Refine a hit on scene polygon `poly` to double precision against the
 * polygon's own plane: updates hit->t and hit->point when the segment
 * crosses that plane, leaves them otherwise. Fills hit->poly. */
void trace__refine_hit(const tracer_t *t, vec3_t a, vec3_t b, int poly, trace_hit_t *hit);

#endif
