/*
 * test-bspfile.c - the .bsp reader and writer against files another tool
 * wrote (tests/data/bsp: ericw-tools' qbsp, vis and light): every bundled
 * level parses; the lightmap grid of every lit face matches the space
 * ericw-tools' light gave it in the lighting lump; BSP2 and 2PSB copies
 * (made here by a small converter) parse to the same faces and grids; a
 * round trip is byte-identical; relighting an unlit file keeps every other
 * lump's bytes; truncated and corrupted files fail with the file and lump
 * named; a failed write leaves the target as it was and no temporary.
 */
#include <dirent.h>
#include <signal.h>
#include <stdint.h>
#include <string.h>
#include <sys/resource.h>
#include <sys/stat.h>
#include <unistd.h>

#include "bspfile.h"
#include "fixtures.h"
#include "qpalette.h"
#include "test.h"

/* ---- helpers ---------------------------------------------------------------- */

static uint8_t *t_read(const char *rel, size_t *len)
{
    char *b = test_read_file(test_path(rel), len);
    ASSERT(b);
    return (uint8_t *)b;
}

static bspfile_t *t_parse(const uint8_t *d, size_t n, const char *name)
{
    bspfile_t *f;
    rb_err_t err = {{0}};
    int rc = bspfile_parse(d, n, name, &f, &err);
    if (rc)
        fprintf(stderr, "%s: %s\n", name, err.msg);
    ASSERT_EQ(rc, 0);
    return f;
}

static bspfile_t *t_load(const char *rel)
{
    size_t n;
    uint8_t *d = t_read(rel, &n);
    bspfile_t *f = t_parse(d, n, rel);
    free(d);
    return f;
}

static uint32_t t_u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static void t_put32(uint8_t *p, uint32_t v)
{
    for (int k = 0; k < 4; k++)
        p[k] = (uint8_t)(v >> (8 * k));
}
static void t_put16(uint8_t *p, int v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
}

static const uint8_t *t_lump(const bspfile_t *f, int i, size_t *len)
{
    *len = f->lumps[i].len;
    return f->data + f->lumps[i].offset;
}

static int t_nstyles(const uint8_t st[4])
{
    int n = 0;
    for (int k = 0; k < 4; k++)
        n += st[k] != BSPFILE_NO_STYLE;
    return n;
}

/* Names of the bundled levels: all .bsp, or those ending in suffix. */
typedef struct t_names {
    char name[64][128];
    int n;
} t_names_t;

static void t_list(t_names_t *L, const char *suffix)
{
    DIR *d = opendir(test_path("tests/data/bsp"));
    ASSERT(d);
    struct dirent *de;
    L->n = 0;
    while ((de = readdir(d))) {
        size_t nl = strlen(de->d_name), sl = strlen(suffix);
        if (nl < sl || strcmp(de->d_name + nl - sl, suffix) || L->n == 64)
            continue;
        snprintf(L->name[L->n++], sizeof L->name[0], "tests/data/bsp/%.100s", de->d_name);
    }
    closedir(d);
    ASSERT(L->n > 0);
}

/* A file of the given header and lumps, laid out in index order, each
 * 4-byte aligned. */
static uint8_t *t_assemble(const uint8_t *hdr, size_t hdrlen, int nlumps, uint8_t *const *lump, const size_t *len,
                           size_t *outlen)
{
    size_t pos = hdrlen + 8 * (size_t)nlumps, total = pos;
    for (int i = 0; i < nlumps; i++)
        total += (len[i] + 3) & ~(size_t)3;
    uint8_t *out = calloc(1, total);
    memcpy(out, hdr, hdrlen);
    for (int i = 0; i < nlumps; i++) {
        t_put32(out + hdrlen + 8 * i, (uint32_t)pos);
        t_put32(out + hdrlen + 8 * i + 4, (uint32_t)len[i]);
        if (len[i])
            memcpy(out + pos, lump[i], len[i]);
        pos += (len[i] + 3) & ~(size_t)3;
    }
    *outlen = total;
    return out;
}

/* ---- every bundled level parses -------------------------------------------------- */

TEST(bspfile_parse_bundled)
{
    t_names_t L;
    t_list(&L, ".bsp");
    ASSERT(L.n >= 20);
    int q2 = 0;
    for (int i = 0; i < L.n; i++) {
        bspfile_t *f = t_load(L.name[i]);
        int isq2 = strstr(L.name[i], "q2_") != NULL;
        ASSERT_EQ(f->format, isq2 ? BSPFILE_IBSP38 : BSPFILE_BSP29);
        q2 += isq2;
        ASSERT(f->nfaces > 0 && f->nplanes > 0 && f->nleafs > 1 && f->nmodels >= 1);
        ASSERT(f->entities_len > 0 && strstr(f->entities, "worldspawn"));
        ASSERT_EQ(strlen(f->entities), f->entities_len);
        ASSERT_EQ(f->nbspx, 0);
        if (isq2)
            ASSERT(f->nclusters > 0);
        else
            ASSERT(f->ntextures > 0 && f->texinfo[0].name[0] == 0); /* no wad: names, no pixels */
        vec3_t pts[256];
        for (int k = 0; k < f->nfaces; k++) {
            int n = bspfile_face_points(f, k, pts, 256);
            ASSERT(n >= 3);
            /* the points lie on the face's plane */
            const bspfile_plane_t *pl = &f->planes[f->faces[k].plane];
            for (int j = 0; j < n; j++)
                ASSERT(fabs(v3_dot(pl->n, pts[j]) - pl->d) < 0.1);
        }
        bspfile_free(f);
    }
    ASSERT_EQ(q2, 1); /* q2_base1.unlit.bsp (its lit reference is kept as face records) */
}

/* ---- the lightmap grid against ericw-tools' light ---------------------------------- */

/* The rounding rules compared (the library implements the first):
 * 0: s, t summed in double, stored as float, floor/ceil of float / 16 (the engines);
 * 1: everything in double (no float store);
 * 2: everything in float (products and sums rounded at each step). */
static void t_grid_rule(const bspfile_t *f, int face, int rule, int *w, int *h)
{
    const bspfile_face_t *fc = &f->faces[face];
    const bspfile_texinfo_t *ti = &f->texinfo[fc->texinfo];
    double mn[2] = {1e300, 1e300}, mx[2] = {-1e300, -1e300};
    vec3_t pts[256];
    int n = bspfile_face_points(f, face, pts, 256);
    for (int i = 0; i < n; i++)
        for (int j = 0; j < 2; j++) {
            double val;
            if (rule == 2) {
                volatile float a = (float)pts[i].x * (float)ti->vecs[j][0];
                volatile float b = a + (float)pts[i].y * (float)ti->vecs[j][1];
                volatile float c = b + (float)pts[i].z * (float)ti->vecs[j][2];
                volatile float d = c + (float)ti->vecs[j][3];
                val = d;
            } else {
                double d = pts[i].x * ti->vecs[j][0] + pts[i].y * ti->vecs[j][1] + pts[i].z * ti->vecs[j][2] +
                           ti->vecs[j][3];
                val = rule == 0 ? (double)(float)d : d;
            }
            mn[j] = fmin(mn[j], val);
            mx[j] = fmax(mx[j], val);
        }
    int e[2];
    for (int j = 0; j < 2; j++)
        e[j] = ((int)ceil(mx[j] / 16) - (int)floor(mn[j] / 16)) * 16;
    *w = (e[0] >> 4) + 1;
    *h = (e[1] >> 4) + 1;
}

typedef struct t_lit {
    int face;
    int32_t ofs;
} t_lit_t;

static int t_lit_cmp(const void *a, const void *b)
{
    const t_lit_t *x = a, *y = b;
    return (x->ofs > y->ofs) - (x->ofs < y->ofs);
}

/* For every face ericw-tools lit: its grid x its styles, rounded up to 4
 * samples, x the bytes per luxel equals the distance to the next lit
 * face's offset (the last: to the lump's end). That is the packing
 * assumption: ericw-tools' light hands out each face's space from one
 * counter, rounding each size up to 4 bytes of the grey lump (its
 * GetFileSpace; Q2 offsets are 3x those). It is checked, not assumed:
 * offsets strictly increase from 0 and every difference matches, so a gap,
 * an overlap or a grid one luxel off anywhere fails; a 4-byte rounding
 * hides no error bigger than 3 samples, and the faces whose grid is a
 * multiple of 4 check exactly. Faces it left without a lightmap
 * (lightofs -1) are those bspfile_face_lit calls unlit, plus lit ones it
 * found black in every style (styles all 255). */
#define T_ALIGN4(x) (((x) + 3) & ~(size_t)3)
static int t_check_grid(const char *rel)
{
    bspfile_t *f = fx_load_lit_ref(rel);
    int bpp = bspfile_luxel_bytes(f);
    t_lit_t *lit = calloc((size_t)f->nfaces, sizeof *lit);
    int nlit = 0, off[3] = {0, 0, 0}, black = 0, special = 0;
    for (int i = 0; i < f->nfaces; i++) {
        int expect_lit = bspfile_face_lit(f, i);
        if (f->faces[i].lightofs < 0) {
            /* a face it could light but found black in every style is
             * written without a lightmap (styles all 255) */
            if (expect_lit && t_nstyles(f->faces[i].styles) != 0)
                fprintf(stderr, "%s: face %d unlit by ericw-tools with styles, lit by bspfile_face_lit\n", rel, i);
            ASSERT(!expect_lit || t_nstyles(f->faces[i].styles) == 0);
            black += expect_lit;
            special += !expect_lit;
            continue;
        }
        if (!expect_lit)
            fprintf(stderr, "%s: face %d lit by ericw-tools, unlit by bspfile_face_lit\n", rel, i);
        ASSERT(expect_lit);
        lit[nlit].face = i;
        lit[nlit++].ofs = f->faces[i].lightofs;
    }
    ASSERT(nlit > 0);
    qsort(lit, (size_t)nlit, sizeof *lit, t_lit_cmp);
    ASSERT_EQ(lit[0].ofs, 0);
    for (int k = 0; k < nlit; k++) {
        int i = lit[k].face;
        size_t next = k + 1 < nlit ? (size_t)lit[k + 1].ofs : f->lightlen;
        ASSERT(next > (size_t)lit[k].ofs);
        size_t space = next - (size_t)lit[k].ofs;
        int ns = t_nstyles(f->faces[i].styles);
        int w, h;
        rb_err_t err = {{0}};
        ASSERT_EQ(bspfile_face_grid(f, i, &w, &h, &err), 0);
        size_t need = T_ALIGN4((size_t)(w * h * ns)) * (size_t)bpp;
        if (need != space)
            fprintf(stderr, "%s: face %d: grid %dx%d x %d styles (x %d bytes, 4-aligned) = %zu bytes, ericw-tools gave %zu\n",
                    rel, i, w, h, ns, bpp, need, space);
        ASSERT_EQ(need, space);
        for (int rule = 0; rule < 3; rule++) {
            int rw, rh;
            t_grid_rule(f, i, rule, &rw, &rh);
            off[rule] += T_ALIGN4((size_t)(rw * rh * ns)) * (size_t)bpp != space;
        }
    }
    ASSERT_EQ(off[0], 0); /* the test's copy of the library's rule agrees */
    fprintf(stderr, "  %s: %d lit, %d black (dropped), %d unlit; grids off: engine rule %d, all-double %d, all-float %d\n",
            rel, nlit, black, special, off[0], off[1], off[2]);
    /* the .lit beside a Quake file holds 3 bytes per byte of the lump */
    if (f->format != BSPFILE_IBSP38) {
        char lit_rel[256];
        snprintf(lit_rel, sizeof lit_rel, "%.*s.lit", (int)(strlen(rel) - 4), rel);
        size_t n;
        uint8_t *q = t_read(lit_rel, &n);
        ASSERT(!memcmp(q, "QLIT", 4) && t_u32(q + 4) == 1);
        ASSERT_EQ(n, 8 + 3 * f->lightlen);
        free(q);
    }
    free(lit);
    bspfile_free(f);
    return off[1];
}

TEST(bspfile_extents_match_ericw)
{
    t_names_t L;
    int double_off = 0;
    t_list(&L, ".ericw-direct.bsp");
    for (int i = 0; i < L.n; i++)
        double_off += t_check_grid(L.name[i]);
    t_list(&L, ".ericw-bounce.bsp");
    for (int i = 0; i < L.n; i++)
        double_off += t_check_grid(L.name[i]);
    /* Quake 2's is kept as its face records (fx_load_lit_ref) */
    double_off += t_check_grid("tests/data/bsp/q2_base1.ericw-bounce.bsp");
    /* the float store matters: keeping s and t in double gets some grids
     * wrong on these very files (10 faces when this was written) */
    ASSERT(double_off > 0);
}

/* The engines' limit: a lit face beyond 2000 texture units is refused
 * (naming the face); a sky or liquid face is not. */
TEST(bspfile_extents_limit)
{
    bspfile_t *f = t_load("tests/data/bsp/q1_sunlight.unlit.bsp");
    int lit = -1, unlit = -1;
    for (int i = 0; i < f->nfaces; i++) {
        if (bspfile_face_lit(f, i) && lit < 0)
            lit = i;
        if (!bspfile_face_lit(f, i) && unlit < 0)
            unlit = i;
    }
    ASSERT(lit >= 0);
    int mins[2], ext[2];
    rb_err_t err = {{0}};
    ASSERT_EQ(bspfile_face_extents(f, lit, mins, ext, &err), 0);
    ASSERT(mins[0] % 16 == 0 && mins[1] % 16 == 0 && ext[0] % 16 == 0);
    /* stretch the texture 64x: the same face spans 64x the units */
    bspfile_texinfo_t *ti = &f->texinfo[f->faces[lit].texinfo];
    for (int k = 0; k < 3; k++)
        ti->vecs[0][k] *= 64;
    int big[2];
    ASSERT_EQ(bspfile_face_extents(f, lit, mins, big, &err), RB_EPARSE);
    char want[64];
    snprintf(want, sizeof want, "face %d:", lit);
    ASSERT(strstr(err.msg, want) && strstr(err.msg, "2000") && strstr(err.msg, f->name));
    ti->flags |= 1; /* TEX_SPECIAL: the engines do not check it */
    ASSERT_EQ(bspfile_face_extents(f, lit, mins, big, &err), 0);
    ASSERT(big[0] > 2000);
    bspfile_free(f);
}

/* ---- BSP2 and 2PSB: converted from BSP29 here ---------------------------------------- */

/* BSP29 -> BSP2 (floats = 1) or 2PSB (floats = 0): 32-bit faces, nodes,
 * leafs, marksurfaces, edges and clipnodes; every other lump as it is. */
static uint8_t *t_convert(const uint8_t *d, size_t n, int floats, size_t *outlen)
{
    (void)n;
    uint8_t *lump[15];
    size_t len[15];
    int nnodes = (int)(t_u32(d + 4 + 8 * 5 + 4) / 24);
    for (int i = 0; i < 15; i++) {
        const uint8_t *p = d + t_u32(d + 4 + 8 * i);
        size_t l = t_u32(d + 4 + 8 * i + 4);
        uint8_t *o = NULL;
        size_t ol = l;
        int16_t s;
        if (i == 7) { /* faces 20 -> 28 */
            ol = l / 20 * 28;
            o = calloc(1, ol + 1);
            for (size_t k = 0; k < l / 20; k++) {
                const uint8_t *a = p + 20 * k;
                uint8_t *b = o + 28 * k;
                t_put32(b, (uint32_t)(a[0] | a[1] << 8));
                t_put32(b + 4, (uint32_t)(a[2] | a[3] << 8));
                memcpy(b + 8, a + 4, 4);
                t_put32(b + 12, (uint32_t)(a[8] | a[9] << 8));
                t_put32(b + 16, (uint32_t)(a[10] | a[11] << 8));
                memcpy(b + 20, a + 12, 8);
            }
        } else if (i == 5) { /* nodes 24 -> 44 / 32 */
            size_t rec = floats ? 44 : 32;
            ol = l / 24 * rec;
            o = calloc(1, ol + 1);
            for (size_t k = 0; k < l / 24; k++) {
                const uint8_t *a = p + 24 * k;
                uint8_t *b = o + rec * k;
                memcpy(b, a, 4);
                for (int c = 0; c < 2; c++) {
                    int v = a[4 + 2 * c] | a[5 + 2 * c] << 8;
                    t_put32(b + 4 + 4 * c, (uint32_t)(v < nnodes ? v : -1 - (0xffff - v)));
                }
                for (int c = 0; c < 6; c++) {
                    memcpy(&s, a + 8 + 2 * c, 2);
                    if (floats) {
                        float fv = s;
                        memcpy(b + 12 + 4 * c, &fv, 4);
                    } else {
                        memcpy(b + 12 + 2 * c, &s, 2);
                    }
                }
                size_t at = floats ? 36 : 24;
                t_put32(b + at, (uint32_t)(a[20] | a[21] << 8));
                t_put32(b + at + 4, (uint32_t)(a[22] | a[23] << 8));
            }
        } else if (i == 10) { /* leafs 28 -> 44 / 32 */
            size_t rec = floats ? 44 : 32;
            ol = l / 28 * rec;
            o = calloc(1, ol + 1);
            for (size_t k = 0; k < l / 28; k++) {
                const uint8_t *a = p + 28 * k;
                uint8_t *b = o + rec * k;
                memcpy(b, a, 8);
                for (int c = 0; c < 6; c++) {
                    memcpy(&s, a + 8 + 2 * c, 2);
                    if (floats) {
                        float fv = s;
                        memcpy(b + 8 + 4 * c, &fv, 4);
                    } else {
                        memcpy(b + 8 + 2 * c, &s, 2);
                    }
                }
                size_t at = floats ? 32 : 20;
                t_put32(b + at, (uint32_t)(a[20] | a[21] << 8));
                t_put32(b + at + 4, (uint32_t)(a[22] | a[23] << 8));
                memcpy(b + at + 8, a + 24, 4);
            }
        } else if (i == 11 || i == 12) { /* marksurfaces, edges: u16 -> u32 */
            ol = l * 2;
            o = calloc(1, ol + 1);
            for (size_t k = 0; k < l / 2; k++)
                t_put32(o + 4 * k, (uint32_t)(p[2 * k] | p[2 * k + 1] << 8));
        } else if (i == 9) { /* clipnodes 8 -> 12 */
            ol = l / 8 * 12;
            o = calloc(1, ol + 1);
            for (size_t k = 0; k < l / 8; k++) {
                memcpy(o + 12 * k, p + 8 * k, 4);
                for (int c = 0; c < 2; c++) {
                    memcpy(&s, p + 8 * k + 4 + 2 * c, 2);
                    t_put32(o + 12 * k + 4 + 4 * c, (uint32_t)(int32_t)s);
                }
            }
        } else {
            o = malloc(l + 1);
            memcpy(o, p, l);
        }
        lump[i] = o;
        len[i] = ol;
    }
    uint8_t *out = t_assemble((const uint8_t *)(floats ? "BSP2" : "2PSB"), 4, 15, lump, len, outlen);
    for (int i = 0; i < 15; i++)
        free(lump[i]);
    return out;
}

static void t_same_level(const bspfile_t *a, const bspfile_t *b)
{
    ASSERT_EQ(a->nfaces, b->nfaces);
    ASSERT_EQ(a->nnodes, b->nnodes);
    ASSERT_EQ(a->nleafs, b->nleafs);
    ASSERT_EQ(a->nmarksurfaces, b->nmarksurfaces);
    ASSERT_EQ(a->nedges, b->nedges);
    for (int i = 0; i < a->nfaces; i++) {
        const bspfile_face_t *x = &a->faces[i], *y = &b->faces[i];
        ASSERT(x->plane == y->plane && x->side == y->side && x->firstedge == y->firstedge &&
               x->numedges == y->numedges && x->texinfo == y->texinfo && x->lightofs == y->lightofs &&
               !memcmp(x->styles, y->styles, 4));
        int m1[2], e1[2], m2[2], e2[2];
        int r1 = bspfile_face_extents(a, i, m1, e1, NULL), r2 = bspfile_face_extents(b, i, m2, e2, NULL);
        ASSERT(r1 == r2 && m1[0] == m2[0] && m1[1] == m2[1] && e1[0] == e2[0] && e1[1] == e2[1]);
    }
    for (int i = 0; i < a->nnodes; i++) {
        const bspfile_node_t *x = &a->nodes[i], *y = &b->nodes[i];
        ASSERT(x->plane == y->plane && x->children[0] == y->children[0] && x->children[1] == y->children[1] &&
               x->firstface == y->firstface && x->numfaces == y->numfaces);
        ASSERT(x->mins.x == y->mins.x && x->maxs.z == y->maxs.z);
    }
    for (int i = 0; i < a->nleafs; i++) {
        const bspfile_leaf_t *x = &a->leafs[i], *y = &b->leafs[i];
        ASSERT(x->contents == y->contents && x->visofs == y->visofs && x->firstmarksurface == y->firstmarksurface &&
               x->nummarksurfaces == y->nummarksurfaces && x->mins.y == y->mins.y && x->maxs.x == y->maxs.x);
    }
    for (int i = 0; i < a->nmarksurfaces; i++)
        ASSERT_EQ(a->marksurfaces[i], b->marksurfaces[i]);
    for (int i = 0; i < a->nedges; i++)
        ASSERT(a->edges[i][0] == b->edges[i][0] && a->edges[i][1] == b->edges[i][1]);
    ASSERT_EQ(a->lightlen, b->lightlen);
    ASSERT(!memcmp(a->lighting, b->lighting, a->lightlen));
}

TEST(bspfile_bsp2_and_2psb)
{
    const char *rel[] = {"tests/data/bsp/q1_light_bounce_noshadow.ericw-direct.bsp",
                         "tests/data/bsp/deprecated_bouncecolorscaletest.ericw-direct.bsp"};
    for (size_t r = 0; r < RB_COUNTOF(rel); r++) {
        size_t n;
        uint8_t *d = t_read(rel[r], &n);
        bspfile_t *a = t_parse(d, n, rel[r]);
        for (int floats = 0; floats < 2; floats++) {
            size_t cn;
            uint8_t *c = t_convert(d, n, floats, &cn);
            bspfile_t *b = t_parse(c, cn, floats ? "x.bsp2" : "x.2psb");
            ASSERT_EQ(b->format, floats ? BSPFILE_BSP2 : BSPFILE_2PSB);
            t_same_level(a, b);
            /* and its own round trip */
            bspfile_out_t o = {.lighting = b->lighting, .lightlen = b->lightlen};
            uint8_t *w;
            size_t wn;
            rb_err_t err = {{0}};
            ASSERT_EQ(bspfile_write_mem(b, &o, &w, &wn, &err), 0);
            ASSERT_EQ(wn, cn);
            ASSERT(!memcmp(w, c, cn));
            free(w);
            bspfile_free(b);
            free(c);
        }
        bspfile_free(a);
        free(d);
    }
}

/* ---- writing -------------------------------------------------------------------- */

/* Written back with its own styles, offsets, lighting and entities, every
 * bundled lit file is byte-identical to the input: the writer keeps the
 * input's lump order and ericw-tools pads lumps to 4 bytes with zeros, as
 * the writer does. */
TEST(bspfile_round_trip_identical)
{
    t_names_t L;
    t_list(&L, ".bsp");
    for (int i = 0; i < L.n; i++) {
        size_t n;
        uint8_t *d = t_read(L.name[i], &n);
        bspfile_t *f = t_parse(d, n, L.name[i]);
        uint8_t(*st)[4] = malloc((size_t)f->nfaces * 4 + 1);
        int32_t *lo = malloc((size_t)f->nfaces * 4 + 1);
        for (int k = 0; k < f->nfaces; k++) {
            memcpy(st[k], f->faces[k].styles, 4);
            lo[k] = f->faces[k].lightofs;
        }
        bspfile_out_t o = {.styles = (const uint8_t(*)[4])st, .lightofs = lo, .lighting = f->lighting,
                           .lightlen = f->lightlen, .entities = f->entities};
        uint8_t *w;
        size_t wn;
        rb_err_t err = {{0}};
        ASSERT_EQ(bspfile_write_mem(f, &o, &w, &wn, &err), 0);
        if (wn != n || memcmp(w, d, n)) {
            size_t k = 0;
            while (k < n && k < wn && w[k] == d[k])
                k++;
            fprintf(stderr, "%s: %zu vs %zu bytes, first difference at %zu\n", L.name[i], wn, n, k);
        }
        ASSERT_EQ(wn, n);
        ASSERT(!memcmp(w, d, n));
        free(w);
        free(st);
        free(lo);
        bspfile_free(f);
        free(d);
    }
}

/* An unlit file given lighting (a ramp per face, two styles on some
 * faces) and new entities: the faces lump differs only in styles and
 * lightofs, the lighting and entities are the new ones, every other lump
 * is byte-identical, and the grid of each face is unchanged. */
TEST(bspfile_relight_keeps_other_lumps)
{
    const char *rel[] = {"tests/data/bsp/E1M1-edited-ents.unlit.bsp", "tests/data/bsp/q1_sunlight.unlit.bsp",
                         "tests/data/bsp/q2_base1.unlit.bsp"};
    for (size_t r = 0; r < RB_COUNTOF(rel); r++) {
        bspfile_t *f = t_load(rel[r]);
        ASSERT_EQ(f->lightlen, 0);
        int bpp = bspfile_luxel_bytes(f);
        uint8_t(*st)[4] = malloc((size_t)f->nfaces * 4 + 1);
        int32_t *lo = malloc((size_t)f->nfaces * 4 + 1);
        size_t total = 0;
        for (int k = 0; k < f->nfaces; k++) {
            memset(st[k], 255, 4);
            lo[k] = -1;
            int w, h;
            if (!bspfile_face_lit(f, k) || bspfile_face_grid(f, k, &w, &h, NULL))
                continue;
            st[k][0] = 0;
            if (k % 3 == 0)
                st[k][1] = 5;
            lo[k] = (int32_t)total;
            total += (size_t)(w * h * t_nstyles(st[k]) * bpp);
        }
        uint8_t *light = malloc(total + 1);
        for (size_t k = 0; k < total; k++)
            light[k] = (uint8_t)(k * 7);
        const char *ents = "{\n\"classname\" \"worldspawn\"\n}\n";
        bspfile_out_t o = {.styles = (const uint8_t(*)[4])st, .lightofs = lo, .lighting = light, .lightlen = total,
                           .entities = ents};
        uint8_t *w;
        size_t wn;
        rb_err_t err = {{0}};
        ASSERT_EQ(bspfile_write_mem(f, &o, &w, &wn, &err), 0);
        bspfile_t *g = t_parse(w, wn, "relit.bsp");
        ASSERT_EQ(g->nlumps, f->nlumps);
        int fi = f->format == BSPFILE_IBSP38 ? 6 : 7, li = f->format == BSPFILE_IBSP38 ? 7 : 8;
        int rec = 20;
        for (int i = 0; i < f->nlumps; i++) {
            size_t a, b;
            const uint8_t *pa = t_lump(f, i, &a), *pb = t_lump(g, i, &b);
            if (i == li) {
                ASSERT(b == total && !memcmp(pb, light, total));
            } else if (i == 0) {
                ASSERT(b == strlen(ents) + 1 && !memcmp(pb, ents, b));
            } else if (i == fi) {
                ASSERT_EQ(a, b);
                for (int k = 0; k < f->nfaces; k++) {
                    ASSERT(!memcmp(pa + rec * k, pb + rec * k, 12));
                    ASSERT(!memcmp(pb + rec * k + 12, st[k], 4));
                    ASSERT_EQ((int32_t)t_u32(pb + rec * k + 16), lo[k]);
                }
            } else {
                ASSERT_EQ(a, b);
                ASSERT(!memcmp(pa, pb, a));
            }
        }
        for (int k = 0; k < f->nfaces; k++) {
            int m1[2], e1[2], m2[2], e2[2];
            ASSERT_EQ(bspfile_face_extents(f, k, m1, e1, NULL), bspfile_face_extents(g, k, m2, e2, NULL));
            ASSERT(!memcmp(m1, m2, sizeof m1) && !memcmp(e1, e2, sizeof e1));
        }
        ASSERT_EQ(strcmp(g->entities, ents), 0);
        /* a lightmap past the lighting is refused, naming the face */
        o.lightlen = total - 1;
        uint8_t *w2;
        size_t wn2;
        ASSERT_EQ(bspfile_write_mem(f, &o, &w2, &wn2, &err), RB_EINVAL);
        ASSERT(w2 == NULL);
        ASSERT(strstr(err.msg, "face ") && strstr(err.msg, "past the new lighting"));
        bspfile_free(g);
        free(w);
        free(light);
        free(st);
        free(lo);
        bspfile_free(f);
    }
}

TEST(bspfile_bspx_written_and_read)
{
    bspfile_t *f = t_load("tests/data/bsp/q1_sunlight.ericw-direct.bsp");
    size_t rgbn = f->lightlen * 3;
    uint8_t *rgb = malloc(rgbn);
    for (size_t k = 0; k < rgbn; k++)
        rgb[k] = (uint8_t)(k * 13 + 1);
    uint8_t shift[5] = {4, 4, 4, 3, 2};
    bspfile_lump_out_t x[3] = {{"RGBLIGHTING", rgb, rgbn}, {"LMSHIFT", shift, 5}, {"ABCDEFGHIJKLMNOPQRSTUVWX", shift, 0}};
    bspfile_out_t o = {.lighting = f->lighting, .lightlen = f->lightlen, .bspx = x, .nbspx = 3};
    uint8_t *w;
    size_t wn;
    rb_err_t err = {{0}};
    ASSERT_EQ(bspfile_write_mem(f, &o, &w, &wn, &err), 0);
    bspfile_t *g = t_parse(w, wn, "bspx.bsp");
    ASSERT_EQ(g->nbspx, 3);
    for (int k = 0; k < 3; k++) {
        ASSERT_EQ(strcmp(g->bspx[k].name, x[k].name), 0);
        ASSERT_EQ(g->bspx[k].len, x[k].len);
        ASSERT(g->bspx[k].offset % 4 == 0);
        ASSERT(!memcmp(g->data + g->bspx[k].offset, x[k].data, x[k].len));
    }
    /* the directory sits at the end of the last lump, 4-byte aligned */
    size_t end = 0;
    for (int i = 0; i < g->nlumps; i++)
        end = RB_MAX(end, g->lumps[i].offset + g->lumps[i].len);
    ASSERT(!memcmp(g->data + ((end + 3) & ~(size_t)3), "BSPX", 4));
    /* standard lumps as before */
    for (int i = 0; i < f->nlumps; i++) {
        size_t a, b;
        const uint8_t *pa = t_lump(f, i, &a), *pb = t_lump(g, i, &b);
        ASSERT(a == b && !memcmp(pa, pb, a));
    }
    /* rewritten: LMSHIFT replaced, RGBLIGHTING dropped, the third kept */
    uint8_t shift2[3] = {1, 2, 3};
    bspfile_lump_out_t y[2] = {{"LMSHIFT", shift2, 3}, {"RGBLIGHTING", NULL, 0}};
    bspfile_out_t o2 = {.lighting = g->lighting, .lightlen = g->lightlen, .bspx = y, .nbspx = 2};
    uint8_t *w2;
    size_t wn2;
    ASSERT_EQ(bspfile_write_mem(g, &o2, &w2, &wn2, &err), 0);
    bspfile_t *h = t_parse(w2, wn2, "bspx2.bsp");
    ASSERT_EQ(h->nbspx, 2);
    ASSERT(!strcmp(h->bspx[0].name, "LMSHIFT") && h->bspx[0].len == 3 && !memcmp(h->data + h->bspx[0].offset, shift2, 3));
    ASSERT(!strcmp(h->bspx[1].name, "ABCDEFGHIJKLMNOPQRSTUVWX") && h->bspx[1].len == 0);
    /* bad names */
    bspfile_lump_out_t bad[2] = {{"ABCDEFGHIJKLMNOPQRSTUVWXY", shift, 1}, {"", shift, 1}};
    for (int k = 0; k < 2; k++) {
        bspfile_out_t ob = {.lighting = f->lighting, .lightlen = f->lightlen, .bspx = &bad[k], .nbspx = 1};
        uint8_t *wb;
        size_t wbn;
        ASSERT_EQ(bspfile_write_mem(f, &ob, &wb, &wbn, &err), RB_EINVAL);
        ASSERT(strstr(err.msg, "BSPX"));
    }
    bspfile_free(h);
    free(w2);
    bspfile_free(g);
    free(w);
    free(rgb);
    bspfile_free(f);
}

static int t_dir_entries(const char *dir)
{
    DIR *d = opendir(dir);
    ASSERT(d);
    int n = 0;
    struct dirent *de;
    while ((de = readdir(d)))
        n += strcmp(de->d_name, ".") && strcmp(de->d_name, "..");
    closedir(d);
    return n;
}

TEST(bspfile_write_file_and_lit)
{
    bspfile_t *f = t_load("tests/data/bsp/q1_sunlight.ericw-direct.bsp");
    char path[512], lit[512];
    snprintf(path, sizeof path, "%s/out.bsp", test_tmpdir());
    snprintf(lit, sizeof lit, "%s/out.lit", test_tmpdir());
    bspfile_out_t o = {.lighting = f->lighting, .lightlen = f->lightlen};
    rb_err_t err = {{0}};
    ASSERT_EQ(bspfile_write(f, &o, path, &err), 0);
    size_t n;
    char *back = test_read_file(path, &n);
    ASSERT(back && n == f->len && !memcmp(back, f->data, n));
    free(back);
    uint8_t rgb[6] = {1, 2, 3, 4, 5, 6};
    ASSERT_EQ(bspfile_write_lit(lit, rgb, 6, &err), 0);
    back = test_read_file(lit, &n);
    ASSERT(back && n == 14 && !memcmp(back, "QLIT\1\0\0\0", 8) && !memcmp(back + 8, rgb, 6));
    free(back);
    ASSERT_EQ(t_dir_entries(test_tmpdir()), 2); /* no temporaries left */
    struct stat st;
    ASSERT(stat(path, &st) == 0 && (st.st_mode & 0777) == 0644);
    bspfile_free(f);
}

/* A directory that does not exist: RB_EIO naming the path. One the user
 * may not write to (when not root): the same, and nothing left in it. */
TEST(bspfile_write_unwritable_dir)
{
    bspfile_t *f = t_load("tests/data/bsp/q1_sunlight.ericw-direct.bsp");
    bspfile_out_t o = {.lighting = f->lighting, .lightlen = f->lightlen};
    char path[512];
    snprintf(path, sizeof path, "%s/no/such/dir/out.bsp", test_tmpdir());
    rb_err_t err = {{0}};
    ASSERT_EQ(bspfile_write(f, &o, path, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    ASSERT_EQ(bspfile_write_lit(path, f->lighting, 3, &err), RB_EIO);
    ASSERT(strstr(err.msg, path));
    if (geteuid() != 0) {
        char dir[256];
        snprintf(dir, sizeof dir, "%.200s/ro", test_tmpdir());
        ASSERT(mkdir(dir, 0555) == 0);
        snprintf(path, sizeof path, "%s/out.bsp", dir);
        ASSERT_EQ(bspfile_write(f, &o, path, &err), RB_EIO);
        ASSERT(strstr(err.msg, path));
        ASSERT_EQ(t_dir_entries(dir), 0);
        chmod(dir, 0755);
    }
    bspfile_free(f);
}

/* A write that fails after the temporary exists (the file-size limit cuts
 * it short: this works as root too) removes the temporary and leaves the
 * existing target byte-identical. */
TEST(bspfile_write_failure_keeps_target)
{
    bspfile_t *f = t_load("tests/data/bsp/q1_sunlight.ericw-direct.bsp");
    char path[512];
    snprintf(path, sizeof path, "%s/target.bsp", test_tmpdir());
    const char *old = "the old target\n";
    FILE *fp = fopen(path, "wb");
    ASSERT(fp);
    fputs(old, fp);
    fclose(fp);
    signal(SIGXFSZ, SIG_IGN);
    struct rlimit rl = {1000, 1000};
    ASSERT(setrlimit(RLIMIT_FSIZE, &rl) == 0);
    bspfile_out_t o = {.lighting = f->lighting, .lightlen = f->lightlen};
    rb_err_t err = {{0}};
    ASSERT_EQ(bspfile_write(f, &o, path, &err), RB_EIO);
    ASSERT(strstr(err.msg, path) && strstr(err.msg, "write"));
    uint8_t big[2000] = {0};
    ASSERT_EQ(bspfile_write_lit(path, big, sizeof big, &err), RB_EIO);
    size_t n;
    char *back = test_read_file(path, &n);
    ASSERT(back && n == strlen(old) && !memcmp(back, old, n));
    free(back);
    ASSERT_EQ(t_dir_entries(test_tmpdir()), 1);
    bspfile_free(f);
}

/* ---- malformed files ------------------------------------------------------------- */

/* Every prefix of a small file fails with a message that starts with the
 * file's name (or parses, once it holds every lump). */
TEST(bspfile_truncated_prefixes)
{
    const char *rel[] = {"tests/data/bsp/q1_sunlight.ericw-direct.bsp", "tests/data/bsp/q2_base1.unlit.bsp"};
    for (size_t r = 0; r < RB_COUNTOF(rel); r++) {
        size_t n;
        uint8_t *d = t_read(rel[r], &n);
        bspfile_t *full = t_parse(d, n, "t.bsp");
        size_t end = 0;
        for (int i = 0; i < full->nlumps; i++)
            end = RB_MAX(end, full->lumps[i].offset + full->lumps[i].len);
        bspfile_free(full);
        size_t step = n < 4000 ? 1 : 997;
        for (size_t k = 0; k < n; k += (k < 200 ? 1 : step)) {
            /* an exact-size copy, so ASan sees any read past it */
            uint8_t *p = malloc(k ? k : 1);
            memcpy(p, d, k);
            bspfile_t *f;
            rb_err_t err = {{0}};
            int rc = bspfile_parse(p, k, "t.bsp", &f, &err);
            if (k < end) {
                ASSERT(rc != 0 && f == NULL);
                ASSERT(!strncmp(err.msg, "t.bsp: ", 7));
            } else if (rc == 0) {
                bspfile_free(f);
            }
            free(p);
        }
        free(d);
    }
}

/* Corrupt one field; the parse fails naming the lump and what is wrong. */
typedef struct t_corrupt {
    int lump;          /* BSP29 lump index */
    size_t at;         /* byte inside the lump */
    int bytes;         /* 2 or 4 */
    uint32_t value;
    const char *want;  /* in the message */
} t_corrupt_t;

TEST(bspfile_corrupt_index_names_lump)
{
    size_t n;
    uint8_t *d = t_read("tests/data/bsp/q1_light_bounce_noshadow.ericw-direct.bsp", &n);
    const t_corrupt_t cases[] = {
        {7, 20 * 3 + 0, 2, 60000, "lump faces: face 3 plane 60000 out of range"},
        {7, 20 * 2 + 4, 4, 0x7ffffff0, "lump faces: face 2 surfedges"},
        {7, 20 * 1 + 10, 2, 9999, "lump faces: face 1 texinfo 9999 out of range"},
        {7, 20 * 1 + 16, 4, 0x7ffffff0, "lump faces: face 1 lightofs"},
        {7, 20 * 1 + 8, 2, 2, "lump faces: face 1 has 2 edges"},
        {12, 4 * 5, 2, 65000, "lump edges: edge 5 vertex 65000 out of range"},
        {13, 4 * 7, 4, 0x80000000u, "lump surfedges: surfedge 7 edge -2147483648 out of range"},
        {5, 24 * 0 + 4, 2, 0x8000, "lump nodes: node 0 child 0"},
        {5, 24 * 0 + 0, 4, 0xffffffffu, "lump nodes: node 0 plane -1 out of range"},
        {10, 28 * 1 + 20, 2, 65000, "lump leafs: leaf 1 marksurfaces 65000"},
        {10, 28 * 1 + 4, 4, 0x7ffffff0, "lump leafs: leaf 1 visofs"},
        {11, 2 * 3, 2, 65000, "lump marksurfaces: entry 3 face 65000 out of range"},
        {14, 56, 4, 100000, "lump models: model 0 faces 100000"},
        {14, 36, 4, 100000, "lump models: model 0 headnode 100000"},
        {2, 4, 4, 0x7ffffff0, "lump textures: miptex 0 offset"},
        {2, 0, 4, 0x7ffffff0, "lump textures: texture count"},
        {1, 0, 4, 0x7fc00000, "lump planes: plane 0 is not finite"},
        {3, 4, 4, 0x7f800000, "lump vertices: vertex 0 is not finite"},
        {6, 0, 4, 0xff800000u, "lump texinfo: texinfo 0 vector is not finite"},
    };
    for (size_t c = 0; c < RB_COUNTOF(cases); c++) {
        uint8_t *p = malloc(n);
        memcpy(p, d, n);
        uint32_t lofs = t_u32(p + 4 + 8 * cases[c].lump);
        if (cases[c].bytes == 2)
            t_put16(p + lofs + cases[c].at, (int)cases[c].value);
        else
            t_put32(p + lofs + cases[c].at, cases[c].value);
        bspfile_t *f;
        rb_err_t err = {{0}};
        int rc = bspfile_parse(p, n, "bad.bsp", &f, &err);
        if (rc == 0 || !strstr(err.msg, cases[c].want) || strncmp(err.msg, "bad.bsp: ", 9)) {
            fprintf(stderr, "case %zu: rc %d, message '%s' (want '%s')\n", c, rc, err.msg, cases[c].want);
            ASSERT(0);
        }
        ASSERT_EQ(rc, RB_EPARSE);
        free(p);
    }
    /* the directory: a lump past the end, overlapping lumps, a bad length */
    const struct {
        int lump, field;
        uint32_t value;
        const char *want;
    } dir[] = {
        {7, 1, 0x7ffffff0, "lump faces: offset"},
        {7, 0, 4 + 15 * 8, "lump faces (bytes"},
        {7, 1, 21, "lump faces: length 21 is not a multiple of the record size 20"},
        {3, 0, 0xfffffff0u, "lump vertices: negative offset"},
        {12, 0, 8, "lump edges: offset 8 inside the header"},
    };
    for (size_t c = 0; c < RB_COUNTOF(dir); c++) {
        uint8_t *p = malloc(n);
        memcpy(p, d, n);
        t_put32(p + 4 + 8 * dir[c].lump + 4 * dir[c].field, dir[c].value);
        bspfile_t *f;
        rb_err_t err = {{0}};
        int rc = bspfile_parse(p, n, "bad.bsp", &f, &err);
        if (rc == 0 || !strstr(err.msg, dir[c].want)) {
            fprintf(stderr, "dir case %zu: rc %d, message '%s' (want '%s')\n", c, rc, err.msg, dir[c].want);
            ASSERT(0);
        }
        free(p);
    }
    /* headers */
    const struct {
        const char *bytes;
        size_t len;
        const char *want;
    } hdr[] = {
        {"", 0, "too short for a .bsp header"},
        {"\x1e\0\0\0", 4, "Half-Life"},
        {"IBSP\x26\0\0\0", 8, "too short for the header"},
        {"IBSP\x2e\0\0\0", 8, "IBSP version 46"},
        {"PACK\0\0\0\0", 8, "not a Quake .bsp"},
        {"BSP2", 4, "too short for the header"},
    };
    for (size_t c = 0; c < RB_COUNTOF(hdr); c++) {
        bspfile_t *f;
        rb_err_t err = {{0}};
        ASSERT_EQ(bspfile_parse((const uint8_t *)hdr[c].bytes, hdr[c].len, "h.bsp", &f, &err), RB_EPARSE);
        ASSERT(strstr(err.msg, hdr[c].want) && !strncmp(err.msg, "h.bsp: ", 7));
    }
    free(d);
}

/* ---- textures -------------------------------------------------------------------- */

/* A textures lump with pixels (built here): names, sizes and the mean of
 * the palette colours, sRGB-decoded, over the pixels. */
TEST(bspfile_texture_mean)
{
    size_t n;
    uint8_t *d = t_read("tests/data/bsp/q1_sunlight.unlit.bsp", &n);
    /* three miptex: 16x16 of palette 15 and 254 (half each), a '{' texture
     * of 200 and the transparent 255, one missing */
    size_t ml = 4 + 4 * 3 + 2 * (40 + 256);
    uint8_t *m = calloc(1, ml);
    t_put32(m, 3);
    t_put32(m + 4, 16);
    t_put32(m + 8, (uint32_t)-1);
    t_put32(m + 12, 16 + 40 + 256);
    for (int t = 0; t < 2; t++) {
        uint8_t *x = m + 16 + t * (40 + 256);
        memcpy(x, t ? "{fence" : "floor", t ? 6 : 5);
        t_put32(x + 16, 16);
        t_put32(x + 20, 16);
        t_put32(x + 24, 40);
        for (int k = 0; k < 256; k++)
            x[40 + k] = (uint8_t)(t ? (k & 1 ? 255 : 200) : (k & 1 ? 254 : 15));
    }
    uint8_t *lump[15];
    size_t len[15];
    for (int i = 0; i < 15; i++) {
        lump[i] = d + t_u32(d + 4 + 8 * i);
        len[i] = t_u32(d + 4 + 8 * i + 4);
    }
    lump[2] = m;
    len[2] = ml;
    uint8_t ver[4] = {29, 0, 0, 0};
    size_t cn;
    uint8_t *c = t_assemble(ver, 4, 15, lump, len, &cn);
    bspfile_t *f = t_parse(c, cn, "tex.bsp");
    ASSERT_EQ(f->ntextures, 3);
    ASSERT(!strcmp(f->textures[0].name, "floor") && f->textures[0].width == 16 && f->textures[0].has_pixels);
    ASSERT(f->textures[1].name[0] == 0 && !f->textures[1].has_pixels);
    ASSERT_NEAR(f->textures[1].mean.x, 0.5, 0);
    double lin[3], lin2[3];
    for (int k = 0; k < 3; k++) {
        double a = qpalette_rgb[3 * 15 + k] / 255.0, b = qpalette_rgb[3 * 254 + k] / 255.0,
               c2 = qpalette_rgb[3 * 200 + k] / 255.0;
        a = a <= 0.04045 ? a / 12.92 : pow((a + 0.055) / 1.055, 2.4);
        b = b <= 0.04045 ? b / 12.92 : pow((b + 0.055) / 1.055, 2.4);
        lin[k] = (a + b) / 2;
        lin2[k] = c2 <= 0.04045 ? c2 / 12.92 : pow((c2 + 0.055) / 1.055, 2.4);
    }
    ASSERT_NEAR(f->textures[0].mean.x, lin[0], 1e-12);
    ASSERT_NEAR(f->textures[0].mean.y, lin[1], 1e-12);
    ASSERT_NEAR(f->textures[0].mean.z, lin[2], 1e-12);
    ASSERT_NEAR(f->textures[2].mean.x, lin2[0], 1e-12);
    ASSERT_NEAR(f->textures[2].mean.z, lin2[2], 1e-12);
    /* each texinfo takes its miptex's name; the missing one gives "" */
    const uint8_t *raw = c + t_u32(c + 4 + 8 * 6);
    const char *want[3] = {"floor", "", "{fence"};
    for (int i = 0; i < f->ntexinfo; i++) {
        uint32_t mi = t_u32(raw + 40 * i + 32);
        ASSERT(mi < 3);
        ASSERT_EQ(f->texinfo[i].miptex, mi == 1 ? -1 : (int)mi);
        ASSERT_EQ(strcmp(f->texinfo[i].name, want[mi]), 0);
    }
    bspfile_free(f);
    /* pixels past the lump fail naming the texture */
    t_put32(m + 16 + 24, 40000);
    free(c);
    c = t_assemble(ver, 4, 15, lump, len, &cn);
    rb_err_t err = {{0}};
    ASSERT_EQ(bspfile_parse(c, cn, "tex.bsp", &f, &err), RB_EPARSE);
    ASSERT(strstr(err.msg, "lump textures: miptex 0 ('floor') pixels"));
    free(c);
    free(m);
    free(d);
}

/* ---- point_leaf and the PVS ------------------------------------------------------- */

/* The origin of info_player_start, or 0 if the entities have none. */
static int t_player_start(const char *ents, vec3_t *o)
{
    const char *p = strstr(ents, "\"info_player_start\"");
    if (!p)
        return 0;
    const char *open = p, *close = strchr(p, '}');
    while (open > ents && *open != '{')
        open--;
    const char *q = strstr(open, "\"origin\"");
    ASSERT(q && q < close);
    double x, y, z;
    ASSERT(sscanf(q + 8, " \"%lf %lf %lf\"", &x, &y, &z) == 3);
    *o = v3(x, y, z);
    return 1;
}

TEST(bspfile_point_leaf_and_pvs)
{
    t_names_t L;
    t_list(&L, ".bsp");
    int checked = 0;
    for (int i = 0; i < L.n; i++) {
        bspfile_t *f = t_load(L.name[i]);
        vec3_t o;
        if (!t_player_start(f->entities, &o)) {
            bspfile_free(f);
            continue;
        }
        int leaf = bspfile_point_leaf(f, o);
        ASSERT(leaf > 0 && leaf < f->nleafs);
        const bspfile_leaf_t *lf = &f->leafs[leaf];
        int q2 = f->format == BSPFILE_IBSP38;
        ASSERT(q2 ? (lf->contents & 1) == 0 : lf->contents != -2); /* not solid */
        /* the point is inside the leaf's bounds (stored rounded outwards to integers) */
        ASSERT(o.x >= lf->mins.x - 1 && o.x <= lf->maxs.x + 1 && o.z >= lf->mins.z - 1 && o.z <= lf->maxs.z + 1);
        int rb = bspfile_pvs_row_bytes(f);
        ASSERT(rb > 0);
        uint8_t *row = malloc((size_t)rb + 8);
        memset(row, 0xee, (size_t)rb + 8);
        ASSERT_EQ(bspfile_leaf_pvs(f, leaf, row, rb), 0);
        int bit = q2 ? lf->cluster : leaf - 1;
        ASSERT(bit >= 0);
        ASSERT(row[bit >> 3] & (1 << (bit & 7)));
        ASSERT_EQ(row[rb], 0xee); /* nothing written past row_bytes */
        ASSERT_EQ(bspfile_leaf_pvs(f, leaf, row, rb - 1), RB_EINVAL);
        /* every leaf's row decompresses */
        for (int k = 0; k < f->nleafs; k++)
            ASSERT_EQ(bspfile_leaf_pvs(f, k, row, rb), 0);
        free(row);
        checked++;
        bspfile_free(f);
    }
    ASSERT(checked >= 10);
}

/* A row whose run-length code runs off the lump's end fails, never reads
 * past it; a run longer than the row is cut at row_bytes. */
TEST(bspfile_pvs_bounds)
{
    bspfile_t *f = t_load("tests/data/bsp/q1_sunlight.unlit.bsp");
    ASSERT(f->vislen >= 1);
    int rb = bspfile_pvs_row_bytes(f);
    uint8_t row[64];
    ASSERT(rb > 0 && rb < 64);
    /* point a leaf at the last byte, made a 0 (a run without its count) */
    int leaf = 1;
    f->leafs[leaf].visofs = (int)f->vislen - 1;
    uint8_t *vis = f->data + f->lumps[4].offset;
    uint8_t save = vis[f->vislen - 1];
    vis[f->vislen - 1] = 0;
    ASSERT_EQ(bspfile_leaf_pvs(f, leaf, row, rb), RB_EPARSE);
    /* a zero run of 255 into a short row stops at row_bytes */
    if (f->vislen >= 2) {
        vis[0] = 0;
        vis[1] = 255;
        f->leafs[leaf].visofs = 0;
        memset(row, 0xee, sizeof row);
        ASSERT_EQ(bspfile_leaf_pvs(f, leaf, row, rb), 0);
        for (int k = 0; k < rb; k++)
            ASSERT_EQ(row[k], 0);
        ASSERT_EQ(row[rb], 0xee);
    }
    vis[f->vislen - 1] = save;
    bspfile_free(f);
}
