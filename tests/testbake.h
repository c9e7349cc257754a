/*
 * testbake.h - the tests' way into the pipeline: a bake of a scene built
 * in code, prepared up to a phase through bake_prepare (common/bake.h),
 * never by calling the phases one by one.
 */
#ifndef RB_TESTBAKE_H
#define RB_TESTBAKE_H

#include "bake.h"
#include "test.h"

/* A bake of s (taken: bake_free frees it) prepared up to `until`, or the
 * test fails with the error. size > 0: the patch size; size <= 0: -size
 * times the default (0: the default). The PVS (2 threads) when with_pvs;
 * the default tracer. */
static inline bake_t *test_bake(scene_t *s, double size, int with_pvs, bake_phase_t until)
{
    bake_opts_t o = {
        .patch_size = size > 0 ? size : 0,
        .patch_scale = size < 0 ? -size : 1,
        .no_pvs = !with_pvs,
        .trace = trace_default_backend(),
        .threads = 2,
    };
    bake_t *k = bake_new(s, &o);
    rb_err_t err = {{0}};
    if (bake_prepare(k, until, &err) < 0) {
        fprintf(stderr, "%s\n", err.msg);
        ASSERT(0);
    }
    return k;
}

#endif
