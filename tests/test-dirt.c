/*
 * test-dirt.c - dirtmapping's occlusion (dirt.h) against integrals
 * computed here by brute force over the same cone: the weight 1 - t /
 * depth of the first plane a direction meets, t found from the scene's
 * planes in closed form, averaged over the cone's solid angle by a fine
 * midpoint rule in (cos theta, phi). Scenes: an open floor (no
 * occlusion, exactly), a floor against a wall (the 90-degree corner),
 * the bottom of an open-topped and of a closed box; the factor's scale
 * and gain; determinism of the pattern.
 */
#include "dirt.h"
#include "fixtures.h"
#include "patch.h"
#include "rng.h"
#include "scene.h"
#include "test.h"
#include "trace.h"

#include <math.h>

/* Axis-aligned planes facing a point: plane k is coordinate axis[k] =
 * at[k]; a direction reaches it at t = (at - x) / d where positive. */
typedef struct dt_planes {
    int n;
    int axis[6];
    double at[6];
    vec3_t lo, hi; /* a plane counts where its hit lies in these bounds */
} dt_planes_t;

static double dt_coord(vec3_t v, int a)
{
    return a == 0 ? v.x : a == 1 ? v.y : v.z;
}

/* The mean over the cone (half angle deg, around +z) of 1 - t / depth of
 * the nearest plane within depth, from x. */
static double dt_integral(const dt_planes_t *P, vec3_t x, double depth, double deg)
{
    const int NC = 600, NP = 1200;
    double cosa = cos(deg * M_PI / 180), sum = 0;
    for (int i = 0; i < NC; i++) {
        double ct = 1 - (i + 0.5) / NC * (1 - cosa), st = sqrt(1 - ct * ct);
        for (int j = 0; j < NP; j++) {
            double phi = 2 * M_PI * (j + 0.5) / NP;
            vec3_t d = v3(st * cos(phi), st * sin(phi), ct);
            double t = INFINITY;
            for (int k = 0; k < P->n; k++) {
                double dd = dt_coord(d, P->axis[k]);
                if (dd == 0)
                    continue;
                double tk = (P->at[k] - dt_coord(x, P->axis[k])) / dd;
                vec3_t h = v3_add(x, v3_scale(d, tk));
                if (tk > 0 && tk < t && h.x >= P->lo.x - 1e-9 && h.y >= P->lo.y - 1e-9 && h.z >= P->lo.z - 1e-9 &&
                    h.x <= P->hi.x + 1e-9 && h.y <= P->hi.y + 1e-9 && h.z <= P->hi.z + 1e-9)
                    t = tk;
            }
            if (t < depth)
                sum += 1 - t / depth;
        }
    }
    return sum / ((double)NC * NP);
}

static tracer_t *dt_tracer(scene_t *s)
{
    rb_err_t err = {{0}};
    ASSERT(scene_finish(s, &err) == 0);
    tracer_t *t = trace_new(s, NULL, TRACE_BRUTE, &err);
    ASSERT(t);
    return t;
}

static double dt_occl(const tracer_t *t, const dirt_opts_t *o, vec3_t x, uint64_t key)
{
    uint64_t rays = 0;
    double occ = dirt_occlusion(t, o, &x, 1, v3(0, 0, 1), v3(0, 0, 1), key, &rays);
    ASSERT(rays > 0);
    return occ;
}

TEST(dirt_open_floor_is_unoccluded)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    fx_quad(s, v3(-1000, -1000, 0), v3(1000, -1000, 0), v3(1000, 1000, 0), v3(-1000, 1000, 0), m);
    tracer_t *t = dt_tracer(s);
    for (int k = 0; k < 8; k++) {
        double occ = dt_occl(t, NULL, v3(10 * k, -7 * k, 0.01), rng_hash(1, 2, (uint64_t)k, 0, 0));
        ASSERT(occ == 0);
        ASSERT(dirt_factor(occ, 1, 1) == 1);
    }
    trace_free(t);
    scene_free(s);
}

TEST(dirt_corner_matches_the_integral)
{
    /* A floor z = 0 (x > 0) against a wall x = 0 facing +x. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    fx_quad(s, v3(0, -1000, 0), v3(1000, -1000, 0), v3(1000, 1000, 0), v3(0, 1000, 0), m);
    fx_quad(s, v3(0, -1000, 0), v3(0, 1000, 0), v3(0, 1000, 1000), v3(0, -1000, 1000), m);
    tracer_t *t = dt_tracer(s);
    dt_planes_t P = {1, {0}, {0}, v3(-1e9, -1e9, -1e9), v3(1e9, 1e9, 1e9)};
    dirt_opts_t fine = {.azimuth = 64, .elevation = 64};
    double xs[] = {1, 8, 32, 64, 100, 127, 200};
    for (size_t i = 0; i < RB_COUNTOF(xs); i++) {
        vec3_t x = v3(xs[i], 3, 0.01);
        double want = dt_integral(&P, x, DIRT_DEFAULT_DEPTH, DIRT_DEFAULT_ANGLE);
        double got = dt_occl(t, &fine, x, rng_hash(7, i, 0, 0, 0));
        double coarse = dt_occl(t, NULL, x, rng_hash(7, i, 1, 0, 0)); /* the default 16 x 4 */
        fprintf(stderr, "corner x %5.0f: integral %.5f, 64x64 %.5f, 16x4 %.5f\n", xs[i], want, got, coarse);
        ASSERT_NEAR(got, want, 0.003);
        ASSERT_NEAR(coarse, want, 0.02);
        if (xs[i] >= DIRT_DEFAULT_DEPTH)
            ASSERT(want == 0 && got == 0);
    }
    /* Closer is darker. */
    ASSERT(dt_occl(t, &fine, v3(1, 0, 0.01), 5) > dt_occl(t, &fine, v3(32, 0, 0.01), 5));
    trace_free(t);
    scene_free(s);
}

TEST(dirt_box_bottom_matches_the_integral)
{
    /* Inside a 96 x 96 x 64 box (closed, and without its top): the floor's
     * centre, a point near an edge and one in a corner. */
    for (int top = 0; top < 2; top++) {
        scene_t *s = scene_new();
        int m = scene_default_material(s);
        ASSERT(scene_add_box(s, v3(0, 0, 0), v3(96, 96, 64), m, 1, top ? 0 : 1 << 5) >= 5);
        tracer_t *t = dt_tracer(s);
        dt_planes_t P = {4, {0, 0, 1, 1}, {0, 96, 0, 96}, v3(0, 0, 0), v3(96, 96, 64)};
        if (top)
            P.axis[P.n] = 2, P.at[P.n++] = 64;
        dirt_opts_t fine = {.azimuth = 64, .elevation = 64, .depth = 100, .angle = 80};
        vec3_t xs[] = {v3(48, 48, 0.01), v3(4, 48, 0.01), v3(2, 3, 0.01), v3(20, 70, 0.01)};
        for (size_t i = 0; i < RB_COUNTOF(xs); i++) {
            double want = dt_integral(&P, xs[i], 100, 80);
            double got = dt_occl(t, &fine, xs[i], rng_hash(9, i, (uint64_t)top, 0, 0));
            fprintf(stderr, "box%s (%g %g): integral %.5f, got %.5f\n", top ? "" : " (open)", xs[i].x, xs[i].y,
                    want, got);
            ASSERT_NEAR(got, want, 0.003);
        }
        trace_free(t);
        scene_free(s);
    }
}

TEST(dirt_factor_scale_and_gain)
{
    ASSERT(dirt_factor(0, 1, 1) == 1);
    ASSERT(dirt_factor(0, 5, 0.1) == 1);
    ASSERT_NEAR(dirt_factor(0.25, 1, 1), 0.75, 1e-15);
    ASSERT_NEAR(dirt_factor(0.25, 2, 1), 0.5, 1e-15);
    ASSERT_NEAR(dirt_factor(0.25, 1, 0.5), 0.5, 1e-15);  /* gain < 1: darker */
    ASSERT_NEAR(dirt_factor(0.25, 0.5, 1), 0.875, 1e-15); /* scale < 1: fainter */
    ASSERT(dirt_factor(0.75, 4, 1) == 0);                  /* clamped */
    ASSERT(dirt_factor(1, 1, 1) == 0);
    ASSERT_NEAR(dirt_factor(0.25, 0, 0), 0.75, 1e-15);     /* <= 0: the defaults */
}

TEST(dirt_pattern_is_keyed_and_stratified)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    fx_quad(s, v3(0, -1000, 0), v3(1000, -1000, 0), v3(1000, 1000, 0), v3(0, 1000, 0), m);
    fx_quad(s, v3(0, -1000, 0), v3(0, 1000, 0), v3(0, 1000, 1000), v3(0, -1000, 1000), m);
    tracer_t *t = dt_tracer(s);
    vec3_t x = v3(10, 0, 0.01);
    double a = dt_occl(t, NULL, x, 42), b = dt_occl(t, NULL, x, 42), c = dt_occl(t, NULL, x, 43);
    ASSERT(a == b); /* a pure function of the key */
    ASSERT(a != c && fabs(a - c) < 0.05);
    /* The pattern covers the cone in equal solid angles: every direction
     * within it, strata in cos theta of equal width. */
    vec3_t n = v3(0, 0, 1), u, v;
    patch_basis(n, &u, &v);
    dirt_opts_t o = {.angle = 60};
    for (int i = 0; i < DIRT_AZIMUTH * DIRT_ELEVATION; i++) {
        vec3_t d = dirt_direction(&o, n, u, v, i, 0.999, 0.999);
        ASSERT_NEAR(v3_len(d), 1, 1e-12);
        ASSERT(d.z >= cos(60 * M_PI / 180) - 1e-12);
        int e = i / DIRT_AZIMUTH;
        ASSERT_NEAR(dirt_direction(&o, n, u, v, i, 0, 0).z, 1 - e * 0.5 / DIRT_ELEVATION, 1e-12);
    }
    /* A shading normal tilted into the face: the rays behind it are not
     * traced (the face does not occlude itself). */
    uint64_t rays = 0;
    vec3_t tilt = v3_norm(v3(1, 0, 0.2));
    dirt_occlusion(t, NULL, &x, 1, tilt, v3(0, 0, 1), 1, &rays);
    ASSERT(rays > 0 && rays < (uint64_t)(DIRT_AZIMUTH * DIRT_ELEVATION));
    trace_free(t);
    scene_free(s);
}
