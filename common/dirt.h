/*
 * dirt.h - dirtmapping (ambient occlusion) as Quake's light tools use it
 * (q3map2's "dirt", ericw-tools' -dirt): how closed in a point is, so that
 * corners and crevices take less of the lights that opt in.
 *
 * At a point x with shading normal n, rays leave in the cone of half
 * angle `angle` around n, at most `depth` long. A ray that first hits a
 * polygon at distance t counts 1 - t / depth (a wall close by counts
 * nearly 1, one at the ray's end nearly 0), one that hits nothing 0; the
 * occlusion is their mean, in [0, 1]. A light that uses dirt then
 * delivers its light times dirt_factor(occlusion, scale, gain):
 *
 *     1 - min(1, scale x min(1, occlusion^gain))
 *
 * so scale > 1 darkens, gain < 1 darkens and spreads the shadow further
 * from the corner (the tools' documented knobs, defaults 1).
 *
 * Pattern: one, deterministic and stratified: azimuth x elevation strata
 * of equal solid angle over the cone (cos theta uniform in [cos angle, 1],
 * phi uniform), each jittered by rng.h keyed on the caller's key, so a
 * luxel's rays are a pure function of (key, ray) and the result the same
 * bits for any thread count. Quake's "ordered" and "random" modes
 * (_dirtmode 0 / 1) both map to it: it is ordered in its strata and
 * random within them. Directions at or behind the face's own plane (a
 * shading normal tilted by phong) are not traced and count as open: a
 * face does not occlude itself.
 *
 * Workload: azimuth x elevation first-hit rays per call (64 by default).
 * No allocation; safe from any number of threads on one tracer.
 */
#ifndef RB_DIRT_H
#define RB_DIRT_H

#include <stdint.h>

#include "trace.h"
#include "vec.h"

#define DIRT_DEFAULT_DEPTH 128.0 /* units: the rays' length */
#define DIRT_DEFAULT_ANGLE 88.0  /* degrees: the cone's half angle */
#define DIRT_AZIMUTH 16          /* strata around the normal */
#define DIRT_ELEVATION 4         /* strata from the normal to the cone's edge */
#define DIRT_MAX_STRATA 256      /* per side, at most */

typedef struct dirt_opts {
    double depth;   /* ray length, > 0 (0: DIRT_DEFAULT_DEPTH) */
    double angle;   /* cone half angle in degrees, clamped to 1..90 (0: DIRT_DEFAULT_ANGLE) */
    int azimuth;    /* strata around n (0: DIRT_AZIMUTH) */
    int elevation;  /* strata in cos theta (0: DIRT_ELEVATION) */
} dirt_opts_t;

/* The occlusion (above) seen from the points x[0..nx) (nx >= 1; the
 * supersamples of one luxel, already lifted off their face): ray k
 * leaves from x[k % nx], so the strata are spread over the footprint and
 * the ray count does not grow with it. n is the unit shading normal,
 * face_n the unit normal of the face the points lie on. o may be NULL
 * (the defaults). *rays (if not NULL) is increased by the rays traced. */
double dirt_occlusion(const tracer_t *t, const dirt_opts_t *o, const vec3_t *x, int nx, vec3_t n, vec3_t face_n,
                      uint64_t key, uint64_t *rays);

/* What a light using dirt delivers, as a fraction: 1 - min(1, scale x
 * min(1, occlusion^gain)); 1 when occlusion is 0. scale and gain <= 0
 * mean 1. */
double dirt_factor(double occlusion, double scale, double gain);

/* Ray i's direction of `side` strata (azimuth x elevation) around n with
 * tangents u, v, for jitter values ju, jv in [0, 1): the pattern, for
 * tests that integrate the same cone. */
vec3_t dirt_direction(const dirt_opts_t *o, vec3_t n, vec3_t u, vec3_t v, int i, double ju, double jv);

#endif
