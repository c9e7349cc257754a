/*
 * test-genlevel.c - the generated level (tools/genlevel.h) against
 * independent truths: a brute-force ray caster over every polygon written
 * here (no bsp/trace), a tiny OBJ/MTL reader written here, and the layout
 * contract stated in genlevel.h (cell pitch S, y up, one panel per cell).
 *
 * "Air" is established without trusting the generator: the points under a
 * ceiling panel (the header promises no pillar there), or any point whose
 * first hits, in random directions, are all front faces.
 */
#include "test.h"

#include <stdint.h>
#include <string.h>
#include <sys/stat.h>

#include "bsp.h"
#include "genlevel.h"
#include "scene.h"
#include "vec.h"

/* ---- the brute-force model -------------------------------------------------- */

typedef struct tg_poly {
    const vec3_t *p;
    int n;
    vec3_t nrm;        /* unit, Newell, computed here */
    double d;
    vec3_t lo, hi;
    int emissive;
} tg_poly_t;

typedef struct tg_model {
    tg_poly_t *poly;
    int n;
    double ext;        /* diagonal of the bounds */
    double eps;        /* tolerance on edges and planes */
} tg_model_t;

static vec3_t tg_newell(const vec3_t *p, int n)
{
    vec3_t s = v3(0, 0, 0);
    for (int i = 0; i < n; i++) {
        vec3_t a = v3_sub(p[i], p[0]), b = v3_sub(p[(i + 1) % n], p[0]);
        s.x += (a.y - b.y) * (a.z + b.z);
        s.y += (a.z - b.z) * (a.x + b.x);
        s.z += (a.x - b.x) * (a.y + b.y);
    }
    return s;
}

/* Fan area from cross products (a different formula from Newell's). */
static double tg_area(const vec3_t *p, int n)
{
    vec3_t s = v3(0, 0, 0);
    for (int i = 1; i + 1 < n; i++)
        s = v3_add(s, v3_cross(v3_sub(p[i], p[0]), v3_sub(p[i + 1], p[0])));
    return 0.5 * v3_len(s);
}

static vec3_t tg_centroid(const tg_poly_t *q)
{
    vec3_t c = v3(0, 0, 0);
    for (int i = 0; i < q->n; i++)
        c = v3_add(c, q->p[i]);
    return v3_scale(c, 1.0 / q->n);
}

static void tg_model_init(tg_model_t *m, const scene_t *s)
{
    m->n = s->npolys;
    m->poly = calloc((size_t)m->n, sizeof *m->poly);
    ASSERT(m->poly);
    vec3_t lo = v3(INFINITY, INFINITY, INFINITY), hi = v3(-INFINITY, -INFINITY, -INFINITY);
    for (int i = 0; i < m->n; i++) {
        tg_poly_t *q = &m->poly[i];
        q->p = &s->verts[s->polys[i].first];
        q->n = s->polys[i].n;
        q->nrm = v3_norm(tg_newell(q->p, q->n));
        q->d = v3_dot(q->nrm, q->p[0]);
        q->lo = q->hi = q->p[0];
        for (int k = 1; k < q->n; k++) {
            q->lo = v3_min(q->lo, q->p[k]);
            q->hi = v3_max(q->hi, q->p[k]);
        }
        lo = v3_min(lo, q->lo);
        hi = v3_max(hi, q->hi);
        vec3_t ke = s->mats[s->polys[i].material].ke;
        q->emissive = ke.x + ke.y + ke.z > 0;
    }
    m->ext = v3_dist(lo, hi);
    m->eps = 1e-9 * m->ext;
}

/* Does the line o + t dir hit polygon q at some t in (tmin, tmax)? */
static int tg_hit(const tg_poly_t *q, vec3_t o, vec3_t dir, double tmin, double tmax, double eps, double *t_out)
{
    double den = v3_dot(q->nrm, dir);
    if (fabs(den) < 1e-15)
        return 0;
    double t = (q->d - v3_dot(q->nrm, o)) / den;
    if (!(t > tmin && t < tmax))
        return 0;
    vec3_t x = v3_add(o, v3_scale(dir, t));
    for (int i = 0; i < q->n; i++) {
        vec3_t a = q->p[i], b = q->p[(i + 1) % q->n];
        vec3_t e = v3_sub(b, a);
        /* Inclusive edges: a ray through a shared edge hits one side. */
        if (v3_dot(v3_cross(e, v3_sub(x, a)), q->nrm) < -eps * v3_len(e))
            return 0;
    }
    *t_out = t;
    return 1;
}

/* Nearest polygon along the ray (or -1); *t the distance in units of dir. */
static int tg_first(const tg_model_t *m, vec3_t o, vec3_t dir, double *t)
{
    int best = -1;
    double bt = INFINITY, th;
    for (int i = 0; i < m->n; i++)
        if (tg_hit(&m->poly[i], o, dir, 0, bt, m->eps, &th)) {
            bt = th;
            best = i;
        }
    *t = bt;
    return best;
}

/* Is the open segment a-b blocked by one of the polygons in idx[0..n)? */
static int tg_blocked(const tg_model_t *m, const int *idx, int n, vec3_t a, vec3_t b)
{
    vec3_t dir = v3_sub(b, a);
    double th, margin = 1e-7;
    for (int k = 0; k < n; k++)
        if (tg_hit(&m->poly[idx[k]], a, dir, margin, 1 - margin, m->eps, &th))
            return 1;
    return 0;
}

/* Deterministic random numbers for the test itself. */
typedef struct tg_rng {
    uint64_t s;
} tg_rng_t;

static double tg_rand(tg_rng_t *r)
{
    r->s ^= r->s << 13;
    r->s ^= r->s >> 7;
    r->s ^= r->s << 17;
    return (double)(r->s >> 11) * 0x1p-53;
}

static vec3_t tg_dir(tg_rng_t *r)
{
    for (;;) {
        vec3_t v = v3(2 * tg_rand(r) - 1, 2 * tg_rand(r) - 1, 2 * tg_rand(r) - 1);
        double l = v3_len(v);
        if (l > 0.1 && l <= 1)
            return v3_scale(v, 1 / l);
    }
}

/* 1: every first hit from p (in `rays` random directions) is a front face;
 * 0: none is (back faces, or escapes). Aborts on a mix: a point cannot be
 * in air and in solid at once if the surface is consistent. An emitter
 * seen from behind counts as air: the panels are one-sided polygons
 * floating in the air under the ceiling (genlevel.h), so the thin gap
 * above one sees its back. */
static int tg_is_air(const tg_model_t *m, vec3_t p, tg_rng_t *r, int rays)
{
    int front = 0;
    for (int k = 0; k < rays; k++) {
        vec3_t dir = tg_dir(r);
        double t;
        int h = tg_first(m, p, dir, &t);
        if (h >= 0 && (v3_dot(dir, m->poly[h].nrm) < 0 || m->poly[h].emissive))
            front++;
    }
    if (front != 0 && front != rays)
        fprintf(stderr, "point (%g %g %g): %d of %d first hits are front faces\n", p.x, p.y, p.z, front, rays);
    ASSERT(front == 0 || front == rays);
    return front == rays;
}

static scene_t *tg_build(const genlevel_opts_t *o)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    int rc = genlevel_build(s, o, &err);
    if (rc < 0)
        fprintf(stderr, "genlevel_build: %s\n", err.msg);
    ASSERT(rc == 0);
    return s;
}

/* ---- cells, found from their ceiling panels -------------------------------- */

typedef struct tg_cell {
    vec3_t panel;      /* panel centroid */
    double hx, hz;     /* panel half sizes */
    double floor_y;    /* floor straight below the panel */
    vec3_t centre;     /* half way between floor and panel */
    int i, j, storey;  /* grid cell, from the layout contract */
} tg_cell_t;

static tg_cell_t *tg_cells(const tg_model_t *m, double S, int *ncells)
{
    tg_cell_t *c = calloc((size_t)m->n, sizeof *c);
    ASSERT(c);
    int n = 0;
    double storey_pitch = S / 2 + S / 16;
    for (int k = 0; k < m->n; k++) {
        const tg_poly_t *q = &m->poly[k];
        if (!q->emissive)
            continue;
        tg_cell_t *e = &c[n++];
        e->panel = tg_centroid(q);
        e->hx = (q->hi.x - q->lo.x) / 2;
        e->hz = (q->hi.z - q->lo.z) / 2;
        /* The floor: the first hit straight down, a front face facing up. */
        double t;
        int h = tg_first(m, e->panel, v3(0, -1, 0), &t);
        ASSERT(h >= 0);
        ASSERT(m->poly[h].nrm.y > 0.999);
        e->floor_y = e->panel.y - t;
        e->centre = v3(e->panel.x, (e->panel.y + e->floor_y) / 2, e->panel.z);
        e->i = (int)floor(e->panel.x / S);
        e->j = (int)floor(e->panel.z / S);
        e->storey = (int)floor(e->floor_y / storey_pitch + 0.5);
    }
    *ncells = n;
    return c;
}

/* Polygons whose bounds touch the box lo..hi (grown by g). */
static int tg_polys_in_box(const tg_model_t *m, vec3_t lo, vec3_t hi, double g, int *out)
{
    int n = 0;
    for (int k = 0; k < m->n; k++) {
        const tg_poly_t *q = &m->poly[k];
        if (q->hi.x >= lo.x - g && q->lo.x <= hi.x + g && q->hi.y >= lo.y - g && q->lo.y <= hi.y + g &&
            q->hi.z >= lo.z - g && q->lo.z <= hi.z + g)
            out[n++] = k;
    }
    return n;
}

/* ---- tests ------------------------------------------------------------------ */

/* From points in the air under every panel, every ray ends on a polygon
 * seen from its front: nothing escapes (sealed) and no back face shows
 * (consistent orientation). */
TEST(genlevel_sealed_and_oriented)
{
    /* A default-sized level, two storeys, and the small grids where
     * corridors and doorways run into the edges (1x1 has no doorway). */
    genlevel_opts_t o[] = {{.target_polys = 2000, .seed = 3},
                           {.rooms_x = 4, .rooms_y = 3, .floors = 2, .seed = 9},
                           {.rooms_x = 1, .rooms_y = 1, .seed = 1},
                           {.rooms_x = 1, .rooms_y = 6, .seed = 2},
                           {.rooms_x = 7, .rooms_y = 1, .seed = 3},
                           {.rooms_x = 5, .rooms_y = 5, .seed = 77, .room_size = 3}};
    for (size_t v = 0; v < RB_COUNTOF(o); v++) {
        scene_t *s = tg_build(&o[v]);
        tg_model_t m;
        tg_model_init(&m, s);
        int ncells;
        tg_cell_t *cells = tg_cells(&m, o[v].room_size > 0 ? o[v].room_size : 8, &ncells);
        ASSERT(ncells > 0);
        tg_rng_t r = {0x1234567u + (uint64_t)v};
        long rays = 0;
        for (int c = 0; c < ncells; c++)
            for (int k = 0; k < 6; k++) {
                const tg_cell_t *e = &cells[c];
                double span = e->panel.y - e->floor_y;
                vec3_t p = v3(e->panel.x + (2 * tg_rand(&r) - 1) * 0.9 * e->hx,
                              e->floor_y + span * (0.05 + 0.9 * tg_rand(&r)),
                              e->panel.z + (2 * tg_rand(&r) - 1) * 0.9 * e->hz);
                for (int d = 0; d < 8; d++) {
                    vec3_t dir = tg_dir(&r);
                    double t;
                    int h = tg_first(&m, p, dir, &t);
                    if (h < 0 || !(v3_dot(dir, m.poly[h].nrm) < 0))
                        fprintf(stderr, "from (%g %g %g) dir (%g %g %g): hit %d\n", p.x, p.y, p.z, dir.x,
                                dir.y, dir.z, h);
                    ASSERT(h >= 0);
                    ASSERT(v3_dot(dir, m.poly[h].nrm) < 0);
                    rays++;
                }
            }
        ASSERT(rays >= 6 * 8 * ncells);
        free(cells);
        free(m.poly);
        scene_free(s);
    }
}

/* Every polygon faces air (a point just in front of it is air) and, except
 * the floating emitters, has solid behind it: walls have thickness and
 * nothing sticks out into the void. */
TEST(genlevel_every_polygon_faces_air)
{
    genlevel_opts_t o = {.target_polys = 1500, .seed = 11};
    scene_t *s = tg_build(&o);
    tg_model_t m;
    tg_model_init(&m, s);
    tg_rng_t r = {0xabcdefu};
    double delta = 1e-4 * m.ext;
    int emitters = 0;
    for (int k = 0; k < m.n; k++) {
        const tg_poly_t *q = &m.poly[k];
        vec3_t c = tg_centroid(q);
        ASSERT(tg_is_air(&m, v3_add(c, v3_scale(q->nrm, delta)), &r, 3));
        if (q->emissive) {
            /* Floating just under the ceiling: air on both sides. */
            ASSERT(tg_is_air(&m, v3_sub(c, v3_scale(q->nrm, delta)), &r, 3));
            emitters++;
        } else {
            ASSERT(!tg_is_air(&m, v3_sub(c, v3_scale(q->nrm, delta)), &r, 3));
        }
    }
    ASSERT(emitters > 0);
    free(m.poly);
    scene_free(s);
}

/* The grid sizes itself to the polygon target. */
TEST(genlevel_polygon_count_tracks_target)
{
    int targets[] = {1000, 2000, 10000, 50000};
    for (size_t k = 0; k < RB_COUNTOF(targets); k++) {
        genlevel_opts_t o = {.target_polys = targets[k], .seed = 1 + (unsigned)k};
        scene_t *s = tg_build(&o);
        fprintf(stderr, "target %d: %d polygons\n", targets[k], s->npolys);
        ASSERT(s->npolys >= targets[k] * 0.8 && s->npolys <= targets[k] * 1.2);
        ASSERT_EQ(s->stats.dropped, 0);
        scene_free(s);
    }
    /* The default target, and with two storeys. */
    genlevel_opts_t d = {0};
    scene_t *s = tg_build(&d);
    ASSERT(s->npolys >= 1600 && s->npolys <= 2400);
    scene_free(s);
    genlevel_opts_t f = {.target_polys = 4000, .floors = 2};
    s = tg_build(&f);
    ASSERT(s->npolys >= 3200 && s->npolys <= 4800);
    scene_free(s);
}

/* The layout contract of genlevel.h: bounds from the grid, wall thickness
 * and storey height; one emitter per cell; materials. */
TEST(genlevel_layout_contract)
{
    double S = 10;
    genlevel_opts_t o = {.rooms_x = 3, .rooms_y = 5, .floors = 2, .room_size = S, .seed = 4};
    scene_t *s = tg_build(&o);
    double t = S / 16;
    ASSERT_NEAR(s->mins.x, t / 2, 1e-12);
    ASSERT_NEAR(s->mins.z, t / 2, 1e-12);
    ASSERT_NEAR(s->mins.y, 0, 1e-12);
    ASSERT_NEAR(s->maxs.x, 3 * S - t / 2, 1e-12);
    ASSERT_NEAR(s->maxs.z, 5 * S - t / 2, 1e-12);
    ASSERT_NEAR(s->maxs.y, (S / 2 + t) + S / 2, 1e-12);
    const char *names[] = {"wall", "floor", "ceiling", "pillar", "light"};
    for (size_t k = 0; k < RB_COUNTOF(names); k++)
        ASSERT(scene_find_material(s, names[k]) >= 0);
    int light = scene_find_material(s, "light");
    ASSERT(s->mats[light].ke.x > 0 && s->mats[light].ke.y > 0 && s->mats[light].ke.z > 0);
    int emitters = 0, seen[2][5][3] = {{{0}}};
    for (int i = 0; i < s->npolys; i++) {
        int m = s->polys[i].material;
        vec3_t ke = s->mats[m].ke;
        if (m != light) {
            ASSERT(ke.x == 0 && ke.y == 0 && ke.z == 0);
            continue;
        }
        emitters++;
        /* Facing down, centred over its cell. */
        ASSERT(s->polys[i].plane.n.y < -0.999);
        winding_t *w = scene_poly_winding(s, i);
        vec3_t c = winding_centroid(w);
        winding_free(w);
        int ci = (int)floor(c.x / S), cj = (int)floor(c.z / S), k = c.y > S / 2 + t ? 1 : 0;
        ASSERT(ci >= 0 && ci < 3 && cj >= 0 && cj < 5);
        ASSERT_NEAR(c.x, (ci + 0.5) * S, 1e-9);
        ASSERT_NEAR(c.z, (cj + 0.5) * S, 1e-9);
        seen[k][cj][ci]++;
    }
    ASSERT_EQ(emitters, 3 * 5 * 2);
    for (int k = 0; k < 2; k++)
        for (int j = 0; j < 5; j++)
            for (int i = 0; i < 3; i++)
                ASSERT_EQ(seen[k][j][i], 1);
    scene_free(s);
}

/* Same seed, same polygons; another seed, another layout. */
TEST(genlevel_deterministic)
{
    genlevel_opts_t o = {.target_polys = 3000, .seed = 42};
    scene_t *a = tg_build(&o), *b = tg_build(&o);
    ASSERT_EQ(a->npolys, b->npolys);
    ASSERT_EQ(a->nverts, b->nverts);
    ASSERT(memcmp(a->verts, b->verts, (size_t)a->nverts * sizeof *a->verts) == 0);
    for (int i = 0; i < a->npolys; i++) {
        ASSERT_EQ(a->polys[i].n, b->polys[i].n);
        ASSERT_EQ(a->polys[i].first, b->polys[i].first);
        ASSERT_EQ(a->polys[i].material, b->polys[i].material);
    }
    /* Other seeds on the same grid: the layouts all differ. */
    genlevel_opts_t g = {.rooms_x = 8, .rooms_y = 8};
    scene_t *v[4];
    for (int k = 0; k < 4; k++) {
        g.seed = 100 + (unsigned)k;
        v[k] = tg_build(&g);
    }
    for (int x = 0; x < 4; x++)
        for (int y = x + 1; y < 4; y++)
            ASSERT(v[x]->nverts != v[y]->nverts ||
                   memcmp(v[x]->verts, v[y]->verts, (size_t)v[x]->nverts * sizeof *v[x]->verts) != 0);
    for (int k = 0; k < 4; k++)
        scene_free(v[k]);
    scene_free(a);
    scene_free(b);
}

/* 2-D overlap of two coplanar convex polygons by separating axes, on the
 * plane's two dominant axes: 1 if their interiors overlap by more than tol. */
static int tg_overlap2d(const tg_poly_t *a, const tg_poly_t *b, int ax, int ay, double tol)
{
    const tg_poly_t *pp[2] = {a, b};
    for (int w = 0; w < 2; w++) {
        const tg_poly_t *q = pp[w];
        for (int i = 0; i < q->n; i++) {
            vec3_t p0 = q->p[i], p1 = q->p[(i + 1) % q->n];
            double ex = v3_comp(p1, ax) - v3_comp(p0, ax), ey = v3_comp(p1, ay) - v3_comp(p0, ay);
            double nx = -ey, ny = ex, l = sqrt(nx * nx + ny * ny);
            nx /= l, ny /= l;
            double mn[2] = {INFINITY, INFINITY}, mx[2] = {-INFINITY, -INFINITY};
            for (int z = 0; z < 2; z++)
                for (int k = 0; k < pp[z]->n; k++) {
                    double v = v3_comp(pp[z]->p[k], ax) * nx + v3_comp(pp[z]->p[k], ay) * ny;
                    mn[z] = fmin(mn[z], v);
                    mx[z] = fmax(mx[z], v);
                }
            if (mx[0] <= mn[1] + tol || mx[1] <= mn[0] + tol)
                return 0;
        }
    }
    return 1;
}

/* Every polygon planar, convex, not thin; none overlaps a coplanar one. */
TEST(genlevel_polygons_well_formed)
{
    genlevel_opts_t o = {.target_polys = 2500, .seed = 5};
    scene_t *s = tg_build(&o);
    tg_model_t m;
    tg_model_init(&m, s);
    double S = 8, min_width = INFINITY;
    for (int k = 0; k < m.n; k++) {
        const tg_poly_t *q = &m.poly[k];
        ASSERT(q->n >= 3);
        for (int i = 0; i < q->n; i++)
            ASSERT(fabs(v3_dot(q->nrm, q->p[i]) - q->d) <= m.eps);
        /* Convex and counter-clockwise about its own normal, no collinear
         * points: every corner turns left. */
        double longest = 0;
        for (int i = 0; i < q->n; i++) {
            vec3_t e0 = v3_sub(q->p[(i + 1) % q->n], q->p[i]);
            vec3_t e1 = v3_sub(q->p[(i + 2) % q->n], q->p[(i + 1) % q->n]);
            ASSERT(v3_dot(v3_cross(e0, e1), q->nrm) > 1e-9 * v3_len(e0) * v3_len(e1));
            longest = fmax(longest, v3_len(e0));
        }
        double area = tg_area(q->p, q->n);
        ASSERT(area > 0);
        ASSERT_NEAR(area, s->polys[k].area, 1e-9 * area);
        min_width = fmin(min_width, area / longest);
    }
    /* genlevel.h: nothing thinner than S/64 (for a rectangle, area over
     * the longest side is its width). */
    ASSERT(min_width >= S / 64 * (1 - 1e-9));

    /* The scene's own checks agree (a cross-check, not the truth: the
     * brute-force pass below is). */
    ASSERT_EQ(s->stats.dropped, 0);
    ASSERT_EQ(s->stats.split_faces, 0);
    ASSERT_EQ(s->stats.duplicates, 0);
    ASSERT_EQ(s->stats.coincident, 0);

    /* Coplanar overlap, all pairs (bounds first). */
    for (int a = 0; a < m.n; a++)
        for (int b = a + 1; b < m.n; b++) {
            const tg_poly_t *p = &m.poly[a], *q = &m.poly[b];
            if (p->hi.x < q->lo.x || q->hi.x < p->lo.x || p->hi.y < q->lo.y || q->hi.y < p->lo.y ||
                p->hi.z < q->lo.z || q->hi.z < p->lo.z)
                continue;
            double c = v3_dot(p->nrm, q->nrm);
            if (fabs(c) < 1 - 1e-9 || fabs(p->d - (c > 0 ? q->d : -q->d)) > m.eps * 10)
                continue;
            vec3_t an = v3(fabs(p->nrm.x), fabs(p->nrm.y), fabs(p->nrm.z));
            int drop = an.x >= an.y && an.x >= an.z ? 0 : an.y >= an.z ? 1 : 2;
            int overl = tg_overlap2d(p, q, (drop + 1) % 3, (drop + 2) % 3, 1e-9 * m.ext);
            if (overl)
                fprintf(stderr, "polygons %d and %d overlap\n", a, b);
            ASSERT(!overl);
        }
    free(m.poly);
    scene_free(s);
}

/* ---- a tiny OBJ/MTL reader, for the round trip ------------------------------ */

typedef struct tg_obj {
    vec3_t *v;
    int nv, cap_v;
    int *fv;            /* face vertex indices (0-based), concatenated */
    int nfv, cap_fv;
    int *fstart;        /* face k: fv[fstart[k] .. fstart[k + 1]) */
    int *fmat;          /* index into mat names */
    int nf, cap_f;
    char mat[16][64];
    int nmat;
    char mtllib[256];
} tg_obj_t;

static void tg_obj_read(tg_obj_t *o, const char *path)
{
    memset(o, 0, sizeof *o);
    FILE *f = fopen(path, "r");
    ASSERT(f);
    char line[1024];
    int cur = -1;
    o->fstart = malloc(sizeof *o->fstart);
    o->fstart[0] = 0;
    while (fgets(line, sizeof line, f)) {
        if (line[0] == 'v' && line[1] == ' ') {
            if (o->nv == o->cap_v) {
                o->cap_v = o->cap_v ? 2 * o->cap_v : 1024;
                o->v = realloc(o->v, (size_t)o->cap_v * sizeof *o->v);
            }
            vec3_t *p = &o->v[o->nv++];
            ASSERT(sscanf(line + 2, "%lf %lf %lf", &p->x, &p->y, &p->z) == 3);
        } else if (line[0] == 'f' && line[1] == ' ') {
            char *p = line + 2, *end;
            for (;;) {
                long k = strtol(p, &end, 10);
                if (end == p)
                    break;
                ASSERT(k >= 1 && k <= o->nv);
                if (o->nfv == o->cap_fv) {
                    o->cap_fv = o->cap_fv ? 2 * o->cap_fv : 4096;
                    o->fv = realloc(o->fv, (size_t)o->cap_fv * sizeof *o->fv);
                }
                o->fv[o->nfv++] = (int)k - 1;
                p = end;
            }
            if (o->nf + 1 >= o->cap_f) {
                o->cap_f = o->cap_f ? 2 * o->cap_f : 1024;
                o->fstart = realloc(o->fstart, (size_t)(o->cap_f + 1) * sizeof *o->fstart);
                o->fmat = realloc(o->fmat, (size_t)o->cap_f * sizeof *o->fmat);
            }
            o->fmat[o->nf] = cur;
            o->fstart[++o->nf] = o->nfv;
        } else if (!strncmp(line, "usemtl ", 7)) {
            char name[64];
            ASSERT(sscanf(line + 7, "%63s", name) == 1);
            cur = -1;
            for (int k = 0; k < o->nmat; k++)
                if (!strcmp(o->mat[k], name))
                    cur = k;
            if (cur < 0) {
                ASSERT(o->nmat < 16);
                snprintf(o->mat[o->nmat], sizeof o->mat[0], "%s", name);
                cur = o->nmat++;
            }
        } else if (!strncmp(line, "mtllib ", 7)) {
            ASSERT(sscanf(line + 7, "%255s", o->mtllib) == 1);
        }
    }
    fclose(f);
}

static void tg_obj_free(tg_obj_t *o)
{
    free(o->v);
    free(o->fv);
    free(o->fstart);
    free(o->fmat);
}

/* Written, read back with the reader above: same faces, same points bit
 * for bit, shared vertices, total area from an independent sum, and an
 * MTL with the materials' Kd and Ke. */
TEST(genlevel_obj_round_trip)
{
    genlevel_opts_t o = {.target_polys = 2000, .seed = 8};
    scene_t *s = tg_build(&o);
    char path[512], mpath[512];
    snprintf(path, sizeof path, "%s/level.obj", test_tmpdir());
    rb_err_t err = {{0}};
    ASSERT_EQ(genlevel_write_obj(s, path, &err), 0);
    tg_obj_t ob;
    tg_obj_read(&ob, path);
    ASSERT_EQ(ob.nf, s->npolys);
    ASSERT(ob.nv < s->nverts / 2); /* rectangles share their corners */
    double area_obj = 0, area_scene = 0;
    for (int k = 0; k < ob.nf; k++) {
        int n = ob.fstart[k + 1] - ob.fstart[k];
        ASSERT_EQ(n, s->polys[k].n);
        vec3_t p[64];
        ASSERT(n <= 64);
        for (int i = 0; i < n; i++) {
            p[i] = ob.v[ob.fv[ob.fstart[k] + i]];
            vec3_t q = s->verts[s->polys[k].first + i];
            ASSERT(p[i].x == q.x && p[i].y == q.y && p[i].z == q.z);
        }
        area_obj += tg_area(p, n);
        area_scene += tg_area(&s->verts[s->polys[k].first], n);
        ASSERT(ob.fmat[k] >= 0);
        ASSERT(!strcmp(ob.mat[ob.fmat[k]], s->mats[s->polys[k].material].name));
    }
    ASSERT_NEAR(area_obj, area_scene, 1e-9 * area_scene);
    ASSERT_NEAR(scene_area(s), area_obj, 1e-9 * area_obj);

    ASSERT(!strcmp(ob.mtllib, "level.mtl"));
    snprintf(mpath, sizeof mpath, "%s/level.mtl", test_tmpdir());
    FILE *f = fopen(mpath, "r");
    ASSERT(f);
    char line[256], cur[64] = "";
    int found = 0;
    while (fgets(line, sizeof line, f)) {
        double r, g, b;
        if (sscanf(line, "newmtl %63s", cur) == 1)
            found++;
        int m = scene_find_material(s, cur);
        if (sscanf(line, "Kd %lf %lf %lf", &r, &g, &b) == 3) {
            ASSERT(m >= 0);
            ASSERT_NEAR(r, s->mats[m].kd.x, 1e-5);
            ASSERT_NEAR(b, s->mats[m].kd.z, 1e-5);
        }
        if (sscanf(line, "Ke %lf %lf %lf", &r, &g, &b) == 3) {
            ASSERT(m >= 0);
            ASSERT_NEAR(g, s->mats[m].ke.y, 1e-5 * fmax(1, g));
            ASSERT((r > 0) == !strcmp(cur, "light"));
        }
    }
    fclose(f);
    ASSERT_EQ(found, s->nmats);
    tg_obj_free(&ob);

    /* An unwritable path is an I/O error naming it. */
    ASSERT_EQ(genlevel_write_obj(s, "/nonexistent-dir/x.obj", &err), RB_EIO);
    ASSERT(strstr(err.msg, "/nonexistent-dir/x."));
    scene_free(s);
}

TEST(genlevel_bad_options)
{
    rb_err_t err = {{0}};
    scene_t *s = scene_new();
    genlevel_opts_t o = {.target_polys = -5};
    ASSERT_EQ(genlevel_build(s, &o, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "target_polys"));
    genlevel_opts_t r = {.room_size = -1};
    ASSERT_EQ(genlevel_build(s, &r, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "room_size"));
    genlevel_opts_t n = {.room_size = NAN};
    ASSERT_EQ(genlevel_build(s, &n, &err), RB_EINVAL);
    genlevel_opts_t t = {.tessellate = GENLEVEL_MAX_TESSELLATE + 1};
    ASSERT_EQ(genlevel_build(s, &t, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "tessellate"));
    genlevel_opts_t big = {.rooms_x = 4096, .rooms_y = 4096};
    ASSERT_EQ(genlevel_build(s, &big, &err), RB_ELIMIT);
    ASSERT_EQ(s->npolys, 0);
    scene_free(s);
}

/* Visibility is limited: the rooms of a storey are all connected by sight
 * through doorways between neighbours (every space is reachable), yet
 * most pairs of cells cannot see each other, and cells three apart in a
 * row almost never do. Sight is sampled: random air points in each cell's
 * square, all pairs of them tested against every polygon near the pair. */
TEST(genlevel_visibility_is_limited)
{
    double S = 8;
    genlevel_opts_t o = {.target_polys = 2000, .seed = 2};
    scene_t *s = tg_build(&o);
    tg_model_t m;
    tg_model_init(&m, s);
    int nc;
    tg_cell_t *cells = tg_cells(&m, S, &nc);
    int nx = 0, ny = 0;
    for (int c = 0; c < nc; c++) {
        nx = RB_MAX(nx, cells[c].i + 1);
        ny = RB_MAX(ny, cells[c].j + 1);
        ASSERT_EQ(cells[c].storey, 0);
    }
    ASSERT_EQ(nc, nx * ny); /* one panel per cell */
    int *at = malloc(sizeof(int) * (size_t)(nx * ny));
    for (int c = 0; c < nc; c++)
        at[cells[c].i + cells[c].j * nx] = c;

    /* Air samples per cell: in the cell's square, below its panel, kept if
     * the brute-force caster calls them air. */
    enum { NPTS = 40 };
    vec3_t *pts = malloc(sizeof(vec3_t) * (size_t)nc * NPTS);
    tg_rng_t r = {0x9e3779b97f4a7c15ull};
    for (int c = 0; c < nc; c++) {
        int got = 0;
        for (int tries = 0; got < NPTS; tries++) {
            ASSERT(tries < 2000);
            const tg_cell_t *e = &cells[c];
            double span = e->panel.y - e->floor_y;
            vec3_t p = v3((e->i + tg_rand(&r)) * S, e->floor_y + span * (0.03 + 0.55 * tg_rand(&r)),
                          (e->j + tg_rand(&r)) * S);
            if (tg_is_air(&m, p, &r, 2))
                pts[c * NPTS + got++] = p;
        }
    }
    int *local = malloc(sizeof(int) * (size_t)m.n);

    /* Neighbours: does any sample pair see through? Union-find over cells. */
    int *uf = malloc(sizeof(int) * (size_t)nc);
    for (int c = 0; c < nc; c++)
        uf[c] = c;
    int adjacent = 0, adjacent_seen = 0;
    for (int c = 0; c < nc; c++)
        for (int dir = 0; dir < 2; dir++) {
            int i2 = cells[c].i + (dir == 0), j2 = cells[c].j + (dir == 1);
            if (i2 >= nx || j2 >= ny)
                continue;
            int c2 = at[i2 + j2 * nx];
            adjacent++;
            vec3_t lo = v3(fmin(cells[c].i, i2) * S, -1, fmin(cells[c].j, j2) * S);
            vec3_t hi = v3((fmax(cells[c].i, i2) + 1) * S, S, (fmax(cells[c].j, j2) + 1) * S);
            int nl = tg_polys_in_box(&m, lo, hi, 1e-6, local);
            int seen = 0;
            for (int a = 0; a < NPTS && !seen; a++)
                for (int b = 0; b < NPTS && !seen; b++)
                    seen = !tg_blocked(&m, local, nl, pts[c * NPTS + a], pts[c2 * NPTS + b]);
            if (seen) {
                adjacent_seen++;
                int x = c, y = c2;
                while (uf[x] != x)
                    x = uf[x];
                while (uf[y] != y)
                    y = uf[y];
                uf[x] = y;
            }
        }
    int roots = 0;
    for (int c = 0; c < nc; c++)
        roots += uf[c] == c;
    fprintf(stderr, "%d cells, %d neighbour pairs, %d see each other, %d components\n", nc, adjacent,
            adjacent_seen, roots);
    ASSERT_EQ(roots, 1);                   /* every cell reachable through doorways */
    ASSERT(adjacent_seen < adjacent * 0.9); /* but not every shared wall has one */

    /* Centre to centre, all pairs: most are blocked. */
    int *all = malloc(sizeof(int) * (size_t)m.n);
    for (int k = 0; k < m.n; k++)
        all[k] = k;
    long pairs = 0, visible = 0;
    for (int a = 0; a < nc; a++)
        for (int b = a + 1; b < nc; b++) {
            pairs++;
            visible += !tg_blocked(&m, all, m.n, cells[a].centre, cells[b].centre);
        }
    fprintf(stderr, "centres: %ld of %ld pairs see each other\n", visible, pairs);
    ASSERT(visible < pairs / 4);

    /* Three apart in a row or column, any sample pair: rarely. */
    int three = 0, three_seen = 0;
    for (int c = 0; c < nc; c++)
        for (int dir = 0; dir < 2; dir++) {
            int i2 = cells[c].i + 3 * (dir == 0), j2 = cells[c].j + 3 * (dir == 1);
            if (i2 >= nx || j2 >= ny)
                continue;
            int c2 = at[i2 + j2 * nx];
            three++;
            vec3_t lo = v3(fmin(cells[c].i, i2) * S, -1, fmin(cells[c].j, j2) * S);
            vec3_t hi = v3((fmax(cells[c].i, i2) + 1) * S, S, (fmax(cells[c].j, j2) + 1) * S);
            int nl = tg_polys_in_box(&m, lo, hi, 1e-6, local);
            int seen = 0;
            for (int a = 0; a < NPTS && !seen; a++)
                for (int b = 0; b < NPTS && !seen; b++)
                    seen = !tg_blocked(&m, local, nl, pts[c * NPTS + a], pts[c2 * NPTS + b]);
            three_seen += seen;
        }
    fprintf(stderr, "three apart: %d of %d pairs see each other\n", three_seen, three);
    ASSERT(three > 0);
    ASSERT(three_seen < three / 4);

    free(all);
    free(uf);
    free(local);
    free(pts);
    free(at);
    free(cells);
    free(m.poly);
    scene_free(s);
}

/* 200k polygons in well under a second (generous for a loaded machine and
 * sanitizers: the real figure is printed). */
TEST(genlevel_large_is_fast)
{
    genlevel_opts_t o = {.target_polys = 200000, .seed = 1};
    double t0 = rb_now();
    scene_t *s = tg_build(&o);
    double dt = rb_now() - t0;
    fprintf(stderr, "200k target: %d polygons in %.3f s\n", s->npolys, dt);
    ASSERT(s->npolys >= 160000 && s->npolys <= 240000);
    ASSERT(dt < 10);
    scene_free(s);
}

/* The committed sample is what the command in scenes/rooms/README.md
 * writes (--polys 2000 --seed 1), and radbake-genlevel rejects bad options
 * naming them. Needs the binary: run through `make test`. */
TEST(genlevel_cli_and_sample)
{
    const char *bin = test_bin("radbake-genlevel");
    struct stat st;
    if (stat(bin, &st) != 0) {
        fprintf(stderr, "skipped: %s not built\n", bin);
        return;
    }
    char cmd[4096];
    char *out = NULL;
    snprintf(cmd, sizeof cmd, "%s --polys 2000 --seed 1 -o %s/rooms.obj", bin, test_tmpdir());
    ASSERT_EQ(test_run(cmd, &out), 0);
    ASSERT(strstr(out, "polygons"));
    free(out);
    /* test_path returns a static buffer: one call per string. */
    char sample[1024];
    snprintf(sample, sizeof sample, "%s", test_path("scenes/rooms/rooms"));
    snprintf(cmd, sizeof cmd, "cmp %s/rooms.obj '%s.obj' && cmp %s/rooms.mtl '%s.mtl'", test_tmpdir(), sample,
             test_tmpdir(), sample);
    ASSERT_EQ(test_run(cmd, NULL), 0);

    const char *bad[][2] = {{"--polys x", "--polys"}, {"--rooms 3by4", "--rooms"},
                            {"--room-size -2", "--room-size"}, {"--seed", "--seed"},
                            {"--frobnicate 1", "--frobnicate"}};
    for (size_t k = 0; k < RB_COUNTOF(bad); k++) {
        snprintf(cmd, sizeof cmd, "%s %s -o %s/x.obj", bin, bad[k][0], test_tmpdir());
        ASSERT_EQ(test_run(cmd, &out), 2);
        ASSERT(strstr(out, bad[k][1]));
        free(out);
    }
    snprintf(cmd, sizeof cmd, "%s --polys 100", bin);
    ASSERT_EQ(test_run(cmd, &out), 2);
    ASSERT(strstr(out, "-o"));
    free(out);
}

/* Tessellated: each rectangle as T x T coplanar pieces, so T^2 times the
 * polygons over the same area, on the same planes: the BSP's cells follow
 * the planes, not the polygons (the split order its heuristic picks may
 * differ, not the count's order). With only a polygon target the grid is
 * sized by the pieces. */
TEST(genlevel_tessellated_same_cells)
{
    genlevel_opts_t a = {.rooms_x = 3, .rooms_y = 2, .seed = 5}, b = a;
    b.tessellate = 4;
    scene_t *sa = scene_new(), *sb = scene_new();
    rb_err_t err = {{0}};
    ASSERT_EQ(genlevel_build(sa, &a, &err), 0);
    ASSERT_EQ(genlevel_build(sb, &b, &err), 0);
    ASSERT_EQ(sb->npolys, 16 * sa->npolys);
    ASSERT_NEAR(scene_area(sb), scene_area(sa), scene_area(sa) * 1e-12);
    bsp_t *ba = bsp_build(sa, NULL, NULL), *bb = bsp_build(sb, NULL, NULL);
    ASSERT(ba && bb);
    fprintf(stderr, "tessellated 4x4: %d polygons, %d leaves (whole: %d polygons, %d leaves)\n", sb->npolys,
            bb->nleaves, sa->npolys, ba->nleaves);
    ASSERT(bb->nleaves <= 2 * ba->nleaves && bb->nleaves * 8 < sb->npolys);
    bsp_free(ba);
    bsp_free(bb);
    scene_free(sa);
    scene_free(sb);
    genlevel_opts_t c = {.target_polys = 20000, .tessellate = 8, .seed = 1};
    scene_t *sc = scene_new();
    ASSERT_EQ(genlevel_build(sc, &c, &err), 0);
    ASSERT(sc->npolys > 15000 && sc->npolys < 25000);
    scene_free(sc);
}
