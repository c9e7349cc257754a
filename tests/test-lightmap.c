/*
 * test-lightmap.c - the atlas against brute force and against fields whose
 * answer is known: charts never overlap and cover their polygons for every
 * bilinear lookup; a constant field comes out exactly; a linear field is
 * continuous across polygon boundaries and within the kernel's reach of
 * the truth; a wall keeps a dark room exactly dark; the result does not
 * depend on the thread count; oversized atlases fail with a suggestion.
 */
#include "bsp.h"
#include "fixtures.h"
#include "lightmap.h"
#include "patch.h"
#include "test.h"
#include "trace.h"

#include <string.h>

/* Floor rectangle [x0,x1] x [z0,z1] at y = 0, facing +y. */
static void add_floor(scene_t *s, int m, double x0, double x1, double z0, double z1)
{
    fx_quad(s, v3(x0, 0, z1), v3(x1, 0, z1), v3(x1, 0, z0), v3(x0, 0, z0), m);
}


/* World position of atlas texel (ax, ay) in polygon poly's chart. */
static vec3_t texel_world(const lightmap_t *lm, int poly, int ax, int ay)
{
    const lightmap_chart_t *ch = &lm->charts[poly];
    const scene_poly_t *sp = &lm->scene->polys[poly];
    double a = ((double)ch->s0 + (ax - ch->x) + 0.5) * lm->luxel;
    double b = ((double)ch->t0 + (ay - ch->y) + 0.5) * lm->luxel;
    return v3_add(v3_add(v3_scale(ch->u, a), v3_scale(ch->v, b)), v3_scale(sp->plane.n, sp->plane.d));
}

static unsigned lcg(unsigned *st)
{
    *st = *st * 1664525u + 1013904223u;
    return *st >> 8;
}

static double urand(unsigned *st)
{
    return (lcg(st) & 0xffffff) / (double)0x1000000;
}

/* A random point of polygon i (a convex combination of its vertices,
 * edges and corners included). */
static vec3_t poly_point(const scene_t *s, int i, unsigned *st)
{
    const scene_poly_t *sp = &s->polys[i];
    int mode = (int)(lcg(st) % 4);
    if (mode == 0)
        return s->verts[sp->first + (int)(lcg(st) % (unsigned)sp->n)];
    if (mode == 1) {
        int e = (int)(lcg(st) % (unsigned)sp->n);
        return v3_lerp(s->verts[sp->first + e], s->verts[sp->first + (e + 1) % sp->n], urand(st));
    }
    double wsum = 0;
    vec3_t p = v3(0, 0, 0);
    for (int k = 0; k < sp->n; k++) {
        double w = urand(st) + 1e-3;
        wsum += w;
        p = v3_add(p, v3_scale(s->verts[sp->first + k], w));
    }
    return v3_scale(p, 1 / wsum);
}

/* Brute force: chart rectangles inside the atlas, pairwise disjoint (a
 * count per texel), owner[] says the same; every bilinear lookup on a
 * polygon reads only its own chart; UVs in [0, 1] and consistent. */
static void check_atlas(const lightmap_t *lm)
{
    const scene_t *s = lm->scene;
    int W = lm->w, H = lm->h;
    ASSERT(W > 0 && H > 0 && W <= LIGHTMAP_MAX_SIZE && H <= LIGHTMAP_MAX_SIZE);
    int *count = calloc((size_t)W * H, sizeof *count);
    int *who = malloc((size_t)W * H * sizeof *who);
    for (int t = 0; t < W * H; t++)
        who[t] = -1;
    for (int i = 0; i < s->npolys; i++) {
        const lightmap_chart_t *ch = &lm->charts[i];
        ASSERT(ch->x >= 0 && ch->y >= 0 && ch->x + ch->w <= W && ch->y + ch->h <= H);
        for (int y = ch->y; y < ch->y + ch->h; y++)
            for (int x = ch->x; x < ch->x + ch->w; x++) {
                count[y * W + x]++;
                who[y * W + x] = i;
            }
    }
    for (int t = 0; t < W * H; t++) {
        ASSERT(count[t] <= 1);
        ASSERT_EQ(lm->owner[t], who[t]);
        ASSERT((lm->kind[t] == LIGHTMAP_EMPTY) == (who[t] < 0));
    }
    unsigned st = 99;
    for (int i = 0; i < s->npolys; i++) {
        const scene_poly_t *sp = &s->polys[i];
        const lightmap_chart_t *ch = &lm->charts[i];
        /* The chart spans the polygon's extent at luxel size plus the
         * border on each side. */
        double lo = INFINITY, hi = -INFINITY, vlo = INFINITY, vhi = -INFINITY;
        for (int k = 0; k < sp->n; k++) {
            vec3_t p = s->verts[sp->first + k];
            lo = fmin(lo, v3_dot(ch->u, p));
            hi = fmax(hi, v3_dot(ch->u, p));
            vlo = fmin(vlo, v3_dot(ch->v, p));
            vhi = fmax(vhi, v3_dot(ch->v, p));
            float *uv = lm->uv[sp->first + k];
            ASSERT(uv[0] >= 0 && uv[0] <= 1 && uv[1] >= 0 && uv[1] <= 1);
            /* Vertices sit inside the chart, at least the border from its
             * sides. */
            double X = uv[0] * (double)W, Y = uv[1] * (double)H;
            ASSERT(X >= ch->x + lm->border - 1e-3 && X <= ch->x + ch->w - lm->border + 1e-3);
            ASSERT(Y >= ch->y + lm->border - 1e-3 && Y <= ch->y + ch->h - lm->border + 1e-3);
        }
        ASSERT((ch->w - 2 * lm->border) * lm->luxel >= hi - lo - 1e-9);
        ASSERT((ch->h - 2 * lm->border) * lm->luxel >= vhi - vlo - 1e-9);
        for (int r = 0; r < 200; r++) {
            vec3_t p = poly_point(s, i, &st);
            double X, Y;
            lightmap_texel_coords(lm, i, p, &X, &Y);
            int x0 = (int)floor(X - 0.5), y0 = (int)floor(Y - 0.5);
            for (int dy = 0; dy <= 1; dy++)
                for (int dx = 0; dx <= 1; dx++) {
                    int x = x0 + dx, y = y0 + dy;
                    ASSERT(x >= 0 && y >= 0 && x < W && y < H);
                    ASSERT_EQ(lm->owner[y * W + x], i);
                    ASSERT(lm->kind[y * W + x] == LIGHTMAP_INSIDE || lm->kind[y * W + x] == LIGHTMAP_EDGE);
                }
        }
    }
    /* Texels whose centre is on their polygon are INSIDE, others are not. */
    for (int y = 0; y < H; y++)
        for (int x = 0; x < W; x++) {
            int i = lm->owner[y * W + x];
            if (i < 0)
                continue;
            winding_t *w = scene_poly_winding(s, i);
            vec3_t c = texel_world(lm, i, x, y);
            int in = winding_contains(w, s->polys[i].plane.n, c, scene_epsilon(s) * 1e-3);
            int out = !winding_contains(w, s->polys[i].plane.n, c, scene_epsilon(s) * 4);
            if (in)
                ASSERT_EQ(lm->kind[y * W + x], LIGHTMAP_INSIDE);
            if (out)
                ASSERT(lm->kind[y * W + x] != LIGHTMAP_INSIDE);
            winding_free(w);
        }
    free(count);
    free(who);
}

TEST(lightmap_atlas_cornell)
{
    fx_lmbake_t k;
    scene_t *s = fx_load_obj(FX_CORNELL);
    fx_lmbake_open(&k, s, 0.2);
    for (int i = 0; i < k.ps->n; i++)
        k.rad[i] = v3(0.5, 0.5, 0.5);
    double sizes[] = {0.05, 0.031, 0.11};
    for (int t = 0; t < 3; t++) {
        rb_err_t err = {{0}};
        lightmap_opts_t o = {.border = t + 1, .pow2 = t == 2};
        lightmap_t *lm = lightmap_build_opts(s, k.b, k.ps, k.rad, NULL, sizes[t], &o, &err);
        ASSERT(lm);
        ASSERT_EQ(lm->border, t + 1);
        check_atlas(lm);
        if (t == 2)
            ASSERT((lm->w & (lm->w - 1)) == 0 && (lm->h & (lm->h - 1)) == 0);
        /* Near square and not wasteful. */
        ASSERT(lm->h <= 2 * lm->w && lm->w <= 2 * lm->h);
        if (t < 2)
            ASSERT(lm->stats.fill_ratio > 0.5);
        lightmap_free(lm);
    }
    fx_lmbake_free(&k);
}

TEST(lightmap_constant_field_is_exact)
{
    fx_lmbake_t k;
    scene_t *s = fx_load_obj(FX_CORNELL);
    fx_lmbake_open(&k, s, 0.15);
    const float c[3] = {0.3f, 0.6f, 0.9f};
    for (int i = 0; i < k.ps->n; i++)
        k.rad[i] = v3(c[0], c[1], c[2]);
    k.lm = lightmap_build(s, k.b, k.ps, k.rad, NULL, 0.04, NULL);
    ASSERT(k.lm);
    const lightmap_t *lm = k.lm;
    for (int t = 0; t < lm->w * lm->h; t++) {
        const float *px = lm->atlas->px + (size_t)t * 3;
        for (int ch = 0; ch < 3; ch++)
            ASSERT(px[ch] == (lm->owner[t] >= 0 ? c[ch] : 0.0f));
    }
    unsigned st = 5;
    for (int i = 0; i < s->npolys; i++)
        for (int r = 0; r < 50; r++) {
            vec3_t rgb;
            ASSERT(lightmap_sample(lm, i, poly_point(s, i, &st), &rgb) == 0);
            ASSERT_NEAR(rgb.x, c[0], 1e-6);
            ASSERT_NEAR(rgb.y, c[1], 1e-6);
            ASSERT_NEAR(rgb.z, c[2], 1e-6);
        }
    vec3_t rgb;
    ASSERT(lightmap_sample(lm, -1, v3(0, 0, 0), &rgb) == RB_EINVAL);
    ASSERT(lightmap_sample(lm, s->npolys, v3(0, 0, 0), &rgb) == RB_EINVAL);
    fx_lmbake_free(&k);
}

/* The linear field of the seam test. */
static vec3_t linear_field(vec3_t p)
{
    return v3(1 + 0.3 * p.x, 2 - 0.2 * p.z, 1.5 + 0.1 * p.x + 0.25 * p.z);
}
#define LINEAR_GRAD 0.2693 /* >= |grad| of every channel: sqrt(.1^2 + .25^2) = 0.2693 */

TEST(lightmap_linear_field_no_seams)
{
    /* An 8 x 6 floor cut into irregular strips and cells, not aligned with
     * the patch or texel grid; a T-junction in the middle row. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    double xs[] = {-4, -2.63, -0.71, 0.94, 2.2, 4};
    double zs[] = {-3, -1.37, 0.52, 3};
    for (int i = 0; i < 5; i++)
        for (int j = 0; j < 3; j++) {
            if (j == 1 && (i == 1 || i == 2)) {
                if (i == 1) /* one cell spanning two columns: T-junctions */
                    add_floor(s, m, xs[1], xs[3], zs[1], zs[2]);
                continue;
            }
            add_floor(s, m, xs[i], xs[i + 1], zs[j], zs[j + 1]);
        }
    fx_lmbake_t k;
    fx_lmbake_open(&k, s, 0.5);
    for (int i = 0; i < k.ps->n; i++)
        k.rad[i] = linear_field(k.ps->p[i].c);
    rb_err_t err = {{0}};
    k.lm = lightmap_build(s, k.b, k.ps, k.rad, NULL, 0.13, &err);
    ASSERT(k.lm);
    const lightmap_t *lm = k.lm;
    ASSERT_EQ(lm->stats.surfaces, 1);
    ASSERT_EQ(lm->stats.widened, 0);
    check_atlas(lm);
    /* Within the kernel's reach of the truth: a normalised average of
     * values at points within R of the evaluation point differs from the
     * value there by at most |grad| R. EDGE texels are evaluated at most
     * sqrt(2) luxel away (on their own or a neighbour's polygon). */
    double R = LIGHTMAP_RADIUS * 0.5;
    for (int y = 0; y < lm->h; y++)
        for (int x = 0; x < lm->w; x++) {
            int t = y * lm->w + x, i = lm->owner[t];
            if (i < 0 || lm->kind[t] == LIGHTMAP_FILL)
                continue;
            vec3_t want = linear_field(texel_world(lm, i, x, y));
            double tol = LINEAR_GRAD * (R + (lm->kind[t] == LIGHTMAP_EDGE ? 1.5 * lm->luxel : 0)) + 1e-5;
            const float *px = image_at(lm->atlas, x, y);
            ASSERT(fabs(px[0] - want.x) <= tol * (0.3 / LINEAR_GRAD) + 1e-5);
            ASSERT(fabs(px[1] - want.y) <= tol * (0.2 / LINEAR_GRAD) + 1e-5);
            ASSERT(fabs(px[2] - want.z) <= tol);
        }
    /* No seams: along every shared edge, lookups from the polygons on
     * either side agree. Pairs found by brute force over edges. */
    int checked = 0;
    double worst = 0;
    for (int a = 0; a < s->npolys; a++)
        for (int b = 0; b < s->npolys; b++) {
            if (a == b)
                continue;
            winding_t *wb = scene_poly_winding(s, b);
            const scene_poly_t *pa = &s->polys[a];
            for (int e = 0; e < pa->n; e++) {
                vec3_t p0 = s->verts[pa->first + e], p1 = s->verts[pa->first + (e + 1) % pa->n];
                for (int r = 0; r <= 64; r++) {
                    vec3_t p = v3_lerp(p0, p1, r / 64.0);
                    if (!winding_contains(wb, s->polys[b].plane.n, p, 1e-9))
                        continue;
                    vec3_t va, vb;
                    ASSERT(lightmap_sample(lm, a, p, &va) == 0);
                    ASSERT(lightmap_sample(lm, b, p, &vb) == 0);
                    worst = fmax(worst, fabs(va.x - vb.x));
                    worst = fmax(worst, fabs(va.y - vb.y));
                    worst = fmax(worst, fabs(va.z - vb.z));
                    checked++;
                }
            }
            winding_free(wb);
        }
    ASSERT(checked > 200);
    /* Both charts hold the same values at the same points. */
    ASSERT(worst < 1e-6);
    fx_lmbake_free(&k);
}

static double poly_min_x(const scene_t *s, int i)
{
    double x = INFINITY;
    for (int k = 0; k < s->polys[i].n; k++)
        x = fmin(x, s->verts[s->polys[i].first + k].x);
    return x;
}

static double poly_max_x(const scene_t *s, int i)
{
    double x = -INFINITY;
    for (int k = 0; k < s->polys[i].n; k++)
        x = fmax(x, s->verts[s->polys[i].first + k].x);
    return x;
}

/* Two rooms on one floor, a wall of thickness 0.1 at x = 0 between them
 * (faces at x = -0.05 towards the lit room and x = +0.05 towards the dark
 * one, a cap on top): x < 0 lit (1), x > 0 dark (0), the floor under the
 * wall 0.5. split_floor: the floor is three polygons (lit room, under the
 * wall, dark room) sharing edges exactly under the wall's faces; else one
 * polygon runs under the wall. (A zero-thickness two-sided wall cannot be
 * built: the scene drops a face repeating another's vertices reversed.) */
static void leak_case(int split_floor)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    const double h = 0.05;
    if (split_floor) {
        add_floor(s, m, -2, -h, -1, 1);
        add_floor(s, m, -h, h, -1, 1);
        add_floor(s, m, h, 2, -1, 1);
    } else {
        add_floor(s, m, -2, 2, -1, 1);
    }
    fx_quad(s, v3(-h, 0, -1), v3(-h, 0, 1), v3(-h, 1, 1), v3(-h, 1, -1), m); /* faces -x */
    fx_quad(s, v3(h, 0, 1), v3(h, 0, -1), v3(h, 1, -1), v3(h, 1, 1), m);     /* faces +x */
    fx_quad(s, v3(-h, 1, 1), v3(h, 1, 1), v3(h, 1, -1), v3(-h, 1, -1), m);   /* cap */
    fx_lmbake_t k;
    fx_lmbake_open(&k, s, 0.25);
    int wall_dark = -1, wall_lit = -1;
    for (int i = 0; i < s->npolys; i++) {
        if (s->polys[i].plane.n.x > 0.5)
            wall_dark = i;
        if (s->polys[i].plane.n.x < -0.5)
            wall_lit = i;
    }
    ASSERT(wall_dark >= 0 && wall_lit >= 0);
    for (int i = 0; i < k.ps->n; i++) {
        const patch_t *p = &k.ps->p[i];
        double v = p->poly == wall_lit ? 1 : p->poly == wall_dark ? 0 : p->c.x < -h ? 1 : p->c.x > h ? 0 : 0.5;
        k.rad[i] = v3(v, v, v);
    }
    for (int be = 0; be < 2; be++) {
        tracer_t *tr = be == 0 ? NULL : trace_new(s, k.b, TRACE_BRUTE, NULL);
        lightmap_t *lm = lightmap_build(s, k.b, k.ps, k.rad, tr, 0.0625, NULL);
        ASSERT(lm);
        int dark = 0, lit = 0;
        for (int y = 0; y < lm->h; y++)
            for (int x = 0; x < lm->w; x++) {
                int i = lm->owner[y * lm->w + x];
                if (i < 0)
                    continue;
                const float *px = image_at(lm->atlas, x, y);
                vec3_t c = texel_world(lm, i, x, y);
                int is_floor = s->polys[i].plane.n.y > 0.5 && fabs(s->polys[i].plane.d) < 1e-9;
                /* The dark side: its wall face; the dark room's own floor
                 * polygon, all of it; floor texels centred in the dark room. */
                int dark_poly = i == wall_dark || (is_floor && split_floor && poly_min_x(s, i) > 0);
                int lit_poly = i == wall_lit || (is_floor && split_floor && poly_max_x(s, i) < 0);
                int in_dark = dark_poly || (is_floor && !split_floor && c.x > h);
                int in_lit = lit_poly || (is_floor && !split_floor && c.x < -h);
                if (in_dark) {
                    ASSERT(px[0] == 0 && px[1] == 0 && px[2] == 0);
                    dark++;
                } else if (in_lit) {
                    ASSERT(px[0] == 1 && px[1] == 1 && px[2] == 1);
                    lit++;
                }
            }
        ASSERT(dark > 500 && lit > 500);
        /* Lookups in the dark room next to the wall. */
        for (int r = 0; r < 40; r++) {
            double z = -0.95 + r * 0.0475;
            vec3_t v;
            ASSERT(lightmap_sample(lm, wall_dark, v3(h, r * 0.025, z), &v) == 0);
            ASSERT(v.x == 0);
            ASSERT(lightmap_sample(lm, wall_lit, v3(-h, r * 0.025, z), &v) == 0);
            ASSERT(v.x == 1);
            if (split_floor) {
                for (int i = 0; i < s->npolys; i++)
                    if (s->polys[i].plane.n.y > 0.5 && poly_min_x(s, i) > 0 && fabs(s->polys[i].plane.d) < 1e-9) {
                        /* right at the wall's foot, and a hair inside */
                        ASSERT(lightmap_sample(lm, i, v3(h, 0, z), &v) == 0);
                        ASSERT(v.x == 0);
                        ASSERT(lightmap_sample(lm, i, v3(h + 1e-3, 0, z), &v) == 0);
                        ASSERT(v.x == 0);
                    }
            }
        }
        lightmap_free(lm);
        trace_free(tr);
    }
    fx_lmbake_free(&k);
}

TEST(lightmap_no_leak_one_floor_under_wall)
{
    leak_case(0);
}

TEST(lightmap_no_leak_floor_split_under_wall)
{
    leak_case(1);
}

TEST(lightmap_crease_keeps_each_side)
{
    /* A floor (1) meeting a wall (0.25) at a right angle: lookups along the
     * crease give each face its own value, no blend, no fringe. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    add_floor(s, m, -1, 1, -1, 1);
    fx_quad(s, v3(-1, 0, -1), v3(1, 0, -1), v3(1, 2, -1), v3(-1, 2, -1), m); /* faces +z */
    fx_lmbake_t k;
    fx_lmbake_open(&k, s, 0.3);
    for (int i = 0; i < k.ps->n; i++) {
        double v = k.s->polys[k.ps->p[i].poly].plane.n.y > 0.5 ? 1 : 0.25;
        k.rad[i] = v3(v, v, v);
    }
    k.lm = lightmap_build(s, k.b, k.ps, k.rad, NULL, 0.07, NULL);
    ASSERT(k.lm);
    for (int i = 0; i < s->npolys; i++) {
        double want = s->polys[i].plane.n.y > 0.5 ? 1 : 0.25;
        for (int r = 0; r <= 50; r++) {
            vec3_t v;
            ASSERT(lightmap_sample(k.lm, i, v3(-1 + r * 0.04, 0, -1), &v) == 0);
            ASSERT_NEAR(v.x, want, 1e-6);
        }
    }
    fx_lmbake_free(&k);
}

TEST(lightmap_threads_do_not_change_the_result)
{
    fx_lmbake_t k;
    scene_t *s = fx_load_obj(FX_CORNELL);
    fx_lmbake_open(&k, s, 0.15);
    for (int i = 0; i < k.ps->n; i++) {
        vec3_t c = k.ps->p[i].c;
        k.rad[i] = v3(fabs(sin(c.x * 3)), c.y * c.y, 0.5 + 0.5 * cos(c.z * 5));
    }
    lightmap_opts_t o1 = {.threads = 1}, o2 = {.threads = 2};
    lightmap_t *a = lightmap_build_opts(s, k.b, k.ps, k.rad, NULL, 0.03, &o1, NULL);
    lightmap_t *b = lightmap_build_opts(s, k.b, k.ps, k.rad, NULL, 0.03, &o2, NULL);
    ASSERT(a && b);
    ASSERT(a->w == b->w && a->h == b->h);
    ASSERT(memcmp(a->atlas->px, b->atlas->px, (size_t)a->w * a->h * 3 * sizeof(float)) == 0);
    ASSERT(memcmp(a->uv, b->uv, (size_t)s->nverts * sizeof *a->uv) == 0);
    lightmap_free(a);
    lightmap_free(b);
    fx_lmbake_free(&k);
}

TEST(lightmap_limits_and_errors)
{
    fx_lmbake_t k;
    scene_t *s = fx_load_obj(FX_CORNELL);
    fx_lmbake_open(&k, s, 0.2);
    rb_err_t err = {{0}};
    ASSERT(lightmap_build(s, k.b, k.ps, k.rad, NULL, 0, &err) == NULL);
    ASSERT(strstr(err.msg, "luxel"));
    ASSERT(lightmap_build(s, k.b, k.ps, k.rad, NULL, NAN, &err) == NULL);
    ASSERT(lightmap_build(s, k.b, k.ps, NULL, NULL, 0.1, &err) == NULL);
    /* 1e-4 luxels on a 2-unit box: 20000 texels a side, over 8192. */
    memset(&err, 0, sizeof err);
    ASSERT(lightmap_build(s, k.b, k.ps, k.rad, NULL, 1e-4, &err) == NULL);
    ASSERT(strstr(err.msg, "larger luxel size"));
    /* Over the total: many charts, each fitting; a small limit for speed. */
    lightmap_opts_t o = {.max_size = 64};
    memset(&err, 0, sizeof err);
    ASSERT(lightmap_build_opts(s, k.b, k.ps, k.rad, NULL, 0.04, &o, &err) == NULL);
    ASSERT(strstr(err.msg, "larger luxel size"));
    ASSERT(strstr(err.msg, "64x64"));
    /* The suggested size works. */
    const char *about = strstr(err.msg, "about ");
    ASSERT(about);
    double want = atof(about + 6);
    ASSERT(want > 0.04);
    lightmap_t *lm = lightmap_build_opts(s, k.b, k.ps, k.rad, NULL, want, &o, &err);
    ASSERT(lm);
    ASSERT(lm->w <= 64 && lm->h <= 64);
    lightmap_free(lm);
    /* The default luxel fits the default limit comfortably. */
    double l = lightmap_default_luxel(s, patch_default_size(s));
    ASSERT(l > 0 && l <= patch_default_size(s) / 4 + 1e-12);
    lm = lightmap_build(s, k.b, k.ps, k.rad, NULL, l, &err);
    ASSERT(lm);
    check_atlas(lm);
    lightmap_free(lm);
    fx_lmbake_free(&k);
}

TEST(lightmap_default_luxel_grows_for_huge_levels)
{
    /* A 100 km floor with 1 m patches would need 25 000 texels a side at
     * a quarter patch: the default must grow until it fits. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    add_floor(s, m, -5e4, 5e4, -5e4, 5e4);
    ASSERT(scene_finish(s, NULL) == 0);
    double l = lightmap_default_luxel(s, 1.0);
    ASSERT(l > 0.25);
    ASSERT(1e5 / l + 4 <= LIGHTMAP_MAX_SIZE);
    scene_free(s);
}
