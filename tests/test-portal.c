/*
 * test-portal.c - portals and solid/empty leaves (portal.h), checked
 * against closed forms: every cell is closed (sum of area x outward normal
 * is zero), the cells tile the world box (volumes by the divergence
 * theorem), fragments lie in their cells, and solidity matches how the
 * scenes were built.
 */
#include "gridscene.h"
#include "portal.h"

typedef struct built {
    scene_t *s;
    bsp_t *b;
    portal_set_t *ps;
} built_t;

static built_t build(scene_t *s)
{
    built_t r = {s, NULL, NULL};
    rb_err_t err = {{0}};
    r.b = bsp_build(s, NULL, &err);
    ASSERT(r.b);
    r.ps = portal_build(r.b, &err);
    ASSERT(r.ps);
    return r;
}

static void built_free(built_t *r)
{
    portal_free(r->ps);
    bsp_free(r->b);
    scene_free(r->s);
}

/* Outward normal of portal p as seen from leaf l. */
static vec3_t outward(const portal_t *p, int l)
{
    return p->leaf[0] == l ? v3_neg(p->plane.n) : p->plane.n;
}

static double box_volume(vec3_t lo, vec3_t hi)
{
    return (hi.x - lo.x) * (hi.y - lo.y) * (hi.z - lo.z);
}

/* Geometry invariants that hold for any scene. */
static void check_geometry(const built_t *r)
{
    const bsp_t *b = r->b;
    const portal_set_t *ps = r->ps;
    double size = v3_len(v3_sub(b->world_maxs, b->world_mins));
    ASSERT_EQ(ps->nleaves, b->nleaves);
    ASSERT_EQ(ps->solid_leaves + ps->empty_leaves, b->nleaves);
    double total = 0;
    for (int l = 0; l < b->nleaves; l++) {
        vec3_t sum = v3(0, 0, 0);
        double area = 0, vol = 0;
        for (int k = ps->leaf_first[l]; k < ps->leaf_first[l + 1]; k++) {
            const portal_t *p = &ps->p[ps->leaf_portals[k]];
            ASSERT(p->leaf[0] == l || p->leaf[1] == l);
            double a = winding_area(p->w);
            vec3_t n = outward(p, l);
            /* The winding is wound with the portal's plane normal. */
            ASSERT(v3_dot(winding_normal(p->w), p->plane.n) > 0.999);
            sum = v3_add(sum, v3_scale(n, a));
            area += a;
            vol += a * v3_dot(n, winding_centroid(p->w)) / 3;
        }
        /* Closed cell: the vector area of its boundary vanishes. */
        ASSERT(v3_len(sum) <= 1e-6 * area + 1e-9 * size * size);
        ASSERT(vol >= -1e-9 * size * size * size);
        total += vol;
        /* Every fragment of the leaf is inside the cell's bounds. */
        const bsp_leaf_t *lf = &b->leaves[l];
        double tol = 16 * b->eps;
        for (int f = lf->first_frag; f < lf->first_frag + lf->nfrags; f++) {
            const winding_t *w = b->frags[f].w;
            for (int i = 0; i < w->n; i++)
                for (int a = 0; a < 3; a++) {
                    ASSERT(v3_comp(w->p[i], a) >= v3_comp(lf->mins, a) - tol);
                    ASSERT(v3_comp(w->p[i], a) <= v3_comp(lf->maxs, a) + tol);
                }
        }
        /* A point inside a cell of some volume is located in that leaf. */
        if (vol > 1e-6 * size * size * size && ps->leaf_first[l + 1] > ps->leaf_first[l]) {
            vec3_t c = v3(0, 0, 0);
            double wsum = 0;
            for (int k = ps->leaf_first[l]; k < ps->leaf_first[l + 1]; k++) {
                const portal_t *p = &ps->p[ps->leaf_portals[k]];
                double a = winding_area(p->w);
                c = v3_add(c, v3_scale(winding_centroid(p->w), a));
                wsum += a;
            }
            c = v3_scale(c, 1 / wsum);
            ASSERT_EQ(bsp_point_leaf(b, c), l);
        }
    }
    double world = box_volume(b->world_mins, b->world_maxs);
    ASSERT_NEAR(total, world, 1e-6 * world);
    /* Portal sides are leaves (or the outside), world-box portals are open. */
    for (int i = 0; i < ps->n; i++) {
        const portal_t *p = &ps->p[i];
        ASSERT(p->leaf[0] >= PORTAL_OUTSIDE && p->leaf[0] < b->nleaves);
        ASSERT(p->leaf[1] >= PORTAL_OUTSIDE && p->leaf[1] < b->nleaves);
        ASSERT(p->leaf[0] != p->leaf[1]);
        if (p->node < 0) {
            ASSERT(p->open);
            ASSERT(p->leaf[0] == PORTAL_OUTSIDE || p->leaf[1] == PORTAL_OUTSIDE);
        } else {
            /* It lies on its node's plane. */
            plane_t pl = b->planes[b->nodes[p->node].plane];
            for (int k = 0; k < p->w->n; k++)
                ASSERT(fabs(plane_dist(pl, p->w->p[k])) <= 2 * b->eps);
        }
    }
}

static int leaf_solid(const built_t *r, vec3_t p)
{
    return r->b->leaves[bsp_point_leaf(r->b, p)].solid;
}

TEST(portal_closed_room)
{
    scene_t *s = scene_new();
    gs_box(s, scene_default_material(s), v3(0, 0, 0), v3(4, 3, 2), 1);
    ASSERT(scene_finish(s, NULL) == 0);
    built_t r = build(s);
    check_geometry(&r);
    ASSERT(!leaf_solid(&r, v3(2, 1.5, 1)));
    ASSERT(!leaf_solid(&r, v3(0.1, 0.1, 0.1)));
    ASSERT(leaf_solid(&r, v3(-0.01, 1, 1)));
    ASSERT(leaf_solid(&r, v3(2, 1, 2.01)));
    ASSERT(r.ps->empty_leaves >= 1 && r.ps->solid_leaves >= 1);
    /* The walls are closed portals, the inside is one leaf here. */
    int closed = 0;
    for (int i = 0; i < r.ps->n; i++)
        closed += !r.ps->p[i].open;
    ASSERT(closed >= 6);
    built_free(&r);
}

TEST(portal_floating_quad_all_empty)
{
    scene_t *s = scene_new();
    gs_quad(s, scene_default_material(s), 2, 1, 0, 1, 0, 1, 1);
    ASSERT(scene_finish(s, NULL) == 0);
    built_t r = build(s);
    check_geometry(&r);
    ASSERT_EQ(r.ps->solid_leaves, 0);
    ASSERT_EQ(r.ps->empty_leaves, r.b->nleaves);
    built_free(&r);
}

TEST(portal_cube_in_room)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    gs_box(s, m, v3(0, 0, 0), v3(10, 8, 4), 1);
    gs_box(s, m, v3(3, 2, 0.5), v3(5, 4, 2), 0);
    ASSERT(scene_finish(s, NULL) == 0);
    built_t r = build(s);
    check_geometry(&r);
    ASSERT(leaf_solid(&r, v3(4, 3, 1)));       /* inside the cube */
    ASSERT(!leaf_solid(&r, v3(1, 1, 1)));      /* the room */
    ASSERT(!leaf_solid(&r, v3(4, 3, 3)));      /* above the cube */
    ASSERT(!leaf_solid(&r, v3(4, 3, 0.25)));   /* under the cube */
    ASSERT(leaf_solid(&r, v3(11, 4, 2)));      /* outside the room */
    built_free(&r);
}

TEST(portal_room_open_side_all_empty)
{
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    /* A box room without its +x wall. */
    gs_quad(s, m, 0, 0, 0, 3, 0, 2, 1);
    gs_quad(s, m, 1, 0, 0, 2, 0, 4, 1);
    gs_quad(s, m, 1, 3, 0, 2, 0, 4, -1);
    gs_quad(s, m, 2, 0, 0, 4, 0, 3, 1);
    gs_quad(s, m, 2, 2, 0, 4, 0, 3, -1);
    ASSERT(scene_finish(s, NULL) == 0);
    built_t r = build(s);
    check_geometry(&r);
    ASSERT_EQ(r.ps->solid_leaves, 0);
    built_free(&r);
}

TEST(portal_room_with_hole_in_wall_all_empty)
{
    /* A closed room whose +x wall has a window: inside and outside meet. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    gs_quad(s, m, 0, 0, 0, 3, 0, 2, 1);
    gs_quad(s, m, 1, 0, 0, 2, 0, 4, 1);
    gs_quad(s, m, 1, 3, 0, 2, 0, 4, -1);
    gs_quad(s, m, 2, 0, 0, 4, 0, 3, 1);
    gs_quad(s, m, 2, 2, 0, 4, 0, 3, -1);
    /* +x wall at x = 4 facing -x, minus the window y 1..2, z 0.5..1.5 */
    gs_quad(s, m, 0, 4, 0, 1, 0, 2, -1);
    gs_quad(s, m, 0, 4, 2, 3, 0, 2, -1);
    gs_quad(s, m, 0, 4, 1, 2, 0, 0.5, -1);
    gs_quad(s, m, 0, 4, 1, 2, 1.5, 2, -1);
    ASSERT(scene_finish(s, NULL) == 0);
    built_t r = build(s);
    check_geometry(&r);
    ASSERT_EQ(r.ps->solid_leaves, 0);
    built_free(&r);
}

static const char *const plan_pillars[] = {
    "#########",
    "#.......#",
    "#.#.#.#.#",
    "#.......#",
    "#.#.#.#.#",
    "#.......#",
    "#########",
};

static const char *const plan_rooms[] = {
    "...##...#...",
    "........#...",
    "...##.......",
    "...##...#...",
};

/* Random points: a leaf is solid exactly when the point is in rock. */
static void check_points(const grid_t *g, const built_t *r, int n, fx_rng_t *rng)
{
    const bsp_t *b = r->b;
    int tested = 0, air = 0;
    for (int i = 0; i < n; i++) {
        vec3_t p = v3(gs_range(rng, b->world_mins.x, b->world_maxs.x),
                      gs_range(rng, b->world_mins.y, b->world_maxs.y),
                      gs_range(rng, b->world_mins.z, b->world_maxs.z));
        int truth = grid_point_air(g, p, 1e-6);
        if (truth < 0)
            continue;
        tested++;
        air += truth;
        ASSERT_EQ(leaf_solid(r, p), !truth);
    }
    ASSERT(tested > n * 9 / 10 && air > 0 && air < tested);
}

TEST(portal_grid_scenes_solidity)
{
    fx_rng_t rng = {42};
    grid_t g;
    grid_from_plan(&g, plan_pillars, 7, NULL, NULL, 0, 2.5);
    built_t r = build(grid_scene(&g));
    check_geometry(&r);
    check_points(&g, &r, 4000, &rng);
    built_free(&r);

    double ys[5] = {0, 1, 1.5, 2.5, 3};
    grid_from_plan(&g, plan_rooms, 4, NULL, ys, -1, 1);
    r = build(grid_scene(&g));
    check_geometry(&r);
    check_points(&g, &r, 4000, &rng);
    built_free(&r);
}

TEST(portal_two_storeys)
{
    /* Two layers: rooms on both floors joined by a hole in the ceiling. */
    grid_t g;
    memset(&g, 0, sizeof g);
    g.nx = 4;
    g.ny = 3;
    g.nz = 2;
    for (int i = 0; i <= 4; i++)
        g.c[0][i] = i;
    for (int i = 0; i <= 3; i++)
        g.c[1][i] = i * 1.25;
    g.c[2][0] = 0;
    g.c[2][1] = 2;
    g.c[2][2] = 3.5;
    for (int y = 0; y < 3; y++)
        for (int x = 0; x < 4; x++) {
            g.air[grid_idx(&g, x, y, 0)] = 1;
            g.air[grid_idx(&g, x, y, 1)] = x >= 2 || (x == 1 && y == 1);
        }
    built_t r = build(grid_scene(&g));
    check_geometry(&r);
    fx_rng_t rng = {7};
    check_points(&g, &r, 4000, &rng);
    built_free(&r);
}

TEST(portal_oblique_geometry)
{
    /* Non-axial planes: a closed tetrahedron and a slanted wall inside a
     * room; the cells still close and tile the box. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    gs_box(s, m, v3(0, 0, 0), v3(6, 5, 4), 1);
    vec3_t t[4] = {v3(1, 1, 0.5), v3(3, 1.2, 0.7), v3(2, 3, 0.6), v3(2.1, 1.8, 2.5)};
    int f[4][3] = {{0, 2, 1}, {0, 1, 3}, {1, 2, 3}, {2, 0, 3}};
    for (int i = 0; i < 4; i++) {
        vec3_t p[3] = {t[f[i][0]], t[f[i][1]], t[f[i][2]]};
        ASSERT(scene_add_face(s, p, 3, m, 0) == 1);
    }
    vec3_t q[4] = {v3(4, 0.5, 0.2), v3(5.5, 2, 0.2), v3(5.5, 2, 3), v3(4, 0.5, 3)};
    ASSERT(scene_add_face(s, q, 4, m, 0) == 1);
    ASSERT(scene_finish(s, NULL) == 0);
    built_t r = build(s);
    check_geometry(&r);
    vec3_t c = v3_scale(v3_add(v3_add(t[0], t[1]), v3_add(t[2], t[3])), 0.25);
    ASSERT(leaf_solid(&r, c));
    ASSERT(!leaf_solid(&r, v3(0.5, 4, 3)));
    ASSERT(!leaf_solid(&r, v3(5, 1.5, 1)));
    ASSERT(leaf_solid(&r, v3(-0.05, 2, 2)));
    built_free(&r);
}

TEST(portal_cell_bounds_inside_world)
{
    grid_t g;
    grid_from_plan(&g, plan_rooms, 4, NULL, NULL, 0, 3);
    built_t r = build(grid_scene(&g));
    for (int l = 0; l < r.b->nleaves; l++)
        for (int a = 0; a < 3; a++) {
            ASSERT(v3_comp(r.b->leaves[l].mins, a) >= v3_comp(r.b->world_mins, a) - 2 * r.b->eps);
            ASSERT(v3_comp(r.b->leaves[l].maxs, a) <= v3_comp(r.b->world_maxs, a) + 2 * r.b->eps);
            ASSERT(v3_comp(r.b->leaves[l].mins, a) <= v3_comp(r.b->leaves[l].maxs, a));
        }
    ASSERT(portal_memory(r.ps) > 0);
    portal_free(NULL);
    built_free(&r);
}

TEST(portal_dungeons_rotated_and_not)
{
    /* Bigger multi-storey scenes, one turned so that no plane is axial. */
    static grid_t g;
    fx_rng_t rng = {31};
    for (int k = 0; k < 2; k++) {
        grid_dungeon(&g, 28, 24, 2, 10, 500 + k);
        if (k)
            grid_rotate(&g, &rng);
        built_t r = build(grid_scene(&g));
        check_geometry(&r);
        check_points(&g, &r, 6000, &rng);
        built_free(&r);
    }
}
