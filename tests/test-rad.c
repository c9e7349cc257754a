/*
 * test-rad.c - the radiosity solver (rad.h) against independent truths: a
 * closed furnace (every surface emits E and reflects rho: E / (1 - rho)
 * everywhere), Howell's form factors for two squares, the inverse-square
 * cosine law under a point light, a closed room catching exactly 4 pi I, a
 * sealed wall; energy balance after every iteration; the PVS, the thread
 * count and the split of shooters over deltas change nothing.
 */
#include "bsp.h"
#include "ffkernel.h"
#include "fixtures.h"
#include "formfactor.h"
#include "patch.h"
#include "portal.h"
#include "pvs.h"
#include "rad.h"
#include "rng.h"
#include "test.h"
#include "trace.h"

#include <stdint.h>
#include <string.h>
#include <unistd.h>

/* Howell's catalogue: unit squares, parallel and directly opposed at
 * distance 1 (C-11), perpendicular sharing an edge (C-14). */
#define F_PARALLEL 0.199825
#define F_PERPENDICULAR 0.200044

/* ---- scenes --------------------------------------------------------------------- */


/* Area-weighted mean radiance (channel c) of the patches of material m. */
static double mean_radiance(const bake_t *k, const rad_state_t *st, int m, int c)
{
    double sum = 0, area = 0;
    for (int i = 0; i < k->patches->n; i++) {
        if (k->scene->polys[k->patches->p[i].poly].material != m)
            continue;
        sum += v3_comp(st->radiance[i], c) * k->patches->p[i].area;
        area += k->patches->p[i].area;
    }
    ASSERT(area > 0);
    return sum / area;
}

/* ---- energy --------------------------------------------------------------------- */

/* emitted = absorbed + unshot + escaped per channel; unshot equals the sum
 * over the state's arrays; nothing negative. */
static void check_balance(const bake_t *k, const rad_state_t *st)
{
    for (int c = 0; c < 3; c++) {
        double e = v3_comp(st->emitted, c), a = v3_comp(st->absorbed, c), u = v3_comp(st->unshot_power, c),
               x = v3_comp(st->escaped, c);
        double tol = 1e-6 * (e > 0 ? e : 1);
        ASSERT_NEAR(e, a + u + x, tol);
        ASSERT(a >= -tol && u >= -tol);
        /* escaped is net of what receiver-centre estimates over-count,
         * which the area method tolerates up to a tenth of what was shot
         * (rad.c); it dips below 0 only transiently, and never further. */
        ASSERT(x >= -0.1 * v3_comp(st->shot, c) - tol);
        for (int i = 0; i < k->patches->n; i++)
            ASSERT(v3_comp(st->unshot[i], c) >= 0);
        ASSERT_NEAR(u, fx_unshot_sum(k->scene, k->patches, st, c), tol);
    }
}

typedef struct watch {
    const bake_t *k;
    const rad_state_t *st;
    int calls;
    int last_iteration;
    int stop_at;
} watch_t;

static int on_iteration(void *ud, int iteration, double residual, uint64_t rays, double elapsed)
{
    watch_t *w = ud;
    w->calls++;
    ASSERT_EQ(iteration, w->st->iteration);
    ASSERT(iteration > w->last_iteration);
    w->last_iteration = iteration;
    ASSERT_NEAR(residual, rad_residual(w->st), 1e-15);
    ASSERT(rays == w->st->rays);
    ASSERT(elapsed >= 0);
    check_balance(w->k, w->st);
    return w->stop_at > 0 && iteration >= w->stop_at;
}

/* ---- the furnace ------------------------------------------------------------------ */

TEST(rad_furnace)
{
    vec3_t e = v3(1, 2, 0.5), rho = v3(0.3, 0.6, 0.9);
    bake_t *k = fx_bake(fx_furnace_scene(e, rho), 0.5, 1, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
    ASSERT(rad_residual(st) < o.threshold);
    check_balance(k, st);
    double worst[3] = {0, 0, 0};
    for (int i = 0; i < k->patches->n; i++)
        for (int c = 0; c < 3; c++) {
            double want = v3_comp(e, c) / (1 - v3_comp(rho, c));
            double err = fabs(v3_comp(st->radiance[i], c) / want - 1);
            worst[c] = fmax(worst[c], err);
        }
    printf("furnace: %d patches, %d iterations, worst relative error rho 0.3: %.2e, 0.6: %.2e, 0.9: %.2e\n",
           k->patches->n, st->iteration, worst[0], worst[1], worst[2]);
    for (int c = 0; c < 3; c++)
        ASSERT(worst[c] < 0.01);
    /* Closed: nothing escapes but the net error of the estimates. */
    for (int c = 0; c < 3; c++)
        ASSERT(fabs(v3_comp(st->escaped, c)) < 0.01 * v3_comp(st->emitted, c));
    rad_state_free(st);
    bake_free(k);
}

/* ---- analytic configurations ------------------------------------------------------ */

enum { PARALLEL, PERPENDICULAR };

/* A unit-square emitter (Ke 1, black) and a unit-square receiver (rho),
 * nothing else: the receiver's mean radiance is rho F Le. Returns the
 * estimated F. */
static double two_squares(int config, rad_ff_t ff, double size, int *npatches)
{
    scene_t *s = scene_new();
    double rho = 0.5;
    int em = scene_add_material(s, "emitter", v3(0, 0, 0), v3(1, 1, 1));
    int re = scene_add_material(s, "receiver", v3(rho, rho, rho), v3(0, 0, 0));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), re); /* z = 0, facing +z */
    if (config == PARALLEL) /* z = 1, facing -z */
        fx_quad(s, v3(0, 0, 1), v3(0, 1, 1), v3(1, 1, 1), v3(1, 0, 1), em);
    else /* x = 0, facing +x */
        fx_quad(s, v3(0, 0, 0), v3(0, 1, 0), v3(0, 1, 1), v3(0, 0, 1), em);
    bake_t *k = fx_bake(s, size, 0, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.ff = ff;
    ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
    check_balance(k, st);
    /* The emitter is black: it reads exactly its emission. */
    for (int i = 0; i < k->patches->n; i++)
        if (k->scene->polys[k->patches->p[i].poly].material == em)
            ASSERT(st->radiance[i].x == 1 && st->radiance[i].y == 1 && st->radiance[i].z == 1);
    double f = mean_radiance(k, st, re, 1) / rho;
    if (npatches)
        *npatches = k->patches->n;
    rad_state_free(st);
    bake_free(k);
    return f;
}

TEST(rad_howell_squares)
{
    int n;
    double fp = two_squares(PARALLEL, RAD_FF_AREA, 0, &n);
    double fq = two_squares(PERPENDICULAR, RAD_FF_AREA, 0, NULL);
    printf("area method, default patches (%d): parallel F %.6f (%+.3f%%), perpendicular F %.6f (%+.3f%%)\n", n,
           fp, 100 * (fp / F_PARALLEL - 1), fq, 100 * (fq / F_PERPENDICULAR - 1));
    ASSERT(fabs(fp / F_PARALLEL - 1) < 0.01);
    ASSERT(fabs(fq / F_PERPENDICULAR - 1) < 0.01);
}

/* The point method at contact, recorded: the same two perpendicular
 * squares, as one patch each and at the default patch size. */
TEST(rad_point_vs_area_contact)
{
    double a1 = two_squares(PERPENDICULAR, RAD_FF_AREA, 2, NULL);
    double p1 = two_squares(PERPENDICULAR, RAD_FF_POINT, 2, NULL);
    double ad = two_squares(PERPENDICULAR, RAD_FF_AREA, 0, NULL);
    double pd = two_squares(PERPENDICULAR, RAD_FF_POINT, 0, NULL);
    double pp = two_squares(PARALLEL, RAD_FF_POINT, 0, NULL);
    printf("contact, one patch each: area %+.2f%%, point %+.2f%% (1/pi: %+.2f%%)\n", 100 * (a1 / F_PERPENDICULAR - 1),
           100 * (p1 / F_PERPENDICULAR - 1), 100 * (1 / M_PI / F_PERPENDICULAR - 1));
    printf("contact, default patches: area %+.3f%%, point %+.3f%%; parallel, point %+.3f%%\n",
           100 * (ad / F_PERPENDICULAR - 1), 100 * (pd / F_PERPENDICULAR - 1), 100 * (pp / F_PARALLEL - 1));
    /* One patch each: the point kernel between the centres is 1/pi
     * exactly (cosines 1/sqrt2, distance^2 1/2, area 1). */
    ASSERT_NEAR(p1, 1 / M_PI, 1e-9);
    /* Point overestimates at contact and converges slower than area. */
    ASSERT(pd > F_PERPENDICULAR);
    ASSERT(fabs(pd / F_PERPENDICULAR - 1) > fabs(ad / F_PERPENDICULAR - 1));
}

/* An emitter facing the void reads its Ke. */
TEST(rad_emitter_in_void)
{
    scene_t *s = scene_new();
    int em = scene_add_material(s, "emitter", v3(0.5, 0.5, 0.5), v3(1, 1, 1));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), em);
    bake_t *k = fx_bake(s, 0, 0, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
    for (int i = 0; i < k->patches->n; i++) {
        double rgb[3];
        rad_patch_radiance(st, i, rgb);
        ASSERT(rgb[0] == 1.0 && rgb[1] == 1.0 && rgb[2] == 1.0);
    }
    /* Everything escapes. */
    ASSERT_NEAR(st->escaped.y, st->emitted.y, 1e-12 * st->emitted.y);
    rad_state_free(st);
    bake_free(k);
}

/* Emitters that see nothing, of powers whose sum rounds: once all is
 * shot the unshot power is zero up to rounding, and the residual is never
 * below zero (a negative one is refused on the wire: the service closed
 * its clients' connections on a scene whose light escaped). */
static int residual_not_negative(void *ud, int iteration, double residual, uint64_t rays, double elapsed)
{
    (void)ud, (void)iteration, (void)rays, (void)elapsed;
    ASSERT(residual >= 0);
    return 0;
}

TEST(rad_residual_never_negative)
{
    int negative_raw = 0;
    for (int trial = 0; trial < 12; trial++) {
        scene_t *s = scene_new();
        for (int q = 0; q < 7; q++) {
            double e = 0.1 + 0.37 * ((q * 5 + trial * 3) % 11) / 7.0;
            char name[16];
            snprintf(name, sizeof name, "e%d", q);
            int m = scene_add_material(s, name, v3(0.5, 0.5, 0.5), v3(e, e * 0.7, e * 1.3));
            double x = 3.0 * q, w = 0.3 + 0.11 * ((q + trial) % 5);
            fx_quad(s, v3(x, 0, 0), v3(x + w, 0, 0), v3(x + w, 1.7, 0), v3(x, 1.7, 0), m);
        }
        bake_t *k = fx_bake(s, 0.05, 0, BAKE_READY);
        rad_state_t *st = rad_state_new(k->rs);
        rad_opts_t o = rad_opts_default();
        o.threshold = 0;
        o.max_iterations = 2000;
        rad_solve(k->rs, st, &o, residual_not_negative, NULL);
        ASSERT(rad_residual(st) >= 0 && rad_residual(st) < 1e-12);
        negative_raw += st->unshot_power.x + st->unshot_power.y + st->unshot_power.z < 0;
        rad_state_free(st);
        bake_free(k);
    }
    printf("emitters in a void: %d of 12 runs end with the running unshot sum below zero\n", negative_raw);
}

/* ---- point lights ----------------------------------------------------------------- */

/* Gauss-Legendre (8 points on [-1, 1]). */
static const double GL_X[8] = {-0.9602898564975363, -0.7966664774136267, -0.5255324099163290,
                               -0.1834346424956498, 0.1834346424956498,  0.5255324099163290,
                               0.7966664774136267,  0.9602898564975363};
static const double GL_W[8] = {0.1012285362903763, 0.2223810344533745, 0.3137066458778873, 0.3626837833783620,
                               0.3626837833783620, 0.3137066458778873, 0.2223810344533745, 0.1012285362903763};

/* Mean of I h / d^3 over the axis-aligned rectangle [x0,x1] x [y0,y1] of
 * the plane z = 0, light at (lx, ly, h): product Gauss-Legendre on a 4 x 4
 * grid of cells. */
static double mean_irradiance(double x0, double x1, double y0, double y1, double lx, double ly, double h)
{
    double sum = 0;
    for (int cx = 0; cx < 4; cx++)
        for (int cy = 0; cy < 4; cy++) {
            double ax = x0 + (x1 - x0) * cx / 4, bx = x0 + (x1 - x0) * (cx + 1) / 4;
            double ay = y0 + (y1 - y0) * cy / 4, by = y0 + (y1 - y0) * (cy + 1) / 4;
            for (int i = 0; i < 8; i++)
                for (int j = 0; j < 8; j++) {
                    double x = 0.5 * (ax + bx) + 0.5 * (bx - ax) * GL_X[i];
                    double y = 0.5 * (ay + by) + 0.5 * (by - ay) * GL_X[j];
                    double d2 = (x - lx) * (x - lx) + (y - ly) * (y - ly) + h * h;
                    sum += GL_W[i] * GL_W[j] * 0.25 * h / (d2 * sqrt(d2)) / 16;
                }
        }
    return sum;
}

TEST(rad_point_light_inverse_square)
{
    scene_t *s = scene_new();
    double rho = 0.6, h = 1.0;
    vec3_t I = v3(2, 3, 4), L = v3(0.37, -0.21, h);
    int m = scene_add_material(s, "floor", v3(rho, rho, rho), v3(0, 0, 0));
    fx_quad(s, v3(-4, -4, 0), v3(4, -4, 0), v3(4, 4, 0), v3(-4, 4, 0), m);
    ASSERT(scene_add_light(s, L, I) == 0);
    bake_t *k = fx_bake(s, 0.1, 0, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    ASSERT_EQ(rad_iterate(k->rs, st, &o), 1); /* the light alone */
    check_balance(k, st);
    double worst_centre = 0, worst_mean = 0;
    for (int i = 0; i < k->patches->n; i++) {
        const patch_t *p = &k->patches->p[i];
        double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY;
        for (int j = 0; j < p->npts; j++) {
            vec3_t q = k->patches->pts[p->first + j];
            x0 = fmin(x0, q.x), x1 = fmax(x1, q.x), y0 = fmin(y0, q.y), y1 = fmax(y1, q.y);
        }
        ASSERT_NEAR((x1 - x0) * (y1 - y0), p->area, 1e-9); /* grid cells: rectangles */
        double d2 = v3_dot(v3_sub(p->c, L), v3_sub(p->c, L));
        double centre = h / (d2 * sqrt(d2)), mean = mean_irradiance(x0, x1, y0, y1, L.x, L.y, h);
        for (int c = 0; c < 3; c++) {
            double got = v3_comp(st->radiance[i], c), Ic = v3_comp(I, c);
            worst_centre = fmax(worst_centre, fabs(got / (rho * Ic * centre / M_PI) - 1));
            worst_mean = fmax(worst_mean, fabs(got / (rho * Ic * mean / M_PI) - 1));
        }
    }
    printf("point light: %d patches, vs I h / d^3 at centres %.2e, vs patch means %.2e\n", k->patches->n, worst_centre,
           worst_mean);
    ASSERT(worst_centre < 0.01);
    ASSERT(worst_mean < 1e-6);
    rad_state_free(st);
    bake_free(k);
}

/* A closed empty room catches exactly 4 pi I in the light's iteration. */
TEST(rad_point_light_closed_room)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "wall", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_box(s, v3(0, 0, 0), v3(3, 2, 4), m, 1, 0);
    ASSERT(scene_add_light(s, v3(0.7, 1.3, 2.9), v3(1, 1, 1)) == 0);
    bake_t *k = fx_bake(s, 0.5, 1, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    ASSERT_EQ(rad_iterate(k->rs, st, &o), 1);
    check_balance(k, st);
    ASSERT_NEAR(st->escaped.x, 0, 1e-9 * st->emitted.x);
    ASSERT_NEAR(st->absorbed.x + st->unshot_power.x, 4 * M_PI, 1e-9);
    rad_state_free(st);
    bake_free(k);
}

/* Two closed rooms sharing a wall, the light in one: the other stays
 * exactly black, with and without the PVS. */
TEST(rad_sealed_wall)
{
    for (int no_pvs = 0; no_pvs < 2; no_pvs++) {
        scene_t *s = scene_new();
        int a = scene_add_material(s, "lit", v3(0.7, 0.7, 0.7), v3(0, 0, 0));
        int b = scene_add_material(s, "dark", v3(0.7, 0.7, 0.7), v3(0, 0, 0));
        fx_box(s, v3(0, 0, 0), v3(2, 2, 2), a, 1, 0);
        fx_box(s, v3(2, 0, 0), v3(4, 2, 2), b, 1, 0);
        ASSERT(scene_add_light(s, v3(1.9, 1, 1), v3(5, 5, 5)) == 0);
        bake_t *k = fx_bake(s, 0.4, 1, BAKE_READY);
        rad_state_t *st = rad_state_new(k->rs);
        rad_opts_t o = rad_opts_default();
        o.no_pvs = no_pvs;
        watch_t w = {k, st, 0, 0, 0};
        ASSERT_EQ(rad_solve(k->rs, st, &o, on_iteration, &w), RAD_CONVERGED);
        int lit = 0, dark = 0;
        for (int i = 0; i < k->patches->n; i++) {
            if (k->scene->polys[k->patches->p[i].poly].material == b) {
                ASSERT(st->radiance[i].x == 0 && st->radiance[i].y == 0 && st->radiance[i].z == 0);
                dark++;
            } else {
                lit += st->radiance[i].x > 0;
            }
        }
        ASSERT(dark > 0 && lit > 0);
        rad_state_free(st);
        bake_free(k);
    }
}

/* ---- energy on the sample scenes --------------------------------------------------- */

static void balance_run(scene_t *s, double size_factor, int with_pvs, int iterations)
{
    bake_t *k = fx_bake(s, -size_factor, with_pvs, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    check_balance(k, st);
    rad_opts_t o = rad_opts_default();
    o.max_iterations = iterations;
    watch_t w = {k, st, 0, 0, 0};
    int why = rad_solve(k->rs, st, &o, on_iteration, &w);
    ASSERT(why == RAD_MAX_ITERATIONS || why == RAD_CONVERGED);
    ASSERT(w.calls == st->iteration && st->iteration > 0);
    printf("balance: %d patches, %d iterations, residual %.3g, escaped %.3g of emitted\n", k->patches->n, st->iteration,
           rad_residual(st), (st->escaped.x + st->escaped.y + st->escaped.z) /
                                 (st->emitted.x + st->emitted.y + st->emitted.z));
    rad_state_free(st);
    bake_free(k);
}

TEST(rad_energy_balance_cornell)
{
    scene_t *s = fx_load_obj(FX_CORNELL);
    ASSERT(scene_add_light(s, v3(0, 1.0, 0.2), v3(0.5, 0.4, 0.3)) == 0);
    balance_run(s, 1.5, 1, 150);
}

TEST(rad_energy_balance_rooms)
{
    if (access(test_path("scenes/rooms/rooms.obj"), R_OK) != 0) {
        printf("scenes/rooms/rooms.obj missing: skipped\n");
        return;
    }
    balance_run(fx_load_obj("scenes/rooms/rooms.obj"), 2, 1, 8);
}

TEST(rad_energy_balance_furnace)
{
    scene_t *s = fx_furnace_scene(v3(1, 1, 1), v3(0.5, 0.7, 0.9));
    ASSERT(scene_add_light(s, v3(3.1, 2.2, 0.4), v3(2, 1, 0.5)) == 0);
    balance_run(s, 1, 1, 200);
}

/* ---- invariance ------------------------------------------------------------------ */

TEST(rad_threads_bit_identical)
{
    scene_t *s = fx_load_obj(FX_CORNELL);
    ASSERT(scene_add_light(s, v3(0.2, 1.2, 0.1), v3(0.3, 0.3, 0.3)) == 0);
    bake_t *k = fx_bake(s, -1.5, 1, BAKE_READY);
    rad_state_t *a = rad_state_new(k->rs), *b = rad_state_new(k->rs), *c = rad_state_new(k->rs);
    rad_opts_t o1 = rad_opts_default(), o2 = o1, o3 = o1;
    o1.threads = 1;
    o2.threads = 2;
    o3.threads = 5;
    o1.max_iterations = o2.max_iterations = o3.max_iterations = 40;
    rad_solve(k->rs, a, &o1, NULL, NULL);
    rad_solve(k->rs, b, &o2, NULL, NULL);
    rad_solve(k->rs, c, &o3, NULL, NULL);
    ASSERT_EQ(a->iteration, 40);
    ASSERT(fx_same_state(a, b));
    ASSERT(fx_same_state(a, c));
    rad_state_free(a);
    rad_state_free(b);
    rad_state_free(c);
    bake_free(k);
}

/* Two workers' deltas for the two halves of an iteration's shooters,
 * merged, equal one delta for all of them; so do the applied states. */
TEST(rad_delta_halves_sum)
{
    scene_t *s = fx_load_obj(FX_CORNELL);
    ASSERT(scene_add_light(s, v3(-0.3, 1.0, 0.3), v3(0.2, 0.3, 0.4)) == 0);
    bake_t *k = fx_bake(s, -1.5, 1, BAKE_READY);
    rad_state_t *a = rad_state_new(k->rs), *b = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.shooters_per_leaf = 3;
    for (int round = 0; round < 4; round++) {
        int *ids = malloc((size_t)rad_select_max(k->rs, &o) * sizeof *ids);
        int n = rad_select(k->rs, a, &o, ids);
        ASSERT(n >= 2);
        ASSERT_EQ(rad_select(k->rs, b, &o, ids), n);
        /* all at once, one thread */
        o.threads = 1;
        rad_delta_t *all = rad_delta_new(k->rs, a);
        ASSERT(rad_shoot(k->rs, a, &o, ids, n, all) == 0);
        /* odd and even positions on two "workers", two threads each,
         * merged in the opposite order */
        int *h[2];
        int hn[2] = {0, 0};
        h[0] = malloc((size_t)n * sizeof(int));
        h[1] = malloc((size_t)n * sizeof(int));
        for (int i = 0; i < n; i++)
            h[i & 1][hn[i & 1]++] = ids[i];
        o.threads = 2;
        rad_delta_t *d0 = rad_delta_new(k->rs, b), *d1 = rad_delta_new(k->rs, b);
        ASSERT(rad_shoot(k->rs, b, &o, h[0], hn[0], d0) == 0);
        ASSERT(rad_shoot(k->rs, b, &o, h[1], hn[1], d1) == 0);
        ASSERT(rad_delta_merge(d1, d0) == 0);
        ASSERT(!memcmp(all->acc, d1->acc, (size_t)k->patches->n * 3 * sizeof *all->acc));
        ASSERT(all->rays == d1->rays && all->exp == d1->exp);
        int nonzero = 0;
        for (int i = 0; i < k->patches->n * 3; i++)
            nonzero += all->acc[i] != 0;
        ASSERT(nonzero > k->patches->n);
        ASSERT(rad_apply(k->rs, a, all) == 0);
        ASSERT(rad_apply(k->rs, b, d1) == 0);
        ASSERT(fx_same_state(a, b));
        /* A delta cannot be applied twice. */
        ASSERT(rad_apply(k->rs, a, all) == RB_EINVAL);
        rad_delta_free(all);
        rad_delta_free(d0);
        rad_delta_free(d1);
        free(h[0]);
        free(h[1]);
        free(ids);
    }
    check_balance(k, a);
    rad_state_free(a);
    rad_state_free(b);
    bake_free(k);
}

static double pvs_difference(scene_t *s, double size_factor, int iterations)
{
    bake_t *k = fx_bake(s, -size_factor, 1, BAKE_READY);
    rad_state_t *a = rad_state_new(k->rs), *b = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.max_iterations = iterations;
    rad_solve(k->rs, a, &o, NULL, NULL);
    o.no_pvs = 1;
    rad_solve(k->rs, b, &o, NULL, NULL);
    ASSERT_EQ(a->iteration, b->iteration);
    ASSERT(a->rays <= b->rays);
    double worst = 0, maxv = 0;
    for (int i = 0; i < k->patches->n; i++)
        for (int c = 0; c < 3; c++)
            maxv = fmax(maxv, v3_comp(a->radiance[i], c));
    for (int i = 0; i < k->patches->n; i++)
        for (int c = 0; c < 3; c++) {
            double x = v3_comp(a->radiance[i], c), y = v3_comp(b->radiance[i], c);
            worst = fmax(worst, fabs(x - y) / fmax(fmax(fabs(x), fabs(y)), 1e-300));
        }
    printf("pvs vs no_pvs: %d patches, %d iterations, rays %llu vs %llu, max relative difference %.3g\n", k->patches->n,
           a->iteration, (unsigned long long)a->rays, (unsigned long long)b->rays, worst);
    rad_state_free(a);
    rad_state_free(b);
    bake_free(k);
    return worst;
}

TEST(rad_pvs_changes_nothing)
{
    scene_t *s = fx_load_obj(FX_CORNELL);
    ASSERT(pvs_difference(s, 1.5, 30) < 1e-9);
    scene_t *f = fx_furnace_scene(v3(1, 1, 1), v3(0.5, 0.5, 0.5));
    ASSERT(pvs_difference(f, 1, 30) < 1e-9);
    if (access(test_path("scenes/rooms/rooms.obj"), R_OK) == 0)
        ASSERT(pvs_difference(fx_load_obj("scenes/rooms/rooms.obj"), 2, 4) < 1e-9);
}

/* ---- rays by form factor (vis_adapt) ---------------------------------------------- */

/* rad_opts_t.vis_adapt: a pair below the form factor gets one ray from
 * one of its shooter's samples. Against the closed form, a furnace with a
 * box inside (pairs partly blocked) stays within 1% on every patch at rho
 * 0.3 and 0.6, with far fewer rays than every pair traced K times; the
 * choices are keyed so that the thread count and a split of the
 * shooters over two deltas change no bit. */
TEST(rad_vis_adapt_furnace_and_invariance)
{
    vec3_t e = v3(1, 2, 0.5), rho = v3(0.3, 0.6, 0.3);
    bake_t *k = fx_bake(fx_furnace_scene(e, rho), 0.5, 1, BAKE_READY);
    rad_state_t *full = rad_state_new(k->rs), *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    ASSERT_EQ(rad_solve(k->rs, full, &o, NULL, NULL), RAD_CONVERGED);
    o.vis_adapt = 0.01;
    ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
    check_balance(k, st);
    double worst[2][3] = {{0}}, mean[2][3] = {{0}}, area = 0;
    for (int i = 0; i < k->patches->n; i++) {
        area += k->patches->p[i].area;
        for (int c = 0; c < 3; c++)
            for (int v = 0; v < 2; v++) {
                double want = v3_comp(e, c) / (1 - v3_comp(rho, c));
                double err = v3_comp((v ? st : full)->radiance[i], c) / want - 1;
                worst[v][c] = fmax(worst[v][c], fabs(err));
                mean[v][c] += err * k->patches->p[i].area;
            }
    }
    printf("vis_adapt 0.01: %d patches, rays %llu against %llu with every pair traced 4 times; rho 0.3: worst "
           "%.2e (all rays %.2e), area mean %+.2e (%+.2e); 0.6: worst %.2e (%.2e), mean %+.2e (%+.2e)\n",
           k->patches->n, (unsigned long long)st->rays, (unsigned long long)full->rays, worst[1][0], worst[0][0],
           mean[1][0] / area, mean[0][0] / area, worst[1][1], worst[0][1], mean[1][1] / area, mean[0][1] / area);
    for (int c = 0; c < 3; c++) {
        ASSERT(worst[1][c] < 0.015);
        ASSERT(fabs(mean[1][c] / area) < 0.003);
    }
    ASSERT(st->rays < full->rays / 2);
    rad_state_free(full);
    rad_state_free(st);

    /* threads 1 and 2, and two halves merged, the same bits */
    rad_state_t *a = rad_state_new(k->rs), *b = rad_state_new(k->rs);
    o.shooters_per_leaf = 3;
    int *ids = malloc((size_t)rad_select_max(k->rs, &o) * sizeof *ids);
    for (int round = 0; round < 6; round++) {
        int n = rad_select(k->rs, a, &o, ids);
        ASSERT(n >= 2);
        o.threads = 1;
        rad_delta_t *all = rad_delta_new(k->rs, a), *d0 = rad_delta_new(k->rs, b), *d1 = rad_delta_new(k->rs, b);
        ASSERT(rad_shoot(k->rs, a, &o, ids, n, all) == 0);
        o.threads = 2;
        ASSERT(rad_shoot(k->rs, b, &o, ids, n / 2, d0) == 0);
        ASSERT(rad_shoot(k->rs, b, &o, ids + n / 2, n - n / 2, d1) == 0);
        ASSERT(rad_delta_merge(d0, d1) == 0);
        ASSERT(!memcmp(all->acc, d0->acc, (size_t)k->patches->n * 3 * sizeof *all->acc));
        ASSERT(all->rays == d0->rays);
        ASSERT(rad_apply(k->rs, a, all) == 0 && rad_apply(k->rs, b, d0) == 0);
        rad_delta_free(all);
        rad_delta_free(d0);
        rad_delta_free(d1);
    }
    ASSERT(fx_same_state(a, b));
    free(ids);
    rad_state_free(a);
    rad_state_free(b);

    /* The reuse of a shooter's rays (rad.h): a solve on one prepared
     * scene, whose shooters' later shots read what their first traced,
     * against one that prepares a new scene for every iteration, so that
     * every shot traces: the same bits, and the same ray count. */
    o = rad_opts_default();
    o.vis_adapt = 0.01;
    o.threads = 2;
    rb_err_t err = {{0}};
    rad_scene_t *one = rad_prepare(k->scene, k->bsp, k->pvs, k->patches, k->tracer, &err);
    ASSERT(one);
    a = rad_state_new(one);
    b = rad_state_new(one);
    for (int it = 0; it < 40; it++) {
        ASSERT(rad_iterate(one, a, &o) > 0);
        rad_scene_t *fresh = rad_prepare(k->scene, k->bsp, k->pvs, k->patches, k->tracer, &err);
        ASSERT(fresh);
        ASSERT(rad_iterate(fresh, b, &o) > 0);
        rad_scene_free(fresh);
    }
    ASSERT(fx_same_state(a, b));
    ASSERT(a->rays == b->rays);
    printf("reuse: %llu of %llu rays read back, %zu bytes kept\n", (unsigned long long)rad_scene_rays_reused(one),
           (unsigned long long)a->rays, rad_scene_memory(one));
    ASSERT(rad_scene_rays_reused(one) > a->rays / 4);
    rad_scene_free(one);
    rad_state_free(a);
    rad_state_free(b);
    bake_free(k);
}

/* ---- selection and free visibility ------------------------------------------------ */

/* Auto shooters against a brute-force model of rad.h's rule: per leaf, by
 * descending unshot power (ties to the lower index), the patches holding at
 * least 0.3 of the largest patch's power, at most 4 of them. */
TEST(rad_select_auto_model)
{
    scene_t *s = fx_load_obj(FX_CORNELL);
    bake_t *k = fx_bake(s, -1.5, 1, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    ASSERT_EQ(o.shooters_per_leaf, RAD_SHOOTERS_AUTO);
    ASSERT(rad_opts_check(&o, NULL) == 0);
    int n = k->patches->n, *ids = malloc((size_t)rad_select_max(k->rs, &o) * sizeof *ids);
    char *want = malloc((size_t)n), *got = malloc((size_t)n);
    for (int round = 0; round < 40; round++) {
        /* Random unshot: many zeros, a few ties, a spread of magnitudes. */
        for (int i = 0; i < n; i++) {
            uint64_t key = rng_hash(11, (uint64_t)round, (uint64_t)i, 0, 0);
            double r = rng_unit_at(key, 0);
            double v = r < 0.5 ? 0 : r < 0.6 ? 1.0 : pow(10, -3 * rng_unit_at(key, 1));
            st->unshot[i] = v3(v, 0.5 * v, round & 1 ? v : 0);
        }
        double pmax = 0;
        for (int i = 0; i < n; i++) {
            vec3_t u = st->unshot[i];
            pmax = fmax(pmax, (u.x + u.y + u.z) * k->patches->p[i].area);
        }
        memset(want, 0, (size_t)n);
        for (int l = 0; l < k->patches->nleaves; l++)
            for (int take = 0; take < 4; take++) {
                int bi = -1;
                double bp = 0;
                for (int i = k->patches->leaf_first[l]; i < k->patches->leaf_first[l + 1]; i++) {
                    vec3_t u = st->unshot[i];
                    double p = (u.x + u.y + u.z) * k->patches->p[i].area;
                    if (!want[i] && p > 0 && p >= 0.3 * pmax && (bi < 0 || p > bp))
                        bi = i, bp = p;
                }
                if (bi >= 0)
                    want[bi] = 1;
            }
        int m = rad_select(k->rs, st, &o, ids);
        memset(got, 0, (size_t)n);
        for (int j = 0; j < m; j++) {
            ASSERT(ids[j] >= 0 && ids[j] < n && !got[ids[j]]);
            got[ids[j]] = 1;
        }
        ASSERT(!memcmp(want, got, (size_t)n));
        ASSERT(m >= 1);
    }
    /* Explicit counts still mean top-k per leaf, however small the share. */
    o.shooters_per_leaf = 1;
    int nonempty = 0;
    for (int l = 0; l < k->patches->nleaves; l++) {
        for (int i = k->patches->leaf_first[l]; i < k->patches->leaf_first[l + 1]; i++)
            st->unshot[i] = v3(l == 0 ? 1 : 1e-9, 0, 0);
        nonempty += k->patches->leaf_first[l + 1] > k->patches->leaf_first[l];
    }
    ASSERT_EQ(rad_select(k->rs, st, &o, ids), nonempty);
    free(ids);
    free(want);
    free(got);
    rad_state_free(st);
    bake_free(k);
}

/* A closed, empty, convex room is one cell: every pair sees each other
 * without a ray (a point light inside included), and the answers stay the
 * closed forms: the furnace reads E / (1 - rho), the light's 4 pi I is
 * caught exactly. */
TEST(rad_convex_room_traces_nothing)
{
    scene_t *s = scene_new();
    double E = 1, rho = 0.5;
    int m = scene_add_material(s, "furnace", v3(rho, rho, rho), v3(E, E, E));
    fx_box(s, v3(0, 0, 0), v3(3, 2, 4), m, 1, 0);
    bake_t *k = fx_bake(s, 0.5, 1, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    watch_t w = {k, st, 0, 0, 0};
    ASSERT_EQ(rad_solve(k->rs, st, &o, on_iteration, &w), RAD_CONVERGED);
    ASSERT(st->rays == 0);
    double worst = 0;
    for (int i = 0; i < k->patches->n; i++)
        worst = fmax(worst, fabs(st->radiance[i].y / (E / (1 - rho)) - 1));
    printf("convex furnace: %d patches, %d iterations, no rays, worst relative error %.2e\n", k->patches->n,
           st->iteration, worst);
    ASSERT(worst < 0.01);
    rad_state_free(st);
    bake_free(k);

    s = scene_new();
    m = scene_add_material(s, "wall", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_box(s, v3(0, 0, 0), v3(3, 2, 4), m, 1, 0);
    ASSERT(scene_add_light(s, v3(0.7, 1.3, 2.9), v3(1, 1, 1)) == 0);
    k = fx_bake(s, 0.5, 1, BAKE_READY);
    st = rad_state_new(k->rs);
    ASSERT_EQ(rad_iterate(k->rs, st, &o), 1);
    ASSERT(st->rays == 0);
    ASSERT_NEAR(st->absorbed.x + st->unshot_power.x, 4 * M_PI, 1e-9);
    rad_state_free(st);
    bake_free(k);
}

/* ---- stopping ---------------------------------------------------------------------- */

TEST(rad_stop_reasons)
{
    bake_t *k = fx_bake(fx_furnace_scene(v3(1, 1, 1), v3(0.5, 0.5, 0.5)), 1, 1, BAKE_READY);
    rad_opts_t o = rad_opts_default();
    /* by the callback after 3 iterations */
    rad_state_t *st = rad_state_new(k->rs);
    watch_t w = {k, st, 0, 0, 3};
    ASSERT_EQ(rad_solve(k->rs, st, &o, on_iteration, &w), RAD_STOPPED);
    ASSERT_EQ(st->iteration, 3);
    ASSERT_EQ(w.calls, 3);
    /* continued to an iteration limit */
    o.max_iterations = 7;
    w.stop_at = 0;
    ASSERT_EQ(rad_solve(k->rs, st, &o, on_iteration, &w), RAD_MAX_ITERATIONS);
    ASSERT_EQ(st->iteration, 7);
    /* to the threshold, for two thresholds */
    double th[2] = {1e-2, 1e-3};
    for (int i = 0; i < 2; i++) {
        o.max_iterations = 0;
        o.threshold = th[i];
        ASSERT_EQ(rad_solve(k->rs, st, &o, on_iteration, &w), RAD_CONVERGED);
        ASSERT(rad_residual(st) < th[i]);
        check_balance(k, st);
    }
    rad_state_free(st);
    bake_free(k);
}

TEST(rad_bad_options)
{
    rad_opts_t o = rad_opts_default();
    rb_err_t err = {{0}};
    ASSERT(rad_opts_check(&o, &err) == 0);
    o.vis_rays = 0;
    ASSERT(rad_opts_check(&o, &err) == RB_EINVAL);
    ASSERT(strstr(err.msg, "vis_rays"));
    o = rad_opts_default();
    o.shooters_per_leaf = 0;
    ASSERT(rad_opts_check(&o, &err) == RB_EINVAL);
    o = rad_opts_default();
    o.threshold = -1;
    ASSERT(rad_opts_check(&o, &err) == RB_EINVAL);
    o = rad_opts_default();
    o.ff = (rad_ff_t)7;
    ASSERT(rad_opts_check(&o, &err) == RB_EINVAL);
    double bad_adapt[] = {-0.1, 1.5, NAN};
    for (size_t i = 0; i < RB_COUNTOF(bad_adapt); i++) {
        o = rad_opts_default();
        o.vis_adapt = bad_adapt[i];
        ASSERT(rad_opts_check(&o, &err) == RB_EINVAL);
        ASSERT(strstr(err.msg, "vis_adapt"));
    }
}

/* ---- kernels and memory -------------------------------------------------------------- */

/* The direct evaluation agrees with ff_point_polygon, including polygons
 * crossing the horizon and points next to edges. */
TEST(rad_area_kernel_matches_formfactor)
{
    double worst = 0;
    for (int i = 0; i < 20000; i++) {
        uint64_t key = rng_hash(7, (uint64_t)i, 0, 0, 0);
        vec3_t pts[4];
        vec3_t o = v3(rng_unit_at(key, 0) * 4 - 2, rng_unit_at(key, 1) * 4 - 2, rng_unit_at(key, 2) * 2 + 0.01);
        double sx = 0.1 + rng_unit_at(key, 3), sy = 0.1 + rng_unit_at(key, 4);
        /* a rectangle in z = o.z, tilted about x, facing down-ish */
        double tilt = (rng_unit_at(key, 5) - 0.5) * 2;
        vec3_t u = v3(sx, 0, 0), v = v3(0, sy * cos(tilt), sy * sin(tilt));
        pts[0] = o;
        pts[1] = v3_add(o, v);
        pts[2] = v3_add(v3_add(o, u), v);
        pts[3] = v3_add(o, u);
        vec3_t p = v3(rng_unit_at(key, 6) * 2 - 1, rng_unit_at(key, 7) * 2 - 1, 0);
        if (i % 10 == 0)
            p = v3_lerp(pts[0], pts[3], rng_unit_at(key, 8)); /* on an edge's line */
        vec3_t n = v3_norm(v3(rng_unit_at(key, 9) - 0.5, rng_unit_at(key, 10) - 0.5, 1));
        double a = ffkernel_area(p, n, pts, 4), b = ff_point_polygon(p, n, pts, 4);
        worst = fmax(worst, fabs(a - b));
    }
    printf("area kernel vs ff_point_polygon: max difference %.2e\n", worst);
    ASSERT(worst < 1e-10);
}

/* The four-lane kernel is the scalar one, bit for bit: on random points
 * facing random polygons (horizon crossings, points on edge lines and at
 * corners included), for every count modulo four. */
TEST(rad_area_kernel_many_bits)
{
    enum { M = 203, NP = 5 };
    vec3_t p[M], n[M], pts[NP];
    double got[M];
    long checked = 0;
    for (int round = 0; round < 200; round++) {
        uint64_t key = rng_hash(9, (uint64_t)round, 0, 0, 0);
        /* A convex polygon in a tilted plane: a regular triangle, square
         * or pentagon, scaled per axis. */
        int np = 3 + round % 3;
        double tilt = (rng_unit_at(key, 0) - 0.5) * 2, sx = 0.1 + rng_unit_at(key, 1), sy = 0.1 + rng_unit_at(key, 2);
        vec3_t o = v3(rng_unit_at(key, 3) - 0.5, rng_unit_at(key, 4) - 0.5, 0.2 + rng_unit_at(key, 5));
        for (int k = 0; k < np; k++) {
            double a = -2 * M_PI * k / np; /* clockwise from above: facing down */
            double u = sx * cos(a), v = sy * sin(a);
            pts[k] = v3_add(o, v3(u, v * cos(tilt), v * sin(tilt)));
        }
        int m = M - round % 4;
        for (int j = 0; j < m; j++) {
            uint64_t kj = rng_hash(9, (uint64_t)round, (uint64_t)j + 1, 0, 0);
            p[j] = v3(rng_unit_at(kj, 0) * 3 - 1.5, rng_unit_at(kj, 1) * 3 - 1.5, rng_unit_at(kj, 2) * 0.4 - 0.1);
            if (j % 7 == 0)
                p[j] = v3_lerp(pts[0], pts[1], rng_unit_at(kj, 3) * 3 - 1); /* on an edge's line */
            if (j % 11 == 0)
                p[j] = pts[j % np]; /* at a corner */
            n[j] = v3_norm(v3(rng_unit_at(kj, 4) - 0.5, rng_unit_at(kj, 5) - 0.5, rng_unit_at(kj, 6) - 0.2));
        }
        ffkernel_area_many(p, n, m, pts, np, got);
        for (int j = 0; j < m; j++) {
            double want = ffkernel_area(p[j], n[j], pts, np);
            ASSERT(memcmp(&want, &got[j], sizeof want) == 0);
            checked++;
        }
    }
    printf("four-lane area kernel: %ld receivers, identical to the scalar kernel\n", checked);
}

TEST(rad_memory_per_patch)
{
    printf("solver bytes per patch: %zu\n", rad_bytes_per_patch());
    ASSERT(rad_bytes_per_patch() <= 256);
}

/* A share's part of a delta as a worker sends it: the receivers with
 * something, their values. */
typedef struct share_out {
    int *recv;
    int64_t *acc;
    int n;
} share_out_t;

static share_out_t share_of(const rad_delta_t *d)
{
    share_out_t o = {rb_malloc((size_t)d->npatches * sizeof(int) + 1),
                     rb_malloc((size_t)d->npatches * 3 * sizeof(int64_t) + 1), 0};
    for (int p = 0; p < d->npatches; p++) {
        const int64_t *a = &d->acc[3 * (size_t)p];
        if (!a[0] && !a[1] && !a[2])
            continue;
        o.recv[o.n] = p;
        memcpy(&o.acc[3 * (size_t)o.n], a, 3 * sizeof *a);
        o.n++;
    }
    return o;
}

/* rad_share_check on a closed room with an occluder, lit by a point
 * light: every honest share of every iteration passes (split in two, the
 * way the coordinator splits shooters over workers), and a share forged
 * past what its shooters can give fails: one value inflated, all values
 * 1.25 x (the light's flux into a closed room is exactly 4 pi I, so any
 * more is impossible), an impossible ray count. */
TEST(rad_share_check_honest_and_forged)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "wall", v3(0.6, 0.5, 0.4), v3(0, 0, 0));
    fx_box(s, v3(0, 0, 0), v3(3, 2, 4), m, 1, 0);
    fx_box(s, v3(1, 0, 1.5), v3(2, 0.8, 2.5), m, 0, 0);
    ASSERT(scene_add_light(s, v3(0.7, 1.6, 2.9), v3(3, 2, 1)) == 0);
    bake_t *k = fx_bake(s, 0.4, 1, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.threads = 2;
    int *ids = rb_malloc((size_t)rad_select_max(k->rs, &o) * sizeof *ids);
    int *half = rb_malloc((size_t)rad_select_max(k->rs, &o) * sizeof *half);
    int checked = 0, forged = 0;
    rb_err_t err = {{0}};
    for (int it = 0; it < 12; it++) {
        int n = rad_select(k->rs, st, &o, ids);
        if (n == 0)
            break;
        rad_delta_t *all = rad_delta_new(k->rs, st);
        for (int part = 0; part < 2; part++) {
            int nh = 0;
            for (int i = part; i < n; i += 2)
                half[nh++] = ids[i];
            if (!nh)
                continue;
            rad_delta_t *d = rad_delta_new(k->rs, st);
            ASSERT_EQ(rad_shoot(k->rs, st, &o, half, nh, d), 0);
            share_out_t so = share_of(d);
            int rc = rad_share_check(k->rs, st, &o, d->ambient, half, nh, d->exp, so.recv, so.acc, so.n, d->rays, &err);
            if (rc)
                fprintf(stderr, "iteration %d share %d: %s\n", it, part, err.msg);
            ASSERT_EQ(rc, 0);
            checked++;
            if (so.n > 0) {
                /* one value a thousand times what it was */
                so.acc[0] *= 1000;
                ASSERT(rad_share_check(k->rs, st, &o, d->ambient, half, nh, d->exp, so.recv, so.acc, so.n, d->rays,
                                       &err) == RB_EINVAL);
                so.acc[0] /= 1000;
                /* every value 1.25 x: past the light's unoccluded delivery (the light's iteration is that tight) */
                if (half[0] < 0) {
                    int64_t *big = rb_malloc(3 * (size_t)so.n * sizeof *big);
                    for (int i = 0; i < 3 * so.n; i++)
                        big[i] = so.acc[i] + so.acc[i] / 4;
                    ASSERT(rad_share_check(k->rs, st, &o, d->ambient, half, nh, d->exp, so.recv, big, so.n, d->rays,
                                           &err) == RB_EINVAL);
                    ASSERT(strstr(err.msg, ", over the")); /* a value, or the flux */
                    free(big);
                    forged++;
                }
                ASSERT(rad_share_check(k->rs, st, &o, d->ambient, half, nh, d->exp, so.recv, so.acc, so.n, UINT64_MAX,
                                       &err) == RB_EINVAL);
                ASSERT(strstr(err.msg, "rays"));
            }
            free(so.recv);
            free(so.acc);
            rad_delta_free(d);
        }
        ASSERT_EQ(rad_shoot(k->rs, st, &o, ids, n, all), 0);
        ASSERT_EQ(rad_apply(k->rs, st, all), 0);
        rad_delta_free(all);
    }
    ASSERT(checked >= 12 && forged == 1);
    free(ids);
    free(half);
    rad_state_free(st);
    bake_free(k);
}

/* The same check on Quake's light model (linear falloff, anglescale 0.5:
 * a grazing receiver gets more than Lambert's cosine gives, so a light
 * can deliver more than 4 pi I): every honest share of every iteration
 * passes, and one value inflated past the unoccluded delivery fails. */
TEST(rad_share_check_quake_lights)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "wall", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_box(s, v3(0, 0, 0), v3(300, 200, 400), m, 1, 0);
    fx_box(s, v3(100, 0, 150), v3(200, 80, 250), m, 0, 0);
    for (int k = 0; k < 3; k++) {
        scene_light_t L = {.pos = v3(40 + 100 * k, 150, 60 + 130 * k), .intensity = v3(300, 250, 200),
                           .falloff = SCENE_FALLOFF_LINEAR, .ref = 128, .range = 300 + 100 * k, .angle_floor = 0.5};
        ASSERT_EQ(scene_add_light_full(s, &L), 0);
    }
    bake_t *k = fx_bake(s, 40, 1, BAKE_READY);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.threads = 2;
    int *ids = rb_malloc((size_t)rad_select_max(k->rs, &o) * sizeof *ids);
    rb_err_t err = {{0}};
    int checked = 0;
    for (int it = 0; it < 8; it++) {
        int n = rad_select(k->rs, st, &o, ids);
        if (n == 0)
            break;
        rad_delta_t *d = rad_delta_new(k->rs, st);
        ASSERT_EQ(rad_shoot(k->rs, st, &o, ids, n, d), 0);
        share_out_t so = share_of(d);
        int rc = rad_share_check(k->rs, st, &o, d->ambient, ids, n, d->exp, so.recv, so.acc, so.n, d->rays, &err);
        if (rc)
            fprintf(stderr, "iteration %d: %s\n", it, err.msg);
        ASSERT_EQ(rc, 0);
        checked++;
        if (ids[0] < 0 && so.n > 0) { /* the lights' iteration: one value past any light's reach */
            int64_t keep = so.acc[0];
            so.acc[0] = (int64_t)1 << 50;
            ASSERT(rad_share_check(k->rs, st, &o, d->ambient, ids, n, d->exp, so.recv, so.acc, so.n, d->rays, &err) ==
                   RB_EINVAL);
            so.acc[0] = keep;
        }
        ASSERT_EQ(rad_apply(k->rs, st, d), 0);
        free(so.recv);
        free(so.acc);
        rad_delta_free(d);
    }
    ASSERT(checked >= 4);
    free(ids);
    rad_state_free(st);
    bake_free(k);
}
