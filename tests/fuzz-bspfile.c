/*
 * fuzz-bspfile.c - the .bsp reader under hostile input.
 *
 * Built with RB_FUZZ_LIBFUZZER (make fuzz-bsp) it is a libFuzzer target;
 * in the test suite it is TEST(bspfile_corpus), which replays every file
 * of tests/corpus/bsp through the same function. Each input must parse,
 * or fail with a message that starts with the file's name; whatever
 * parses must satisfy what bspfile.h promises: every face's points are
 * finite, its extents compute without undefined behaviour (UBSan watches
 * the float-to-int conversions), every leaf's and cluster's PVS row
 * decompresses without reading past the lump or writing past the row (an
 * exact-size buffer, so ASan sees a byte too many), point_leaf ends, and
 * the file written back with its own lighting parses again.
 */
#include <stdint.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>

#include "bspfile.h"

static void fuzz_bsp_check(const bspfile_t *f)
{
    vec3_t pts[64];
    for (int i = 0; i < f->nfaces; i++) {
        int n = bspfile_face_points(f, i, pts, 64);
        for (int k = 0; k < n; k++)
            if (!v3_finite(pts[k]))
                abort();
        int mins[2], ext[2];
        if (bspfile_face_extents(f, i, mins, ext, NULL) == 0 && (ext[0] < 0 || ext[1] < 0 || mins[0] % 16))
            abort();
        (void)bspfile_face_lit(f, i);
    }
    int rb = bspfile_pvs_row_bytes(f);
    if (rb < 0)
        abort();
    uint8_t *row = malloc((size_t)rb + (rb == 0));
    for (int l = 0; l < f->nleafs; l++) {
        int rc = bspfile_leaf_pvs(f, l, row, rb);
        if (rc != 0 && rc != RB_EPARSE && rc != RB_EINVAL)
            abort();
    }
    for (int c = -1; c <= f->nclusters && f->format == BSPFILE_IBSP38; c++)
        (void)bspfile_cluster_pvs(f, c, row, rb);
    free(row);
    for (int i = 0; i < f->nverts && i < 64; i++) {
        int l = bspfile_point_leaf(f, f->verts[i]);
        if (l < -1 || l >= f->nleafs)
            abort();
    }
    if (f->entities[f->entities_len] != 0)
        abort();
    for (int i = 0; i < f->nbspx; i++)
        if (f->bspx[i].offset + f->bspx[i].len > f->len)
            abort();
    /* written back as read, it parses again to the same faces */
    bspfile_out_t o = {.lighting = f->lighting, .lightlen = f->lightlen};
    uint8_t *buf;
    size_t len;
    rb_err_t err;
    int rc = bspfile_write_mem(f, &o, &buf, &len, &err);
    if (rc == 0) {
        bspfile_t *g;
        if (bspfile_parse(buf, len, "again.bsp", &g, &err) != 0)
            abort();
        if (g->nfaces != f->nfaces || g->nbspx != f->nbspx || memcmp(g->faces, f->faces, sizeof *f->faces * (size_t)f->nfaces))
            abort();
        bspfile_free(g);
        free(buf);
    } else if (rc != RB_EINVAL && rc != RB_ELIMIT) {
        abort();
    }
}

static int fuzz_bsp_one(const uint8_t *data, size_t size, char *msg, size_t msgsz)
{
    bspfile_t *f;
    rb_err_t err;
    err.msg[0] = 0;
    int rc = bspfile_parse(data, size, "fuzz.bsp", &f, &err);
    if (rc == 0) {
        fuzz_bsp_check(f);
        bspfile_free(f);
    } else if (strncmp(err.msg, "fuzz.bsp: ", 10) || f != NULL) {
        abort(); /* a failure must say which file and why */
    }
    if (msg)
        snprintf(msg, msgsz, "%s", err.msg);
    return rc;
}

#ifdef RB_FUZZ_LIBFUZZER

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size);

int LLVMFuzzerTestOneInput(const uint8_t *data, size_t size)
{
    fuzz_bsp_one(data, size, NULL, 0);
    return 0;
}

#else

#include "test.h"

static void bsp_corpus_file(const char *name, const char *data, size_t len, void *ud)
{
    int *parsed = ud;
    char msg[256];
    /* an exact-size copy: the runner's buffer has a NUL after the bytes */
    uint8_t *copy = malloc(len ? len : 1);
    memcpy(copy, data, len);
    int rc = fuzz_bsp_one(copy, len, msg, sizeof msg);
    free(copy);
    /* ok-* files parse; bad-* fail, naming the file */
    if (!strncmp(name, "bad-", 4)) {
        if (rc == 0) {
            fprintf(stderr, "%s: parsed\n", name);
            ASSERT(0);
        }
        return;
    }
    if (!strncmp(name, "ok-", 3) && rc != 0) {
        fprintf(stderr, "%s: %s\n", name, msg);
        ASSERT(0);
    }
    *parsed += rc == 0;
}

TEST(bspfile_corpus)
{
    int parsed = 0;
    int files = test_corpus_each("tests/corpus/bsp", bsp_corpus_file, &parsed);
    ASSERT(files >= 30);
    ASSERT(parsed >= 6);
}

#endif
