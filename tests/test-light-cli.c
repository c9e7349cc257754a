/*
 * test-light-cli.c - `radbake light` end to end, as a mapper's build runs
 * it: in place after qbsp and vis, or to -o; the file it leaves must be the
 * input with new lighting (every other lump's bytes as read, the entities
 * only gaining styles), each lit face's maps inside the lump, the .lit in
 * QLIT v1 layout at three times the lump; bad input fails with the file
 * named and leaves it untouched; bad usage exits 2. In SERVICE_TEST_SRC:
 * it runs build/radbake.
 */
#include "bspfile.h"
#include "engine.h"
#include "fixtures.h"
#include "test.h"

#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <unistd.h>

#define LCT_BOX "tests/data/bsp/deprecated_light_near_wall.unlit.bsp"
#define LCT_BOUNCE "tests/data/bsp/q1_light_bounce_noshadow.unlit.bsp"

static void lct_copy(const char *from, const char *to)
{
    size_t n = 0;
    char *d = fx_slurp(from, &n);
    ASSERT(d);
    FILE *f = fopen(to, "wb");
    ASSERT(f && fwrite(d, 1, n, f) == n && fclose(f) == 0);
    free(d);
}

static bspfile_t *lct_load(const char *path)
{
    bspfile_t *f = NULL;
    rb_err_t err = {{0}};
    if (bspfile_load(path, &f, &err) != 0)
        fprintf(stderr, "%s\n", err.msg);
    ASSERT(f);
    return f;
}

/* Lump bytes of f by its directory (the standard lumps, in file order). */
static int lct_lumps(const bspfile_t *f, size_t ofs[], size_t len[], int max)
{
    const uint8_t *d = f->data;
    int n = f->format == BSPFILE_IBSP38 ? 19 : 15, at = f->format == BSPFILE_IBSP38 ? 8 : 4;
    ASSERT(n <= max);
    for (int i = 0; i < n; i++) {
        const uint8_t *p = d + at + 8 * i;
        ofs[i] = (size_t)(p[0] | p[1] << 8 | p[2] << 16 | (uint32_t)p[3] << 24);
        len[i] = (size_t)(p[4] | p[5] << 8 | p[6] << 16 | (uint32_t)p[7] << 24);
    }
    return n;
}

/* out is in with new lighting: lumps other than entities (0), faces and
 * lighting identical; face records identical but for styles and lightofs;
 * lit faces' maps inside the lump. */
static void lct_check_relit(const bspfile_t *in, const bspfile_t *out)
{
    size_t io[32], il[32], oo[32], ol[32];
    int n = lct_lumps(in, io, il, 32);
    ASSERT(lct_lumps(out, oo, ol, 32) == n);
    int q2 = in->format == BSPFILE_IBSP38;
    int faces = q2 ? 6 : 7, lighting = q2 ? 7 : 8;
    for (int i = 1; i < n; i++) {
        if (i == faces || i == lighting)
            continue;
        ASSERT(il[i] == ol[i]);
        ASSERT(memcmp(in->data + io[i], out->data + oo[i], il[i]) == 0);
    }
    ASSERT(il[faces] == ol[faces] && in->nfaces == out->nfaces);
    const int rec = 20; /* BSP29 and IBSP38 faces: styles at 12, lightofs at 16 */
    if (in->format == BSPFILE_BSP29 || q2)
        for (int k = 0; k < in->nfaces; k++) {
            ASSERT(memcmp(in->data + io[faces] + (size_t)k * rec, out->data + oo[faces] + (size_t)k * rec, 12) == 0);
        }
    int lit = 0;
    for (int k = 0; k < out->nfaces; k++) {
        const bspfile_face_t *F = &out->faces[k];
        if (F->lightofs < 0)
            continue;
        lit++;
        int ns = 0;
        while (ns < BSPFILE_MAX_STYLES && F->styles[ns] != BSPFILE_NO_STYLE)
            ns++;
        ASSERT(ns >= 1 && F->styles[0] == 0);
        int tm[2], ext[2];
        ASSERT(bspfile_face_extents(out, k, tm, ext, NULL) == 0);
        size_t need = (size_t)((ext[0] >> 4) + 1) * (size_t)((ext[1] >> 4) + 1) * (size_t)ns * (q2 ? 3 : 1);
        ASSERT((size_t)F->lightofs + need <= out->lightlen);
        ASSERT(bspfile_face_lit(out, k));
    }
    ASSERT(lit > 0);
    /* the entities: the input's, or the input's with styles added */
    ASSERT(out->entities_len >= in->entities_len);
}

TEST(light_cli_in_place_and_lit_file)
{
    const char *tmp = test_tmpdir();
    char bsp[4096], lit[4096], cmd[8192], *out = NULL;
    snprintf(bsp, sizeof bsp, "%s/box.bsp", tmp);
    snprintf(lit, sizeof lit, "%s/box.lit", tmp);
    lct_copy(LCT_BOX, bsp);
    snprintf(cmd, sizeof cmd, "%s light '%s' --threads 2", test_bin("radbake"), bsp);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    ASSERT(strstr(out, "radbake light: wrote"));
    free(out);
    bspfile_t *in = lct_load(LCT_BOX), *got = lct_load(bsp);
    lct_check_relit(in, got);
    size_t n = 0;
    char *l = fx_slurp(lit, &n);
    ASSERT(l && n == 8 + 3 * got->lightlen);
    ASSERT(!memcmp(l, "QLIT", 4) && l[4] == 1 && l[5] == 0 && l[6] == 0 && l[7] == 0);
    /* a white light: each luxel's three channels equal its grey byte */
    for (size_t i = 0; i < got->lightlen; i++)
        ASSERT((uint8_t)l[8 + 3 * i] == got->lighting[i] && (uint8_t)l[9 + 3 * i] == got->lighting[i]);
    free(l);
    bspfile_free(in);
    bspfile_free(got);
}

TEST(light_cli_output_leaves_input_and_bspx)
{
    const char *tmp = test_tmpdir();
    char src[4096], dst[4096], cmd[16384], *out = NULL;
    snprintf(src, sizeof src, "%s/in.bsp", tmp);
    snprintf(dst, sizeof dst, "%s/out.bsp", tmp);
    lct_copy(LCT_BOUNCE, src);
    snprintf(cmd, sizeof cmd, "%s light '%s' -o '%s' --bspx --no-lit --threads 2 -q", test_bin("radbake"), src, dst);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    free(out);
    size_t a = 0, b = 0;
    char *x = fx_slurp(src, &a), *y = fx_slurp(LCT_BOUNCE, &b);
    ASSERT(a == b && !memcmp(x, y, a)); /* the input untouched */
    free(x);
    free(y);
    char lit[4096];
    snprintf(lit, sizeof lit, "%s/out.lit", tmp);
    ASSERT(access(lit, F_OK) != 0); /* --no-lit */
    bspfile_t *in = lct_load(LCT_BOUNCE), *got = lct_load(dst);
    lct_check_relit(in, got);
    int rgb = -1, hdr = -1;
    for (int i = 0; i < got->nbspx; i++) {
        if (!strcmp(got->bspx[i].name, "RGBLIGHTING"))
            rgb = i;
        if (!strcmp(got->bspx[i].name, "LIGHTING_E5BGR9"))
            hdr = i;
    }
    ASSERT(rgb >= 0 && hdr >= 0);
    ASSERT(got->bspx[rgb].len == 3 * got->lightlen && got->bspx[hdr].len == 4 * got->lightlen);
    /* HDR against the bytes: decoded (2^(e-24) m; 1.0 the identity, byte 128) within rounding */
    const uint8_t *h = got->data + got->bspx[hdr].offset;
    for (size_t i = 0; i < got->lightlen; i++) {
        uint32_t p = (uint32_t)h[4 * i] | (uint32_t)h[4 * i + 1] << 8 | (uint32_t)h[4 * i + 2] << 16 |
                     (uint32_t)h[4 * i + 3] << 24;
        double v = (double)(p & 511) * ldexp(1.0, (int)(p >> 27) - 24) * 128;
        if (got->lighting[i] < 255)
            ASSERT(fabs(v - got->lighting[i]) <= 1.0 + got->lighting[i] / 200.0);
    }
    bspfile_free(in);
    bspfile_free(got);
}

TEST(light_cli_bad_input_named_and_untouched)
{
    const char *tmp = test_tmpdir();
    char bsp[4096], cmd[8192], *out = NULL;
    snprintf(bsp, sizeof bsp, "%s/trunc.bsp", tmp);
    size_t n = 0;
    char *d = fx_slurp(LCT_BOX, &n);
    FILE *f = fopen(bsp, "wb");
    ASSERT(f && fwrite(d, 1, n / 2, f) == n / 2 && fclose(f) == 0);
    snprintf(cmd, sizeof cmd, "%s light '%s'", test_bin("radbake"), bsp);
    int rc = test_run(cmd, &out);
    ASSERT(rc == 1);
    ASSERT(strstr(out, "trunc.bsp") && strstr(out, "lump"));
    free(out);
    size_t m = 0;
    char *e = fx_slurp(bsp, &m);
    ASSERT(m == n / 2 && !memcmp(d, e, m));
    free(e);
    free(d);
    /* usage */
    snprintf(cmd, sizeof cmd, "%s light", test_bin("radbake"));
    ASSERT(test_run(cmd, &out) == 2);
    free(out);
    snprintf(cmd, sizeof cmd, "%s light '%s' --extra 9", test_bin("radbake"), bsp);
    ASSERT(test_run(cmd, &out) == 2);
    free(out);
    snprintf(cmd, sizeof cmd, "%s light '%s/none.bsp'", test_bin("radbake"), tmp);
    ASSERT(test_run(cmd, &out) == 1);
    ASSERT(strstr(out, "none.bsp"));
    free(out);
}

/* f's entities with "_color" "255 0 0" in every light, written to path. */
static void lct_red_lights(const char *src, const char *path)
{
    bspfile_t *f = lct_load(src);
    const char *key = "\"classname\" \"light\"";
    size_t kl = strlen(key), n = f->entities_len, len = 0;
    char *e = rb_malloc(2 * n + 64);
    for (size_t i = 0; i < n;) {
        if (!strncmp(f->entities + i, key, kl)) {
            memcpy(e + len, key, kl);
            len += kl;
            i += kl;
            len += (size_t)sprintf(e + len, "\n\"_color\" \"255 0 0\"");
            continue;
        }
        e[len++] = f->entities[i++];
    }
    e[len] = 0;
    bspfile_out_t o = {.entities = e, .lighting = f->lighting, .lightlen = f->lightlen};
    rb_err_t err = {{0}};
    ASSERT(bspfile_write(f, &o, path, &err) == 0);
    free(e);
    bspfile_free(f);
}

/* A real engine loads what `radbake light` wrote and draws its light
 * (engine.h: lit against unlit differ, light pools, the .lit's colour
 * used); a level whose light is red comes out red through the .lit and
 * grey through the LIGHTING lump alone. */
TEST(light_cli_engine_draws_radbake_light)
{
    char why[1024];
    if (!engine_available(why, sizeof why)) {
        printf("skipped: %s\n", why);
        return;
    }
    const char *tmp = test_tmpdir();
    char bsp[4096], lit[4096], red[4096], redlit[4096], cmd[16384], *out = NULL;
    snprintf(bsp, sizeof bsp, "%s/lit.bsp", tmp);
    snprintf(lit, sizeof lit, "%s/lit.lit", tmp);
    snprintf(red, sizeof red, "%s/red.bsp", tmp);
    snprintf(redlit, sizeof redlit, "%s/red.lit", tmp);
    lct_copy(LCT_BOUNCE, bsp);
    lct_red_lights(LCT_BOUNCE, red);
    snprintf(cmd, sizeof cmd, "%s light '%s' --threads 2 -q && %s light '%s' --threads 2 -q", test_bin("radbake"), bsp,
             test_bin("radbake"), red);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    free(out);
    rc = engine_check_lit_level(bsp, lit, LCT_BOUNCE, why, sizeof why);
    if (rc != 0)
        fprintf(stderr, "%s\n", why);
    ASSERT(rc == 0);
    image_t *unlit = NULL, *shot = NULL, *grey = NULL;
    ASSERT(engine_shot(LCT_BOUNCE, NULL, NULL, &unlit, why, sizeof why) == 0);
    ASSERT(engine_shot(red, redlit, NULL, &shot, why, sizeof why) == 0 && !*why);
    ASSERT(engine_shot(red, NULL, NULL, &grey, why, sizeof why) == 0);
    double c[3], g[3];
    engine_light_colour(shot, unlit, c);
    engine_light_colour(grey, unlit, g);
    printf("red light through the .lit: %.3f %.3f %.3f; without it: %.3f %.3f %.3f\n", c[0], c[1], c[2], g[0], g[1],
           g[2]);
    ASSERT(c[0] > 4 * c[1] && c[0] > 4 * c[2]); /* the .lit's red */
    ASSERT(fabs(g[0] - g[1]) < 0.02 * g[0] + 1e-3 && fabs(g[1] - g[2]) < 0.02 * g[0] + 1e-3); /* the lump's grey */
    image_free(unlit);
    image_free(shot);
    image_free(grey);
    /* With decoupled maps (--luxel-size 8) after the standard ones, an
     * engine that does not read DECOUPLED_LM draws the standard grid: the
     * same shot, the longer .lit accepted. */
    char dec[4096], declit[4096];
    snprintf(dec, sizeof dec, "%s/dec.bsp", tmp);
    snprintf(declit, sizeof declit, "%s/dec.lit", tmp);
    lct_copy(LCT_BOUNCE, dec);
    snprintf(cmd, sizeof cmd, "%s light '%s' --threads 2 -q --luxel-size 8", test_bin("radbake"), dec);
    ASSERT(test_run(cmd, &out) == 0);
    free(out);
    image_t *a = NULL, *b = NULL;
    ASSERT(engine_shot(bsp, lit, NULL, &a, why, sizeof why) == 0 && !*why);
    ASSERT(engine_shot(dec, declit, NULL, &b, why, sizeof why) == 0 && !*why);
    ASSERT(a->w == b->w && a->h == b->h && !memcmp(a->px, b->px, (size_t)a->w * a->h * 3 * sizeof *a->px));
    image_free(a);
    image_free(b);
}

TEST(light_cli_dirt_darkens_and_checks_its_values)
{
    const char *tmp = test_tmpdir();
    char a[4096], b[4096], cmd[16384], *out = NULL;
    snprintf(a, sizeof a, "%s/plain.bsp", tmp);
    snprintf(b, sizeof b, "%s/dirt.bsp", tmp);
    snprintf(cmd, sizeof cmd, "%s light '%s' -o '%s' --no-bounce --no-lit --threads 2 -q", test_bin("radbake"),
             LCT_BOX, a);
    ASSERT(test_run(cmd, &out) == 0);
    free(out);
    snprintf(cmd, sizeof cmd, "%s light '%s' -o '%s' --no-bounce --no-lit --threads 2 -q --dirt --dirt-depth 64 "
             "--dirt-scale 1.5 --dirt-gain 0.8 --dirt-angle 80", test_bin("radbake"), LCT_BOX, b);
    int rc = test_run(cmd, &out);
    if (rc != 0)
        fprintf(stderr, "%s\n", out ? out : "");
    ASSERT(rc == 0);
    free(out);
    bspfile_t *p = lct_load(a), *d = lct_load(b);
    ASSERT(p->lightlen == d->lightlen);
    long darker = 0, brighter = 0;
    for (size_t i = 0; i < p->lightlen; i++) {
        darker += d->lighting[i] < p->lighting[i];
        brighter += d->lighting[i] > p->lighting[i];
    }
    ASSERT(darker > 100 && brighter == 0); /* dirt only ever takes light away */
    bspfile_free(p);
    bspfile_free(d);
    snprintf(cmd, sizeof cmd, "%s light '%s' -o '%s' --dirt-angle 91", test_bin("radbake"), LCT_BOX, b);
    ASSERT(test_run(cmd, &out) == 2);
    free(out);
}

/* The space a lit file gives face k's maps: from its offset to the next
 * face's (the other tool packs faces in order, each rounded up to 4). */
static size_t lct_space(const bspfile_t *f, int k)
{
    size_t next = f->lightlen;
    for (int j = 0; j < f->nfaces; j++)
        if (f->faces[j].lightofs > f->faces[k].lightofs && (size_t)f->faces[j].lightofs < next)
            next = (size_t)f->faces[j].lightofs;
    return next - (size_t)f->faces[k].lightofs;
}

/* Every bundled level through `radbake light` (direct light only: the
 * layout does not depend on the bounce): each face both tools light gets
 * the lightmap size the other tool gave it (its space holds our luxels
 * for its styles, to its rounding up to 4), the rest of the file as read,
 * the .lit three bytes per luxel. (The median brightness beside the other
 * tool's is the benchmark's: make bench.) */
TEST(light_cli_every_bundled_level)
{
    static const char *const names[] = {"E1M1-edited-ents", "deprecated_bouncecolorscaletest",
                                        "deprecated_light_near_wall", "deprecated_nobounce",
                                        "deprecated_testminlight", "q1_light_bounce_noshadow", "q1_sunlight",
                                        "q2_base1"};
    const char *tmp = test_tmpdir();
    for (size_t i = 0; i < RB_COUNTOF(names); i++) {
        char src[4096], dst[4096], lit[4096], ref[4096], cmd[16384], *out = NULL;
        snprintf(src, sizeof src, "tests/data/bsp/%s.unlit.bsp", names[i]);
        snprintf(dst, sizeof dst, "%s/%s.bsp", tmp, names[i]);
        snprintf(lit, sizeof lit, "%s/%s.lit", tmp, names[i]);
        int q2 = !strncmp(names[i], "q2_", 3);
        snprintf(ref, sizeof ref, "tests/data/bsp/%s.%s.bsp", names[i], q2 ? "ericw-bounce" : "ericw-direct");
        snprintf(cmd, sizeof cmd, "%s light '%s' -o '%s' --no-bounce --gather off --threads 2", test_bin("radbake"),
                 src, dst);
        int rc = test_run(cmd, &out);
        if (rc != 0)
            fprintf(stderr, "%s: %s\n", names[i], out ? out : "");
        ASSERT(rc == 0);
        bspfile_t *in = lct_load(src), *got = lct_load(dst), *other = fx_load_lit_ref(ref);
        /* A .bsp has no lines: its warnings name faces of the faces lump,
         * and a pair said to overlap lies on one plane. */
        const char *w = strstr(out, ".unlit.bsp: face ");
        ASSERT(!strstr(out, ".unlit.bsp:1") && !strstr(out, ".unlit.bsp:2") && !strstr(out, ".unlit.bsp:3"));
        /* Faces whose points only round off a straight edge (E1M1 has 14,
         * bouncecolorscaletest 2) are split without a warning: qbsp made
         * them convex and the mapper has nothing to mend. */
        if (!q2)
            ASSERT(!strstr(out, "non-convex face split"));
        if (!strcmp(names[i], "E1M1-edited-ents")) {
            ASSERT(w);
            const char *ov = strstr(out, "face overlaps coplanar face ");
            ASSERT(ov);
            const char *line = ov;
            while (line > out && line[-1] != '\n')
                line--;
            const char *at = strstr(line, ".unlit.bsp: face ");
            ASSERT(at && at < ov);
            int fa = atoi(at + strlen(".unlit.bsp: face ")), fb = atoi(ov + strlen("face overlaps coplanar face "));
            ASSERT(fa >= 0 && fa < in->nfaces && fb >= 0 && fb < in->nfaces && fa != fb);
            ASSERT_EQ(in->faces[fa].plane, in->faces[fb].plane);
        }
        free(out);
        lct_check_relit(in, got);
        int both = 0;
        for (int k = 0; k < got->nfaces; k++) {
            if (got->faces[k].lightofs < 0 || other->faces[k].lightofs < 0)
                continue;
            int tm[2], ext[2];
            ASSERT(bspfile_face_extents(got, k, tm, ext, NULL) == 0);
            int ns = 0;
            while (ns < BSPFILE_MAX_STYLES && other->faces[k].styles[ns] != BSPFILE_NO_STYLE)
                ns++;
            size_t ours = (size_t)((ext[0] >> 4) + 1) * (size_t)((ext[1] >> 4) + 1) * (size_t)ns * (q2 ? 3 : 1);
            size_t theirs = lct_space(other, k);
            if (!(ours <= theirs && theirs < ours + 4 * (q2 ? 3 : 1)))
                fprintf(stderr, "%s face %d: %zu luxel bytes, the other tool's space %zu\n", names[i], k, ours, theirs);
            ASSERT(ours <= theirs && theirs < ours + 4 * (q2 ? 3 : 1));
            both++;
        }
        ASSERT(both > 0);
        if (!q2) {
            size_t n = 0;
            char *l = fx_slurp(lit, &n);
            ASSERT(l && n == 8 + 3 * got->lightlen && !memcmp(l, "QLIT", 4));
            free(l);
        }
        bspfile_free(in);
        bspfile_free(got);
        bspfile_free(other);
    }
}

/* Run `radbake ARGS` and expect exit status want (the output shown if not). */
static char *lct_radbake(int want, const char *fmt, ...) __attribute__((format(printf, 2, 3)));
static char *lct_radbake(int want, const char *fmt, ...)
{
    char args[12000], cmd[16384], *out = NULL;
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(args, sizeof args, fmt, ap);
    va_end(ap);
    snprintf(cmd, sizeof cmd, "%s %s", test_bin("radbake"), args);
    int rc = test_run(cmd, &out);
    if (rc != want)
        fprintf(stderr, "%s: exit %d, wanted %d\n%s\n", cmd, rc, want, out ? out : "");
    ASSERT_EQ(rc, want);
    return out;
}

static int lct_same(const char *a, const char *b)
{
    size_t na = 0, nb = 0;
    char *x = fx_slurp(a, &na), *y = fx_slurp(b, &nb);
    int same = x && y && na == nb && !memcmp(x, y, na);
    free(x);
    free(y);
    return same;
}

/* The light step's options through the service: `radbake bake LEVEL.bsp
 * --workers 2` (an embedded coordinator, two workers, the packed job and
 * the params text) with radbake light's flags writes the bytes `radbake
 * light` writes with the same flags on this machine alone. Three sets: the
 * output side with --physical (--minlight, --bspx, --no-lit: no .lit,
 * the BSPX lumps, a floor every luxel is at), the rest of the prepare
 * side (--bounce-scale, --dirt and its values) with a .lit, and the solve
 * (--no-overshoot: the plain solve; both overshoot by default). Each
 * differs from the level lit with the defaults, so no option was dropped
 * on the way. */
TEST(light_cli_service_options_match_light)
{
    const char *tmp = test_tmpdir();
    static const char *const sets[] = {"--physical --minlight 16 --bspx --no-lit",
                                       "--bounce-scale 1.5 --dirt --dirt-depth 96 --dirt-scale 1.5 "
                                       "--dirt-gain 0.75 --dirt-angle 60",
                                       "--no-overshoot"};
    char def[4096], src[4096];
    snprintf(def, sizeof def, "%s/default.bsp", tmp);
    snprintf(src, sizeof src, "%s/q1.bsp", tmp);
    lct_copy(LCT_BOUNCE, def);
    lct_copy(LCT_BOUNCE, src);
    free(lct_radbake(0, "light '%s' --threads 2 -q", def));
    for (int k = 0; k < (int)RB_COUNTOF(sets); k++) {
        char ref[4096], dir[4096], got[4200], lit[4200], reflit[4200];
        snprintf(ref, sizeof ref, "%s/ref%d.bsp", tmp, k);
        snprintf(dir, sizeof dir, "%s/out%d", tmp, k);
        snprintf(got, sizeof got, "%s/q1.bsp", dir);
        snprintf(lit, sizeof lit, "%s/q1.lit", dir);
        snprintf(reflit, sizeof reflit, "%s/ref%d.lit", tmp, k);
        lct_copy(LCT_BOUNCE, ref);
        free(lct_radbake(0, "light '%s' %s --threads 2 -q", ref, sets[k]));
        free(lct_radbake(0, "bake '%s' -o '%s' --workers 2 %s --quiet", src, dir, sets[k]));
        ASSERT(lct_same(ref, got));
        ASSERT(!lct_same(def, got));
        if (k == 0) {
            ASSERT(access(reflit, F_OK) != 0 && access(lit, F_OK) != 0);
            bspfile_t *f = lct_load(got);
            int rgb = 0, hdr = 0;
            for (int i = 0; i < f->nbspx; i++) {
                rgb |= !strcmp(f->bspx[i].name, "RGBLIGHTING");
                hdr |= !strcmp(f->bspx[i].name, "LIGHTING_E5BGR9");
            }
            ASSERT(rgb && hdr);
            for (size_t i = 0; i < f->lightlen; i++)
                ASSERT(f->lighting[i] >= 16);
            bspfile_free(f);
        } else {
            ASSERT(lct_same(reflit, lit));
        }
    }
}

/* They are a compiled level's: on an OBJ or a .map, bake and submit
 * refuse them before anything runs (exit 2, the flag named), and a value
 * out of radbake light's bounds is a usage error too. */
TEST(light_cli_service_options_refused_elsewhere)
{
    const char *tmp = test_tmpdir();
    char *out = lct_radbake(2, "bake '%s' -o '%s/o' --minlight 16", test_path("scenes/cornell/CornellBox-Original.obj"), tmp);
    ASSERT(strstr(out, "--minlight is for a compiled level"));
    free(out);
    out = lct_radbake(2, "submit '%s/x.map' --physical", tmp);
    ASSERT(strstr(out, "--physical is for a compiled level"));
    free(out);
    static const char *const bad[] = {"--minlight 300", "--minlight -1", "--bounce-scale 0", "--bounce-scale 101",
                                      "--dirt-angle 0", "--dirt-depth 0", "--dirt-gain x", "--minlight"};
    for (size_t i = 0; i < RB_COUNTOF(bad); i++)
        free(lct_radbake(2, "bake '%s/q1.bsp' -o '%s/o' %s", tmp, tmp, bad[i]));
    char o[4200];
    snprintf(o, sizeof o, "%s/o", tmp);
    ASSERT(access(o, F_OK) != 0); /* refused before OUTDIR was made */
}
