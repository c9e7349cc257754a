/*
 * test-map.c - Quake .map levels: the parser (formats, errors with the
 * right file:line), brushes to faces and the CSG union against areas and
 * face counts worked out by hand, the outside flood (a hole leaks and its
 * pointfile reaches the outside; a sealed room keeps only its inside), a
 * closed door leaving the next room exactly dark, the materials file, and
 * the light falloffs against closed forms over a plane.
 */
#include <stdarg.h>
#include <string.h>
#include <unistd.h>

#include "brush.h"
#include "bsp.h"
#include "map.h"
#include "mapscene.h"
#include "materials.h"
#include "patch.h"
#include "portal.h"
#include "pvs.h"
#include "rad.h"
#include "scene.h"
#include "fixtures.h"
#include "test.h"

#include "preview.h"
#include "trace.h"

/* ---- map text ---------------------------------------------------------------- */

typedef struct t_buf {
    char *p;
    size_t n, cap;
} t_buf_t;

static void t_add(t_buf_t *b, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void t_add(t_buf_t *b, const char *fmt, ...)
{
    va_list ap;
    for (;;) {
        va_start(ap, fmt);
        int k = vsnprintf(b->p ? b->p + b->n : NULL, b->p ? b->cap - b->n : 0, fmt, ap);
        va_end(ap);
        if (b->p && b->n + (size_t)k < b->cap) {
            b->n += (size_t)k;
            return;
        }
        b->cap = (b->cap + (size_t)k + 1) * 2;
        b->p = realloc(b->p, b->cap);
    }
}

/* An axis-aligned box brush lo..hi in the standard Quake format: for the
 * outward normal +e_a the points are p1, p1 + e_(a+1), p1 + e_(a+2) in the
 * order (p0, p1, p2) = (p1 + u, p1, p1 + v) with u x v = n. */
static void t_box(t_buf_t *b, vec3_t lo, vec3_t hi, const char *tex)
{
    t_add(b, "{\n");
    for (int a = 0; a < 3; a++)
        for (int side = 0; side < 2; side++) {
            double q[3] = {lo.x, lo.y, lo.z};
            if (side)
                q[a] = v3_comp(hi, a);
            double u[3] = {0, 0, 0}, v[3] = {0, 0, 0};
            u[(a + 1) % 3] = 1;
            v[(a + 2) % 3] = 1;
            if (!side) { /* -e_a: swap so that u x v = -e_a */
                double t[3];
                memcpy(t, u, sizeof t);
                memcpy(u, v, sizeof t);
                memcpy(v, t, sizeof t);
            }
            t_add(b, "( %g %g %g ) ( %g %g %g ) ( %g %g %g ) %s 0 0 0 1 1\n", q[0] + u[0] * 16, q[1] + u[1] * 16,
                  q[2] + u[2] * 16, q[0], q[1], q[2], q[0] + v[0] * 16, q[1] + v[1] * 16, q[2] + v[2] * 16, tex);
        }
    t_add(b, "}\n");
}

/* A hollow room: interior lo..hi, walls `wall` thick, one brush per slab.
 * hole: leave a 64-unit-wide gap in the +x wall (the wall is made of two
 * brushes beside the gap). */
static void t_room(t_buf_t *b, vec3_t lo, vec3_t hi, double wall, int hole)
{
    vec3_t L = v3_sub(lo, v3(wall, wall, wall)), H = v3_add(hi, v3(wall, wall, wall));
    t_box(b, v3(L.x, L.y, L.z), v3(H.x, H.y, lo.z), "floor");
    t_box(b, v3(L.x, L.y, hi.z), v3(H.x, H.y, H.z), "ceiling");
    t_box(b, v3(L.x, L.y, lo.z), v3(H.x, lo.y, hi.z), "wall");
    t_box(b, v3(L.x, hi.y, lo.z), v3(H.x, H.y, hi.z), "wall");
    t_box(b, v3(L.x, lo.y, lo.z), v3(lo.x, hi.y, hi.z), "wall");
    if (!hole) {
        t_box(b, v3(hi.x, lo.y, lo.z), v3(H.x, hi.y, hi.z), "wall");
    } else {
        double my = 0.5 * (lo.y + hi.y);
        t_box(b, v3(hi.x, lo.y, lo.z), v3(H.x, my - 32, hi.z), "wall");
        t_box(b, v3(hi.x, my + 32, lo.z), v3(H.x, hi.y, hi.z), "wall");
    }
}

static int t_load(scene_t *s, const char *text, const map_opts_t *o, rb_err_t *err)
{
    err->msg[0] = 0;
    return map_load_mem(s, text, strlen(text), "t.map", o, err);
}

/* ---- the parser ---------------------------------------------------------------- */

TEST(map_parse_formats)
{
    const char *text =
        "// a comment line\n"
        "{\n"
        "\"classname\" \"worldspawn\" // trailing comment\n"
        "\"mapversion\" \"220\"\n"
        "\"message\" \"with spaces { and } braces\"\n"
        "{\n"
        "( 0 0 64 ) ( 0 1 64 ) ( 1 0 64 ) tex [ 1 0 0 0 ] [ 0 -1 0 0 ] 0 1 1\n"
        "( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) *water1 [ 1 0 0 0 ] [ 0 -1 0 0 ] 0 1 1\n"
        "( 0 0 0 ) ( 0 0 1 ) ( 0 1 0 ) e1u1/clip 0 0 0 1 1 1 2 3\n" /* Quake 2 extras */
        "( 64 0 0 ) ( 64 1 0 ) ( 64 0 1 ) \"quoted tex\" 0 0 0 1 1\n"
        "( 0 0 0 ) ( 1 0 0 ) ( 0 0 1 ) tex 0 0 0 1 1\n"
        "( 0 64 0 ) ( 0 64 1 ) ( 1 64 0 ) tex 0 0 0 1 1\n"
        "}\n"
        "{\n brushDef\n {\n ( 0 0 1 0 ) ( ( 1 0 0 ) ( 0 1 0 ) ) tex 0 0 0\n }\n}\n"
        "{\n patchDef2\n {\n tex\n ( 3 3 0 0 0 )\n (\n ( ( 0 0 0 0 0 ) )\n )\n }\n}\n"
        "}\n"
        "{ \"classname\" \"light\" \"origin\" \"32 32 32\" }\n";
    map_t *m;
    rb_err_t err;
    int rc = map_parse_mem(text, strlen(text), "t.map", &m, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT_EQ(m->nents, 2);
    ASSERT_EQ(m->nbrushes, 1);
    ASSERT_EQ(m->nsides, 6);
    ASSERT_EQ(m->skipped, 2);
    ASSERT(m->valve220);
    ASSERT(!strcmp(map_value(m, 0, "message"), "with spaces { and } braces"));
    ASSERT(!strcmp(map_classname(m, 1), "light"));
    ASSERT(!strcmp(m->sides[1].texture, "*water1"));
    ASSERT(!strcmp(m->sides[3].texture, "quoted tex"));
    ASSERT_EQ(m->sides[2].contents, 1);
    ASSERT_EQ(m->sides[2].flags, 2);
    ASSERT_EQ(m->sides[0].line, 7);
    /* Normals by hand: (p0 - p1) x (p2 - p1). Side 0: (0,-1,0) x (1,-1,0)
     * = (0,0,1) at z = 64; side 3: (0,-1,0) x (0,-1,1) = (-1,0,0) at x = 64. */
    ASSERT_NEAR(m->sides[0].plane.n.z, 1, 1e-15);
    ASSERT_NEAR(m->sides[0].plane.d, 64, 1e-12);
    ASSERT_NEAR(m->sides[1].plane.n.z, -1, 1e-15);
    ASSERT_NEAR(m->sides[3].plane.n.x, -1, 1e-15);
    ASSERT_NEAR(m->sides[3].plane.d, -64, 1e-12);
    double o[3];
    ASSERT_EQ(map_numbers(m, 1, "origin", o, 3), 3);
    ASSERT_NEAR(o[2], 32, 0);
    map_free(m);
}

TEST(map_parse_errors_name_the_line)
{
    static const struct {
        const char *text, *want;
    } cases[] = {
        {"{\n\"classname\" \"worldspawn\"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 ) tex 0 0 0 1 1\n}\n}\n", "t.map:4:"},
        {"{\n\"classname\" \"worldspawn\"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) tex 0 0 0\n}\n}\n", "t.map:4:"},
        {"{\n\"classname\" \"worldspawn\n}\n", "t.map:2:"},
        {"{\n\"classname\" \"worldspawn\"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) tex 0 0 0 1 1\n", "t.map:"},
        {"{\n\"classname\"\n\"worldspawn\"\n}\n", "t.map:2:"},
        {"\n\n{\n\"a\" \"b\"\n{\n( 0 0 1e999 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1\n}\n}\n", "t.map:6:"},
        {"{\n\"a\" \"b\"\n{\n( 0 0 9e9 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1\n}\n}\n", "limit"},
        {"{\n\"a\" \"b\"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t [ 1 0 0 ] [ 0 1 0 0 ] 0 1 1\n}\n}\n", "t.map:4:"},
        {"{\n\"a\" \"b\"\n}\n}\n", "t.map:4:"},
        {"", "no entities"},
        {"{\n\"a\" \"b\"\n{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1 junk\n}\n}\n", "t.map:4:"},
    };
    for (size_t i = 0; i < RB_COUNTOF(cases); i++) {
        map_t *m = NULL;
        rb_err_t err;
        err.msg[0] = 0;
        int rc = map_parse_mem(cases[i].text, strlen(cases[i].text), "t.map", &m, &err);
        if (rc == 0 || !strstr(err.msg, cases[i].want))
            fprintf(stderr, "case %zu: rc %d, message '%s', want '%s'\n", i, rc, err.msg, cases[i].want);
        ASSERT(rc < 0);
        ASSERT(m == NULL);
        ASSERT(strstr(err.msg, cases[i].want));
    }
}

/* ---- brushes and the union ----------------------------------------------------------- */

static void t_box_planes(vec3_t lo, vec3_t hi, plane_t pl[6])
{
    for (int a = 0; a < 3; a++) {
        vec3_t n = v3(a == 0, a == 1, a == 2);
        pl[2 * a] = (plane_t){n, v3_comp(hi, a)};
        pl[2 * a + 1] = (plane_t){v3_neg(n), -v3_comp(lo, a)};
    }
}

static double t_union_merge(const vec3_t (*boxes)[2], int n, int *npieces, int merge)
{
    brush_set_t set;
    brush_set_init(&set, 1e-6);
    char why[128];
    for (int i = 0; i < n; i++) {
        plane_t pl[6];
        t_box_planes(boxes[i][0], boxes[i][1], pl);
        ASSERT_EQ(brush_add(&set, pl, NULL, NULL, 6, i, 1, why, sizeof why), i);
        vec3_t d = v3_sub(boxes[i][1], boxes[i][0]);
        ASSERT_NEAR(brush_volume(&set, i), d.x * d.y * d.z, 1e-6);
    }
    brush_piece_t *p;
    int np = brush_csg(&set, &p);
    if (merge) {
        int *group = calloc((size_t)np + 1, sizeof *group);
        np = brush_merge(&set, p, group, np);
        free(group);
    }
    double area = 0;
    for (int i = 0; i < np; i++) {
        area += winding_area(p[i].w);
        /* every piece faces out of the union: a point just in front of
         * it is inside no brush */
        vec3_t c = v3_add(winding_centroid(p[i].w), v3_scale(set.f[p[i].face].plane.n, 1e-3));
        for (int b = 0; b < set.n; b++)
            ASSERT(!brush_contains(&set, b, c));
    }
    brush_pieces_free(p, np);
    brush_set_free(&set);
    *npieces = np;
    return area;
}

static double t_union(const vec3_t (*boxes)[2], int n, int *npieces)
{
    return t_union_merge(boxes, n, npieces, 0);
}

TEST(map_csg_areas_and_counts)
{
    int np;
    /* One box 1 x 2 x 3: area 2 (2 + 3 + 6) = 22, 6 faces. */
    const vec3_t one[1][2] = {{{0, 0, 0}, {1, 2, 3}}};
    ASSERT_NEAR(t_union(one, 1, &np), 22, 1e-9);
    ASSERT_EQ(np, 6);
    /* Two unit cubes sharing a face: a 2 x 1 x 1 box, area 10; the shared
     * faces vanish, 5 + 5 faces remain. */
    const vec3_t touch[2][2] = {{{0, 0, 0}, {1, 1, 1}}, {{1, 0, 0}, {2, 1, 1}}};
    ASSERT_NEAR(t_union(touch, 2, &np), 10, 1e-9);
    ASSERT_EQ(np, 10);
    /* Overlapping [0,2]^3 and [1,3]x[0,2]^2: the union is 3 x 2 x 2, area
     * 2 (6 + 6 + 4) = 32. The first brush keeps its 5 outer faces whole;
     * the second keeps +x and one piece of each of its 4 side faces. */
    const vec3_t over[2][2] = {{{0, 0, 0}, {2, 2, 2}}, {{1, 0, 0}, {3, 2, 2}}};
    ASSERT_NEAR(t_union(over, 2, &np), 32, 1e-9);
    ASSERT_EQ(np, 10);
    /* A box inside another: only the outer one shows. */
    const vec3_t nest[2][2] = {{{0, 0, 0}, {4, 4, 4}}, {{1, 1, 1}, {2, 2, 2}}};
    ASSERT_NEAR(t_union(nest, 2, &np), 96, 1e-9);
    ASSERT_EQ(np, 6);
    /* A plus of three bars crossing at the centre, each 3 x 1 x 1 along
     * its axis: volume 7 unit cubes (a centre and six arms), 6 x 5 = 30
     * unit squares of surface. */
    const vec3_t plus[3][2] = {{{-1.5, -0.5, -0.5}, {1.5, 0.5, 0.5}},
                               {{-0.5, -1.5, -0.5}, {0.5, 1.5, 0.5}},
                               {{-0.5, -0.5, -1.5}, {0.5, 0.5, 1.5}}};
    ASSERT_NEAR(t_union(plus, 3, &np), 30, 1e-9);
    /* Merged, the touching and the overlapping pairs are boxes: 6 faces
     * each, the same areas; the plus keeps its area. */
    ASSERT_NEAR(t_union_merge(touch, 2, &np, 1), 10, 1e-9);
    ASSERT_EQ(np, 6);
    ASSERT_NEAR(t_union_merge(over, 2, &np, 1), 32, 1e-9);
    ASSERT_EQ(np, 6);
    ASSERT_NEAR(t_union_merge(plus, 3, &np, 1), 30, 1e-9);
    /* A row of 8 unit cubes along x: one box 8 x 1 x 1, 6 faces, area 34. */
    vec3_t row[8][2];
    for (int i = 0; i < 8; i++) {
        row[i][0] = v3(i, 0, 0);
        row[i][1] = v3(i + 1, 1, 1);
    }
    ASSERT_NEAR(t_union_merge((const vec3_t(*)[2])row, 8, &np, 1), 34, 1e-9);
    ASSERT_EQ(np, 6);
}

TEST(map_csg_wedge_and_invalid_brushes)
{
    /* A wedge: the unit cube cut by the plane x + z = 1 (normal (1,0,1)/sqrt2).
     * Faces: bottom 1, back (x = 0) 1, two triangles 1/2 each, the slope
     * sqrt2: total 3 + sqrt2; volume 1/2. */
    brush_set_t set;
    brush_set_init(&set, 1e-6);
    plane_t pl[7];
    t_box_planes(v3(0, 0, 0), v3(1, 1, 1), pl);
    pl[6] = (plane_t){v3(M_SQRT1_2, 0, M_SQRT1_2), M_SQRT1_2};
    char why[128];
    ASSERT_EQ(brush_add(&set, pl, NULL, NULL, 7, 0, 1, why, sizeof why), 0);
    ASSERT_EQ(set.b[0].nfaces, 5); /* +x and +z are redundant */
    ASSERT_NEAR(brush_volume(&set, 0), 0.5, 1e-9);
    brush_piece_t *p;
    int np = brush_csg(&set, &p);
    double area = 0;
    for (int i = 0; i < np; i++)
        area += winding_area(p[i].w);
    ASSERT_NEAR(area, 3 + M_SQRT2, 1e-9);
    brush_pieces_free(p, np);
    /* Open: a box without its top. Degenerate: a zero normal. */
    ASSERT_EQ(brush_add(&set, pl, NULL, NULL, 4, 1, 1, why, sizeof why), RB_EINVAL);
    ASSERT(strstr(why, "open"));
    pl[2].n = v3(0, 0, 0);
    ASSERT_EQ(brush_add(&set, pl, NULL, NULL, 6, 2, 1, why, sizeof why), RB_EINVAL);
    ASSERT(strstr(why, "degenerate"));
    ASSERT_EQ(set.n, 1);
    brush_set_free(&set);

    /* Through the loader: the warning names the entity and brush numbers. */
    const char *text = "{\n\"classname\" \"worldspawn\"\n"
                       "{\n( 0 0 0 ) ( 1 0 0 ) ( 0 1 0 ) t 0 0 0 1 1\n( 0 0 0 ) ( 0 1 0 ) ( 0 0 1 ) t 0 0 0 1 1\n}\n"
                       "{\n( 0 0 0 ) ( 1 1 1 ) ( 2 2 2 ) t 0 0 0 1 1\n( 0 0 0 ) ( 0 1 0 ) ( 0 0 1 ) t 0 0 0 1 1\n"
                       "( 0 0 1 ) ( 1 0 1 ) ( 0 1 1 ) t 0 0 0 1 1\n( 1 0 0 ) ( 1 0 1 ) ( 1 1 0 ) t 0 0 0 1 1\n}\n"
                       "}\n";
    scene_t *s = scene_new();
    rb_err_t err;
    map_info_t info = {0};
    map_opts_t o = {.info = &info};
    ASSERT_EQ(t_load(s, text, &o, &err), RB_EEMPTY);
    ASSERT_EQ(info.brushes_invalid, 2);
    int found = 0;
    for (int i = 0; i < s->nwarnings; i++)
        found += strstr(s->warnings[i], "entity 0 (worldspawn) brush 1") != NULL ||
                 strstr(s->warnings[i], "entity 0 (worldspawn) brush 0") != NULL;
    ASSERT_EQ(found, 2);
    map_info_free(&info);
    scene_free(s);
}

/* ---- the outside --------------------------------------------------------------------- */

TEST(map_sealed_room_keeps_its_inside)
{
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    t_room(&b, v3(0, 0, 0), v3(256, 256, 128), 16, 0);
    t_add(&b, "}\n{\n\"classname\" \"light\"\n\"origin\" \"128 128 64\"\n}\n");
    scene_t *s = scene_new();
    rb_err_t err;
    map_info_t info = {0};
    map_opts_t o = {.info = &info};
    int rc = t_load(s, b.p, &o, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    /* The inside of the room by hand: 2 x 256^2 + 4 x 256 x 128. */
    ASSERT_NEAR(scene_area(s), 2 * 256.0 * 256 + 4 * 256.0 * 128, 1e-6);
    for (int i = 0; i < s->npolys; i++) {
        /* every polygon faces the room's centre */
        vec3_t c = s->verts[s->polys[i].first];
        ASSERT(plane_dist(s->polys[i].plane, v3(128, 128, 64)) > 0);
        ASSERT(c.x >= -1e-9 && c.x <= 256 + 1e-9 && c.z >= -1e-9 && c.z <= 128 + 1e-9);
    }
    ASSERT(info.faces_outside > 0);
    ASSERT_EQ(info.leaked, 0);
    ASSERT_EQ(info.lights, 1);
    ASSERT_EQ(s->nlights, 1);
    /* Leaves inside the brushes (and beyond them) are solid, the room's
     * are empty: points sampled on a grid, classified by hand. */
    bsp_t *bt = bsp_build(s, NULL, &err);
    ASSERT(bt);
    portal_set_t *po = portal_build(bt, &err);
    ASSERT(po);
    int checked = 0;
    for (double x = -12; x <= 268; x += 20)
        for (double y = -12; y <= 268; y += 20)
            for (double z = -12; z <= 140; z += 19) {
                int in_room = x > 0 && x < 256 && y > 0 && y < 256 && z > 0 && z < 128;
                int l = bsp_point_leaf(bt, v3(x, y, z));
                ASSERT_EQ(bt->leaves[l].solid, !in_room);
                checked++;
            }
    ASSERT(checked > 1000);
    portal_free(po);
    bsp_free(bt);
    map_info_free(&info);
    scene_free(s);
    free(b.p);
}

TEST(map_leak_pointfile_reaches_the_outside)
{
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    t_room(&b, v3(0, 0, 0), v3(256, 256, 128), 16, 1);
    t_add(&b, "}\n\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"64 100 40\"\n}\n");
    char pts[4096];
    snprintf(pts, sizeof pts, "%s/leak.pts", test_tmpdir());
    scene_t *s = scene_new();
    rb_err_t err;
    map_info_t info = {0};
    map_opts_t o = {.info = &info, .pointfile = pts};
    ASSERT(t_load(s, b.p, &o, &err) < 0);
    ASSERT(strstr(err.msg, "leak"));
    ASSERT(strstr(err.msg, "info_player_start"));
    ASSERT(strstr(err.msg, "t.map:"));
    ASSERT_EQ(info.leaked, 1);
    scene_free(s);
    /* The trail: starts at the entity, ends beyond every brush. */
    FILE *f = fopen(pts, "r");
    ASSERT(f);
    double x, y, z, fx = 0, fy = 0, fz = 0;
    int n = 0;
    while (fscanf(f, "%lf %lf %lf", &x, &y, &z) == 3) {
        if (n++ == 0)
            fx = x, fy = y, fz = z;
    }
    fclose(f);
    ASSERT(n >= 2);
    ASSERT_NEAR(fx, 64, 1e-9);
    ASSERT_NEAR(fy, 100, 1e-9);
    ASSERT_NEAR(fz, 40, 1e-9);
    int outside = x < -16 || x > 272 || y < -16 || y > 272 || z < -16 || z > 144;
    ASSERT(outside);
    /* --allow-leak: loads, with a warning, outside kept. */
    s = scene_new();
    o.allow_leak = 1;
    o.pointfile = NULL;
    ASSERT_EQ(t_load(s, b.p, &o, &err), 0);
    ASSERT(s->warnings_total > 0);
    ASSERT_EQ(info.faces_outside, 0);
    map_info_free(&info);
    scene_free(s);
    free(b.p);
}

/* Two rooms side by side joined by a doorway, a func_door brush in it and
 * a light in the first room. */
static char *t_two_rooms(void)
{
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    vec3_t L = v3(-16, -16, -16), H = v3(544, 272, 144);
    t_box(&b, L, v3(H.x, H.y, 0), "floor");
    t_box(&b, v3(L.x, L.y, 128), H, "ceiling");
    t_box(&b, v3(L.x, L.y, 0), v3(H.x, 0, 128), "wall");
    t_box(&b, v3(L.x, 256, 0), v3(H.x, H.y, 128), "wall");
    t_box(&b, v3(L.x, 0, 0), v3(0, 256, 128), "wall");
    t_box(&b, v3(528, 0, 0), v3(H.x, 256, 128), "wall");
    /* the wall between, x 256..272, with a doorway y 96..160, z 0..96 */
    t_box(&b, v3(256, 0, 0), v3(272, 96, 128), "wall");
    t_box(&b, v3(256, 160, 0), v3(272, 256, 128), "wall");
    t_box(&b, v3(256, 96, 96), v3(272, 160, 128), "wall");
    t_add(&b, "}\n{\n\"classname\" \"func_door\"\n");
    t_box(&b, v3(256, 96, 0), v3(272, 160, 96), "door");
    t_add(&b, "}\n{\n\"classname\" \"light\"\n\"origin\" \"128 128 64\"\n\"light\" \"300\"\n\"delay\" \"2\"\n}\n");
    return b.p;
}

/* Bake text with the whole pipeline; returns the largest radiance of the
 * patches whose centre has x > 270 (the second room and the door's face
 * towards it) and the smallest of those with x < 250. */
static void t_bake_rooms(const char *text, int entities, double *max_b, double *min_a)
{
    scene_t *s = scene_new();
    rb_err_t err;
    map_info_t info = {0};
    map_opts_t o = {.entities = entities, .info = &info};
    int rc = t_load(s, text, &o, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT_EQ(info.nleft, entities ? 0 : 1);
    if (!entities)
        ASSERT(!strcmp(info.left[0].classname, "func_door"));
    map_info_free(&info);
    ASSERT_EQ(scene_finish(s, &err), 0);
    bake_t *k = fx_bake(s, 32, 1, BAKE_READY);
    const patch_set_t *ps = k->patches;
    const rad_scene_t *rs = k->rs;
    rad_state_t *st = rad_state_new(rs);
    rad_opts_t ro = rad_opts_default();
    ro.threshold = 1e-2;
    ASSERT(rad_solve(rs, st, &ro, NULL, NULL) >= 0);
    *max_b = 0;
    *min_a = INFINITY;
    for (int i = 0; i < ps->n; i++) {
        vec3_t r = st->radiance[i];
        double m = fmax(r.x, fmax(r.y, r.z));
        if (ps->p[i].c.x > 270)
            *max_b = fmax(*max_b, m);
        else if (ps->p[i].c.x < 250)
            *min_a = fmin(*min_a, m);
    }
    rad_state_free(st);
    bake_free(k); /* and s */
}

TEST(map_closed_door_leaves_the_other_room_dark)
{
    char *text = t_two_rooms();
    double max_b, min_a;
    t_bake_rooms(text, 1, &max_b, &min_a);
    ASSERT(min_a > 0);      /* every patch of the lit room gets light */
    ASSERT_EQ(max_b, 0);    /* exactly nothing gets past the door */
    t_bake_rooms(text, 0, &max_b, &min_a);
    ASSERT(max_b > 0);      /* door left out: light goes through the doorway */
    free(text);
}

/* ---- materials --------------------------------------------------------------------- */

TEST(map_materials_file)
{
    const char *text = "# comment\n\n*water* Kd 0.1 0.2 0.3\nsky* Kd 0 0 0 Ke 2 2 3   # emits\n"
                       "SLIP* Kd 0.7 0.7 0.7\n* Kd 0.25 0.25 0.25\n";
    materials_t *m;
    rb_err_t err;
    ASSERT_EQ(materials_parse_mem(text, strlen(text), "m.txt", &m, &err), 0);
    ASSERT_EQ(m->n, 4);
    vec3_t kd, ke;
    ASSERT_EQ(materials_lookup(m, "*water1", &kd, &ke), 0);
    ASSERT_NEAR(kd.z, 0.3, 0);
    ASSERT_EQ(materials_lookup(m, "SKY4", &kd, &ke), 1);
    ASSERT_NEAR(ke.z, 3, 0);
    ASSERT_EQ(materials_lookup(m, "slipside", &kd, &ke), 2);
    ASSERT_EQ(materials_lookup(m, "other", &kd, &ke), 3);
    ASSERT_EQ(materials_lookup(NULL, "other", &kd, &ke), -1);
    ASSERT_NEAR(kd.x, 0.5, 0);
    materials_free(m);
    ASSERT(materials_match("a*b*c", "aXXbYYc"));
    ASSERT(!materials_match("a*b*c", "aXXbYY"));
    ASSERT(materials_match("**", ""));
    static const struct {
        const char *text, *want;
    } bad[] = {
        {"x Kd 1 1\n", "m.txt:1:"},
        {"\nx Kd 1 1 2\n", "m.txt:2:"},
        {"x Kd 1 1 1 Ke 1\n", "m.txt:1:"},
        {"x Kd 1 1 1 Kx 1 1 1\n", "m.txt:1:"},
        {"x Ka 1 1 1\n", "m.txt:1:"},
        {"x Kd -1 1 1\n", "m.txt:1:"},
    };
    for (size_t i = 0; i < RB_COUNTOF(bad); i++) {
        err.msg[0] = 0;
        ASSERT(materials_parse_mem(bad[i].text, strlen(bad[i].text), "m.txt", &m, &err) < 0);
        ASSERT(strstr(err.msg, bad[i].want));
    }
}

/* ---- lights ------------------------------------------------------------------------- */

TEST(map_light_entities)
{
    const char *text = "{\n\"classname\" \"worldspawn\"\n}\n"
                       "{\n\"classname\" \"light\"\n\"origin\" \"0 0 0\"\n}\n"
                       "{\n\"classname\" \"light_fluoro\"\n\"origin\" \"1 2 3\"\n\"light\" \"200\"\n\"_color\" "
                       "\"255 128 0\"\n\"delay\" \"2\"\n}\n"
                       "{\n\"classname\" \"light_globe\"\n\"origin\" \"0 0 0\"\n\"delay\" \"1\"\n\"wait\" \"2\"\n"
                       "\"mangle\" \"90 -90 0\"\n\"_cone\" \"60\"\n}\n"
                       "{\n\"classname\" \"light\"\n\"origin\" \"0 0 100\"\n\"target\" \"t1\"\n\"delay\" \"3\"\n}\n"
                       "{\n\"classname\" \"info_null\"\n\"targetname\" \"t1\"\n\"origin\" \"100 0 100\"\n}\n";
    map_t *m;
    rb_err_t err;
    ASSERT_EQ(map_parse_mem(text, strlen(text), "t.map", &m, &err), 0);
    scene_t *s = scene_new();
    /* No brushes: loading fails as empty, but the lights are there. */
    ASSERT_EQ(map_to_scene(s, m, NULL, &err), RB_EEMPTY);
    map_free(m);
    ASSERT_EQ(s->nlights, 4);
    const scene_light_t *l = s->lights;
    /* Defaults: 300, linear, range 300 / wait 1. */
    ASSERT_EQ(l[0].falloff, SCENE_FALLOFF_LINEAR);
    ASSERT_NEAR(l[0].intensity.x, M_PI * 128 * 300, 1e-6);
    ASSERT_NEAR(l[0].range, 300, 0);
    /* Colour 0-255 read as 1, 0.502, 0. */
    ASSERT_EQ(l[1].falloff, SCENE_FALLOFF_INVERSE_SQUARE);
    ASSERT_NEAR(l[1].intensity.x, M_PI * 128 * 200, 1e-6);
    ASSERT_NEAR(l[1].intensity.y, M_PI * 128 * 200 * 128 / 255, 1e-6);
    ASSERT_NEAR(l[1].intensity.z, 0, 0);
    /* mangle yaw 90 pitch -90: straight down; cone 60: half angle 30. */
    ASSERT_EQ(l[2].falloff, SCENE_FALLOFF_INVERSE);
    ASSERT_NEAR(l[2].spot_dir.z, -1, 1e-12);
    ASSERT_NEAR(l[2].spot_cos, cos(M_PI / 6), 1e-12);
    /* target: towards +x. */
    ASSERT_EQ(l[3].falloff, SCENE_FALLOFF_NONE);
    ASSERT_NEAR(l[3].spot_dir.x, 1, 1e-12);
    scene_free(s);
    /* A delay far past int's range (found by fuzzing: converting it was
     * undefined) or fractional past the known ones: the default, warned. */
    static const char *const odd[] = {"3333333333333333333333333333333333333333333333333331", "-1e300", "15.5"};
    for (size_t i = 0; i < RB_COUNTOF(odd); i++) {
        char t[512];
        snprintf(t, sizeof t, "{\n\"classname\" \"worldspawn\"\n}\n{\n\"classname\" \"light\"\n\"origin\" \"0 0 0\"\n"
                 "\"delay\" \"%s\"\n}\n", odd[i]);
        ASSERT_EQ(map_parse_mem(t, strlen(t), "t.map", &m, &err), 0);
        s = scene_new();
        ASSERT_EQ(map_to_scene(s, m, NULL, &err), RB_EEMPTY);
        map_free(m);
        ASSERT_EQ(s->nlights, 1);
        ASSERT_EQ(s->lights[0].falloff, SCENE_FALLOFF_INVERSE_SQUARE);
        ASSERT(fx_has_warning(s, "not supported, using inverse-square"));
        scene_free(s);
    }
}

/* A light 2 above a 16 x 16 floor in the void; each patch's radiance
 * against rho / pi x E at its centre, E from the closed form of each
 * falloff: I cos / d^2 (inverse square), I cos / ref^2 (1 - d / range)
 * (linear), I cos / (ref d) (inverse), I cos / ref^2 (none). */
TEST(map_falloff_over_a_plane)
{
    for (int fo = 0; fo < 5; fo++) {
        scene_t *s = scene_new();
        int mat = scene_add_material(s, "floor", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
        vec3_t q[4] = {{-8, -8, 0}, {8, -8, 0}, {8, 8, 0}, {-8, 8, 0}};
        ASSERT_EQ(scene_add_face(s, q, 4, mat, 0), 1);
        scene_light_t L = {0};
        L.pos = v3(0.3, -0.2, 2);
        L.intensity = v3(10, 10, 10);
        L.falloff = fo == 4 ? SCENE_FALLOFF_INVERSE_SQUARE : fo;
        L.ref = fo ? 1.5 : 0;
        L.range = 5;
        if (fo == 4) { /* a spot straight down, half angle 45 degrees */
            L.spot_dir = v3(0, 0, -1);
            L.spot_cos = L.spot_soft_cos = M_SQRT1_2;
        }
        ASSERT_EQ(scene_add_light_full(s, &L), 0);
        rb_err_t err;
        ASSERT_EQ(scene_finish(s, &err), 0);
        bake_t *k = fx_bake(s, 0.25, 0, BAKE_READY);
        const patch_set_t *ps = k->patches;
        const rad_scene_t *rs = k->rs;
        rad_state_t *st = rad_state_new(rs);
        rad_opts_t o = rad_opts_default();
        o.no_pvs = 1;
        ASSERT(rad_solve(rs, st, &o, NULL, NULL) >= 0);
        double worst = 0;
        int lit = 0, dark = 0;
        for (int i = 0; i < ps->n; i++) {
            vec3_t c = ps->p[i].c, dv = v3_sub(c, L.pos);
            double d = v3_len(dv), cs = 2 / d, E;
            switch (fo) {
            case 1: E = 10 * cs / (1.5 * 1.5) * fmax(0, 1 - d / 5); break;
            case 2: E = 10 * cs / (1.5 * d); break;
            case 3: E = 10 * cs / (1.5 * 1.5); break;
            default: E = 10 * cs / (d * d); break;
            }
            if (fo == 4) {
                double ang = acos(2 / d);
                if (fabs(ang - M_PI / 4) < 0.02)
                    continue; /* patches straddling the cone's edge */
                if (ang > M_PI / 4)
                    E = 0;
            }
            double want = 0.5 / M_PI * E, got = st->radiance[i].x;
            if (want == 0) {
                dark++;
                ASSERT_EQ(got, 0);
                continue;
            }
            lit++;
            worst = fmax(worst, fabs(got / want - 1));
        }
        fprintf(stderr, "falloff %d: %d lit, %d dark patches, worst relative error %.2e\n", fo, lit, dark, worst);
        ASSERT(worst < 0.01);
        ASSERT(lit > 150);
        ASSERT(fo == 1 || fo == 4 ? dark > 100 : dark == 0);
        rad_state_free(st);
        bake_free(k); /* and s */
    }
}

/* ---- the real levels ------------------------------------------------------------- */

/* Lights of a .map counted by a plain text scan (an independent reading
 * of the file): entities whose classname starts with "light", less the
 * surface-light templates (a "_surface" key), plus worldspawn's sun
 * ("_sunlight"; its sky faces let it in in these maps). Entity and brush
 * braces stand alone on their lines in these files. */
static int t_count_lights(const char *path)
{
    FILE *f = fopen(path, "r");
    ASSERT(f);
    char line[4096];
    int n = 0, depth = 0, light = 0, surface = 0;
    while (fgets(line, sizeof line, f)) {
        if (line[0] == '{') {
            if (depth++ == 0)
                light = surface = 0;
            continue;
        }
        if (line[0] == '}') {
            if (--depth == 0)
                n += light && !surface;
            continue;
        }
        const char *p = strstr(line, "\"classname\"");
        if (p && depth == 1) {
            p = strchr(p + 11, '"');
            light = p && !strncmp(p + 1, "light", 5);
        }
        surface |= depth == 1 && strstr(line, "\"_surface\"") != NULL;
        n += depth == 1 && strstr(line, "\"_sunlight\"") != NULL; /* worldspawn's sun */
    }
    fclose(f);
    return n;
}

TEST(map_real_levels)
{
    static const struct {
        const char *name;
        int sealed;
    } maps[] = {
        {"E1M1-edited-ents", 1},
        {"deprecated_bouncecolorscaletest", 1},
        {"deprecated_light_near_wall", 1},
        {"deprecated_nobounce", 1},
        {"deprecated_testminlight", 0},
        {"deprecated_testsurfacelight", 1},
        {"q1_cube", 0},
        {"q1_cubes", 0},
        {"q1_light_bounce_noshadow", 1},
        {"q1_light_sun_artifact", 1},
        {"q1_sunlight", 1},
        {"q1_surflight_minlight", 1},
    };
    for (size_t i = 0; i < RB_COUNTOF(maps); i++) {
        char rel[256];
        snprintf(rel, sizeof rel, "scenes/quake/%s.map", maps[i].name);
        const char *path = test_path(rel);
        int want_lights = t_count_lights(path);
        scene_t *s = scene_new();
        rb_err_t err = {{0}};
        map_info_t info = {0};
        map_opts_t o = {.info = &info};
        int rc = map_load(s, path, &o, &err);
        if ((rc == 0) != maps[i].sealed)
            fprintf(stderr, "%s: rc %d: %s\n", maps[i].name, rc, err.msg);
        ASSERT_EQ(rc == 0, maps[i].sealed);
        ASSERT_EQ(info.leaked, !maps[i].sealed);
        if (rc == 0) {
            ASSERT_EQ(scene_finish(s, &err), 0);
            ASSERT_EQ(info.brushes_invalid, 0);
            ASSERT(info.faces_outside > 0);
            ASSERT_EQ(s->nlights, want_lights);
            /* every polygon lies within the brushes' extent */
            for (int k = 0; k < s->nverts; k++)
                ASSERT(fabs(s->verts[k].x) < 65536 && fabs(s->verts[k].y) < 65536 && fabs(s->verts[k].z) < 65536);
        } else {
            ASSERT(strstr(err.msg, "leak"));
        }
        map_info_free(&info);
        scene_free(s);
    }
}

/* ---- the command line ----------------------------------------------------------------- */

static void t_write_file(const char *path, const char *text)
{
    FILE *f = fopen(path, "w");
    ASSERT(f);
    ASSERT(fputs(text, f) >= 0);
    ASSERT(fclose(f) == 0);
}

TEST(map_cli_inspect_and_leak)
{
    char dir[1024], path[1200], cmd[4096], pts[1200];
    snprintf(dir, sizeof dir, "%s", test_tmpdir());
    /* inspect lists the door it left out; with --entities it is in */
    char *text = t_two_rooms();
    snprintf(path, sizeof path, "%s/rooms.map", dir);
    t_write_file(path, text);
    free(text);
    char *out = NULL;
    snprintf(cmd, sizeof cmd, "%s inspect %s", test_bin("radbake"), path);
    ASSERT_EQ(test_run(cmd, &out), 0);
    ASSERT(strstr(out, "left out     1 brush entities"));
    ASSERT(strstr(out, "func_door"));
    free(out);
    snprintf(cmd, sizeof cmd, "%s inspect %s --entities --json", test_bin("radbake"), path);
    ASSERT_EQ(test_run(cmd, &out), 0);
    ASSERT(strstr(out, "\"left_out_total\": 0"));
    free(out);
    /* a leaking room: bake refuses (exit 1) naming file:line, the pointfile
     * is written beside the map; --allow-leak bakes */
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    t_room(&b, v3(0, 0, 0), v3(128, 128, 96), 16, 1);
    t_add(&b, "}\n{\n\"classname\" \"light\"\n\"origin\" \"64 64 48\"\n\"delay\" \"2\"\n}\n");
    snprintf(path, sizeof path, "%s/leaky.map", dir);
    t_write_file(path, b.p);
    free(b.p);
    snprintf(cmd, sizeof cmd, "%s bake %s -o %s/out --quiet", test_bin("radbake"), path, dir);
    ASSERT_EQ(test_run(cmd, &out), 1);
    ASSERT(strstr(out, "leaky.map:"));
    ASSERT(strstr(out, "leak"));
    free(out);
    snprintf(pts, sizeof pts, "%s/leaky.pts", dir);
    ASSERT(access(pts, R_OK) == 0);
    snprintf(cmd, sizeof cmd, "%s bake %s -o %s/out --quiet --allow-leak --patch-size 32", test_bin("radbake"), path,
             dir);
    ASSERT_EQ(test_run(cmd, &out), 0);
    free(out);
    snprintf(pts, sizeof pts, "%s/out/report.json", dir);
    ASSERT(access(pts, R_OK) == 0);
    /* a malformed materials file: exit 1, file:line */
    snprintf(pts, sizeof pts, "%s/bad.mat", dir);
    t_write_file(pts, "* Kd 0.5 0.5\n");
    snprintf(cmd, sizeof cmd, "%s inspect %s --materials %s", test_bin("radbake"), path, pts);
    ASSERT_EQ(test_run(cmd, &out), 1);
    ASSERT(strstr(out, "bad.mat:1:"));
    free(out);
}

TEST(map_surface_light_template)
{
    /* A sealed room with a glowing block inside; the template light sits
     * far outside the room, as editors park them: no leak, no point light,
     * the block's texture emits color x L / 128. */
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    t_room(&b, v3(0, 0, 0), v3(256, 256, 128), 16, 0);
    t_box(&b, v3(96, 96, 0), v3(160, 160, 32), "glow");
    t_add(&b, "}\n{\n\"classname\" \"light\"\n\"origin\" \"-5000 0 0\"\n\"_surface\" \"GLOW\"\n\"light\" \"64\"\n"
              "\"_color\" \"1 0.5 0\"\n}\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"32 32 64\"\n}\n");
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(t_load(s, b.p, NULL, &err), 0);
    ASSERT_EQ(s->nlights, 0);
    int g = scene_find_material(s, "glow");
    ASSERT(g >= 0);
    ASSERT_NEAR(s->mats[g].ke.x, 64.0 / 128, 1e-12);
    ASSERT_NEAR(s->mats[g].ke.y, 32.0 / 128, 1e-12);
    ASSERT_NEAR(s->mats[g].ke.z, 0, 0);
    ASSERT_NEAR(s->mats[scene_find_material(s, "wall")].ke.x, 0, 0);
    /* The materials file's Ke wins. */
    scene_free(s);
    materials_t *mt;
    ASSERT_EQ(materials_parse_mem("glow Kd 0.5 0.5 0.5 Ke 3 3 3\n", 29, "m", &mt, &err), 0);
    map_opts_t o = {.materials = mt};
    s = scene_new();
    ASSERT_EQ(t_load(s, b.p, &o, &err), 0);
    ASSERT_NEAR(s->mats[scene_find_material(s, "glow")].ke.x, 3, 0);
    scene_free(s);
    materials_free(mt);
    free(b.p);
}

TEST(map_csg_liquids)
{
    /* Two water boxes side by side are one pool: 2 x 1 x 1, area 10. A
     * solid unit cube half in the water keeps all its faces (the water
     * hides nothing) and takes its volume out of the pool: the pool
     * [0,2]x[0,1]x[0,1] minus the cube [1.5,2.5]x[0,1]x[0,1] keeps 1.5 x 1 x 1
     * of water, whose surface is its -x end and four 1.5 x 1 sides: 7 (its
     * +x end is the cube's face). Where the water's sides lie on the
     * cube's, the cube's face wins although the water came first. */
    brush_set_t set;
    brush_set_init(&set, 1e-6);
    char why[128];
    plane_t pl[6];
    t_box_planes(v3(0, 0, 0), v3(1, 1, 1), pl);
    ASSERT_EQ(brush_add(&set, pl, NULL, NULL, 6, 0, 0, why, sizeof why), 0);
    t_box_planes(v3(1, 0, 0), v3(2, 1, 1), pl);
    ASSERT_EQ(brush_add(&set, pl, NULL, NULL, 6, 1, 0, why, sizeof why), 1);
    brush_piece_t *p;
    int np = brush_csg(&set, &p);
    double area = 0;
    for (int i = 0; i < np; i++)
        area += winding_area(p[i].w);
    ASSERT_NEAR(area, 10, 1e-9);
    brush_pieces_free(p, np);
    t_box_planes(v3(1.5, 0, 0), v3(2.5, 1, 1), pl);
    ASSERT_EQ(brush_add(&set, pl, NULL, NULL, 6, 2, 1, why, sizeof why), 2);
    np = brush_csg(&set, &p);
    double water = 0, solid = 0;
    for (int i = 0; i < np; i++)
        *(set.b[p[i].brush].hides ? &solid : &water) += winding_area(p[i].w);
    ASSERT_NEAR(water, 7, 1e-9);
    ASSERT_NEAR(solid, 6, 1e-9);
    brush_pieces_free(p, np);
    brush_set_free(&set);
}

/* A sun 30 degrees off vertical over an 8 x 8 floor under a 4 x 4 sky
 * opening at height 4: a floor point p is lit iff the ray from p against
 * the sun's direction meets the opening, |p.x - 4 tan 30| < 2 and |p.y| < 2,
 * and then gets E cos 30 (radiance rho / pi of that). */
TEST(map_sun_through_the_sky)
{
    scene_t *s = scene_new();
    int floor = scene_add_material(s, "floor", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    int sky = scene_add_material(s, "sky1", v3(0, 0, 0), v3(0, 0, 0));
    s->mats[sky].sky = 1;
    vec3_t f[4] = {{-4, -4, 0}, {4, -4, 0}, {4, 4, 0}, {-4, 4, 0}};
    vec3_t k[4] = {{-2, -2, 4}, {-2, 2, 4}, {2, 2, 4}, {2, -2, 4}}; /* facing down */
    ASSERT_EQ(scene_add_face(s, f, 4, floor, 0), 1);
    ASSERT_EQ(scene_add_face(s, k, 4, sky, 0), 1);
    double a = M_PI / 6, E = 3;
    scene_light_t L = {0};
    L.falloff = SCENE_LIGHT_SUN;
    L.spot_dir = v3(sin(a), 0, -cos(a));
    L.sun_e = v3(E, E, E);
    L.intensity = v3_scale(L.sun_e, 16 * cos(a) / (4 * M_PI));
    L.pos = v3(0, 0, 2);
    ASSERT_EQ(scene_add_light_full(s, &L), 0);
    rb_err_t err;
    ASSERT_EQ(scene_finish(s, &err), 0);
    bake_t *bk = fx_bake(s, 0.25, 0, BAKE_READY);
    const patch_set_t *ps = bk->patches;
    const rad_scene_t *rs = bk->rs;
    rad_state_t *st = rad_state_new(rs);
    rad_opts_t o = rad_opts_default();
    o.no_pvs = 1;
    ASSERT(rad_solve(rs, st, &o, NULL, NULL) >= 0);
    int lit = 0, dark = 0;
    double want = 0.5 / M_PI * E * cos(a), xc = 4 * tan(a);
    for (int i = 0; i < ps->n; i++) {
        vec3_t c = ps->p[i].c;
        if (c.z > 1)
            continue; /* the sky */
        double dx = fabs(c.x - xc), dy = fabs(c.y);
        if (fabs(dx - 2) < 0.2 || fabs(dy - 2) < 0.2)
            continue; /* patches across the edge of the light */
        if (dx < 2 && dy < 2) {
            lit++;
            ASSERT_NEAR(st->radiance[i].x, want, 1e-9 * want);
        } else {
            dark++;
            ASSERT_EQ(st->radiance[i].x, 0);
        }
    }
    ASSERT(lit > 100 && dark > 300);
    rad_state_free(st);
    bake_free(bk); /* and s */

    /* From a map: worldspawn's _sunlight and a "_sun" light entity. */
    const char *path = test_path("scenes/quake/q1_sunlight.map");
    s = scene_new();
    ASSERT_EQ(map_load(s, path, NULL, &err), 0);
    int suns = 0;
    for (int i = 0; i < s->nlights; i++)
        if (s->lights[i].falloff == SCENE_LIGHT_SUN) {
            suns++;
            /* _sun_mangle 0 -80 0: pitch -80 (down); _sunlight 100 */
            ASSERT_NEAR(s->lights[i].spot_dir.z, -sin(80 * M_PI / 180), 1e-12);
            ASSERT_NEAR(s->lights[i].sun_e.x, M_PI * 100 / 128, 1e-12);
        }
    ASSERT_EQ(suns, 1);
    ASSERT(s->mats[scene_find_material(s, "sky3")].sky);
    scene_free(s);
}

/* A real level, sealed, lit by one physical ("delay" "2") light: a closed
 * level catches all 4 pi I it emits, so escaped is ~0 (the area method's
 * estimates over- and under-count a little); the default light value 300
 * gives I = 128 pi 300. */
TEST(map_real_level_closed_energy)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    ASSERT_EQ(map_load(s, test_path("scenes/quake/q1_light_bounce_noshadow.map"), NULL, &err), 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    ASSERT_EQ(s->nlights, 1);
    ASSERT_EQ(s->lights[0].falloff, SCENE_FALLOFF_INVERSE_SQUARE);
    ASSERT_NEAR(s->lights[0].intensity.x, 128 * M_PI * 300, 1e-6);
    bake_t *k = fx_bake(s, 2 * patch_default_size(s), 1, BAKE_READY);
    const rad_scene_t *rs = k->rs;
    rad_state_t *st = rad_state_new(rs);
    rad_opts_t o = rad_opts_default();
    o.threshold = 1e-2;
    ASSERT_EQ(rad_solve(rs, st, &o, NULL, NULL), RAD_CONVERGED);
    ASSERT(fabs(st->escaped.x) < 0.01 * st->emitted.x);
    ASSERT_NEAR(st->emitted.x, 4 * M_PI * 128 * M_PI * 300, 1e-3);
    rad_state_free(st);
    bake_free(k); /* and s */
}

TEST(map_flood_passes_through_water)
{
    /* A sealed room half full of water, the only entity above it: the
     * floor under the water is inside the level (the flood passes through
     * liquids), and the water's surface shows from both sides. Area by
     * hand: the room's inside, 2 x 256^2 + 4 x 256 x 128, plus the
     * surface twice, 2 x 256^2; the water's other faces lie on walls. */
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    t_room(&b, v3(0, 0, 0), v3(256, 256, 128), 16, 0);
    t_box(&b, v3(0, 0, 0), v3(256, 256, 64), "*water1");
    t_add(&b, "}\n{\n\"classname\" \"light\"\n\"origin\" \"128 128 100\"\n}\n");
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(t_load(s, b.p, NULL, &err), 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    ASSERT_NEAR(scene_area(s), 4 * 256.0 * 256 + 4 * 256.0 * 128, 1e-6);
    int floor = 0, up = 0, down = 0;
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *P = &s->polys[i];
        double z = s->verts[P->first].z;
        floor += fabs(z) < 1e-9 && P->plane.n.z > 0.5;
        up += !strcmp(s->mats[P->material].name, "*water1") && P->plane.n.z > 0.5;
        down += !strcmp(s->mats[P->material].name, "*water1") && P->plane.n.z < -0.5;
    }
    ASSERT(floor > 0 && up > 0 && down > 0);
    scene_free(s);
    free(b.p);
}

/* The preview looks from where the player starts: info_player_start's
 * origin, 22 units up (Quake's eye height), along its yaw. */
TEST(map_player_start_is_the_view)
{
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    t_room(&b, v3(0, 0, 0), v3(256, 256, 128), 16, 0);
    t_add(&b, "}\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"64 32 24\"\n\"angle\" \"90\"\n}\n");
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(t_load(s, b.p, NULL, &err), 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    ASSERT(s->has_view);
    ASSERT_NEAR(s->view_pos.x, 64, 1e-12);
    ASSERT_NEAR(s->view_pos.y, 32, 1e-12);
    ASSERT_NEAR(s->view_pos.z, 46, 1e-12);
    ASSERT_NEAR(s->view_dir.x, 0, 1e-12);
    ASSERT_NEAR(s->view_dir.y, 1, 1e-12);
    ASSERT_NEAR(s->view_dir.z, 0, 1e-12);
    preview_camera_t cam;
    preview_default_camera(s, NULL, 50, 4.0 / 3, &cam);
    ASSERT(cam.pos.x == 64 && cam.pos.y == 32 && cam.pos.z == 46);
    ASSERT(cam.target.y > cam.pos.y && cam.target.x == cam.pos.x);
    scene_free(s);
    free(b.p);
}

/* Worldspawn's _sunlight2 (the sky dome) makes every sky material emit
 * _sunlight2_color x value / 128 (docs/map.md; the luxel phase lights it
 * as an area emitter: test-luxel.c luxel_sky_dome_soft_shadow), and no
 * other material; 0..255 colours are scaled to 0..1. */
TEST(map_sky_dome_is_the_sky_emission)
{
    t_buf_t b = {0};
    t_add(&b, "{\n\"classname\" \"worldspawn\"\n\"_sunlight2\" \"64\"\n\"_sunlight2_color\" \"255 128 0\"\n");
    t_box(&b, v3(0, 0, 0), v3(256, 256, 16), "floor");
    t_box(&b, v3(0, 0, 240), v3(256, 256, 256), "sky4");
    t_box(&b, v3(0, 0, 16), v3(16, 256, 240), "wall");
    t_box(&b, v3(240, 0, 16), v3(256, 256, 240), "wall");
    t_box(&b, v3(16, 0, 16), v3(240, 16, 240), "wall");
    t_box(&b, v3(16, 240, 16), v3(240, 256, 240), "wall");
    t_add(&b, "}\n");
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    int rc = map_load_mem(s, b.p, b.n, "dome.map", NULL, &err);
    if (rc != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    int skies = 0;
    for (int i = 0; i < s->nmats; i++) {
        const scene_material_t *m = &s->mats[i];
        if (m->sky) {
            skies++;
            ASSERT_NEAR(m->ke.x, 64.0 / 128, 1e-12);
            ASSERT_NEAR(m->ke.y, 64.0 / 128 * 128 / 255, 1e-12);
            ASSERT_NEAR(m->ke.z, 0, 1e-12);
        } else {
            ASSERT(m->ke.x == 0 && m->ke.y == 0 && m->ke.z == 0);
        }
    }
    ASSERT_EQ(skies, 1);
    scene_free(s);
    free(b.p);
}
