/*
 * test-vnormal.c - OBJ vertex normals (vn): loaded per polygon vertex
 * (scene_t.vnormals) through every index form, bound-checked with
 * file:line, kept through a non-convex or non-planar face's split and the
 * duplicate pass, turned to the front; interpolated inside a polygon
 * (scene_shading_normal) and used for direct light's cosine by the luxel
 * phase and the bake. Truths: a triangle's mean value interpolation is
 * the barycentric one; a strip of faces around an axis with radial vertex
 * normals has, at each luxel, the normal the linear blend of its facet's
 * two edges' normals gives (linear precision), so the luxel's direct
 * light is I cos / (pi d^2) with that normal; without vn, with the
 * facet's.
 */
#include "fixtures.h"
#include "test.h"

#include "bake.h"
#include "image.h"
#include "luxel.h"
#include "obj.h"
#include "scene.h"

#include <math.h>
#include <string.h>
#include <sys/stat.h>

static void vn_near(vec3_t a, vec3_t b, double tol)
{
    if (!(fabs(a.x - b.x) <= tol && fabs(a.y - b.y) <= tol && fabs(a.z - b.z) <= tol))
        fprintf(stderr, "(%.17g %.17g %.17g) vs (%.17g %.17g %.17g)\n", a.x, a.y, a.z, b.x, b.y, b.z);
    ASSERT_NEAR(a.x, b.x, tol);
    ASSERT_NEAR(a.y, b.y, tol);
    ASSERT_NEAR(a.z, b.z, tol);
}

static int vn_same(vec3_t a, vec3_t b)
{
    return a.x == b.x && a.y == b.y && a.z == b.z;
}

static vec3_t vn_vertex(const scene_t *s, int poly, int k)
{
    return s->vnormals[s->polys[poly].first + k];
}

/* ---- loading ---------------------------------------------------------------- */

#define VN_TRI "v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 2\nvn 0.6 0 0.8\nvn 0 -3 4\n"

TEST(vnormal_obj_every_index_form_gives_the_normals)
{
    const vec3_t want[3] = {v3(0, 0, 1), v3(0.6, 0, 0.8), v3(0, -0.6, 0.8)};
    const char *forms[] = {
        VN_TRI "f 1//1 2//2 3//3\n",
        VN_TRI "vt 0 0\nf 1/1/1 2/1/2 3/1/3\n",
        VN_TRI "f -3//-3 -2//-2 -1//-1\n",
        VN_TRI "vt 0 0\nf 1/1/-3 2//2 3/-1/3\n",
    };
    for (size_t i = 0; i < RB_COUNTOF(forms); i++) {
        scene_t *s = fx_load_obj_text(forms[i], 0, NULL);
        ASSERT_EQ(s->npolys, 1);
        ASSERT(s->vnormals);
        for (int k = 0; k < 3; k++)
            vn_near(vn_vertex(s, 0, k), want[k], 1e-15);
        ASSERT_EQ(s->nwarnings, 0);
        scene_free(s);
    }
    /* A vertex without a normal ("v", "v/vt") gets its face's; a face
     * with none among faces with some gets its plane's everywhere. */
    scene_t *s = fx_load_obj_text(VN_TRI "v 5 0 0\nv 6 0 0\nv 5 0 1\nf 1//2 2 3//3\nf 4 6 5\n", 0, NULL);
    ASSERT_EQ(s->npolys, 2);
    vn_near(vn_vertex(s, 0, 0), want[1], 1e-15);
    ASSERT(vn_same(vn_vertex(s, 0, 1), s->polys[0].plane.n));
    vn_near(vn_vertex(s, 0, 2), want[2], 1e-15);
    for (int k = 0; k < 3; k++)
        ASSERT(vn_same(vn_vertex(s, 1, k), s->polys[1].plane.n));
    scene_free(s);
    /* A face before the first one with normals gets its plane's too. */
    s = fx_load_obj_text(VN_TRI "v 5 0 0\nv 6 0 0\nv 5 0 1\nf 4 6 5\nf 1//1 2//2 3//3\n", 0, NULL);
    ASSERT(s->vnormals);
    for (int k = 0; k < 3; k++) {
        ASSERT(vn_same(vn_vertex(s, 0, k), s->polys[0].plane.n));
        vn_near(vn_vertex(s, 1, k), want[k], 1e-15);
    }
    scene_free(s);
    /* No face names a normal (vn lines or not): no normals at all. */
    s = fx_load_obj_text(VN_TRI "f 1 2 3\n", 0, NULL);
    ASSERT(s->vnormals == NULL);
    scene_free(s);
    s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 0, NULL);
    ASSERT(s->vnormals == NULL);
    scene_free(s);
}

TEST(vnormal_obj_bad_normals_name_the_line)
{
    static const struct {
        const char *text, *want;
    } cases[] = {
        {VN_TRI "f 1//1 2//4 3//3\n", "t.obj:7: normal index in '2//4' out of range (3 vertex normals so far)"},
        {VN_TRI "f 1//1 2//-4 3//3\n", "t.obj:7: normal index in '2//-4' out of range (3 vertex normals so far)"},
        {VN_TRI "f 1//0 2//1 3//1\n", "t.obj:7: normal index 0 in '1//0' is invalid"},
        {"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1//1 2//1 3//1\nvn 0 0 1\n",
         "t.obj:4: normal index in '1//1' out of range (0 vertex normals so far)"},
        {"v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 nan 1\nf 1//1 2//1 3//1\n", "t.obj:4: vn: 'nan' is not a finite number"},
        {"\nvn inf 0 1\n", "t.obj:2: vn: 'inf' is not a finite number"},
        {"vn 0 0 1e999\n", "t.obj:1: vn: '1e999' is not a finite number"},
        {"vn 0 1\n", "t.obj:1: vn needs 3 numbers"},
        {"vn 0 1 0 1\n", "t.obj:1: vn needs 3 numbers"},
        {"vn 0 1 x\n", "t.obj:1: vn: 'x' is not a number"},
    };
    for (size_t i = 0; i < RB_COUNTOF(cases); i++) {
        rb_err_t err;
        scene_t *s = fx_load_obj_text(cases[i].text, RB_EPARSE, &err);
        if (!strstr(err.msg, cases[i].want))
            fprintf(stderr, "case %zu: '%s', want '%s'\n", i, err.msg, cases[i].want);
        ASSERT(strstr(err.msg, cases[i].want));
        scene_free(s);
    }
    /* A zero-length normal: a warning naming its line, and the face's
     * normal where it is used; tiny and huge ones normalise. */
    scene_t *s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 0\nvn 1e-310 0 1e-310\nvn 1e300 1e300 1e300\n"
                         "f 1//1 2//2 3//3\n",
                         0, NULL);
    ASSERT(fx_has_warning(s, "t.obj:4: zero-length vertex normal"));
    ASSERT(s->vnormals);
    ASSERT(vn_same(vn_vertex(s, 0, 0), s->polys[0].plane.n));
    vn_near(vn_vertex(s, 0, 1), v3(sqrt(0.5), 0, sqrt(0.5)), 1e-15);
    vn_near(vn_vertex(s, 0, 2), v3_norm(v3(1, 1, 1)), 1e-15);
    scene_free(s);
}

/* Normals behind the face: all of them flipped (a face wound against its
 * normals), or each replaced by the plane's where only some are. */
TEST(vnormal_back_facing_normals_flipped_or_replaced)
{
    scene_t *s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 3 0 0\nv 4 0 0\nv 3 1 0\n"
                         "vn 0 0.6 -0.8\nvn 0.6 0 -0.8\nvn 0 0 -1\nvn 1 0 0\nvn 0 0.6 0.8\n"
                         "f 1//1 2//2 3//3\n"   /* line 12: +z face, every normal behind */
                         "f 4//5 5//4 6//3\n",  /* line 13: one at 90 degrees, one behind */
                         0, NULL);
    ASSERT_EQ(s->npolys, 2);
    ASSERT_NEAR(s->polys[0].plane.n.z, 1, 1e-15);
    vn_near(vn_vertex(s, 0, 0), v3(0, -0.6, 0.8), 1e-15);
    vn_near(vn_vertex(s, 0, 1), v3(-0.6, 0, 0.8), 1e-15);
    vn_near(vn_vertex(s, 0, 2), v3(0, 0, 1), 1e-15);
    ASSERT(fx_has_warning(s, "t.obj:12: vertex normals all face away from the face"));
    vn_near(vn_vertex(s, 1, 0), v3(0, 0.6, 0.8), 1e-15);
    ASSERT(vn_same(vn_vertex(s, 1, 1), s->polys[1].plane.n));
    ASSERT(vn_same(vn_vertex(s, 1, 2), s->polys[1].plane.n));
    ASSERT(fx_has_warning(s, "t.obj:13: 2 vertex normals facing away from the face replaced by its normal"));
    scene_free(s);
}

/* The input point of s's polygon vertex (poly, k): its index among pts. */
static int vn_input_index(const scene_t *s, int poly, int k, const vec3_t *pts, int n)
{
    vec3_t p = s->verts[s->polys[poly].first + k];
    for (int i = 0; i < n; i++)
        if (vn_same(p, pts[i]))
            return i;
    return -1;
}

/* A concave face (an arrow's notch) and a non-planar one, each vertex
 * with its own normal: every piece's vertices are input points, each
 * with that point's normal. A repeated point keeps the first's. */
TEST(vnormal_split_faces_keep_their_normals)
{
    /* The arrow: (0,0) (4,0) (4,4) (2,1) (0,4), reflex at (2,1). */
    const vec3_t pts[5] = {v3(0, 0, 0), v3(4, 0, 0), v3(4, 4, 0), v3(2, 1, 0), v3(0, 4, 0)};
    const vec3_t nrm[5] = {v3(0, 0, 1), v3(0.3, 0, 1), v3(0.3, 0.3, 1), v3(0, -0.2, 1), v3(-0.3, 0.3, 1)};
    char buf[2048];
    int len = 0;
    for (int i = 0; i < 5; i++)
        len += snprintf(buf + len, sizeof buf - (size_t)len, "v %.17g %.17g %.17g\n", pts[i].x, pts[i].y, pts[i].z);
    for (int i = 0; i < 5; i++)
        len += snprintf(buf + len, sizeof buf - (size_t)len, "vn %.17g %.17g %.17g\n", nrm[i].x, nrm[i].y, nrm[i].z);
    snprintf(buf + len, sizeof buf - (size_t)len, "f 1//1 2//2 3//3 4//4 5//5\n");
    scene_t *s = fx_load_obj_text(buf, 0, NULL);
    ASSERT(s->npolys >= 2);
    ASSERT_EQ(s->stats.split_faces, 1);
    ASSERT(s->vnormals);
    int seen[5] = {0};
    for (int p = 0; p < s->npolys; p++)
        for (int k = 0; k < s->polys[p].n; k++) {
            int i = vn_input_index(s, p, k, pts, 5);
            ASSERT(i >= 0);
            seen[i] = 1;
            vn_near(vn_vertex(s, p, k), v3_norm(nrm[i]), 1e-15);
        }
    for (int i = 0; i < 5; i++)
        ASSERT(seen[i]);
    fprintf(stderr, "concave pentagon with vn: %d pieces, every vertex its input normal\n", s->npolys);
    scene_free(s);

    /* Non-planar: a square with one corner lifted, triangulated. */
    const vec3_t q[4] = {v3(0, 0, 0), v3(2, 0, 0), v3(2, 2, 0.5), v3(0, 2, 0)};
    const vec3_t qn[4] = {v3(0, 0, 1), v3(0.1, 0, 1), v3(0.1, 0.1, 1), v3(0, 0.1, 1)};
    len = 0;
    for (int i = 0; i < 4; i++)
        len += snprintf(buf + len, sizeof buf - (size_t)len, "v %.17g %.17g %.17g\nvn %.17g %.17g %.17g\n", q[i].x,
                        q[i].y, q[i].z, qn[i].x, qn[i].y, qn[i].z);
    snprintf(buf + len, sizeof buf - (size_t)len, "f 1//1 2//2 3//3 4//4\n");
    s = fx_load_obj_text(buf, 0, NULL);
    ASSERT_EQ(s->npolys, 2);
    for (int p = 0; p < 2; p++)
        for (int k = 0; k < 3; k++) {
            int i = vn_input_index(s, p, k, q, 4);
            ASSERT(i >= 0);
            vn_near(vn_vertex(s, p, k), v3_norm(qn[i]), 1e-15);
        }
    scene_free(s);

    /* A repeated point: the first of the run keeps its normal. */
    s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0.6 0 0.8\nvn 0 0.6 0.8\n"
                "f 1//1 2//2 2//3 3//3\n",
                0, NULL);
    ASSERT_EQ(s->npolys, 1);
    ASSERT_EQ(s->polys[0].n, 3);
    vn_near(vn_vertex(s, 0, 1), v3(0.6, 0, 0.8), 1e-15);
    vn_near(vn_vertex(s, 0, 2), v3(0, 0.6, 0.8), 1e-15);
    scene_free(s);
}

/* The duplicate pass compares points only: a face repeating another's
 * points with other normals is dropped, and the normals of the polygons
 * after it move down with their points. */
TEST(vnormal_duplicates_ignore_normals)
{
    scene_t *s = fx_load_obj_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 5 0 0\nv 6 0 0\nv 5 1 0\n"
                         "vn 0 0 1\nvn 0.6 0 0.8\nvn 0 0.6 0.8\n"
                         "f 1//1 2//1 3//1\nf 2//2 3//3 1//2\nf 4//2 5//3 6//2\n",
                         0, NULL);
    rb_err_t err = {{0}};
    ASSERT_EQ(scene_finish(s, &err), 0);
    ASSERT_EQ(s->stats.duplicates, 1);
    ASSERT_EQ(s->npolys, 2);
    for (int k = 0; k < 3; k++)
        vn_near(vn_vertex(s, 0, k), v3(0, 0, 1), 1e-15);
    ASSERT(s->verts[s->polys[1].first].x == 5);
    vn_near(vn_vertex(s, 1, 0), v3(0.6, 0, 0.8), 1e-15);
    vn_near(vn_vertex(s, 1, 1), v3(0, 0.6, 0.8), 1e-15);
    vn_near(vn_vertex(s, 1, 2), v3(0.6, 0, 0.8), 1e-15);
    scene_free(s);
}

/* ---- interpolation ----------------------------------------------------------- */

/* On a triangle mean value coordinates are the barycentric ones: the
 * shading normal is the normalised barycentric blend, the vertex normals
 * at the vertices; a scene without normals gives the plane's, bit for bit. */
TEST(vnormal_triangle_interpolation_is_barycentric)
{
    const vec3_t a = v3(0.5, -1, 2), b = v3(4, 0.5, 2.5), c = v3(1, 3, 1.5);
    char buf[1024];
    snprintf(buf, sizeof buf,
             "v %.17g %.17g %.17g\nv %.17g %.17g %.17g\nv %.17g %.17g %.17g\n"
             "vn 0.2 -0.3 1\nvn 0.5 0.1 1\nvn -0.4 0.4 1\nf 1//1 2//2 3//3\n",
             a.x, a.y, a.z, b.x, b.y, b.z, c.x, c.y, c.z);
    scene_t *s = fx_load_obj_text(buf, 0, NULL);
    rb_err_t err = {{0}};
    ASSERT_EQ(scene_finish(s, &err), 0);
    ASSERT_EQ(s->npolys, 1);
    ASSERT(s->polys[0].plane.n.z > 0);
    const vec3_t *vn = &s->vnormals[s->polys[0].first];
    fx_rng_t r = {7};
    for (int t = 0; t < 200; t++) {
        double u = fx_xorshift_unit(&r), v = fx_xorshift_unit(&r);
        if (u + v > 1)
            u = 1 - u, v = 1 - v;
        double w = 1 - u - v;
        vec3_t p = v3_add(v3_add(v3_scale(a, w), v3_scale(b, u)), v3_scale(c, v));
        vec3_t want = v3_norm(v3_add(v3_add(v3_scale(vn[0], w), v3_scale(vn[1], u)), v3_scale(vn[2], v)));
        vn_near(scene_shading_normal(s, 0, p), want, 1e-12);
        /* off the plane: projected onto it */
        vn_near(scene_shading_normal(s, 0, v3_add(p, v3_scale(s->polys[0].plane.n, 0.25))), want, 1e-12);
    }
    vn_near(scene_shading_normal(s, 0, a), vn[0], 0);
    vn_near(scene_shading_normal(s, 0, b), vn[1], 0);
    vn_near(scene_shading_normal(s, 0, v3_scale(v3_add(b, c), 0.5)), v3_norm(v3_add(vn[1], vn[2])), 1e-15);
    vec3_t *keep = s->vnormals;
    s->vnormals = NULL;
    ASSERT(vn_same(scene_shading_normal(s, 0, v3_scale(v3_add(a, c), 0.5)), s->polys[0].plane.n));
    s->vnormals = keep;
    scene_free(s);
}

/* ---- the luxel phase and the bake ------------------------------------------------ */

#define VN_FACETS 6    /* facets of the strip: half a cylinder */
#define VN_STEP 30.0   /* degrees between facet edges */
#define VN_R 2.0       /* radius */
#define VN_H 3.0       /* height (along y) */
#define VN_I 10.0      /* the light's intensity */

static const vec3_t vn_light = {0.3, 1.1, 0.4}; /* off the axis, in front of every facet */

/* Edge k of the strip at height y: the vertical line at angle k x VN_STEP
 * around the y axis; facet k joins edges k and k + 1, facing the axis. */
static vec3_t vn_edge(int k, double y)
{
    double a = k * VN_STEP * M_PI / 180;
    return v3(VN_R * sin(a), y, VN_R * cos(a));
}

/* The analytic normal along edge k: towards the axis. */
static vec3_t vn_edge_normal(int k)
{
    double a = k * VN_STEP * M_PI / 180;
    return v3(-sin(a), 0, -cos(a));
}

/* The strip as an OBJ file at path, with or without vn. */
static void vn_write_strip(const char *path, int with_vn)
{
    FILE *f = fopen(path, "w");
    ASSERT(f);
    for (int k = 0; k <= VN_FACETS; k++) {
        vec3_t lo = vn_edge(k, 0), hi = vn_edge(k, VN_H), n = vn_edge_normal(k);
        fprintf(f, "v %.17g %.17g %.17g\nv %.17g %.17g %.17g\n", lo.x, lo.y, lo.z, hi.x, hi.y, hi.z);
        if (with_vn)
            fprintf(f, "vn %.17g %.17g %.17g\n", n.x, n.y, n.z);
    }
    for (int k = 0; k < VN_FACETS; k++) {
        int a = 2 * k + 1, b = 2 * k + 2, c = 2 * k + 4, d = 2 * k + 3; /* lo_k hi_k hi_k+1 lo_k+1 */
        if (with_vn)
            fprintf(f, "f %d//%d %d//%d %d//%d %d//%d\n", a, k + 1, b, k + 1, c, k + 2, d, k + 2);
        else
            fprintf(f, "f %d %d %d %d\n", a, b, c, d);
    }
    ASSERT(fclose(f) == 0);
}

static scene_t *vn_strip(int with_vn)
{
    const char *path = fx_tmp_path(with_vn ? "strip-vn.obj" : "strip.obj");
    vn_write_strip(path, with_vn);
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    if (obj_load(s, path, &err) < 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(s->npolys == VN_FACETS);
    ASSERT((s->vnormals != NULL) == with_vn);
    ASSERT_EQ(scene_add_light(s, vn_light, v3(VN_I, VN_I, VN_I)), 0);
    return s;
}

/* The normal the test expects at x on facet k: the linear blend of the
 * two edges' analytic normals by x's place across the facet, normalised
 * (the vertex normals are an affine function of position on the facet,
 * which mean value interpolation reproduces), or the facet's own. */
static vec3_t vn_expected_normal(const scene_t *s, int k, vec3_t x, int smooth)
{
    if (!smooth)
        return s->polys[k].plane.n;
    vec3_t a = vn_edge(k, x.y), e = v3_sub(vn_edge(k + 1, x.y), a);
    double f = v3_dot(v3_sub(x, a), e) / v3_dot(e, e);
    return v3_norm(v3_add(v3_scale(vn_edge_normal(k), 1 - f), v3_scale(vn_edge_normal(k + 1), f)));
}

/* q = I cos / (pi d^2) at x with normal n. */
static double vn_closed_form(vec3_t x, vec3_t n)
{
    vec3_t v = v3_sub(vn_light, x);
    double d2 = v3_dot(v, v);
    return VN_I * v3_dot(n, v) / (d2 * sqrt(d2)) / M_PI;
}

static vec3_t vn_texel_centre(const lightmap_t *lm, int p, int i, int j)
{
    const lightmap_chart_t *ch = &lm->charts[p];
    plane_t pl = lm->scene->polys[p].plane;
    return v3_add(v3_add(v3_scale(ch->u, ((double)(ch->s0 + i) + 0.5) * lm->luxel),
                         v3_scale(ch->v, ((double)(ch->t0 + j) + 0.5) * lm->luxel)),
                  v3_scale(pl.n, pl.d));
}

/* Calls fn on every INSIDE texel of lm: its polygon, atlas index and
 * centre (the luxel's one point at extra 1). */
static void vn_each_luxel(const lightmap_t *lm, void (*fn)(void *ud, int p, size_t at, vec3_t x), void *ud)
{
    for (int p = 0; p < lm->scene->npolys; p++) {
        const lightmap_chart_t *ch = &lm->charts[p];
        for (int j = 0; j < ch->h; j++)
            for (int i = 0; i < ch->w; i++) {
                size_t at = (size_t)(ch->y + j) * (size_t)lm->w + (size_t)(ch->x + i);
                if (lm->kind[at] == LIGHTMAP_INSIDE && lm->owner[at] == p)
                    fn(ud, p, at, vn_texel_centre(lm, p, i, j));
            }
    }
}

/* A luxel phase's direct light against the closed form: the worst
 * relative error, and how far the other model (flat or smooth) is. */
typedef struct vn_cmp {
    const lightmap_t *lm;
    const image_t *im, *base; /* the bake test: smooth and flat lightmap.hdr */
    int smooth;
    double worst, other_min, other_max;
    long luxels;
} vn_cmp_t;

static void vn_cmp_direct(void *ud, int p, size_t at, vec3_t x)
{
    vn_cmp_t *c = ud;
    const scene_t *s = c->lm->scene;
    double want = vn_closed_form(x, vn_expected_normal(s, p, x, c->smooth));
    double other = vn_closed_form(x, vn_expected_normal(s, p, x, !c->smooth));
    c->worst = fmax(c->worst, fabs(c->lm->atlas->px[at * 3] - want) / want);
    c->other_min = fmin(c->other_min, fabs(other - want) / want);
    c->other_max = fmax(c->other_max, fabs(other - want) / want);
    c->luxels++;
}

/* The bake: smooth - flat radiance is rho (q_smooth - q_flat); the error
 * relative to rho q_flat. */
#define VN_RHO 0.5 /* the default material's */

static void vn_cmp_bake(void *ud, int p, size_t at, vec3_t x)
{
    vn_cmp_t *c = ud;
    const scene_t *s = c->lm->scene;
    double qs = vn_closed_form(x, vn_expected_normal(s, p, x, 1)), qf = vn_closed_form(x, s->polys[p].plane.n);
    double got = c->im->px[at * 3] - c->base->px[at * 3];
    c->worst = fmax(c->worst, fabs(got - VN_RHO * (qs - qf)) / (VN_RHO * qf));
    c->other_max = fmax(c->other_max, fabs(qs - qf) / qf);
    c->luxels++;
}

static lightmap_t *vn_direct(bake_t *k, int hook)
{
    rad_state_t *st = rad_state_new(k->rs);
    luxel_opts_t lo = {.extra = 1, .threads = 2, .seed = 1, .no_pvs = 1, .incident = 1, .no_bounce = 1};
    if (hook) {
        lo.normal_at = scene_shading_normal_at;
        lo.normal_ud = k->scene;
    }
    rb_err_t err = {{0}};
    lightmap_t *lm = luxel_lightmap(k->scene, k->bsp, NULL, k->patches, k->tracer, st->radiance, 0.1, &lo, NULL, &err);
    if (!lm)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(lm);
    rad_state_free(st);
    return lm;
}

/* Direct light only (incident, no bounce): every luxel I cos / (pi d^2)
 * with the normal interpolated from the radial vertex normals. */
TEST(vnormal_strip_luxels_follow_the_interpolated_normal)
{
    bake_t *k = fx_bake(vn_strip(1), 0.5, 0, BAKE_READY);
    lightmap_t *lm = vn_direct(k, 1);
    vn_cmp_t c = {.lm = lm, .smooth = 1, .other_min = INFINITY};
    vn_each_luxel(lm, vn_cmp_direct, &c);
    fprintf(stderr, "strip with vn: %ld luxels, worst %.3g relative off the smooth closed form "
            "(flat normals %.3g%%..%.3g%% off it)\n", c.luxels, c.worst, 100 * c.other_min, 100 * c.other_max);
    ASSERT(c.luxels > 1500);
    ASSERT(c.worst < 1e-6);
    ASSERT(c.other_max > 0.05); /* the test tells the two apart */
    lightmap_free(lm);
    bake_free(k);
}

/* The same strip without vn: the flat closed form, and the hook changes
 * no bit (the scene has no normals: the plane's). */
TEST(vnormal_strip_without_vn_is_flat)
{
    bake_t *k = fx_bake(vn_strip(0), 0.5, 0, BAKE_READY);
    lightmap_t *lm = vn_direct(k, 0), *hooked = vn_direct(k, 1);
    vn_cmp_t c = {.lm = lm, .smooth = 0, .other_min = INFINITY};
    vn_each_luxel(lm, vn_cmp_direct, &c);
    fprintf(stderr, "strip without vn: %ld luxels, worst %.3g relative off the flat closed form "
            "(smooth normals %.3g%%..%.3g%% off it)\n", c.luxels, c.worst, 100 * c.other_min, 100 * c.other_max);
    ASSERT(c.luxels > 1500);
    ASSERT(c.worst < 1e-6);
    ASSERT(c.other_max > 0.05);
    ASSERT_EQ(lm->w, hooked->w);
    ASSERT_EQ(lm->h, hooked->h);
    ASSERT(memcmp(lm->atlas->px, hooked->atlas->px, (size_t)lm->w * lm->h * 3 * sizeof(float)) == 0);
    lightmap_free(hooked);
    lightmap_free(lm);
    bake_free(k);
}

/* A whole bake's lightmap.hdr (bounce, gather and all) with and without
 * vn: the solution, the bounce and the gather ignore shading normals, so
 * per luxel the difference is rho (q_smooth - q_flat) of the closed forms,
 * within the RGBE encoding's 8 bits. *k gets the bake (the caller frees
 * it). */
static image_t *vn_bake_hdr(int with_vn, const char *dir, bake_t **kout)
{
    bake_t *k = fx_bake(vn_strip(with_vn), 0.5, 0, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t ro = rad_opts_default();
    ro.threads = 2;
    ASSERT(bake_solve(k, st, &ro, NULL, NULL) >= 0);
    bake_out_opts_t oo = {.scene_label = "strip", .rad = &ro, .width = 32, .height = 24, .threads = 2};
    rb_err_t err = {{0}};
    ASSERT(mkdir(dir, 0777) == 0);
    ASSERT_EQ(bake_write_dir(k, st, RAD_MAX_ITERATIONS, &oo, dir, &err), 0);
    char path[4096];
    snprintf(path, sizeof path, "%s/lightmap.hdr", dir);
    image_t *im = image_read_hdr(path, &err);
    if (!im)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(im);
    rad_state_free(st);
    *kout = k;
    return im;
}

TEST(vnormal_bake_lights_with_the_vertex_normals)
{
    bake_t *kf, *ks;
    image_t *flat = vn_bake_hdr(0, fx_tmp_path("flat"), &kf);
    image_t *smooth = vn_bake_hdr(1, fx_tmp_path("smooth"), &ks);
    ASSERT(flat->w == smooth->w && flat->h == smooth->h);
    /* the atlas layout at the bake's luxel size (bake_out.c's default),
     * for the texels' places: only its charts are read */
    rad_state_t *st = rad_state_new(ks->rs);
    double luxel = lightmap_fit_luxel(ks->scene, ks->patch_size / LUXEL_DEFAULT_DIV);
    luxel_opts_t lo = {.threads = 2, .no_bounce = 1};
    rb_err_t err = {{0}};
    lightmap_t *lm = luxel_lightmap(ks->scene, ks->bsp, NULL, ks->patches, ks->tracer, st->radiance, luxel, &lo, NULL,
                                    &err);
    ASSERT(lm);
    ASSERT(lm->w == smooth->w && lm->h == smooth->h);
    vn_cmp_t c = {.lm = lm, .im = smooth, .base = flat};
    vn_each_luxel(lm, vn_cmp_bake, &c);
    fprintf(stderr, "bake with vn minus bake without: %ld luxels, worst %.3g of rho q_flat off rho (q_smooth - q_flat) "
            "(which is up to %.3g%% of it)\n", c.luxels, c.worst, 100 * c.other_max);
    ASSERT(c.luxels > 100);
    ASSERT(c.worst < 0.02);
    ASSERT(c.other_max > 0.05);
    lightmap_free(lm);
    rad_state_free(st);
    bake_free(kf);
    bake_free(ks);
    image_free(flat);
    image_free(smooth);
}
