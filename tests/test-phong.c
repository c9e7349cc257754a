/*
 * test-phong.c - phong shading's normals (phong.h) against closed forms:
 * a strip of equal faces bent around an axis (a cylinder's side cut into
 * facets): at a shared edge the normal is the normalised mean of the two
 * faces' normals, across a face it turns as the normalised linear blend of
 * its edges' normals; an edge sharper than the angle stays sharp; a face
 * split into pieces (a T junction on its neighbour's edge) gives the same
 * normals as the whole; polygons outside any group keep their plane's
 * normal bit for bit.
 */
#include "fixtures.h"
#include "phong.h"
#include "scene.h"
#include "test.h"

#include <math.h>

#define PH_FACETS 8    /* facets of the strip */
#define PH_STEP 20.0   /* degrees between facet normals */
#define PH_R 100.0     /* the strip's radius */
#define PH_H 50.0      /* its height (along y) */

/* Edge k of the strip: the vertical line at angle k x PH_STEP around the y
 * axis, radius PH_R. Facet k joins edges k and k + 1, facing outwards. */
static vec3_t ph_edge(int k, double y)
{
    double a = k * PH_STEP * M_PI / 180;
    return v3(PH_R * sin(a), y, PH_R * cos(a));
}

static vec3_t ph_facet_normal(int k)
{
    double a = (k + 0.5) * PH_STEP * M_PI / 180;
    return v3(sin(a), 0, cos(a));
}

static scene_t *ph_strip(void)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    for (int k = 0; k < PH_FACETS; k++)
        fx_quad(s, ph_edge(k, 0), ph_edge(k + 1, 0), ph_edge(k + 1, PH_H), ph_edge(k, PH_H), m);
    rb_err_t err = {{0}};
    ASSERT(scene_finish(s, &err) == 0);
    for (int k = 0; k < PH_FACETS; k++)
        ASSERT(v3_dot(s->polys[k].plane.n, ph_facet_normal(k)) > 1 - 1e-12);
    return s;
}

static phong_t *ph_new(const scene_t *s, double angle)
{
    int group[64];
    double ang[64];
    ASSERT(s->npolys <= 64);
    for (int p = 0; p < s->npolys; p++)
        group[p] = 0, ang[p] = angle;
    rb_err_t err = {{0}};
    phong_t *ph = phong_new(s, group, ang, &err);
    ASSERT(ph);
    return ph;
}

static void ph_near(vec3_t a, vec3_t b, double tol)
{
    ASSERT_NEAR(a.x, b.x, tol);
    ASSERT_NEAR(a.y, b.y, tol);
    ASSERT_NEAR(a.z, b.z, tol);
}

TEST(phong_strip_edges_average_and_faces_blend_linearly)
{
    scene_t *s = ph_strip();
    phong_t *ph = ph_new(s, 0); /* the default 89 degrees: 20-degree edges smooth */
    for (int k = 0; k < PH_FACETS; k++) {
        ASSERT(phong_smoothed(ph, k));
        /* the normal at edge k (shared with facet k - 1) and edge k + 1 */
        vec3_t na = k > 0 ? v3_norm(v3_add(ph_facet_normal(k - 1), ph_facet_normal(k))) : ph_facet_normal(k);
        vec3_t nb = k < PH_FACETS - 1 ? v3_norm(v3_add(ph_facet_normal(k), ph_facet_normal(k + 1)))
                                      : ph_facet_normal(k);
        for (int j = 0; j <= 4; j++) {
            double y = PH_H * j / 4;
            ph_near(phong_normal(ph, k, ph_edge(k, y)), na, 1e-12);
            ph_near(phong_normal(ph, k, ph_edge(k + 1, y)), nb, 1e-12);
            /* across the face: the linear blend of the two edges' normals */
            for (int i = 1; i < 8; i++) {
                double f = i / 8.0;
                vec3_t p = v3_add(v3_scale(ph_edge(k, y), 1 - f), v3_scale(ph_edge(k + 1, y), f));
                if (j == 0 || j == 4)
                    p.y = y; /* on the strip's border edge */
                vec3_t want = v3_norm(v3_add(v3_scale(na, 1 - f), v3_scale(nb, f)));
                ph_near(phong_normal(ph, k, p), want, 1e-9);
            }
        }
        /* at the face's centre, between its two edges: its own normal (the
         * mean of symmetric neighbours) for the inner facets */
        if (k > 0 && k < PH_FACETS - 1) {
            vec3_t c = v3_scale(v3_add(ph_edge(k, PH_H / 2), ph_edge(k + 1, PH_H / 2)), 0.5);
            ph_near(phong_normal(ph, k, c), ph_facet_normal(k), 1e-9);
        }
    }
    /* continuous across an edge: both facets give the same normal there */
    ph_near(phong_normal(ph, 2, ph_edge(3, 10)), phong_normal(ph, 3, ph_edge(3, 10)), 1e-12);
    phong_free(ph);
    scene_free(s);
}

TEST(phong_sharp_edges_stay_sharp)
{
    scene_t *s = ph_strip();
    /* 19 degrees: the 20-degree edges are above it, nothing smooths */
    phong_t *ph = ph_new(s, 19);
    for (int k = 0; k < PH_FACETS; k++) {
        ASSERT(!phong_smoothed(ph, k));
        vec3_t n = phong_normal(ph, k, v3_scale(v3_add(ph_edge(k, 5), ph_edge(k + 1, 5)), 0.5));
        ASSERT(n.x == s->polys[k].plane.n.x && n.y == s->polys[k].plane.n.y && n.z == s->polys[k].plane.n.z);
    }
    phong_free(ph);
    /* 21 degrees: they smooth */
    ph = ph_new(s, 21);
    for (int k = 0; k < PH_FACETS; k++)
        ASSERT(phong_smoothed(ph, k));
    phong_free(ph);
    /* a box: 90-degree edges are sharp at 89, smooth at 91 */
    scene_t *b = scene_new();
    ASSERT(scene_add_box(b, v3(0, 0, 0), v3(10, 20, 30), scene_default_material(b), 1, 0) == 6);
    rb_err_t err = {{0}};
    ASSERT(scene_finish(b, &err) == 0);
    ph = ph_new(b, 89);
    for (int p = 0; p < b->npolys; p++)
        ASSERT(!phong_smoothed(ph, p));
    phong_free(ph);
    ph = ph_new(b, 91);
    for (int p = 0; p < b->npolys; p++) {
        ASSERT(phong_smoothed(ph, p));
        for (int k = 0; k < 4; k++) { /* each corner: the mean of its three faces */
            vec3_t x = b->verts[b->polys[p].first + k];
            vec3_t want = v3_norm(v3(x.x == 0 ? 1 : -1, x.y == 0 ? 1 : -1, x.z == 0 ? 1 : -1));
            ph_near(phong_vertex_normal(ph, p, k), want, 1e-12);
        }
    }
    phong_free(ph);
    scene_free(b);
    scene_free(s);
}

TEST(phong_split_face_and_t_junction_match_the_whole)
{
    /* Two facets at 40 degrees; in the second scene the first facet is cut
     * in two along y (its halves put a vertex in the middle of the shared
     * edge: a T junction on the other facet). */
    scene_t *w = scene_new(), *t = scene_new();
    int mw = scene_default_material(w), mt = scene_default_material(t);
    vec3_t a0 = v3(-50, 0, 0), a1 = v3(0, 0, 0), a2 = v3(50 * cos(0.7), 0, -50 * sin(0.7));
    vec3_t up = v3(0, 40, 0), mid = v3(0, 20, 0);
    fx_quad(w, a0, a1, v3_add(a1, up), v3_add(a0, up), mw);
    fx_quad(w, a1, a2, v3_add(a2, up), v3_add(a1, up), mw);
    fx_quad(t, a0, a1, v3_add(a1, mid), v3_add(a0, mid), mt);
    fx_quad(t, v3_add(a0, mid), v3_add(a1, mid), v3_add(a1, up), v3_add(a0, up), mt);
    fx_quad(t, a1, a2, v3_add(a2, up), v3_add(a1, up), mt);
    rb_err_t err = {{0}};
    ASSERT(scene_finish(w, &err) == 0 && scene_finish(t, &err) == 0);
    phong_t *pw = ph_new(w, 0), *pt = ph_new(t, 0);
    vec3_t avg = v3_norm(v3_add(w->polys[0].plane.n, w->polys[1].plane.n));
    for (int j = 0; j <= 8; j++) {
        vec3_t e = v3(0, 40.0 * j / 8, 0);
        ph_near(phong_normal(pw, 0, e), avg, 1e-12);
        ph_near(phong_normal(pw, 1, e), avg, 1e-12);
        ph_near(phong_normal(pt, j <= 4 ? 0 : 1, e), avg, 1e-12);
        ph_near(phong_normal(pt, 2, e), avg, 1e-12);
        vec3_t in = v3(-20, 40.0 * j / 8, 0);
        ph_near(phong_normal(pt, j <= 4 ? 0 : 1, in), phong_normal(pw, 0, in), 1e-9);
    }
    phong_free(pw);
    phong_free(pt);
    scene_free(w);
    scene_free(t);
}

TEST(phong_ungrouped_polygons_keep_their_normal)
{
    scene_t *s = ph_strip();
    int group[PH_FACETS];
    double ang[PH_FACETS];
    for (int p = 0; p < PH_FACETS; p++)
        group[p] = p < 4 ? 0 : p < 6 ? 1 : -1, ang[p] = 0;
    rb_err_t err = {{0}};
    phong_t *ph = phong_new(s, group, ang, &err);
    ASSERT(ph);
    /* groups do not smooth with each other: facet 3's edge with 4 is sharp */
    ph_near(phong_normal(ph, 3, ph_edge(4, 10)), s->polys[3].plane.n, 1e-15);
    ph_near(phong_normal(ph, 4, ph_edge(4, 10)), s->polys[4].plane.n, 1e-15);
    ASSERT(phong_smoothed(ph, 3) && phong_smoothed(ph, 4));
    for (int p = 6; p < PH_FACETS; p++) {
        ASSERT(!phong_smoothed(ph, p));
        vec3_t n = phong_normal(ph, p, ph_edge(p, 10));
        ASSERT(n.x == s->polys[p].plane.n.x && n.y == s->polys[p].plane.n.y && n.z == s->polys[p].plane.n.z);
    }
    ASSERT(!phong_new(s, NULL, ang, &err) && err.code == RB_EINVAL);
    phong_free(ph);
    phong_free(NULL);
    scene_free(s);
}
