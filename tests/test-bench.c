/*
 * test-bench.c - radbake-bench runs end to end on a small level and writes
 * the CSV it promises: a header, one row per scene x measure, numbers that
 * hang together (fractions in [0, 1], the BSP walk agreeing with brute
 * force on the shared segment set). Bad options exit 2 naming the option.
 * Needs the binary: run through `make test`.
 */
#include "test.h"

#include <string.h>
#include <sys/stat.h>

/* Value of `measure` for `scene` in the CSV text, or NAN. */
static double csv_value(const char *csv, const char *scene, const char *measure)
{
    char key[128];
    snprintf(key, sizeof key, "\n%s,", scene);
    for (const char *p = strstr(csv, key); p; p = strstr(p + 1, key)) {
        const char *f = strchr(p + 1, ',');  /* after scene */
        if (!f || !(f = strchr(f + 1, ','))) /* after polygons */
            break;
        f++;
        size_t n = strlen(measure);
        if (!strncmp(f, measure, n) && f[n] == ',') {
            const char *v = f + n + 1;
            return *v == ',' ? NAN : strtod(v, NULL);
        }
    }
    return NAN;
}

TEST(bench_small_level_csv)
{
    const char *bin = test_bin("radbake-bench");
    struct stat st;
    if (stat(bin, &st) != 0) {
        fprintf(stderr, "skipped: %s not built\n", bin);
        return;
    }
    char cmd[4096], csv_path[1024];
    snprintf(csv_path, sizeof csv_path, "%s/bench.csv", test_tmpdir());
    snprintf(cmd, sizeof cmd,
             "%s --sizes 400 --runs 1 --segments 2000 --threads 2 --no-samples --no-bake --no-service --csv %s", bin, csv_path);
    char *out = NULL;
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out);
    ASSERT_EQ(rc, 0);
    ASSERT(strstr(out, "trace_bsp_1t"));
    ASSERT(strstr(out, ">= 1.5 M/core")); /* targets are printed next to the figures */
    free(out);

    FILE *f = fopen(csv_path, "r");
    ASSERT(f);
    static char csv[1 << 20];
    size_t len = fread(csv, 1, sizeof csv - 1, f);
    fclose(f);
    csv[len] = 0;
    ASSERT(!strncmp(csv, "scene,polygons,measure,value,unit,runs,target,status,note\n", 58));
    ASSERT(csv_value(csv, "gen-400", "bsp_build_s") > 0);
    ASSERT(csv_value(csv, "gen-400", "bsp_leaves") >= 1);
    ASSERT(csv_value(csv, "gen-400", "pvs_build_s") > 0);
    double frac = csv_value(csv, "gen-400", "pvs_density_fraction");
    ASSERT(frac > 0 && frac <= 1);
    ASSERT(csv_value(csv, "gen-400", "segments") == 2000);
    ASSERT(csv_value(csv, "gen-400", "trace_bsp_1t") > 0);
    double blocked = csv_value(csv, "gen-400", "trace_bsp_blocked");
    ASSERT(blocked > 0 && blocked < 1);
    /* Brute force is the reference on a level this small. */
    ASSERT(csv_value(csv, "gen-400", "trace_brute_1t") > 0);
    ASSERT(csv_value(csv, "gen-400", "trace_bsp_mismatch") <= 2);
    ASSERT(csv_value(csv, "gen-400", "peak_rss") > 0);

    snprintf(cmd, sizeof cmd, "%s --runs zero", bin);
    ASSERT_EQ(test_run(cmd, &out), 2);
    ASSERT(strstr(out, "--runs"));
    free(out);
    snprintf(cmd, sizeof cmd, "%s --frobnicate", bin);
    ASSERT_EQ(test_run(cmd, &out), 2);
    ASSERT(strstr(out, "--frobnicate"));
    free(out);
}
