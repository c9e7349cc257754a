/*
 * test-refine.c - adaptive patches (refine.h) against geometry worked out
 * by hand: a point light's shadow edge on a floor, where the ray from the
 * light over the occluder's edge meets it; a box standing on a floor; the
 * split of every patch against the grid of half the size; the same splits
 * for any thread count; and a floor's mean radiance against its closed
 * form with fewer patches than the uniform grid needs.
 */
#include "bake.h"
#include "bsp.h"
#include "fixtures.h"
#include "obj.h"
#include "patch.h"
#include "refine.h"
#include "test.h"

#include <stdlib.h>
#include <string.h>

#define RHO 0.5
#define H 10.0    /* the light's height over the floor */
#define ZO 5.0    /* the occluder's: its shadow is twice its size */
#define OX 0.35   /* the occluder's centre in x, so no shadow edge lies on a grid line */
#define HALF 0.8  /* its half size */
#define I 400.0

/* The floor [-3, 3]^2 (polygon 0), a black occluder over it, a light. */
static scene_t *shadow_scene(int occluder)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(RHO, RHO, RHO), v3(0, 0, 0));
    int k = scene_add_material(s, "black", v3(0, 0, 0), v3(0, 0, 0));
    fx_quad(s, v3(-3, -3, 0), v3(3, -3, 0), v3(3, 3, 0), v3(-3, 3, 0), m);
    if (occluder)
        fx_quad(s, v3(OX - HALF, -HALF, ZO), v3(OX - HALF, HALF, ZO), v3(OX + HALF, HALF, ZO),
                v3(OX + HALF, -HALF, ZO), k);
    ASSERT_EQ(scene_add_light(s, v3(0, 0, H), v3(I, I, I)), 0);
    return s;
}

/* Signed distance (negative inside) of floor point (x, y) to the shadow:
 * the occluder's outline projected from the light, scale H / (H - ZO). */
static double shadow_sd(double x, double y)
{
    double k = H / (H - ZO);
    return fmax(fabs(x - OX * k) - HALF * k, fabs(y) - HALF * k);
}

static bake_t *adaptive(scene_t *s, double size, int adapt, int threads)
{
    bake_opts_t o = {.patch_size = size, .adapt = adapt, .threads = threads, .trace = trace_default_backend()};
    bake_t *k = bake_new(s, &o);
    rb_err_t err = {{0}};
    if (bake_prepare(k, BAKE_READY, &err) < 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(k->done == BAKE_READY);
    return k;
}

static int level_of(const patch_set_t *ps, int i)
{
    return ps->level ? ps->level[i] : 0;
}

TEST(refine_splits_at_the_shadow_edge_only)
{
    bake_t *k = adaptive(shadow_scene(1), 0.25, 2, 2);
    const patch_set_t *ps = k->patches;
    ASSERT_NEAR(patch_total_area(ps), scene_area(k->scene), scene_area(k->scene) * 1e-9);
    ASSERT_NEAR(ps->size, 1.0, 1e-12);
    ASSERT_NEAR(ps->fine, 0.25, 1e-12);
    int straddle = 0, far = 0, floor_n = 0;
    for (int i = 0; i < ps->n; i++) {
        const patch_t *p = &ps->p[i];
        if (p->poly != 0)
            continue;
        floor_n++;
        double lo = INFINITY, hi = -INFINITY;
        for (int j = 0; j < p->npts; j++) {
            vec3_t q = ps->pts[p->first + j];
            double d = shadow_sd(q.x, q.y);
            lo = fmin(lo, d);
            hi = fmax(hi, d);
        }
        if (lo < -0.02 && hi > 0.02) { /* the edge crosses it: split to the patch size */
            ASSERT_EQ(level_of(ps, i), 2);
            straddle++;
        }
        if (lo > 1.0 || hi < -1.0) { /* a cell or more from the edge, light smooth: never split */
            ASSERT_EQ(level_of(ps, i), 0);
            far++;
        }
    }
    fprintf(stderr, "shadow edge: %d floor patches (uniform: 576), %d across the edge, %d far from it; %d light "
                    "splits, %d contact, %llu rays\n",
            floor_n, straddle, far, k->refine.split_light, k->refine.split_contact,
            (unsigned long long)k->refine.rays);
    ASSERT(straddle >= 40); /* the edge's length, 12.8, over 0.25 */
    ASSERT(far >= 4);
    ASSERT_EQ(k->refine.split_contact, 0); /* nothing stands within a cell of the floor */
    ASSERT(floor_n < 576 / 2);
    bake_free(k);
}

TEST(refine_splits_where_a_box_stands)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "grey", v3(RHO, RHO, RHO), v3(0, 0, 0));
    fx_quad(s, v3(-3, -3, 0), v3(3, -3, 0), v3(3, 3, 0), v3(-3, 3, 0), m);
    /* A box on the floor, off the grid lines; the light far above, so its
     * shadow is the box's own outline. */
    ASSERT(scene_add_box(s, v3(-0.45, -0.45, 0), v3(0.55, 0.55, 1), m, 0, 1 << 4) == 5);
    ASSERT_EQ(scene_add_light(s, v3(0.05, 0.05, 200), v3(1e5, 1e5, 1e5)), 0);
    bake_t *k = adaptive(s, 0.25, 2, 2);
    const patch_set_t *ps = k->patches;
    int touching = 0, far = 0, under = 0;
    for (int i = 0; i < ps->n; i++) {
        const patch_t *p = &ps->p[i];
        if (p->poly != 0)
            continue;
        if (k->bsp->leaves[p->leaf].solid) { /* the floor under the box: no light, never split */
            ASSERT(p->c.x > -0.45 && p->c.x < 0.55 && p->c.y > -0.45 && p->c.y < 0.55);
            ASSERT_EQ(level_of(ps, i), 0);
            under++;
            continue;
        }
        /* distance of the patch to the box's footprint, in the plane */
        double dmin = INFINITY;
        for (int j = 0; j < p->npts; j++) {
            vec3_t q = ps->pts[p->first + j];
            double dx = fmax(fmax(-0.45 - q.x, q.x - 0.55), 0), dy = fmax(fmax(-0.45 - q.y, q.y - 0.55), 0);
            dmin = fmin(dmin, sqrt(dx * dx + dy * dy));
        }
        /* beside a wall of the box (not diagonal to its corners) */
        double cx = fmax(fmax(-0.45 - p->c.x, p->c.x - 0.55), 0), cy = fmax(fmax(-0.45 - p->c.y, p->c.y - 0.55), 0);
        if (dmin < 0.05 && (cx == 0) != (cy == 0)) {
            ASSERT_EQ(level_of(ps, i), 2);
            touching++;
        } else if (dmin > 2.0) {
            ASSERT_EQ(level_of(ps, i), 0);
            far++;
        }
    }
    fprintf(stderr, "box foot: %d floor patches touching it, %d far, %d under it; %d light splits, %d contact\n",
            touching, far, under, k->refine.split_light, k->refine.split_contact);
    ASSERT(under >= 1);
    ASSERT(touching >= 12); /* its outline, 4, over 0.25, less the corners */
    ASSERT(far >= 4);
    ASSERT(k->refine.split_contact > 0);
    bake_free(k);
}

/* A centroid order independent of how the set was made. */
static int cmp_c(const void *a, const void *b)
{
    const vec3_t *x = a, *y = b;
    double d[3] = {x->x - y->x, x->y - y->y, x->z - y->z};
    for (int i = 0; i < 3; i++)
        if (fabs(d[i]) > 1e-7)
            return d[i] < 0 ? -1 : 1;
    return 0;
}

TEST(patch_split_all_is_the_grid_of_half_the_size)
{
    scene_t *s = scene_new();
    ASSERT(obj_load(s, test_path(FX_CORNELL), NULL) == 0);
    ASSERT(scene_finish(s, NULL) == 0);
    bsp_t *b = bsp_build(s, NULL, NULL);
    double size = patch_default_size(s) * 1.3;
    patch_set_t *a = patch_build(b, size, 0, NULL), *h = patch_build(b, size / 2, 0, NULL);
    uint8_t *all = malloc((size_t)a->n);
    memset(all, 1, (size_t)a->n);
    patch_split(a, all, b->eps);
    ASSERT_EQ(a->n, h->n);
    ASSERT_NEAR(patch_total_area(a), patch_total_area(h), patch_total_area(h) * 1e-12);
    ASSERT_NEAR(a->fine, size / 2, 1e-15);
    vec3_t *ca = malloc((size_t)a->n * sizeof *ca), *ch = malloc((size_t)h->n * sizeof *ch);
    for (int i = 0; i < a->n; i++) {
        ASSERT_EQ(a->level[i], 1);
        ASSERT(i >= a->leaf_first[a->p[i].leaf] && i < a->leaf_first[a->p[i].leaf + 1]);
        ca[i] = a->p[i].c;
        ch[i] = h->p[i].c;
    }
    qsort(ca, (size_t)a->n, sizeof *ca, cmp_c);
    qsort(ch, (size_t)h->n, sizeof *ch, cmp_c);
    for (int i = 0; i < a->n; i++)
        ASSERT(v3_len(v3_sub(ca[i], ch[i])) < 1e-9 * size);
    free(ca);
    free(ch);
    free(all);
    patch_free(a);
    patch_free(h);
    bsp_free(b);
    scene_free(s);
}

TEST(refine_same_patches_for_any_thread_count)
{
    bake_t *a = adaptive(shadow_scene(1), 0.25, 3, 1), *b = adaptive(shadow_scene(1), 0.25, 3, 2);
    ASSERT_EQ(a->patches->n, b->patches->n);
    ASSERT_EQ(a->patches->npts, b->patches->npts);
    ASSERT(memcmp(a->patches->p, b->patches->p, (size_t)a->patches->n * sizeof *a->patches->p) == 0);
    ASSERT(memcmp(a->patches->pts, b->patches->pts, (size_t)a->patches->npts * sizeof *a->patches->pts) == 0);
    ASSERT(memcmp(a->patches->level, b->patches->level, (size_t)a->patches->n) == 0);
    ASSERT_EQ(a->refine.rays, b->refine.rays);
    bake_free(a);
    bake_free(b);
}

/* The floor's mean radiance in the solution: the occluder is black, so
 * nothing comes back and it is rho / pi times the mean irradiance, which
 * a fine quadrature of the closed form gives (the shadow is exact). */
static double floor_truth(void)
{
    int n = 2400;
    double sum = 0, h = 6.0 / n;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double x = -3 + (i + 0.5) * h, y = -3 + (j + 0.5) * h;
            if (shadow_sd(x, y) < 0)
                continue;
            double d2 = x * x + y * y + H * H;
            sum += I * (H / sqrt(d2)) / d2;
        }
    return RHO / M_PI * sum / (n * n);
}

static double floor_mean(bake_t *k)
{
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.threads = 2;
    ASSERT(bake_solve(k, st, &o, NULL, NULL) >= 0);
    double sum = 0, area = 0;
    for (int i = 0; i < k->patches->n; i++)
        if (k->patches->p[i].poly == 0) {
            sum += st->radiance[i].x * k->patches->p[i].area;
            area += k->patches->p[i].area;
        }
    rad_state_free(st);
    return sum / area;
}

static int floor_count(const bake_t *k)
{
    int n = 0;
    for (int i = 0; i < k->patches->n; i++)
        n += k->patches->p[i].poly == 0;
    return n;
}

TEST(refine_floor_mean_with_fewer_patches)
{
    double want = floor_truth();
    bake_t *coarse = fx_bake(shadow_scene(1), 1.0, 1, BAKE_READY), *fine = fx_bake(shadow_scene(1), 0.25, 1, BAKE_READY);
    bake_t *ad = adaptive(shadow_scene(1), 0.25, 2, 2);
    double ec = fabs(floor_mean(coarse) / want - 1), ef = fabs(floor_mean(fine) / want - 1),
           ea = fabs(floor_mean(ad) / want - 1);
    fprintf(stderr, "floor mean against the closed form: uniform 1.0 %.3f%% (%d patches), uniform 0.25 %.3f%% (%d), "
                    "adaptive %.3f%% (%d)\n",
            100 * ec, floor_count(coarse), 100 * ef, floor_count(fine), 100 * ea, floor_count(ad));
    ASSERT(floor_count(ad) * 2 < floor_count(fine));
    /* The shadow edge's patches carry the error either way (4 visibility
     * rays a pair: their values are quarters of the truth, noise that
     * averages over the edge): within half a percent, as the uniform
     * grid of the patch size, and far from the coarse grid's. */
    ASSERT(ea < 0.005 && ef < 0.005);
    ASSERT(ea < ec / 4);
    bake_free(coarse);
    bake_free(fine);
    bake_free(ad);
}
