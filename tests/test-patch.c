/*
 * test-patch.c - CREATE-PATCHES against independent truths: patch areas
 * sum to each polygon's and the scene's area, no patch exceeds the grid
 * cell, every patch lies in its leaf, leaves own contiguous ranges.
 */
#include "bsp.h"
#include "obj.h"
#include "patch.h"
#include "test.h"

#include <string.h>

static void check_patches(const scene_t *s, double size)
{
    bsp_t *b = bsp_build(s, NULL, NULL);
    ASSERT(b);
    patch_set_t *ps = patch_build(b, size, 0, NULL);
    ASSERT(ps);
    ASSERT_NEAR(patch_total_area(ps), scene_area(s), scene_area(s) * 1e-9);
    double *per_poly = calloc((size_t)s->npolys, sizeof *per_poly);
    for (int i = 0; i < ps->n; i++) {
        const patch_t *p = &ps->p[i];
        per_poly[p->poly] += p->area;
        ASSERT(p->area > 0);
        ASSERT(p->npts >= 3 && p->npts <= PATCH_MAX_POINTS);
        /* Within one grid cell along both axes. */
        vec3_t u, v;
        patch_basis(p->n, &u, &v);
        double ulo = INFINITY, uhi = -INFINITY, vlo = INFINITY, vhi = -INFINITY;
        for (int k = 0; k < p->npts; k++) {
            vec3_t q = ps->pts[p->first + k];
            ulo = fmin(ulo, v3_dot(u, q));
            uhi = fmax(uhi, v3_dot(u, q));
            vlo = fmin(vlo, v3_dot(v, q));
            vhi = fmax(vhi, v3_dot(v, q));
            /* On its polygon's plane. */
            ASSERT(fabs(plane_dist(s->polys[p->poly].plane, q)) < b->eps * 8);
        }
        ASSERT(uhi - ulo <= size * (1 + 1e-9) + b->eps);
        ASSERT(vhi - vlo <= size * (1 + 1e-9) + b->eps);
        /* Sorted by leaf, and in the leaf its front side looks into. */
        ASSERT(i >= ps->leaf_first[p->leaf] && i < ps->leaf_first[p->leaf + 1]);
        ASSERT_EQ(bsp_point_leaf(b, v3_add(p->c, v3_scale(p->n, b->eps * 16))), p->leaf);
    }
    for (int i = 0; i < s->npolys; i++)
        ASSERT_NEAR(per_poly[i], s->polys[i].area, s->polys[i].area * 1e-9);
    /* The count follows the area: at least area / size^2 cells. */
    ASSERT(ps->n >= (int)(scene_area(s) / (size * size)));
    free(per_poly);
    patch_free(ps);
    bsp_free(b);
}

TEST(patch_cornell_areas_and_cells)
{
    scene_t *s = scene_new();
    ASSERT(obj_load(s, test_path("scenes/cornell/CornellBox-Original.obj"), NULL) == 0);
    ASSERT(scene_finish(s, NULL) == 0);
    check_patches(s, patch_default_size(s));
    check_patches(s, 0.05);
    check_patches(s, 10); /* larger than the scene: one patch per fragment */
    scene_free(s);
}

TEST(patch_tilted_and_many_sided)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    /* A tilted 48-gon (more points than fit a patch after clipping would
     * allow if uncut) and a tilted quad. */
    vec3_t p[48];
    for (int i = 0; i < 48; i++) {
        double a = 2 * M_PI * i / 48;
        p[i] = v3(cos(a) * 3, sin(a) * 3, 0.3 * cos(a) * 3);
    }
    ASSERT(scene_add_face(s, p, 48, m, 0) == 1);
    vec3_t q[4] = {{0, 0, 5}, {4, 0, 7}, {4, 3, 7}, {0, 3, 5}};
    ASSERT(scene_add_face(s, q, 4, m, 0) == 1);
    ASSERT(scene_finish(s, NULL) == 0);
    check_patches(s, 0.7);
    check_patches(s, 100);
    scene_free(s);
}

TEST(patch_bad_size)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    vec3_t q[4] = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
    scene_add_face(s, q, 4, m, 0);
    ASSERT(scene_finish(s, NULL) == 0);
    bsp_t *b = bsp_build(s, NULL, NULL);
    rb_err_t err = {{0}};
    ASSERT(patch_build(b, 0, 0, &err) == NULL);
    ASSERT(strstr(err.msg, "patch size"));
    ASSERT(patch_build(b, 1e-9, 0, &err) == NULL);
    ASSERT(strstr(err.msg, "too many"));
    /* A unit square at 6e-4: ~2.8M patches in truth, but the upper bound
     * (here the cells of its bounding diagonal, (sqrt 2 / size + 2)^2 =
     * 5.6M) passes PATCH_MAX_COUNT, so it is refused before cutting, with
     * a size suggested whose bound fits. */
    memset(&err, 0, sizeof err);
    ASSERT(patch_build(b, 6e-4, 0, &err) == NULL);
    ASSERT_EQ(err.code, RB_ELIMIT);
    double want = 0;
    const char *at = strstr(err.msg, "(about ");
    ASSERT(at && sscanf(at, "(about %lf", &want) == 1);
    double e = sqrt(2) / want + 2;
    ASSERT(want > 6e-4 && e * e < PATCH_MAX_COUNT);
    bsp_free(b);
    scene_free(s);
}
