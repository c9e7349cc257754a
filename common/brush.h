/*
 * brush.h - convex brushes (intersections of half-spaces) to polygons, and
 * the CSG union of a set of brushes: the faces of each brush that are not
 * hidden inside another, which are the surfaces a level shows.
 *
 * A brush is given by planes whose normals point out of it; it is the
 * intersection of their back half-spaces. Each plane's face is a huge
 * square on it clipped by every other plane. A brush is rejected if a
 * plane is degenerate (zero normal), if it is empty or unbounded (open),
 * or if fewer than 4 planes bound it. Redundant planes (whose face clips
 * to nothing, or a repeated plane) are dropped.
 *
 * The union, as qbsp's CSG does it: a face of brush A loses the parts
 * inside any brush B that hides (solid). On B's boundary: where A's face
 * lies on a plane of B facing the other way (the two brushes touch) it is
 * inside; on a plane of B facing the same way (overlapping coplanar faces)
 * it is kept by exactly one of the two: the brush added first. Non-hiding
 * brushes (liquids) are clipped by solid ones and by each other, and clip
 * no solid's faces.
 *
 * Cost: the faces of each brush against the brushes whose bounds touch
 * its own, each clip a linear pass over a face's points.
 */
#ifndef RB_BRUSH_H
#define RB_BRUSH_H

#include "rb.h"
#include "vec.h"
#include "winding.h"

/* Half-size of the square a face starts from; a brush reaching beyond
 * BRUSH_MAX_EXTENT from the origin is open. */
#define BRUSH_START_EXTENT 1e8
#define BRUSH_MAX_EXTENT 1e7

typedef struct brush_face {
    winding_t *w;   /* the face on its plane, outward normal; owned */
    plane_t plane;
    int tag;        /* the caller's tag of the plane (a map side index) */
    int emit;       /* 1 if the face is a surface, 0 if it only bounds (skip, hint) */
} brush_face_t;

typedef struct brush {
    int id;                   /* the caller's id (a map brush index) */
    int first_face, nfaces;   /* set->faces[first_face ..]: one per non-redundant plane */
    vec3_t mins, maxs;
    int hides;                /* 1: solid, hides the faces inside it */
} brush_t;

typedef struct brush_set {
    brush_t *b;
    int n, cap;
    brush_face_t *f;
    int nf, capf;
    double eps;
} brush_set_t;

/* A visible piece of a face after the union. */
typedef struct brush_piece {
    winding_t *w;   /* owned by the array holder */
    int brush;      /* index into set->b */
    int face;       /* index into set->f */
} brush_piece_t;

/* An empty set; eps is the plane epsilon (distances below it are zero). */
void brush_set_init(brush_set_t *set, double eps);
void brush_set_free(brush_set_t *set);

/* Add the brush bounded by planes pl[0..n) (normals outward, unit
 * length), with per-plane tags and emit flags (emit may be NULL: all 1).
 * Returns the brush's index, or RB_EINVAL with a reason in why (the brush
 * is not added). */
int brush_add(brush_set_t *set, const plane_t *pl, const int *tags, const int *emit, int n, int id, int hides,
              char *why, size_t whylen);

/* The union: every visible piece of every emitted face, in brush and face
 * order. Returns the count and *out (free each w, then the array, or use
 * brush_pieces_free). */
int brush_csg(const brush_set_t *set, brush_piece_t **out);
/* The same, and the pieces of the solid brushes' faces that only bound
 * (emit 0: skip, nodraw): with them the pieces are the whole boundary of
 * the solid union, which the outside flood needs; the caller tells them
 * by set->f[piece.face].emit. */
int brush_csg_sealed(const brush_set_t *set, brush_piece_t **out);
void brush_pieces_free(brush_piece_t *p, int n);

/* Merge pieces that lie on the same plane, share an edge, have the same
 * group[] value (e.g. the material) and whose union is convex, as qbsp's
 * MergeFaces does: fewer, larger polygons, the same surface. p[0..n) is
 * compacted in place (a merged piece keeps the brush and face of the
 * first); group[] is compacted with it. Returns the new count. */
int brush_merge(const brush_set_t *set, brush_piece_t *p, int *group, int n);

/* 1 if p lies strictly inside brush i (deeper than eps behind every plane). */
int brush_contains(const brush_set_t *set, int i, vec3_t p);

/* Volume of brush i (for tests and statistics). */
double brush_volume(const brush_set_t *set, int i);

#endif
