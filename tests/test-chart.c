/*
 * test-chart.c - the error metrics of radbake-chart (tools/chart.h)
 * against hand-made cases: resampling a 2 x 2 reference onto a 1 x 1
 * patching (area-weighted means), onto a finer patching (nearest), the
 * metrics' definitions on values worked out by hand, the Pareto front
 * against a brute-force definition, the reference cache refusing another
 * patching.
 */
#include "chart.h"
#include "test.h"

#include <stdio.h>
#include <string.h>

/* A patch set of n axis-aligned squares in the plane z = 0 (normal +z),
 * all of polygon poly[i], square i = [x0, x0 + s] x [y0, y0 + s]. */
static patch_set_t *squares(int n, const double (*sq)[3], const int *poly)
{
    patch_set_t *ps = rb_calloc(1, sizeof *ps);
    ps->p = rb_calloc((size_t)n, sizeof *ps->p);
    ps->pts = rb_calloc((size_t)n * 4, sizeof *ps->pts);
    ps->n = ps->cap = n;
    ps->npts = ps->cap_pts = 4 * n;
    for (int i = 0; i < n; i++) {
        double x = sq[i][0], y = sq[i][1], s = sq[i][2];
        vec3_t *p = &ps->pts[4 * i];
        p[0] = v3(x, y, 0), p[1] = v3(x + s, y, 0), p[2] = v3(x + s, y + s, 0), p[3] = v3(x, y + s, 0);
        ps->p[i].c = v3(x + s / 2, y + s / 2, 0);
        ps->p[i].n = v3(0, 0, 1);
        ps->p[i].area = s * s;
        ps->p[i].poly = poly[i];
        ps->p[i].first = 4 * i;
        ps->p[i].npts = 4;
    }
    return ps;
}

static void squares_free(patch_set_t *ps)
{
    free(ps->p);
    free(ps->pts);
    free(ps);
}

TEST(chart_resample_nested)
{
    /* reference: a 2 x 2 grid of 0.5 squares over [0,1]^2 plus a 1 x 2
     * rectangle split in two 1 x 1 squares over [1,3] x [0,1] */
    static const double fine[6][3] = {{0, 0, 0.5}, {0.5, 0, 0.5}, {0, 0.5, 0.5}, {0.5, 0.5, 0.5}, {1, 0, 1}, {2, 0, 1}};
    static const int fpoly[6] = {0, 0, 0, 0, 1, 1};
    vec3_t fl[6] = {v3(1, 1, 1), v3(2, 2, 2), v3(3, 3, 3), v3(4, 4, 4), v3(10, 0, 5), v3(20, 0, 10)};
    /* coarse: [0,1]^2 of polygon 0; [1,3] x [0,1] as one 2 x 2 square's
     * lower half is not a square, so take [1,2] x [0,1] and a 0.5 square
     * inside [2,3] x [0,1] (no reference centre inside: nearest) */
    static const double coarse[3][3] = {{0, 0, 1}, {1, 0, 1}, {2.1, 0.1, 0.5}};
    static const int cpoly[3] = {0, 1, 1};
    patch_set_t *f = squares(6, fine, fpoly), *c = squares(3, coarse, cpoly);
    vec3_t out[3];
    chart_resample(c, f, fl, out);
    ASSERT_NEAR(out[0].x, 2.5, 1e-15); /* (1 + 2 + 3 + 4) / 4 */
    ASSERT_NEAR(out[1].x, 10, 1e-15);
    ASSERT_NEAR(out[1].z, 5, 1e-15);
    ASSERT_NEAR(out[2].x, 20, 1e-15); /* the nearest of its polygon */
    /* a reference centre of another polygon never counts */
    static const int cpoly2[3] = {1, 0, 0};
    patch_set_t *c2 = squares(3, coarse, cpoly2);
    chart_resample(c2, f, fl, out);
    ASSERT(out[0].x == 10 || out[0].x == 20); /* nearest of polygon 1, not the average of polygon 0 */
    ASSERT_NEAR(out[0].x, 10, 1e-15);
    squares_free(c2);
    squares_free(f);
    squares_free(c);
}

TEST(chart_errors_by_hand)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "m", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    /* two input faces: polygons 0 and 1 */
    chart_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), m);
    chart_quad(s, v3(1, 0, 0), v3(3, 0, 0), v3(3, 1, 0), v3(1, 1, 0), m);
    static const double sq[3][3] = {{0, 0, 1}, {1, 0, 1}, {2, 0, 1}};
    static const int poly[3] = {0, 1, 1};
    patch_set_t *ps = squares(3, sq, poly);
    vec3_t ref[3] = {v3(1, 1, 1), v3(2, 2, 2), v3(0, 0, 0)};
    vec3_t L[3] = {v3(1.1, 1.1, 1.1), v3(2, 2, 2), v3(0.01, 0.01, 0.01)};
    chart_err_t e;
    chart_errors(s, ps, L, ref, &e);
    /* relative errors 0.1, 0, and 0.01 / max(0, 0.01 x mean 1) = 1 */
    ASSERT_NEAR(e.rms, sqrt((0.01 + 0 + 1) / 3), 1e-12);
    ASSERT_NEAR(e.max, 1, 1e-12);
    /* faces: 0.1; (2.01 / 2 - 1) / (1 / 1) = 0.005 */
    ASSERT_NEAR(e.face_rms, sqrt((1 * 0.01 + 2 * 0.005 * 0.005) / 3), 1e-12);
    ASSERT_NEAR(e.face_max, 0.1, 1e-12);
    /* a NaN is the worst error, never a quiet one */
    L[1].x = NAN;
    chart_errors(s, ps, L, ref, &e);
    ASSERT(isinf(e.max) && !(e.rms < INFINITY));
    squares_free(ps);
    scene_free(s);
}

TEST(chart_pareto_brute_force)
{
    double t[40], e[40];
    int f[40];
    uint64_t x = 12345;
    for (int i = 0; i < 40; i++) {
        x = x * 6364136223846793005ull + 1442695040888963407ull;
        t[i] = (double)(x >> 40 & 15);
        e[i] = (double)(x >> 20 & 15);
    }
    e[7] = NAN;
    chart_pareto(40, t, e, f);
    for (int i = 0; i < 40; i++) {
        int dominated = !isfinite(e[i]);
        for (int j = 0; j < 40; j++)
            if (isfinite(e[j]) && t[j] <= t[i] && e[j] <= e[i] && (t[j] < t[i] || e[j] < e[i]))
                dominated = 1;
        ASSERT_EQ(f[i], !dominated);
    }
}

TEST(chart_ref_cache)
{
    static const double sq[2][3] = {{0, 0, 1}, {1, 0, 1}}, sq2[2][3] = {{0, 0, 1}, {1, 0, 0.5}};
    static const int poly[2] = {0, 0};
    patch_set_t *a = squares(2, sq, poly), *b = squares(2, sq2, poly);
    vec3_t L[2] = {v3(1, 2, 3), v3(4, 5, 6)}, back[2];
    char path[4096];
    snprintf(path, sizeof path, "%s/ref.bin", test_tmpdir());
    rb_err_t err = {{0}};
    ASSERT(chart_ref_save(path, a, L, &err) == 0);
    ASSERT(chart_ref_load(path, a, back, &err) == 0);
    ASSERT(memcmp(L, back, sizeof L) == 0);
    ASSERT(chart_ref_load(path, b, back, &err) == RB_EPARSE); /* another patching */
    squares_free(a);
    squares_free(b);
}
