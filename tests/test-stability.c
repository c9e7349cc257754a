/*
 * test-stability.c - scenes built to break a method (issue 5), each
 * against an independent truth: closed forms (furnaces, Howell's squares,
 * a point light's solid angles, the flux through a slit), conservation
 * (no lost area, nothing through a sealed wall) and invariants (finite,
 * monotone residual). Each test asserts what the default does and prints
 * what the other methods do there; docs/accuracy.md collects the figures.
 *
 * The scenes are generated here (tests/scenes/stability/README.md says
 * which test builds which); sizes are kept small so that the file runs in
 * a few seconds.
 */
#include "chart.h"
#include "fixtures.h"
#include "formfactor.h"
#include "rad.h"
#include "test.h"

#include <math.h>
#include <string.h>

/* Howell C-14: unit squares, perpendicular, sharing an edge. */
#define F_PERPENDICULAR 0.200044

static bake_t *open_scene(scene_t *s, double size_factor)
{
    rb_err_t err = {{0}};
    bake_t *k = chart_bake_open(s, size_factor, 0, 1, trace_default_backend(), &err);
    if (!k)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(k);
    return k;
}

/* emitted = absorbed + unshot + escaped; unshot_power the sum over the
 * patches (signed: overshooting leaves negative unshot) and the lights. */
static void check_balance(const bake_t *k, const rad_state_t *st)
{
    ASSERT(chart_balance_error(st) < 1e-9);
    for (int c = 0; c < 3; c++) {
        double e = v3_comp(st->emitted, c);
        for (int i = 0; i < k->patches->n; i++)
            ASSERT(isfinite(v3_comp(st->unshot[i], c)) && isfinite(v3_comp(st->radiance[i], c)));
        ASSERT_NEAR(v3_comp(st->unshot_power, c), fx_unshot_sum(k->scene, k->patches, st, c), 1e-9 * (e > 0 ? e : 1));
    }
}

/* Largest |L / want - 1| over the patches not in solid leaves (which no
 * light reaches: the floor under a box standing on it). */
static double furnace_worst(const bake_t *k, const rad_state_t *st, double want, double *above)
{
    double worst = 0, hi = 0;
    for (int i = 0; i < k->patches->n; i++) {
        if (k->bsp->leaves[k->patches->p[i].leaf].solid)
            continue;
        for (int c = 0; c < 3; c++) {
            double r = v3_comp(st->radiance[i], c) / want - 1;
            ASSERT(isfinite(r));
            worst = fmax(worst, fabs(r));
            hi = fmax(hi, r);
        }
    }
    if (above)
        *above = hi;
    return worst;
}

static const char *ff_name(rad_ff_t ff)
{
    return ff == RAD_FF_AREA ? "area" : "point";
}

/* ---- contact and near contact ------------------------------------------------------ */

/* Two unit squares meeting at an edge: an emitter (Ke 1, black) and a
 * receiver (rho 0.5) whose mean radiance is rho F. Returns F. */
static double perpendicular_squares(rad_ff_t ff, double size_factor)
{
    scene_t *s = scene_new();
    int em = scene_add_material(s, "emitter", v3(0, 0, 0), v3(1, 1, 1));
    int re = scene_add_material(s, "receiver", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), re);
    fx_quad(s, v3(0, 0, 0), v3(0, 1, 0), v3(0, 1, 1), v3(0, 0, 1), em);
    bake_t *k = open_scene(s, size_factor);
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.ff = ff;
    ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
    check_balance(k, st);
    double sum = 0, area = 0;
    for (int i = 0; i < k->patches->n; i++)
        if (k->scene->polys[k->patches->p[i].poly].material == re) {
            sum += st->radiance[i].y * k->patches->p[i].area;
            area += k->patches->p[i].area;
        }
    rad_state_free(st);
    bake_free(k);
    return sum / area / 0.5;
}

TEST(stability_contact_edge)
{
    /* The default size is 0.04 of the diagonal (sqrt 3): x15 is one patch
     * per square, x3.6 about 4 x 4, then the default. */
    static const double sizes[] = {15, 3.6, 1};
    for (int z = 0; z < 3; z++) {
        double fa = perpendicular_squares(RAD_FF_AREA, sizes[z]);
        double fp = perpendicular_squares(RAD_FF_POINT, sizes[z]);
        printf("edge contact, patch x%.3g: area F %+.3f%%, point F %+.3f%% (Howell C-14)\n", sizes[z],
               100 * (fa / F_PERPENDICULAR - 1), 100 * (fp / F_PERPENDICULAR - 1));
        /* One patch each: F at the receiver's centre, not its mean over
         * the receiver (-5%); from 4 x 4 on, within 1%. */
        ASSERT(fabs(fa / F_PERPENDICULAR - 1) < (z == 0 ? 0.06 : 0.01));
        /* the failure mode shown: point over-counts at contact at every size */
        ASSERT(fp > F_PERPENDICULAR * 1.01);
    }
}

/* A closed furnace (rho 0.5, Ke 1: 2 everywhere) with a box standing on
 * the floor and another 1e-3 from a wall (a thin slot): a patch whose form
 * factors summed above 1 would read above 2. */
static scene_t *contact_furnace(double rho, double gap)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "furnace", v3(rho, rho, rho), v3(1, 1, 1));
    fx_box(s, v3(0, 0, 0), v3(4, 3, 5), m, 1, 0);
    /* on the floor (y = 0): no bottom face */
    fx_box(s, v3(0.8, 0, 0.8), v3(1.8, 1, 2.0), m, 0, 1 << 2);
    /* beside the x = 4 wall, gap away */
    fx_box(s, v3(2.5, 0.5, 2.8), v3(4 - gap, 1.7, 4.2), m, 0, 0);
    return s;
}

TEST(stability_contact_furnace)
{
    for (int ff = 0; ff < 2; ff++) {
        rad_ff_t f = ff ? RAD_FF_POINT : RAD_FF_AREA;
        /* the default at its patch size; point (recorded) at 1.4x */
        bake_t *k = open_scene(contact_furnace(0.5, 1e-3), f == RAD_FF_AREA ? 1.0 : 1.4);
        rad_state_t *st = rad_state_new(k->rs);
        rad_opts_t o = rad_opts_default();
        o.ff = f;
        ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
        check_balance(k, st);
        double above, worst = furnace_worst(k, st, 2.0, &above);
        printf("contact furnace (box on the floor, 1e-3 slot), %s: %d patches, worst %.3f%%, most above 2: %+.3f%%\n",
               ff_name(f), k->patches->n, 100 * worst, 100 * above);
        if (f == RAD_FF_AREA) {
            /* Within 1% of the closed form everywhere, and no patch above
             * it by more: no receiver's form factors sum past 1. (With
             * the reciprocal form factor rad.c used to take for receivers
             * 4x larger than their shooter, the slot's mouth read +13%.) */
            ASSERT(worst < 0.01);
            ASSERT(above < 0.01);
        } else {
            /* point: the 1/d^2 kernel is clamped at 1 per pair but not
             * per receiver: far above the closed form at the contacts */
            ASSERT(above > 0.05);
        }
        rad_state_free(st);
        bake_free(k);
    }
}

/* ---- high albedo ---------------------------------------------------------------------- */

typedef struct trail {
    int n, cap;
    double *res, *rays;
    int monotone;
    double rise;    /* largest residual[i] / residual[i - 1] */
} trail_t;

static int on_trail(void *ud, int iteration, double residual, uint64_t rays, double elapsed)
{
    trail_t *t = ud;
    rb_grow(&t->res, &t->cap, t->n + 1, sizeof *t->res);
    t->rays = rb_realloc(t->rays, (size_t)t->cap * sizeof *t->rays);
    if (t->n > 0 && residual > t->res[t->n - 1] * (1 + 1e-12))
        t->monotone = 0;
    if (t->n > 0 && t->res[t->n - 1] > 0)
        t->rise = fmax(t->rise, residual / t->res[t->n - 1]);
    t->res[t->n] = residual;
    t->rays[t->n] = (double)rays;
    t->n++;
    return 0;
}

/* The bake's ETA rule (client/bake.c): log residual extrapolated linearly
 * from the first iteration, here with rays as the clock. Predicted at the
 * first iteration past the halfway point (in log residual); returns
 * predicted / actual rays left. */
static double eta_ratio(const trail_t *t, double threshold)
{
    double half = sqrt(t->res[0] * threshold);
    int h = 0;
    while (h < t->n - 1 && t->res[h] >= half)
        h++;
    double rate = log(t->res[0] / t->res[h]) / (t->rays[h] - t->rays[0]);
    double predicted = log(t->res[h] / threshold) / rate;
    return predicted / (t->rays[t->n - 1] - t->rays[h]);
}

TEST(stability_high_albedo)
{
    static const double rhos[] = {0.5, 0.95, 0.99};
    double rays_def[3] = {0}, rays_os[3] = {0};
    for (int r = 0; r < 3; r++)
        for (int os = 0; os < 2; os++) {
            double rho = rhos[r], want = 1 / (1 - rho);
            bake_t *k = open_scene(chart_scene_furnace(rho, 1), 4.0);
            rad_state_t *st = rad_state_new(k->rs);
            rad_opts_t o = rad_opts_default();
            o.overshoot = os;
            trail_t t = {0, 0, NULL, NULL, 1, 0};
            ASSERT_EQ(rad_solve(k->rs, st, &o, on_trail, &t), RAD_CONVERGED);
            check_balance(k, st);
            double worst = furnace_worst(k, st, want, NULL);
            double eta = eta_ratio(&t, o.threshold);
            printf("furnace rho %.2f%s: %d patches, %d iterations, %.3g rays, worst %.3f%% of 1/(1-rho), residual %s, "
                   "(largest rise x%.4f), ETA at halfway %.2f x the truth, escaped %.2e\n",
                   rho, os ? " overshoot" : "", k->patches->n, st->iteration, (double)st->rays, 100 * worst,
                   t.monotone ? "monotone" : "NOT monotone", t.rise, eta,
                   (st->escaped.x + st->escaped.y + st->escaped.z) / (st->emitted.x + st->emitted.y + st->emitted.z));
            /* Reaches e / (1 - rho) to the residual left (1e-3) plus the
             * estimates' bias amplified by the 1 / (1 - rho) bounces
             * (these patches are 4x the default size): measured 0.7%,
             * 2.0% and 5.6%; pinned at 1%, 3% and 8%. */
            ASSERT(worst < (r == 0 ? 0.01 : r == 1 ? 0.03 : 0.08));
            if (!os) {
                /* A shooter may deliver up to 1.1x what it shot (the
                 * area method's tolerated over-count), so at rho above
                 * 1/1.1 unshot can grow by 1.1 rho - 1 of the shot: the
                 * residual is monotone below that albedo and rises by
                 * no more than that above it. */
                if (rho * 1.1 <= 1)
                    ASSERT(t.monotone);
                ASSERT(t.rise <= fmax(1, 1.1 * rho) + 1e-9);
                ASSERT(eta > 0.5 && eta < 2);
                rays_def[r] = (double)st->rays;
            } else {
                ASSERT(st->overshot || rho == 0.5);
                rays_os[r] = (double)st->rays;
            }
            free(t.res);
            free(t.rays);
            rad_state_free(st);
            bake_free(k);
        }
    printf("rays to 1e-3: rho 0.99 / rho 0.5 = %.0f; overshooting saves %.2fx at 0.95, %.2fx at 0.99\n",
           rays_def[2] / rays_def[0], rays_def[1] / rays_os[1], rays_def[2] / rays_os[2]);
    /* a geometric series of ratio rho: ln(1e-3)/ln(0.99) / (ln(1e-3)/ln(0.5)) = 69 */
    ASSERT(rays_def[2] / rays_def[0] > 20);
    ASSERT(rays_os[1] < rays_def[1] && rays_os[2] < rays_def[2]);
}

/* Overshooting off changes nothing: the unshot never goes negative, the
 * delta carries no ambient, and a solve split into deltas of two shooter
 * halves gives the same bits as rad_iterate (as without the option). */
TEST(stability_overshoot_off_invariants)
{
    bake_t *k = open_scene(chart_scene_furnace(0.9, 1), 4.0);
    rad_opts_t o = rad_opts_default();
    rad_state_t *a = rad_state_new(k->rs), *b = rad_state_new(k->rs);
    int *ids = rb_malloc((size_t)rad_select_max(k->rs, &o) * sizeof *ids);
    for (int it = 0; it < 40; it++) {
        ASSERT(rad_iterate(k->rs, a, &o) > 0);
        int n = rad_select(k->rs, b, &o, ids);
        rad_delta_t *d1 = rad_delta_new(k->rs, b), *d2 = rad_delta_new(k->rs, b);
        ASSERT(rad_shoot(k->rs, b, &o, ids, n / 2, d1) == 0);
        ASSERT(rad_shoot(k->rs, b, &o, ids + n / 2, n - n / 2, d2) == 0);
        ASSERT(rad_delta_merge(d1, d2) == 0);
        ASSERT(d1->ambient.x == 0 && d1->ambient.y == 0 && d1->ambient.z == 0);
        ASSERT(rad_apply(k->rs, b, d1) == 0);
        rad_delta_free(d1);
        rad_delta_free(d2);
        ASSERT(!a->overshot && !b->overshot);
        ASSERT(memcmp(a->radiance, b->radiance, (size_t)k->patches->n * sizeof *a->radiance) == 0);
        ASSERT(memcmp(a->unshot, b->unshot, (size_t)k->patches->n * sizeof *a->unshot) == 0);
        for (int i = 0; i < k->patches->n; i++)
            ASSERT(a->unshot[i].x >= 0 && a->unshot[i].y >= 0 && a->unshot[i].z >= 0);
    }
    /* With overshooting, deltas of one iteration must agree on the ambient. */
    o.overshoot = 1;
    int n = rad_select(k->rs, b, &o, ids);
    rad_delta_t *d1 = rad_delta_new(k->rs, b), *d2 = rad_delta_new(k->rs, b);
    ASSERT(rad_shoot(k->rs, b, &o, ids, n / 2, d1) == 0);
    ASSERT(rad_shoot(k->rs, b, &o, ids + n / 2, n - n / 2, d2) == 0);
    ASSERT(rad_delta_merge(d1, d2) == 0);
    d2->ambient.x *= 2;
    ASSERT(rad_delta_merge(d1, d2) == RB_EINVAL);
    ASSERT(rad_apply(k->rs, b, d1) == 0);
    check_balance(k, b);
    rad_delta_free(d1);
    rad_delta_free(d2);
    free(ids);
    rad_state_free(a);
    rad_state_free(b);
    bake_free(k);
}

/* ---- degenerate geometry ----------------------------------------------------------- */

/* A closed 2 x 2 x 2 furnace room (rho 0.5, Ke 1: 2 everywhere), scaled by
 * sc, built badly on purpose: the floor in two halves (T-junctions on the
 * walls' edges), the x = 0 wall as a 1e-4 sliver plus the rest, the
 * ceiling as two triangles and a quad one of whose vertices is 1e-9 off
 * its plane (non-planar), and, if overlap, a tile lying on the floor. */
static scene_t *bad_furnace(double sc, int overlap)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "furnace", v3(0.5, 0.5, 0.5), v3(1, 1, 1));
#define P(x, y, z) v3((x) * sc, (y) * sc, (z) * sc)
    /* floor y = 0 facing +y: two halves split at z = 1 */
    fx_quad(s, P(0, 0, 0), P(0, 0, 1), P(2, 0, 1), P(2, 0, 0), m);
    fx_quad(s, P(0, 0, 1), P(0, 0, 2), P(2, 0, 2), P(2, 0, 1), m);
    /* ceiling y = 2 facing -y: a triangle pair over half, a warped quad */
    vec3_t t1[3] = {P(0, 2, 0), P(1, 2, 0), P(1, 2, 2)}, t2[3] = {P(0, 2, 0), P(1, 2, 2), P(0, 2, 2)};
    scene_add_face(s, t1, 3, m, 0);
    scene_add_face(s, t2, 3, m, 0);
    fx_quad(s, P(1, 2, 0), P(2, 2, 0), P(2, 2 + 1e-9, 2), P(1, 2, 2), m);
    /* x = 0 facing +x: a sliver 1e-4 high and the rest */
    fx_quad(s, P(0, 0, 0), P(0, 1e-4, 0), P(0, 1e-4, 2), P(0, 0, 2), m);
    fx_quad(s, P(0, 1e-4, 0), P(0, 2, 0), P(0, 2, 2), P(0, 1e-4, 2), m);
    /* x = 2 facing -x, z = 0 facing +z, z = 2 facing -z */
    fx_quad(s, P(2, 0, 0), P(2, 0, 2), P(2, 2, 2), P(2, 2, 0), m);
    fx_quad(s, P(0, 0, 0), P(2, 0, 0), P(2, 2, 0), P(0, 2, 0), m);
    fx_quad(s, P(0, 0, 2), P(0, 2, 2), P(2, 2, 2), P(2, 0, 2), m);
    if (overlap) /* coplanar with the floor, over both halves */
        fx_quad(s, P(0.5, 0, 0.5), P(0.5, 0, 1.5), P(1.5, 0, 1.5), P(1.5, 0, 0.5), m);
#undef P
    return s;
}

TEST(stability_degenerate_furnace)
{
    static const double scales[] = {1e-3, 1, 1e5};
    for (int ov = 0; ov < 2; ov++)
        for (int z = 0; z < 3; z++)
            for (int ff = 0; ff < 2; ff++) {
                rad_ff_t f = ff ? RAD_FF_POINT : RAD_FF_AREA;
                /* the default at 1e-3 and 1e5 (asserted), the rest at
                 * scale 1 and 1.4x the patch size (recorded) */
                int dflt = !ov && !ff;
                if (dflt == (scales[z] == 1))
                    continue;
                scene_t *s = bad_furnace(scales[z], ov);
                bake_t *k = open_scene(s, dflt ? 1.0 : 1.4);
                /* no lost area: the patches tile every polygon */
                double pa = patch_total_area(k->patches), sa = scene_area(k->scene);
                ASSERT(fabs(pa / sa - 1) < 1e-9);
                rad_state_t *st = rad_state_new(k->rs);
                rad_opts_t o = rad_opts_default();
                o.ff = f;
                ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
                check_balance(k, st);
                double above, worst = furnace_worst(k, st, 2.0, &above);
                double esc = st->escaped.y / st->emitted.y;
                printf("degenerate furnace x%g%s, %s: %d patches, worst %.3f%% (most above %+.3f%%), escaped %.2e\n",
                       scales[z], ov ? " + overlapping tile" : "", ff_name(f), k->patches->n, 100 * worst, 100 * above,
                       esc);
                if (dflt) {
                    /* no seam, no leak: closed to rounding at every scale */
                    /* The same at every scale (1.07% measured: the
                     * sliver's neighbours, as in the contact furnace) */
                    ASSERT(worst < 0.015);
                    ASSERT(fabs(esc) < 0.01);
                }
                rad_state_free(st);
                bake_free(k);
            }
}

/* A lit room beside a dark one, the shared wall x = 2 seen from the lit
 * side as two quads split at y = 1 (their ends T-junctions on the end
 * walls' edges), the lit floor split at z = 1 likewise: the dark room
 * stays below 1e-6 of the lit one, at every scale and for every method. */
TEST(stability_tjunction_leak)
{
    static const double scales[] = {1e-3, 1, 1e5};
    for (int z = 0; z < 3; z++)
        for (int ff = 0; ff < 2; ff++)
            for (int run = 0; run < 3; run++) {
                /* the default (PVS, default tracer); no PVS; no PVS on the BSP tracer */
                int nopvs = run > 0;
                trace_backend_t be = run == 2 ? TRACE_BSP : trace_default_backend();
                if (run == 2 && be == trace_default_backend())
                    continue;
                double sc = scales[z];
                scene_t *s = scene_new();
                int lit = scene_add_material(s, "lit", v3(0.7, 0.7, 0.7), v3(0, 0, 0));
                int dark = scene_add_material(s, "dark", v3(0.7, 0.7, 0.7), v3(0, 0, 0));
#define P(x, y, zz) v3((x) * sc, (y) * sc, (zz) * sc)
                /* lit room [0,2]^3, inward; its x = 2 wall and floor split */
                fx_box(s, P(0, 0, 0), P(2, 2, 2), lit, 1, (1 << 1) | (1 << 2));
                fx_quad(s, P(2, 0, 0), P(2, 0, 2), P(2, 1, 2), P(2, 1, 0), lit);
                fx_quad(s, P(2, 1, 0), P(2, 1, 2), P(2, 2, 2), P(2, 2, 0), lit);
                fx_quad(s, P(0, 0, 0), P(0, 0, 1), P(2, 0, 1), P(2, 0, 0), lit);
                fx_quad(s, P(0, 0, 1), P(0, 0, 2), P(2, 0, 2), P(2, 0, 1), lit);
                /* dark room [2,4] x [0,2]^2, inward, one quad a side */
                fx_box(s, P(2, 0, 0), P(4, 2, 2), dark, 1, 0);
                ASSERT(scene_add_light(s, P(1.9, 1.0, 1.0), v3(5 * sc * sc, 5 * sc * sc, 5 * sc * sc)) == 0);
#undef P
                rb_err_t err = {{0}};
                bake_t *k = chart_bake_open(s, 2.5, 0, !nopvs, be, &err);
                ASSERT(k);
                rad_state_t *st = rad_state_new(k->rs);
                rad_opts_t o = rad_opts_default();
                o.ff = ff ? RAD_FF_POINT : RAD_FF_AREA;
                o.no_pvs = nopvs;
                ASSERT_EQ(rad_solve(k->rs, st, &o, NULL, NULL), RAD_CONVERGED);
                double L[2] = {0, 0}, A[2] = {0, 0};
                for (int i = 0; i < k->patches->n; i++) {
                    int d = k->scene->polys[k->patches->p[i].poly].material == dark;
                    ASSERT(v3_finite(st->radiance[i]));
                    L[d] += chart_grey(st->radiance[i]) * k->patches->p[i].area;
                    A[d] += k->patches->p[i].area;
                }
                double ratio = (L[1] / A[1]) / (L[0] / A[0]);
                printf("T-junction wall x%g, %s%s, %s tracer: dark / lit %.3g\n", sc, ff_name(o.ff),
                       nopvs ? ", no PVS" : "", trace_backend_name(be), ratio);
                ASSERT(L[0] > 0);
                /* KNOWN BUG, pinned: without the PVS (which alone seals
                 * it), Embree's trace_occluded_many lets rays through the
                 * wall at 1e-3 scale (and disagrees with its own
                 * trace_occluded there); the BSP tracer does not. */
                if (!(nopvs && be == TRACE_EMBREE && sc < 1))
                    ASSERT(ratio < 1e-6);
                rad_state_free(st);
                bake_free(k);
            }
}

/* ---- a slit narrower than the samples ------------------------------------------------ */

/* Rooms A = [0,2]^3 (lit) and B = [2,6] x [0,2]^2 (dark) share the wall
 * x = 2, open in a slit y in [1 - w/2, 1 + w/2], z in [0.8, 1.2]: w =
 * 0.004, a twentieth of the spacing of the receivers' samples. The light
 * at (1, 1, 1) sends I Omega(slit) through it, all of it onto B's far
 * wall (the beam's image there is y in 1 +- 2.5 w, z in [0, 2]). */
TEST(stability_narrow_slit)
{
    double w = 0.004, y0 = 1 - w / 2, y1 = 1 + w / 2, z0 = 0.8, z1 = 1.2, I = 10;
    vec3_t Lp = v3(1, 1, 1);
    double want = I * fx_rect_solid_angle(1.0, y0 - 1, y1 - 1, z0 - 1, z1 - 1);
    static const int ray_counts[] = {4, 64, 1024};
    for (int ri = 0; ri < 3; ri++)
        for (int nopvs = 0; nopvs < 2; nopvs++) {
            int rays = ray_counts[ri];
            scene_t *s = scene_new();
            int a = scene_add_material(s, "lit", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
            int b = scene_add_material(s, "dark", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
            fx_box(s, v3(0, 0, 0), v3(2, 2, 2), a, 1, 1 << 1); /* all but x = 2 */
            fx_box(s, v3(2, 0, 0), v3(6, 2, 2), b, 1, 1 << 0); /* all but x = 2 */
            /* the wall x = 2 around the slit, from each side (A's faces -x, B's +x) */
            double ys[4] = {0, y0, y1, 2}, zs[4] = {0, z0, z1, 2};
            for (int i = 0; i < 3; i++)
                for (int j = 0; j < 3; j++) {
                    if (i == 1 && j == 1)
                        continue; /* the slit */
                    fx_quad(s, v3(2, ys[i], zs[j]), v3(2, ys[i], zs[j + 1]), v3(2, ys[i + 1], zs[j + 1]),
                               v3(2, ys[i + 1], zs[j]), a);
                    fx_quad(s, v3(2, ys[i], zs[j]), v3(2, ys[i + 1], zs[j]), v3(2, ys[i + 1], zs[j + 1]),
                               v3(2, ys[i], zs[j + 1]), b);
                }
            ASSERT(scene_add_light(s, Lp, v3(I, I, I)) == 0);
            rb_err_t err = {{0}};
            bake_t *k = chart_bake_open(s, 1.0, 0, !nopvs, trace_default_backend(), &err);
            ASSERT(k);
            rad_state_t *st = rad_state_new(k->rs);
            rad_opts_t o = rad_opts_default();
            o.vis_rays = rays;
            o.no_pvs = nopvs;
            ASSERT_EQ(rad_iterate(k->rs, st, &o), 1); /* the light alone */
            /* What B caught: pi A q, q = L / rho after the light's shot;
             * the sampling's standard deviation from the exact covered
             * fraction p of each far-wall patch (binomial over its K
             * samples, an upper bound for stratified ones). */
            double got = 0, var = 0;
            for (int i = 0; i < k->patches->n; i++) {
                const patch_t *p = &k->patches->p[i];
                if (k->scene->polys[p->poly].material != b)
                    continue;
                got += M_PI * p->area * st->radiance[i].y / 0.5;
                if (p->n.x < -0.5) { /* the far wall x = 6 */
                    double py0 = INFINITY, py1 = -INFINITY, pz0 = INFINITY, pz1 = -INFINITY;
                    for (int j = 0; j < p->npts; j++) {
                        vec3_t q = k->patches->pts[p->first + j];
                        py0 = fmin(py0, q.y), py1 = fmax(py1, q.y), pz0 = fmin(pz0, q.z), pz1 = fmax(pz1, q.z);
                    }
                    /* image: y in 1 + 5 (y0 - 1) .. 1 + 5 (y1 - 1), z in 1 + 5 (z0 - 1) .. */
                    double iy0 = 1 + 5 * (y0 - 1), iy1 = 1 + 5 * (y1 - 1), iz0 = 1 + 5 * (z0 - 1), iz1 = 1 + 5 * (z1 - 1);
                    double cov = fmax(0, fmin(py1, iy1) - fmax(py0, iy0)) * fmax(0, fmin(pz1, iz1) - fmax(pz0, iz0)) /
                                 ((py1 - py0) * (pz1 - pz0));
                    double full = I * fx_rect_solid_angle(5.0, py0 - 1, py1 - 1, pz0 - 1, pz1 - 1);
                    var += full * full * cov * (1 - cov) / rays;
                }
            }
            double sd = sqrt(var);
            printf("slit %g wide, %d rays%s: dark room caught %.5g, exact I Omega %.5g (%+.2f%%, %.1f sd)\n", w, rays,
                   nopvs ? ", no PVS" : "", got, want, 100 * (got / want - 1), sd > 0 ? (got - want) / sd : 0);
            /* the PVS lets it through, the estimate is unbiased: within
             * 4 sd (65% of the flux at 4 rays, 4% at 1024) */
            ASSERT(got > 0);
            ASSERT(fabs(got - want) <= 4 * sd + 1e-9 * want);
            rad_state_free(st);
            bake_free(k);
        }
}

/* ---- point lights close to large patches, and grazing ---------------------------------- */

/* A floor of 2 x 2 patches under a light at height h (0.01 .. 3): each
 * patch's mean irradiance is I Omega / A exactly, Omega by the corner
 * formula; the light at h = 0.01 lights the far patches at grazing
 * angles. Point lights have one method; rays do not matter unoccluded. */
TEST(stability_point_light_close_and_grazing)
{
    static const double hs[] = {0.01, 0.3, 3};
    for (int z = 0; z < 3; z++) {
        double h = hs[z], rho = 0.6, I = 2, lx = 0.37, ly = -0.21;
        scene_t *s = scene_new();
        int m = scene_add_material(s, "floor", v3(rho, rho, rho), v3(0, 0, 0));
        fx_quad(s, v3(-4, -4, 0), v3(4, -4, 0), v3(4, 4, 0), v3(-4, 4, 0), m);
        ASSERT(scene_add_light(s, v3(lx, ly, h), v3(I, I, I)) == 0);
        rb_err_t err = {{0}};
        /* patch size 2: the default is 0.04 of the diagonal */
        double diag = v3_len(v3(8, 8, h));
        bake_t *k = chart_bake_open(s, 2.0 / (0.04 * diag), 0, 0, trace_default_backend(), &err);
        ASSERT(k);
        rad_state_t *st = rad_state_new(k->rs);
        rad_opts_t o = rad_opts_default();
        ASSERT_EQ(rad_iterate(k->rs, st, &o), 1);
        double worst = 0;
        for (int i = 0; i < k->patches->n; i++) {
            const patch_t *p = &k->patches->p[i];
            double x0 = INFINITY, x1 = -INFINITY, y0 = INFINITY, y1 = -INFINITY;
            for (int j = 0; j < p->npts; j++) {
                vec3_t q = k->patches->pts[p->first + j];
                x0 = fmin(x0, q.x), x1 = fmax(x1, q.x), y0 = fmin(y0, q.y), y1 = fmax(y1, q.y);
            }
            double om = fx_rect_solid_angle(h, x0 - lx, x1 - lx, y0 - ly, y1 - ly);
            double want = rho * I * om / (M_PI * p->area);
            worst = fmax(worst, fabs(st->radiance[i].x / want - 1));
        }
        printf("point light at height %g over %d patches of 2: worst %.2e of I Omega / (pi A)\n", h, k->patches->n, worst);
        /* Exact but for the fixed point: its resolution is 2^-47 of the
         * iteration's bound (rad.c RAD__FIXED_BITS), here the light's
         * I / (pi h^2) at h = 0.01, against which the grazing far patches
         * receive ~1e-8: 5.6e-7 measured (9e-12 with 62 bits). */
        ASSERT(worst < 1e-6);
        rad_state_free(st);
        bake_free(k);
    }
}
