/*
 * bspfile.h - compiled Quake-family levels (.bsp) as files: read every lump
 * a light step needs, bound-checked, and write the file back with new
 * lighting, every other lump's bytes as they were.
 *
 * Formats read: Quake's BSP29, BSP2 and 2PSB (the large-map variants: 32-bit
 * indices, float bounds), Quake 2's IBSP version 38. Lumps: entities,
 * planes, textures (Quake miptex: names, sizes, and the mean colour of the
 * pixels through the palette where the file holds them), vertices, visdata,
 * nodes, texinfo, faces, lighting, leafs, marksurfaces (Q2 leaffaces),
 * edges, surfedges, models; a BSPX directory after the lumps is listed.
 *
 * Every index is checked against the lump it points into when the file is
 * parsed, so a caller may index the arrays below without checking again. A
 * truncated or inconsistent file fails with "NAME: lump faces: ..." (the
 * lump's name, then what is wrong: "face 12 edge 5 out of range (0..3999)").
 *
 * Lightmap grid (bspfile_face_extents): a face's texture-space bounds are
 * computed exactly as the engines do (the rounding matters: a grid one
 * luxel off makes the engine read another face's light), and it gets
 * (extents >> 4) + 1 luxels a side at Quake's 16 texture units per luxel.
 *
 * Writing (bspfile_write): the caller hands the new per-face styles and
 * light offsets, the lighting lump's bytes, optionally a new entities text
 * (light writes "style" keys into switchable lights) and BSPX lumps; the
 * file is written to a temporary name beside the target and renamed over
 * it, so a failure leaves the target as it was.
 */
#ifndef RB_BSPFILE_H
#define RB_BSPFILE_H

#include <stddef.h>
#include <stdint.h>

#include "rb.h"
#include "vec.h"

#define BSPFILE_MAX_BYTES ((size_t)1 << 30) /* larger files are refused */
#define BSPFILE_MAX_STYLES 4                /* light styles a face can hold */
#define BSPFILE_NO_STYLE 255                /* an unused style slot */
#define BSPFILE_MAX_BSPX 64                 /* BSPX lumps kept */
#define BSPFILE_MAX_LUMPS 19                /* standard lumps (Quake: 15, Quake 2: 19) */
#define BSPFILE_MAX_EXTENT 2000             /* texture units: engines refuse a lit face beyond */

typedef enum bspfile_format {
    BSPFILE_BSP29 = 0, /* Quake */
    BSPFILE_BSP2,      /* "BSP2": 32-bit everything */
    BSPFILE_2PSB,      /* "2PSB": 32-bit indices, 16-bit bounds */
    BSPFILE_IBSP38     /* Quake 2 */
} bspfile_format_t;

typedef struct bspfile_plane {
    vec3_t n;
    double d; /* points p on the plane: dot(n, p) == d */
    int type;
} bspfile_plane_t;

typedef struct bspfile_texinfo {
    double vecs[2][4]; /* s = dot(vecs[0].xyz, p) + vecs[0][3], t likewise */
    int miptex;        /* Quake: index into textures (-1 if out of the lump: the name is then "") */
    int flags;         /* Quake: TEX_SPECIAL (1) = sky or liquid, unlit; Q2: SURF_* */
    int value;         /* Q2: light value of a surface light */
    char name[33];     /* the texture's name (Q2: from the texinfo; Quake: the miptex's) */
} bspfile_texinfo_t;

typedef struct bspfile_face {
    int plane, side;   /* side 1: the face looks along -plane.n */
    int firstedge, numedges; /* into surfedges */
    int texinfo;
    uint8_t styles[BSPFILE_MAX_STYLES];
    int32_t lightofs;  /* byte offset into the lighting lump (-1: none); Q2: into the RGB lump */
} bspfile_face_t;

typedef struct bspfile_node {
    int plane;
    int children[2];   /* >= 0 a node, < 0 the leaf -1 - c */
    int firstface, numfaces;
    vec3_t mins, maxs;
} bspfile_node_t;

typedef struct bspfile_leaf {
    int contents;      /* CONTENTS_* (Quake: -1 empty, -2 solid, -3 water, -4 slime, -5 lava, -6 sky; Q2: bits) */
    int visofs;        /* Quake: byte offset into visdata, -1 none */
    int cluster, area; /* Q2 (-1 for Quake) */
    int firstmarksurface, nummarksurfaces; /* into marksurfaces */
    vec3_t mins, maxs;
} bspfile_leaf_t;

typedef struct bspfile_model {
    vec3_t mins, maxs, origin;
    int headnode;      /* hull 0 */
    int visleafs;      /* Quake */
    int firstface, numfaces;
} bspfile_model_t;

typedef struct bspfile_texture {
    char name[17];
    int width, height;
    int has_pixels;    /* the full-size mip is in the file */
    vec3_t mean;       /* its pixels' mean colour through the palette, linear 0..1; 0.5 grey if none */
} bspfile_texture_t;

typedef struct bspfile_bspx {
    char name[25];
    size_t offset, len; /* into bspfile_t.data */
} bspfile_bspx_t;

/* A standard lump as the file's directory has it (offset, len into data). */
typedef struct bspfile_lump {
    size_t offset, len;
} bspfile_lump_t;

typedef struct bspfile {
    char *name;               /* for messages; owned */
    bspfile_format_t format;
    uint8_t *data;            /* the whole file; owned */
    size_t len;
    char *entities;           /* the entities text, NUL-terminated copy */
    size_t entities_len;      /* without the NUL */
    bspfile_plane_t *planes;       int nplanes;
    bspfile_texture_t *textures;   int ntextures;
    vec3_t *verts;                 int nverts;
    bspfile_node_t *nodes;         int nnodes;
    bspfile_texinfo_t *texinfo;    int ntexinfo;
    bspfile_face_t *faces;         int nfaces;
    bspfile_leaf_t *leafs;         int nleafs;
    int *marksurfaces;             int nmarksurfaces;
    int (*edges)[2];               int nedges;
    int *surfedges;                int nsurfedges;
    bspfile_model_t *models;       int nmodels;
    const uint8_t *visdata;   size_t vislen;     /* into data */
    const uint8_t *lighting;  size_t lightlen;   /* into data */
    int nclusters;            /* Q2 visdata clusters (0 for Quake) */
    bspfile_bspx_t bspx[BSPFILE_MAX_BSPX]; int nbspx;
    bspfile_lump_t lumps[BSPFILE_MAX_LUMPS]; int nlumps; /* the directory, in file index order */
} bspfile_t;

/* Parse len bytes (copied). name is used in messages. Returns 0 and *out
 * (bspfile_free), or a negative RB_E* code with err set and *out NULL. */
int bspfile_parse(const uint8_t *buf, size_t len, const char *name, bspfile_t **out, rb_err_t *err);
int bspfile_load(const char *path, bspfile_t **out, rb_err_t *err);
void bspfile_free(bspfile_t *f);

/* The face's vertices in order (its edges walked through surfedges), up
 * to max; returns the count (numedges), or -1 if it exceeds max. */
int bspfile_face_points(const bspfile_t *f, int face, vec3_t *out, int max);

/* Does the face carry a lightmap? The light compiler decides and the
 * engines follow; this is ericw-tools' rule, checked against its output.
 * Quake: not for sky and liquid (texinfo flag TEX_SPECIAL) nor the "skip"
 * and "trigger" textures. Q2: not for SURF_NODRAW or SURF_SKIP faces nor
 * ".../trigger" textures; sky and warp faces do get one (SURF_SKY and
 * SURF_WARP: ericw-tools lights them, for models over the sky). A lit face
 * may still be written without one (lightofs -1, styles all 255): light
 * compilers drop lightmaps that are black in every style. */
int bspfile_face_lit(const bspfile_t *f, int face);

/* The face's lightmap grid as engines compute it: texmins[2] (texture
 * units, multiples of 16) and extents[2] (texture units); the lightmap is
 * (extents[k] >> 4) + 1 luxels along s and t, luxel (i, j) at texture
 * coordinates (texmins[0] + 16 i, texmins[1] + 16 j). Returns 0, or
 * RB_EPARSE if the extents are out of what engines accept (> 2000 units
 * = BSPFILE_MAX_EXTENT at 16 units per luxel, on a face the engines build
 * a lightmap for: Quake not TEX_SPECIAL, Q2 not sky, warp or nodraw; the
 * message names the face; texmins and extents are still set) or a
 * texture coordinate is beyond +-1e30 (texmins and extents undefined). */
int bspfile_face_extents(const bspfile_t *f, int face, int texmins[2], int extents[2], rb_err_t *err);

/* Quake: leaf's decompressed PVS, bit j set if leaf j + 1 is potentially
 * visible (the file's convention), row_bytes = (visleafs + 7) / 8 of model
 * 0. A leaf without visdata (visofs -1) sees everything. Q2: the same per
 * cluster (bspfile_cluster_pvs), bit j for cluster j; bspfile_leaf_pvs
 * of a Q2 leaf is its cluster's row (cluster -1: nothing; a file without
 * visdata: everything). Returns 0 or RB_EPARSE (never reads past the
 * lump, never writes past row_bytes); RB_EINVAL for a leaf or cluster out
 * of range or a row_bytes below bspfile_pvs_row_bytes. */
int bspfile_leaf_pvs(const bspfile_t *f, int leaf, uint8_t *row, int row_bytes);
int bspfile_cluster_pvs(const bspfile_t *f, int cluster, uint8_t *row, int row_bytes);

/* The bytes of a decompressed row: (model 0's visleafs + 7) / 8 for
 * Quake, (nclusters + 7) / 8 for Q2 (0 when the file has no visdata). A
 * row_bytes smaller than this makes the two functions above return
 * RB_EINVAL; bytes past it are zeroed. */
int bspfile_pvs_row_bytes(const bspfile_t *f);

/* The leaf containing world point p (walking model 0's nodes; on a plane
 * goes to the back, as the engines do). -1 only if the nodes loop (a
 * corrupt file: the walk is bounded by the node count). */
int bspfile_point_leaf(const bspfile_t *f, vec3_t p);

/* The face's lightmap size in luxels (w = (extents[0] >> 4) + 1, h
 * likewise), as bspfile_face_extents computes and fails it. */
int bspfile_face_grid(const bspfile_t *f, int face, int *w, int *h, rb_err_t *err);

/* Bytes per luxel of the LIGHTING lump: 1 (Quake, grey) or 3 (Q2, RGB). */
int bspfile_luxel_bytes(const bspfile_t *f);

/* The name messages give standard lump i of f's format ("faces", ...). */
const char *bspfile_lump_name(const bspfile_t *f, int lump);

/* ---- writing ---------------------------------------------------------------------- */

/* The new lighting. faces[] parallels f->faces (styles and lightofs
 * replaced; every other field written as read). lighting is the LIGHTING
 * lump (Quake: one byte per luxel; Q2: three). entities, if not NULL,
 * replaces the entities text. bspx lumps replace same-named ones of the
 * input (others are kept) and are written after the standard lumps as
 * FTE's BSPX directory describes. */
typedef struct bspfile_lump_out {
    const char *name;          /* BSPX lump name, 1 to 24 bytes */
    const uint8_t *data;       /* NULL: drop the input's lump of that name */
    size_t len;
} bspfile_lump_out_t;

typedef struct bspfile_out {
    const uint8_t (*styles)[BSPFILE_MAX_STYLES]; /* NULL: as read (likewise lightofs) */
    const int32_t *lightofs;
    const uint8_t *lighting;
    size_t lightlen;
    const char *entities;
    const bspfile_lump_out_t *bspx;
    int nbspx;
} bspfile_out_t;

/* Write f with the new lighting to path (temporary file, fsync, rename).
 * Returns 0 or RB_EIO with err naming path; RB_EINVAL (nothing written)
 * if o does not fit f: a face's lightmap (its grid x its styles from
 * lightofs) past the lighting, a BSPX name empty, over 24 bytes or given
 * twice, more than BSPFILE_MAX_BSPX lumps; RB_ELIMIT past
 * BSPFILE_MAX_BYTES. Lumps are written in the input's file order, each
 * 4-byte aligned (zero padding); bytes of the input outside every lump
 * and outside the BSPX directory are not kept. */
int bspfile_write(const bspfile_t *f, const bspfile_out_t *o, const char *path, rb_err_t *err);

/* The same into memory: *buf (malloc'd) of *len bytes. */
int bspfile_write_mem(const bspfile_t *f, const bspfile_out_t *o, uint8_t **buf, size_t *len, rb_err_t *err);

/* A QLIT version 1 file (the .lit beside a Quake .bsp): "QLIT", int32 1,
 * then rgb (three bytes per byte of the LIGHTING lump, at 3 x lightofs).
 * Temporary file and rename, as above. */
int bspfile_write_lit(const char *path, const uint8_t *rgb, size_t len, rb_err_t *err);

#endif
