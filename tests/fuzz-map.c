/*
 * fuzz-map.c - the .map loader under hostile input.
 *
 * Built with RB_FUZZ_LIBFUZZER (make fuzz-map) it is a libFuzzer target;
 * in the test suite it is TEST(map_corpus), which replays every file of
 * tests/corpus/map through the same function. Each input must load, or
 * fail with a "file:line:" message (or one naming a limit, a leak or an
 * empty level), and whatever loads must satisfy the scene's invariants:
 * finite points, polygons of >= 3 points with positive area, planar and
 * convex, finite lights.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "fuzzcheck.h"
#include "mapscene.h"
#include "scene.h"

static int fuzz_map_one(const uint8_t *data, size_t size, char *msg, size_t msgsz)
{
    scene_t *s = scene_new();
    rb_err_t err;
    err.msg[0] = 0;
    map_info_t info = {0};
    map_opts_t o = {.entities = (size & 1) != 0, .info = &info};
    int rc = map_load_mem(s, (const char *)data, size, "fuzz.map", &o, &err);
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
    map_info_free(&info);
    scene_free(s);
    return rc;
}

#ifdef RB_FUZZ_LIBFUZZER

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_map_one(data, size, NULL, 0);
    return 0;
}

#else

#include "test.h"

static void map_corpus_file(const char *name, const char *data, size_t len, void *ud)
{
    int *loaded = ud;
    char msg[256];
    int rc = fuzz_map_one((const uint8_t *)data, len, msg, sizeof msg);
    /* ok-* files parse (they may still leak or be empty); bad-* fail in
     * the parser with file:line */
    if (!strncmp(name, "bad-", 4)) {
        if (rc == 0 || (!test_has_file_line(msg) && !strstr(msg, "limit"))) {
            fprintf(stderr, "%s: rc %d, message '%s'\n", name, rc, msg);
            ASSERT(0);
        }
        return;
    }
    if (rc == 0) {
        (*loaded)++;
    } else if (!test_has_file_line(msg) && !strstr(msg, "no visible")) {
        fprintf(stderr, "%s: message without file:line: %s\n", name, msg);
        ASSERT(0);
    }
}

TEST(map_corpus)
{
    int loaded = 0;
    int files = test_corpus_each("tests/corpus/map", map_corpus_file, &loaded);
    ASSERT(files >= 25);
    ASSERT(loaded >= 8);
}

#endif
