/*
 * test-luxel.c - the luxel phase (common/luxel.h) against closed forms:
 * the light under a point light per luxel (where the patch lightmap only
 * has patch means), a shadow edge where the geometry puts it (within one
 * luxel), each face's luxels integrating to its patches' mean, the sky
 * as an area emitter (a soft shadow under an opening), and the atlas the
 * same bits for any thread count.
 */
#include "fixtures.h"
#include "test.h"

#include "bake.h"
#include "luxel.h"

#include <math.h>
#include <string.h>

#define PLANE 8.0  /* the floor is [-PLANE/2, PLANE/2]^2 at z = 0 */
#define H 2.0      /* the light's height */
#define I 10.0     /* its intensity */
#define RHO 0.5

/* A floor under a point light, optionally with a square occluder of half
 * side `half` at height zo (facing down: it only casts a shadow), centred
 * on x = ox. Nothing else: no bounce reaches the floor, so its radiance
 * is rho I cos / (pi d^2) exactly where the light is seen. */
static scene_t *floor_scene(double half, double zo, double ox)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(RHO, RHO, RHO), v3(0, 0, 0));
    int k = scene_add_material(s, "black", v3(0, 0, 0), v3(0, 0, 0));
    double h = PLANE / 2;
    fx_quad(s, v3(-h, -h, 0), v3(h, -h, 0), v3(h, h, 0), v3(-h, h, 0), m);
    if (half > 0)
        fx_quad(s, v3(ox - half, -half, zo), v3(ox - half, half, zo), v3(ox + half, half, zo),
                v3(ox + half, -half, zo), k);
    ASSERT_EQ(scene_add_light(s, v3(0, 0, H), v3(I, I, I)), 0);
    return s;
}

static double closed_form(double x, double y)
{
    double d2 = x * x + y * y + H * H;
    return RHO * I * (H / sqrt(d2)) / d2 / M_PI;
}

static rad_state_t *solve(bake_t *k)
{
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.threads = 2;
    ASSERT(bake_solve(k, st, &o, NULL, NULL) >= 0);
    return st;
}

static lightmap_t *relight_g(bake_t *k, const rad_state_t *st, double luxel, int extra, int threads, int gather,
                             luxel_stats_t *ls)
{
    luxel_opts_t lo = {.extra = extra, .threads = threads, .seed = 1, .gather = gather};
    rb_err_t err = {{0}};
    lightmap_t *lm = luxel_lightmap(k->scene, k->bsp, k->pvs, k->patches, k->tracer, st->radiance, luxel, &lo, ls, &err);
    if (!lm)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(lm);
    return lm;
}

static lightmap_t *relight(bake_t *k, const rad_state_t *st, double luxel, int extra, int threads,
                           luxel_stats_t *ls)
{
    return relight_g(k, st, luxel, extra, threads, LUXEL_GATHER, ls);
}

static lightmap_t *light(bake_t *k, rad_state_t **st_out, double luxel, int extra, int threads, luxel_stats_t *ls)
{
    *st_out = solve(k);
    return relight(k, *st_out, luxel, extra, threads, ls);
}

/* Patches of half the light's height (coarse on purpose), luxels of an
 * eighth of that: the luxels must follow the closed form where the patches
 * cannot. */
TEST(luxel_point_light_pool_at_luxel_resolution)
{
    bake_t *k = fx_bake(floor_scene(0, 0, 0), 1.0, 1, BAKE_READY);
    rad_state_t *st;
    luxel_stats_t ls;
    lightmap_t *lm = light(k, &st, 0.125, 1, 2, &ls);
    double worst = 0;
    for (double x = -3.5; x <= 3.5; x += 0.37)
        for (double y = -3.5; y <= 3.5; y += 0.41) {
            vec3_t v;
            ASSERT_EQ(lightmap_sample(lm, 0, v3(x, y, 0), &v), 0);
            double want = closed_form(x, y);
            worst = fmax(worst, fabs(v.x - want) / want);
        }
    /* Bilinear between luxel centres of a smooth field: the curvature
     * under the light bounds it (a few 1e-3 at this luxel size). */
    fprintf(stderr, "point light pool: worst %.3g%% off the closed form, %ld luxels, %llu rays\n", 100 * worst,
            ls.luxels, (unsigned long long)ls.rays);
    ASSERT(worst < 0.005);
    ASSERT(ls.luxels > 1000);
    lightmap_free(lm);
    rad_state_free(st);
    bake_free(k);
}

/* The shadow of an occluder's edge on the floor lies where the ray from
 * the light over that edge meets it: x_e = ox_edge * H / (H - zo). Scan
 * along a line across it and find the transition within one luxel. */
TEST(luxel_shadow_edge_within_one_luxel)
{
    const double half = 0.4, zo = 1.0, ox = 1.0, luxel = 0.0625;
    bake_t *k = fx_bake(floor_scene(half, zo, ox), 0.5, 1, BAKE_READY);
    rad_state_t *st;
    lightmap_t *lm = light(k, &st, luxel, 1, 2, NULL);
    /* The floor is polygon 0; the shadow spans x in [lo, hi] at y = 0. */
    double lo = (ox - half) * H / (H - zo), hi = (ox + half) * H / (H - zo);
    ASSERT(hi < PLANE / 2 - 0.5);
    double step = luxel / 8, first_dark = NAN, last_dark = NAN;
    for (double x = 0.5; x < PLANE / 2 - 0.2; x += step) {
        vec3_t v;
        ASSERT_EQ(lightmap_sample(lm, 0, v3(x, 0, 0), &v), 0);
        int dark = v.x < 0.5 * closed_form(x, 0);
        if (dark && isnan(first_dark))
            first_dark = x;
        if (dark)
            last_dark = x;
    }
    fprintf(stderr, "shadow [%.4f, %.4f], predicted [%.4f, %.4f], luxel %g\n", first_dark, last_dark, lo, hi, luxel);
    ASSERT(!isnan(first_dark));
    ASSERT(fabs(first_dark - lo) <= luxel);
    ASSERT(fabs(last_dark - hi) <= luxel);
    /* Deep in the shadow: no direct light, only what the occluder's black
     * back and the floor bounce could give (nothing here). */
    vec3_t v;
    ASSERT_EQ(lightmap_sample(lm, 0, v3(0.5 * (lo + hi), 0, 0), &v), 0);
    ASSERT(v.x < 1e-3 * closed_form(0.5 * (lo + hi), 0));
    lightmap_free(lm);
    rad_state_free(st);
    bake_free(k);
}

/* With the bounce interpolated, a face's luxels integrate to its patches'
 * mean (the bounce field takes the patch's own direct estimate off), with
 * 1 or 3 x 3 footprint samples; with the gather (which sees the contact
 * the patches blur) they stay close to it; and the atlas has the same bits
 * on 1 and 2 threads. */
TEST(luxel_face_means_and_threads)
{
    scene_t *s = fx_load_obj(FX_CORNELL);
    bake_t *k = fx_bake(s, -2, 1, BAKE_READY); /* twice the default patch (and luxel) size: fast */
    rad_state_t *st = solve(k);
    luxel_stats_t a, b;
    lightmap_t *l1 = relight(k, st, k->luxel_size, 1, 1, &a);
    lightmap_t *l2 = relight(k, st, k->luxel_size, 1, 2, &b);
    ASSERT_EQ(l1->w, l2->w);
    ASSERT_EQ(l1->h, l2->h);
    ASSERT(memcmp(l1->atlas->px, l2->atlas->px, (size_t)l1->w * l1->h * 3 * sizeof(float)) == 0);
    ASSERT_EQ(a.rays, b.rays);
    ASSERT(a.gathered > 0 && a.gathered <= a.luxels);
    fprintf(stderr, "Cornell luxels, gathered: %d faces, face means %.3g%% RMS, worst %.3g%% (face %d), %ld luxels\n",
            a.faces, 100 * a.face_rms, 100 * a.face_max, a.face_worst, a.luxels);
    ASSERT(a.faces >= 10);
    ASSERT(a.face_rms < 0.03);
    luxel_stats_t c, e;
    lightmap_t *l3 = relight_g(k, st, k->luxel_size, 3, 2, 0, &c);
    lightmap_t *l4 = relight_g(k, st, k->luxel_size, 1, 2, 0, &e);
    fprintf(stderr, "interpolated: face means %.3g%% RMS (extra 1), %.3g%% (extra 3)\n", 100 * e.face_rms,
            100 * c.face_rms);
    ASSERT(c.gathered == 0);
    /* 9 points per lit texel (a few dilated texels are not lit, a few
     * faces lit once at their centroid) */
    ASSERT(c.samples > 8 * c.luxels && c.samples <= 9 * (c.luxels + k->scene->npolys));
    ASSERT(c.face_rms < 0.02);
    ASSERT(e.face_rms < 0.02);
    lightmap_free(l4);
    lightmap_free(l1);
    lightmap_free(l2);
    lightmap_free(l3);
    rad_state_free(st);
    bake_free(k);
}

/* The gather at nodes two luxels apart (luxel.h), against every luxel
 * gathering itself (the brute-force answer it stands for): the same
 * light to within the gathers' own noise over the Cornell box's lit
 * luxels, with fewer rays; luxels whose nodes disagree or are hidden
 * gathered themselves. */
TEST(luxel_gather_nodes_match_own_gather)
{
    scene_t *s = fx_load_obj(FX_CORNELL);
    bake_t *k = fx_bake(s, -2, 1, BAKE_READY);
    rad_state_t *st = solve(k);
    luxel_stats_t a, b;
    luxel_opts_t lo = {.threads = 2, .seed = 1, .gather = LUXEL_GATHER};
    rb_err_t err = {{0}};
    lightmap_t *ln = luxel_lightmap(k->scene, k->bsp, k->pvs, k->patches, k->tracer, st->radiance, k->luxel_size,
                                    &lo, &a, &err);
    lo.gather_step = -1;
    lightmap_t *lp = luxel_lightmap(k->scene, k->bsp, k->pvs, k->patches, k->tracer, st->radiance, k->luxel_size,
                                    &lo, &b, &err);
    ASSERT(ln && lp && ln->w == lp->w && ln->h == lp->h);
    double se = 0, sr = 0, worst = 0;
    long n = 0;
    for (long t = 0; t < (long)ln->w * ln->h; t++) {
        if (ln->kind[t] != LIGHTMAP_INSIDE)
            continue;
        const float *p = ln->atlas->px + 3 * t, *q = lp->atlas->px + 3 * t;
        double x = (p[0] + p[1] + p[2]) / 3, y = (q[0] + q[1] + q[2]) / 3;
        se += (x - y) * (x - y);
        sr += y * y;
        worst = fmax(worst, fabs(x - y) / fmax(y, 1e-9));
        n++;
    }
    double rel = sqrt(se / sr);
    fprintf(stderr, "gather at nodes: %ld nodes for %ld luxels (%ld gathered, %ld themselves), rays %llu against "
                    "%llu; %.2f%% RMS from every luxel gathering itself (worst %.1f%%)\n",
            a.gather_nodes, a.luxels, a.gathered, a.gathered_self, (unsigned long long)a.rays,
            (unsigned long long)b.rays, 100 * rel, 100 * worst);
    ASSERT(n > 1000);
    ASSERT(b.gather_nodes == 0 && b.gathered_self == 0);
    ASSERT(a.gather_nodes > 0 && a.gathered_self < a.gathered);
    ASSERT(a.rays < b.rays);
    ASSERT(rel < 0.02);
    ASSERT(fabs(a.face_rms - b.face_rms) < 0.01);
    lightmap_free(ln);
    lightmap_free(lp);
    rad_state_free(st);
    bake_free(k);
}

/* The sky as an area emitter (a map's _sunlight2 dome: docs/map.md): a
 * 4 x 4 sky opening at height 4 over the floor, emitting radiance KE, and
 * a black bar across it at height 2. Nothing reflects back (the sky and
 * the bar are black), so a floor luxel's radiance is rho x KE x the form
 * factor of the part of the opening the bar does not hide; a quadrature
 * of cos cos / (pi d^2) over the opening, the bar's shadow traced by hand,
 * is the truth. Its penumbra is soft: no stratum noise may show. */
#define SKY_KE 2.0
#define BAR_Z 2.0
#define BAR_HALF 0.3 /* the bar: |x - 0.4| < BAR_HALF at z = BAR_Z, every y */

static double sky_truth(double px, double py)
{
    int n = 400;
    double h = 4.0 / n, sum = 0;
    for (int i = 0; i < n; i++)
        for (int j = 0; j < n; j++) {
            double x = -2 + (i + 0.5) * h, y = -2 + (j + 0.5) * h;
            /* the segment from the floor point to the sky point crosses
             * z = BAR_Z at t = BAR_Z / 4 */
            double xb = px + (x - px) * (BAR_Z / 4);
            if (fabs(xb - 0.4) < BAR_HALF)
                continue;
            double dx = x - px, dy = y - py, d2 = dx * dx + dy * dy + 16;
            sum += 16 / (d2 * d2) / M_PI * h * h; /* cos = 4 / d at both ends */
        }
    return RHO * SKY_KE * sum;
}

TEST(luxel_sky_dome_soft_shadow)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(RHO, RHO, RHO), v3(0, 0, 0));
    int sky = scene_add_material(s, "sky1", v3(0, 0, 0), v3(SKY_KE, SKY_KE, SKY_KE));
    int k = scene_add_material(s, "black", v3(0, 0, 0), v3(0, 0, 0));
    s->mats[sky].sky = 1;
    double h = PLANE / 2;
    fx_quad(s, v3(-h, -h, 0), v3(h, -h, 0), v3(h, h, 0), v3(-h, h, 0), m);
    fx_quad(s, v3(-2, -2, 4), v3(-2, 2, 4), v3(2, 2, 4), v3(2, -2, 4), sky); /* facing down */
    /* the bar: its underside (facing down) and top (facing up), past the opening in y */
    fx_quad(s, v3(0.4 - BAR_HALF, -3, BAR_Z), v3(0.4 - BAR_HALF, 3, BAR_Z), v3(0.4 + BAR_HALF, 3, BAR_Z),
            v3(0.4 + BAR_HALF, -3, BAR_Z), k);
    fx_quad(s, v3(0.4 - BAR_HALF, -3, BAR_Z), v3(0.4 + BAR_HALF, -3, BAR_Z), v3(0.4 + BAR_HALF, 3, BAR_Z),
            v3(0.4 - BAR_HALF, 3, BAR_Z), k);
    bake_t *bk = fx_bake(s, 0.5, 1, BAKE_READY);
    rad_state_t *st;
    luxel_stats_t ls;
    lightmap_t *lm = light(bk, &st, 0.0625, 1, 2, &ls);
    double worst = 0, peak = sky_truth(-1.5, 0);
    int n = 0;
    for (double x = -3.3; x <= 3.3; x += 0.11)
        for (double y = -1.5; y <= 1.5; y += 0.75) {
            vec3_t v;
            ASSERT_EQ(lightmap_sample(lm, 0, v3(x, y, 0), &v), 0);
            double want = sky_truth(x, y);
            worst = fmax(worst, fabs(v.x - want) / peak);
            n++;
        }
    fprintf(stderr, "sky dome: %d floor points, worst %.3g%% of the unshadowed peak off the quadrature; %ld luxels, "
                    "%llu rays\n",
            n, 100 * worst, ls.luxels, (unsigned long long)ls.rays);
    /* Not to the last percent: the bounce a luxel adds is its patches'
     * solution less their direct estimate, and the solver lights a 0.5
     * patch as its centre sees the opening (a value above the patch's mean
     * under this dome), so about +1% comes back as bounce that is not
     * there. Stratum noise would show as much larger, scattered errors. */
    ASSERT(worst < 0.03);
    lightmap_free(lm);
    rad_state_free(st);
    bake_free(bk);
}

/* The final gather's hot patches (luxel.h, LUXEL_HOT): a floor under a
 * ceiling plate 0.5 above it (so every floor luxel gathers: the plate
 * closes most of its hemisphere within LUXEL_NEAR patch sizes), the
 * solution set by hand to one bright 0.5 x 0.5 patch of the plate and
 * nothing else. A floor luxel's radiance is then rho L F(x -> patch),
 * F the point-to-rectangle form factor, here a midpoint quadrature of
 * cos cos / (pi d^2) over the patch. 256 cosine rays would see a patch of
 * F ~ 0.2 about 50 times, 14% noise a gather; sampled on its own area it
 * is exact up to the nodes' interpolation. */
#define HOT_L 40.0

/* rho HOT_L F(floor point -> patch j), an n x n midpoint rule */
static double hot_truth(const patch_set_t *ps, int j, double px, double py, int n)
{
    const patch_t *P = &ps->p[j];
    double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY, z = P->c.z;
    for (int k = 0; k < P->npts; k++) {
        vec3_t v = ps->pts[P->first + k];
        x0 = fmin(x0, v.x), x1 = fmax(x1, v.x), y0 = fmin(y0, v.y), y1 = fmax(y1, v.y);
    }
    double hx = (x1 - x0) / n, hy = (y1 - y0) / n, sum = 0;
    for (int a = 0; a < n; a++)
        for (int b = 0; b < n; b++) {
            double dx = x0 + (a + 0.5) * hx - px, dy = y0 + (b + 0.5) * hy - py, d2 = dx * dx + dy * dy + z * z;
            sum += z * z / (d2 * d2) / M_PI * hx * hy; /* cos = z / d at both ends */
        }
    return RHO * HOT_L * sum;
}

TEST(luxel_gather_samples_hot_patches)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(RHO, RHO, RHO), v3(0, 0, 0));
    fx_quad(s, v3(-2, -2, 0), v3(2, -2, 0), v3(2, 2, 0), v3(-2, 2, 0), m);
    fx_quad(s, v3(-2, -2, 0.5), v3(-2, 2, 0.5), v3(2, 2, 0.5), v3(2, -2, 0.5), m); /* facing down */
    bake_t *bk = fx_bake(s, 0.5, 1, BAKE_READY);
    const patch_set_t *ps = bk->patches;
    vec3_t *rad = calloc((size_t)ps->n, sizeof *rad);
    ASSERT(rad);
    int hot = -1;
    for (int i = 0; i < ps->n; i++)
        if (ps->p[i].poly == 1 && fabs(ps->p[i].c.x - 0.25) < 1e-9 && fabs(ps->p[i].c.y - 0.25) < 1e-9)
            hot = i;
    ASSERT(hot >= 0);
    rad[hot] = v3(HOT_L, HOT_L, HOT_L);
    luxel_opts_t lo = {.threads = 2, .seed = 1, .gather = LUXEL_GATHER};
    luxel_stats_t ls;
    rb_err_t err = {{0}};
    lightmap_t *lm = luxel_lightmap(bk->scene, bk->bsp, bk->pvs, ps, bk->tracer, rad, 0.0625, &lo, &ls, &err);
    ASSERT(lm);
    double peak = hot_truth(ps, hot, 0.25, 0.25, 200), worst = 0, se = 0, sw = 0;
    int n = 0;
    for (double x = -0.75; x <= 1.25; x += 0.0625 * 1.3)
        for (double y = -0.75; y <= 1.25; y += 0.0625 * 1.7) {
            vec3_t v;
            ASSERT_EQ(lightmap_sample(lm, 0, v3(x, y, 0), &v), 0);
            double want = hot_truth(ps, hot, x, y, 200);
            worst = fmax(worst, fabs(v.x - want) / peak);
            se += (v.x - want) * (v.x - want);
            sw += want * want;
            n++;
        }
    fprintf(stderr, "hot patch over the floor: %d points, %.2f%% RMS, worst %.2f%% of the peak off the quadrature; "
                    "%ld of %ld luxels gathered, %llu rays\n",
            n, 100 * sqrt(se / sw), 100 * worst, ls.gathered, ls.luxels, (unsigned long long)ls.rays);
    ASSERT(ls.gathered > ls.luxels / 2);
    ASSERT(sqrt(se / sw) < 0.02);
    ASSERT(worst < 0.04);
    free(rad);
    lightmap_free(lm);
    bake_free(bk);
}

/* Past LUXEL_MAX_HOT candidates the brightest are sampled and the rest
 * left to the rays: 300 bright patches of 0.1 on a plate 0.2 over the
 * floor (each above 8 times the mean), their radiance rising with their
 * index. The floor's
 * mean still follows the sum of their form factors, within what the
 * rays' noise averages to over the floor. */
TEST(luxel_gather_hot_patches_capped)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(RHO, RHO, RHO), v3(0, 0, 0));
    fx_quad(s, v3(-2, -2, 0), v3(2, -2, 0), v3(2, 2, 0), v3(-2, 2, 0), m);
    fx_quad(s, v3(-2, -2, 0.2), v3(-2, 2, 0.2), v3(2, 2, 0.2), v3(2, -2, 0.2), m); /* within LUXEL_NEAR patches */
    bake_t *bk = fx_bake(s, 0.1, 1, BAKE_READY);
    const patch_set_t *ps = bk->patches;
    vec3_t *rad = calloc((size_t)ps->n, sizeof *rad);
    int *bright = calloc((size_t)ps->n, sizeof *bright);
    ASSERT(rad && bright);
    int nb = 0;
    for (int i = 0; i < ps->n && nb < 300; i++)
        if (ps->p[i].poly == 1 && i % 5 == 0) {
            double L = HOT_L * (1 + 1e-3 * nb);
            rad[i] = v3(L, L, L);
            bright[nb++] = i;
        }
    ASSERT_EQ(nb, 300);
    luxel_opts_t lo = {.threads = 2, .seed = 1, .gather = LUXEL_GATHER};
    luxel_stats_t ls;
    rb_err_t err = {{0}};
    lightmap_t *lm = luxel_lightmap(bk->scene, bk->bsp, bk->pvs, ps, bk->tracer, rad, 0.0625, &lo, &ls, &err);
    ASSERT(lm);
    ASSERT_EQ(ls.hot_patches, LUXEL_MAX_HOT);
    double got = 0, want = 0;
    int n = 0;
    for (double x = -1.5; x <= 1.5; x += 0.19)
        for (double y = -1.5; y <= 1.5; y += 0.23) {
            vec3_t v;
            ASSERT_EQ(lightmap_sample(lm, 0, v3(x, y, 0), &v), 0);
            got += v.x;
            for (int k = 0; k < nb; k++)
                want += hot_truth(ps, bright[k], x, y, 8) * rad[bright[k]].x / HOT_L;
            n++;
        }
    fprintf(stderr, "capped hot patches: %d of %d sampled; floor mean %.5g against %.5g (%+.2f%%) over %d points\n",
            ls.hot_patches, nb, got / n, want / n, 100 * (got / want - 1), n);
    ASSERT(fabs(got / want - 1) < 0.03);
    free(rad);
    free(bright);
    lightmap_free(lm);
    bake_free(bk);
}
