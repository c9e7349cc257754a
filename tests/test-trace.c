/*
 * test-trace.c - the tracer's backends against truths that do not come
 * from them: closed-form segments through hand-placed quads and a closed
 * room, and, for tens of thousands of random segments per scene, the BSP
 * walk and Embree against the brute-force reference. Where they may
 * legitimately differ (grazing: a crossing within a few eps of a polygon's
 * edge or of the end-point cut-off, or a near tie between two polygons),
 * the test finds out on its own, from the polygons; a difference anywhere
 * else fails, and differences must be rare (< 0.1% of segments).
 */
#include "bsp.h"
#include "fixtures.h"
#include "scene.h"
#include "test.h"
#include "threads.h"
#include "trace.h"

#include <stdint.h>
#include <string.h>

/* ---- scenes -------------------------------------------------------------- */

static double rnd_in(fx_rng_t *r, double lo, double hi)
{
    return lo + (hi - lo) * fx_xorshift_unit(r);
}

static void add_face(scene_t *s, const vec3_t *p, int n)
{
    ASSERT_EQ(scene_add_face(s, p, n, scene_default_material(s), 0), 1);
}


/* A box with corners lo, hi, turned by `angle` about the vertical (y) axis
 * through its centre, scaled by k. Faces point out (or in, for a room);
 * without a bottom when `bottom` is 0 (boxes standing on a floor). */
static void add_box(scene_t *s, vec3_t lo, vec3_t hi, double angle, int inward, int bottom, double k)
{
    vec3_t c[8];
    double cx = 0.5 * (lo.x + hi.x), cz = 0.5 * (lo.z + hi.z);
    double ca = cos(angle), sa = sin(angle);
    for (int i = 0; i < 8; i++) {
        double x = (i & 1 ? hi.x : lo.x) - cx, y = i & 2 ? hi.y : lo.y, z = (i & 4 ? hi.z : lo.z) - cz;
        c[i] = v3_scale(v3(cx + ca * x + sa * z, y, cz - sa * x + ca * z), k);
    }
    /* Outward, counter-clockwise seen from outside; [4] is the bottom. */
    static const int f[6][4] = {{0, 4, 6, 2}, {1, 3, 7, 5}, {0, 1, 5, 4},
                                {2, 6, 7, 3}, {0, 2, 3, 1}, {4, 5, 7, 6}};
    static const int order[6] = {0, 1, 3, 5, 2, 4};
    int m = scene_default_material(s);
    for (int j = 0; j < 6; j++) {
        int i = order[j];
        if (i == 2 && !bottom)
            continue;
        if (inward)
            fx_quad(s, c[f[i][3]], c[f[i][2]], c[f[i][1]], c[f[i][0]], m);
        else
            fx_quad(s, c[f[i][0]], c[f[i][1]], c[f[i][2]], c[f[i][3]], m);
    }
}

/* Cornell-like: a closed 5 m room, a tall box turned 15 degrees and a short
 * one turned -18, standing on the floor. */
static void add_room(scene_t *s, double k)
{
    add_box(s, v3(0, 0, 0), v3(5, 5, 5), 0, 1, 1, k);
    add_box(s, v3(1, 0, 1), v3(2.4, 3.2, 2.4), 15 * M_PI / 180, 0, 0, k);
    add_box(s, v3(2.8, 0, 2.6), v3(4.2, 1.4, 4.0), -18 * M_PI / 180, 0, 0, k);
}

/* A random unit vector. */
static vec3_t rnd_dir(fx_rng_t *r)
{
    for (;;) {
        vec3_t v = v3(rnd_in(r, -1, 1), rnd_in(r, -1, 1), rnd_in(r, -1, 1));
        double l = v3_len(v);
        if (l > 0.1 && l <= 1)
            return v3_scale(v, 1 / l);
    }
}

/* n random triangles and convex quads (points on an ellipse, in order) at
 * random orientations in the box [lo, hi] scaled by k. */
static void add_soup(scene_t *s, fx_rng_t *r, int n, vec3_t lo, vec3_t hi, double k)
{
    for (int i = 0; i < n; i++) {
        vec3_t c = v3(rnd_in(r, lo.x, hi.x), rnd_in(r, lo.y, hi.y), rnd_in(r, lo.z, hi.z));
        vec3_t nrm = rnd_dir(r);
        vec3_t u = v3_norm(v3_cross(nrm, fabs(nrm.x) < 0.9 ? v3(1, 0, 0) : v3(0, 1, 0)));
        vec3_t v = v3_cross(nrm, u);
        double ra = rnd_in(r, 0.2, 1.0), rb = rnd_in(r, 0.2, 1.0);
        int m = i % 2 ? 4 : 3;
        double ang[4];
        for (int j = 0; j < m; j++)
            ang[j] = rnd_in(r, 0, 2 * M_PI);
        for (int j = 1; j < m; j++) /* sort */
            for (int q = j; q > 0 && ang[q] < ang[q - 1]; q--) {
                double tmp = ang[q];
                ang[q] = ang[q - 1];
                ang[q - 1] = tmp;
            }
        vec3_t p[4];
        for (int j = 0; j < m; j++)
            p[j] = v3_scale(v3_add(c, v3_add(v3_scale(u, ra * cos(ang[j])), v3_scale(v, rb * sin(ang[j])))), k);
        /* Keep reasonably shaped ones: every angle gap below 170 degrees. */
        int ok = 1;
        for (int j = 0; j < m; j++) {
            double g = (j + 1 < m ? ang[j + 1] : ang[0] + 2 * M_PI) - ang[j];
            if (g > 170 * M_PI / 180 || g < 5 * M_PI / 180)
                ok = 0;
        }
        if (!ok) {
            i--;
            continue;
        }
        add_face(s, p, m);
    }
}

static scene_t *finish(scene_t *s)
{
    ASSERT_EQ(scene_finish(s, NULL), 0);
    return s;
}

static scene_t *scene_room(void)
{
    scene_t *s = scene_new();
    add_room(s, 1);
    return finish(s);
}

static scene_t *scene_soup(void)
{
    scene_t *s = scene_new();
    fx_rng_t r = {0x9e3779b97f4a7c15ull};
    add_soup(s, &r, 300, v3(0, 0, 0), v3(10, 10, 10), 1);
    return finish(s);
}

/* A 24 x 24 floor of unit tiles sharing edges, a ceiling of 2 x 2 tiles,
 * a few pillars standing on the floor. */
static scene_t *scene_grid(void)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    for (int i = 0; i < 24; i++)
        for (int j = 0; j < 24; j++)
            fx_quad(s, v3(i, 0, j), v3(i, 0, j + 1), v3(i + 1, 0, j + 1), v3(i + 1, 0, j), m);
    for (int i = 0; i < 24; i += 2)
        for (int j = 0; j < 24; j += 2)
            fx_quad(s, v3(i, 3, j), v3(i + 2, 3, j), v3(i + 2, 3, j + 2), v3(i, 3, j + 2), m);
    for (int i = 0; i < 5; i++)
        add_box(s, v3(3 + 4 * i, 0, 5 + 3 * i), v3(3.5 + 4 * i, 3, 5.5 + 3 * i), 0.3 * i, 0, 0, 1);
    return finish(s);
}

/* The room with a soup inside, scaled by k. */
static scene_t *scene_scaled(double k)
{
    scene_t *s = scene_new();
    fx_rng_t r = {0x2545f4914f6cdd1dull};
    add_room(s, k);
    add_soup(s, &r, 60, v3(0.5, 0.5, 0.5), v3(4.5, 4.5, 4.5), k);
    return finish(s);
}

/* ---- segments ------------------------------------------------------------ */

/* A uniform random point on polygon i. */
static vec3_t rnd_on_poly(const scene_t *s, int i, fx_rng_t *r)
{
    const scene_poly_t *sp = &s->polys[i];
    const vec3_t *p = &s->verts[sp->first];
    double total = 0, area[SCENE_MAX_POLY_VERTS];
    for (int j = 1; j + 1 < sp->n; j++) {
        area[j] = v3_len(v3_cross(v3_sub(p[j], p[0]), v3_sub(p[j + 1], p[0])));
        total += area[j];
    }
    double x = fx_xorshift_unit(r) * total;
    int j = 1;
    while (j + 2 < sp->n && x > area[j]) {
        x -= area[j];
        j++;
    }
    double u = fx_xorshift_unit(r), v = fx_xorshift_unit(r);
    if (u + v > 1) {
        u = 1 - u;
        v = 1 - v;
    }
    return v3_add(p[0], v3_add(v3_scale(v3_sub(p[j], p[0]), u), v3_scale(v3_sub(p[j + 1], p[0]), v)));
}

/* Segment kinds cycle: free-free, surface-free, surface-surface. Free
 * points are in the scene's bounds grown by 10%. A segment leaves a
 * surface point at more than 0.1 degrees from the surface, as every
 * segment the baker traces does: two patches in one plane have a zero form
 * factor and are never traced (in-plane segments have their closed-form
 * test below). */
static void rnd_segment(const scene_t *s, fx_rng_t *r, int kind, vec3_t *a, vec3_t *b)
{
    vec3_t ext = v3_sub(s->maxs, s->mins);
    vec3_t lo = v3_sub(s->mins, v3_scale(ext, 0.1)), hi = v3_add(s->maxs, v3_scale(ext, 0.1));
    vec3_t *pt[2] = {a, b};
    for (;;) {
        int poly[2] = {-1, -1};
        for (int k = 0; k < 2; k++) {
            int on = kind == 2 || (kind == 1 && k == 0);
            if (on) {
                poly[k] = (int)(fx_xorshift_unit(r) * s->npolys);
                *pt[k] = rnd_on_poly(s, poly[k], r);
            } else {
                *pt[k] = v3(rnd_in(r, lo.x, hi.x), rnd_in(r, lo.y, hi.y), rnd_in(r, lo.z, hi.z));
            }
        }
        vec3_t d = v3_norm(v3_sub(*b, *a));
        int ok = 1;
        for (int k = 0; k < 2; k++)
            if (poly[k] >= 0 && fabs(v3_dot(d, s->polys[poly[k]].plane.n)) < 2e-3)
                ok = 0;
        if (ok)
            return;
    }
}

/* ---- the independent grazing detector ------------------------------------ */

/* Signed in-plane distance of x (on polygon i's plane) from the polygon's
 * boundary, positive inside. */
static double boundary_dist(const scene_t *s, int i, vec3_t x)
{
    const scene_poly_t *sp = &s->polys[i];
    const vec3_t *p = &s->verts[sp->first];
    double m = INFINITY;
    for (int j = 0; j < sp->n; j++) {
        vec3_t e = v3_sub(p[(j + 1) % sp->n], p[j]);
        vec3_t in = v3_norm(v3_cross(sp->plane.n, e));
        m = fmin(m, v3_dot(in, v3_sub(x, p[j])));
    }
    return m;
}

/* Is a-b a grazing segment: does it cross some polygon's plane, at a point
 * that can count as a hit, within a few eps of that polygon's edge (the
 * BSP's fragments were cut and snapped there; Embree's inside test has no
 * eps margin), or within float error of the end-point cut-off (Embree
 * finds candidates in floats), or hit two polygons at nearly the same t?
 * Float errors grow as 1/sin of the angle to the plane. The rules that
 * every backend applies in the same double arithmetic (which side of the
 * cut-off, lying in the plane) need no margin. */
static int grazing(const scene_t *s, double eps, vec3_t a, vec3_t b)
{
    double len = v3_dist(a, b);
    double t1 = INFINITY, t2 = INFINITY; /* the two nearest hits */
    for (int i = 0; i < s->npolys; i++) {
        plane_t pl = s->polys[i].plane;
        double da = v3_dot(pl.n, a) - pl.d, db = v3_dot(pl.n, b) - pl.d;
        if (fabs(da) <= eps && fabs(db) <= eps)
            continue; /* lies in the plane: never a hit */
        if (!((da > 0 && db < 0) || (da < 0 && db > 0)))
            continue; /* does not cross it */
        double t = da / (da - db), l0 = t * len, l1 = (1 - t) * len;
        double fe = 0.1 * eps / fmax(fabs(db - da) / len, 1e-6);
        double lo = eps * (1 - 1e-6), hi = fmax(eps * (1 + 1e-6), 0.5 * eps + 2 * fe);
        if (l0 < lo || l1 < lo)
            continue; /* within eps of an end: never a hit */
        double beta = boundary_dist(s, i, v3_lerp(a, b, t));
        if (beta < -3 * eps - fe)
            continue; /* clearly outside */
        if (beta <= eps + fe)
            return 1; /* at an edge (inside is beta >= -eps) */
        if (l0 <= hi || l1 <= hi)
            return 1; /* at the end-point cut-off */
        if (t < t1) {
            t2 = t1;
            t1 = t;
        } else if (t < t2) {
            t2 = t;
        }
    }
    return (t2 - t1) * len <= 2 * eps + 1e-6 * len; /* a near tie */
}

/* ---- comparing backends -------------------------------------------------- */

typedef struct cmp_stats {
    int n, blocked, grazing, occ_diff, hit_diff;
} cmp_stats_t;

/* For n random segments: be's occlusion and first hit equal the brute
 * force's except on grazing segments; t within t_tol (relative if rel). */
static cmp_stats_t compare(const char *name, const scene_t *s, const bsp_t *bsp, trace_backend_t be, int n,
                           double t_tol, int rel)
{
    rb_err_t err = {{0}};
    tracer_t *ref = trace_new(s, bsp, TRACE_BRUTE, &err);
    tracer_t *t = trace_new(s, bsp, be, &err);
    ASSERT(ref && t);
    fx_rng_t r = {0xdeadbeefcafef00dull ^ (uint64_t)n};
    cmp_stats_t st = {0};
    double eps = bsp->eps;
    for (int i = 0; i < n; i++) {
        vec3_t a, b;
        rnd_segment(s, &r, i % 3, &a, &b);
        int o_ref = trace_occluded(ref, a, b), o = trace_occluded(t, a, b);
        trace_hit_t h_ref = {0}, h = {0};
        int f_ref = trace_first_hit(ref, a, b, &h_ref), f = trace_first_hit(t, a, b, &h);
        ASSERT_EQ(o_ref, f_ref);
        ASSERT_EQ(o, f);
        int g = grazing(s, eps, a, b);
        st.n++;
        st.blocked += o_ref;
        st.grazing += g;
        int same_hit = f == f_ref && (!f || h.poly == h_ref.poly);
        if (o != o_ref)
            st.occ_diff++;
        else if (!same_hit)
            st.hit_diff++;
        if ((o != o_ref || !same_hit) && !g) {
            fprintf(stderr, "%s/%s: segment %d (%.17g %.17g %.17g) -> (%.17g %.17g %.17g): "
                    "brute %d poly %d t %.17g, %s %d poly %d t %.17g\n",
                    name, trace_backend_name(be), i, a.x, a.y, a.z, b.x, b.y, b.z, o_ref, h_ref.poly,
                    h_ref.t, trace_backend_name(be), o, h.poly, h.t);
            ASSERT(0);
        }
        if (f && f_ref && h.poly == h_ref.poly) {
            double tol = rel ? t_tol * h_ref.t : t_tol;
            ASSERT_NEAR(h.t, h_ref.t, tol);
            ASSERT(v3_dist(h.point, v3_lerp(a, b, h.t)) <= 1e-9 * (1 + v3_len(a) + v3_len(b)));
        }
    }
    printf("  %-8s %-6s %6d segments, %5.1f%% blocked, grazing %d (%.3f%%), occlusion differs %d, "
           "first hit differs %d\n",
           name, trace_backend_name(be), st.n, 100.0 * st.blocked / st.n, st.grazing,
           100.0 * st.grazing / st.n, st.occ_diff, st.hit_diff);
    /* Grazing segments (the only ones allowed to differ) must be rare, and
     * the segments a fair mix of blocked and free. */
    ASSERT(st.grazing < st.n / 1000);
    ASSERT(st.blocked > st.n / 20 && st.blocked < st.n - st.n / 20);
    trace_free(t);
    trace_free(ref);
    return st;
}

static void compare_scene(const char *name, scene_t *s, int n)
{
    rb_err_t err = {{0}};
    bsp_t *bsp = bsp_build(s, NULL, &err);
    ASSERT(bsp);
    compare(name, s, bsp, TRACE_BSP, n, 1e-9, 0);
    if (trace_available(TRACE_EMBREE))
        compare(name, s, bsp, TRACE_EMBREE, n, 1e-4, 1);
    bsp_free(bsp);
    scene_free(s);
}

TEST(trace_room_vs_brute)
{
    compare_scene("room", scene_room(), 30000);
}

TEST(trace_soup_vs_brute)
{
    compare_scene("soup", scene_soup(), 20000);
}

TEST(trace_grid_vs_brute)
{
    compare_scene("grid", scene_grid(), 20000);
}

TEST(trace_scale_small_vs_brute)
{
    compare_scene("1e-3", scene_scaled(1e-3), 20000);
}

TEST(trace_scale_large_vs_brute)
{
    compare_scene("1e5", scene_scaled(1e5), 20000);
}

/* ---- closed forms -------------------------------------------------------- */

/* Every backend, on scene s (with its tree b). */
static int nbackends(const scene_t *s, const bsp_t *b, tracer_t *t[3])
{
    int n = 0;
    for (int be = 0; be < 3; be++) {
        if (!trace_available((trace_backend_t)be))
            continue;
        rb_err_t err = {{0}};
        t[n] = trace_new(s, b, (trace_backend_t)be, &err);
        ASSERT(t[n]);
        n++;
    }
    return n;
}

TEST(trace_quad_closed_form)
{
    /* The unit square on z = 0, facing +z, and one far away so that the
     * tree has more than one node. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), m);
    fx_quad(s, v3(10, 10, 5), v3(11, 10, 5), v3(11, 11, 6), v3(10, 11, 6), m);
    finish(s);
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    double eps = b->eps;
    tracer_t *t[3];
    int n = nbackends(s, b, t);
    for (int k = 0; k < n; k++) {
        const tracer_t *tr = t[k];
        /* through the middle, either way */
        ASSERT_EQ(trace_occluded(tr, v3(0.5, 0.5, -1), v3(0.5, 0.5, 1)), 1);
        ASSERT_EQ(trace_occluded(tr, v3(0.3, 0.7, 2), v3(0.6, 0.2, -1)), 1);
        trace_hit_t h;
        ASSERT_EQ(trace_first_hit(tr, v3(0.5, 0.5, -1), v3(0.5, 0.5, 3), &h), 1);
        ASSERT_EQ(h.poly, 0);
        ASSERT_NEAR(h.t, 0.25, 1e-6);
        ASSERT_NEAR(h.point.x, 0.5, 1e-6);
        ASSERT_NEAR(h.point.z, 0, 1e-6);
        /* just inside and just beside an edge (by 1e-3 >> eps) */
        ASSERT_EQ(trace_occluded(tr, v3(0.999, 0.5, -1), v3(0.999, 0.5, 1)), 1);
        ASSERT_EQ(trace_occluded(tr, v3(1.001, 0.5, -1), v3(1.001, 0.5, 1)), 0);
        ASSERT_EQ(trace_occluded(tr, v3(0.5, -0.001, -1), v3(0.5, -0.001, 1)), 0);
        ASSERT_EQ(trace_first_hit(tr, v3(1.001, 0.5, -1), v3(1.001, 0.5, 1), &h), 0);
        /* oblique, missing past a corner */
        ASSERT_EQ(trace_occluded(tr, v3(-1, -1, -1), v3(0.99, -0.01, 1)), 0);
        /* end points on the surface: the open-segment rule */
        ASSERT_EQ(trace_occluded(tr, v3(0.5, 0.5, 0), v3(0.5, 0.5, 1)), 0);
        ASSERT_EQ(trace_occluded(tr, v3(0.5, 0.5, -1), v3(0.5, 0.5, 0)), 0);
        ASSERT_EQ(trace_occluded(tr, v3(0.2, 0.3, 0), v3(0.9, 0.1, -2)), 0);
        /* within eps of the surface still counts as on it; 10 eps does not */
        ASSERT_EQ(trace_occluded(tr, v3(0.5, 0.5, 0.5 * eps), v3(0.5, 0.5, -1)), 0);
        ASSERT_EQ(trace_occluded(tr, v3(0.5, 0.5, 10 * eps), v3(0.5, 0.5, -1)), 1);
        /* both ends on it: lies in the plane, not blocked */
        ASSERT_EQ(trace_occluded(tr, v3(0.1, 0.1, 0), v3(0.9, 0.8, 0)), 0);
        /* parallel above it, and too short to hit anything */
        ASSERT_EQ(trace_occluded(tr, v3(-1, 0.5, 0.1), v3(2, 0.5, 0.1)), 0);
        ASSERT_EQ(trace_occluded(tr, v3(0.5, 0.5, -0.5 * eps), v3(0.5, 0.5, 0.5 * eps)), 0);
        ASSERT_EQ(trace_occluded(tr, v3(0.5, 0.5, 1), v3(0.5, 0.5, 1)), 0);
        /* the second quad, through its middle */
        ASSERT_EQ(trace_first_hit(tr, v3(10.5, 10.5, 0), v3(10.5, 10.5, 10), &h), 1);
        ASSERT_EQ(h.poly, 1);
        ASSERT_NEAR(h.t, 0.55, 1e-6);
        trace_free(t[k]);
    }
    bsp_free(b);
    scene_free(s);
}

TEST(trace_room_closed_form)
{
    scene_t *s = scene_room();
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    tracer_t *t[3];
    int n = nbackends(s, b, t);
    for (int k = 0; k < n; k++) {
        const tracer_t *tr = t[k];
        /* floor to ceiling in a corner the boxes leave free: passes */
        ASSERT_EQ(trace_occluded(tr, v3(4.5, 0, 0.5), v3(4.5, 5, 0.5)), 0);
        ASSERT_EQ(trace_occluded(tr, v3(0.3, 0, 4.7), v3(4.6, 5, 0.4)), 0);
        /* floor to ceiling through the tall box: blocked by its top */
        trace_hit_t h;
        ASSERT_EQ(trace_first_hit(tr, v3(1.7, 0, 1.7), v3(1.7, 5, 1.7), &h), 1);
        ASSERT_NEAR(h.point.y, 3.2, 1e-5);
        ASSERT_NEAR(s->polys[h.poly].plane.n.y, 1, 1e-9);
        /* inside to outside: blocked by the wall z = 5 */
        ASSERT_EQ(trace_occluded(tr, v3(4.5, 2.5, 4.5), v3(4.5, 2.5, 6)), 1);
        ASSERT_EQ(trace_first_hit(tr, v3(4.5, 2.5, 4.5), v3(4.5, 2.5, 6), &h), 1);
        ASSERT_NEAR(h.t, 1.0 / 3.0, 1e-6);
        ASSERT_NEAR(fabs(s->polys[h.poly].plane.n.z), 1, 1e-9);
        ASSERT_NEAR(s->polys[h.poly].plane.d * s->polys[h.poly].plane.n.z, 5, 1e-9);
        /* outside to outside, across the whole room: blocked */
        ASSERT_EQ(trace_occluded(tr, v3(-1, 2.5, 2.5), v3(6, 2.5, 2.5)), 1);
        /* outside, past the room: free */
        ASSERT_EQ(trace_occluded(tr, v3(-1, 6, -1), v3(6, 6, 6)), 0);
        /* wall to wall, both end points on walls, through the air */
        ASSERT_EQ(trace_occluded(tr, v3(0, 4, 2.5), v3(5, 4, 2.5)), 0);
        trace_free(t[k]);
    }
    bsp_free(b);
    scene_free(s);
}

/* bsp.c does not cut a polygon that crosses a plane by less than a few
 * eps: it goes whole to one side and so sticks out of its cell. Segments
 * that cross it there, just on the other side of the splitting plane, must
 * still find it (the walk's two-sided band). */
TEST(trace_bsp_face_beyond_its_cell)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    double e = 3e-6; /* about the scene's eps: its extent is about 3 */
    /* Q: x = 0, big; P: z = 0, reaching 3e past Q to x < 0 */
    fx_quad(s, v3(0, -1, -1), v3(0, 1, -1), v3(0, 1, 1), v3(0, -1, 1), m);
    fx_quad(s, v3(-3 * e, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(-3 * e, 1, 0), m);
    finish(s);
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    double eps = b->eps;
    ASSERT(3 * e > 1.5 * eps && 3 * e < 3.5 * eps);
    /* the premise: Q splits first and P was not cut, it lies in front */
    ASSERT(b->root >= 0);
    ASSERT_NEAR(fabs(b->planes[b->nodes[b->root].plane].n.x), 1, 1e-12);
    ASSERT(b->nodes[b->root].child[0] >= 0);
    tracer_t *t[3];
    int n = nbackends(s, b, t);
    for (int k = 0; k < n; k++) {
        if (trace_available(TRACE_EMBREE) && k == 1)
            continue; /* Embree has no eps margin: -2e is outside for it */
        /* parallel to Q, 2e behind it; and slanted, crossing P at x = -2e */
        ASSERT_EQ(trace_occluded(t[k], v3(-2 * e, 0.5, -1), v3(-2 * e, 0.5, 1)), 1);
        ASSERT_EQ(trace_occluded(t[k], v3(-2 * e - 0.5, 0.5, -1), v3(-2 * e + 0.5, 0.5, 1)), 1);
        ASSERT_EQ(trace_occluded(t[k], v3(-2 * e + 0.5, 0.5, -1), v3(-2 * e - 0.5, 0.5, 1)), 1);
        trace_hit_t h;
        ASSERT_EQ(trace_first_hit(t[k], v3(-2 * e - 0.5, 0.5, -1), v3(-2 * e + 0.5, 0.5, 1), &h), 1);
        ASSERT_EQ(h.poly, 1);
        ASSERT_NEAR(h.t, 0.5, 1e-12);
        /* well past its edge: free */
        ASSERT_EQ(trace_occluded(t[k], v3(-0.01, 0.5, -1), v3(-0.01, 0.5, 1)), 0);
    }
    for (int k = 0; k < n; k++)
        trace_free(t[k]);
    bsp_free(b);
    scene_free(s);
}

/* ---- many, threads, errors ----------------------------------------------- */

/* Round rep of the "many" tests: one origin *a and the count of targets
 * put in tg (0, 1, 17, then max: more than one Embree batch), the fourth
 * the origin itself (a segment of zero length). */
static int many_targets(const scene_t *s, fx_rng_t *r, int rep, int max, vec3_t *a, vec3_t *tg)
{
    vec3_t dummy;
    rnd_segment(s, r, 1, a, &dummy);
    int m = rep == 0 ? 0 : rep == 1 ? 1 : rep == 2 ? 17 : max;
    for (int i = 0; i < m; i++)
        rnd_segment(s, r, i % 2 ? 2 : 0, &dummy, &tg[i]);
    if (m > 3)
        tg[3] = *a;
    return m;
}

TEST(trace_occluded_many_matches_single)
{
    scene_t *s = scene_scaled(1);
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    tracer_t *t[3];
    int n = nbackends(s, b, t);
    enum { M = 2500 }; /* more than one Embree batch */
    vec3_t *tg = malloc(M * sizeof *tg);
    uint8_t *out = malloc(M);
    fx_rng_t r = {12345};
    for (int rep = 0; rep < 20; rep++) {
        vec3_t a;
        int m = many_targets(s, &r, rep, M, &a, tg);
        for (int k = 0; k < n; k++) {
            memset(out, 7, M);
            trace_occluded_many(t[k], a, tg, m, out);
            for (int i = 0; i < m; i++)
                ASSERT_EQ(out[i], trace_occluded(t[k], a, tg[i]));
            ASSERT_EQ(out[m < M ? m : M - 1], m < M ? 7 : out[M - 1]);
        }
    }
    for (int k = 0; k < n; k++)
        trace_free(t[k]);
    free(tg);
    free(out);
    bsp_free(b);
    scene_free(s);
}

/* The final gather's call: one origin, many segments; each answer is the
 * single call's (the same polygon, the same point), misses included. */
TEST(trace_first_hit_many_matches_single)
{
    scene_t *s = scene_scaled(1);
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    tracer_t *t[3];
    int n = nbackends(s, b, t);
    enum { M = 2500 }; /* more than one Embree batch */
    vec3_t *tg = malloc(M * sizeof *tg);
    trace_hit_t *h = malloc((M + 1) * sizeof *h);
    fx_rng_t r = {4242};
    long hits = 0, misses = 0;
    for (int rep = 0; rep < 20; rep++) {
        vec3_t a;
        int m = many_targets(s, &r, rep, M, &a, tg);
        for (int k = 0; k < n; k++) {
            h[m].poly = 12345; /* beyond the n answers: untouched */
            trace_first_hit_many(t[k], a, tg, m, h);
            ASSERT_EQ(h[m].poly, 12345);
            for (int i = 0; i < m; i++) {
                trace_hit_t one;
                int ok = trace_first_hit(t[k], a, tg[i], &one);
                ASSERT_EQ(h[i].poly >= 0, ok);
                if (!ok) {
                    misses++;
                    continue;
                }
                hits++;
                ASSERT_EQ(h[i].poly, one.poly);
                ASSERT_NEAR(h[i].t, one.t, 1e-9);
                ASSERT_NEAR(v3_dist(h[i].point, one.point), 0, 1e-9);
            }
            if (m > 3)
                ASSERT_EQ(h[3].poly, -1); /* the zero-length segment: nothing */
        }
    }
    ASSERT(hits > 1000 && misses > 1000); /* both kinds of answer were checked */
    /* Segments that end within eps beyond a polygon: Embree's nearest
     * candidate, which the many call takes without the filter, is one the
     * filter rejects (the open end), so the answer is the filtered single
     * call's, traced again. */
    int ends = 0;
    for (int rep = 0; rep < 4; rep++) {
        vec3_t a, dummy;
        rnd_segment(s, &r, 1, &a, &dummy);
        int m = 0;
        for (int p = 0; p < s->npolys && m < M; p++) {
            plane_t pl = s->polys[p].plane;
            if (plane_dist(pl, a) < 10 * b->eps)
                continue;
            vec3_t c = v3(0, 0, 0);
            for (int i = 0; i < s->polys[p].n; i++)
                c = v3_add(c, s->verts[s->polys[p].first + i]);
            c = v3_scale(c, 1.0 / s->polys[p].n);
            tg[m++] = v3_sub(c, v3_scale(pl.n, 0.75 * b->eps));
        }
        for (int k = 0; k < n; k++) {
            trace_first_hit_many(t[k], a, tg, m, h);
            for (int i = 0; i < m; i++) {
                trace_hit_t one;
                int ok = trace_first_hit(t[k], a, tg[i], &one);
                ASSERT_EQ(h[i].poly >= 0, ok);
                if (ok)
                    ASSERT_EQ(h[i].poly, one.poly);
            }
        }
        ends += m;
    }
    ASSERT(ends > 100);
    for (int k = 0; k < n; k++)
        trace_free(t[k]);
    free(tg);
    free(h);
    bsp_free(b);
    scene_free(s);
}

typedef struct mt_job {
    const tracer_t *t;
    const vec3_t *a, *b;
    uint8_t *occ;
    trace_hit_t *hit;
    int *hit_ok;
} mt_job_t;

static void mt_fn(void *ud, int i, int thread)
{
    mt_job_t *j = ud;
    j->occ[i] = (uint8_t)trace_occluded(j->t, j->a[i], j->b[i]);
    j->hit_ok[i] = trace_first_hit(j->t, j->a[i], j->b[i], &j->hit[i]);
}

TEST(trace_threads_same_answers)
{
    scene_t *s = scene_soup();
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    tracer_t *t[3];
    int nb = nbackends(s, b, t);
    enum { N = 20000 };
    vec3_t *pa = malloc(N * sizeof *pa), *pb = malloc(N * sizeof *pb);
    fx_rng_t r = {777};
    for (int i = 0; i < N; i++)
        rnd_segment(s, &r, i % 3, &pa[i], &pb[i]);
    for (int k = 0; k < nb; k++) {
        uint8_t *occ[2];
        trace_hit_t *hit[2];
        int *ok[2];
        for (int run = 0; run < 2; run++) {
            occ[run] = calloc(N, 1);
            hit[run] = calloc(N, sizeof(trace_hit_t));
            ok[run] = calloc(N, sizeof(int));
            mt_job_t j = {t[k], pa, pb, occ[run], hit[run], ok[run]};
            threads_run(N, run + 1, mt_fn, &j);
        }
        ASSERT(memcmp(occ[0], occ[1], N) == 0);
        ASSERT(memcmp(ok[0], ok[1], N * sizeof(int)) == 0);
        for (int i = 0; i < N; i++)
            if (ok[0][i]) {
                ASSERT_EQ(hit[0][i].poly, hit[1][i].poly);
                ASSERT(hit[0][i].t == hit[1][i].t);
            }
        for (int run = 0; run < 2; run++) {
            free(occ[run]);
            free(hit[run]);
            free(ok[run]);
        }
        trace_free(t[k]);
    }
    free(pa);
    free(pb);
    bsp_free(b);
    scene_free(s);
}

TEST(trace_backend_names_and_errors)
{
    trace_backend_t be = TRACE_BRUTE;
    rb_err_t err = {{0}};
    for (int i = 0; i < 3; i++) {
        ASSERT_EQ(trace_parse_backend(trace_backend_name((trace_backend_t)i), &be, &err), 0);
        ASSERT_EQ(be, i);
    }
    ASSERT_EQ(trace_parse_backend("bsp", &be, NULL), 0);
    ASSERT_EQ(be, TRACE_BSP);
    ASSERT_EQ(trace_parse_backend("embrey", &be, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "'embrey'"));
    ASSERT(strstr(err.msg, "bsp") && strstr(err.msg, "embree") && strstr(err.msg, "brute"));
    ASSERT_EQ(trace_parse_backend("", &be, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "''"));
    ASSERT_EQ(trace_available(TRACE_BSP), 1);
    ASSERT_EQ(trace_available(TRACE_BRUTE), 1);
    ASSERT_EQ(trace_default_backend(), trace_available(TRACE_EMBREE) ? TRACE_EMBREE : TRACE_BSP);

    scene_t *s = scene_room();
    /* bsp without a tree */
    err.msg[0] = 0;
    ASSERT(trace_new(s, NULL, TRACE_BSP, &err) == NULL);
    ASSERT(strstr(err.msg, "bsp"));
    if (!trace_available(TRACE_EMBREE)) {
        ASSERT(trace_new(s, NULL, TRACE_EMBREE, &err) == NULL);
        ASSERT(strstr(err.msg, "embree"));
    }
    /* brute and embree need no tree */
    for (int k = 1; k < 3; k++) {
        if (!trace_available((trace_backend_t)k))
            continue;
        tracer_t *t = trace_new(s, NULL, (trace_backend_t)k, &err);
        ASSERT(t);
        ASSERT(trace_memory(t) > 0);
        ASSERT_EQ(trace_occluded(t, v3(4.5, 2.5, 4.5), v3(4.5, 2.5, 6)), 1);
        trace_free(t);
    }
    trace_free(NULL);
    scene_free(s);
}
