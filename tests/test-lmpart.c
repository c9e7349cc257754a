/*
 * test-lmpart.c - the luxel phase in parts (common/lmpart.h): lit by
 * ranges of polygons in separate recorders (as workers would), carried as
 * bytes and copied in, the outputs are the bytes of the phase lit in one
 * piece, for a scene and for a compiled level, whether the coordinator
 * holds every part, lacks one, or was sent one whose chart sizes do not
 * fit; bytes that are not a part are refused, naming what is wrong.
 */
#include "fixtures.h"
#include "test.h"

#include "bake.h"
#include "bspfile.h"
#include "lmpart.h"
#include "qlight.h"
#include "sink.h"

#include <stdio.h>
#include <stdlib.h>
#include <string.h>

/* A closed room with a light and a block on its floor: every luxel kind,
 * nodes, self-gathers and edge texels evaluated on neighbours. */
static scene_t *lp_room(void)
{
    scene_t *s = fx_furnace_scene(v3(0, 0, 0), v3(0.6, 0.5, 0.4));
    fx_box(s, v3(0.3, 0, 0.3), v3(0.6, 0.4, 0.5), 0, 0, 0);
    ASSERT_EQ(scene_add_light(s, v3(0.6, 2.5, 0.7), v3(3, 3, 3)), 0);
    return s;
}

typedef struct lp_parts {
    int n, *first;
    void **bytes;
    size_t *len;
} lp_parts_t;

/* Every part of b's luxel phase, lit by `recorders` recorders taking
 * parts round robin (recorder r the parts k with k % recorders == r). */
static lp_parts_t lp_record(bake_t *b, const rad_state_t *st, const bake_out_opts_t *o, int recorders)
{
    lp_parts_t P = {0};
    P.n = bake_light_plan(b, o, &P.first);
    ASSERT(P.n >= 1 && P.first[0] == 0 && P.first[P.n] == b->scene->npolys);
    for (int k = 0; k < P.n; k++)
        ASSERT(P.first[k] < P.first[k + 1]); /* none empty */
    P.bytes = rb_calloc((size_t)P.n, sizeof *P.bytes);
    P.len = rb_calloc((size_t)P.n, sizeof *P.len);
    for (int r = 0; r < recorders; r++) {
        lmpart_t *p = lmpart_new(b->scene->npolys);
        for (int k = r; k < P.n; k += recorders)
            lmpart_want(p, P.first[k], P.first[k + 1]);
        bake_out_opts_t ro = *o;
        ro.part = p;
        rb_err_t err = {{0}};
        ASSERT_EQ(bake_light(b, st, &ro, &err), 0);
        for (int k = r; k < P.n; k += recorders)
            ASSERT_EQ(lmpart_take(p, P.first[k], P.first[k + 1], &P.bytes[k], &P.len[k], &err), 0);
        lmpart_free(p);
    }
    return P;
}

static void lp_parts_free(lp_parts_t *P)
{
    for (int k = 0; k < P->n; k++)
        free(P->bytes[k]);
    free(P->bytes);
    free(P->len);
    free(P->first);
}

/* The outputs written with o (o->part replaying, or none). */
static void lp_write(bake_t *b, const rad_state_t *st, const bake_out_opts_t *o, sink_mem_t *m)
{
    sink_mem_init(m);
    rb_err_t err = {{0}};
    int rc = bake_write(b, st, RAD_MAX_ITERATIONS, o, &m->base, &err);
    if (rc != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT_EQ(rc, 0);
}

/* a and b hold the same files with the same bytes; report.json up to its
 * times (which differ run to run), so its lighting counts too. */
static void lp_same(const sink_mem_t *a, const sink_mem_t *b)
{
    ASSERT_EQ(a->n, b->n);
    for (int i = 0; i < a->n; i++) {
        const sink_file_t *x = &a->files[i], *y = sink_mem_find(b, x->name);
        ASSERT(y);
        if (strcmp(x->name, "report.json") == 0) {
            const char *cut = "\"time\"", *cx = strstr(x->data, cut), *cy = strstr(y->data, cut);
            ASSERT(cx && cy && cx - (const char *)x->data == cy - (const char *)y->data);
            ASSERT(memcmp(x->data, y->data, (size_t)(cx - (const char *)x->data)) == 0);
            continue;
        }
        if (x->len != y->len || memcmp(x->data, y->data, x->len) != 0)
            fprintf(stderr, "lmpart: %s differs\n", x->name);
        ASSERT(x->len == y->len && memcmp(x->data, y->data, x->len) == 0);
    }
}

/* Replaying parts (all but `skip`, -1: all) into a fresh lmpart. */
static lmpart_t *lp_replay(const bake_t *b, const lp_parts_t *P, int skip)
{
    lmpart_t *p = lmpart_new(b->scene->npolys);
    for (int k = 0; k < P->n; k++) {
        if (k == skip)
            continue;
        rb_err_t err = {{0}};
        int rc = lmpart_put(p, P->first[k], P->first[k + 1], P->bytes[k], P->len[k], &err);
        if (rc != 0)
            fprintf(stderr, "%s\n", err.msg);
        ASSERT_EQ(rc, 0);
    }
    return p;
}

static rad_state_t *lp_solve(bake_t *k, int iterations)
{
    rad_state_t *st = rad_state_new(k->rs);
    rad_opts_t o = rad_opts_default();
    o.threads = 2;
    o.max_iterations = iterations;
    int why = bake_solve(k, st, &o, NULL, NULL);
    ASSERT(why == RAD_CONVERGED || why == RAD_MAX_ITERATIONS);
    return st;
}

TEST(lmpart_scene_from_parts_is_the_same_bits)
{
    bake_t *b = fx_bake(lp_room(), -2, 1, BAKE_READY);
    rad_state_t *st = lp_solve(b, 40);
    rad_opts_t ro = rad_opts_default();
    bake_out_opts_t o = {.scene_label = "room", .rad = &ro, .width = 32, .height = 24, .threads = 2,
                         .part_luxels = 300};
    sink_mem_t whole;
    lp_write(b, st, &o, &whole);

    lp_parts_t P = lp_record(b, st, &o, 3);
    ASSERT(P.n >= 4);
    /* every part: nothing lit here, every chart copied */
    lmpart_t *rp = lp_replay(b, &P, -1);
    bake_out_opts_t oo = o;
    oo.part = rp;
    sink_mem_t from;
    lp_write(b, st, &oo, &from);
    lp_same(&whole, &from);
    ASSERT(lmpart_copied(rp) > 0 && lmpart_refused(rp) == 0);
    sink_mem_clear(&from);
    lmpart_free(rp);

    /* one part missing: the coordinator lights it itself */
    rp = lp_replay(b, &P, 1);
    oo.part = rp;
    lp_write(b, st, &oo, &from);
    lp_same(&whole, &from);
    sink_mem_clear(&from);
    lmpart_free(rp);

    sink_mem_clear(&whole);
    lp_parts_free(&P);
    rad_state_free(st);
    bake_free(b);
}

TEST(lmpart_level_from_parts_is_the_same_bits)
{
    bspfile_t *f = NULL;
    rb_err_t err = {{0}};
    ASSERT_EQ(bspfile_load("tests/data/bsp/deprecated_light_near_wall.unlit.bsp", &f, &err), 0);
    qlight_opts_t qo = {0};
    scene_t *s = NULL;
    qlight_level_t *L = qlight_level_new(f, &qo, &s, &err);
    ASSERT(L && s);
    bake_opts_t bo = {.threads = 2};
    bake_t *b = bake_new_level(L, s, &bo);
    b->level_file = f; /* as a job's bake holds it */
    ASSERT_EQ(bake_prepare(b, BAKE_READY, &err), 0);
    rad_state_t *st = lp_solve(b, 60);
    rad_opts_t ro = rad_opts_default();
    bake_out_opts_t o = {.rad = &ro, .threads = 2, .part_luxels = 200, .bspx = 1};
    sink_mem_t whole;
    lp_write(b, st, &o, &whole);

    lp_parts_t P = lp_record(b, st, &o, 2);
    ASSERT(P.n >= 2);
    lmpart_t *rp = lp_replay(b, &P, -1);
    bake_out_opts_t oo = o;
    oo.part = rp;
    sink_mem_t from;
    lp_write(b, st, &oo, &from);
    lp_same(&whole, &from);
    ASSERT(lmpart_copied(rp) > 0);
    sink_mem_clear(&from);
    lmpart_free(rp);

    sink_mem_clear(&whole);
    lp_parts_free(&P);
    rad_state_free(st);
    bake_free(b); /* and f, the level's file */
}

/* Part 0's bytes with the little-endian u32 at off set to v. */
static void *lp_patched(const lp_parts_t *P, size_t off, uint32_t v)
{
    uint8_t *c = rb_malloc(P->len[0]);
    memcpy(c, P->bytes[0], P->len[0]);
    for (int i = 0; i < 4; i++)
        c[off + (size_t)i] = (uint8_t)(v >> (8 * i));
    return c;
}

TEST(lmpart_refuses_what_is_not_a_part)
{
    bake_t *b = fx_bake(lp_room(), -2, 1, BAKE_READY);
    rad_state_t *st = lp_solve(b, 20);
    rad_opts_t ro = rad_opts_default();
    bake_out_opts_t o = {.rad = &ro, .threads = 2, .part_luxels = 300, .width = 16, .height = 16};
    lp_parts_t P = lp_record(b, st, &o, 1);
    int f0 = P.first[0], e0 = P.first[1];
    lmpart_t *p = lmpart_new(b->scene->npolys);
    rb_err_t err = {{0}};
    /* truncated anywhere */
    for (size_t cut = 0; cut < P.len[0]; cut += 1 + P.len[0] / 97)
        ASSERT_EQ(lmpart_put(p, f0, e0, P.bytes[0], cut, &err), RB_EINVAL);
    /* a byte too many */
    uint8_t *longer = rb_malloc(P.len[0] + 1);
    memcpy(longer, P.bytes[0], P.len[0]);
    longer[P.len[0]] = 0;
    ASSERT_EQ(lmpart_put(p, f0, e0, longer, P.len[0] + 1, &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "after the last chart"));
    free(longer);
    /* another part's range */
    ASSERT_EQ(lmpart_put(p, P.first[1], P.first[2], P.bytes[0], P.len[0], &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "polygons"));
    /* header fields: version, pass count */
    void *c = lp_patched(&P, 4, 2);
    ASSERT_EQ(lmpart_put(p, f0, e0, c, P.len[0], &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "version"));
    free(c);
    c = lp_patched(&P, 16, LMPART_MAX_PASSES + 1);
    ASSERT_EQ(lmpart_put(p, f0, e0, c, P.len[0], &err), RB_EINVAL);
    free(c);
    /* the first chart: its polygon outside the part, its size zero; a NaN texel */
    size_t chart = 20 + 8; /* header, first pass's header */
    c = lp_patched(&P, chart, (uint32_t)e0);
    ASSERT_EQ(lmpart_put(p, f0, e0, c, P.len[0], &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "outside the part"));
    free(c);
    c = lp_patched(&P, chart + 4, 0);
    ASSERT_EQ(lmpart_put(p, f0, e0, c, P.len[0], &err), RB_EINVAL);
    free(c);
    uint32_t w = 0, h = 0;
    memcpy(&w, (uint8_t *)P.bytes[0] + chart + 4, 4);
    memcpy(&h, (uint8_t *)P.bytes[0] + chart + 8, 4);
    size_t texels = chart + 13 + 8 * LMPART_COUNTERS + (size_t)w * h;
    c = lp_patched(&P, texels, 0x7fc00000u); /* a quiet NaN */
    ASSERT_EQ(lmpart_put(p, f0, e0, c, P.len[0], &err), RB_EINVAL);
    ASSERT(strstr(err.msg, "not finite"));
    free(c);
    c = lp_patched(&P, texels, 0xbf800000u); /* -1 */
    ASSERT_EQ(lmpart_put(p, f0, e0, c, P.len[0], &err), RB_EINVAL);
    free(c);
    /* nothing of the refused was kept */
    ASSERT_EQ(lmpart_lights(p, 0, f0), 1);
    lmpart_free(p);

    /* A chart whose size is not the pass's (w and h swapped: the bytes
     * still parse) is lit here instead, to the same bits. */
    if (w != h) {
        sink_mem_t whole, from;
        lp_write(b, st, &o, &whole);
        lmpart_t *rp = lmpart_new(b->scene->npolys);
        void *sw = lp_patched(&P, chart + 4, h);
        uint8_t *swb = sw;
        for (int i = 0; i < 4; i++)
            swb[chart + 8 + (size_t)i] = (uint8_t)(w >> (8 * i));
        ASSERT_EQ(lmpart_put(rp, f0, e0, sw, P.len[0], &err), 0);
        free(sw);
        for (int k = 1; k < P.n; k++)
            ASSERT_EQ(lmpart_put(rp, P.first[k], P.first[k + 1], P.bytes[k], P.len[k], &err), 0);
        bake_out_opts_t oo = o;
        oo.part = rp;
        lp_write(b, st, &oo, &from);
        lp_same(&whole, &from);
        ASSERT(lmpart_refused(rp) >= 1);
        lmpart_free(rp);
        sink_mem_clear(&whole);
        sink_mem_clear(&from);
    }
    lp_parts_free(&P);
    rad_state_free(st);
    bake_free(b);
}

/* A part whose bytes hold one texel changed, still within every bound:
 * only lighting it again finds it (lmpart_same, what radbake-server
 * --verify does); dropped, it is lit by the writer, to the same bytes. An
 * honest part compares the same. */
TEST(lmpart_same_finds_a_plausible_lie)
{
    bake_t *b = fx_bake(lp_room(), -2, 1, BAKE_READY);
    rad_state_t *st = lp_solve(b, 20);
    rad_opts_t ro = rad_opts_default();
    bake_out_opts_t o = {.rad = &ro, .threads = 2, .part_luxels = 300, .width = 16, .height = 16};
    sink_mem_t whole;
    lp_write(b, st, &o, &whole);
    lp_parts_t P = lp_record(b, st, &o, 2);
    int f0 = P.first[0], e0 = P.first[1];
    /* the coordinator's own recording of part 0 */
    lmpart_t *mine = lmpart_new(b->scene->npolys);
    lmpart_want(mine, f0, e0);
    bake_out_opts_t mo = o;
    mo.part = mine;
    rb_err_t err = {{0}};
    ASSERT_EQ(bake_light(b, st, &mo, &err), 0);
    lmpart_t *honest = lp_replay(b, &P, -1);
    ASSERT(lmpart_same(mine, honest, f0, e0));
    lmpart_free(honest);
    /* the lie: the first chart's first atlas texel's red, 1.5x + 0.01 */
    size_t at = 20 + 8 + 13 + 8 * LMPART_COUNTERS;
    uint32_t w = 0, h = 0;
    memcpy(&w, (uint8_t *)P.bytes[0] + 28 + 4, 4);
    memcpy(&h, (uint8_t *)P.bytes[0] + 28 + 8, 4);
    at += (size_t)w * h;
    float v;
    memcpy(&v, (uint8_t *)P.bytes[0] + at, 4);
    v = v * 1.5f + 0.01f;
    memcpy((uint8_t *)P.bytes[0] + at, &v, 4);
    lmpart_t *rp = lp_replay(b, &P, -1); /* every bound holds: it is taken */
    ASSERT(!lmpart_same(mine, rp, f0, e0));
    ASSERT(lmpart_same(mine, rp, P.first[1], P.first[1])); /* an empty range is the same */
    lmpart_drop(rp, f0, e0);
    ASSERT_EQ(lmpart_lights(rp, 0, f0), 1);
    bake_out_opts_t oo = o;
    oo.part = rp;
    sink_mem_t from;
    lp_write(b, st, &oo, &from);
    lp_same(&whole, &from);
    sink_mem_clear(&from);
    sink_mem_clear(&whole);
    lmpart_free(rp);
    lmpart_free(mine);
    lp_parts_free(&P);
    rad_state_free(st);
    bake_free(b);
}
