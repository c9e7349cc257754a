/*
 * fuzz-obj.c - the OBJ loader under hostile input.
 *
 * Built with RB_FUZZ_LIBFUZZER (make fuzz) it is a libFuzzer target; in the
 * test suite it is TEST(obj_corpus), which replays every file of
 * tests/corpus/obj through the same function. Either way each input must
 * load, or fail with a "file:line:" message (or one naming a limit), and
 * whatever loads must satisfy the scene's invariants: finite points,
 * polygons of >= 3 points with positive area, planar and convex.
 */
#include <assert.h>
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fuzzcheck.h"
#include "obj.h"
#include "scene.h"

/* Load one input; returns the loader's result, its message in msg. */
static int fuzz_obj_one(const uint8_t *data, size_t size, char *msg, size_t msgsz)
{
    scene_t *s = scene_new();
    rb_err_t err;
    err.msg[0] = 0;
    int rc = obj_load_mem(s, (const char *)data, size, "fuzz.obj", NULL, &err);
    if (rc == 0) {
        rb_err_t ferr;
        int frc = scene_finish(s, &ferr);
        if (frc != 0 && frc != RB_EEMPTY)
            abort();
        fuzz_check_scene(s);
    } else if (!err.msg[0]) {
        abort(); /* a failure must say why */
    }
    if (msg)
        snprintf(msg, msgsz, "%s", err.msg);
    scene_free(s);
    return rc;
}

#ifdef RB_FUZZ_LIBFUZZER

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_obj_one(data, size, NULL, 0);
    return 0;
}

#else

#include "test.h"

static void obj_corpus_file(const char *name, const char *data, size_t len, void *ud)
{
    int *loaded = ud;
    char msg[256];
    if (fuzz_obj_one((const uint8_t *)data, len, msg, sizeof msg) == 0) {
        (*loaded)++;
    } else if (!test_has_file_line(msg) && !strstr(msg, "limit")) {
        fprintf(stderr, "%s: message without file:line: %s\n", name, msg);
        ASSERT(0);
    }
}

TEST(obj_corpus)
{
    int loaded = 0;
    int files = test_corpus_each("tests/corpus/obj", obj_corpus_file, &loaded);
    ASSERT(files >= 25);
    ASSERT(loaded > 0 && loaded < files);
}

#endif
