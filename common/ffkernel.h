/*
 * ffkernel.h - the radiosity solver's area kernel: the unoccluded form
 * factor from a differential receiver area to a shooter polygon, the same
 * quantity as ff_point_polygon (formfactor.h), computed faster where it is
 * easy, one receiver or four at a time. rad.c calls ffkernel_area_many in
 * its inner loop; the tests hold both against ff_point_polygon.
 *
 * Conventions are formfactor.h's: convex planar polygons of at most
 * FF_MAX_POINTS points, counter-clockwise from the front; unit normals.
 * Both functions are allocation-free and thread-safe.
 */
#ifndef RB_FFKERNEL_H
#define RB_FFKERNEL_H

#include "vec.h"

/* ff_point_polygon(p, n, pts, np) (agreeing to about 1e-12), evaluated
 * directly (no clip) when the polygon is above p's horizon and p is off
 * its edge lines, else by ff_point_polygon. In [0, 1]. */
double ffkernel_area(vec3_t p, vec3_t n, const vec3_t *pts, int np);

/* out[j] = ffkernel_area(p[j], n[j], pts, np) for j in [0, m), the same
 * bits, four receivers at a time. */
void ffkernel_area_many(const vec3_t *p, const vec3_t *n, int m, const vec3_t *pts, int np, double *out);

#endif
