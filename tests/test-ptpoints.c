/*
 * test-ptpoints.c - the path tracer's points mode (pt_points,
 * tools/pathtrace.h) against closed forms: a point light over a lone plane
 * (rho I cos / (pi d^2), exactly: nothing to bounce to, no randomness
 * left), a black square emitter over a lone plane (rho Le F, F the
 * point-to-parallel-rectangle form factor, with a standard error that
 * shrinks as 1 / sqrt(samples)), the closed furnace (e / (1 - rho) at
 * every point); the same bits whatever the thread count; bad input; and
 * radbake-pathtrace --points.
 *
 * Tolerances are in the tracer's standard errors (3 for one number, 4 for
 * dozens).
 */
#include "bsp.h"
#include "fixtures.h"
#include "obj.h"
#include "pathtrace.h"
#include "test.h"
#include "trace.h"

#include <math.h>
#include <stdint.h>
#include <stdio.h>
#include <string.h>

/* The worst |got - want| / se over the channels (se 0: exact or infinite). */
static double ptp_z(vec3_t got, vec3_t se, vec3_t want)
{
    double worst = 0;
    for (int c = 0; c < 3; c++) {
        double s = v3_comp(se, c), d = fabs(v3_comp(got, c) - v3_comp(want, c));
        worst = fmax(worst, s > 0 ? d / s : (d > 1e-12 * fabs(v3_comp(want, c)) ? INFINITY : 0));
    }
    return worst;
}

/* The form factor from a differential area to a parallel rectangle
 * [0, a] x [0, b] at height h, one corner straight above it. */
static double ptp_ff_corner(double a, double b, double h)
{
    double x = a / h, y = b / h, sx = sqrt(1 + x * x), sy = sqrt(1 + y * y);
    return (x / sx * atan(y / sx) + y / sy * atan(x / sy)) / (2 * M_PI);
}

/* The same for [x0, x1] x [y0, y1], coordinates from the point's foot. */
static double ptp_ff_rect(double h, double x0, double x1, double y0, double y1)
{
    /* Signed sum of corner rectangles (each sign from which side of the
     * foot the corner lies on). */
    double xs[2] = {x0, x1}, ys[2] = {y0, y1}, f = 0;
    for (int i = 0; i < 2; i++)
        for (int j = 0; j < 2; j++) {
            double sg = (i ? 1 : -1) * (j ? 1 : -1);
            double sx = xs[i] < 0 ? -1 : 1, sy = ys[j] < 0 ? -1 : 1;
            f += sg * sx * sy * ptp_ff_corner(fabs(xs[i]), fabs(ys[j]), h);
        }
    return f;
}

TEST(ptpoints_point_light_exact)
{
    double rho = 0.6, h = 1.5;
    vec3_t I = v3(2, 3, 4);
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(rho, rho, rho), v3(0, 0, 0));
    fx_quad(s, v3(-5, -5, 0), v3(5, -5, 0), v3(5, 5, 0), v3(-5, 5, 0), m);
    ASSERT(scene_add_light(s, v3(0.3, -0.2, h), I) == 0);
    fx_traced_t k = fx_traced_open(s);
    pt_point_t pts[4] = {{v3(0.3, -0.2, 0), 0}, {v3(0, 0, 0), 0}, {v3(2, 1, 0), 0}, {v3(-4.5, 4.9, 1e-9), 0}};
    pt_result_t res[4];
    pt_opts_t o = pt_opts_default();
    o.samples = 1000;
    rb_err_t err = {{0}};
    ASSERT(pt_points(k.s, k.t, pts, 4, &o, res, &err) == 0);
    for (int i = 0; i < 4; i++) {
        vec3_t d = v3_sub(v3(0.3, -0.2, h), v3(pts[i].x.x, pts[i].x.y, 0));
        double d2 = v3_dot(d, d), cosx = h / sqrt(d2);
        vec3_t want = v3_scale(I, rho * cosx / (M_PI * d2));
        printf("point light: point %d: %.9g %.9g %.9g, want %.9g %.9g %.9g, se %.2g\n", i, res[i].mean.x,
               res[i].mean.y, res[i].mean.z, want.x, want.y, want.z, res[i].se.x);
        ASSERT(res[i].samples == 1000 && res[i].area == 0);
        for (int c = 0; c < 3; c++) {
            ASSERT(fabs(v3_comp(res[i].mean, c) / v3_comp(want, c) - 1) < 1e-12);
            ASSERT(v3_comp(res[i].se, c) < 1e-12 * v3_comp(want, c));
        }
    }
    fx_traced_close(&k);
}

TEST(ptpoints_square_emitter_closed_form)
{
    /* A black 1 x 1 emitter (Le) at height h facing down over a lone
     * 10 x 10 plane: L(x) = rho Le F(x), exactly, with sampling noise. */
    double rho = 0.5, h = 0.7;
    vec3_t le = v3(1, 2, 3);
    scene_t *s = scene_new();
    int fl = scene_add_material(s, "floor", v3(rho, rho, rho), v3(0, 0, 0));
    int em = scene_add_material(s, "light", v3(0, 0, 0), le);
    fx_quad(s, v3(-5, -5, 0), v3(5, -5, 0), v3(5, 5, 0), v3(-5, 5, 0), fl);
    fx_quad(s, v3(0, 0, h), v3(0, 1, h), v3(1, 1, h), v3(1, 0, h), em); /* facing -z */
    fx_traced_t k = fx_traced_open(s);
    enum { NP = 5 };
    pt_point_t pts[NP] = {{v3(0.5, 0.5, 0), 0}, {v3(0.1, 0.2, 0), 0}, {v3(-1, 0.5, 0), 0}, {v3(2, 3, 0), 0},
                          {v3(0.5, 0.5, h), 1}};
    pt_opts_t o = pt_opts_default();
    rb_err_t err = {{0}};
    pt_result_t lo[NP], hi[NP];
    o.samples = 4096;
    ASSERT(pt_points(k.s, k.t, pts, NP, &o, lo, &err) == 0);
    o.samples = 16 * 4096;
    ASSERT(pt_points(k.s, k.t, pts, NP, &o, hi, &err) == 0);
    for (int i = 0; i < NP - 1; i++) {
        double x = pts[i].x.x, y = pts[i].x.y;
        double f = ptp_ff_rect(h, -x, 1 - x, -y, 1 - y);
        vec3_t want = v3_scale(le, rho * f);
        double zl = ptp_z(lo[i].mean, lo[i].se, want), zh = ptp_z(hi[i].mean, hi[i].se, want);
        double ratio = lo[i].se.y / hi[i].se.y;
        printf("square emitter: point %d: F %.6f, g %.6f +- %.2g (%.2f se) at 4096, %.6f +- %.2g (%.2f se) at "
               "65536, se ratio %.2f (want 4)\n",
               i, f, lo[i].mean.y, lo[i].se.y, zl, hi[i].mean.y, hi[i].se.y, zh, ratio);
        ASSERT(zl <= 4 && zh <= 4);
        ASSERT(ratio > 3.2 && ratio < 4.8);
        ASSERT(hi[i].se.y < 0.01 * want.y);
    }
    /* The black emitter reads exactly its emission. */
    ASSERT(hi[NP - 1].mean.x == le.x && hi[NP - 1].mean.z == le.z && hi[NP - 1].se.y == 0);
    fx_traced_close(&k);
}

TEST(ptpoints_furnace)
{
    vec3_t e = v3(1, 2, 0.5), rho = v3(0.3, 0.6, 0.9);
    vec3_t want = v3(1 / 0.7, 2 / 0.4, 0.5 / 0.1);
    fx_traced_t k = fx_traced_open(fx_furnace_scene(e, rho));
    /* Per polygon: its centroid, and points 90% and 99% of the way to
     * its first vertex (close to the corner, where light sampling alone
     * would have infinite variance). */
    int n = 3 * k.s->npolys;
    pt_point_t *pts = malloc((size_t)n * sizeof *pts);
    for (int i = 0; i < k.s->npolys; i++) {
        const scene_poly_t *p = &k.s->polys[i];
        vec3_t c = v3(0, 0, 0);
        for (int j = 0; j < p->n; j++)
            c = v3_add(c, k.s->verts[p->first + j]);
        c = v3_scale(c, 1.0 / p->n);
        vec3_t v0 = k.s->verts[p->first];
        pts[3 * i] = (pt_point_t){c, i};
        pts[3 * i + 1] = (pt_point_t){v3_add(c, v3_scale(v3_sub(v0, c), 0.9)), i};
        pts[3 * i + 2] = (pt_point_t){v3_add(c, v3_scale(v3_sub(v0, c), 0.99)), i};
    }
    pt_result_t *res = calloc((size_t)n, sizeof *res);
    pt_opts_t o = pt_opts_default();
    o.samples = 8192;
    rb_err_t err = {{0}};
    ASSERT(pt_points(k.s, k.t, pts, n, &o, res, &err) == 0);
    double worst = 0, worst_se = 0;
    for (int i = 0; i < n; i++) {
        worst = fmax(worst, ptp_z(res[i].mean, res[i].se, want));
        for (int c = 0; c < 3; c++)
            worst_se = fmax(worst_se, v3_comp(res[i].se, c) / v3_comp(want, c));
    }
    printf("furnace: %d points x %d samples: worst %.2f se, relative se <= %.3f%%\n", n, o.samples, worst,
           100 * worst_se);
    ASSERT(worst <= 4);
    ASSERT(worst_se < 0.03);
    free(res);
    free(pts);
    fx_traced_close(&k);
}

TEST(ptpoints_threads_bit_identical)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    ASSERT(obj_load(s, test_path(FX_CORNELL), &err) == 0);
    ASSERT(scene_add_light(s, v3(0.2, 1.0, 0.3), v3(0.5, 0.4, 0.3)) == 0);
    fx_traced_t k = fx_traced_open(s);
    enum { NP = 7 };
    pt_point_t pts[NP];
    for (int i = 0; i < NP; i++) { /* polygon i's first vertex pulled towards its second and third */
        const scene_poly_t *p = &s->polys[i];
        vec3_t a = s->verts[p->first], b = s->verts[p->first + 1], c = s->verts[p->first + 2];
        pts[i].x = v3_add(a, v3_add(v3_scale(v3_sub(b, a), 0.3), v3_scale(v3_sub(c, b), 0.2)));
        pts[i].poly = i;
    }
    static const int threads[3] = {1, 2, 5};
    pt_result_t r[3][NP];
    for (int i = 0; i < 3; i++) {
        pt_opts_t o = pt_opts_default();
        o.samples = 3001; /* blocks of 1001: the last one is short */
        o.threads = threads[i];
        ASSERT(pt_points(s, k.t, pts, NP, &o, r[i], &err) == 0);
    }
    for (int i = 1; i < 3; i++)
        for (int g = 0; g < NP; g++) {
            ASSERT(memcmp(&r[i][g].mean, &r[0][g].mean, sizeof r[0][g].mean) == 0);
            ASSERT(memcmp(&r[i][g].se, &r[0][g].se, sizeof r[0][g].se) == 0);
            ASSERT(r[i][g].samples == 3001 && r[i][g].rays == r[0][g].rays);
        }
    /* Another seed, other numbers. */
    pt_opts_t o = pt_opts_default();
    o.samples = 3001;
    o.seed = 2;
    pt_result_t other[NP];
    ASSERT(pt_points(s, k.t, pts, NP, &o, other, &err) == 0);
    ASSERT(memcmp(&other[0].mean, &r[0][0].mean, sizeof other[0].mean) != 0);
    fx_traced_close(&k);
}

TEST(ptpoints_bad_input)
{
    scene_t *s = scene_new();
    int m = scene_add_material(s, "m", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), m);
    fx_traced_t k = fx_traced_open(s);
    rb_err_t err = {{0}};
    pt_opts_t o = pt_opts_default();
    pt_result_t res[2];
    memset(res, 0x5a, sizeof res);
    pt_point_t pts[2] = {{v3(0.5, 0.5, 0), 0}, {v3(0.5, 0.5, 0), 1}};
    ASSERT(pt_points(s, k.t, pts, 2, &o, res, &err) == RB_EINVAL && strstr(err.msg, "point 1"));
    pts[1].poly = -1;
    ASSERT(pt_points(s, k.t, pts, 2, &o, res, &err) == RB_EINVAL);
    pts[1] = (pt_point_t){v3(NAN, 0, 0), 0};
    ASSERT(pt_points(s, k.t, pts, 2, &o, res, &err) == RB_EINVAL && strstr(err.msg, "finite"));
    unsigned char untouched[sizeof res];
    memset(untouched, 0x5a, sizeof untouched);
    ASSERT(memcmp(res, untouched, sizeof res) == 0);
    o.samples = 0;
    ASSERT(pt_points(s, k.t, pts, 1, &o, res, &err) == RB_EINVAL && strstr(err.msg, "samples"));
    /* Nothing lit: exactly black; no points: nothing to do. */
    o = pt_opts_default();
    o.samples = 100;
    ASSERT(pt_points(s, k.t, pts, 1, &o, res, &err) == 0);
    ASSERT(res[0].samples == 100 && res[0].mean.x == 0 && res[0].se.x == 0);
    ASSERT(pt_points(s, k.t, NULL, 0, &o, NULL, &err) == 0);
    fx_traced_close(&k);
}

static void ptp_write(const char *path, const char *text)
{
    FILE *f = fopen(path, "w");
    ASSERT(f);
    fputs(text, f);
    ASSERT(fclose(f) == 0);
}

TEST(ptpoints_cli)
{
    const char *bin = test_bin("radbake-pathtrace");
    const char *scene = test_path(FX_CORNELL);
    const char *pts = fx_tmp_path("pts.txt"), *csv = fx_tmp_path("pts.csv");
    /* Polygons 0 (floor, y = 0), 2 (back wall, z = -1.04), 1 (ceiling). */
    ptp_write(pts, "# points\n0 0 0 0\n\n2 0.5 1 -1.04   # back wall\n1 0 1.99 0\r\n");
    char cmd[4096], *out = NULL;
    snprintf(cmd, sizeof cmd, "%s '%s' --points '%s' --samples 500 --threads 2 --csv '%s'", bin, scene, pts, csv);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0 && strstr(out, "3 points, 500 samples"));
    free(out);
    FILE *f = fopen(csv, "r");
    ASSERT(f);
    char line[1024];
    ASSERT(fgets(line, sizeof line, f));
    ASSERT(!strcmp(line, "point,poly,x,y,z,r,g,b,se_r,se_g,se_b,vertices,rays,time\n"));
    int rows = 0;
    while (fgets(line, sizeof line, f)) {
        int idx, poly;
        double x, y, z, c[6];
        ASSERT(sscanf(line, "%d,%d,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf,%lf", &idx, &poly, &x, &y, &z, &c[0], &c[1], &c[2],
                      &c[3], &c[4], &c[5]) == 11);
        ASSERT(idx == rows);
        ASSERT(poly == (rows == 0 ? 0 : rows == 1 ? 2 : 1));
        ASSERT(c[0] > 0 && c[3] > 0);
        rows++;
    }
    fclose(f);
    ASSERT(rows == 3);

    /* Bad files: exit 1 and FILE:line in the message. */
    static const char *const bad[][2] = {
        {"0 0 0 0\n99 0 0 0\n", "pts.txt:2: polygon 99 out of range"},
        {"0 0 0.5 0\n", "pts.txt:1: point 0 0.5 0 is 0.5 off polygon 0's plane"},
        {"\n0 0 nan 0\n", "pts.txt:2: coordinates not finite"},
        {"0 0 0\n", "pts.txt:1: want \"POLY X Y Z\""},
        {"0 0 0 0 7\n", "pts.txt:1: want"},
        {"# nothing\n", "pts.txt: no points"},
    };
    for (size_t i = 0; i < sizeof bad / sizeof bad[0]; i++) {
        ptp_write(pts, bad[i][0]);
        snprintf(cmd, sizeof cmd, "%s '%s' --points '%s' --samples 10", bin, scene, pts);
        out = NULL;
        rc = test_run(cmd, &out);
        printf("bad points file %zu: exit %d: %s", i, rc, out ? strstr(out, "radbake-pathtrace:") : "");
        ASSERT(rc == 1 && out && strstr(out, bad[i][1]));
        free(out);
    }
    snprintf(cmd, sizeof cmd, "%s '%s' --points '%s/missing.txt'", bin, scene, test_tmpdir());
    ASSERT(test_run(cmd, NULL) == 1);
    snprintf(cmd, sizeof cmd, "%s '%s' --points", bin, scene);
    ASSERT(test_run(cmd, NULL) == 2);
}
