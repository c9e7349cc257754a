/*
 * bspfile.c - the .bsp reader and writer (bspfile.h).
 *
 * The file is copied once; the lumps the light step uses are converted
 * into the arrays of bspfile_t (every index checked against the lump it
 * points into), the rest stay bytes in f->data. The writer never
 * re-encodes a record it did not change: it copies each lump's bytes from
 * f->data, patching only the styles and lightofs fields of each face
 * record, and replaces the lighting and (optionally) the entities. That is
 * what makes a round trip byte-identical and keeps lumps this module does
 * not understand (clipnodes, Q2 brushes, areas) exactly as the compiler
 * wrote them.
 *
 * Workload: one pass over each lump; memory ~2x the file (the copy and the
 * converted arrays). Limits: BSPFILE_MAX_BYTES; 32-bit offsets.
 */
#include "bspfile.h"

#include "fs.h"
#include "qpalette.h"

#include <assert.h>
#include <errno.h>
#include <fcntl.h>
#include <float.h>
#include <limits.h>
#include <math.h>
#include <stdarg.h>
#include <stdio.h>
#include <stdlib.h>
#include <string.h>
#include <strings.h>
#include <sys/stat.h>
#include <unistd.h>

/* ---- the formats ------------------------------------------------------------ */

/* What a lump is for, independent of its index in a format's directory. */
enum {
    R_ENTITIES, R_PLANES, R_TEXTURES, R_VERTS, R_VIS, R_NODES, R_TEXINFO, R_FACES,
    R_LIGHTING, R_LEAFS, R_MARKSURF, R_EDGES, R_SURFEDGES, R_MODELS, R_COUNT
};

static const char *const bspfile__q1_names[15] = {
    "entities", "planes", "textures", "vertices", "visdata", "nodes", "texinfo", "faces",
    "lighting", "clipnodes", "leafs", "marksurfaces", "edges", "surfedges", "models"};
static const int bspfile__q1_role[R_COUNT] = {0, 1, 2, 3, 4, 5, 6, 7, 8, 10, 11, 12, 13, 14};

static const char *const bspfile__q2_names[19] = {
    "entities", "planes", "vertices", "visdata", "nodes", "texinfo", "faces", "lighting",
    "leafs", "leaffaces", "leafbrushes", "edges", "surfedges", "models", "brushes",
    "brushsides", "pop", "areas", "areaportals"};
static const int bspfile__q2_role[R_COUNT] = {0, 1, -1, 2, 3, 4, 5, 6, 7, 8, 9, 11, 12, 13};

/* Record sizes and field places per format. */
typedef struct bspfile__fmt {
    int nlumps;
    size_t header;                  /* bytes before the first lump */
    const char *const *names;
    const int *role;
    size_t face, node, leaf, mark, edge, texinfo, model;
    size_t face_styles, face_lightofs; /* field offsets inside a face record */
} bspfile__fmt_t;

static const bspfile__fmt_t bspfile__fmts[4] = {
    [BSPFILE_BSP29] = {15, 4 + 15 * 8, bspfile__q1_names, bspfile__q1_role, 20, 24, 28, 2, 4, 40, 64, 12, 16},
    [BSPFILE_BSP2] = {15, 4 + 15 * 8, bspfile__q1_names, bspfile__q1_role, 28, 44, 44, 4, 8, 40, 64, 20, 24},
    [BSPFILE_2PSB] = {15, 4 + 15 * 8, bspfile__q1_names, bspfile__q1_role, 28, 32, 32, 4, 8, 40, 64, 20, 24},
    [BSPFILE_IBSP38] = {19, 8 + 19 * 8, bspfile__q2_names, bspfile__q2_role, 20, 28, 28, 2, 4, 76, 48, 12, 16},
};

#define BSPFILE__TEX_SPECIAL 1
#define BSPFILE__SURF_SKY 0x4
#define BSPFILE__SURF_WARP 0x8
#define BSPFILE__SURF_NODRAW 0x80
#define BSPFILE__SURF_SKIP 0x200

/* ---- little-endian fields ----------------------------------------------------- */

static uint32_t bspfile__u32(const uint8_t *p)
{
    return (uint32_t)p[0] | (uint32_t)p[1] << 8 | (uint32_t)p[2] << 16 | (uint32_t)p[3] << 24;
}
static int32_t bspfile__i32(const uint8_t *p)
{
    uint32_t u = bspfile__u32(p);
    int32_t v;
    memcpy(&v, &u, sizeof v);
    return v;
}
static int bspfile__u16(const uint8_t *p) { return p[0] | p[1] << 8; }
static int bspfile__i16(const uint8_t *p) { return (int16_t)(uint16_t)bspfile__u16(p); }
static float bspfile__f32(const uint8_t *p)
{
    uint32_t u = bspfile__u32(p);
    float v;
    memcpy(&v, &u, sizeof v);
    return v;
}
static void bspfile__put32(uint8_t *p, uint32_t v)
{
    p[0] = (uint8_t)v;
    p[1] = (uint8_t)(v >> 8);
    p[2] = (uint8_t)(v >> 16);
    p[3] = (uint8_t)(v >> 24);
}

/* ---- parsing ------------------------------------------------------------------ */

typedef struct bspfile__parser {
    bspfile_t *f;
    const bspfile__fmt_t *fmt;
    rb_err_t *err;
} bspfile__parser_t;

/* "NAME: lump LUMP: what" (role < 0: "NAME: what"). */
static int bspfile__fail(bspfile__parser_t *P, int role, int code, const char *fmt, ...)
    __attribute__((format(printf, 4, 5)));
static int bspfile__fail(bspfile__parser_t *P, int role, int code, const char *fmt, ...)
{
    char what[200];
    va_list ap;
    va_start(ap, fmt);
    vsnprintf(what, sizeof what, fmt, ap);
    va_end(ap);
    if (role < 0)
        return rb_err_set(P->err, code, "%s: %s", P->f->name, what);
    return rb_err_set(P->err, code, "%s: lump %s: %s", P->f->name, P->fmt->names[P->fmt->role[role]], what);
}

/* "(0..n-1)" or "(the lump is empty)" for an index message. */
static const char *bspfile__range(char *buf, size_t cap, long long n, const char *what)
{
    if (n <= 0)
        snprintf(buf, cap, "(no %s)", what);
    else
        snprintf(buf, cap, "(0..%lld)", n - 1);
    return buf;
}

/* The lump of role r: its bytes and record count, after checking that its
 * length is a multiple of rec. */
static int bspfile__lump(bspfile__parser_t *P, int r, size_t rec, const uint8_t **p, int *n)
{
    int li = P->fmt->role[r];
    assert(li >= 0);
    const bspfile_lump_t *l = &P->f->lumps[li];
    if (l->len % rec)
        return bspfile__fail(P, r, RB_EPARSE, "length %zu is not a multiple of the record size %zu", l->len, rec);
    *p = P->f->data + l->offset;
    *n = (int)(l->len / rec); /* the file is at most 1 GiB: fits */
    return 0;
}

static int bspfile__directory(bspfile__parser_t *P)
{
    bspfile_t *f = P->f;
    const bspfile__fmt_t *fmt = P->fmt;
    f->nlumps = fmt->nlumps;
    const uint8_t *d = f->data + fmt->header - 8 * (size_t)fmt->nlumps;
    for (int i = 0; i < fmt->nlumps; i++) {
        int32_t ofs = bspfile__i32(d + 8 * i), len = bspfile__i32(d + 8 * i + 4);
        if (ofs < 0 || len < 0)
            return rb_err_set(P->err, RB_EPARSE, "%s: lump %s: negative offset %d or length %d", f->name,
                              fmt->names[i], ofs, len);
        if ((uint64_t)ofs + (uint64_t)len > f->len)
            return rb_err_set(P->err, RB_EPARSE, "%s: lump %s: offset %d + length %d past the end of the file (%zu bytes)",
                              f->name, fmt->names[i], ofs, len, f->len);
        if (len > 0 && (size_t)ofs < fmt->header)
            return rb_err_set(P->err, RB_EPARSE, "%s: lump %s: offset %d inside the header (%zu bytes)", f->name,
                              fmt->names[i], ofs, fmt->header);
        f->lumps[i].offset = (size_t)ofs;
        f->lumps[i].len = (size_t)len;
    }
    /* no two lumps may share bytes: the writer copies each on its own */
    for (int i = 0; i < fmt->nlumps; i++)
        for (int j = i + 1; j < fmt->nlumps; j++) {
            const bspfile_lump_t *a = &f->lumps[i], *b = &f->lumps[j];
            if (a->len && b->len && a->offset < b->offset + b->len && b->offset < a->offset + a->len)
                return rb_err_set(P->err, RB_EPARSE, "%s: lump %s (bytes %zu..%zu) overlaps lump %s (bytes %zu..%zu)",
                                  f->name, fmt->names[i], a->offset, a->offset + a->len - 1, fmt->names[j],
                                  b->offset, b->offset + b->len - 1);
        }
    return 0;
}

static int bspfile__entities(bspfile__parser_t *P)
{
    bspfile_t *f = P->f;
    const bspfile_lump_t *l = &f->lumps[P->fmt->role[R_ENTITIES]];
    const char *s = (const char *)f->data + l->offset;
    size_t n = 0;
    while (n < l->len && s[n])
        n++;
    f->entities = rb_malloc(n + 1);
    memcpy(f->entities, s, n);
    f->entities[n] = 0;
    f->entities_len = n;
    return 0;
}

static int bspfile__planes(bspfile__parser_t *P)
{
    const uint8_t *p;
    int n, rc = bspfile__lump(P, R_PLANES, 20, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    f->planes = rb_calloc((size_t)n, sizeof *f->planes);
    f->nplanes = n;
    for (int i = 0; i < n; i++, p += 20) {
        bspfile_plane_t *pl = &f->planes[i];
        pl->n = v3(bspfile__f32(p), bspfile__f32(p + 4), bspfile__f32(p + 8));
        pl->d = bspfile__f32(p + 12);
        pl->type = bspfile__i32(p + 16);
        if (!v3_finite(pl->n) || !isfinite(pl->d))
            return bspfile__fail(P, R_PLANES, RB_EPARSE, "plane %d is not finite", i);
    }
    return 0;
}

static int bspfile__verts(bspfile__parser_t *P)
{
    const uint8_t *p;
    int n, rc = bspfile__lump(P, R_VERTS, 12, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    f->verts = rb_calloc((size_t)n, sizeof *f->verts);
    f->nverts = n;
    for (int i = 0; i < n; i++, p += 12) {
        f->verts[i] = v3(bspfile__f32(p), bspfile__f32(p + 4), bspfile__f32(p + 8));
        if (!v3_finite(f->verts[i]))
            return bspfile__fail(P, R_VERTS, RB_EPARSE, "vertex %d is not finite", i);
    }
    return 0;
}

static int bspfile__edges(bspfile__parser_t *P)
{
    const uint8_t *p;
    size_t rec = P->fmt->edge;
    int n, rc = bspfile__lump(P, R_EDGES, rec, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    f->edges = rb_calloc((size_t)n, sizeof *f->edges);
    f->nedges = n;
    char r[48];
    for (int i = 0; i < n; i++, p += rec)
        for (int k = 0; k < 2; k++) {
            uint32_t v = rec == 4 ? (uint32_t)bspfile__u16(p + 2 * k) : bspfile__u32(p + 4 * k);
            if (v >= (uint32_t)f->nverts)
                return bspfile__fail(P, R_EDGES, RB_EPARSE, "edge %d vertex %u out of range %s", i, v,
                                     bspfile__range(r, sizeof r, f->nverts, "vertices"));
            f->edges[i][k] = (int)v;
        }
    return 0;
}

static int bspfile__surfedges(bspfile__parser_t *P)
{
    const uint8_t *p;
    int n, rc = bspfile__lump(P, R_SURFEDGES, 4, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    f->surfedges = rb_calloc((size_t)n, sizeof *f->surfedges);
    f->nsurfedges = n;
    char r[48];
    for (int i = 0; i < n; i++, p += 4) {
        int32_t e = bspfile__i32(p);
        /* -e of INT32_MIN does not exist: compare in 64 bits */
        long long a = e < 0 ? -(long long)e : e;
        if (a >= f->nedges)
            return bspfile__fail(P, R_SURFEDGES, RB_EPARSE, "surfedge %d edge %d out of range %s", i, e,
                                 bspfile__range(r, sizeof r, f->nedges, "edges"));
        f->surfedges[i] = e;
    }
    return 0;
}

/* sRGB-encoded byte to linear 0..1 (the IEC 61966-2-1 curve). */
static double bspfile__srgb_linear(int c)
{
    double x = c / 255.0;
    return x <= 0.04045 ? x / 12.92 : pow((x + 0.055) / 1.055, 2.4);
}

/* Quake's miptex lump: int32 count, int32 offsets[count] (from the lump's
 * start, -1 = not in the file), each miptex a 40-byte header {name[16],
 * width, height, offsets[4] from the miptex's start} and, when offsets[0]
 * is not 0, width x height palette indices of the full-size mip. The mean
 * colour: each palette colour sRGB-decoded to linear, then averaged over
 * the pixels (index 255 is skipped in '{' textures, where it is
 * transparent); averaging the encoded bytes would darken every mixed
 * texture. */
static int bspfile__textures(bspfile__parser_t *P)
{
    bspfile_t *f = P->f;
    const bspfile_lump_t *l = &f->lumps[P->fmt->role[R_TEXTURES]];
    if (l->len == 0)
        return 0;
    const uint8_t *base = f->data + l->offset;
    if (l->len < 4)
        return bspfile__fail(P, R_TEXTURES, RB_EPARSE, "%zu bytes, too short for the texture count", l->len);
    int32_t n = bspfile__i32(base);
    if (n < 0 || 4 + 4 * (uint64_t)n > l->len)
        return bspfile__fail(P, R_TEXTURES, RB_EPARSE, "texture count %d does not fit the lump (%zu bytes)", n, l->len);
    f->textures = rb_calloc((size_t)n, sizeof *f->textures);
    f->ntextures = n;
    double lin[256][3];
    int have_lin = 0;
    for (int i = 0; i < n; i++) {
        bspfile_texture_t *t = &f->textures[i];
        t->mean = v3(0.5, 0.5, 0.5);
        int32_t ofs = bspfile__i32(base + 4 + 4 * (size_t)i);
        if (ofs == -1)
            continue;
        if (ofs < 0 || (uint64_t)ofs + 40 > l->len)
            return bspfile__fail(P, R_TEXTURES, RB_EPARSE, "miptex %d offset %d out of the lump (%zu bytes)", i, ofs,
                                 l->len);
        const uint8_t *m = base + ofs;
        memcpy(t->name, m, 16);
        t->name[16] = 0;
        uint32_t w = bspfile__u32(m + 16), h = bspfile__u32(m + 20), pix = bspfile__u32(m + 24);
        if (w > 32768 || h > 32768)
            return bspfile__fail(P, R_TEXTURES, RB_EPARSE, "miptex %d ('%s') size %ux%u over 32768", i, t->name, w, h);
        t->width = (int)w;
        t->height = (int)h;
        if (pix == 0 || w == 0 || h == 0)
            continue; /* the pixels live in a wad */
        if ((uint64_t)ofs + pix + (uint64_t)w * h > l->len)
            return bspfile__fail(P, R_TEXTURES, RB_EPARSE, "miptex %d ('%s') pixels at %u + %ux%u past the lump (%zu bytes)",
                                 i, t->name, pix, w, h, l->len);
        if (!have_lin) {
            for (int c = 0; c < 256; c++)
                for (int k = 0; k < 3; k++)
                    lin[c][k] = bspfile__srgb_linear(qpalette_rgb[3 * c + k]);
            have_lin = 1;
        }
        const uint8_t *px = m + pix;
        int skip255 = t->name[0] == '{';
        double sum[3] = {0, 0, 0};
        size_t cnt = 0, npx = (size_t)w * h;
        for (size_t k = 0; k < npx; k++) {
            if (skip255 && px[k] == 255)
                continue;
            for (int c = 0; c < 3; c++)
                sum[c] += lin[px[k]][c];
            cnt++;
        }
        t->has_pixels = 1;
        if (cnt)
            t->mean = v3(sum[0] / (double)cnt, sum[1] / (double)cnt, sum[2] / (double)cnt);
    }
    return 0;
}

static int bspfile__texinfo(bspfile__parser_t *P)
{
    const uint8_t *p;
    size_t rec = P->fmt->texinfo;
    int n, rc = bspfile__lump(P, R_TEXINFO, rec, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    int q2 = f->format == BSPFILE_IBSP38;
    f->texinfo = rb_calloc((size_t)n, sizeof *f->texinfo);
    f->ntexinfo = n;
    for (int i = 0; i < n; i++, p += rec) {
        bspfile_texinfo_t *t = &f->texinfo[i];
        for (int a = 0; a < 2; a++)
            for (int k = 0; k < 4; k++) {
                t->vecs[a][k] = bspfile__f32(p + 16 * a + 4 * k);
                if (!isfinite(t->vecs[a][k]))
                    return bspfile__fail(P, R_TEXINFO, RB_EPARSE, "texinfo %d vector is not finite", i);
            }
        if (q2) {
            t->miptex = -1;
            t->flags = bspfile__i32(p + 32);
            t->value = bspfile__i32(p + 36);
            memcpy(t->name, p + 40, 32);
            t->name[32] = 0;
        } else {
            int32_t m = bspfile__i32(p + 32);
            t->flags = bspfile__i32(p + 36);
            /* engines draw a missing texture here, they do not refuse the file */
            t->miptex = (m >= 0 && m < f->ntextures && f->textures[m].name[0]) ? m : -1;
            if (t->miptex >= 0)
                memcpy(t->name, f->textures[m].name, 17);
        }
    }
    return 0;
}

static int bspfile__faces(bspfile__parser_t *P)
{
    const uint8_t *p;
    size_t rec = P->fmt->face;
    int n, rc = bspfile__lump(P, R_FACES, rec, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    f->faces = rb_calloc((size_t)n, sizeof *f->faces);
    f->nfaces = n;
    char r[48];
    for (int i = 0; i < n; i++, p += rec) {
        bspfile_face_t *fc = &f->faces[i];
        long long plane, side, firstedge, numedges, texinfo;
        if (rec == 20) {
            plane = bspfile__u16(p);
            side = bspfile__u16(p + 2);
            firstedge = bspfile__i32(p + 4);
            numedges = bspfile__u16(p + 8);
            texinfo = bspfile__u16(p + 10);
        } else {
            plane = bspfile__i32(p);
            side = bspfile__i32(p + 4);
            firstedge = bspfile__i32(p + 8);
            numedges = bspfile__i32(p + 12);
            texinfo = bspfile__i32(p + 16);
        }
        memcpy(fc->styles, p + P->fmt->face_styles, 4);
        fc->lightofs = bspfile__i32(p + P->fmt->face_lightofs);
        if (plane < 0 || plane >= f->nplanes)
            return bspfile__fail(P, R_FACES, RB_EPARSE, "face %d plane %lld out of range %s", i, plane,
                                 bspfile__range(r, sizeof r, f->nplanes, "planes"));
        if (numedges < 3)
            return bspfile__fail(P, R_FACES, RB_EPARSE, "face %d has %lld edges (at least 3)", i, numedges);
        if (firstedge < 0 || firstedge + numedges > f->nsurfedges)
            return bspfile__fail(P, R_FACES, RB_EPARSE, "face %d surfedges %lld + %lld out of range %s", i, firstedge,
                                 numedges, bspfile__range(r, sizeof r, f->nsurfedges, "surfedges"));
        if (texinfo < 0 || texinfo >= f->ntexinfo)
            return bspfile__fail(P, R_FACES, RB_EPARSE, "face %d texinfo %lld out of range %s", i, texinfo,
                                 bspfile__range(r, sizeof r, f->ntexinfo, "texinfo"));
        if (fc->lightofs < -1 || (fc->lightofs >= 0 && (size_t)fc->lightofs > f->lightlen))
            return bspfile__fail(P, R_FACES, RB_EPARSE, "face %d lightofs %d out of the lighting lump (%zu bytes)", i,
                                 fc->lightofs, f->lightlen);
        fc->plane = (int)plane;
        fc->side = side != 0;
        fc->firstedge = (int)firstedge;
        fc->numedges = (int)numedges;
        fc->texinfo = (int)texinfo;
    }
    return 0;
}

/* The lightmap of every face that has one must lie inside the lighting
 * lump, so a caller may read it without checking. A face whose extents
 * the engines refuse is left to bspfile_face_extents to report. */
static int bspfile__face_light(bspfile__parser_t *P)
{
    bspfile_t *f = P->f;
    size_t bpp = (size_t)bspfile_luxel_bytes(f);
    for (int i = 0; i < f->nfaces; i++) {
        const bspfile_face_t *fc = &f->faces[i];
        int ns = 0;
        for (int k = 0; k < BSPFILE_MAX_STYLES; k++)
            ns += fc->styles[k] != BSPFILE_NO_STYLE;
        int w, h;
        if (fc->lightofs < 0 || ns == 0 || bspfile_face_grid(f, i, &w, &h, NULL) != 0)
            continue;
        uint64_t need = (uint64_t)w * (uint64_t)h * (uint64_t)ns * bpp;
        if ((uint64_t)fc->lightofs + need > f->lightlen)
            return bspfile__fail(P, R_FACES, RB_EPARSE,
                                 "face %d lightmap (offset %d, %dx%d luxels, %d styles) past the lighting lump (%zu bytes)",
                                 i, fc->lightofs, w, h, ns, f->lightlen);
    }
    return 0;
}

static int bspfile__marksurfaces(bspfile__parser_t *P)
{
    const uint8_t *p;
    size_t rec = P->fmt->mark;
    int n, rc = bspfile__lump(P, R_MARKSURF, rec, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    f->marksurfaces = rb_calloc((size_t)n, sizeof *f->marksurfaces);
    f->nmarksurfaces = n;
    char r[48];
    for (int i = 0; i < n; i++, p += rec) {
        uint32_t m = rec == 2 ? (uint32_t)bspfile__u16(p) : bspfile__u32(p);
        if (m >= (uint32_t)f->nfaces)
            return bspfile__fail(P, R_MARKSURF, RB_EPARSE, "entry %d face %u out of range %s", i, m,
                                 bspfile__range(r, sizeof r, f->nfaces, "faces"));
        f->marksurfaces[i] = (int)m;
    }
    return 0;
}

/* BSP29 and Q2 store bounds as int16, BSP2 as floats, 2PSB as int16. */
static void bspfile__bounds(const uint8_t *p, int floats, vec3_t *mins, vec3_t *maxs)
{
    double v[6];
    for (int k = 0; k < 6; k++)
        v[k] = floats ? bspfile__f32(p + 4 * k) : bspfile__i16(p + 2 * k);
    *mins = v3(v[0], v[1], v[2]);
    *maxs = v3(v[3], v[4], v[5]);
}

static int bspfile__nodes(bspfile__parser_t *P)
{
    const uint8_t *p;
    size_t rec = P->fmt->node;
    int n, rc = bspfile__lump(P, R_NODES, rec, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    f->nodes = rb_calloc((size_t)n, sizeof *f->nodes);
    f->nnodes = n;
    char r[48];
    for (int i = 0; i < n; i++, p += rec) {
        bspfile_node_t *nd = &f->nodes[i];
        int32_t plane = bspfile__i32(p);
        long long ff, nf;
        if (f->format == BSPFILE_BSP29) {
            /* unsigned, as the engines that lifted the 32767 limit read
             * it: below the node count a node, else the leaf 0xffff - c */
            for (int k = 0; k < 2; k++) {
                int c = bspfile__u16(p + 4 + 2 * k);
                nd->children[k] = c < n ? c : -1 - (0xffff - c);
            }
            bspfile__bounds(p + 8, 0, &nd->mins, &nd->maxs);
            ff = bspfile__u16(p + 20);
            nf = bspfile__u16(p + 22);
        } else {
            for (int k = 0; k < 2; k++)
                nd->children[k] = bspfile__i32(p + 4 + 4 * k);
            int fl = f->format == BSPFILE_BSP2;
            bspfile__bounds(p + 12, fl, &nd->mins, &nd->maxs);
            size_t at = 12 + (fl ? 24 : 12);
            if (f->format == BSPFILE_IBSP38) {
                ff = bspfile__u16(p + at);
                nf = bspfile__u16(p + at + 2);
            } else {
                ff = bspfile__u32(p + at);
                nf = bspfile__u32(p + at + 4);
            }
        }
        if (plane < 0 || plane >= f->nplanes)
            return bspfile__fail(P, R_NODES, RB_EPARSE, "node %d plane %d out of range %s", i, plane,
                                 bspfile__range(r, sizeof r, f->nplanes, "planes"));
        nd->plane = plane;
        for (int k = 0; k < 2; k++) {
            int c = nd->children[k];
            if (c >= n || (c < 0 && -1LL - c >= f->nleafs))
                return bspfile__fail(P, R_NODES, RB_EPARSE, "node %d child %d (%s %lld) out of range %s", i, k,
                                     c >= 0 ? "node" : "leaf", c >= 0 ? (long long)c : -1LL - c,
                                     c >= 0 ? bspfile__range(r, sizeof r, n, "nodes")
                                            : bspfile__range(r, sizeof r, f->nleafs, "leafs"));
        }
        if (ff + nf > f->nfaces)
            return bspfile__fail(P, R_NODES, RB_EPARSE, "node %d faces %lld + %lld out of range %s", i, ff, nf,
                                 bspfile__range(r, sizeof r, f->nfaces, "faces"));
        nd->firstface = (int)ff;
        nd->numfaces = (int)nf;
    }
    return 0;
}

static int bspfile__leafs(bspfile__parser_t *P)
{
    const uint8_t *p;
    size_t rec = P->fmt->leaf;
    int n, rc = bspfile__lump(P, R_LEAFS, rec, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    if (n == 0)
        return bspfile__fail(P, R_LEAFS, RB_EPARSE, "no leafs");
    f->leafs = rb_calloc((size_t)n, sizeof *f->leafs);
    f->nleafs = n;
    char r[48];
    for (int i = 0; i < n; i++, p += rec) {
        bspfile_leaf_t *lf = &f->leafs[i];
        long long fm, nm;
        lf->contents = bspfile__i32(p);
        lf->visofs = -1;
        lf->cluster = lf->area = -1;
        if (f->format == BSPFILE_IBSP38) {
            lf->cluster = bspfile__i16(p + 4);
            lf->area = bspfile__i16(p + 6);
            bspfile__bounds(p + 8, 0, &lf->mins, &lf->maxs);
            fm = bspfile__u16(p + 20);
            nm = bspfile__u16(p + 22);
            if (lf->cluster < -1 || (f->nclusters > 0 && lf->cluster >= f->nclusters))
                return bspfile__fail(P, R_LEAFS, RB_EPARSE, "leaf %d cluster %d out of range %s", i, lf->cluster,
                                     bspfile__range(r, sizeof r, f->nclusters, "clusters"));
        } else {
            int32_t vo = bspfile__i32(p + 4);
            int fl = f->format == BSPFILE_BSP2;
            bspfile__bounds(p + 8, fl, &lf->mins, &lf->maxs);
            size_t at = 8 + (fl ? 24 : 12);
            if (f->format == BSPFILE_BSP29) {
                fm = bspfile__u16(p + at);
                nm = bspfile__u16(p + at + 2);
            } else {
                fm = bspfile__u32(p + at);
                nm = bspfile__u32(p + at + 4);
            }
            /* without visdata the compilers leave 0 or -1 here: both mean none */
            if (f->vislen == 0)
                vo = -1;
            if (vo < -1 || (vo >= 0 && (size_t)vo >= f->vislen))
                return bspfile__fail(P, R_LEAFS, RB_EPARSE, "leaf %d visofs %d out of the visdata (%zu bytes)", i, vo,
                                     f->vislen);
            lf->visofs = vo;
        }
        if (fm + nm > f->nmarksurfaces)
            return bspfile__fail(P, R_LEAFS, RB_EPARSE, "leaf %d marksurfaces %lld + %lld out of range %s", i, fm,
                                 nm, bspfile__range(r, sizeof r, f->nmarksurfaces, "marksurfaces"));
        lf->firstmarksurface = (int)fm;
        lf->nummarksurfaces = (int)nm;
    }
    return 0;
}

static int bspfile__models(bspfile__parser_t *P)
{
    const uint8_t *p;
    size_t rec = P->fmt->model;
    int n, rc = bspfile__lump(P, R_MODELS, rec, &p, &n);
    if (rc)
        return rc;
    bspfile_t *f = P->f;
    if (n == 0)
        return bspfile__fail(P, R_MODELS, RB_EPARSE, "no models (the world is model 0)");
    f->models = rb_calloc((size_t)n, sizeof *f->models);
    f->nmodels = n;
    char r[48];
    for (int i = 0; i < n; i++, p += rec) {
        bspfile_model_t *m = &f->models[i];
        double v[9];
        for (int k = 0; k < 9; k++)
            v[k] = bspfile__f32(p + 4 * k);
        m->mins = v3(v[0], v[1], v[2]);
        m->maxs = v3(v[3], v[4], v[5]);
        m->origin = v3(v[6], v[7], v[8]);
        long long ff, nf;
        m->headnode = bspfile__i32(p + 36);
        if (f->format == BSPFILE_IBSP38) {
            m->visleafs = 0;
            ff = bspfile__i32(p + 40);
            nf = bspfile__i32(p + 44);
        } else {
            m->visleafs = bspfile__i32(p + 52);
            ff = bspfile__i32(p + 56);
            nf = bspfile__i32(p + 60);
        }
        int h = m->headnode;
        if (h >= f->nnodes || (h < 0 && -1LL - h >= f->nleafs))
            return bspfile__fail(P, R_MODELS, RB_EPARSE, "model %d headnode %d out of range %s", i, h,
                                 bspfile__range(r, sizeof r, f->nnodes, "nodes"));
        if (ff < 0 || nf < 0 || ff + nf > f->nfaces)
            return bspfile__fail(P, R_MODELS, RB_EPARSE, "model %d faces %lld + %lld out of range %s", i, ff,
                                 nf, bspfile__range(r, sizeof r, f->nfaces, "faces"));
        /* visleafs bits name leafs 1..visleafs */
        if (m->visleafs < 0 || m->visleafs > f->nleafs - 1)
            return bspfile__fail(P, R_MODELS, RB_EPARSE, "model %d visleafs %d out of range (0..%d)", i, m->visleafs,
                                 f->nleafs - 1);
        m->firstface = (int)ff;
        m->numfaces = (int)nf;
    }
    return 0;
}

/* Q2 visdata: int32 numclusters, then per cluster int32 offsets of its
 * compressed PVS and PHS rows from the lump's start. */
static int bspfile__q2vis(bspfile__parser_t *P)
{
    bspfile_t *f = P->f;
    if (f->vislen == 0)
        return 0;
    if (f->vislen < 4)
        return bspfile__fail(P, R_VIS, RB_EPARSE, "%zu bytes, too short for the cluster count", f->vislen);
    int32_t n = bspfile__i32(f->visdata);
    if (n < 0 || 4 + 8 * (uint64_t)n > f->vislen)
        return bspfile__fail(P, R_VIS, RB_EPARSE, "cluster count %d does not fit the lump (%zu bytes)", n, f->vislen);
    for (int32_t c = 0; c < n; c++)
        for (int k = 0; k < 2; k++) {
            int32_t o = bspfile__i32(f->visdata + 4 + 8 * (size_t)c + 4 * k);
            if (o < 0 || (size_t)o >= f->vislen)
                return bspfile__fail(P, R_VIS, RB_EPARSE, "cluster %d %s offset %d out of the lump (%zu bytes)", c,
                                     k ? "PHS" : "PVS", o, f->vislen);
        }
    f->nclusters = n;
    return 0;
}

/* The BSPX directory, where FTE and ericw-tools look for it: at the end
 * of the last standard lump rounded up to 4 bytes. Anything else there is
 * not a directory (trailing bytes are ignored, as the engines do). */
static int bspfile__bspx(bspfile__parser_t *P)
{
    bspfile_t *f = P->f;
    size_t end = 0;
    for (int i = 0; i < f->nlumps; i++)
        end = RB_MAX(end, f->lumps[i].offset + f->lumps[i].len);
    end = (end + 3) & ~(size_t)3;
    if (end + 8 > f->len || memcmp(f->data + end, "BSPX", 4))
        return 0;
    uint32_t n = bspfile__u32(f->data + end + 4);
    if (n > BSPFILE_MAX_BSPX)
        return bspfile__fail(P, -1, RB_ELIMIT, "BSPX: %u lumps (at most %d are kept)", n, BSPFILE_MAX_BSPX);
    if (end + 8 + 32 * (uint64_t)n > f->len)
        return bspfile__fail(P, -1, RB_EPARSE, "BSPX: directory of %u lumps past the end of the file (%zu bytes)", n,
                             f->len);
    for (uint32_t i = 0; i < n; i++) {
        const uint8_t *e = f->data + end + 8 + 32 * (size_t)i;
        bspfile_bspx_t *x = &f->bspx[i];
        memcpy(x->name, e, 24);
        x->name[24] = 0;
        uint32_t o = bspfile__u32(e + 24), l = bspfile__u32(e + 28);
        if ((uint64_t)o + l > f->len)
            return bspfile__fail(P, -1, RB_EPARSE, "BSPX: lump '%s' offset %u + length %u past the end of the file (%zu bytes)",
                                 x->name, o, l, f->len);
        x->offset = o;
        x->len = l;
    }
    f->nbspx = (int)n;
    return 0;
}

static int bspfile__header(bspfile__parser_t *P)
{
    bspfile_t *f = P->f;
    if (f->len < 4)
        return bspfile__fail(P, -1, RB_EPARSE, "%zu bytes, too short for a .bsp header", f->len);
    const uint8_t *d = f->data;
    int32_t v = bspfile__i32(d);
    if (v == 29)
        f->format = BSPFILE_BSP29;
    else if (!memcmp(d, "BSP2", 4))
        f->format = BSPFILE_BSP2;
    else if (!memcmp(d, "2PSB", 4))
        f->format = BSPFILE_2PSB;
    else if (!memcmp(d, "IBSP", 4)) {
        if (f->len < 8)
            return bspfile__fail(P, -1, RB_EPARSE, "%zu bytes, too short for a Quake 2 header", f->len);
        int32_t ver = bspfile__i32(d + 4);
        if (ver != 38)
            return bspfile__fail(P, -1, RB_EPARSE, "IBSP version %d (only 38, Quake 2, is read)", ver);
        f->format = BSPFILE_IBSP38;
    } else if (v == 30)
        return bspfile__fail(P, -1, RB_EPARSE, "BSP version 30 (Half-Life) is not read");
    else
        return bspfile__fail(P, -1, RB_EPARSE,
                             "not a Quake .bsp (first bytes %02x %02x %02x %02x: neither version 29, BSP2, 2PSB nor IBSP)",
                             d[0], d[1], d[2], d[3]);
    P->fmt = &bspfile__fmts[f->format];
    if (f->len < P->fmt->header)
        return bspfile__fail(P, -1, RB_EPARSE, "%zu bytes, too short for the header (%zu)", f->len, P->fmt->header);
    return 0;
}

int bspfile_parse(const uint8_t *buf, size_t len, const char *name, bspfile_t **out, rb_err_t *err)
{
    *out = NULL;
    if (len > BSPFILE_MAX_BYTES)
        return rb_err_set(err, RB_ELIMIT, "%s: %zu bytes, over the limit of %zu", name, len, BSPFILE_MAX_BYTES);
    bspfile_t *f = rb_calloc(1, sizeof *f);
    f->name = rb_strdup(name);
    f->data = rb_malloc(len);
    if (len)
        memcpy(f->data, buf, len);
    f->len = len;
    bspfile__parser_t P = {f, NULL, err};
    int rc = bspfile__header(&P);
    if (rc == 0)
        rc = bspfile__directory(&P);
    if (rc == 0) {
        const bspfile_lump_t *v = &f->lumps[P.fmt->role[R_VIS]], *l = &f->lumps[P.fmt->role[R_LIGHTING]];
        f->visdata = f->data + v->offset;
        f->vislen = v->len;
        f->lighting = f->data + l->offset;
        f->lightlen = l->len;
    }
    /* in dependency order: what an index points into is read first */
    if (rc == 0)
        rc = bspfile__entities(&P);
    if (rc == 0)
        rc = bspfile__planes(&P);
    if (rc == 0 && f->format != BSPFILE_IBSP38)
        rc = bspfile__textures(&P);
    if (rc == 0)
        rc = bspfile__texinfo(&P);
    if (rc == 0)
        rc = bspfile__verts(&P);
    if (rc == 0)
        rc = bspfile__edges(&P);
    if (rc == 0)
        rc = bspfile__surfedges(&P);
    if (rc == 0)
        rc = bspfile__faces(&P);
    if (rc == 0)
        rc = bspfile__face_light(&P);
    if (rc == 0)
        rc = bspfile__marksurfaces(&P);
    if (rc == 0 && f->format == BSPFILE_IBSP38)
        rc = bspfile__q2vis(&P);
    if (rc == 0)
        rc = bspfile__leafs(&P);
    if (rc == 0)
        rc = bspfile__nodes(&P);
    if (rc == 0)
        rc = bspfile__models(&P);
    if (rc == 0)
        rc = bspfile__bspx(&P);
    if (rc) {
        bspfile_free(f);
        return rc;
    }
    *out = f;
    return 0;
}

int bspfile_load(const char *path, bspfile_t **out, rb_err_t *err)
{
    char *buf;
    size_t len;
    *out = NULL;
    int rc = fs_read_file(path, BSPFILE_MAX_BYTES, &buf, &len, err);
    if (rc)
        return rc;
    rc = bspfile_parse((const uint8_t *)buf, len, path, out, err);
    free(buf);
    return rc;
}

void bspfile_free(bspfile_t *f)
{
    if (!f)
        return;
    free(f->name);
    free(f->data);
    free(f->entities);
    free(f->planes);
    free(f->textures);
    free(f->verts);
    free(f->nodes);
    free(f->texinfo);
    free(f->faces);
    free(f->leafs);
    free(f->marksurfaces);
    free(f->edges);
    free(f->surfedges);
    free(f->models);
    free(f);
}

const char *bspfile_lump_name(const bspfile_t *f, int lump)
{
    const bspfile__fmt_t *fmt = &bspfile__fmts[f->format];
    return lump >= 0 && lump < fmt->nlumps ? fmt->names[lump] : "?";
}

int bspfile_luxel_bytes(const bspfile_t *f)
{
    return f->format == BSPFILE_IBSP38 ? 3 : 1;
}

/* ---- faces -------------------------------------------------------------------- */

int bspfile_face_points(const bspfile_t *f, int face, vec3_t *out, int max)
{
    assert(face >= 0 && face < f->nfaces);
    const bspfile_face_t *fc = &f->faces[face];
    if (fc->numedges > max)
        return -1;
    for (int i = 0; i < fc->numedges; i++) {
        int e = f->surfedges[fc->firstedge + i];
        out[i] = f->verts[e >= 0 ? f->edges[e][0] : f->edges[-e][1]];
    }
    return fc->numedges;
}

/* Which faces get a lightmap is the light compiler's choice, and the
 * engines read what it wrote; this is ericw-tools' rule (its
 * surf_is_lightmapped), checked against its output in test-bspfile.c:
 * Quake: not TEX_SPECIAL (sky, liquids) and not the "skip" or "trigger"
 * texture; Q2: not SURF_NODRAW or SURF_SKIP, not a ".../trigger" texture
 * (sky and warp faces do get one: models over the sky are lit from it). */
int bspfile_face_lit(const bspfile_t *f, int face)
{
    assert(face >= 0 && face < f->nfaces);
    const bspfile_texinfo_t *ti = &f->texinfo[f->faces[face].texinfo];
    if (f->format == BSPFILE_IBSP38) {
        size_t n = strlen(ti->name);
        if (n >= 8 && !strcmp(ti->name + n - 8, "/trigger"))
            return 0;
        return !(ti->flags & (BSPFILE__SURF_NODRAW | BSPFILE__SURF_SKIP));
    }
    if (!strcasecmp(ti->name, "skip") || !strcasecmp(ti->name, "trigger"))
        return 0;
    return !(ti->flags & BSPFILE__TEX_SPECIAL);
}

/* Faces whose extents the engines check: those they build a lightmap
 * for. Quake: not TEX_SPECIAL (QuakeSpasm, Ironwail); Q2 engines never
 * build one for sky, warp or nodraw faces. */
static int bspfile__extents_checked(const bspfile_t *f, int face)
{
    int flags = f->texinfo[f->faces[face].texinfo].flags;
    if (f->format == BSPFILE_IBSP38)
        return !(flags & (BSPFILE__SURF_SKY | BSPFILE__SURF_WARP | BSPFILE__SURF_NODRAW));
    return !(flags & BSPFILE__TEX_SPECIAL);
}

/* The engines (Quake's CalcSurfaceExtents as QuakeSpasm and Ironwail keep
 * it, and ericw-tools' light) compute each vertex's s and t from the
 * file's floats at more than float precision (double; x87's 80 bits in
 * the original), store the sum in a float, keep the float minimum and
 * maximum, and round floor(min / 16) and ceil(max / 16) of those floats.
 * Rounding the sum to float before floor/ceil is what decides a face whose
 * bound lands within float precision of a multiple of 16. */
int bspfile_face_extents(const bspfile_t *f, int face, int texmins[2], int extents[2], rb_err_t *err)
{
    assert(face >= 0 && face < f->nfaces);
    const bspfile_face_t *fc = &f->faces[face];
    const bspfile_texinfo_t *ti = &f->texinfo[fc->texinfo];
    float mins[2] = {FLT_MAX, FLT_MAX}, maxs[2] = {-FLT_MAX, -FLT_MAX};
    for (int i = 0; i < fc->numedges; i++) {
        int e = f->surfedges[fc->firstedge + i];
        vec3_t v = f->verts[e >= 0 ? f->edges[e][0] : f->edges[-e][1]];
        for (int j = 0; j < 2; j++) {
            double d = v.x * ti->vecs[j][0] + v.y * ti->vecs[j][1] + v.z * ti->vecs[j][2] + ti->vecs[j][3];
            /* a double beyond float range has no float value: refuse it
             * before the conversion (it would be undefined) */
            if (!(fabs(d) < 1e30))
                return rb_err_set(err, RB_EPARSE, "%s: face %d: texture coordinate %g out of range", f->name, face, d);
            float val = (float)d;
            mins[j] = val < mins[j] ? val : mins[j];
            maxs[j] = val > maxs[j] ? val : maxs[j];
        }
    }
    int checked = bspfile__extents_checked(f, face);
    for (int j = 0; j < 2; j++) {
        double lo = floor(mins[j] / 16.0f), hi = ceil(maxs[j] / 16.0f);
        if (!(fabs(lo) < (1 << 26) && fabs(hi) < (1 << 26)))
            return rb_err_set(err, RB_EPARSE, "%s: face %d: texture coordinates %g..%g out of range", f->name, face,
                              (double)mins[j], (double)maxs[j]);
        texmins[j] = (int)lo * 16;
        extents[j] = ((int)hi - (int)lo) * 16;
    }
    for (int j = 0; j < 2; j++)
        if (checked && extents[j] > BSPFILE_MAX_EXTENT)
            return rb_err_set(err, RB_EPARSE,
                              "%s: face %d: %s extents %d texture units over the engines' limit of %d (texture '%s')",
                              f->name, face, j ? "t" : "s", extents[j], BSPFILE_MAX_EXTENT, ti->name);
    return 0;
}

int bspfile_face_grid(const bspfile_t *f, int face, int *w, int *h, rb_err_t *err)
{
    int mins[2], ext[2];
    int rc = bspfile_face_extents(f, face, mins, ext, err);
    if (rc)
        return rc;
    *w = (ext[0] >> 4) + 1;
    *h = (ext[1] >> 4) + 1;
    return 0;
}

/* ---- visibility --------------------------------------------------------------- */

int bspfile_pvs_row_bytes(const bspfile_t *f)
{
    if (f->format == BSPFILE_IBSP38)
        return (f->nclusters + 7) / 8;
    return (f->models[0].visleafs + 7) / 8;
}

/* Quake's run-length rows: a non-zero byte is itself, a zero byte is
 * followed by a count of zero bytes. Decompresses need bytes from
 * visdata + ofs into row; a run longer than the row is cut. */
static int bspfile__decompress(const bspfile_t *f, size_t ofs, uint8_t *row, int need)
{
    const uint8_t *in = f->visdata + ofs, *end = f->visdata + f->vislen;
    int o = 0;
    while (o < need) {
        if (in >= end)
            return RB_EPARSE;
        if (*in) {
            row[o++] = *in++;
            continue;
        }
        if (in + 1 >= end)
            return RB_EPARSE;
        int c = in[1];
        in += 2;
        while (c-- > 0 && o < need)
            row[o++] = 0;
    }
    return 0;
}

int bspfile_cluster_pvs(const bspfile_t *f, int cluster, uint8_t *row, int row_bytes)
{
    int need = bspfile_pvs_row_bytes(f);
    if (f->format != BSPFILE_IBSP38 || row_bytes < need || row_bytes < 0)
        return RB_EINVAL;
    memset(row, 0, (size_t)row_bytes);
    if (f->nclusters == 0) {
        return 0;
    }
    if (cluster < 0 || cluster >= f->nclusters)
        return cluster == -1 ? 0 : RB_EINVAL; /* -1: a solid leaf sees nothing */
    size_t ofs = (size_t)bspfile__i32(f->visdata + 4 + 8 * (size_t)cluster); /* checked at parse */
    return bspfile__decompress(f, ofs, row, need);
}

int bspfile_leaf_pvs(const bspfile_t *f, int leaf, uint8_t *row, int row_bytes)
{
    if (leaf < 0 || leaf >= f->nleafs || row_bytes < 0)
        return RB_EINVAL;
    if (f->format == BSPFILE_IBSP38) {
        if (f->nclusters == 0) {
            memset(row, 0xff, (size_t)row_bytes);
            return 0;
        }
        return bspfile_cluster_pvs(f, f->leafs[leaf].cluster, row, row_bytes);
    }
    int need = bspfile_pvs_row_bytes(f);
    if (row_bytes < need)
        return RB_EINVAL;
    memset(row, 0, (size_t)row_bytes);
    int vo = f->leafs[leaf].visofs;
    if (vo < 0) {
        int n = f->models[0].visleafs;
        for (int j = 0; j < n; j++)
            row[j >> 3] |= (uint8_t)(1 << (j & 7));
        return 0;
    }
    return bspfile__decompress(f, (size_t)vo, row, need);
}

int bspfile_point_leaf(const bspfile_t *f, vec3_t p)
{
    int n = f->models[0].headnode;
    for (int steps = 0; n >= 0; steps++) {
        if (steps > f->nnodes)
            return -1;
        const bspfile_node_t *nd = &f->nodes[n];
        const bspfile_plane_t *pl = &f->planes[nd->plane];
        double d = v3_dot(pl->n, p) - pl->d;
        n = nd->children[d > 0 ? 0 : 1];
    }
    return -1 - n;
}

/* ---- writing ------------------------------------------------------------------ */

/* The lumps in the order of their bytes in the input: by offset, an empty
 * lump before a non-empty one at the same offset (ericw-tools writes the
 * empty lighting of an unlit file just before the visdata), then by index. */
static void bspfile__file_order(const bspfile_t *f, int order[BSPFILE_MAX_LUMPS])
{
    for (int i = 0; i < f->nlumps; i++)
        order[i] = i;
    for (int i = 1; i < f->nlumps; i++)
        for (int j = i; j > 0; j--) {
            const bspfile_lump_t *a = &f->lumps[order[j - 1]], *b = &f->lumps[order[j]];
            int swap = a->offset > b->offset || (a->offset == b->offset && a->len > 0 && b->len == 0);
            if (!swap)
                break;
            int t = order[j];
            order[j] = order[j - 1];
            order[j - 1] = t;
        }
}

static int bspfile__check_out(const bspfile_t *f, const bspfile_out_t *o, rb_err_t *err)
{
    size_t bpp = (size_t)bspfile_luxel_bytes(f);
    if (o->lightlen > INT32_MAX || (o->lightlen && !o->lighting))
        return rb_err_set(err, RB_EINVAL, "%s: lighting of %zu bytes without data or over 2 GiB", f->name, o->lightlen);
    for (int i = 0; i < f->nfaces; i++) {
        const uint8_t *st = o->styles ? o->styles[i] : f->faces[i].styles;
        int32_t lo = o->lightofs ? o->lightofs[i] : f->faces[i].lightofs;
        int ns = 0;
        for (int k = 0; k < BSPFILE_MAX_STYLES; k++)
            ns += st[k] != BSPFILE_NO_STYLE;
        if (lo < -1 || (lo >= 0 && (size_t)lo > o->lightlen))
            return rb_err_set(err, RB_EINVAL, "%s: face %d: lightofs %d outside the new lighting (%zu bytes)", f->name,
                              i, lo, o->lightlen);
        if (lo < 0 || ns == 0)
            continue;
        int w, h;
        int rc = bspfile_face_grid(f, i, &w, &h, err);
        if (rc)
            return RB_EINVAL;
        uint64_t need = (uint64_t)w * (uint64_t)h * (uint64_t)ns * bpp;
        if ((uint64_t)lo + need > o->lightlen)
            return rb_err_set(err, RB_EINVAL,
                              "%s: face %d: lightmap (offset %d, %dx%d luxels, %d styles) past the new lighting (%zu bytes)",
                              f->name, i, lo, w, h, ns, o->lightlen);
    }
    for (int i = 0; i < o->nbspx; i++) {
        const char *nm = o->bspx[i].name;
        size_t nl = nm ? strlen(nm) : 0;
        if (nl == 0 || nl > 24)
            return rb_err_set(err, RB_EINVAL, "%s: BSPX lump %d: name '%s' is empty or over 24 bytes", f->name, i,
                              nm ? nm : "");
        for (int j = 0; j < i; j++)
            if (!strcmp(nm, o->bspx[j].name))
                return rb_err_set(err, RB_EINVAL, "%s: BSPX lump '%s' given twice", f->name, nm);
        if (o->bspx[i].data == NULL && o->bspx[i].len)
            return rb_err_set(err, RB_EINVAL, "%s: BSPX lump '%s': %zu bytes without data", f->name, nm, o->bspx[i].len);
    }
    return 0;
}

typedef struct bspfile__xl {
    char name[25];
    const uint8_t *data;
    size_t len;
} bspfile__xl_t;

/* The BSPX lumps to write: the input's (replaced in place by same-named
 * ones of o, dropped by those with data NULL), then o's new names. */
static int bspfile__bspx_list(const bspfile_t *f, const bspfile_out_t *o, bspfile__xl_t *xl, rb_err_t *err)
{
    int n = 0;
    for (int i = 0; i < f->nbspx; i++) {
        const bspfile_bspx_t *x = &f->bspx[i];
        const bspfile_lump_out_t *r = NULL;
        for (int j = 0; j < o->nbspx; j++)
            if (!strcmp(o->bspx[j].name, x->name))
                r = &o->bspx[j];
        if (r && !r->data)
            continue;
        memcpy(xl[n].name, x->name, 25);
        xl[n].data = r ? r->data : f->data + x->offset;
        xl[n].len = r ? r->len : x->len;
        n++;
    }
    for (int j = 0; j < o->nbspx; j++) {
        int found = 0;
        for (int i = 0; i < f->nbspx; i++)
            found |= !strcmp(o->bspx[j].name, f->bspx[i].name);
        if (found || !o->bspx[j].data)
            continue;
        if (n == BSPFILE_MAX_BSPX)
            return rb_err_set(err, RB_EINVAL, "%s: more than %d BSPX lumps", f->name, BSPFILE_MAX_BSPX);
        snprintf(xl[n].name, sizeof xl[n].name, "%s", o->bspx[j].name);
        xl[n].data = o->bspx[j].data;
        xl[n].len = o->bspx[j].len;
        n++;
    }
    return n;
}

#define BSPFILE__ALIGN4(x) (((x) + 3) & ~(uint64_t)3)

int bspfile_write_mem(const bspfile_t *f, const bspfile_out_t *o, uint8_t **buf, size_t *len, rb_err_t *err)
{
    *buf = NULL;
    *len = 0;
    int rc = bspfile__check_out(f, o, err);
    if (rc)
        return rc;
    const bspfile__fmt_t *fmt = &bspfile__fmts[f->format];
    bspfile__xl_t xl[BSPFILE_MAX_BSPX];
    int nxl = bspfile__bspx_list(f, o, xl, err);
    if (nxl < 0)
        return nxl;

    /* each lump's new bytes */
    const uint8_t *src[BSPFILE_MAX_LUMPS];
    size_t slen[BSPFILE_MAX_LUMPS];
    for (int i = 0; i < f->nlumps; i++) {
        src[i] = f->data + f->lumps[i].offset;
        slen[i] = f->lumps[i].len;
    }
    int li = fmt->role[R_LIGHTING], ei = fmt->role[R_ENTITIES], fi = fmt->role[R_FACES];
    src[li] = o->lighting;
    slen[li] = o->lightlen;
    if (o->entities) {
        src[ei] = (const uint8_t *)o->entities;
        slen[ei] = strlen(o->entities) + 1; /* Quake expects the NUL */
    }

    /* the layout: lumps in the input's order, then the BSPX directory */
    int order[BSPFILE_MAX_LUMPS];
    bspfile__file_order(f, order);
    uint64_t pos = fmt->header, ofs[BSPFILE_MAX_LUMPS];
    for (int k = 0; k < f->nlumps; k++) {
        int i = order[k];
        ofs[i] = pos;
        pos = BSPFILE__ALIGN4(pos + slen[i]);
    }
    uint64_t std_end = pos;
    /* an empty lump keeps the offset it had if that stays within the
     * standard lumps (a round trip is then byte-identical, and the BSPX
     * directory is still found after the last lump) */
    for (int i = 0; i < f->nlumps; i++)
        if (slen[i] == 0 && f->lumps[i].offset <= std_end)
            ofs[i] = f->lumps[i].offset;
    uint64_t xofs[BSPFILE_MAX_BSPX];
    if (nxl) {
        pos += 8 + 32 * (uint64_t)nxl;
        for (int k = 0; k < nxl; k++) {
            xofs[k] = pos;
            pos = BSPFILE__ALIGN4(pos + xl[k].len);
        }
    }
    if (pos > BSPFILE_MAX_BYTES)
        return rb_err_set(err, RB_ELIMIT, "%s: the new file would be %llu bytes, over the limit of %zu", f->name,
                          (unsigned long long)pos, BSPFILE_MAX_BYTES);

    uint8_t *out = rb_calloc(1, (size_t)pos);
    memcpy(out, f->data, fmt->header - 8 * (size_t)fmt->nlumps); /* ident and version */
    uint8_t *dir = out + fmt->header - 8 * (size_t)fmt->nlumps;
    for (int i = 0; i < f->nlumps; i++) {
        bspfile__put32(dir + 8 * i, (uint32_t)ofs[i]);
        bspfile__put32(dir + 8 * i + 4, (uint32_t)slen[i]);
        if (slen[i])
            memcpy(out + ofs[i], src[i], slen[i]);
    }
    /* the faces: every byte as read but styles and lightofs */
    uint8_t *fr = out + ofs[fi];
    for (int i = 0; i < f->nfaces; i++, fr += fmt->face) {
        if (o->styles)
            memcpy(fr + fmt->face_styles, o->styles[i], BSPFILE_MAX_STYLES);
        if (o->lightofs)
            bspfile__put32(fr + fmt->face_lightofs, (uint32_t)o->lightofs[i]);
    }
    if (nxl) {
        uint8_t *x = out + std_end;
        memcpy(x, "BSPX", 4);
        bspfile__put32(x + 4, (uint32_t)nxl);
        for (int k = 0; k < nxl; k++) {
            uint8_t *e = x + 8 + 32 * k;
            memcpy(e, xl[k].name, strlen(xl[k].name)); /* zero-padded: out is calloc'd */
            bspfile__put32(e + 24, (uint32_t)xofs[k]);
            bspfile__put32(e + 28, (uint32_t)xl[k].len);
            if (xl[k].len)
                memcpy(out + xofs[k], xl[k].data, xl[k].len);
        }
    }
    *buf = out;
    *len = (size_t)pos;
    return 0;
}

int bspfile_write(const bspfile_t *f, const bspfile_out_t *o, const char *path, rb_err_t *err)
{
    uint8_t *buf;
    size_t len;
    int rc = bspfile_write_mem(f, o, &buf, &len, err);
    if (rc)
        return rc;
    rc = fs_write_atomic(path, buf, len, err);
    free(buf);
    return rc;
}

int bspfile_write_lit(const char *path, const uint8_t *rgb, size_t len, rb_err_t *err)
{
    if (len > BSPFILE_MAX_BYTES * 3)
        return rb_err_set(err, RB_ELIMIT, "%s: %zu bytes of RGB lighting, over the limit", path, len);
    uint8_t *buf = rb_malloc(8 + len);
    memcpy(buf, "QLIT", 4);
    bspfile__put32(buf + 4, 1);
    if (len)
        memcpy(buf + 8, rgb, len);
    int rc = fs_write_atomic(path, buf, 8 + len, err);
    free(buf);
    return rc;
}
