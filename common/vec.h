/*
 * vec.h - 3-vectors and planes in double precision.
 *
 * Geometry is kept in doubles: scenes range from millimetre props to
 * 100 km terrains (1e-3 .. 1e5 units) and the BSP's plane epsilon is scaled
 * to the scene, which needs the headroom.
 */
#ifndef RB_VEC_H
#define RB_VEC_H

#include <math.h>

typedef struct vec3 {
    double x, y, z;
} vec3_t;

/* The plane n.x = d, n unit length. Front side is n.x > d. */
typedef struct plane {
    vec3_t n;
    double d;
} plane_t;

static inline vec3_t v3(double x, double y, double z) { vec3_t r = {x, y, z}; return r; }
static inline vec3_t v3_add(vec3_t a, vec3_t b) { return v3(a.x + b.x, a.y + b.y, a.z + b.z); }
static inline vec3_t v3_sub(vec3_t a, vec3_t b) { return v3(a.x - b.x, a.y - b.y, a.z - b.z); }
static inline vec3_t v3_scale(vec3_t a, double s) { return v3(a.x * s, a.y * s, a.z * s); }
static inline vec3_t v3_mul(vec3_t a, vec3_t b) { return v3(a.x * b.x, a.y * b.y, a.z * b.z); }
static inline vec3_t v3_neg(vec3_t a) { return v3(-a.x, -a.y, -a.z); }
static inline double v3_dot(vec3_t a, vec3_t b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
static inline vec3_t v3_cross(vec3_t a, vec3_t b)
{
    return v3(a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x);
}
static inline double v3_len(vec3_t a) { return sqrt(v3_dot(a, a)); }
static inline double v3_dist(vec3_t a, vec3_t b) { return v3_len(v3_sub(a, b)); }
static inline vec3_t v3_lerp(vec3_t a, vec3_t b, double t)
{
    return v3(a.x + (b.x - a.x) * t, a.y + (b.y - a.y) * t, a.z + (b.z - a.z) * t);
}
static inline vec3_t v3_min(vec3_t a, vec3_t b)
{
    return v3(fmin(a.x, b.x), fmin(a.y, b.y), fmin(a.z, b.z));
}
static inline vec3_t v3_max(vec3_t a, vec3_t b)
{
    return v3(fmax(a.x, b.x), fmax(a.y, b.y), fmax(a.z, b.z));
}
/* Unit vector; the zero vector stays zero. */
static inline vec3_t v3_norm(vec3_t a)
{
    double l = v3_len(a);
    return l > 0 ? v3_scale(a, 1.0 / l) : a;
}
static inline double v3_comp(vec3_t a, int axis) { return axis == 0 ? a.x : axis == 1 ? a.y : a.z; }
static inline int v3_finite(vec3_t a) { return isfinite(a.x) && isfinite(a.y) && isfinite(a.z); }
/* The grey value of an RGB triple: the mean of its channels. */
static inline double v3_grey(vec3_t a) { return (a.x + a.y + a.z) / 3; }
/* Does any channel exceed 0 (an emission, a colour that is not black)? */
static inline int v3_any_positive(vec3_t a) { return a.x > 0 || a.y > 0 || a.z > 0; }

/* Signed distance of p from the plane (positive in front). */
static inline double plane_dist(plane_t pl, vec3_t p) { return v3_dot(pl.n, p) - pl.d; }
static inline plane_t plane_flip(plane_t pl)
{
    plane_t r = {v3_neg(pl.n), -pl.d};
    return r;
}
/* Index of the axis the normal is aligned with, or -1 if not axial. */
static inline int plane_axial(plane_t pl)
{
    if (pl.n.y == 0 && pl.n.z == 0) return 0;
    if (pl.n.x == 0 && pl.n.z == 0) return 1;
    if (pl.n.x == 0 && pl.n.y == 0) return 2;
    return -1;
}

#endif
