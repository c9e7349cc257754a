/*
 * test-bake.c - the pipeline object (common/bake.h) and the sinks
 * (common/sink.h): a bake prepared a few phases at a time is the same as
 * one prepared at once, a done phase is never redone, the memory and the
 * directory sinks receive the same bytes in the same order, a failed write
 * leaves the directory as it was, and a failing phase keeps its code and
 * names the job's scene.
 */
#include "fixtures.h"
#include "test.h"

#include "bake.h"
#include "lightmap.h"
#include "sink.h"

#include <errno.h>
#include <malloc.h>
#include <stdlib.h>
#include <string.h>
#include <sys/stat.h>

#if defined(__SANITIZE_ADDRESS__)
#define RB_TEST_ASAN 1 /* its allocator is not glibc's: mallinfo2 counts nothing */
#else
#define RB_TEST_ASAN 0
#endif

/* A small closed room with a light: every phase has work to do. */
static scene_t *room(void)
{
    scene_t *s = fx_furnace_scene(v3(0, 0, 0), v3(0.6, 0.5, 0.4));
    ASSERT_EQ(scene_add_light(s, v3(0.6, 2.5, 0.7), v3(3, 3, 3)), 0);
    return s;
}

static rad_state_t *solve(bake_t *k, int max_iterations)
{
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.threads = 2;
    o.max_iterations = max_iterations;
    int why = bake_solve(k, st, &o, NULL, NULL);
    ASSERT(why == RAD_CONVERGED || why == RAD_MAX_ITERATIONS);
    return st;
}

TEST(bake_in_steps_equals_bake_at_once)
{
    bake_t *a = fx_bake(room(), 0, 1, BAKE_READY);
    bake_t *b = fx_bake(room(), 0, 1, BAKE_SCENE);
    ASSERT_EQ(b->done, BAKE_SCENE);
    ASSERT(b->bsp == NULL);
    rb_err_t err = {{0}};
    ASSERT_EQ(bake_prepare(b, BAKE_PVS, &err), 0);
    ASSERT_EQ(b->done, BAKE_PVS);
    ASSERT(b->pvs && !b->patches);
    const pvs_t *pvs = b->pvs;
    const bsp_t *bsp = b->bsp;
    ASSERT_EQ(bake_prepare(b, BAKE_READY, &err), 0);
    /* What was done stays: the same objects, not rebuilt. */
    ASSERT(b->pvs == pvs && b->bsp == bsp);
    ASSERT_EQ(bake_prepare(b, BAKE_READY, &err), 0);
    ASSERT(b->pvs == pvs && b->bsp == bsp);

    ASSERT_EQ(a->patches->n, b->patches->n);
    ASSERT_EQ(a->bsp->nleaves, b->bsp->nleaves);
    ASSERT_EQ(a->pvs->visible_pairs, b->pvs->visible_pairs);
    rad_state_t *sa = solve(a, 30), *sb = solve(b, 30);
    ASSERT(fx_same_state(sa, sb));
    /* A solve before the bake is ready is refused, not attempted. */
    bake_t *c = fx_bake(room(), 0, 1, BAKE_PATCHES);
    rad_opts_t o = rad_opts_default();
    ASSERT_EQ(bake_solve(c, sa, &o, NULL, NULL), RB_EINVAL);
    bake_free(c);
    rad_state_free(sa);
    rad_state_free(sb);
    bake_free(a);
    bake_free(b);
}

/* A memory sink's copy of every output, in put order. */
TEST(bake_sinks_get_the_same_bytes)
{
    bake_t *k = fx_bake(room(), -2, 1, BAKE_READY);
    rad_state_t *st = solve(k, 40);
    rad_opts_t ro = rad_opts_default();
    bake_out_opts_t oo = {.scene_label = "room", .rad = &ro, .width = 48, .height = 32, .threads = 2};
    sink_mem_t m;
    sink_mem_init(&m);
    rb_err_t err = {{0}};
    ASSERT_EQ(bake_write(k, st, RAD_MAX_ITERATIONS, &oo, &m.base, &err), 0);
    int n;
    const char *const *names = bake_output_names(&n);
    ASSERT_EQ(m.n, n);
    ASSERT(!strcmp(names[n - 1], "report.json"));
    for (int i = 0; i < n; i++)
        ASSERT(!strcmp(m.files[i].name, names[i]) && m.files[i].len > 0);

    const char *dir = test_tmpdir();
    ASSERT_EQ(bake_write_dir(k, st, RAD_MAX_ITERATIONS, &oo, dir, &err), 0);
    ASSERT_EQ(fx_count_entries(dir), n); /* the stage is gone */
    for (int i = 0; i < n; i++) {
        size_t len;
        char *b = fx_slurp(fx_tmp_path(names[i]), &len);
        const sink_file_t *f = sink_mem_find(&m, names[i]);
        ASSERT(f);
        if (strcmp(names[i], "report.json") == 0) {
            /* Times and peak memory differ run to run; the results do not. */
            const char *cut = "\"time\"";
            ASSERT(strstr(b, cut) && strstr(f->data, cut));
            ASSERT_EQ(strstr(b, cut) - b, strstr(f->data, cut) - (char *)f->data);
            ASSERT(memcmp(b, f->data, (size_t)(strstr(b, cut) - b)) == 0);
        } else {
            ASSERT_EQ(len, f->len);
            ASSERT(memcmp(b, f->data, len) == 0);
        }
        free(b);
    }
    sink_mem_clear(&m);
    ASSERT_EQ(m.n, 0);
    rad_state_free(st);
    bake_free(k);
}

/* A sink that fails at its k-th put, after handing the earlier ones on. */
typedef struct failing {
    sink_t base;
    sink_dir_t *dir;
    int left;
} failing_t;

static int failing_put(sink_t *s, const char *name, const void *data, size_t len, rb_err_t *err)
{
    failing_t *f = (failing_t *)s;
    if (f->left-- == 0)
        return rb_err_set(err, RB_EIO, "%s: the disk is full (injected)", name);
    return f->dir->base.put(&f->dir->base, name, data, len, err);
}

TEST(bake_failed_write_leaves_the_directory_as_it_was)
{
    bake_t *k = fx_bake(room(), -2, 0, BAKE_READY);
    rad_state_t *st = solve(k, 5);
    rad_opts_t ro = rad_opts_default();
    /* patch lighting: what is tested is the sink, eight writes of it */
    bake_out_opts_t oo = {.rad = &ro, .width = 32, .height = 24, .threads = 2, .lighting = BAKE_LIGHTING_PATCH};
    const char *dir = test_tmpdir();
    FILE *old = fopen(fx_tmp_path("patches.csv"), "w");
    ASSERT(old);
    fputs("an earlier bake's file\n", old);
    fclose(old);
    int n;
    bake_output_names(&n);
    for (int fail_at = 0; fail_at < n; fail_at++) {
        sink_dir_t d;
        rb_err_t err = {{0}};
        ASSERT_EQ(sink_dir_open(&d, dir, &err), 0);
        failing_t f = {{failing_put}, &d, fail_at};
        ASSERT_EQ(bake_write(k, st, RAD_MAX_ITERATIONS, &oo, &f.base, &err), RB_EIO);
        ASSERT(strstr(err.msg, "injected"));
        ASSERT_EQ(err.code, RB_EIO);
        sink_dir_abort(&d);
        /* Only the earlier file: nothing staged is left, nothing replaced. */
        ASSERT_EQ(fx_count_entries(dir), 1);
        char *b = fx_slurp(fx_tmp_path("patches.csv"), NULL);
        ASSERT(!strcmp(b, "an earlier bake's file\n"));
        free(b);
    }
    /* A directory that cannot be written: the error names it. */
    rb_err_t err = {{0}};
    ASSERT(bake_write_dir(k, st, RAD_MAX_ITERATIONS, &oo, fx_tmp_path("missing/dir"), &err) < 0);
    ASSERT(strstr(err.msg, "missing/dir"));
    rad_state_free(st);
    bake_free(k);
}

TEST(bake_job_errors_keep_code_and_name)
{
    /* No polygon survives: the scene phase fails with RB_EEMPTY, named. */
    const char *flat = "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n";
    job_input_t in = {.scene = flat, .scene_len = strlen(flat), .scene_name = "flat.obj",
                      .format = JOB_FORMAT_OBJ, .trace = TRACE_BSP, .threads = 1};
    rb_err_t err = {{0}};
    ASSERT(bake_open_job(&in, NULL, 0, &err) == NULL);
    ASSERT_EQ(err.code, RB_EEMPTY);
    ASSERT(!strncmp(err.msg, "flat.obj", 8));
    /* A corrupt cached PVS fails the PVS phase, named after the scene. */
    size_t len;
    char *obj = fx_slurp(test_path(FX_CORNELL), &len);
    in.scene = obj;
    in.scene_len = len;
    in.scene_name = "box.obj";
    static const char junk[] = "RBPVjunkjunkjunkjunk";
    ASSERT(bake_open_job(&in, junk, sizeof junk - 1, &err) == NULL);
    ASSERT_EQ(err.code, RB_EPARSE);
    ASSERT(!strncmp(err.msg, "box.obj: PVS", 12));
    free(obj);
}

/* ---- the preparation's memory budget ------------------------------------------- */

/* The room with 24 boxes strewn in it (fixed seed): a tree with splits, a
 * PVS with work, patches on many faces. */
static scene_t *cluttered(void)
{
    scene_t *s = room();
    fx_rng_t r = {0x5eed5eedULL};
    int m = s->polys[0].material;
    for (int i = 0; i < 24; i++) {
        vec3_t lo = v3(0.2 + 3.2 * fx_splitmix_unit(&r), 0.1 + 2.4 * fx_splitmix_unit(&r), 0.2 + 4.2 * fx_splitmix_unit(&r));
        double e = 0.1 + 0.3 * fx_splitmix_unit(&r);
        fx_box(s, lo, v3_add(lo, v3(e, e * 0.7, e * 1.3)), m, 0, 0);
    }
    return s;
}

static bake_t *budget_bake(size_t max_bytes, const volatile int *cancel, int *rc, rb_err_t *err)
{
    bake_opts_t o = {.trace = trace_default_backend(), .threads = 2, .max_bytes = max_bytes, .cancel = cancel};
    bake_t *k = bake_new(cluttered(), &o);
    *rc = bake_prepare(k, BAKE_READY, err);
    return k;
}

/* bake_memory counts what the preparation's structures hold, so a budget
 * is a bound on them: at any budget the preparation either holds no more
 * than it, or fails with RB_ELIMIT before or right after the phase that
 * passes it, saying so; with the estimates' slack (patches, PVS) a budget
 * of 1.5x what it holds always succeeds. Where glibc counts (not under
 * ASan, which has its own allocator), what bake_memory says is checked
 * against the heap's own count of what the preparation allocated. */
TEST(bake_memory_budget_bounds_the_preparation)
{
    int rc;
    rb_err_t err = {{0}};
    scene_t *probe = cluttered();
    size_t scene_bytes = scene_memory(probe);
    scene_free(probe);
#if !RB_TEST_ASAN
    struct mallinfo2 m0 = mallinfo2();
#endif
    bake_t *full = budget_bake(0, NULL, &rc, &err);
    ASSERT_EQ(rc, 0);
    size_t need = bake_memory(full);
#if !RB_TEST_ASAN
    struct mallinfo2 m1 = mallinfo2();
    double heap = (double)(m1.uordblks + m1.hblkhd) - (double)(m0.uordblks + m0.hblkhd);
    printf("  prepared: bake_memory %zu bytes, the heap grew by %.0f (%.2fx)\n", need, heap, need / heap);
    /* the tracer's and the threads' own bookkeeping is not counted: within 2x */
    ASSERT(need > heap * 0.5 && need < heap * 2.0);
#endif
    ASSERT(need > scene_bytes && full->patches->n > 1000);
    int seen_bsp = 0, seen_patch = 0, seen_after = 0;
    for (int i = 1; i <= 16; i++) {
        size_t budget = (size_t)((double)need * 1.6 * i / 16.0);
        bake_t *k = budget_bake(budget, NULL, &rc, &err);
        if (rc == 0) {
            ASSERT(bake_memory(k) <= budget);
            ASSERT_EQ(k->patches->n, full->patches->n);
        } else {
            ASSERT_EQ(rc, RB_ELIMIT);
            ASSERT(strstr(err.msg, "memory budget") != NULL);
            ASSERT(budget < need * 1.5);
            seen_bsp |= strstr(err.msg, "bsp: the tree outgrew") != NULL;
            seen_patch |= strstr(err.msg, "patches, past the") != NULL;
            seen_after |= strstr(err.msg, "phase, past its memory budget") != NULL;
        }
        bake_free(k);
    }
    /* the build, the patches' estimate and the checks between phases all
     * refused at some budget */
    ASSERT(seen_bsp && seen_patch && seen_after);
    bake_free(full);
}

/* A cancelled preparation stops inside the BSP build too, with nothing
 * left allocated (the sanitizer suite checks for leaks). */
TEST(bake_bsp_build_stops_when_cancelled)
{
    scene_t *s = cluttered();
    ASSERT_EQ(scene_finish(s, NULL), 0);
    volatile int stop = 1;
    bsp_opts_t bo = {.cancel = &stop};
    rb_err_t err = {{0}};
    ASSERT(bsp_build(s, &bo, &err) == NULL);
    ASSERT_EQ(err.code, RB_ECANCEL);
    stop = 0;
    bsp_t *b = bsp_build(s, &bo, &err);
    ASSERT(b && b->nleaves > 1);
    bsp_free(b);
    scene_free(s);
}

/* A luxel size the job chose that no atlas holds is refused while the job
 * prepares (not after its solve), with the smallest size that fits: the
 * charts' area at that size, at least the polygons' area over its square,
 * is within the quarter of the largest atlas that the default keeps to. */
TEST(bake_luxel_size_past_the_atlas_refused_in_preparation)
{
    bake_opts_t o = {.trace = trace_default_backend(), .threads = 2, .luxel_size = 1e-4};
    bake_t *k = bake_new(room(), &o);
    rb_err_t err = {{0}};
    ASSERT_EQ(bake_prepare(k, BAKE_READY, &err), RB_ELIMIT);
    ASSERT(k->done == BAKE_PVS); /* refused in the patch phase, before any patch */
    const char *at = strstr(err.msg, "the smallest luxel size that fits is about ");
    ASSERT(strstr(err.msg, "luxel size 0.0001: the lightmap's charts would take more than") && at);
    double fit = atof(at + strlen("the smallest luxel size that fits is about "));
    double area = 0;
    for (int i = 0; i < k->scene->npolys; i++)
        area += k->scene->polys[i].area;
    double budget = 0.25 * LIGHTMAP_MAX_SIZE * LIGHTMAP_MAX_SIZE;
    printf("  area %.1f: refused %g (%.3g texels), fits %g (%.3g)\n", area, 1e-4, area / 1e-8, fit,
           area / (fit * fit));
    ASSERT(area / 1e-8 > budget && fit > 1e-4 && area / (fit * fit) <= budget);
    bake_free(k);
    /* and at (about) that size it prepares */
    o.luxel_size = fit * 1.01;
    k = bake_new(room(), &o);
    ASSERT_EQ(bake_prepare(k, BAKE_READY, &err), 0);
    bake_free(k);
}
