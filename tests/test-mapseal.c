/*
 * test-mapseal.c - a .map level is sealed or leaks as qbsp says it does.
 *
 * The real levels of scenes/quake/ against qbsp's own verdict: where the
 * level's compile is at hand (tests/data/bsp/NAME.unlit.bsp), the file
 * says it -- qbsp fills the outside of a sealed level with solid, so a
 * point beyond every corner of the world model lies in a solid leaf, and
 * in an empty one if it leaked; for the rest, the data's README (only
 * q1_cube, q1_cubes and deprecated_testminlight leak). Then qbsp's rules
 * one by one on small levels written here: an entity inside a solid
 * brush, on the floor, or at (0 0 0) occupies nothing; nodraw and skip
 * sides seal; Quake 2 contents (window, mist, water, clip, detail,
 * translucent, hint, areaportal) seal or not as in qbsp3; a SURF_LIGHT
 * side emits its value as qrad3 lights it; a room of non-axial brushes
 * far from the origin, whose faces meant to be coplanar are not quite,
 * is sealed and its inside is empty space in the final tree.
 */
#include <dirent.h>
#include <stdarg.h>
#include <string.h>
#include <unistd.h>

#include "bsp.h"
#include "bspfile.h"
#include "map.h"
#include "mapscene.h"
#include "materials.h"
#include "portal.h"
#include "scene.h"
#include "test.h"

/* ---- qbsp's verdict ------------------------------------------------------------ */

/* 1 sealed, 0 leaked, -1 no compile at hand: from the compiled level's
 * leaves beyond the eight corners of its world model. */
static int ms_compiled_verdict(const char *name)
{
    char rel[320];
    snprintf(rel, sizeof rel, "tests/data/bsp/%s.unlit.bsp", name);
    const char *path = test_path(rel);
    if (access(path, R_OK) != 0)
        return -1;
    bspfile_t *f;
    rb_err_t err;
    ASSERT_EQ(bspfile_load(path, &f, &err), 0);
    vec3_t lo = f->models[0].mins, hi = f->models[0].maxs;
    int solid = 0;
    for (int i = 0; i < 8; i++) {
        vec3_t p = v3(i & 1 ? hi.x + 64 : lo.x - 64, i & 2 ? hi.y + 64 : lo.y - 64, i & 4 ? hi.z + 64 : lo.z - 64);
        int c = f->leafs[bspfile_point_leaf(f, p)].contents;
        solid += f->format == BSPFILE_IBSP38 ? (c & 1) != 0 : c == -2; /* CONTENTS_SOLID */
    }
    bspfile_free(f);
    ASSERT(solid == 0 || solid == 8); /* filled all round, or not at all */
    return solid == 8;
}

TEST(mapseal_verdicts_equal_qbsp)
{
    /* What qbsp said of the levels it compiled without the file being here
     * (scenes/quake/README.md, the data's README). */
    static const char *const leak_documented[] = {"q1_cube", "q1_cubes", "deprecated_testminlight"};
    DIR *d = opendir(test_path("scenes/quake"));
    ASSERT(d);
    int maps = 0, from_file = 0;
    struct dirent *de;
    while ((de = readdir(d))) {
        size_t n = strlen(de->d_name);
        if (n < 5 || strcmp(de->d_name + n - 4, ".map"))
            continue;
        char name[256], rel[300];
        snprintf(name, sizeof name, "%.*s", (int)(n - 4), de->d_name);
        int sealed = ms_compiled_verdict(name);
        from_file += sealed >= 0;
        int documented = 1;
        for (size_t i = 0; i < RB_COUNTOF(leak_documented); i++)
            documented &= strcmp(name, leak_documented[i]) != 0;
        if (sealed < 0)
            sealed = documented;
        else
            ASSERT_EQ(sealed, documented); /* the file and the README agree */
        snprintf(rel, sizeof rel, "scenes/quake/%s", de->d_name);
        scene_t *s = scene_new();
        rb_err_t err = {{0}};
        map_info_t info = {0};
        map_opts_t o = {.info = &info};
        int rc = map_load(s, test_path(rel), &o, &err);
        if ((rc == 0) != sealed)
            fprintf(stderr, "%s: qbsp says %s, radbake: %s\n", name, sealed ? "sealed" : "leaks",
                    rc ? err.msg : "sealed");
        ASSERT_EQ(rc == 0, sealed);
        ASSERT_EQ(info.leaked, !sealed);
        if (!sealed)
            ASSERT(strstr(err.msg, "leak: the outside is reachable from entity"));
        else
            ASSERT(info.faces_outside > 0);
        map_info_free(&info);
        scene_free(s);
        maps++;
    }
    closedir(d);
    ASSERT(maps >= 13);     /* the 12 Quake levels and q2_base1 */
    ASSERT(from_file >= 8); /* the compiled ones, q2_base1 among them */
}

/* ---- small levels ---------------------------------------------------------------- */

typedef struct ms_buf {
    char *p;
    size_t n, cap;
} ms_buf_t;

static void ms_add(ms_buf_t *b, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static void ms_add(ms_buf_t *b, const char *fmt, ...)
{
    va_list ap;
    va_start(ap, fmt);
    int k = vsnprintf(NULL, 0, fmt, ap);
    va_end(ap);
    if (b->n + (size_t)k + 1 > b->cap) {
        b->cap = (b->n + (size_t)k + 1) * 2;
        b->p = realloc(b->p, b->cap);
        ASSERT(b->p);
    }
    va_start(ap, fmt);
    vsnprintf(b->p + b->n, b->cap - b->n, fmt, ap);
    va_end(ap);
    b->n += (size_t)k;
}

/* An axial box brush; side[k] (k = 2 axis + (0 min, 1 max)) is what follows
 * the three points: texture, projection and any Quake 2 fields. */
static void ms_box(ms_buf_t *b, vec3_t lo, vec3_t hi, const char *const side[6])
{
    ms_add(b, "{\n");
    for (int a = 0; a < 3; a++)
        for (int s = 0; s < 2; s++) {
            double q[3] = {lo.x, lo.y, lo.z};
            if (s)
                q[a] = v3_comp(hi, a);
            double u[3] = {0, 0, 0}, v[3] = {0, 0, 0};
            u[(a + 1) % 3] = 16;
            v[(a + 2) % 3] = 16;
            if (!s) {
                double t[3];
                memcpy(t, u, sizeof t);
                memcpy(u, v, sizeof t);
                memcpy(v, t, sizeof t);
            }
            ms_add(b, "( %g %g %g ) ( %g %g %g ) ( %g %g %g ) %s\n", q[0] + u[0], q[1] + u[1], q[2] + u[2], q[0], q[1],
                   q[2], q[0] + v[0], q[1] + v[1], q[2] + v[2], side[2 * a + s]);
        }
    ms_add(b, "}\n");
}

/* The room lo..hi closed by six 16-unit slabs; slab k (as ms_box's sides)
 * has every side spec[k], except its side facing the room: inner[k] if
 * given. */
static void ms_room(ms_buf_t *b, vec3_t lo, vec3_t hi, const char *const spec[6], const char *const inner[6])
{
    vec3_t L = v3_sub(lo, v3(16, 16, 16)), H = v3_add(hi, v3(16, 16, 16));
    for (int k = 0; k < 6; k++) {
        int a = k / 2;
        vec3_t l = L, h = H;
        if (k % 2 == 0)
            *(&h.x + a) = v3_comp(lo, a);
        else
            *(&l.x + a) = v3_comp(hi, a);
        const char *side[6];
        for (int i = 0; i < 6; i++)
            side[i] = spec[k];
        if (inner && inner[k])
            side[k ^ 1] = inner[k]; /* the slab's side toward the room */
        ms_box(b, l, h, side);
    }
}

static const char *const ms_solid[6] = {"w 0 0 0 1 1", "w 0 0 0 1 1", "w 0 0 0 1 1",
                                        "w 0 0 0 1 1", "w 0 0 0 1 1", "w 0 0 0 1 1"};

static int ms_load(scene_t *s, const char *text, map_info_t *info, int allow_leak, rb_err_t *err)
{
    map_opts_t o = {.info = info, .allow_leak = allow_leak};
    err->msg[0] = 0;
    return map_load_mem(s, text, strlen(text), "t.map", &o, err);
}

/* Polygons of s lying on the plane n . p = d and facing along n. */
static int ms_polys_on(const scene_t *s, vec3_t n, double d)
{
    int k = 0;
    for (int i = 0; i < s->npolys; i++)
        k += v3_dot(s->polys[i].plane.n, n) > 1 - 1e-9 && fabs(s->polys[i].plane.d - d) < 1e-6;
    return k;
}

static int ms_polys_of(const scene_t *s, const char *material)
{
    int k = 0;
    for (int i = 0; i < s->npolys; i++)
        k += !strcmp(s->mats[s->polys[i].material].name, material);
    return k;
}

TEST(mapseal_entity_in_solid_occupies_nothing)
{
    vec3_t lo = v3(100, 100, 100), hi = v3(356, 292, 228);
    const char *const ents[] = {
        /* in the floor slab, on the floor, and at (0 0 0) in the void:
         * none of them occupies anything; the player start does */
        "{\n\"classname\" \"misc_explobox\"\n\"origin\" \"200 200 92\"\n}\n"
        "{\n\"classname\" \"misc_explobox\"\n\"origin\" \"150 150 100\"\n}\n"
        "{\n\"classname\" \"info_null\"\n\"origin\" \"0 0 0\"\n}\n"
        "{\n\"classname\" \"info_player_start\"\n\"origin\" \"200 200 124\"\n}\n",
        /* only an entity inside a wall: nothing in the open, no filling */
        "{\n\"classname\" \"light\"\n\"origin\" \"92 200 150\"\n}\n",
    };
    for (int c = 0; c < 2; c++) {
        ms_buf_t b = {0};
        ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
        ms_room(&b, lo, hi, ms_solid, NULL);
        ms_add(&b, "}\n%s", ents[c]);
        scene_t *s = scene_new();
        rb_err_t err;
        map_info_t info = {0};
        int rc = ms_load(s, b.p, &info, 0, &err);
        if (rc)
            fprintf(stderr, "%s\n", err.msg);
        ASSERT_EQ(rc, 0);
        ASSERT_EQ(info.leaked, 0);
        if (c == 0) {
            ASSERT(info.faces_outside > 0);
            ASSERT_EQ(s->npolys, 6); /* only the room's six faces are left */
        } else {
            ASSERT_EQ(info.faces_outside, 0); /* nothing told the inside from the outside */
            int said = 0;
            for (int i = 0; i < s->nwarnings; i++)
                said |= strstr(s->warnings[i], "in the open") != NULL;
            ASSERT(said);
        }
        map_info_free(&info);
        scene_free(s);
        free(b.p);
    }
}

TEST(mapseal_nodraw_and_skip_sides_seal)
{
    vec3_t lo = v3(0, 0, 0), hi = v3(256, 192, 128);
    /* -x slab: its face toward the room Quake 2 nodraw; +x: Quake's skip
     * texture; the floor's a sky marked nodraw (drawn: the sky box). */
    const char *const inner[6] = {"w 0 0 0 1 1 0 128 0", "skip 0 0 0 1 1", NULL, NULL, "sky1 0 0 0 1 1 0 132 0", NULL};
    ms_buf_t b = {0};
    ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    ms_room(&b, lo, hi, ms_solid, inner);
    ms_add(&b, "}\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"128 96 40\"\n}\n");
    scene_t *s = scene_new();
    rb_err_t err;
    map_info_t info = {0};
    int rc = ms_load(s, b.p, &info, 0, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT_EQ(ms_polys_on(s, v3(1, 0, 0), 0), 0);     /* the nodraw face is no surface */
    ASSERT_EQ(ms_polys_on(s, v3(-1, 0, 0), -256), 0); /* nor the skip one */
    ASSERT_EQ(ms_polys_on(s, v3(0, 0, 1), 0), 1);     /* the sky is */
    ASSERT_EQ(s->npolys, 4);
    int sky = scene_find_material(s, "sky1");
    ASSERT(sky >= 0 && s->mats[sky].sky);
    map_info_free(&info);
    scene_free(s);
    free(b.p);
}

TEST(mapseal_quake2_contents)
{
    static const struct {
        const char *spec; /* every side of the +x slab */
        int seals, drawn; /* drawn: the slab's face toward the room is a surface */
    } cases[] = {
        {"w 0 0 0 1 1 0 0 0", 1, 1},
        {"w 0 0 0 1 1 1 0 0", 1, 1},          /* CONTENTS_SOLID written out */
        {"w 0 0 0 1 1 134217728 0 0", 1, 1},  /* DETAIL: solid still */
        {"sky 0 0 0 1 1 0 4 0", 1, 1},        /* SURF_SKY */
        {"w 0 0 0 1 1 2 0 0", 0, 1},          /* WINDOW */
        {"w 0 0 0 1 1 0 16 0", 0, 1},         /* TRANS33: a solid turned window */
        {"w 0 0 0 1 1 64 0 0", 0, 1},         /* MIST */
        {"w 0 0 0 1 1 32 0 0", 0, 1},         /* WATER */
        {"w 0 0 0 1 1 8 0 0", 0, 1},          /* LAVA */
        {"w 0 0 0 1 1 65536 0 0", 0, 0},      /* PLAYERCLIP */
        {"w 0 0 0 1 1 131072 0 0", 0, 0},     /* MONSTERCLIP */
        {"w 0 0 0 1 1 16777216 0 0", 0, 0},   /* ORIGIN */
        {"w 0 0 0 1 1 0 256 0", 0, 0},        /* SURF_HINT: no contents */
        {"w 0 0 0 1 1 0 512 0", 0, 0},        /* SURF_SKIP: no contents */
    };
    vec3_t lo = v3(0, 0, 0), hi = v3(256, 192, 128);
    for (size_t c = 0; c < RB_COUNTOF(cases); c++) {
        const char *spec[6];
        for (int k = 0; k < 6; k++)
            spec[k] = k == 1 ? cases[c].spec : ms_solid[k];
        ms_buf_t b = {0};
        ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
        ms_room(&b, lo, hi, spec, NULL);
        ms_add(&b, "}\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"128 96 40\"\n}\n");
        scene_t *s = scene_new();
        rb_err_t err;
        map_info_t info = {0};
        int rc = ms_load(s, b.p, &info, 0, &err);
        if ((rc == 0) != cases[c].seals)
            fprintf(stderr, "case %zu (%s): %s\n", c, cases[c].spec, rc ? err.msg : "sealed");
        ASSERT_EQ(rc == 0, cases[c].seals);
        if (!cases[c].seals) {
            ASSERT(strstr(err.msg, "leak") && strstr(err.msg, "info_player_start"));
            scene_free(s);
            map_info_free(&info);
            s = scene_new();
            ASSERT_EQ(ms_load(s, b.p, &info, 1, &err), 0);
        }
        ASSERT_EQ(ms_polys_on(s, v3(-1, 0, 0), -256) > 0, cases[c].drawn);
        map_info_free(&info);
        scene_free(s);
        free(b.p);
    }
}

TEST(mapseal_areaportal_seals_nothing)
{
    /* A doorway in the +x wall filled by a func_areaportal, as Quake 2
     * levels close their doors' openings: the level leaks through it,
     * with or without --entities (an areaportal is never geometry). */
    vec3_t lo = v3(0, 0, 0), hi = v3(256, 192, 128);
    ms_buf_t b = {0};
    ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    const char *spec[6];
    for (int k = 0; k < 6; k++)
        spec[k] = ms_solid[k];
    vec3_t L = v3_sub(lo, v3(16, 16, 16)), H = v3_add(hi, v3(16, 16, 16));
    for (int k = 0; k < 6; k++)
        if (k != 1) {
            vec3_t l = L, h = H;
            if (k % 2 == 0)
                *(&h.x + k / 2) = v3_comp(lo, k / 2);
            else
                *(&l.x + k / 2) = v3_comp(hi, k / 2);
            ms_box(&b, l, h, spec);
        }
    /* the +x wall around a 64 x 64 doorway at y 64..128, z 0..64 */
    ms_box(&b, v3(256, -16, -16), v3(272, 64, 144), ms_solid);
    ms_box(&b, v3(256, 128, -16), v3(272, 208, 144), ms_solid);
    ms_box(&b, v3(256, 64, 64), v3(272, 128, 144), ms_solid);
    ms_box(&b, v3(256, 64, -16), v3(272, 128, 0), ms_solid);
    ms_add(&b, "}\n{\n\"classname\" \"func_areaportal\"\n");
    ms_box(&b, v3(260, 64, 0), v3(268, 128, 64), ms_solid);
    ms_add(&b, "}\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"128 96 40\"\n}\n");
    for (int entities = 0; entities < 2; entities++) {
        scene_t *s = scene_new();
        rb_err_t err = {{0}};
        map_info_t info = {0};
        map_opts_t o = {.info = &info, .entities = entities};
        ASSERT(map_load_mem(s, b.p, b.n, "t.map", &o, &err) < 0);
        ASSERT(strstr(err.msg, "leak"));
        ASSERT_EQ(info.nleft, 0); /* not listed as a brush entity left out */
        map_info_free(&info);
        scene_free(s);
    }
    free(b.p);
}

TEST(mapseal_window_and_water_inside)
{
    /* A window pane and a water slab across a sealed room: the flood goes
     * through both; the pane's two faces are surfaces seen from one side
     * each, the water's seen from both (four polygons). */
    vec3_t lo = v3(0, 0, 0), hi = v3(256, 192, 128);
    const char *const pane[6] = {"glass 0 0 0 1 1 2 0 0", "glass 0 0 0 1 1 2 0 0", "glass 0 0 0 1 1 2 0 0",
                                 "glass 0 0 0 1 1 2 0 0", "glass 0 0 0 1 1 2 0 0", "glass 0 0 0 1 1 2 0 0"};
    const char *const water[6] = {"wat 0 0 0 1 1 32 8 0", "wat 0 0 0 1 1 32 8 0", "wat 0 0 0 1 1 32 8 0",
                                  "wat 0 0 0 1 1 32 8 0", "wat 0 0 0 1 1 32 8 0", "wat 0 0 0 1 1 32 8 0"};
    ms_buf_t b = {0};
    ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    ms_room(&b, lo, hi, ms_solid, NULL);
    ms_box(&b, v3(100, 0, 0), v3(104, 192, 128), pane);
    ms_box(&b, v3(150, 0, 0), v3(250, 192, 32), water);
    ms_add(&b, "}\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"50 96 40\"\n}\n");
    scene_t *s = scene_new();
    rb_err_t err;
    map_info_t info = {0};
    int rc = ms_load(s, b.p, &info, 0, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT_EQ(ms_polys_of(s, "glass"), 2);
    ASSERT_EQ(ms_polys_on(s, v3(-1, 0, 0), -100), 1);
    ASSERT_EQ(ms_polys_on(s, v3(1, 0, 0), 104), 1);
    ASSERT_EQ(ms_polys_of(s, "wat"), 2 * 3); /* top, and the sides at x 150 and 250, both ways */
    map_info_free(&info);
    scene_free(s);
    free(b.p);
}

TEST(mapseal_surface_light_value)
{
    /* The ceiling's face toward the room: SURF_LIGHT 800. qrad3 sends a
     * patch's value times its texture's colour c (normalised by c's
     * largest channel) as direct light with intensity 0.4 x that x area:
     * Quake brightness B = 0.4 V c (c / max c) A cos cos' / d^2 at d,
     * which is a Lambertian emitter of radiance pi/128 x 0.4 V c (c/max c)
     * in radbake's units (B -> E = pi B / 128). */
    vec3_t lo = v3(0, 0, 0), hi = v3(256, 192, 128);
    const char *const inner[6] = {NULL, NULL, NULL, NULL, NULL, "lamp 0 0 0 1 1 0 1 800"};
    const char *const dark[6] = {NULL, NULL, NULL, NULL, "lamp 0 0 0 1 1 0 1 0", NULL};
    const char *const sky[6] = {NULL, NULL, "sky3 0 0 0 1 1 0 5 300", NULL, NULL, NULL};
    const char *const *inners[3] = {inner, dark, sky};
    ms_buf_t b = {0};
    ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    for (int k = 0; k < 3; k++) /* three rooms side by side */
        ms_room(&b, v3_add(lo, v3(400.0 * k, 0, 0)), v3_add(hi, v3(400.0 * k, 0, 0)), ms_solid, inners[k]);
    ms_add(&b, "}\n");
    for (int k = 0; k < 3; k++)
        ms_add(&b, "{\n\"classname\" \"info_null\"\n\"origin\" \"%g 96 40\"\n}\n", 128 + 400.0 * k);
    for (int pass = 0; pass < 2; pass++) {
        materials_t *mt = NULL;
        rb_err_t err;
        if (pass) {
            const char *rules = "lamp Kd 0.8 0.4 0.2\n";
            ASSERT_EQ(materials_parse_mem(rules, strlen(rules), "m.mat", &mt, &err), 0);
        }
        scene_t *s = scene_new();
        map_info_t info = {0};
        map_opts_t o = {.info = &info, .materials = mt};
        int rc = map_load_mem(s, b.p, b.n, "t.map", &o, &err);
        if (rc)
            fprintf(stderr, "%s\n", err.msg);
        ASSERT_EQ(rc, 0);
        int mi = scene_find_material(s, "lamp@800");
        ASSERT(mi >= 0);
        vec3_t c = pass ? v3(0.8, 0.4, 0.2) : v3(0.5, 0.5, 0.5);
        double top = fmax(c.x, fmax(c.y, c.z)), k = 0.4 * 800 * M_PI / 128 / top;
        ASSERT_NEAR(s->mats[mi].ke.x, k * c.x * c.x, 1e-9);
        ASSERT_NEAR(s->mats[mi].ke.y, k * c.y * c.y, 1e-9);
        ASSERT_NEAR(s->mats[mi].ke.z, k * c.z * c.z, 1e-9);
        ASSERT_EQ(ms_polys_of(s, "lamp@800"), 1);
        /* value 0: no light, the texture's own material */
        int md = scene_find_material(s, "lamp");
        ASSERT(md >= 0 && s->mats[md].ke.x == 0 && s->mats[md].ke.y == 0 && s->mats[md].ke.z == 0);
        /* a lit sky: an opening (Kd 0) that glows with its value, grey */
        int ms = scene_find_material(s, "sky3@300");
        ASSERT(ms >= 0 && s->mats[ms].sky);
        ASSERT_NEAR(s->mats[ms].ke.x, 0.4 * 300 * M_PI / 128 * 0.5, 1e-9);
        ASSERT_EQ(s->mats[ms].kd.x, 0);
        map_info_free(&info);
        scene_free(s);
        materials_free(mt);
    }
    free(b.p);
}

/* ---- non-axial, far from the origin ---------------------------------------------- */

/* A brush of six planes, each through three points rounded to integers
 * as an editor saves them: planes meant to be shared by two brushes come
 * out a little apart. face k of the box lo..hi in the frame (o, R). */
static void ms_rot_box(ms_buf_t *b, vec3_t o, const vec3_t R[3], vec3_t lo, vec3_t hi, int anchor)
{
    ms_add(b, "{\n");
    for (int k = 0; k < 6; k++) {
        int a = k / 2;
        double sgn = k % 2 ? 1 : -1;
        vec3_t n = v3_scale(R[a], sgn), t1 = R[(a + 1) % 3], t2 = v3_cross(n, t1);
        /* a point of the face: its centre, moved along it by anchor */
        double c[3] = {0.5 * (lo.x + hi.x), 0.5 * (lo.y + hi.y), 0.5 * (lo.z + hi.z)};
        c[a] = k % 2 ? v3_comp(hi, a) : v3_comp(lo, a);
        vec3_t q = v3_add(o, v3_add(v3_add(v3_scale(R[0], c[0]), v3_scale(R[1], c[1])), v3_scale(R[2], c[2])));
        q = v3_add(q, v3_scale(t1, 37.0 * anchor));
        vec3_t p[3] = {v3_add(q, v3_scale(t1, 512)), q, v3_add(q, v3_scale(t2, 509))};
        ms_add(b, "( %.0f %.0f %.0f ) ( %.0f %.0f %.0f ) ( %.0f %.0f %.0f ) w 0 0 0 1 1\n", p[0].x, p[0].y, p[0].z,
               p[1].x, p[1].y, p[1].z, p[2].x, p[2].y, p[2].z);
    }
    ms_add(b, "}\n");
}

TEST(mapseal_non_axial_far_from_the_origin)
{
    /* A room turned about two axes at (3000 -2500 1500), each wall two
     * brushes side by side whose faces toward the room are meant to be
     * one plane (each through its own rounded points). qbsp seals it;
     * so must radbake, and in the tree of what is left the room is empty
     * space and the inside of its walls solid. */
    double ay = 0.37, az = 0.61;
    vec3_t R[3];
    for (int i = 0; i < 3; i++) {
        vec3_t e = v3(i == 0, i == 1, i == 2);
        vec3_t r1 = v3(e.x * cos(ay) + e.z * sin(ay), e.y, -e.x * sin(ay) + e.z * cos(ay));
        R[i] = v3(r1.x * cos(az) - r1.y * sin(az), r1.x * sin(az) + r1.y * cos(az), r1.z);
    }
    vec3_t o = v3(3000, -2500, 1500), lo = v3(0, 0, 0), hi = v3(320, 256, 192);
    ms_buf_t b = {0};
    ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
    for (int k = 0; k < 6; k++) {
        int a = k / 2, u = (a + 1) % 3;
        vec3_t l = v3_sub(lo, v3(24, 24, 24)), h = v3_add(hi, v3(24, 24, 24));
        if (k % 2 == 0)
            *(&h.x + a) = v3_comp(lo, a);
        else
            *(&l.x + a) = v3_comp(hi, a);
        /* two halves along u, overlapping by 32 in the middle */
        double mid = 0.5 * (v3_comp(lo, u) + v3_comp(hi, u));
        vec3_t h1 = h, l2 = l;
        *(&h1.x + u) = mid + 16;
        *(&l2.x + u) = mid - 16;
        ms_rot_box(&b, o, R, l, h1, -1);
        ms_rot_box(&b, o, R, l2, h, 1);
    }
    vec3_t centre = v3_add(o, v3_add(v3_add(v3_scale(R[0], 160), v3_scale(R[1], 128)), v3_scale(R[2], 96)));
    ms_add(&b, "}\n{\n\"classname\" \"light\"\n\"origin\" \"%.0f %.0f %.0f\"\n}\n", centre.x, centre.y, centre.z);
    scene_t *s = scene_new();
    rb_err_t err;
    map_info_t info = {0};
    int rc = ms_load(s, b.p, &info, 0, &err);
    if (rc)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
    ASSERT_EQ(info.brushes_invalid, 0);
    ASSERT(info.faces_outside > 0);
    /* what is left is the room's inside (and the small steps where the
     * two halves of a wall do not quite meet): within a unit of the room,
     * none of the walls' outer faces 24 units out */
    double area = 0;
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *P = &s->polys[i];
        for (int k = 0; k < P->n; k++) {
            vec3_t d = v3_sub(s->verts[P->first + k], o);
            for (int a = 0; a < 3; a++) {
                double x = v3_dot(d, R[a]);
                ASSERT(x > v3_comp(lo, a) - 1 && x < v3_comp(hi, a) + 1);
            }
        }
        area += P->area;
    }
    double inner = 2 * (320.0 * 256 + 320.0 * 192 + 256.0 * 192);
    ASSERT_NEAR(area, inner, 0.01 * inner);
    ASSERT_EQ(scene_finish(s, &err), 0);
    bsp_t *t = bsp_build(s, NULL, &err);
    ASSERT(t);
    portal_set_t *ps = portal_build(t, &err);
    ASSERT(ps);
    ASSERT_EQ(t->leaves[bsp_point_leaf(t, centre)].solid, 0);
    /* inside a wall, well away from its faces: solid */
    vec3_t wall = v3_add(o, v3_add(v3_add(v3_scale(R[0], -12), v3_scale(R[1], 100)), v3_scale(R[2], 80)));
    ASSERT_EQ(t->leaves[bsp_point_leaf(t, wall)].solid, 1);
    portal_free(ps);
    bsp_free(t);
    map_info_free(&info);
    scene_free(s);
    free(b.p);
}

TEST(mapseal_q2_base1_tree_agrees_with_qbsp)
{
    /* In the tree of what is left of q2_base1, each point entity is in
     * empty space or in solid as in qbsp's own compile of it (the leaf's
     * contents in tests/data/bsp/q2_base1.unlit.bsp). The seams of its
     * non-axial walls once joined the inside to the inside of the walls
     * and made nearly the whole level solid. */
    char path[4096];
    snprintf(path, sizeof path, "%s", test_path("scenes/quake/q2_base1.map"));
    scene_t *s = scene_new();
    rb_err_t err;
    ASSERT_EQ(map_load(s, path, NULL, &err), 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    bsp_t *t = bsp_build(s, NULL, &err);
    ASSERT(t);
    portal_set_t *ps = portal_build(t, &err);
    ASSERT(ps);
    bspfile_t *f;
    ASSERT_EQ(bspfile_load(test_path("tests/data/bsp/q2_base1.unlit.bsp"), &f, &err), 0);
    map_t *m;
    ASSERT_EQ(map_parse_file(path, &m, &err), 0);
    int n = 0, agree = 0, open = 0;
    for (int e = 1; e < m->nents; e++) {
        double o[3];
        if (m->ents[e].nbrushes || map_numbers(m, e, "origin", o, 3) != 3)
            continue;
        vec3_t p = v3(o[0], o[1], o[2] + 1); /* qbsp's seed point */
        int q = (f->leafs[bspfile_point_leaf(f, p)].contents & 1) != 0; /* CONTENTS_SOLID */
        int r = t->leaves[bsp_point_leaf(t, p)].solid;
        n++;
        agree += q == r;
        open += !q;
    }
    fprintf(stderr, "%d of %d point entities agree (%d in the open in qbsp's tree)\n", agree, n, open);
    ASSERT(open > n / 2);
    ASSERT(agree >= 0.97 * n);
    /* the view: the player start a new game spawns at */
    ASSERT(s->has_view);
    ASSERT_EQ(t->leaves[bsp_point_leaf(t, s->view_pos)].solid, 0);
    map_free(m);
    bspfile_free(f);
    portal_free(ps);
    bsp_free(t);
    scene_free(s);
}

TEST(mapseal_illusionary_detail_seals_nothing)
{
    /* The room's +x wall as a func_detail brush seals (ericw-tools' qbsp
     * merges detail into the world); as func_detail_illusionary it is
     * only seen, and the level leaks through it. */
    static const char *const cls[2] = {"func_detail", "func_detail_illusionary"};
    vec3_t lo = v3(0, 0, 0), hi = v3(256, 192, 128);
    for (int c = 0; c < 2; c++) {
        ms_buf_t b = {0};
        ms_add(&b, "{\n\"classname\" \"worldspawn\"\n");
        vec3_t L = v3_sub(lo, v3(16, 16, 16)), H = v3_add(hi, v3(16, 16, 16));
        for (int k = 0; k < 6; k++) {
            if (k == 1)
                continue;
            vec3_t l = L, h = H;
            if (k % 2 == 0)
                *(&h.x + k / 2) = v3_comp(lo, k / 2);
            else
                *(&l.x + k / 2) = v3_comp(hi, k / 2);
            ms_box(&b, l, h, ms_solid);
        }
        ms_add(&b, "}\n{\n\"classname\" \"%s\"\n", cls[c]);
        ms_box(&b, v3(hi.x, L.y, L.z), H, ms_solid);
        ms_add(&b, "}\n{\n\"classname\" \"info_player_start\"\n\"origin\" \"128 96 40\"\n}\n");
        scene_t *s = scene_new();
        rb_err_t err;
        map_info_t info = {0};
        int rc = ms_load(s, b.p, &info, 1, &err);
        ASSERT_EQ(rc, 0);
        ASSERT_EQ(info.leaked, c);
        ASSERT(ms_polys_on(s, v3(-1, 0, 0), -256) > 0); /* seen either way */
        map_info_free(&info);
        scene_free(s);
        free(b.p);
    }
}
