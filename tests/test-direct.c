/*
 * test-direct.c - direct light per point (direct.h) against independent
 * truths: the inverse-square cosine law under a point light, a hard
 * shadow's edge where similar triangles put it, the closed-form form
 * factor of a parallel rectangle (whole, and the part an occluder leaves
 * visible), a spot cone with linear falloff, a sun through a sky opening,
 * a sealed wall that the PVS rules out without a ray; same bits for the
 * same key on one or two threads.
 */
#include "bake.h"
#include "direct.h"
#include "fixtures.h"
#include "test.h"
#include "threads.h"
#include "trace.h"

#include <stdint.h>
#include <string.h>

/* ---- helpers ------------------------------------------------------------------- */

/* The polygon of s whose plane holds x (within 1e-9) with normal n and
 * whose inside (edges included) holds x; asserts there is one. */
static int find_poly(const scene_t *s, vec3_t x, vec3_t n)
{
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *P = &s->polys[i];
        if (v3_dot(P->plane.n, n) < 1 - 1e-9 || fabs(plane_dist(P->plane, x)) > 1e-9)
            continue;
        int in = 1;
        for (int k = 0; k < P->n && in; k++) {
            vec3_t a = s->verts[P->first + k], b = s->verts[P->first + (k + 1) % P->n];
            in = v3_dot(v3_cross(v3_sub(b, a), v3_sub(x, a)), P->plane.n) >= -1e-12;
        }
        if (in)
            return i;
    }
    ASSERT(0);
    return -1;
}

static direct_point_t point(const scene_t *s, vec3_t x, vec3_t n)
{
    direct_point_t p = {x, n, find_poly(s, x, n), -1, 0};
    return p;
}

static direct_t *open_direct(const bake_t *k, uint64_t seed, int no_pvs)
{
    direct_opts_t o = {.seed = seed, .no_pvs = no_pvs};
    rb_err_t err = {{0}};
    direct_t *d = direct_new(k->scene, k->bsp, k->pvs, k->patches, k->tracer, &o, &err);
    if (!d)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(d);
    return d;
}

/* q at one point, with a fresh scratch; *rays (if not NULL) increased. */
static vec3_t q_at(const direct_t *d, direct_point_t p, uint64_t key, uint64_t *rays)
{
    direct_scratch_t *sc = direct_scratch_new(d);
    vec3_t q = direct_at(d, sc, &p, 1, key, rays);
    direct_scratch_free(sc);
    return q;
}

static void assert_rel(vec3_t got, vec3_t want, double tol)
{
    for (int c = 0; c < 3; c++) {
        double w = v3_comp(want, c);
        ASSERT_NEAR(v3_comp(got, c), w, tol * fabs(w));
    }
}

static int is_zero(vec3_t q)
{
    return q.x == 0 && q.y == 0 && q.z == 0;
}

/* The form factor from a point to the rectangle [x0, x1] x [y0, y1] of a
 * parallel plane facing it at height h, coordinates from the point's foot:
 * the signed sum over the corners of the classic corner formula
 * (1 / 2 pi) (X / sqrt(1 + X^2) atan(Y / sqrt(1 + X^2)) + the same with X
 * and Y swapped), X = x / h, Y = y / h, which is odd in X and in Y. */
static double rect_ff(double h, double x0, double x1, double y0, double y1)
{
    double xs[2] = {x0 / h, x1 / h}, ys[2] = {y0 / h, y1 / h}, sum = 0;
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2; j++) {
            double X = xs[i], Y = ys[j], ax = sqrt(1 + X * X), ay = sqrt(1 + Y * Y);
            double f = (X / ax * atan(Y / ax) + Y / ay * atan(X / ay)) / (2 * M_PI);
            sum += (i == j) ? f : -f;
        }
    return sum;
}

/* A floor [-r, r]^2 at z = 0 facing up, material m. */
static void add_floor(scene_t *s, double r, int m)
{
    fx_quad(s, v3(-r, -r, 0), v3(r, -r, 0), v3(r, r, 0), v3(-r, r, 0), m);
}

/* ---- point lights ----------------------------------------------------------------- */

TEST(direct_point_light_inverse_square)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    add_floor(s, 10, m);
    vec3_t L = v3(0.3, -0.2, 2), I = v3(2, 3, 4);
    ASSERT_EQ(scene_add_light(s, L, I), 0);
    /* Behind the floor: it must give nothing through the face, even to a
     * shading normal that leans towards it. */
    ASSERT_EQ(scene_add_light(s, v3(0, 0, -1), v3(50, 50, 50)), 0);
    bake_t *k = fx_bake(s, 1, 0, BAKE_READY);
    direct_t *d = open_direct(k, 1, 0);
    ASSERT_EQ(direct_lights(d), 2);
    ASSERT_EQ(direct_emitters(d), 0);
    vec3_t xs[5] = {{0, 0, 0}, {0.3, -0.2, 0}, {2, 1, 0}, {-5, 3, 0}, {5, 0, 0}};
    vec3_t up = v3(0, 0, 1);
    for (int i = 0; i < 5; i++) {
        for (int tilt = 0; tilt < 2; tilt++) {
            direct_point_t p = point(k->scene, xs[i], up);
            if (tilt)
                p.n = v3_norm(v3(-1, 0, 0.5)); /* leans to both lights at (5, 0, 0) */
            vec3_t v = v3_sub(L, xs[i]);
            double d2 = v3_dot(v, v), c = v3_dot(p.n, v) / sqrt(d2);
            uint64_t rays = 0;
            vec3_t q = q_at(d, p, 7, &rays);
            if (c <= 0) {
                ASSERT(is_zero(q));
                continue;
            }
            assert_rel(q, v3_scale(I, c / d2 / M_PI), 1e-12);
            ASSERT(rays <= 1);
        }
    }
    direct_free(d);
    bake_free(k);
}

/* A square occluder [-0.5, 0.5]^2 at z = 1 between a light at (0, 0, 3)
 * and the floor: the shadow is the square magnified 3/2, its edge at
 * x = 0.75 on the line y = 0 for a ray from the floor itself; rays start
 * DIRECT_LIFT eps above it, which moves the edge to 0.25 (3 - lift). */
TEST(direct_hard_shadow_edge)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "grey", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    add_floor(s, 2, m);
    fx_quad(s, v3(-0.5, -0.5, 1), v3(-0.5, 0.5, 1), v3(0.5, 0.5, 1), v3(0.5, -0.5, 1), m); /* facing down */
    vec3_t L = v3(0, 0, 3), I = v3(1, 1, 1);
    ASSERT_EQ(scene_add_light(s, L, I), 0);
    bake_t *k = fx_bake(s, 0.5, 0, BAKE_READY);
    direct_t *d = open_direct(k, 1, 0);
    vec3_t up = v3(0, 0, 1);
    uint64_t rays = 0;
    ASSERT(is_zero(q_at(d, point(k->scene, v3(0, 0, 0), up), 1, &rays)));
    ASSERT(is_zero(q_at(d, point(k->scene, v3(0.4, -0.6, 0), up), 1, &rays)));
    vec3_t x = v3(1.5, 0.3, 0), v = v3_sub(L, x);
    double d2 = v3_dot(v, v);
    assert_rel(q_at(d, point(k->scene, x, up), 1, &rays), v3_scale(I, 3 / (d2 * sqrt(d2)) / M_PI), 1e-12);
    ASSERT_EQ(rays, 3); /* one ray each: the occluder's plane puts the light in another leaf */

    /* A step: 0 then the closed form, one transition along the line. */
    int changes = 0, prev = 0;
    for (int i = 0; i <= 200; i++) {
        vec3_t y = v3(0.65 + 0.001 * i, 0, 0);
        vec3_t q = q_at(d, point(k->scene, y, up), 1, NULL);
        int lit = !is_zero(q);
        if (lit) {
            vec3_t w = v3_sub(L, y);
            double e2 = v3_dot(w, w);
            assert_rel(q, v3_scale(I, 3 / (e2 * sqrt(e2)) / M_PI), 1e-12);
        }
        changes += i > 0 && lit != prev;
        prev = lit;
    }
    ASSERT_EQ(changes, 1);
    ASSERT(prev);
    /* Where it steps, by bisection. */
    double lo = 0.65, hi = 0.85;
    for (int it = 0; it < 40; it++) {
        double mid = 0.5 * (lo + hi);
        if (is_zero(q_at(d, point(k->scene, v3(mid, 0, 0), up), 1, NULL)))
            lo = mid;
        else
            hi = mid;
    }
    double lift = DIRECT_LIFT * k->bsp->eps;
    double want = 0.25 * (3 - lift);
    /* Embree's inside test is exact in floats; the bsp and brute backends
     * widen every polygon by eps (trace.h: grazing cases), which moves the
     * edge out by up to 1.5 eps here. */
    double tol = k->o.trace == TRACE_EMBREE ? 1e-6 : 1e-6 + 1.5 * k->bsp->eps;
    ASSERT_NEAR(0.5 * (lo + hi), want, tol);
    direct_free(d);
    bake_free(k);
}

/* ---- emitters --------------------------------------------------------------------- */

#define EX0 (-0.5)
#define EX1 0.7
#define EY0 (-0.4)
#define EY1 0.6

/* A floor [-3, 3]^2 and the emitter [EX0, EX1] x [EY0, EY1] at z = 1
 * facing it; with an occluder, the half-plane x < 0.1 at z = 0.5 (a
 * quad reaching past the floor), facing up. */
static bake_t *emitter_scene(int occluder, vec3_t ke, int *emit_mat)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "grey", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    int e = scene_add_material(s, "lamp", v3(0.5, 0.5, 0.5), ke);
    add_floor(s, 3, m);
    fx_quad(s, v3(EX0, EY0, 1), v3(EX0, EY1, 1), v3(EX1, EY1, 1), v3(EX1, EY0, 1), e);
    if (occluder)
        fx_quad(s, v3(-4, -4, 0.5), v3(0.1, -4, 0.5), v3(0.1, 4, 0.5), v3(-4, 4, 0.5), m);
    if (emit_mat)
        *emit_mat = e;
    return fx_bake(s, 0.3, 0, BAKE_READY);
}

TEST(direct_emitter_rectangle_form_factor)
{
    vec3_t ke = v3(2, 1, 0.5);
    bake_t *k = emitter_scene(0, ke, NULL);
    direct_t *d = open_direct(k, 3, 0);
    ASSERT(direct_emitters(d) > 1); /* the emitter is cut into patches */
    ASSERT_EQ(direct_lights(d), 0);
    vec3_t xs[4] = {{0, 0, 0}, {0.3, -0.2, 0}, {2, 1.5, 0}, {-1.2, 0.9, 0}};
    for (int i = 0; i < 4; i++) {
        double f = rect_ff(1, EX0 - xs[i].x, EX1 - xs[i].x, EY0 - xs[i].y, EY1 - xs[i].y);
        uint64_t rays = 0;
        vec3_t q = q_at(d, point(k->scene, xs[i], v3(0, 0, 1)), 11, &rays);
        assert_rel(q, v3_scale(ke, f), 1e-9);
    }
    direct_free(d);
    bake_free(k);
}

/* Seen from (x0, y, 0), the occluder's edge at x = 0.1, z = 0.5 hides the
 * emitter where x < 2 (0.1) - x0: the visible part is a rectangle, whose
 * form factor is the truth. */
static double visible_ff(double x0, double y0)
{
    double cut = fmax(EX0, fmin(EX1, 0.2 - x0));
    return rect_ff(1, cut - x0, EX1 - x0, EY0 - y0, EY1 - y0);
}

typedef struct mt_job {
    const direct_t *d;
    const direct_point_t *pts;
    vec3_t *out;
    direct_scratch_t *sc[2];
    uint64_t key;
} mt_job_t;

static void mt_fn(void *ud, int i, int thread)
{
    mt_job_t *j = ud;
    j->out[i] = direct_at(j->d, j->sc[thread], &j->pts[i], 1, j->key + (uint64_t)i, NULL);
}

TEST(direct_emitter_half_blocked)
{
    vec3_t ke = v3(1, 1, 1);
    bake_t *k = emitter_scene(1, ke, NULL);
    direct_t *d = open_direct(k, 5, 0);
    vec3_t up = v3(0, 0, 1);
    /* The point whose shadow line crosses the emitter's patches. */
    double xs[4] = {0.0, 0.05, -0.1, 0.15};
    for (int i = 0; i < 4; i++) {
        direct_point_t p = point(k->scene, v3(xs[i], 0.1, 0), up);
        double truth = visible_ff(xs[i], 0.1);
        double full = rect_ff(1, EX0 - xs[i], EX1 - xs[i], EY0 - 0.1, EY1 - 0.1);
        ASSERT(truth > 0.1 * full && truth < 0.9 * full);
        /* One key: q is a few per cent off (16 or so stratified samples
         * on the patch the shadow line crosses, which carries a quarter of
         * it); over many keys, the rms error stays there and the mean is
         * unbiased (the ratio estimator's bias is
         * far below this: 0.1% over 8192 keys). */
        uint64_t rays = 0;
        vec3_t q = q_at(d, p, 100 + (uint64_t)i, &rays);
        ASSERT(q.x > 0 && q.x < full);
        ASSERT_NEAR(q.x, truth, 0.1 * truth);
        ASSERT(rays >= DIRECT_MIN_SAMPLES && rays <= (uint64_t)DIRECT_MAX_SAMPLES * direct_emitters(d));
        double mean = 0, ms = 0;
        for (int r = 0; r < 256; r++) {
            double e = q_at(d, p, 1000 + (uint64_t)r, NULL).x / truth - 1;
            mean += e / 256;
            ms += e * e / 256;
        }
        ASSERT(sqrt(ms) < 0.05);
        ASSERT_NEAR(mean, 0, 0.01);
    }

    /* Determinism: the same key gives the same bits on one and two
     * threads; a different key moves the estimate. */
    enum { N = 64 };
    direct_point_t pts[N];
    for (int i = 0; i < N; i++)
        pts[i] = point(k->scene, v3(-0.3 + 0.01 * i, 0.1 - 0.002 * i, 0), up);
    vec3_t a[N], b[N], c[N];
    mt_job_t j = {d, pts, a, {direct_scratch_new(d), direct_scratch_new(d)}, 42};
    threads_run(N, 1, mt_fn, &j);
    j.out = b;
    threads_run(N, 2, mt_fn, &j);
    j.out = c;
    j.key = 43;
    threads_run(N, 2, mt_fn, &j);
    ASSERT(memcmp(a, b, sizeof a) == 0);
    int differ = 0;
    for (int i = 0; i < N; i++)
        differ += memcmp(&a[i], &c[i], sizeof a[i]) != 0;
    ASSERT(differ > N / 4);
    direct_scratch_free(j.sc[0]);
    direct_scratch_free(j.sc[1]);

    /* Supersamples: the mean of the points, each with its own samples
     * (so two coincident points do not repeat the same estimate). */
    direct_scratch_t *sc = direct_scratch_new(d);
    double t2 = 0.5 * (visible_ff(pts[0].x.x, pts[0].x.y) + visible_ff(pts[1].x.x, pts[1].x.y));
    double m2 = 0;
    direct_point_t same[2] = {pts[0], pts[0]};
    int split = 0;
    for (int r = 0; r < 1024; r++) {
        m2 += direct_at(d, sc, pts, 2, 2000 + (uint64_t)r, NULL).x / 1024;
        vec3_t q2 = direct_at(d, sc, same, 2, 2000 + (uint64_t)r, NULL);
        vec3_t q1 = direct_at(d, sc, same, 1, 2000 + (uint64_t)r, NULL);
        split += q1.x != q2.x;
    }
    ASSERT_NEAR(m2, t2, 0.01 * t2);
    ASSERT(split > 512);
    direct_scratch_free(sc);

    /* no_emitters leaves them to the solution. */
    direct_opts_t o = {.seed = 5, .no_emitters = 1};
    direct_t *d0 = direct_new(k->scene, k->bsp, k->pvs, k->patches, k->tracer, &o, NULL);
    ASSERT(d0 && direct_emitters(d0) == 0);
    ASSERT(is_zero(q_at(d0, pts[0], 1, NULL)));
    direct_free(d0);
    direct_free(d);
    bake_free(k);
}

/* ---- spot, sun ---------------------------------------------------------------------- */

TEST(direct_spot_linear_falloff)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    add_floor(s, 4, m);
    double c_out = cos(30 * M_PI / 180), c_in = cos(20 * M_PI / 180), ref = 1.5, range = 5;
    scene_light_t L = {0};
    L.pos = v3(0, 0, 2);
    L.intensity = v3(3, 2, 1);
    L.falloff = SCENE_FALLOFF_LINEAR;
    L.ref = ref;
    L.range = range;
    L.spot_dir = v3(0, 0, -1);
    L.spot_cos = c_out;
    L.spot_soft_cos = c_in;
    ASSERT_EQ(scene_add_light_full(s, &L), 0);
    bake_t *k = fx_bake(s, 1, 0, BAKE_READY);
    direct_t *d = open_direct(k, 1, 0);
    vec3_t up = v3(0, 0, 1);
    /* Outside the cone (45 degrees off its axis): nothing. */
    ASSERT(is_zero(q_at(d, point(k->scene, v3(2, 0, 0), up), 1, NULL)));
    ASSERT(is_zero(q_at(d, point(k->scene, v3(-1.5, -1.5, 0), up), 1, NULL)));
    /* Inside (about 16 degrees) and on the soft edge (about 24): E = I cos
     * / ref^2 x (1 - d / range), times the ramp in cos across the edge. */
    vec3_t xs[3] = {{0.5, 0.3, 0}, {0, 0, 0}, {0.9, 0, 0}};
    for (int i = 0; i < 3; i++) {
        vec3_t v = v3_sub(L.pos, xs[i]);
        double dist = v3_len(v), c = 2 / dist;
        double ramp = c >= c_in ? 1 : (c - c_out) / (c_in - c_out);
        ASSERT(ramp > 0 && ramp <= 1);
        ASSERT(i < 2 ? ramp == 1 : ramp < 1);
        double e = c / (ref * ref) * (1 - dist / range) * ramp;
        assert_rel(q_at(d, point(k->scene, xs[i], up), 1, NULL), v3_scale(L.intensity, e / M_PI), 1e-12);
    }
    direct_free(d);
    bake_free(k);
}

/* test-map's sun: a floor [-4, 4]^2, a sky opening [-2, 2]^2 at z = 4, a
 * sun 30 degrees off the vertical towards +x: a floor point is in the
 * beam iff |x - 4 tan 30| < 2 and |y| < 2, and there gets E cos 30 / pi. */
TEST(direct_sun_through_sky)
{
    scene_t *s = scene_new();
    int floor = scene_add_material(s, "floor", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    int sky = scene_add_material(s, "sky1", v3(0, 0, 0), v3(0, 0, 0));
    s->mats[sky].sky = 1;
    add_floor(s, 4, floor);
    fx_quad(s, v3(-2, -2, 4), v3(-2, 2, 4), v3(2, 2, 4), v3(2, -2, 4), sky); /* facing down */
    double a = M_PI / 6, E = 3;
    scene_light_t L = {0};
    L.falloff = SCENE_LIGHT_SUN;
    L.spot_dir = v3(sin(a), 0, -cos(a));
    L.sun_e = v3(E, 2 * E, 0.5 * E);
    L.intensity = v3_scale(L.sun_e, 16 * cos(a) / (4 * M_PI));
    L.pos = v3(0, 0, 2);
    ASSERT_EQ(scene_add_light_full(s, &L), 0);
    bake_t *k = fx_bake(s, 0.5, 0, BAKE_READY);
    direct_t *d = open_direct(k, 1, 0);
    ASSERT_EQ(direct_lights(d), 1);
    vec3_t up = v3(0, 0, 1);
    double t = 4 * tan(a);
    vec3_t lit[3] = {{t, 0, 0}, {2.3, 0.5, 0}, {t + 1.6, -1.9, 0}};
    vec3_t dark[3] = {{-1.5, 0, 0}, {t - 2.1, 0, 0}, {t, 2.1, 0}};
    for (int i = 0; i < 3; i++) {
        uint64_t rays = 0;
        assert_rel(q_at(d, point(k->scene, lit[i], up), 1, &rays), v3_scale(L.sun_e, cos(a) / M_PI), 1e-12);
        ASSERT_EQ(rays, 1);
        ASSERT(is_zero(q_at(d, point(k->scene, dark[i], up), 1, NULL)));
    }
    /* A shading normal turned away from the sun gets nothing. */
    direct_point_t p = point(k->scene, lit[0], up);
    p.n = v3_norm(v3(1, 0, 0.5));
    ASSERT(is_zero(q_at(d, p, 1, NULL)));
    direct_free(d);
    bake_free(k);
}

/* ---- PVS ------------------------------------------------------------------------------ */

/* Two closed rooms sharing the wall x = 2 and a light in the first: with
 * the PVS, the second room's leaf is not in the light's, so nothing
 * reaches it and no ray is cast; without it, one ray finds the wall. */
TEST(direct_pvs_gates_lights)
{
    for (int with_pvs = 0; with_pvs < 2; with_pvs++) {
        scene_t *s = scene_new();
        int a = scene_add_material(s, "a", v3(0.7, 0.7, 0.7), v3(0, 0, 0));
        int b = scene_add_material(s, "b", v3(0.7, 0.7, 0.7), v3(0, 0, 0));
        fx_box(s, v3(0, 0, 0), v3(2, 2, 2), a, 1, 0);
        fx_box(s, v3(2, 0, 0), v3(4, 2, 2), b, 1, 0);
        vec3_t L = v3(1.9, 1, 1), I = v3(5, 5, 5);
        ASSERT_EQ(scene_add_light(s, L, I), 0);
        bake_t *k = fx_bake(s, 0.4, with_pvs, BAKE_READY);
        ASSERT(with_pvs == (k->pvs != NULL));
        for (int no_pvs = 0; no_pvs < 2; no_pvs++) {
            direct_t *d = open_direct(k, 1, no_pvs);
            vec3_t up = v3(0, 0, 1);
            uint64_t rays = 0;
            ASSERT(is_zero(q_at(d, point(k->scene, v3(3, 1, 0), up), 1, &rays)));
            ASSERT(is_zero(q_at(d, point(k->scene, v3(2.5, 0.3, 0), up), 1, &rays)));
            ASSERT_EQ(rays, with_pvs && !no_pvs ? 0 : 2);
            /* The light's own room: the closed form, no ray (one convex cell). */
            vec3_t x = v3(1, 1, 0), v = v3_sub(L, x);
            double d2 = v3_dot(v, v);
            rays = 0;
            assert_rel(q_at(d, point(k->scene, x, up), 1, &rays), v3_scale(I, 1 / (d2 * sqrt(d2)) / M_PI), 1e-12);
            ASSERT(rays <= 1);
            direct_free(d);
        }
        bake_free(k);
    }
}

/* ---- patches, errors ------------------------------------------------------------------- */

/* direct_patch over a floor patch under a point light: the mean of I cos
 * / (pi d^2) over it is I Omega / (pi A) (fx_rect_solid_angle). */
TEST(direct_patch_mean)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    add_floor(s, 2, m);
    vec3_t L = v3(0.2, 0.1, 0.8), I = v3(1, 2, 3);
    ASSERT_EQ(scene_add_light(s, L, I), 0);
    bake_t *k = fx_bake(s, 0.5, 0, BAKE_READY);
    direct_t *d = open_direct(k, 1, 0);
    direct_scratch_t *sc = direct_scratch_new(d);
    const patch_set_t *ps = k->patches;
    int checked = 0;
    for (int i = 0; i < ps->n; i++) {
        const patch_t *P = &ps->p[i];
        vec3_t lo = ps->pts[P->first], hi = lo;
        for (int j = 0; j < P->npts; j++) {
            lo = v3_min(lo, ps->pts[P->first + j]);
            hi = v3_max(hi, ps->pts[P->first + j]);
        }
        double area = (hi.x - lo.x) * (hi.y - lo.y);
        ASSERT_NEAR(area, P->area, 1e-9);
        double om = fx_rect_solid_angle(L.z, lo.x - L.x, hi.x - L.x, lo.y - L.y, hi.y - L.y);
        vec3_t want = v3_scale(I, om / (M_PI * area));
        uint64_t rays = 0;
        vec3_t q = direct_patch(d, sc, i, 256, (uint64_t)i, &rays);
        assert_rel(q, want, 0.01);
        vec3_t q1 = direct_patch(d, sc, i, 256, (uint64_t)i, NULL);
        ASSERT(memcmp(&q, &q1, sizeof q) == 0);
        checked++;
    }
    ASSERT(checked == 64); /* 4 x 4 in cells of 0.5 */
    ASSERT(is_zero(direct_patch(d, sc, 0, 0, 1, NULL)));
    ASSERT(is_zero(direct_patch(d, sc, ps->n, 4, 1, NULL)));
    direct_scratch_free(sc);
    direct_free(d);

    rb_err_t err = {{0}};
    direct_opts_t o = {0};
    ASSERT(!direct_new(k->scene, NULL, NULL, k->patches, k->tracer, &o, &err));
    ASSERT_EQ(err.code, RB_EINVAL);
    ASSERT(!direct_new(k->scene, k->bsp, NULL, k->patches, k->tracer, NULL, NULL));
    direct_free(NULL);
    direct_scratch_free(NULL);
    bake_free(k);
}
