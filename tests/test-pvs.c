/*
 * test-pvs.c - the PVS (pvs.h) against brute force: every segment that is
 * clear of every polygon (tested here, polygon by polygon) must join leaves
 * that see each other; rooms that no clear segment joins must be culled;
 * the relation is symmetric, solid leaves see nothing, the thread count
 * does not change the result, and the row compression round-trips and is
 * safe on malformed input.
 */
#include "gridscene.h"
#include "portal.h"
#include "pvs.h"

#include <stdint.h>

#define CLEAR_MARGIN 1e-5

typedef struct world {
    scene_t *s;
    bsp_t *b;
    portal_set_t *ps;
    pvs_t *v;
} world_t;

static world_t world_build(scene_t *s, int threads)
{
    world_t w = {s, NULL, NULL, NULL};
    rb_err_t err = {{0}};
    w.b = bsp_build(s, NULL, &err);
    ASSERT(w.b);
    w.ps = portal_build(w.b, &err);
    ASSERT(w.ps);
    pvs_opts_t o = {.threads = threads};
    w.v = pvs_build(w.b, w.ps, &o, &err);
    ASSERT(w.v);
    ASSERT_EQ(w.v->nleaves, w.b->nleaves);
    return w;
}

static void world_free(world_t *w)
{
    pvs_free(w->v);
    portal_free(w->ps);
    bsp_free(w->b);
    scene_free(w->s);
}

/* A clear segment a-b must join mutually visible leaves. Returns 1 if the
 * segment was clear. */
static int check_pair(const world_t *w, vec3_t a, vec3_t b)
{
    if (!seg_clear(w->s, a, b, CLEAR_MARGIN))
        return 0;
    int la = bsp_point_leaf(w->b, a), lb = bsp_point_leaf(w->b, b);
    ASSERT(!w->b->leaves[la].solid && !w->b->leaves[lb].solid);
    if (!pvs_visible(w->v, la, lb) || !pvs_visible(w->v, lb, la)) {
        fprintf(stderr, "clear segment (%g %g %g)-(%g %g %g) joins leaves %d and %d, not in PVS\n",
                a.x, a.y, a.z, b.x, b.y, b.z, la, lb);
        ASSERT(0);
    }
    return 1;
}

/* n random pairs of air points of g; returns the number of clear ones. */
static int check_random_pairs(const grid_t *g, const world_t *w, int n, fx_rng_t *r)
{
    int clear = 0;
    for (int i = 0; i < n; i++) {
        vec3_t a = grid_sample_air(g, r), b = grid_sample_air(g, r);
        clear += check_pair(w, a, b);
    }
    return clear;
}

static void check_structure(const world_t *w)
{
    const pvs_t *v = w->v;
    int nl = v->nleaves;
    ASSERT_EQ(v->row_bytes, (nl + 7) / 8);
    uint8_t *m = malloc((size_t)nl * v->row_bytes);
    long long pairs = 0;
    for (int l = 0; l < nl; l++) {
        pvs_row(v, l, m + (size_t)l * v->row_bytes);
        for (int j = 0; j < nl; j++)
            pairs += (m[(size_t)l * v->row_bytes + j / 8] >> (j % 8)) & 1;
    }
    ASSERT_EQ(pairs, v->visible_pairs);
    for (int a = 0; a < nl; a++) {
        int solid = w->b->leaves[a].solid;
        for (int b = 0; b < nl; b++) {
            int ab = (m[(size_t)a * v->row_bytes + b / 8] >> (b % 8)) & 1;
            int ba = (m[(size_t)b * v->row_bytes + a / 8] >> (a % 8)) & 1;
            ASSERT_EQ(ab, ba);
            if (solid || w->b->leaves[b].solid)
                ASSERT_EQ(ab, 0);
        }
        if (!solid)
            ASSERT(pvs_visible(v, a, a));
    }
    free(m);
    ASSERT(pvs_density(v, w->b) >= 1);
    ASSERT(pvs_memory(v) > 0);
}

/* ---- scenes ---------------------------------------------------------------- */

static const char *const plan_doorway[] = {
    "....#....",
    "....#....",
    ".........",
    "....#....",
};

static const char *const plan_ucorridor[] = {
    ".........",
    ".#######.",
    ".#######.",
    ".#######.",
    ".#######.",
};

static const char *const plan_offset[] = {
    "...#...#...",
    "...#.......",
    "...#...#...",
    ".......#...",
    "...#...#...",
};

static const char *const plan_pillars[] = {
    "#########",
    "#.......#",
    "#.#.#.#.#",
    "#.......#",
    "#.#.#.#.#",
    "#.......#",
    "#########",
};

/* Two rooms joined by a slit 0.02 wide through a wall 0.1 thick. */
static const char *const plan_slit[] = {
    "...#...",
    "...#...",
    ".......",
    "...#...",
    "...#...",
};
static const double slit_xs[] = {0, 1, 2, 3, 3.1, 4.1, 5.1, 6.1};
static const double slit_ys[] = {0, 1, 2, 2.02, 3.02, 4.02};

/* R1 (x < 3, y < 3) - tunnel east - R2 - tunnel north - R3 (x >= 6, y >= 5):
 * a line through the first tunnel rises at most 1 in 3, one through the
 * second runs at most 1 across in 2, so no line passes both. */
static const char *const plan_bend[] = {
    "...###...",
    ".........",
    "...###...",
    "#######.#",
    "#######.#",
    "######...",
    "######...",
    "######...",
};

TEST(pvs_conservative_grid_scenes)
{
    fx_rng_t r = {1234};
    grid_t g;
    int total = 0, clear = 0;
    struct {
        const char *const *plan;
        int ny;
        const double *xs, *ys;
    } sc[] = {
        {plan_doorway, 4, NULL, NULL},
        {plan_ucorridor, 5, NULL, NULL},
        {plan_offset, 5, NULL, NULL},
        {plan_pillars, 7, NULL, NULL},
        {plan_slit, 5, slit_xs, slit_ys},
        {plan_bend, 8, NULL, NULL},
    };
    for (size_t i = 0; i < RB_COUNTOF(sc); i++) {
        grid_from_plan(&g, sc[i].plan, sc[i].ny, sc[i].xs, sc[i].ys, 0, 2.5);
        world_t w = world_build(grid_scene(&g), 2);
        check_structure(&w);
        int c = check_random_pairs(&g, &w, 4000, &r);
        /* Not vacuous: a good share of the pairs is clear. */
        ASSERT(c > 400);
        clear += c;
        total += 4000;
        world_free(&w);
    }
    ASSERT(total >= 20000);
    printf("  %d pairs, %d clear\n", total, clear);
}

static void slit_aimed(int rotate)
{
    /* Lines aimed through the slit: A in the left room, S in the slit, B
     * on the far side of the line from A through S. */
    grid_t g;
    fx_rng_t r = {99};
    grid_from_plan(&g, plan_slit, 5, slit_xs, slit_ys, 0, 2.5);
    if (rotate)
        grid_rotate(&g, &r);
    world_t w = world_build(grid_scene(&g), 2);
    int clear = 0, through = 0;
    for (int i = 0; i < 30000; i++) {
        vec3_t s = v3(gs_range(&r, 3.0, 3.1), gs_range(&r, 2.0005, 2.0195), gs_range(&r, 0.01, 2.49));
        vec3_t a = v3(gs_range(&r, 0.01, 2.99), gs_range(&r, 0.01, 4.01), gs_range(&r, 0.01, 2.49));
        vec3_t b = v3_add(s, v3_scale(v3_sub(s, a), gs_range(&r, 0.05, 3)));
        int far = b.x > 3.1;
        a = grid_to_world(&g, a);
        b = grid_to_world(&g, b);
        if (grid_point_air(&g, a, 1e-4) != 1 || grid_point_air(&g, b, 1e-4) != 1)
            continue;
        if (check_pair(&w, a, b)) {
            clear++;
            through += far;
        }
    }
    /* Enough sight lines really pass the slit for this to mean something. */
    ASSERT(through > 500);
    printf("  %d clear aimed lines, %d through the slit\n", clear, through);
    world_free(&w);
}

TEST(pvs_conservative_slit_aimed)
{
    slit_aimed(0);
}

TEST(pvs_conservative_slit_aimed_rotated)
{
    slit_aimed(1);
}

TEST(pvs_conservative_open_scenes)
{
    /* Open scenes (the outside is empty): a room with a window and a
     * floating slab; points anywhere in the world box. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    gs_quad(s, m, 0, 0, 0, 3, 0, 2, 1);
    gs_quad(s, m, 1, 0, 0, 2, 0, 4, 1);
    gs_quad(s, m, 1, 3, 0, 2, 0, 4, -1);
    gs_quad(s, m, 2, 0, 0, 4, 0, 3, 1);
    gs_quad(s, m, 2, 2, 0, 4, 0, 3, -1);
    gs_quad(s, m, 0, 4, 0, 1, 0, 2, -1);
    gs_quad(s, m, 0, 4, 2, 3, 0, 2, -1);
    gs_quad(s, m, 0, 4, 1, 2, 0, 0.5, -1);
    gs_quad(s, m, 0, 4, 1, 2, 1.5, 2, -1);
    gs_quad(s, m, 2, 1, 1, 2, 1, 2, 1);
    gs_quad(s, m, 2, 1, 1, 2, 1, 2, -1);
    ASSERT(scene_finish(s, NULL) == 0);
    world_t w = world_build(s, 2);
    check_structure(&w);
    fx_rng_t r = {5};
    int clear = 0;
    const bsp_t *b = w.b;
    for (int i = 0; i < 4000; i++) {
        vec3_t p[2];
        for (int k = 0; k < 2; k++)
            p[k] = v3(gs_range(&r, b->world_mins.x, b->world_maxs.x),
                      gs_range(&r, b->world_mins.y, b->world_maxs.y),
                      gs_range(&r, b->world_mins.z, b->world_maxs.z));
        clear += check_pair(&w, p[0], p[1]);
    }
    ASSERT(clear > 400);
    world_free(&w);
}

TEST(pvs_tight_rooms_behind_bend)
{
    grid_t g;
    grid_from_plan(&g, plan_bend, 8, NULL, NULL, 0, 2.5);
    world_t w = world_build(grid_scene(&g), 2);
    const bsp_t *b = w.b;
    int nl = b->nleaves;
    /* The leaves of R1 and of R3: cells lying within the room's box (a
     * cell holding points of R1 may also reach through a tunnel into R2,
     * and from there R3 is visible, so those are not "R1's leaves"). */
    char *in1 = calloc((size_t)nl, 1), *in3 = calloc((size_t)nl, 1), *in2 = calloc((size_t)nl, 1);
    double t = 1e-6;
    int n1 = 0, n3 = 0;
    for (int l = 0; l < nl; l++) {
        const bsp_leaf_t *lf = &b->leaves[l];
        if (lf->solid)
            continue;
        if (lf->maxs.x <= 3 + t && lf->maxs.y <= 3 + t)
            n1 += in1[l] = 1;
        if (lf->mins.x >= 6 - t && lf->mins.y >= 5 - t)
            n3 += in3[l] = 1;
        if (lf->mins.x >= 6 - t && lf->maxs.y <= 3 + t)
            in2[l] = 1;
    }
    ASSERT(n1 >= 1 && n3 >= 1);
    fx_rng_t r = {77};
    /* The truth: no segment from anywhere in those leaves' cells (not just
     * the rooms: a cell may reach into a tunnel) to the other's is clear. */
    vec3_t *pa = malloc(sizeof(vec3_t) * 40000), *pb = malloc(sizeof(vec3_t) * 40000);
    int na = 0, nb = 0;
    for (int i = 0; i < 200000 && (na < 2000 || nb < 2000); i++) {
        vec3_t p = grid_sample_air(&g, &r);
        int l = bsp_point_leaf(b, p);
        if (in1[l] && na < 2000)
            pa[na++] = p;
        if (in3[l] && nb < 2000)
            pb[nb++] = p;
    }
    ASSERT(na == 2000 && nb == 2000);
    for (int i = 0; i < na; i++)
        for (int j = 0; j < 10; j++)
            ASSERT(!seg_clear(w.s, pa[i], pb[(i * 10 + j) % nb], 0));
    int checked = 0, seen2 = 0;
    for (int a = 0; a < nl; a++) {
        if (!in1[a])
            continue;
        for (int c = 0; c < nl; c++) {
            if (in3[c]) {
                ASSERT(!pvs_visible(w.v, a, c));
                ASSERT(!pvs_visible(w.v, c, a));
                checked++;
            }
            if (in2[c])
                seen2 += pvs_visible(w.v, a, c);
        }
    }
    ASSERT(checked > 0);
    /* And the middle room is seen from the first. */
    ASSERT(seen2 > 0);
    free(in1);
    free(in2);
    free(in3);
    free(pa);
    free(pb);
    world_free(&w);
}

TEST(pvs_threads_identical)
{
    grid_t g;
    grid_from_plan(&g, plan_pillars, 7, NULL, NULL, 0, 2.5);
    world_t w1 = world_build(grid_scene(&g), 1);
    world_t w2 = world_build(grid_scene(&g), 2);
    ASSERT_EQ(w1.v->nleaves, w2.v->nleaves);
    for (int l = 0; l <= w1.v->nleaves; l++)
        ASSERT_EQ(w1.v->row_offset[l], w2.v->row_offset[l]);
    ASSERT(memcmp(w1.v->data, w2.v->data, w1.v->row_offset[w1.v->nleaves]) == 0);
    ASSERT_EQ(w1.v->visible_pairs, w2.v->visible_pairs);
    world_free(&w1);
    world_free(&w2);
}

typedef struct prog {
    int calls, last, total, bad;
} prog_t;

static void on_progress(void *ud, int done, int total)
{
    prog_t *p = ud;
    if (done < p->last || done > total)
        p->bad = 1;
    p->last = done;
    p->total = total;
    p->calls++;
}

TEST(pvs_progress_reported)
{
    grid_t g;
    grid_from_plan(&g, plan_offset, 5, NULL, NULL, 0, 2.5);
    scene_t *s = grid_scene(&g);
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    portal_set_t *ps = portal_build(b, &err);
    prog_t p = {0};
    pvs_opts_t o = {.threads = 2, .progress = on_progress, .progress_ud = &p};
    pvs_t *v = pvs_build(b, ps, &o, &err);
    ASSERT(v);
    ASSERT(p.calls >= 2 && p.calls <= 102);
    ASSERT(!p.bad);
    ASSERT(p.last == p.total);
    pvs_free(v);
    pvs_free(NULL);
    portal_free(ps);
    bsp_free(b);
    scene_free(s);
}

/* The flow's memory is bounded before anything is allocated: the same
 * rooms refused under a budget below what their portals need (the
 * matrices' size computed here from the portal count), accepted at it. */
TEST(pvs_memory_bound_refuses_cleanly)
{
    grid_t g;
    grid_from_plan(&g, plan_offset, 5, NULL, NULL, 0, 2.5);
    scene_t *s = grid_scene(&g);
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    portal_set_t *ps = portal_build(b, &err);
    long long ndir = 0;
    for (int i = 0; i < ps->n; i++)
        ndir += 2 * (ps->p[i].open && ps->p[i].leaf[0] >= 0 && ps->p[i].leaf[1] >= 0 &&
                     !b->leaves[ps->p[i].leaf[0]].solid && !b->leaves[ps->p[i].leaf[1]].solid);
    unsigned long long need = 2ULL * (unsigned long long)ndir * (unsigned long long)((ndir + 63) / 64) * 8 +
                              (unsigned long long)b->nleaves * (unsigned long long)((b->nleaves + 7) / 8);
    ASSERT(ndir >= 8);
    pvs_opts_t o = {.threads = 2, .max_bytes = need - 1};
    ASSERT(pvs_build(b, ps, &o, &err) == NULL);
    ASSERT_EQ(err.code, RB_ELIMIT);
    ASSERT(strstr(err.msg, "directed portals would need") && strstr(err.msg, "--no-pvs"));
    o.max_bytes = need;
    pvs_t *v = pvs_build(b, ps, &o, &err);
    ASSERT(v);
    pvs_free(v);
    portal_free(ps);
    bsp_free(b);
    scene_free(s);
}

/* ---- compression ----------------------------------------------------------- */

TEST(pvs_compress_roundtrip)
{
    fx_rng_t r = {3};
    for (int it = 0; it < 2000; it++) {
        int n = 1 + (int)(fx_splitmix_unit(&r) * (it % 10 == 0 ? 2000 : 64));
        double density = fx_splitmix_unit(&r) * fx_splitmix_unit(&r);
        uint8_t *row = malloc((size_t)n), *back = malloc((size_t)n), *out = malloc((size_t)2 * n);
        for (int i = 0; i < n; i++)
            row[i] = fx_splitmix_unit(&r) < density ? (uint8_t)(1 + fx_splitmix_unit(&r) * 255) : 0;
        size_t len = pvs_compress_row(row, n, out);
        ASSERT(len <= (size_t)2 * n && len >= 1);
        memset(back, 0xab, (size_t)n);
        ASSERT_EQ(pvs_decompress_row(out, len, back, n), 0);
        ASSERT(memcmp(row, back, (size_t)n) == 0);
        /* Every strict prefix is malformed (the row is not complete). */
        for (size_t k = 0; k < len; k++) {
            uint8_t *pre = malloc(k ? k : 1);
            memcpy(pre, out, k);
            ASSERT_EQ(pvs_decompress_row(pre, k, back, n), RB_EPARSE);
            free(pre);
        }
        free(row);
        free(back);
        free(out);
    }
    /* All zero rows of many lengths (runs longer than 255). */
    for (int n = 1; n < 1200; n += 37) {
        uint8_t *row = calloc((size_t)n, 1), *out = malloc((size_t)2 * n), *back = malloc((size_t)n);
        size_t len = pvs_compress_row(row, n, out);
        ASSERT_EQ(len, 2 * ((n + 254) / 255));
        ASSERT_EQ(pvs_decompress_row(out, len, back, n), 0);
        ASSERT(memcmp(row, back, (size_t)n) == 0);
        free(row);
        free(out);
        free(back);
    }
}

TEST(pvs_decompress_malformed_safe)
{
    /* Exactly sized heap buffers: any overrun trips ASan. */
    fx_rng_t r = {11};
    int rb = 40;
    uint8_t *row = malloc((size_t)rb);
    const uint8_t zero_count[] = {0, 0};
    ASSERT_EQ(pvs_decompress_row(zero_count, 2, row, rb), RB_EPARSE);
    const uint8_t too_long[] = {0, 41};
    ASSERT_EQ(pvs_decompress_row(too_long, 2, row, rb), RB_EPARSE);
    const uint8_t run_past[] = {1, 2, 3, 0, 38};
    ASSERT_EQ(pvs_decompress_row(run_past, 5, row, rb), RB_EPARSE);
    const uint8_t exact[] = {1, 2, 0, 38};
    ASSERT_EQ(pvs_decompress_row(exact, 4, row, rb), 0);
    ASSERT(row[0] == 1 && row[1] == 2 && row[2] == 0 && row[39] == 0);
    ASSERT_EQ(pvs_decompress_row(NULL, 0, row, rb), RB_EPARSE);
    int ok = 0, bad = 0;
    for (int it = 0; it < 20000; it++) {
        size_t n = (size_t)(fx_splitmix_unit(&r) * 60);
        uint8_t *in = malloc(n ? n : 1);
        for (size_t i = 0; i < n; i++)
            in[i] = fx_splitmix_unit(&r) < 0.4 ? 0 : (uint8_t)(fx_splitmix_unit(&r) * 256);
        int rc = pvs_decompress_row(in, n, row, rb);
        ASSERT(rc == 0 || rc == RB_EPARSE);
        if (rc == 0)
            ok++;
        else
            bad++;
        free(in);
    }
    ASSERT(ok > 0 && bad > 0);
    free(row);
}

TEST(pvs_conservative_dungeons)
{
    /* Multi-storey dungeons: hundreds of leaves, long portal chains. */
    static grid_t g;
    fx_rng_t r = {2024};
    int clear = 0, pairs = 0;
    for (int k = 0; k < 3; k++) {
        grid_dungeon(&g, 24 + 4 * k, 24, 2, 8 + 2 * k, 100 + k);
        if (k == 2)
            grid_rotate(&g, &r); /* no plane axial */
        world_t w = world_build(grid_scene(&g), 2);
        check_structure(&w);
        int c = check_random_pairs(&g, &w, 3000, &r);
        ASSERT(c > 100);
        clear += c;
        pairs += 3000;
        printf("  dungeon %d: %d empty leaves, %d clear of 3000, density %.1f\n", k,
               w.ps->empty_leaves, c, pvs_density(w.v, w.b));
        world_free(&w);
    }
    (void)clear;
    (void)pairs;
}

TEST(pvs_room_with_cube)
{
    /* A closed room with a closed cube in it: the cube's inside and the
     * outside see nothing; clear pairs in the room see each other. */
    scene_t *s = scene_new();
    int m = scene_default_material(s);
    gs_box(s, m, v3(0, 0, 0), v3(10, 8, 4), 1);
    gs_box(s, m, v3(3, 2, 0.5), v3(5, 4, 2), 0);
    ASSERT(scene_finish(s, NULL) == 0);
    world_t w = world_build(s, 1);
    check_structure(&w);
    int in_cube = bsp_point_leaf(w.b, v3(4, 3, 1)), outside = bsp_point_leaf(w.b, v3(11, 4, 2));
    ASSERT(w.b->leaves[in_cube].solid && w.b->leaves[outside].solid);
    uint8_t *row = malloc((size_t)w.v->row_bytes);
    pvs_row(w.v, in_cube, row);
    for (int j = 0; j < w.v->row_bytes; j++)
        ASSERT_EQ(row[j], 0);
    free(row);
    fx_rng_t r = {8};
    int clear = 0;
    for (int i = 0; i < 4000; i++) {
        vec3_t p[2];
        for (int k = 0; k < 2; k++) {
            do
                p[k] = v3(gs_range(&r, 0.01, 9.99), gs_range(&r, 0.01, 7.99), gs_range(&r, 0.01, 3.99));
            while (p[k].x > 2.99 && p[k].x < 5.01 && p[k].y > 1.99 && p[k].y < 4.01 && p[k].z > 0.49 &&
                   p[k].z < 2.01);
        }
        clear += check_pair(&w, p[0], p[1]);
    }
    ASSERT(clear > 1000);
    world_free(&w);
}

/* Does every leaf see in y at least what it sees in x? */
static int pvs_subset(const pvs_t *x, const pvs_t *y, uint8_t *rx, uint8_t *ry)
{
    for (int l = 0; l < x->nleaves; l++) {
        pvs_row(x, l, rx);
        pvs_row(y, l, ry);
        for (int i = 0; i < x->row_bytes; i++)
            if (rx[i] & ~ry[i])
                return 0;
    }
    return 1;
}

/* The flow's bounds make the PVS coarser, never wrong: with a tiny
 * per-portal frame cap, and with a tiny total budget, every leaf sees at
 * least what the unbounded flow says it sees (a superset, so still
 * conservative against sight lines), the portals that kept their base
 * set are counted, and the cut is the same at 1 and 2 threads (it counts
 * frames, not time). */
TEST(pvs_flow_bounds_are_conservative_and_deterministic)
{
    static grid_t g;
    grid_dungeon(&g, 24, 24, 2, 8, 101);
    scene_t *s = grid_scene(&g);
    rb_err_t err = {{0}};
    bsp_t *b = bsp_build(s, NULL, &err);
    portal_set_t *ps = portal_build(b, &err);
    ASSERT(b && ps);
    pvs_opts_t full = {.threads = 2, .few = -1};
    pvs_t *exact = pvs_build(b, ps, &full, &err);
    ASSERT(exact && exact->capped_portals == 0 && exact->most_flow_steps > 4);
    int rb = (b->nleaves + 7) / 8;
    uint8_t *re = malloc((size_t)rb), *rc = malloc((size_t)rb);
    static const struct {
        long long steps, budget;
    } caps[] = {{4, 0}, {0, 1}, {0, 0}};
    for (size_t k = 0; k < RB_COUNTOF(caps); k++) {
        long long budget = caps[k].budget;
        if (!caps[k].steps && !budget)
            budget = exact->flow_steps / 2; /* the budget runs out half-way */
        pvs_t *v[2];
        for (int t = 0; t < 2; t++) {
            pvs_opts_t o = {.threads = t + 1, .max_flow_steps = caps[k].steps, .flow_budget = budget, .few = -1};
            v[t] = pvs_build(b, ps, &o, &err);
            ASSERT(v[t]);
        }
        ASSERT(v[0]->capped_portals > 0 && v[0]->capped_portals == v[1]->capped_portals);
        ASSERT(v[0]->row_offset[b->nleaves] == v[1]->row_offset[b->nleaves]);
        ASSERT(!memcmp(v[0]->data, v[1]->data, v[0]->row_offset[b->nleaves]));
        ASSERT(v[0]->visible_pairs >= exact->visible_pairs);
        ASSERT(pvs_subset(exact, v[0], re, rc)); /* nothing the exact flow sees is lost */
        printf("  cap %lld frames, budget %lld: %d of %d portals kept their base set, %lld visible pairs (exact %lld)\n",
               caps[k].steps, budget, v[0]->capped_portals, v[0]->flow_portals, v[0]->visible_pairs,
               exact->visible_pairs);
        pvs_free(v[0]);
        pvs_free(v[1]);
    }
    /* a cancelled build stops and says so */
    volatile int stop = 1;
    pvs_opts_t co = {.threads = 2, .cancel = &stop};
    ASSERT(pvs_build(b, ps, &co, &err) == NULL && err.code == RB_ECANCEL);
    free(re);
    free(rc);
    pvs_free(exact);
    portal_free(ps);
    bsp_free(b);
    scene_free(s);
}

/* Stopping a chain with few portals left unseen (pvs.h, few): the PVS
 * lies between the full flow's and the base pass's (few past every
 * portal: the first frame stops), it takes fewer frames than the full
 * flow and keeps most of its culling, it is the same at 1 and 2 threads,
 * and clear sight lines join leaves it says see each other. */
TEST(pvs_few_left_stops_early_conservatively)
{
    static grid_t g;
    grid_dungeon(&g, 24, 24, 2, 8, 101);
    world_t w = world_build(grid_scene(&g), 2);
    rb_err_t err = {{0}};
    pvs_opts_t fo = {.threads = 2, .few = -1}, bo = {.threads = 2, .few = 1 << 30};
    pvs_t *exact = pvs_build(w.b, w.ps, &fo, &err), *base = pvs_build(w.b, w.ps, &bo, &err);
    ASSERT(exact && base);
    ASSERT(base->visible_pairs > exact->visible_pairs); /* the flow culls here */
    uint8_t *rx = malloc((size_t)exact->row_bytes), *ry = malloc((size_t)exact->row_bytes);
    pvs_t *one = NULL;
    for (int t = 2; t >= 1; t--) {
        pvs_opts_t o = {.threads = t, .few = 8};
        pvs_t *v = pvs_build(w.b, w.ps, &o, &err);
        ASSERT(v);
        if (!one) {
            one = v;
            continue;
        }
        ASSERT(v->row_offset[w.b->nleaves] == one->row_offset[w.b->nleaves]);
        ASSERT(!memcmp(v->data, one->data, v->row_offset[w.b->nleaves]));
        pvs_free(v);
    }
    ASSERT(pvs_subset(exact, one, rx, ry) && pvs_subset(one, base, rx, ry));
    ASSERT(one->flow_steps < exact->flow_steps);
    ASSERT(one->visible_pairs < base->visible_pairs);
    printf("  %d directed portals: visible pairs %lld full flow (%lld frames), %lld few=8 (%lld frames), "
           "%lld base pass\n",
           one->flow_portals, exact->visible_pairs, exact->flow_steps, one->visible_pairs, one->flow_steps,
           base->visible_pairs);
    pvs_t *dflt = w.v; /* sight lines against the few=8 PVS */
    w.v = one;
    fx_rng_t r = {31};
    ASSERT(check_random_pairs(&g, &w, 3000, &r) > 100);
    w.v = dflt;
    free(rx);
    free(ry);
    pvs_free(one);
    pvs_free(exact);
    pvs_free(base);
    world_free(&w);
}
