/*
 * test-bench-bake.c - radbake-bench's bake part (--quick --no-geometry):
 * every bake measure has a CSV row for every scene, and the figures obey
 * what must hold whatever the machine: the residual thresholds are passed
 * in order (time to 1e-2 <= time to 1e-3 <= solve time), rays/s is rays
 * over the solve time, the ratio to the raw trace is the quotient of the
 * two rates, bytes per patch is rad_bytes_per_patch plus the patch storage
 * (recomputed here for the Cornell box from its own patch set), the solve
 * traces the same rays on 1 and on 2 threads, the slope is finite, and
 * the Cornell box's luxel rows (bench_luxel.c) hang together: counts,
 * rates that are their quotients, every traced ray recorded and replayed
 * with the phase's answers. Bad bake options exit 2 naming the option. Needs the binary: run
 * through `make test`.
 */
#include "test.h"

#include <string.h>
#include <sys/stat.h>

#include "bsp.h"
#include "obj.h"
#include "patch.h"
#include "rad.h"
#include "scene.h"

/* The value of `measure` for `scene` in the CSV text; NAN if the row is
 * missing or has no value; *found says whether the row is there. */
static double bake_csv(const char *csv, const char *scene, const char *measure, int *found)
{
    char key[128];
    snprintf(key, sizeof key, "\n%s,", scene);
    if (found)
        *found = 0;
    for (const char *p = strstr(csv, key); p; p = strstr(p + 1, key)) {
        const char *f = strchr(p + 1, ',');  /* after scene */
        if (!f || !(f = strchr(f + 1, ','))) /* after polygons */
            break;
        f++;
        size_t n = strlen(measure);
        if (!strncmp(f, measure, n) && f[n] == ',') {
            if (found)
                *found = 1;
            const char *v = f + n + 1;
            return *v == ',' ? NAN : strtod(v, NULL);
        }
    }
    return NAN;
}

static double bake_val(const char *csv, const char *scene, const char *measure)
{
    int found;
    double v = bake_csv(csv, scene, measure, &found);
    if (!found || isnan(v))
        fprintf(stderr, "%s %s: %s\n", scene, measure, found ? "no value" : "no row");
    ASSERT(found);
    ASSERT(!isnan(v));
    return v;
}

static int bake_rel_close(double a, double b, double tol)
{
    return fabs(a - b) <= tol * fmax(fabs(a), fabs(b));
}

TEST(bench_bake_quick_csv)
{
    char bin[4096], srcdir[4096], csv_path[1024], cmd[16384];
    snprintf(bin, sizeof bin, "%s", test_bin("radbake-bench"));
    snprintf(srcdir, sizeof srcdir, "%s", test_path("."));
    struct stat st;
    if (stat(bin, &st) != 0) {
        fprintf(stderr, "skipped: %s not built\n", bin);
        return;
    }
    snprintf(csv_path, sizeof csv_path, "%s/bake.csv", test_tmpdir());
    snprintf(cmd, sizeof cmd, "%s --quick --no-geometry --no-service --threads 2 --bake-sizes 300,600 --scenes-dir %s --csv %s",
             bin, srcdir, csv_path);
    char *out = NULL;
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out);
    ASSERT_EQ(rc, 0);
    /* Targets are printed next to the figures. */
    ASSERT(strstr(out, "< 2 s on 2 cores"));
    ASSERT(strstr(out, "<= 256 w/o PVS"));
    ASSERT(strstr(out, ">= 0.80"));
    ASSERT(strstr(out, "bake summary"));
    ASSERT(!strstr(out, "trace_bsp_1t")); /* --no-geometry */
    free(out);

    FILE *f = fopen(csv_path, "r");
    ASSERT(f);
    static char csv[1 << 20];
    size_t len = fread(csv, 1, sizeof csv - 1, f);
    fclose(f);
    csv[len] = 0;
    ASSERT(!strncmp(csv, "scene,polygons,measure,value,unit,runs,target,status,note\n", 58));

    static const char *scenes[] = {"cornell", "bake-300", "bake-600"};
    static const char *per_scene[] = {"bake_patches", "bake_leaves", "bake_setup_s", "bake_solver_bytes_per_patch",
                                      "bake_patch_bytes_per_patch", "bake_bytes_per_patch",
                                      "bake_pvs_bytes_per_patch", "bake_raw_rays", "bake_peak_rss"};
    static const char *per_threads[] = {"bake_solve_s", "bake_iterations", "bake_rays", "bake_rays_per_s",
                                        "bake_to_1e-2_s", "bake_to_1e-3_s", "bake_raw_per_s", "bake_shoot_vs_raw"};
    static const char *suffix[] = {"1t", "all_threads"};
    for (size_t s = 0; s < sizeof scenes / sizeof *scenes; s++) {
        const char *sc = scenes[s];
        for (size_t m = 0; m < sizeof per_scene / sizeof *per_scene; m++)
            bake_val(csv, sc, per_scene[m]);
        double patches = bake_val(csv, sc, "bake_patches");
        ASSERT(patches >= 100);
        ASSERT(bake_val(csv, sc, "bake_raw_rays") > 0);
        double peak = bake_val(csv, sc, "bake_peak_rss");
        ASSERT(peak > 0);
        /* With the high-water mark reset (Linux): the parts fit in the peak. */
        int found_delta;
        double setup = bake_csv(csv, sc, "bake_setup_peak_delta", &found_delta);
        if (found_delta) {
            ASSERT(setup >= 0 && setup <= peak);
            double solve_delta = bake_val(csv, sc, "bake_solve_peak_delta");
            ASSERT(solve_delta >= 0 && solve_delta <= peak);
        }

        /* Bytes per patch: the formula. */
        double solver = bake_val(csv, sc, "bake_solver_bytes_per_patch");
        double storage = bake_val(csv, sc, "bake_patch_bytes_per_patch");
        ASSERT_EQ(solver, rad_bytes_per_patch());
        ASSERT(storage >= sizeof(patch_t));
        ASSERT(bake_rel_close(bake_val(csv, sc, "bake_bytes_per_patch"), solver + storage, 1e-8));

        double rays[2], iters[2];
        for (int t = 0; t < 2; t++) {
            char m[8][64];
            for (size_t k = 0; k < 8; k++)
                snprintf(m[k], sizeof m[k], "%s_%s", per_threads[k], suffix[t]);
            double solve = bake_val(csv, sc, m[0]);
            iters[t] = bake_val(csv, sc, m[1]);
            rays[t] = bake_val(csv, sc, m[2]);
            double rate = bake_val(csv, sc, m[3]);
            double to2 = bake_val(csv, sc, m[4]), to3 = bake_val(csv, sc, m[5]);
            double raw = bake_val(csv, sc, m[6]), ratio = bake_val(csv, sc, m[7]);
            ASSERT(solve > 0 && iters[t] >= 1 && rays[t] > 0);
            /* --quick solves everything to 1e-3: the thresholds in order. */
            ASSERT(to2 >= 0 && to2 <= to3 && to3 <= solve);
            ASSERT(bake_rel_close(rate, rays[t] / solve, 1e-7));
            ASSERT(raw > 0);
            ASSERT(bake_rel_close(ratio, rate / raw, 1e-7));
        }
        /* The solver's answer does not depend on the thread count. */
        ASSERT_EQ(rays[0], rays[1]);
        ASSERT_EQ(iters[0], iters[1]);
        int found;
        bake_csv(csv, sc, "bake_thread_mismatch", &found);
        ASSERT(!found);
    }

    /* The Cornell box's patch storage, recomputed: --quick doubles the
     * default patch size. */
    scene_t *s = scene_new();
    rb_err_t err = {{0}};
    ASSERT_EQ(obj_load(s, test_path("scenes/cornell/CornellBox-Original.obj"), &err), 0);
    ASSERT_EQ(scene_finish(s, &err), 0);
    bsp_t *b = bsp_build(s, NULL, &err);
    ASSERT(b);
    patch_set_t *ps = patch_build(b, 2 * patch_default_size(s), 0, &err);
    ASSERT(ps);
    ASSERT_EQ(bake_val(csv, "cornell", "bake_patches"), ps->n);
    ASSERT(bake_rel_close(bake_val(csv, "cornell", "bake_patch_bytes_per_patch"),
                          (double)patch_memory(ps) / ps->n, 1e-8));
    patch_free(ps);
    bsp_free(b);
    scene_free(s);

    /* The luxel phase on the Cornell box (bench_luxel.c): counts that hang
     * together, every traced ray accounted for by the recording, the ratio
     * the quotient of the two per-core rates, replayed answers the phase's. */
    static const char *lux_prefix[] = {"luxel", "luxel_shadow"};
    static const char *lux_rows[] = {"luxels", "samples", "gathered", "rays", "kernel_rays", "bounce_s", "s",
                                     "wall_s", "cpu_s", "rays_per_s", "peak_rss"};
    for (int p = 0; p < 2; p++) {
        double v[sizeof lux_rows / sizeof *lux_rows];
        for (size_t m = 0; m < sizeof lux_rows / sizeof *lux_rows; m++) {
            char name[64];
            snprintf(name, sizeof name, "%s_%s", lux_prefix[p], lux_rows[m]);
            v[m] = bake_val(csv, "cornell", name);
        }
        ASSERT(v[0] > 0);                /* luxels */
        ASSERT(v[1] >= v[0]);            /* samples: extra 1, one per lit luxel at least */
        ASSERT(v[2] >= 0 && v[2] <= v[0]);
        ASSERT(v[3] > 0);                /* rays */
        ASSERT(v[4] >= 0 && v[4] <= v[3]); /* the kernel's rays, among them */
        ASSERT(v[5] >= 0 && v[6] > 0 && v[7] >= v[5] + v[6] - 1e-3);
        ASSERT(v[8] >= 0);
        ASSERT(bake_rel_close(v[9], v[3] / (v[5] + v[6]), 1e-6));
        ASSERT(v[10] > 0);
    }
    ASSERT(bake_val(csv, "cornell", "luxel_gathered") > 0);   /* the bake's gather is on */
    ASSERT_EQ(bake_val(csv, "cornell", "luxel_shadow_gathered"), 0);
    /* Gather off: fewer rays than with it, the same luxels. */
    ASSERT(bake_val(csv, "cornell", "luxel_shadow_rays") < bake_val(csv, "cornell", "luxel_rays"));
    ASSERT_EQ(bake_val(csv, "cornell", "luxel_shadow_luxels"), bake_val(csv, "cornell", "luxel_luxels"));
    for (int p = 0; p < 2; p++) {
        const char *pre = p ? "luxel_all" : "luxel_shadow";
        char m[4][64];
        snprintf(m[0], sizeof m[0], "%s_raw_rays", pre);
        snprintf(m[1], sizeof m[1], "%s_raw_per_core", pre);
        snprintf(m[2], sizeof m[2], "%s_phase_per_core", pre);
        snprintf(m[3], sizeof m[3], "%s_replay_mismatch", pre);
        ASSERT(bake_val(csv, "cornell", m[0]) > 0);
        double raw = bake_val(csv, "cornell", m[1]), phase = bake_val(csv, "cornell", m[2]);
        ASSERT(raw > 0 && phase > 0);
        double ratio = bake_val(csv, "cornell", p ? "luxel_all_rays_vs_raw" : "luxel_rays_vs_raw");
        ASSERT(bake_rel_close(ratio, phase / raw, 1e-6));
        int found;
        bake_csv(csv, "cornell", m[3], &found);
        ASSERT(!found);
    }
    /* Without the gather every shadow ray is kept (well under the cap). */
    ASSERT(bake_rel_close(bake_val(csv, "cornell", "luxel_shadow_raw_rays"),
                          bake_val(csv, "cornell", "luxel_shadow_rays"), 1e-9));
    ASSERT(bake_val(csv, "cornell", "luxel_shadow_kernel_rays") <= bake_val(csv, "cornell", "luxel_shadow_rays"));
    ASSERT(strstr(csv, "(= rays)"));
    ASSERT(!strstr(csv, "UNLIKE rays"));

    /* Two levels that reach 1e-2: a finite slope over both. */
    for (int k = 0; k < 2; k++) {
        const char *m = k ? "bake_slope_all_threads" : "bake_slope_1t";
        double slope = bake_val(csv, "bake-scaling", m);
        ASSERT(isfinite(slope));
        ASSERT(strstr(csv, "over 2 levels"));
    }

    snprintf(cmd, sizeof cmd, "%s --bake-sizes 0", bin);
    ASSERT_EQ(test_run(cmd, &out), 2);
    ASSERT(strstr(out, "--bake-sizes"));
    free(out);
    snprintf(cmd, sizeof cmd, "%s --bake-cap many", bin);
    ASSERT_EQ(test_run(cmd, &out), 2);
    ASSERT(strstr(out, "--bake-cap"));
    free(out);
}
