/*
 * phong.h - phong shading of faceted surfaces (Quake's _phong): smoothed
 * vertex normals over a scene's polygons, and the shading normal at a
 * point of a polygon interpolated from them, so a column cut into flat
 * faces is lit as if it were round. Geometry only: the light model uses
 * the normal for its cosine (direct.h), the shadows still leave from the
 * real face.
 *
 * Who smooths with whom: each polygon has a group (a Quake brush model;
 * -1: not smoothed) and an angle. Polygon F's normal at its vertex x is
 * the sum of the plane normals of every polygon G of F's group whose
 * boundary passes through x (within the scene's epsilon: a vertex of G,
 * or a point of one of its edges -- compiled levels are full of T
 * junctions) and whose normal is within F's angle of F's (F itself
 * included), each weighted by the angle G's boundary makes at x (its
 * corner angle, pi in the middle of an edge), normalised. The angle
 * weighting makes the result independent of how a surface was cut into
 * faces: two coplanar halves weigh what the whole did. An edge whose
 * faces meet at more than the angle is left sharp.
 *
 * Inside a polygon the normal is the mean value interpolation (Floater)
 * of its vertex normals, normalised (scene_interp_normal, which OBJ
 * vertex normals use too): smooth, exact on the edges (the
 * linear blend of the edge's two vertices) and linear precision (vertex
 * values that are an affine function of position are interpolated
 * exactly), so on a strip of faces the normal turns linearly across each
 * face before normalisation. A polygon nothing smooths with gets its
 * plane normal, bit for bit.
 *
 * Workload: a uniform grid over the grouped polygons' bounds, then per
 * vertex the polygons of its cell; O(vertices x polygons per cell).
 * Memory: a vec3 per polygon vertex plus the grid. Read-only after
 * phong_new: phong_normal may be called from any number of threads.
 */
#ifndef RB_PHONG_H
#define RB_PHONG_H

#include "rb.h"
#include "scene.h"
#include "vec.h"

#define PHONG_DEFAULT_ANGLE 89.0 /* degrees: Quake's _phong 1 */

typedef struct phong phong_t;

/* Smoothed normals over s (finished; borrowed, must outlive the result).
 * group and angle: one per polygon (copied); angle in degrees, <= 0
 * meaning PHONG_DEFAULT_ANGLE. Returns NULL with err set on bad input (a
 * NULL argument). */
phong_t *phong_new(const scene_t *s, const int *group, const double *angle, rb_err_t *err);
void phong_free(phong_t *ph);

/* 1 if some vertex normal of polygon poly differs from its plane's. */
int phong_smoothed(const phong_t *ph, int poly);

/* The normal of vertex k (0..n-1) of polygon poly. */
vec3_t phong_vertex_normal(const phong_t *ph, int poly, int k);

/* The unit shading normal at p, a point of polygon poly (off the plane:
 * projected onto it). The plane's normal for a polygon not smoothed. */
vec3_t phong_normal(const phong_t *ph, int poly, vec3_t p);

/* phong_normal as luxel_opts_t.normal_at wants it (ud: the phong_t). */
vec3_t phong_normal_at(void *ud, int poly, vec3_t p);

#endif
