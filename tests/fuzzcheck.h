/*
 * fuzzcheck.h - what every loader's fuzz target asserts of a scene it
 * loaded: each polygon is planar, convex, finite and of positive area, and
 * every light is finite, and vertex normals (if any) are unit and face
 * their polygon's front. A broken invariant aborts: a crash the fuzzer
 * reports (and the corpus replay in make test fails on).
 */
#ifndef RB_FUZZCHECK_H
#define RB_FUZZCHECK_H

#include <math.h>
#include <stdlib.h>

#include "scene.h"

/* Planar and convex with room beyond the loaders' own tolerances: a spread
 * of 4e-5 of the polygon's bounding-box diagonal about its plane, and no
 * turn the wrong way by more than a sine of 1e-6. */
static inline void fuzz_check_poly(const scene_t *s, int i)
{
    const scene_poly_t *p = &s->polys[i];
    if (p->n < 3 || p->first < 0 || p->first + p->n > s->nverts || !(p->area > 0))
        abort();
    const vec3_t *v = &s->verts[p->first];
    vec3_t lo = v[0], hi = v[0];
    for (int k = 0; k < p->n; k++) {
        if (!v3_finite(v[k]))
            abort();
        lo = v3_min(lo, v[k]);
        hi = v3_max(hi, v[k]);
    }
    double size = v3_dist(lo, hi);
    for (int k = 0; k < p->n; k++) {
        if (fabs(plane_dist(p->plane, v[k])) > 4e-5 * size)
            abort();
        vec3_t a = v[k], b = v[(k + 1) % p->n], c = v[(k + 2) % p->n];
        vec3_t e = v3_sub(b, a), f = v3_sub(c, b);
        if (v3_dot(v3_cross(e, f), p->plane.n) < -1e-6 * v3_len(e) * v3_len(f))
            abort();
        /* vertex normals, where the input has them: unit, on the front */
        if (s->vnormals) {
            vec3_t vn = s->vnormals[p->first + k];
            if (!v3_finite(vn) || fabs(v3_len(vn) - 1) > 1e-12 || !(v3_dot(vn, p->plane.n) > 0))
                abort();
        }
    }
}

/* Every polygon (fuzz_check_poly), their total area and every light finite. */
static inline void fuzz_check_scene(const scene_t *s)
{
    double total = 0;
    for (int i = 0; i < s->npolys; i++) {
        fuzz_check_poly(s, i);
        total += s->polys[i].area;
    }
    if (!isfinite(total))
        abort();
    for (int i = 0; i < s->nlights; i++)
        if (!v3_finite(s->lights[i].pos) || !v3_finite(s->lights[i].intensity))
            abort();
}

#endif
