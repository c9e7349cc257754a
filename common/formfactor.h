/*
 * formfactor.h - the form-factor kernels of the radiosity solver: how much
 * of the energy leaving a shooter polygon arrives at a receiver point,
 * ignoring occlusion (visibility is the caller's business: the PVS and the
 * ray tracer decide which pairs and which samples are blocked).
 *
 * Two kernels, both allocation-free and meant for the inner shooting loop:
 *
 *   ff_point_polygon  exact: differential area -> convex polygon, by
 *                     Lambert's contour formula after clipping the polygon
 *                     to the receiver's horizon. Bounded by 1 everywhere,
 *                     including at contact.
 *   ff_point_point    the classic point-to-point approximation
 *                     cos_i cos_j A_j / (pi d^2). Cheap, but it grows like
 *                     1/d^2 where patches touch (corners of a room) and
 *                     overestimates there however finely one subdivides;
 *                     see docs/formfactors.md for measured errors.
 *
 * and the stratified, key-driven sampling of a polygon used to place
 * visibility rays (ff_sample_polygon).
 *
 * Conventions: polygons are convex and planar, at most FF_MAX_POINTS points,
 * counter-clockwise when seen from the front (winding.h); they emit and
 * receive from the front only. Normals are unit length. Geometry may be at
 * any scale (1e-3 .. 1e5 units): tolerances are relative to the
 * configuration's size.
 */
#ifndef RB_FORMFACTOR_H
#define RB_FORMFACTOR_H

#include <stdint.h>

#include "vec.h"

/* The most points a polygon passed to ff_* may have. Patches are quads or
 * a few dozen points at most; the horizon clip works in a stack buffer of
 * twice this. Asserted. */
#define FF_MAX_POINTS 64

/* ---- kernels ------------------------------------------------------------ */

/* The unoccluded form factor from the differential area at p with unit
 * normal n to the polygon pts[0..npts-1]: the fraction of the energy
 * leaving dA_p (cosine-distributed over its front hemisphere) that lands on
 * the polygon's front; by reciprocity also F(polygon -> dA_p) * A / dA.
 *
 * Returns a value in [0, 1]. 0 when p is behind the polygon's plane, when
 * the polygon is entirely below p's horizon, or when it is degenerate.
 *
 * Where the value has a discontinuity -- p on the polygon's plane, on one
 * of its edges or vertices, as when two patches touch -- the limit is
 * returned as p approaches along its own tangent plane, towards the
 * polygon's front (for a receiver that meets the polygon at an edge, the
 * limit from inside the receiver). If the two planes coincide the limit is
 * taken along the polygon's normal: 0 when n faces the same way as the
 * polygon, the covered fraction of the hemisphere (1 inside, 1/2 on an
 * edge) when they face each other. Never NaN for finite input.
 *
 * Each polygon's limit is its own: at a point where two polygons' planes
 * meet the receiver (a room's corner) the values of the walls need not add
 * up the way they do everywhere else, so samples should not be placed
 * exactly on patch corners. Within about 1e-8 of an edge (but not on it)
 * the value is only as accurate as 1e-16 * coordinates / distance allows.
 * See docs/formfactors.md. */
double ff_point_polygon(vec3_t p, vec3_t n, const vec3_t *pts, int npts);

/* The point-to-point kernel cos_i cos_j A_j / (pi d^2) from the point pi
 * (unit normal ni) to a patch of area aj at pj (unit normal nj), unoccluded.
 * 0 when either cosine is <= 0 or the points coincide. Not clamped: it
 * exceeds 1 when the patches are close compared with sqrt(aj). */
double ff_point_point(vec3_t pi, vec3_t ni, vec3_t pj, vec3_t nj, double aj);

/* The solid angle of the convex polygon pts[0..npts) seen from x, in
 * steradians (Van Oosterom and Strackee's triangle formula over the fan
 * from pts[0]): what a point light at x sends through it is I times this. */
double ff_solid_angle(vec3_t x, const vec3_t *pts, int npts);

/* ---- sampling ----------------------------------------------------------- */

/* Write k points on the polygon to out[0..k-1], uniformly distributed by
 * area and stratified: the unit square is cut into k cells of equal area
 * (about sqrt(k) rows), a point is jittered in each, and the square is
 * mapped onto the polygon by a measure-preserving map (its first coordinate
 * picks a fan triangle by cumulative area, then the square-root map fills
 * that triangle). Each point is therefore exactly uniform on the polygon,
 * so sum(f(out[i])) * A / k is an unbiased estimate of the integral of f,
 * with the variance of a stratified one.
 *
 * The points are a pure function of (pts, k, key): the jitter of point i
 * is rng_unit_at(key, 2i) and rng_unit_at(key, 2i + 1). Derive the key with
 * rng_hash(seed, iteration, shooter, receiver, purpose) (rng.h).
 *
 * Returns k, or RB_EINVAL (nothing written) if npts is outside
 * [3, FF_MAX_POINTS] or k < 0. */
int ff_sample_polygon(const vec3_t *pts, int npts, int k, uint64_t key, vec3_t *out);

#endif
