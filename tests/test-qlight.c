/*
 * test-qlight.c - the light step of a compiled level against closed forms.
 *
 * deprecated_light_near_wall is a closed box with one light (value 300,
 * 0.1 units above the floor) and nothing between it and any wall: with the
 * bounce off, every luxel that lies on its face must read Quake's formula
 * exactly (to the byte's rounding), worked out here from the file's own
 * texture axes, not from the program's grid:
 *     Quake model   B = 0.5 (300 - d) (0.5 + 0.5 cos)     (linear, range 0.5, anglescale 0.5)
 *     physical      B = 300 (128 / d)^2 cos                (inverse-square, Lambert)
 * Styles: the same box with its light made switchable and a second, styled
 * light added (the entities rewritten in memory): the switchable light gets
 * style 32 and a "style" key, its luxels go to the face's second map, and
 * style 0 then holds the other light alone -- each again the closed form.
 */
#include "bspfile.h"
#include "fixtures.h"
#include "qlight.h"
#include "test.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#define QLT_BOX "tests/data/bsp/deprecated_light_near_wall.unlit.bsp"
/* The box's brush model 1 is a trigger: its faces are no surface. */
#define QLT_TRIGGER "{\n\"classname\" \"trigger_multiple\"\n\"model\" \"*1\"\n}\n"

static bspfile_t *qlt_load(const char *path)
{
    bspfile_t *f = NULL;
    rb_err_t err = {{0}};
    int rc = bspfile_load(path, &f, &err);
    if (rc != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(rc == 0 && f);
    return f;
}

/* The world point of luxel (i, j) of face k: on the face's plane, where
 * the texture axes read (texmins + 16 i, texmins + 16 j). Solved here by
 * Gaussian elimination, independently of qlight's grid. */
static vec3_t qlt_luxel_point(const bspfile_t *f, int k, const int tm[2], int i, int j)
{
    const bspfile_face_t *F = &f->faces[k];
    const bspfile_texinfo_t *T = &f->texinfo[F->texinfo];
    const bspfile_plane_t *P = &f->planes[F->plane];
    double A[3][4] = {
        {T->vecs[0][0], T->vecs[0][1], T->vecs[0][2], tm[0] + 16.0 * i - T->vecs[0][3]},
        {T->vecs[1][0], T->vecs[1][1], T->vecs[1][2], tm[1] + 16.0 * j - T->vecs[1][3]},
        {P->n.x, P->n.y, P->n.z, P->d},
    };
    for (int c = 0; c < 3; c++) {
        int piv = c;
        for (int r = c + 1; r < 3; r++)
            if (fabs(A[r][c]) > fabs(A[piv][c]))
                piv = r;
        for (int q = 0; q < 4; q++) {
            double t = A[c][q];
            A[c][q] = A[piv][q];
            A[piv][q] = t;
        }
        for (int r = 0; r < 3; r++) {
            if (r == c)
                continue;
            double m = A[r][c] / A[c][c];
            for (int q = 0; q < 4; q++)
                A[r][q] -= m * A[c][q];
        }
    }
    return v3(A[0][3] / A[0][0], A[1][3] / A[1][1], A[2][3] / A[2][2]);
}

/* Is p on face k, at least margin inside each of its edges? */
static int qlt_inside(const bspfile_t *f, int k, vec3_t p, double margin)
{
    vec3_t pts[64];
    int n = bspfile_face_points(f, k, pts, 64);
    ASSERT(n >= 3);
    vec3_t fn = f->planes[f->faces[k].plane].n;
    if (f->faces[k].side)
        fn = v3_neg(fn);
    int pos = 0, neg = 0;
    for (int i = 0; i < n; i++) {
        vec3_t e = v3_sub(pts[(i + 1) % n], pts[i]);
        vec3_t in = v3_norm(v3_cross(fn, e)); /* one side of the edge, either winding */
        double d = v3_dot(in, v3_sub(p, pts[i]));
        pos += d > margin;
        neg += d < -margin;
    }
    return pos == n || neg == n;
}

typedef double (*qlt_model_fn)(vec3_t p, vec3_t n, vec3_t light, double value);

static double qlt_quake(vec3_t p, vec3_t n, vec3_t light, double value)
{
    vec3_t v = v3_sub(light, p);
    double d = v3_len(v), c = v3_dot(n, v) / d;
    if (c <= 0)
        return 0;
    return 0.5 * fmax(0, value - d) * (0.5 + 0.5 * c);
}

static double qlt_physical(vec3_t p, vec3_t n, vec3_t light, double value)
{
    vec3_t v = v3_sub(light, p);
    double d = v3_len(v), c = v3_dot(n, v) / d;
    if (c <= 0)
        return 0;
    return value * (128 / d) * (128 / d) * c;
}

/* Every luxel of style slot `slot` lying well inside its face against
 * model(light, value); returns how many were compared. */
static int qlt_check(const bspfile_t *f, const qlight_result_t *r, int slot, int style, qlt_model_fn model,
                     vec3_t light, double value, double *worst)
{
    int compared = 0;
    *worst = 0;
    for (int k = 0; k < f->nfaces; k++) {
        if (r->lightofs[k] < 0)
            continue;
        ASSERT(r->styles[k][slot] == style);
        int tm[2], ext[2];
        ASSERT(bspfile_face_extents(f, k, tm, ext, NULL) == 0);
        int w = (ext[0] >> 4) + 1, h = (ext[1] >> 4) + 1;
        vec3_t fn = f->planes[f->faces[k].plane].n;
        if (f->faces[k].side)
            fn = v3_neg(fn);
        for (int j = 0; j < h; j++)
            for (int i = 0; i < w; i++) {
                vec3_t p = qlt_luxel_point(f, k, tm, i, j);
                if (!qlt_inside(f, k, p, 0.5))
                    continue;
                double want = fmin(255, model(p, fn, light, value));
                int got = r->grey[(size_t)r->lightofs[k] + (size_t)slot * w * h + (size_t)(j * w + i)];
                double e = fabs(got - want);
                /* the byte's rounding, and 1% for the luxel's lift off the face */
                if (e > 0.5 + 0.01 * want + 1e-9)
                    fprintf(stderr, "face %d luxel %d,%d at (%g %g %g): got %d, want %.2f\n", k, i, j, p.x, p.y,
                            p.z, got, want);
                *worst = fmax(*worst, e - 0.01 * want);
                compared++;
            }
    }
    return compared;
}

static qlight_result_t qlt_bake(const bspfile_t *f, int physical)
{
    qlight_opts_t o = {.physical = physical, .no_bounce = 1, .threads = 2, .trace = TRACE_BSP};
    qlight_result_t r;
    rb_err_t err = {{0}};
    int rc = qlight_bake(f, &o, &r, NULL, NULL, &err);
    if (rc != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(rc == 0);
    return r;
}

TEST(qlight_point_light_quake_model_closed_form)
{
    bspfile_t *f = qlt_load(QLT_BOX);
    qlight_result_t r = qlt_bake(f, 0);
    ASSERT(r.st.faces_lit >= 6);
    double worst;
    int n = qlt_check(f, &r, 0, 0, qlt_quake, v3(0, 0, 0.1), 300, &worst);
    ASSERT(n > 100);
    ASSERT(worst <= 0.5 + 1e-9);
    /* .lit channels: a white light, so each equals the grey byte */
    for (size_t i = 0; i < r.greylen; i++)
        ASSERT(r.rgb[3 * i] == r.grey[i] && r.rgb[3 * i + 1] == r.grey[i] && r.rgb[3 * i + 2] == r.grey[i]);
    qlight_result_free(&r);
    bspfile_free(f);
}

TEST(qlight_point_light_physical_closed_form)
{
    bspfile_t *f = qlt_load(QLT_BOX);
    qlight_result_t r = qlt_bake(f, 1);
    double worst;
    int n = qlt_check(f, &r, 0, 0, qlt_physical, v3(0, 0, 0.1), 300, &worst);
    ASSERT(n > 100);
    ASSERT(worst <= 0.5 + 1e-9);
    qlight_result_free(&r);
    bspfile_free(f);
}

/* f with its entities text replaced (the rest as read). */
static bspfile_t *qlt_with_entities(const bspfile_t *f, const char *ents)
{
    int32_t *ofs = rb_malloc((size_t)f->nfaces * sizeof *ofs);
    uint8_t(*st)[BSPFILE_MAX_STYLES] = rb_malloc((size_t)f->nfaces * sizeof *st);
    for (int k = 0; k < f->nfaces; k++) {
        ofs[k] = f->faces[k].lightofs;
        memcpy(st[k], f->faces[k].styles, BSPFILE_MAX_STYLES);
    }
    bspfile_out_t o = {.styles = (const uint8_t(*)[BSPFILE_MAX_STYLES])st, .lightofs = ofs, .lighting = f->lighting,
                       .lightlen = f->lightlen, .entities = ents};
    uint8_t *buf = NULL;
    size_t len = 0;
    rb_err_t err = {{0}};
    ASSERT(bspfile_write_mem(f, &o, &buf, &len, &err) == 0);
    bspfile_t *g = NULL;
    ASSERT(bspfile_parse(buf, len, "styled.bsp", &g, &err) == 0);
    free(buf);
    free(ofs);
    free(st);
    return g;
}

TEST(qlight_switchable_light_gets_style_32_and_its_own_map)
{
    bspfile_t *f0 = qlt_load(QLT_BOX);
    /* The box's light made switchable (targetname, no style), and a second
     * light, always on, elsewhere in the box. */
    const char *ents = "{\n\"classname\" \"worldspawn\"\n}\n"
                       "{\n\"classname\" \"light\"\n\"origin\" \"0 0 0.1\"\n\"targetname\" \"t1\"\n}\n"
                       "{\n\"classname\" \"light\"\n\"origin\" \"16 8 40\"\n\"light\" \"200\"\n}\n"
                       "{\n\"classname\" \"info_player_start\"\n\"origin\" \"144 -16 24\"\n}\n"
                       QLT_TRIGGER;
    bspfile_t *f = qlt_with_entities(f0, ents);
    qlight_result_t r = qlt_bake(f, 0);
    ASSERT(r.st.styles == 1);
    ASSERT(r.entities && strstr(r.entities, "\"targetname\" \"t1\"\n\"style\" \"32\"\n}"));
    /* Style 0 is the other light alone; the switchable one's map is the
     * second on every face it reaches (all of them: a closed box). */
    double worst;
    int n = qlt_check(f, &r, 0, 0, qlt_quake, v3(16, 8, 40), 200, &worst);
    ASSERT(n > 100 && worst <= 0.5 + 1e-9);
    n = qlt_check(f, &r, 1, 32, qlt_quake, v3(0, 0, 0.1), 300, &worst);
    ASSERT(n > 100 && worst <= 0.5 + 1e-9);
    qlight_result_free(&r);
    bspfile_free(f);
    bspfile_free(f0);
}

TEST(qlight_minlight_floors_every_luxel)
{
    bspfile_t *f0 = qlt_load(QLT_BOX);
    const char *ents = "{\n\"classname\" \"worldspawn\"\n\"_minlight\" \"40\"\n}\n"
                       "{\n\"classname\" \"info_player_start\"\n\"origin\" \"144 -16 24\"\n}\n" QLT_TRIGGER;
    bspfile_t *f = qlt_with_entities(f0, ents);
    qlight_result_t r = qlt_bake(f, 0);
    ASSERT(r.greylen > 0);
    for (size_t i = 0; i < r.greylen; i++)
        ASSERT(r.grey[i] == 20); /* no light at all: the floor everywhere (40 at range 0.5) */
    qlight_result_free(&r);
    bspfile_free(f);
    bspfile_free(f0);
}

TEST(qlight_e5bgr9_round_trips)
{
    /* OpenGL's decoding: 2^(e - 24) x mantissa. */
    double vals[][3] = {{1, 0.5, 0.25}, {0.001, 0.002, 0}, {3.75, 1e-6, 100}, {0, 0, 0}};
    for (size_t i = 0; i < RB_COUNTOF(vals); i++) {
        uint32_t p = qlight_e5bgr9(vals[i][0], vals[i][1], vals[i][2]);
        int e = (int)(p >> 27);
        double sc = ldexp(1.0, e - 24), mx = fmax(vals[i][0], fmax(vals[i][1], vals[i][2]));
        double got[3] = {(p & 511) * sc, ((p >> 9) & 511) * sc, ((p >> 18) & 511) * sc};
        for (int c = 0; c < 3; c++)
            ASSERT(fabs(got[c] - vals[i][c]) <= mx / 256 + 1e-12);
    }
}

/* The compiled tree adopted as the bake's (bsp_adopt through
 * qlight_level_tree): the same leaf as the file's own walk at every point
 * tried, fragments that add up to the scene's area, and vis's PVS kept
 * (every pair the file says is visible still is; symmetric; a leaf sees
 * itself). */
TEST(qlight_level_tree_and_pvs_are_the_files)
{
    bspfile_t *f = qlt_load("tests/data/bsp/E1M1-edited-ents.unlit.bsp");
    scene_t *s = NULL;
    rb_err_t err = {{0}};
    qlight_opts_t o = {0};
    qlight_level_t *L = qlight_level_new(f, &o, &s, &err);
    ASSERT(L && s);
    ASSERT(scene_finish(s, &err) == 0);
    bsp_t *b = qlight_level_tree(L, s, &err);
    if (!b)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(b && b->nleaves == f->nleafs);
    fx_rng_t rng = {12345};
    for (int i = 0; i < 20000; i++) {
        vec3_t p = v3(s->mins.x + fx_splitmix_unit(&rng) * (s->maxs.x - s->mins.x),
                      s->mins.y + fx_splitmix_unit(&rng) * (s->maxs.y - s->mins.y),
                      s->mins.z + fx_splitmix_unit(&rng) * (s->maxs.z - s->mins.z));
        ASSERT_EQ(bsp_point_leaf(b, p), bspfile_point_leaf(f, p));
    }
    ASSERT(fabs(bsp_frag_area(b) - scene_area(s)) <= 1e-6 * scene_area(s));
    pvs_t *v = qlight_level_pvs(L, b, &err);
    ASSERT(v && v->nleaves == b->nleaves);
    int vb = (f->models[0].visleafs + 7) / 8, rbytes = v->row_bytes;
    uint8_t *file = rb_malloc((size_t)vb), *row = rb_malloc((size_t)rbytes), *col = rb_malloc((size_t)rbytes);
    long kept = 0;
    for (int l = 1; l <= f->models[0].visleafs; l++) {
        if (b->leaves[l].solid)
            continue;
        ASSERT(bspfile_leaf_pvs(f, l, file, vb) == 0);
        pvs_row(v, l, row);
        ASSERT(row[l >> 3] >> (l & 7) & 1);
        for (int j = 0; j < f->models[0].visleafs; j++)
            if ((file[j >> 3] >> (j & 7) & 1) && !b->leaves[j + 1].solid) {
                ASSERT(row[(j + 1) >> 3] >> ((j + 1) & 7) & 1);
                kept++;
            }
        for (int m = 0; m < b->nleaves; m += 7) /* symmetric */
            ASSERT((row[m >> 3] >> (m & 7) & 1) == pvs_visible(v, m, l));
    }
    ASSERT(kept > 1000);
    free(file);
    free(row);
    free(col);
    pvs_free(v);
    bsp_free(b);
    qlight_level_free(L);
    scene_free(s);
    bspfile_free(f);
}
