/*
 * direct.h - direct light at a surface point: what the lights and the
 * emitting surfaces deliver there before any bounce, with visibility.
 * The luxel phase (luxel.h) evaluates it per lightmap texel, so light
 * pools and shadows resolve at the luxel size instead of the patch size;
 * the bounced part still comes from the radiosity solution.
 *
 * The light model is the solver's (rad.c), so that a face's luxels and its
 * patches agree on average:
 *   point / spot  q = I cos_r / d^2 x scene_light_scale(L, x) / pi, times
 *                 the fraction of the footprint's samples whose segment to
 *                 the light is clear. Only a light whose leaf has the
 *                 point's leaf in its PVS is considered (the seed article's
 *                 rule); one in the point's own leaf needs no shadow ray
 *                 (a leaf is a convex empty cell).
 *   sun           q = sun_e cos_r / pi where a ray against its direction
 *                 first meets a sky polygon (no PVS: it has no leaf).
 *   emitters      every patch with Ke > 0 in a leaf that sees the point's
 *                 leaf: q = Ke x F(x -> emitter patch), F the exact
 *                 unoccluded point-to-polygon form factor
 *                 (ff_point_polygon), times the visible fraction of
 *                 stratified samples on the emitter weighted by
 *                 cos_r cos_e / d^2. The sample count follows the
 *                 emitter's solid angle seen from x (more when it is large
 *                 and close, where shadows are sharpest), between
 *                 DIRECT_MIN_SAMPLES and DIRECT_MAX_SAMPLES, so soft
 *                 shadows are smooth and far emitters cheap.
 * q is the radiance-equivalent irradiance E / pi per channel: a surface of
 * reflectance rho then has outgoing radiance Ke + rho q (no Ke here).
 *
 * Randomness: every sample position is a pure function of (seed, the
 * caller's key, the light or emitter, the sample index) through rng.h, so
 * a result is the same for any thread count, worker count or order.
 *
 * Thread safety: a direct_t is read-only after direct_new; direct_at may
 * be called from any number of threads at once, each with its own scratch
 * (direct_scratch_new), which holds the per-call buffers.
 *
 * Workload: per point, one shadow ray per light in the PVS and per
 * footprint sample, plus the emitter samples. Memory: the emitter and
 * light lists (a few ints per emitting patch and light).
 */
#ifndef RB_DIRECT_H
#define RB_DIRECT_H

#include <stdint.h>

#include "bsp.h"
#include "patch.h"
#include "pvs.h"
#include "rb.h"
#include "scene.h"
#include "trace.h"
#include "vec.h"

#define DIRECT_MIN_SAMPLES 4    /* emitter samples at the least per point and emitter patch */
#define DIRECT_MAX_SAMPLES 64   /* and at the most */
/* The lift of a shadow ray's start off its face, in units of the tree's
 * plane epsilon (b->eps): a caller that finds direct_point_t.leaf itself
 * should lift by as much (or at least land in the same cell). */
#define DIRECT_LIFT 16

typedef struct direct direct_t;
typedef struct direct_scratch direct_scratch_t;

/* A light's response to dirt (direct_opts_t.dirt). */
typedef struct direct_dirt {
    double scale, gain; /* dirt.h's dirt_factor; scale 0: this light ignores dirt */
} direct_dirt_t;

typedef struct direct_opts {
    uint64_t seed;        /* the job's seed (rad_opts_t.seed) */
    int no_pvs;           /* 1: every leaf sees every leaf */
    int no_emitters;      /* 1: lights only (Ke surfaces left to the solution) */
    /* Not NULL: these lights instead of the scene's (a Quake light style's
     * own lights, which the solution does not carry); borrowed. */
    const scene_light_t *lights;
    int nlights;
    /* Added for Quake's dirtmapping (dirt.h): optional, one per light of
     * the lights in use (o->lights, else the scene's); borrowed. A light
     * whose scale is > 0 delivers its light (point, spot or sun) times
     * dirt_factor(point's occlusion, scale, gain); scale 0: untouched.
     * NULL: no light uses dirt. Emitters never do. */
    const direct_dirt_t *dirt;
} direct_opts_t;


/* A point to light: x on polygon poly (scene index), n the shading normal
 * (unit; the polygon's or an interpolated vertex normal), leaf the BSP leaf
 * of x lifted a hair off the face along the polygon's normal (-1: direct_at
 * finds it). Shadow rays start from x lifted along the polygon's plane
 * normal, never through the face it lies on; a light behind that plane
 * gives nothing whatever n says. occlusion: the point's dirt (dirt.h, 0..1;
 * 0, the zero value: none), read by the lights of direct_opts_t.dirt. */
typedef struct direct_point {
    vec3_t x, n;
    int poly;
    int leaf;
    double occlusion;
} direct_point_t;

/* Everything is borrowed and must outlive the result (o is copied); pvs
 * may be NULL (every leaf sees every leaf). Returns NULL with err set on
 * bad input (a NULL argument other than pvs, leaf counts that differ). */
direct_t *direct_new(const scene_t *s, const bsp_t *b, const pvs_t *pvs, const patch_set_t *ps,
                     const tracer_t *t, const direct_opts_t *o, rb_err_t *err);
void direct_free(direct_t *d);

direct_scratch_t *direct_scratch_new(const direct_t *d);
void direct_scratch_free(direct_scratch_t *sc);

/* The direct radiance-equivalent irradiance q (E / pi, RGB) at the points
 * pts[0..n) -- the supersamples of one luxel (n >= 1), each on its polygon
 * -- averaged over them: each sample gets its own shadow ray per light and
 * its own emitter samples. key tells this luxel apart from every other
 * one (the caller hashes its polygon and texel), so sample positions are
 * a function of (seed, key, sample). *rays (if not NULL) is increased by
 * the rays traced. */
vec3_t direct_at(const direct_t *d, direct_scratch_t *sc, const direct_point_t *pts, int n, uint64_t key,
                 uint64_t *rays);

/* What the patches list[0..n) (indices into the patch set) send point p,
 * each as an emitter of radiance L[list[k]] would (the emitters' rule and
 * estimator above: the PVS, the point in front of the patch, the exact
 * unoccluded form factor times the weighted visible fraction of
 * stratified samples, their count by solid angle), as q (E / pi). For
 * the final gather's brightest patches (luxel.h), which its cosine rays
 * would hit too rarely to average. key tells this point apart (samples
 * are a function of seed, key and the patch). */
vec3_t direct_patches_at(const direct_t *d, direct_scratch_t *sc, const direct_point_t *p, const int *list, int n,
                         const vec3_t *L, uint64_t key, uint64_t *rays);

/* The direct part of what the solver's patch i received, estimated over
 * k stratified points of it (ff_sample_polygon, keyed by key): point and
 * spot lights as the solver shoots them (the patch's exact solid angle
 * from the light times the weighted fraction of the points that see it),
 * suns and emitters as luxels estimate theirs, averaged over the points.
 * The luxel phase subtracts it from the patch's solution to get the
 * bounced part, so what the estimators share cancels on average. */
vec3_t direct_patch(const direct_t *d, direct_scratch_t *sc, int i, int k, uint64_t key, uint64_t *rays);

/* Number of lights and emitter patches considered (for reports). */
int direct_lights(const direct_t *d);
int direct_emitters(const direct_t *d);

#endif
