/*
 * test-pvs-level.c - PVS conservativeness on the generated level
 * (tools/genlevel.h), checked by brute force: points are classified as air
 * or rock by the first polygon a ray from them hits (the level's polygons
 * face into the air, the outside is rock), segments are tested against
 * every polygon. Compiled in once tools/genlevel.h exists.
 */
#if defined(__has_include)
#if __has_include("genlevel.h")
#define RB_TEST_HAVE_GENLEVEL 1
#endif
#endif

#ifdef RB_TEST_HAVE_GENLEVEL
#include "genlevel.h"
#include "gridscene.h"
#include "portal.h"
#include "pvs.h"

/* Air if the nearest polygon along a ray from p is seen from its front.
 * The light panels hang in the air (one-sided, not part of the closed
 * boundary) and are passed through. */
static int level_air(const scene_t *s, vec3_t p, vec3_t dir)
{
    double best = INFINITY;
    int front = 0;
    int light = scene_find_material(s, "light");
    for (int i = 0; i < s->npolys; i++) {
        if (s->polys[i].material == light)
            continue;
        plane_t pl = s->polys[i].plane;
        double dn = v3_dot(pl.n, dir), d0 = plane_dist(pl, p);
        if (fabs(dn) < 1e-12)
            continue;
        double t = -d0 / dn;
        if (t <= 0 || t >= best)
            continue;
        vec3_t x = v3_add(p, v3_scale(dir, t));
        const vec3_t *v = &s->verts[s->polys[i].first];
        int n = s->polys[i].n, in = 1;
        for (int k = 0; k < n && in; k++) {
            vec3_t e = v3_sub(v[(k + 1) % n], v[k]);
            in = v3_dot(v3_cross(pl.n, e), v3_sub(x, v[k])) >= 0;
        }
        if (in) {
            best = t;
            front = dn < 0;
        }
    }
    return front;
}

static vec3_t random_dir(fx_rng_t *r)
{
    for (;;) {
        vec3_t d = v3(gs_range(r, -1, 1), gs_range(r, -1, 1), gs_range(r, -1, 1));
        double l = v3_len(d);
        if (l > 0.1 && l <= 1)
            return v3_scale(d, 1 / l);
    }
}

static vec3_t random_in(fx_rng_t *r, vec3_t lo, vec3_t hi)
{
    return v3(gs_range(r, lo.x, hi.x), gs_range(r, lo.y, hi.y), gs_range(r, lo.z, hi.z));
}

TEST(pvs_conservative_generated_level)
{
    genlevel_opts_t o = {.target_polys = 2000, .seed = 11, .floors = 2};
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    ASSERT(genlevel_build(s, &o, &err) == 0);
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    portal_set_t *ps = portal_build(b, &err);
    ASSERT(ps);
    pvs_opts_t po = {.threads = 2};
    pvs_t *v = pvs_build(b, ps, &po, &err);
    ASSERT(v);
    fx_rng_t r = {4242};
    double size = v3_len(v3_sub(s->maxs, s->mins));
    /* Air points (by the ray test, which agrees with the leaf's solidity:
     * a check of portal.c on a scene it did not make). */
    enum { NPTS = 2000 };
    vec3_t *pts = malloc(sizeof(vec3_t) * NPTS);
    int n = 0, tries = 0;
    while (n < NPTS && tries++ < 200 * NPTS) {
        vec3_t p = random_in(&r, s->mins, s->maxs);
        int a1 = level_air(s, p, random_dir(&r)), a2 = level_air(s, p, random_dir(&r));
        if (a1 != a2)
            continue; /* on an edge or a seam: ambiguous */
        ASSERT_EQ(b->leaves[bsp_point_leaf(b, p)].solid, !a1);
        if (a1)
            pts[n++] = p;
    }
    ASSERT(n == NPTS);
    /* Pairs: random ones, and short ones (within a room or two), which are
     * clear much more often. */
    int clear = 0, pairs = 0;
    for (int i = 0; i < NPTS; i++)
        for (int k = 0; k < 6; k++) {
            vec3_t a = pts[i], c;
            if (k == 0) {
                c = pts[(i * 7 + 13) % NPTS];
            } else {
                c = v3_add(a, v3_scale(random_dir(&r), gs_range(&r, 0.3, 4) * k));
                if (!level_air(s, c, random_dir(&r)))
                    continue;
            }
            pairs++;
            if (!seg_clear(s, a, c, 1e-6 * size))
                continue;
            clear++;
            int la = bsp_point_leaf(b, a), lc = bsp_point_leaf(b, c);
            if (b->leaves[lc].solid)
                continue; /* c on a surface's far side within rounding */
            ASSERT(pvs_visible(v, la, lc) && pvs_visible(v, lc, la));
        }
    fprintf(stderr, "  %d empty leaves, %d pairs, %d clear, density %.1f, pvs %.2f s\n", ps->empty_leaves, pairs,
           clear, pvs_density(v, b), v->build_s);
    ASSERT(pairs > 5000 && clear > 2000);
    free(pts);
    pvs_free(v);
    portal_free(ps);
    bsp_free(b);
    scene_free(s);
}
#endif
