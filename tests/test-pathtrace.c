/*
 * test-pathtrace.c - the path tracer (tools/pathtrace.h) against closed
 * forms first (a closed furnace: E / (1 - rho) everywhere; a point light
 * over a plane: rho I Omega / (pi A), Omega the exact solid angle of the
 * face; Howell's factors for two unit squares: rho F Le), its standard
 * error against the spread of independent runs, the same bits whatever
 * the thread count; then the radiosity solver (common/rad.c) against the
 * path tracer on the Cornell box.
 *
 * Tolerances are in standard errors of the tracer (3 where one number is
 * compared, 4 where dozens are, so that a correct tracer does not fail by
 * chance on one of them), and the sample counts shrink under ASan or with
 * RB_TEST_QUICK set, which widens the standard errors but not the tests'
 * honesty: every assertion scales with them.
 */
#include "bsp.h"
#include "fixtures.h"
#include "obj.h"
#include "patch.h"
#include "pathtrace.h"
#include "portal.h"
#include "pvs.h"
#include "rad.h"
#include "test.h"
#include "trace.h"

#include <stdint.h>
#include <string.h>

#if defined(__SANITIZE_ADDRESS__)
#define PTT_SANITIZED 1
#elif defined(__has_feature)
#if __has_feature(address_sanitizer)
#define PTT_SANITIZED 1
#endif
#endif
#ifndef PTT_SANITIZED
#define PTT_SANITIZED 0
#endif

/* Howell's catalogue: unit squares, parallel and directly opposed at
 * distance 1 (C-11), perpendicular sharing an edge (C-14). */
#define F_PARALLEL 0.199825
#define F_PERPENDICULAR 0.200044

/* n samples, divided by div under ASan or with RB_TEST_QUICK set. */
static int samples_div(int n, int div)
{
    const char *q = getenv("RB_TEST_QUICK");
    if (PTT_SANITIZED || (q && *q && strcmp(q, "0")))
        n /= div;
    return n > 16 ? n : 16;
}

static int samples(int n)
{
    return samples_div(n, 8);
}

/* One group per polygon (the tests' scenes split nothing). */
static void run_per_poly(const fx_traced_t *k, const pt_opts_t *o, pt_result_t *res)
{
    rb_err_t err = {{0}};
    int *group = malloc((size_t)k->s->npolys * sizeof *group);
    for (int i = 0; i < k->s->npolys; i++)
        group[i] = i;
    ASSERT(pt_estimate(k->s, k->t, group, k->s->npolys, o, res, &err) == 0);
    free(group);
}

/* Every polygon in one group. */
static pt_result_t run_all(const fx_traced_t *k, const pt_opts_t *o)
{
    rb_err_t err = {{0}};
    pt_result_t r;
    int *group = calloc((size_t)k->s->npolys, sizeof *group);
    ASSERT(pt_estimate(k->s, k->t, group, 1, o, &r, &err) == 0);
    free(group);
    return r;
}

/* |got - want| <= z standard errors, per channel; prints the worst. */
static double z_score(vec3_t got, vec3_t se, vec3_t want)
{
    double worst = 0;
    for (int c = 0; c < 3; c++) {
        double s = v3_comp(se, c), d = fabs(v3_comp(got, c) - v3_comp(want, c));
        worst = fmax(worst, s > 0 ? d / s : (d > 0 ? INFINITY : 0));
    }
    return worst;
}

/* ---- closed forms ------------------------------------------------------------------ */

TEST(pathtrace_furnace)
{
    vec3_t e = v3(1, 2, 0.5), rho = v3(0.3, 0.6, 0.9);
    vec3_t want = v3(1 / 0.7, 2 / 0.4, 0.5 / 0.1);
    fx_traced_t k = fx_traced_open(fx_furnace_scene(e, rho));
    pt_opts_t o = pt_opts_default();
    static const pt_strategy_t strat[] = {PT_MIS, PT_BSDF};
    static const char *const name[] = {"mis", "bsdf"};
    for (int si = 0; si < 2; si++) {
        o.strategy = strat[si];
        o.samples = samples(16384);
        pt_result_t res[12];
        run_per_poly(&k, &o, res);
        double worst_z = 0, worst_rel = 0, worst_se = 0, verts = 0;
        for (int i = 0; i < 12; i++) {
            ASSERT(res[i].samples == o.samples);
            worst_z = fmax(worst_z, z_score(res[i].mean, res[i].se, want));
            for (int c = 0; c < 3; c++) {
                worst_rel = fmax(worst_rel, fabs(v3_comp(res[i].mean, c) / v3_comp(want, c) - 1));
                worst_se = fmax(worst_se, v3_comp(res[i].se, c) / v3_comp(want, c));
            }
            verts += res[i].mean_vertices / 12;
        }
        o.samples = samples(65536);
        pt_result_t all = run_all(&k, &o);
        double z_all = z_score(all.mean, all.se, want);
        printf("furnace (%s): 12 faces x %d samples: worst %.2f se, %.3f%%, se <= %.3f%%; whole box %.5g %.5g "
               "%.5g (%.2f se, want %.5g %.5g %.5g), %.1f vertices per path\n",
               name[si], samples(16384), worst_z, 100 * worst_rel, 100 * worst_se, all.mean.x, all.mean.y,
               all.mean.z, z_all, want.x, want.y, want.z, verts);
        ASSERT(z_all <= 3);
        ASSERT(worst_z <= 4);
        /* The standard error itself is small: under 1% per face at 16384
         * samples, 0.5% for the whole box at 65536 (sqrt 8 times that with
         * an eighth of the samples). */
        double widen = sqrt(65536.0 / o.samples);
        ASSERT(worst_se < 0.01 * widen);
        for (int c = 0; c < 3; c++)
            ASSERT(v3_comp(all.se, c) / v3_comp(want, c) < 0.005 * widen);
    }
    fx_traced_close(&k);
}

/* The reported standard error is honest: over independent seeds, the
 * errors divided by their standard errors have unit variance. */
TEST(pathtrace_standard_error_honest)
{
    vec3_t e = v3(1, 2, 0.5), rho = v3(0.3, 0.6, 0.9);
    vec3_t want = v3(1 / 0.7, 2 / 0.4, 0.5 / 0.1);
    fx_traced_t k = fx_traced_open(fx_furnace_scene(e, rho));
    pt_opts_t o = pt_opts_default();
    o.samples = samples(4096);
    enum { SEEDS = 40 };
    double chi2 = 0;
    for (int seed = 0; seed < SEEDS; seed++) {
        o.seed = 1000 + (uint64_t)seed;
        pt_result_t r = run_all(&k, &o);
        for (int c = 0; c < 3; c++) {
            double z = (v3_comp(r.mean, c) - v3_comp(want, c)) / v3_comp(r.se, c);
            chi2 += z * z;
        }
    }
    /* 120 degrees of freedom (channels are correlated through the shared
     * paths, which widens the spread but not the mean): mean 120, sd 15.5
     * if independent. A standard error off by a factor 1.5 either way gives
     * 53 or 270. */
    printf("standard error: chi-square %.1f over %d seeds x 3 channels (expect about %d)\n", chi2, SEEDS,
           3 * SEEDS);
    ASSERT(chi2 > 0.5 * 3 * SEEDS && chi2 < 1.8 * 3 * SEEDS);
    fx_traced_close(&k);
}

TEST(pathtrace_point_light_plane)
{
    /* A 10 x 10 plane at z = 0 in five pieces: a small face [-a, a]^2
     * directly below the light, and four strips around it. */
    double a = 0.05, L = 5, h = 1, rho = 0.6;
    vec3_t I = v3(2, 3, 4);
    double r[5][4] = {{-a, a, -a, a}, {-L, -a, -L, L}, {a, L, -L, L}, {-a, a, -L, -a}, {-a, a, a, L}};
    scene_t *s = scene_new();
    int m = scene_add_material(s, "floor", v3(rho, rho, rho), v3(0, 0, 0));
    for (int i = 0; i < 5; i++)
        fx_quad(s, v3(r[i][0], r[i][2], 0), v3(r[i][1], r[i][2], 0), v3(r[i][1], r[i][3], 0), v3(r[i][0], r[i][3], 0),
             m);
    ASSERT(scene_add_light(s, v3(0, 0, h), I) == 0);
    fx_traced_t k = fx_traced_open(s);
    pt_opts_t o = pt_opts_default();
    o.samples = samples(65536);
    pt_result_t res[5];
    run_per_poly(&k, &o, res);
    double worst = 0;
    for (int i = 0; i < 5; i++) {
        double area = (r[i][1] - r[i][0]) * (r[i][3] - r[i][2]);
        double om = fx_rect_solid_angle(h, r[i][0], r[i][1], r[i][2], r[i][3]);
        vec3_t want = v3_scale(I, rho * om / (M_PI * area));
        ASSERT_NEAR(res[i].area, area, 1e-9);
        double z = z_score(res[i].mean, res[i].se, want);
        worst = fmax(worst, z);
        if (i == 0) {
            printf("point light: small face %.6g %.6g %.6g +- %.2g (%.2f se); rho I Omega / (pi A) %.6g, "
                   "rho I h / (pi d^3) at its centre %.6g\n",
                   res[0].mean.x, res[0].mean.y, res[0].mean.z, res[0].se.x, z, want.x, rho * I.x / (M_PI * h * h));
            ASSERT(z <= 3);
            /* Small: the centre value is within (a/h)^2 of the mean. */
            ASSERT(fabs(res[0].mean.x / (rho * I.x / (M_PI * h * h)) - 1) < 2 * (a / h) * (a / h));
        }
    }
    printf("point light: worst of the five pieces %.2f se\n", worst);
    ASSERT(worst <= 4);
    fx_traced_close(&k);
}

/* A unit-square emitter (Ke 1, black) facing a unit-square receiver (rho),
 * nothing else: the receiver reads rho F Le. */
static void two_squares(int parallel, pt_strategy_t strategy, int nsamples, pt_result_t res[2])
{
    scene_t *s = scene_new();
    double rho = 0.5;
    int em = scene_add_material(s, "emitter", v3(0, 0, 0), v3(1, 1, 1));
    int re = scene_add_material(s, "receiver", v3(rho, rho, rho), v3(0, 0, 0));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), re); /* z = 0, facing +z */
    if (parallel) /* z = 1, facing -z */
        fx_quad(s, v3(0, 0, 1), v3(0, 1, 1), v3(1, 1, 1), v3(1, 0, 1), em);
    else /* x = 0, facing +x */
        fx_quad(s, v3(0, 0, 0), v3(0, 1, 0), v3(0, 1, 1), v3(0, 0, 1), em);
    fx_traced_t k = fx_traced_open(s);
    pt_opts_t o = pt_opts_default();
    o.strategy = strategy;
    o.samples = nsamples;
    run_per_poly(&k, &o, res);
    fx_traced_close(&k);
}

TEST(pathtrace_howell_squares)
{
    static const pt_strategy_t strat[] = {PT_MIS, PT_NEE, PT_BSDF};
    static const char *const name[] = {"mis", "nee", "bsdf"};
    for (int si = 0; si < 3; si++) {
        pt_result_t res[2];
        two_squares(1, strat[si], samples(262144), res);
        double want = 0.5 * F_PARALLEL, got = res[0].mean.y, se = res[0].se.y;
        printf("parallel squares (%s): rho F Le %.6f, path traced %.6f +- %.6f (%.2f se)\n", name[si], want, got,
               se, (got - want) / se);
        ASSERT(fabs(got - want) <= 3 * se);
        /* Small: 0.5% at 262144 samples (sqrt 8 times that with an eighth). */
        ASSERT(se < 0.005 * want * sqrt(262144.0 / res[0].samples));
        /* The black emitter reads exactly its emission. */
        ASSERT(res[1].mean.x == 1 && res[1].mean.y == 1 && res[1].mean.z == 1 && res[1].se.y == 0);
    }
    /* Perpendicular, sharing an edge: light sampling alone has infinite
     * variance there (the geometry term near the edge), so only the
     * combination and the bounce hits are held to 3 standard errors. */
    for (int si = 0; si < 3; si += 2) {
        pt_result_t res[2];
        two_squares(0, strat[si], samples(262144), res);
        double want = 0.5 * F_PERPENDICULAR, got = res[0].mean.y, se = res[0].se.y;
        printf("perpendicular squares (%s): rho F Le %.6f, path traced %.6f +- %.6f (%.2f se)\n", name[si], want,
               got, se, (got - want) / se);
        ASSERT(fabs(got - want) <= 3 * se);
    }
}

/* ---- determinism and options ---------------------------------------------------------- */

TEST(pathtrace_threads_bit_identical)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    ASSERT(obj_load(s, test_path("scenes/cornell/CornellBox-Original.obj"), &err) == 0);
    ASSERT(scene_add_light(s, v3(0.2, 1.0, 0.3), v3(0.5, 0.4, 0.3)) == 0);
    fx_traced_t k = fx_traced_open(s);
    int *group = malloc((size_t)s->npolys * sizeof *group);
    int ng = pt_groups_by_face(s, group);
    pt_result_t *r[3];
    static const int threads[3] = {1, 2, 5};
    for (int i = 0; i < 3; i++) {
        pt_opts_t o = pt_opts_default();
        o.samples = 3001; /* blocks of 1001: the last one is short */
        o.threads = threads[i];
        r[i] = calloc((size_t)ng, sizeof *r[i]);
        ASSERT(pt_estimate(s, k.t, group, ng, &o, r[i], &err) == 0);
    }
    for (int i = 1; i < 3; i++)
        for (int g = 0; g < ng; g++) {
            ASSERT(memcmp(&r[i][g].mean, &r[0][g].mean, sizeof r[0][g].mean) == 0);
            ASSERT(memcmp(&r[i][g].se, &r[0][g].se, sizeof r[0][g].se) == 0);
            ASSERT(r[i][g].samples == r[0][g].samples && r[i][g].rays == r[0][g].rays);
        }
    /* The dropped duplicate faces' groups are empty; the others took
     * every sample. */
    int nonempty = 0;
    for (int g = 0; g < ng; g++)
        nonempty += r[0][g].samples == 3001;
    ASSERT(nonempty == s->npolys - 1); /* the left wall's two triangles are one face */
    for (int i = 0; i < 3; i++)
        free(r[i]);
    free(group);
    fx_traced_close(&k);
}

TEST(pathtrace_bad_options)
{
    rb_err_t err = {{0}};
    pt_opts_t o = pt_opts_default();
    ASSERT(pt_opts_check(&o, &err) == 0);
    o.samples = 0;
    ASSERT(pt_opts_check(&o, &err) == RB_EINVAL && strstr(err.msg, "samples"));
    o = pt_opts_default();
    o.max_depth = 0;
    ASSERT(pt_opts_check(&o, &err) == RB_EINVAL && strstr(err.msg, "max_depth"));
    o = pt_opts_default();
    o.rr_depth = -1;
    ASSERT(pt_opts_check(&o, &err) == RB_EINVAL);
    o = pt_opts_default();
    o.strategy = (pt_strategy_t)7;
    ASSERT(pt_opts_check(&o, &err) == RB_EINVAL);

    scene_t *s = scene_new();
    int m = scene_add_material(s, "m", v3(0.5, 0.5, 0.5), v3(0, 0, 0));
    fx_quad(s, v3(0, 0, 0), v3(1, 0, 0), v3(1, 1, 0), v3(0, 1, 0), m);
    fx_traced_t k = fx_traced_open(s);
    int group[1] = {3};
    pt_result_t res[2];
    o = pt_opts_default();
    ASSERT(pt_estimate(s, k.t, group, 2, &o, res, &err) == RB_EINVAL && strstr(err.msg, "group"));
    /* Nothing lit, nothing emitting: exactly black. */
    group[0] = 0;
    o.samples = 100;
    ASSERT(pt_estimate(s, k.t, group, 2, &o, res, &err) == 0);
    ASSERT(res[0].samples == 100 && res[0].mean.x == 0 && res[0].se.x == 0 && res[0].area == 1);
    ASSERT(res[1].samples == 0 && res[1].area == 0);
    fx_traced_close(&k);
}

TEST(pathtrace_cli)
{
    const char *bin = test_bin("radbake-pathtrace");
    const char *scene = test_path("scenes/cornell/CornellBox-Original.obj");
    char cmd[4096], csv[1024], *out = NULL;
    snprintf(csv, sizeof csv, "%s/pt.csv", test_tmpdir());
    snprintf(cmd, sizeof cmd, "%s '%s' --samples 2000 --threads 2 --by-material --light 0,1,0.2,1,1,1 --csv '%s'",
             bin, scene, csv);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    ASSERT(strstr(out, "light") && strstr(out, "+-"));
    free(out);
    FILE *f = fopen(csv, "r");
    ASSERT(f);
    char line[1024];
    int rows = 0;
    ASSERT(fgets(line, sizeof line, f));
    ASSERT(!strncmp(line, "material,area,samples,r,g,b,se_r,se_g,se_b,", 43));
    while (fgets(line, sizeof line, f)) {
        rows++;
        ASSERT(strstr(line, ",2000,"));
    }
    fclose(f);
    ASSERT(rows == 8); /* the Cornell box's materials */

    snprintf(cmd, sizeof cmd, "%s '%s' --samples 0", bin, scene);
    ASSERT(test_run(cmd, NULL) == 2);
    snprintf(cmd, sizeof cmd, "%s '%s' --frobnicate", bin, scene);
    ASSERT(test_run(cmd, NULL) == 2);
    snprintf(cmd, sizeof cmd, "%s", bin);
    ASSERT(test_run(cmd, NULL) == 2);
    snprintf(cmd, sizeof cmd, "%s '%s/missing.obj'", bin, test_tmpdir());
    ASSERT(test_run(cmd, NULL) == 1);
}

/* ---- the radiosity solver against the path tracer: the Cornell box --------------------- */

/* Patch size of the radiosity bake: 7% of the box's 2 m side (radbake's
 * default, 4% of the diagonal), 1885 patches. */
#define CORNELL_PATCH 0.14
/* What piecewise-constant patches, each lit as at its centre, may differ
 * from the true face mean by. The face mean of the patches is a midpoint
 * rule over the face: exact for linear variation, off where the radiance
 * has a step or a kink inside a patch. On the ceiling that is the shadow
 * of the light's back (the light hangs 1 cm below it): the 1.7 m of its
 * edge cut patches holding ~6% of the ceiling's area, each counted wholly
 * lit or wholly dark by where its centre falls, so a grid that happens to
 * put more centres on one side moves the mean by a few percent of 6% of
 * the contrast. On the boxes it is the contact edge with the floor and
 * faces only ~4 x 4 patches large. Measured while writing this test
 * against 4M-sample traces: every face within 1.6% at patch sizes 0.14,
 * 0.1 and 0.07, the ceiling moving between -0.9% and +1.4% with the grid,
 * and every face within 0.6% at 0.05: discretisation, shrinking with the
 * patch size. */
#define CORNELL_ALLOW_LARGE 0.02 /* floor, ceiling, walls, light */
#define CORNELL_ALLOW_BOX 0.03   /* the boxes' faces: contact edges, smaller faces */

TEST(pathtrace_cornell_vs_radiosity)
{
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    ASSERT(obj_load(s, test_path("scenes/cornell/CornellBox-Original.obj"), &err) == 0);
    ASSERT(scene_finish(s, &err) == 0);

    /* The radiosity bake, as radbake bake runs it. */
    double t0 = rb_now();
    bake_t *k = fx_bake(s, CORNELL_PATCH, 1, BAKE_READY);
    const bsp_t *b = k->bsp;
    const patch_set_t *ps = k->patches;
    const rad_scene_t *rs = k->rs;
    rad_state_t *st = rad_state_new(rs);
    rad_opts_t ro = rad_opts_default();
    ro.threshold = 1e-4;
    ASSERT_EQ(rad_solve(rs, st, &ro, NULL, NULL), RAD_CONVERGED);
    double t_rad = rb_now() - t0;

    /* Per face (the input face: the left wall's two triangles are one):
     * the area-weighted mean of its patches. */
    int *group = malloc((size_t)s->npolys * sizeof *group);
    int ng = pt_groups_by_face(s, group);
    vec3_t *rad = calloc((size_t)ng, sizeof *rad);
    double *area = calloc((size_t)ng, sizeof *area);
    for (int i = 0; i < ps->n; i++) {
        int g = group[ps->p[i].poly];
        rad[g] = v3_add(rad[g], v3_scale(st->radiance[i], ps->p[i].area));
        area[g] += ps->p[i].area;
    }

    /* The path tracer, on its own BSP walk. */
    tracer_t *pt = trace_new(s, b, TRACE_BSP, &err);
    ASSERT(pt);
    pt_opts_t o = pt_opts_default();
    /* Under ASan the solve is the slow part; the tracer keeps half its
     * samples, so that 4 standard errors stay below the allowances. */
    o.samples = samples_div(131072, 2);
    o.seed = 7;
    pt_result_t *res = calloc((size_t)ng, sizeof *res);
    t0 = rb_now();
    ASSERT(pt_estimate(s, pt, group, ng, &o, res, &err) == 0);
    double t_pt = rb_now() - t0;

    printf("cornell: radiosity %d patches of %g, %d iterations, residual %.2e, %.1f s; path tracer %d samples per "
           "face, %.1f s\n",
           ps->n, CORNELL_PATCH, st->iteration, rad_residual(st), t_rad, o.samples, t_pt);
    printf("  %-13s %2s %11s %11s %9s %8s %7s %6s\n", "face", "ch", "radiosity", "pathtrace", "+- se", "diff",
           "in se", "allow");
    int faces = 0;
    for (int g = 0; g < ng; g++) {
        if (res[g].samples == 0)
            continue;
        faces++;
        ASSERT_NEAR(area[g], res[g].area, 1e-9 * res[g].area); /* the patches tile the face */
        int poly = -1;
        for (int i = 0; i < s->npolys && poly < 0; i++)
            if (group[i] == g)
                poly = i;
        const char *mname = s->mats[s->polys[poly].material].name;
        int large = strcmp(mname, "shortBox") != 0 && strcmp(mname, "tallBox") != 0;
        double allow = large ? CORNELL_ALLOW_LARGE : CORNELL_ALLOW_BOX;
        char label[96];
        snprintf(label, sizeof label, "%s:%d", mname, s->polys[poly].src_line);
        for (int c = 0; c < 3; c++) {
            double r = v3_comp(rad[g], c) / area[g], p = v3_comp(res[g].mean, c), se = v3_comp(res[g].se, c);
            double tol = fmax(4 * se, allow * p);
            printf("  %-13s %2c %11.6g %11.6g %9.2g %+7.2f%% %+7.2f %5.1f%%%s\n", label, "rgb"[c], r, p, se,
                   100 * (r / p - 1), (r - p) / se, 100 * allow, fabs(r - p) <= tol ? "" : "  <- disagree");
            ASSERT(fabs(r - p) <= tol);
        }
    }
    ASSERT(faces == 16);

    free(res);
    trace_free(pt);
    free(area);
    free(rad);
    free(group);
    rad_state_free(st);
    bake_free(k); /* and s */
}
