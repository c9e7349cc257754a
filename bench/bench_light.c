/*
 * bench_light.c - the light step of a compiled level (`radbake light`):
 * id's E1M1 as qbsp + vis left it (tests/data/bsp/E1M1-edited-ents.unlit.bsp)
 * lit at Quake's 16-unit luxels with bounces to 1e-3, then with --extra 4,
 * each in a child process so its peak memory is its own.
 *
 * Targets (the issue's): half of the other light tool on the same 2-core
 * machine: `light -bounce` 4.7 s -> 2.4 s; `light -extra4 -bounce`, about
 * 40 s (its chain with qbsp and vis measured 46 s against 10.4 s without
 * -extra4, so -extra4 adds ~35.6 s to light's 4.7 s) -> 20 s; peak memory
 * at most 64 MiB (the other tool: 51 MiB). The median brightness of style 0
 * is set beside the other tool's (its direct and bounce files), for
 * reference only: its model is not the truth.
 */
#include "bench.h"

#include "bspfile.h"
#include "luxel.h"
#include "qlight.h"
#include "rb.h"
#include "trace.h"

#include <math.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#define BLIGHT_TARGET_S 2.4
#define BLIGHT_TARGET_X4_S 20.0
#define BLIGHT_TARGET_MIB 64.0

typedef struct blight_run {
    int ok;
    double wall_s, prepare_s, solve_s, luxel_s, median;
    long luxels;
    int iterations;
    double peak_mib;
} blight_run_t;

/* One light step of path in a child process: its figures through a pipe,
 * its peak RSS from wait4. */
static blight_run_t blight_child(const bench_t *B, const char *path, int extra, int overshoot)
{
    blight_run_t r = {0};
    int fd[2];
    if (pipe(fd) != 0)
        return r;
    pid_t pid = fork();
    if (pid < 0) {
        close(fd[0]);
        close(fd[1]);
        return r;
    }
    if (pid == 0) {
        close(fd[0]);
        blight_run_t c = {0};
        bspfile_t *f = NULL;
        rb_err_t err = {{0}};
        qlight_result_t res;
        qlight_opts_t o = {.threads = B->o.threads, .extra = extra, .overshoot = overshoot, .trace = trace_default_backend(),
                           .gather = LUXEL_GATHER_QUAKE}; /* radbake light's */
        double t0 = rb_now();
        if (bspfile_load(path, &f, &err) == 0 && qlight_bake(f, &o, &res, NULL, NULL, &err) == 0) {
            c.ok = 1;
            c.wall_s = rb_now() - t0;
            c.prepare_s = res.st.t_prepare;
            c.solve_s = res.st.t_solve;
            c.luxel_s = res.st.t_luxels;
            c.median = res.st.median_brightness;
            c.luxels = res.st.luxels;
            c.iterations = res.st.iterations;
            qlight_result_free(&res);
        } else {
            fprintf(stderr, "radbake-bench: %s\n", err.msg);
        }
        bspfile_free(f);
        ssize_t w = write(fd[1], &c, sizeof c);
        _exit(w == (ssize_t)sizeof c && c.ok ? 0 : 1);
    }
    close(fd[1]);
    ssize_t got = read(fd[0], &r, sizeof r);
    close(fd[0]);
    int status = 0;
    struct rusage ru;
    if (wait4(pid, &status, 0, &ru) != pid || got != (ssize_t)sizeof r || !WIFEXITED(status) ||
        WEXITSTATUS(status) != 0) {
        memset(&r, 0, sizeof r);
        return r;
    }
    r.peak_mib = (double)ru.ru_maxrss / 1024.0; /* kilobytes on Linux */
    return r;
}

static int blight_cmp(const void *a, const void *b)
{
    uint8_t x = *(const uint8_t *)a, y = *(const uint8_t *)b;
    return (x > y) - (x < y);
}

/* The median of a lit file's style-0 luxels (each face's first map). */
static double blight_file_median(const char *path)
{
    bspfile_t *f = NULL;
    rb_err_t err;
    if (bspfile_load(path, &f, &err) != 0)
        return NAN;
    uint8_t *v = rb_malloc(RB_MAX(f->lightlen, 1));
    size_t n = 0;
    for (int k = 0; k < f->nfaces; k++) {
        int tm[2], ext[2];
        if (f->faces[k].lightofs < 0 || f->faces[k].styles[0] != 0 || bspfile_face_extents(f, k, tm, ext, NULL) < 0)
            continue;
        size_t m = (size_t)((ext[0] >> 4) + 1) * (size_t)((ext[1] >> 4) + 1);
        if ((size_t)f->faces[k].lightofs + m > f->lightlen)
            continue;
        memcpy(v + n, f->lighting + f->faces[k].lightofs, m);
        n += m;
    }
    double med = NAN;
    if (n) {
        qsort(v, n, 1, blight_cmp);
        med = v[n / 2];
    }
    free(v);
    bspfile_free(f);
    return med;
}

void bench_light(bench_t *B)
{
    char path[4096], ref[4096];
    snprintf(path, sizeof path, "%s/tests/data/bsp/E1M1-edited-ents.unlit.bsp", B->o.scenes_dir);
    B->scene = "e1m1.bsp";
    B->polys = 0;
    printf("\nlight: E1M1 as qbsp + vis left it, lit at 16-unit luxels with bounces to 1e-3, %d threads; "
           "target < %.1f s (half of the other tool's light -bounce, 4.7 s on 2 cores), peak <= %.0f MiB\n\n",
           B->nthreads, BLIGHT_TARGET_S, BLIGHT_TARGET_MIB);
    bench_print_header();
    static const struct {
        int extra, overshoot;
        const char *prefix, *target;
        double goal;
        const char *ref;
    } run[3] = {
        {1, 0, "light", "< 2.4 s", BLIGHT_TARGET_S, "half of the other tool's light -bounce (4.7 s on 2 cores)"},
        {4, 0, "light_x4", "< 20 s", BLIGHT_TARGET_X4_S,
         "half of its light -extra4 -bounce (about 40 s on 2 cores: 46 s with qbsp and vis, against 10.4 s without "
         "-extra4)"},
        {1, -1, "light_no_overshoot", "< 2.4 s", BLIGHT_TARGET_S,
         "--no-overshoot (the plain solve; the default overshoots); target as light_total_s"},
    };
    for (int i = 0; i < 3; i++) {
        blight_run_t r = blight_child(B, path, run[i].extra, run[i].overshoot);
        char m[64], note[320];
        snprintf(m, sizeof m, "%s_total_s", run[i].prefix);
        if (!r.ok) {
            bench_row(B, m, NAN, "s", 0, "the light step failed (see above)");
            B->failures++;
            continue;
        }
        snprintf(note, sizeof note, "prepare %.2f s (pvs), bounce %.2f s (%d iterations), luxels %.2f s (%ld); %s",
                 r.prepare_s, r.solve_s, r.iterations, r.luxel_s, r.luxels, run[i].ref);
        bench_row_target(B, m, r.wall_s, "s", 1, run[i].target, run[i].goal, 0, B->nthreads == 2, note);
        snprintf(m, sizeof m, "%s_peak_mib", run[i].prefix);
        bench_row_target(B, m, r.peak_mib, "MiB", 1, "<= 64 MiB", BLIGHT_TARGET_MIB, 0, 1,
                         "peak resident set of the light step's process (the other tool: 51 MiB)");
        if (i == 0) {
            bench_row(B, "light_median_brightness", r.median, "B", 1,
                      "style 0's median luxel, Quake brightness (128: a texture at full colour)");
            snprintf(ref, sizeof ref, "%s/tests/data/bsp/E1M1-edited-ents.ericw-direct.bsp", B->o.scenes_dir);
            bench_row(B, "other_tool_direct_median", blight_file_median(ref), "B", 1,
                      "the other tool's light (direct only) on the same file: for reference, not a truth");
            snprintf(ref, sizeof ref, "%s/tests/data/bsp/E1M1-edited-ents.ericw-bounce.bsp", B->o.scenes_dir);
            bench_row(B, "other_tool_bounce_median", blight_file_median(ref), "B", 1,
                      "the other tool's light -bounce: for reference, not a truth");
        }
    }
}
