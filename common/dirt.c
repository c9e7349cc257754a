/*
 * dirt.c - dirtmapping: the occlusion of a point's cone (dirt.h).
 */
#include "dirt.h"

#include "patch.h"
#include "rng.h"

#include <assert.h>
#include <math.h>

static void dirt__resolve(const dirt_opts_t *o, double *depth, double *cosa, int *na, int *ne)
{
    dirt_opts_t d = {0};
    if (o)
        d = *o;
    *depth = d.depth > 0 ? d.depth : DIRT_DEFAULT_DEPTH;
    double a = d.angle > 0 ? d.angle : DIRT_DEFAULT_ANGLE;
    a = a < 1 ? 1 : a > 90 ? 90 : a;
    *cosa = cos(a * M_PI / 180);
    *na = d.azimuth > 0 ? (d.azimuth > DIRT_MAX_STRATA ? DIRT_MAX_STRATA : d.azimuth) : DIRT_AZIMUTH;
    *ne = d.elevation > 0 ? (d.elevation > DIRT_MAX_STRATA ? DIRT_MAX_STRATA : d.elevation) : DIRT_ELEVATION;
}

vec3_t dirt_direction(const dirt_opts_t *o, vec3_t n, vec3_t u, vec3_t v, int i, double ju, double jv)
{
    double depth, cosa;
    int na, ne;
    dirt__resolve(o, &depth, &cosa, &na, &ne);
    int a = i % na, e = (i / na) % ne;
    /* equal solid angle per stratum: cos theta uniform over [cos angle, 1] */
    double ct = 1 - (e + jv) / ne * (1 - cosa), st = sqrt(fmax(0, 1 - ct * ct));
    double phi = 2 * M_PI * (a + ju) / na;
    return v3_add(v3_add(v3_scale(u, st * cos(phi)), v3_scale(v, st * sin(phi))), v3_scale(n, ct));
}

double dirt_occlusion(const tracer_t *t, const dirt_opts_t *o, const vec3_t *x, int nx, vec3_t n, vec3_t face_n,
                      uint64_t key, uint64_t *rays)
{
    assert(nx >= 1);
    double depth, cosa;
    int na, ne;
    dirt__resolve(o, &depth, &cosa, &na, &ne);
    vec3_t u, v;
    patch_basis(n, &u, &v);
    int total = na * ne;
    double sum = 0;
    uint64_t traced = 0;
    for (int i = 0; i < total; i++) {
        vec3_t d = dirt_direction(o, n, u, v, i, rng_unit_at(key, 2 * (uint64_t)i), rng_unit_at(key, 2 * (uint64_t)i + 1));
        if (v3_dot(d, face_n) <= 0)
            continue; /* into its own face: open */
        vec3_t a = x[i % nx];
        trace_hit_t h;
        traced++;
        if (trace_first_hit(t, a, v3_add(a, v3_scale(d, depth)), &h))
            sum += 1 - h.t;
    }
    if (rays)
        *rays += traced;
    return sum / total;
}

double dirt_factor(double occlusion, double scale, double gain)
{
    if (!(occlusion > 0))
        return 1;
    double g = gain > 0 ? gain : 1, s = scale > 0 ? scale : 1;
    double out = fmin(1, pow(occlusion, g));
    return 1 - fmin(1, out * s);
}
