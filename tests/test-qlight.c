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
#include "dirt.h"
#include "fixtures.h"
#include "phong.h"
#include "qlight.h"
#include "scene.h"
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

/* The solution of the 3 x 3 system A (augmented), by Gaussian
 * elimination with partial pivoting. */
static vec3_t qlt_solve3(double A[3][4])
{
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

/* The world point of luxel (i, j) of face k: on the face's plane, where
 * the texture axes read (texmins + 16 i, texmins + 16 j). Solved here,
 * independently of qlight's grid. */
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
    return qlt_solve3(A);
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

/* ---- dirt and phong ------------------------------------------------------------------ */

/* The box's inside (deprecated_light_near_wall.map): walls x = -96, 192,
 * y = -128, 96, floor z = 0, ceiling z = 128. */
static const double qlt_box_lo[3] = {-96, -128, 0}, qlt_box_hi[3] = {192, 96, 128};

static double qlt_c(vec3_t v, int a)
{
    return a == 0 ? v.x : a == 1 ? v.y : v.z;
}

/* Dirt's occlusion at p (normal n) in the box, brute force: the mean over
 * the cone (half angle deg, equal solid angle) of 1 - t / depth of the
 * nearest wall within depth; a midpoint rule in (cos theta, phi). */
static double qlt_box_occlusion(vec3_t p, vec3_t n, double depth, double deg)
{
    const int NC = 60, NP = 120;
    vec3_t u = fabs(n.x) < 0.9 ? v3_norm(v3_cross(n, v3(1, 0, 0))) : v3_norm(v3_cross(n, v3(0, 1, 0)));
    vec3_t v = v3_cross(n, u);
    double cosa = cos(deg * M_PI / 180), sum = 0;
    for (int i = 0; i < NC; i++) {
        double ct = 1 - (i + 0.5) / NC * (1 - cosa), st = sqrt(1 - ct * ct);
        for (int j = 0; j < NP; j++) {
            double phi = 2 * M_PI * (j + 0.5) / NP;
            vec3_t d = v3_add(v3_add(v3_scale(u, st * cos(phi)), v3_scale(v, st * sin(phi))), v3_scale(n, ct));
            double t = INFINITY;
            for (int a = 0; a < 3; a++) {
                double dd = qlt_c(d, a);
                if (dd == 0)
                    continue;
                double tk = ((dd > 0 ? qlt_box_hi[a] : qlt_box_lo[a]) - qlt_c(p, a)) / dd;
                if (tk > 1e-6 && tk < t)
                    t = tk;
            }
            if (t < depth)
                sum += 1 - t / depth;
        }
    }
    return sum / (NC * NP);
}

/* Every luxel of style 0 lying well inside its face against want(k, p,
 * face normal); tol is added to the byte's rounding and the 1% of the
 * lift. Returns the number compared; *worst the largest excess, *mean the
 * mean absolute error. */
typedef double (*qlt_want_fn)(void *ud, int k, vec3_t p, vec3_t fn);

static int qlt_check_fn(const bspfile_t *f, const qlight_result_t *r, qlt_want_fn want_fn, void *ud, double tol,
                        double *worst, double *mean)
{
    int compared = 0;
    double esum = 0;
    *worst = 0;
    for (int k = 0; k < f->nfaces; k++) {
        if (r->lightofs[k] < 0)
            continue;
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
                double want = fmin(255, want_fn(ud, k, p, fn));
                int got = r->grey[(size_t)r->lightofs[k] + (size_t)(j * w + i)];
                double e = fabs(got - want), excess = e - 0.5 - 0.01 * want - tol;
                if (excess > 1e-9)
                    fprintf(stderr, "face %d luxel %d,%d at (%g %g %g): got %d, want %.2f\n", k, i, j, p.x, p.y,
                            p.z, got, want);
                *worst = fmax(*worst, excess);
                esum += e;
                compared++;
            }
    }
    *mean = compared ? esum / compared : 0;
    return compared;
}

static qlight_result_t qlt_bake_opts(const bspfile_t *f, const qlight_opts_t *o0)
{
    qlight_opts_t o = *o0;
    o.no_bounce = 1;
    o.trace = TRACE_BSP;
    qlight_result_t r;
    rb_err_t err = {{0}};
    int rc = qlight_bake(f, &o, &r, NULL, NULL, &err);
    if (rc != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(rc == 0);
    return r;
}

typedef struct qlt_dirt_want {
    double depth, angle;
} qlt_dirt_want_t;

static double qlt_want_dirt(void *ud, int k, vec3_t p, vec3_t fn)
{
    const qlt_dirt_want_t *w = ud;
    double occ = qlt_box_occlusion(p, fn, w->depth, w->angle);
    return qlt_quake(p, fn, v3(0, 0, 0.1), 300) * (1 - occ);
}

/* The grey byte of the style-0 luxel of face k nearest p. */
static int qlt_byte_at(const bspfile_t *f, const qlight_result_t *r, vec3_t p, int *face)
{
    double best = INFINITY;
    int got = -1;
    for (int k = 0; k < f->nfaces; k++) {
        if (r->lightofs[k] < 0)
            continue;
        int tm[2], ext[2];
        ASSERT(bspfile_face_extents(f, k, tm, ext, NULL) == 0);
        int w = (ext[0] >> 4) + 1, h = (ext[1] >> 4) + 1;
        for (int j = 0; j < h; j++)
            for (int i = 0; i < w; i++) {
                vec3_t q = qlt_luxel_point(f, k, tm, i, j);
                if (!qlt_inside(f, k, q, 0.5))
                    continue;
                double d = v3_dist(p, q);
                if (d < best) {
                    best = d;
                    got = r->grey[(size_t)r->lightofs[k] + (size_t)(j * w + i)];
                    if (face)
                        *face = k;
                }
            }
    }
    return got;
}

TEST(qlight_dirt_darkens_corners_as_the_occlusion_integral_says)
{
    bspfile_t *f = qlt_load(QLT_BOX);
    qlight_opts_t o = {.threads = 2};
    qlight_result_t flat = qlt_bake_opts(f, &o);
    /* -dirt with a 64-unit depth: the floor's middle (112 units from the
     * nearest wall, 128 below the ceiling) sees nothing within it */
    o.dirt = 1;
    o.dirt_depth = 64;
    qlight_result_t r = qlt_bake_opts(f, &o);
    qlt_dirt_want_t w = {64, DIRT_DEFAULT_ANGLE};
    double worst, mean;
    /* 64 rays a luxel: up to 2 bytes of sampling noise beyond the byte (30 of the
     * 822 luxels need more than 0.5 + 1%, one more than 1.5) */
    int n = qlt_check_fn(f, &r, qlt_want_dirt, &w, 2, &worst, &mean);
    fprintf(stderr, "dirt depth 64: %d luxels, mean |error| %.2f, worst excess %.2f\n", n, mean, worst);
    ASSERT(n > 100 && worst <= 1e-9 && mean < 1.0);
    /* unchanged in the open, darker in the corner by the integral's factor */
    vec3_t mid = v3(48, -16, 0), corner = v3(-88, 88, 0);
    int fm = qlt_byte_at(f, &flat, mid, NULL), dm = qlt_byte_at(f, &r, mid, NULL);
    int fc = qlt_byte_at(f, &flat, corner, NULL), dc = qlt_byte_at(f, &r, corner, NULL);
    fprintf(stderr, "floor middle %d -> %d, corner %d -> %d (occlusion there %.3f)\n", fm, dm, fc, dc,
            qlt_box_occlusion(corner, v3(0, 0, 1), 64, 88));
    ASSERT(fm == dm);
    ASSERT(dc < fc);
    /* the same bits for any thread count */
    o.threads = 1;
    qlight_result_t r1 = qlt_bake_opts(f, &o);
    ASSERT(r1.greylen == r.greylen && !memcmp(r1.grey, r.grey, r.greylen));
    qlight_result_free(&r1);
    qlight_result_free(&r);
    qlight_result_free(&flat);
    bspfile_free(f);
}

TEST(qlight_dirt_keys_opt_lights_in_and_out)
{
    bspfile_t *f0 = qlt_load(QLT_BOX);
    qlight_opts_t o = {.threads = 2};
    qlight_result_t flat = qlt_bake_opts(f0, &o);
    /* worldspawn _dirt 1 with the light opting out: as without dirt */
    const char *out = "{\n\"classname\" \"worldspawn\"\n\"_dirt\" \"1\"\n}\n"
                      "{\n\"classname\" \"light\"\n\"origin\" \"0 0 0.1\"\n\"_dirt\" \"-1\"\n}\n" QLT_TRIGGER;
    bspfile_t *f = qlt_with_entities(f0, out);
    qlight_result_t r = qlt_bake_opts(f, &o);
    ASSERT(r.greylen == flat.greylen && !memcmp(r.grey, flat.grey, flat.greylen));
    qlight_result_free(&r);
    bspfile_free(f);
    /* no global dirt, the light opting in, worldspawn's depth: as -dirt */
    const char *in = "{\n\"classname\" \"worldspawn\"\n\"_dirtdepth\" \"64\"\n}\n"
                     "{\n\"classname\" \"light\"\n\"origin\" \"0 0 0.1\"\n\"_dirt\" \"1\"\n}\n" QLT_TRIGGER;
    f = qlt_with_entities(f0, in);
    r = qlt_bake_opts(f, &o);
    qlight_opts_t od = {.threads = 2, .dirt = 1, .dirt_depth = 64};
    qlight_result_t want = qlt_bake_opts(f0, &od);
    ASSERT(r.greylen == want.greylen && !memcmp(r.grey, want.grey, want.greylen));
    ASSERT(memcmp(r.grey, flat.grey, flat.greylen) != 0);
    qlight_result_free(&r);
    qlight_result_free(&want);
    bspfile_free(f);
    /* the light's own _dirtscale 2: darker still in the corner */
    const char *sc = "{\n\"classname\" \"worldspawn\"\n\"_dirt\" \"1\"\n\"_dirtdepth\" \"64\"\n}\n"
                     "{\n\"classname\" \"light\"\n\"origin\" \"0 0 0.1\"\n\"_dirtscale\" \"2\"\n}\n" QLT_TRIGGER;
    f = qlt_with_entities(f0, sc);
    r = qlt_bake_opts(f, &o);
    qlight_result_t one = qlt_bake_opts(f0, &od);
    vec3_t corner = v3(-88, 88, 0);
    ASSERT(qlt_byte_at(f, &r, corner, NULL) < qlt_byte_at(f0, &one, corner, NULL));
    qlight_result_free(&r);
    qlight_result_free(&one);
    bspfile_free(f);
    qlight_result_free(&flat);
    bspfile_free(f0);
}

/* The expected phong normal: the box's model-0 faces as a scene of their
 * own, smoothed by phong.c at the angle, evaluated at the luxel. */
typedef struct qlt_phong_want {
    scene_t *s;
    phong_t *ph;
    int *face_poly;
} qlt_phong_want_t;

static double qlt_want_phong(void *ud, int k, vec3_t p, vec3_t fn)
{
    const qlt_phong_want_t *w = ud;
    ASSERT(w->face_poly[k] >= 0);
    vec3_t n = phong_normal(w->ph, w->face_poly[k], p);
    return qlt_quake(p, n, v3(0, 0, 0.1), 300);
}

static void qlt_phong_scene(const bspfile_t *f, double angle, qlt_phong_want_t *w)
{
    w->s = scene_new();
    w->face_poly = rb_malloc((size_t)f->nfaces * sizeof *w->face_poly);
    int m = scene_default_material(w->s);
    for (int k = 0; k < f->nfaces; k++) {
        w->face_poly[k] = -1;
        if (k < f->models[0].firstface || k >= f->models[0].firstface + f->models[0].numfaces)
            continue;
        vec3_t pts[64];
        int n = bspfile_face_points(f, k, pts, 64);
        ASSERT(n >= 3);
        vec3_t fn = f->planes[f->faces[k].plane].n;
        if (f->faces[k].side)
            fn = v3_neg(fn);
        vec3_t c = v3_cross(v3_sub(pts[1], pts[0]), v3_sub(pts[2], pts[0]));
        if (v3_dot(c, fn) < 0)
            for (int i = 0; i < n / 2; i++) {
                vec3_t t = pts[i];
                pts[i] = pts[n - 1 - i];
                pts[n - 1 - i] = t;
            }
        int before = w->s->npolys;
        ASSERT(scene_add_face(w->s, pts, n, m, k + 1) == 1);
        w->face_poly[k] = before;
    }
    rb_err_t err = {{0}};
    ASSERT(scene_finish(w->s, &err) == 0);
    int *group = rb_calloc((size_t)w->s->npolys, sizeof *group);
    double *ang = rb_malloc((size_t)w->s->npolys * sizeof *ang);
    for (int p = 0; p < w->s->npolys; p++)
        ang[p] = angle;
    w->ph = phong_new(w->s, group, ang, &err);
    ASSERT(w->ph);
    free(group);
    free(ang);
}

TEST(qlight_phong_smooths_the_box_only_above_90_degrees)
{
    bspfile_t *f0 = qlt_load(QLT_BOX);
    qlight_opts_t o = {.threads = 2};
    qlight_result_t flat = qlt_bake_opts(f0, &o);
    /* _phong 1 (89 degrees): every edge of the box is 90, nothing changes */
    const char *on = "{\n\"classname\" \"worldspawn\"\n\"_phong\" \"1\"\n}\n"
                     "{\n\"classname\" \"light\"\n\"origin\" \"0 0 0.1\"\n}\n" QLT_TRIGGER;
    bspfile_t *f = qlt_with_entities(f0, on);
    qlight_result_t r = qlt_bake_opts(f, &o);
    ASSERT(r.greylen == flat.greylen && !memcmp(r.grey, flat.grey, flat.greylen));
    qlight_result_free(&r);
    bspfile_free(f);
    /* _phong_angle 91: the box's edges smooth; every luxel is the closed
     * form with the smoothed normal (the cosine's, the shadow rays from
     * the face) */
    const char *wide = "{\n\"classname\" \"worldspawn\"\n\"_phong_angle\" \"91\"\n}\n"
                       "{\n\"classname\" \"light\"\n\"origin\" \"0 0 0.1\"\n}\n" QLT_TRIGGER;
    f = qlt_with_entities(f0, wide);
    r = qlt_bake_opts(f, &o);
    qlt_phong_want_t w;
    qlt_phong_scene(f, 91, &w);
    double worst, mean;
    int n = qlt_check_fn(f, &r, qlt_want_phong, &w, 0, &worst, &mean);
    fprintf(stderr, "phong 91: %d luxels, mean |error| %.2f, worst excess %.2f\n", n, mean, worst);
    ASSERT(n > 100 && worst <= 1e-9);
    /* and it does matter: near the edges the bytes move, by how much */
    int changed = 0, most = 0;
    for (size_t i = 0; i < r.greylen; i++) {
        int d = abs((int)r.grey[i] - (int)flat.grey[i]);
        changed += d > 2;
        most = d > most ? d : most;
    }
    /* the floor by a wall: the normal there leans 45 degrees off the
     * floor's, towards the room */
    vec3_t edge = v3(48, 95, 0);
    int fe = -1, pe = qlt_byte_at(f, &r, edge, &fe), fl = qlt_byte_at(f0, &flat, edge, NULL);
    fprintf(stderr, "phong 91: %d luxels moved by more than 2 (at most %d); floor by the +y wall %d -> %d\n",
            changed, most, fl, pe);
    ASSERT(changed > 50 && pe != fl);
    phong_free(w.ph);
    scene_free(w.s);
    free(w.face_poly);
    qlight_result_free(&r);
    qlight_result_free(&flat);
    bspfile_free(f);
    bspfile_free(f0);
}

/* --luxel-size 4 on the box: a DECOUPLED_LM record per face whose stored
 * world-to-luxel rows put every vertex inside its width x height and whose
 * luxels -- found here by solving the stored rows with the face's plane --
 * read the closed form; the standard 16-unit maps before them unchanged. */
TEST(qlight_decoupled_luxels_read_the_closed_form)
{
    bspfile_t *f = qlt_load(QLT_BOX);
    qlight_opts_t o = {.no_bounce = 1, .threads = 2, .trace = TRACE_BSP};
    qlight_result_t std = qlt_bake_opts(f, &o);
    o.luxel_size = 4;
    qlight_result_t r = qlt_bake_opts(f, &o);
    ASSERT(r.decoupled && r.decoupled_len == (size_t)f->nfaces * QLIGHT_DECOUPLED_RECORD);
    ASSERT(r.greylen > std.greylen && !memcmp(r.grey, std.grey, std.greylen));
    uint8_t *bytes = NULL;
    size_t len = 0;
    rb_err_t err = {{0}};
    ASSERT(qlight_result_bytes(f, &r, 0, &bytes, &len, NULL, NULL, &err) == 0);
    bspfile_t *g = NULL;
    ASSERT(bspfile_parse(bytes, len, "dec.bsp", &g, &err) == 0);
    const uint8_t *lump = NULL;
    for (int i = 0; i < g->nbspx; i++)
        if (!strcmp(g->bspx[i].name, "DECOUPLED_LM") && g->bspx[i].len == r.decoupled_len)
            lump = g->data + g->bspx[i].offset;
    ASSERT(lump);
    int compared = 0;
    double worst = 0;
    for (int k = 0; k < g->nfaces; k++) {
        const uint8_t *rec = lump + (size_t)k * QLIGHT_DECOUPLED_RECORD;
        int w = rec[0] | rec[1] << 8, h = rec[2] | rec[3] << 8;
        int32_t ofs = (int32_t)((uint32_t)rec[4] | (uint32_t)rec[5] << 8 | (uint32_t)rec[6] << 16 | (uint32_t)rec[7] << 24);
        if (g->faces[k].lightofs < 0) {
            ASSERT(ofs == -1);
            continue;
        }
        float m[2][4];
        memcpy(m, rec + 8, sizeof m); /* little-endian floats, as this machine's */
        ASSERT(ofs >= (int32_t)std.greylen && (size_t)ofs + (size_t)w * h <= g->lightlen);
        vec3_t pts[64];
        int n = bspfile_face_points(g, k, pts, 64);
        for (int i = 0; i < n; i++)
            for (int a = 0; a < 2; a++) {
                double v = m[a][0] * pts[i].x + m[a][1] * pts[i].y + m[a][2] * pts[i].z + m[a][3];
                ASSERT(v >= -1e-3 && v <= (a ? h : w) - 1 + 1e-3);
            }
        vec3_t fn = g->planes[g->faces[k].plane].n;
        double pd = g->planes[g->faces[k].plane].d;
        if (g->faces[k].side)
            fn = v3_neg(fn);
        for (int j = 0; j < h; j++)
            for (int i = 0; i < w; i++) {
                /* the world point where the stored rows read (i, j) */
                const bspfile_plane_t *P = &g->planes[g->faces[k].plane];
                double A[3][4] = {{m[0][0], m[0][1], m[0][2], i - m[0][3]},
                                  {m[1][0], m[1][1], m[1][2], j - m[1][3]},
                                  {P->n.x, P->n.y, P->n.z, pd}};
                vec3_t p = qlt_solve3(A);
                if (!qlt_inside(g, k, p, 0.5))
                    continue;
                double want = fmin(255, qlt_quake(p, fn, v3(0, 0, 0.1), 300));
                int got = g->lighting[(size_t)ofs + (size_t)(j * w + i)];
                worst = fmax(worst, fabs(got - want) - 0.01 * want);
                compared++;
            }
    }
    fprintf(stderr, "decoupled: %d luxels on their faces compared, worst %.2f beyond 1%%\n", compared, worst);
    ASSERT(compared > 16 * 100 && worst <= 0.5 + 1e-9);
    free(bytes);
    bspfile_free(g);
    qlight_result_free(&r);
    qlight_result_free(&std);
    bspfile_free(f);
}

/* Overshooting (the light step's default) reaches the answer the plain
 * solve (--no-overshoot) reaches to a tighter threshold than either, no
 * further from it than the plain solve is, in fewer iterations. */
/* A bake with its bounce (qlt_bake_opts lights directly only). */
static qlight_result_t qlt_bake_bounce(const bspfile_t *f, const qlight_opts_t *o)
{
    qlight_result_t r;
    rb_err_t err = {{0}};
    int rc = qlight_bake(f, o, &r, NULL, NULL, &err);
    if (rc != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(rc == 0);
    return r;
}

TEST(qlight_overshoot_converges_to_the_same_light)
{
    bspfile_t *f = qlt_load("tests/data/bsp/q1_light_bounce_noshadow.unlit.bsp");
    qlight_opts_t o = {.threads = 2, .threshold = 1e-3, .gather = -1, .trace = TRACE_BSP, .overshoot = -1};
    qlight_result_t plain = qlt_bake_bounce(f, &o);
    o.overshoot = 0; /* the default: on */
    qlight_result_t over = qlt_bake_bounce(f, &o);
    o.overshoot = -1;
    o.threshold = 1e-5;
    qlight_result_t ref = qlt_bake_bounce(f, &o);
    ASSERT(plain.st.iterations > 0 && over.st.iterations > 0);
    ASSERT(plain.greylen == ref.greylen && over.greylen == ref.greylen);
    double ep = 0, eo = 0;
    for (size_t i = 0; i < ref.greylen; i++) {
        double dp = plain.grey[i] - ref.grey[i], d = over.grey[i] - ref.grey[i];
        ep += dp * dp;
        eo += d * d;
    }
    ep = sqrt(ep / (double)ref.greylen);
    eo = sqrt(eo / (double)ref.greylen);
    fprintf(stderr, "against 1e-5: plain %d iterations %.3f bytes RMS, overshoot %d iterations %.3f\n",
            plain.st.iterations, ep, over.st.iterations, eo);
    ASSERT(ep > 0); /* the plain solve stopped short of the reference: there is a gap to close */
    ASSERT(eo <= fmax(ep, 0.5));
    ASSERT(over.st.iterations < plain.st.iterations);
    qlight_result_free(&plain);
    qlight_result_free(&over);
    qlight_result_free(&ref);
    bspfile_free(f);
}

/* q1_sunlight was compiled without its wad: no texture names, but qbsp
 * marked the sky face special with sky contents behind it. The sun
 * (_sunlight 100, _sun_mangle 0 -80 0: travelling along (cos 80, 0,
 * -sin 80)) comes in through it: the floor's brightest luxel reads
 * 100 (0.5 + 0.5 sin 80) and the wall turned to the sun 100 (0.5 + 0.5
 * cos 80), Quake's anglescale on a sun of brightness 100. */
TEST(qlight_unnamed_sky_lets_the_sun_in)
{
    bspfile_t *f = qlt_load("tests/data/bsp/q1_sunlight.unlit.bsp");
    qlight_opts_t o = {.threads = 2};
    qlight_result_t r = qlt_bake_opts(f, &o);
    vec3_t back = v3(-cos(80 * M_PI / 180), 0, sin(80 * M_PI / 180)); /* towards the sun */
    int floor_max = -1, wall_max = -1;
    for (int k = 0; k < f->nfaces; k++) {
        if (r.lightofs[k] < 0)
            continue;
        vec3_t n = f->planes[f->faces[k].plane].n;
        if (f->faces[k].side)
            n = v3_neg(n);
        int tm[2], ext[2];
        ASSERT(bspfile_face_extents(f, k, tm, ext, NULL) == 0);
        int cnt = ((ext[0] >> 4) + 1) * ((ext[1] >> 4) + 1), mx = 0;
        for (int i = 0; i < cnt; i++)
            mx = RB_MAX(mx, r.grey[(size_t)r.lightofs[k] + (size_t)i]);
        if (n.z > 0.99)
            floor_max = RB_MAX(floor_max, mx);
        else if (fabs(n.z) < 0.01 && v3_dot(n, back) > 0.1)
            wall_max = RB_MAX(wall_max, mx);
    }
    double want_floor = 100 * (0.5 + 0.5 * v3_dot(v3(0, 0, 1), back));
    double want_wall = 100 * (0.5 + 0.5 * v3_dot(v3(-1, 0, 0), back));
    fprintf(stderr, "floor %d (want %.1f), wall %d (want %.1f)\n", floor_max, want_floor, wall_max, want_wall);
    ASSERT(fabs(floor_max - want_floor) <= 1 && fabs(wall_max - want_wall) <= 1);
    qlight_result_free(&r);
    bspfile_free(f);
}
