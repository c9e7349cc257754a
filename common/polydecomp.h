/*
 * polydecomp.h - polygon decomposition: one input face (n points, in any
 * order a modeller or an exporter wrote them) cleaned, validated and cut
 * into convex planar polygons, counter-clockwise from the face's front.
 *
 * What is dropped, and why, is reported; what is kept is emitted through a
 * callback, piece by piece, in a fixed order. scene_add_face (scene.h) is
 * the caller: it stores the pieces and turns the result into stats and
 * warnings.
 *
 * Tolerances are relative to the face's own size, so that a millimetre
 * prop and a kilometre of terrain are judged alike (see polydecomp.c).
 */
#ifndef RB_POLYDECOMP_H
#define RB_POLYDECOMP_H

#include "vec.h"

/* Called once per piece: n >= 3 points, convex and planar, src[k] the
 * index in the input face of point k (pieces only ever reuse the input's
 * points, never make new ones, so whatever a caller keeps per input point
 * -- a vertex normal -- follows them; of a run of consecutive repeated
 * points the first is the one kept). p and src are only valid during the
 * call. */
typedef void (*polydecomp_emit_fn)(void *ud, const vec3_t *p, const int *src, int n);

typedef struct polydecomp_result {
    int pieces;      /* pieces emitted; 0: the face was dropped */
    int split;       /* 1: non-convex or non-planar, cut into the pieces */
    int planar;      /* the face is planar within tolerance (split: convex
                      * pieces; else triangles) */
    const char *why; /* pieces == 0: why it was dropped (a static string) */
} polydecomp_result_t;

/* Decompose face p of n >= 3 finite points: emit its pieces and fill *r.
 * Consecutive repeated points are merged first; faces with fewer than 3
 * distinct points, no area, a self-crossing boundary, or nothing left
 * after splitting are dropped (nothing emitted). Allocates only scratch,
 * freed before returning. */
void polydecomp_face(const vec3_t *p, int n, polydecomp_emit_fn emit, void *ud, polydecomp_result_t *r);

/* An orthonormal basis (u, v) of the plane with unit normal n such that
 * u x v = n: the 2D frame faces are projected onto (scenedup.c projects
 * coplanar polygons onto it too). */
void polydecomp_basis(vec3_t n, vec3_t *u, vec3_t *v);

#endif
