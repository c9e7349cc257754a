/*
 * test-scene.c - scene_add_face and scene_finish against hand-computed
 * truths: areas worked out on paper, coverage checked by brute force
 * (a grid of sample points, each inside exactly one piece), convexity and
 * planarity checked by the test's own cross products.
 */
#include <string.h>

#include "fixtures.h"
#include "scene.h"
#include "test.h"

/* ---- the test's own geometry (independent of scene.c) ------------------ */

/* Vector area of a polygon by a fan from its first point: for a planar
 * polygon, its normal times its area. */
static vec3_t t_vec_area(const vec3_t *p, int n)
{
    vec3_t a = {0, 0, 0};
    for (int i = 1; i + 1 < n; i++)
        a = v3_add(a, v3_scale(v3_cross(v3_sub(p[i], p[0]), v3_sub(p[i + 1], p[0])), 0.5));
    return a;
}

static const vec3_t *t_pts(const scene_t *s, int i)
{
    return &s->verts[s->polys[i].first];
}

/* Every point within tol of the plane through p[0] with normal dir, and
 * every turn to the left of dir (or straight). */
static int t_planar_convex(const vec3_t *p, int n, vec3_t dir, double tol)
{
    vec3_t nn = v3_norm(dir);
    for (int i = 0; i < n; i++) {
        if (fabs(v3_dot(nn, v3_sub(p[i], p[0]))) > tol)
            return 0;
        vec3_t e = v3_sub(p[(i + 1) % n], p[i]), f = v3_sub(p[(i + 2) % n], p[(i + 1) % n]);
        if (v3_dot(v3_cross(e, f), nn) < -tol * v3_len(e) * v3_len(f))
            return 0;
    }
    return 1;
}

/* Strictly inside a convex polygon wound counter-clockwise about +z (the
 * test polygons lie in z = 0). */
static int t_inside_xy(const vec3_t *p, int n, double x, double y)
{
    for (int i = 0; i < n; i++) {
        vec3_t a = p[i], b = p[(i + 1) % n];
        if ((b.x - a.x) * (y - a.y) - (b.y - a.y) * (x - a.x) <= 0)
            return 0;
    }
    return 1;
}

/* Point in a simple polygon (even-odd rule), the reference for coverage. */
static int t_inside_poly(const double (*q)[2], int n, double x, double y)
{
    int in = 0;
    for (int i = 0, j = n - 1; i < n; j = i++)
        if ((q[i][1] > y) != (q[j][1] > y) &&
            x < (q[j][0] - q[i][0]) * (y - q[i][1]) / (q[j][1] - q[i][1]) + q[i][0])
            in = !in;
    return in;
}

/* Add the 2D polygon q (z = 0) as one face; returns the pieces. */
static int t_add_xy(scene_t *s, const double (*q)[2], int n, int line)
{
    vec3_t p[128];
    ASSERT(n <= 128);
    for (int i = 0; i < n; i++)
        p[i] = v3(q[i][0], q[i][1], 0);
    return scene_add_face(s, p, n, 0, line);
}

/* The split of q: pieces convex, planar, facing +z, made of q's own points,
 * covering q exactly once at every sample point, total area = area. */
static void t_check_split(const double (*q)[2], int n, double area, int min_pieces, int max_pieces)
{
    scene_t *s = scene_new();
    int pieces = t_add_xy(s, q, n, 7);
    ASSERT(pieces >= min_pieces && pieces <= max_pieces);
    ASSERT_EQ(s->npolys, pieces);
    ASSERT_EQ(s->stats.split_faces, 1);
    ASSERT_EQ(s->stats.dropped, 0);
    double total = 0, lo = 1e9, hi = -1e9;
    for (int k = 0; k < n; k++) {
        lo = fmin(lo, fmin(q[k][0], q[k][1]));
        hi = fmax(hi, fmax(q[k][0], q[k][1]));
    }
    for (int i = 0; i < s->npolys; i++) {
        const vec3_t *p = t_pts(s, i);
        int m = s->polys[i].n;
        vec3_t va = t_vec_area(p, m);
        ASSERT(va.z > 0 && fabs(va.x) < 1e-12 && fabs(va.y) < 1e-12);
        ASSERT(t_planar_convex(p, m, v3(0, 0, 1), 1e-12));
        ASSERT_NEAR(s->polys[i].area, va.z, 1e-12);
        ASSERT_EQ(s->polys[i].src_line, 7);
        for (int k = 0; k < m; k++) {
            int found = 0;
            for (int j = 0; j < n; j++)
                found |= p[k].x == q[j][0] && p[k].y == q[j][1];
            ASSERT(found);
        }
        total += va.z;
    }
    ASSERT_NEAR(total, area, 1e-12 * area);
    /* Brute-force coverage on a grid offset by irrational steps so that
     * no sample lands on an edge. */
    for (int a = 0; a < 97; a++)
        for (int b = 0; b < 97; b++) {
            double x = lo + (hi - lo) * (a + 0.5 + 0.1 * M_SQRT2) / 97;
            double y = lo + (hi - lo) * (b + 0.5 - 0.1 * M_PI / 4) / 97;
            int cover = 0;
            for (int i = 0; i < s->npolys; i++)
                cover += t_inside_xy(t_pts(s, i), s->polys[i].n, x, y);
            ASSERT_EQ(cover, t_inside_poly(q, n, x, y));
        }
    scene_free(s);
}

/* ---- faces kept, dropped and split --------------------------------------- */

TEST(scene_convex_quad_kept)
{
    scene_t *s = scene_new();
    vec3_t q[4] = {{0, 0, 1}, {2, 0, 1}, {2, 3, 1}, {0, 3, 1}};
    ASSERT_EQ(scene_add_face(s, q, 4, 0, 3), 1);
    ASSERT_EQ(s->npolys, 1);
    ASSERT_EQ(s->polys[0].n, 4);
    ASSERT(!memcmp(t_pts(s, 0), q, sizeof q)); /* same points, same order */
    ASSERT_NEAR(s->polys[0].area, 6, 1e-12);
    ASSERT_NEAR(s->polys[0].plane.n.z, 1, 1e-12);
    ASSERT_NEAR(s->polys[0].plane.d, 1, 1e-12);
    ASSERT_EQ(s->stats.input_faces, 1);
    ASSERT_EQ(s->stats.split_faces, 0);
    /* Collinear points on an edge are fine: still one convex polygon. */
    vec3_t c[5] = {{0, 0, 0}, {1, 0, 0}, {2, 0, 0}, {2, 2, 0}, {0, 2, 0}};
    ASSERT_EQ(scene_add_face(s, c, 5, 0, 4), 1);
    ASSERT_EQ(s->polys[1].n, 5);
    ASSERT_NEAR(s->polys[1].area, 4, 1e-12);
    scene_free(s);
}

TEST(scene_degenerate_faces_dropped)
{
    scene_t *s = scene_new();
    vec3_t a = {0, 0, 0}, b = {1, 0, 0}, c = {0, 1, 0};
    vec3_t nan3 = {NAN, 0, 0}, inf3 = {0, INFINITY, 0}, big = {0, 0, 1e31};
    struct {
        vec3_t p[6];
        int n;
    } f[] = {
        {{a, b, nan3}, 3},          /* NaN */
        {{a, inf3, c}, 3},          /* Inf */
        {{a, b, big}, 3},           /* beyond SCENE_MAX_COORD */
        {{a}, 1},                   /* one point */
        {{a, b}, 2},                /* two points */
        {{a, a, b, b}, 4},          /* two distinct points, repeated */
        {{a, b, a}, 3},             /* the wrap-around pair a ... a */
        {{a, b, a, b}, 4},          /* non-consecutive repeats: no area */
        {{a, b, v3(2, 0, 0)}, 3},   /* collinear */
        {{a, v3(1, 1, 1), v3(2, 2, 2), v3(3, 3, 3)}, 4}, /* collinear in 3D */
        {{a, v3(1e-13, 1e-13, 0), v3(2e-13, 0, 0)}, 3},  /* a speck, but a triangle */
    };
    int nf = (int)RB_COUNTOF(f);
    for (int i = 0; i < nf; i++)
        if (i < nf - 1)
            ASSERT_EQ(scene_add_face(s, f[i].p, f[i].n, 0, 10 + i), 0);
        else
            ASSERT_EQ(scene_add_face(s, f[i].p, f[i].n, 0, 10 + i), 1);
    /* The speck is a fine triangle at its own scale: faces are judged
     * relative to their own size. */
    ASSERT_EQ(s->npolys, 1);
    ASSERT_EQ(s->stats.dropped, nf - 1);
    ASSERT_EQ(s->stats.input_faces, nf);
    /* Every drop left a file:line warning. */
    ASSERT_EQ(s->warnings_total, nf - 1);
    ASSERT(strstr(s->warnings[0], ":10:"));
    /* Over the vertex limit: an error, not a drop. */
    vec3_t *many = calloc(SCENE_MAX_POLY_VERTS + 1, sizeof *many);
    ASSERT_EQ(scene_add_face(s, many, SCENE_MAX_POLY_VERTS + 1, 0, 1), RB_ELIMIT);
    free(many);
    scene_free(s);
}

TEST(scene_repeated_vertices_cleaned)
{
    scene_t *s = scene_new();
    vec3_t a = {0, 0, 0}, b = {1, 0, 0}, c = {0, 1, 0};
    vec3_t p[7] = {a, a, b, b, b, c, a};
    ASSERT_EQ(scene_add_face(s, p, 7, 0, 1), 1);
    ASSERT_EQ(s->polys[0].n, 3);
    ASSERT_NEAR(s->polys[0].area, 0.5, 1e-15);
    ASSERT_EQ(s->stats.dropped, 0);
    scene_free(s);
}

TEST(scene_self_touching_face_split)
{
    /* Two triangles joined at a repeated vertex (1,1): each lobe has area
     * 1 (legs of length sqrt 2 at right angles). */
    double q[6][2] = {{0, 0}, {1, 1}, {2, 0}, {2, 2}, {1, 1}, {0, 2}};
    scene_t *s = scene_new();
    ASSERT_EQ(t_add_xy(s, (const double(*)[2])q, 6, 1), 2);
    ASSERT_NEAR(scene_area(s), 2, 1e-12);
    scene_free(s);
    /* A crossing bow-tie has no inside: dropped, and no crash. */
    double bt[4][2] = {{0, 0}, {3, 2}, {3, 0}, {0, 1}};
    s = scene_new();
    ASSERT_EQ(t_add_xy(s, (const double(*)[2])bt, 4, 1), 0);
    ASSERT_EQ(s->stats.dropped, 1);
    scene_free(s);
}

TEST(scene_nonplanar_quad_split)
{
    vec3_t q[4] = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0.2}, {0, 1, 0}};
    scene_t *s = scene_new();
    ASSERT_EQ(scene_add_face(s, q, 4, 0, 5), 2);
    ASSERT_EQ(s->stats.split_faces, 1);
    /* The vector area of a closed quad is half the cross product of its
     * diagonals, whichever diagonal a triangulation uses; the triangles'
     * vector areas must add up to it (same projected geometry). */
    vec3_t want = v3_scale(v3_cross(v3_sub(q[2], q[0]), v3_sub(q[3], q[1])), 0.5);
    vec3_t got = {0, 0, 0};
    int used[4] = {0, 0, 0, 0};
    for (int i = 0; i < 2; i++) {
        ASSERT_EQ(s->polys[i].n, 3);
        const vec3_t *p = t_pts(s, i);
        vec3_t va = t_vec_area(p, 3);
        got = v3_add(got, va);
        ASSERT(v3_dot(va, want) > 0); /* wound like the input */
        ASSERT_NEAR(s->polys[i].area, v3_len(va), 1e-12);
        ASSERT_NEAR(v3_dot(s->polys[i].plane.n, v3_norm(va)), 1, 1e-12);
        for (int k = 0; k < 3; k++)
            for (int j = 0; j < 4; j++)
                if (!memcmp(&p[k], &q[j], sizeof q[j]))
                    used[j]++;
    }
    ASSERT_NEAR(got.x, want.x, 1e-12);
    ASSERT_NEAR(got.y, want.y, 1e-12);
    ASSERT_NEAR(got.z, want.z, 1e-12);
    /* Two triangles of a quad: two corners once, the diagonal's twice. */
    ASSERT_EQ(used[0] + used[1] + used[2] + used[3], 6);
    ASSERT(used[0] == used[2] ? used[1] == used[3] : 1);
    scene_free(s);

    /* The tolerance is relative: a 1 km quad 1 mm off plane (1e-6) is
     * planar; the same quad 10 cm off (1e-4) is not. */
    s = scene_new();
    vec3_t k1[4] = {{0, 0, 0}, {1000, 0, 0}, {1000, 1000, 0.001}, {0, 1000, 0}};
    vec3_t k2[4] = {{0, 0, 0}, {1000, 0, 0}, {1000, 1000, 0.1}, {0, 1000, 0}};
    ASSERT_EQ(scene_add_face(s, k1, 4, 0, 1), 1);
    ASSERT_EQ(scene_add_face(s, k2, 4, 0, 2), 2);
    scene_free(s);
}

TEST(scene_nonconvex_l_shape)
{
    /* 2x2 square minus the 1x1 top-right corner: area 4 - 1 = 3; one
     * reflex corner, so two convex pieces are optimal and expected. */
    double l[6][2] = {{0, 0}, {2, 0}, {2, 1}, {1, 1}, {1, 2}, {0, 2}};
    t_check_split((const double(*)[2])l, 6, 3.0, 2, 2);
    /* The same L from every starting vertex. */
    for (int r = 1; r < 6; r++) {
        double rot[6][2];
        for (int i = 0; i < 6; i++) {
            rot[i][0] = l[(i + r) % 6][0];
            rot[i][1] = l[(i + r) % 6][1];
        }
        t_check_split((const double(*)[2])rot, 6, 3.0, 2, 2);
    }
}

TEST(scene_nonconvex_l_tilted)
{
    /* The L on a tilted plane far from the origin: the split works in the
     * face's own plane. Rotation about x by 30 degrees, then an offset. */
    double l[6][2] = {{0, 0}, {2, 0}, {2, 1}, {1, 1}, {1, 2}, {0, 2}};
    double c = cos(M_PI / 6), sn = sin(M_PI / 6);
    vec3_t p[6], off = {1000, -500, 250};
    for (int i = 0; i < 6; i++)
        p[i] = v3_add(off, v3(l[i][0], l[i][1] * c, l[i][1] * sn));
    vec3_t n = {0, -sn, c}; /* the rotated +z */
    scene_t *s = scene_new();
    ASSERT_EQ(scene_add_face(s, p, 6, 0, 1), 2);
    double total = 0;
    for (int i = 0; i < s->npolys; i++) {
        ASSERT(t_planar_convex(t_pts(s, i), s->polys[i].n, n, 1e-9));
        vec3_t va = t_vec_area(t_pts(s, i), s->polys[i].n);
        ASSERT(v3_dot(va, n) > 0);
        total += v3_len(va);
    }
    ASSERT_NEAR(total, 3.0, 1e-9);
    scene_free(s);
}

TEST(scene_nonconvex_u_and_star)
{
    /* U: 3x3 square minus the 1x2 slot from the top: 9 - 2 = 7. Two reflex
     * corners: at least 3 convex pieces, at most 2r + 1 = 5. */
    double u[8][2] = {{0, 0}, {3, 0}, {3, 3}, {2, 3}, {2, 1}, {1, 1}, {1, 3}, {0, 3}};
    t_check_split((const double(*)[2])u, 8, 7.0, 3, 5);
    /* Five-pointed star, tips at radius 2, notches at radius 1, 36 degrees
     * apart: ten triangles from the centre of area (1/2) 2 * 1 * sin 36. */
    double st[10][2];
    for (int i = 0; i < 10; i++) {
        double r = i % 2 ? 1 : 2, a = M_PI / 2 + i * M_PI / 5;
        st[i][0] = r * cos(a);
        st[i][1] = r * sin(a);
    }
    t_check_split((const double(*)[2])st, 10, 10 * sin(M_PI / 5), 2, 11);
    /* A comb with 20 teeth 1 wide and 9 deep on a 1-high bar 40 long:
     * area 40 * 1 + 20 * 9 = 220. */
    double cb[82][2];
    int n = 0;
    cb[n][0] = 0, cb[n++][1] = 0;
    cb[n][0] = 40, cb[n++][1] = 0;
    for (int i = 19; i >= 0; i--) {
        double x0 = 2 * i, x1 = 2 * i + 1;
        cb[n][0] = x1 + 1, cb[n++][1] = 10;
        cb[n][0] = x1, cb[n++][1] = 10;
        cb[n][0] = x1, cb[n++][1] = 1;
        cb[n][0] = x0, cb[n++][1] = 1;
    }
    /* The last point (0, 1) closes onto (0, 0). 39 reflex corners. */
    ASSERT_EQ(n, 82);
    t_check_split((const double(*)[2])cb, n, 220.0, 20, 2 * 39 + 1);
}

/* ---- duplicates and coincident faces ------------------------------------ */

static scene_t *t_scene_of(const vec3_t (*faces)[4], const int *nv, int nf)
{
    scene_t *s = scene_new();
    scene_set_name(s, "dup.obj");
    for (int i = 0; i < nf; i++)
        ASSERT(scene_add_face(s, faces[i], nv[i], 0, 100 + i) > 0);
    rb_err_t err;
    ASSERT_EQ(scene_finish(s, &err), 0);
    return s;
}

TEST(scene_duplicates_dropped)
{
    vec3_t a = {0, 0, 0}, b = {1, 0, 0}, c = {1, 1, 0}, d = {0, 1, 0};
    vec3_t f[5][4] = {
        {a, b, c, d},                   /* line 100: the original */
        {v3(5, 0, 0), v3(6, 0, 0), v3(6, 1, 0), v3(5, 1, 0)}, /* elsewhere */
        {c, d, a, b},                   /* line 102: same, other start */
        {d, c, b, a},                   /* line 103: reversed */
        {v3(1e-9, 0, 0), b, c, d},      /* line 104: within epsilon */
    };
    int nv[5] = {4, 4, 4, 4, 4};
    scene_t *s = t_scene_of((const vec3_t(*)[4])f, nv, 5);
    ASSERT_EQ(s->stats.duplicates, 3);
    ASSERT_EQ(s->stats.coincident, 0);
    ASSERT_EQ(s->npolys, 2);
    ASSERT_EQ(s->polys[0].src_line, 100);
    ASSERT_EQ(s->polys[1].src_line, 101);
    ASSERT(fx_has_warning(s, "dup.obj:102: face duplicates line 100"));
    ASSERT(fx_has_warning(s, "dup.obj:103: face duplicates line 100"));
    ASSERT(fx_has_warning(s, "dup.obj:104: face duplicates line 100"));
    /* Compaction kept the survivors' points. */
    ASSERT_EQ(s->nverts, 8);
    ASSERT(!memcmp(t_pts(s, 1), f[1], sizeof f[1]));
    ASSERT_NEAR(scene_area(s), 2, 1e-12);
    scene_free(s);
}

TEST(scene_coincident_reported)
{
    vec3_t f[4][4] = {
        {{0, 0, 0}, {2, 0, 0}, {2, 2, 0}, {0, 2, 0}},  /* 100 */
        {{1, 0, 0}, {3, 0, 0}, {3, 2, 0}, {1, 2, 0}},  /* 101: half over 100 */
        {{5, 0, 0}, {7, 0, 0}, {7, 2, 0}, {5, 2, 0}},  /* 102: same plane, apart */
        {{7, 0, 0}, {9, 0, 0}, {9, 2, 0}, {7, 2, 0}},  /* 103: touches 102 */
    };
    int nv[4] = {4, 4, 4, 4};
    scene_t *s = t_scene_of((const vec3_t(*)[4])f, nv, 4);
    ASSERT_EQ(s->stats.coincident, 1);
    ASSERT_EQ(s->stats.duplicates, 0);
    ASSERT_EQ(s->npolys, 4); /* kept */
    ASSERT(fx_has_warning(s, "dup.obj:101: face overlaps coplanar face at line 100"));
    ASSERT(!fx_has_warning(s, "line 102"));
    scene_free(s);

    /* Reversed and overlapping (a back-to-back pair) is coincident too;
     * parallel but offset planes are not. */
    vec3_t g[3][4] = {
        {{0, 0, 0}, {2, 0, 0}, {2, 2, 0}, {0, 2, 0}},
        {{1, 1, 0}, {1, 3, 0}, {3, 3, 0}, {3, 1, 0}},
        {{0, 0, 0.01}, {2, 0, 0.01}, {2, 2, 0.01}, {0, 2, 0.01}},
    };
    int nv3[3] = {4, 4, 4};
    s = t_scene_of((const vec3_t(*)[4])g, nv3, 3);
    ASSERT_EQ(s->stats.coincident, 1);
    ASSERT(fx_has_warning(s, "dup.obj:101: face overlaps coplanar face at line 100"));
    scene_free(s);
}

TEST(scene_duplicate_split_face)
{
    /* An L and the same L from another start: pieces split identically, so
     * the copy is one duplicate (counted once), not coincident pieces. */
    vec3_t l[6] = {{0, 0, 0}, {2, 0, 0}, {2, 1, 0}, {1, 1, 0}, {1, 2, 0}, {0, 2, 0}};
    vec3_t r[6];
    for (int i = 0; i < 6; i++)
        r[i] = l[(i + 3) % 6];
    scene_t *s = scene_new();
    ASSERT_EQ(scene_add_face(s, l, 6, 0, 1), 2);
    ASSERT_EQ(scene_add_face(s, r, 6, 0, 2), 2);
    rb_err_t err;
    ASSERT_EQ(scene_finish(s, &err), 0);
    ASSERT_EQ(s->stats.duplicates, 1);
    ASSERT_EQ(s->stats.coincident, 0);
    ASSERT_EQ(s->npolys, 2);
    ASSERT_NEAR(scene_area(s), 3, 1e-12);
    scene_free(s);
}

TEST(scene_duplicates_many)
{
    /* A 300 x 300 grid of unit tiles on one plane (90,000 coplanar faces
     * that only share edges), plus every 100th tile again reversed: the
     * grouping and sweep must find exactly those 900, quickly, and report
     * no coincidence between neighbours. */
    int g = 300;
    scene_t *s = scene_new();
    for (int pass = 0; pass < 2; pass++)
        for (int i = 0; i < g; i++)
            for (int j = 0; j < g; j++) {
                if (pass == 1 && (i * g + j) % 100)
                    continue;
                vec3_t q[4] = {{i, j, 3}, {i + 1, j, 3}, {i + 1, j + 1, 3}, {i, j + 1, 3}};
                if (pass == 1) {
                    vec3_t t = q[1];
                    q[1] = q[3];
                    q[3] = t;
                }
                ASSERT_EQ(scene_add_face(s, q, 4, 0, 1), 1);
            }
    double t0 = rb_now();
    rb_err_t err;
    ASSERT_EQ(scene_finish(s, &err), 0);
    double dt = rb_now() - t0;
    ASSERT_EQ(s->stats.duplicates, g * g / 100);
    ASSERT_EQ(s->stats.coincident, 0);
    ASSERT_EQ(s->npolys, g * g);
    ASSERT_NEAR(scene_area(s), g * g, 1e-6);
    ASSERT(dt < 10); /* ~0.1 s when it is not quadratic */
    scene_free(s);
}

/* A pile: 400,000 copies of one face (the 10 MB OBJ of a hostile submit,
 * which a sweep over every pair of overlapping bounds took ~25 minutes
 * on), and beside it a stack of 3,000 distinct faces that all overlap
 * (every pair a coincidence). The copies go in one pass, exactly one kept;
 * the stack's coincident check stops at its budget with one warning,
 * keeping every face (the check only advises). The runner's timeout is
 * what a quadratic sweep would hit. */
TEST(scene_duplicates_pile_not_quadratic)
{
    scene_t *s = scene_new();
    vec3_t q[4] = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
    int copies = 400000;
    for (int k = 0; k < copies; k++)
        ASSERT_EQ(scene_add_face(s, q, 4, 0, k + 1), 1);
    int stack = 3000;
    for (int k = 0; k < stack; k++) {
        double d = 1e-3 * k; /* each a little wider: distinct, all overlapping */
        vec3_t r[4] = {{5 - d, 0, 0}, {6 + d, 0, 0}, {6 + d, 1, 0}, {5 - d, 1, 0}};
        ASSERT_EQ(scene_add_face(s, r, 4, 0, copies + k + 1), 1);
    }
    rb_err_t err;
    ASSERT_EQ(scene_finish(s, &err), 0);
    ASSERT_EQ(s->stats.duplicates, copies - 1);
    ASSERT_EQ(s->npolys, 1 + stack);
    /* stack^2 / 2 = 4.5M pairs are over the budget (2^22 = 4.19M): the
     * check stopped short of them all, and said so once */
    long pairs = (long)stack * (stack - 1) / 2;
    ASSERT(s->stats.coincident > 0 && s->stats.coincident < pairs);
    int said = 0;
    for (int k = 0; k < s->nwarnings; k++)
        said += strstr(s->warnings[k], "coincident faces not checked further") != NULL;
    ASSERT_EQ(said, 1);
    scene_free(s);
}
