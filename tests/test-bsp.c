/*
 * test-bsp.c - the BSP tree against brute-force truths: fragment areas sum
 * to the input area, each fragment sits in the leaf in front of it, leaves
 * partition space (every point is inside exactly one leaf's half-spaces),
 * nearly coplanar input leaves no slivers, at every scale.
 */
#include "bsp.h"
#include "fixtures.h"
#include "scene.h"
#include "test.h"

#include <stdint.h>
#include <string.h>

/* Every test runs in its own fork, so each starts from this seed. */
static fx_rng_t rng = {88172645463325252ull};

static double rnd(void)
{
    return fx_xorshift_unit(&rng);
}

/* A Cornell-like room with two boxes, scaled by k. */
static scene_t *room_scene(double k)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    fx_box(s, v3(0, 0, 0), v3(5 * k, 5 * k, 5 * k), m, 1, 0);
    fx_box(s, v3(1 * k, 0, 1 * k), v3(2 * k, 3 * k, 2 * k), m, 0, 0);
    fx_box(s, v3(3 * k, 0, 2.5 * k), v3(4.2 * k, 1.5 * k, 3.7 * k), m, 0, 0);
    ASSERT(scene_finish(s, NULL) == 0);
    return s;
}

static scene_t *soup_scene(int n, double k)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    for (int i = 0; i < n; i++) {
        vec3_t c = v3(rnd() * 10 * k, rnd() * 10 * k, rnd() * 10 * k);
        vec3_t p[3];
        for (int j = 0; j < 3; j++)
            p[j] = v3_add(c, v3((rnd() - 0.5) * 3 * k, (rnd() - 0.5) * 3 * k, (rnd() - 0.5) * 3 * k));
        scene_add_face(s, p, 3, m, 0);
    }
    ASSERT(scene_finish(s, NULL) == 0);
    return s;
}

/* Is p inside leaf l's cell, judged from the half-spaces on its path? */
static int in_leaf(const bsp_t *b, int l, vec3_t p, double margin)
{
    int child = BSP_CHILD_LEAF(l);
    int n = b->leaves[l].parent;
    while (n >= 0) {
        const bsp_node_t *node = &b->nodes[n];
        double d = plane_dist(b->planes[node->plane], p);
        if (node->child[0] == child && d < margin)
            return 0;
        if (node->child[1] == child && d > -margin)
            return 0;
        child = n;
        n = node->parent;
    }
    return 1;
}

static void check_tree(scene_t *s)
{
    bsp_t *b = bsp_build(s, NULL, NULL);
    ASSERT(b);
    double ain = scene_area(s), aout = bsp_frag_area(b);
    ASSERT_NEAR(aout, ain, ain * 1e-9);
    /* Faces on nodes carry the same area as fragments: nothing lost twice. */
    double aface = 0;
    for (int i = 0; i < b->nfaces; i++)
        aface += winding_area(b->faces[i].w);
    ASSERT_NEAR(aface, ain, ain * 1e-9);
    /* Each fragment: in the leaf on its front side, lying on its node's plane. */
    for (int i = 0; i < b->nfrags; i++) {
        const bsp_frag_t *f = &b->frags[i];
        ASSERT(f->leaf >= 0 && f->leaf < b->nleaves);
        const bsp_leaf_t *l = &b->leaves[f->leaf];
        ASSERT(i >= l->first_frag && i < l->first_frag + l->nfrags);
        vec3_t n = s->polys[f->poly].plane.n;
        vec3_t c = v3_add(winding_centroid(f->w), v3_scale(n, b->eps * 0.5));
        ASSERT(in_leaf(b, f->leaf, c, -b->eps * 8));
        const bsp_face_t *face = &b->faces[f->face];
        plane_t pl = b->planes[b->nodes[face->node].plane];
        for (int k = 0; k < f->w->n; k++)
            ASSERT(fabs(plane_dist(pl, f->w->p[k])) <= b->eps * 8);
    }
    /* Leaves partition space: a random point is strictly inside exactly
     * one leaf (brute force over all leaves), the one point location finds. */
    vec3_t lo = b->world_mins, hi = b->world_maxs;
    int located = 0;
    for (int t = 0; t < 300; t++) {
        vec3_t p = v3(lo.x + rnd() * (hi.x - lo.x), lo.y + rnd() * (hi.y - lo.y), lo.z + rnd() * (hi.z - lo.z));
        int found = -1, count = 0;
        for (int l = 0; l < b->nleaves; l++)
            if (in_leaf(b, l, p, b->eps)) {
                found = l;
                count++;
            }
        ASSERT(count <= 1);
        if (count == 1) {
            ASSERT_EQ(bsp_point_leaf(b, p), found);
            located++;
        }
    }
    /* Only points within eps of a plane may fall between leaves. */
    ASSERT(located >= 295);
    fprintf(stderr, "  %d polys: %d nodes, %d leaves, %d faces, %d frags, %d splits, depth %d\n",
            s->npolys, b->nnodes, b->nleaves, b->nfaces, b->nfrags, b->stats.splits, b->stats.depth);
    bsp_free(b);
}

TEST(bsp_room_area_and_partition)
{
    scene_t *s = room_scene(1);
    check_tree(s);
    scene_free(s);
}

TEST(bsp_soup_area_and_partition)
{
    scene_t *s = soup_scene(300, 1);
    check_tree(s);
    scene_free(s);
}

TEST(bsp_scales)
{
    double scales[] = {1e-3, 1e-1, 1e3, 1e5};
    for (size_t i = 0; i < RB_COUNTOF(scales); i++) {
        scene_t *s = room_scene(scales[i]);
        check_tree(s);
        scene_free(s);
        s = soup_scene(120, scales[i]);
        check_tree(s);
        scene_free(s);
    }
}

/* Nearly coplanar floor tiles (offsets far below epsilon) and a crossing
 * wall: no fragment may be thinner than a few epsilons. */
TEST(bsp_nearly_coplanar_no_slivers)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    for (int i = 0; i < 10; i++)
        for (int j = 0; j < 10; j++) {
            double z = (rnd() - 0.5) * 1e-9;
            fx_quad(s, v3(i, j, z), v3(i + 1, j, z), v3(i + 1, j + 1, z), v3(i, j + 1, z), m);
        }
    /* Walls standing on the floor, slightly tilted. */
    for (int i = 0; i < 5; i++) {
        double x = 1.5 + i * 1.7;
        fx_quad(s, v3(x, 0, 0), v3(x + 1e-7, 10, 0), v3(x + 1e-7, 10, 3), v3(x, 0, 3), m);
    }
    ASSERT(scene_finish(s, NULL) == 0);
    bsp_t *b = bsp_build(s, NULL, NULL);
    ASSERT(b);
    ASSERT_NEAR(bsp_frag_area(b), scene_area(s), scene_area(s) * 1e-9);
    for (int i = 0; i < b->nfrags; i++) {
        const winding_t *w = b->frags[i].w;
        double longest = 0;
        for (int k = 0; k < w->n; k++)
            longest = fmax(longest, v3_dist(w->p[k], w->p[(k + 1) % w->n]));
        double width = winding_area(w) / longest;
        ASSERT(width > b->eps * 4);
    }
    /* The floor tiles all share one plane. */
    int floor_nodes = 0;
    for (int i = 0; i < b->nnodes; i++) {
        plane_t pl = b->planes[b->nodes[i].plane];
        if (fabs(pl.n.z) > 0.999)
            floor_nodes++;
    }
    ASSERT_EQ(floor_nodes, 1);
    check_tree(s);
    bsp_free(b);
    scene_free(s);
}

TEST(bsp_empty_scene_fails)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    ASSERT(bsp_build(s, NULL, &err) == NULL);
    ASSERT(strstr(err.msg, "no polygons"));
    scene_free(s);
}

/* A tree given whole (bsp_adopt): a cycle, an index out of range or a
 * bad plane is refused; a good one gets its faces pushed into its leaves. */
TEST(bsp_adopt_refuses_what_is_not_a_tree)
{
    scene_t *s = scene_new();
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), scene_add_material(s, "m", v3(.5, .5, .5), v3(0, 0, 0)));
    rb_err_t err = {{0}};
    ASSERT(scene_finish(s, &err) == 0);
    plane_t pl[1] = {{v3(0, 0, 1), 0}};
    int solid[2] = {0, 1}, on[1] = {0};
    bsp_given_node_t cyc[2] = {{0, {1, -1}}, {0, {0, -2}}}; /* 0 -> 1 -> 0 */
    bsp_given_t g = {.planes = pl, .nplanes = 1, .nodes = cyc, .nnodes = 2, .root = 0, .leaf_solid = solid,
                     .nleaves = 2, .shared_leaf = -1, .poly_node = on};
    ASSERT(!bsp_adopt(s, &g, &err) && err.code == RB_EPARSE && strstr(err.msg, "twice"));
    bsp_given_node_t far[1] = {{0, {-1, -9}}}; /* leaf 8 of 2 */
    g.nodes = far;
    g.nnodes = 1;
    ASSERT(!bsp_adopt(s, &g, &err) && strstr(err.msg, "out of range"));
    bsp_given_node_t badpl[1] = {{3, {-1, -2}}};
    g.nodes = badpl;
    ASSERT(!bsp_adopt(s, &g, &err) && strstr(err.msg, "plane"));
    bsp_given_node_t ok[1] = {{0, {-1, -2}}};
    g.nodes = ok;
    bsp_t *b = bsp_adopt(s, &g, &err);
    ASSERT(b && b->nfrags == 1 && b->frags[0].leaf == 0 && b->leaves[1].solid);
    bsp_free(b);
    scene_free(s);
}
