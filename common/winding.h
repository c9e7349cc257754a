/*
 * winding.h - convex polygons ("windings", as the Quake tools call them):
 * the unit every geometric stage works in. BSP splitting, portal building,
 * PVS clipping and patch subdivision all reduce to clipping windings by
 * planes.
 *
 * A winding is a heap block holding its points; functions that take a
 * winding and may replace it say so. Points are in order around the polygon,
 * counter-clockwise when seen from the front (right-hand rule on the
 * normal). Classification takes an epsilon: points within eps of a plane
 * count as on it, which is what keeps coplanar input from producing slivers.
 */
#ifndef RB_WINDING_H
#define RB_WINDING_H

#include "vec.h"

typedef struct winding {
    int n;   /* number of points */
    int cap; /* capacity of p[] */
    vec3_t p[];
} winding_t;

enum { WSIDE_FRONT = 0, WSIDE_BACK = 1, WSIDE_ON = 2, WSIDE_CROSS = 3 };

/* Allocation. winding_free accepts NULL. */
winding_t *winding_new(int cap);
winding_t *winding_copy(const winding_t *w);
winding_t *winding_from_points(const vec3_t *p, int n);
void winding_free(winding_t *w);

/* A square of half-size `extent` on the plane, centred on the point of the
 * plane nearest the origin, wound so that its normal is pl.n. */
winding_t *winding_for_plane(plane_t pl, double extent);

/* The same polygon with the opposite orientation (new winding). */
winding_t *winding_reverse(const winding_t *w);

/* Measures. The normal is Newell's (robust for slightly non-planar input),
 * unit length, zero for a degenerate winding. */
double winding_area(const winding_t *w);
vec3_t winding_centroid(const winding_t *w);
vec3_t winding_normal(const winding_t *w);
plane_t winding_plane(const winding_t *w);
void winding_bounds(const winding_t *w, vec3_t *mins, vec3_t *maxs);

/* WSIDE_FRONT/BACK if every point is on that side or on the plane (at least
 * one strictly), WSIDE_ON if all are within eps, WSIDE_CROSS otherwise. */
int winding_classify(const winding_t *w, plane_t pl, double eps);

/* Split w by pl into the part in front and the part behind; either result
 * may be NULL when empty. Points within eps of the plane are snapped onto
 * it and go to both sides. If w is entirely on one side it is copied to
 * that side unchanged. If w lies on the plane both are NULL. */
void winding_split(const winding_t *w, plane_t pl, double eps,
                   winding_t **front, winding_t **back);

/* Keep the part of w in front of pl. Takes w: returns w itself if nothing
 * was cut, otherwise frees w and returns the clipped winding or NULL if
 * nothing is left. With keep_on, a winding lying on the plane is kept. */
winding_t *winding_clip(winding_t *w, plane_t pl, double eps, int keep_on);

/* Drop points closer than eps to their predecessor and collinear points. */
void winding_clean(winding_t *w, double eps);

/* True if p lies inside the winding (or within eps of its boundary), p being
 * assumed to lie on the winding's plane with unit normal n. */
int winding_contains(const winding_t *w, vec3_t n, vec3_t p, double eps);

#endif
