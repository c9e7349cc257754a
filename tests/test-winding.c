/*
 * test-winding.c - convex polygon clipping against hand-computed truths.
 */
#include "test.h"
#include "winding.h"

static winding_t *unit_square(void)
{
    vec3_t p[4] = {{0, 0, 0}, {1, 0, 0}, {1, 1, 0}, {0, 1, 0}};
    return winding_from_points(p, 4);
}

TEST(winding_measures)
{
    winding_t *w = unit_square();
    ASSERT_NEAR(winding_area(w), 1.0, 1e-15);
    vec3_t n = winding_normal(w);
    ASSERT_NEAR(n.z, 1.0, 1e-15);
    vec3_t c = winding_centroid(w);
    ASSERT_NEAR(c.x, 0.5, 1e-15);
    ASSERT_NEAR(c.y, 0.5, 1e-15);
    /* A right triangle's centroid is the mean of its corners. */
    vec3_t t[3] = {{0, 0, 0}, {3, 0, 0}, {0, 3, 0}};
    winding_t *tri = winding_from_points(t, 3);
    ASSERT_NEAR(winding_area(tri), 4.5, 1e-12);
    ASSERT_NEAR(winding_centroid(tri).x, 1.0, 1e-12);
    winding_free(tri);
    /* Far from the origin the area is still exact to rounding. */
    for (int i = 0; i < w->n; i++)
        w->p[i] = v3_add(w->p[i], v3(1e5, -1e5, 1e5));
    ASSERT_NEAR(winding_area(w), 1.0, 1e-9);
    winding_free(w);
}

TEST(winding_split_conserves_area)
{
    winding_t *w = unit_square();
    /* The plane x = 0.3 cuts off 30%. */
    plane_t pl = {{1, 0, 0}, 0.3};
    winding_t *f, *b;
    winding_split(w, pl, 1e-9, &f, &b);
    ASSERT(f && b);
    ASSERT_NEAR(winding_area(f), 0.7, 1e-12);
    ASSERT_NEAR(winding_area(b), 0.3, 1e-12);
    for (int i = 0; i < f->n; i++)
        ASSERT(plane_dist(pl, f->p[i]) >= -1e-12);
    for (int i = 0; i < b->n; i++)
        ASSERT(plane_dist(pl, b->p[i]) <= 1e-12);
    winding_free(f);
    winding_free(b);
    /* A diagonal cut through two corners: two triangles of 0.5. */
    plane_t diag = {v3_norm(v3(1, -1, 0)), 0};
    winding_split(w, diag, 1e-9, &f, &b);
    ASSERT(f && b);
    ASSERT_EQ(f->n, 3);
    ASSERT_EQ(b->n, 3);
    ASSERT_NEAR(winding_area(f), 0.5, 1e-12);
    winding_free(f);
    winding_free(b);
    /* Entirely on one side: copied whole; on the plane: neither. */
    plane_t away = {{1, 0, 0}, -5};
    winding_split(w, away, 1e-9, &f, &b);
    ASSERT(f && !b && f->n == 4);
    winding_free(f);
    plane_t same = {{0, 0, 1}, 0};
    winding_split(w, same, 1e-9, &f, &b);
    ASSERT(!f && !b);
    ASSERT_EQ(winding_classify(w, same, 1e-9), WSIDE_ON);
    winding_free(w);
}

TEST(winding_clip_and_contains)
{
    winding_t *w = winding_for_plane((plane_t){{0, 0, 1}, 2}, 10);
    ASSERT_NEAR(winding_area(w), 400, 1e-9);
    ASSERT_NEAR(winding_normal(w).z, 1, 1e-12);
    ASSERT_NEAR(w->p[0].z, 2, 1e-12);
    /* Clip to the box [-1,1]^2: four clips. */
    plane_t planes[4] = {{{1, 0, 0}, -1}, {{-1, 0, 0}, -1}, {{0, 1, 0}, -1}, {{0, -1, 0}, -1}};
    for (int i = 0; i < 4; i++)
        w = winding_clip(w, planes[i], 1e-9, 0);
    ASSERT(w);
    ASSERT_NEAR(winding_area(w), 4, 1e-9);
    ASSERT(winding_contains(w, v3(0, 0, 1), v3(0.99, -0.99, 2), 1e-9));
    ASSERT(!winding_contains(w, v3(0, 0, 1), v3(1.01, 0, 2), 1e-9));
    /* Clipping everything away returns NULL. */
    w = winding_clip(w, (plane_t){{1, 0, 0}, 5}, 1e-9, 0);
    ASSERT(w == NULL);
}

TEST(winding_reverse_and_clean)
{
    vec3_t p[6] = {{0, 0, 0}, {0.5, 0, 0}, {1, 0, 0}, {1, 1, 0}, {1, 1, 1e-15}, {0, 1, 0}};
    winding_t *w = winding_from_points(p, 6);
    winding_clean(w, 1e-9);
    ASSERT_EQ(w->n, 4); /* the collinear midpoint and the repeated corner are gone */
    ASSERT_NEAR(winding_area(w), 1, 1e-12);
    winding_t *r = winding_reverse(w);
    ASSERT_NEAR(winding_normal(r).z, -1, 1e-12);
    winding_free(r);
    winding_free(w);
}
